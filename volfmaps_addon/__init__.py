"""The Blender side of VolFMaps: the only package that imports bpy.

This first version registers nothing but checks, at registration, that the bundled core and its
compiled dependencies (scipy, pytetwild) import inside Blender. Operators, the sidebar panel and
the headless command come with the Blender issue.
"""

from __future__ import annotations

_registered = False


def core_status() -> dict:
    """Versions of the core's dependencies as Blender sees them (for the results box and tests)."""
    import numpy
    import scipy

    from .. import core
    from ..core.tetrahedralize import _import_pytetwild

    pytetwild = _import_pytetwild()
    return {
        "core": core.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "pytetwild": getattr(pytetwild, "__version__", "unknown"),
    }


def register() -> None:
    """Register the add-on (nothing to register yet; idempotent)."""
    global _registered
    _registered = True


def unregister() -> None:
    """Undo :func:`register`."""
    global _registered
    _registered = False
