"""Load this repository as the Blender extension package, the way Blender does (relative imports).

Used by the demo, the CLI wrapper and the tests, which run on the bpy wheel with no Blender binary
and therefore no extension repository: the folder is imported as ``<parent>.volfmaps`` under a
namespace package of its own.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import tempfile
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# bpy writes its configuration on import: keep it out of the user's Blender folder
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="volfmaps_blender_"))


def load_extension(parent: str = "bl_ext_local", register: bool = False):
    """Import the repository root as ``<parent>.volfmaps`` (once) and optionally register it.

    Importing this module sets ``BLENDER_USER_RESOURCES`` to a temporary folder when unset, so
    bpy does not write into the user's Blender configuration.
    """
    name = f"{parent}.volfmaps"
    module = sys.modules.get(name)
    if module is None:
        namespace = types.ModuleType(parent)
        namespace.__path__ = []
        sys.modules.setdefault(parent, namespace)
        spec = importlib.util.spec_from_file_location(name, ROOT / "__init__.py",
                                                      submodule_search_locations=[str(ROOT)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    if register:
        module.register()
    return module
