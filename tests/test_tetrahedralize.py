import subprocess
import sys

import numpy as np
import pytest
from conftest import DATA, ROOT

from core import PRESETS, TetrahedralizationError, TriMesh, eigen_basis, read_mesh, tetrahedralize
from core.shapes import box_surface, icosphere
from core.tetrahedralize import closest_points_on_triangles, embed_surface, tet_quality

try:
    from core.tetrahedralize import _import_pytetwild

    _import_pytetwild()
except TetrahedralizationError as exc:
    pytest.skip(f"pytetwild unavailable: {exc}", allow_module_level=True)


@pytest.fixture(scope="module")
def sphere_tets():
    sphere = icosphere(3)
    return sphere, *tetrahedralize(sphere, "draft")


def test_sphere_is_filled_and_valid(sphere_tets):
    sphere, tets, emb = sphere_tets
    assert (tets.signed_volumes > 0).all()
    assert tets.volume == pytest.approx(4 / 3 * np.pi, rel=0.03)
    q = tet_quality(tets)
    assert q["inverted"] == 0 and q["min_dihedral_deg"] > 1.0
    assert len(emb.face) == sphere.n_vertices
    assert np.allclose(emb.weights.sum(axis=1), 1) and (emb.weights >= -1e-12).all()


def test_embedding_reproduces_linear_functions_on_the_input(sphere_tets):
    sphere, tets, emb = sphere_tets
    # coordinates interpolated from the tet mesh land within the envelope of the input vertices
    diag = np.linalg.norm(np.ptp(sphere.vertices, axis=0))
    err = np.linalg.norm(emb.interpolate(tets.vertices) - sphere.vertices, axis=1)
    assert err.max() <= PRESETS["draft"]["epsilon"] * diag * 1.5
    assert np.allclose(emb.distance, err, atol=1e-12)
    assert emb.matrix.shape == (sphere.n_vertices, tets.n_vertices)
    f = tets.vertices @ [1.0, -2.0, 0.5]
    assert np.allclose(emb.matrix @ f, emb.interpolate(f))


def test_embedding_of_the_boundary_itself_is_exact():
    from core.shapes import ball_tet_mesh

    mesh = ball_tet_mesh(5)
    surf = mesh.boundary.surface
    emb = embed_surface(surf, mesh)
    assert emb.distance.max() < 1e-12
    assert np.allclose(emb.interpolate(mesh.vertices), surf.vertices)


def test_closest_point_regions():
    a, b, c = np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    pts = np.array([[0.2, 0.2, 1.0], [-1, -1, 0], [2, 0, 0], [0.5, -1, 0], [1, 1, 0], [-1, 0.5, 0]])
    n = len(pts)
    w, d2 = closest_points_on_triangles(pts, np.tile(a, (n, 1)), np.tile(b, (n, 1)), np.tile(c, (n, 1)))
    expect = np.array([[0.6, 0.2, 0.2], [1, 0, 0], [0, 1, 0], [0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5]])
    assert np.allclose(w, expect)
    assert np.allclose(d2, [1.0, 2.0, 1.0, 1.0, 0.5, 1.0])


def test_the_surface_locator_takes_no_points():
    """An empty query (a wrap step with nothing left to move) returns empty arrays, not a reduction error."""
    from core.tetrahedralize import SurfaceLocator

    face, weights, distance = SurfaceLocator(icosphere(1))(np.zeros((0, 3)), np.zeros((0, 3)))
    assert face.shape == (0,) and weights.shape == (0, 3) and distance.shape == (0,)


def test_volume_spectrum_of_tetrahedralised_cube():
    tets, _ = tetrahedralize(box_surface(), "balanced")
    evals = eigen_basis(tets, 5).evals
    assert np.allclose(evals[1:4], np.pi**2, rtol=0.08)


def test_bad_input_and_options():
    flat = TriMesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
    with pytest.raises(TetrahedralizationError, match="flat"):
        tetrahedralize(flat)
    with pytest.raises(TetrahedralizationError, match="unknown preset"):
        tetrahedralize(icosphere(1), "ultra")
    with pytest.raises(TetrahedralizationError, match="unknown fTetWild options"):
        tetrahedralize(icosphere(1), edge_len=0.1)
    with pytest.raises(TetrahedralizationError, match="cannot be interrupted"):
        tetrahedralize(icosphere(1), edge_length_fac=0.001)  # would freeze the caller for minutes


def test_scratch_file_not_left_in_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    tetrahedralize(icosphere(1), "draft")
    assert list(tmp_path.iterdir()) == []


def test_imports_without_pyvista():
    code = (
        "import sys; sys.modules['pyvista'] = None\n"  # makes 'import pyvista' fail
        "from core.tetrahedralize import _import_pytetwild\n"
        "sys.modules.pop('pyvista'); m = _import_pytetwild(); print(m.__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "pytetwild" in out.stdout


def test_the_parent_process_never_loads_fTetWild():
    """fTetWild's native library is loaded only in the child process. Loading it in the parent from the
    background thread while the main thread loaded another library deadlocked a match (hostile-input bench)."""
    code = (
        "import sys, core\n"
        "from core.shapes import icosphere\n"
        "core.tetrahedralize(icosphere(2), 'draft')\n"
        "r = core.match(icosphere(2), icosphere(2), core.MatchOptions(n_eigen=40, k_final=30, preset='draft'))\n"
        "print('pytetwild' in sys.modules, r.transferred_volume.n_tets > 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "True"]


MESSY = sorted(p.name for p in (DATA / "messy").glob("*")) if (DATA / "messy").is_dir() else []


@pytest.mark.slow
@pytest.mark.parametrize("name", MESSY or ["(no shared data)"])
def test_every_messy_surface_tetrahedralises_or_fails_clearly(name):
    if not MESSY:
        pytest.skip(f"shared data not found at {DATA}")
    surface = read_mesh(DATA / "messy" / name)
    try:
        tets, emb = tetrahedralize(surface, "draft")
    except TetrahedralizationError as exc:  # a clear, specific message is an acceptable outcome
        assert "fTetWild" in str(exc) or "surface" in str(exc)
        return
    assert tets.n_tets > 0 and (tets.signed_volumes > 0).all()
    assert len(emb.face) == surface.n_vertices and np.isfinite(emb.distance).all()


def _kill_ftetwild_child(stop):
    import os
    import signal
    import time

    while not stop.is_set():
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                cmdline = open(f"/proc/{pid}/cmdline", "rb").read()
            except OSError:
                continue
            try:  # only our own child: other processes on the machine may run fTetWild too
                parent = int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            if b"_ftetwild_worker.py" in cmdline and parent == os.getpid():
                os.kill(int(pid), signal.SIGKILL)
                return
        time.sleep(0.05)


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="needs /proc to find the child process")
def test_a_killed_ftetwild_child_is_a_clear_error_not_a_crash():
    """A native crash (here: the child killed mid-run) must come back as a TetrahedralizationError."""
    import threading

    sphere = icosphere(4)
    stop = threading.Event()
    killer = threading.Thread(target=_kill_ftetwild_child, args=(stop,))
    killer.start()
    try:
        with pytest.raises(TetrahedralizationError, match="killed by signal 9"):
            tetrahedralize(sphere, "fine", edge_length_fac=0.008)
    finally:
        stop.set()
        killer.join()


def test_tiny_and_huge_surfaces_are_normalised_before_ftetwild():
    """A surface scaled to 1e-12 crashed fTetWild (segmentation fault); it now sees a unit-size copy."""
    sphere = icosphere(3)
    for scale in (1e-12, 1e9):
        tets, emb = tetrahedralize(TriMesh(sphere.vertices * scale, sphere.faces), "draft")
        radius = np.linalg.norm(tets.vertices, axis=1).max()
        assert 0.9 * scale < radius < 1.1 * scale
        assert emb.distance.max() < 0.05 * scale


def test_a_fine_surface_is_simplified_for_ftetwild_to_about_the_tet_edge():
    """A 2,562-vertex sphere meshed at edge 0.5: fTetWild gets a decimated copy whose mean edge is near 0.2, the
    tets fill the sphere as well as from the full surface, the embedding is of the input's own vertices, and the
    tet boundary lies at most one envelope further from them."""
    from core.tetrahedralize import INPUT_EDGE_SHARE, simplified_input

    fine = icosphere(4)
    coarse = simplified_input(fine, 0.5, 0.01)
    edges = np.linalg.norm(coarse.vertices[coarse.faces] - coarse.vertices[np.roll(coarse.faces, 1, axis=1)], axis=2)
    assert coarse.n_vertices < 0.4 * fine.n_vertices
    assert edges.mean() == pytest.approx(INPUT_EDGE_SHARE * 0.5, rel=0.3)
    assert simplified_input(fine, 0.005, 0.01) is fine  # already finer than asked: kept
    assert simplified_input(fine, 0.5, 1e-5) is fine  # no decimation keeps every vertex within 1e-5
    diagonal = float(np.linalg.norm(np.ptp(fine.vertices, axis=0)))
    tets, emb = tetrahedralize(fine, "draft", edge_length_abs=0.5)
    full, full_emb = tetrahedralize(fine, "draft", edge_length_abs=0.5, simplify_input=False)
    assert (tets.signed_volumes > 0).all() and len(emb.face) == fine.n_vertices
    assert tets.volume == pytest.approx(full.volume, rel=0.01)
    envelope = PRESETS["draft"]["epsilon"] * diagonal
    assert emb.distance.max() <= full_emb.distance.max() + envelope


def test_without_fast_simplification_or_when_it_fails_the_surface_goes_to_ftetwild_as_it_is(monkeypatch):
    import core.proxy
    from core.tetrahedralize import simplified_input

    fine = icosphere(4)
    monkeypatch.setattr(core.proxy, "_simplifier", lambda: None)
    assert simplified_input(fine, 0.5, 0.01) is fine
    monkeypatch.undo()

    def broken(*args, **kwargs):
        raise RuntimeError("a simplifier failure")

    monkeypatch.setattr(core.proxy, "decimate", broken)
    assert simplified_input(fine, 0.5, 0.01) is fine
