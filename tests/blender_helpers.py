"""Loading the extension into the bpy wheel the way Blender does (as a package with relative imports)."""

from __future__ import annotations

import importlib.util
import os
import sys
import tempfile
import types

from conftest import ROOT

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="volfmaps_blender_"))

PACKAGE = "bl_ext_test.volfmaps"


def load_extension():
    """Import the repository root as the package ``bl_ext_test.volfmaps`` (once)."""
    if PACKAGE in sys.modules:
        return sys.modules[PACKAGE]
    parent = types.ModuleType("bl_ext_test")
    parent.__path__ = []
    sys.modules.setdefault("bl_ext_test", parent)
    spec = importlib.util.spec_from_file_location(
        PACKAGE, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = module
    spec.loader.exec_module(module)
    return module
