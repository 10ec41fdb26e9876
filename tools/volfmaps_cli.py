"""Run the ``volfmaps`` headless command from any Python that has the bpy wheel.

``blender -b --command volfmaps ARGS`` and ``python tools/volfmaps_cli.py ARGS`` do the same: this
loads the repository as the extension package (relative imports, as Blender does), registers it and
calls its command.
"""

from __future__ import annotations

import sys
from importlib import import_module

from extension_loader import load_extension


def main() -> int:
    ext = load_extension("bl_ext_cli", register=True)
    try:
        return import_module(f"{ext.__name__}.volfmaps_addon.cli").main(sys.argv[1:])
    finally:
        ext.unregister()


if __name__ == "__main__":
    sys.exit(main())
