"""The rig retargeting scene of ``make demo``: two Skin-modifier characters of different proportions.

The source is rigged (bones along its skeleton, automatic weights); five landmark vertex groups (head, hands,
feet) pair the two; ``volfmaps.transfer_rig`` carries the rig and the weights to the target; one pose is set
on both rigs, and each mesh is coloured by its skin weights (one colour per bone). The target's own skeleton
is known, so the report gives how far the transferred bone ends are from it.
"""

from __future__ import annotations

import numpy as np

# isort: split
import bpy

JOINTS = {
    "pelvis": (0.0, 0.0, 1.0), "chest": (0.0, 0.0, 1.45), "neck": (0.0, 0.0, 1.75), "head": (0.0, 0.0, 2.05),
    "shoulder.L": (0.28, 0.0, 1.62), "elbow.L": (0.6, 0.0, 1.38), "hand.L": (0.88, 0.0, 1.14),
    "hip.L": (0.13, 0.0, 0.95), "knee.L": (0.16, 0.0, 0.52), "foot.L": (0.17, 0.0, 0.08),
}
JOINTS.update({k.replace(".L", ".R"): (-x, y, z) for k, (x, y, z) in JOINTS.items() if k.endswith(".L")})
RADII = {"pelvis": 0.17, "chest": 0.2, "neck": 0.07, "head": 0.16, "shoulder": 0.08, "elbow": 0.06,
         "hand": 0.05, "hip": 0.11, "knee": 0.08, "foot": 0.06}
# bone name: (head joint, tail joint, parent)
BONES = {
    "spine": ("pelvis", "chest", None), "neck": ("chest", "neck", "spine"), "head": ("neck", "head", "neck"),
}
for side in ("L", "R"):
    BONES.update({
        f"clavicle.{side}": ("chest", f"shoulder.{side}", "spine"),
        f"upper_arm.{side}": (f"shoulder.{side}", f"elbow.{side}", f"clavicle.{side}"),
        f"forearm.{side}": (f"elbow.{side}", f"hand.{side}", f"upper_arm.{side}"),
        f"hip.{side}": ("pelvis", f"hip.{side}", "spine"),
        f"thigh.{side}": (f"hip.{side}", f"knee.{side}", f"hip.{side}"),
        f"shin.{side}": (f"knee.{side}", f"foot.{side}", f"thigh.{side}"),
    })
LANDMARKS = {"head": ("head", (0, 0, 1)), "hand_l": ("hand.L", (1, 0, 0)), "hand_r": ("hand.R", (-1, 0, 0)),
             "foot_l": ("foot.L", (0, 0, -1)), "foot_r": ("foot.R", (0, 0, -1))}


def proportions(legs: float = 1.0, width: float = 1.0, arms: float = 1.0) -> dict[str, np.ndarray]:
    """Joint positions of a character: legs and arms lengthened, shoulders and hips widened."""
    out = {}
    for name, p in JOINTS.items():
        x, y, z = p
        if z < 1.0:  # legs: stretch below the pelvis
            z = 1.0 - (1.0 - z) * legs
        x *= width
        if name.split(".")[0] in ("elbow", "hand"):
            shoulder = JOINTS["shoulder" + name[-2:]]
            x = shoulder[0] * width + (p[0] - shoulder[0]) * arms
            z = shoulder[2] + (p[2] - shoulder[2]) * arms
        out[name] = np.array([x, y, z + (legs - 1.0)])
    return out


def build_character(name: str, joints: dict[str, np.ndarray], radius_scale: dict[str, float], location):
    """A Skin-modifier figure on the skeleton ``joints`` (skin and subdivision applied)."""
    names = list(joints)
    edges = sorted({(names.index(h), names.index(t)) for h, t, _ in BONES.values()})
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([joints[n].tolist() for n in names], edges, [])
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    skin = obj.modifiers.new("skin", "SKIN")
    obj.modifiers.new("smooth", "SUBSURF").levels = 2
    for i, n in enumerate(names):
        r = RADII[n.split(".")[0]] * radius_scale.get(n.split(".")[0], 1.0)
        mesh.skin_vertices[0].data[i].radius = (r, r)
    mesh.skin_vertices[0].data[names.index("pelvis")].use_root = True
    skin.use_smooth_shade = True
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj],
                                   selected_editable_objects=[obj]):
        for mod in list(obj.modifiers):
            bpy.ops.object.modifier_apply(modifier=mod.name)
    obj.location = location
    bpy.context.view_layer.update()
    return obj


def add_landmark_groups(obj, joints: dict[str, np.ndarray]) -> None:
    """``landmark_*`` groups: the vertex farthest out from each extremity joint (head top, hands, feet)."""
    co = np.zeros(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    for label, (joint, direction) in LANDMARKS.items():
        near = np.linalg.norm(co - joints[joint], axis=1) < 0.25
        score = np.where(near, co @ np.asarray(direction, dtype=float), -np.inf)
        obj.vertex_groups.new(name=f"landmark_{label}").add([int(np.argmax(score))], 1.0, "REPLACE")


def rig_character(obj, joints: dict[str, np.ndarray]):
    """An armature along the skeleton, parented to ``obj`` with automatic (bone heat) weights."""
    arm = bpy.data.objects.new(f"{obj.name}_rig", bpy.data.armatures.new(f"{obj.name}_rig"))
    arm.location = obj.location
    bpy.context.scene.collection.objects.link(arm)
    for o in bpy.context.scene.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for bone, (head, tail, parent) in BONES.items():
        eb = arm.data.edit_bones.new(bone)
        eb.head, eb.tail = joints[head].tolist(), joints[tail].tolist()
        if parent is not None:
            eb.parent = arm.data.edit_bones[parent]
            eb.use_connect = BONES[parent][1] == head
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.select_set(True)
    arm.select_set(True)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.parent_set(type="ARMATURE_AUTO")
    arm.select_set(False)
    obj.select_set(False)
    return arm


def pose(arm) -> None:
    """One pose: the left arm raised, the right forearm bent, the left leg stepping out, the head turned."""
    angles = {"upper_arm.L": (1.2, 0.0, 0.0), "forearm.L": (0.8, 0.0, 0.0), "upper_arm.R": (-0.5, 0.0, 0.0),
              "forearm.R": (-1.2, 0.0, 0.0), "thigh.L": (0.0, 0.0, -0.45), "shin.L": (0.0, 0.0, 0.5),
              "head": (0.0, 0.0, 0.4)}
    for bone, euler in angles.items():
        pb = arm.pose.bones[bone]
        pb.rotation_mode = "XYZ"
        pb.rotation_euler = euler
    bpy.context.view_layer.update()


def paint_weights(obj) -> None:
    """A colour attribute ``bone_weights``: each bone's colour blended by the vertex's skin weights."""
    rng = np.random.default_rng(7)
    palette = {name: rng.uniform(0.15, 1.0, 3) for name in BONES}
    index = {g.index: g.name for g in obj.vertex_groups if g.name in BONES}
    rgba = np.ones((len(obj.data.vertices), 4))
    for v in obj.data.vertices:  # a demo-sized mesh, once
        mix = sum((g.weight * palette[index[g.group]] for g in v.groups if g.group in index), np.zeros(3))
        rgba[v.index, :3] = mix
    attr = obj.data.color_attributes.new("bone_weights", "FLOAT_COLOR", "POINT")
    attr.data.foreach_set("color", rgba.astype(np.float32).ravel())


def bone_ends(arm) -> dict[str, np.ndarray]:
    """World positions of every bone's head and tail, in rest pose, by bone name."""
    m = np.array(arm.matrix_world)
    return {b.name: np.array([[*b.head_local, 1.0], [*b.tail_local, 1.0]]) @ m.T[:, :3] for b in arm.data.bones}


def run() -> tuple[dict, list]:
    """Build, rig, retarget and pose the two characters; returns (report, objects to render)."""
    source_joints = proportions()
    target_joints = proportions(legs=1.3, width=1.35, arms=1.15)
    source = build_character("Hero", source_joints, {}, (0.0, 0.0, 0.0))
    target = build_character("Giant", target_joints, {"chest": 1.4, "pelvis": 1.3, "head": 1.25, "hip": 1.2},
                             (2.6, 0.0, 0.0))
    for obj, joints in ((source, source_joints), (target, target_joints)):
        add_landmark_groups(obj, joints)
    source_rig = rig_character(source, source_joints)
    s = bpy.context.scene.volfmaps
    s.source, s.target, s.correspondence, s.preset = source, target, "landmarks", "balanced"
    assert bpy.ops.volfmaps.transfer_rig() == {"FINISHED"}
    target_rig = bpy.data.objects[f"{source_rig.name}_on_{target.name}"]
    offset = np.array(target.location)
    got = bone_ends(target_rig)
    errors = [np.linalg.norm(got[b] - (np.array([target_joints[h], target_joints[t]]) + offset), axis=1)
              for b, (h, t, _) in BONES.items()]
    height = float(np.ptp([p[2] for p in target_joints.values()]))
    weights = np.zeros(len(target.data.vertices))
    for v in target.data.vertices:
        weights[v.index] = sum(g.weight for g in v.groups if target.vertex_groups[g.group].name in BONES)
    for arm in (source_rig, target_rig):
        pose(arm)
    for obj in (source, target):
        paint_weights(obj)
    report = {
        "source_vertices": len(source.data.vertices), "target_vertices": len(target.data.vertices),
        "bones": len(BONES),
        "bone_end_error_mean_relative_to_height": float(np.mean(errors) / height),
        "bone_end_error_max_relative_to_height": float(np.max(errors) / height),
        "weights_sum_to_one": float(np.isclose(weights, 1.0, atol=1e-3).mean()),
    }
    return report, [source, target]
