"""Functional maps: descriptors, energy gradients, conversions, ZoomOut, the three algorithms."""

import numpy as np
import pytest
from scipy.optimize import check_grad

from core import MatchOptions, TetMesh, TriMesh, VolFMapsError, cmh_basis, eigen_basis, gradients, match, metrics
from core.descriptors import hks, wkm, wks
from core.fmap import FmapEnergyWeights, _energy_and_grad, fmap_energy_terms
from core.gradients import gradient_operator, orientation_operator, orientation_operators
from core.operators import laplacian
from core.pipeline import AUTOMATIC_ORIENTATION_WEIGHT
from core.pointmap import (
    farthest_point_sampling,
    fmap_to_pointmap,
    nearest_neighbors,
    pointmap_to_fmap,
    sample_cell_masses,
)
from core.shapes import ball_tet_mesh, icosphere, twisted_bar
from core.transfer import (
    boundary_fmap,
    connectivity_transfer,
    coordinate_extrapolation,
    transfer_labels,
    transfer_signal,
)


@pytest.fixture(scope="module")
def bar_pair():
    rest, bent = twisted_bar((24, 6, 6), twist=np.pi / 2, bend=np.pi / 3)
    return rest, bent


def test_nearest_neighbors_brute_force_matches_kdtree():
    rng = np.random.default_rng(0)
    pts, q = rng.normal(size=(500, 30)), rng.normal(size=(300, 30))
    ref = np.argmin(((q[:, None] - pts[None]) ** 2).sum(-1), axis=1)
    assert np.array_equal(nearest_neighbors(q, pts, chunk=64), ref)
    assert np.array_equal(nearest_neighbors(q[:, :3], pts[:, :3]),
                          np.argmin(((q[:, None, :3] - pts[None, :, :3]) ** 2).sum(-1), axis=1))


def test_identity_pointmap_round_trip():
    ball = ball_tet_mesh(6)
    b = eigen_basis(ball, 30)
    C = pointmap_to_fmap(np.arange(ball.n_vertices), b.functions, b.functions, b.mass)
    assert np.allclose(C, np.eye(30), atol=1e-10)
    assert np.array_equal(fmap_to_pointmap(C, b.functions, b.functions), np.arange(ball.n_vertices))


def test_descriptors_shapes_and_normalisation():
    b = eigen_basis(icosphere(3), 40)
    for d in (hks(b, 16), wks(b, 16), wkm(b, [0, 5], 20, subsample=5)):
        assert np.isfinite(d).all()
        assert np.allclose(np.einsum("ij,ij->j", d, b.mass @ d), 1.0)
    assert wkm(b, [0, 5], 20, subsample=5).shape == (b.n_vertices, 8)
    with pytest.raises(VolFMapsError, match="landmark"):
        wkm(b, [b.n_vertices])
    # a round sphere: WKS is (nearly) the same at every vertex
    d = wks(b, 16)
    assert d.std(axis=0).max() < 0.1 * np.abs(d).mean()


def test_energy_gradient_is_exact(bar_pair):
    rest, bent = bar_pair
    b1, b2 = eigen_basis(rest, 12), eigen_basis(bent, 12)
    d1, d2 = wks(b1, 5), wks(b2, 5)
    ops = [orientation_operator(m, b.functions, d[:, 0], d[:, 1])
           for m, b, d in ((rest, b1, d1), (bent, b2, d2))]
    terms = fmap_energy_terms(b1, b2, d1, d2, 8, 8, [ops[0]], [ops[1]])
    w = FmapEnergyWeights(0.1, 1.0, 1e-3, 0.5)
    x0 = np.random.default_rng(1).normal(size=64)

    def f(x):
        return _energy_and_grad(x.reshape(8, 8), terms, w)[0]

    def g(x):
        return _energy_and_grad(x.reshape(8, 8), terms, w)[1].ravel()

    assert check_grad(f, g, x0) < 1e-6 * max(1.0, np.linalg.norm(g(x0)))


def test_orientation_operator_flips_sign_under_reflection():
    ball = ball_tet_mesh(5)
    v = ball.vertices * [1.0, 0.8, 0.6]
    v[:, 0] += 0.3 * v[:, 1] ** 2  # no mirror symmetry left in x
    mesh = TetMesh(v, ball.tets)
    mirrored = TetMesh(mesh.vertices * [-1.0, 1.0, 1.0], mesh.tets)
    b = eigen_basis(mesh, 10)
    f1, f2 = mesh.vertices[:, 1] ** 2, mesh.vertices[:, 2]
    O = orientation_operator(mesh, b.functions, f1, f2)
    Om = orientation_operator(mirrored, b.functions, f1, f2)
    assert np.allclose(Om, -O) and np.abs(O).max() > 1e-6
    assert len(gradient_operator(icosphere(1))) == 3


@pytest.mark.parametrize("group_elements", [4_000_000, 1])  # all descriptors in one product, or one each
def test_batched_orientation_operators_equal_the_single_ones(monkeypatch, group_elements):
    monkeypatch.setattr(gradients, "_GROUP_ELEMENTS", group_elements)
    rng = np.random.default_rng(3)
    surface = icosphere(2)
    surface = TriMesh(surface.vertices * [1.0, 0.7, 0.5], surface.faces)
    phi = rng.standard_normal((surface.n_vertices, 30))[:, :12]  # a strided slice, as the pipeline passes
    d = rng.standard_normal((surface.n_vertices, 4))
    single = np.stack([orientation_operator(surface, phi, d[:, j]) for j in range(4)])
    assert np.abs(orientation_operators(surface, phi, d) - single).max() < 1e-12 * np.abs(single).max()
    ball = ball_tet_mesh(4)
    phi = rng.standard_normal((ball.n_vertices, 9))
    d = rng.standard_normal((ball.n_vertices, 4))
    partners = np.array([2, 3, 0, 1])
    single = np.stack([orientation_operator(ball, phi, d[:, j], d[:, partners[j]]) for j in range(4)])
    assert np.abs(orientation_operators(ball, phi, d, partners) - single).max() < 1e-12 * np.abs(single).max()
    assert np.abs(single).max() > 1e-6


def test_orientation_operators_of_a_small_map_are_the_leading_block_of_a_larger_ones():
    """multi_start's candidates share one computation at their largest size (core.pipeline._orientation_ops)."""
    from core.pipeline import _orientation_ops

    surface = icosphere(2)
    surface = TriMesh(surface.vertices * [1.0, 0.7, 0.5], surface.faces)
    lbo = eigen_basis(surface, 40)
    d = np.random.default_rng(4).standard_normal((surface.n_vertices, 5))
    cache: dict = {}
    shared = np.stack(_orientation_ops(surface, lbo, d, 10, 30, cache))
    direct = orientation_operators(surface, lbo.functions[:, :10], d)
    assert shared.shape == (5, 10, 10)
    assert np.abs(shared - direct).max() < 1e-10 * np.abs(direct).max()
    assert len(cache) == 1 and next(iter(cache.values())).shape == (5, 30, 30)
    again = np.stack(_orientation_ops(surface, lbo, d, 20, 30, cache))  # read from the cache
    assert len(cache) == 1 and np.array_equal(again[:, :10, :10], shared)


def test_alg1_and_alg2_on_a_known_deformation(bar_pair):
    rest, bent = bar_pair
    bm, bn = cmh_basis(rest, 60, replace_last=False), cmh_basis(bent, 60, replace_last=False)
    C_nm = bm.functions.T @ (bm.mass @ bn.functions)  # ground truth: the identity correspondence
    R = connectivity_transfer(rest, bent, bm, bn, C_nm)
    scale = np.cbrt(bent.volume)
    assert np.linalg.norm(R.vertices - bent.vertices, axis=1).mean() < 0.02 * scale
    assert metrics.flipped_tets(R, rest) == 0.0
    nb = len(rest.boundary.vertex_ids)
    Cb = boundary_fmap(rest, bent, bm, bn, np.arange(nb))
    assert np.linalg.norm(connectivity_transfer(rest, bent, bm, bn, Cb).vertices - bent.vertices,
                          axis=1).mean() < 0.03 * scale
    X = coordinate_extrapolation(rest, bm, bent.vertices[bent.boundary.vertex_ids])
    assert np.linalg.norm(X.vertices - bent.vertices, axis=1).mean() < 0.03 * scale
    assert metrics.flipped_tets(X, rest) == 0.0


def test_cactus_coordinate_transfer_beats_the_reference(cactus):
    a, b = cactus
    a = TetMesh(a.vertices / np.sqrt(a.boundary.surface.area), a.tets)
    b = TetMesh(b.vertices / np.sqrt(b.boundary.surface.area), b.tets)
    bm, bn = cmh_basis(a, 250, replace_last=False), cmh_basis(b, 250, replace_last=False)
    C = bm.functions.T @ (bm.mass @ bn.functions)
    R = connectivity_transfer(a, b, bm, bn, C)
    d = np.linalg.norm(R.vertices - b.vertices, axis=1)
    assert d.mean() < 1.172e-3  # the reference's coordinate transfer: 1.172e-3, 0 inverted
    assert metrics.flipped_tets(R, a) == 0.0
    X = coordinate_extrapolation(a, bm, b.vertices[b.boundary.vertex_ids])
    dx = np.linalg.norm(X.vertices - b.vertices, axis=1)
    assert dx.mean() < 1.1 * 1.263e-3  # within 10% of the reference's Alg. 2 (1.263e-3)
    assert metrics.flipped_tets(X, a) == 0.0


def test_orientation_term_cures_the_cactus_left_right_flip(cactus):
    """The cactus is left/right symmetric: the automatic paper-default map partly flips (Table 3)."""
    a, b = (m.scaled_to_unit_volume()[0] for m in cactus)
    truth = np.arange(b.n_vertices)  # same tets
    sample = np.arange(0, b.n_vertices, 5)
    cache: dict = {}
    paper = match(a, b, MatchOptions.paper(), cache=cache)
    tuned = match(a, b, MatchOptions.paper(k_init=40, orientation_weight=AUTOMATIC_ORIENTATION_WEIGHT), cache=cache)
    paper_err = metrics.geodesic_error(paper.volume_map, truth, a, sample=sample).mean()
    tuned_err = metrics.geodesic_error(tuned.volume_map, truth, a, sample=sample).mean()
    assert paper_err > 0.1  # measured 0.143, 32% flipped tets
    assert tuned_err < 0.05 and tuned_err < 0.3 * paper_err  # measured 0.026 (0.024 with the term at 0.01)
    assert metrics.flipped_tets(tuned.transferred_volume, a) < 9.72  # the paper's Table 3 ZoomOut average; 5.3%
    assert metrics.coverage(tuned.volume_map, a) > 0.9  # measured 95.4%
    # the mirrored-map check finds the flip without ground truth and retries with those settings
    assert paper.diagnostics["surface_orientation_reversed"] > metrics.MIRRORED_SHARE  # measured 0.35
    retried = match(a, b, MatchOptions.paper(retry_mirrored=True), cache=cache)
    retry = retried.diagnostics["mirrored_retry"]
    assert retry["retried"] and retry["kept"] == "retry" and retry["retry_k_init"] == 40
    assert np.array_equal(retried.volume_map, tuned.volume_map)


def test_signal_and_label_transfer(bar_pair):
    rest, bent = bar_pair
    b1, b2 = eigen_basis(rest, 40), eigen_basis(bent, 40)
    C = pointmap_to_fmap(np.arange(bent.n_vertices), b1.functions, b2.functions, b2.mass)
    f = np.cos(rest.vertices[:, 0])  # smooth along the bar
    g = transfer_signal(f, b1, b2, C)
    assert np.abs(g - f).mean() < 0.02
    labels = (rest.vertices[:, 0] > 2.0).astype(int) + 5
    assert (transfer_labels(labels, np.arange(bent.n_vertices)) == labels).all()
    functional = transfer_labels(labels, None, b1, b2, C)
    assert (functional == labels).mean() > 0.95 and set(np.unique(functional)) == {5, 6}


@pytest.mark.parametrize("basis", ["lbo", "cmh", "orthoprods"])
def test_match_with_landmarks_finds_the_deformation(bar_pair, basis):
    rest, bent = bar_pair
    surf = rest.boundary.surface
    lm = farthest_point_sampling(surf.vertices, 6)
    opts = MatchOptions.paper(correspondence="landmarks", landmarks=np.column_stack([lm, lm]), n_eigen=60,
                        k_final=40, basis=basis, orthoprods_k=10)
    r = match(rest, bent, opts)
    vol_err = metrics.geodesic_error(r.volume_map, np.arange(bent.n_vertices), rest)
    surf_err = metrics.geodesic_error(r.surface_map, np.arange(surf.n_vertices), surf)
    limit = 0.05 if basis == "orthoprods" else 0.02  # 55 functions only, measured 0.038
    assert vol_err.mean() < limit and surf_err.mean() < limit
    if basis == "orthoprods":
        assert r.diagnostics["flipped_fraction"] < 0.05
    else:
        assert r.diagnostics["flipped_tets"] == 0
    assert set(r.diagnostics["timings"]) >= {"eigenbasis", "initial_map", "zoomout", "pointmaps"}


def test_landmarks_on_a_mirror_plane_are_retried_when_the_map_is_mirrored():
    """Three landmarks on a square bar's diagonal plane fit the truth and its mirror image alike; landmark matching has
    no orientation term, so it came out reversed everywhere, and the mirrored retry brings back the exact map."""
    from core.experiments import _unit
    from core.shapes import twisted_bar

    rest, bent = (_unit(m) for m in twisted_bar((16, 4, 4), twist=1.0))
    v = rest.boundary.surface.vertices
    on_plane = [int(v[:, 0].argmin()), int(v[:, 0].argmax()), int(np.argmax(v[:, 1] + v[:, 2] - 0.1 * v[:, 0]))]
    assert np.allclose(v[on_plane, 1], v[on_plane, 2])  # all three on the plane y = z
    lm = np.column_stack([on_plane, on_plane])  # same tets: vertex i <-> vertex i
    cache: dict = {}

    def error(r) -> float:
        return float(np.linalg.norm(rest.vertices[r.volume_map] - rest.vertices, axis=1).mean())

    spectral = dict(correspondence="landmarks", landmarks=lm, registered_start=False)  # the landmarks' own map
    kept = match(rest, bent, MatchOptions(retry_mirrored=False, **spectral), cache=cache)
    assert kept.diagnostics["surface_orientation_reversed"] > 0.9 and error(kept) > 0.3  # measured 1.0, 0.36
    retried = match(rest, bent, MatchOptions(**spectral), cache=cache)
    assert retried.diagnostics["mirrored_retry"]["kept"] == "retry"
    assert retried.diagnostics["surface_orientation_reversed"] < 0.05
    assert error(retried) < 0.01  # measured 0
    assert retried.diagnostics["flipped_tets"] == 0
    # the shapes lie alike: the registration guided by the same landmarks is compared, kept, and exact by itself
    guided = match(rest, bent, MatchOptions(correspondence="landmarks", landmarks=lm, retry_mirrored=False),
                   cache=cache)
    assert guided.diagnostics["initial_map_kept"] == "registered" and error(guided) < 0.01


def test_surface_pipeline_on_a_split_surface_with_loose_and_degenerate_parts(bar_pair):
    """Users' meshes are split at seams and carry junk; the surface pipeline cleans a copy."""
    from core import TriMesh
    from core.pipeline import surface_domain

    rest, bent = (m.boundary.surface for m in bar_pair)
    assert surface_domain(rest)[1] is None  # a clean surface is used as it is
    split = bent.vertices[bent.faces].reshape(-1, 3)  # every face with its own three vertices
    faces = np.arange(len(split)).reshape(-1, 3)
    messy = TriMesh(np.vstack([split, [[50.0, 0, 0]]]),  # plus a loose vertex and a degenerate face
                    np.vstack([faces, [[0, 0, 1]]]))
    truth = np.append(bent.faces.ravel(), bent.faces[0, 0])  # the bent vertex each messy vertex copies
    domain, embedding = surface_domain(messy)
    assert domain.n_vertices == bent.n_vertices and domain.n_faces == bent.n_faces
    assert np.allclose(embedding.interpolate(domain.vertices)[:-1], split)
    lm = farthest_point_sampling(rest.vertices, 6)
    first_copy = np.unique(bent.faces.ravel(), return_index=True)[1]
    opts = dict(space="surface", correspondence="landmarks", n_eigen=60, k_final=40)
    clean = match(rest, bent, MatchOptions.paper(landmarks=np.column_stack([lm, lm]), **opts))
    r = match(rest, messy, MatchOptions.paper(landmarks=np.column_stack([lm, first_copy[lm]]), **opts))
    assert r.surface_map.shape == (messy.n_vertices,)
    err = metrics.geodesic_error(r.surface_map[:-1], truth[:-1], rest)
    clean_err = metrics.geodesic_error(clean.surface_map, np.arange(bent.n_vertices), rest)
    assert err.mean() < 0.025 and err.mean() < 1.2 * clean_err.mean()  # measured 0.0186 and 0.0188
    cmh = match(rest, messy, MatchOptions.paper(landmarks=np.column_stack([lm, first_copy[lm]]), basis="cmh", **opts))
    assert metrics.geodesic_error(cmh.surface_map[:-1], truth[:-1], rest).mean() < 0.025
    assert np.isfinite(cmh.diagnostics["fmap_orthogonality"])
    with pytest.raises(VolFMapsError, match="same vertex numbering"):
        match(rest, messy, MatchOptions.paper(space="surface", correspondence="identity", n_eigen=60, k_final=40))


def test_match_identity_fast_zoomout_and_determinism(bar_pair):
    rest, bent = bar_pair
    opts = MatchOptions.paper(correspondence="identity", n_eigen=60, k_final=40, zoomout="fast", fast_samples=300,
                        retry_mirrored=True)  # only estimated maps are retried
    r1, r2 = match(rest, bent, opts), match(rest, bent, opts)
    assert "mirrored_retry" not in r1.diagnostics
    on_boundary = match(rest, bent,
                        MatchOptions.paper(space="surface", correspondence="identity", n_eigen=40, k_final=30))
    assert on_boundary.volume_map is None and on_boundary.transferred_volume is None  # tet inputs, surface LBO
    boundary = rest.boundary.surface
    boundary_err = metrics.geodesic_error(on_boundary.surface_map, np.arange(boundary.n_vertices), boundary)
    assert boundary_err.mean() < 0.02  # measured 0.006
    assert np.array_equal(r1.surface_map, r2.surface_map) and np.array_equal(r1.C, r2.C)
    err = metrics.geodesic_error(r1.volume_map, np.arange(bent.n_vertices), rest)
    assert err.mean() < 0.02
    assert metrics.coverage(r1.volume_map, rest) > 0.8
    assert 0.8 < metrics.continuity(r1.volume_map, rest, bent) < 1.5
    identity = np.arange(bent.n_vertices)
    assert metrics.dirichlet_energy(identity, bent, bent) == pytest.approx(1.0, abs=1e-12)
    assert metrics.dirichlet_energy(r1.volume_map, rest, bent) < 1.2
    scrambled = identity.copy()
    picked = np.random.default_rng(0).choice(bent.n_vertices, bent.n_vertices // 10, replace=False)
    scrambled[picked] = np.roll(picked, 1)
    assert metrics.dirichlet_energy(scrambled, rest, bent) > 2.0


def test_match_on_surfaces_through_tetrahedralisation():
    pytest.importorskip("scipy")
    src = icosphere(3)
    tgt = icosphere(3)
    tgt = type(tgt)(tgt.vertices * [1.3, 1.0, 0.8], tgt.faces)
    r = match(src, tgt, MatchOptions.paper(correspondence="identity", n_eigen=40, k_final=30, preset="draft"))
    assert r.surface_map.shape == (tgt.n_vertices,)
    assert r.source_embedding is not None and r.transferred_volume.n_tets == r.source_tets.n_tets
    err = metrics.euclidean_error(r.surface_map, np.arange(tgt.n_vertices), src.vertices)
    assert err.mean() < 0.15


@pytest.mark.parametrize(
    "opts, match_text",
    [
        (dict(correspondence="magic"), "correspondence"),
        (dict(k_final=300), "larger than the basis"),
        (dict(k_init=50, k_final=40), "k_init"),
        (dict(correspondence="landmarks"), "needs options.landmarks"),
        (dict(correspondence="landmarks", landmarks=[[0, 1, 2]]), r"\(m, 2\)"),
        (dict(correspondence="landmarks", landmarks=[[0, 10**6]]), "landmark column 1"),
        (dict(preset="ultra"), "preset"),
        (dict(edge_length_fac=0.0), "edge_length_fac"),
        (dict(edge_length_fac=0.001), "cannot be interrupted"),
        (dict(edge_length_fac="fine"), "edge_length_fac"),
    ],
)
def test_bad_options_are_rejected(bar_pair, opts, match_text):
    rest, bent = bar_pair
    with pytest.raises(VolFMapsError, match=match_text):
        match(rest, bent, MatchOptions.paper(**{"n_eigen": 60, "k_final": 40, **opts}))


def test_shape_mismatches_are_rejected(bar_pair):
    rest, bent = bar_pair
    two = TetMesh(np.vstack([bent.vertices, bent.vertices + 10]),
                  np.vstack([bent.tets, bent.tets + bent.n_vertices]))
    with pytest.raises(VolFMapsError, match="connected components"):
        match(rest, two, MatchOptions.paper(n_eigen=60, k_final=40))
    with pytest.raises(VolFMapsError, match="same vertex numbering"):
        match(rest, ball_tet_mesh(6), MatchOptions.paper(correspondence="identity", n_eigen=60, k_final=40))
    with pytest.raises(VolFMapsError, match="two surfaces or two tet meshes"):
        match(rest, rest.boundary.surface)


def test_cancel_stops_match_at_the_next_check(bar_pair):
    """Cancelling is honoured at the next progress report: no further stage runs (no timing involved)."""
    from core import Cancelled

    rest, bent = bar_pair
    calls = []
    with pytest.raises(Cancelled):
        match(rest, bent, MatchOptions.paper(n_eigen=60, k_final=40), progress=lambda f, m: calls.append(f),
              cancel=lambda: len(calls) > 3)
    assert len(calls) == 4  # the report that saw the flag set was the last one
    assert max(calls) < 0.9  # stopped well before the point maps


def test_cache_reuses_bases_and_gives_the_same_result(bar_pair):
    rest, bent = bar_pair
    cache = {}
    opts = MatchOptions.paper(correspondence="identity", n_eigen=60, k_final=40)
    first = match(rest, bent, opts, cache=cache)
    second = match(rest, bent, opts, cache=cache)
    assert first.diagnostics["cache_hits"] == [] and second.diagnostics["cache_hits"] == ["eigenbasis"] * 2
    assert np.array_equal(first.surface_map, second.surface_map)
    assert second.diagnostics["timings"]["eigenbasis"] < first.diagnostics["timings"]["eigenbasis"]
    assert first.extrapolated_volume.n_tets == rest.n_tets
    assert first.source_surface_map.shape == (rest.boundary.surface.n_vertices,)


def test_farthest_point_samples_cover_and_cell_masses_sum_to_the_total(bar_pair):
    rest, _ = bar_pair
    samples = farthest_point_sampling(rest.vertices, 200)
    assert len(np.unique(samples)) == 200
    # every vertex lies within the covering radius of the sample set, which halves from 50 to 200
    from scipy.spatial import cKDTree

    radius = {n: cKDTree(rest.vertices[samples[:n]]).query(rest.vertices)[0].max() for n in (50, 200)}
    assert radius[200] < 0.65 * radius[50]
    _, mass = laplacian(rest)
    cells = sample_cell_masses(rest.vertices, samples, mass)
    assert cells.sum() == pytest.approx(rest.volume, rel=1e-12)
    assert cells.min() > 0


def test_fast_zoomout_is_as_accurate_as_full_zoomout(bar_pair):
    """Samples matched against the full source and weighted by cell masses: no quantisation bias."""
    rest, bent = bar_pair
    base = dict(correspondence="identity", n_eigen=60, k_final=40, transfer_volume=False)
    full = match(rest, bent, MatchOptions.paper(**base))
    fast = match(rest, bent, MatchOptions.paper(**base, zoomout="fast", fast_samples=400))
    gt = np.arange(bent.n_vertices)
    err_full = metrics.geodesic_error(full.volume_map, gt, rest).mean()
    err_fast = metrics.geodesic_error(fast.volume_map, gt, rest).mean()
    assert err_fast <= 1.10 * err_full, (err_fast, err_full)


def test_the_drafted_zoomouts_nested_fits_equal_lstsq_and_fall_back_on_dependent_columns():
    """Fits against the first k columns of one matrix from one QR (fast ZoomOut's least squares) give lstsq's
    solution for every k; dependent leading columns go through lstsq, which handles them."""
    from core.pointmap import NestedLeastSquares

    rng = np.random.default_rng(3)
    A, B = rng.normal(size=(300, 40)), rng.normal(size=(300, 40))
    fit = NestedLeastSquares(A)
    assert fit.full_rank
    for k in (1, 7, 40):
        assert np.allclose(fit(k, B[:, :k]), np.linalg.lstsq(A[:, :k], B[:, :k], rcond=None)[0], atol=1e-12)
    A[:, 5] = A[:, 2]
    fit = NestedLeastSquares(A)
    assert not fit.full_rank
    assert np.allclose(fit(9, B[:, :9]), np.linalg.lstsq(A[:, :9], B[:, :9], rcond=None)[0])


def test_disk_cache_makes_surface_matches_repeatable(tmp_path):
    """fTetWild varies run to run; a kept tetrahedralisation makes match() repeatable."""
    from core import DiskCache

    src = icosphere(2)
    tgt = type(src)(src.vertices * [1.2, 1.0, 0.9], src.faces)
    opts = MatchOptions.paper(correspondence="identity", n_eigen=20, k_init=10, k_final=15, preset="draft")
    first = match(src, tgt, opts, cache=DiskCache(tmp_path / "cache"))
    again = match(src, tgt, opts, cache=DiskCache(tmp_path / "cache"))  # a new object: read from disk
    assert set(again.diagnostics["cache_hits"]) == {"tetrahedralize", "eigenbasis"}
    assert np.array_equal(first.surface_map, again.surface_map)
    assert np.array_equal(first.source_tets.tets, again.source_tets.tets)
    assert len(DiskCache(tmp_path / "cache")) == 4


def test_edge_length_override_refines_the_tet_mesh_and_keys_the_cache():
    src = icosphere(2)
    tgt = type(src)(src.vertices * [1.2, 1.0, 0.9], src.faces)
    cache: dict = {}
    sizes = {}
    for fac in (None, 0.025):
        opts = MatchOptions.paper(correspondence="identity", n_eigen=20, k_init=10, k_final=15, preset="draft",
                            edge_length_fac=fac, transfer_volume=False)
        r = match(src, tgt, opts, cache=cache)
        sizes[fac] = r.diagnostics["sizes"]["source_tet_vertices"]
        assert "tetrahedralize" not in r.diagnostics["cache_hits"]  # a new resolution is a new entry
    # draft's edge length is 0.05 of the diagonal: 389 tet vertices, 0.025 about 9,200. fTetWild may end its
    # passes early (its issue #72; one CI run gave 502), so up to two more runs, each with a fresh cache
    refined = [sizes[0.025]]
    while refined[-1] <= 2 * sizes[None] and len(refined) < 3:
        r = match(src, tgt, opts, cache={})
        refined.append(r.diagnostics["sizes"]["source_tet_vertices"])
    assert refined[-1] > 2 * sizes[None], refined


def test_deform_with_surface_reproduces_an_affine_map_exactly():
    """Linear elements reproduce linear functions: the harmonic interior of an affine boundary map is affine."""
    from core.shapes import deform_with_surface

    ball = ball_tet_mesh(5)
    surface = ball.boundary.surface
    A = np.array([[2.0, 0.3, 0.0], [0.0, 1.0, -0.2], [0.1, 0.0, 0.7]])
    moved = deform_with_surface(ball, surface, surface.vertices @ A.T + [1.0, 2.0, 3.0])
    np.testing.assert_allclose(moved.vertices, ball.vertices @ A.T + [1.0, 2.0, 3.0], atol=1e-9)
    assert np.array_equal(moved.tets, ball.tets)
    with pytest.raises(VolFMapsError, match="deformed_vertices"):
        deform_with_surface(ball, surface, surface.vertices[:-1])


def test_disk_cache_survives_truncated_corrupted_and_foreign_entries(tmp_path):
    """A Blender killed mid-write, a flipped bit, a file from elsewhere: detected, recomputed, no crash."""
    from core import DiskCache
    from core.cache import _BAD

    src = icosphere(2)
    tgt = type(src)(src.vertices * [1.2, 1.0, 0.9], src.faces)
    opts = MatchOptions.paper(correspondence="identity", n_eigen=20, k_init=10, k_final=15, preset="draft")
    folder = tmp_path / "cache"
    first = match(src, tgt, opts, cache=DiskCache(folder))
    entries = sorted(folder.glob("*.pkl"))
    assert len(entries) == 4
    entries[0].write_bytes(entries[0].read_bytes()[:100])  # truncated
    blob = bytearray(entries[1].read_bytes())
    blob[len(blob) // 2] ^= 0xFF  # one flipped byte
    entries[1].write_bytes(bytes(blob))
    entries[2].write_bytes(entries[3].read_bytes())  # another key's (valid) entry under this name
    (folder / "leftover.tmp").write_bytes(b"half")  # a write that never finished
    again = match(src, tgt, opts, cache=DiskCache(folder))
    # at most the intact entry was reused (none when it was the eigenbasis of a damaged tet mesh's entry)
    assert len(again.diagnostics["cache_hits"]) <= 1
    assert again.surface_map.shape == first.surface_map.shape
    # what the second run needed was rewritten: a third run reuses all four entries
    third = match(src, tgt, opts, cache=DiskCache(folder))
    assert sorted(third.diagnostics["cache_hits"]) == ["eigenbasis", "eigenbasis", "tetrahedralize", "tetrahedralize"]
    assert np.array_equal(third.surface_map, again.surface_map)
    assert DiskCache._decode(b"not a cache entry", None) is _BAD


def test_a_triangle_soup_is_refused_clearly():
    """100 separate triangles: every eigenvalue is zero, so there is no spectrum to describe (this escaped as a
    NumPy ValueError from the WKS)."""
    import core

    rng = np.random.default_rng(3)
    corners = rng.normal(size=(100, 3))[:, None, :] + 0.1 * rng.normal(size=(100, 3, 3))
    soup = core.TriMesh(corners.reshape(-1, 3), np.arange(300).reshape(100, 3))
    with pytest.raises(core.VolFMapsError, match="eigenvalues are zero"):
        core.match(soup, soup, core.MatchOptions(n_eigen=40, k_final=30, transfer_volume=False))


def test_two_processes_sharing_a_disk_cache_compute_an_entry_once(tmp_path):
    """Two Blender instances on one cache folder: the second waits for the first's lock and reuses its entry."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    script = (
        "import sys, time, pathlib\n"
        "from core import DiskCache\n"
        "from core.pipeline import _cached\n"
        "cache, marks = DiskCache(sys.argv[1]), pathlib.Path(sys.argv[2])\n"
        "def compute():\n"
        "    with open(marks, 'a') as fh: fh.write('computed\\n')\n"
        "    time.sleep(2.0)\n"
        "    return list(range(5))\n"
        "hits = []\n"
        "print(_cached(cache, ('slow', 1), hits, compute), hits)\n"
    )
    marks = tmp_path / "marks.txt"
    procs = [subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "c"), str(marks)], cwd=root,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1] for o in outs]
    assert marks.read_text().count("computed") == 1
    assert sorted(o[0].strip() for o in outs) == ["[0, 1, 2, 3, 4] ['slow']", "[0, 1, 2, 3, 4] []"]


def test_two_threads_sharing_a_dict_cache_compute_an_entry_once():
    """The background tetrahedralisation and the volume start ask for the same tets at once: one computes them."""
    import threading
    import time

    from core.pipeline import _cached

    cache: dict = {}
    computed: list = []
    values: list = [None, None]
    hits: list = [[], []]

    def compute():
        computed.append(1)
        time.sleep(0.5)
        return [1, 2, 3]

    def ask(i: int) -> None:
        values[i] = _cached(cache, ("slow", 1), hits[i], compute)

    first = threading.Thread(target=ask, args=(0,))
    first.start()
    time.sleep(0.1)
    ask(1)
    first.join()
    assert len(computed) == 1
    assert values[0] is values[1]
    assert hits == [[], ["slow"]]


def test_waiting_for_a_cache_lock_honours_cancel(tmp_path):
    from core import Cancelled, DiskCache

    cache = DiskCache(tmp_path)
    with cache.computing("key") as held:
        assert held

        def cancelled():
            raise Cancelled("stop")

        with pytest.raises(Cancelled):  # a second handle on the same lock file waits, and the check stops it
            with DiskCache(tmp_path).computing("key", timeout=30, check=cancelled):
                pass
    with cache.computing("key", timeout=1) as held_again:  # released on exit
        assert held_again
