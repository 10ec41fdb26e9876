"""Native work in a child process of the same Python: a crash there becomes an error here, a cancel ends it.

fTetWild, ARPACK and SuperLU are native code. A segmentation fault in them takes the whole process with it,
and inside Blender that is the artist's unsaved scene; they also cannot be interrupted. The heavy calls
therefore run in a child process started with the same interpreter (``sys.executable``, which is Blender's
own Python inside Blender) and the same ``sys.path``, with arrays passed through ``.npz`` files in a
scratch folder. While the child runs, the parent polls the cancel flag every 0.1 s and kills the child
when it is set or when the time limit passes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from .errors import ChildProcessFailed, VolFMapsError
from .progress import Reporter

__all__ = ["call_in_child", "run_worker"]

_POLL = 0.1
_WORKER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_child_worker.py")
_CORE = os.path.dirname(os.path.abspath(__file__))


#: A child that has run ``time_limit`` seconds but used less CPU time (a loaded machine: other jobs share the
#: cores) goes on until it has used ``time_limit`` CPU seconds, or until this many times ``time_limit`` has passed.
WALL_BACKSTOP = 4.0


def _cpu_seconds(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) a running process has used; None where ``/proc`` is missing."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            fields = stat.read().rsplit(b")", 1)[1].split()  # the name, in brackets, may hold spaces
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _over_limit(pid: int, elapsed: float, time_limit: float) -> bool:
    """Whether a child has run past ``time_limit``: in wall time and, where it can be read, in CPU time too."""
    if elapsed <= time_limit:
        return False
    cpu = _cpu_seconds(pid)
    return cpu is None or cpu > time_limit or elapsed > WALL_BACKSTOP * time_limit


def _lower_priority(pid: int, niceness: int) -> None:
    """Make a just-started child ``niceness`` steps less urgent than this process (POSIX; at most 19).

    Linux keeps a priority per thread and new threads inherit it, so this runs before the child's interpreter
    has started any. Failing (the child already gone, a platform without it) changes nothing else.
    """
    if niceness <= 0 or not hasattr(os, "setpriority"):
        return
    try:
        os.setpriority(os.PRIO_PROCESS, pid, min(19, os.getpriority(os.PRIO_PROCESS, 0) + int(niceness)))
    except OSError:
        pass


def run_worker(argv: list[str], report: Reporter, time_limit: float | None, cwd: str,
               niceness: int = 0) -> tuple[int, str]:
    """Run ``python argv...`` until it ends; kill it on cancel, on interrupt or after ``time_limit`` seconds.

    The limit counts the child's own work: after ``time_limit`` seconds a child that has used less CPU time (the
    machine is shared with other jobs, which slow it but do not make it hang) runs on until it has used that
    much, or until :data:`WALL_BACKSTOP` times the limit has passed (Linux; elsewhere the wall time decides).
    With ``niceness`` above 0 the child runs at a lower CPU priority (POSIX: that many nice steps below this
    process; Windows: below normal), so that this process's own work goes first when both want the cores.

    Returns
    -------
    (int, str)
        The return code (negative: killed by that signal) and the last line the child wrote to stderr.

    Raises
    ------
    TimeoutError
        After ``time_limit`` seconds (the child is killed first).
    """
    # the worker ends itself if this process dies without killing it (core/_parent_watch.py)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p), VOLFMAPS_PARENT_PID=str(os.getpid()))
    flags = subprocess.BELOW_NORMAL_PRIORITY_CLASS if niceness > 0 and os.name == "nt" else 0
    proc = subprocess.Popen([sys.executable, *argv], cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, creationflags=flags)
    _lower_priority(proc.pid, niceness)
    started = time.perf_counter()
    try:
        while proc.poll() is None:
            try:
                proc.wait(_POLL)
            except subprocess.TimeoutExpired:
                report.check()
                if time_limit is not None and _over_limit(proc.pid, time.perf_counter() - started, time_limit):
                    raise TimeoutError(time_limit) from None
    except BaseException:  # cancelled, timed out or interrupted: the child goes too
        proc.kill()
        proc.wait()
        raise
    stderr = proc.stderr.read().decode(errors="replace").strip() if proc.stderr else ""
    return proc.returncode, (stderr.splitlines()[-1] if stderr else "no message")


def call_in_child(
    module: str,
    function: str,
    arrays: dict[str, np.ndarray],
    options: dict,
    report: Reporter,
    label: str,
    time_limit: float | None = None,
) -> tuple[dict[str, np.ndarray], dict]:
    """``core.<module>.<function>(**arrays, **options)`` in a child process.

    The function must return ``(dict of arrays, JSON-able dict)``. Its own :class:`VolFMapsError` comes back as
    the same class (one of :mod:`core.errors`) with the same message; a crash or a time-out becomes
    :class:`ChildProcessFailed`.

    Parameters
    ----------
    module, function : str
        E.g. ``"eigen"``, ``"_eigensolve_arrays"``.
    arrays : dict of ndarray
    options : dict
        JSON-able keyword arguments.
    report : Reporter
        Its cancel flag is polled; a cancel kills the child and raises :class:`core.errors.Cancelled`.
    label : str
        What the child computes, for messages ("the eigenbasis").
    time_limit : float, optional
        Seconds before the child is stopped.
    """
    with tempfile.TemporaryDirectory(prefix="volfmaps_child_") as scratch:
        source, destination = os.path.join(scratch, "in.npz"), os.path.join(scratch, "out.npz")
        np.savez(source, **arrays, _options=json.dumps(options))
        try:
            code, last = run_worker([_WORKER, _CORE, module, function, source, destination], report, time_limit,
                                    scratch)
        except TimeoutError:
            raise ChildProcessFailed(
                f"{label} did not finish within {time_limit:.0f} s and was stopped; nothing was changed"
            ) from None
        error_file = destination + ".error"
        if os.path.isfile(error_file):
            from . import errors

            with open(error_file, encoding="utf-8") as f:
                raised = json.load(f)
            kind = getattr(errors, raised["type"], VolFMapsError)
            raise (kind if isinstance(kind, type) and issubclass(kind, VolFMapsError) else VolFMapsError)(
                raised["message"])
        if code != 0 or not os.path.isfile(destination):
            how = f"was killed by signal {-code}" if code < 0 else f"exited with code {code}"
            raise ChildProcessFailed(
                f"the process computing {label} {how} ({last}); nothing was changed. Try a coarser resolution "
                "or repair the mesh"
            )
        with np.load(destination) as out:
            result = {k: out[k] for k in out.files if k != "_info"}
            info = json.loads(str(out["_info"]))
        return result, info
