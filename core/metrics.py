"""Quality metrics of point maps and transferred volumes (supplementary Sec. E and H).

Point maps follow :mod:`core.pointmap`: ``p2p_21`` gives, for every vertex of shape 2 (target), a
vertex of shape 1 (source); ``ground_truth_21`` is the correct one.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra

from .errors import VolFMapsError
from .mesh import TetMesh, TriMesh, vertex_normals
from .operators import laplacian
from .spectral_metrics import edge_graph, geodesic_distortion

__all__ = [
    "geodesic_error",
    "euclidean_error",
    "cumulative_error_curve",
    "auc",
    "coverage",
    "continuity",
    "cycle_distance",
    "dirichlet_energy",
    "flipped_tets",
    "orientation_reversal",
    "MIRRORED_SHARE",
    "volume_ratios",
    "geodesic_distortion",
    "normalization",
]


def normalization(mesh: TriMesh | TetMesh) -> float:
    """The error scale: ``sqrt(area)`` for a surface, ``cbrt(volume)`` for a volume."""
    return float(np.sqrt(mesh.area)) if isinstance(mesh, TriMesh) else float(np.cbrt(mesh.volume))


def _check(p2p: np.ndarray, gt: np.ndarray, n1: int) -> tuple[np.ndarray, np.ndarray]:
    p2p = np.asarray(p2p, dtype=np.int64)
    gt = np.asarray(gt, dtype=np.int64)
    if p2p.shape != gt.shape:
        raise VolFMapsError(f"point map {p2p.shape} and ground truth {gt.shape} differ in shape")
    if p2p.size and (min(p2p.min(), gt.min()) < 0 or max(p2p.max(), gt.max()) >= n1):
        raise VolFMapsError(f"point-map entries must be vertex indices of shape 1 (0..{n1 - 1})")
    return p2p, gt


def geodesic_error(
    p2p_21: np.ndarray,
    ground_truth_21: np.ndarray,
    shape1: TriMesh | TetMesh,
    normalize: bool = True,
    sample: np.ndarray | None = None,
) -> np.ndarray:
    """Geodesic (Dijkstra) distance on shape 1 between the matched and the true vertex.

    Parameters
    ----------
    p2p_21, ground_truth_21 : (n2,) int ndarray
    shape1 : TriMesh or TetMesh
        Surface distances along its edges, or volume distances through its tets.
    normalize : bool
        Divide by ``sqrt(area)`` (surface) or ``cbrt(volume)`` (volume), as the supplementary.
    sample : int ndarray, optional
        Only these vertices of shape 2 (Dijkstra runs once per distinct true vertex).

    Returns
    -------
    (n2,) or (len(sample),) float ndarray
    """
    p2p, gt = _check(p2p_21, ground_truth_21, shape1.n_vertices)
    if sample is not None:
        p2p, gt = p2p[sample], gt[sample]
    sources, inverse = np.unique(gt, return_inverse=True)
    graph = edge_graph(shape1)
    err = np.empty(len(gt))
    for start in range(0, len(sources), 256):  # bounded memory: 256 rows of n distances at a time
        block = sources[start : start + 256]
        d = dijkstra(graph, directed=False, indices=block)
        sel = (inverse >= start) & (inverse < start + len(block))
        err[sel] = d[inverse[sel] - start, p2p[sel]]
    return err / normalization(shape1) if normalize else err


def euclidean_error(p2p_21: np.ndarray, ground_truth_21: np.ndarray, vertices1: np.ndarray) -> np.ndarray:
    """Euclidean distance between the matched and the true vertex, (n2,) float ndarray."""
    p2p, gt = _check(p2p_21, ground_truth_21, len(vertices1))
    return np.linalg.norm(vertices1[p2p] - vertices1[gt], axis=1)


def cumulative_error_curve(errors: np.ndarray, thresholds: np.ndarray | None = None):
    """Fraction of matches with error below each threshold.

    Returns
    -------
    thresholds : (t,) float ndarray
        Default: 100 values in [0, 0.25] (normalised geodesic error).
    fractions : (t,) float ndarray
    """
    thresholds = np.linspace(0.0, 0.25, 100) if thresholds is None else np.asarray(thresholds)
    errors = np.sort(np.asarray(errors, dtype=np.float64))
    return thresholds, np.searchsorted(errors, thresholds, side="right") / max(len(errors), 1)


def auc(errors: np.ndarray, max_error: float = 0.25) -> float:
    """Area under the cumulative error curve on [0, max_error], normalised to [0, 1]."""
    t, f = cumulative_error_curve(errors, np.linspace(0.0, max_error, 501))
    # trapezoid rule by hand: np.trapezoid is numpy >= 2 only, np.trapz is gone from numpy 2.x
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(t)) / max_error)


def coverage(p2p_21: np.ndarray, shape1: TriMesh | TetMesh) -> float:
    """Share of shape 1's mass (area or volume, lumped) that the map hits."""
    _, A = laplacian(shape1)
    mass = np.asarray(A.diagonal())
    hit = np.zeros(shape1.n_vertices, dtype=bool)
    hit[np.asarray(p2p_21, dtype=np.int64)] = True
    return float(mass[hit].sum() / mass.sum())


def continuity(p2p_21: np.ndarray, shape1: TriMesh | TetMesh, shape2: TriMesh | TetMesh) -> float:
    """Mean over edges (i, j) of shape 2 of ``|x1[p(i)] - x1[p(j)]| / |x2[i] - x2[j]|``.

    Both shapes are scaled to unit area / volume first, so an isometry scores 1 and a map that
    tears neighbourhoods apart scores higher.
    """
    e = shape2.edges()
    p = np.asarray(p2p_21, dtype=np.int64)
    s1, s2 = normalization(shape1), normalization(shape2)
    d1 = np.linalg.norm(shape1.vertices[p[e[:, 0]]] - shape1.vertices[p[e[:, 1]]], axis=1) / s1
    d2 = np.linalg.norm(shape2.vertices[e[:, 0]] - shape2.vertices[e[:, 1]], axis=1) / s2
    return float(np.mean(d1 / d2))


def cycle_distance(p2p_21: np.ndarray, p2p_12: np.ndarray, shape1: TriMesh | TetMesh,
                   shape2: TriMesh | TetMesh) -> float:
    """How far the two directions of a map are from inverting each other, without ground truth.

    The mean Euclidean distance from each vertex to where the round trip through the other shape brings it back
    (target -> source -> target and source -> target -> source), each over its shape's :func:`normalization`,
    averaged over the two directions: 0 for a pair of inverse bijections.

    Parameters
    ----------
    p2p_21 : (n2,) int ndarray
        For every vertex of shape 2, a vertex of shape 1.
    p2p_12 : (n1,) int ndarray
        For every vertex of shape 1, a vertex of shape 2.
    shape1, shape2 : TriMesh or TetMesh

    Returns
    -------
    float
    """
    p21 = np.asarray(p2p_21, dtype=np.int64)
    p12 = np.asarray(p2p_12, dtype=np.int64)
    n1, n2 = shape1.n_vertices, shape2.n_vertices
    if p21.shape != (n2,) or p12.shape != (n1,):
        raise VolFMapsError(f"cycle_distance needs maps of shapes ({n2},) and ({n1},), got {p21.shape} and "
                            f"{p12.shape}")
    if (p21.size and (p21.min() < 0 or p21.max() >= n1)) or (p12.size and (p12.min() < 0 or p12.max() >= n2)):
        raise VolFMapsError("cycle_distance: map entries must be vertex indices of the other shape")
    x1, x2 = shape1.vertices, shape2.vertices
    back2 = np.linalg.norm(x2[p12[p21]] - x2, axis=1).mean() / normalization(shape2)
    back1 = np.linalg.norm(x1[p21[p12]] - x1, axis=1).mean() / normalization(shape1)
    return float(0.5 * (back1 + back2))


def dirichlet_energy(p2p_21: np.ndarray, shape1: TriMesh | TetMesh, shape2: TriMesh | TetMesh) -> float:
    """Dirichlet energy of the map's coordinates, relative to the identity's.

    ``tr(X^T S2 X) / tr(Y^T S2 Y)`` with ``X = x1[p2p_21]`` (source positions pulled back onto the
    target, unit-normalised) and ``Y = x2`` (the target's own, unit-normalised): 1 for an isometry,
    larger for a noisy map. (The supplementary's Table 3 does not state its normalisation.)
    """
    S2, _ = laplacian(shape2)
    X = shape1.vertices[np.asarray(p2p_21, dtype=np.int64)] / normalization(shape1)
    Y = shape2.vertices / normalization(shape2)
    return float(np.einsum("ij,ij->", X, S2 @ X) / np.einsum("ij,ij->", Y, S2 @ Y))


def volume_ratios(transferred: TetMesh, reference: TetMesh) -> np.ndarray:
    """Per-tet signed volume ratio (the Jacobian determinant of the linear map), (m,) float ndarray."""
    if transferred.n_tets != reference.n_tets or not np.array_equal(transferred.tets, reference.tets):
        raise VolFMapsError("volume ratios need two tet meshes with the same tets")
    return transferred.signed_volumes / reference.signed_volumes


def flipped_tets(transferred: TetMesh, reference: TetMesh) -> float:
    """Percentage of tets whose orientation the transfer inverted (volume ratio <= 0)."""
    return float(100.0 * (volume_ratios(transferred, reference) <= 0).mean())


#: Above this :func:`orientation_reversal`, a map is reported as partly mirrored. Measured on FAUST
#: 089 -> 090: good maps 0.014-0.08, a partly flipped automatic map 0.51, the mirror image 0.97.
MIRRORED_SHARE = 0.25


def _enclosed_volume(surface: TriMesh) -> float:
    """Signed volume the faces enclose (6x; negative when they wind inwards)."""
    v = surface.vertices[surface.faces]
    return float(np.einsum("ij,ij->", v[:, 0], np.cross(v[:, 1], v[:, 2])))


def _outward_vertex_normals(surface: TriMesh) -> np.ndarray:
    """(n, 3) area-weighted vertex normals, flipped when the faces wind inwards (negative volume)."""
    normals = vertex_normals(surface.vertices, surface.faces)
    return -normals if _enclosed_volume(surface) < 0 else normals


def orientation_reversal(p2p_21: np.ndarray, shape1: TriMesh, shape2: TriMesh) -> float:
    """Share of the target's area that the map mirrors: 0 orientation-preserving, about 1 a mirror image.

    Each target face is carried to the triangle of its three matched source vertices; the face
    counts as reversed when that triangle faces against the source's (outward) vertex normals
    there. Faces whose three vertices do not map to three distinct vertices are skipped; the rest
    are weighted by their area. No ground truth is needed, so this flags a left/right flip of an
    automatic map (FAUST 089 -> 090: 0.014 with landmarks, 0.51 for a partly flipped automatic map,
    0.97 for the mirror image). Inward-wound surfaces (negative enclosed volume) are handled.

    Parameters
    ----------
    p2p_21 : (n2,) int ndarray
        For each vertex of ``shape2``, a vertex of ``shape1``.
    shape1, shape2 : TriMesh

    Returns
    -------
    float in [0, 1]; nan when no face maps to a proper triangle.
    """
    if not (isinstance(shape1, TriMesh) and isinstance(shape2, TriMesh)):
        raise VolFMapsError("orientation_reversal compares surfaces; for tet meshes use flipped_tets")
    p2p = np.asarray(p2p_21, dtype=np.int64)
    if p2p.shape != (shape2.n_vertices,):
        raise VolFMapsError(f"the point map needs one entry per target vertex ({shape2.n_vertices}), got {p2p.shape}")
    if p2p.size and (p2p.min() < 0 or p2p.max() >= shape1.n_vertices):
        raise VolFMapsError(f"point-map entries must be vertex indices of shape 1 (0..{shape1.n_vertices - 1})")
    image = p2p[shape2.faces]
    proper = (image[:, 0] != image[:, 1]) & (image[:, 1] != image[:, 2]) & (image[:, 0] != image[:, 2])
    x = shape1.vertices
    image_normals = np.cross(x[image[:, 1]] - x[image[:, 0]], x[image[:, 2]] - x[image[:, 0]])
    source_normals = _outward_vertex_normals(shape1)[image].sum(axis=1)
    facing = np.einsum("ij,ij->i", image_normals, source_normals)
    if _enclosed_volume(shape2) < 0:  # an inward-wound target reverses every image triangle's winding
        facing = -facing
    weights = shape2.face_areas * proper
    total = weights.sum()
    return float((weights * (facing < 0)).sum() / total) if total > 0 else float("nan")
