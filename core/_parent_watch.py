"""End a worker process when the process that started it is gone (killed, crashed, or ended without cleanup).

Run by path from the workers (``_child_worker.py``, ``_ftetwild_worker.py``), so it imports nothing from the
package. A thread cannot do this: the workers' long calls are native code (fTetWild, SuperLU, SciPy's
assignment) that hold the interpreter lock. So, on POSIX, the worker forks a small watcher process before it
imports anything heavy; the watcher polls the parent every 0.5 s, kills the worker when the parent has gone,
and exits when the worker has. Without it, a batch worker or a Blender session that was killed left its
fTetWild and eigen-solver children running. Elsewhere (Windows) nothing is done.
"""

from __future__ import annotations

import os
import signal
import time

#: Environment variable through which :func:`core.child_process.run_worker` names the parent's process id.
PARENT_ENV = "VOLFMAPS_PARENT_PID"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def watch_parent(interval: float = 0.5) -> None:
    """Fork the watcher (POSIX only; a no-op without a parent id in :data:`PARENT_ENV`)."""
    parent = int(os.environ.get(PARENT_ENV, "0") or 0)
    if os.name != "posix" or parent <= 0 or not hasattr(os, "fork"):
        return
    worker = os.getpid()
    if os.fork() != 0:
        return
    # the watcher: no output, and it must not hold the worker's stderr pipe open after the worker ends
    for fd in (0, 1, 2):
        try:
            os.close(fd)
        except OSError:
            pass
    while True:
        time.sleep(interval)
        if os.getppid() != worker:  # the worker ended and the watcher was handed to init
            os._exit(0)
        if not _alive(parent):
            try:
                os.kill(worker, signal.SIGKILL)
            finally:
                os._exit(0)
