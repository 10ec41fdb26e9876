import numpy as np
import pytest
from conftest import DATA, data_file

from core import MeshFormatError, TetMesh, TriMesh, read_mesh, write_mesh
from core.shapes import box_tet_mesh, icosphere


@pytest.mark.parametrize("ext", [".off", ".obj", ".ply", ".mesh"])
def test_surface_roundtrip(tmp_path, ext):
    mesh = icosphere(2)
    path = tmp_path / f"s{ext}"
    write_mesh(path, mesh)
    back = read_mesh(path)
    assert isinstance(back, TriMesh)
    assert np.array_equal(back.faces, mesh.faces)
    assert np.allclose(back.vertices, mesh.vertices, atol=1e-15)


def test_tet_roundtrip_medit(tmp_path):
    mesh = box_tet_mesh(3)
    write_mesh(tmp_path / "b.mesh", mesh)
    back = read_mesh(tmp_path / "b.mesh")
    assert isinstance(back, TetMesh)
    assert np.array_equal(back.tets, mesh.tets) and np.allclose(back.vertices, mesh.vertices)


def test_medit_lowercase_end_comments_and_negative_tets(tmp_path):
    text = """MeshVersionFormatted 2
# a comment
Dimension
3
Vertices
4
0 0 0 1
1 0 0 1
0 1 0 1
0 0 1 1
Tetrahedra
1
1 3 2 4 7
end
"""
    (tmp_path / "t.mesh").write_text(text)
    mesh = read_mesh(tmp_path / "t.mesh")
    assert mesh.n_tets == 1 and mesh.signed_volumes[0] == pytest.approx(1 / 6)


def test_meshio_formats_roundtrip(tmp_path):
    pytest.importorskip("meshio")
    mesh = box_tet_mesh(2)
    for ext in (".vtk", ".vtu", ".msh"):
        write_mesh(tmp_path / f"b{ext}", mesh)
        back = read_mesh(tmp_path / f"b{ext}")
        assert isinstance(back, TetMesh) and back.n_tets == mesh.n_tets
        assert back.volume == pytest.approx(1.0)


def test_binary_and_ascii_stl_are_welded(tmp_path):
    sphere = icosphere(1)
    tri = sphere.vertices[sphere.faces]
    rec = np.zeros(len(tri), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tri
    with open(tmp_path / "b.stl", "wb") as fh:
        fh.write(b"solid but binary".ljust(80, b" ") + np.uint32(len(tri)).tobytes() + rec.tobytes())
    lines = ["solid x"]
    for t in tri:
        lines += ["facet normal 0 0 0", "outer loop"] + [f"vertex {p[0]} {p[1]} {p[2]}" for p in t]
        lines += ["endloop", "endfacet"]
    (tmp_path / "a.stl").write_text("\n".join(lines + ["endsolid x"]))
    for name in ("b.stl", "a.stl"):
        m = read_mesh(tmp_path / name)
        assert m.n_vertices == sphere.n_vertices and m.n_faces == sphere.n_faces


@pytest.mark.parametrize(
    "name, content, match",
    [
        ("x.xyz", "1 2 3", "meshio|could not read"),
        ("bad.off", "OFF\n10 10 0\n0 0 0\n", "shorter"),
        ("bad.ply", "not a ply", "not a PLY"),
        ("bad.mesh", "Vertices\n3\n0 0 0 1\n", "truncated"),
        ("empty.obj", "# nothing\n", "no 'v' lines"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path, name, content, match):
    (tmp_path / name).write_text(content)
    with pytest.raises(MeshFormatError, match=match):
        read_mesh(tmp_path / name)


def test_missing_file():
    with pytest.raises(MeshFormatError, match="no such mesh file"):
        read_mesh("/nonexistent/x.off")


def test_every_shared_data_file_loads():
    if not DATA.is_dir():
        pytest.skip(f"shared data not found at {DATA}")
    files = [p for p in DATA.rglob("*") if p.suffix in {".mesh", ".off", ".obj", ".ply", ".stl"}]
    assert len(files) >= 25
    for path in files:
        mesh = read_mesh(path)
        assert mesh.n_vertices > 0, path


def test_cactus_counts(cactus):
    a, b = cactus
    assert (a.n_vertices, a.n_tets) == (2506, 10343)
    assert len(a.boundary.vertex_ids) == 1500 and len(a.boundary.faces) == 2996
    assert a.volume == pytest.approx(0.010982665, rel=1e-7)
    assert b.volume == pytest.approx(0.011479924, rel=1e-7)
    assert a.boundary.surface.area == pytest.approx(0.44294838, rel=1e-6)
    assert (a.signed_volumes > 0).all() and np.array_equal(a.tets, b.tets)


def test_messy_counts():
    suz = read_mesh(data_file("messy/trimesh_suzanne.ply"))
    assert suz.n_vertices == 1966 and suz.weld()[0].n_vertices == 505
    wall = read_mesh(data_file("messy/trimesh_wallhole.obj"))
    assert int(wall.degenerate_faces().sum()) == 11
    soup = read_mesh(data_file("messy/trimesh_soup.stl"))
    assert soup.n_faces == 100
