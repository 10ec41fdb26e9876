"""The Blender side of VolFMaps: the only package that imports bpy.

Split as MolecularNodes does: ``properties`` (scene settings), ``operators`` (the ``volfmaps.*``
operators), ``landmark_tool`` (the click-to-place viewport tool), ``landmarks`` (landmark pairs on the
objects), ``panels`` (the sidebar tab), ``cli`` (the headless command), ``bridge`` (bpy <-> core arrays),
``jobs`` (worker thread + modal progress), ``state`` (session caches).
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
    """Register properties, operators, the panel and the ``volfmaps`` command (idempotent)."""
    global _registered, _cli_handle
    if _registered:
        return
    import bpy

    from . import cli, landmark_tool, operators, panels, properties

    properties.register()
    operators.register()
    landmark_tool.register()
    panels.register()
    _cli_handle = None
    if hasattr(bpy.utils, "register_cli_command"):
        _cli_handle = bpy.utils.register_cli_command("volfmaps", cli.main)
    _registered = True


_cli_handle = None


def unregister() -> None:
    """Undo :func:`register`."""
    global _registered, _cli_handle
    if not _registered:
        return
    import bpy

    from . import landmark_tool, operators, panels, properties, state

    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    panels.unregister()
    landmark_tool.unregister()
    operators.unregister()
    properties.unregister()
    state.clear()
    _registered = False
