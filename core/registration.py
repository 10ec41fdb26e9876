"""Non-rigid registration of two shapes that lie where they are: the source deformed smoothly onto the target.

Two inputs that overlap in space (a tet mesh and the same mesh deformed smoothly, a sculpt and its revision) carry
evidence the intrinsic candidates ignore: where they lie. :func:`register_smooth` centres both surfaces, scales
them to the same RMS radius, and fits a displacement of the source's vertices that is a combination of its first
Laplace-Beltrami eigenfunctions (smooth by construction), coarse to fine: with the first 3 eigenfunctions, then 6,
10, ... up to ``max(schedule)``, each step a few ICP iterations of a linear least-squares fit of the closest points
in both directions (pairs whose normals disagree left out) with a penalty on each coefficient proportional to its
eigenvalue. This is the deformation model of Smooth Shells (Eisenberger, Lähner and Cremers 2020) without the
spectral coordinates: the intrinsic candidates already cover those. Each step is a (k, k) solve; the searches are
k-d tree queries, so a few thousand vertices take about a second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .errors import VolFMapsError
from .mesh import TriMesh, mean_edge_length, vertex_normals
from .pointmap import farthest_point_sampling
from .progress import CancelFlag, ProgressCallback, Reporter

__all__ = ["Registration", "deformation_residual", "deformation_residuals", "normalised", "register_smooth",
           "REGISTRATION_SCHEDULE"]

#: Numbers of eigenfunctions the displacement is fitted with, coarse to fine.
REGISTRATION_SCHEDULE = (3, 6, 10, 15, 20, 30, 40, 60, 80)
#: ICP iterations at each size.
REGISTRATION_ITERATIONS = 20
#: Weight of the smoothness penalty (per source vertex, against the closest-point terms).
REGISTRATION_SMOOTHNESS = 1e-4
#: Closest-point pairs whose unit normals have a smaller dot product are left out of the fit.
NORMAL_AGREEMENT = 0.3
#: Closest points searched for one whose normal agrees.
NORMAL_CANDIDATES = 4
#: Vertices of each shape (farthest-point samples) the fit reads.
REGISTRATION_SAMPLES = 2000
#: An ICP iteration that moves no sample by more than this (RMS radius 1) ends its size's iterations.
SETTLED = 1e-4
#: With landmarks, their pairs together weigh this share of the closest-point pairs in every fit.
LANDMARK_SHARE = 0.1


@dataclass(frozen=True)
class Registration:
    """A smooth deformation of the source onto the target.

    Attributes
    ----------
    positions : (n_source, 3) float ndarray
        The deformed source vertices, in the target's coordinates.
    surface_map : (n_target,) int ndarray
        For each target vertex the nearest deformed source vertex.
    source_surface_map : (n_source,) int ndarray
        For each source vertex the target vertex nearest its deformed position.
    residual : float
        Mean distance between the deformed source and the target vertices (both ways), in mean target edge lengths:
        about 0.5 or less where the deformation fits the target closely.
    """

    positions: np.ndarray
    surface_map: np.ndarray
    source_surface_map: np.ndarray
    residual: float


def normalised(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``points`` (n, 3) centred and scaled to unit RMS radius, with the centre (3,) and the radius used."""
    centre = points.mean(axis=0)
    centred = points - centre
    radius = float(np.sqrt(np.mean(np.einsum("ij,ij->i", centred, centred))))
    radius = radius if radius > 0 else 1.0
    return centred / radius, centre, radius


def _penalty(eigenvalues: np.ndarray, weight: float) -> np.ndarray:
    """(k, k) diagonal penalty on the coefficients of the first k eigenfunctions: ``weight`` times each eigenvalue
    over the largest, floored at 1e-3 (so a coefficient no point constrains, a loose part's constant, stays 0)."""
    evals = np.maximum(np.asarray(eigenvalues, dtype=np.float64), 0.0)
    return float(weight) * np.diag(np.maximum(evals / max(float(evals[-1]), 1e-12), 1e-3))


def _agreeing_nearest(tree: cKDTree, points: np.ndarray, normals: np.ndarray, tree_normals: np.ndarray,
                      ) -> tuple[np.ndarray, np.ndarray]:
    """For each point the nearest tree point whose normal agrees with its own, and whether one did (float 0/1)."""
    k = min(NORMAL_CANDIDATES, tree.n)
    _, near = tree.query(points, k=k)
    near = near.reshape(len(points), k)
    agree = np.einsum("ikd,id->ik", tree_normals[near], normals) > NORMAL_AGREEMENT
    first = np.where(agree.any(axis=1), agree.argmax(axis=1), 0)
    return near[np.arange(len(points)), first], agree.any(axis=1).astype(np.float64)


def register_smooth(
    source: TriMesh,
    target: TriMesh,
    eigenfunctions: np.ndarray,
    eigenvalues: np.ndarray,
    *,
    schedule: tuple[int, ...] = REGISTRATION_SCHEDULE,
    iterations: int = REGISTRATION_ITERATIONS,
    smoothness: float = REGISTRATION_SMOOTHNESS,
    landmarks: np.ndarray | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
) -> Registration:
    """The source surface deformed smoothly onto the target surface where they lie (no rigid motion searched).

    Parameters
    ----------
    source, target : TriMesh
    eigenfunctions : (n_source, k) float ndarray
        The source's Laplace-Beltrami eigenfunctions, ascending (the constant first).
    eigenvalues : (k,) float ndarray
    schedule : tuple of int
        Numbers of eigenfunctions fitted in turn (capped at ``k``).
    iterations : int
        ICP iterations per size.
    smoothness : float
        Weight of the penalty on each coefficient, times its eigenvalue over the largest one in use.
    landmarks : (m, 2) int ndarray, optional
        Pairs (source vertex, target vertex) the deformation carries onto each other in every fit, together
        weighing :data:`LANDMARK_SHARE` of the closest-point pairs, so they steer the fit from its first, coarsest
        size on.
    progress, cancel
        See :mod:`core.progress`.

    Returns
    -------
    Registration
    """
    report = Reporter(progress, cancel)
    X, _, _ = normalised(np.asarray(source.vertices, dtype=np.float64))
    Y, centre, radius = normalised(np.asarray(target.vertices, dtype=np.float64))
    phi = np.asarray(eigenfunctions, dtype=np.float64)
    evals = np.maximum(np.asarray(eigenvalues, dtype=np.float64), 0.0)
    if phi.ndim != 2 or phi.shape[0] != len(X) or phi.shape[1] < 1 or evals.shape != (phi.shape[1],):
        raise VolFMapsError(f"register_smooth needs (n_source, k) eigenfunctions with k eigenvalues for the "
                            f"{len(X)} source vertices, got {phi.shape} and {evals.shape}")
    sizes = sorted({min(int(k), phi.shape[1]) for k in schedule if int(k) >= 1}) or [1]
    # the fit reads samples of both shapes; the final maps use every vertex
    source_samples = np.sort(farthest_point_sampling(X, REGISTRATION_SAMPLES))
    target_samples = np.sort(farthest_point_sampling(Y, REGISTRATION_SAMPLES))
    target_normals = vertex_normals(Y, target.faces, unit=True)[target_samples]
    Xs, Ys = X[source_samples], Y[target_samples]
    target_tree = cKDTree(Ys)
    coefficients = np.zeros((phi.shape[1], 3))
    mu = float(smoothness) * len(Xs)
    pairs = np.zeros((0, 2), dtype=np.int64) if landmarks is None else np.asarray(landmarks, dtype=np.int64)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or (len(pairs) and (
            pairs.min() < 0 or pairs[:, 0].max() >= len(X) or pairs[:, 1].max() >= len(Y))):
        raise VolFMapsError(f"register_smooth's landmarks must be (m, 2) pairs of source and target vertices "
                            f"(< {len(X)}, < {len(Y)}), got shape {pairs.shape}")
    pin = LANDMARK_SHARE * 2 * len(Xs) / max(len(pairs), 1)
    pinned = Y[pairs[:, 1]] - X[pairs[:, 0]]
    for step, k in enumerate(sizes):
        basis = phi[source_samples, :k]
        penalty = _penalty(evals[:k], mu)
        at = phi[pairs[:, 0], :k]
        pinned_system, pinned_rhs = pin * (at.T @ at), pin * (at.T @ pinned)
        for _ in range(int(iterations)):
            report.check()
            P = X + phi[:, :k] @ coefficients[:k]  # every vertex: the normals need the whole mesh
            normals = vertex_normals(P, source.faces, unit=True)[source_samples]
            P = P[source_samples]
            forward, w_forward = _agreeing_nearest(target_tree, P, normals, target_normals)
            backward, w_backward = _agreeing_nearest(cKDTree(P), Ys, target_normals, normals)
            back = basis[backward]
            system = basis.T @ (w_forward[:, None] * basis) + back.T @ (w_backward[:, None] * back) + penalty \
                + pinned_system
            rhs = basis.T @ (w_forward[:, None] * (Ys[forward] - Xs)) \
                + back.T @ (w_backward[:, None] * (Ys - Xs[backward])) + pinned_rhs
            previous = coefficients[:k].copy()
            coefficients[:k] = np.linalg.solve(system, rhs)
            if np.abs(basis @ (coefficients[:k] - previous)).max() < SETTLED:
                break
        report((step + 1) / len(sizes), f"registration: {k} eigenfunctions")
    P = X + phi[:, :sizes[-1]] @ coefficients[:sizes[-1]]
    to_source, surface_map = cKDTree(P).query(Y)
    to_target, source_surface_map = cKDTree(Y).query(P)
    edge = mean_edge_length(target, Y)
    residual = 0.5 * (float(to_source.mean()) + float(to_target.mean())) / max(edge, 1e-300)
    return Registration(P * radius + centre, surface_map.astype(np.int64), source_surface_map.astype(np.int64),
                        residual)


def deformation_residual(
    source: TriMesh,
    target: TriMesh,
    surface_map: np.ndarray,
    eigenfunctions: np.ndarray,
    eigenvalues: np.ndarray,
    *,
    k: int | None = None,
    smoothness: float = REGISTRATION_SMOOTHNESS,
) -> float:
    """How well a smooth deformation of the source explains a map: the mean distance, in mean target edge lengths,
    between each target vertex and its matched source vertex moved by the displacement (a combination of the first
    ``k`` eigenfunctions, penalised as in :func:`register_smooth`) fitted to the map by least squares. Both shapes
    are centred and scaled to unit RMS radius, so the rigid placement counts but not the scale.

    Parameters
    ----------
    source, target : TriMesh
    surface_map : (n_target,) int ndarray
        For each target vertex a source vertex.
    eigenfunctions : (n_source, >= 1) float ndarray
        The source's Laplace-Beltrami eigenfunctions, ascending (the constant first).
    eigenvalues : (n_functions,) float ndarray
    k : int, optional
        Eigenfunctions the displacement may use (default: all given). The pipeline gives its functional maps' size
        (120): with 40 or 80 a large twist is explained less well than a slide that undoes it, with 200 slides
        start to be explained too (``docs/matching.md``, session 29).
    smoothness : float
        Weight of the penalty on each coefficient, times its eigenvalue over the largest one in use.

    Returns
    -------
    float
        Lowest, among maps of one pair, for the one a smooth deformation explains best; the truth of a bend, a
        stretch or a twist of a shape meshed alike measured 0.02-0.28 at 120 functions.
    """
    return deformation_residuals(source, target, [surface_map], eigenfunctions, eigenvalues, k=k,
                                 smoothness=smoothness)[0]


def deformation_residuals(
    source: TriMesh,
    target: TriMesh,
    surface_maps: list,
    eigenfunctions: np.ndarray,
    eigenvalues: np.ndarray,
    *,
    k: int | None = None,
    smoothness: float = REGISTRATION_SMOOTHNESS,
) -> list[float]:
    """:func:`deformation_residual` of several maps of one pair, the shapes normalised once.

    Parameters
    ----------
    surface_maps : list of (n_target,) int ndarray
    source, target, eigenfunctions, eigenvalues, k, smoothness
        As in :func:`deformation_residual`.

    Returns
    -------
    list of float
        One residual per map, in order.
    """
    X, _, _ = normalised(np.asarray(source.vertices, dtype=np.float64))
    Y, _, _ = normalised(np.asarray(target.vertices, dtype=np.float64))
    phi = np.asarray(eigenfunctions, dtype=np.float64)
    evals = np.asarray(eigenvalues, dtype=np.float64).ravel()
    basis_fits = phi.ndim == 2 and phi.shape[0] == len(X) and phi.shape[1] >= 1 and len(evals) >= phi.shape[1]
    n_functions = 0 if not basis_fits else phi.shape[1] if k is None else max(1, min(int(k), phi.shape[1]))
    penalty = _penalty(evals[:n_functions], float(smoothness) * len(Y)) if basis_fits else None
    edge = max(mean_edge_length(target, Y), 1e-300)
    residuals = []
    for surface_map in surface_maps:
        m = np.asarray(surface_map, dtype=np.int64)
        if not (basis_fits and m.shape == (len(Y),) and len(m) > 0 and 0 <= m.min() and m.max() < len(X)):
            raise VolFMapsError(f"deformation_residual needs a map of the {len(Y)} target vertices into the {len(X)} "
                                f"source vertices and (n_source, k) eigenfunctions with k eigenvalues, got {m.shape}, "
                                f"{phi.shape} and {evals.shape}")
        basis = phi[m, :n_functions]
        coefficients = np.linalg.solve(basis.T @ basis + penalty, basis.T @ (Y - X[m]))
        residuals.append(float(np.linalg.norm(X[m] + basis @ coefficients - Y, axis=1).mean()) / edge)
    return residuals
