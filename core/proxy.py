"""Working-resolution proxies of dense surfaces, and maps lifted from the proxies to the inputs.

A correspondence does not need a production mesh's 100k-1M vertices: :func:`core.match` decimates inputs
above ``MatchOptions.working_vertices`` to about that many vertices (quadric-error decimation from
``fast-simplification``, a well-kept library bundled with the extension), matches the proxies, and lifts
the point maps back in time linear in the input size (:func:`lift_vertex_map`): each input vertex is
located on its proxy (a face and barycentric weights), carried by the proxy's map, and snapped to the
nearest input vertex of the other shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .errors import VolFMapsError
from .mesh import TriMesh
from .tetrahedralize import SurfaceEmbedding, SurfaceLocator

__all__ = ["MAX_CARRIED_FOLDED", "Proxy", "carry_proxy", "compose", "decimate", "embed_on_tets", "make_proxies",
           "lift_vertex_map", "proxy_landmarks", "relax_on", "remesh_on"]


@dataclass
class Proxy:
    """A decimated stand-in for an input surface.

    Attributes
    ----------
    surface : TriMesh
        The proxy (clean: welded, no degenerate or unreferenced elements, outward wound).
    embedding : SurfaceEmbedding
        Each INPUT vertex as a point of the proxy (``face`` into ``surface.faces``, barycentric
        ``weights``; ``tet`` is -1).
    """

    surface: TriMesh
    embedding: SurfaceEmbedding


def _simplifier():
    try:
        import fast_simplification
    except ImportError:  # the extension bundles it; a bare core install may not have it
        return None
    return fast_simplification


#: Further decimation passes when one pass stops far above the target vertex count.
MAX_EXTRA_PASSES = 3


def decimate(surface: TriMesh, target_vertices: int, collapses: np.ndarray | None = None
             ) -> tuple[TriMesh, np.ndarray]:
    """Quadric-error decimation of ``surface`` to about ``target_vertices`` vertices.

    Parameters
    ----------
    surface : TriMesh
    target_vertices : int
    collapses : (c, 2) int ndarray, optional
        Replay these edge collapses (from an earlier call on a mesh of the same connectivity) instead of
        choosing new ones: two meshes with one vertex numbering get proxies with one numbering.

    Returns
    -------
    proxy : TriMesh
    collapses : (c, 2) int ndarray
        The collapses made, for replaying on a mesh with the same connectivity; empty when the decimation
        needed more than one pass (very dense inputs).
    """
    fs = _simplifier()
    if fs is None:
        raise VolFMapsError("decimation needs the fast-simplification package (pip install fast-simplification)")
    points = np.array(surface.vertices, dtype=np.float64, order="C")  # writable copies: the binding needs them
    faces = np.array(surface.faces, dtype=np.int32, order="C")
    if collapses is None:
        # a closed triangle mesh has about twice as many faces as vertices
        target_faces = int(min(len(faces), max(8, 2 * int(target_vertices))))
        v, f, collapses = fs.simplify(points, faces, target_count=target_faces, return_collapses=True)
        for _ in range(MAX_EXTRA_PASSES):
            # one pass can stop far above the target (FAUST subdivided four times, 1.76M vertices: 111,582
            # vertices left for a target of 8,000); a pass on what it left goes the rest of the way
            if len(v) <= 1.5 * target_vertices or len(f) <= target_faces:
                break
            before = len(v)
            v, f = fs.simplify(np.array(v, dtype=np.float64, order="C"), np.array(f, dtype=np.int32, order="C"),
                               target_count=target_faces)
            collapses = np.zeros((0, 2), dtype=np.int64)  # several passes cannot be replayed as one
            if len(v) > 0.9 * before:
                break
    else:
        v, f, _ = fs.replay_simplification(points, faces, np.asarray(collapses, dtype=np.int32))
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0 or not np.isfinite(v).all():
        raise VolFMapsError("decimating the surface left no valid faces: match it at full resolution "
                            "(options.working_vertices=None)")
    proxy, _ = TriMesh(v, f).remove_unreferenced()
    return proxy, np.asarray(collapses, dtype=np.int64)


def relax_on(proxy: TriMesh, surface: TriMesh, iterations: int = 6) -> TriMesh:
    """Tangential smoothing of ``proxy``'s vertices, each step projected back onto ``surface``.

    Quadric decimation leaves slivers wherever the input is flat (on FAUST subdivided twice: 1,105 of 20k faces
    with a shape quality below 0.1, the worst 1e-14), and slivers break the cotangent Laplacian (negative
    eigenvalues of -5e9). Six steps of uniform-Laplacian smoothing in the tangent plane, projected back onto the
    input, leave 46 such faces (FAUST itself has 17) without changing the connectivity.

    Parameters
    ----------
    proxy : TriMesh
    surface : TriMesh
        The input ``proxy`` approximates.
    iterations : int

    Returns
    -------
    TriMesh
        ``proxy``'s faces; vertices moved, on ``surface``.
    """
    v, f = proxy.vertices.copy(), proxy.faces
    n = len(v)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    adjacency = sp.csr_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n))
    adjacency.data[:] = 1.0  # an edge shared by two faces counts once
    degree = np.maximum(np.asarray(adjacency.sum(axis=1)).ravel(), 1.0)
    on_input = SurfaceLocator(surface, 4)
    for _ in range(int(iterations)):
        face_normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        normals = np.column_stack([np.bincount(f.ravel(), weights=np.repeat(face_normals[:, d], 3), minlength=n)
                                   for d in range(3)])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        step = (adjacency @ v) / degree[:, None] - v
        step -= np.einsum("ij,ij->i", step, normals)[:, None] * normals
        face, weights, _ = _locate(v + step, on_input)
        v = np.einsum("mk,mkd->md", weights, surface.vertices[surface.faces[face]])
    return TriMesh(v, f)


#: Proxies are flipped and relaxed (:func:`remesh_on`) until at most this share of their faces has a shape
#: quality below 0.1, for at most :data:`MAX_REMESH_ROUNDS` rounds.
MAX_SLIVER_SHARE = 0.01
MAX_REMESH_ROUNDS = 4


def remesh_on(proxy: TriMesh, surface: TriMesh) -> TriMesh:
    """:func:`relax_on`; then, while more than :data:`MAX_SLIVER_SHARE` of the faces are slivers, Delaunay
    flips (:func:`core.flips.delaunay_flips`) and :func:`relax_on` again, and flips once more at the end.

    Smoothing moves vertices but cannot mend bad connectivity, and flips mend connectivity but do not move
    vertices; a very dense input's decimation needs both. Measured (shape quality below 0.1; FAUST 089 subdivided,
    decimated to 8,002 vertices):

    ====================  =========  ======================  =====================  ==========
    input                 decimated  six smoothing steps     26 smoothing steps     this
    ====================  =========  ======================  =====================  ==========
    110k (twice)          5.3%       0.19%                                          0.19% (no flips)
    1.76M (four times)    30%        13%                     4.9%                   0.2%
    ====================  =========  ======================  =====================  ==========

    Returns
    -------
    TriMesh
        New faces (the same number); vertices on ``surface``.
    """
    from .flips import delaunay_flips

    proxy = relax_on(proxy, surface)
    rounds = 0
    while sliver_share(proxy) > MAX_SLIVER_SHARE and rounds < MAX_REMESH_ROUNDS:
        proxy = relax_on(delaunay_flips(proxy)[0], surface)
        rounds += 1
    return delaunay_flips(proxy)[0] if rounds else proxy


def sliver_share(mesh: TriMesh, quality: float = 0.1) -> float:
    """Share of ``mesh``'s faces whose shape quality (1 for an equilateral triangle, 0 for a degenerate one) is
    below ``quality``."""
    v, f = mesh.vertices, mesh.faces
    squared_edges = (np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2) ** 2).sum(axis=1)
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1) / 2
    shape = 4 * np.sqrt(3) * area / np.maximum(squared_edges, 1e-300)
    return float(np.mean(shape < quality)) if len(f) else 0.0


def _locate(points: np.ndarray, surface: TriMesh | SurfaceLocator, candidates: int = 4
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points on ``surface`` in chunks of 50k points (bounded memory). Points near a surface need few
    candidate faces besides those around their nearest vertex: 4 (FAUST subdivided twice on its 8k proxy:
    1.3 s against 5.7 s with 16). A :class:`SurfaceLocator` given instead of a surface is reused."""
    locate = surface if isinstance(surface, SurfaceLocator) else SurfaceLocator(surface, candidates)
    n = len(points)
    face = np.empty(n, dtype=np.int64)
    weights = np.empty((n, 3))
    distance = np.empty(n)
    for start in range(0, n, 50_000):
        part = slice(start, start + 50_000)
        face[part], weights[part], distance[part] = locate(points[part])
    return face, weights, distance


def _embed(surface: TriMesh, proxy: TriMesh) -> SurfaceEmbedding:
    """Each vertex of ``surface`` located on ``proxy`` (closest point)."""
    n = surface.n_vertices
    face, weights, distance = _locate(surface.vertices, proxy)
    return SurfaceEmbedding(face=face, tet=np.full(n, -1, dtype=np.int64), vertex_ids=proxy.faces[face],
                            weights=weights, distance=distance, n_tet_vertices=proxy.n_vertices)


def embed_on_tets(surface: TriMesh, tet_mesh) -> SurfaceEmbedding:
    """:func:`core.tetrahedralize.embed_surface` for a surface of any size (chunked)."""
    bnd = tet_mesh.boundary
    face, weights, distance = _locate(surface.vertices, bnd.surface)
    return SurfaceEmbedding(face=face, tet=bnd.face_tet[face], vertex_ids=bnd.faces[face], weights=weights,
                            distance=distance, n_tet_vertices=tet_mesh.n_vertices)


def compose(outer: SurfaceEmbedding, inner: SurfaceEmbedding | None) -> SurfaceEmbedding:
    """``outer`` (input -> proxy) followed by ``inner`` (proxy -> the domain :func:`core.surface_domain` made of
    it, one domain vertex per proxy vertex)."""
    if inner is None:
        return outer
    return SurfaceEmbedding(face=np.full(len(outer.face), -1, dtype=np.int64), tet=outer.tet,
                            vertex_ids=inner.vertex_ids[outer.vertex_ids, 0], weights=outer.weights,
                            distance=outer.distance, n_tet_vertices=inner.n_tet_vertices)


#: A proxy carried to another pose (:func:`carry_proxy`) is used while at most this share of its area folds
#: against the pose's surface. FAUST 089 -> 090 subdivided twice: 0.07% (0.5% of the faces); four times: 1.4%
#: (3.8% of the faces).
MAX_CARRIED_FOLDED = 0.02


def carry_proxy(proxy: TriMesh, surface: TriMesh, pose: TriMesh) -> tuple[TriMesh, float]:
    """``surface``'s proxy moved to ``pose``, another shape with ``surface``'s faces: each proxy vertex keeps
    its face and barycentric weights.

    Parameters
    ----------
    proxy : TriMesh
        Near ``surface`` (its decimation).
    surface, pose : TriMesh
        The same faces (:func:`core.pipeline.shared_mesh`: ``pose``'s may be listed in another order or
        rewound; ``surface``'s are used for both); different vertex positions.

    Returns
    -------
    carried : TriMesh
        ``proxy``'s faces, vertices on ``pose``.
    folded : float
        Share of the proxy's area (its faces' areas on ``surface``) whose carried normal points against
        ``pose``'s at the face's centroid. By area, because a very dense input's proxy keeps clusters of tiny
        faces whose normals any deformation turns: FAUST subdivided four times, 3.8% of the faces but 1.4% of
        the area (the folded faces' median area is 2% of the median).
    """
    from .placement import _face_normals

    on_surface = SurfaceLocator(surface, 4)  # built once: the surface may have millions of vertices
    face, weights, _ = _locate(proxy.vertices, on_surface)
    carried = TriMesh(np.einsum("mk,mkd->md", weights, pose.vertices[surface.faces[face]]), proxy.faces)
    centroid_face, _, _ = _locate(proxy.vertices[proxy.faces].mean(axis=1), on_surface)
    # pose's normals on surface's face list: pose may list the same faces in another order
    facing = np.einsum("ij,ij->i", _face_normals(carried.vertices, carried.faces),
                       _face_normals(pose.vertices, surface.faces)[centroid_face])
    area = proxy.face_areas
    return carried, float(area[facing < 0].sum() / max(area.sum(), 1e-300))


def make_proxies(source: TriMesh, target: TriMesh, working_vertices: int, same_numbering: bool = False
                 ) -> tuple[Proxy, Proxy]:
    """Proxies of the two inputs; an input at or below ``working_vertices`` is its own (cleaned) proxy.

    Parameters
    ----------
    source, target : TriMesh
    working_vertices : int
        About how many vertices a proxy has.
    same_numbering : bool
        ``correspondence="identity"``: the inputs must share one vertex numbering and connectivity.

    Inputs that share one mesh (same vertex count and faces) get proxies that share one mesh
    (:func:`carry_proxy`), unless the carried proxy folds (:data:`MAX_CARRIED_FOLDED`; never for identity).
    Replaying the source's collapses on the target instead folded 17-21% of its proxy's faces.

    Returns
    -------
    source_proxy, target_proxy : Proxy
    """
    from .pipeline import shared_mesh, surface_domain

    def clean(mesh: TriMesh) -> TriMesh:
        return surface_domain(mesh)[0]

    shared = shared_mesh(source, target)
    if same_numbering and not shared:
        raise VolFMapsError("correspondence='identity' needs the same vertices and faces on both shapes")
    big = max(source.n_vertices, target.n_vertices) > working_vertices

    def own_proxy(mesh: TriMesh) -> TriMesh:
        if mesh.n_vertices <= working_vertices:
            return clean(mesh)
        # welded and free of junk first: the decimation cannot join the pieces of a mesh split at its seams
        return clean(remesh_on(decimate(clean(mesh), working_vertices)[0], mesh))

    surfaces = None
    if shared and big:
        # one mesh in two poses (a fitted template): the target's proxy is the source's, carried through the
        # shared faces, so the proxies share one mesh too and sample the body alike, as the inputs do
        p0 = own_proxy(source)
        p1, folded = carry_proxy(p0, source, target)
        if same_numbering or folded <= MAX_CARRIED_FOLDED:
            surfaces = [p0, p1]  # not re-cleaned: cleaning could renumber one and not the other
        else:
            surfaces = [p0, own_proxy(target)]
    if surfaces is None:
        surfaces = [own_proxy(m) for m in (source, target)]
    return tuple(Proxy(p, _embed(m, p)) for m, p in zip((source, target), surfaces))


def proxy_landmarks(landmarks: np.ndarray, proxies: tuple[Proxy, Proxy]) -> np.ndarray:
    """Input-vertex landmark pairs as proxy-vertex pairs (the corner with the largest weight).

    Raises
    ------
    VolFMapsError
        When two landmarks fall on one proxy vertex.
    """
    out = np.column_stack([
        p.embedding.vertex_ids[landmarks[:, c], np.argmax(p.embedding.weights[landmarks[:, c]], axis=1)]
        for c, p in enumerate(proxies)])
    for c in (0, 1):
        if len(np.unique(out[:, c])) != len(out):
            raise VolFMapsError(
                f"two {('source', 'target')[c]} landmarks are closer than the working resolution: move them "
                "apart or raise options.working_vertices")
    return out


def lift_vertex_map(proxy_map: np.ndarray, from_proxy: Proxy, from_surface: TriMesh, to_proxy: Proxy,
                    to_surface: TriMesh) -> np.ndarray:
    """A proxy vertex map lifted to the inputs.

    Parameters
    ----------
    proxy_map : (n_from_proxy,) int ndarray
        For each vertex of ``from_proxy.surface``, a vertex of ``to_proxy.surface``.
    from_proxy : Proxy
    from_surface : TriMesh
        The input ``from_proxy`` stands for.
    to_proxy : Proxy
    to_surface : TriMesh

    Returns
    -------
    (from_surface.n_vertices,) int ndarray
        For each input vertex of ``from_surface``, an input vertex of ``to_surface``: its point on
        ``from_proxy`` carried by ``proxy_map`` (barycentric blend of the corners' images, projected onto
        ``to_proxy``), then the nearest vertex of ``to_surface``.
    """
    e = from_proxy.embedding
    if e.face.size != from_surface.n_vertices:
        raise VolFMapsError("the proxy's embedding does not belong to this surface")
    corners = np.asarray(proxy_map, dtype=np.int64)[e.vertex_ids]
    images = np.einsum("mk,mkd->md", e.weights, to_proxy.surface.vertices[corners])
    face, weights, _ = _locate(images, to_proxy.surface)
    images = np.einsum("mk,mkd->md", weights, to_proxy.surface.vertices[to_proxy.surface.faces[face]])
    return cKDTree(to_surface.vertices).query(images, workers=-1)[1].astype(np.int64)
