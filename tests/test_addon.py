"""The extension inside Blender (the bpy wheel): registration, operators, data written, undo, errors."""

import dataclasses
import json

import numpy as np
import pytest
from conftest import ROOT, data_file

bpy = pytest.importorskip("bpy")


@pytest.fixture()
def scene(ext):
    """A fresh empty scene per test; the add-on's session caches cleared."""
    bpy.ops.wm.read_homefile(use_empty=True)
    sys_state = __import__(f"{ext.__name__}.volfmaps_addon.state", fromlist=["clear"])
    sys_state.clear()
    return bpy.context.scene


def add_sphere(name, location=(0, 0, 0), scale=(1, 1, 1), subdivisions=3):
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=subdivisions, location=location, scale=scale)
    obj = bpy.context.active_object
    obj.name = name
    return obj


def pair(scene, deform=True):
    src = add_sphere("Src")
    tgt = add_sphere("Tgt", location=(3, 0, 0), scale=(1.3, 1.0, 0.8) if deform else (1, 1, 1))
    bpy.context.view_layer.update()
    s = scene.volfmaps
    s.source, s.target = src, tgt
    s.correspondence = "identity"
    s.preset = "draft"
    s.n_eigen, s.k_final = 40, 30
    return src, tgt


def test_register_unregister_and_core_inside_blender(ext):
    status = ext.volfmaps_addon.core_status()
    assert status["core"] == "0.1.0" and status["pytetwild"] != "unknown"
    import sys

    assert sys.modules[f"{ext.__name__}.core"].__file__.startswith(str(ROOT))
    assert hasattr(bpy.types.Scene, "volfmaps")
    for op in ("tetrahedralize", "match", "transfer_volume", "transfer_attributes",
               "show_correspondence", "retopologize", "transfer_objects", "transfer_rig", "place_landmarks",
               "clear_landmarks"):
        assert hasattr(bpy.ops.volfmaps, op)
    # the research options live in a subpanel, closed by default
    advanced = bpy.types.VIEW3D_PT_volfmaps_advanced
    assert advanced.bl_parent_id == "VIEW3D_PT_volfmaps" and "DEFAULT_CLOSED" in advanced.bl_options


def test_manifest_is_valid_toml_with_the_public_id():
    import tomllib

    data = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    assert data["id"] == "volfmaps" and data["type"] == "add-on"
    assert not data["tagline"].endswith((".", "!", "?"))


def test_tetrahedralize_writes_a_tet_object_and_points_and_keeps_the_input(scene, ext):
    src = add_sphere("Ball")
    bridge = __import__(f"{ext.__name__}.volfmaps_addon.bridge", fromlist=["x"])
    before = bridge.mesh_state(src)
    scene.volfmaps.preset = "draft"
    assert bpy.ops.volfmaps.tetrahedralize() == {"FINISHED"}
    tets_obj = bpy.data.objects["Ball_tets"]
    tets = bridge.object_to_tetmesh(tets_obj)
    assert (tets.signed_volumes > 0).all() and tets.volume == pytest.approx(4 / 3 * np.pi, rel=0.05)
    assert len(tets_obj.data.polygons) == 4 * tets.n_tets
    assert tets_obj.data.attributes["volfmaps_tet"].domain == "FACE"
    # the view modifier shows the boundary; the cut-away shows the tets on one side of a plane
    def shown_faces():
        bpy.context.view_layer.update()
        ev = tets_obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        return len(ev.data.polygons)

    assert shown_faces() == len(tets.boundary.faces)
    bridge.set_tet_view(tets_obj, cut_away=True, cut_x=0.0)
    cut = shown_faces()
    assert 0.3 * len(tets_obj.data.polygons) < cut < 0.7 * len(tets_obj.data.polygons)
    points = bpy.data.objects["Ball_interior"]
    assert points.type == "POINTCLOUD" and len(points.data.points) == tets.n_vertices - len(
        tets.boundary.vertex_ids)
    assert bridge.mesh_state(src) == before
    report = json.loads(scene.volfmaps.last_report)
    assert report["tetrahedralize"]["Ball"]["tets"] == tets.n_tets


def test_edge_length_refines_the_tets_and_match_reuses_them(scene, ext):
    src, tgt = pair(scene)
    counts = {}

    def tetrahedralize_at(fac: float) -> None:
        scene.volfmaps.edge_length = fac
        for o in scene.objects:
            o.select_set(o is src)
        bpy.context.view_layer.objects.active = src
        assert bpy.ops.volfmaps.tetrahedralize(interior_points=False) == {"FINISHED"}
        counts[fac] = json.loads(scene.volfmaps.last_report)["tetrahedralize"]["Src"]["tet_vertices"]

    for fac in (0.0, 0.025):
        tetrahedralize_at(fac)
    # the draft preset's edge length is 0.05. fTetWild may end its passes early (its issue #72): one CI run gave
    # 593 tet vertices against 426 for draft, a later local run 596, 509 and 506 at 0.025, 0.024 and 0.023 (the
    # early stops come in runs), so up to four more edge lengths, each a new cache entry; each must still refine
    while counts[fac] <= 2 * counts[0.0] and fac > 0.0215:
        fac = round(fac - 0.001, 4)
        tetrahedralize_at(fac)
    finer = [n for f, n in counts.items() if f > 0.0]
    assert min(finer) > 1.15 * counts[0.0], counts
    assert scene.volfmaps.match_options().edge_length_fac == pytest.approx(fac)
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    assert "tetrahedralize" in json.loads(scene.volfmaps.last_report)["cache_hits"]
    if counts[fac] <= 2 * counts[0.0]:
        pytest.xfail(f"fTetWild ended its passes early at every edge length tried: {counts}")


def test_match_is_cached_and_leaves_geometry_unchanged(scene, ext):
    src, tgt = pair(scene)
    bridge = __import__(f"{ext.__name__}.volfmaps_addon.bridge", fromlist=["x"])
    states = bridge.mesh_state(src), bridge.mesh_state(tgt)
    n_objects = len(bpy.data.objects)
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    first = json.loads(scene.volfmaps.last_report)
    assert first["reused"] is False
    assert first["surface_orientation_reversed"] < 0.05  # identity correspondence: nothing mirrored
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    assert json.loads(scene.volfmaps.last_report)["reused"] is True
    assert bridge.mesh_state(src) == states[0]
    # the target keeps its geometry and gains only the confidence colours and score (issue 12: seen after Match)
    after = bridge.mesh_state(tgt)
    assert {k: after[k] for k in ("co", "loops", "matrix")} == {k: states[1][k] for k in ("co", "loops", "matrix")}
    assert sorted(set(after["attributes"]) - set(states[1]["attributes"])) == [
        ("volfmaps_confidence", "POINT", "FLOAT"), ("volfmaps_confidence_colors", "POINT", "FLOAT_COLOR")]
    assert tgt.data.color_attributes.active_color.name == "volfmaps_confidence_colors"
    conf = np.zeros(len(tgt.data.vertices) * 4, dtype=np.float32)
    tgt.data.color_attributes["volfmaps_confidence_colors"].data.foreach_get("color", conf)
    assert (conf.reshape(-1, 4)[:, 1] > conf.reshape(-1, 4)[:, 0]).mean() > 0.9  # identity: trusted, green
    assert len(bpy.data.objects) == n_objects
    # an edited mesh is matched again, with the unchanged shape's bases from the core cache
    tgt.data.vertices[0].co.x += 0.01
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    third = json.loads(scene.volfmaps.last_report)
    assert third["reused"] is False and "eigenbasis" in third["cache_hits"]


def test_kept_tet_meshes_make_a_new_session_repeat_the_match(scene, ext, tmp_path):
    """With a cache folder, a new session (caches cleared) reuses the tets and gets the same map."""
    state = __import__(f"{ext.__name__}.volfmaps_addon.state", fromlist=["clear"])
    src, tgt = pair(scene)
    scene.volfmaps.cache_directory = str(tmp_path / "kept")
    scene.volfmaps.k_init = 10
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    first = state.MATCHES[("Src", "Tgt")].result
    assert first.diagnostics["sizes"]["k_init"] == 30  # identity: the exact map at the final size
    state.clear()  # what a restart of Blender forgets
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    again = json.loads(scene.volfmaps.last_report)
    assert again["reused"] is False and set(again["cache_hits"]) == {"tetrahedralize", "eigenbasis"}
    second = state.MATCHES[("Src", "Tgt")].result
    assert np.array_equal(first.surface_map, second.surface_map)
    assert np.array_equal(first.source_tets.tets, second.source_tets.tets)


def test_transfer_volume_writes_point_cloud_and_tet_objects(scene, ext):
    src, tgt = pair(scene)
    assert bpy.ops.volfmaps.transfer_volume() == {"FINISHED"}
    pts = bpy.data.objects["Src_in_Tgt_points"]
    assert pts.type == "POINTCLOUD"
    names = {a.name for a in pts.data.attributes}
    assert {"volfmaps_source_vertex", "volfmaps_volume_ratio", "volfmaps_flipped"} <= names
    n = len(pts.data.points)
    sid = np.zeros(n, dtype=np.int32)
    pts.data.attributes["volfmaps_source_vertex"].data.foreach_get("value", sid)
    assert np.array_equal(sid, np.arange(n))
    pos = np.zeros(n * 3, dtype=np.float32)
    pts.data.attributes["position"].data.foreach_get("vector", pos)
    centre = pos.reshape(-1, 3).mean(axis=0)
    assert np.allclose(centre, [3, 0, 0], atol=0.1)  # placed inside the target
    flipped = np.zeros(n, dtype=bool)
    pts.data.attributes["volfmaps_flipped"].data.foreach_get("value", flipped)
    assert not flipped.any()  # untangled: no inverted tet
    assert "Src_in_Tgt_tets" in bpy.data.objects
    assert json.loads(scene.volfmaps.last_report)["flipped_tets"] == 0
    # the paper's volumetric map and Alg. 1 / Alg. 2, raw
    scene.volfmaps.space, scene.volfmaps.untangle = "volume", False
    assert bpy.ops.volfmaps.transfer_volume() == {"FINISHED"}
    assert scene.volfmaps.match_options().space == "volume"


def test_transfer_objects_carries_selected_pieces_into_the_target(scene, ext):
    src, tgt = pair(scene)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.2, location=(0.3, 0.0, 0.2))  # an "eye" inside the source
    eye = bpy.context.active_object
    eye.name = "Eye"
    bpy.ops.object.empty_add(location=(0.0, 0.0, -0.3))  # a "joint"
    joint = bpy.context.active_object
    joint.name = "Joint"
    before = np.array(eye.matrix_world), len(eye.data.vertices)
    for o in scene.objects:
        o.select_set(o in (eye, joint))
    assert bpy.ops.volfmaps.transfer_objects() == {"FINISHED"}
    moved_eye = bpy.data.objects["Eye_in_Tgt"]
    co = np.zeros(len(moved_eye.data.vertices) * 3, dtype=np.float32)
    moved_eye.data.vertices.foreach_get("co", co)
    centre = co.reshape(-1, 3).mean(axis=0)
    # the target is the source scaled by (1.3, 1, 0.8) and moved to x = 3: so is a point inside it
    assert np.allclose(centre, [3 + 0.3 * 1.3, 0.0, 0.2 * 0.8], atol=0.06)
    moved_joint = bpy.data.objects["Joint_in_Tgt"]
    assert np.allclose(np.array(moved_joint.matrix_world.translation), [3.0, 0.0, -0.3 * 0.8], atol=0.06)
    assert np.array_equal(np.array(eye.matrix_world), before[0]) and len(eye.data.vertices) == before[1]
    for o in scene.objects:
        o.select_set(False)
    assert not bpy.ops.volfmaps.transfer_objects.poll()


def _rig(mesh_obj, ends, name="Rig"):
    """An armature whose bone j runs from ends[j] to ends[j + 1] (a chain), parented to ``mesh_obj`` with
    automatic (bone heat) weights."""
    arm = bpy.data.objects.new(name, bpy.data.armatures.new(name))
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    previous = None
    for j in range(len(ends) - 1):
        eb = arm.data.edit_bones.new(f"bone_{j}")
        eb.head, eb.tail = ends[j].tolist(), ends[j + 1].tolist()
        eb.roll = 0.3 * j
        if previous is not None:
            eb.parent, eb.use_connect = previous, True
        previous = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    for o in bpy.context.scene.objects:
        o.select_set(o in (mesh_obj, arm))
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    return arm


def _rig_state(arm):
    return [(b.name, tuple(b.head_local), tuple(b.tail_local), b.parent.name if b.parent else None)
            for b in arm.data.bones]


def _bone_ends(arm):
    world = np.array(arm.matrix_world)
    pts = np.array([[*b.head_local, 1] for b in arm.data.bones] + [[*b.tail_local, 1] for b in arm.data.bones])
    return (pts @ world.T)[:, :3]


def test_transfer_rig_on_a_bent_copy(scene, ext):
    """Identity correspondence: the target is the source scaled; the bones land where the scaled bones are,
    rolls and hierarchy kept, weights normalised, the source rig untouched, and Undo-safe inputs."""
    src, tgt = pair(scene)
    ends = np.array([[-0.7, 0.0, 0.0], [0.0, 0.0, 0.05], [0.7, 0.0, 0.0]])
    arm = _rig(src, ends)
    before = _rig_state(arm)
    scene.volfmaps.source, scene.volfmaps.target = src, tgt
    assert bpy.ops.volfmaps.transfer_rig() == {"FINISHED"}
    rig = bpy.data.objects[f"Rig_on_{tgt.name}"]
    assert [b.name for b in rig.data.bones] == ["bone_0", "bone_1"]
    assert rig.data.bones["bone_1"].parent.name == "bone_0"
    truth = np.array([3.0, 0, 0]) + np.vstack([ends[:2], ends[1:]]) * [1.3, 1.0, 0.8]
    assert np.abs(_bone_ends(rig) - truth).max() < 0.08
    assert _rig_state(arm) == before
    mod = [m for m in tgt.modifiers if m.type == "ARMATURE"]
    assert len(mod) == 1 and mod[0].object == rig
    W = np.zeros((len(tgt.data.vertices), 2))
    for v in tgt.data.vertices:
        for g in v.groups:
            W[v.index, int(tgt.vertex_groups[g.group].name[-1])] = g.weight
    assert np.isclose(W.sum(axis=1), 1.0, atol=1e-4).mean() >= 0.99
    # without an armature on the source there is nothing to transfer
    scene.volfmaps.source = add_sphere("Plain", location=(-3, 0, 0))
    assert not bpy.ops.volfmaps.transfer_rig.poll()


def test_transfer_rig_on_faust(scene, ext):
    """Issue 12's check: FAUST 089 with an 8-bone limb rig (bone ends at midpoints of vertex pairs, so the
    truth is the midpoints of the same pairs on 090), automatic weights, 5 landmark pairs as groups."""
    from core import read_mesh
    from core.pointmap import farthest_point_sampling

    a, b = read_mesh(data_file("surface/faust/tr_reg_089.off")), read_mesh(data_file("surface/faust/tr_reg_090.off"))
    bridge = __import__(f"{ext.__name__}.volfmaps_addon.bridge", fromlist=["new_mesh_object"])
    src = bridge.new_mesh_object("FAUST_089", a.vertices, a.faces)
    tgt = bridge.new_mesh_object("FAUST_090", b.vertices, b.faces)
    lm = farthest_point_sampling(a.vertices, 5)
    for k, i in enumerate(lm):
        for obj in (src, tgt):
            obj.vertex_groups.new(name=f"landmark_{k}").add([int(i)], 1.0, "REPLACE")
    # bone ends inside the body: the midpoint of a vertex and the vertex where the inward ray from it leaves
    # the body again (the opposite side of that limb or of the torso), at heights from the head to the feet
    corners = a.vertices[a.faces]
    fn = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros_like(a.vertices)
    for c in range(3):
        np.add.at(normals, a.faces[:, c], fn)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    order = np.argsort(a.vertices[:, 1])
    picks = order[np.linspace(len(order) * 0.08, len(order) * 0.92, 9).astype(int)]
    partner = []
    for i in picks:
        rel = a.vertices - a.vertices[i]
        t = rel @ -normals[i]
        off = np.linalg.norm(rel + t[:, None] * normals[i], axis=1)
        ok = (t > 0.01) & (off < 0.015) & (normals @ normals[i] < -0.3)
        partner.append(np.flatnonzero(ok)[np.argmin(t[ok])])
    partner = np.array(partner)
    ends_src = 0.5 * (a.vertices[picks] + a.vertices[partner])
    ends_tgt = 0.5 * (b.vertices[picks] + b.vertices[partner])
    arm = _rig(src, ends_src, "Limb")
    before = _rig_state(arm)
    s = scene.volfmaps
    s.source, s.target, s.correspondence = src, tgt, "landmarks"
    assert bpy.ops.volfmaps.transfer_rig() == {"FINISHED"}
    rig = bpy.data.objects["Limb_on_FAUST_090"]
    assert [b.name for b in rig.data.bones] == [f"bone_{j}" for j in range(8)]
    got = _bone_ends(rig)
    truth = np.vstack([ends_tgt[:-1], ends_tgt[1:]])
    err = np.linalg.norm(got - truth, axis=1)
    print(f"FAUST rig: bone ends mean {err.mean():.4f} m, max {err.max():.4f} m")
    assert err.mean() <= 0.02 and err.max() <= 0.035  # measured: mean 0.012-0.014, max 0.026-0.029 (bar 0.03)
    W = np.zeros((len(tgt.data.vertices), 8))
    for v in tgt.data.vertices:
        for g in v.groups:
            name = tgt.vertex_groups[g.group].name
            if name.startswith("bone_"):
                W[v.index, int(name[5:])] = g.weight
    assert np.isclose(W.sum(axis=1), 1.0, atol=1e-4).mean() >= 0.99
    assert _rig_state(arm) == before


def test_transfer_attributes_colours_groups_and_uvs(scene, ext):
    src, tgt = pair(scene, deform=False)
    me = src.data
    n = len(me.vertices)
    co = np.zeros(n * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    height = co.reshape(-1, 3)[:, 2]
    me.attributes.new("height", "FLOAT", "POINT").data.foreach_set("value", height)
    me.attributes.new("part", "INT", "POINT").data.foreach_set("value", (height > 0).astype(np.int32))
    vg = src.vertex_groups.new(name="top")
    vg.add(np.flatnonzero(height > 0.5).tolist(), 1.0, "REPLACE")
    bridge = __import__(f"{ext.__name__}.volfmaps_addon.bridge", fromlist=["x"])
    before_src = bridge.mesh_state(src)
    assert bpy.ops.volfmaps.transfer_attributes() == {"FINISHED"}
    assert bridge.mesh_state(src) == before_src
    out = np.zeros(len(tgt.data.vertices), dtype=np.float32)
    tgt.data.attributes["volfmaps_height"].data.foreach_get("value", out)
    tco = np.zeros(len(tgt.data.vertices) * 3, dtype=np.float32)
    tgt.data.vertices.foreach_get("co", tco)
    assert np.abs(out - tco.reshape(-1, 3)[:, 2]).mean() < 0.05  # same shape: the same heights
    part = np.zeros(len(tgt.data.vertices), dtype=np.int32)
    tgt.data.attributes["volfmaps_part"].data.foreach_get("value", part)
    assert (part == (tco.reshape(-1, 3)[:, 2] > 0)).mean() > 0.95
    assert "volfmaps_top" in tgt.vertex_groups
    assert "volfmaps_UVMap" in tgt.data.attributes


def test_show_correspondence_and_retopologize(scene, ext):
    src, tgt = pair(scene, deform=False)
    assert bpy.ops.volfmaps.show_correspondence() == {"FINISHED"}
    for obj in (src, tgt):
        assert obj.data.color_attributes.active_color.name == "volfmaps_correspondence"
    src_rgb = np.zeros(len(src.data.vertices) * 4, dtype=np.float32)
    tgt_rgb = np.zeros(len(tgt.data.vertices) * 4, dtype=np.float32)
    src.data.color_attributes["volfmaps_correspondence"].data.foreach_get("color", src_rgb)
    tgt.data.color_attributes["volfmaps_correspondence"].data.foreach_get("color", tgt_rgb)
    assert np.abs(src_rgb - tgt_rgb).mean() < 0.05  # identical spheres: colours carried over
    # the confidence colours and the verdict: an exact identity map is green everywhere and called good
    conf = np.zeros(len(tgt.data.vertices) * 4, dtype=np.float32)
    tgt.data.color_attributes["volfmaps_confidence_colors"].data.foreach_get("color", conf)
    conf = conf.reshape(-1, 4)
    assert (conf[:, 1] > conf[:, 0]).mean() > 0.95 and (conf[:, 2] < 0.5).all()
    assert json.loads(scene.volfmaps.last_report)["verdict"].startswith("Good map")
    assert bpy.ops.volfmaps.retopologize() == {"FINISHED"}
    wrapped = bpy.data.objects["Src_wrapped_to_Tgt"]
    assert len(wrapped.data.vertices) == len(src.data.vertices)
    assert len(wrapped.data.polygons) == len(src.data.polygons)
    co = np.zeros(len(wrapped.data.vertices) * 3, dtype=np.float32)
    wrapped.data.vertices.foreach_get("co", co)
    assert np.allclose(co.reshape(-1, 3).mean(axis=0), [3, 0, 0], atol=0.05)
    defect = np.ones(len(wrapped.data.vertices), dtype=bool)
    wrapped.data.attributes["volfmaps_wrap_defect"].data.foreach_get("value", defect)
    assert not defect.any()  # identical spheres: nothing flipped or collapsed
    assert wrapped.data.attributes.active.name == "volfmaps_wrap_defect"
    assert wrapped["volfmaps_wrap_start"] == "map"  # the map leaves no defect: the volume is not needed
    # asked to start through the placed volume: identical spheres place the volume on itself, so the same wrap
    assert bpy.ops.volfmaps.retopologize(start="VOLUME") == {"FINISHED"}
    through = bpy.data.objects["Src_wrapped_to_Tgt.001"]
    assert through["volfmaps_wrap_start"] == "volume"
    co_volume = np.zeros(len(through.data.vertices) * 3, dtype=np.float32)
    through.data.vertices.foreach_get("co", co_volume)
    gap = np.linalg.norm(co_volume.reshape(-1, 3) - co.reshape(-1, 3), axis=1)
    assert gap.max() < 1e-4, gap.max()  # measured 1e-15 on average


def test_retopologize_keeps_shape_keys_as_offsets(scene, ext):
    """A source with a shape key (vertex 0 pushed out by 0.3 along x): the wrapped copy's basis is the wrapped
    positions and its key the same offset on top of them (same size shapes: scale 1)."""
    src, tgt = pair(scene, deform=False)
    src.shape_key_add(name="Basis")
    bulge = src.shape_key_add(name="Bulge")
    bulge.data[0].co = (bulge.data[0].co[0] + 0.3, bulge.data[0].co[1], bulge.data[0].co[2])
    assert bpy.ops.volfmaps.retopologize() == {"FINISHED"}
    wrapped = bpy.data.objects["Src_wrapped_to_Tgt"]
    keys = wrapped.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", "Bulge"]
    n = len(wrapped.data.vertices)
    basis, moved, co = (np.zeros(3 * n, dtype=np.float32) for _ in range(3))
    keys["Basis"].data.foreach_get("co", basis)
    keys["Bulge"].data.foreach_get("co", moved)
    wrapped.data.vertices.foreach_get("co", co)
    np.testing.assert_allclose(basis, co, atol=1e-6)
    offset = (moved - basis).reshape(-1, 3)
    np.testing.assert_allclose(offset[0], [0.3, 0.0, 0.0], atol=0.02)
    assert np.abs(offset[1:]).max() < 1e-6
    assert np.allclose(basis.reshape(-1, 3).mean(axis=0), [3, 0, 0], atol=0.05)  # on the target, not the source


def test_surface_matching_by_default_also_places_the_volume(scene, ext):
    src, tgt = pair(scene, deform=False)
    assert scene.volfmaps.space == "surface"  # the product's default, as core's
    options = scene.volfmaps.match_options()
    assert options.space == "surface" and options.retry_mirrored and options.untangle
    assert options.k_init is None and options.orientation_weight is None  # core's automatic choices
    scene.volfmaps.retry_mirrored = False
    assert not scene.volfmaps.match_options().retry_mirrored
    n_objects = len(bpy.data.objects)
    assert bpy.ops.volfmaps.show_correspondence() == {"FINISHED"}
    assert len(bpy.data.objects) == n_objects  # colours only: no new objects
    sid = np.zeros(len(tgt.data.vertices), dtype=np.int32)
    tgt.data.attributes["volfmaps_source_vertex"].data.foreach_get("value", sid)
    assert np.array_equal(sid, np.arange(len(tgt.data.vertices)))  # same sphere, identity correspondence
    sizes = json.loads(scene.volfmaps.last_report)["sizes"]
    assert sizes["source_tet_vertices"] > 0  # the source's volume was made and placed
    assert sizes["target_tet_vertices"] is None  # the target's is made only when its volume map is asked for
    assert bpy.ops.volfmaps.transfer_volume.poll()
    co = np.zeros(len(src.data.vertices) * 3, dtype=np.float32)
    src.data.vertices.foreach_get("co", co)
    src.data.attributes.new("height", "FLOAT", "POINT").data.foreach_set("value", co[2::3])
    assert bpy.ops.volfmaps.transfer_attributes(continuous="FUNCTIONAL") == {"FINISHED"}
    out = np.zeros(len(tgt.data.vertices), dtype=np.float32)
    tgt.data.attributes["volfmaps_height"].data.foreach_get("value", out)
    assert np.abs(out - co[2::3]).mean() < 0.05  # the same sphere: the same heights, through the surface basis
    assert bpy.ops.volfmaps.retopologize() == {"FINISHED"}


def test_undo_restores_the_scene(scene, ext):
    src, tgt = pair(scene)
    bpy.ops.ed.undo_push(message="before")
    before = sorted(o.name for o in bpy.data.objects)
    assert bpy.ops.volfmaps.transfer_volume() == {"FINISHED"}
    assert len(bpy.data.objects) > len(before)
    bpy.ops.ed.undo_push(message="volfmaps.transfer_volume")  # what the UI does after an UNDO operator
    bpy.ops.ed.undo()
    assert sorted(o.name for o in bpy.data.objects) == before


def test_error_paths_report_and_change_nothing(scene, ext):
    s = scene.volfmaps
    with pytest.raises(RuntimeError, match="Pick a source and a target"):
        bpy.ops.volfmaps.match()
    with pytest.raises(RuntimeError, match="Select at least one mesh"):
        bpy.ops.volfmaps.tetrahedralize()
    src = add_sphere("Only")
    s.source = s.target = None
    with pytest.raises(RuntimeError, match="Pick a source and a target"):
        bpy.ops.volfmaps.match()
    # an empty mesh as target
    empty = bpy.data.objects.new("Empty", bpy.data.meshes.new("Empty"))
    scene.collection.objects.link(empty)
    s.source, s.target = src, empty
    n = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="has no faces"):
        bpy.ops.volfmaps.match()
    assert len(bpy.data.objects) == n
    # a non-mesh object cannot even be picked; selected, it is ignored by the selection default
    bpy.ops.object.camera_add()
    s.source = s.target = None
    for o in bpy.data.objects:
        o.select_set(o.type == "CAMERA")
    with pytest.raises(RuntimeError, match="Pick a source and a target"):
        bpy.ops.volfmaps.match()
    # loose parts on one side only: the largest pieces are matched, the others follow the nearest body point
    src2 = add_sphere("Two")
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(0, 0, 5))
    cube = bpy.context.active_object
    for o in bpy.data.objects:
        o.select_set(o in (src2, cube))
    bpy.context.view_layer.objects.active = src2
    bpy.ops.object.join()
    s.source, s.target = src2, src
    s.correspondence, s.preset, s.n_eigen, s.k_final = "auto", "draft", 40, 30
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    assert json.loads(s.last_report)["main_parts_only"] is True


def test_the_addon_defaults_are_the_cores(scene, ext):
    """Issue 15: the add-on's defaults are core's, except ``fit_map_size`` (the add-on lowers a map size that a
    small mesh cannot carry and says so, where core stops with an error)."""
    core = __import__(f"{ext.__name__}.core", fromlist=["x"])
    ours, theirs = scene.volfmaps.match_options(), core.MatchOptions()
    differ = {f.name for f in dataclasses.fields(theirs) if getattr(ours, f.name) != getattr(theirs, f.name)}
    assert differ == {"fit_map_size"}
    scene.volfmaps.full_coverage = True
    assert scene.volfmaps.match_options().full_coverage


def test_small_meshes_get_a_map_that_fits_them(scene, ext):
    """Two 42-vertex ico spheres with the default map size of 120: the add-on lowers it to 41 and says so
    (``fit_map_size``), where the core's default stops with an error that names the largest size."""
    src = add_sphere("Small", subdivisions=2)
    tgt = add_sphere("Small2", location=(3, 0, 0), scale=(1.2, 1.0, 0.9), subdivisions=2)
    s = scene.volfmaps
    s.source, s.target, s.correspondence, s.preset = src, tgt, "identity", "draft"
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    state = __import__(f"{ext.__name__}.volfmaps_addon.state", fromlist=["x"])
    result = state.MATCHES[("Small", "Small2")].result
    assert result.C.shape == (41, 41) and result.diagnostics["map_size_lowered"]["k_final"] == [120, 41]
    assert json.loads(s.last_report)["map_size_lowered"]["vertices"] == 42
    np.testing.assert_array_equal(result.surface_map, np.arange(42))
    core = __import__(f"{ext.__name__}.core", fromlist=["x"])  # the extension's own copy, as Blender loads it
    bridge = __import__(f"{ext.__name__}.volfmaps_addon.bridge", fromlist=["x"])
    with pytest.raises(core.VolFMapsError, match="set k_final and n_eigen to at most 41"):
        core.match(bridge.object_to_trimesh(src), bridge.object_to_trimesh(tgt),
                   core.MatchOptions(correspondence="identity", preset="draft"))


def test_ngons_are_triangulated(scene, ext):
    bpy.ops.mesh.primitive_cylinder_add(vertices=16)  # two 16-gons as caps
    cyl = bpy.context.active_object
    bridge = __import__(f"{ext.__name__}.volfmaps_addon.bridge", fromlist=["x"])
    mesh = bridge.object_to_trimesh(cyl)
    assert mesh.n_faces == 16 * 2 + 2 * 14 and mesh.n_vertices == 32


def test_linked_library_mesh_cannot_be_written(scene, ext, tmp_path):
    lib = tmp_path / "lib.blend"
    add_sphere("LibSphere")
    bpy.ops.wm.save_as_mainfile(filepath=str(lib))
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(str(lib), link=True) as (data_from, data_to):
        data_to.objects = ["LibSphere"]
    linked = data_to.objects[0]
    bpy.context.scene.collection.objects.link(linked)
    src = add_sphere("Local")
    s = bpy.context.scene.volfmaps
    s.source, s.target = src, linked
    s.correspondence, s.preset, s.n_eigen, s.k_final = "identity", "draft", 40, 30
    with pytest.raises(RuntimeError, match="linked from a library"):
        bpy.ops.volfmaps.show_correspondence()


def test_headless_command_on_generated_files(scene, ext, tmp_path):
    from core import write_mesh
    from core.shapes import icosphere

    sphere = icosphere(3)
    write_mesh(tmp_path / "a.obj", sphere)
    write_mesh(tmp_path / "b.ply", type(sphere)(sphere.vertices * [1.2, 1, 0.9], sphere.faces))
    cli = __import__(f"{ext.__name__}.volfmaps_addon.cli", fromlist=["main"])
    out, rep = tmp_path / "out.blend", tmp_path / "r.json"
    code = cli.main(["match", str(tmp_path / "a.obj"), str(tmp_path / "b.ply"), "--output", str(out),
                     "--report", str(rep), "--preset", "draft", "--correspondence", "identity",
                     "--n-eigen", "40", "--k-final", "30"])
    assert code == 0 and out.is_file()
    report = json.loads(rep.read_text())
    assert report["source"] == "a" and report["target"] == "b"
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert "a_in_b_points" in bpy.data.objects and "volfmaps_correspondence" in bpy.data.objects["b"].data.attributes
    code = cli.main(["match", str(tmp_path / "a.obj"), str(tmp_path / "b.ply"), "--output", str(out),
                     "--correspondence", "identity", "--n-eigen", "40", "--k-final", "30", "--space", "volume",
                     "--no-volume", "--full-coverage"])
    assert code == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert "a_in_b_points" not in bpy.data.objects
    assert "volfmaps_correspondence" in bpy.data.objects["b"].data.attributes
    # from a .blend
    code = cli.main(["tetrahedralize", f"{out}:a", "--output", str(tmp_path / "t.blend"), "--preset", "draft"])
    assert code == 0
    assert cli.main(["match", "/nonexistent.obj", str(tmp_path / "b.ply"), "--output", str(out)]) == 1
    with pytest.raises(SystemExit):
        cli.main(["--help"])


def test_headless_batch_writes_results_and_blends(scene, ext, tmp_path):
    """``volfmaps batch`` inside Blender: the pairs one after the other, a .blend per pair, the bad pair
    reported with the file it could not read."""
    from core import write_mesh
    from core.shapes import icosphere

    sphere = icosphere(3)
    write_mesh(tmp_path / "a.obj", sphere)
    write_mesh(tmp_path / "b.ply", type(sphere)(sphere.vertices * [1.2, 1, 0.9], sphere.faces))
    (tmp_path / "pairs.csv").write_text("name,source,target,correspondence\nab,a.obj,b.ply,identity\n"
                                        "gone,missing.obj,b.ply,identity\n")
    cli = __import__(f"{ext.__name__}.volfmaps_addon.cli", fromlist=["main"])
    out = tmp_path / "out"
    assert cli.main(["batch", str(tmp_path / "pairs.csv"), "--out", str(out), "--blend"]) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"] == "serial"
    assert [p["status"] for p in summary["pairs"]] == ["ok", "failed"]
    assert "missing.obj" in summary["pairs"][1]["error"]
    bpy.ops.wm.open_mainfile(filepath=str(out / "ab" / "scene.blend"))
    target = bpy.data.objects["ab_target"]
    assert "volfmaps_source_vertex" in target.data.attributes and "ab_placed_volume" in bpy.data.objects
    values = np.zeros(len(target.data.vertices), dtype=np.int32)
    target.data.attributes["volfmaps_source_vertex"].data.foreach_get("value", values)
    assert np.array_equal(values, np.arange(len(values)))  # identity on the same numbering


def test_headless_command_on_faust(scene, ext, tmp_path):
    a = data_file("surface/faust/tr_reg_090.off")
    b = data_file("surface/faust/tr_reg_089.off")
    cli = __import__(f"{ext.__name__}.volfmaps_addon.cli", fromlist=["main"])
    out, rep = tmp_path / "f.blend", tmp_path / "f.json"
    code = cli.main(["match", str(a), str(b), "--output", str(out), "--report", str(rep),
                     "--correspondence", "identity"])
    assert code == 0
    report = json.loads(rep.read_text())
    assert report["sizes"]["target_surface_vertices"] == 6890


def test_rig_retargets_between_characters_of_different_proportions(scene, ext):
    """``make demo``'s rig scene: Skin-modifier characters with different meshes and proportions, 15 bones, five
    landmark groups. Measured (five runs; fTetWild's meshes vary): bone ends 1.4-2.9% of the target's height
    from its true skeleton on average, 2.6-5.6% at most; weights sum to 1 everywhere."""
    import sys

    sys.path.insert(0, str(ROOT / "tools"))
    import demo_rig

    report, (source, target) = demo_rig.run()
    assert report["source_vertices"] != report["target_vertices"]
    assert report["bone_end_error_mean_relative_to_height"] < 0.04
    assert report["bone_end_error_max_relative_to_height"] < 0.08
    assert report["weights_sum_to_one"] >= 0.99
    rig = bpy.data.objects[f"{source.name}_rig_on_{target.name}"]
    assert [b.name for b in rig.data.bones] == list(demo_rig.BONES)


def test_a_target_in_other_units_is_matched_at_the_source_size(scene, ext):
    """A target object scaled 100 x (an import in centimetres): the report records the size factor, and the
    identity map is the same as at one size."""
    src = add_sphere("Src")
    tgt = add_sphere("Big", location=(300, 0, 0), scale=(100, 130, 80))
    bpy.context.view_layer.update()
    s = scene.volfmaps
    s.source, s.target = src, tgt
    s.correspondence, s.preset, s.n_eigen, s.k_final = "identity", "draft", 40, 30
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    report = json.loads(s.last_report)
    assert 0.009 < report["target_size_factor"] < 0.011  # the area ratio of the deformed sphere, to the 1/2 power
    assert report["flipped_tets"] == 0
