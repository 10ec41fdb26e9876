"""Retopology at wrap quality: the source's mesh laid onto the target surface and relaxed.

The surface correspondence alone snaps every source vertex onto a target vertex, so several source vertices
land on one point and faces collapse or flip. :func:`wrap` starts from those images (each source vertex's
matched point on the target surface; an image that faces against the way its neighbourhood turns the source, on
the facing side of the next finger, is first moved back to the near side, :func:`facing_images`) and relaxes the
mesh with an as-rigid-as-possible energy (Sorkine and Alexa 2007) against the source's own shape, scaled to the
target's area, with a soft pull towards the images, projecting every vertex back onto the target surface after each
step (onto the closest face that faces the same way as the vertex, so thin parts such as fingers do not swap sides):
the result follows the target smoothly, keeps the source's proportions locally and lies on the target surface.
The faces still flipped or collapsed after the relaxation are then smoothed out in place (:func:`mend_defects`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import VolFMapsError
from .mesh import TriMesh, vertex_normals
from .operators import surface_cotangent_stiffness, surface_mass
from .placement import boundary_positions, transfer_points
from .progress import CancelFlag, ProgressCallback, Reporter
from .tetrahedralize import SurfaceLocator

__all__ = ["wrap", "wrap_defects", "mend_defects", "WRAP_STARTS", "MEND_STEPS",
           "wrap_quality", "facing_images", "COLLAPSED_SHARE", "FACING_RINGS",
           "FACING_CANDIDATES"]

#: Rings of the source mesh over which :func:`facing_images` averages the rotation that carries each vertex's
#: neighbourhood onto its images (FAUST 089 -> 090, six maps: the wrap's flipped faces from 0.68-1.25% to 0.24-0.54%
#: with 10 rings and 32 candidates, against 0.47-1.07% with 5 rings and 16; ``docs/matching.md``).
FACING_RINGS = 10
#: Nearest target vertices :func:`facing_images` searches for one that faces the way the source vertex does.
FACING_CANDIDATES = 32

#: A wrapped face counts as collapsed when its area is below this share of its own area on the source, the source
#: scaled to the target's area (:func:`wrap_defects`).
COLLAPSED_SHARE = 0.01

#: Steps of :func:`mend_defects` after the relaxation (each: the vertices of flagged faces and their neighbours
#: moved halfway to their neighbours' cotangent-weighted centroid, then back onto the target). Measured on the
#: shared pairs (``docs/matching.md``): 20 steps leave 14-31% more flagged faces than 40, 80 steps 0-13% fewer.
MEND_STEPS = 40


def _edge_weights(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique edges (e, 2) and positive cotangent weights (e,) (negative ones clamped, for stability)."""
    with np.errstate(invalid="ignore", divide="ignore"):  # degenerate faces of a messy input: weights nan/inf
        S = sp.coo_matrix(-surface_cotangent_stiffness(vertices, faces))
    upper = S.row < S.col
    edges = np.column_stack([S.row[upper], S.col[upper]])
    data = S.data[upper]
    finite = np.isfinite(data)
    scale = float(np.abs(data[finite]).mean()) if finite.any() else 1.0
    weights = np.maximum(np.where(finite, data, 0.0), 1e-3 * max(scale, 1e-300))
    return edges, weights


def _face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f, 3) unnormalised face normals (twice the area long)."""
    return np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])


def _target_normals_under(vertices: np.ndarray, faces: np.ndarray, target: TriMesh,
                          locator: SurfaceLocator | None = None) -> np.ndarray:
    """(f, 3) unnormalised normals of the target faces closest to each face's centroid (``locator``: a
    :class:`SurfaceLocator` of the target, to reuse)."""
    face, _, _ = (locator or SurfaceLocator(target))(vertices[faces].mean(axis=1))
    return _face_normals(target.vertices, target.faces[face])


def _flipped(vertices: np.ndarray, faces: np.ndarray, target: TriMesh,
             locator: SurfaceLocator | None = None) -> np.ndarray:
    """(f,) bool: faces whose normal opposes the target's normal under their centroid."""
    under = _target_normals_under(vertices, faces, target, locator)
    return np.einsum("ij,ij->i", _face_normals(vertices, faces), under) <= 0


def _bad_faces(positions: np.ndarray, faces: np.ndarray, target: TriMesh,
               locator: SurfaceLocator | None = None) -> np.ndarray:
    """(f,) bool: faces flipped (:func:`_flipped`) or collapsed (area below 1% of the mean face's).

    The relaxation's trust in its start; :func:`wrap_defects` (for the user) judges collapse against each face's
    own source area instead. Using that here too was not measured, so the wraps keep the test they were measured
    with.
    """
    area = np.linalg.norm(_face_normals(positions, faces), axis=1)
    return (area <= 0.01 * max(float(area.mean()), 1e-300)) | _flipped(positions, faces, target, locator)


def _rotations(covariance: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations nearest to each covariance (SVD, reflections removed)."""
    U, _, Vt = np.linalg.svd(covariance)
    R = np.matmul(Vt.transpose(0, 2, 1), U.transpose(0, 2, 1))
    bad = np.linalg.det(R) < 0
    if bad.any():
        Vt[bad, 2] *= -1
        R[bad] = np.matmul(Vt[bad].transpose(0, 2, 1), U[bad].transpose(0, 2, 1))
    return R


def _covariances(P: np.ndarray, edges: np.ndarray, w: np.ndarray, e_rest: np.ndarray) -> np.ndarray:
    """(n, 3, 3) weighted covariances of each vertex's rest edges (e, 3) with their current ones in ``P`` (n, 3)."""
    e_cur = P[edges[:, 1]] - P[edges[:, 0]]
    outer = w[:, None, None] * e_rest[:, :, None] * e_cur[:, None, :]  # (e, 3, 3)
    cov = np.zeros((len(P), 3, 3))
    for end in (0, 1):
        np.add.at(cov, edges[:, end], outer)
    return cov


def facing_images(source: TriMesh, target: TriMesh, images: np.ndarray, rings: int = FACING_RINGS,
                  candidates: int = FACING_CANDIDATES) -> np.ndarray:
    """``images`` with every target vertex that faces against its source vertex replaced by a near one that does not.

    A spectral map cannot tell the two sides of a thin gap apart (the facing sides of two fingers, 1-5 mm apart on
    FAUST): it sends some vertices of one finger to the facing side of the next, and a wrap pulled there folds the
    mesh across the gap, every face of the strip flipped against the truth while lying flat on the target. The
    rotation that carries a vertex's neighbourhood (``rings`` rings, where most images are right) onto its images
    turns the vertex's source normal into the normal its image should have; an image whose target normal opposes it
    is moved to the nearest of its ``candidates`` nearest target vertices whose normal agrees.

    Parameters
    ----------
    source, target : TriMesh
    images : (source.n_vertices,) int ndarray
        For each source vertex a target vertex.
    rings : int
    candidates : int

    Returns
    -------
    (source.n_vertices,) int ndarray
        The images, those facing the wrong way replaced (kept where no candidate faces the right way). A target
        oriented inside out against the source (most images facing against) is judged with its normals reversed.
    """
    return _facing_images(source, target, np.asarray(images, dtype=np.int64),
                          *_edge_weights(source.vertices, source.faces), rings, candidates)


def _facing_images(source: TriMesh, target: TriMesh, images: np.ndarray, edges: np.ndarray, w: np.ndarray,
                   rings: int = FACING_RINGS, candidates: int = FACING_CANDIDATES) -> np.ndarray:
    """:func:`facing_images` with the source's unique edges (e, 2) and cotangent weights (e,) given
    (:func:`_edge_weights`; cotangents do not change when the source is scaled)."""
    n = source.n_vertices
    if not len(edges) or rings < 0:
        return images
    e_rest = source.vertices[edges[:, 1]] - source.vertices[edges[:, 0]]
    cov = _covariances(target.vertices[images], edges, w, e_rest).reshape(n, 9)
    ring = sp.coo_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n)).tocsr()
    for _ in range(int(rings)):
        cov = ring @ cov + cov
    predicted = np.einsum("nij,nj->ni", _rotations(cov.reshape(n, 3, 3)), vertex_normals(source.vertices, source.faces))
    target_normals = vertex_normals(target.vertices, target.faces)
    facing = np.einsum("ij,ij->i", predicted, target_normals[images])
    if np.count_nonzero(facing < 0) > np.count_nonzero(facing > 0):
        target_normals, facing = -target_normals, -facing
    wrong = np.flatnonzero(facing < 0)
    if not len(wrong):
        return images
    from scipy.spatial import cKDTree

    k = int(min(max(candidates, 1), target.n_vertices))
    _, near = cKDTree(target.vertices).query(target.vertices[images[wrong]], k=k)
    near = np.asarray(near).reshape(len(wrong), k)
    agrees = np.einsum("mkd,md->mk", target_normals[near], predicted[wrong]) > 0
    out = images.copy()
    out[wrong] = np.where(agrees.any(axis=1), near[np.arange(len(wrong)), agrees.argmax(axis=1)], images[wrong])
    return out


#: The starts :func:`wrap` can relax from: ``"map"``, the matched vertices; ``"volume"``, the source's vertices carried
#: through the placed volume; ``"auto"``, both where the match placed a volume, the one with fewer defects kept.
WRAP_STARTS = ("auto", "map", "volume")


def wrap(
    result,
    *,
    iterations: int = 30,
    pull: float = 3.0,
    start: str = "auto",
    mend_steps: int = MEND_STEPS,
    stats: dict | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
) -> TriMesh:
    """The source's vertices and faces laid on the target surface and relaxed (Faceform-Wrap-like).

    Parameters
    ----------
    result : MatchResult
        From :func:`core.match`; its ``source_surface_map`` gives the starting images, and its placed volume
        (``transfer_volume=True``) a second start.
    iterations : int
        Relaxation steps (each: rotations, one sparse solve, a projection onto the target).
    pull : float
        Weight of the pull towards the starting images, relative to the shape term, where the start is sound
        (around collapsed or flipped faces it is 50 times weaker, so the source's shape fills them in); larger
        follows the correspondence more closely, and its noise with it.
    start : {"auto", "map", "volume"}
        Where the relaxation starts (:data:`WRAP_STARTS`). ``"map"``: each source vertex at its matched target
        vertex (those facing the wrong way re-snapped, :func:`facing_images`): exact where the map is, but a map
        between differently sized meshes sends several vertices to one, and their faces collapse. ``"volume"``:
        each source vertex carried through the placed volume (:func:`core.transfer_points`; its tets are never
        inverted, so the start folds only where the projection onto the target does), then onto the target:
        smoother, but only as fine as the tets.
        ``"auto"`` (default): both relaxed for a third of the steps, and the one with fewer flipped or collapsed
        faces (:func:`wrap_defects`) relaxed to the end; ties keep the map, so a map with no defect after a third
        of the steps is kept without relaxing the volume. Without a placed volume, the map.
    mend_steps : int
        Steps of :func:`mend_defects` on the faces still flagged after the relaxation (0: none).
    stats : dict, optional
        Filled with what the wrap did: ``"start"``, the start relaxed to the end (``"map"`` or ``"volume"``);
        ``"steps_at_choice"``, the steps after which the starts were compared (all of them when only one start was
        possible); ``"defects_at_choice"`` (only when ``start="auto"`` had two), ``{start: faces flagged by
        wrap_defects}``, the volume absent when the map had none (it is then not relaxed); ``"defects_before_mend"``
        and ``"defects"``, the faces flagged before and after :func:`mend_defects`.
    progress, cancel
        See :mod:`core.progress`.

    Returns
    -------
    TriMesh
        ``result.source_surface``'s faces with every vertex on the target surface.
    """
    report = Reporter(progress, cancel)
    source, target = result.source_surface, result.target_surface
    images = np.asarray(result.source_surface_map, dtype=np.int64)
    if images.shape != (source.n_vertices,):
        raise VolFMapsError("the match has no source-to-target map for every source vertex: run core.match again")
    if not (np.isfinite(pull) and pull >= 0 and int(iterations) >= 0 and int(mend_steps) >= 0):
        raise VolFMapsError("wrap needs iterations >= 0, mend_steps >= 0 and a finite pull >= 0")
    if start not in WRAP_STARTS:
        raise VolFMapsError(f"wrap: start must be one of {', '.join(WRAP_STARTS)}, got {start!r}")
    has_volume = getattr(result, "transferred_volume", None) is not None \
        and getattr(result, "source_tets", None) is not None
    if start == "volume" and not has_volume:
        raise VolFMapsError("wrap(start='volume') needs a match with a placed volume: run core.match with "
                            "transfer_volume=True, or use start='map'")
    iterations = int(iterations)
    scale = np.sqrt(target.area / max(source.area, 1e-300))
    rest = source.vertices * scale
    edges, w = _edge_weights(rest, source.faces)
    locator = SurfaceLocator(target)
    names = ["map", "volume"] if start == "auto" and has_volume else [start if start != "auto" else "map"]
    first = min(iterations, max(1, iterations // 3)) if len(names) > 1 else iterations
    work = first * len(names) + iterations - first
    done = 0
    relaxations: list[_Relaxation] = []
    counts: list[int] = []
    for name in names:
        if counts and counts[0] == 0:
            break  # the map left no defect: the volume cannot have fewer, and a tie keeps the map
        if name == "map":
            begin = boundary_positions(source.vertices, source, target,
                                       _facing_images(source, target, images, edges, w))
        else:
            carried = transfer_points(result, source.vertices)
            if not np.isfinite(carried).all():
                if start == "volume":
                    raise VolFMapsError("wrap(start='volume'): the placed volume carries some source vertices to "
                                        "no finite place; use start='map'")
                break  # "auto": the map alone
            begin = _onto(carried, source.faces, locator, target)
        relaxation = _Relaxation(rest, source.faces, edges, w, begin, target, pull, locator)
        for _ in range(first):
            report(done / max(work, 1), f"wrap: relaxing from the {name} ({done + 1}/{work})")
            relaxation.step()
            done += 1
        relaxations.append(relaxation)
        if len(names) > 1:
            counts.append(int(wrap_defects(TriMesh(relaxation.P, source.faces), target, source).sum()))
    kept = int(np.argmin(counts)) if counts else 0  # the first (the map) on a tie
    if stats is not None:
        stats.update({"steps_at_choice": first, **({"defects_at_choice": dict(zip(names, counts))} if counts else {}),
                      "start": names[kept]})
    chosen = relaxations[kept]
    work += int(mend_steps)
    for _ in range(iterations - first):
        report(done / max(work, 1), f"wrap: relaxing from the {names[kept]} ({done + 1}/{work})")
        chosen.step()
        done += 1
    mended = mend_defects(chosen.P, source.faces, rest, target, steps=int(mend_steps), edges=edges, weights=w,
                          locator=locator, stats=stats, progress=report.sub(done / max(work, 1), 1.0))
    report(1.0, "wrap done")
    return TriMesh(_apart(mended, source.faces, source.vertices, target), source.faces)


class _Relaxation:
    """One as-rigid-as-possible relaxation of ``faces`` on the target, pulled towards ``start`` (n, 3): the state
    :func:`wrap` steps (rest shape (n, 3), unique edges (e, 2) and weights (e,), the factorised system)."""

    def __init__(self, rest: np.ndarray, faces: np.ndarray, edges: np.ndarray, w: np.ndarray, start: np.ndarray,
                 target: TriMesh, pull: float, locator) -> None:
        n = len(rest)
        L = sp.coo_matrix((np.r_[w, w, -w, -w], (np.r_[edges[:, 0], edges[:, 1], edges[:, 0], edges[:, 1]],
                                                  np.r_[edges[:, 0], edges[:, 1], edges[:, 1], edges[:, 0]])),
                          shape=(n, n)).tocsr()
        mass = np.nan_to_num(np.asarray(surface_mass(rest, faces).diagonal()))
        mass = np.maximum(mass, 1e-6 * max(float(mass.mean()), 1e-300))  # a vertex of degenerate faces only
        # trust the start where it is sound; around collapsed or flipped faces let the shape decide
        trusted = np.ones(n)
        trusted[faces[_bad_faces(start, faces, target, locator)].ravel()] = 0.0
        self.pull_w = float(pull) * float(w.sum()) / max(float(mass.sum()), 1e-300) * mass * (0.02 + trusted)
        self.solver = spla.splu((L + sp.diags(self.pull_w + 1e-12 * float(w.mean()))).tocsc())
        self.edges, self.w, self.faces = edges, w, faces
        self.e_rest = rest[edges[:, 1]] - rest[edges[:, 0]]
        self.start, self.P = start, start.copy()
        self.target, self.locator = target, locator

    def step(self) -> None:
        """Rotations, one sparse solve, the projection onto the target."""
        edges, w = self.edges, self.w
        R = _rotations(_covariances(self.P, edges, w, self.e_rest))
        rotated = 0.5 * np.einsum("eij,ej->ei", R[edges[:, 0]] + R[edges[:, 1]], self.e_rest) * w[:, None]
        b = np.zeros((len(self.P), 3))
        np.add.at(b, edges[:, 1], rotated)
        np.add.at(b, edges[:, 0], -rotated)
        self.P = _onto(self.solver.solve(b + self.pull_w[:, None] * self.start), self.faces, self.locator,
                       self.target)


def _apart(projected: np.ndarray, faces: np.ndarray, rest: np.ndarray, target: TriMesh) -> np.ndarray:
    """``projected`` with every vertex the projection put onto another one (closer than 1e-9 of the target's
    diagonal: two vertices snapped to one target corner, FAUST with 5 landmarks) but apart on the source moved to
    the target point closest to halfway towards its neighbours' centroid, so no face of the wrap collapses."""
    from scipy.spatial import cKDTree

    from .tetrahedralize import locate_on_surface

    diagonal = float(np.linalg.norm(np.ptp(target.vertices, axis=0))) or 1.0
    pairs = cKDTree(projected).query_pairs(1e-9 * diagonal, output_type="ndarray")
    if len(pairs):  # vertices that coincide on the source already (an unwelded export) stay together
        scale = float(np.linalg.norm(np.ptp(rest, axis=0))) or 1.0
        pairs = pairs[np.linalg.norm(rest[pairs[:, 0]] - rest[pairs[:, 1]], axis=1) > 1e-9 * scale]
    if not len(pairs):
        return projected
    moved = np.unique(pairs.max(axis=1))
    n = len(projected)
    edges = TriMesh(projected, faces).edges()
    rows, cols = np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]]
    adjacency = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)).tocsr()[moved]
    degree = np.maximum(np.asarray(adjacency.sum(axis=1)).ravel(), 1.0)
    centroid = (adjacency @ projected) / degree[:, None]
    face, weights, _ = locate_on_surface(0.5 * (projected[moved] + centroid), target)
    out = projected.copy()
    out[moved] = np.einsum("mk,mkd->md", weights, target.vertices[target.faces[face]])
    return out


def _onto(P: np.ndarray, faces: np.ndarray, locator, target: TriMesh) -> np.ndarray:
    """``P`` projected onto the target surface, each vertex onto a face that faces like the vertex's own."""
    face, weights, _ = locator(P, vertex_normals(P, faces))
    return np.einsum("mk,mkd->md", weights, target.vertices[target.faces[face]])


def _defects(P: np.ndarray, faces: np.ndarray, target: TriMesh, rest_area: np.ndarray,
             locator: SurfaceLocator | None = None, largest: float | None = None) -> np.ndarray:
    """(f,) bool: of ``faces`` (f, 3) on ``P``, those flipped or below :data:`COLLAPSED_SHARE` of ``rest_area``
    (f,), faces of no rest area (below 1e-12 of ``largest``, default the largest given) not judged
    (:func:`wrap_defects`)."""
    largest = float(rest_area.max(initial=0.0)) if largest is None else largest
    judged = rest_area > 1e-12 * max(largest, 1e-300)  # degenerate on the source already
    collapsed = np.linalg.norm(_face_normals(P, faces), axis=1) < COLLAPSED_SHARE * rest_area
    return judged & (_flipped(P, faces, target, locator) | collapsed)


def _against_neighbours(normals: np.ndarray, faces_of: sp.csr_matrix) -> np.ndarray:
    """(f,) cosine between each face's normal (f, 3) and the sum of the unit normals of the faces sharing a vertex
    with it (``faces_of``: the (n, f) vertex-face incidence)."""
    unit = normals / np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]
    around = faces_of.T @ (faces_of @ unit)
    return np.einsum("ij,ij->i", unit, around) / np.maximum(np.linalg.norm(around, axis=1), 1e-300)


def mend_defects(positions: np.ndarray, faces: np.ndarray, rest: np.ndarray, target: TriMesh, *,
                 steps: int = MEND_STEPS, edges: np.ndarray | None = None, weights: np.ndarray | None = None,
                 locator: SurfaceLocator | None = None, stats: dict | None = None,
                 progress: ProgressCallback | None = None,
                 cancel: CancelFlag = None) -> np.ndarray:
    """A wrap's flipped and collapsed faces smoothed out where they are, the rest of the mesh left as it is.

    Each step moves the vertices of the flagged faces and their one-ring halfway towards the centroid of their
    neighbours (weighted by the rest shape's cotangent ``weights``) and projects them back onto the target (onto a
    face that faces like the vertex); the positions with the fewest flagged faces over the steps are returned, so
    the count never rises. On FAUST 089 -> 090 the faces flipped against the true target's fell from 47 to 24
    (automatic) and from 43 to 40 (5 landmarks), at the same mean error (``docs/matching.md``).

    Parameters
    ----------
    positions : (n, 3) float ndarray
        The wrapped vertices, on the target surface.
    faces : (f, 3) int ndarray
    rest : (n, 3) float ndarray
        The source's vertices scaled to the target's area (collapse is judged against their face areas).
    target : TriMesh
    steps : int
        Smoothing steps (:data:`MEND_STEPS`); 0 returns ``positions``.
    edges : (e, 2) int ndarray, optional
    weights : (e,) float ndarray, optional
        Unique edges and positive weights of the rest shape; default its cotangent weights, negative ones clamped.
    locator : SurfaceLocator, optional
        The target's (:class:`core.tetrahedralize.SurfaceLocator`), to reuse; default a new one.
    stats : dict, optional
        Filled with ``"defects_before_mend"`` and ``"defects"`` (flagged faces before and after).
    progress, cancel
        See :mod:`core.progress`.

    Returns
    -------
    (n, 3) float ndarray
    """
    report = Reporter(progress, cancel)
    P = np.array(positions, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    rest = np.asarray(rest, dtype=np.float64)
    n = len(P)
    if P.ndim != 2 or P.shape[1] != 3 or rest.shape != P.shape or faces.ndim != 2 or faces.shape[1] != 3 \
            or (faces.size and (faces.min() < 0 or faces.max() >= n)):
        raise VolFMapsError("mend_defects: positions and rest must be (n, 3) and faces (f, 3) vertex ids below n")
    if int(steps) < 0:
        raise VolFMapsError(f"mend_defects: steps must be >= 0, got {steps}")
    if edges is None or weights is None:
        edges, weights = _edge_weights(rest, faces)
    locator = SurfaceLocator(target) if locator is None else locator
    rest_area = np.linalg.norm(_face_normals(rest, faces), axis=1)
    largest = float(rest_area.max(initial=0.0))
    flagged = _defects(P, faces, target, rest_area, locator)
    before = int(flagged.sum())
    # a face must not be turned over where it lies against its neighbours as it does on the source: where the
    # target under its centroid faces the other way (a thin part, a crease) it is flagged though sound, and turning
    # it would clear the flag. Only a face folded against its neighbours, unlike on the source, may turn.
    faces_of = sp.csr_matrix((np.ones(faces.size), (faces.ravel(), np.repeat(np.arange(len(faces)), 3))),
                             shape=(n, len(faces)))
    normals_before = _face_normals(P, faces)
    keeps_side = (_against_neighbours(normals_before, faces_of) > 0) | \
        (_against_neighbours(_face_normals(rest, faces), faces_of) <= 0)
    best, fewest = P, before
    rows, cols = np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]]
    W = sp.coo_matrix((np.r_[weights, weights], (rows, cols)), shape=(n, n)).tocsr()
    ring = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)).tocsr()
    degree = np.maximum(np.asarray(W.sum(axis=1)).ravel(), 1e-300)
    for step in range(int(steps)):
        if not flagged.any():
            break
        report(step / steps, f"wrap: mending {int(flagged.sum())} flipped or collapsed faces ({step + 1}/{steps})")
        moving = np.zeros(n, dtype=bool)
        moving[faces[flagged].ravel()] = True
        moving |= ring @ moving.astype(np.float64) > 0
        ids = np.flatnonzero(moving)
        P = P.copy()
        P[ids] += 0.5 * ((W[ids] @ P) / degree[ids, None] - P[ids])
        face, bary, _ = locator(P[ids], vertex_normals(P, faces)[ids])
        P[ids] = np.einsum("mk,mkd->md", bary, target.vertices[target.faces[face]])
        near = np.flatnonzero(np.asarray(faces_of[ids].sum(axis=0)).ravel() > 0)
        flagged = flagged.copy()
        turned = np.einsum("ij,ij->i", _face_normals(P, faces[near]), normals_before[near]) <= 0
        flagged[near] = _defects(P, faces[near], target, rest_area[near], locator, largest) | \
            (keeps_side[near] & turned)
        if flagged.sum() < fewest:
            best, fewest = P, int(flagged.sum())
    if stats is not None:
        stats.update({"defects_before_mend": before,
                      "defects": int(_defects(best, faces, target, rest_area, locator).sum())})
    report(1.0, "wrap: mended")
    return best


def wrap_defects(wrapped: TriMesh, target: TriMesh, rest: TriMesh | None = None) -> np.ndarray:
    """The faces of a wrapped mesh an artist should look at: flipped or collapsed.

    Parameters
    ----------
    wrapped : TriMesh
        From :func:`wrap`.
    target : TriMesh
        The surface it was wrapped on.
    rest : TriMesh, optional
        The source surface (the same faces as ``wrapped``); with it, faces whose area is below
        :data:`COLLAPSED_SHARE` of their own area on it (scaled to the target's area) count as collapsed, and
        faces of no area on it (a messy input's) are not judged.

    Returns
    -------
    (f,) bool ndarray
        Faces whose normal opposes the target's normal under their centroid (flipped), or collapsed. Without
        ground truth these are the defects a wrap can be checked for; on a fold (an armpit) the target under a
        face's centroid can lie on the other side, so a face flagged there may be sound and a face on the wrong
        side of the fold may be missed (``docs/matching.md``).
    """
    V, F = wrapped.vertices, wrapped.faces
    if rest is None:
        return _flipped(V, F, target)
    if rest.faces.shape != F.shape or not np.array_equal(rest.faces, F):
        raise VolFMapsError("wrap_defects: rest must be the surface that was wrapped (the same faces)")
    rest_area = np.linalg.norm(_face_normals(rest.vertices, F), axis=1) * target.area / max(rest.area, 1e-300)
    return _defects(V, F, target, rest_area)


def wrap_quality(wrapped: TriMesh, target: TriMesh, reference_normals: np.ndarray | None = None) -> dict:
    """How valid a wrapped mesh is: distance to the target surface, closest vertex pair, flipped faces.

    Parameters
    ----------
    wrapped : TriMesh
    target : TriMesh
    reference_normals : (f, 3) float ndarray, optional
        Normals each wrapped face should agree with (e.g. the true target's faces for a same-connectivity
        pair); default: the target surface's normal under each face's centroid.

    Returns
    -------
    dict
        ``max_surface_distance`` and ``min_vertex_distance`` (fractions of the target's bounding-box
        diagonal) and ``flipped_faces`` (share of faces whose normal opposes the reference).
    """
    from scipy.spatial import cKDTree

    from .tetrahedralize import locate_on_surface

    diag = float(np.linalg.norm(np.ptp(target.vertices, axis=0)))
    _, _, dist = locate_on_surface(wrapped.vertices, target)
    pairs, _ = cKDTree(wrapped.vertices).query(wrapped.vertices, k=2)
    V, F = wrapped.vertices, wrapped.faces
    normals = _face_normals(V, F)
    if reference_normals is None:
        reference_normals = _target_normals_under(V, F, target)
    flipped = np.einsum("ij,ij->i", normals, reference_normals) <= 0
    return {"max_surface_distance": float(dist.max()) / diag, "min_vertex_distance": float(pairs[:, 1].min()) / diag,
            "flipped_faces": float(flipped.mean())}
