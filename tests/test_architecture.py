"""The core stays pure: no bpy, no test-only libraries at import time."""

import ast

from conftest import ROOT

FORBIDDEN = {"bpy", "bmesh", "mathutils", "igl", "lapy", "pytest", "hypothesis"}


def imported_modules(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0]


def test_core_imports_no_blender_and_no_test_only_packages():
    for path in (ROOT / "core").glob("*.py"):
        bad = set(imported_modules(path)) & FORBIDDEN
        assert not bad, f"{path.name} imports {bad}"


def test_extension_uses_relative_imports_of_its_own_packages():
    for path in [ROOT / "__init__.py", *(ROOT / "volfmaps_addon").glob("*.py")]:
        mods = set(imported_modules(path))
        assert not mods & {"core", "volfmaps_addon"}, f"{path.name} must import the bundled code relatively"
