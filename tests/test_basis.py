import numpy as np
import pytest

from core import TetMesh, VolFMapsError, cmh_basis, eigen_basis, orthoprods_basis
from core.shapes import ball_tet_mesh, icosphere


@pytest.fixture(scope="module")
def ball():
    """An ellipsoid: no symmetry, so no repeated eigenvalues to rotate within."""
    b = ball_tet_mesh(7)
    return TetMesh(b.vertices * [1.0, 0.8, 0.6], b.tets)


def test_cmh_replaces_the_last_three_with_orthogonalised_coordinates(ball):
    lbo = eigen_basis(ball, 20)
    cmh = cmh_basis(ball, 20)
    assert cmh.size == 20 and cmh.kind == "cmh"
    assert np.allclose(cmh.functions[:, :17], lbo.functions[:, :17])
    gram = cmh.functions.T @ (cmh.mass @ cmh.functions)
    assert np.abs(gram - np.eye(20)).max() < 1e-10
    # the coordinates are reproduced exactly by the basis
    xyz = ball.vertices
    recon = cmh.reconstruct(cmh.project(xyz))
    assert np.abs(recon - xyz).max() < 1e-10
    assert cmh.exact_evals.tolist() == [True] * 17 + [False] * 3
    assert cmh_basis(ball, 20, replace_last=False).size == 23


def test_orthoprods_sizes_orthonormality_and_signs(ball):
    k = 6
    op = orthoprods_basis(ball, k, order=2)
    assert op.size == k + (k - 1) * k // 2 - op.info["dropped"]
    gram = op.functions.T @ (op.mass @ op.functions)
    assert np.abs(gram - np.eye(op.size)).max() < 1e-9
    lbo = eigen_basis(ball, k)
    assert np.allclose(op.functions[:, :k], lbo.functions, atol=1e-8)
    # each product function keeps the sign of the product it came from
    products = [lbo.functions[:, i] * lbo.functions[:, j] for i in range(1, k) for j in range(i, k)]
    first = products[0]
    assert first @ (op.mass @ op.functions[:, k]) > 0


def test_orthoprods_too_large_for_mesh():
    with pytest.raises(VolFMapsError, match="lower k or order"):
        orthoprods_basis(icosphere(1), 12, order=2)


def test_boundary_trace_and_truncation(ball):
    b = eigen_basis(ball, 10)
    ids = ball.boundary.vertex_ids
    assert b.boundary_trace(ids).shape == (len(ids), 10)
    assert b.truncated(4).size == 4
    with pytest.raises(VolFMapsError):
        b.truncated(11)


def test_repeated_eigenvalues_give_the_same_basis_with_every_solver():
    """A mirror-symmetric ball has 2-fold eigenvalues: solvers return any basis of their eigenspaces,
    and the canonical rotation must make them agree (to round-off) whatever the solver and k."""
    from core.eigen import eigen_clusters

    ball = ball_tet_mesh(6)
    dense = eigen_basis(ball, 30, method="dense")
    assert max(len(g) for g in eigen_clusters(dense.evals)) >= 2  # the case this test is about
    for other in (eigen_basis(ball, 30, method="lanczos"), eigen_basis(ball, 26, method="eigsh")):
        k = other.size
        assert np.abs(other.functions - dense.functions[:, :k]).max() < 1e-6
    # the subspaces themselves are those of the eigen-solver: projections agree to round-off
    raw = eigen_basis(ball, 30, method="eigsh")
    proj = dense.functions.T @ (dense.mass @ raw.functions)
    assert np.abs(np.abs(np.linalg.svd(proj[:26, :26])[1]) - 1).max() < 1e-8


def test_signs_follow_the_fixed_reference_functions(ball):
    """Signs are set by fixed reference functions, not by the largest entry: on a symmetric mesh two
    entries of opposite sign tie for largest, and round-off then picks the sign (issue 14)."""
    from core.eigen import reference_functions

    lbo = eigen_basis(ball, 12)
    R = reference_functions(ball.n_vertices, 12)
    dots = np.einsum("ij,ij->j", lbo.functions[:, 1:], lbo.mass @ R[:, 1:])
    assert (dots > 0).all()


@pytest.mark.parametrize("dimension", [2, 3])
def test_a_scaled_basis_is_the_basis_of_the_scaled_mesh(ball, dimension):
    """Basis.scaled(f, d) against an eigen-solve on the mesh scaled by f: eigenvalues f^-2, functions f^(-d/2),
    mass f^d, stiffness f^(d-2) (the cotangent weights of a surface do not change)."""
    mesh = ball if dimension == 3 else ball.boundary.surface
    f = 3.0
    moved = TetMesh(mesh.vertices * f, mesh.tets) if dimension == 3 else type(mesh)(mesh.vertices * f, mesh.faces)
    direct, scaled = eigen_basis(moved, 12), eigen_basis(mesh, 12).scaled(f, dimension)
    assert np.allclose(scaled.evals, direct.evals, rtol=1e-8, atol=1e-12)
    assert np.abs(np.abs(scaled.functions) - np.abs(direct.functions)).max() < 1e-8 * np.abs(direct.functions).max()
    assert np.allclose(scaled.mass.toarray(), direct.mass.toarray(), rtol=1e-12)
    assert abs(scaled.stiffness - direct.stiffness).max() < 1e-9 * abs(direct.stiffness).max()
    assert scaled.info["scaled_by"] == f
    with pytest.raises(VolFMapsError, match="positive length factor"):
        eigen_basis(mesh, 4).scaled(0.0, dimension)
