"""Spectral comparison metrics of the supplementary (Sec. B and D) and Dijkstra geodesics (Sec. C).

Conventions: a functional map ``C`` maps coefficients on M to coefficients on N, so it is
``(k_N, k_M)``; eigenvalue vectors are ascending.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from .errors import VolFMapsError
from .mesh import TetMesh, TriMesh

__all__ = [
    "eigenvalue_relative_difference",
    "offsets",
    "offset_difference",
    "weyl_compensate",
    "spectrum_comparison",
    "fmap_orthogonality",
    "fmap_laplacian_commutativity",
    "boundary_trace_reconstruction_error",
    "edge_graph",
    "geodesic_distances",
    "geodesic_distortion",
]


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    k = min(len(a), len(b))
    if k == 0:
        raise VolFMapsError("eigenvalue vectors are empty")
    return a[:k], b[:k]


def eigenvalue_relative_difference(evals_m: np.ndarray, evals_n: np.ndarray) -> np.ndarray:
    """``|lambda_M,i - lambda_N,i| / lambda_M,i`` for the non-zero eigenvalues.

    Parameters
    ----------
    evals_m, evals_n : (k,) float ndarray
        Ascending spectra; compared up to the shorter length.

    Returns
    -------
    (k',) float ndarray
        One value per index with ``lambda_M,i > 0`` (the zero eigenvalues are skipped).
    """
    a, b = _pair(evals_m, evals_n)
    nz = np.abs(a) > 1e-12 * max(np.abs(a).max(), 1e-300)
    return np.abs(a[nz] - b[nz]) / np.abs(a[nz])


def offsets(evals: np.ndarray) -> np.ndarray:
    """Eq. (13)-(14): consecutive differences ``lambda_i - lambda_{i-1}``, (k,) -> (k-1,)."""
    return np.diff(np.asarray(evals, dtype=np.float64))


def offset_difference(evals_m: np.ndarray, evals_n: np.ndarray) -> np.ndarray:
    """Eq. (12): ``|off(lambda_M) - off(lambda_N)|``, (k-1,) float ndarray."""
    a, b = _pair(evals_m, evals_n)
    return np.abs(offsets(a) - offsets(b))


def weyl_compensate(evals: np.ndarray, dimension: int) -> np.ndarray:
    """Weyl-law compensation: ``lambda^(d/2)`` grows linearly in the index on a d-manifold.

    Parameters
    ----------
    evals : (k,) float ndarray
        Eigenvalues of a shape rescaled to unit volume (d=3) or unit area (d=2).
    dimension : {2, 3}

    Returns
    -------
    (k,) float ndarray
        ``lambda`` itself for surfaces, ``sqrt(lambda^3)`` for volumes.
    """
    if dimension not in (2, 3):
        raise VolFMapsError(f"dimension must be 2 (surface) or 3 (volume), got {dimension}")
    lam = np.clip(np.asarray(evals, dtype=np.float64), 0.0, None)
    return lam ** (dimension / 2.0)


def spectrum_comparison(
    mesh_m: TriMesh | TetMesh, mesh_n: TriMesh | TetMesh, k: int = 100
) -> dict[str, np.ndarray]:
    """Rescale two meshes (unit volume / unit area), compute k eigenvalues, compare them.

    Parameters
    ----------
    mesh_m, mesh_n : TriMesh or TetMesh
        Both of the same kind.
    k : int

    Returns
    -------
    dict
        ``evals_m``, ``evals_n`` (rescaled), ``relative``, ``offset``, and the Weyl-compensated
        ``relative_weyl``, ``offset_weyl``.
    """
    from .basis import eigen_basis

    if type(mesh_m) is not type(mesh_n):
        raise VolFMapsError("compare two surfaces or two tet meshes, not one of each")
    dim = 3 if isinstance(mesh_m, TetMesh) else 2
    scaled = [
        (m.scaled_to_unit_volume() if dim == 3 else m.scaled_to_unit_area())[0]
        for m in (mesh_m, mesh_n)
    ]
    em, en = (eigen_basis(m, k).evals for m in scaled)
    wm, wn = weyl_compensate(em, dim), weyl_compensate(en, dim)
    return {
        "evals_m": em,
        "evals_n": en,
        "relative": eigenvalue_relative_difference(em, en),
        "offset": offset_difference(em, en),
        "relative_weyl": eigenvalue_relative_difference(wm, wn),
        "offset_weyl": offset_difference(wm, wn),
    }


def fmap_orthogonality(C: np.ndarray) -> float:
    """Eq. (16): ``||C^T C - I||_F / ||I||_F`` for a (k_N, k_M) functional map."""
    C = np.asarray(C, dtype=np.float64)
    eye = np.eye(C.shape[1])
    return float(np.linalg.norm(C.T @ C - eye) / np.linalg.norm(eye))


def fmap_laplacian_commutativity(C: np.ndarray, evals_m: np.ndarray, evals_n: np.ndarray) -> float:
    """Eq. (16): ``||C Lambda_M - Lambda_N C||_F / ||C Lambda_M||_F``.

    Parameters
    ----------
    C : (k_N, k_M) float ndarray
    evals_m : (k_M,) float ndarray
    evals_n : (k_N,) float ndarray
    """
    C = np.asarray(C, dtype=np.float64)
    lm = np.asarray(evals_m, dtype=np.float64)[: C.shape[1]]
    ln = np.asarray(evals_n, dtype=np.float64)[: C.shape[0]]
    if len(lm) != C.shape[1] or len(ln) != C.shape[0]:
        raise VolFMapsError(f"C is {C.shape} but the spectra have {len(evals_n)} and {len(evals_m)} values")
    cl = C * lm[None, :]
    size = np.linalg.norm(cl)
    # a map that sends every function to a constant (a collapsed point map) has no commutativity to speak of
    return float(np.linalg.norm(cl - ln[:, None] * C) / size) if size > 0 else float("nan")


def boundary_trace_reconstruction_error(
    traces: np.ndarray, surface_basis: np.ndarray, surface_mass: sp.spmatrix
) -> np.ndarray:
    """Eq. (19): how well boundary traces of volume eigenfunctions span the surface eigenbasis.

    ``Psi' = Phi_dM Phi_dM^+ Psi`` with the pseudo-inverse taken in the surface's mass inner
    product (an A-orthogonal projection), so for an A-orthonormal ``Psi`` every error
    ``int (psi_i - psi'_i)^2`` lies in [0, 1] and cannot grow when traces are added.

    Parameters
    ----------
    traces : (nb, k) float ndarray
        Volume eigenfunctions restricted to the boundary vertices.
    surface_basis : (nb, k) float ndarray
        Surface eigenfunctions, A-orthonormal.
    surface_mass : (nb, nb) sparse matrix

    Returns
    -------
    (k,) float ndarray
        One error per surface eigenfunction.
    """
    A = sp.csr_matrix(surface_mass)
    G = traces.T @ (A @ traces)
    coef = np.linalg.lstsq(G, traces.T @ (A @ surface_basis), rcond=1e-12)[0]
    resid = surface_basis - traces @ coef
    return np.einsum("ij,ij->j", resid, A @ resid)


def edge_graph(mesh: TriMesh | TetMesh) -> sp.csr_matrix:
    """Symmetric sparse graph of mesh edges weighted by Euclidean length, (n, n)."""
    e = mesh.edges()
    w = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
    n = mesh.n_vertices
    g = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]),
                                                np.concatenate([e[:, 1], e[:, 0]]))), shape=(n, n))
    return g.tocsr()


def geodesic_distances(mesh: TriMesh | TetMesh, sources: np.ndarray | int) -> np.ndarray:
    """Dijkstra distances along mesh edges (the supplementary's d_S, through the volume for tets).

    Parameters
    ----------
    mesh : TriMesh or TetMesh
        A TetMesh gives distances through the volume; its ``boundary.surface`` along the surface.
    sources : int or (s,) int ndarray

    Returns
    -------
    (s, n) float ndarray
        ``inf`` for vertices in other components.
    """
    src = np.atleast_1d(np.asarray(sources, dtype=np.int64))
    if src.size and (src.min() < 0 or src.max() >= mesh.n_vertices):
        raise VolFMapsError(f"source vertices must be in 0..{mesh.n_vertices - 1}")
    return dijkstra(edge_graph(mesh), directed=False, indices=src)


def geodesic_distortion(
    dist_m: np.ndarray, dist_n: np.ndarray, pairs: np.ndarray
) -> np.ndarray:
    """Eq. (17)/(18): ``|d_M(x, y) - d_N(pi x, pi y)| / d_M(x, y)`` for point pairs.

    Parameters
    ----------
    dist_m : (s, n_M) float ndarray
        Distances on M from source vertices ``x`` (rows) to all vertices.
    dist_n : (s, n_N) float ndarray
        Distances on N from ``pi(x)`` (same rows) to all vertices.
    pairs : (p, 3) int ndarray
        Rows ``(row, y, pi_y)``: the source row, a vertex ``y`` of M and its image on N.

    Returns
    -------
    (p,) float ndarray
    """
    r, y, py = pairs[:, 0], pairs[:, 1], pairs[:, 2]
    dm = dist_m[r, y]
    dn = dist_n[r, py]
    ok = dm > 0
    return np.abs(dm[ok] - dn[ok]) / dm[ok]
