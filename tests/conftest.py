"""Shared test helpers: the repository root on sys.path and the shared data folder."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VOLFMAPS_DATA", ROOT.parent / "shared" / "data"))
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def data_file(relative: str) -> Path:
    """Path of a file in ../shared/data; skips the test with a clear reason when it is absent."""
    path = DATA / relative
    if not path.is_file():
        pytest.skip(f"shared data file {relative} not found under {DATA} (set VOLFMAPS_DATA)")
    return path


@pytest.fixture(scope="session")
def cactus():
    from core import read_mesh

    return read_mesh(data_file("volumetric/cactus/cactusA.mesh")), read_mesh(
        data_file("volumetric/cactus/cactusB.mesh")
    )


@pytest.fixture(scope="module")
def ext():
    """The extension loaded into the bpy wheel as Blender loads it, registered for one test module."""
    from blender_helpers import load_extension

    module = load_extension()
    module.register()
    yield module
    module.unregister()
