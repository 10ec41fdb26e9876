"""Moving data between Blender and the core: objects to arrays, arrays to new objects/attributes.

Reading uses the object's own mesh data (``obj.data``, modifiers NOT applied: attributes are written
back to those same vertices), in world space, triangulated through loop triangles. Writing never
touches existing data except for adding attributes whose names start with ``volfmaps_``.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core import MeshError, TetMesh, TriMesh, VolFMapsError

PREFIX = "volfmaps_"


class BlenderInputError(VolFMapsError):
    """A Blender object cannot be used as input (wrong type, empty, linked, ...)."""


def check_mesh_object(obj, role: str, writable: bool = False) -> None:
    """Raise :class:`BlenderInputError` unless ``obj`` is a usable mesh object."""
    if obj is None:
        raise BlenderInputError(f"no {role} object: pick one in the VolFMaps panel or select it")
    if obj.type != "MESH":
        raise BlenderInputError(f"the {role} '{obj.name}' is a {obj.type.lower()}, not a mesh")
    if len(obj.data.vertices) == 0 or len(obj.data.polygons) == 0:
        raise BlenderInputError(f"the {role} mesh '{obj.name}' has no faces")
    if writable and (obj.library is not None or obj.data.library is not None):
        raise BlenderInputError(
            f"the {role} '{obj.name}' is linked from a library and cannot be written to: "
            "make it local (Object > Relations > Make Local) first"
        )


def world_matrix(obj) -> np.ndarray:
    """(4, 4) float ndarray: the object's world matrix."""
    return np.array(obj.matrix_world, dtype=np.float64)


def mesh_vertices(obj, world: bool = True) -> np.ndarray:
    """(n, 3) float ndarray: the vertex positions of a mesh object."""
    me = obj.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    v = co.reshape(-1, 3).astype(np.float64)
    if world:
        m = world_matrix(obj)
        v = v @ m[:3, :3].T + m[:3, 3]
    return v


def mesh_triangles(obj) -> np.ndarray:
    """(m, 3) int ndarray: loop triangles of the mesh (n-gons triangulated), as vertex indices."""
    me = obj.data
    me.calc_loop_triangles()
    tri = np.empty(len(me.loop_triangles) * 3, dtype=np.int32)
    me.loop_triangles.foreach_get("vertices", tri)
    return tri.reshape(-1, 3).astype(np.int64)


def object_to_trimesh(obj, role: str = "mesh") -> TriMesh:
    """A core TriMesh of a mesh object (world space, all vertices kept in Blender's order)."""
    check_mesh_object(obj, role)
    try:
        return TriMesh(mesh_vertices(obj), mesh_triangles(obj))
    except MeshError as exc:
        raise BlenderInputError(f"the {role} '{obj.name}': {exc}") from None


def mesh_state(obj) -> dict:
    """Everything the tests compare to prove a mesh was not modified."""
    me = obj.data
    co = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", co)
    loops = np.empty(len(me.loops), dtype=np.int32)
    me.loops.foreach_get("vertex_index", loops)
    return {
        "co": co.tobytes(),
        "loops": loops.tobytes(),
        "attributes": sorted((a.name, a.domain, a.data_type) for a in me.attributes),
        "matrix": np.array(obj.matrix_world).tobytes(),
    }


def _link(obj, collection=None):
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj


def new_mesh_object(name: str, vertices: np.ndarray, faces: np.ndarray, collection=None):
    """A new mesh object from world-space vertices (n, 3) and triangles (m, 3)."""
    me = bpy.data.meshes.new(name)
    n, m = len(vertices), len(faces)
    me.vertices.add(n)
    me.vertices.foreach_set("co", np.asarray(vertices, dtype=np.float32).ravel())
    if m:
        me.loops.add(3 * m)
        me.loops.foreach_set("vertex_index", np.asarray(faces, dtype=np.int32).ravel())
        me.polygons.add(m)
        me.polygons.foreach_set("loop_start", np.arange(0, 3 * m, 3, dtype=np.int32))
        me.polygons.foreach_set("loop_total", np.full(m, 3, dtype=np.int32))
    me.update(calc_edges=True)
    return _link(bpy.data.objects.new(name, me), collection)


def set_attribute(data, name: str, values: np.ndarray, domain: str = "POINT"):
    """Create or overwrite a generic attribute (FLOAT, INT, BOOLEAN, FLOAT_VECTOR by dtype/shape)."""
    values = np.asarray(values)
    if values.dtype == bool:
        kind, field, flat = "BOOLEAN", "value", values.astype(bool)
    elif np.issubdtype(values.dtype, np.integer):
        kind, field, flat = "INT", "value", values.astype(np.int32)
    elif values.ndim == 2 and values.shape[1] == 3:
        kind, field, flat = "FLOAT_VECTOR", "vector", values.astype(np.float32).ravel()
    else:
        kind, field, flat = "FLOAT", "value", values.astype(np.float32).ravel()
    existing = data.attributes.get(name)
    if existing is not None and (existing.data_type != kind or existing.domain != domain):
        data.attributes.remove(existing)
        existing = None
    attr = existing or data.attributes.new(name, kind, domain)
    attr.data.foreach_set(field, flat)
    return attr


def set_color_attribute(mesh, name: str, rgb: np.ndarray):
    """A per-vertex FLOAT_COLOR attribute from (n, 3) colours in [0, 1], made active for display."""
    rgba = np.column_stack([np.clip(rgb, 0, 1), np.ones(len(rgb))]).astype(np.float32)
    attr = mesh.color_attributes.get(name)
    if attr is not None and (attr.data_type != "FLOAT_COLOR" or attr.domain != "POINT"):
        mesh.color_attributes.remove(attr)
        attr = None
    attr = attr or mesh.color_attributes.new(name, "FLOAT_COLOR", "POINT")
    attr.data.foreach_set("color", rgba.ravel())
    mesh.color_attributes.active_color = attr
    if hasattr(mesh.color_attributes, "render_color_index"):
        idx = [a.name for a in mesh.color_attributes].index(name)
        mesh.color_attributes.render_color_index = idx
    return attr


def new_point_cloud(name: str, points: np.ndarray, attributes: dict[str, np.ndarray], collection=None):
    """A point-cloud object with per-point attributes (works on Blender 4.2 to 5.3)."""
    points = np.asarray(points, dtype=np.float32)
    n = len(points)
    pc = bpy.data.pointclouds.new(name) if hasattr(bpy.data, "pointclouds") else None
    if pc is not None and hasattr(pc, "resize"):
        pc.resize(n)
        pc.attributes["position"].data.foreach_set("vector", points.ravel())
        for key, values in attributes.items():
            set_attribute(pc, key, values, "POINT")
        return _link(bpy.data.objects.new(name, pc), collection)
    if pc is not None:
        bpy.data.pointclouds.remove(pc)
    # older releases: a vertex-only mesh converted to a point cloud (attributes survive)
    obj = new_mesh_object(name, points, np.zeros((0, 3), dtype=np.int64), collection)
    for key, values in attributes.items():
        set_attribute(obj.data, key, values, "POINT")
    mesh = obj.data
    with bpy.context.temp_override(active_object=obj, object=obj, selected_objects=[obj],
                                   selected_editable_objects=[obj]):
        bpy.ops.object.convert(target="POINTCLOUD")
    if mesh.users == 0:
        bpy.data.meshes.remove(mesh)
    return obj


def tetmesh_to_object(name: str, tets: TetMesh, collection=None):
    """A mesh object holding a tet mesh: all tet vertices and the 4 faces of every tet.

    Face ``4 t + j`` is the face of tet ``t`` opposite its vertex ``j`` (outward), so the tets are
    exactly recoverable (:func:`object_to_tetmesh`) and survive save/reload as ordinary mesh data.
    Face attributes ``volfmaps_tet`` (tet index) and ``volfmaps_boundary`` (face on the surface)
    let Geometry Nodes show the boundary only or a cut-away.
    """
    from ..core.mesh import TET_FACES

    faces = tets.tets[:, TET_FACES].reshape(-1, 3)
    obj = new_mesh_object(name, tets.vertices, faces, collection)
    set_attribute(obj.data, PREFIX + "tet", np.repeat(np.arange(tets.n_tets), 4), "FACE")
    _, _, inverse, counts = tets._face_data
    set_attribute(obj.data, PREFIX + "boundary", counts[inverse] == 1, "FACE")
    obj[PREFIX + "tet_mesh"] = True
    add_tet_view_modifier(obj, cut_x=float(np.median(tets.vertices[:, 0])))
    return obj


def tet_view_node_group():
    """Geometry Nodes group showing a tet-mesh object as its boundary, or cut away at a plane x = c."""
    name = "VolFMaps tet view"
    group = bpy.data.node_groups.get(name)
    if group is not None:
        return group
    group = bpy.data.node_groups.new(name, "GeometryNodeTree")
    iface = group.interface
    iface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    cut = iface.new_socket("Cut Away", in_out="INPUT", socket_type="NodeSocketBool")
    cut.description = "Show every tet face on one side of the plane instead of the boundary"
    plane = iface.new_socket("Cut X", in_out="INPUT", socket_type="NodeSocketFloat")
    plane.description = "World x of the cutting plane"
    iface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    gin, gout = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    boundary = nodes.new("GeometryNodeInputNamedAttribute")
    boundary.data_type = "BOOLEAN"
    boundary.inputs["Name"].default_value = PREFIX + "boundary"
    interior = nodes.new("FunctionNodeBooleanMath")
    interior.operation = "NOT"
    links.new(boundary.outputs["Attribute"], interior.inputs[0])
    xyz = nodes.new("ShaderNodeSeparateXYZ")
    links.new(nodes.new("GeometryNodeInputPosition").outputs["Position"], xyz.inputs["Vector"])
    beyond = nodes.new("FunctionNodeCompare")
    beyond.data_type, beyond.operation = "FLOAT", "GREATER_THAN"
    links.new(xyz.outputs["X"], beyond.inputs[0])
    links.new(gin.outputs["Cut X"], beyond.inputs[1])
    switch = nodes.new("GeometryNodeSwitch")
    switch.input_type = "BOOLEAN"
    links.new(gin.outputs["Cut Away"], switch.inputs[0])
    links.new(interior.outputs[0], switch.inputs[1])
    links.new(beyond.outputs[0], switch.inputs[2])
    delete = nodes.new("GeometryNodeDeleteGeometry")
    delete.domain = "FACE"
    links.new(gin.outputs["Geometry"], delete.inputs["Geometry"])
    links.new(switch.outputs[0], delete.inputs["Selection"])
    links.new(delete.outputs["Geometry"], gout.inputs["Geometry"])
    return group


def _set_modifier_input(mod, identifier: str, value) -> None:
    """Set a Geometry Nodes modifier input (Blender 5.x ``properties.inputs``, 4.x ID properties)."""
    props = getattr(mod, "properties", None)
    if props is not None and hasattr(props, "inputs"):
        getattr(props.inputs, identifier).value = value
    else:
        mod[identifier] = value


def add_tet_view_modifier(obj, cut_x: float = 0.0):
    """Add the boundary / cut-away view (a Geometry Nodes modifier; the mesh data stays whole)."""
    group = tet_view_node_group()
    mod = obj.modifiers.new("VolFMaps view", "NODES")
    mod.node_group = group
    for item in group.interface.items_tree:
        if getattr(item, "in_out", None) == "INPUT" and item.name == "Cut X":
            _set_modifier_input(mod, item.identifier, cut_x)
    return mod


def set_tet_view(obj, cut_away: bool, cut_x: float | None = None) -> None:
    """Switch a tet-mesh object's view between its boundary and a cut-away."""
    mod = obj.modifiers.get("VolFMaps view")
    if mod is None:
        raise BlenderInputError(f"'{obj.name}' has no VolFMaps view modifier")
    for item in mod.node_group.interface.items_tree:
        if getattr(item, "in_out", None) != "INPUT":
            continue
        if item.name == "Cut Away":
            _set_modifier_input(mod, item.identifier, bool(cut_away))
        elif item.name == "Cut X" and cut_x is not None:
            _set_modifier_input(mod, item.identifier, float(cut_x))
    obj.update_tag()


def object_to_tetmesh(obj) -> TetMesh:
    """Read back a tet mesh written by :func:`tetmesh_to_object`."""
    if not obj.get(PREFIX + "tet_mesh"):
        raise BlenderInputError(f"'{obj.name}' is not a VolFMaps tet mesh object")
    v = mesh_vertices(obj)
    f = mesh_triangles(obj).reshape(-1, 4, 3)
    tets = np.column_stack([f[:, 1, 0], f[:, 0, 0], f[:, 0, 1], f[:, 0, 2]])
    return TetMesh(v, tets)
