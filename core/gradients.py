"""Per-element gradients of linear (P1) functions, and the orientation operators built on them.

For a tet mesh the gradient of a P1 function is constant per tet; for a triangle mesh constant per
face. The orientation operators are the ones the functional-map energy uses to tell a shape from
its mirror image (a symmetric flip): on a surface ``g -> <n x grad f, grad g>`` (Ren et al.'s
orientation-preserving term), in a volume ``g -> <grad f1 x grad f2, grad g>``, the scalar triple
product, which changes sign under any reflection.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mesh import TetMesh, TriMesh
from .operators import _cross

__all__ = ["gradient_operator", "element_measures", "orientation_operator", "orientation_operators"]


def element_measures(mesh: TriMesh | TetMesh) -> np.ndarray:
    """(m,) float ndarray: face areas or (unsigned) tet volumes."""
    if isinstance(mesh, TetMesh):
        return np.abs(mesh.signed_volumes)
    return mesh.face_areas


def gradient_operator(mesh: TriMesh | TetMesh) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
    """Sparse operators giving the x, y, z components of the per-element gradient.

    Parameters
    ----------
    mesh : TriMesh or TetMesh

    Returns
    -------
    gx, gy, gz : (m, n) scipy.sparse.csr_matrix
        ``gx @ f`` is the x-component of ``grad f`` on each element.
    """
    v = mesh.vertices
    if isinstance(mesh, TetMesh):
        t = mesh.tets
        J = np.stack([v[t[:, i]] - v[t[:, 0]] for i in (1, 2, 3)], axis=2)  # columns are edges
        inv = np.linalg.inv(J)  # row r: gradient of barycentric coordinate r+1
        grads = np.concatenate([-inv.sum(axis=1, keepdims=True), inv], axis=1)  # (m, 4, 3)
        cells = t
    else:
        f = mesh.faces
        p = [v[f[:, i]] for i in range(3)]
        normal = _cross(p[1] - p[0], p[2] - p[0])
        twice_area = np.linalg.norm(normal, axis=1)
        n_hat = normal / twice_area[:, None]
        # grad of barycentric i = (n x e_i) / (2 area), e_i the edge opposite vertex i
        grads = np.stack(
            [_cross(n_hat, p[(i + 2) % 3] - p[(i + 1) % 3]) / twice_area[:, None] for i in range(3)],
            axis=1,
        )
        cells = f
    m, w = cells.shape
    rows = np.repeat(np.arange(m), w)
    shape = (m, len(v))
    return tuple(
        sp.csr_matrix((grads[:, :, c].ravel(), (rows, cells.ravel())), shape=shape) for c in range(3)
    )


def _element_to_vertex(mesh: TriMesh | TetMesh) -> sp.csr_matrix:
    """(n, m) operator integrating an element-constant field against each hat function."""
    cells = mesh.tets if isinstance(mesh, TetMesh) else mesh.faces
    w = cells.shape[1]
    meas = element_measures(mesh)
    m = len(cells)
    return sp.csr_matrix(
        (np.repeat(meas / w, w), (cells.ravel(), np.repeat(np.arange(m), w))),
        shape=(mesh.n_vertices, m),
    )


def orientation_operator(
    mesh: TriMesh | TetMesh,
    basis_functions: np.ndarray,
    f1: np.ndarray,
    f2: np.ndarray | None = None,
    grads: tuple | None = None,
) -> np.ndarray:
    """An orientation-sensitive operator on functions, in a basis.

    Parameters
    ----------
    mesh : TriMesh or TetMesh
    basis_functions : (n, k) float ndarray
    f1 : (n,) float ndarray
        A descriptor.
    f2 : (n,) float ndarray, optional
        A second descriptor (volumes only: the triple product needs two directions).
    grads : tuple of three (m, n) sparse matrices, optional
        :func:`gradient_operator` of the mesh, to reuse.

    Returns
    -------
    (k, k) float ndarray
        ``O[a, b] = int phi_a <u, grad phi_b>`` with ``u = n x grad f1`` (surface) or
        ``u = grad f1 x grad f2`` (volume); flips sign under a reflection of the mesh.
    """
    gx, gy, gz = grads if grads is not None else gradient_operator(mesh)
    g1 = np.column_stack([gx @ f1, gy @ f1, gz @ f1])
    if isinstance(mesh, TetMesh):
        if f2 is None:
            raise ValueError("a volumetric orientation operator needs two descriptors")
        g2 = np.column_stack([gx @ f2, gy @ f2, gz @ f2])
        u = _cross(g1, g2)
    else:
        v, f = mesh.vertices, mesh.faces
        normal = _cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        u = _cross(normal, g1)
    dphi = u[:, 0:1] * (gx @ basis_functions) + u[:, 1:2] * (gy @ basis_functions) + u[:, 2:3] * (
        gz @ basis_functions
    )
    return basis_functions.T @ (_element_to_vertex(mesh) @ dphi)


#: Elements x functions x descriptors per product in :func:`orientation_operators` (32 MB of float64).
_GROUP_ELEMENTS = 4_000_000


def orientation_operators(
    mesh: TriMesh | TetMesh,
    basis_functions: np.ndarray,
    descriptors: np.ndarray,
    partners: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`orientation_operator` of many descriptors at once, sharing the basis gradients.

    The basis functions' gradients and their element-to-vertex weighting are computed once, on a
    contiguous copy (the per-descriptor calls recompute them every time, on the strided slice the pipeline
    passes: on FAUST, 10 descriptors and 40 functions took 2.5 s that way against 0.6 s, measured with the
    test suite running beside).

    Parameters
    ----------
    mesh : TriMesh or TetMesh
    basis_functions : (n, k) float ndarray
    descriptors : (n, d) float ndarray
        ``f1`` of each operator.
    partners : (d,) int ndarray, optional
        Volumes only: operator ``j`` pairs descriptor ``j`` with descriptor ``partners[j]`` as ``f2``.

    Returns
    -------
    (d, k, k) float ndarray
        ``out[j]`` equals ``orientation_operator(mesh, basis_functions, descriptors[:, j], ...)``.
    """
    grads = gradient_operator(mesh)
    basis_functions = np.ascontiguousarray(basis_functions, dtype=np.float64)  # strided: 4x slower products
    descriptors = np.ascontiguousarray(descriptors, dtype=np.float64)
    g1 = np.stack([g @ descriptors for g in grads], axis=1)  # (m, 3, d)
    if isinstance(mesh, TetMesh):
        if partners is None:
            raise ValueError("volumetric orientation operators need a partner descriptor for each")
        g2 = g1[:, :, np.asarray(partners, dtype=np.int64)]
        u = np.cross(g1, g2, axis=1)
    else:
        v, f = mesh.vertices, mesh.faces
        normal = _cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        u = np.cross(normal[:, :, None], g1, axis=1)
    grad_phi = np.stack([g @ basis_functions for g in grads], axis=1)  # (m, 3, k)
    weighted = _element_to_vertex(mesh).T @ basis_functions  # (m, k): phi^T E2V = weighted^T
    m, k, d = len(u), basis_functions.shape[1], u.shape[2]
    out = np.empty((d, k, k))
    group = max(1, _GROUP_ELEMENTS // max(m * k, 1))  # descriptors per product: bounded memory on big tet meshes
    for start in range(0, d, group):
        part = u[:, :, start:start + group]
        directional = sum(part[:, c, :, None] * grad_phi[:, c, None, :] for c in range(3))  # (m, g, k)
        g = part.shape[2]
        out[start:start + g] = (weighted.T @ directional.reshape(m, g * k)).reshape(k, g, k).transpose(1, 0, 2)
    return out
