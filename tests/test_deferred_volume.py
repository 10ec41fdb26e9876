"""Two surfaces: the target's tets and the volume map are made when first read (MatchOptions.defer_target_volume)."""

import pickle

import numpy as np

from core import MatchOptions, match
from core.shapes import icosphere

OPTIONS = dict(n_eigen=30, k_final=20, preset="draft")


def _pair():
    sphere = icosphere(3)
    return sphere, type(sphere)(sphere.vertices * [1.3, 1.0, 0.8], sphere.faces)


def test_the_deferred_volume_map_is_the_one_made_beside_the_correspondence():
    """With one cache (the same fTetWild meshes), the volume map read later equals the one made beside the
    correspondence, and the placed volume is the same: the placement never needed the target's tets."""
    source, target = _pair()
    cache: dict = {}
    eager = match(source, target, MatchOptions(defer_target_volume=False, **OPTIONS), cache=cache)
    deferred = match(source, target, MatchOptions(**OPTIONS), cache=cache)
    assert deferred.__dict__["_target_tets"] is None and deferred.__dict__["_volume_map"] is None
    assert deferred.diagnostics["sizes"]["target_tets"] is None
    repr(deferred)  # shows neither, so it makes neither
    assert deferred.__dict__["_target_tets"] is None
    np.testing.assert_array_equal(deferred.transferred_volume.vertices, eager.transferred_volume.vertices)
    np.testing.assert_array_equal(deferred.volume_map, eager.volume_map)
    assert deferred.target_tets is eager.target_tets  # from the cache
    assert deferred.diagnostics["sizes"]["target_tets"] == eager.target_tets.n_tets
    assert "target_tetrahedralize_on_demand" in deferred.diagnostics["timings"]
    assert deferred.volume_map.shape == (deferred.target_tets.n_vertices,)
    assert deferred.volume_map.min() >= 0 and deferred.volume_map.max() < deferred.source_tets.n_vertices


def test_a_pickled_result_makes_its_volume_map_after_loading():
    """The pending target volume travels with a pickled result (without the caller's cache), and reading
    target_tets first makes the volume map too; a result without transfer_volume has none to make."""
    source, target = _pair()
    r = match(source, target, MatchOptions(**OPTIONS))
    loaded = pickle.loads(pickle.dumps(r))
    assert loaded._pending_target_volume is not None and loaded._pending_target_volume.cache is None
    tets = loaded.target_tets
    assert tets is not None and loaded.__dict__["_volume_map"] is not None
    assert loaded.volume_map.shape == (tets.n_vertices,) and loaded._pending_target_volume is None
    # the target's tets enclose the target: their boundary lies on it up to fTetWild's envelope
    assert np.allclose(tets.vertices.min(axis=0), target.vertices.min(axis=0), atol=0.05)
    surface_only = match(source, target, MatchOptions(transfer_volume=False, **OPTIONS))
    assert surface_only.volume_map is None and surface_only.target_tets is None
