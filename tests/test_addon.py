"""The extension package loads and registers inside Blender (through the bpy wheel)."""

import importlib.util
import os
import sys
import tempfile
import types

import pytest
from conftest import ROOT

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="volfmaps_blender_"))
bpy = pytest.importorskip("bpy")


def load_extension(name="bl_ext_test.volfmaps"):
    parent = types.ModuleType("bl_ext_test")
    parent.__path__ = []
    sys.modules.setdefault("bl_ext_test", parent)
    spec = importlib.util.spec_from_file_location(
        name, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)]
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_register_unregister_and_core_inside_blender():
    ext = load_extension()
    ext.register()
    try:
        status = ext.volfmaps_addon.core_status()
        assert status["core"] == "0.1.0" and status["pytetwild"] != "unknown"
        # the bundled core is the extension's own package, reached by relative import
        assert sys.modules["bl_ext_test.volfmaps.core"].__file__.startswith(str(ROOT))
    finally:
        ext.unregister()


def test_manifest_is_valid_toml_with_the_public_id():
    try:
        import tomllib
    except ImportError:  # Python < 3.11
        pytest.skip("tomllib needs Python 3.11")
    data = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    assert data["id"] == "volfmaps" and data["type"] == "add-on"
    assert not data["tagline"].endswith((".", "!", "?"))
