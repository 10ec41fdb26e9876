"""Long work off Blender's main thread, with progress in the status bar and Esc to cancel.

A worker thread runs the core (pure arrays in, results out) and only posts to a queue; a modal
operator drains the queue on a timer and writes Blender data on the main thread. In background mode
(``blender -b``, scripts, tests) there is no event loop, so the same work runs synchronously.
"""

from __future__ import annotations

import queue
import threading
import traceback

import bpy


class Job:
    """One computation ``fn(progress=..., cancel=...)`` run in a daemon thread."""

    def __init__(self, fn):
        self.fn = fn
        self.cancel = threading.Event()
        self.messages: queue.Queue = queue.Queue()
        self.result = None
        self.error: BaseException | None = None
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _progress(self, fraction: float, message: str) -> None:
        self.messages.put((fraction, message))

    def _run(self) -> None:
        try:
            self.result = self.fn(progress=self._progress, cancel=self.cancel)
        except BaseException as exc:  # reported on the main thread
            self.error = exc
            self.trace = traceback.format_exc()
        finally:
            self.done.set()

    def start(self) -> Job:
        from ..core.eigen import blas_controller

        blas_controller()  # on the main thread, before the worker: making it beside an import can deadlock
        self.thread.start()
        return self

    def latest(self):
        """The newest (fraction, message) posted since the last call, or None."""
        item = None
        while True:
            try:
                item = self.messages.get_nowait()
            except queue.Empty:
                return item


class AsyncOperatorMixin:
    """Operators that ``prepare`` (main thread), ``compute`` (worker), ``finish`` (main thread).

    A subclass defines ``prepare(context) -> payload`` (read Blender data into arrays),
    ``compute(payload, progress=None, cancel=None) -> result`` (core only, no bpy) and
    ``finish(context, payload, result) -> {'FINISHED'}`` (write Blender data). ``execute`` runs all
    three in a row (background mode, redo, scripts); ``invoke`` in the UI runs ``compute`` in a
    :class:`Job` and polls it from ``modal``.
    """

    _job: Job | None = None
    _timer = None

    def _fail(self, exc: BaseException) -> set:
        from ..core import Cancelled, VolFMapsError

        if isinstance(exc, Cancelled):
            self.report({"WARNING"}, "cancelled: nothing was changed")
        elif isinstance(exc, VolFMapsError):
            self.report({"ERROR"}, str(exc))
        else:
            self.report({"ERROR"}, f"unexpected {type(exc).__name__}: {exc} (please report this)")
        return {"CANCELLED"}

    def execute(self, context):
        try:
            payload = self.prepare(context)
            result = self.compute(payload)
            return self.finish(context, payload, result)
        except Exception as exc:
            return self._fail(exc)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._payload = self.prepare(context)
        except Exception as exc:
            return self._fail(exc)
        payload = self._payload
        self._job = Job(lambda progress, cancel: self.compute(payload, progress, cancel)).start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _cleanup(self, context) -> None:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel.set()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        latest = job.latest()
        if latest is not None:
            fraction, message = latest
            context.window_manager.progress_update(int(100 * fraction))
            if context.workspace is not None:
                context.workspace.status_text_set(f"VolFMaps: {message} ({100 * fraction:.0f}%, Esc to cancel)")
        if not job.done.is_set():
            return {"RUNNING_MODAL"}
        self._cleanup(context)
        if job.error is not None:
            return self._fail(job.error)
        try:
            return self.finish(context, self._payload, job.result)
        except Exception as exc:
            return self._fail(exc)
