"""Run the ``volfmaps`` headless command from any Python that has the bpy wheel.

``blender -b --command volfmaps ARGS`` and ``python tools/volfmaps_cli.py ARGS`` do the same: this
loads the repository as the extension package (relative imports, as Blender does), registers it and
calls its command.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import tempfile
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="volfmaps_cli_"))
    import bpy  # noqa: F401  (the wheel must be importable)

    parent = types.ModuleType("bl_ext_cli")
    parent.__path__ = []
    sys.modules.setdefault("bl_ext_cli", parent)
    spec = importlib.util.spec_from_file_location("bl_ext_cli.volfmaps", ROOT / "__init__.py",
                                                  submodule_search_locations=[str(ROOT)])
    ext = importlib.util.module_from_spec(spec)
    sys.modules["bl_ext_cli.volfmaps"] = ext
    spec.loader.exec_module(ext)
    ext.register()
    try:
        from importlib import import_module

        return import_module("bl_ext_cli.volfmaps.volfmaps_addon.cli").main(sys.argv[1:])
    finally:
        ext.unregister()


if __name__ == "__main__":
    sys.exit(main())
