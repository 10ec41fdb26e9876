"""Placing a source tet mesh inside a target, and carrying points through the placed volume.

The volume is what only a volumetric map gives: rig joints, eyes and teeth, lattice points sit inside a
shape, and a surface map says nothing about them. The placement here is

1. the source tet mesh's boundary vertices laid on the target surface through the surface
   correspondence (:func:`boundary_positions`),
2. the interior filled by the harmonic extension of those positions (:func:`harmonic_interior`), then
   relaxed towards the rest shape of every tet with the boundary held (the untangling energy, an
   elastic energy, minimised even where nothing is inverted: on the cactus it halves the error of the
   harmonic interior), and
3. every inverted tet removed by :func:`core.untangling.untangle`; where the boundary itself forces a
   fold (a tet whose four corners lie on the surface), the boundary is freed, pulled towards its
   positions, and then put back on the target surface wherever that inverts nothing
   (:func:`place_volume`).

``docs/matching.md`` compares this with the paper's Alg. 1 and Alg. 2 on the shared pairs.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from .errors import VolFMapsError
from .mesh import TetMesh, TriMesh, tet_signed_volumes
from .operators import tet_cotangent_stiffness
from .progress import CancelFlag, ProgressCallback, Reporter
from .tetrahedralize import locate_on_surface
from .untangling import untangle

__all__ = [
    "transfer_points",
    "project_onto_surface",
    "boundary_positions",
    "harmonic_interior",
    "locate_in_tets",
    "place_volume",
    "points_through_volume",
    "volume_map_from_placement",
]


def boundary_positions(
    points: np.ndarray, source: TriMesh, target: TriMesh, source_to_target: np.ndarray
) -> np.ndarray:
    """Images on the target surface of points on (or near) the source surface.

    Each point is located on the source surface (a face and barycentric weights); its image is the same
    barycentric combination of the images of that face's corners, projected onto the target surface.

    Parameters
    ----------
    points : (m, 3) float ndarray
        E.g. the boundary vertices of the source's tet mesh.
    source, target : TriMesh
    source_to_target : (source.n_vertices,) int ndarray
        For each source vertex a target vertex.

    Returns
    -------
    (m, 3) float ndarray
        Points on the target surface.
    """
    face, weights, _ = locate_on_surface(points, source)
    corners = np.asarray(source_to_target, dtype=np.int64)[source.faces[face]]
    images = np.einsum("mk,mkd->md", weights, target.vertices[corners])
    return project_onto_surface(images, target)


def project_onto_surface(points: np.ndarray, surface: TriMesh) -> np.ndarray:
    """(m, 3) closest points of ``surface`` to ``points``."""
    face, weights, _ = locate_on_surface(points, surface)
    return np.einsum("mk,mkd->md", weights, surface.vertices[surface.faces[face]])


def harmonic_interior(
    tets: TetMesh, boundary_ids: np.ndarray, boundary_positions: np.ndarray,
    stiffness: sp.spmatrix | None = None,
) -> np.ndarray:
    """Positions of all vertices: the boundary ones given, the others the harmonic extension.

    Solves ``S_II x_I = -S_IB x_B`` with the cotangent stiffness ``S`` of ``tets`` (its rest shape).

    Parameters
    ----------
    tets : TetMesh
    boundary_ids : (b,) int ndarray
    boundary_positions : (b, 3) float ndarray
    stiffness : (n, n) sparse matrix, optional
        ``tets``' stiffness when it is already at hand.

    Returns
    -------
    (n, 3) float ndarray
    """
    n = tets.n_vertices
    S = sp.csr_matrix(stiffness if stiffness is not None else tet_cotangent_stiffness(tets.vertices, tets.tets))
    fixed = np.zeros(n, dtype=bool)
    fixed[boundary_ids] = True
    X = np.zeros((n, 3))
    X[boundary_ids] = boundary_positions
    inner = np.flatnonzero(~fixed)
    if inner.size:
        S_ii = S[inner][:, inner].tocsc()
        rhs = -(S[inner][:, np.flatnonzero(fixed)] @ X[fixed])
        try:
            X[inner] = spla.splu(S_ii).solve(rhs)
        except RuntimeError:  # a component with no boundary vertex: keep the rest shape there
            X[inner] = tets.vertices[inner]
    return X


def _grow(vertex_mask: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """The vertices of every tet that touches ``vertex_mask``."""
    touching = vertex_mask[tets].any(axis=1)
    out = vertex_mask.copy()
    out[tets[touching].ravel()] = True
    return out


def place_volume(
    source: TetMesh,
    boundary_ids: np.ndarray,
    boundary_positions: np.ndarray,
    interior: np.ndarray | None = None,
    stiffness: sp.spmatrix | None = None,
    anchor_weight: float = 1.0,
    surface: TriMesh | None = None,
    max_evaluations: int = 5000,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
) -> tuple[TetMesh, dict]:
    """The source tet mesh placed with its boundary on given positions and no inverted tet.

    Parameters
    ----------
    source : TetMesh
        Rest shape (reference orientation and shape of every tet).
    boundary_ids : (b,) int ndarray
    boundary_positions : (b, 3) float ndarray
        Where the boundary vertices go (on the target surface).
    interior : (n, 3) float ndarray, optional
        Starting positions of all vertices (default: :func:`harmonic_interior`).
    stiffness : sparse matrix, optional
        ``source``'s stiffness for the harmonic interior.
    anchor_weight : float
        Pull of the boundary vertices that must be freed towards their positions
        (see :func:`core.untangling.untangle`). FAUST 089 -> 090: 1 (default) untangles in 1,035 energy
        evaluations with the smallest volume ratio 0.19; 10 needs 2,324 and leaves 0.003; the boundary error
        is the same (0.0175 m).
    surface : TriMesh, optional
        The target surface: freed boundary vertices are projected back onto it wherever that inverts no
        tet.
    max_evaluations : int
        Budget of the untangling with the boundary freed (5,000 energy evaluations: bounded time inside a
        match; :func:`core.untangling.untangle` alone allows 20,000).
    progress, cancel
        See :mod:`core.progress`.

    Returns
    -------
    placed : TetMesh
        Source connectivity, new positions.
    stats : dict
        ``inverted_before`` (after the harmonic interior), ``inverted_after``, ``freed_boundary`` (boundary
        vertices left off the target surface, or off their positions when no surface is given),
        ``boundary_shift_mean/max`` (how far they moved),
        ``volume_ratio_min/max`` (against the rest shape scaled to the placed volume).
    """
    report = Reporter(progress, cancel)
    boundary_ids = np.asarray(boundary_ids, dtype=np.int64)
    boundary_positions = np.asarray(boundary_positions, dtype=np.float64)
    X = harmonic_interior(source, boundary_ids, boundary_positions, stiffness) if interior is None else np.array(
        interior, dtype=np.float64)
    X[boundary_ids] = boundary_positions
    rest_sign = np.sign(tet_signed_volumes(source.vertices, source.tets))
    if not np.abs(tet_signed_volumes(X, source.tets)).sum() > 0:
        # the correspondence collapsed the boundary (a degenerate map): start from the rest shape moved and
        # scaled onto the boundary positions, and let the pull bring the boundary there
        X = _rest_shape_on(source, boundary_ids, boundary_positions)
    inverted0 = int((tet_signed_volumes(X, source.tets) * rest_sign <= 0).sum())
    n = source.n_vertices
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[boundary_ids] = True
    stats: dict = {"inverted_after": inverted0}
    freed = np.zeros(n, dtype=bool)
    bad = tet_signed_volumes(X, source.tets) * rest_sign <= 0
    # a folded tet whose four corners lie on the boundary cannot unfold while the boundary is held
    # the interior relaxed towards the rest shapes (elastic): nearer the truth than harmonic (cactus:
    # 3.0e-4 against 6.0e-4), and it unfolds what the held boundary allows
    if not (bad & on_boundary[source.tets].all(axis=1)).any():
        X = untangle(X, source.tets, on_boundary, source.vertices, report.sub(0.0, 0.3), max_outer=10,
                     max_evaluations=min(1000, max_evaluations), relax_valid=True, stats=stats)
    if stats["inverted_after"] > 0:  # the boundary slides: free, pulled towards the surface
        freed = on_boundary.copy()
        X = untangle(X, source.tets, np.zeros(n, dtype=bool), source.vertices, report.sub(0.3, 0.9),
                     anchors=boundary_ids, anchor_positions=boundary_positions, anchor_weight=anchor_weight,
                     max_evaluations=max_evaluations, stats=stats)
        if surface is not None:
            X = _project_boundary_where_valid(X, source.tets, boundary_ids, surface, rest_sign)
        if stats["inverted_after"] > 0:
            # a map folded so badly that the folds do not come out (messy surfaces matched automatically):
            # start again from the rest shape, which has none, and let the pull bring the boundary as near
            # to the map as the tets allow (relax_valid: the rest shape has no inverted tet, and without it the
            # pull never ran: a FAUST tet pair whose untangling left 1 of 8,000 tets got the unmoved rest shape,
            # 0.77 x cbrt(volume) off its boundary, instead of 0.04); keep whichever has fewer inverted tets
            Y, left = _pulled_rest_shape(source, boundary_ids, boundary_positions, anchor_weight, max_evaluations,
                                         surface, rest_sign, report.sub(0.9, 1.0))
            kept = left < stats["inverted_after"]
            stats["restarted_from_rest"] = {"inverted_after": left, "kept": kept}
            if kept:
                X, stats["inverted_after"] = Y, left
        if surface is not None:
            _, _, off = locate_on_surface(X[boundary_ids], surface)
            freed[boundary_ids] = off > 1e-9 * np.ptp(surface.vertices, axis=0).max()
    shift = np.linalg.norm(X[boundary_ids] - boundary_positions, axis=1)
    stats.update(inverted_before=inverted0, freed_boundary=int(freed.sum()),
                 boundary_shift_mean=float(shift.mean()) if shift.size else 0.0,
                 boundary_shift_max=float(shift.max()) if shift.size else 0.0)
    report(1.0, "volume placed")
    return TetMesh(X, source.tets), stats


def _pulled_rest_shape(source: TetMesh, boundary_ids: np.ndarray, boundary_positions: np.ndarray,
                       anchor_weight: float, max_evaluations: int, surface: TriMesh | None, rest_sign: np.ndarray,
                       report: Reporter) -> tuple[np.ndarray, int]:
    """The rest shape on the boundary positions, pulled towards them: (n, 3) positions and their inverted tets.

    First a pull that may fold tets on the way (it goes furthest: on a FAUST tet pair 0.04 x cbrt(volume) off
    the positions, where the pure barrier stopped at 0.60), then, if folds are left, the barrier from the rest
    shape (no step folds a tet), and last the unmoved rest shape, which has none. The two pulls share
    ``max_evaluations``.
    """
    rest = _rest_shape_on(source, boundary_ids, boundary_positions)
    rest_left = int((tet_signed_volumes(rest, source.tets) * rest_sign <= 0).sum())  # 0 unless tets are flat
    for attempt, start_eps in enumerate((1.0, None)):
        Y = untangle(rest, source.tets, np.zeros(len(rest), dtype=bool), source.vertices,
                     report.sub(0.5 * attempt, 0.5 * attempt + 0.5), anchors=boundary_ids,
                     anchor_positions=boundary_positions, anchor_weight=anchor_weight,
                     max_evaluations=max(1, max_evaluations // 2), relax_valid=True, start_eps=start_eps)
        if surface is not None:
            Y = _project_boundary_where_valid(Y, source.tets, boundary_ids, surface, rest_sign)
        left = int((tet_signed_volumes(Y, source.tets) * rest_sign <= 0).sum())
        if left == 0 or left < rest_left:
            return Y, left
    return rest, rest_left


def _rest_shape_on(source: TetMesh, boundary_ids: np.ndarray, boundary_positions: np.ndarray) -> np.ndarray:
    """(n, 3): the rest tet mesh moved and scaled onto the boundary positions' centre and spread."""
    rest = source.vertices - source.vertices.mean(axis=0)
    spread = np.sqrt(((boundary_positions - boundary_positions.mean(axis=0)) ** 2).sum(axis=1).mean())
    size = np.sqrt((rest[boundary_ids] ** 2).sum(axis=1).mean())
    return rest * (spread / size if spread > 0 and size > 0 else 1.0) + boundary_positions.mean(axis=0)


def _project_boundary_where_valid(
    X: np.ndarray, tets: np.ndarray, boundary_ids: np.ndarray, surface: TriMesh, rest_sign: np.ndarray
) -> np.ndarray:
    """Boundary vertices moved onto ``surface`` (closest points), except around tets that would invert."""
    projected = project_onto_surface(X[boundary_ids], surface)
    keep = np.ones(len(boundary_ids), dtype=bool)
    slot = np.full(len(X), -1, dtype=np.int64)
    slot[boundary_ids] = np.arange(len(boundary_ids))
    for _ in range(20):
        Y = X.copy()
        Y[boundary_ids[keep]] = projected[keep]
        bad = tet_signed_volumes(Y, tets) * rest_sign <= 0
        if not bad.any():
            return Y
        touched = slot[tets[bad].ravel()]
        keep[touched[touched >= 0]] = False
    return X


def locate_in_tets(
    points: np.ndarray, mesh: TetMesh, candidates: int = 24
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tet containing each point and the point's barycentric weights in it.

    Parameters
    ----------
    points : (m, 3) float ndarray
    mesh : TetMesh
    candidates : int
        Tets tested per point: those with the nearest centroids.

    Returns
    -------
    tet : (m,) int ndarray
        The best candidate (the containing tet when ``inside``).
    weights : (m, 4) float ndarray
        Barycentric weights of the point in that tet (sum to 1; all >= 0 when inside).
    inside : (m,) bool ndarray
    """
    points = np.asarray(points, dtype=np.float64)
    V, T = mesh.vertices, mesh.tets
    k = int(min(candidates, len(T)))
    _, cand = cKDTree(V[T].mean(axis=1)).query(points, k=k)
    cand = np.asarray(cand).reshape(len(points), k)
    corners = V[T[cand]]  # (m, k, 4, 3)
    edges = corners[:, :, 1:] - corners[:, :, :1]  # (m, k, 3, 3)
    rhs = points[:, None, :] - corners[:, :, 0]
    # a tet counts when its volume is resolved relative to its edges (any unit; flat and collapsed tets are
    # skipped): an absolute bound dropped every tet of a small-unit mesh, and a flat tet above it stopped
    # LAPACK with a singular matrix
    det = np.linalg.det(edges)
    ok = np.abs(det) > 1e-12 * np.prod(np.linalg.norm(edges, axis=3), axis=2)
    lam = np.zeros((len(points), k, 3))
    system = np.transpose(edges[ok], (0, 2, 1))
    try:
        lam[ok] = np.linalg.solve(system, rhs[ok][..., None])[..., 0]
    except np.linalg.LinAlgError:  # an exactly singular pivot the determinant did not show
        lam[ok] = (np.linalg.pinv(system) @ rhs[ok][..., None])[..., 0]
    bary = np.concatenate([1.0 - lam.sum(axis=2, keepdims=True), lam], axis=2)
    score = np.where(ok, bary.min(axis=2), -np.inf)
    best = np.argmax(score, axis=1)
    rows = np.arange(len(points))
    return cand[rows, best], bary[rows, best], score[rows, best] >= -1e-9


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def points_through_volume(points: np.ndarray, source: TetMesh, placed: np.ndarray) -> np.ndarray:
    """Carry points from the source volume to where the placed volume puts them.

    A point inside a source tet keeps its barycentric weights in that tet. A point outside the tet mesh
    goes to the image of its nearest boundary point, plus its offset along the boundary's outward normal
    (measured on the source, applied along the placed boundary's normal, scaled by the change of size).

    Parameters
    ----------
    points : (m, 3) float ndarray
    source : TetMesh
        The rest tet mesh (outward-oriented boundary).
    placed : (n, 3) float ndarray
        Positions of the source's tet vertices in the target.

    Returns
    -------
    (m, 3) float ndarray
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
        raise VolFMapsError(f"points must be finite (m, 3) coordinates, got shape {points.shape}")
    placed = np.asarray(placed, dtype=np.float64)
    out = np.empty_like(points)
    if not len(points):
        return out
    tet, weights, inside = locate_in_tets(points, source)
    out[inside] = np.einsum("mk,mkd->md", weights[inside], placed[source.tets[tet[inside]]])
    outside = ~inside
    if outside.any():
        surface = source.boundary.surface
        ids = source.boundary.vertex_ids
        face, w, _ = locate_on_surface(points[outside], surface)
        foot = np.einsum("mk,mkd->md", w, surface.vertices[surface.faces[face]])
        src_normal = _face_normals(surface.vertices, surface.faces)[face]
        offset = np.einsum("md,md->m", points[outside] - foot, src_normal)
        placed_surface_vertices = placed[ids]
        image = np.einsum("mk,mkd->md", w, placed_surface_vertices[surface.faces[face]])
        dst_normal = _face_normals(placed_surface_vertices, surface.faces)[face]
        scale = np.cbrt(abs(tet_signed_volumes(placed, source.tets).sum()) / max(source.volume, 1e-300))
        out[outside] = image + (offset * scale)[:, None] * dst_normal
    return out


def volume_map_from_placement(target: TetMesh, placed: TetMesh) -> np.ndarray:
    """For each target tet vertex, the source tet vertex the placed volume puts nearest to it.

    Parameters
    ----------
    target : TetMesh
    placed : TetMesh
        The source tet mesh placed in the target.

    Returns
    -------
    (target.n_vertices,) int ndarray
        Source tet-vertex ids: the corner of largest weight of the placed tet that contains the vertex (or
        is nearest to it).
    """
    tet, weights, _ = locate_in_tets(target.vertices, placed)
    return placed.tets[tet, np.argmax(weights, axis=1)]


def transfer_points(result, points: np.ndarray) -> np.ndarray:
    """Carry points inside or near the source into the target through the placed volume.

    Rig joints, eyes and teeth, particles, lattice points: each point inside the source's tet mesh keeps
    its tet and barycentric weights, mapped by the placed (untangled) volume; a point outside goes by its
    nearest boundary point plus its offset along the normal (:func:`points_through_volume`).

    Parameters
    ----------
    result : MatchResult
        From :func:`core.match` with ``transfer_volume=True``.
    points : (m, 3) float ndarray
        In the source's coordinates.

    Returns
    -------
    (m, 3) float ndarray
        In the target's coordinates.
    """
    source = getattr(result, "source_tets", None)
    placed = getattr(result, "transferred_volume", None)
    if source is None or placed is None:
        raise VolFMapsError(
            "transfer_points needs a match with a placed volume: run core.match with transfer_volume=True"
        )
    return points_through_volume(points, source, placed.vertices)
