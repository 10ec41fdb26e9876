"""Precise (vertex-to-point) maps: images inside faces, not snapped to vertices.

Known answer: a surface and its midpoint subdivision have the same geometry, so every vertex of the finer
mesh has a true image on the coarse one (its own position); a vertex-to-vertex map can reach only the coarse
vertices, half an edge away for the midpoints.
"""

import numpy as np
import pytest

import core
from core import MatchOptions, match
from core.basis import eigen_basis
from core.pointmap import fmap_to_pointmap, pointmap_to_fmap
from core.precise import SurfacePoints, vertex_to_point_map
from core.shapes import icosphere, subdivide


@pytest.fixture(scope="module")
def coarse_and_fine():
    sphere = icosphere(2)  # 162 vertices
    x, y, z = sphere.vertices.T
    coarse = core.TriMesh(sphere.vertices * np.column_stack([1.5 + 0.3 * np.tanh(3 * x), 1.0 + 0.2 * y**2,
                                                             0.7 + 0.1 * z]), sphere.faces)
    return coarse, subdivide(coarse, 1)


def test_points_on_a_subdivided_copy_land_between_the_vertices(coarse_and_fine):
    coarse, fine = coarse_and_fine
    b1, b2 = eigen_basis(coarse, 41), eigen_basis(fine, 41)
    phi1, phi2 = b1.functions[:, :40], b2.functions[:, :40]
    # the true functional map, fitted on the coarse vertices (the first ones of the fine mesh)
    n = coarse.n_vertices
    C = np.linalg.lstsq(phi2[:n], phi1, rcond=None)[0]
    p2p = fmap_to_pointmap(C, phi1, phi2)
    points = vertex_to_point_map(C, phi1, phi2, coarse, p2p)
    assert isinstance(points, SurfacePoints) and points.faces.shape == (fine.n_vertices,)
    assert np.allclose(points.weights.sum(axis=1), 1.0) and (points.weights >= 0).all()
    snapped = np.linalg.norm(coarse.vertices[p2p] - fine.vertices, axis=1)
    precise = np.linalg.norm(points.positions(coarse) - fine.vertices, axis=1)
    midpoints = np.arange(n, fine.n_vertices)
    assert precise[midpoints].mean() < 0.5 * snapped[midpoints].mean()
    assert precise[:n].mean() < 0.25 * snapped[midpoints].mean()  # coarse vertices stay near themselves
    # interpolate reads per-vertex values at the points: the coordinates give the positions back
    assert np.allclose(points.interpolate(coarse, coarse.vertices), points.positions(coarse))


def test_match_result_carries_precise_maps_both_ways(coarse_and_fine):
    coarse, fine = coarse_and_fine
    r = match(coarse, coarse, MatchOptions(correspondence="identity", transfer_volume=False, n_eigen=40,
                                           k_final=30))
    to_source, to_target = r.surface_points(), r.source_surface_points()
    assert r.surface_points() is to_source  # computed once
    assert to_source.faces.shape == (coarse.n_vertices,) and to_target.faces.shape == (coarse.n_vertices,)
    size = np.linalg.norm(np.ptp(coarse.vertices, axis=0))
    assert np.linalg.norm(to_source.positions(coarse) - coarse.vertices, axis=1).mean() < 0.02 * size
    assert np.linalg.norm(to_target.positions(coarse) - coarse.vertices, axis=1).mean() < 0.02 * size
    C = pointmap_to_fmap(np.arange(coarse.n_vertices), r.source_basis.functions[:, :30],
                         r.target_basis.functions[:, :30], r.target_basis.mass)
    assert np.allclose(C, r.C, atol=1e-8)
