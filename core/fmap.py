"""Functional-map estimation: the descriptor energy, ZoomOut (full and fast) and ICP refinement.

``C_12`` is ``(k2, k1)`` and transfers functions from shape 1 (source) to shape 2 (target); it goes
with point maps ``p2p_21`` (for each vertex of 2, a vertex of 1). See :mod:`core.pointmap`.

The energy is the Nogneng-Ovsjanikov one as in pyFM and the authors' reference: descriptor
preservation, descriptor-operator commutativity and Laplacian commutativity, plus an optional
orientation term (:func:`core.gradients.orientation_operator`) that separates a shape from its
mirror image. The first column of C is fixed to map the constant function to the constant function,
as the reference does. It is minimised with scipy's L-BFGS-B and analytic gradients.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize as opt

from .basis import Basis
from .errors import VolFMapsError
from .pointmap import NestedLeastSquares, fmap_to_pointmap, pointmap_to_fmap
from .progress import CancelFlag, ProgressCallback, Reporter

__all__ = [
    "FmapEnergyWeights",
    "fmap_energy_terms",
    "optimize_fmap",
    "zoomout",
    "fast_zoomout",
    "icp_refine",
    "constant_column",
]


@dataclass(frozen=True)
class FmapEnergyWeights:
    """Weights of the functional-map energy (defaults: the reference solver's / pyFM's)."""

    descriptor: float = 0.1
    commutativity: float = 1.0
    laplacian: float = 1e-3
    orientation: float = 0.0


@dataclass(frozen=True, eq=False)
class EnergyTerms:
    """Projected quantities the energy needs (all small, k x k or k x d)."""

    A: np.ndarray  # (k1, d) descriptor coefficients on shape 1
    B: np.ndarray  # (k2, d)
    P: list  # (k1, k1) multiplication operators of descriptors on shape 1
    Q: list  # (k2, k2)
    lap: np.ndarray  # (k2, k1) normalised squared eigenvalue differences
    O1: list  # orientation operators on shape 1
    O2: list


def constant_column(basis1: Basis, basis2: Basis, k2: int) -> np.ndarray:
    """First column of C: the constant function goes to the constant function.

    ``phi_1 = 1 / sqrt(|M|)`` on a connected shape, so ``C[0, 0] = sqrt(|N| / |M|)``.
    """
    col = np.zeros(k2)
    m1 = float(basis1.mass.sum())
    m2 = float(basis2.mass.sum())
    s1 = np.sign(basis1.functions[0, 0]) or 1.0
    s2 = np.sign(basis2.functions[0, 0]) or 1.0
    col[0] = s1 * s2 * np.sqrt(m2 / m1)
    return col


def fmap_energy_terms(
    basis1: Basis,
    basis2: Basis,
    descr1: np.ndarray,
    descr2: np.ndarray,
    k1: int,
    k2: int,
    orientation1: list | None = None,
    orientation2: list | None = None,
) -> EnergyTerms:
    """Project descriptors and operators into the first k1 / k2 basis functions.

    Parameters
    ----------
    basis1, basis2 : Basis
    descr1 : (n1, d) float ndarray
    descr2 : (n2, d) float ndarray
    k1, k2 : int
    orientation1, orientation2 : lists of (k, k) float ndarrays, optional
        Orientation operators in the bases (already truncated or larger; they are cut to size).
    """
    if descr1.shape[1] != descr2.shape[1]:
        raise VolFMapsError(f"descriptor counts differ: {descr1.shape[1]} vs {descr2.shape[1]}")
    phi1 = basis1.functions[:, :k1]
    phi2 = basis2.functions[:, :k2]
    M1, M2 = basis1.mass, basis2.mass
    A = phi1.T @ (M1 @ descr1)
    B = phi2.T @ (M2 @ descr2)
    Mphi1 = M1 @ phi1
    Mphi2 = M2 @ phi2
    P = [phi1.T @ (descr1[:, j : j + 1] * Mphi1) for j in range(descr1.shape[1])]
    Q = [phi2.T @ (descr2[:, j : j + 1] * Mphi2) for j in range(descr2.shape[1])]
    ev1, ev2 = basis1.evals[:k1], basis2.evals[:k2]
    lap = (ev2[:, None] - ev1[None, :]) ** 2
    lap = lap / max(lap.sum(), 1e-300)
    O1 = [o[:k1, :k1] for o in (orientation1 or [])]
    O2 = [o[:k2, :k2] for o in (orientation2 or [])]
    if O1 and O2:
        # the raw operators scale with the descriptors' gradients (squared, and one more 1/length, on
        # volumes); rescale each pair to the size of the descriptor-commutativity operators so that
        # the orientation weight means the same on surfaces and volumes
        target = np.mean([np.linalg.norm(p) + np.linalg.norm(q) for p, q in zip(P, Q)]) if P else 2.0
        scaled1, scaled2 = [], []
        for o1, o2 in zip(O1, O2):
            size = np.linalg.norm(o1) + np.linalg.norm(o2)
            factor = target / size if size > 0 else 0.0
            scaled1.append(o1 * factor)
            scaled2.append(o2 * factor)
        O1, O2 = scaled1, scaled2
    return EnergyTerms(A, B, P, Q, lap, O1, O2)


def _energy_and_grad(C: np.ndarray, t: EnergyTerms, w: FmapEnergyWeights) -> tuple[float, np.ndarray]:
    energy = 0.0
    grad = np.zeros_like(C)
    if w.descriptor:
        r = C @ t.A - t.B
        energy += 0.5 * w.descriptor * np.sum(r * r)
        grad += w.descriptor * r @ t.A.T
    if w.commutativity:
        for P, Q in zip(t.P, t.Q):
            r = C @ P - Q @ C
            energy += 0.5 * w.commutativity * np.sum(r * r)
            grad += w.commutativity * (r @ P.T - Q.T @ r)
    if w.laplacian:
        energy += 0.5 * w.laplacian * np.sum(C * C * t.lap)
        grad += w.laplacian * C * t.lap
    if w.orientation:
        for O1, O2 in zip(t.O1, t.O2):
            r = C @ O1 - O2 @ C
            energy += 0.5 * w.orientation * np.sum(r * r)
            grad += w.orientation * (r @ O1.T - O2.T @ r)
    return float(energy), grad


def optimize_fmap(
    terms: EnergyTerms,
    first_column: np.ndarray,
    weights: FmapEnergyWeights | None = None,
    max_iter: int = 500,
    x0: np.ndarray | None = None,
    report: Reporter | None = None,
) -> np.ndarray:
    """Minimise the functional-map energy over C with its first column fixed.

    Parameters
    ----------
    terms : EnergyTerms
        From :func:`fmap_energy_terms`.
    first_column : (k2,) float ndarray
        From :func:`constant_column`.
    weights : FmapEnergyWeights, optional
        Default: the reference solver's weights.
    max_iter : int
        L-BFGS-B iterations.
    x0 : (k2, k1) float ndarray, optional
        Starting map (default: first column fixed, zeros elsewhere).

    Returns
    -------
    (k2, k1) float ndarray
    """
    weights = weights or FmapEnergyWeights()
    k1 = terms.A.shape[0]
    k2 = terms.B.shape[0]
    C0 = np.zeros((k2, k1)) if x0 is None else np.array(x0, dtype=np.float64)
    C0[:, 0] = first_column

    def fun(x):
        if report is not None:
            report.check()
        C = np.column_stack([first_column, x.reshape(k2, k1 - 1)])
        e, g = _energy_and_grad(C, terms, weights)
        return e, g[:, 1:].ravel()

    res = opt.minimize(fun, C0[:, 1:].ravel(), jac=True, method="L-BFGS-B",
                       options={"maxiter": max_iter, "maxcor": 20})
    return np.column_stack([first_column, res.x.reshape(k2, k1 - 1)])


def icp_refine(
    C_12: np.ndarray,
    phi1: np.ndarray,
    phi2: np.ndarray,
    n_iter: int = 5,
    report: Reporter | None = None,
) -> np.ndarray:
    """Orthogonal ICP refinement of a functional map (Ovsjanikov et al. 2012).

    Alternates the point map of ``C`` and the closest orthogonal map to its least-squares
    functional map.

    Parameters
    ----------
    C_12 : (k2, k1) float ndarray
    phi1 : (n1, k1) float ndarray
    phi2 : (n2, k2) float ndarray
    n_iter : int

    Returns
    -------
    (k2, k1) float ndarray
    """
    C = np.array(C_12)
    for _ in range(n_iter):
        p2p = fmap_to_pointmap(C, phi1, phi2, report)
        C_ls = np.linalg.lstsq(phi2, phi1[p2p], rcond=None)[0]
        U, _, Vt = np.linalg.svd(C_ls, full_matrices=False)
        C = U @ Vt
    return C


def _rows(features: np.ndarray | None, rows: np.ndarray) -> np.ndarray | None:
    return None if features is None else features[rows]


def zoomout(
    C_12: np.ndarray,
    basis1: Basis,
    basis2: Basis,
    k_final: int,
    step: int = 5,
    search1: np.ndarray | None = None,
    search2: np.ndarray | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
    features1: np.ndarray | None = None,
    features2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """ZoomOut (Melzi et al. 2019) with mass-aware projections.

    Starting from ``C_12`` of size ``(k, k)``, alternates the point map of the current map and
    the functional map of that point map one size larger (``k + step``), up to ``k_final``. The
    projection is ``C = Phi2^T A2 Phi1[p2p]``: exact for the mass-orthonormal LBO, CMH and
    Orthoprods bases.

    Parameters
    ----------
    C_12 : (k, k) float ndarray
    basis1, basis2 : Basis
        With at least ``k_final`` functions each.
    k_final : int
    step : int
    search1, search2 : int ndarrays, optional
        Restrict the final nearest-neighbour search to these vertices (e.g. boundary vertices:
        the paper's Alg. 3). The iterations use all vertices.
    progress, cancel
        See :mod:`core.progress`.
    features1, features2 : (n1, d), (n2, d) float ndarrays, optional
        Corresponding functions appended to every search (landmark constraints, see
        :func:`core.pointmap.fmap_to_pointmap`).

    Returns
    -------
    C : (k_final, k_final) float ndarray
    p2p_21 : (n2,) or (len(search2),) int ndarray
        Final point map; indices into ``search1`` when it is given, else into shape 1's vertices.
    """
    report = Reporter(progress, cancel)
    k0 = C_12.shape[1]
    if k_final > min(basis1.size, basis2.size):
        raise VolFMapsError(
            f"ZoomOut to {k_final} needs bases of at least that size (have {basis1.size}, {basis2.size})"
        )
    phi1, phi2 = basis1.functions, basis2.functions
    C = np.array(C_12)
    sizes = list(range(k0 + step, k_final + 1, step))
    if not sizes or sizes[-1] != k_final:
        sizes.append(k_final)
    for i, k in enumerate(sizes):
        report(i / len(sizes), f"ZoomOut {C.shape[1]} -> {k}")
        p2p = fmap_to_pointmap(C, phi1[:, : C.shape[1]], phi2[:, : C.shape[0]], report, features1, features2)
        C = pointmap_to_fmap(p2p, phi1[:, :k], phi2[:, :k], basis2.mass)
    s1 = np.arange(basis1.n_vertices) if search1 is None else np.asarray(search1)
    s2 = np.arange(basis2.n_vertices) if search2 is None else np.asarray(search2)
    f1, f2 = _rows(features1, s1), _rows(features2, s2)
    p2p = fmap_to_pointmap(C, phi1[s1, :k_final], phi2[s2, :k_final], report, f1, f2)
    report(1.0, "ZoomOut done")
    return C, p2p


def fast_zoomout(
    C_12: np.ndarray,
    basis1: Basis,
    basis2: Basis,
    k_final: int,
    samples1: np.ndarray | None,
    samples2: np.ndarray,
    step: int = 5,
    search1: np.ndarray | None = None,
    search2: np.ndarray | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
    full_iterations: int = 0,
    sample_weights2: np.ndarray | None = None,
    features1: np.ndarray | None = None,
    features2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """ZoomOut iterated on vertex samples of the target, one full-resolution conversion at the end.

    Each iteration matches only the sampled vertices of shape 2, and fits the next map by least
    squares on those samples weighted by ``sample_weights2`` (a quadrature of the mass-aware
    projection). Shape 1 is searched at full resolution unless ``samples1`` restricts it: matching
    samples to samples quantises every image to the sample spacing, which biases the fitted map
    (on a 55k-vertex bar, 1.6x the full ZoomOut error instead of 1.0x; ``docs/matching.md``).

    Parameters
    ----------
    C_12 : (k, k) float ndarray
    basis1, basis2 : Basis
    k_final : int
    samples1 : int ndarray or None
        Vertices of shape 1 the sampled iterations may match to; None (recommended): all.
    samples2 : int ndarray
        Vertex samples of shape 2, e.g. :func:`core.pointmap.farthest_point_sampling`.
    step : int
    search1, search2 : int ndarrays, optional
        See :func:`zoomout`.
    progress, cancel
        See :mod:`core.progress`.
    full_iterations : int
        Extra full-resolution ZoomOut iterations at ``k_final`` before the final conversion (each
        one point-map conversion and one projection).
    sample_weights2 : (len(samples2),) float ndarray, optional
        Quadrature weights of the samples: their Voronoi-cell masses
        (:func:`core.pointmap.sample_cell_masses`). Default: each sample's own lumped mass.
    features1, features2 : (n1, d), (n2, d) float ndarrays, optional
        Corresponding functions appended to every search (see :func:`zoomout`).

    Returns
    -------
    C : (k_final, k_final) float ndarray
    p2p_21 : int ndarray
        Full-resolution point map (restricted as in :func:`zoomout`).
    """
    report = Reporter(progress, cancel)
    if k_final > min(basis1.size, basis2.size):
        raise VolFMapsError(
            f"ZoomOut to {k_final} needs bases of at least that size (have {basis1.size}, {basis2.size})"
        )
    samples2 = np.asarray(samples2, dtype=np.int64)
    if sample_weights2 is None:
        sample_weights2 = np.asarray(basis2.mass.diagonal())[samples2]
    sample_weights2 = np.asarray(sample_weights2, dtype=np.float64)
    if sample_weights2.shape != samples2.shape or (sample_weights2 < 0).any():
        raise VolFMapsError("sample_weights2 must be one non-negative weight per sample of shape 2")
    sub1 = basis1.functions if samples1 is None else basis1.functions[np.asarray(samples1, dtype=np.int64)]
    sub2 = basis2.functions[samples2]
    fsub1 = features1 if samples1 is None else _rows(features1, np.asarray(samples1, dtype=np.int64))
    fsub2 = _rows(features2, samples2)
    weights = np.sqrt(sample_weights2)[:, None]
    C = np.array(C_12)
    sizes = list(range(C.shape[1] + step, k_final + 1, step))
    if not sizes or sizes[-1] != k_final:
        sizes.append(k_final)
    fit = NestedLeastSquares(weights * sub2[:, :k_final])
    for i, k in enumerate(sizes):
        report(i / len(sizes), f"fast ZoomOut {C.shape[1]} -> {k}")
        p2p = fmap_to_pointmap(C, sub1[:, : C.shape[1]], sub2[:, : C.shape[0]], report, fsub1, fsub2)
        C = fit(k, weights * sub1[p2p, :k])
    phi1, phi2 = basis1.functions[:, :k_final], basis2.functions[:, :k_final]
    for _ in range(full_iterations):
        report(0.9, "fast ZoomOut: full-resolution iteration")
        p2p = fmap_to_pointmap(C, phi1, phi2, report, features1, features2)
        C = pointmap_to_fmap(p2p, phi1, phi2, basis2.mass)
    s1 = np.arange(basis1.n_vertices) if search1 is None else np.asarray(search1)
    s2 = np.arange(basis2.n_vertices) if search2 is None else np.asarray(search2)
    report(0.95, "fast ZoomOut: full-resolution point map")
    p2p = fmap_to_pointmap(C, basis1.functions[s1, :k_final], basis2.functions[s2, :k_final], report,
                           _rows(features1, s1), _rows(features2, s2))
    report(1.0, "fast ZoomOut done")
    return C, p2p
