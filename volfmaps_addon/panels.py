"""The 3D-viewport sidebar tab "VolFMaps"."""

from __future__ import annotations

import bpy

from ..core.metrics import MIRRORED_SHARE
from .landmarks import count_pairs
from .operators import resolve_pair


class VIEW3D_PT_volfmaps(bpy.types.Panel):
    """Volumetric functional maps: pick two meshes, match them, transfer."""

    bl_label = "VolFMaps"
    bl_idname = "VIEW3D_PT_volfmaps"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "VolFMaps"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.volfmaps
        source, target = resolve_pair(context)

        box = layout.box()
        box.label(text="Shapes", icon="MESH_DATA")
        box.prop(settings, "source")
        box.prop(settings, "target")
        if settings.source is None or settings.target is None:
            box.label(text=f"Using selection: {getattr(source, 'name', '-')} -> {getattr(target, 'name', '-')}",
                      icon="INFO")

        box = layout.box()
        box.label(text="Match", icon="SETTINGS")
        box.prop(settings, "preset", text="Quality")
        box.prop(settings, "correspondence")
        clicked, grouped = count_pairs(source, target, settings.landmark_prefix)
        text = f"Landmarks: {clicked} clicked" + (f" + {grouped} from groups" if grouped else "")
        box.label(text=text, icon="EMPTY_SINGLE_ARROW")
        row = box.row(align=True)
        row.operator("volfmaps.place_landmarks", icon="RESTRICT_SELECT_OFF", text="Place")
        row.operator("volfmaps.clear_landmarks", icon="X", text="Clear")
        if settings.correspondence == "landmarks":
            box.prop(settings, "landmark_prefix")

        box = layout.box()
        box.label(text="Run", icon="PLAY")
        box.operator("volfmaps.tetrahedralize", icon="MESH_ICOSPHERE")
        box.operator("volfmaps.match", icon="UV_SYNC_SELECT")
        row = box.row(align=True)
        row.prop(settings, "output_points")
        row.prop(settings, "output_tets")
        box.operator("volfmaps.transfer_volume", icon="OUTLINER_OB_POINTCLOUD")
        box.operator("volfmaps.transfer_objects", icon="OBJECT_DATA")
        box.operator("volfmaps.transfer_rig", icon="ARMATURE_DATA")
        box.operator("volfmaps.transfer_attributes", icon="GROUP_VCOL")
        box.operator("volfmaps.show_correspondence", icon="COLOR")
        box.operator("volfmaps.retopologize", icon="MOD_SHRINKWRAP")

        report = settings.report_dict()
        if report:
            box = layout.box()
            box.label(text="Last result", icon="TEXT")
            if report.get("verdict"):
                good = report["verdict"].startswith("Good")
                box.label(text=report["verdict"], icon="CHECKMARK" if good else "ERROR")
            for key in ("source", "target"):
                if key in report:
                    box.label(text=f"{key}: {report[key]}")
            for stage, seconds in report.get("timings", {}).items():
                box.label(text=f"{stage}: {seconds:.2f} s")
            for key in ("fmap_orthogonality", "fmap_laplacian_commutativity", "map_cycle_distance", "flipped_fraction",
                        "inverted_before_untangling", "surface_orientation_reversed"):
                if report.get(key) is not None:
                    box.label(text=f"{key.replace('_', ' ')}: {report[key]:.3f}")
            if (report.get("surface_orientation_reversed") or 0.0) > MIRRORED_SHARE:
                box.label(text="Partly mirrored: add landmarks or the orientation term", icon="ERROR")
            if report.get("reused"):
                box.label(text="reused the cached correspondence", icon="CHECKMARK")
            for name, info in report.get("tetrahedralize", {}).items():
                box.label(text=f"{name}: {info['tets']} tets")


class VIEW3D_PT_volfmaps_advanced(bpy.types.Panel):
    """The research options: what to match on, bases, map sizes, weights, refinement, cache."""

    bl_label = "Advanced"
    bl_idname = "VIEW3D_PT_volfmaps_advanced"
    bl_parent_id = "VIEW3D_PT_volfmaps"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "VolFMaps"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = context.scene.volfmaps
        layout.prop(settings, "space")
        layout.prop(settings, "edge_length")
        layout.prop(settings, "untangle")
        layout.prop(settings, "basis")
        row = layout.row(align=True)
        row.prop(settings, "n_eigen")
        row.prop(settings, "k_final")
        layout.prop(settings, "k_init")
        if settings.correspondence == "auto":
            layout.prop(settings, "orientation_weight")
        if settings.correspondence in ("auto", "landmarks"):
            layout.prop(settings, "retry_mirrored")
        layout.prop(settings, "zoomout")
        layout.prop(settings, "working_vertices")
        layout.prop(settings, "one_to_one")
        layout.prop(settings, "full_coverage")
        layout.prop(settings, "cache_directory")


CLASSES = (VIEW3D_PT_volfmaps, VIEW3D_PT_volfmaps_advanced)


register, unregister = bpy.utils.register_classes_factory(CLASSES)
