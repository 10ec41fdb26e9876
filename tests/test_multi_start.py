"""Automatic matching of non-isometric pairs: several initial maps, the most self-consistent one kept.

The pairs are procedural creatures (``core.shapes.creature``) meshed differently, with their legs lengthened
or their body widened; the truth is the sphere direction both were built from. Errors are geodesic on the
source / sqrt(area), measured in docs/matching.md (same on Python 3.11 + NumPy 1 and 3.13 + NumPy 2).
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from core import MatchOptions, TetMesh, TriMesh, VolFMapsError, match, metrics
from core.pipeline import MULTI_START_SIZES, REGISTRATION_SCORE_TIE
from core.pointmap import farthest_point_sampling
from core.shapes import creature, fibonacci_sphere


@pytest.fixture(scope="module")
def source():
    return creature(2500)


def _target(source, **changes):
    surface, directions = creature(3000, **changes)
    truth = cKDTree(source[1]).query(directions)[1]
    return surface, truth


def _error(result, source, truth) -> float:
    return float(metrics.geodesic_error(result.surface_map, truth, source[0]).mean())


def test_fibonacci_sphere_is_a_closed_outward_sphere():
    sphere = fibonacci_sphere(1000)
    assert sphere.n_vertices == 1000 and len(sphere.faces) == 2 * 1000 - 4
    assert sphere.n_components() == 1
    a, b, c = (sphere.vertices[sphere.faces[:, i]] for i in range(3))
    signed_volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    assert signed_volume == pytest.approx(4 / 3 * np.pi, rel=0.01)


def test_the_kept_initial_map_is_the_most_self_consistent_and_fixes_a_widened_body(source):
    """Body 1.6 x as wide: measured 0.0097 (kept the registered start, the source deformed onto the target where it
    lies; 0.0225 with the spatial start before it, 0.0284 from the 10 x 10 one without either); a 40 x 40 start
    with the mirrored retry, 0.053."""
    target, truth = _target(source, torso_width=1.6)
    cache: dict = {}
    best = match(source[0], target, MatchOptions(transfer_volume=False), cache=cache)
    selection = best.diagnostics["initial_map_selection"]
    assert sorted(int(k) for k in selection if k.isdigit()) == sorted(MULTI_START_SIZES)
    assert "20 spatial" in selection and "registered" in selection and len(selection) == len(MULTI_START_SIZES) + 2
    unmirrored = {k: v["score"] for k, v in selection.items() if v["orientation_reversed"] <= metrics.MIRRORED_SHARE}
    # meshed differently, the registration does not reproduce the target vertex for vertex; it scores within the tie
    # of the best (1.08 x) and a smooth deformation explains its map best, so it is kept
    assert best.diagnostics["initial_map_kept"] == "registered"
    assert unmirrored["registered"] <= REGISTRATION_SCORE_TIE * min(unmirrored.values())
    residuals = {k: selection[k]["deformation_residual"] for k in unmirrored}
    assert residuals["registered"] == min(residuals.values())
    timings = best.diagnostics["timings"]  # the wall time of all candidates encloses the kept one's stages
    assert timings["all_candidates"] >= timings["eigenbasis"] + timings["initial_map"] + timings["zoomout"]
    single = match(source[0], target, MatchOptions(transfer_volume=False, multi_start=False), cache=cache)
    assert _error(best, source, truth) < 0.04
    assert _error(single, source, truth) > 1.4 * _error(best, source, truth)


def test_eight_landmarks_fix_a_pair_the_automatic_match_gets_wrong(source):
    """Legs 2.0 x as long: automatic from the descriptors measured 0.162 (0.190 with the orientation term 0.01),
    8 landmarks 0.058 from their own map. (The spatial and registered starts, on by default, read where the shapes
    lie: the procedural pair shares one frame, so they are off to stand for shapes placed differently.) The two
    shapes lie alike, so the registration guided by the same landmarks is compared and kept: 0.019."""
    target, truth = _target(source, limb_length=2.0)
    cache: dict = {}
    auto = match(source[0], target, MatchOptions(transfer_volume=False, spatial_start=False, registered_start=False),
                 cache=cache)
    clicked = farthest_point_sampling(target.vertices, 8)
    landmarks = np.column_stack([truth[clicked], clicked])
    alone = match(source[0], target, MatchOptions(transfer_volume=False, correspondence="landmarks",
                                                  landmarks=landmarks, registered_start=False), cache=cache)
    fixed = match(source[0], target, MatchOptions(transfer_volume=False, correspondence="landmarks",
                                                  landmarks=landmarks), cache=cache)
    assert _error(alone, source, truth) < 0.075
    assert _error(auto, source, truth) > 2 * _error(alone, source, truth)
    assert fixed.diagnostics["initial_map_kept"] == "registered"
    assert _error(fixed, source, truth) < 0.03
    assert _error(alone, source, truth) > 2 * _error(fixed, source, truth)


def test_spatial_nearest_undoes_a_shift_and_a_scale():
    from core.pipeline import spatial_nearest

    points = np.random.default_rng(3).normal(size=(200, 3))
    order = np.random.default_rng(4).permutation(200)
    moved = 2.5 * points[order] + [10.0, -3.0, 1.0]
    np.testing.assert_array_equal(spatial_nearest(points, moved), order)


def test_the_spatial_start_matches_a_symmetric_bar_the_right_way_round():
    """A bar twisted and bent (same tets, truth the identity) is as symmetric as a bar: the 10 x 10 descriptor start
    comes out end to end (1.44 x cbrt(volume)), the spatial start the right way round (0.20). Which of the two the
    default keeps is a near-tie of the rule (a symmetry scores alike): the spatial one on Python 3.13 + NumPy 2, the
    end-to-end one on 3.11 + NumPy 1 (docs/matching.md). So the candidates are tested here, and that the default
    ranks the spatial one."""
    from core.experiments import _unit
    from core.shapes import twisted_bar

    rest, bent = (_unit(m) for m in twisted_bar((16, 4, 4), twist=np.pi / 2, bend=np.pi / 3))

    def error(r) -> float:
        return float(np.linalg.norm(rest.vertices[r.volume_map] - rest.vertices, axis=1).mean())

    cache: dict = {}
    one = dict(k_init=20, multi_start=False, retry_mirrored=False)
    spatial = match(rest, bent, MatchOptions(initial_map="spatial", **one), cache=cache)
    descriptors = match(rest, bent, MatchOptions(k_init=10, multi_start=False, retry_mirrored=False), cache=cache)
    assert error(spatial) < 0.35 < 1.0 < error(descriptors)
    assert spatial.diagnostics["flipped_tets"] == 0
    default = match(rest, bent, cache=cache)
    assert "20 spatial" in default.diagnostics["initial_map_selection"]
    assert "20 spatial" not in match(rest, bent, MatchOptions(spatial_start=False), cache=cache).diagnostics[
        "initial_map_selection"]
    with pytest.raises(VolFMapsError, match="initial_map"):
        match(rest, bent, MatchOptions(initial_map="bogus"))


def test_the_volume_start_matches_a_twisted_bent_bar_exactly():
    """The demo's bar (24 x 6 x 6 cells, twisted 90 degrees, bent 60 degrees; same tets, truth the identity): every
    surface start is off (the spatial one, the best of them, 0.18-0.25 x cbrt(volume) after the rounds); the volume
    start is exact, its Laplacian commutativity the lowest, and the default keeps it (docs/matching.md)."""
    from core.experiments import _unit
    from core.pipeline import selection_score
    from core.shapes import twisted_bar

    rest, bent = (_unit(m) for m in twisted_bar((24, 6, 6), twist=np.pi / 2, bend=np.pi / 3))

    def error(r) -> float:
        return float(np.linalg.norm(rest.vertices[r.volume_map] - rest.vertices, axis=1).mean())

    cache: dict = {}
    default = match(rest, bent, cache=cache)
    selection = default.diagnostics["initial_map_selection"]
    assert "20 volume" in selection
    best = min(selection, key=lambda k: selection[k]["score"])
    assert best == "20 volume"
    assert selection["20 volume"]["laplacian_commutativity"] < 0.8 * min(
        v["laplacian_commutativity"] for k, v in selection.items() if k != "20 volume")
    assert error(default) < 0.01
    assert default.diagnostics["flipped_tets"] == 0
    assert selection_score(default) > 0  # the cycle-distance floor: an exactly one-to-one map does not score 0
    assert "draft_ranking" not in default.diagnostics  # 650 boundary vertices: ranked on full maps (DRAFT_MIN_SHARE)
    without = match(rest, bent, MatchOptions(volume_start=False), cache=cache)
    assert "20 volume" not in without.diagnostics["initial_map_selection"]
    assert error(without) > 0.1


def test_the_volume_start_is_the_volumetric_maps_surface_map():
    """``initial_map="volume"`` fits the volumetric map's surface map (Alg. 3) in the surface basis at the final
    size, so the surface map it gives is that one (on tet meshes, exactly, and on surfaces, which it tetrahedralises,
    up to neighbours: the two runs share the cache, so the same tets)."""
    from core.experiments import _unit
    from core.shapes import icosphere, twisted_bar

    sphere = icosphere(3)
    blob = TriMesh(sphere.vertices * [1.3, 1.0, 0.8], sphere.faces)
    bumped = TriMesh(blob.vertices * (1 + 0.1 * np.sin(3 * blob.vertices[:, [0]])), blob.faces)
    pairs = [tuple(_unit(m) for m in twisted_bar((12, 6, 3), twist=0.5, bend=1.0)), (blob, bumped)]
    for source, target in pairs:
        cache: dict = {}
        one = dict(k_init=20, multi_start=False, retry_mirrored=False, bijective_iterations=0, transfer_volume=False)
        volume = match(source, target, MatchOptions(space="volume", **one), cache=cache)
        started = match(source, target, MatchOptions(initial_map="volume", **one), cache=cache)
        assert started.diagnostics["sizes"]["k_init"] == started.diagnostics["sizes"]["k_final"]
        on = volume.source_surface.vertices
        apart = np.linalg.norm(on[started.surface_map] - on[volume.surface_map], axis=1).mean()
        assert apart < 0.03 * metrics.normalization(volume.source_surface)  # measured 0 (bar), 0.013 (blobs)
        if isinstance(source, TetMesh):  # the blobs' maps are neighbours: 69-74% the same vertex across fTetWild runs
            assert np.array_equal(started.surface_map, volume.surface_map)


def test_the_volume_start_on_surfaces_tetrahedralises_each_shape_once(monkeypatch):
    """On surfaces, ``initial_map="volume"`` needs the tets the background tetrahedralisation is making: it waits
    for them (one fTetWild run per shape), and the placed volume is made of the same tets."""
    import threading

    from core import pipeline
    from core.shapes import icosphere

    sphere = icosphere(3)
    blob = TriMesh(sphere.vertices * [1.3, 1.0, 0.8], sphere.faces)
    bumped = TriMesh(blob.vertices * (1 + 0.1 * np.sin(3 * blob.vertices[:, [0]])), blob.faces)
    runs: list = []
    guard = threading.Lock()
    real = pipeline.tetrahedralize

    def counted(surface, *args, **kwargs):
        with guard:
            runs.append(surface.n_vertices)
        return real(surface, *args, **kwargs)

    monkeypatch.setattr(pipeline, "tetrahedralize", counted)
    r = match(blob, bumped, MatchOptions(initial_map="volume", k_init=20, multi_start=False, retry_mirrored=False,
                                         bijective_iterations=0))
    assert len(runs) == 2  # 4 before the start waited for the background's tets
    assert r.transferred_volume.n_vertices == r.source_tets.n_vertices
    assert r.diagnostics["flipped_tets"] == 0


def test_a_target_in_other_units_gets_the_same_map(source):
    """The target 100 x larger and moved (centimetres against metres): the spectral terms compare the shapes at one
    size, so the map is the one of the target as it was. Measured: 0.0205 both ways, every vertex the same map;
    0.39 before the target's basis was brought to the source's area. The candidates that read where the shapes lie
    are off, so that every estimate here is spectral."""
    target, truth = _target(source, limb_length=1.3)
    options = MatchOptions(transfer_volume=False, registered_start=False, spatial_start=False)
    as_is = match(source[0], target, options)
    other_units = match(source[0], TriMesh(target.vertices * 100.0 + [3.0, -2.0, 40.0], target.faces), options)
    assert _error(as_is, source, truth) < 0.03
    assert (other_units.surface_map == as_is.surface_map).mean() > 0.99
    assert _error(other_units, source, truth) < 1.05 * _error(as_is, source, truth)


def test_a_tet_pair_in_other_units_gets_the_same_volume_map():
    """The paper's volume pipeline (6 landmarks) on a bent bar whose target is 0.01 x as large: the same volume map."""
    from core.shapes import twisted_bar

    rest, bent = twisted_bar((12, 3, 3), twist=0.5, bend=np.pi / 3)
    ids = farthest_point_sampling(rest.boundary.surface.vertices, 6)  # one tet mesh: the truth is the identity
    options = MatchOptions.paper(transfer_volume=False, n_eigen=40, k_final=30, correspondence="landmarks",
                                 landmarks=np.column_stack([ids, ids]))
    as_is = match(rest, bent, options)
    other_units = match(rest, TetMesh(bent.vertices * 0.01, bent.tets), options)
    error = np.linalg.norm(rest.vertices[as_is.volume_map] - rest.vertices, axis=1).mean()
    assert error < 0.05 * np.cbrt(rest.volume)
    assert (other_units.volume_map == as_is.volume_map).mean() > 0.99


def test_candidates_are_ranked_on_drafts_and_the_kept_one_is_polished_at_full_resolution(source, monkeypatch):
    """Each candidate is ranked after a ZoomOut on DRAFT_SAMPLES target samples; the kept draft's map then takes one
    ZoomOut step on all vertices at the final size. On a creature with legs 1.3 x longer the same candidate is kept as
    when every candidate is refined fully (15), from the same initial map, and the map is as accurate
    (docs/matching.md, sessions 32 and 38)."""
    import core.pipeline

    target, truth = _target(source, limb_length=1.3)
    cache: dict = {}
    drafted = match(source[0], target, MatchOptions(transfer_volume=False), cache=cache)
    monkeypatch.setattr(core.pipeline, "DRAFT_SAMPLES", 0)
    full = match(source[0], target, MatchOptions(transfer_volume=False), cache=cache)
    assert drafted.diagnostics["draft_ranking"]["samples"] == 1500
    assert drafted.diagnostics["draft_ranking"]["polished"] is True
    assert drafted.diagnostics["options"]["zoomout"] == "full" and "draft_ranking" not in full.diagnostics
    assert drafted.diagnostics["initial_map_kept"] == full.diagnostics["initial_map_kept"] == "15"
    assert drafted.diagnostics["sizes"]["k_init"] == 15 and drafted.C.shape == full.C.shape
    np.testing.assert_allclose(drafted.C_init, full.C_init, atol=1e-10)
    assert not np.array_equal(drafted.surface_map, full.surface_map)  # polished, not refined again from C_init
    assert _error(drafted, source, truth) < 1.1 * _error(full, source, truth)  # 0.0208 against 0.0209
    assert _error(drafted, source, truth) < 0.025


def test_candidates_refined_side_by_side_give_the_map_refined_one_after_another(source, monkeypatch):
    """Beside the background tetrahedralisation the candidates are refined two at a time, each on one BLAS thread:
    the kept candidate, every score and the map are those of refining them one after another, bit for bit."""
    import core.pipeline

    target, _ = _target(source, limb_length=1.3)
    options = MatchOptions(preset="draft")
    results = {}
    for threads in (1, 2):
        monkeypatch.setattr(core.pipeline, "_side_by_side", lambda threads=threads: threads)
        results[threads] = match(source[0], target, options, cache={})
    one, two = results[1], results[2]
    assert len(one.diagnostics["initial_map_selection"]) >= 5
    assert one.diagnostics["initial_map_selection"] == two.diagnostics["initial_map_selection"]
    assert one.diagnostics["initial_map_kept"] == two.diagnostics["initial_map_kept"]
    np.testing.assert_array_equal(one.surface_map, two.surface_map)
    np.testing.assert_array_equal(one.C, two.C)


def test_side_by_side_results_keep_the_order_and_raise_the_first_error():
    from core.pipeline import _side_by_side_results

    seen = []

    def task(i):
        def run():
            seen.append(i)
            if i == 3:
                raise ValueError("three")
            return i * i
        return run

    assert _side_by_side_results([task(i) for i in range(3)], [False, True, False], 2) == [0, 1, 4]
    assert sorted(seen) == [0, 1, 2]
    with pytest.raises(ValueError, match="three"):
        _side_by_side_results([task(i) for i in range(5)], [False] * 5, 2)
    assert _side_by_side_results([task(0), task(2)], [False, False], 1) == [0, 4]
