"""Delaunay edge flips (core.flips), against SciPy's (Qhull's) Delaunay triangulation of the same points."""

import numpy as np
from scipy.spatial import Delaunay

from core.flips import delaunay_flips
from core.mesh import TriMesh
from core.shapes import icosphere


def _jittered_grid(n: int, seed: int = 0):
    """A square grid with jittered interior points, every quad split along the same diagonal (not Delaunay)."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    points = np.column_stack([x.ravel(), y.ravel()])
    interior = (points > 0).all(axis=1) & (points < 1).all(axis=1)
    points[interior] += rng.uniform(-0.3, 0.3, (interior.sum(), 2)) / (n - 1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    v00, v10 = (i * n + j).ravel(), ((i + 1) * n + j).ravel()
    v01, v11 = (i * n + j + 1).ravel(), ((i + 1) * n + j + 1).ravel()
    faces = np.concatenate([np.column_stack([v00, v10, v11]), np.column_stack([v00, v11, v01])])
    return points, faces


def _worst_quality(mesh):
    v, f = mesh.vertices, mesh.faces
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1) / 2
    return float((4 * np.sqrt(3) * area / (np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2) ** 2).sum(axis=1)).min())


def _face_set(faces):
    return {tuple(sorted(t)) for t in faces.tolist()}


def test_flipping_a_planar_triangulation_gives_the_delaunay_triangulation():
    points, faces = _jittered_grid(16)
    mesh = TriMesh(np.column_stack([points, np.zeros(len(points))]), faces)
    flipped, flips = delaunay_flips(mesh)
    assert flips > 50  # the fixed diagonals are wrong in many quads
    assert _face_set(flipped.faces) == _face_set(Delaunay(points).simplices)
    normals = np.cross(*(flipped.vertices[flipped.faces[:, k]] - flipped.vertices[flipped.faces[:, 0]] for k in (1, 2)))
    assert (normals[:, 2] > 0).all()  # the winding is kept


def test_flips_keep_a_closed_surface_closed_and_leave_a_delaunay_one_alone():
    sphere = icosphere(3)
    assert delaunay_flips(sphere)[1] == 0  # an icosphere is already Delaunay
    rng = np.random.default_rng(1)
    stretched = TriMesh(sphere.vertices * [3.0, 1.0, 1.0] + rng.normal(0, 0.01, sphere.vertices.shape), sphere.faces)
    flipped, flips = delaunay_flips(stretched)
    assert flips > 0
    assert len(flipped.faces) == len(stretched.faces)
    f = flipped.faces
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()  # still closed and manifold
    assert flipped.n_vertices - len(counts) + len(flipped.faces) == 2  # still a sphere
    assert _worst_quality(flipped) > 1.2 * _worst_quality(stretched)
    assert len(_face_set(flipped.faces)) == len(flipped.faces)  # no face twice
