"""Skin weights carried from the source surface to the target, with unreliable regions filled smoothly.

The idea is the one of Robust Weight Transfer (Abdrashitov et al. 2023). Weights are copied only where the
correspondence can be trusted. Elsewhere they are inpainted: the harmonic extension of the trusted
weights over the target mesh, which stays smooth and keeps the weights summing to one. Trust here is
round-trip consistency: a target vertex's match, mapped back, lands near the vertex again. A mirrored,
collapsed or torn region fails this test.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import VolFMapsError

__all__ = ["transfer_weights", "round_trip_reliable"]


def round_trip_reliable(result, tolerance: float = 0.03) -> np.ndarray:
    """(n_target_surface,) bool: the target vertices whose match maps back within ``tolerance`` times the
    target's bounding-box diagonal."""
    target = result.target_surface.vertices
    back = np.asarray(result.source_surface_map)[np.asarray(result.surface_map)]
    diagonal = float(np.linalg.norm(np.ptp(target, axis=0))) or 1.0
    return np.linalg.norm(target[back] - target, axis=1) <= tolerance * diagonal


def _graph_laplacian(n: int, faces: np.ndarray) -> sp.csr_matrix:
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = sp.csr_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n))
    A.data[:] = 1.0
    return (sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A).tocsr()


def transfer_weights(result, weights: np.ndarray, tolerance: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Skin weights of the source surface's vertices as weights of the target's.

    Parameters
    ----------
    result : MatchResult
    weights : (n_source_surface, b) float array-like
        One column per bone; rows need not be normalised.
    tolerance : float
        Round-trip distance, relative to the target's bounding-box diagonal, above which a target vertex's
        copied weights are not trusted and are inpainted instead (default 0.03).

    Returns
    -------
    target_weights : (n_target_surface, b) float ndarray
        Non-negative. Each row sums to 1 wherever the source's weights reach (rows of all zeros stay zero).
    reliable : (n_target_surface,) bool ndarray
        The vertices whose weights were copied; the others were filled from them.
    """
    W = np.asarray(weights, dtype=np.float64)
    n_source = len(result.source_surface_map)
    if W.ndim != 2 or W.shape[0] != n_source:
        raise VolFMapsError(f"weights must be (n_source_surface={n_source}, bones), got shape {W.shape}")
    if not np.isfinite(W).all():
        raise VolFMapsError("weights contain NaN or infinite values")
    copied = np.clip(W, 0.0, None)[np.asarray(result.surface_map)]
    reliable = round_trip_reliable(result, tolerance)
    target = result.target_surface
    out = copied.copy()
    unknown = np.flatnonzero(~reliable)
    known = np.flatnonzero(reliable)
    if unknown.size and known.size:
        L = _graph_laplacian(target.n_vertices, target.faces)
        # harmonic fill: L_uu x = -L_uk w_k; a tiny ridge keeps pieces with no trusted vertex solvable
        system = (L[unknown][:, unknown] + 1e-9 * sp.identity(unknown.size)).tocsc()
        rhs = -(L[unknown][:, known] @ copied[known])
        out[unknown] = spla.splu(system).solve(np.asarray(rhs))
        unreached = out[unknown].sum(axis=1) < 1e-6  # no path to a trusted vertex: keep the copy
        out[unknown[unreached]] = copied[unknown[unreached]]
    out = np.clip(out, 0.0, None)
    total = out.sum(axis=1, keepdims=True)
    np.divide(out, total, out=out, where=total > 1e-12)
    return out, reliable
