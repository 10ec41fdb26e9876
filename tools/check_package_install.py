"""Install a built extension zip into a bpy that has NO scipy/pytetwild, enable it, run a match.

Proves the bundled wheels work: run it with the Python of a venv that has only the bpy wheel
(``make test-package`` makes one). Exits non-zero with a message on any failure.

    python tools/check_package_install.py dist/volfmaps-0.1.0-blender5.1-linux_x64.zip
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="volfmaps_pkg_")


def main() -> int:
    zip_path = Path(sys.argv[1]).resolve()
    for name in ("scipy", "pytetwild", "threadpoolctl", "lap"):
        try:
            __import__(name)
        except ImportError:
            continue
        print(f"FAIL: {name} is importable before the install: use a venv with bpy only")
        return 2
    import bpy  # noqa: I001  (bpy first: it puts addon_utils on sys.path)
    import addon_utils

    bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo="user_default",
                                             enable_on_install=True)
    module = "bl_ext.user_default.volfmaps"
    loaded, enabled = addon_utils.check(module)
    if not (loaded and enabled):
        print(f"FAIL: {module} not enabled after install (loaded={loaded}, enabled={enabled})")
        return 1
    import scipy

    print(f"scipy {scipy.__version__} from {scipy.__file__}")
    if ".local" not in scipy.__file__ and "extensions" not in scipy.__file__:
        print("FAIL: scipy did not come from the extension's bundled wheels")
        return 1
    bpy.ops.wm.read_homefile(use_empty=True)
    for name, loc in (("A", (0, 0, 0)), ("B", (3, 0, 0))):
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, location=loc)
        bpy.context.active_object.name = name
    s = bpy.context.scene.volfmaps
    s.source, s.target = bpy.data.objects["A"], bpy.data.objects["B"]
    s.correspondence, s.preset, s.n_eigen, s.k_final = "identity", "draft", 40, 30
    result = bpy.ops.volfmaps.match()
    if result != {"FINISHED"}:
        print(f"FAIL: volfmaps.match returned {result}")
        return 1
    print("OK: installed, enabled, matched:", s.last_report[:200])

    # the bundled fast-simplification through a proxy match, then a rig carried onto the target
    s.working_vertices = 100  # below the 162 vertices of the spheres: both are decimated
    arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    first = arm.data.edit_bones.new("upper")
    first.head, first.tail = (-0.6, 0.0, 0.0), (0.0, 0.0, 0.0)
    second = arm.data.edit_bones.new("lower")
    second.head, second.tail, second.parent, second.use_connect = (0.0, 0.0, 0.0), (0.6, 0.0, 0.0), first, True
    bpy.ops.object.mode_set(mode="OBJECT")
    for obj in bpy.context.scene.objects:
        obj.select_set(obj.name in ("A", "Rig"))
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    result = bpy.ops.volfmaps.transfer_rig()
    rig = bpy.data.objects.get("Rig_on_B")
    if result != {"FINISHED"} or rig is None or [b.name for b in rig.data.bones] != ["upper", "lower"]:
        print(f"FAIL: volfmaps.transfer_rig returned {result}")
        return 1
    import fast_simplification

    if ".local" not in fast_simplification.__file__ and "extensions" not in fast_simplification.__file__:
        print("FAIL: fast_simplification did not come from the extension's bundled wheels")
        return 1
    import lap
    from bl_ext.user_default.volfmaps.core import bijective

    if ("extensions" not in lap.__file__ and ".local" not in lap.__file__) or bijective._lapjvh is None:
        print(f"FAIL: the bundled lapx is not what the one-to-one rounds solve with ({lap.__file__})")
        return 1
    report = json.loads(s.last_report)
    if "decimate" not in report["timings"] or \
            report["sizes"]["source_surface_vertices"] != len(bpy.data.objects["A"].data.vertices):
        print(f"FAIL: the proxy match did not lift its map to the input: {report['sizes']}")
        return 1
    print("OK: proxy match and rig transfer from the zip:", report.get("sizes"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
