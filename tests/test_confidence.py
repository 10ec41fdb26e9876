"""Map confidence without ground truth (core.confidence): exact maps trusted, mirrored and scrambled ones not."""

from dataclasses import replace

import numpy as np
import pytest

import core
from core import MatchOptions, map_confidence, match
from core.shapes import icosphere


@pytest.fixture(scope="module")
def exact():
    sphere = icosphere(3)
    x, y, z = sphere.vertices.T
    blob = core.TriMesh(sphere.vertices * np.column_stack([1.5 + 0.3 * np.tanh(3 * x), 1.0 + 0.2 * y**2,
                                                           0.7 + 0.1 * z]), sphere.faces)
    bent = core.TriMesh(blob.vertices + np.column_stack([0 * x, 0.2 * blob.vertices[:, 0] ** 2, 0 * x]),
                        sphere.faces)
    return match(blob, bent, MatchOptions(correspondence="identity", transfer_volume=False, n_eigen=40, k_final=30))


def test_an_exact_map_is_trusted_and_called_good(exact):
    c = map_confidence(exact)
    assert c.score.shape == (exact.target_surface.n_vertices,)
    assert c.confident_share > 0.95 and not c.mirrored.any()
    assert c.verdict.startswith("Good map")
    rgb = c.colors()
    assert rgb.shape == (len(c.score), 3) and (rgb >= 0).all() and (rgb <= 1).all()


def test_a_mirrored_map_is_flagged(exact):
    """The target reflected (x -> -x, faces rewound to stay outward): the identity map is its mirror image."""
    t = exact.target_surface
    mirror = core.TriMesh(t.vertices * [-1, 1, 1], t.faces[:, ::-1])
    c = map_confidence(replace(exact, target_surface=mirror, _precise={}))
    assert c.mirrored.mean() > 0.9 and c.verdict.startswith("Mirrored map")


def test_a_scrambled_map_is_poor(exact):
    rng = np.random.default_rng(0)
    scrambled = rng.integers(0, exact.source_surface.n_vertices, exact.target_surface.n_vertices)
    c = map_confidence(replace(exact, surface_map=scrambled, _precise={}))
    assert c.confident_share < 0.3 and not c.verdict.startswith(("Good", "Usable"))
