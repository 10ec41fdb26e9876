"""Progress reporting and cooperative cancellation for long computations.

Every long function of :mod:`core` takes ``progress`` and ``cancel`` keyword arguments:

- ``progress(fraction, message)`` is called with ``0 <= fraction <= 1`` and a short text;
- ``cancel`` is either a ``threading.Event`` or a zero-argument callable returning ``True`` when
  the work should stop. The function then raises :class:`core.errors.Cancelled` at the next
  check point, before it returns any partial result.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from .errors import Cancelled

__all__ = ["ProgressCallback", "CancelFlag", "Reporter"]

ProgressCallback = Callable[[float, str], None]
CancelFlag = threading.Event | Callable[[], bool] | None


def _is_cancelled(cancel: CancelFlag) -> bool:
    if cancel is None:
        return False
    if isinstance(cancel, threading.Event):
        return cancel.is_set()
    return bool(cancel())


class Reporter:
    """Maps the progress of a sub-task onto a slice ``[start, stop]`` of the caller's range.

    Parameters
    ----------
    progress : callable or None
        The caller's ``progress(fraction, message)``.
    cancel : threading.Event, callable or None
        The caller's cancel flag.
    start, stop : float
        The slice of the caller's ``[0, 1]`` range this reporter covers.
    """

    def __init__(
        self,
        progress: ProgressCallback | None = None,
        cancel: CancelFlag = None,
        start: float = 0.0,
        stop: float = 1.0,
    ) -> None:
        self.progress = progress
        # a Reporter handed down as ``progress`` brings its cancel flag along, so checks deep inside honour it
        self.cancel = progress.cancel if cancel is None and isinstance(progress, Reporter) else cancel
        self.start = float(start)
        self.stop = float(stop)

    def __call__(self, fraction: float, message: str) -> None:
        """Report ``fraction`` of this slice done, then honour a pending cancel request."""
        if self.progress is not None:
            f = min(max(float(fraction), 0.0), 1.0)
            self.progress(self.start + f * (self.stop - self.start), message)
        self.check()

    def check(self) -> None:
        """Raise :class:`Cancelled` when the cancel flag is set."""
        if _is_cancelled(self.cancel):
            raise Cancelled("the computation was cancelled on request; nothing was changed")

    def sub(self, start: float, stop: float) -> Reporter:
        """A reporter for the part ``[start, stop]`` of this one."""
        span = self.stop - self.start
        return Reporter(
            self.progress, self.cancel, self.start + start * span, self.start + stop * span
        )
