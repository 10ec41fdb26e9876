"""Spectral point descriptors: heat kernel (HKS), wave kernel (WKS) and wave-kernel maps (WKM).

All take a :class:`core.basis.Basis` (eigenvalues and mass-orthonormal eigenfunctions) and return
``(n, d)`` arrays, each column normalised to unit norm in the mass inner product, so descriptors of
shapes with different sampling are comparable. Only the exact eigenpairs of the basis are used
(CMH coordinates and Orthoprods products are not eigenfunctions).
"""

from __future__ import annotations

import numpy as np

from .basis import Basis
from .errors import VolFMapsError

__all__ = ["hks", "wks", "wkm", "normalize_descriptors", "default_descriptors"]


def _eigenpairs(basis: Basis, k: int | None) -> tuple[np.ndarray, np.ndarray]:
    exact = np.flatnonzero(basis.exact_evals)
    if k is not None:
        exact = exact[:k]
    if len(exact) < 3:
        raise VolFMapsError("descriptors need at least 3 eigenpairs; use a larger basis")
    return basis.evals[exact], basis.functions[:, exact]


def normalize_descriptors(descriptors: np.ndarray, basis: Basis) -> np.ndarray:
    """Scale each column of an (n, d) array to unit mass norm."""
    norms = np.sqrt(np.einsum("ij,ij->j", descriptors, basis.mass @ descriptors))
    return descriptors / np.maximum(norms, 1e-300)


def hks(basis: Basis, n_times: int = 100, k: int | None = None) -> np.ndarray:
    """Heat kernel signature ``sum_i exp(-t lambda_i) phi_i(x)^2``.

    Parameters
    ----------
    basis : Basis
    n_times : int
        Times log-spaced between ``4 ln 10 / lambda_max`` and ``4 ln 10 / lambda_2``.
    k : int, optional
        Number of eigenpairs to use (default: all exact ones).

    Returns
    -------
    (n, n_times) float ndarray
    """
    evals, phi = _eigenpairs(basis, k)
    positive = evals[evals > 1e-12 * evals.max()]
    times = np.geomspace(4 * np.log(10) / positive.max(), 4 * np.log(10) / positive.min(), n_times)
    coefs = np.exp(-np.outer(times, evals))  # (T, k)
    return normalize_descriptors((phi**2) @ coefs.T, basis)


def _wks_coefficients(evals: np.ndarray, n_energies: int, sigma_factor: float) -> np.ndarray:
    positive = evals > 1e-12 * evals.max()
    if not positive.any():
        raise VolFMapsError(
            f"all {len(evals)} eigenvalues are zero: the shape falls apart into at least as many separate pieces "
            "(a triangle soup?); merge or remove the loose pieces, or close the surface")
    log_ev = np.log(np.where(positive, evals, 1.0))
    e_min, e_max = log_ev[positive].min(), log_ev[positive].max()
    energies = np.linspace(e_min, e_max / 1.02, n_energies)
    sigma = sigma_factor * (energies[1] - energies[0])
    coefs = np.exp(-((energies[:, None] - log_ev[None, :]) ** 2) / (2 * sigma**2))
    coefs[:, ~positive] = 0.0
    return coefs / coefs.sum(axis=1, keepdims=True)  # (E, k)


def wks(basis: Basis, n_energies: int = 100, k: int | None = None, sigma_factor: float = 7.0) -> np.ndarray:
    """Wave kernel signature (Aubry et al.), energies log-spaced over the spectrum.

    Parameters
    ----------
    basis : Basis
    n_energies : int
    k : int, optional
        Number of eigenpairs to use (default: all exact ones).
    sigma_factor : float
        Band width in units of the energy spacing (7, as pyFM).

    Returns
    -------
    (n, n_energies) float ndarray
    """
    evals, phi = _eigenpairs(basis, k)
    coefs = _wks_coefficients(evals, n_energies, sigma_factor)
    return normalize_descriptors((phi**2) @ coefs.T, basis)


def wkm(
    basis: Basis,
    landmarks: np.ndarray,
    n_energies: int = 100,
    k: int | None = None,
    subsample: int = 10,
    sigma_factor: float = 7.0,
) -> np.ndarray:
    """Wave-kernel maps at landmarks: ``sum_i c_e(lambda_i) phi_i(l) phi_i(x)`` per landmark l.

    Parameters
    ----------
    basis : Basis
    landmarks : (p,) int ndarray
        Vertex indices of the landmarks on this shape.
    n_energies : int
    k : int, optional
    subsample : int
        Keep every ``subsample``-th energy (the reference keeps every 10th).
    sigma_factor : float

    Returns
    -------
    (n, p * ceil(n_energies / subsample)) float ndarray
    """
    landmarks = np.asarray(landmarks, dtype=np.int64)
    if landmarks.size and (landmarks.min() < 0 or landmarks.max() >= basis.n_vertices):
        raise VolFMapsError(f"landmark indices must be in 0..{basis.n_vertices - 1}")
    evals, phi = _eigenpairs(basis, k)
    coefs = _wks_coefficients(evals, n_energies, sigma_factor)[::subsample]  # (E', k)
    out = [(phi * phi[l]) @ coefs.T for l in landmarks]
    return normalize_descriptors(np.concatenate(out, axis=1), basis)


def default_descriptors(
    basis: Basis,
    landmarks: np.ndarray | None = None,
    n_energies: int = 100,
    k: int | None = None,
    subsample: int = 10,
) -> np.ndarray:
    """The paper's descriptor set: WKS, plus wave-kernel maps when landmarks are given.

    Returns
    -------
    (n, d) float ndarray
    """
    d = wks(basis, n_energies, k)[:, ::subsample]
    if landmarks is not None and len(landmarks):
        d = np.column_stack([d, wkm(basis, landmarks, n_energies, k, subsample)])
    return d
