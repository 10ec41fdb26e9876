"""Native work in child processes: the same numbers, crashes and cancels become clear errors."""

import os
import sys
import threading
import time

import numpy as np
import pytest

from core import ChildProcessFailed, MatchOptions, SolverError, eigen_basis, match
from core.child_process import run_worker
from core.errors import Cancelled
from core.operators import laplacian
from core.progress import Reporter
from core.shapes import icosphere


def test_a_basis_from_the_child_is_the_in_process_one():
    sphere = icosphere(3)
    here, there = eigen_basis(sphere, 30), eigen_basis(sphere, 30, child_process=True)
    assert there.info["child_process"] is True
    np.testing.assert_allclose(there.evals, here.evals, rtol=0, atol=1e-12)
    np.testing.assert_allclose(there.functions, here.functions, rtol=0, atol=1e-10)


def test_an_error_in_the_child_comes_back_as_itself():
    S, A = laplacian(icosphere(1))
    from core.eigen import eigensolve_in_child

    with pytest.raises(SolverError, match="asked for 500 eigenpairs of a 42-vertex operator"):
        eigensolve_in_child(S, A, 500)


def test_a_crash_is_reported_and_a_cancel_ends_the_child(tmp_path):
    code, _ = run_worker(["-c", "import ctypes; ctypes.string_at(0)"], Reporter(None, None), None, str(tmp_path))
    assert code == -11  # a segmentation fault in the child, and this process goes on
    cancel = threading.Event()
    threading.Timer(0.5, cancel.set).start()
    start = time.perf_counter()
    with pytest.raises(Cancelled):
        run_worker(["-c", "import time; time.sleep(60)"], Reporter(None, cancel), None, str(tmp_path))
    assert time.perf_counter() - start < 2.0
    with pytest.raises(TimeoutError):
        run_worker(["-c", "import time; time.sleep(60)"], Reporter(None, None), 0.3, str(tmp_path))


@pytest.mark.skipif(not hasattr(os, "getpriority"), reason="nice values are POSIX")
def test_a_low_priority_child_runs_below_this_process(tmp_path):
    """The child reports its own nice value (its last stderr line): ``niceness`` steps below this process's, at most
    19; 0 leaves it as this process's."""
    script = ["-c", "import os, sys; sys.stderr.write(str(os.getpriority(os.PRIO_PROCESS, 0)))"]
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    for niceness, expected in ((0, mine), (5, min(19, mine + 5)), (40, 19)):
        code, last = run_worker(script, Reporter(None, None), None, str(tmp_path), niceness)
        assert code == 0 and int(last) == expected


def test_match_runs_its_background_ftetwild_at_low_priority(monkeypatch):
    """While core.match computes the surface correspondence, fTetWild runs at lower priority (FAUST on 2 cores:
    about 12 s faster, the same map); tetrahedralize() called directly does not."""
    import importlib

    tetrahedralization = importlib.import_module("core.tetrahedralize")  # the module, not core.tetrahedralize()
    seen = []
    original = tetrahedralization._run_ftetwild

    def recording(vertices, faces, options, report, niceness=0):
        seen.append(niceness)
        return original(vertices, faces, options, report, niceness)

    monkeypatch.setattr(tetrahedralization, "_run_ftetwild", recording)
    sphere = icosphere(2)
    ellipsoid = type(sphere)(sphere.vertices * [1.2, 1.0, 0.8], sphere.faces)
    r = match(sphere, ellipsoid, MatchOptions(n_eigen=30, k_final=20, preset="draft", defer_target_volume=False))
    assert r.transferred_volume is not None and r.diagnostics["timings"]["tetrahedralize_overlapped"]
    assert seen == [tetrahedralization.LOW_PRIORITY_NICENESS] * 2
    tetrahedralization.tetrahedralize(sphere, "draft")
    assert seen[-1] == 0
    seen.clear()
    deferred = match(sphere, ellipsoid, MatchOptions(n_eigen=30, k_final=20, preset="draft"))
    assert seen == [tetrahedralization.LOW_PRIORITY_NICENESS]  # the source's, beside the correspondence
    assert deferred.volume_map is not None and seen[-1] == 0  # the target's when asked for, nothing to run beside


def test_the_placement_starts_while_the_targets_tets_are_still_made(monkeypatch):
    """The placement needs only the source's tets: match() starts it before the target's fTetWild has finished
    (here the target's waits until the placement has begun; waiting for both first would time out), and the
    volume map is read off afterwards."""
    from core import pipeline

    placing = threading.Event()
    waited, target_missing = [], []
    tetrahedralize_shape, place_stage = pipeline._tetrahedralize_shape, pipeline._place_stage
    sphere = icosphere(2)
    ellipsoid = type(sphere)(sphere.vertices * [1.2, 1.0, 0.8], sphere.faces)

    def target_waits(surface, *args, **kwargs):
        out = tetrahedralize_shape(surface, *args, **kwargs)
        if surface is ellipsoid:
            waited.append(placing.wait(60))
        return out

    def recording(tets, *args, **kwargs):
        target_missing.append(tets[1] is None)
        placing.set()
        return place_stage(tets, *args, **kwargs)

    monkeypatch.setattr(pipeline, "_tetrahedralize_shape", target_waits)
    monkeypatch.setattr(pipeline, "_place_stage", recording)
    r = match(sphere, ellipsoid, MatchOptions(n_eigen=30, k_final=20, preset="draft", defer_target_volume=False))
    assert waited == [True] and target_missing == [True]
    assert r.target_tets is not None and r.volume_map.shape == (r.target_tets.n_vertices,)
    assert r.diagnostics["flipped_tets"] == 0 and r.diagnostics["sizes"]["target_tets"] == r.target_tets.n_tets


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="CPU time of a child is read from /proc (Linux)")
def test_the_time_limit_counts_the_childs_own_work(tmp_path):
    """A child that computes is stopped once it has used the limit; one that waits (as a job starved by a busy
    machine computes slowly) runs on until WALL_BACKSTOP times the limit."""
    from core import child_process

    limit = 0.5
    start = time.perf_counter()
    with pytest.raises(TimeoutError):
        run_worker(["-c", "while True: pass"], Reporter(None, None), limit, str(tmp_path))
    busy = time.perf_counter() - start
    start = time.perf_counter()
    with pytest.raises(TimeoutError):
        run_worker(["-c", "import time; time.sleep(60)"], Reporter(None, None), limit, str(tmp_path))
    idle = time.perf_counter() - start
    assert idle >= child_process.WALL_BACKSTOP * limit > busy
    assert child_process._cpu_seconds(os.getpid()) > 0 and child_process._cpu_seconds(-1) is None


def test_a_crashing_solve_becomes_child_process_failed(monkeypatch):
    from core import child_process

    monkeypatch.setattr(child_process, "_WORKER", "-c")  # the "worker" is now a script that segfaults
    monkeypatch.setattr(child_process, "_CORE", "import ctypes; ctypes.string_at(0)")
    S, A = laplacian(icosphere(1))
    from core.eigen import eigensolve_in_child

    with pytest.raises(ChildProcessFailed, match="killed by signal 11"):
        eigensolve_in_child(S, A, 5)


def test_match_is_the_same_with_and_without_child_processes():
    sphere = icosphere(3)
    target = type(sphere)(sphere.vertices * [1.3, 1.0, 0.8], sphere.faces)
    maps = [match(sphere, target, MatchOptions(transfer_volume=False, n_eigen=40, k_final=30, child_processes=cp))
            for cp in (True, False)]
    np.testing.assert_array_equal(maps[0].surface_map, maps[1].surface_map)
    with pytest.raises(Exception, match="child_processes must be True or False"):
        MatchOptions(child_processes="yes").validated()


def test_a_one_to_one_assignment_in_the_child_is_the_same_and_cancels_at_once():
    from core.bijective import assignment_map

    rng = np.random.default_rng(3)
    phi1, phi2 = rng.normal(size=(300, 10)), rng.normal(size=(300, 10))
    np.testing.assert_array_equal(assignment_map(np.eye(10), phi1, phi2, child_process=True),
                                  assignment_map(np.eye(10), phi1, phi2))
    big1, big2 = rng.normal(size=(5000, 40)), rng.normal(size=(5000, 40))  # a solve of several seconds
    cancel = threading.Event()
    threading.Timer(1.0, cancel.set).start()
    start = time.perf_counter()
    with pytest.raises(Cancelled):
        assignment_map(np.eye(40), big1, big2, child_process=True, report=Reporter(None, cancel))
    assert time.perf_counter() - start < 2.5


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the worker through /proc")
def test_a_worker_ends_when_its_parent_is_killed(tmp_path):
    """A parent killed without cleanup (SIGKILL, as a batch scheduler or a crash does) takes its worker with it,
    even while the worker is inside a native call that holds the interpreter lock."""
    import signal
    import subprocess
    from pathlib import Path

    script = tmp_path / "parent.py"
    script.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})\n"
        "import numpy as np\n"
        "from core.bijective import assignment_map\n"
        "rng = np.random.default_rng(0)\n"
        "a, b = rng.normal(size=(6000, 40)), rng.normal(size=(6000, 40))\n"
        "assignment_map(np.eye(40), a, b, child_process=True)\n")
    parent = subprocess.Popen([sys.executable, str(script)])

    def children(pid):
        out = []
        for path in Path(f"/proc/{pid}/task").glob("*/children"):
            out += [int(c) for c in path.read_text().split()]
        return out

    def running(pid):
        try:
            return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
        except FileNotFoundError:
            return False

    deadline = time.monotonic() + 60
    while not children(parent.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = children(parent.pid)
    assert workers, "the parent started no worker"
    time.sleep(1.0)  # the worker is in the assignment now
    assert all(running(w) for w in workers)
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 5
    while any(running(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(running(w) for w in workers)


def test_the_correspondence_runs_on_one_blas_thread_beside_the_background_ftetwild(monkeypatch):
    """OpenBLAS's idle threads spin between calls and took the cores the low-priority fTetWild children needed
    (FAUST on 2 cores: 27-33 s, 23-25 s on one thread, the same map). The estimate runs on one thread while the
    background runs, the placement on the caller's count again; one threadpoolctl controller, made before any of
    match()'s threads start, serves every limit (making one while a thread imports an extension module deadlocks)."""
    import threadpoolctl

    from core import eigen, pipeline

    callers = {lib["num_threads"] for lib in threadpoolctl.threadpool_info()}
    baseline = threading.active_count()
    made, during, after = [], [], []

    class Recording(threadpoolctl.ThreadpoolController):
        def __init__(self):
            made.append(threading.active_count())
            super().__init__()

    monkeypatch.setattr(threadpoolctl, "ThreadpoolController", Recording)
    monkeypatch.setattr(eigen, "_CONTROLLER", [])
    estimate, place_stage = pipeline._estimate, pipeline._place_stage

    def threads() -> set:
        return {lib["num_threads"] for lib in eigen.blas_controller().info()}

    def estimating(*args, **kwargs):
        during.append(threads())
        return estimate(*args, **kwargs)

    def placing(*args, **kwargs):
        after.append(threads())
        return place_stage(*args, **kwargs)

    monkeypatch.setattr(pipeline, "_estimate", estimating)
    monkeypatch.setattr(pipeline, "_place_stage", placing)
    sphere = icosphere(2)
    ellipsoid = type(sphere)(sphere.vertices * [1.2, 1.0, 0.8], sphere.faces)
    r = match(sphere, ellipsoid, MatchOptions(n_eigen=30, k_final=20, preset="draft"))
    assert r.diagnostics["timings"]["tetrahedralize_overlapped"]
    assert made == [baseline] and len(callers) == 1
    assert during == [{1}] and after == [callers] and threads() == callers
