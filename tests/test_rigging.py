"""core.transfer_weights: skin weights through a map, trusted where it is round-trip consistent, filled
harmonically elsewhere."""

from types import SimpleNamespace

import numpy as np
import pytest

from core import VolFMapsError, transfer_weights
from core.shapes import icosphere


def _two_bone_weights(vertices):
    w = np.clip(0.5 + vertices[:, 0], 0.0, 1.0)
    return np.column_stack([w, 1.0 - w])


def test_an_exact_map_copies_the_weights():
    sphere = icosphere(3)
    W = _two_bone_weights(sphere.vertices)
    identity = np.arange(sphere.n_vertices)
    result = SimpleNamespace(surface_map=identity, source_surface_map=identity, target_surface=sphere)
    out, reliable = transfer_weights(result, 3.0 * W)  # rows need not be normalised
    assert reliable.all()
    np.testing.assert_allclose(out, W, atol=1e-12)


def test_a_torn_region_is_filled_smoothly_from_its_surroundings():
    """A patch whose matches point far away (and do not come back) is inpainted: the filled weights stay
    close to the true smooth ones, sum to 1, and are far better than the torn copy."""
    sphere = icosphere(4)
    v = sphere.vertices
    W = _two_bone_weights(v)
    identity = np.arange(sphere.n_vertices)
    torn = identity.copy()
    patch = np.linalg.norm(v - [0.0, 0.0, 1.0], axis=1) < 0.5
    torn[patch] = np.argmin(v[:, 2])  # the patch matches the south pole
    back = identity.copy()
    back[np.argmin(v[:, 2])] = np.argmin(v[:, 2])
    result = SimpleNamespace(surface_map=torn, source_surface_map=back, target_surface=sphere)
    out, reliable = transfer_weights(result, W)
    assert not reliable[patch].any() and reliable[~patch].all()
    np.testing.assert_allclose(out.sum(axis=1), 1.0, atol=1e-9)
    assert (out >= 0).all()
    filled_error = np.abs(out[patch] - W[patch]).max()
    copied_error = np.abs(W[torn][patch] - W[patch]).max()
    assert filled_error < 0.1 and filled_error < 0.25 * copied_error


def test_bad_weights_are_refused():
    sphere = icosphere(1)
    identity = np.arange(sphere.n_vertices)
    result = SimpleNamespace(surface_map=identity, source_surface_map=identity, target_surface=sphere)
    with pytest.raises(VolFMapsError, match="weights must be"):
        transfer_weights(result, np.ones((3, 2)))
    with pytest.raises(VolFMapsError, match="NaN"):
        transfer_weights(result, np.full((sphere.n_vertices, 2), np.nan))
