"""Uses of a correspondence: the supplementary's Alg. 1-3 and signal / segmentation transfer.

Naming: the SOURCE is M (shape 1), the TARGET is N (shape 2). ``C_NM`` is a ``(k_M, k_N)``
functional map taking functions on N to functions on M (pull-back through a point map ``M -> N``),
which is what Alg. 1 uses; ``C_MN`` goes the other way.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .basis import Basis
from .errors import VolFMapsError
from .mesh import TetMesh
from .operators import surface_mass
from .pointmap import fmap_to_pointmap

__all__ = [
    "boundary_fmap",
    "connectivity_transfer",
    "coordinate_extrapolation",
    "surface_match",
    "transfer_signal",
    "transfer_labels",
    "weighted_lstsq",
]


def weighted_lstsq(phi: np.ndarray, values: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Least squares ``argmin_x || W^(1/2) (phi x - values) ||``, the pseudo-inverse of the paper.

    Parameters
    ----------
    phi : (n, k) float ndarray
    values : (n,) or (n, c) float ndarray
    weights : (n,) float ndarray, optional
        Per-row weights (e.g. the lumped boundary mass, so the fit does not depend on how densely
        a region is sampled).

    Returns
    -------
    (k,) or (k, c) float ndarray
    """
    if weights is None:
        return np.linalg.lstsq(phi, values, rcond=None)[0]
    w = np.sqrt(np.asarray(weights, dtype=np.float64))
    vw = values * (w if values.ndim == 1 else w[:, None])
    return np.linalg.lstsq(phi * w[:, None], vw, rcond=None)[0]


def _boundary_weights(mesh: TetMesh) -> np.ndarray:
    surf = mesh.boundary.surface
    return np.asarray(surface_mass(surf.vertices, surf.faces).diagonal())


def boundary_fmap(
    source: TetMesh, target: TetMesh, basis_m: Basis, basis_n: Basis, p2p_boundary: np.ndarray
) -> np.ndarray:
    """Alg. 1, line 5: ``C = Phi_dM^+ T_pi(Phi_dN)`` from a boundary point map.

    Parameters
    ----------
    source, target : TetMesh
    basis_m, basis_n : Basis
        Volume bases of source and target.
    p2p_boundary : (nb_M,) int ndarray
        For each boundary vertex of the source (in ``source.boundary.vertex_ids`` order) the
        matching boundary vertex of the target (index into ``target.boundary.vertex_ids``).

    Returns
    -------
    (k_M, k_N) float ndarray
        ``C_NM``: functions on N to functions on M.
    """
    bm, bn = source.boundary.vertex_ids, target.boundary.vertex_ids
    p2p_boundary = np.asarray(p2p_boundary, dtype=np.int64)
    if p2p_boundary.shape != (len(bm),):
        raise VolFMapsError(f"the boundary map needs one entry per source boundary vertex ({len(bm)})")
    if p2p_boundary.min() < 0 or p2p_boundary.max() >= len(bn):
        raise VolFMapsError(f"boundary map entries must be in 0..{len(bn) - 1}")
    pulled = basis_n.functions[bn[p2p_boundary]]  # T_pi(Phi_dN): target functions on dM
    return weighted_lstsq(basis_m.functions[bm], pulled, _boundary_weights(source))


def connectivity_transfer(
    source: TetMesh, target: TetMesh, basis_m: Basis, basis_n: Basis, C_NM: np.ndarray
) -> TetMesh:
    """Alg. 1: the source tet mesh with coordinates ``Phi_M C Phi_N^+ x_N`` (placed in the target).

    ``Phi_N^+`` is the mass-weighted projection ``Phi_N^T A_N`` (the basis is A-orthonormal).

    Returns
    -------
    TetMesh
        Source connectivity, transferred vertex positions.
    """
    k_m, k_n = C_NM.shape
    coef_n = basis_n.functions[:, :k_n].T @ (basis_n.mass @ target.vertices)
    x = basis_m.functions[:, :k_m] @ (C_NM @ coef_n)
    return TetMesh(x, source.tets)


def coordinate_extrapolation(
    source: TetMesh,
    basis_m: Basis,
    boundary_positions: np.ndarray,
    k: int | None = None,
    weighting: str = "area",
) -> TetMesh:
    """Alg. 2: fit target boundary positions with the source's boundary traces, extend to the volume.

    Parameters
    ----------
    source : TetMesh
    basis_m : Basis
        Volume basis of the source.
    boundary_positions : (nb_M, 3) float ndarray
        ``T_pi(x_dN)``: for each source boundary vertex, the position of its target image.
    k : int, optional
        Number of basis functions (default: all).
    weighting : {"area", "none"}
        Least squares weighted by the lumped boundary area (default) or plain, as the reference.

    Returns
    -------
    TetMesh
    """
    bm = source.boundary.vertex_ids
    phi = basis_m.functions[:, : (k or basis_m.size)]
    weights = _boundary_weights(source) if weighting == "area" else None
    coef = weighted_lstsq(phi[bm], np.asarray(boundary_positions, float), weights)
    return TetMesh(phi @ coef, source.tets)


def surface_match(
    C_MN: np.ndarray,
    traces_m: np.ndarray,
    traces_n: np.ndarray,
) -> np.ndarray:
    """Alg. 3, line 7: nearest neighbours between ``Phi_dM C^T`` and ``Phi_dN``.

    Parameters
    ----------
    C_MN : (k_N, k_M) float ndarray
        Functions on M to functions on N.
    traces_m : (ns_M, k_M) float ndarray
        Source basis on the source surface vertices (boundary traces, or
        :meth:`SurfaceEmbedding.interpolate` of the basis for the original surface).
    traces_n : (ns_N, k_N) float ndarray
        Target basis on the target surface vertices.

    Returns
    -------
    (ns_N,) int ndarray
        For each target surface vertex, the matched source surface vertex.
    """
    return fmap_to_pointmap(C_MN, traces_m, traces_n)


def transfer_signal(
    values_m: np.ndarray, basis_m: Basis, basis_n: Basis, C_MN: np.ndarray
) -> np.ndarray:
    """Functional transfer of continuous data: ``Phi_N C Phi_M^T A_M f``.

    Parameters
    ----------
    values_m : (n_M,) or (n_M, c) float ndarray
        Functions on the source vertices (colours, weights, solid textures).
    basis_m, basis_n : Basis
    C_MN : (k_N, k_M) float ndarray

    Returns
    -------
    (n_N,) or (n_N, c) float ndarray
    """
    k_n, k_m = C_MN.shape
    coef = basis_m.functions[:, :k_m].T @ (basis_m.mass @ values_m)
    return basis_n.functions[:, :k_n] @ (C_MN @ coef)


def transfer_labels(
    labels_m: np.ndarray,
    p2p_nm: np.ndarray | None = None,
    basis_m: Basis | None = None,
    basis_n: Basis | None = None,
    C_MN: np.ndarray | None = None,
) -> np.ndarray:
    """Segmentation transfer of discrete labels.

    With a point map (``p2p_nm``: for each target vertex a source vertex) labels are copied; with
    bases and a functional map, each label's indicator is transferred functionally and the
    largest wins (smoother borders, no holes).

    Parameters
    ----------
    labels_m : (n_M,) int ndarray
    p2p_nm : (n_N,) int ndarray, optional
    basis_m, basis_n : Basis, optional
    C_MN : (k_N, k_M) float ndarray, optional

    Returns
    -------
    (n_N,) int ndarray
    """
    labels_m = np.asarray(labels_m)
    if p2p_nm is not None:
        return labels_m[np.asarray(p2p_nm, dtype=np.int64)]
    if basis_m is None or basis_n is None or C_MN is None:
        raise VolFMapsError("transfer_labels needs either a point map or two bases and a functional map")
    classes, inverse = np.unique(labels_m, return_inverse=True)
    onehot = sp.csr_matrix(
        (np.ones(len(labels_m)), (np.arange(len(labels_m)), inverse.ravel())),
        shape=(len(labels_m), len(classes)),
    ).toarray()
    scores = transfer_signal(onehot, basis_m, basis_n, C_MN)
    return classes[np.argmax(scores, axis=1)]
