"""One-to-one refinement (core.bijective): exact assignments, and maps that improve on nearest neighbours.

Known correspondences: a permuted copy of an embedding (the assignment must undo the permutation exactly),
and a bumpy blob with a smooth deformation of it (same vertex numbering, so the truth is the identity).
"""

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

import core.bijective
from core import MatchOptions, VolFMapsError, match
from core.basis import eigen_basis
from core.bijective import (
    assignment_map,
    bijective_refine,
    inverse_map,
    linear_assignment,
    local_assignment,
    local_candidate_graph,
    mesh_rings,
    nearby_assignment,
    nearest_permutation,
    sparse_assignment,
    squared_distances,
    to_permutation,
)
from core.metrics import coverage
from core.operators import surface_mass
from core.pointmap import fmap_to_pointmap, pointmap_to_fmap
from core.shapes import icosphere


@pytest.fixture(scope="module")
def blob_pair():
    sphere = icosphere(3)  # 642 vertices
    x, y, z = sphere.vertices.T
    blob = sphere.vertices * np.column_stack([1.6 + 0.3 * np.tanh(3 * x), 1.0 + 0.25 * y**2, 0.7 + 0.2 * z])
    source = core.TriMesh(blob, sphere.faces)
    bx, by, bz = blob.T
    return source, core.TriMesh(np.column_stack([bx, by + 0.25 * bx**2, bz + 0.1 * np.sin(2 * by)]), sphere.faces)


def test_assignment_undoes_a_permutation_exactly():
    rng = np.random.default_rng(0)
    phi1 = rng.normal(size=(300, 8))
    perm = rng.permutation(300)
    phi2 = phi1[perm] + 1e-3 * rng.normal(size=(300, 8))
    p2p = assignment_map(np.eye(8), phi1, phi2)
    np.testing.assert_array_equal(p2p, perm)


def test_assignment_of_unequal_sizes_is_one_to_one_on_the_smaller_side():
    rng = np.random.default_rng(1)
    phi1 = rng.normal(size=(200, 6))
    more = assignment_map(np.eye(6), phi1, rng.normal(size=(260, 6)))  # every source the image of one target
    assert more.shape == (260,) and len(np.unique(more)) == 200
    fewer = assignment_map(np.eye(6), phi1, rng.normal(size=(150, 6)))  # distinct images
    assert fewer.shape == (150,) and len(np.unique(fewer)) == 150 and fewer.max() < 200


def test_lapx_solver_is_used_and_finds_scipys_optimum_on_square_rectangular_and_tied_costs():
    assert core.bijective._lapjvh is not None, "lapx is in requirements/: the one-to-one rounds should use it"
    rng = np.random.default_rng(5)
    tied = np.repeat(rng.integers(0, 4, size=(1, 60)), 60, axis=0).astype(float)  # many optima
    for cost in (rng.random((300, 300)), rng.random((40, 70)), rng.random((70, 40)), tied,
                 squared_distances(rng.normal(size=(200, 6)), rng.normal(size=(200, 6)))):
        rows, cols = linear_assignment(cost)
        ref_rows, ref_cols = linear_sum_assignment(cost)
        assert len(rows) == min(cost.shape) and np.array_equal(rows, np.sort(rows))
        assert len(np.unique(cols)) == len(cols)
        assert cost[rows, cols].sum() == pytest.approx(cost[ref_rows, ref_cols].sum(), rel=1e-12, abs=1e-12)


def _reduced_costs(rng, n, d=6):
    cost = squared_distances(rng.normal(size=(n, d)), rng.normal(size=(n, d)))
    cost -= cost.min(axis=1, keepdims=True)
    cost -= cost.min(axis=0, keepdims=True)
    return np.maximum(cost, 0.0)


def test_sparse_assignment_with_every_pair_a_candidate_finds_the_dense_optimum():
    assert core.bijective._lapmod is not None, "lapx is in requirements/: the sparse rounds should use LAPMOD"
    rng = np.random.default_rng(11)
    for n in (2, 50, 400):
        cost = _reduced_costs(rng, n)
        p2p = sparse_assignment(cost, n, rng.permutation(n))
        rows, cols = linear_sum_assignment(cost)
        assert np.array_equal(np.sort(p2p), np.arange(n))
        assert cost[np.arange(n), p2p].sum() == pytest.approx(cost[rows, cols].sum(), rel=1e-12, abs=1e-12)


def test_sparse_assignment_on_few_candidates_is_a_permutation_between_the_optimum_and_its_backbone():
    rng = np.random.default_rng(12)
    n = 500
    cost = _reduced_costs(rng, n, d=3)
    backbone = rng.permutation(n)  # a poor but feasible map
    p2p = sparse_assignment(cost, 5, backbone)
    rows, cols = linear_sum_assignment(cost)
    total = cost[np.arange(n), p2p].sum()
    assert np.array_equal(np.sort(p2p), np.arange(n))
    assert cost[rows, cols].sum() - 1e-9 <= total < 0.1 * cost[np.arange(n), backbone].sum()
    data, indptr, indices = core.bijective.candidate_graph(cost, 5, backbone)
    candidate = np.zeros((n, n), dtype=bool)
    candidate[np.repeat(np.arange(n), np.diff(indptr)), indices] = True
    assert candidate[np.arange(n), p2p].all() and candidate[np.arange(n), backbone].all()
    assert (candidate.sum(axis=1) >= 5).all() and candidate.sum() < 0.1 * n * n
    np.testing.assert_array_equal(data, cost[candidate])


def test_sparse_assignment_without_lapx_falls_back_to_the_dense_solver(monkeypatch):
    rng = np.random.default_rng(13)
    cost = _reduced_costs(rng, 60)
    monkeypatch.setattr(core.bijective, "_lapmod", None)
    rows, cols = linear_sum_assignment(cost)
    p2p = sparse_assignment(cost, 3, rng.permutation(60))
    assert cost[np.arange(60), p2p].sum() == pytest.approx(cost[rows, cols].sum(), rel=1e-12)


def test_sparse_assignment_rejects_a_backbone_that_is_not_a_permutation():
    with pytest.raises(VolFMapsError, match="permutation"):
        sparse_assignment(np.ones((4, 4)), 2, np.array([0, 0, 1, 2]))


def test_to_permutation_keeps_each_first_preimage_and_pairs_the_rest():
    perm = to_permutation(np.array([2, 2, 0, 2, 4]), 5)
    np.testing.assert_array_equal(perm, [2, 1, 0, 3, 4])
    with pytest.raises(VolFMapsError, match="as many"):
        to_permutation(np.array([0, 1]), 3)


def test_non_finite_assignment_costs_get_a_clear_error():
    cost = np.ones((4, 4))
    cost[1, 2] = np.nan
    with pytest.raises(VolFMapsError, match="non-finite"):
        linear_assignment(cost)


def test_squared_distances_agree_with_cdist():
    rng = np.random.default_rng(6)
    q, p = rng.normal(size=(50, 120)), 3.0 + rng.normal(size=(70, 120))
    ref = cdist(q, p, "sqeuclidean")
    assert np.abs(squared_distances(q, p) - ref).max() < 1e-11 * ref.max()


def test_inverse_map_uses_preimages_and_falls_back_elsewhere():
    p2p_21 = np.array([2, 0, 3])
    np.testing.assert_array_equal(inverse_map(p2p_21, 5, np.full(5, 9)), [1, 9, 0, 2, 9])


def test_bijective_refinement_beats_nearest_neighbours_on_a_known_deformation(blob_pair):
    """From a perturbed ground-truth map, the one-to-one refinement covers every vertex and is more accurate
    than the nearest-neighbour map of the same start."""
    source, target = blob_pair
    b1, b2 = eigen_basis(source, 31), eigen_basis(target, 31)
    k = 30
    phi1, phi2 = b1.functions[:, :k], b2.functions[:, :k]
    C_true = pointmap_to_fmap(np.arange(target.n_vertices), phi1, phi2, b2.mass)
    rng = np.random.default_rng(2)
    C0 = C_true + 0.08 * rng.normal(size=C_true.shape) * np.abs(C_true).max()

    def error(p2p):
        return float(np.linalg.norm(source.vertices[p2p] - source.vertices, axis=1).mean())

    nn = fmap_to_pointmap(C0, phi1, phi2)
    weights = np.asarray(surface_mass(target.vertices, target.faces).diagonal())
    C, p2p, changed = bijective_refine(C0, phi1, phi2, weights, 4)
    assert len(np.unique(p2p)) == source.n_vertices and coverage(p2p, source) == pytest.approx(1.0)
    assert coverage(nn, source) < 0.95
    assert error(p2p) < 0.8 * error(nn)
    assert len(changed) == 4 and changed[0] > changed[-1]
    assert C.shape == C0.shape
    C_s, p2p_s, changed_s = bijective_refine(C0, phi1, phi2, weights, 4, candidates=10)
    assert len(np.unique(p2p_s)) == source.n_vertices and len(changed_s) == 4
    assert error(p2p_s) < 0.8 * error(nn) and error(p2p_s) == pytest.approx(error(p2p), rel=0.15)


def test_nearest_permutation_keeps_each_nearest_preimage_and_assigns_the_rest_optimally():
    rng = np.random.default_rng(5)
    n = 60
    points = rng.normal(size=(n, 3))
    queries = points[rng.permutation(n)] + 0.3 * rng.normal(size=(n, 3))
    p2p = np.argmin(cdist(queries, points), axis=1)  # many-to-one
    assert len(np.unique(p2p)) < n
    perm = nearest_permutation(queries, points, p2p)
    np.testing.assert_array_equal(np.sort(perm), np.arange(n))
    d = cdist(queries, points, "sqeuclidean")
    for j in np.unique(p2p):  # each source vertex keeps the preimage nearest to it
        pre = np.flatnonzero(p2p == j)
        assert perm[pre[np.argmin(d[pre, j])]] == j
    left = np.flatnonzero(perm != p2p)  # the rest: the optimum among themselves and the free sources
    free = np.setdiff1d(np.arange(n), p2p)
    rows, cols = linear_sum_assignment(d[np.ix_(left, free)])
    assert d[left, perm[left]].sum() == pytest.approx(d[left[rows], free[cols]].sum(), rel=1e-9)
    np.testing.assert_array_equal(nearest_permutation(queries, points, perm), perm)  # a permutation stays
    with pytest.raises(VolFMapsError, match="as many target"):
        nearest_permutation(queries[:-1], points, p2p[:-1])
    with pytest.raises(VolFMapsError, match="as many target"):
        nearest_permutation(queries, points, np.full(n, n))


def test_ring_rounds_need_no_dense_round(blob_pair, monkeypatch):
    """With mesh rings every round is sparse: the dense assignment never runs, and the map is one-to-one."""
    source, target = blob_pair
    b1, b2 = eigen_basis(source, 31), eigen_basis(target, 31)
    phi1, phi2 = b1.functions[:, :30], b2.functions[:, :30]
    C0 = pointmap_to_fmap(np.arange(target.n_vertices), phi1, phi2, b2.mass)
    C0 = C0 + 0.08 * np.random.default_rng(2).normal(size=C0.shape) * np.abs(C0).max()
    weights = np.asarray(surface_mass(target.vertices, target.faces).diagonal())
    rings = (mesh_rings(source, 2), mesh_rings(target, 2))

    def no_dense(*args, **kwargs):
        raise AssertionError("a dense assignment ran")

    monkeypatch.setattr(core.bijective, "_assignment_arrays", no_dense)
    _, p2p, changed = bijective_refine(C0, phi1, phi2, weights, 3, candidates=10, neighbourhoods=rings)
    assert len(np.unique(p2p)) == source.n_vertices and len(changed) == 3
    with pytest.raises(AssertionError, match="dense"):
        bijective_refine(C0, phi1, phi2, weights, 3, candidates=10)  # spectral candidates: a dense first round


def test_large_surfaces_take_the_rounds_candidates_from_mesh_rings(blob_pair, monkeypatch):
    source, target = blob_pair
    lm = np.array([[0, 0], [100, 100], [300, 300], [500, 500], [640, 640]])
    # the rounds are under test: the registration guided by the landmarks, kept on this pair that lies alike, has none
    opts = dict(correspondence="landmarks", landmarks=lm, transfer_volume=False, n_eigen=60, k_final=40,
                registered_start=False)
    monkeypatch.setattr(core.pipeline, "RING_CANDIDATES_MIN_VERTICES", 600)
    rings = match(source, target, MatchOptions(**opts))  # the default six rounds: after three the rings lag
    zoomout = match(source, target, MatchOptions(bijective_iterations=0, **opts))
    spectral = match(source, target, MatchOptions(candidate_rings=None, **opts))
    assert rings.diagnostics["one_to_one"]["candidates"] == "mesh rings (2)"
    assert spectral.diagnostics["one_to_one"]["candidates"] == "spectral (50 each way)"
    assert not rings.diagnostics["one_to_one"]["dense_first_round"]
    assert spectral.diagnostics["one_to_one"]["dense_first_round"]
    assert len(np.unique(rings.surface_map)) == target.n_vertices

    def error(r):
        return float(np.linalg.norm(source.vertices[r.surface_map] - source.vertices, axis=1).mean())

    assert error(rings) < 0.3 * error(zoomout)  # measured 0.0129 against 0.0596
    assert error(rings) == pytest.approx(error(spectral), rel=0.15)


def test_match_defaults_refine_one_to_one_and_paper_does_not(blob_pair):
    source, target = blob_pair
    assert MatchOptions().bijective_iterations is None and MatchOptions.paper().bijective_iterations == 0
    lm = np.array([[0, 0], [100, 100], [300, 300], [500, 500], [640, 640]])
    opts = dict(correspondence="landmarks", landmarks=lm, transfer_volume=False, n_eigen=60, k_final=40,
                registered_start=False)  # the rounds are under test (the registration, kept here, has none)
    plain = match(source, target, MatchOptions(bijective_iterations=0, **opts))
    refined = match(source, target, MatchOptions(bijective_iterations=3, **opts))
    d = refined.diagnostics["one_to_one"]
    assert 1 <= d["iterations"] <= 3 and plain.diagnostics["one_to_one"]["iterations"] == 0
    assert d["candidates"] == "spectral (50 each way)"  # 642 vertices: below RING_CANDIDATES_MIN_VERTICES
    assert len(np.unique(refined.surface_map)) == target.n_vertices
    truth = np.arange(target.n_vertices)

    def error(r):
        return float(np.linalg.norm(source.vertices[r.surface_map] - source.vertices[truth], axis=1).mean())

    assert error(refined) <= 1.05 * error(plain)
    # the source-to-target map is the inverse of the one-to-one map
    np.testing.assert_array_equal(refined.source_surface_map[refined.surface_map], truth)
    again = match(source, target, MatchOptions(bijective_iterations=3, **opts))
    np.testing.assert_array_equal(again.surface_map, refined.surface_map)
    # by default: refined when the shapes share one mesh (a fitted template), not between different meshings
    assert match(source, target, MatchOptions(**opts)).diagnostics["one_to_one"]["iterations"] >= 1
    finer = core.shapes.subdivide(target, 1)
    skipped = match(source, finer, MatchOptions(**opts)).diagnostics["one_to_one"]
    assert skipped["iterations"] == 0 and "different meshes" in skipped["skipped"]
    # equal vertex counts with other faces (a remeshing, as FAUST_r) are not one mesh; the same faces listed in
    # another order and rewound are
    from core.pipeline import shared_mesh

    renumbered = np.random.default_rng(0).permutation(target.n_vertices)[target.faces]
    assert shared_mesh(source, target) and not shared_mesh(source, core.TriMesh(target.vertices, renumbered))
    assert shared_mesh(source, core.TriMesh(target.vertices, target.faces[::-1, ::-1]))


def test_a_deformed_copy_with_inverted_tets_still_shares_the_mesh():
    """Orienting a copy whose deformation inverted some tets swaps two vertices of each and reorders and rewinds
    its boundary faces: it is still the same mesh, for the tets and for their boundary surfaces (a FAUST body
    carried through its volume, 65 of 7,977 tets inverted: the one-to-one rounds then ran and the default map's
    error fell from 0.655 to 0.060)."""
    from core.pipeline import shared_mesh
    from core.shapes import ball_tet_mesh

    ball = ball_tet_mesh(4)
    boundary = ball.boundary.vertex_ids
    folded = ball.vertices.copy()
    folded[boundary[:5]] *= 0.2  # five boundary vertices pulled deep inside: their tets invert
    copy = core.TetMesh(folded, ball.tets)
    assert (copy.signed_volumes < 0).sum() > 5
    a, b = ball.oriented(), copy.oriented()
    assert not np.array_equal(a.tets, b.tets) and shared_mesh(a, b)
    assert not np.array_equal(a.boundary.surface.faces, b.boundary.surface.faces)
    assert shared_mesh(a.boundary.surface, b.boundary.surface)
    renumbered = np.random.default_rng(1).permutation(ball.n_vertices)[ball.tets]
    assert not shared_mesh(a, core.TetMesh(ball.vertices, renumbered))


@pytest.mark.parametrize("value", [-1, "3", 2.5, True])
def test_bad_bijective_iterations_are_rejected(value):
    with pytest.raises(VolFMapsError, match="bijective_iterations"):
        MatchOptions(bijective_iterations=value).validated()


def test_nearby_assignment_pairs_two_noisy_copies_one_to_one():
    """Two jittered copies of one 3D point set, in shuffled order: the blocked assignment recovers more of the
    pairing than nearest neighbours, which collide, and it uses almost every point."""
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(*[np.arange(14.0)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)  # 2744
    points = grid + 0.25 * rng.normal(size=grid.shape)
    perm = rng.permutation(len(grid))
    queries = grid[perm] + 0.25 * rng.normal(size=grid.shape)
    p2p = nearby_assignment(queries, points, block_size=400)
    nearest = np.argmin(((queries[:, None] - points[None]) ** 2).sum(-1), axis=1)
    assert np.mean(p2p == perm) > np.mean(nearest == perm) + 0.05
    assert np.mean(p2p == perm) > 0.75  # measured 0.78 (nearest neighbours: 0.68)
    assert len(np.unique(p2p)) > 0.97 * len(grid) > len(np.unique(nearest))


def test_volume_map_of_a_same_connectivity_tet_pair_is_one_to_one():
    """A bar and its twisted, bent copy (same tets): the default match's volume map, read off the placed volume,
    covers the source volume, at least as well and as accurately as the nearest placed vertex (armadillo03:
    coverage 84% -> 99%, measured in docs/matching.md)."""
    from core.placement import volume_map_from_placement
    from core.shapes import twisted_bar

    rest, bent = twisted_bar((24, 6, 6), twist=np.pi / 2, bend=np.pi / 3)
    ids = np.array([0, 150, 300, 450, 649])  # boundary-surface vertices, the same on both
    r = match(rest, bent, MatchOptions(correspondence="landmarks", landmarks=np.column_stack([ids, ids]),
                                       n_eigen=60, k_final=40))
    assert "one-to-one" in r.diagnostics["volume_map"]
    nearest = volume_map_from_placement(bent, r.transferred_volume)
    assert coverage(r.volume_map, rest) >= max(0.95, coverage(nearest, rest))

    def error(p2p):
        return float(np.linalg.norm(rest.vertices[p2p] - rest.vertices, axis=1).mean())

    assert error(r.volume_map) <= error(nearest)


def _blob(u: np.ndarray) -> np.ndarray:
    x, y, z = u.T
    return u * np.column_stack([1.6 + 0.3 * np.tanh(3 * x), 1.0 + 0.25 * y**2, 0.7 + 0.2 * z])


def test_full_coverage_covers_a_differently_sampled_source_at_little_cost():
    """The blob on an ico sphere, and the blob deformed on the same sphere rotated and renumbered (so its vertices
    sample other points of the shape, and its faces are not the source's): the snapped truth is each target
    vertex's nearest source vertex on the sphere. Without ``full_coverage`` the map leaves a sixth of the source
    unused (82% used); with it over 99% is used, at the same error (0.129 -> 0.128, on a shape about 3.8 long)."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    sphere = icosphere(4)  # 2,562 vertices
    u1 = sphere.vertices
    order = np.random.default_rng(0).permutation(len(u1))  # target vertex j: the rotated sphere's vertex order[j]
    u2 = Rotation.from_rotvec([0.3, 0.5, 0.2]).apply(u1)[order]
    source = core.TriMesh(_blob(u1), sphere.faces)
    bx, by, bz = _blob(u2).T
    target = core.TriMesh(np.column_stack([bx, by + 0.25 * bx**2, bz + 0.1 * np.sin(2 * by)]),
                          np.argsort(order)[sphere.faces])
    truth = cKDTree(u1).query(u2)[1]
    lm_t = np.array([0, 300, 900, 1500, 2100, 2500])
    opts = dict(correspondence="landmarks", landmarks=np.column_stack([truth[lm_t], lm_t]), transfer_volume=False,
                n_eigen=60, k_final=40)
    results = [match(source, target, MatchOptions(full_coverage=on, **opts)) for on in (False, True)]

    def error(r):
        return float(np.linalg.norm(_blob(u1[r.surface_map]) - _blob(u2), axis=1).mean())

    used = [len(np.unique(r.surface_map)) / source.n_vertices for r in results]
    assert used[0] < 0.9 and used[1] > 0.97
    assert error(results[0]) < 0.15 and error(results[1]) < 1.15 * error(results[0])
    d = results[1].diagnostics["full_coverage"]
    assert d["source_vertices_used"] == pytest.approx(used[1], abs=1e-4)
    assert "full_coverage" not in results[0].diagnostics
    assert results[1].diagnostics["surface_orientation_reversed"] < 0.1
    np.testing.assert_array_equal(results[1].source_surface_map, results[0].source_surface_map)
    again = match(source, target, MatchOptions(full_coverage=True, **opts))
    np.testing.assert_array_equal(again.surface_map, results[1].surface_map)
    # matched on 1,000-vertex proxies: covered at the inputs' resolution (72% -> 99.9%, error 0.134 -> 0.123)
    on_proxies = match(source, target, MatchOptions(full_coverage=True, working_vertices=1000, **opts))
    assert on_proxies.diagnostics["proxy"]["source_vertices"] < 1500
    assert len(np.unique(on_proxies.surface_map)) > 0.97 * source.n_vertices and error(on_proxies) < 0.15


def test_full_coverage_covers_a_differently_meshed_source_volume():
    """A 22-cell bar matched to a 24-cell bar twisted and bent (different tet meshes, 1,127 and 1,225 vertices):
    with ``full_coverage`` the volume map uses every source vertex (nearest placed vertex: 98.8%), as accurately
    (0.042 x cbrt(volume) both; the snapped truth alone is 0.027)."""
    from scipy.spatial import cKDTree

    from core.placement import volume_map_from_placement
    from core.shapes import twisted_bar

    source, _ = twisted_bar((22, 6, 6), twist=np.pi / 2, bend=np.pi / 3)
    target_rest, target = twisted_bar((24, 6, 6), twist=np.pi / 2, bend=np.pi / 3)
    sb, tb = source.boundary.vertex_ids, target.boundary.vertex_ids
    lm_t = np.array([0, 150, 300, 450, 640])  # boundary-surface vertices and their nearest partners
    lm = np.column_stack([cKDTree(source.vertices[sb]).query(target_rest.vertices[tb[lm_t]])[1], lm_t])
    r = match(source, target, MatchOptions(correspondence="landmarks", landmarks=lm, full_coverage=True,
                                           n_eigen=60, k_final=40))
    assert "one-to-one" in r.diagnostics["volume_map"] and r.diagnostics["flipped_tets"] == 0
    nearest = volume_map_from_placement(target, r.transferred_volume)
    assert len(np.unique(r.volume_map)) == source.n_vertices > len(np.unique(nearest))
    cbrt = abs(source.signed_volumes.sum()) ** (1 / 3)

    def error(p2p):
        return float(np.linalg.norm(source.vertices[p2p] - target_rest.vertices, axis=1).mean()) / cbrt

    assert error(r.volume_map) <= 1.05 * error(nearest) and error(r.volume_map) < 0.05


def test_full_coverage_leaves_a_one_to_one_map_alone(blob_pair):
    source, target = blob_pair
    lm = np.array([[0, 0], [100, 100], [300, 300], [500, 500], [640, 640]])
    r = match(source, target, MatchOptions(correspondence="landmarks", landmarks=lm, transfer_volume=False,
                                           n_eigen=60, k_final=40, bijective_iterations=2, full_coverage=True))
    assert "already" in r.diagnostics["full_coverage"]["skipped"]
    assert len(np.unique(r.surface_map)) == target.n_vertices
    with pytest.raises(VolFMapsError, match="full_coverage"):
        MatchOptions(full_coverage="yes").validated()


def test_sparse_rounds_honour_a_cancel_between_rounds(blob_pair, monkeypatch):
    """Sparse rounds (after the dense first one) run in the matching process: a cancel raised during round 3's
    report ends the refinement there, after round 2's sparse assignment and before round 3's."""
    import threading

    from core.errors import Cancelled

    source, target = blob_pair
    b1, b2 = eigen_basis(source, 21), eigen_basis(target, 21)
    phi1, phi2 = b1.functions[:, :20], b2.functions[:, :20]
    C0 = pointmap_to_fmap(np.arange(target.n_vertices), phi1, phi2, b2.mass)
    weights = np.asarray(surface_mass(target.vertices, target.faces).diagonal())
    cancel, seen = threading.Event(), []

    def progress(fraction, message):
        seen.append(message)
        if message.startswith("one-to-one map 3/"):
            cancel.set()

    calls = []
    solve = core.bijective.sparse_assignment

    def counted(*args):
        calls.append(1)
        return solve(*args)

    monkeypatch.setattr(core.bijective, "sparse_assignment", counted)
    with pytest.raises(Cancelled):
        bijective_refine(C0, phi1, phi2, weights, 5, progress=progress, cancel=cancel, candidates=10)
    assert len(calls) == 1 and any(m.startswith("one-to-one map 3/") for m in seen)


def test_sparse_assignment_is_the_same_at_any_cost_scale(monkeypatch):
    """LAPMOD refuses costs of 1e6 and more (spectral costs of a shape in small units reach that): the costs are
    rescaled for it, and the dense fallback is not needed."""
    rng = np.random.default_rng(14)
    cost = _reduced_costs(rng, 40)
    backbone = rng.permutation(40)
    reference = sparse_assignment(cost, 3, backbone)

    def no_dense(_cost):
        raise AssertionError("the dense fallback ran")

    monkeypatch.setattr(core.bijective, "linear_assignment", no_dense)
    for scale in (1e300, 1e6, 1e-200):
        np.testing.assert_array_equal(sparse_assignment(cost * scale, 3, backbone), reference)


def test_mesh_rings_are_the_vertices_within_that_many_edges():
    from scipy.sparse.csgraph import shortest_path

    sphere = icosphere(2)  # 162 vertices
    n = sphere.n_vertices
    f = sphere.faces
    edges = np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    graph = np.zeros((n, n))
    graph[edges[:, 0], edges[:, 1]] = graph[edges[:, 1], edges[:, 0]] = 1
    hops = shortest_path(graph, unweighted=True)
    for rings in (1, 2, 3):
        reach = mesh_rings(sphere, rings).toarray()
        np.testing.assert_array_equal(reach, hops <= rings)
    assert mesh_rings(sphere, 1).sum(axis=1).min() == 6  # a valence-5 vertex and its five neighbours
    with pytest.raises(VolFMapsError, match="ring"):
        mesh_rings(sphere, 0)


def test_local_candidates_hold_the_backbone_the_nearest_neighbours_and_the_preimages_rings(blob_pair):
    """Each of the three sources of candidates is in the graph, the costs are the reduced squared distances, and
    nothing else is."""
    source, _ = blob_pair
    n = source.n_vertices
    rng = np.random.default_rng(21)
    points = rng.normal(size=(n, 5))
    queries = points + 0.3 * rng.normal(size=(n, 5))
    backbone = rng.permutation(n)
    rings = mesh_rings(source, 1)
    data, indptr, indices = local_candidate_graph(queries, points, backbone, rings, rings)
    got = np.zeros((n, n), dtype=bool)
    got[np.repeat(np.arange(n), np.diff(indptr)), indices] = True
    near = rings.toarray()
    nearest = np.argmin(cdist(queries, points, "sqeuclidean"), axis=1)
    preimage = np.argsort(backbone)  # target i's candidates include j when backbone's preimage of j is near i
    expected = near[backbone] | near[nearest] | near[:, preimage]
    np.testing.assert_array_equal(got, expected)
    cost = np.where(expected, cdist(queries, points, "sqeuclidean"), np.inf)
    cost -= cost.min(axis=1, keepdims=True)
    cost -= cost.min(axis=0, keepdims=True)
    np.testing.assert_allclose(data, cost[expected], atol=1e-12)
    assert data.min() == 0.0


def test_local_assignment_finds_the_dense_optimum_when_the_rings_hold_every_pair(blob_pair):
    source, _ = blob_pair
    n = source.n_vertices
    rng = np.random.default_rng(22)
    points = rng.normal(size=(n, 4))
    queries = points[rng.permutation(n)] + 0.2 * rng.normal(size=(n, 4))
    everything = mesh_rings(source, 30)
    assert everything.nnz == n * n
    p2p = local_assignment(queries, points, rng.permutation(n), everything, everything)
    cost = cdist(queries, points, "sqeuclidean")
    rows, cols = linear_sum_assignment(cost)
    assert np.array_equal(np.sort(p2p), np.arange(n))
    assert cost[np.arange(n), p2p].sum() == pytest.approx(cost[rows, cols].sum(), rel=1e-12)


def test_local_assignment_without_lapx_is_the_dense_assignment(blob_pair, monkeypatch):
    source, _ = blob_pair
    n = source.n_vertices
    rng = np.random.default_rng(23)
    points, queries = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    rings = mesh_rings(source, 1)
    monkeypatch.setattr(core.bijective, "_lapmod", None)
    p2p = local_assignment(queries, points, rng.permutation(n), rings, rings)
    cost = cdist(queries, points, "sqeuclidean")
    rows, cols = linear_sum_assignment(cost)
    assert cost[np.arange(n), p2p].sum() == pytest.approx(cost[rows, cols].sum(), rel=1e-12)
    with pytest.raises(VolFMapsError, match="permutation"):
        local_assignment(queries, points, np.zeros(n, dtype=np.int64), rings, rings)
    with pytest.raises(VolFMapsError, match="non-finite"):
        local_assignment(np.full((n, 3), np.nan), points, np.arange(n), rings, rings)


def test_ring_rounds_match_the_spectral_candidates_on_a_known_deformation(blob_pair):
    """From a perturbed ground-truth map: rounds on two mesh rings end as accurate as the spectral candidates and
    the dense rounds (within 15%), one-to-one."""
    source, target = blob_pair
    b1, b2 = eigen_basis(source, 31), eigen_basis(target, 31)
    phi1, phi2 = b1.functions[:, :30], b2.functions[:, :30]
    C_true = pointmap_to_fmap(np.arange(target.n_vertices), phi1, phi2, b2.mass)
    rng = np.random.default_rng(2)
    C0 = C_true + 0.08 * rng.normal(size=C_true.shape) * np.abs(C_true).max()
    weights = np.asarray(surface_mass(target.vertices, target.faces).diagonal())
    n = source.n_vertices
    rings = (mesh_rings(source, 2), mesh_rings(target, 2))

    def error(p2p):
        return float(np.linalg.norm(source.vertices[p2p] - source.vertices, axis=1).mean())

    nn = fmap_to_pointmap(C0, phi1, phi2)
    _, dense, _ = bijective_refine(C0, phi1, phi2, weights, 4)
    _, spectral, _ = bijective_refine(C0, phi1, phi2, weights, 4, candidates=10)
    _, local, changed = bijective_refine(C0, phi1, phi2, weights, 4, candidates=10, neighbourhoods=rings)
    assert len(np.unique(local)) == n and len(changed) == 4
    assert error(local) < 0.8 * error(nn)
    assert error(local) == pytest.approx(error(dense), rel=0.15)
    assert error(local) == pytest.approx(error(spectral), rel=0.15)
