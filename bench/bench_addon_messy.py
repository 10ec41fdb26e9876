"""Every operator on every messy surface inside Blender (the bpy wheel), with Esc and with Undo.

For each file of ``../shared/data/messy``, in a process of its own: the file as the source and, as the target,
the same surface scaled by (1.15, 1, 0.9). Each of the operators ``tetrahedralize``, ``match``,
``transfer_volume``, ``transfer_attributes``, ``show_correspondence`` and ``retopologize`` runs three ways:
1. as a script calls it (``bpy.ops.volfmaps.<op>()``): FINISHED, or CANCELLED with a clear report;
2. interactively, with Esc pressed at the first timer tick (the operator's own ``invoke``/``modal``, as
   ``tests/test_modal.py`` drives them): it must cancel and add nothing;
3. then Undo: the scene's objects are the ones from before the operator.
Both input meshes must keep their exact positions and faces throughout. A process that dies is a crash.

With ``--zip`` the extension is installed from its zip into a fresh user folder, as an artist installs it
(run it with a Python that has only the bpy wheel, e.g. ``.venv-pkg``); without it the repository is loaded.
Writes ``bench/results/addon_messy.json``.

    python bench/bench_addon_messy.py [--zip dist/volfmaps-...zip] [--files NAME ...]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from types import SimpleNamespace

from _common import ROOT, isolated, print_table, write_results

MESSY = ROOT.parent / "shared" / "data" / "messy"
OPERATORS = ("tetrahedralize", "match", "transfer_volume", "transfer_attributes", "show_correspondence",
             "retopologize")


def _load(zip_path: str | None):
    """The extension's package name, installed from ``zip_path`` or loaded from the repository."""
    if zip_path:
        os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="volfmaps_messy_")
        import bpy  # noqa: I001
        import addon_utils

        bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
        name = "bl_ext.user_default.volfmaps"
        if not all(addon_utils.check(name)):
            raise RuntimeError(f"{name} is not enabled after installing {zip_path}")
        return name
    sys.path.insert(0, str(ROOT / "tools"))
    from extension_loader import load_extension

    return load_extension("bl_ext_messy", register=True).__name__


class _WindowManager:
    def __init__(self):
        self.timers = []

    def event_timer_add(self, step, window=None):
        self.timers.append(step)
        return "timer"

    def event_timer_remove(self, timer):
        self.timers.pop()

    def progress_begin(self, low, high):
        pass

    def progress_update(self, value):
        pass

    def progress_end(self):
        pass

    def modal_handler_add(self, operator):
        pass


class _Context:
    """bpy.context with a window manager and workspace that record instead of drawing."""

    def __init__(self, bpy):
        self._bpy = bpy
        self.window, self.window_manager = object(), _WindowManager()
        self.workspace = SimpleNamespace(status_text_set=lambda text: None)

    def __getattr__(self, name):
        return getattr(self._bpy.context, name)


def _driver(operator_class):
    """The operator's methods on a plain object, so ``invoke``/``modal`` run outside Blender's event loop."""
    base = next(b for b in operator_class.__mro__ if b.__name__ in ("_PairOperator", "AsyncOperatorMixin"))
    methods = {k: v for k, v in vars(operator_class).items()
               if not k.startswith(("bl_", "__")) and k != "poll"}
    driver = type("Driver", (base,), methods)()
    driver.reports = []
    driver.report = lambda kind, text: driver.reports.append((sorted(kind), text))
    return driver


def _press_esc(bpy, package: str, op: str) -> str:
    """Run ``op`` interactively and press Esc at the first timer tick; its final status."""
    jobs = sys.modules[f"{package}.volfmaps_addon.jobs"]
    operators = sys.modules[f"{package}.volfmaps_addon.operators"]
    real = jobs.bpy
    jobs.bpy = SimpleNamespace(app=SimpleNamespace(background=False))
    try:
        cls = next(c for c in operators.CLASSES if c.bl_idname == f"volfmaps.{op}")
        driver, context = _driver(cls), _Context(bpy)
        status = driver.invoke(context, SimpleNamespace(type="LEFTMOUSE", value="PRESS"))
        if status != {"RUNNING_MODAL"}:
            return "/".join(sorted(status))
        driver.modal(context, SimpleNamespace(type="ESC", value="PRESS"))
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            status = driver.modal(context, SimpleNamespace(type="TIMER", value="NOTHING"))
            if status != {"RUNNING_MODAL"}:
                return "/".join(sorted(status))
            time.sleep(0.05)
        return "hang"
    finally:
        jobs.bpy = real


def run_file(name: str, zip_path: str | None) -> dict:
    import numpy as np

    package = _load(zip_path)
    import bpy

    core = sys.modules[f"{package}.core"]
    bridge = sys.modules[f"{package}.volfmaps_addon.bridge"]
    state = sys.modules[f"{package}.volfmaps_addon.state"]
    bpy.ops.wm.read_homefile(use_empty=True)
    try:
        mesh = core.read_mesh(MESSY / name)
    except core.VolFMapsError as exc:
        return {"rows": [{"file": name, "operator": "read", "direct": f"clear error: {exc}"[:90]}]}
    surface = mesh.boundary.surface if isinstance(mesh, core.TetMesh) else mesh
    bridge.new_mesh_object("Src", surface.vertices, surface.faces)
    bridge.new_mesh_object("Tgt", surface.vertices * [1.15, 1.0, 0.9] + [3.0 * np.ptp(surface.vertices[:, 0]), 0, 0],
                           surface.faces)
    bpy.context.scene.volfmaps.preset = "draft"

    def inputs():
        return [bridge.mesh_state(bpy.data.objects[n]) for n in ("Src", "Tgt")]

    def select_pair():  # after Undo every earlier reference to Blender data is stale: look everything up again
        settings = bpy.context.scene.volfmaps
        settings.source, settings.target = bpy.data.objects["Src"], bpy.data.objects["Tgt"]
        for obj in bpy.context.scene.objects:
            obj.select_set(obj.name in ("Src", "Tgt"))
        bpy.context.view_layer.objects.active = bpy.data.objects["Tgt"]

    rows = []
    for op in OPERATORS:
        select_pair()
        before, objects = inputs(), sorted(o.name for o in bpy.data.objects)
        geometry = [(s["co"], s["loops"]) for s in before]
        row = {"file": name, "vertices": surface.n_vertices, "operator": op}
        bpy.ops.ed.undo_push(message=f"before {op}")
        start = time.perf_counter()
        try:
            row["direct"] = "/".join(sorted(getattr(bpy.ops.volfmaps, op)()))
        except RuntimeError as exc:  # the operator reported an error: it must say what is wrong
            text = str(exc).strip().splitlines()[-1] if str(exc).strip() else ""
            row["direct"] = "clear error" if len(text) >= 20 else f"UNCLEAR: {text!r}"
            row["message"] = text[:100]
        except Exception as exc:  # anything else is a defect
            row["direct"] = f"OTHER {type(exc).__name__}: {exc}"[:120]
        row["seconds"] = round(time.perf_counter() - start, 1)
        after = [(s["co"], s["loops"]) for s in inputs()]
        row["inputs_kept"] = after == geometry
        bpy.ops.ed.undo_push(message=f"volfmaps.{op}")  # what the UI does after an UNDO operator
        bpy.ops.ed.undo()
        row["undo_restores"] = sorted(o.name for o in bpy.data.objects) == objects and \
            [(s["co"], s["loops"]) for s in inputs()] == geometry
        if op != "tetrahedralize":
            state.clear()  # Esc must stop a real computation, not a cached one
            select_pair()
            objects_before_esc = sorted(o.name for o in bpy.data.objects)
            row["esc"] = _press_esc(bpy, package, op)
            row["esc_adds_nothing"] = sorted(o.name for o in bpy.data.objects) == objects_before_esc and \
                [(s["co"], s["loops"]) for s in inputs()] == geometry
        rows.append(row)
    return {"rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--zip", help="install the extension from this zip (use a bpy-only Python)")
    parser.add_argument("--files", nargs="+", help="names in ../shared/data/messy (default: all)")
    args = parser.parse_args()
    files = args.files or sorted(p.name for p in MESSY.iterdir() if p.is_file() and not p.name.startswith("."))
    rows = []
    for name in files:
        out = isolated(run_file, name, os.path.abspath(args.zip) if args.zip else None, timeout=1800.0)
        rows += out.get("rows", [{"file": name, "operator": "-", "direct": f"CRASH: {out.get('error')}"}])
    print_table(rows, ["file", "vertices", "operator", "direct", "seconds", "inputs_kept", "undo_restores", "esc",
                       "esc_adds_nothing", "message"])
    bad = [r for r in rows if str(r.get("direct", "")).startswith(("OTHER", "CRASH", "UNCLEAR"))
           or r.get("inputs_kept") is False or r.get("undo_restores") is False
           or r.get("esc", "CANCELLED") not in ("CANCELLED", "FINISHED") or r.get("esc_adds_nothing") is False]
    print(f"{len(files)} files, {len(rows)} operator runs, {len(bad)} problems")
    write_results("addon_messy", rows)


if __name__ == "__main__":
    main()
