"""Point maps and functional maps: conversions both ways, and nearest neighbours in spectral space.

Conventions (as pyFM): ``C_12`` is a ``(k2, k1)`` functional map that transfers functions from
shape 1 to shape 2; it corresponds to a point map ``p2p_21`` of shape ``(n2,)`` giving, for every
vertex of shape 2, a vertex of shape 1 (functions move by pull-back: ``f2 = f1[p2p_21]``).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .errors import VolFMapsError
from .progress import Reporter

__all__ = [
    "nearest_neighbors",
    "pointmap_to_fmap",
    "fmap_to_pointmap",
    "spectral_embeddings",
    "pullback_matrix",
    "farthest_point_sampling",
    "sample_cell_masses",
    "NestedLeastSquares",
]

#: Up to this dimension a kd-tree is used; above it exact brute force by BLAS in chunks.
#: kd-trees degrade in 20-200 dimensions: on 36k-vertex spectral embeddings at 16 dimensions
#: scipy's takes 17 s on 2 threads, the BLAS search 3.3 s (``bench/bench_nearest_neighbors.py``).
KDTREE_MAX_DIM = 8

#: Brute-force searches of more query x point pairs than this run their products in float32.
FLOAT32_SEARCH_MIN = 4_000_000


def nearest_neighbors(
    queries: np.ndarray, points: np.ndarray, chunk: int | None = None, report: Reporter | None = None
) -> np.ndarray:
    """Index of the nearest row of ``points`` for every row of ``queries`` (Euclidean).

    Parameters
    ----------
    queries : (q, d) float ndarray
    points : (p, d) float ndarray
    chunk : int, optional
        Query rows per BLAS block in the brute-force path (default: about 128 MB of distances).

    Returns
    -------
    (q,) int ndarray
    """
    queries = np.ascontiguousarray(queries, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    if queries.shape[1] != points.shape[1]:
        raise VolFMapsError(f"dimension mismatch: queries {queries.shape}, points {points.shape}")
    if queries.shape[1] <= KDTREE_MAX_DIM:
        return cKDTree(points).query(queries, workers=-1)[1].astype(np.int64)
    # large searches run the products in float32 (twice the BLAS speed; distances of unit-scale
    # spectral embeddings stay resolved to ~1e-7, far below the gaps that decide a match)
    dtype = np.float32 if len(queries) * len(points) > FLOAT32_SEARCH_MIN else np.float64
    # |q - p|^2 = |q|^2 - 2 q.p + |p|^2, and |q|^2 does not change the argmin: one product of [q, 1] with
    # [-2 p, |p|^2] gives the rest, so the block is not passed over twice more (FAUST-size ZoomOut steps 25% faster)
    sq = np.einsum("ij,ij->i", points, points)
    points = np.hstack([-2.0 * points, sq[:, None]]).astype(dtype)
    queries = np.hstack([queries, np.ones((len(queries), 1))]).astype(dtype)
    out = np.empty(len(queries), dtype=np.int64)
    chunk = chunk or max(64, int(16_000_000 // max(len(points), 1)))
    for start in range(0, len(queries), chunk):
        if report is not None:
            report.check()
        out[start : start + chunk] = np.argmin(queries[start : start + chunk] @ points.T, axis=1)
    return out


def pullback_matrix(p2p_21: np.ndarray, n1: int) -> sp.csr_matrix:
    """(n2, n1) sparse matrix ``P`` with ``P f1 = f1[p2p_21]``."""
    p2p_21 = np.asarray(p2p_21, dtype=np.int64)
    n2 = len(p2p_21)
    return sp.csr_matrix((np.ones(n2), (np.arange(n2), p2p_21)), shape=(n2, n1))


def pointmap_to_fmap(
    p2p_21: np.ndarray,
    phi1: np.ndarray,
    phi2: np.ndarray,
    mass2: sp.spmatrix | None = None,
) -> np.ndarray:
    """Functional map ``C_12`` of a point map: ``C = Phi2^+ P Phi1``.

    Parameters
    ----------
    p2p_21 : (n2,) int ndarray
    phi1 : (n1, k1) float ndarray
    phi2 : (n2, k2) float ndarray
    mass2 : (n2, n2) sparse matrix, optional
        With it the pseudo-inverse is the mass-weighted projection ``Phi2^T A2`` (exact for an
        A2-orthonormal ``phi2``: the paper's ``Phi^+`` on a volume); without, least squares.

    Returns
    -------
    (k2, k1) float ndarray
    """
    pulled = phi1[np.asarray(p2p_21, dtype=np.int64)]
    if mass2 is not None:
        return phi2.T @ (mass2 @ pulled)
    return np.linalg.lstsq(phi2, pulled, rcond=None)[0]


def fmap_to_pointmap(
    C_12: np.ndarray,
    phi1: np.ndarray,
    phi2: np.ndarray,
    report: Reporter | None = None,
    features1: np.ndarray | None = None,
    features2: np.ndarray | None = None,
) -> np.ndarray:
    """Point map ``p2p_21`` of a functional map: nearest neighbour of ``Phi2`` rows in ``Phi1 C^T``.

    Parameters
    ----------
    C_12 : (k2, k1) float ndarray
    phi1 : (n1, k1) float ndarray
        Shape 1's functions (only the vertices that may be matched, e.g. boundary traces).
    phi2 : (n2, k2) float ndarray
    features1, features2 : (n1, d), (n2, d) float ndarrays, optional
        Corresponding functions appended to both embeddings (e.g. wave-kernel maps at landmarks, so the
        landmarks constrain every search), on the same rows as ``phi1`` and ``phi2``.

    Returns
    -------
    (n2,) int ndarray
        Indices into the rows of ``phi1``.
    """
    queries, points = spectral_embeddings(C_12, phi1, phi2, features1, features2)
    return nearest_neighbors(queries, points, report=report)


def spectral_embeddings(
    C_12: np.ndarray,
    phi1: np.ndarray,
    phi2: np.ndarray,
    features1: np.ndarray | None = None,
    features2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The two point sets a point map of ``C_12`` pairs: ``Phi2`` rows (queries) and ``Phi1 C^T`` rows.

    Returns
    -------
    queries : (n2, k2 [+ d]) float ndarray
    points : (n1, k2 [+ d]) float ndarray
        With the corresponding ``features`` appended when both are given.
    """
    k2, k1 = C_12.shape
    queries, points = phi2[:, :k2], phi1[:, :k1] @ C_12.T
    if features1 is not None and features2 is not None:
        queries, points = np.hstack([queries, features2]), np.hstack([points, features1])
    return queries, points


def farthest_point_sampling(
    points: np.ndarray, n_samples: int, first: int = 0
) -> np.ndarray:
    """Farthest-point samples of a point set (Euclidean), deterministic from ``first``.

    Parameters
    ----------
    points : (n, d) float ndarray
    n_samples : int
    first : int

    Returns
    -------
    (min(n_samples, n),) int ndarray
    """
    points = np.asarray(points, dtype=np.float64)
    points = points - points.mean(axis=0)  # centred: the expanded squared distances keep their digits
    n = len(points)
    n_samples = int(min(n_samples, n))
    chosen = np.empty(n_samples, dtype=np.int64)
    chosen[0] = first
    sq = np.einsum("ij,ij->i", points, points)
    dist = sq - 2.0 * (points @ points[first]) + sq[first]
    step = np.empty(n)
    for i in range(1, n_samples):  # one matrix-vector product per sample
        chosen[i] = int(np.argmax(dist))
        np.multiply(points @ points[chosen[i]], -2.0, out=step)
        step += sq
        step += sq[chosen[i]]
        np.minimum(dist, step, out=dist)
    return chosen


def sample_cell_masses(points: np.ndarray, samples: np.ndarray, mass: sp.spmatrix | np.ndarray) -> np.ndarray:
    """Mass of each sample's Voronoi cell: the lumped mass of the vertices nearest to it.

    These are the quadrature weights that turn a sum over samples into an integral over the shape
    (:func:`core.fmap.fast_zoomout`); a sample's own vertex mass would under-weight sparse regions.

    Parameters
    ----------
    points : (n, 3) float ndarray
        Vertex positions.
    samples : (s,) int ndarray
    mass : (n, n) sparse matrix or (n,) float ndarray
        Lumped mass (the diagonal is used).

    Returns
    -------
    (s,) float ndarray
        Sums to the total mass.
    """
    m = np.asarray(mass.diagonal() if sp.issparse(mass) else mass, dtype=np.float64)
    owner = cKDTree(points[samples]).query(points)[1]
    return np.bincount(owner, weights=m, minlength=len(samples))


class NestedLeastSquares:
    """Least-squares fits against the first ``k`` columns of one matrix, for every ``k``, from one QR.

    The first ``k`` columns of ``A = Q R`` are ``Q[:, :k] R[:k, :k]``, so each fit costs a product and a triangular
    solve instead of a fresh SVD (``np.linalg.lstsq``, 1.5 s of FAUST's drafted ZoomOuts). The fast ZoomOut fits
    every size against one sample matrix, the one-to-one rounds every round against one basis. A matrix whose
    leading columns are (nearly) dependent falls back to ``lstsq``, which handles rank deficiency.

    Parameters
    ----------
    A : (m, K) float ndarray
    """

    def __init__(self, A: np.ndarray) -> None:
        self.A = A
        self.Q, self.R = np.linalg.qr(A)
        diagonal = np.abs(np.diag(self.R))
        self.full_rank = A.shape[0] >= A.shape[1] and bool(diagonal.size) \
            and float(diagonal.min()) > 1e-10 * float(diagonal.max())

    def __call__(self, k: int, B: np.ndarray) -> np.ndarray:
        """(k, d): the least-squares solution ``X`` of ``A[:, :k] X = B`` for ``B`` (m, d)."""
        if not self.full_rank:
            return np.linalg.lstsq(self.A[:, :k], B, rcond=None)[0]
        return scipy.linalg.solve_triangular(self.R[:k, :k], self.Q[:, :k].T @ B)
