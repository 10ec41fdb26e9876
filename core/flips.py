"""Delaunay edge flips on a triangle mesh: better-shaped triangles on the same vertices.

Quadric decimation of a very dense input leaves many slivers where the input is flat (FAUST subdivided four
times, decimated to 8,002 vertices: 30% of the faces with a shape quality below 0.1, 4.9% after 26 steps of
tangential smoothing). Smoothing moves vertices but cannot repair connectivity; flipping each edge whose two
opposite angles sum to more than pi (Lawson's algorithm, the extrinsic Delaunay criterion) does: 0.3% after
:func:`core.proxy.remesh_on` (flips and smoothing, alternated). The cotangent Laplacian's spectrum then
follows the input's: lambda_200 = 1,212 against 1,238 on FAUST's own mesh, and 1,630 smoothed only.

Written here because the libraries that flip (gpytoolbox's remeshing, PyMeshLab, VTK) are 13-100 MB of
compiled code the extension would have to bundle for every platform, for about 60 lines of array code.
"""

from __future__ import annotations

import numpy as np

from .mesh import TriMesh
from .placement import _face_normals

__all__ = ["delaunay_flips", "MIN_FLIP_COS"]

#: A flip is made only where its two new faces' normals agree to this cosine (about 25 degrees): on a curved
#: surface a flip changes the shape, and this keeps the change within nearly flat regions.
MIN_FLIP_COS = 0.9


def _cot_at(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Cotangent of the angle at ``p`` in each triangle ``(p, q, r)``; (m, 3) arrays -> (m,)."""
    u, w = q - p, r - p
    return np.einsum("ij,ij->i", u, w) / np.maximum(np.linalg.norm(np.cross(u, w), axis=1), 1e-300)


def _unit_normals(v: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    return _face_normals(v, np.column_stack([a, b, c]))


def _interior_edges(f: np.ndarray, n: int):
    """Half-edge pairs of the manifold, consistently wound interior edges; the sorted keys of all edges; which
    vertices are on a boundary edge."""
    a, b, c = f.ravel(), f[:, [1, 2, 0]].ravel(), f[:, [2, 0, 1]].ravel()  # half-edge a->b, opposite c
    key = np.minimum(a, b).astype(np.int64) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    keys, start, count = np.unique(key[order], return_index=True, return_counts=True)
    pair = start[count == 2]
    h1, h2 = order[pair], order[pair + 1]
    wound = (a[h1] == b[h2]) & (b[h1] == a[h2])
    h1, h2 = h1[wound], h2[wound]
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[keys[count == 1] // n] = on_boundary[keys[count == 1] % n] = True
    return h1, h2, a, b, c, keys, on_boundary


def _one_round(v: np.ndarray, f: np.ndarray, min_cos: float) -> int:
    """Flip, in place, a set of non-Delaunay edges no two of which share a face; return how many."""
    n, m = len(v), len(f)
    h1, h2, a, b, c, keys, on_boundary = _interior_edges(f, n)
    A, B, C, D = a[h1], b[h1], c[h1], c[h2]  # faces (A, B, C) and (B, A, D); the flip makes (A, D, C), (D, B, C)
    excess = _cot_at(v[C], v[A], v[B]) + _cot_at(v[D], v[B], v[A])  # < 0: the opposite angles sum past pi
    # an end keeps three edges (two on a boundary): a closed surface's vertex of degree 2 is degenerate
    spare = np.bincount(keys // n, minlength=n) + np.bincount(keys % n, minlength=n) - 3 + on_boundary
    new_key = np.minimum(C, D).astype(np.int64) * n + np.maximum(C, D)
    where = np.minimum(np.searchsorted(keys, new_key), len(keys) - 1)
    old_normal = _unit_normals(v, A, B, C) + _unit_normals(v, B, A, D)
    n1, n2 = _unit_normals(v, A, D, C), _unit_normals(v, D, B, C)
    flip = ((excess < -1e-9) & (C != D) & (spare[A] > 0) & (spare[B] > 0) & (keys[where] != new_key)
            & (np.einsum("ij,ij->i", n1, n2) > min_cos)  # nearly flat, and a convex quad:
            & (np.einsum("ij,ij->i", n1, old_normal) > 0) & (np.einsum("ij,ij->i", n2, old_normal) > 0))
    idx = np.flatnonzero(flip)
    if len(idx) == 0:
        return 0
    face1, face2 = h1[idx] // 3, h2[idx] // 3
    priority = excess[idx]
    best = np.full(m, np.inf)
    np.minimum.at(best, face1, priority)
    np.minimum.at(best, face2, priority)
    keep = (best[face1] == priority) & (best[face2] == priority)  # each face's most non-Delaunay edge
    idx, face1, face2 = idx[keep], face1[keep], face2[keep]
    _, first = np.unique(new_key[idx], return_index=True)  # two flips must not make one edge
    idx, face1, face2 = idx[first], face1[first], face2[first]
    uses = np.bincount(np.concatenate([face1, face2]), minlength=m)
    alone = (uses[face1] == 1) & (uses[face2] == 1)  # ties in priority
    idx, face1, face2 = idx[alone], face1[alone], face2[alone]
    f[face1] = np.column_stack([A[idx], D[idx], C[idx]])
    f[face2] = np.column_stack([D[idx], B[idx], C[idx]])
    return len(idx)


def delaunay_flips(mesh: TriMesh, max_rounds: int = 100, min_cos: float = MIN_FLIP_COS
                   ) -> tuple[TriMesh, int]:
    """Flip non-Delaunay edges of ``mesh`` until none is left (or ``max_rounds``).

    An interior edge is flipped when its two opposite angles sum to more than pi, its quad is convex, the
    new edge does not exist yet, both ends keep at least three edges (two on a boundary), and the two new
    faces are nearly coplanar (``min_cos``). Boundary and non-manifold edges are never flipped. Each round
    flips a set of edges no two of which share a face, the most non-Delaunay first; on a planar triangulation
    the result is the Delaunay triangulation of its vertices.

    Parameters
    ----------
    mesh : TriMesh
    max_rounds : int
    min_cos : float
        Least cosine between the two new faces' normals.

    Returns
    -------
    flipped : TriMesh
        ``mesh``'s vertices, new faces (same count, same winding).
    flips : int
        Number of flips made.
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.array(mesh.faces, dtype=np.int64)
    total = 0
    for _ in range(int(max_rounds)):
        made = _one_round(v, f, min_cos)
        total += made
        if made == 0:
            break
    return TriMesh(mesh.vertices, f), total
