"""Rigid self-symmetries (``core.symmetry``) and the symmetric twins ``core.match`` ranks with its candidates.

A square bar's quarter turns and end-to-end half turns are isometries, so intrinsic maps cannot tell its
symmetric copies apart; the twin of a candidate that lies nearest to where the shapes lie is refined and ranked
with the rest (``MatchOptions.symmetric_starts``, docs/matching.md).
"""

from dataclasses import replace

import numpy as np
import pytest

from core import MatchOptions, TriMesh, match
from core.shapes import box_tet_mesh, creature, twisted_bar
from core.symmetry import rigid_symmetries


def _mean_edge(mesh: TriMesh) -> float:
    e = mesh.edges()
    return float(np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1).mean())


@pytest.mark.parametrize(("cells", "size", "expected"), [
    ((8, 2, 2), (4.0, 1.0, 1.0), 7),  # square section: 3 quarter turns about the axis, 4 half turns across it
    ((8, 3, 2), (4.0, 1.5, 1.0), 3),  # a box: the half turns about its three axes
    ((4, 4, 4), (1.0, 1.0, 1.0), 23),  # a cube: the rotation group of order 24, less the identity
])
def test_a_grid_box_has_the_rotations_of_its_shape(cells, size, expected):
    surface = box_tet_mesh(cells, size).boundary.surface
    found = rigid_symmetries(surface.vertices, _mean_edge(surface))
    assert len(found) == expected
    centred = surface.vertices - surface.vertices.mean(axis=0)
    rotation = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    rotation *= np.sign(np.linalg.det(rotation))  # proper
    assert len(rigid_symmetries(surface.vertices @ rotation.T + 5.0, _mean_edge(surface))) == expected or (
        expected == 23)  # a cube's principal axes are undetermined: turned away from them it is not recognised
    for image in found:
        assert np.array_equal(np.sort(image), np.arange(surface.n_vertices))  # a permutation
        # a rotation: distances from the centre are kept, and the map is not the identity
        assert np.allclose(np.linalg.norm(centred[image], axis=1), np.linalg.norm(centred, axis=1))
        assert not np.array_equal(image, np.arange(surface.n_vertices))


def test_shapes_without_a_rotation_symmetry_have_none():
    surface, _ = creature(1500)
    assert rigid_symmetries(surface.vertices, _mean_edge(surface)) == []
    bar = box_tet_mesh((8, 2, 2), (4.0, 1.0, 1.0)).boundary.surface
    rng = np.random.default_rng(0)
    noisy = bar.vertices + rng.normal(scale=0.3 * _mean_edge(bar), size=bar.vertices.shape)
    assert rigid_symmetries(noisy, _mean_edge(bar)) == []
    assert rigid_symmetries(np.zeros((3, 3)), 1.0) == [] and rigid_symmetries(bar.vertices, 0.0) == []
    on_a_line = np.outer(np.linspace(-1.0, 1.0, 9), [1.0, 2.0, 3.0])  # no plane to fix axes in: no error
    assert all(np.array_equal(np.sort(s), np.arange(9)) for s in rigid_symmetries(on_a_line, 0.1))


def test_the_symmetric_twin_matches_a_twisted_square_bar_exactly():
    """16 x 4 x 4 cells twisted by 1 rad (same tets, truth the identity). Exactly: a candidate that is a symmetric
    copy of the truth gets the truth as its twin's start (the copy nearest to where the shapes lie). End to end the
    default match reaches the truth and keeps the best-scored candidate. Which candidate gets there is decided by
    round-off on this symmetric bar: on one machine the volume start's twin under a half turn (the truth's score),
    on an AMD EPYC with AVX-512 the registered candidate, the twin ending at 4 x the truth's score; without twins or
    registration the kept map is the spatial start, partly untwisted (0.128 x cbrt(volume); docs/matching.md)."""
    from core.experiments import _unit
    from core.pipeline import _symmetric_twins

    rest, bent = (_unit(m) for m in twisted_bar((16, 4, 4), twist=1.0))

    def error(r) -> float:
        return float(np.linalg.norm(rest.vertices[r.volume_map] - rest.vertices, axis=1).mean())

    cache: dict = {}
    default = match(rest, bent, cache=cache)
    selection = default.diagnostics["initial_map_selection"]
    assert any(" x symmetry " in k for k in selection)
    kept = default.diagnostics["initial_map_kept"]
    assert selection[kept]["score"] == pytest.approx(min(v["score"] for v in selection.values()), rel=1e-9)
    assert error(default) < 0.01
    assert default.diagnostics["flipped_tets"] == 0

    surface = default.source_surface
    symmetries = rigid_symmetries(surface.vertices, _mean_edge(surface))
    assert len(symmetries) == 7  # the square section's quarter turns and the half turns across the bar
    truth = np.arange(surface.n_vertices)  # the same tets: each boundary vertex is its own partner
    starts: list = []

    def once(options, label, start):
        starts.append(start)

    for i, symmetry in enumerate(symmetries):
        twins = _symmetric_twins([(MatchOptions(), replace(default, surface_map=symmetry[truth]))], once)
        assert len(twins) == 1 and twins[0][0].k_init == 20, i
        assert np.array_equal(starts.pop(), truth), i
    assert _symmetric_twins([(MatchOptions(), replace(default, surface_map=truth))], once) == []  # nearest already
    without = match(rest, bent, MatchOptions(symmetric_starts=False), cache=cache)
    assert not any("x symmetry" in k for k in without.diagnostics["initial_map_selection"])
