"""The add-on's operators (``volfmaps.*``). All are REGISTER + UNDO; none modifies the user's meshes
except for adding ``volfmaps_*`` attributes when the operator's job is to write them."""

from __future__ import annotations

import json

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, StringProperty

from ..core import map_confidence, match, tetrahedralize, transfer_points, transfer_weights, wrap, wrap_defects
from ..core.metrics import MIRRORED_SHARE
from ..core.pipeline import SIZE_EVIDENCE, mesh_digest, tetrahedralize_key
from ..core.transfer import weighted_lstsq
from . import state
from .bridge import (
    PREFIX,
    check_mesh_object,
    mesh_vertices,
    new_point_cloud,
    object_to_trimesh,
    set_attribute,
    set_color_attribute,
    tetmesh_to_object,
)
from .jobs import AsyncOperatorMixin
from .landmarks import landmark_pairs

# --------------------------------------------------------------------------------------------
# inputs


def resolve_pair(context):
    """(source, target) from the panel's pickers, else from the selection (active = target)."""
    settings = context.scene.volfmaps
    source, target = settings.source, settings.target
    if source is None or target is None:
        selected = [o for o in context.selected_objects if o.type == "MESH"]
        active = context.active_object if context.active_object in selected else None
        if target is None:
            target = active or (selected[-1] if selected else None)
        if source is None:
            others = [o for o in selected if o is not target]
            source = others[0] if others else None
    return source, target


def pair_problem(context) -> str | None:
    """Why the pair operators cannot run now, or None."""
    if not hasattr(context.scene, "volfmaps"):
        return "VolFMaps is not registered"
    source, target = resolve_pair(context)
    if source is None or target is None:
        return "Pick a source and a target mesh (or select two meshes: the active one is the target)"
    if source == target:
        return "Source and target must be different objects"
    for role, obj in (("source", source), ("target", target)):
        if obj.type != "MESH":
            return f"The {role} '{obj.name}' is not a mesh"
    return None


def write_confidence(target, result) -> None:
    """The map's confidence on the target: ``volfmaps_confidence_colors`` (green trusted, red stretched or
    unexplained, blue mirrored; made the active colours) and the ``volfmaps_confidence`` score."""
    confidence = map_confidence(result)
    set_color_attribute(target.data, PREFIX + "confidence_colors", confidence.colors())
    set_attribute(target.data, PREFIX + "confidence", confidence.score.astype(np.float32), "POINT")


def _store_report(context, payload: dict) -> None:
    context.scene.volfmaps.last_report = json.dumps(payload, default=float)


# --------------------------------------------------------------------------------------------
# tetrahedralize


class VOLFMAPS_OT_tetrahedralize(AsyncOperatorMixin, bpy.types.Operator):
    """Fill the selected meshes with tetrahedra (fTetWild) and add the tet meshes as new objects"""

    bl_idname = "volfmaps.tetrahedralize"
    bl_label = "Tetrahedralize"
    bl_options = {"REGISTER", "UNDO"}

    interior_points: BoolProperty(name="Interior points", default=True,
                                  description="Also add the interior tet vertices as a point cloud")

    @classmethod
    def poll(cls, context):
        if not any(o.type == "MESH" for o in context.selected_objects):
            cls.poll_message_set("Select at least one mesh object")
            return False
        return True

    def prepare(self, context):
        objs = [o for o in context.selected_objects if o.type == "MESH"]
        return {"names": [o.name for o in objs],
                "meshes": [object_to_trimesh(o, "selected mesh") for o in objs],
                "preset": context.scene.volfmaps.preset,
                "edge_length_fac": context.scene.volfmaps.edge_length_fac(),
                "cache_dir": context.scene.volfmaps.cache_path()}

    def compute(self, payload, progress=None, cancel=None):
        out = []
        n = len(payload["meshes"])
        cache = state.core_cache(payload["cache_dir"])
        for i, mesh in enumerate(payload["meshes"]):
            fac = payload["edge_length_fac"]
            key = tetrahedralize_key(mesh, payload["preset"], fac)
            try:  # a kept entry that is missing or damaged raises KeyError: tetrahedralise again
                out.append(cache[key])
                continue
            except KeyError:
                pass

            def sub(f, msg, i=i):
                if progress is not None:
                    progress((i + f) / n, msg)
            cache[key] = value = tetrahedralize(mesh, payload["preset"], progress=sub, cancel=cancel,
                                                edge_length_fac=fac)
            out.append(value)
        return out

    def finish(self, context, payload, result):
        summary = {}
        for name, (tets, emb) in zip(payload["names"], result):
            tetmesh_to_object(f"{name}_tets", tets)
            if self.interior_points:
                inner = np.setdiff1d(np.arange(tets.n_vertices), tets.boundary.vertex_ids)
                new_point_cloud(f"{name}_interior", tets.vertices[inner],
                                {PREFIX + "tet_vertex": inner.astype(np.int32)})
            summary[name] = {"tet_vertices": tets.n_vertices, "tets": tets.n_tets,
                             "max_surface_distance": float(emb.distance.max())}
        _store_report(context, {"tetrahedralize": summary})
        self.report({"INFO"}, "; ".join(f"{k}: {v['tets']} tets" for k, v in summary.items()))
        return {"FINISHED"}


# --------------------------------------------------------------------------------------------
# match and the operators that use it


def poll_pair(cls, context) -> bool:
    """``poll`` of the operators that need a source and a target: False, with the reason shown, when not ready."""
    problem = pair_problem(context)
    if problem:
        cls.poll_message_set(problem)
        return False
    return True


class _PairOperator(AsyncOperatorMixin):
    poll = classmethod(poll_pair)

    def prepare(self, context):
        source, target = resolve_pair(context)
        check_mesh_object(source, "source")
        check_mesh_object(target, "target", writable=self.writes_target)
        settings = context.scene.volfmaps
        landmarks = None
        if settings.correspondence == "landmarks":
            landmarks = landmark_pairs(source, target, settings.landmark_prefix)
        options = settings.match_options(landmarks)
        src, tgt = object_to_trimesh(source, "source"), object_to_trimesh(target, "target")
        key = (mesh_digest(src), mesh_digest(tgt), repr(options))
        return {"source": source.name, "target": target.name, "src": src, "tgt": tgt,
                "options": options, "key": key, "cache_dir": settings.cache_path()}

    writes_target = False

    def compute(self, payload, progress=None, cancel=None):
        stored = state.MATCHES.get((payload["source"], payload["target"]))
        if stored is not None and stored.key == payload["key"]:
            return stored.result, True
        result = match(payload["src"], payload["tgt"], payload["options"], progress, cancel,
                       cache=state.core_cache(payload["cache_dir"]))
        return result, False

    def finish(self, context, payload, result):
        result, reused = result
        self.remember(context, payload, result, reused)
        return self.apply(context, payload, result, reused)

    def remember(self, context, payload, result, reused: bool) -> None:
        state.MATCHES[(payload["source"], payload["target"])] = state.StoredMatch(payload["key"], result)
        d = result.diagnostics
        if "verdict" not in d:  # once per computed match
            confidence = map_confidence(result)
            d["verdict"], d["confident_share"] = confidence.verdict, confidence.confident_share
        _store_report(context, {
            "verdict": d["verdict"], "confident_share": d["confident_share"],
            "source": payload["source"], "target": payload["target"], "reused": reused,
            "timings": d["timings"], "sizes": d["sizes"], "cache_hits": d["cache_hits"],
            "fmap_orthogonality": d["fmap_orthogonality"],
            "fmap_laplacian_commutativity": d["fmap_laplacian_commutativity"],
            "map_cycle_distance": d.get("map_cycle_distance"),
            "flipped_tets": d.get("flipped_tets"), "flipped_fraction": d.get("flipped_fraction"),
            "inverted_before_untangling": (d.get("untangle") or {}).get("inverted_before"),
            "surface_orientation_reversed": d.get("surface_orientation_reversed"),
            "mirrored_retry": d.get("mirrored_retry"),
            "main_parts_only": d.get("main_parts_only", False),
            "map_size_lowered": d.get("map_size_lowered"),
            "target_size_factor": d.get("target_size_factor"),
        })
        lowered = d.get("map_size_lowered")
        if lowered and not reused:
            self.report({"INFO"}, f"the meshes have only {lowered['vertices']} vertices: map size "
                                  f"{lowered['k_final'][0]} -> {lowered['k_final'][1]}")


class VOLFMAPS_OT_match(_PairOperator, bpy.types.Operator):
    """Compute the correspondence from the source to the target (cached) and colour the target by its confidence"""

    bl_idname = "volfmaps.match"
    bl_label = "Match"
    bl_options = {"REGISTER", "UNDO"}

    def apply(self, context, payload, result, reused):
        d = result.diagnostics
        retry = d.get("mirrored_retry") or {}
        if retry.get("retried"):
            self.report({"INFO"}, f"the first map mirrored {retry['first_reversed']:.0%} of the surface; kept the "
                                  f"{'retry' if retry['kept'] == 'retry' else 'first map'}")
        reversed_share = d.get("surface_orientation_reversed")
        if reversed_share is not None and reversed_share != reversed_share:  # nan: the map collapsed
            self.report({"WARNING"}, f"the map collapses {payload['target']}'s surface onto a few points: add "
                                     "landmarks (the shapes may be too symmetric to match automatically)")
        elif reversed_share is not None and reversed_share > MIRRORED_SHARE:
            self.report({"WARNING"}, f"the map mirrors {reversed_share:.0%} of {payload['target']}'s surface "
                                     "(a left/right flip): add landmarks, or set Initial map 40")
        if d.get("main_parts_only"):
            self.report({"INFO"}, "the meshes have different numbers of loose pieces: matched their largest pieces; "
                                  "the other pieces follow the nearest point of the body")
        size = d.get("target_size_factor")
        if size and not 1.0 / SIZE_EVIDENCE <= size <= SIZE_EVIDENCE:
            self.report({"INFO"}, f"{payload['target']} is {1.0 / size:.3g} x the size of {payload['source']}: "
                                  "matched at the source's size, as if in other units")
        target = bpy.data.objects[payload["target"]]
        if target.library is None and target.data.library is None:  # a linked mesh is not written to
            write_confidence(target, result)
        self.report({"INFO"}, f"matched {payload['source']} -> {payload['target']} in "
                              f"{0.0 if reused else d['total_seconds']:.1f} s"
                              f"{' (cached)' if reused else ''}. {d['verdict']}")
        return {"FINISHED"}


class VOLFMAPS_OT_transfer_volume(_PairOperator, bpy.types.Operator):
    """Place the source's tet mesh inside the target, with no inverted tet, as new objects"""

    bl_idname = "volfmaps.transfer_volume"
    bl_label = "Transfer Volume"
    bl_options = {"REGISTER", "UNDO"}

    def apply(self, context, payload, result, reused):
        settings = context.scene.volfmaps
        if result.transferred_volume is None:
            self.report({"ERROR"}, "this match placed no volume: run Match again")
            return {"CANCELLED"}
        base = f"{payload['source']}_in_{payload['target']}"
        volumes = [("", result.transferred_volume)]
        if result.extrapolated_volume is not None:
            volumes.append(("_extrapolated", result.extrapolated_volume))
        for label, vol in volumes:
            ratio = vol.signed_volumes / result.source_tets.signed_volumes
            per_vertex = np.full(vol.n_vertices, np.inf)
            np.minimum.at(per_vertex, vol.tets.ravel(), np.repeat(ratio, 4))
            if settings.output_points:
                new_point_cloud(base + label + "_points", vol.vertices, {
                    PREFIX + "source_vertex": np.arange(vol.n_vertices, dtype=np.int32),
                    PREFIX + "volume_ratio": per_vertex.astype(np.float32),
                    PREFIX + "flipped": per_vertex <= 0,
                })
            if settings.output_tets:
                obj = tetmesh_to_object(base + label + "_tets", vol)
                set_attribute(obj.data, PREFIX + "volume_ratio", np.repeat(ratio, 4), "FACE")
        d = result.diagnostics
        before = (d.get("untangle") or {}).get("inverted_before")
        self.report({"INFO"}, f"volume transferred: {d['flipped_tets']} inverted tets of {result.source_tets.n_tets}"
                              + (f" ({before} before untangling)" if before is not None else "")
                              + f", volume ratio {d['volume_ratio_min']:.2f}..{d['volume_ratio_max']:.2f}")
        return {"FINISHED"}


_CONTINUOUS = {"FLOAT", "FLOAT_VECTOR", "FLOAT_COLOR", "BYTE_COLOR", "FLOAT2"}
_DISCRETE = {"INT", "BOOLEAN", "INT8"}
_FIELD = {"FLOAT": "value", "FLOAT_VECTOR": "vector", "FLOAT_COLOR": "color", "BYTE_COLOR": "color",
          "FLOAT2": "vector", "INT": "value", "BOOLEAN": "value", "INT8": "value"}
_WIDTH = {"FLOAT": 1, "FLOAT_VECTOR": 3, "FLOAT_COLOR": 4, "BYTE_COLOR": 4, "FLOAT2": 2, "INT": 1,
          "BOOLEAN": 1, "INT8": 1}


def _surface_functional_transfer(result, values: np.ndarray) -> np.ndarray:
    """Continuous per-vertex data through the functional map, on the original surfaces."""
    k = result.C.shape[0]
    phi_s = result.source_embedding.interpolate(result.source_basis.functions[:, :k]) \
        if result.source_embedding is not None else result.source_basis.functions[:, :k]
    phi_t = result.target_embedding.interpolate(result.target_basis.functions[:, :k]) \
        if result.target_embedding is not None else result.target_basis.functions[:, :k]
    coef = weighted_lstsq(phi_s, values)
    return phi_t @ (result.C @ coef)


class VOLFMAPS_OT_transfer_attributes(_PairOperator, bpy.types.Operator):
    """Copy the source's point attributes, colours, vertex groups and UVs onto the target as volfmaps_* data"""

    bl_idname = "volfmaps.transfer_attributes"
    bl_label = "Transfer Attributes"
    bl_options = {"REGISTER", "UNDO"}

    writes_target = True
    continuous: EnumProperty(
        name="Continuous data",
        items=[("FUNCTIONAL", "Functional", "Through the functional map: smooth, band-limited"),
               ("POINTMAP", "Point map", "Copy from the matched vertex: sharp, may be noisy")],
        default="FUNCTIONAL",
        description="How colours, weights and other float data are transferred",
    )
    names: StringProperty(name="Only", default="",
                          description="Comma-separated attribute names to transfer (empty: all)")

    def apply(self, context, payload, result, reused):
        source = bpy.data.objects[payload["source"]]
        target = bpy.data.objects[payload["target"]]
        wanted = {n.strip() for n in self.names.split(",") if n.strip()}
        p2p = result.surface_map
        src_me, tgt_me = source.data, target.data
        n_src = len(src_me.vertices)
        written = []
        for attr in list(src_me.attributes):
            if attr.name.startswith(".") or attr.name in ("position",) or attr.name.startswith(PREFIX):
                continue
            if wanted and attr.name not in wanted:
                continue
            if attr.domain == "POINT" and attr.data_type in _FIELD:
                width = _WIDTH[attr.data_type]
                flat = np.empty(n_src * width, dtype=np.float32 if attr.data_type in _CONTINUOUS else
                                (bool if attr.data_type == "BOOLEAN" else np.int32))
                attr.data.foreach_get(_FIELD[attr.data_type], flat)
                values = flat.reshape(n_src, width)
                if attr.data_type in _CONTINUOUS and self.continuous == "FUNCTIONAL":
                    out = _surface_functional_transfer(result, values.astype(np.float64))
                else:
                    out = values[p2p]
                name = PREFIX + attr.name
                if attr.data_type in ("FLOAT_COLOR", "BYTE_COLOR"):
                    set_color_attribute(tgt_me, name, np.clip(out[:, :3], 0, 1))
                else:
                    set_attribute(tgt_me, name, out[:, 0] if width == 1 else out, "POINT")
                written.append(name)
            elif attr.domain == "CORNER" and attr.data_type == "FLOAT2":  # UV maps
                written.append(self._transfer_uv(src_me, tgt_me, attr, p2p))
        written += self._transfer_vertex_groups(source, target, result, wanted)
        if not written:
            self.report({"WARNING"}, f"'{source.name}' has no point attributes, UVs or vertex groups to transfer")
            return {"CANCELLED"}
        self.report({"INFO"}, "transferred: " + ", ".join(written))
        return {"FINISHED"}

    def _transfer_uv(self, src_me, tgt_me, attr, p2p) -> str:
        n_loops = len(src_me.loops)
        uv = np.empty(n_loops * 2, dtype=np.float32)
        attr.data.foreach_get("vector", uv)
        loop_vertex = np.empty(n_loops, dtype=np.int32)
        src_me.loops.foreach_get("vertex_index", loop_vertex)
        corner_of_vertex = np.zeros(len(src_me.vertices), dtype=np.int64)
        corner_of_vertex[loop_vertex[::-1]] = np.arange(n_loops)[::-1]  # one corner per vertex
        tgt_loops = np.empty(len(tgt_me.loops), dtype=np.int32)
        tgt_me.loops.foreach_get("vertex_index", tgt_loops)
        out = uv.reshape(-1, 2)[corner_of_vertex[p2p[tgt_loops]]]
        name = PREFIX + attr.name
        existing = tgt_me.attributes.get(name)
        if existing is not None:
            tgt_me.attributes.remove(existing)
        tgt_me.attributes.new(name, "FLOAT2", "CORNER").data.foreach_set("vector", out.ravel())
        return name

    def _transfer_vertex_groups(self, source, target, result, wanted) -> list:
        out = []
        n_src = len(source.data.vertices)
        groups = [g for g in source.vertex_groups if not wanted or g.name in wanted]
        if not groups:
            return out
        weights = np.zeros((n_src, len(groups)))
        column = {g.index: i for i, g in enumerate(groups)}
        for v in source.data.vertices:  # Blender exposes group weights only per vertex
            for g in v.groups:
                if g.group in column:
                    weights[v.index, column[g.group]] = g.weight
        moved = np.clip(_surface_functional_transfer(result, weights) if self.continuous == "FUNCTIONAL"
                        else weights[result.surface_map], 0.0, 1.0)
        for i, g in enumerate(groups):
            name = PREFIX + g.name
            old = target.vertex_groups.get(name)
            if old is not None:
                target.vertex_groups.remove(old)
            vg = target.vertex_groups.new(name=name)
            levels = np.round(moved[:, i] * 255).astype(int)  # one add() call per weight level
            for level in np.unique(levels[levels > 0]):
                vg.add(np.flatnonzero(levels == level).tolist(), level / 255.0, "REPLACE")
            out.append(name)
        return out


class VOLFMAPS_OT_show_correspondence(_PairOperator, bpy.types.Operator):
    """Colour both meshes by the source's coordinates carried through the correspondence"""

    bl_idname = "volfmaps.show_correspondence"
    bl_label = "Show Correspondence"
    bl_options = {"REGISTER", "UNDO"}

    writes_target = True

    def apply(self, context, payload, result, reused):
        source = bpy.data.objects[payload["source"]]
        target = bpy.data.objects[payload["target"]]
        check_mesh_object(source, "source", writable=True)
        xyz = payload["src"].vertices
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
        rgb = (xyz - lo) / np.maximum(hi - lo, 1e-12)
        set_color_attribute(source.data, PREFIX + "correspondence", rgb)
        write_confidence(target, result)
        set_color_attribute(target.data, PREFIX + "correspondence", rgb[result.surface_map])  # the active one
        set_attribute(target.data, PREFIX + "source_vertex", result.surface_map.astype(np.int32), "POINT")
        for area in (context.screen.areas if context.screen else []):
            if area.type == "VIEW_3D":
                shading = area.spaces.active.shading
                shading.type = "SOLID"
                shading.color_type = "VERTEX"
        self.report({"INFO"}, f"coloured {source.name} and {target.name} ({PREFIX}correspondence; "
                              f"{PREFIX}confidence_colors: green trusted, red stretched or unmatched, blue "
                              f"mirrored). {result.diagnostics['verdict']}")
        return {"FINISHED"}


def _shape_keys_as_offsets(me, source, positions: np.ndarray, scale: float) -> None:
    """Every shape key of ``me`` (a copy of the source's mesh) re-based on the wrapped ``positions``: its offset
    from the basis, in world space, scaled by ``scale`` (the target's size over the source's)."""
    keys = me.shape_keys.key_blocks
    n = len(me.vertices)

    def coords(block):
        co = np.empty(3 * n, dtype=np.float32)
        block.data.foreach_get("co", co)
        return co.reshape(-1, 3).astype(np.float64)

    basis = coords(me.shape_keys.reference_key)
    linear = np.array(source.matrix_world, dtype=np.float64)[:3, :3]
    offsets = [(block, (coords(block) - basis) @ linear.T * scale) for block in keys]  # all read before writing
    for block, offset in offsets:
        block.data.foreach_set("co", (positions + offset).astype(np.float32).ravel())


class VOLFMAPS_OT_retopologize(_PairOperator, bpy.types.Operator):
    """New object with the source's topology wrapped onto the target surface"""

    bl_idname = "volfmaps.retopologize"
    bl_label = "Retopologize"
    bl_options = {"REGISTER", "UNDO"}

    start: EnumProperty(
        name="Start from",
        items=[("AUTO", "Automatic", "The matched vertices or the placed volume, whichever leaves fewer flipped or "
                                     "collapsed triangles"),
               ("MAP", "Matched vertices", "Each source vertex at its matched target vertex: exact where the map is"),
               ("VOLUME", "Placed volume", "Each source vertex carried through the placed volume: smoother where "
                                           "the meshes differ in size")],
        default="AUTO",
        description="Where the relaxation on the target starts",
    )

    def apply(self, context, payload, result, reused):
        source = bpy.data.objects[payload["source"]]
        start = self.start.lower()
        if start == "volume" and getattr(result, "transferred_volume", None) is None:
            self.report({"ERROR"}, "Start from Placed volume: this match placed no volume (matched with "
                                   "--no-volume?); use Automatic or Matched vertices")
            return {"CANCELLED"}
        # laid on the target and relaxed from the matched vertices or through the placed volume, whichever folds less
        how: dict = {}
        wrapped = wrap(result, start=start, stats=how)
        positions = wrapped.vertices
        me = source.data.copy()  # keeps UVs, groups, materials and shape keys of the source topology
        me.name = f"{source.name}_wrapped"
        me.vertices.foreach_set("co", positions.astype(np.float32).ravel())
        if me.shape_keys is not None:
            scale = np.sqrt(result.target_surface.area / max(result.source_surface.area, 1e-300))
            _shape_keys_as_offsets(me, source, positions, scale)
        defects = wrap_defects(wrapped, result.target_surface, result.source_surface)
        marked = np.zeros(len(positions), dtype=bool)
        marked[wrapped.faces[defects].ravel()] = True
        me.attributes.active = set_attribute(me, PREFIX + "wrap_defect", marked, "POINT")  # for Select By Attribute
        me.update()
        obj = bpy.data.objects.new(f"{source.name}_wrapped_to_{payload['target']}", me)
        context.scene.collection.objects.link(obj)  # identity matrix: positions are world space
        obj[PREFIX + "wrap_start"] = how["start"]  # "map" or "volume": what the relaxation started from
        started = "the matched vertices" if how["start"] == "map" else "the placed volume"
        mended = how["defects_before_mend"] - int(defects.sum())
        started += f", {mended} triangles unfolded" if mended > 0 else ""
        if defects.any():
            self.report({"WARNING"}, f"created {obj.name} (from {started}): {int(defects.sum())} of {len(defects)} "
                                     f"triangles flipped or collapsed; their vertices are marked in "
                                     f"{PREFIX}wrap_defect (Edit Mode: Select > By Attribute) to fix by hand or "
                                     "with landmarks")
        else:
            self.report({"INFO"}, f"created {obj.name} (from {started}): no flipped or collapsed triangles")
        return {"FINISHED"}


class VOLFMAPS_OT_transfer_objects(_PairOperator, bpy.types.Operator):
    """Carry the other selected objects (eyes, teeth, accessories, empties) from the source into the target
    through the placed volume, as new objects"""

    bl_idname = "volfmaps.transfer_objects"
    bl_label = "Transfer Objects"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        source, target = resolve_pair(context)
        if not [o for o in context.selected_objects if o not in (source, target)]:
            cls.poll_message_set("Also select the objects to carry (inside or near the source)")
            return False
        return True

    def prepare(self, context):
        payload = super().prepare(context)
        source, target = resolve_pair(context)
        carried = []
        for obj in context.selected_objects:
            if obj in (source, target):
                continue
            if obj.type == "MESH":
                carried.append((obj.name, "MESH", mesh_vertices(obj)))
            else:
                carried.append((obj.name, obj.type, np.array(obj.matrix_world.translation)[None, :]))
        payload["carried"] = carried
        return payload

    def apply(self, context, payload, result, reused):
        if result.transferred_volume is None:
            self.report({"ERROR"}, "this match placed no volume: run Match again")
            return {"CANCELLED"}
        made = []
        for name, kind, points in payload["carried"]:
            moved = transfer_points(result, points)
            original = bpy.data.objects[name]
            obj = original.copy()
            obj.name = f"{name}_in_{payload['target']}"
            if kind == "MESH":
                obj.data = original.data.copy()  # UVs, groups and materials kept; the original untouched
                obj.data.vertices.foreach_set("co", moved.astype(np.float32).ravel())
                obj.data.update()
                obj.matrix_world = ((1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1))  # world positions
                obj.parent = None
            else:
                obj.parent = None
                m = obj.matrix_world.copy()
                m.translation = moved[0]
                obj.matrix_world = m
            context.scene.collection.objects.link(obj)
            made.append(obj.name)
        self.report({"INFO"}, f"carried {len(made)} object(s) into {payload['target']}: {', '.join(made)}")
        return {"FINISHED"}


def source_armature(obj):
    """The Armature object deforming ``obj`` (its first Armature modifier with an object), or None."""
    for mod in obj.modifiers:
        if mod.type == "ARMATURE" and mod.object is not None and mod.object.type == "ARMATURE":
            return mod.object
    return None


def _bone_data(arm_obj) -> dict:
    """World-space heads, tails and z axes (for the roll) of an armature's bones, with their hierarchy."""
    world = np.array(arm_obj.matrix_world)
    bones = list(arm_obj.data.bones)
    local = np.array([[*b.head_local, 1.0] for b in bones] + [[*b.tail_local, 1.0] for b in bones])
    ends = (local @ world.T)[:, :3]
    z_axes = np.array([np.array(b.matrix_local)[:3, 2] for b in bones]) @ world[:3, :3].T
    return {"names": [b.name for b in bones], "heads": ends[:len(bones)], "tails": ends[len(bones):],
            "z_axes": z_axes, "parents": [b.parent.name if b.parent else None for b in bones],
            "connected": [bool(b.use_connect) for b in bones], "deform": [bool(b.use_deform) for b in bones],
            "armature": arm_obj.name}


def _group_weights(obj, names: list[str]) -> np.ndarray:
    """(n_vertices, len(names)) weights of the named vertex groups (0 where a vertex is not in a group)."""
    index = {obj.vertex_groups[n].index: j for j, n in enumerate(names) if n in obj.vertex_groups}
    W = np.zeros((len(obj.data.vertices), len(names)))
    for v in obj.data.vertices:  # bpy has no bulk accessor for vertex-group weights
        for g in v.groups:
            j = index.get(g.group)
            if j is not None:
                W[v.index, j] = g.weight
    return W


class VOLFMAPS_OT_transfer_rig(_PairOperator, bpy.types.Operator):
    """Give the target a copy of the source's rig: bones carried through the placed volume (rolls kept), skin
    weights transferred, trusted where the map is consistent and filled smoothly elsewhere, and an Armature
    modifier bound to the new rig. The source and its rig are not changed"""

    bl_idname = "volfmaps.transfer_rig"
    bl_label = "Transfer Rig"
    bl_options = {"REGISTER", "UNDO"}
    writes_target = True

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        source, _ = resolve_pair(context)
        if source_armature(source) is None:
            cls.poll_message_set("The source needs an Armature modifier with an armature object")
            return False
        return True

    def prepare(self, context):
        payload = super().prepare(context)
        source, _ = resolve_pair(context)
        arm = source_armature(source)
        if arm is None:
            raise RuntimeError(f"{source.name} has no Armature modifier with an armature: nothing to transfer")
        bones = _bone_data(arm)
        deform = [n for n, d in zip(bones["names"], bones["deform"]) if d]
        payload.update(bones=bones, deform_names=deform, source_weights=_group_weights(source, deform))
        return payload

    def apply(self, context, payload, result, reused):
        if result.transferred_volume is None:
            self.report({"ERROR"}, "this match placed no volume: turn the volume transfer on and run again")
            return {"CANCELLED"}
        bones = payload["bones"]
        ends = transfer_points(result, np.vstack([bones["heads"], bones["tails"]]))
        n = len(bones["names"])
        weights, reliable = transfer_weights(result, payload["source_weights"])
        target = bpy.data.objects[payload["target"]]
        source_arm = bpy.data.objects[bones["armature"]]
        rig = bpy.data.objects.new(f"{source_arm.name}_on_{target.name}",
                                   bpy.data.armatures.new(f"{source_arm.data.name}_on_{target.name}"))
        context.scene.collection.objects.link(rig)
        previous_active, previous_selected = context.view_layer.objects.active, list(context.selected_objects)
        for obj in previous_selected:
            obj.select_set(False)
        rig.select_set(True)
        context.view_layer.objects.active = rig
        bpy.ops.object.mode_set(mode="EDIT")
        try:
            edit = rig.data.edit_bones
            made = {}
            for j, name in enumerate(bones["names"]):
                eb = edit.new(name)
                eb.head, eb.tail = ends[j].tolist(), ends[n + j].tolist()
                eb.align_roll(bones["z_axes"][j].tolist())
                eb.use_deform = bones["deform"][j]
                made[name] = eb
            for j, name in enumerate(bones["names"]):
                if bones["parents"][j] is not None:
                    made[name].parent = made[bones["parents"][j]]
                    made[name].use_connect = bones["connected"][j]
        finally:
            bpy.ops.object.mode_set(mode="OBJECT")
            rig.select_set(False)
            for obj in previous_selected:
                obj.select_set(True)
            context.view_layer.objects.active = previous_active
        for j, name in enumerate(payload["deform_names"]):
            group = target.vertex_groups.get(name) or target.vertex_groups.new(name=name)
            group.remove(list(range(len(target.data.vertices))))
            column = weights[:, j]
            for i in np.flatnonzero(column > 1e-6):
                group.add([int(i)], float(column[i]), "REPLACE")
        mod = target.modifiers.new("VolFMaps Rig", "ARMATURE")
        mod.object = rig
        self.report({"INFO"}, f"rigged {target.name} with {n} bones ({rig.name}); weights copied on "
                              f"{reliable.mean():.0%} of the vertices, filled smoothly on the rest")
        return {"FINISHED"}


CLASSES = (
    VOLFMAPS_OT_tetrahedralize,
    VOLFMAPS_OT_match,
    VOLFMAPS_OT_transfer_volume,
    VOLFMAPS_OT_transfer_attributes,
    VOLFMAPS_OT_show_correspondence,
    VOLFMAPS_OT_retopologize,
    VOLFMAPS_OT_transfer_objects,
    VOLFMAPS_OT_transfer_rig,
)


register, unregister = bpy.utils.register_classes_factory(CLASSES)
