"""Loading the extension into the bpy wheel the way Blender does (see tools/extension_loader.py)."""

from __future__ import annotations

import sys

from conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from extension_loader import load_extension as _load  # noqa: E402


def load_extension():
    """The repository as the package ``bl_ext_test.volfmaps`` (imported once)."""
    return _load("bl_ext_test")

