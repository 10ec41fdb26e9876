"""Function bases on meshes: LBO eigenfunctions, CMH and Orthoprods.

A :class:`Basis` is ``(n, k)`` functions that are orthonormal in the mass inner product
``<f, g> = f^T A g``, with their eigenvalues (or, for the added functions of CMH and
Orthoprods, their Rayleigh quotients ``f^T S f``), and the stiffness and mass they came from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations_with_replacement

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp

from .eigen import EigenResult, eigensolve, eigensolve_in_child
from .errors import VolFMapsError
from .mesh import TetMesh, TriMesh
from .operators import MassKind, laplacian
from .progress import CancelFlag, ProgressCallback

__all__ = [
    "Basis",
    "eigen_basis",
    "cmh_basis",
    "orthoprods_basis",
    "lbo_basis",
    "cmh_from_lbo",
    "orthoprods_from_lbo",
]


@dataclass(frozen=True, eq=False)
class Basis:
    """A mass-orthonormal function basis on the vertices of a mesh.

    Attributes
    ----------
    functions : (n, k) float ndarray
        Column ``i`` is basis function ``i``; ``functions.T @ mass @ functions == I``.
    evals : (k,) float ndarray
        Eigenvalues for LBO eigenfunctions; for added functions (CMH coordinates, Orthoprods
        products) their Rayleigh quotient ``f^T S f``, flagged False in ``exact_evals``.
    mass : (n, n) scipy.sparse.csr_matrix
    stiffness : (n, n) scipy.sparse.csr_matrix
    kind : str
        ``"lbo"``, ``"cmh"`` or ``"orthoprods"``.
    exact_evals : (k,) bool ndarray
        True where ``evals[i]`` is an eigenvalue of ``S phi = lambda A phi``.
    info : dict
        How the basis was computed (solver statistics).
    """

    functions: np.ndarray
    evals: np.ndarray
    mass: sp.csr_matrix
    stiffness: sp.csr_matrix
    kind: str = "lbo"
    exact_evals: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.exact_evals is None:
            object.__setattr__(self, "exact_evals", np.ones(len(self.evals), dtype=bool))

    @property
    def evecs(self) -> np.ndarray:
        """(n, k) float ndarray: alias of :attr:`functions`."""
        return self.functions

    @property
    def size(self) -> int:
        """Number of functions k."""
        return int(self.functions.shape[1])

    @property
    def n_vertices(self) -> int:
        """Number of vertices n."""
        return int(self.functions.shape[0])

    def truncated(self, k: int) -> Basis:
        """The first ``k`` functions."""
        if not 1 <= k <= self.size:
            raise VolFMapsError(f"cannot keep {k} functions of a basis of {self.size}; use 1..{self.size}")
        return Basis(self.functions[:, :k], self.evals[:k], self.mass, self.stiffness, self.kind,
                     self.exact_evals[:k], self.info)

    def scaled(self, factor: float, dimension: int) -> Basis:
        """The same basis on the domain scaled by ``factor`` in length (no eigen-solve).

        Scaling a ``dimension``-dimensional domain (2: a surface, 3: a volume) by ``factor`` multiplies the
        lumped mass by ``factor ** dimension``, the cotangent stiffness by ``factor ** (dimension - 2)`` and
        the eigenvalues by ``factor ** -2``; the functions, mass-orthonormal, shrink by
        ``factor ** (-dimension / 2)``.
        """
        factor = float(factor)
        if not (np.isfinite(factor) and factor > 0) or dimension not in (2, 3):
            raise VolFMapsError(f"a basis is scaled by a positive length factor on a surface or a volume, "
                                f"got factor {factor} and dimension {dimension}")
        return Basis(self.functions * factor ** (-dimension / 2), self.evals * factor ** -2.0,
                     (self.mass * factor ** dimension).tocsr(), (self.stiffness * factor ** (dimension - 2)).tocsr(),
                     self.kind, self.exact_evals, {**self.info, "scaled_by": factor})

    def project(self, values: np.ndarray) -> np.ndarray:
        """Coefficients ``Phi^T A f`` of functions on the vertices.

        Parameters
        ----------
        values : (n,) or (n, c) float ndarray

        Returns
        -------
        (k,) or (k, c) float ndarray
        """
        return self.functions.T @ (self.mass @ values)

    def reconstruct(self, coefficients: np.ndarray) -> np.ndarray:
        """Functions ``Phi c`` from coefficients: (k,) or (k, c) -> (n,) or (n, c)."""
        return self.functions @ coefficients

    def boundary_trace(self, vertex_ids: np.ndarray) -> np.ndarray:
        """Restriction of the functions to some vertices (e.g. the boundary of a tet mesh).

        Parameters
        ----------
        vertex_ids : (nb,) int ndarray

        Returns
        -------
        (nb, k) float ndarray
        """
        return self.functions[np.asarray(vertex_ids)]


def eigen_basis(
    mesh: TriMesh | TetMesh,
    k: int,
    *,
    mass: MassKind = "lumped",
    method: str = "auto",
    child_process: bool = False,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
) -> Basis:
    """The first ``k`` Laplace-Beltrami eigenfunctions (Neumann on a tet mesh's boundary).

    Parameters
    ----------
    mesh : TriMesh or TetMesh
    k : int
        Number of eigenpairs, ``1 <= k < n``.
    mass : {"lumped", "consistent"}
        Mass matrix of the generalised problem (lumped by default, as in the paper).
    method : str
        Eigen-solver, see :func:`core.eigen.eigensolve`.
    child_process : bool
        Solve in a child process (:func:`core.eigen.eigensolve_in_child`): crash-safe and cancellable at once.
    progress, cancel
        See :mod:`core.progress`.

    Returns
    -------
    Basis
        ``kind="lbo"``; ``evals`` ascending, the first one(s) 0 (one per connected component).
    """
    S, A = laplacian(mesh, mass=mass)
    solve = eigensolve_in_child if child_process else eigensolve
    res: EigenResult = solve(S, A, k, method=method, progress=progress, cancel=cancel)
    return Basis(res.evecs, res.evals, A, S, "lbo", None, {"method": res.method, **res.info})


lbo_basis = eigen_basis


def _a_orthogonalize(F: np.ndarray, Q: np.ndarray, A: sp.spmatrix) -> np.ndarray:
    """Gram-Schmidt (twice) of the columns of F against Q and each other, in the A inner product."""
    out = []
    for j in range(F.shape[1]):
        f = F[:, j].copy()
        for _ in range(2):
            if Q.shape[1]:
                f -= Q @ (Q.T @ (A @ f))
            for g in out:
                f -= g * (g @ (A @ f))
        norm = np.sqrt(f @ (A @ f))
        if norm <= 1e-10 * np.sqrt(F[:, j] @ (A @ F[:, j])):
            raise VolFMapsError(
                "a coordinate function is (numerically) in the span of the eigenfunctions: the mesh "
                "is flat or too coarse for CMH; use the LBO basis"
            )
        out.append(f / norm)
    return np.column_stack(out)


def cmh_basis(
    mesh: TriMesh | TetMesh,
    k: int,
    *,
    mass: MassKind = "lumped",
    replace_last: bool = True,
    method: str = "auto",
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
) -> Basis:
    """Coordinate manifold harmonics: LBO eigenfunctions plus the A-orthogonalised x, y, z.

    Parameters
    ----------
    mesh : TriMesh or TetMesh
    k : int
        Total size. With ``replace_last`` (default, as in the paper) the basis is the first
        ``k - 3`` eigenfunctions and the three coordinate functions; otherwise ``k + 3`` functions.
    mass : {"lumped", "consistent"}
    replace_last : bool
    method : str
        Eigen-solver, see :func:`core.eigen.eigensolve`.
    progress, cancel
        See :mod:`core.progress`.

    Returns
    -------
    Basis
        ``kind="cmh"``; the last three ``evals`` are Rayleigh quotients (``exact_evals`` False).
    """
    n_eig = k - 3 if replace_last else k
    if n_eig < 1:
        raise VolFMapsError(f"a CMH basis of size {k} leaves no eigenfunction: use k >= 4")
    lbo = eigen_basis(mesh, n_eig, mass=mass, method=method, progress=progress, cancel=cancel)
    return cmh_from_lbo(lbo, mesh.vertices, n_eig)


def cmh_from_lbo(lbo: Basis, vertices: np.ndarray, n_eig: int) -> Basis:
    """CMH from an existing LBO basis: its first ``n_eig`` functions plus the coordinates.

    Parameters
    ----------
    lbo : Basis
        With at least ``n_eig`` eigenfunctions.
    vertices : (n, 3) float ndarray
        The mesh's vertex positions (the coordinate functions).
    n_eig : int

    Returns
    -------
    Basis
        ``n_eig + 3`` functions, ``kind="cmh"``.
    """
    lbo = lbo.truncated(n_eig)
    coords = _a_orthogonalize(np.array(vertices), lbo.functions, lbo.mass)
    rq = np.einsum("ij,ij->j", coords, lbo.stiffness @ coords)
    functions = np.column_stack([lbo.functions, coords])
    evals = np.concatenate([lbo.evals, rq])
    exact = np.concatenate([np.ones(n_eig, bool), np.zeros(3, bool)])
    return Basis(functions, evals, lbo.mass, lbo.stiffness, "cmh", exact, lbo.info)


def orthoprods_basis(
    mesh: TriMesh | TetMesh,
    k: int = 40,
    order: int = 2,
    *,
    mass: MassKind = "lumped",
    method: str = "auto",
    rank_tol: float = 1e-8,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
) -> Basis:
    """Orthoprods: the first ``k`` eigenfunctions plus their products up to ``order``, A-orthonormalised.

    Products of eigenfunctions ``phi_i phi_j ...`` with ``2 <= i <= j <= ... <= k`` (1-based; the
    constant ``phi_1`` is left out of the products since multiplying by it adds nothing) are each
    normalised to unit A-norm, appended after the eigenfunctions and orthonormalised by a thin QR
    in the A inner product (``sqrt(A)`` for lumped mass, the Cholesky factor otherwise). Columns
    the QR finds dependent (``|R_jj| < rank_tol``) are dropped. The first ``k`` functions are the
    eigenfunctions themselves and every function keeps the sign of the product it came from.

    Parameters
    ----------
    mesh : TriMesh or TetMesh
    k : int
        Number of eigenfunctions (40 in the paper).
    order : int
        Highest product degree (2 in the paper).
    mass : {"lumped", "consistent"}
    method : str
        Eigen-solver, see :func:`core.eigen.eigensolve`.
    rank_tol : float
    progress, cancel
        See :mod:`core.progress`.

    Returns
    -------
    Basis
        ``kind="orthoprods"``; evals of the products are Rayleigh quotients.
    """
    if order < 1:
        raise VolFMapsError(f"order must be >= 1, got {order}")
    lbo = eigen_basis(mesh, k, mass=mass, method=method, progress=progress, cancel=cancel)
    return orthoprods_from_lbo(lbo, k, order, rank_tol)


def orthoprods_from_lbo(lbo: Basis, k: int = 40, order: int = 2, rank_tol: float = 1e-8) -> Basis:
    """Orthoprods from an existing LBO basis (see :func:`orthoprods_basis`)."""
    lbo = lbo.truncated(k)
    phi, A = lbo.functions, lbo.mass
    products = []
    for degree in range(2, order + 1):
        for combo in combinations_with_replacement(range(1, k), degree):
            products.append(np.prod(phi[:, combo], axis=1))
    if not products:
        return Basis(phi, lbo.evals, A, lbo.stiffness, "orthoprods", None, lbo.info)
    P = np.column_stack(products)
    P /= np.sqrt(np.einsum("ij,ij->j", P, A @ P))
    F = np.column_stack([phi, P])
    if F.shape[1] >= F.shape[0]:
        raise VolFMapsError(
            f"Orthoprods with k={k}, order={order} has {F.shape[1]} functions but the mesh only "
            f"{F.shape[0]} vertices: lower k or order, or use a finer mesh"
        )
    diag = A.diagonal()
    lumped = (A - sp.diags(diag)).count_nonzero() == 0
    if lumped:
        root = np.sqrt(diag)
        Q, R = la.qr(F * root[:, None], mode="economic")
    else:
        if A.shape[0] > 3000:
            raise VolFMapsError("Orthoprods with a consistent mass needs n <= 3000; use mass='lumped'")
        chol = la.cholesky(A.toarray())  # upper: A = chol^T chol
        Q, R = la.qr(chol @ F, mode="economic")
    signs = np.sign(np.diag(R))
    signs[signs == 0] = 1.0
    Q *= signs
    keep = np.abs(np.diag(R)) > rank_tol
    Q = Q[:, keep]
    functions = Q / root[:, None] if lumped else la.solve_triangular(chol, Q)
    rq = np.einsum("ij,ij->j", functions, lbo.stiffness @ functions)
    exact = np.zeros(functions.shape[1], bool)
    exact[:k] = True
    rq[:k] = lbo.evals
    info = {**lbo.info, "dropped": int((~keep).sum())}
    return Basis(functions, rq, A, lbo.stiffness, "orthoprods", exact, info)
