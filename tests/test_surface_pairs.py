"""Surface matching through the volume (Alg. 3) on the shared pairs with ground truth.

The thresholds sit above the errors measured in docs/matching.md with room for fTetWild's
run-to-run variation (it is not deterministic); a wrong or flipped map is far above them.
"""

import numpy as np
import pytest
from conftest import DATA

from core import MatchOptions, match, metrics
from core.experiments import surface_pairs, truth_landmarks, truth_sample


@pytest.fixture(scope="module")
def pairs():
    if not (DATA / "surface").is_dir():
        pytest.skip(f"shared surface data not found under {DATA} (set VOLFMAPS_DATA)")
    found = {p["name"].split(" ")[0]: p for p in surface_pairs(DATA, quick=False)}
    return found


def _errors(result, pair):
    sample = truth_sample(pair)
    err = metrics.geodesic_error(result.surface_map[sample], pair["gt"][sample], pair["source"])
    mirror = None
    if pair["sym"] is not None:
        mirror = metrics.geodesic_error(result.surface_map[sample], pair["sym"][sample], pair["source"])
    return err, mirror


@pytest.mark.parametrize("space, limit", [("volume", 0.07), ("surface", 0.03)])
def test_faust_with_landmarks(pairs, space, limit):
    """089 -> 090, 40 x 40 initial map: measured 0.042 m (volume) and 0.020 m (surface)."""
    if "FAUST" not in pairs:
        pytest.skip("FAUST pair not found")
    pair = pairs["FAUST"]
    opts = MatchOptions.paper(space=space, k_init=40, correspondence="landmarks", landmarks=truth_landmarks(pair),
                        transfer_volume=False)
    r = match(pair["source"], pair["target"], opts)
    err = metrics.euclidean_error(r.surface_map, pair["gt"], pair["source"].vertices).mean()
    assert err < limit


def test_surface_pipeline_with_paper_defaults_matches_the_reference_solver_on_faust(pairs):
    """089 -> 090, 5 landmarks, 20 x 20 map + ZoomOut to 120: measured 0.0169 m; the reference
    solver's 60 x 60 map with 5 ICP steps gets 0.0159 m. The surface pipeline has no fTetWild in it,
    so it is deterministic and the bound can be tight (within 10% of the reference)."""
    if "FAUST" not in pairs:
        pytest.skip("FAUST pair not found")
    pair = pairs["FAUST"]
    assert pair["name"] == "FAUST 089->090"
    opts = MatchOptions.paper(space="surface", correspondence="landmarks", landmarks=truth_landmarks(pair))
    r = match(pair["source"], pair["target"], opts)
    err = metrics.euclidean_error(r.surface_map, pair["gt"], pair["source"].vertices).mean()
    assert err < 1.1 * 0.0159
    assert r.diagnostics["surface_orientation_reversed"] < 0.05  # measured 0.014


def test_orientation_reversal_flags_the_partly_flipped_automatic_faust_map(pairs):
    """No ground truth needed: the truth 0.0002, the automatic paper-default map (0.055 m, partly
    flipped left/right) 0.51, the mirror image 0.97."""
    from scipy.spatial import cKDTree

    if "FAUST" not in pairs:
        pytest.skip("FAUST pair not found")
    pair = pairs["FAUST"]
    source, target = pair["source"], pair["target"]
    assert metrics.orientation_reversal(pair["gt"], source, target) < 0.01
    mirrored = source.vertices * [-1, 1, 1] + [2 * source.vertices[:, 0].mean(), 0, 0]  # left <-> right
    mirror_map = cKDTree(source.vertices).query(mirrored[pair["gt"]])[1]
    assert metrics.orientation_reversal(mirror_map, source, target) > 0.9
    cache: dict = {}
    auto = match(source, target, MatchOptions.paper(space="surface"), cache=cache)
    assert auto.diagnostics["surface_orientation_reversed"] > metrics.MIRRORED_SHARE
    retried = match(source, target, MatchOptions.paper(space="surface", retry_mirrored=True), cache=cache)
    assert retried.diagnostics["mirrored_retry"]["kept"] == "retry"
    err = metrics.euclidean_error(retried.surface_map, pair["gt"], source.vertices).mean()
    assert err < 0.035  # measured 0.0203, from 0.0552 without the retry


def test_faust_r_automatic_volume_map_is_not_a_symmetric_flip(pairs):
    """Different connectivity, no landmarks: measured 0.023 (geodesic / sqrt(area)), mirror 0.54."""
    if "FAUST_r" not in pairs:
        pytest.skip("FAUST_r pair not found")
    pair = pairs["FAUST_r"]
    r = match(pair["source"], pair["target"], MatchOptions.paper(transfer_volume=False))
    err, mirror = _errors(r, pair)
    assert err.mean() < 0.05
    assert mirror.mean() > 5 * err.mean()


def test_cat_to_lion_non_isometric(pairs):
    """Approximate truth (pyFM's lion2cat): with 5 landmarks measured 0.089-0.111 in 8 runs and 0.163 in one CI
    run (fTetWild's mesh differs from run to run); the automatic maps are at 0.30-0.37 and must not crash."""
    if "cat->lion" not in pairs:
        pytest.skip("cat/lion pair not found")
    pair = pairs["cat->lion"]
    cache: dict = {}
    auto = match(pair["source"], pair["target"], MatchOptions.paper(transfer_volume=False), cache=cache)
    err_auto, _ = _errors(auto, pair)
    assert np.isfinite(err_auto).all()
    lm = match(pair["source"], pair["target"],
               MatchOptions.paper(correspondence="landmarks", landmarks=truth_landmarks(pair), transfer_volume=False),
               cache=cache)
    err_lm, _ = _errors(lm, pair)
    assert err_lm.mean() < 0.2
    assert set(lm.diagnostics["cache_hits"]) == {"tetrahedralize", "eigenbasis"}


def test_orientation_term_fixes_the_automatic_faust_map(pairs):
    """089 -> 090, no landmarks, 40 x 40 initial map: measured 0.062 m without the term, 0.020 m with 0.01."""
    if "FAUST" not in pairs:
        pytest.skip("FAUST pair not found")
    pair = pairs["FAUST"]
    cache: dict = {}
    errs = {}
    for weight in (0.0, 0.01):
        r = match(pair["source"], pair["target"],
                  MatchOptions.paper(space="surface", k_init=40, orientation_weight=weight, transfer_volume=False),
                  cache=cache)
        errs[weight] = metrics.euclidean_error(r.surface_map, pair["gt"], pair["source"].vertices).mean()
    assert errs[0.01] < 0.035
    assert r.diagnostics["surface_orientation_reversed"] < metrics.MIRRORED_SHARE  # measured 0.081
    assert errs[0.01] < 0.7 * errs[0.0]


def test_default_automatic_match_meets_the_published_bar_on_faust(pairs):
    """Issue 15's bar: <= 0.0159 m with no landmarks. Measured 0.0085 m (kept the 10 x 10 start, then six
    one-to-one rounds); with initial maps of 20 and 40 only it was 0.0158 m."""
    if "FAUST" not in pairs:
        pytest.skip("FAUST pair not found")
    pair = pairs["FAUST"]
    r = match(pair["source"], pair["target"], MatchOptions(transfer_volume=False))
    err = metrics.euclidean_error(r.surface_map, pair["gt"], pair["source"].vertices).mean()
    assert err <= 0.0159
    assert len(np.unique(r.surface_map)) == pair["source"].n_vertices


def test_default_automatic_match_of_cat_to_lion_is_not_lost(pairs):
    """Non-isometric, no landmarks: measured 0.0505 (the 15 x 15 start is kept; BCICP 0.050). With
    initial maps of 20 and 40 only it was 0.197."""
    if "cat->lion" not in pairs:
        pytest.skip("cat/lion pair not found")
    pair = pairs["cat->lion"]
    r = match(pair["source"], pair["target"], MatchOptions(transfer_volume=False))
    err, _ = _errors(r, pair)
    assert err.mean() < 0.07


@pytest.fixture(scope="module")
def tosca_pairs():
    if not (DATA / "surface" / "tosca_iso").is_dir():
        pytest.skip(f"TOSCA pairs not found under {DATA / 'surface' / 'tosca_iso'} (set VOLFMAPS_DATA)")
    return {p["name"]: p for p in surface_pairs(DATA, quick=False, only=("tosca_iso",))}


@pytest.mark.parametrize("name", ["TOSCA dog0->dog3", "TOSCA horse0->horse5"])
def test_default_automatic_match_meets_the_bar_on_tosca_animals(tosca_pairs, name):
    """Issue 15's bar: mean geodesic error / sqrt(area) <= 0.030, no landmarks. Measured dog 0.0241 (kept the
    10 x 10 start), horse 0.0163 (15 x 15); the issue measured 0.26 and 0.16 with the earlier default."""
    if name not in tosca_pairs:
        pytest.skip(f"{name} not found")
    pair = tosca_pairs[name]
    r = match(pair["source"], pair["target"], MatchOptions(transfer_volume=False))
    err, _ = _errors(r, pair)
    assert err.mean() <= 0.030
    assert r.diagnostics["surface_orientation_reversed"] < metrics.MIRRORED_SHARE
