"""The k smallest eigenpairs of the generalised problem ``S phi = lambda A phi``.

Three methods, one contract (eigenvalues ascending, eigenvectors A-orthonormal, a canonical basis inside
clusters of repeated eigenvalues and deterministic signs (:func:`canonicalize`),
exact indicator functions for the null space of a mesh with several components):

``"dense"``
    LAPACK ``eigh`` on the dense matrices; used for small meshes (``n <= 2000``).
``"lanczos"`` (default above that)
    Shift-invert implicitly restarted Lanczos (ARPACK) on OUR factorisation of ``S - sigma A``:
    SuperLU in symmetric mode (minimum-degree ordering on ``A + A^T``, no pivoting), which has less
    than half the fill of scipy's default COLAMD ordering on tet meshes, so both the factorisation
    and each of the several hundred solves are 2-3x faster. See ``docs/eigensolver.md``.
``"eigsh"``
    The plain ``scipy.sparse.linalg.eigsh(S, k, M=A, sigma=sigma)`` baseline (ARPACK + SuperLU).

All of them run with an explicit BLAS thread count (threadpoolctl, when installed): several OpenBLAS
threads on the one-vector-at-a-time ARPACK path slow it down (measured in ``docs/eigensolver.md``).
"""

from __future__ import annotations

import os
import threading
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from .errors import SolverError
from .jsonable import jsonable
from .progress import CancelFlag, ProgressCallback, Reporter

__all__ = ["eigensolve", "eigensolve_in_child", "EigenResult", "component_labels", "blas_threads", "blas_controller",
           "canonicalize", "eigen_clusters"]

DENSE_LIMIT = 2000


@dataclass(frozen=True)
class EigenResult:
    """Eigenpairs and how they were obtained.

    Attributes
    ----------
    evals : (k,) float ndarray
        Ascending eigenvalues.
    evecs : (n, k) float ndarray
        A-orthonormal eigenvectors.
    method : str
        The method that produced them.
    info : dict
        Solver statistics (cycles, residuals, timings).
    """

    evals: np.ndarray
    evecs: np.ndarray
    method: str
    info: dict


_CONTROLLER: list = []
_CONTROLLER_LOCK = threading.Lock()


def blas_controller():
    """The process's threadpoolctl controller, made once; None without threadpoolctl.

    Making one walks the loaded libraries (``dl_iterate_phdr``) holding the dynamic loader's lock while it calls
    back into Python; a thread importing an extension module at that moment holds the GIL and waits for that lock,
    so the two wait for each other forever (a FAUST match hung so while its background threads imported
    fast-simplification). :func:`core.match` makes it before it starts any thread; every later limit reuses it.
    """
    with _CONTROLLER_LOCK:
        if not _CONTROLLER:
            try:
                from threadpoolctl import ThreadpoolController
            except ImportError:  # pragma: no cover - threadpoolctl ships with the add-on
                _CONTROLLER.append(None)
            else:
                _CONTROLLER.append(ThreadpoolController())
        return _CONTROLLER[0]


def blas_threads(n: int | None):
    """Context manager limiting BLAS/OpenMP threads to ``n`` (no-op for None or without threadpoolctl), through
    :func:`blas_controller`."""
    controller = None if n is None else blas_controller()
    if controller is None:
        return nullcontext()
    return controller.limit(limits=int(n))


def component_labels(S: sp.spmatrix) -> tuple[int, np.ndarray]:
    """Connected components of the sparsity graph of ``S`` (explicit zeros count as edges).

    Parameters
    ----------
    S : (n, n) sparse matrix

    Returns
    -------
    n_components : int
    labels : (n,) int ndarray
        Component of each vertex, numbered in order of their lowest vertex.
    """
    S = sp.csr_matrix(S)
    pattern = sp.csr_matrix((np.ones_like(S.data), S.indices, S.indptr), shape=S.shape)
    return connected_components(pattern, directed=False)


def _default_sigma(S: sp.spmatrix, A: sp.spmatrix) -> float:
    """A negative shift, small against the spectrum, so ``S - sigma A`` is positive definite.

    Scaled by the median of ``S_ii / A_ii`` (the order of the mesh's largest eigenvalues), not its maximum: one
    sliver's vertex has a huge ratio, and a shift at -1e-5 times that lies hundreds of wanted eigenvalues away
    (a decimated 8k-vertex proxy: sigma -286,000 against lambda_200 = 1,305; 5,840 solves and 38 s for 200
    eigenpairs, against 503 solves and 2.2 s with the median).
    """
    ratio = S.diagonal() / np.maximum(A.diagonal(), 1e-300)
    return -1e-5 * float(np.median(ratio))


def _unpivoted_splu(M: sp.spmatrix):
    """SuperLU with a symmetric minimum-degree ordering and no pivoting (raises RuntimeError when singular)."""
    return spla.splu(sp.csc_matrix(M), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                     options={"SymmetricMode": True})


def _symmetric_lu(M: sp.spmatrix):
    """SuperLU of a symmetric positive definite matrix: symmetric ordering, no pivoting."""
    try:
        return _unpivoted_splu(M)
    except RuntimeError as exc:
        raise SolverError(
            f"could not factorise S - sigma*A ({exc}); the operator is singular, which means a "
            "degenerate mesh (check_elements() finds it) or a shift equal to an eigenvalue"
        ) from None


class _MassOps:
    """A-inner products, fast when the mass is diagonal (lumped)."""

    def __init__(self, A: sp.spmatrix):
        self.A = sp.csr_matrix(A)
        off = self.A - sp.diags(self.A.diagonal())
        self.diagonal = self.A.diagonal() if off.count_nonzero() == 0 else None

    def apply(self, X: np.ndarray) -> np.ndarray:
        if self.diagonal is not None:
            return X * self.diagonal[:, None]
        return self.A @ X

    def normalize(self, X: np.ndarray) -> np.ndarray:
        """Scale each column to unit A-norm."""
        return X / np.sqrt(np.einsum("ij,ij->j", X, self.apply(X)))


#: Eigenvalues closer than this (relative) form one cluster whose eigenvectors only span a subspace.
CLUSTER_RTOL = 1e-5
#: Seed of the fixed reference functions that pick the canonical vectors (see :func:`canonicalize`).
REFERENCE_SEED = 20211


def reference_functions(n: int, k: int) -> np.ndarray:
    """(n, k) fixed pseudo-random functions, the same on every machine for the same n and k."""
    return np.random.default_rng(REFERENCE_SEED).standard_normal((k, n)).T  # column j independent of k


def eigen_clusters(evals: np.ndarray, rtol: float = CLUSTER_RTOL) -> list[np.ndarray]:
    """Index groups of consecutive (ascending) eigenvalues closer than ``rtol`` relative to their size.

    Parameters
    ----------
    evals : (k,) float ndarray
        Ascending.
    rtol : float

    Returns
    -------
    list of int ndarrays
        Each group's indices, in order; a simple eigenvalue is a group of one.
    """
    evals = np.asarray(evals, dtype=np.float64)
    if evals.size == 0:
        return []
    scale = np.maximum(np.abs(evals[1:]), 1e-12 * max(float(np.abs(evals).max()), 1e-300))
    breaks = np.flatnonzero(np.diff(evals) > rtol * scale) + 1
    return np.split(np.arange(evals.size), breaks)


def canonicalize(evals: np.ndarray, evecs: np.ndarray, mass: _MassOps, start: int = 0) -> np.ndarray:
    """The canonical eigenvectors: in each cluster of near-equal eigenvalues, the A-orthonormal basis of
    the cluster's subspace nearest to fixed reference functions (orthogonal Procrustes), which also
    fixes every sign.

    An eigen-solver returns any orthonormal basis of a repeated eigenvalue's eigenspace, and which one
    depends on the BLAS kernels of the machine; signs of simple eigenvectors are arbitrary too. Rotating
    each cluster to the fixed references makes the result a function of the subspaces alone (as long as
    a cluster is not cut by ``k``), so the same mesh gives the same basis everywhere.

    Parameters
    ----------
    evals : (k,) float ndarray
    evecs : (n, k) float ndarray
        A-orthonormal.
    mass : _MassOps
    start : int
        Columns before it (the exact null space) are left as they are.

    Returns
    -------
    (n, k) float ndarray
    """
    out = np.array(evecs)
    n, k = evecs.shape
    R = reference_functions(n, k)
    for group in eigen_clusters(evals[start:]):
        idx = group + start
        V = out[:, idx]
        M = V.T @ mass.apply(R[:, idx])
        U, _, Wt = np.linalg.svd(M)
        out[:, idx] = V @ (U @ Wt)
    return out


def _apply_null_space(
    evals: np.ndarray, evecs: np.ndarray, labels: np.ndarray, n_comp: int, mass: _MassOps
) -> tuple[np.ndarray, np.ndarray]:
    """Replace the first ``n_comp`` eigenpairs by exact, normalised component indicators."""
    c = min(n_comp, evecs.shape[1])
    E = np.zeros((evecs.shape[0], n_comp))
    E[np.arange(evecs.shape[0]), labels] = 1.0
    norms = np.sqrt(np.einsum("ij,ij->j", E, mass.apply(E)))
    E /= norms
    rest = evecs[:, c:]
    rest = rest - E @ (E.T @ mass.apply(rest))
    evecs = np.column_stack([E[:, :c], rest])
    evals = np.concatenate([np.zeros(c), evals[c:]])
    return evals, evecs


def eigensolve(
    S: sp.spmatrix,
    A: sp.spmatrix,
    k: int,
    *,
    method: str = "auto",
    sigma: float | None = None,
    tol: float = 1e-9,
    max_cycles: int = 40,
    threads: int | None = None,
    seed: int = 0,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
) -> EigenResult:
    """The ``k`` smallest eigenpairs of ``S phi = lambda A phi``.

    Parameters
    ----------
    S : (n, n) sparse matrix
        Symmetric positive semidefinite stiffness.
    A : (n, n) sparse matrix
        Symmetric positive definite mass (lumped or consistent).
    k : int
        Number of eigenpairs, ``1 <= k < n``.
    method : {"auto", "dense", "lanczos", "eigsh"}
        See the module documentation; ``"auto"`` is dense up to 2000 vertices, lanczos above.
    sigma : float, optional
        Shift for shift-invert; by default a small negative number relative to the spectrum.
    tol : float
        Relative residual ``||S x - lambda A x|| / (||S x|| + |lambda| ||A x||)`` to reach.
    max_cycles : int
        ARPACK iterations allowed, in units of ``n``, before giving up with :class:`SolverError`.
    threads : int, optional
        BLAS threads; default: all cores for dense, 1 for the Lanczos methods.
    seed : int
        Seed of the random start vector (results do not depend on it beyond round-off).
    progress, cancel
        See :mod:`core.progress`.

    Returns
    -------
    EigenResult
    """
    report = Reporter(progress, cancel)
    S = sp.csr_matrix(S, dtype=np.float64)
    A = sp.csr_matrix(A, dtype=np.float64)
    n = S.shape[0]
    if S.shape != (n, n) or A.shape != (n, n):
        raise SolverError(f"S and A must be square and of the same size, got {S.shape} and {A.shape}")
    k = int(k)
    if not 1 <= k < n:
        raise SolverError(
            f"asked for {k} eigenpairs of a {n}-vertex operator; k must be between 1 and {n - 1}: "
            "use a smaller k or a finer mesh"
        )
    if not (np.isfinite(S.data).all() and np.isfinite(A.data).all()):
        raise SolverError("the operator has NaN or infinite entries: check the mesh for degenerate elements")
    if (A.diagonal() <= 0).any():
        raise SolverError(
            f"{int((A.diagonal() <= 0).sum())} vertices have zero mass (they belong to no element); "
            "remove unreferenced vertices first"
        )
    if method == "auto":
        method = "dense" if n <= DENSE_LIMIT else "lanczos"
    if method not in ("dense", "lanczos", "eigsh"):
        raise SolverError(f"method must be 'auto', 'dense', 'lanczos' or 'eigsh', got {method!r}")
    if threads is None:
        threads = (os.cpu_count() or 1) if method == "dense" else 1
    if sigma is None:
        sigma = _default_sigma(S, A)
    mass = _MassOps(A)
    n_comp, labels = component_labels(S)

    report(0.0, f"eigen-solve: {k} eigenpairs of {n} vertices ({method})")
    with blas_threads(threads):
        if method == "dense":
            evals, evecs = la.eigh(S.toarray(), A.toarray(), subset_by_index=[0, k - 1])
            info: dict = {}
        elif method == "eigsh":
            try:
                evals, evecs = spla.eigsh(S, k, M=A, sigma=sigma, which="LM")
            except spla.ArpackNoConvergence as exc:
                raise SolverError(f"ARPACK did not converge: {exc}; try method='lanczos'") from None
            info = {}
            evecs = mass.normalize(evecs[:, np.argsort(evals)])
            evals = np.sort(evals)
        else:
            evals, evecs, info = _arpack_shift_invert(
                S, mass, k, sigma, tol, max_cycles, seed, report
            )
    order = np.argsort(evals, kind="stable")
    evals, evecs = evals[order], evecs[:, order]
    evals, evecs = _apply_null_space(evals, evecs, labels, n_comp, mass)
    evecs = canonicalize(evals, evecs, mass, start=min(n_comp, k))
    info.update(n_components=int(n_comp), sigma=float(sigma), threads=threads)
    report(1.0, "eigen-solve done")
    return EigenResult(np.ascontiguousarray(evals), np.ascontiguousarray(evecs), method, info)


def _count_below(S: sp.csr_matrix, A: sp.spmatrix, mu: float) -> int | None:
    """How many eigenvalues of ``S phi = lambda A phi`` lie below ``mu`` (Sylvester's law of inertia).

    The symmetric, unpivoted factorisation of ``S - mu A`` is ``L D L^T`` up to a symmetric permutation, and the
    number of negative pivots in ``D`` is the number of eigenvalues below ``mu``. None when the factorisation
    pivoted (its pivots then do not count eigenvalues) or failed.
    """
    try:
        lu = _unpivoted_splu(S - mu * A)
    except RuntimeError:
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    return int(np.sum(lu.U.diagonal() < 0))


#: Rounds of deflated solves when the inertia count shows that Lanczos missed eigenvalues.
MAX_DEFLATION_ROUNDS = 3


def _arpack_shift_invert(
    S: sp.csr_matrix,
    mass: _MassOps,
    k: int,
    sigma: float,
    tol: float,
    max_cycles: int,
    seed: int,
    report: Reporter,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """ARPACK (implicitly restarted Lanczos) in shift-invert mode on our own factorisation.

    Same algorithm as ``eigsh(S, k, M=A, sigma=sigma)``, but the factorisation of
    ``S - sigma A`` is SuperLU in symmetric mode with a minimum-degree ordering of ``A + A^T``
    (less than half the fill of scipy's default COLAMD on tet meshes, so factorising and every
    solve are faster), and the start vector is seeded.

    Lanczos can miss a copy of a multiple eigenvalue (a symmetric shape's: on an icosphere with 2,562 vertices,
    one of the seven l = 3 eigenvalues, depending on the shift), and then returns the next eigenvalue
    instead. So the result is checked: the inertia of ``S - mu A`` just above the k-th eigenvalue found
    counts the eigenvalues below it (:func:`_count_below`); while some are missing, ARPACK runs again on the
    operator deflated of the eigenvectors found, and the k smallest of all are kept.
    """
    n = S.shape[0]
    report(0.02, "factorising S - sigma*A")
    lu = _symmetric_lu(S - sigma * mass.A)
    report(0.2, "Lanczos iterations")
    calls = [0]
    found = np.zeros((n, 0))

    def solve(x: np.ndarray) -> np.ndarray:
        calls[0] += 1
        if calls[0] % 64 == 0:
            report.check()
        y = lu.solve(x)
        if found.shape[1]:  # deflated: the A-orthogonal complement of the eigenvectors already found
            y = y - found @ (found.T @ mass.apply(y[:, None])[:, 0])
        return y

    def arpack(count: int, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        op = spla.LinearOperator((n, n), matvec=solve, dtype=np.float64)
        try:
            return spla.eigsh(S, count, M=mass.A, sigma=sigma, which="LM", OPinv=op, v0=start,
                              tol=tol * 1e-3, maxiter=max(max_cycles, 1) * n)
        except spla.ArpackNoConvergence as exc:
            raise SolverError(
                f"the eigen-solver did not converge ({exc}); the mesh may have very badly shaped "
                "elements: re-tetrahedralise with a finer preset, or ask for fewer eigenpairs"
            ) from None

    rng = np.random.default_rng(seed)
    evals, evecs = arpack(k, rng.standard_normal(n))
    order = np.argsort(evals)
    evals, evecs = evals[order], mass.normalize(evecs[:, order])
    rounds = 0
    for _ in range(MAX_DEFLATION_ROUNDS):
        mu = evals[-1] + 1e-7 * max(abs(evals[-1]), abs(sigma))
        below = _count_below(S, mass.A, mu)
        missing = 0 if below is None else below - int(np.sum(evals < mu))
        if missing <= 0 or k + missing >= n:
            break
        rounds += 1
        report(0.9, f"Lanczos missed {missing} eigenvalue(s); deflated solve")
        found = evecs
        more_vals, more_vecs = arpack(min(missing + 2, n - k - 1), rng.standard_normal(n))
        found = np.zeros((n, 0))
        evals = np.concatenate([evals, more_vals])
        evecs = np.column_stack([evecs, mass.normalize(more_vecs)])
        order = np.argsort(evals, kind="stable")[:k]
        evals, evecs = evals[order], evecs[:, order]
    info = {"solves": calls[0], "fill": int(lu.L.nnz + lu.U.nnz), "deflated_rounds": rounds}
    return evals, evecs, info


def _eigensolve_arrays(S_data, S_indices, S_indptr, A_data, A_indices, A_indptr, n: int, k: int,
                       method: str) -> tuple[dict, dict]:
    """:func:`eigensolve` on CSR parts, for :func:`eigensolve_in_child`'s child process."""
    S = sp.csr_matrix((S_data, S_indices, S_indptr), shape=(n, n))
    A = sp.csr_matrix((A_data, A_indices, A_indptr), shape=(n, n))
    res = eigensolve(S, A, k, method=method)
    return {"evals": res.evals, "evecs": res.evecs}, {"method": res.method, "info": jsonable(res.info)}


def eigensolve_in_child(
    S: sp.spmatrix,
    A: sp.spmatrix,
    k: int,
    *,
    method: str = "auto",
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
) -> EigenResult:
    """:func:`eigensolve` in a child process (:mod:`core.child_process`): a crash in ARPACK or SuperLU becomes
    a :class:`core.ChildProcessFailed`, a cancel ends the child within 0.1 s, and two solves can
    run at the same time on two cores (each Lanczos solve uses one BLAS thread). The same numbers as in
    process; about 0.5 s more for starting the child."""
    from .child_process import call_in_child

    report = Reporter(progress, cancel)
    S, A = sp.csr_matrix(S, dtype=np.float64), sp.csr_matrix(A, dtype=np.float64)
    report(0.0, "eigenbasis (child process)")
    arrays = {"S_data": S.data, "S_indices": S.indices, "S_indptr": S.indptr,
              "A_data": A.data, "A_indices": A.indices, "A_indptr": A.indptr}
    out, info = call_in_child("eigen", "_eigensolve_arrays", arrays, {"n": S.shape[0], "k": int(k), "method": method},
                              report, "the eigenbasis")
    report(1.0, "eigenbasis done")
    return EigenResult(out["evals"], out["evecs"], info["method"], {**info["info"], "child_process": True})
