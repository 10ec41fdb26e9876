"""The one exception family every user-facing error of VolFMaps belongs to."""

from __future__ import annotations

__all__ = [
    "VolFMapsError",
    "MeshError",
    "MeshFormatError",
    "TetrahedralizationError",
    "SolverError",
    "Cancelled",
]


class VolFMapsError(Exception):
    """Base class of every error meant for the user.

    The message always names the problem and what to do about it.
    """


class MeshError(VolFMapsError, ValueError):
    """A mesh is malformed: wrong shapes, non-finite values, bad indices, degenerate elements."""


class MeshFormatError(VolFMapsError, ValueError):
    """A mesh file cannot be read or written (unknown extension, corrupt or truncated content)."""


class TetrahedralizationError(VolFMapsError, RuntimeError):
    """fTetWild could not produce a usable tetrahedral mesh for a surface."""


class SolverError(VolFMapsError, RuntimeError):
    """A numerical solver (eigen-solver, factorisation) failed or did not converge."""


class ChildProcessFailed(VolFMapsError, RuntimeError):
    """A child process running native code crashed, failed or ran out of time (:mod:`core.child_process`)."""


class Cancelled(VolFMapsError):
    """The caller asked for the computation to stop; nothing was written."""
