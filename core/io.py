"""Reading and writing surface and tetrahedral meshes.

VolFMaps reads Medit ``.mesh``, ``.off``, ``.obj``, ``.ply`` (ASCII and binary) and ``.stl``
(ASCII and binary) with its own small readers, and ``.vtk`` / ``.vtu`` / ``.msh`` and other formats
through meshio when it is installed. The own readers exist because meshio 5.3 rejects Medit files
with a lowercase ``end`` keyword (the cactus data) and because the add-on must read the common
formats inside Blender without bundling meshio and its dependencies.

Polygons with more than three corners are fan-triangulated; STL triangle soups are welded (exact
duplicate positions merged). A tet mesh is returned with every tet positively oriented.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np

from .errors import MeshError, MeshFormatError
from .mesh import TetMesh, TriMesh

__all__ = ["read_mesh", "write_mesh", "read_surface", "read_volume"]

Mesh = TriMesh | TetMesh

_NATIVE_WRITE = {".mesh", ".off", ".obj", ".ply"}


def read_mesh(path: str | Path) -> TriMesh | TetMesh:
    """Read a triangle or tetrahedral mesh from a file.

    Parameters
    ----------
    path : str or Path
        ``.mesh`` (Medit), ``.off``, ``.obj``, ``.ply``, ``.stl``; with meshio installed also
        ``.vtk``, ``.vtu``, ``.msh`` and the other formats meshio knows.

    Returns
    -------
    TetMesh
        When the file holds tetrahedra (oriented positively).
    TriMesh
        Otherwise (polygons fan-triangulated, STL soups welded).

    Raises
    ------
    MeshFormatError
        Missing file, unknown extension, or content that is not a valid mesh of that format.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshFormatError(f"no such mesh file: {path}")
    ext = path.suffix.lower()
    try:
        if ext == ".mesh":
            vertices, triangles, tets = _read_medit(path)
        elif ext == ".off":
            (vertices, triangles), tets = _read_off(path), None
        elif ext == ".obj":
            (vertices, triangles), tets = _read_obj(path), None
        elif ext == ".ply":
            (vertices, triangles), tets = _read_ply(path), None
        elif ext == ".stl":
            (vertices, triangles), tets = _read_stl(path), None
        else:
            vertices, triangles, tets = _read_meshio(path)
    except MeshFormatError:
        raise
    except (ValueError, IndexError, KeyError, TypeError, OverflowError, MemoryError, struct.error,
            UnicodeDecodeError) as exc:  # a damaged file, whatever the reader tripped over
        raise MeshFormatError(f"{path.name} is not a valid {ext} file ({type(exc).__name__}: {exc}); "
                              "export the mesh again") from None
    try:
        if tets is not None and len(tets):
            return TetMesh(vertices, tets).oriented()
        if triangles is None or len(triangles) == 0:
            raise MeshFormatError(f"{path.name} holds no triangles or tetrahedra: export the mesh with its faces")
        mesh = TriMesh(vertices, triangles)
    except MeshError as exc:
        raise MeshFormatError(f"{path.name}: {exc}") from None
    if ext == ".stl":
        mesh = mesh.weld()[0]
    return mesh


def read_surface(path: str | Path) -> TriMesh:
    """Read a file that must hold a triangle surface (a tet mesh gives its boundary)."""
    mesh = read_mesh(path)
    return mesh.boundary.surface if isinstance(mesh, TetMesh) else mesh


def read_volume(path: str | Path) -> TetMesh:
    """Read a file that must hold a tetrahedral mesh."""
    mesh = read_mesh(path)
    if not isinstance(mesh, TetMesh):
        raise MeshFormatError(
            f"{Path(path).name} holds a surface, not a tet mesh: tetrahedralise it with core.tetrahedralize()"
        )
    return mesh


def write_mesh(path: str | Path, mesh: TriMesh | TetMesh) -> None:
    """Write a mesh; the format follows the extension.

    Parameters
    ----------
    path : str or Path
        ``.mesh`` (Medit, surfaces and tet meshes), ``.off``, ``.obj``, ``.ply`` (surfaces; a tet
        mesh writes its boundary), or any format meshio writes when it is installed.
    mesh : TriMesh or TetMesh
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".mesh":
        _write_medit(path, mesh)
        return
    if ext in _NATIVE_WRITE:
        surface = mesh.boundary.surface if isinstance(mesh, TetMesh) else mesh
        {".off": _write_off, ".obj": _write_obj, ".ply": _write_ply}[ext](path, surface)
        return
    meshio = _import_meshio(ext)
    cells = [("tetra", mesh.tets)] if isinstance(mesh, TetMesh) else [("triangle", mesh.faces)]
    meshio.write(str(path), meshio.Mesh(mesh.vertices, cells))


# ---------------------------------------------------------------------------------------------
# polygons


def _triangulate(polygons: list[np.ndarray]) -> np.ndarray:
    """Fan-triangulate polygons given as a list of index arrays, grouped by size (vectorised)."""
    if not polygons:
        return np.zeros((0, 3), dtype=np.int64)
    sizes = np.fromiter((len(p) for p in polygons), dtype=np.int64, count=len(polygons))
    out = []
    for size in np.unique(sizes):
        if size < 3:
            continue
        group = np.array([polygons[i] for i in np.flatnonzero(sizes == size)], dtype=np.int64)
        out.append(_fan(group))
    return np.concatenate(out) if out else np.zeros((0, 3), dtype=np.int64)


def _fan(group: np.ndarray) -> np.ndarray:
    """(m, s) polygons -> (m (s-2), 3) triangles (0, i, i+1)."""
    s = group.shape[1]
    if s == 3:
        return group
    i = np.arange(1, s - 1)
    tris = np.stack(
        [np.repeat(group[:, :1], s - 2, axis=1), group[:, i], group[:, i + 1]], axis=2
    )
    return tris.reshape(-1, 3)


# ---------------------------------------------------------------------------------------------
# Medit


def _read_medit(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    text = re.sub(r"#[^\n]*", " ", path.read_text(errors="replace"))
    tokens = text.split()
    lower = [t.lower() for t in tokens]
    widths = {"vertices": 3, "triangles": 3, "tetrahedra": 4}
    blocks: dict[str, np.ndarray] = {}
    dim = 3
    i = 0
    while i < len(tokens):
        word = lower[i]
        if word == "dimension":
            dim = int(tokens[i + 1])
            i += 2
            continue
        if word in ("meshversionformatted", "meshversion"):
            i += 2
            continue
        if word == "end":
            break
        if word.isalpha() and i + 1 < len(tokens) and tokens[i + 1].isdigit():
            count = int(tokens[i + 1])
            width = (dim if word == "vertices" else _MEDIT_WIDTHS.get(word, None))
            if width is None:
                raise MeshFormatError(f"{path.name}: unknown Medit section {tokens[i]!r}")
            stride = width + 1  # every element ends with a reference/label
            data = tokens[i + 2 : i + 2 + count * stride]
            if len(data) < count * stride:
                raise MeshFormatError(f"{path.name}: section {tokens[i]} is truncated")
            if word in widths:
                arr = np.array(data, dtype=np.float64).reshape(count, stride)[:, :width]
                blocks[word] = arr
            i += 2 + count * stride
            continue
        if word.isalpha():
            i += 1
            continue
        raise MeshFormatError(f"{path.name}: unexpected token {tokens[i]!r} (not a Medit file?)")
    if "vertices" not in blocks:
        raise MeshFormatError(f"{path.name}: no Vertices section")
    vertices = blocks["vertices"]
    if dim == 2:
        vertices = np.column_stack([vertices, np.zeros(len(vertices))])
    tris = blocks.get("triangles")
    tets = blocks.get("tetrahedra")
    return (
        vertices,
        None if tris is None else tris.astype(np.int64) - 1,
        None if tets is None else tets.astype(np.int64) - 1,
    )


_MEDIT_WIDTHS = {
    "vertices": 3, "edges": 2, "triangles": 3, "quadrilaterals": 4, "tetrahedra": 4,
    "hexahedra": 8, "prisms": 6, "pyramids": 5, "corners": 0, "ridges": 0,
    "requiredvertices": 0, "requirededges": 0, "requiredtriangles": 0,
}


def _write_medit(path: Path, mesh: TriMesh | TetMesh) -> None:
    v = mesh.vertices
    with open(path, "w") as fh:
        fh.write(f"MeshVersionFormatted 2\n\nDimension 3\n\nVertices\n{len(v)}\n")
        np.savetxt(fh, np.column_stack([v, np.zeros(len(v))]), fmt="%.17g %.17g %.17g %d")
        if isinstance(mesh, TetMesh):
            fh.write(f"\nTetrahedra\n{mesh.n_tets}\n")
            np.savetxt(fh, np.column_stack([mesh.tets + 1, np.zeros(mesh.n_tets, int)]), fmt="%d")
        else:
            fh.write(f"\nTriangles\n{mesh.n_faces}\n")
            np.savetxt(fh, np.column_stack([mesh.faces + 1, np.zeros(mesh.n_faces, int)]), fmt="%d")
        fh.write("\nEnd\n")


# ---------------------------------------------------------------------------------------------
# OFF


def _data_lines(text: str) -> list[str]:
    lines = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            lines.append(line)
    return lines


def _read_off(path: Path) -> tuple[np.ndarray, np.ndarray]:
    lines = _data_lines(path.read_text(errors="replace"))
    if not lines:
        raise MeshFormatError(f"{path.name} is empty: it holds no vertices or faces; export the mesh again")
    head = lines[0].split()
    if head[0].upper().endswith("OFF"):
        if head[0].upper() != "OFF":
            raise MeshFormatError(f"{path.name}: only plain OFF is supported, not {head[0]}")
        rest = head[1:]
        body = lines[1:]
        if not rest:
            rest = body[0].split()
            body = body[1:]
    else:
        rest, body = head, lines[1:]
    nv, nf = int(rest[0]), int(rest[1])
    if len(body) < nv + nf:
        raise MeshFormatError(f"{path.name}: header promises {nv} vertices and {nf} faces; file is shorter")
    vertices = np.array([ln.split()[:3] for ln in body[:nv]], dtype=np.float64)
    polygons = []
    for ln in body[nv : nv + nf]:
        parts = ln.split()
        count = int(parts[0])
        polygons.append(np.array(parts[1 : 1 + count], dtype=np.int64))
    return vertices, _triangulate(polygons)


def _write_off(path: Path, mesh: TriMesh) -> None:
    with open(path, "w") as fh:
        fh.write(f"OFF\n{mesh.n_vertices} {mesh.n_faces} 0\n")
        np.savetxt(fh, mesh.vertices, fmt="%.17g")
        np.savetxt(fh, np.column_stack([np.full(mesh.n_faces, 3), mesh.faces]), fmt="%d")


# ---------------------------------------------------------------------------------------------
# OBJ


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    verts, polygons = [], []
    text = path.read_text(errors="replace").replace("\\\r\n", " ").replace("\\\n", " ")
    for line in text.splitlines():
        if line.startswith("v "):
            verts.append(line.split()[1:4])
        elif line.startswith("f "):
            idx = np.array([int(tok.split("/")[0]) for tok in line.split()[1:]], dtype=np.int64)
            # negative indices count back from the vertices read so far
            idx = np.where(idx < 0, len(verts) + idx, idx - 1)
            polygons.append(idx)
    if not verts:
        raise MeshFormatError(f"{path.name} has no 'v' lines")
    return np.array(verts, dtype=np.float64), _triangulate(polygons)


def _write_obj(path: Path, mesh: TriMesh) -> None:
    with open(path, "w") as fh:
        np.savetxt(fh, mesh.vertices, fmt="v %.17g %.17g %.17g")
        np.savetxt(fh, mesh.faces + 1, fmt="f %d %d %d")


# ---------------------------------------------------------------------------------------------
# PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    raw = path.read_bytes()
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise MeshFormatError(f"{path.name} is not a PLY file (no 'ply' magic or end_header)")
    header = raw[:end].decode("ascii", errors="replace").splitlines()
    body_start = raw.index(b"\n", end) + 1
    fmt = "ascii"
    elements: list[tuple[str, int, list[tuple]]] = []
    for line in header:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if parts[1] == "list":
                elements[-1][2].append(("list", parts[-1], _PLY_TYPES[parts[2]], _PLY_TYPES[parts[3]]))
            else:
                elements[-1][2].append(("scalar", parts[-1], _PLY_TYPES[parts[1]]))
    if fmt == "ascii":
        return _read_ply_ascii(raw[body_start:].decode("ascii", errors="replace"), elements)
    order = "<" if fmt == "binary_little_endian" else ">"
    return _read_ply_binary(raw[body_start:], elements, order)


def _ply_result(vertex_table: dict, faces: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.column_stack([vertex_table[c] for c in ("x", "y", "z")]).astype(np.float64)
    return vertices, np.zeros((0, 3), np.int64) if faces is None else faces


def _read_ply_ascii(text: str, elements: list) -> tuple[np.ndarray, np.ndarray]:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    pos = 0
    vertex_table, faces = None, None
    for name, count, props in elements:
        chunk = lines[pos : pos + count]
        pos += count
        if name == "vertex":
            table = np.array([ln.split()[: len(props)] for ln in chunk], dtype=np.float64)
            vertex_table = {p[1]: table[:, i] for i, p in enumerate(props)}
        elif name == "face":
            polygons = []
            for ln in chunk:
                parts = ln.split()
                c = int(parts[0])
                polygons.append(np.array(parts[1 : 1 + c], dtype=np.int64))
            faces = _triangulate(polygons)
    if vertex_table is None:
        raise MeshFormatError("PLY file has no vertex element")
    return _ply_result(vertex_table, faces)


def _read_ply_binary(body: bytes, elements: list, order: str) -> tuple[np.ndarray, np.ndarray]:
    offset = 0
    vertex_table, faces = None, None
    for name, count, props in elements:
        if all(p[0] == "scalar" for p in props):
            dtype = np.dtype([(p[1], order + p[2]) for p in props])
            table = np.frombuffer(body, dtype=dtype, count=count, offset=offset)
            offset += dtype.itemsize * count
            if name == "vertex":
                vertex_table = {p[1]: table[p[1]] for p in props}
            continue
        # elements with a list property: fast path when every list has the same length
        first_count_type = next(p for p in props if p[0] == "list")[2]
        n0 = int(
            np.frombuffer(
                body, dtype=order + first_count_type, count=1,
                offset=offset + _prefix_size(props, order),
            )[0]
        )
        fields = []
        for p in props:
            if p[0] == "scalar":
                fields.append((p[1], order + p[2]))
            else:
                fields.append((p[1] + "_n", order + p[2]))
                fields.append((p[1], order + p[3], (n0,)))
        dtype = np.dtype(fields)
        fits = count and offset + dtype.itemsize * count <= len(body)
        table = np.frombuffer(body, dtype=dtype, count=count, offset=offset) if fits else None
        list_name = next(p[1] for p in props if p[0] == "list")
        if table is not None and np.all(table[list_name + "_n"] == n0):
            offset += dtype.itemsize * count
            polys = np.asarray(table[list_name], dtype=np.int64)
        else:
            polys_list, offset = _read_ply_lists(body, offset, count, props, order)
            polys = polys_list
        if name == "face":
            faces = _fan(polys) if isinstance(polys, np.ndarray) else _triangulate(polys)
    if vertex_table is None:
        raise MeshFormatError("PLY file has no vertex element")
    return _ply_result(vertex_table, faces)


def _prefix_size(props: list, order: str) -> int:
    size = 0
    for p in props:
        if p[0] == "list":
            return size
        size += np.dtype(order + p[2]).itemsize
    return size


def _read_ply_lists(body: bytes, offset: int, count: int, props: list, order: str):
    """Slow path for binary PLY elements whose lists vary in length (e.g. mixed polygons)."""
    polygons = []
    for _ in range(count):
        for p in props:
            if p[0] == "scalar":
                offset += np.dtype(p[2]).itemsize
            else:
                ct, it = np.dtype(order + p[2]), np.dtype(order + p[3])
                c = int(np.frombuffer(body, ct, 1, offset)[0])
                offset += ct.itemsize
                polygons.append(np.frombuffer(body, it, c, offset).astype(np.int64))
                offset += it.itemsize * c
    return polygons, offset


def _write_ply(path: Path, mesh: TriMesh) -> None:
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {mesh.n_vertices}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {mesh.n_faces}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    faces = np.zeros(mesh.n_faces, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = mesh.faces
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(mesh.vertices.astype("<f8").tobytes())
        fh.write(faces.tobytes())


# ---------------------------------------------------------------------------------------------
# STL


def _read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    raw = path.read_bytes()
    if len(raw) >= 84:
        (count,) = struct.unpack("<I", raw[80:84])
        if len(raw) == 84 + 50 * count:
            rec = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            tris = np.frombuffer(raw, dtype=rec, count=count, offset=84)["v"]
            vertices = tris.reshape(-1, 3).astype(np.float64)
            return vertices, np.arange(len(vertices), dtype=np.int64).reshape(-1, 3)
    text = raw.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise MeshFormatError(f"{path.name} is neither binary STL (size mismatch) nor ASCII STL")
    coords = re.findall(r"vertex\s+(\S+)\s+(\S+)\s+(\S+)", text)
    if not coords or len(coords) % 3:
        raise MeshFormatError(f"{path.name}: ASCII STL with {len(coords)} vertices (not a multiple of 3)")
    vertices = np.array(coords, dtype=np.float64)
    return vertices, np.arange(len(vertices), dtype=np.int64).reshape(-1, 3)


# ---------------------------------------------------------------------------------------------
# meshio fallback


def _import_meshio(ext: str):
    try:
        import meshio
    except ImportError:
        raise MeshFormatError(
            f"VolFMaps reads .mesh/.off/.obj/.ply/.stl itself; {ext} files need meshio "
            "(pip install meshio), or convert the file to one of those formats"
        ) from None
    return meshio


def _read_meshio(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    meshio = _import_meshio(path.suffix.lower())
    try:
        m = meshio.read(str(path))
    except Exception as exc:  # meshio raises many unrelated types
        raise MeshFormatError(f"meshio could not read {path.name}: {exc}") from None
    tris = [c.data for c in m.cells if c.type == "triangle"]
    quads = [c.data for c in m.cells if c.type == "quad"]
    tets = [c.data for c in m.cells if c.type == "tetra"]
    points = np.asarray(m.points, dtype=np.float64)
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    faces = [np.asarray(t, np.int64) for t in tris] + [_fan(np.asarray(q, np.int64)) for q in quads]
    return (
        points,
        np.concatenate(faces) if faces else None,
        np.concatenate(tets).astype(np.int64) if tets else None,
    )
