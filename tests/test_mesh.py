import numpy as np
import pytest

from core import MeshError, TetMesh, TriMesh
from core.mesh import tet_signed_volumes, unique_rows, vertex_normals
from core.shapes import ball_tet_mesh, box_tet_mesh, icosphere

TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)


@pytest.mark.parametrize(
    "vertices, tets, match",
    [
        (np.zeros((0, 3)), np.zeros((0, 4), int), "no vertices"),
        (TET, np.zeros((0, 4), int), "no tets"),
        (np.where(np.arange(12).reshape(4, 3) == 4, np.nan, TET), [[0, 1, 2, 3]], "NaN"),
        (TET, [[0, 1, 2, 4]], "outside 0..3"),
        (TET, [[0, 1, -1, 2]], "outside 0..3"),
        (TET[:, :2], [[0, 1, 2, 3]], r"shape \(n, 3\)"),
        (TET, [[0, 1, 2]], r"shape \(m, 4\)"),
        (TET, [[0.5, 1, 2, 3]], "integer"),
    ],
)
def test_tetmesh_rejects_bad_input(vertices, tets, match):
    with pytest.raises(MeshError, match=match):
        TetMesh(vertices, tets)


def test_degenerate_elements_are_reported_and_removable():
    v = np.vstack([TET, [[0.5, 0.5, 0.0]]])
    mesh = TetMesh(v, [[0, 1, 2, 3], [0, 1, 2, 4], [0, 0, 1, 2]])  # flat tet and repeated index
    assert mesh.degenerate_tets().tolist() == [False, True, True]
    with pytest.raises(MeshError, match="2 degenerate tets"):
        mesh.check_elements()
    clean = mesh.remove_degenerate()
    assert clean.n_tets == 1 and clean.n_vertices == 4
    surf = TriMesh(v, [[0, 1, 2], [0, 1, 1]])
    with pytest.raises(MeshError, match="degenerate faces"):
        surf.check_elements()
    assert surf.remove_degenerate().n_faces == 1


def test_orientation_fix_makes_all_volumes_positive():
    mesh = box_tet_mesh(3)
    flipped = TetMesh(mesh.vertices, mesh.tets[:, [1, 0, 2, 3]])
    assert (flipped.signed_volumes < 0).all()
    fixed = flipped.oriented()
    assert (fixed.signed_volumes > 0).all()
    assert fixed.volume == pytest.approx(1.0)


@pytest.mark.parametrize("r", [1, 3, 5])
def test_box_boundary_counts_and_outward_orientation(r):
    mesh = box_tet_mesh(r, (2.0, 1.0, 3.0))
    b = mesh.boundary
    assert len(b.vertex_ids) == (r + 1) ** 3 - (r - 1) ** 3
    assert len(b.faces) == 12 * r * r
    # divergence theorem: outward faces enclose the volume with a positive sign
    v = mesh.vertices[b.faces]
    enclosed = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6
    assert enclosed == pytest.approx(6.0)
    assert mesh.volume == pytest.approx(6.0)
    # each boundary face really is a face of its tet
    for f, t in zip(b.faces[:20], b.face_tet[:20]):
        assert set(f) <= set(mesh.tets[t])
    assert b.surface.area == pytest.approx(2 * (2 + 6 + 3))


def test_unit_rescaling():
    ball = ball_tet_mesh(4, radius=3.0)
    unit, s = ball.scaled_to_unit_volume()
    assert unit.volume == pytest.approx(1.0)
    assert s == pytest.approx(ball.volume ** (-1 / 3))
    sphere, s2 = icosphere(2, radius=2.0).scaled_to_unit_area()
    assert sphere.area == pytest.approx(1.0)


def test_weld_merges_duplicates_of_a_soup():
    sphere = icosphere(2)
    soup = TriMesh(sphere.vertices[sphere.faces.ravel()], np.arange(3 * sphere.n_faces).reshape(-1, 3))
    welded, new_index = soup.weld()
    assert welded.n_vertices == sphere.n_vertices
    assert welded.n_faces == sphere.n_faces
    assert np.allclose(welded.vertices[new_index], soup.vertices)
    assert welded.area == pytest.approx(sphere.area)
    assert welded.n_components() == 1 and soup.n_components() == sphere.n_faces


def test_unique_rows_matches_numpy():
    rng = np.random.default_rng(0)
    rows = rng.integers(0, 5, size=(500, 3))
    u, inv, counts = unique_rows(rows)
    nu, ninv, ncounts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
    assert np.array_equal(u, nu) and np.array_equal(inv, ninv.ravel()) and np.array_equal(counts, ncounts)


def test_signed_volume_of_reference_tet():
    assert tet_signed_volumes(TET, np.array([[0, 1, 2, 3]]))[0] == pytest.approx(1 / 6)


def test_vertex_normals_point_outward_and_match_a_scatter_add():
    sphere = icosphere(3)
    v, f = sphere.vertices, sphere.faces
    unit = vertex_normals(v, f, unit=True)
    # an icosphere's vertex normals are its radial directions, to the faceting's accuracy
    assert np.einsum("ij,ij->i", unit, v / np.linalg.norm(v, axis=1, keepdims=True)).min() > 0.999
    face_normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    expected = np.zeros_like(v)
    for corner in range(3):
        np.add.at(expected, f[:, corner], face_normals)
    np.testing.assert_allclose(vertex_normals(v, f), expected, rtol=1e-12, atol=1e-14)
    # a closed surface's area vectors sum to zero
    assert np.abs(vertex_normals(v, f).sum(axis=0)).max() < 1e-12
