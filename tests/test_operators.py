import numpy as np
import pytest
import scipy.sparse as sp

from core import TetMesh, laplacian
from core.operators import (
    surface_cotangent_stiffness,
    surface_mass,
    tet_cotangent_stiffness,
    tet_dihedral_angles,
    tet_mass,
)
from core.shapes import ball_tet_mesh, box_tet_mesh, icosphere

igl = pytest.importorskip("igl")


def jittered_ball(seed=0):
    ball = ball_tet_mesh(5)
    rng = np.random.default_rng(seed)
    v = ball.vertices + rng.normal(scale=0.03, size=ball.vertices.shape)
    return TetMesh(v, ball.tets)


def fem_stiffness(mesh):
    """Independent P1 FEM stiffness from barycentric gradients (a second implementation)."""
    v, t = mesh.vertices, mesh.tets
    n = len(v)
    J = np.stack([v[t[:, i]] - v[t[:, 0]] for i in (1, 2, 3)], axis=2)  # (m, 3, 3) columns
    inv = np.linalg.inv(J)  # rows: gradients of barycentric coords 1..3
    grads = np.concatenate([-inv.sum(axis=1, keepdims=True), inv], axis=1)  # (m, 4, 3)
    vol = np.abs(np.linalg.det(J)) / 6
    local = vol[:, None, None] * np.einsum("mik,mjk->mij", grads, grads)
    rows = np.repeat(t, 4, axis=1).ravel()
    cols = np.tile(t, (1, 4)).ravel()
    return sp.csr_matrix((local.ravel(), (rows, cols)), shape=(n, n))


@pytest.mark.parametrize("make", [lambda: box_tet_mesh(4), jittered_ball])
def test_stiffness_equals_libigl_and_fem(make):
    mesh = make()
    S = tet_cotangent_stiffness(mesh.vertices, mesh.tets)
    L = igl.cotmatrix(mesh.vertices, mesh.tets)
    assert abs(S + L).max() <= 1e-9 * abs(S).max()
    assert abs(S - fem_stiffness(mesh)).max() <= 1e-9 * abs(S).max()
    Sd = tet_cotangent_stiffness(mesh.vertices, mesh.tets, formula="dihedral")
    assert abs(S - Sd).max() <= 1e-10 * abs(S).max()


def test_negative_weights_are_kept_and_matrix_is_psd():
    mesh = jittered_ball(1)
    S = tet_cotangent_stiffness(mesh.vertices, mesh.tets)
    off = S - sp.diags(S.diagonal())
    assert (off.data > 0).any(), "obtuse dihedral angles give positive off-diagonals (negative weights)"
    assert np.abs(S @ np.ones(mesh.n_vertices)).max() < 1e-12 * abs(S).max()
    assert abs(S - S.T).max() == 0
    evals = np.linalg.eigvalsh(S.toarray())
    assert evals.min() > -1e-10 * evals.max()


def test_orientation_does_not_change_the_operator():
    mesh = box_tet_mesh(3)
    flipped = mesh.tets[:, [1, 0, 2, 3]]
    S1 = tet_cotangent_stiffness(mesh.vertices, mesh.tets)
    S2 = tet_cotangent_stiffness(mesh.vertices, flipped)
    assert abs(S1 - S2).max() < 1e-14


def test_stiffness_equals_libigl_on_cactus(cactus):
    a, _ = cactus
    S, _ = laplacian(a)
    L = igl.cotmatrix(a.vertices, a.tets)
    assert abs(S + L).max() <= 1e-9 * abs(S).max()


def test_dihedral_angles_of_regular_tet():
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    ang = tet_dihedral_angles(v, np.array([[0, 1, 2, 3]]))
    assert np.allclose(ang, np.arccos(1 / 3))


@pytest.mark.parametrize("kind", ["lumped", "consistent"])
def test_mass_integrates_constants_and_linears(kind):
    mesh = ball_tet_mesh(4)
    A = tet_mass(mesh.vertices, mesh.tets, kind)
    one = np.ones(mesh.n_vertices)
    assert one @ A @ one == pytest.approx(mesh.volume)
    if kind == "consistent":
        box = box_tet_mesh(3)
        Ab = tet_mass(box.vertices, box.tets, kind)
        x = box.vertices[:, 0]
        # x is linear, so x^T M x is the exact integral of x^2 over the unit cube
        assert x @ Ab @ x == pytest.approx(1 / 3, rel=1e-12)
        assert abs(A - A.T).max() <= 1e-15 * abs(A).max()
    else:
        assert (A - sp.diags(A.diagonal())).count_nonzero() == 0


def test_surface_operators_match_libigl():
    sphere = icosphere(3)
    S = surface_cotangent_stiffness(sphere.vertices, sphere.faces)
    L = igl.cotmatrix(sphere.vertices, sphere.faces)
    assert abs(S + L).max() <= 1e-10 * abs(S).max()
    M = surface_mass(sphere.vertices, sphere.faces, "lumped")
    Mb = igl.massmatrix(sphere.vertices, sphere.faces, igl.MASSMATRIX_TYPE_BARYCENTRIC)
    assert abs(M - Mb).max() < 1e-14
    Mc = surface_mass(sphere.vertices, sphere.faces, "consistent")
    Mf = igl.massmatrix(sphere.vertices, sphere.faces, igl.MASSMATRIX_TYPE_FULL)
    assert abs(Mc - Mf).max() < 1e-14


def test_laplacian_rejects_degenerate_meshes():
    from core import MeshError

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    with pytest.raises(MeshError, match="degenerate tets"):
        laplacian(TetMesh(v, [[0, 1, 2, 3]]))
    with pytest.raises(MeshError, match="lumped"):
        laplacian(box_tet_mesh(1), mass="voronoi")
