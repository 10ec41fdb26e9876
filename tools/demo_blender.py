"""The built-in example (``make demo``): the whole add-on workflow headless, on Blender primitives.

Builds a subdivided, voxel-remeshed Suzanne and a twisted + bent copy of it (same connectivity, so
the true correspondence is known), pairs five landmark vertex groups, then runs
``volfmaps.match``, ``transfer_volume``, ``show_correspondence``, ``transfer_attributes`` and
``retopologize`` and writes out/demo.blend, out/report.json and out/demo.png (Cycles, CPU). Then the rig
scene (``tools/demo_rig.py``): a rig and its weights retargeted between two characters of different
proportions, one pose on both -> out/rig_demo.blend, out/rig_report.json, out/rig_demo.png.

Run with a Python that has the bpy wheel: ``python tools/demo_blender.py [--out DIR] [--samples N]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from extension_loader import ROOT, load_extension  # sets BLENDER_USER_RESOURCES before bpy loads

# isort: split
import bpy
import demo_rig


def apply_all_modifiers(obj) -> None:
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj],
                                   selected_editable_objects=[obj]):
        for mod in list(obj.modifiers):
            bpy.ops.object.modifier_apply(modifier=mod.name)


def build_shapes():
    bpy.ops.mesh.primitive_monkey_add(size=2.0)
    source = bpy.context.active_object
    source.name = "Suzanne"
    source.modifiers.new("subdivide", "SUBSURF").levels = 1
    remesh = source.modifiers.new("remesh", "REMESH")
    remesh.mode = "VOXEL"
    remesh.voxel_size = 0.06
    apply_all_modifiers(source)
    target = source.copy()
    target.data = source.data.copy()
    target.name = "Suzanne_bent"
    bpy.context.scene.collection.objects.link(target)
    twist = target.modifiers.new("twist", "SIMPLE_DEFORM")
    twist.deform_method, twist.angle, twist.deform_axis = "TWIST", np.radians(60), "Z"
    bend = target.modifiers.new("bend", "SIMPLE_DEFORM")
    bend.deform_method, bend.angle, bend.deform_axis = "BEND", np.radians(70), "X"
    apply_all_modifiers(target)
    target.location = (3.0, 0.0, 0.0)
    return source, target


def add_landmarks(source, target, ext, n: int = 5) -> None:
    fps = sys.modules[f"{ext.__name__}.core.pointmap"].farthest_point_sampling
    co = np.zeros(len(source.data.vertices) * 3, dtype=np.float32)
    source.data.vertices.foreach_get("co", co)
    for i, v in enumerate(fps(co.reshape(-1, 3).astype(float), n)):
        for obj in (source, target):
            obj.vertex_groups.new(name=f"landmark_{i}").add([int(v)], 1.0, "REPLACE")


def paint_source(source) -> None:
    """A colour attribute on the source (stripes along z) for transfer_attributes to carry over."""
    co = np.zeros(len(source.data.vertices) * 3, dtype=np.float32)
    source.data.vertices.foreach_get("co", co)
    z = co.reshape(-1, 3)[:, 2]
    stripes = (np.sin(6 * z) > 0).astype(np.float32)
    rgba = np.column_stack([stripes, 0.2 * np.ones_like(z), 1 - stripes, np.ones_like(z)])
    attr = source.data.color_attributes.new("stripes", "FLOAT_COLOR", "POINT")
    attr.data.foreach_set("color", rgba.astype(np.float32).ravel())


def _use_nodes(block) -> None:
    """Give a material or world its node tree: Blender 5 always has one (``use_nodes`` is deprecated there)."""
    if bpy.app.version < (5, 0, 0):
        block.use_nodes = True


def colour_material(name: str, attribute: str):
    mat = bpy.data.materials.new(name)
    _use_nodes(mat)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes.get("Principled BSDF")
    attr = nodes.new("ShaderNodeAttribute")
    attr.attribute_name = attribute
    links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def render(path: Path, samples: int, objects: list, centre=(4.5, 0.3), ortho_scale: float = 12.5,
           resolution=(1280, 420)) -> None:
    """Cycles (CPU) picture of ``objects`` through an orthographic front camera at ``centre`` (x, z)."""
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.film_transparent = False
    world = bpy.data.worlds.new("demo")
    _use_nodes(world)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 1.2
    scene.world = world
    cam_data = bpy.data.cameras.new("camera")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = ortho_scale
    cam = bpy.data.objects.new("camera", cam_data)
    cam.location = (centre[0], -12.0, centre[1])
    cam.rotation_euler = (np.radians(90), 0.0, 0.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.rotation_euler = (np.radians(50), np.radians(10), np.radians(30))
    scene.collection.objects.link(sun)
    visible = set(objects) | {cam, sun}
    for obj in scene.objects:
        obj.hide_render = obj not in visible
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


def retarget_rig(out: Path, samples: int) -> None:
    """The second scene: a rig and its weights carried from one character to another, one pose on both."""
    start = time.perf_counter()
    bpy.ops.wm.read_homefile(use_empty=True)
    report, objects = demo_rig.run()
    for obj in objects:
        obj.data.materials.append(colour_material(f"{obj.name}_weights", "bone_weights"))
    report["total_seconds"] = round(time.perf_counter() - start, 1)
    bpy.ops.wm.save_as_mainfile(filepath=str((out / "rig_demo.blend").resolve()))
    (out / "rig_report.json").write_text(json.dumps(report, indent=2, default=float))
    render(out / "rig_demo.png", samples, objects, centre=(1.3, 1.4), ortho_scale=5.2, resolution=(1000, 800))
    print(json.dumps(report, indent=2))
    print(f"wrote {out / 'rig_demo.blend'}, {out / 'rig_report.json'}, {out / 'rig_demo.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default=str(ROOT / "out"))
    parser.add_argument("--samples", type=int, default=16)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    ext = load_extension("bl_ext_demo", register=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    source, target = build_shapes()
    add_landmarks(source, target, ext)
    paint_source(source)
    s = bpy.context.scene.volfmaps
    s.source, s.target = source, target
    s.correspondence = "landmarks"
    s.preset = "balanced"
    timings = {}
    for op in ("match", "transfer_volume", "show_correspondence", "transfer_attributes", "retopologize"):
        t = time.perf_counter()
        result = getattr(bpy.ops.volfmaps, op)()
        timings[op] = round(time.perf_counter() - t, 2)
        assert result == {"FINISHED"}, (op, result)
    report = s.report_dict()
    # the true correspondence is the identity (same connectivity): how far off is the match?
    state = sys.modules[f"{ext.__name__}.volfmaps_addon.state"]
    stored = state.MATCHES[(source.name, target.name)].result
    co = np.zeros(len(source.data.vertices) * 3, dtype=np.float32)
    source.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    err = np.linalg.norm(co[stored.surface_map] - co, axis=1)
    report.update(
        operator_seconds=timings,
        source_vertices=len(source.data.vertices),
        mean_error_vs_truth=float(err.mean()),
        mean_error_relative_to_size=float(err.mean() / np.linalg.norm(np.ptp(co, axis=0))),
        total_seconds=round(time.perf_counter() - start, 1),
    )
    # the picture: source, target (correspondence colours), transferred volume, wrapped stripes
    points = bpy.data.objects[f"{source.name}_in_{target.name}_points"]
    points.location = (3.0, 0.0, 0.0)  # world positions already inside the target: shift beside it
    points.data.materials.append(colour_material("points", "volfmaps_volume_ratio"))
    for obj in (source, target):
        obj.data.materials.clear()
        obj.data.materials.append(colour_material(f"{obj.name}_colours", "volfmaps_correspondence"))
    wrapped = bpy.data.objects[f"{source.name}_wrapped_to_{target.name}"]
    wrapped.location = (6.0, 0.0, 0.0)
    wrapped.data.materials.clear()
    wrapped.data.materials.append(colour_material("wrapped", "stripes"))
    bpy.ops.wm.save_as_mainfile(filepath=str((out / "demo.blend").resolve()))
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    render(out / "demo.png", args.samples, [source, target, points, wrapped])
    print(json.dumps({k: report[k] for k in ("mean_error_relative_to_size", "operator_seconds",
                                             "total_seconds")}, indent=2))
    print(f"wrote {out / 'demo.blend'}, {out / 'report.json'}, {out / 'demo.png'}")
    retarget_rig(out, args.samples)
    ext.unregister()


if __name__ == "__main__":
    main()
