"""Precise (vertex-to-point) maps: each vertex of one surface sent to a point inside a face of the other.

A vertex-to-vertex map snaps every image onto a vertex, so transfers are piecewise constant and a mesh laid
through it has collapsed and flipped faces. Here each query vertex is projected, in the spectral embedding of
the functional map, onto the faces around its matched vertex, and the closest point is kept as a face and
barycentric weights: the projection step of Ezuz and Ben-Chen (2017), "Deblurring and denoising of maps
between shapes", restricted to the matched vertex's one-ring so it costs linear time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .errors import VolFMapsError
from .mesh import TriMesh

__all__ = ["SurfacePoints", "vertex_to_point_map"]

_CHUNK = 4000  # queries per block: a block holds about (chunk x valence x k) floats five times over


@dataclass(frozen=True)
class SurfacePoints:
    """Points on a triangle mesh, one per vertex of another mesh.

    Attributes
    ----------
    faces : (n,) int ndarray
        The face of the mesh each point lies in.
    weights : (n, 3) float ndarray
        Barycentric weights in that face (non-negative, rows summing to 1).
    """

    faces: np.ndarray
    weights: np.ndarray

    def positions(self, mesh: TriMesh) -> np.ndarray:
        """(n, 3) positions of the points on ``mesh`` (the mesh the faces index)."""
        return self.interpolate(mesh, mesh.vertices)

    def interpolate(self, mesh: TriMesh, values: np.ndarray) -> np.ndarray:
        """Values per vertex of ``mesh``, ``(n_vertices, ...)``, read at the points: ``(n, ...)``."""
        values = np.asarray(values)
        corners = values[mesh.faces[self.faces]]  # (n, 3, ...)
        return np.einsum("nk,nk...->n...", self.weights, corners)


def _incident_faces(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """(n_vertices, width) faces around each vertex, padded with the vertex's first face; and the valences."""
    n_faces = len(faces)
    incidence = sp.csr_matrix((np.ones(3 * n_faces), (faces.ravel(), np.repeat(np.arange(n_faces), 3))),
                              shape=(n_vertices, n_faces))
    valence = np.diff(incidence.indptr)
    width = max(int(valence.max()), 1)
    column = np.arange(width)
    flat = incidence.indptr[:-1, None] + np.minimum(column[None], np.maximum(valence[:, None] - 1, 0))
    ring = incidence.indices[np.minimum(flat, max(len(incidence.indices) - 1, 0))]
    return ring, valence


def vertex_to_point_map(
    C_12: np.ndarray,
    phi1: np.ndarray,
    phi2: np.ndarray,
    surface1: TriMesh,
    p2p_21: np.ndarray,
) -> SurfacePoints:
    """Each vertex of shape 2 sent to a point of shape 1's surface.

    Parameters
    ----------
    C_12 : (k2, k1) float ndarray
    phi1 : (n1, k1) float ndarray
        Shape 1's functions on ``surface1``'s vertices.
    phi2 : (n2, k2) float ndarray
    surface1 : TriMesh
    p2p_21 : (n2,) int ndarray
        The vertex-to-vertex map; the point is searched in the faces around ``p2p_21[i]``.

    Returns
    -------
    SurfacePoints
        ``n2`` points on ``surface1``.
    """
    p2p_21 = np.asarray(p2p_21, dtype=np.int64)
    if len(phi1) != surface1.n_vertices or p2p_21.shape != (len(phi2),):
        raise VolFMapsError("vertex_to_point_map needs phi1 on surface1's vertices and one matched vertex per row "
                            "of phi2")
    from .tetrahedralize import closest_points_on_triangles, locate_on_surface

    k2, k1 = C_12.shape
    embedded = phi1[:, :k1] @ C_12.T  # (n1, k2): shape 1's vertices where shape 2's functions live
    queries = phi2[:, :k2]
    ring, valence = _incident_faces(surface1.faces, surface1.n_vertices)
    width = ring.shape[1]
    faces_out = np.empty(len(queries), dtype=np.int64)
    weights_out = np.empty((len(queries), 3))
    for start in range(0, len(queries), _CHUNK):
        rows = np.arange(start, min(start + _CHUNK, len(queries)))
        candidates = ring[p2p_21[rows]]  # (m, width)
        corners = surface1.faces[candidates.ravel()]  # (m * width, 3)
        q = np.repeat(queries[rows], width, axis=0)
        w, d2 = closest_points_on_triangles(q, embedded[corners[:, 0]], embedded[corners[:, 1]],
                                            embedded[corners[:, 2]])
        best = np.argmin(d2.reshape(len(rows), width), axis=1)
        pick = np.arange(len(rows)) * width + best
        faces_out[rows] = candidates.ravel()[pick]
        weights_out[rows] = w[pick]
    weights_out = np.clip(weights_out, 0.0, 1.0)
    weights_out /= np.maximum(weights_out.sum(axis=1, keepdims=True), 1e-300)
    loose = np.flatnonzero(valence[p2p_21] == 0)
    if len(loose):  # matched to a vertex in no face: the surface point nearest to it in space
        faces_out[loose], weights_out[loose], _ = locate_on_surface(surface1.vertices[p2p_21[loose]], surface1)
    return SurfacePoints(faces_out, weights_out)
