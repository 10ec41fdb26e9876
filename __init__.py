"""VolFMaps Blender extension entry point.

Blender loads this folder as the package ``bl_ext.<repository>.volfmaps``; every import below is
relative so the bundled ``core`` is found wherever the extension is installed.
"""

from __future__ import annotations

from . import volfmaps_addon


def register() -> None:
    """Register the add-on's classes and properties with Blender."""
    volfmaps_addon.register()


def unregister() -> None:
    """Unregister everything :func:`register` registered."""
    volfmaps_addon.unregister()
