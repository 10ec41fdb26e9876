"""Untangling (Garanzha et al. 2021), volume placement and points carried through the volume."""

import numpy as np
import pytest
from conftest import data_file

from core import MatchOptions, TetMesh, VolFMapsError, match, read_mesh, transfer_points, untangle
from core.mesh import tet_signed_volumes
from core.placement import locate_in_tets, place_volume, points_through_volume
from core.shapes import ball_tet_mesh, box_tet_mesh, twisted_bar


def _inverted(vertices, mesh):
    return int((tet_signed_volumes(vertices, mesh.tets) * np.sign(mesh.signed_volumes) <= 0).sum())


def _scrambled(mesh, scale, seed=0):
    rng = np.random.default_rng(seed)
    fixed = mesh.boundary.vertex_ids
    free = np.setdiff1d(np.arange(mesh.n_vertices), fixed)
    V = mesh.vertices.copy()
    V[free] += rng.normal(scale=scale * np.cbrt(mesh.volume / mesh.n_tets), size=(len(free), 3))
    return V, fixed


@pytest.mark.parametrize("name", ["ball", "box", "bar"])
def test_random_interior_perturbations_untangle_with_the_boundary_fixed(name):
    mesh = {"ball": ball_tet_mesh(8), "box": box_tet_mesh(10), "bar": twisted_bar((20, 5, 5))[1]}[name]
    V, fixed = _scrambled(mesh, 1.0)
    before = _inverted(V, mesh)
    assert before > 100  # a hard start: hundreds of inverted tets
    stats = {}
    out = untangle(V, mesh.tets, fixed, reference_vertices=mesh.vertices, stats=stats)
    assert _inverted(out, mesh) == 0 and stats["inverted_after"] == 0
    assert stats["inverted_before"] == before
    assert np.array_equal(out[fixed], V[fixed])  # bit for bit


def test_untangles_the_shared_cactus_and_an_interior_collapsed_to_a_point():
    cactus = read_mesh(data_file("volumetric/cactus/cactusA.mesh"))  # every tet negatively oriented
    V, fixed = _scrambled(cactus, 1.5, seed=3)
    assert _inverted(V, cactus) > 500
    out = untangle(V, cactus.tets, fixed, reference_vertices=cactus.vertices)
    assert _inverted(out, cactus) == 0 and np.array_equal(out[fixed], V[fixed])


def test_interior_collapsed_onto_one_point_inside_a_bent_bar():
    rest, bent = twisted_bar((16, 4, 4), twist=np.pi / 2, bend=np.pi / 3)
    fixed = bent.boundary.vertex_ids
    free = np.setdiff1d(np.arange(bent.n_vertices), fixed)
    V = bent.vertices.copy()
    V[free] = V[free].mean(axis=0) + 1e-4 * np.random.default_rng(1).normal(size=(len(free), 3))
    assert _inverted(V, rest) > 0.3 * rest.n_tets
    out = untangle(V, bent.tets, fixed, reference_vertices=rest.vertices)
    assert _inverted(out, rest) == 0


def test_a_valid_mesh_comes_back_unchanged_and_bad_input_is_refused():
    mesh = ball_tet_mesh(5)
    stats = {}
    out = untangle(mesh.vertices, mesh.tets, mesh.boundary.vertex_ids, stats=stats)
    assert np.array_equal(out, mesh.vertices) and stats["outer_steps"] == 0
    with pytest.raises(VolFMapsError, match="NaN"):
        untangle(np.full_like(mesh.vertices, np.nan), mesh.tets, [])
    with pytest.raises(VolFMapsError, match="fixed vertex ids"):
        untangle(mesh.vertices, mesh.tets, [mesh.n_vertices])
    with pytest.raises(VolFMapsError, match="tets must be"):
        untangle(mesh.vertices, mesh.tets[:, :3], [])


def test_place_volume_slides_the_boundary_where_it_forces_folds():
    """A boundary map with folds in it (noise larger than the tets): holding it would leave folds, so
    the boundary is freed, pulled back towards the given positions, and no tet stays inverted."""
    rest, bent = twisted_bar((16, 4, 4), twist=np.pi / 2)
    ids = rest.boundary.vertex_ids
    rng = np.random.default_rng(2)
    positions = bent.vertices[ids] + rng.normal(scale=0.12, size=(len(ids), 3))
    placed, stats = place_volume(rest, ids, positions)
    assert stats["inverted_before"] > 0
    assert stats["inverted_after"] == 0 and _inverted(placed.vertices, rest) == 0
    noise = np.linalg.norm(positions - bent.vertices[ids], axis=1).mean()  # about 0.19
    assert stats["boundary_shift_mean"] < noise  # stays near the given positions
    # ... and ends nearer the noise-free boundary than the noisy positions it was given
    assert np.linalg.norm(placed.vertices[ids] - bent.vertices[ids], axis=1).mean() < noise


def test_a_map_too_folded_to_untangle_restarts_from_the_rest_shape():
    """A scrambled boundary map and a small budget: the folds do not come out, so the placement starts again from
    the rest shape (no inverted tet) pulled towards the given positions, and the result has no inverted tet."""
    rest, bent = twisted_bar((12, 4, 4), twist=np.pi / 2)
    ids = rest.boundary.vertex_ids
    positions = bent.vertices[ids][np.random.default_rng(0).permutation(len(ids))]
    placed, stats = place_volume(rest, ids, positions, max_evaluations=200)
    assert stats["restarted_from_rest"]["kept"] is True
    assert stats["inverted_after"] == 0 and _inverted(placed.vertices, rest) == 0


def test_a_restart_from_the_rest_shape_is_pulled_onto_the_map():
    """When the budget runs out with folds left, the restart from the rest shape must still move towards the
    given positions: the rest shape has no fold, and the pull used to be skipped for a valid mesh (a FAUST tet pair
    got the unmoved rest shape, 0.77 x cbrt(volume) off; measured here: 0.611 unmoved, 0.468 pulled)."""
    from core.placement import _rest_shape_on

    rest, bent = twisted_bar((16, 4, 4), twist=np.pi / 2)
    ids = rest.boundary.vertex_ids
    positions = bent.vertices[ids] + np.random.default_rng(0).normal(scale=0.25, size=(len(ids), 3))
    placed, stats = place_volume(rest, ids, positions, max_evaluations=50)
    assert stats["restarted_from_rest"]["kept"] is True
    assert stats["inverted_after"] == 0 and _inverted(placed.vertices, rest) == 0
    unmoved = np.linalg.norm(_rest_shape_on(rest, ids, positions)[ids] - positions, axis=1).mean()
    assert stats["boundary_shift_mean"] < 0.85 * unmoved  # measured 0.77 x


def test_relaxing_a_valid_mesh_folds_no_tet():
    """A valid start is relaxed with the barrier itself: every step keeps every tet positive."""
    rest, bent = twisted_bar((12, 4, 4), twist=np.pi / 3)
    ids = rest.boundary.vertex_ids
    stats: dict = {}
    out = untangle(rest.vertices, rest.tets, np.array([], dtype=np.int64), rest.vertices, anchors=ids,
                   anchor_positions=bent.vertices[ids], relax_valid=True, max_evaluations=300, stats=stats)
    assert stats["inverted_before"] == 0 and stats["inverted_after"] == 0 and _inverted(out, rest) == 0
    assert stats["evaluations"] > 0
    with pytest.raises(VolFMapsError, match="start_eps"):
        untangle(rest.vertices, rest.tets, ids, start_eps=0.0)
    assert np.linalg.norm(out[ids] - bent.vertices[ids], axis=1).mean() < np.linalg.norm(
        rest.vertices[ids] - bent.vertices[ids], axis=1).mean()


def test_points_through_an_affine_placement_are_exact():
    rest = box_tet_mesh(4)
    A = np.array([[1.2, 0.3, 0.0], [0.0, 0.9, 0.2], [0.1, 0.0, 1.1]])
    placed = rest.vertices @ A.T + [0.5, -1.0, 2.0]
    rng = np.random.default_rng(0)
    inside = rng.uniform(0.05, 0.95, size=(200, 3))
    assert locate_in_tets(inside, rest)[2].all()
    out = points_through_volume(inside, rest, placed)
    assert np.abs(out - (inside @ A.T + [0.5, -1.0, 2.0])).max() < 1e-9
    # a point outside goes with its nearest boundary point plus its normal offset
    far = np.array([[0.5, 0.5, 1.2]])  # 0.2 above the top face
    top = points_through_volume(far, rest, rest.vertices + [1.0, 0.0, 0.0])
    assert np.allclose(top, far + [1.0, 0.0, 0.0], atol=1e-9)
    with pytest.raises(VolFMapsError, match="finite"):
        points_through_volume(np.array([[np.nan, 0, 0]]), rest, placed)


def test_cactus_identity_places_the_volume_exactly_with_no_fold(cactus):
    """Same tets, ``correspondence="identity"``: the reference's exact CMH transfer at k=250 gets 1.172e-3
    (units of sqrt(boundary area)); measured here 3.0e-4 (default, boundary exact + harmonic interior) and
    1.06e-3 (the paper's Alg. 1 with the exact map at k_final=120, CMH)."""
    A, B = cactus
    scale = np.sqrt(B.oriented().boundary.surface.area)
    for options, bound in ((MatchOptions(correspondence="identity"), 4e-4),
                           (MatchOptions(correspondence="identity", space="volume"), 1.172e-3)):
        r = match(A, B, options)
        error = np.linalg.norm(r.transferred_volume.vertices - r.target_tets.vertices, axis=1).mean() / scale
        assert error <= bound
        assert r.diagnostics["flipped_tets"] == 0
        assert (r.volume_map == np.arange(B.n_vertices)).mean() > 0.9  # tet vertices back to themselves


def test_transfer_points_needs_a_placed_volume():
    class Empty:
        source_tets = None
        transferred_volume = None

    with pytest.raises(VolFMapsError, match="transfer_volume=True"):
        transfer_points(Empty(), np.zeros((1, 3)))
    mesh = box_tet_mesh(2)

    class Result:
        source_tets = mesh
        transferred_volume = TetMesh(mesh.vertices * 2.0, mesh.tets)

    assert np.allclose(transfer_points(Result(), np.array([[0.5, 0.5, 0.5]])), [[1.0, 1.0, 1.0]])


def test_without_a_reference_the_majority_orientation_counts_and_folds_are_undone():
    """No reference: the input's majority orientation is positive (here negative-wound, as the cactus data),
    and the inverted minority is unfolded towards regular tets."""
    mesh = box_tet_mesh(8)
    mirrored = TetMesh(mesh.vertices * [-1.0, 1.0, 1.0], mesh.tets)  # every tet negatively oriented
    V, fixed = _scrambled(mirrored, 0.6, seed=5)
    signs = np.sign(tet_signed_volumes(V, mirrored.tets))
    assert 0 < (signs > 0).sum() < 0.5 * mirrored.n_tets  # a minority of folds against the majority
    stats = {}
    out = untangle(V, mirrored.tets, fixed, stats=stats)
    assert stats["inverted_before"] == int((signs > 0).sum())
    assert stats["inverted_after"] == 0
    assert (tet_signed_volumes(out, mirrored.tets) < 0).all()


def test_locating_points_works_in_any_unit_and_skips_collapsed_tets():
    """An absolute determinant bound dropped every tet of a mesh in small units, and a tet whose two corners
    coincide (its determinant one rounding step from 0) stopped the solve with LAPACK's "Singular matrix"
    (a harmonic placement with untangle=False did that on a FAUST tet pair)."""
    rest = box_tet_mesh(3)
    rng = np.random.default_rng(1)
    inside = rng.uniform(0.05, 0.95, size=(50, 3))
    for scale in (1e-12, 1.0, 1e9):
        tet, weights, found = locate_in_tets(inside * scale, TetMesh(rest.vertices * scale, rest.tets))
        assert found.all()
        corners = rest.vertices[rest.tets[tet]] * scale
        assert np.allclose(np.einsum("ij,ijk->ik", weights, corners), inside * scale, rtol=1e-9, atol=1e-9 * scale)
    # two corners of a tet on one point: the measured case, whose transposed system is exactly singular
    e1, e2 = np.array([0.00269769, -0.00035856, -0.01257191]), np.array([-0.00379878, 0.01407802, -0.01269506])
    vertices = np.vstack([np.zeros(3), e1, e2, e2, [0.02, 0.02, 0.02]])
    tets = np.array([[0, 1, 2, 3], [0, 1, 2, 4]])
    if tet_signed_volumes(vertices, tets)[1] < 0:
        tets[1, :2] = tets[1, 1::-1]
    point = vertices[tets[1]].mean(axis=0)[None]
    tet, weights, found = locate_in_tets(point, TetMesh(vertices, tets), candidates=2)
    assert found.all() and tet[0] == 1 and np.allclose(weights, 0.25)


def test_a_folded_placement_without_untangling_still_gives_a_volume_map():
    """untangle=False keeps the harmonic placement as it is (here some tets fold); the volume map is still read
    off it."""
    bar = twisted_bar((12, 4, 4), twist=2.5)
    source, target = bar[0], bar[1]
    r = match(source, target, MatchOptions(untangle=False, k_final=30, n_eigen=40, k_init=10, multi_start=False))
    assert r.volume_map.shape == (target.n_vertices,)
    assert r.volume_map.min() >= 0 and r.volume_map.max() < source.n_vertices
