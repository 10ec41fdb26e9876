"""How far to trust a surface map, per target vertex, without ground truth; and a one-line verdict.

Three signals, each computed from the map alone:
- **mirrored**: target faces whose image triangle on the source faces against the source's normals (the
  per-face test of :func:`core.metrics.orientation_reversal`);
- **stretch**: ``|log|`` of the ratio of a face's image area to its own area (both as shares of their
  surface's total area), averaged onto the vertices; 0 for an isometry, log(2) for twice the area;
- **unmatched**: target vertices whose spectral embedding lies far from their match's (the functional map
  does not explain them), relative to the median embedding norm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .mesh import TriMesh
from .metrics import _enclosed_volume, _outward_vertex_normals

__all__ = ["MapConfidence", "map_confidence"]

#: A vertex is confident when not mirrored, stretched by less than this ``|log|`` area ratio (x2.7) ...
STRETCH_LIMIT = 1.0
#: ... and its spectral residual is below this share of the median embedding norm.
RESIDUAL_LIMIT = 0.5


@dataclass(frozen=True)
class MapConfidence:
    """Per-target-vertex diagnostics of a surface map.

    Attributes
    ----------
    score : (n,) float ndarray
        1 where the map is trusted, falling towards 0 with stretch and residual; 0 where mirrored.
    mirrored : (n,) bool ndarray
    stretch : (n,) float ndarray
        ``|log(area ratio)|`` around the vertex.
    residual : (n,) float ndarray
        Spectral distance to the match, relative to the median embedding norm.
    verdict : str
        One line for the artist.
    """

    score: np.ndarray
    mirrored: np.ndarray
    stretch: np.ndarray
    residual: np.ndarray
    verdict: str

    @property
    def confident_share(self) -> float:
        """Share of target vertices with a score above 0.5."""
        return float(np.mean(self.score > 0.5)) if len(self.score) else 0.0

    def colors(self) -> np.ndarray:
        """(n, 3) RGB in [0, 1]: green confident, yellow doubtful, red stretched or unmatched, blue mirrored."""
        s = np.clip(self.score, 0.0, 1.0)[:, None]
        rgb = np.where(s > 0.5, (2 - 2 * s) * [1.0, 1.0, 0.0] + (2 * s - 1) * [0.1, 0.8, 0.1],
                       2 * s * [1.0, 1.0, 0.0] + (1 - 2 * s) * [0.9, 0.1, 0.1])
        rgb[self.mirrored] = [0.1, 0.3, 1.0]
        return rgb


def _face_to_vertex(values: np.ndarray, faces: np.ndarray, weights: np.ndarray, n: int) -> np.ndarray:
    rows = faces.ravel()
    cols = np.repeat(np.arange(len(faces)), 3)
    M = sp.csr_matrix((np.repeat(weights, 3), (rows, cols)), shape=(n, len(faces)))
    total = np.asarray(M.sum(axis=1)).ravel()
    return (M @ values) / np.maximum(total, 1e-300)


def _smooth(values: np.ndarray, faces: np.ndarray, n: int, steps: int = 3) -> np.ndarray:
    """Averaged over the one-ring ``steps`` times: the signals are per-face noisy for vertex-to-vertex maps."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = sp.csr_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n))
    A = A + sp.identity(n, format="csr")
    A = sp.diags(1.0 / np.asarray(A.sum(axis=1)).ravel()) @ A
    for _ in range(steps):
        values = A @ values
    return values


def map_confidence(result) -> MapConfidence:
    """Diagnostics of ``result.surface_map`` on the target surface.

    Parameters
    ----------
    result : MatchResult

    Returns
    -------
    MapConfidence
    """
    source, target = result.source_surface, result.target_surface
    p2p = np.asarray(result.surface_map, dtype=np.int64)
    image = p2p[target.faces]
    x = source.vertices
    image_normals = np.cross(x[image[:, 1]] - x[image[:, 0]], x[image[:, 2]] - x[image[:, 0]])
    facing = np.einsum("ij,ij->i", image_normals, _outward_vertex_normals(source)[image].sum(axis=1))
    if _enclosed_volume(target) < 0:
        facing = -facing
    areas = target.face_areas
    image_areas = 0.5 * np.linalg.norm(image_normals, axis=1)
    proper = image_areas > 0
    ratio = (image_areas / max(image_areas.sum(), 1e-300)) / np.maximum(areas / max(areas.sum(), 1e-300), 1e-300)
    # a vertex-to-vertex map collapses some faces even where it is right: count them as a x4 change only
    face_stretch = np.where(proper, np.abs(np.log(np.clip(ratio, 0.25, 4.0))), np.log(4.0))
    n = target.n_vertices
    mirrored = _smooth(_face_to_vertex(((facing < 0) & proper).astype(float), target.faces, areas, n),
                       target.faces, n) > 0.5
    stretch = _smooth(_face_to_vertex(face_stretch, target.faces, areas, n), target.faces, n)

    phi = result._surface_functions()
    mapped = phi[0] @ result.C.T
    residual = np.linalg.norm(phi[1] - mapped[p2p], axis=1)
    residual = residual / (np.median(np.linalg.norm(phi[1], axis=1)) + 1e-300)

    score = np.exp(-np.maximum(stretch, 0.0) / STRETCH_LIMIT) * np.exp(-residual / RESIDUAL_LIMIT)
    score = np.clip(score * np.e, 0.0, 1.0)  # an isometric, well-explained vertex scores 1
    score[mirrored] = 0.0
    return MapConfidence(score, mirrored, stretch, residual, _verdict(score, mirrored, areas, target, n))


def _verdict(score: np.ndarray, mirrored: np.ndarray, areas: np.ndarray, target: TriMesh, n: int) -> str:
    confident, flipped = float(np.mean(score > 0.5)), float(np.mean(mirrored))
    summary = f"{confident:.0%} of the target confident, {flipped:.0%} mirrored"
    if flipped > 0.25:
        return f"Mirrored map: {summary}. Add landmarks on both sides, or turn on the orientation term"
    if confident >= 0.8 and flipped < 0.05:
        return f"Good map: {summary}"
    if confident >= 0.6:
        return f"Usable map: {summary}; check the red and blue regions, add landmarks there"
    return f"Poor map: {summary}. Add landmarks, or try Best quality"
