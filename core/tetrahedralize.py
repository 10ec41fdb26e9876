"""Tetrahedralisation of surfaces with fTetWild (pytetwild), and the embedding of the input surface.

fTetWild's output boundary is NOT the input surface (it lies within the envelope ``epsilon`` of it
and has other vertices), so :func:`tetrahedralize` also returns a :class:`SurfaceEmbedding`: for
every input surface vertex, the boundary face of the tet mesh nearest to it, that face's tet and
the barycentric weights of the closest point. Any function on the tet vertices can then be
evaluated on the ORIGINAL surface vertices.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
import types
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .errors import MeshError, TetrahedralizationError
from .mesh import TetMesh, TriMesh
from .progress import CancelFlag, ProgressCallback, Reporter

__all__ = [
    "PRESETS",
    "SurfaceEmbedding",
    "tetrahedralize",
    "simplified_input",
    "embed_surface",
    "closest_points_on_triangles",
    "SurfaceLocator",
    "locate_on_surface",
    "tet_quality",
    "check_edge_length_fac",
    "MIN_EDGE_LENGTH_FAC",
    "LOW_PRIORITY_NICENESS",
]

#: fTetWild parameter presets. ``edge_length_fac`` is relative to the bounding-box diagonal,
#: ``epsilon`` the envelope relative to it; see ``docs/tetrahedralization.md`` for timings. fTetWild
#: may end its optimisation passes before the mesh reaches the edge length (its results also vary from
#: run to run, fTetWild issue #72): with 5 passes, 2 of 16 runs on a 642-vertex sphere at
#: ``edge_length_fac=0.025`` stopped at 600 vertices instead of ~8,500; with 20 passes, none did, at no
#: measurable cost on FAUST (3.3 s either way), though it still happens rarely (one CI run of the tests).
PRESETS: dict[str, dict] = {
    "draft": dict(edge_length_fac=0.05, epsilon=3e-3, stop_energy=50.0, num_opt_iter=20),
    "balanced": dict(edge_length_fac=0.03, epsilon=2e-3, stop_energy=50.0, num_opt_iter=20),
    "fine": dict(edge_length_fac=0.02, epsilon=1e-3, stop_energy=20.0, num_opt_iter=20),
}

_FTETWILD_KEYS = {
    "edge_length_fac", "edge_length_abs", "optimize", "simplify", "epsilon", "stop_energy",
    "coarsen", "num_threads", "num_opt_iter", "disable_filtering",
}

#: The finest tet edge length accepted, relative to the bounding-box diagonal. The tet count grows
#: as its inverse cube (FAUST: 2.6k tet vertices at 0.03, 10k at 0.012), and fTetWild cannot be
#: interrupted, so a smaller value would freeze the caller for a long time.
MIN_EDGE_LENGTH_FAC = 0.005


def check_edge_length_fac(value) -> None:
    """Raise a clear error unless ``value`` is a usable fTetWild ``edge_length_fac``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
        MIN_EDGE_LENGTH_FAC <= value < 1.0
    ):
        raise TetrahedralizationError(
            f"edge_length_fac must be a number in [{MIN_EDGE_LENGTH_FAC}, 1) (a fraction of the "
            f"bounding-box diagonal; balanced uses 0.03, fine 0.02), got {value!r}. Smaller values "
            "make hundreds of thousands of tets, and fTetWild cannot be interrupted"
        )


#: Seconds between two looks at a running fTetWild child (progress, cancel).
_WORKER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_ftetwild_worker.py")


#: The input surface is decimated before fTetWild until its mean edge is about this share of the target tet
#: edge (:func:`simplified_input`). fTetWild's time grows with the input's faces, not only with the tets it makes:
#: FAUST tr_reg_089 and 090 (6,890 vertices each, balanced, one thread) took 7.8-9.0 s of CPU, decimated
#: 5.3-5.8 s, for about as many tets and the same distances of the original vertices from the tet boundary
#: (``docs/tetrahedralization.md``).
INPUT_EDGE_SHARE = 0.4


def simplified_input(surface: TriMesh, edge_length: float, tolerance: float) -> TriMesh:
    """``surface`` decimated for fTetWild (quadric error, :func:`core.proxy.decimate`) to a mean edge of about
    :data:`INPUT_EDGE_SHARE` x ``edge_length``, if every input vertex stays within ``tolerance`` of it.

    Otherwise decimations 1.4 and 2 times as fine are tried, then ``surface`` itself is returned; also when the
    decimation would remove under a fifth of the vertices, or when fast-simplification is missing or fails. With
    ``tolerance`` fTetWild's envelope, the tet boundary stays within two envelopes of the input.

    Parameters
    ----------
    surface : TriMesh
        Without degenerate faces.
    edge_length : float
        fTetWild's target tet edge length, in the surface's units.
    tolerance : float
        Largest distance of an input vertex from the decimated surface, in the surface's units.

    Returns
    -------
    TriMesh
    """
    from .proxy import _simplifier, decimate

    area = float(surface.area)
    edge = INPUT_EDGE_SHARE * float(edge_length)
    if not (np.isfinite(area) and area > 0.0 and edge > 0.0) or _simplifier() is None:
        return surface
    # a mesh of equilateral triangles of edge e has about area / (0.866 e^2) vertices
    target = int(area / (0.866 * edge * edge))
    for vertices in (target, int(1.4 * target), 2 * target):
        if vertices >= 0.8 * surface.n_vertices or vertices < 200:
            break
        try:
            proxy, _ = decimate(surface, vertices)
            close = 0 < proxy.n_vertices < surface.n_vertices \
                and locate_on_surface(surface.vertices, proxy)[2].max() <= tolerance
        except Exception:  # noqa: BLE001 - a speed-up only: whatever fails, fTetWild gets the input as it is
            break
        if close:
            return proxy
    return surface


def _time_limit(n_faces: int) -> float:
    """Seconds fTetWild may compute: 60 s plus 2 ms per input face (FAUST's 13.8k faces: 88 s; it needs
    about 7 s on an idle machine; a 220k-face body needed 232 s of the 500 allowed). CPU seconds where they can be
    read (:func:`core.child_process.run_worker`), so other jobs on the machine do not make it run out."""
    return 60.0 + 0.002 * n_faces


#: Nice steps of a low-priority fTetWild child (``tetrahedralize(..., low_priority=True)``).
LOW_PRIORITY_NICENESS = 15


def _run_ftetwild(vertices: np.ndarray, faces: np.ndarray, options: dict, report: Reporter, niceness: int = 0):
    """fTetWild in a child process (``_ftetwild_worker.py``): (V, T) arrays, or a clear error."""
    import json

    from .child_process import run_worker

    with tempfile.TemporaryDirectory(prefix="volfmaps_tetwild_") as scratch:
        source, destination = os.path.join(scratch, "in.npz"), os.path.join(scratch, "out.npz")
        np.savez(source, vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces, np.int64),
                 options=json.dumps({k: (v.item() if isinstance(v, np.generic) else v) for k, v in options.items()}))
        limit = _time_limit(len(faces))
        try:
            code, last = run_worker([_WORKER, source, destination], report, limit, scratch, niceness)
        except TimeoutError:
            raise TetrahedralizationError(
                f"fTetWild did not finish within {limit:.0f} s of computing on this {len(faces)}-face surface, far "
                "longer than a surface of that size needs (it happens on soups of intersecting "
                "triangles); it was stopped and nothing was changed. Repair the surface (remesh, "
                "or close and merge its pieces) or try preset='draft'"
            ) from None
        if code != 0 or not os.path.isfile(destination):
            how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
            raise TetrahedralizationError(
                f"fTetWild {how} on this surface ({last}); nothing was changed. Try preset='fine', "
                "a smaller epsilon, or repair the surface (close holes, remove degenerate faces)"
            )
        with np.load(destination) as out:
            return out["vertices"], out["tets"]


def _check_pytetwild() -> None:
    """A clear error when pytetwild is missing, without loading it: fTetWild runs in the child process, and
    loading its native library here from a worker thread while the main thread loads another one deadlocked
    (two dynamic loaders waiting for each other)."""
    import importlib.util

    if importlib.util.find_spec("pytetwild") is None:
        raise TetrahedralizationError(
            "pytetwild is not installed; install it with 'pip install pytetwild' (the Blender extension bundles it)")


def _import_pytetwild():
    """Import pytetwild without pyvista (pytetwild >= 0.3 imports it only to register an accessor)."""
    if "pytetwild" in sys.modules:
        return sys.modules["pytetwild"]
    stub = None
    try:
        import pyvista  # noqa: F401
    except ImportError:
        stub = types.ModuleType("pyvista")
        sys.modules["pyvista"] = stub
    try:
        import pytetwild
    except ImportError as exc:
        raise TetrahedralizationError(
            f"pytetwild is not installed ({exc}); install it with 'pip install pytetwild' "
            "(the Blender extension bundles it)"
        ) from None
    finally:
        if stub is not None and sys.modules.get("pyvista") is stub:
            del sys.modules["pyvista"]
    return pytetwild


@dataclass(frozen=True, eq=False)
class SurfaceEmbedding:
    """Where each vertex of an input surface lies on a tet mesh's boundary.

    Attributes
    ----------
    face : (ns,) int ndarray
        Index into ``tet_mesh.boundary.faces`` of the face nearest to each surface vertex.
    tet : (ns,) int ndarray
        The tet that face belongs to.
    vertex_ids : (ns, 3) int ndarray
        The face's three tet-mesh vertex indices.
    weights : (ns, 3) float ndarray
        Barycentric weights of the closest point in that face (non-negative, sum to 1).
    distance : (ns,) float ndarray
        Distance from the surface vertex to its closest point.
    n_tet_vertices : int
    """

    face: np.ndarray
    tet: np.ndarray
    vertex_ids: np.ndarray
    weights: np.ndarray
    distance: np.ndarray
    n_tet_vertices: int

    @property
    def matrix(self) -> sp.csr_matrix:
        """(ns, n_tet_vertices) sparse interpolation matrix (three weights per row)."""
        ns = len(self.face)
        rows = np.repeat(np.arange(ns), 3)
        return sp.csr_matrix(
            (self.weights.ravel(), (rows, self.vertex_ids.ravel())), shape=(ns, self.n_tet_vertices)
        )

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """Evaluate functions on the tet vertices at the surface vertices.

        Parameters
        ----------
        values : (n_tet_vertices,) or (n_tet_vertices, c) ndarray

        Returns
        -------
        (ns,) or (ns, c) ndarray
        """
        values = np.asarray(values)
        if values.shape[0] != self.n_tet_vertices:
            raise MeshError(
                f"values have {values.shape[0]} rows but the tet mesh has {self.n_tet_vertices} vertices"
            )
        w = self.weights if values.ndim == 1 else self.weights[..., None]
        return np.sum(values[self.vertex_ids] * w, axis=1)


def closest_points_on_triangles(
    points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest point of each triangle to each point (Ericson, vectorised over rows).

    Parameters
    ----------
    points, a, b, c : (m, 3) float ndarray
        Row i: a point and a triangle.

    Returns
    -------
    weights : (m, 3) float ndarray
        Barycentric weights of the closest points.
    dist2 : (m,) float ndarray
        Squared distances.
    """
    ab, ac, ap = b - a, c - a, points - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = points - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = points - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    m = len(points)
    w = np.empty((m, 3))
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        wgt = vc / denom
        w[:] = np.column_stack([1 - v - wgt, v, wgt])  # interior by default
        done = np.zeros(m, bool)

        def put(mask, weights):
            nonlocal done
            mask = mask & ~done
            w[mask] = weights[mask] if weights.ndim == 2 else weights
            done |= mask

        one = np.ones(m)
        zero = np.zeros(m)
        put((d1 <= 0) & (d2 <= 0), np.column_stack([one, zero, zero]))
        put((d3 >= 0) & (d4 <= d3), np.column_stack([zero, one, zero]))
        put((d6 >= 0) & (d5 <= d6), np.column_stack([zero, zero, one]))
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.column_stack([1 - t, t, zero]))
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.column_stack([1 - t, zero, t]))
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), np.column_stack([zero, 1 - t, t]))
    # degenerate triangles can leave NaN: fall back to the nearest corner
    bad = ~np.isfinite(w).all(axis=1)
    if bad.any():
        corners = np.stack([a[bad], b[bad], c[bad]], axis=1)
        nearest = np.argmin(np.linalg.norm(corners - points[bad, None], axis=2), axis=1)
        w[bad] = np.eye(3)[nearest]
    closest = w[:, :1] * a + w[:, 1:2] * b + w[:, 2:] * c
    return w, np.einsum("ij,ij->i", closest - points, closest - points)


class SurfaceLocator:
    """Closest points on one surface, for many queries: the search structures are built once.

    Parameters
    ----------
    surface : TriMesh
    candidates : int
        Faces tested per point: the ones whose centroids are nearest, plus all faces around the
        nearest surface vertex (which catches long thin faces whose centroids are far).
    """

    def __init__(self, surface: TriMesh, candidates: int = 16) -> None:
        V, faces = surface.vertices, surface.faces
        nf = len(faces)
        self.surface = surface
        self.k = int(min(candidates, nf))
        self._centroids = cKDTree(V[faces].mean(axis=1))
        self._vertices = cKDTree(V)
        self._vf = sp.csr_matrix((np.ones(3 * nf), (faces.ravel(), np.repeat(np.arange(nf), 3))),
                                 shape=(len(V), nf))
        self._ring_width = max(int(np.diff(self._vf.indptr).max()), 1) if nf else 1

    def __call__(self, points: np.ndarray, normals: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``face`` (m,), barycentric ``weights`` (m, 3) and ``distance`` (m,) of each point's closest point.

        With ``normals`` (m, 3), a candidate face facing against the point's normal is taken only when no
        candidate faces with it (normal-aware closest points: a vertex on one finger does not jump to the
        facing side of the next)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not len(points):
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0)
        V, faces = self.surface.vertices, self.surface.faces
        k, vf, ring_width = self.k, self._vf, self._ring_width
        _, cand = self._centroids.query(points, k=k)
        cand = np.asarray(cand).reshape(len(points), k)
        _, nearest = self._vertices.query(points)
        ring = np.full((len(points), ring_width), -1, dtype=np.int64)
        starts = vf.indptr[nearest]
        counts = np.diff(vf.indptr)[nearest]
        col = np.arange(ring_width)
        valid = col[None, :] < counts[:, None]
        ring[valid] = vf.indices[(starts[:, None] + col[None, :])[valid]]
        ring = np.where(ring < 0, cand[:, :1], ring)
        cand = np.concatenate([cand, ring], axis=1)
        m, kk = cand.shape
        pts = np.repeat(points, kk, axis=0)
        f = faces[cand.ravel()]
        w, d2 = closest_points_on_triangles(pts, V[f[:, 0]], V[f[:, 1]], V[f[:, 2]])
        score = d2
        if normals is not None:
            face_normals = np.cross(V[f[:, 1]] - V[f[:, 0]], V[f[:, 2]] - V[f[:, 0]])
            against = np.einsum("ij,ij->i", face_normals, np.repeat(np.asarray(normals, np.float64), kk, axis=0)) <= 0
            score = d2 + against * (1.0 + d2.max())
        best = np.argmin(score.reshape(m, kk), axis=1)
        flat = np.arange(m) * kk + best
        return cand.ravel()[flat], w[flat], np.sqrt(d2[flat])


def locate_on_surface(
    points: np.ndarray, surface: TriMesh, candidates: int = 16
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest point of ``surface`` to each point, as a face and barycentric weights.

    Parameters
    ----------
    points : (m, 3) float ndarray
    surface : TriMesh
    candidates : int
        See :class:`SurfaceLocator`.

    Returns
    -------
    face : (m,) int ndarray
    weights : (m, 3) float ndarray
        Barycentric weights in that face (non-negative, sum to 1).
    distance : (m,) float ndarray
    """
    return SurfaceLocator(surface, candidates)(points)


def embed_surface(surface: TriMesh, tet_mesh: TetMesh, candidates: int = 16) -> SurfaceEmbedding:
    """Locate each vertex of ``surface`` on the boundary of ``tet_mesh``.

    Parameters
    ----------
    surface : TriMesh
        The original surface (any vertices: they need not be tet vertices).
    tet_mesh : TetMesh
    candidates : int
        See :func:`locate_on_surface`.

    Returns
    -------
    SurfaceEmbedding
    """
    bnd = tet_mesh.boundary
    face, weights, distance = locate_on_surface(surface.vertices, bnd.surface, candidates)
    return SurfaceEmbedding(
        face=face,
        tet=bnd.face_tet[face],
        vertex_ids=bnd.faces[face],
        weights=weights,
        distance=distance,
        n_tet_vertices=tet_mesh.n_vertices,
    )


def tet_quality(mesh: TetMesh) -> dict[str, float]:
    """Quality figures of a tet mesh: dihedral angles and cotangent-weight signs.

    Returns
    -------
    dict
        ``min_dihedral_deg``, ``max_dihedral_deg``, ``negative_weight_share`` (fraction of
        per-tet edge weights that are negative, i.e. obtuse dihedral angles), ``inverted``
        (number of tets with non-positive signed volume).
    """
    from .operators import tet_cotangent_weights, tet_dihedral_angles

    ang = np.degrees(tet_dihedral_angles(mesh.vertices, mesh.tets))
    w = tet_cotangent_weights(mesh.vertices, mesh.tets)
    return {
        "min_dihedral_deg": float(ang.min()),
        "max_dihedral_deg": float(ang.max()),
        "negative_weight_share": float((w < 0).mean()),
        "inverted": int((mesh.signed_volumes <= 0).sum()),
    }


def tetrahedralize(
    surface: TriMesh,
    preset: str = "balanced",
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelFlag = None,
    low_priority: bool = False,
    simplify_input: bool = True,
    **ftetwild_options,
) -> tuple[TetMesh, SurfaceEmbedding]:
    """Tetrahedralise the interior of a (possibly messy) surface with fTetWild.

    Parameters
    ----------
    surface : TriMesh
        Closed or not, self-intersecting or not: fTetWild's winding-number filter decides the
        inside. Degenerate faces are removed first.
    preset : {"draft", "balanced", "fine"}
        Parameter sets of :data:`PRESETS`; ``"balanced"`` meshes FAUST (6890 vertices) in a few
        seconds (``docs/tetrahedralization.md``).
    progress, cancel
        See :mod:`core.progress`. fTetWild runs in a child process of this Python
        (``core/_ftetwild_worker.py``): a crash there becomes a :class:`TetrahedralizationError`, and a
        cancel ends the child within a tenth of a second.
    low_priority : bool
        Run the child at a lower CPU priority (:data:`LOW_PRIORITY_NICENESS` nice steps; below normal on
        Windows), so that this process's own work goes first. :func:`core.match` does so while it
        computes the surface correspondence meanwhile: FAUST 089 -> 090 on 2 cores, 61.6-66.0 s -> 49.5-53.7 s,
        the same map. The tet mesh does not depend on it.
    simplify_input : bool
        Decimate the surface fTetWild sees to edges of about :data:`INPUT_EDGE_SHARE` x the target tet edge when
        it is much finer and every input vertex stays within fTetWild's envelope of the decimated copy
        (:func:`simplified_input`; default True): about a third of fTetWild's time on FAUST, with the same tets.
        The embedding is always of the input surface's own vertices.
    **ftetwild_options
        Override any fTetWild option: ``edge_length_fac``, ``edge_length_abs``, ``epsilon``,
        ``stop_energy``, ``num_opt_iter``, ``coarsen``, ``optimize``, ``simplify``,
        ``num_threads``, ``disable_filtering``. An option given as None keeps the preset's value.

    Returns
    -------
    tet_mesh : TetMesh
        Positively oriented, without unreferenced vertices.
    embedding : SurfaceEmbedding
        The input surface's vertices located on the tet mesh's boundary.

    Raises
    ------
    TetrahedralizationError
        fTetWild is missing, fails, or returns no (valid) tets; the message says why and what to try.
    """
    report = Reporter(progress, cancel)
    if not isinstance(surface, TriMesh):
        raise MeshError(f"tetrahedralize() takes a TriMesh, got {type(surface).__name__}")
    if preset not in PRESETS:
        raise TetrahedralizationError(f"unknown preset {preset!r}; use one of {sorted(PRESETS)}")
    ftetwild_options = {k: v for k, v in ftetwild_options.items() if v is not None}
    unknown = set(ftetwild_options) - _FTETWILD_KEYS
    if unknown:
        raise TetrahedralizationError(
            f"unknown fTetWild options {sorted(unknown)}; known: {sorted(_FTETWILD_KEYS)}"
        )
    options = {**PRESETS[preset], **ftetwild_options}
    check_edge_length_fac(options["edge_length_fac"])
    report(0.0, "preparing the surface")
    clean = surface.remove_degenerate()
    extent = np.ptp(clean.vertices, axis=0)
    if (extent <= 1e-12 * max(extent.max(), 1e-300)).sum() >= 1:
        raise TetrahedralizationError(
            "the surface is flat (zero extent along an axis): it encloses no volume to tetrahedralise"
        )
    _check_pytetwild()  # a clear error now if it is missing
    # fTetWild sees the surface centred and scaled to a unit diagonal (a 1e-12-sized input crashed it)
    lo, hi = clean.vertices.min(axis=0), clean.vertices.max(axis=0)
    centre, size = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
    edge_length = float(options["edge_length_abs"]) if "edge_length_abs" in options \
        else float(options["edge_length_fac"]) * size
    if "edge_length_abs" in options:
        options["edge_length_abs"] = float(options["edge_length_abs"]) / size
    start = time.perf_counter()
    if simplify_input:
        report(0.02, "simplifying the surface for fTetWild")
        clean = simplified_input(clean, edge_length, float(options["epsilon"]) * size)
    report(0.05, "fTetWild: tetrahedralising (in a child process; cancel ends it)")
    V, T = _run_ftetwild((clean.vertices - centre) / size, clean.faces, options, report,
                         LOW_PRIORITY_NICENESS if low_priority else 0)
    V = V * size + centre
    elapsed = time.perf_counter() - start
    report(0.85, "checking the tet mesh")
    if T is None or len(T) == 0:
        raise TetrahedralizationError(
            "fTetWild found no interior: the surface encloses no volume (an open sheet, or too thin "
            "for the envelope). Close holes, thicken it, or lower epsilon / edge_length_fac"
        )
    try:
        tet_mesh = TetMesh(np.asarray(V, np.float64), np.asarray(T, np.int64))
    except MeshError as exc:
        raise TetrahedralizationError(f"fTetWild returned an invalid mesh: {exc}") from None
    used = np.unique(tet_mesh.tets)
    if len(used) < tet_mesh.n_vertices:
        remap = np.full(tet_mesh.n_vertices, -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        tet_mesh = TetMesh(tet_mesh.vertices[used], remap[tet_mesh.tets])
    tet_mesh = tet_mesh.oriented()
    if tet_mesh.degenerate_tets().any():
        tet_mesh = tet_mesh.remove_degenerate()
    report(0.9, "embedding the input surface")
    embedding = embed_surface(surface, tet_mesh)
    report(1.0, f"tetrahedralised in {elapsed:.1f} s: {tet_mesh.n_vertices} vertices, {tet_mesh.n_tets} tets")
    return tet_mesh, embedding
