import itertools

import numpy as np
import pytest
from conftest import data_file

from core import SolverError, TetMesh, TriMesh, eigen_basis, eigensolve, laplacian, read_mesh
from core.shapes import ball_tet_mesh, box_tet_mesh, icosphere

CUBE = np.array(sorted(np.pi**2 * (a * a + b * b + c * c)
                       for a, b, c in itertools.product(range(6), repeat=3))[:20])


def test_unit_cube_neumann_spectrum_converges_under_refinement():
    errors = []
    for r in (4, 8, 16):
        evals = eigen_basis(box_tet_mesh(r), 20).evals
        assert evals[0] == 0.0
        errors.append(np.abs(evals[1:] - CUBE[1:]) / CUBE[1:])
    worst = [e.max() for e in errors]
    assert worst[0] > worst[1] > worst[2]
    # linear elements: eigenvalue error O(h^2), so halving h must cut it by close to 4
    assert worst[1] / worst[2] > 3.0
    assert worst[2] < 0.02


def test_unit_cube_multiplicities():
    evals = eigen_basis(box_tet_mesh(16), 20).evals / np.pi**2
    # pi^2 (a^2 + b^2 + c^2): 0 once, 1 three times, 2 three times, 3 once, 4 three times, 5 six times
    for level, mult in [(0, 1), (1, 3), (2, 3), (3, 1), (4, 3), (5, 6)]:
        near = np.abs(evals - level) < 0.1 + 0.02 * level
        assert near.sum() == mult, (level, evals)


def test_box_with_aspect_ratio():
    mesh = box_tet_mesh((16, 8, 4), (2.0, 1.0, 0.5))
    evals = eigen_basis(mesh, 6).evals
    exact = np.pi**2 * np.array([0, 0.25, 1, 1.0, 1.25, 2.0])  # (a/2)^2 + b^2 + (2c)^2 sorted
    assert np.allclose(evals[1:], exact[1:], rtol=0.03)


def test_agrees_with_lapy():
    lapy = pytest.importorskip("lapy")
    mesh = ball_tet_mesh(6)
    ref, _ = lapy.Solver(lapy.TetMesh(mesh.vertices, mesh.tets), lump=True).eigs(k=12)
    ours = eigen_basis(mesh, 12).evals
    assert np.allclose(ours[1:], np.sort(ref)[1:], rtol=1e-8)


@pytest.mark.parametrize("method", ["dense", "lanczos", "eigsh"])
def test_methods_agree_and_are_orthonormal(method):
    mesh = ball_tet_mesh(7)  # 1000+ vertices
    S, A = laplacian(mesh)
    res = eigensolve(S, A, 15, method=method)
    ref = eigensolve(S, A, 15, method="dense")
    assert np.allclose(res.evals, ref.evals, rtol=1e-9, atol=1e-9)
    gram = res.evecs.T @ (A @ res.evecs)
    assert np.abs(gram - np.eye(15)).max() < 1e-9
    resid = S @ res.evecs - (A @ res.evecs) * res.evals
    assert np.abs(resid).max() < 1e-6 * abs(S).max()
    assert np.all(np.diff(res.evals) >= 0)


def test_deterministic_output():
    mesh = ball_tet_mesh(12)
    a, b = eigen_basis(mesh, 20), eigen_basis(mesh, 20)
    assert np.array_equal(a.evals, b.evals) and np.array_equal(a.functions, b.functions)


def test_invariance_to_rigid_motion_relabelling_and_scaling():
    mesh = ball_tet_mesh(6)
    ref = eigen_basis(mesh, 12).evals
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    moved = TetMesh(mesh.vertices @ q.T + [5.0, -2.0, 1.0], mesh.tets)
    assert np.allclose(eigen_basis(moved, 12).evals, ref, rtol=1e-9, atol=1e-10)
    perm = rng.permutation(mesh.n_vertices)
    inverse = np.argsort(perm)
    relabelled = TetMesh(mesh.vertices[perm], inverse[mesh.tets][rng.permutation(mesh.n_tets)])
    assert np.allclose(eigen_basis(relabelled, 12).evals, ref, rtol=1e-9, atol=1e-10)
    for s in (0.1, 3.0):
        scaled = TetMesh(mesh.vertices * s, mesh.tets)
        assert np.allclose(eigen_basis(scaled, 12).evals, ref / s**2, rtol=1e-9, atol=1e-10)


def test_several_components_give_several_exact_zero_modes():
    a = box_tet_mesh(4)
    b = ball_tet_mesh(4)
    both = TetMesh(np.vstack([a.vertices, b.vertices + 5.0]), np.vstack([a.tets, b.tets + a.n_vertices]))
    for method in ("dense", "lanczos"):
        S, A = laplacian(both)
        res = eigensolve(S, A, 8, method=method)
        assert res.evals[:2].tolist() == [0.0, 0.0] and res.evals[2] > 1.0
        # the null space is spanned by the normalised indicator of each component
        assert np.allclose(res.evecs[: a.n_vertices, 0], 1.0 / np.sqrt(a.volume))
        assert np.allclose(res.evecs[a.n_vertices:, 0], 0.0)
        assert np.allclose(res.evecs[a.n_vertices:, 1], 1.0 / np.sqrt(b.volume))
        single = np.concatenate([eigen_basis(a, 4).evals[1:], eigen_basis(b, 4).evals[1:]])
        assert np.allclose(res.evals[2:5], np.sort(single)[:3], rtol=1e-8)


def test_bad_requests_raise_clear_errors():
    S, A = laplacian(box_tet_mesh(2))
    with pytest.raises(SolverError, match="k must be between 1 and 26"):
        eigensolve(S, A, 27)
    with pytest.raises(SolverError, match="method must be"):
        eigensolve(S, A, 3, method="magic")
    bad = A.copy()
    bad.data[0] = np.nan
    with pytest.raises(SolverError, match="NaN"):
        eigensolve(S, bad, 3)


def test_cancel_stops_the_solver():
    from core import Cancelled

    S, A = laplacian(ball_tet_mesh(12))
    with pytest.raises(Cancelled):
        eigensolve(S, A, 20, cancel=lambda: True)


def test_cactus_lambda2_and_surface_sphere():
    a = read_mesh(data_file("volumetric/cactus/cactusA.mesh"))
    assert eigen_basis(a, 3).evals[1] == pytest.approx(13.62, rel=0.005)


def test_unit_sphere_surface_spectrum():
    evals = eigen_basis(icosphere(4), 16).evals  # l (l + 1) with multiplicity 2l + 1
    exact = np.repeat([0, 2, 6, 12], [1, 3, 5, 7])
    assert np.allclose(evals[1:], exact[1:], rtol=0.01)


def test_eigenvalues_lanczos_misses_are_found_by_the_inertia_check():
    # with this shift ARPACK alone returns six of the seven l = 3 eigenvalues and then an l = 4 one
    S, A = laplacian(icosphere(4))
    res = eigensolve(S, A, 16, sigma=-0.1)
    assert res.info["deflated_rounds"] >= 1
    exact = np.repeat([0, 2, 6, 12], [1, 3, 5, 7])
    assert np.allclose(res.evals[1:], exact[1:], rtol=0.01)
    dense = eigensolve(S, A, 16, method="dense").evals
    assert np.allclose(res.evals, dense, rtol=1e-8, atol=1e-10)


def test_faust_surface_eigenvalues():
    mesh = read_mesh(data_file("surface/faust/tr_reg_089.off"))
    assert isinstance(mesh, TriMesh)
    evals = eigen_basis(mesh, 7).evals
    ref = [2.81796, 3.86923, 5.59553, 8.20753, 12.79998]
    assert np.allclose(evals[1:6], ref, rtol=0.005)
