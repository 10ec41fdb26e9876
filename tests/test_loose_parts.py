"""Loose parts (eyes, teeth, accessories as separate pieces): the bodies are matched, the pieces follow.

Known answer: a bumpy blob and a bend of it (same vertex numbering); the source also carries two small loose
spheres the target does not have.
"""

import numpy as np
import pytest

import core
from core import MatchOptions, VolFMapsError, match
from core.pipeline import main_part, surface_domain
from core.shapes import icosphere


@pytest.fixture(scope="module")
def body_with_pieces():
    sphere, small = icosphere(3), icosphere(1)
    x, y, z = sphere.vertices.T
    blob = sphere.vertices * np.column_stack([1.5 + 0.3 * np.tanh(3 * x), 1.0 + 0.2 * y**2, 0.7 + 0.1 * z])
    eye, hat = small.vertices * 0.15 + [1.2, 0.3, 0.55], small.vertices * 0.2 + [0, 0, 1.2]
    n, m = len(blob), len(eye)
    source = core.TriMesh(np.vstack([blob, eye, hat]),
                          np.vstack([sphere.faces, small.faces + n, small.faces + n + m]))
    bx, by, bz = blob.T
    target = core.TriMesh(np.column_stack([bx, by + 0.2 * bx**2, bz]), sphere.faces)
    return source, target, n


def test_main_part_is_the_largest_piece_by_area(body_with_pieces):
    source, _, n = body_with_pieces
    body = main_part(source)
    assert body.sum() == 1280 and (source.faces[body] < n).all()
    domain, embedding = surface_domain(source, main_only=True)
    assert domain.n_vertices == n and domain.n_components() == 1
    assert embedding.vertex_ids.shape == (source.n_vertices, 3) and embedding.vertex_ids.max() < n


@pytest.mark.parametrize("reverse", [False, True])
def test_a_different_number_of_pieces_no_longer_stops_the_match(body_with_pieces, reverse):
    source, target, n = body_with_pieces
    landmarks = np.array([[0, 0], [100, 100], [300, 300], [500, 500], [640, 640]])
    if reverse:
        source, target = target, source
    r = match(source, target, MatchOptions(correspondence="landmarks", landmarks=landmarks, n_eigen=60, k_final=40,
                                           preset="draft"))
    assert r.diagnostics["main_parts_only"] is True
    assert r.surface_map.shape == (target.n_vertices,) and r.source_surface_map.shape == (source.n_vertices,)
    assert r.surface_map.max() < source.n_vertices and r.source_surface_map.max() < target.n_vertices
    body_map = r.surface_map[:n]  # the target's body vertices, whose truth is the same index
    size = np.linalg.norm(np.ptp(target.vertices, axis=0))
    assert np.linalg.norm(source.vertices[body_map] - source.vertices[:n], axis=1).mean() < 0.02 * size
    assert r.diagnostics["flipped_tets"] == 0  # the source's volume, pieces included, placed without inversions
    assert r.transferred_volume.n_vertices == r.source_tets.n_vertices


def test_the_volume_pipeline_still_explains_what_to_do(body_with_pieces):
    source, target, _ = body_with_pieces
    with pytest.raises(VolFMapsError, match="space='surface'"):
        match(source, target, MatchOptions(space="volume", n_eigen=40, k_final=30, transfer_volume=False,
                                           preset="draft"))
