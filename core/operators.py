"""Discrete Laplace-Beltrami operators: cotangent stiffness and mass matrices.

Sign convention everywhere: the stiffness ``S`` is positive semidefinite (``S @ 1 == 0``,
off-diagonal entries ``-w_ij``), so the eigenvalues of ``S phi = lambda A phi`` are ``>= 0``.

The volumetric stiffness is the supplementary's eq. (10)-(11): for every tet ``ijkl`` and each of
its SIX edges ``ij``, ``w_ij += |v_k - v_l| cot(theta_kl) / 6`` with ``theta_kl`` the true dihedral
angle at the opposite edge ``kl``. Negative weights (obtuse dihedral angles) are kept, so ``S``
equals the exact linear finite-element stiffness (and libigl's ``cotmatrix`` up to sign).
Everything is vectorised over elements and assembled as ``scipy.sparse`` CSR.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.sparse as sp

from .errors import MeshError
from .mesh import TET_FACES, TetMesh, TriMesh, tet_signed_volumes

__all__ = [
    "laplacian",
    "tet_cotangent_stiffness",
    "tet_mass",
    "surface_cotangent_stiffness",
    "surface_mass",
    "tet_dihedral_angles",
    "tet_cotangent_weights",
]

MassKind = Literal["lumped", "consistent"]

# The six edges (i, j) of a tet and, in the same row, the opposite edge (k, l).
TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int64)
TET_OPPOSITE = np.array([[2, 3], [1, 3], [1, 2], [0, 3], [0, 2], [0, 1]], dtype=np.int64)


def _assemble(n: int, rows: np.ndarray, cols: np.ndarray, weights: np.ndarray) -> sp.csr_matrix:
    """Symmetric PSD Laplacian from (possibly repeated) edge weights.

    Off-diagonal ``-w_ij`` (repeated edges summed), diagonal the row sums. Only the upper
    triangle goes through scipy's duplicate summation (per-row sorts in C++); the full matrix is
    ``diag - U - U^T``. Measured 5-8x faster than one global sort of edge keys at 200k vertices.
    """
    lo = np.minimum(rows, cols)
    hi = np.maximum(rows, cols)
    upper = sp.csr_matrix((weights, (lo, hi)), shape=(n, n))
    diag = np.asarray(upper.sum(axis=1)).ravel() + np.asarray(upper.sum(axis=0)).ravel()
    return sp.csr_matrix(sp.diags(diag, format="csr") - upper - upper.T)


def _oriented_tets(vertices: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = vertices[tets[:, 0]]
    vol = np.einsum(
        "ij,ij->i",
        vertices[tets[:, 1]] - a,
        np.cross(vertices[tets[:, 2]] - a, vertices[tets[:, 3]] - a),
    ) / 6.0
    neg = vol < 0
    if neg.any():
        tets = np.array(tets)
        tets[neg, 0], tets[neg, 1] = tets[neg, 1], tets[neg, 0].copy()
    return tets, np.abs(vol)


def _face_area_vectors(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """(m, 4, 3): outward area vector of the face opposite each vertex of positive tets."""
    f = tets[:, TET_FACES]  # (m, 4, 3)
    p0 = vertices[f[..., 0]]
    return 0.5 * _cross(vertices[f[..., 1]] - p0, vertices[f[..., 2]] - p0)


def tet_dihedral_angles(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Dihedral angles of tetrahedra at their six edges.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    tets : (m, 4) int ndarray

    Returns
    -------
    (m, 6) float ndarray
        Interior dihedral angle (radians) at edge ``TET_EDGES[e]`` of each tet.
    """
    tets, _ = _oriented_tets(vertices, tets)
    normals = _face_area_vectors(vertices, tets)
    # The faces meeting at edge (i, j) are the ones opposite the other two vertices (k, l).
    na = normals[:, TET_OPPOSITE[:, 0]]
    nb = normals[:, TET_OPPOSITE[:, 1]]
    cos = -np.einsum("mek,mek->me", na, nb)
    sin = np.linalg.norm(_cross(na, nb), axis=2)
    return np.arctan2(sin, cos)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (..., 3) arrays (several times faster than ``np.cross``)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def tet_cotangent_weights(
    vertices: np.ndarray, tets: np.ndarray, formula: Literal["fast", "dihedral"] = "fast"
) -> np.ndarray:
    """Per-tet cotangent weights of eq. (11) for the six edges ``TET_EDGES``.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    tets : (m, 4) int ndarray
        Either orientation.
    formula : {"fast", "dihedral"}
        ``"dihedral"`` evaluates eq. (11) literally: ``|v_k - v_l| cot(theta_kl) / 6`` with
        ``cot = cos / sin`` of the dihedral angle between the outward normals of the two faces
        meeting at ``kl``. ``"fast"`` uses the identity ``sin(theta_kl) = 3 |t| |v_k - v_l| /
        (2 a_i a_j)`` (``a_i``: area of the face opposite ``i``), which turns the same weight into
        ``-N_i . N_j / (9 |t|)`` with area vectors ``N``: no square roots, no cross products of
        normals. Both agree to round-off (tested).

    Returns
    -------
    (m, 6) float ndarray
        ``w`` such that edge ``(tets[:, i], tets[:, j])`` gets ``w[:, e]`` for ``e`` in TET_EDGES.
    """
    p0 = vertices[tets[:, 0]]
    e1 = vertices[tets[:, 1]] - p0
    e2 = vertices[tets[:, 2]] - p0
    e3 = vertices[tets[:, 3]] - p0
    # area vectors (times 2) of the faces opposite vertices 0..3, outward for a positive tet;
    # for a negative tet all four flip, which leaves n_i.n_j and the angles unchanged
    n1 = _cross(e3, e2)  # face (0, 3, 2), opposite vertex 1
    n2 = _cross(e1, e3)  # face (0, 1, 3), opposite vertex 2
    n3 = _cross(e2, e1)  # face (0, 2, 1), opposite vertex 3
    n0 = -(n1 + n2 + n3)  # closed surface: area vectors sum to zero
    normals = (n0, n1, n2, n3)
    if formula == "fast":
        six_vol = np.abs(np.einsum("ij,ij->i", e1, _cross(e2, e3)))
        # N = n / 2, |t| = six_vol / 6: -N_i.N_j / (9 |t|) = -n_i.n_j / (6 six_vol)
        scale = -1.0 / (6.0 * six_vol)
        return np.column_stack(
            [np.einsum("ij,ij->i", normals[i], normals[j]) * scale for i, j in TET_EDGES]
        )
    if formula == "dihedral":
        out = np.empty((len(tets), 6))
        for e, ((i, j), (k, l)) in enumerate(zip(TET_EDGES, TET_OPPOSITE)):
            ni, nj = normals[i], normals[j]
            cos = -np.einsum("ij,ij->i", ni, nj)
            sin = np.linalg.norm(_cross(ni, nj), axis=1)
            length = np.linalg.norm(vertices[tets[:, k]] - vertices[tets[:, l]], axis=1)
            out[:, e] = length * cos / sin / 6.0
        return out
    raise MeshError(f"formula must be 'fast' or 'dihedral', got {formula!r}")


def tet_cotangent_stiffness(
    vertices: np.ndarray, tets: np.ndarray, formula: Literal["fast", "dihedral"] = "fast"
) -> sp.csr_matrix:
    """Volumetric cotangent stiffness, eq. (10)-(11) of the supplementary, over all six edges.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    tets : (m, 4) int ndarray
        Either orientation; non-degenerate.
    formula : {"fast", "dihedral"}
        How eq. (11) is evaluated, see :func:`tet_cotangent_weights`.

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix
        Positive semidefinite stiffness; ``S[i, j] = -w_ij`` with
        ``w_ij = 1/6 sum_{tets ijkl} |v_k - v_l| cot(theta_kl)``; negative weights are kept.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    tets = np.asarray(tets, dtype=np.int64)
    weights = tet_cotangent_weights(vertices, tets, formula)
    rows = tets[:, TET_EDGES[:, 0]].ravel()
    cols = tets[:, TET_EDGES[:, 1]].ravel()
    return _assemble(len(vertices), rows, cols, weights.ravel())


def tet_mass(vertices: np.ndarray, tets: np.ndarray, kind: MassKind = "lumped") -> sp.csr_matrix:
    """Mass matrix of linear finite elements on tetrahedra.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    tets : (m, 4) int ndarray
    kind : {"lumped", "consistent"}
        ``"lumped"``: diagonal, each vertex gets 1/4 of the volume of its incident tets.
        ``"consistent"``: the exact P1 Gram matrix, ``|t|/20 * (1 + delta_ij)`` per tet.

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix
        Symmetric positive definite (on meshes without unreferenced vertices).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    tets = np.asarray(tets, dtype=np.int64)
    vol = np.abs(tet_signed_volumes(vertices, tets))  # the mass needs no orientation
    return _mass(len(vertices), tets, vol, kind, 4)


def _mass(n: int, cells: np.ndarray, measure: np.ndarray, kind: str, w: int) -> sp.csr_matrix:
    if kind == "lumped":
        diag = np.bincount(cells.ravel(), np.repeat(measure / w, w), minlength=n)
        return sp.diags(diag, format="csr")
    if kind == "consistent":
        # P1 Gram matrix on a simplex of dimension d = w - 1: |t| (1 + delta_ij) / ((d+1)(d+2)).
        denom = w * (w + 1)
        ii, jj = np.meshgrid(np.arange(w), np.arange(w), indexing="ij")
        local = (1.0 + (ii == jj)) / denom
        rows = cells[:, ii.ravel()].ravel()
        cols = cells[:, jj.ravel()].ravel()
        data = (measure[:, None] * local.ravel()[None, :]).ravel()
        return sp.csr_matrix((data, (rows, cols)), shape=(n, n))
    raise MeshError(f"mass must be 'lumped' or 'consistent', got {kind!r}")


def surface_cotangent_stiffness(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Cotangent stiffness of a triangle mesh.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    faces : (m, 3) int ndarray

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix
        Positive semidefinite; ``w_ij = (cot alpha_ij + cot beta_ij) / 2``.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    rows, cols, weights = [], [], []
    for c in range(3):  # corner c is opposite edge (a, b)
        a, b = faces[:, (c + 1) % 3], faces[:, (c + 2) % 3]
        ua = vertices[a] - vertices[faces[:, c]]
        ub = vertices[b] - vertices[faces[:, c]]
        cot = np.einsum("ij,ij->i", ua, ub) / np.linalg.norm(np.cross(ua, ub), axis=1)
        rows.append(a)
        cols.append(b)
        weights.append(0.5 * cot)
    return _assemble(
        len(vertices), np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    )


def surface_mass(vertices: np.ndarray, faces: np.ndarray, kind: MassKind = "lumped") -> sp.csr_matrix:
    """Mass matrix of linear finite elements on triangles.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    faces : (m, 3) int ndarray
    kind : {"lumped", "consistent"}
        ``"lumped"``: each vertex gets 1/3 of the area of its incident faces (barycentric).
        ``"consistent"``: ``|f|/12 * (1 + delta_ij)`` per face.

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    a = vertices[faces[:, 0]]
    area = 0.5 * np.linalg.norm(
        np.cross(vertices[faces[:, 1]] - a, vertices[faces[:, 2]] - a), axis=1
    )
    return _mass(len(vertices), faces, area, kind, 3)


def laplacian(
    mesh: TriMesh | TetMesh, mass: MassKind = "lumped"
) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Stiffness and mass matrices of a triangle or tetrahedral mesh.

    Parameters
    ----------
    mesh : TriMesh or TetMesh
        Checked for degenerate elements first (a clear :class:`MeshError` names them).
    mass : {"lumped", "consistent"}
        Which mass matrix to return; lumped by default, as in the paper.

    Returns
    -------
    stiffness : (n, n) scipy.sparse.csr_matrix
        Positive semidefinite cotangent stiffness.
    mass : (n, n) scipy.sparse.csr_matrix
        Lumped (diagonal) or consistent mass.
    """
    if mass not in ("lumped", "consistent"):
        raise MeshError(f"mass must be 'lumped' or 'consistent', got {mass!r}")
    if isinstance(mesh, TetMesh):
        mesh.check_elements()
        return (
            tet_cotangent_stiffness(mesh.vertices, mesh.tets),
            tet_mass(mesh.vertices, mesh.tets, mass),
        )
    if isinstance(mesh, TriMesh):
        mesh.check_elements()
        return (
            surface_cotangent_stiffness(mesh.vertices, mesh.faces),
            surface_mass(mesh.vertices, mesh.faces, mass),
        )
    raise MeshError(f"laplacian() takes a TriMesh or a TetMesh, got {type(mesh).__name__}")
