"""Triangle and tetrahedral mesh value types, their validation, orientation and boundary.

Both types are immutable value objects holding plain NumPy arrays:
``vertices`` is ``(n, 3) float64`` and ``faces`` / ``tets`` is ``(m, 3)`` / ``(m, 4) int64``.
Construction checks the structure (shapes, finiteness, index range, non-emptiness) and raises
:class:`core.errors.MeshError` with a message that says what to do. Element quality (repeated
indices, zero area or volume) is checked by :meth:`TriMesh.check_elements` /
:meth:`TetMesh.check_elements`, which the operators call, because real surfaces often carry a few
degenerate faces that a caller may want to remove first with :meth:`TriMesh.remove_degenerate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import MeshError

__all__ = [
    "TriMesh",
    "TetMesh",
    "Boundary",
    "tet_signed_volumes",
    "triangle_areas",
    "unique_rows",
    "mean_edge_length",
    "vertex_normals",
]

# Faces of a positively oriented tet (0, 1, 2, 3), each listed with its outward orientation;
# row m is the face opposite vertex m.
TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int64)

# Relative tolerance below which an element counts as degenerate (volume / edge^3, area / edge^2).
DEGENERATE_TOL = 1e-12


def _as_vertices(vertices: np.ndarray, what: str) -> np.ndarray:
    try:
        v = np.array(vertices, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{what} vertices are not numeric: {exc}") from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"{what} vertices must have shape (n, 3), got {v.shape}")
    if v.shape[0] == 0:
        raise MeshError(f"the {what} has no vertices: give a non-empty mesh")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise MeshError(
            f"{what} has {rows.size} vertices with NaN or infinite coordinates "
            f"(first: vertex {rows[0]}); fix or delete them before use"
        )
    v.setflags(write=False)
    return v


def _as_cells(cells: np.ndarray, n_vertices: int, width: int, what: str, kind: str) -> np.ndarray:
    try:
        c = np.array(cells, copy=True)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{what} {kind} are not an integer array: {exc}") from None
    if c.size == 0:
        raise MeshError(f"the {what} has no {kind}: give a mesh with at least one element")
    if c.ndim != 2 or c.shape[1] != width:
        raise MeshError(f"{what} {kind} must have shape (m, {width}), got {c.shape}")
    if not np.issubdtype(c.dtype, np.integer):
        if not np.issubdtype(c.dtype, np.floating) or not np.all(np.mod(c, 1) == 0):
            raise MeshError(f"{what} {kind} must hold integer vertex indices, got {c.dtype}")
    c = c.astype(np.int64)
    lo, hi = int(c.min()), int(c.max())
    if lo < 0 or hi >= n_vertices:
        bad = np.flatnonzero(((c < 0) | (c >= n_vertices)).any(axis=1))
        raise MeshError(
            f"{what} {kind} index vertices outside 0..{n_vertices - 1} "
            f"(range found {lo}..{hi}, first bad element {bad[0]}); "
            "indices are 0-based: check the file's indexing"
        )
    c.setflags(write=False)
    return c


def unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique rows of an integer array, much faster than ``np.unique(axis=0)``.

    Parameters
    ----------
    rows : (m, w) int ndarray

    Returns
    -------
    unique : (u, w) int ndarray
        The distinct rows, in lexicographic order.
    inverse : (m,) int ndarray
        ``unique[inverse] == rows``.
    counts : (u,) int ndarray
        How often each distinct row occurs.
    """
    rows = np.ascontiguousarray(rows)
    order = np.lexsort(rows.T[::-1])
    sorted_rows = rows[order]
    new_group = np.ones(len(rows), dtype=bool)
    new_group[1:] = (sorted_rows[1:] != sorted_rows[:-1]).any(axis=1)
    group_id = np.cumsum(new_group) - 1
    inverse = np.empty(len(rows), dtype=np.int64)
    inverse[order] = group_id
    starts = np.flatnonzero(new_group)
    counts = np.diff(np.append(starts, len(rows)))
    return sorted_rows[starts], inverse, counts


def tet_signed_volumes(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes of tetrahedra.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    tets : (m, 4) int ndarray

    Returns
    -------
    (m,) float ndarray
        ``det[b - a, c - a, d - a] / 6``: positive for the orientation VolFMaps uses.
    """
    a = vertices[tets[:, 0]]
    e1 = vertices[tets[:, 1]] - a
    e2 = vertices[tets[:, 2]] - a
    e3 = vertices[tets[:, 3]] - a
    return np.einsum("ij,ij->i", e1, np.cross(e2, e3)) / 6.0


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Areas of triangles.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    faces : (m, 3) int ndarray

    Returns
    -------
    (m,) float ndarray
    """
    a = vertices[faces[:, 0]]
    n = np.cross(vertices[faces[:, 1]] - a, vertices[faces[:, 2]] - a)
    return 0.5 * np.linalg.norm(n, axis=1)


def mean_edge_length(mesh: TriMesh, vertices: np.ndarray | None = None) -> float:
    """Mean length of ``mesh``'s edges, with its vertices at ``vertices`` ((n, 3), default the mesh's own); 1 for a
    mesh without edges."""
    points = mesh.vertices if vertices is None else vertices
    edges = mesh.edges()
    return float(np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1).mean()) if len(edges) else 1.0


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, *, unit: bool = False) -> np.ndarray:
    """Area-weighted vertex normals: the sum of each vertex's face normals (each twice its face's area long).

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    faces : (m, 3) int ndarray
    unit : bool
        Scale each to unit length (a vertex in no face, or whose faces cancel, keeps a zero normal).

    Returns
    -------
    (n, 3) float ndarray
    """
    a = vertices[faces[:, 0]]
    face_normals = np.cross(vertices[faces[:, 1]] - a, vertices[faces[:, 2]] - a)
    corners = faces.ravel()
    normals = np.column_stack([
        np.bincount(corners, weights=np.repeat(face_normals[:, c], 3), minlength=len(vertices)) for c in range(3)
    ])
    if unit:
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    return normals


def _max_edge_lengths(vertices: np.ndarray, cells: np.ndarray) -> np.ndarray:
    w = cells.shape[1]
    longest = np.zeros(len(cells))
    for i in range(w):
        for j in range(i + 1, w):
            d = np.linalg.norm(vertices[cells[:, i]] - vertices[cells[:, j]], axis=1)
            np.maximum(longest, d, out=longest)
    return longest


def _repeated_index_rows(cells: np.ndarray) -> np.ndarray:
    s = np.sort(cells, axis=1)
    return (s[:, 1:] == s[:, :-1]).any(axis=1)


@dataclass(frozen=True, eq=False)
class TriMesh:
    """A triangle surface mesh.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
        Vertex positions; converted to float64.
    faces : (m, 3) int ndarray
        Triangles as 0-based vertex indices; converted to int64.

    Raises
    ------
    MeshError
        On wrong shapes, non-finite coordinates, out-of-range indices or empty input.
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        v = _as_vertices(self.vertices, "surface")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", _as_cells(self.faces, len(v), 3, "surface", "faces"))

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of triangles."""
        return int(self.faces.shape[0])

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(m,) float ndarray: area of each triangle."""
        return triangle_areas(self.vertices, self.faces)

    @property
    def area(self) -> float:
        """Total surface area."""
        return float(self.face_areas.sum())

    def degenerate_faces(self) -> np.ndarray:
        """(m,) bool ndarray: faces with a repeated index or (relatively) zero area."""
        longest = _max_edge_lengths(self.vertices, self.faces)
        tiny = self.face_areas <= DEGENERATE_TOL * np.maximum(longest, 1e-300) ** 2
        return _repeated_index_rows(self.faces) | tiny

    def check_elements(self) -> None:
        """Raise :class:`MeshError` if any face is degenerate (repeated index or zero area)."""
        bad = self.degenerate_faces()
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            raise MeshError(
                f"the surface has {int(bad.sum())} degenerate faces (repeated vertex or zero area; "
                f"first: face {first}); call TriMesh.remove_degenerate() or repair the mesh"
            )

    def remove_degenerate(self) -> TriMesh:
        """A copy without degenerate faces and without the vertices no face uses any more."""
        keep = ~self.degenerate_faces()
        if not keep.any():
            raise MeshError("every face of the surface is degenerate: there is nothing to keep")
        return TriMesh(self.vertices, self.faces[keep]).remove_unreferenced()[0]

    def remove_unreferenced(self) -> tuple[TriMesh, np.ndarray]:
        """Drop vertices no face uses.

        Returns
        -------
        mesh : TriMesh
        kept : (n_kept,) int ndarray
            For each vertex of the new mesh, its index in this one.
        """
        used = np.unique(self.faces)
        remap = np.full(self.n_vertices, -1, dtype=np.int64)
        remap[used] = np.arange(used.size)
        return TriMesh(self.vertices[used], remap[self.faces]), used

    def weld(self, tolerance: float = 0.0) -> tuple[TriMesh, np.ndarray]:
        """Merge vertices closer than ``tolerance`` (exact duplicates when 0).

        Parameters
        ----------
        tolerance : float
            Absolute distance under which two vertices are the same point.

        Returns
        -------
        mesh : TriMesh
            The welded mesh; faces that collapse are dropped.
        new_index : (n,) int ndarray
            For every vertex of this mesh, its index in the welded one.
        """
        new_index = weld_indices(self.vertices, tolerance)
        _, first = np.unique(new_index, return_index=True)
        faces = new_index[self.faces]
        faces = faces[~_repeated_index_rows(faces)]
        if faces.size == 0:
            raise MeshError(f"welding at tolerance {tolerance} collapsed every face; use a smaller one")
        return TriMesh(self.vertices[first], faces), new_index

    def scaled_to_unit_area(self) -> tuple[TriMesh, float]:
        """A copy scaled about the origin to total area 1, and the scale factor used."""
        s = 1.0 / np.sqrt(self.area)
        return TriMesh(self.vertices * s, self.faces), float(s)

    def edges(self) -> np.ndarray:
        """(e, 2) int ndarray: the unique undirected edges, each as (low, high)."""
        f = self.faces
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        return unique_rows(e)[0]

    def n_components(self) -> int:
        """Number of connected components of the vertex-face graph (isolated vertices count)."""
        return _count_components(self.n_vertices, self.edges())


def weld_indices(vertices: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
    """Index of each vertex's representative after welding within ``tolerance``.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
    tolerance : float
        0 merges exact duplicates only; otherwise clusters (connected by distance <= tolerance).

    Returns
    -------
    (n,) int ndarray
        New vertex ids ``0..u-1``, numbered in order of first appearance.
    """
    if tolerance <= 0:
        _, inverse = np.unique(vertices, axis=0, return_inverse=True)
        inverse = inverse.ravel()
    else:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components
        from scipy.spatial import cKDTree

        pairs = cKDTree(vertices).query_pairs(tolerance, output_type="ndarray")
        n = len(vertices)
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, inverse = connected_components(graph, directed=False)
    # renumber by first appearance so the order of the input is kept
    n_groups = int(inverse.max()) + 1
    first = np.full(n_groups, len(vertices), dtype=np.int64)
    np.minimum.at(first, inverse, np.arange(len(vertices)))
    rank = np.empty(n_groups, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(n_groups)
    return rank[inverse]


def _count_components(n_vertices: int, edges: np.ndarray) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix(
        (np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_vertices, n_vertices)
    )
    return int(connected_components(g, directed=False)[0])


@dataclass(frozen=True, eq=False)
class Boundary:
    """The boundary surface of a tetrahedral mesh.

    Attributes
    ----------
    faces : (b, 3) int ndarray
        Boundary triangles as indices into the VOLUME's vertices, oriented outward.
    face_tet : (b,) int ndarray
        For each boundary face, the tet it belongs to.
    vertex_ids : (nb,) int ndarray
        Sorted volume indices of the boundary vertices.
    surface : TriMesh
        The boundary as a stand-alone surface: vertex ``i`` is volume vertex ``vertex_ids[i]``.
    """

    faces: np.ndarray
    face_tet: np.ndarray
    vertex_ids: np.ndarray
    surface: TriMesh


@dataclass(frozen=True, eq=False)
class TetMesh:
    """A tetrahedral volume mesh.

    Parameters
    ----------
    vertices : (n, 3) float ndarray
        Vertex positions; converted to float64.
    tets : (m, 4) int ndarray
        Tetrahedra as 0-based vertex indices; converted to int64. Either orientation is accepted;
        :meth:`oriented` returns the copy with every signed volume positive, which
        :func:`core.read_mesh` and :func:`core.tetrahedralize` already give.

    Raises
    ------
    MeshError
        On wrong shapes, non-finite coordinates, out-of-range indices or empty input.
    """

    vertices: np.ndarray
    tets: np.ndarray

    def __post_init__(self) -> None:
        v = _as_vertices(self.vertices, "tet mesh")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "tets", _as_cells(self.tets, len(v), 4, "tet mesh", "tets"))

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return int(self.vertices.shape[0])

    @property
    def n_tets(self) -> int:
        """Number of tetrahedra."""
        return int(self.tets.shape[0])

    @cached_property
    def signed_volumes(self) -> np.ndarray:
        """(m,) float ndarray: signed volume of each tet (positive = VolFMaps orientation)."""
        return tet_signed_volumes(self.vertices, self.tets)

    @property
    def volume(self) -> float:
        """Total (unsigned) volume."""
        return float(np.abs(self.signed_volumes).sum())

    def degenerate_tets(self) -> np.ndarray:
        """(m,) bool ndarray: tets with a repeated index or (relatively) zero volume."""
        longest = _max_edge_lengths(self.vertices, self.tets)
        tiny = np.abs(self.signed_volumes) <= DEGENERATE_TOL * np.maximum(longest, 1e-300) ** 3
        return _repeated_index_rows(self.tets) | tiny

    def check_elements(self) -> None:
        """Raise :class:`MeshError` if a tet is degenerate or a face is shared by three or more tets."""
        bad = self.degenerate_tets()
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            raise MeshError(
                f"the tet mesh has {int(bad.sum())} degenerate tets (repeated vertex or zero volume; "
                f"first: tet {first}); remove them with TetMesh.remove_degenerate() or re-mesh"
            )
        counts = self._face_counts()[2]
        if (counts > 2).any():
            raise MeshError(
                f"{int((counts > 2).sum())} triangles are shared by three or more tets: the tet mesh "
                "is not a manifold volume; re-tetrahedralise its surface with core.tetrahedralize()"
            )

    def remove_degenerate(self) -> TetMesh:
        """A copy without degenerate tets and without the vertices no tet uses any more."""
        keep = ~self.degenerate_tets()
        if not keep.any():
            raise MeshError("every tet is degenerate: there is nothing to keep")
        tets = self.tets[keep]
        used = np.unique(tets)
        remap = np.full(self.n_vertices, -1, dtype=np.int64)
        remap[used] = np.arange(used.size)
        return TetMesh(self.vertices[used], remap[tets])

    def oriented(self) -> TetMesh:
        """A copy in which every tet has positive signed volume (two vertices swapped where needed)."""
        neg = self.signed_volumes < 0
        if not neg.any():
            return self
        tets = np.array(self.tets)
        tets[neg, 0], tets[neg, 1] = self.tets[neg, 1], self.tets[neg, 0]
        return TetMesh(self.vertices, tets)

    def scaled_to_unit_volume(self) -> tuple[TetMesh, float]:
        """A copy scaled about the origin to total volume 1, and the scale factor used."""
        s = self.volume ** (-1.0 / 3.0)
        return TetMesh(self.vertices * s, self.tets), float(s)

    def _oriented_faces(self) -> np.ndarray:
        tets = self.tets
        neg = self.signed_volumes < 0
        if neg.any():
            tets = np.array(tets)
            tets[neg, 0], tets[neg, 1] = self.tets[neg, 1], self.tets[neg, 0]
        return tets[:, TET_FACES].reshape(-1, 3)  # (4m, 3), outward per tet

    @cached_property
    def _face_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        faces = self._oriented_faces()
        uniq, inverse, counts = unique_rows(np.sort(faces, axis=1))
        return faces, uniq, inverse, counts

    def _face_counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        _, uniq, inverse, counts = self._face_data
        return uniq, inverse, counts

    @cached_property
    def boundary(self) -> Boundary:
        """The outward-oriented boundary surface (faces that belong to exactly one tet)."""
        faces, _, inverse, counts = self._face_data
        on_boundary = counts[inverse] == 1
        b_faces = faces[on_boundary]
        face_tet = np.flatnonzero(on_boundary) // 4
        vertex_ids = np.unique(b_faces)
        local = np.full(self.n_vertices, -1, dtype=np.int64)
        local[vertex_ids] = np.arange(vertex_ids.size)
        for arr in (b_faces, face_tet, vertex_ids):
            arr.setflags(write=False)
        surface = TriMesh(self.vertices[vertex_ids], local[b_faces])
        return Boundary(b_faces, face_tet, vertex_ids, surface)

    def edges(self) -> np.ndarray:
        """(e, 2) int ndarray: the unique undirected edges, each as (low, high)."""
        t = self.tets
        pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
        e = np.sort(np.concatenate([t[:, list(p)] for p in pairs]), axis=1)
        return unique_rows(e)[0]

    def n_components(self) -> int:
        """Number of connected components of the vertex-tet graph (isolated vertices count)."""
        return _count_components(self.n_vertices, self.edges())
