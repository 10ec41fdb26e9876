"""The viewport tool that places landmark pairs by clicking, and the operator that clears them.

Click a point on one mesh, then its partner on the other; each click snaps to the nearest vertex of the
triangle under the cursor. Numbered markers are drawn on both meshes (orange: source, blue: target, white:
selected, grey: waiting for its partner). Click a marker and drag to move it; X or Delete removes the
selected pair (else the last click); Ctrl+Z undoes the last edit; Enter or Space keeps the pairs; Esc or a
right click leaves the objects as they were. Navigation (middle mouse, wheel, numpad) passes through.
"""

from __future__ import annotations

import bpy
import numpy as np

from .landmarks import SurfacePicker, store_landmarks, stored_landmarks
from .operators import poll_pair, resolve_pair

ROLES = ("source", "target")
COLOURS = {"source": (1.0, 0.55, 0.1, 1.0), "target": (0.2, 0.6, 1.0, 1.0),
           "selected": (1.0, 1.0, 1.0, 1.0), "unpaired": (0.6, 0.6, 0.6, 1.0)}
HELP = ("Click the source, then its partner on the target | drag a marker: move | X: delete | "
        "Ctrl+Z: undo | Enter: done | Esc: cancel")
NAVIGATION = {"MIDDLEMOUSE", "WHEELUPMOUSE", "WHEELDOWNMOUSE", "TRACKPADPAN", "TRACKPADZOOM", "MOUSEROTATE",
              "NDOF_MOTION", "NUMPAD_0", "NUMPAD_1", "NUMPAD_2", "NUMPAD_3", "NUMPAD_4", "NUMPAD_5", "NUMPAD_6",
              "NUMPAD_7", "NUMPAD_8", "NUMPAD_9", "NUMPAD_PERIOD", "NUMPAD_PLUS", "NUMPAD_MINUS"}


class LandmarkEdits:
    """The pairs being edited: a vertex list per role, a selection, and an undo history.

    Entry ``k`` of ``points['source']`` pairs with entry ``k`` of ``points['target']``; at most one side is
    one entry longer (a click waiting for its partner).
    """

    def __init__(self, source: list[int], target: list[int]):
        m = min(len(source), len(target))
        self.points = {"source": list(source[:m]), "target": list(target[:m])}
        self.selected: tuple[str, int] | None = None
        self.history: list[dict[str, list[int]]] = []

    def _snapshot(self) -> None:
        self.history.append({r: list(p) for r, p in self.points.items()})

    def pairs(self) -> int:
        """Complete pairs."""
        return min(len(p) for p in self.points.values())

    def add(self, role: str, vertex: int) -> None:
        """A click on ``role``: a new point, or a new place for this side's point still waiting for a partner."""
        other = "target" if role == "source" else "source"
        self._snapshot()
        mine = self.points[role]
        if len(mine) > len(self.points[other]):
            mine[-1] = vertex
        else:
            mine.append(vertex)
        self.selected = (role, len(mine) - 1)

    def marker_near(self, role: str, location, picker: SurfacePicker) -> int | None:
        """Index of this side's marker within the pick radius of ``location``, or None."""
        points = self.points[role]
        if not points:
            return None
        d = np.linalg.norm(picker.vertices[role][points] - np.asarray(location), axis=1)
        k = int(np.argmin(d))
        return k if d[k] <= picker.pick_radius(role) else None

    def begin_move(self, role: str, index: int) -> None:
        """Select a marker to drag (one undo step for the whole drag)."""
        self._snapshot()
        self.selected = (role, index)

    def move(self, vertex: int) -> None:
        """Put the selected marker on ``vertex``."""
        if self.selected is not None:
            role, k = self.selected
            self.points[role][k] = vertex

    def delete(self) -> None:
        """Remove the selected pair (both sides), else the last click."""
        self._snapshot()
        if self.selected is not None:
            _, k = self.selected
            for p in self.points.values():
                if k < len(p):
                    del p[k]
        else:
            longest = max(ROLES, key=lambda r: len(self.points[r]))
            if self.points[longest]:
                self.points[longest].pop()
        self.selected = None

    def undo(self) -> bool:
        """Go back one edit; False when there is nothing to undo."""
        if not self.history:
            return False
        self.points = self.history.pop()
        self.selected = None
        return True

    def markers(self, picker: SurfacePicker) -> list[tuple[tuple[float, float, float], str, tuple]]:
        """(world position, label, RGBA colour) of every marker, in drawing order."""
        out = []
        n = self.pairs()
        for role in ROLES:
            for k, vertex in enumerate(self.points[role]):
                colour = COLOURS["selected" if self.selected == (role, k) else role if k < n else "unpaired"]
                out.append((tuple(picker.position(role, vertex)), str(k + 1), colour))
        return out


def _view_region(area):
    """(the 3D view's WINDOW region, its RegionView3D) of ``area``, or (None, None)."""
    if area is None or area.type != "VIEW_3D":
        return None, None
    region = next((r for r in area.regions if r.type == "WINDOW"), None)
    return region, area.spaces.active.region_3d


def _draw_points(tool) -> None:
    import gpu
    from gpu_extras.batch import batch_for_shader

    markers = tool.edits.markers(tool.picker)
    if not markers:
        return
    try:
        shader = gpu.shader.from_builtin("POINT_UNIFORM_COLOR")
        sized = True
    except (ValueError, SystemError):
        shader, sized = gpu.shader.from_builtin("UNIFORM_COLOR"), False
        gpu.state.point_size_set(12.0)
    gpu.state.depth_test_set("NONE")
    for position, _label, colour in markers:
        batch = batch_for_shader(shader, "POINTS", {"pos": [position]})
        shader.bind()
        shader.uniform_float("color", colour)
        if sized:
            shader.uniform_float("size", 12.0)
        batch.draw(shader)


def _draw_labels(tool) -> None:
    import blf
    from bpy_extras import view3d_utils

    region, rv3d = bpy.context.region, bpy.context.region_data
    font = 0
    blf.size(font, 16)
    for position, label, colour in tool.edits.markers(tool.picker):
        xy = view3d_utils.location_3d_to_region_2d(region, rv3d, position)
        if xy is None:
            continue
        blf.color(font, *colour)
        blf.position(font, xy[0] + 8, xy[1] + 8, 0)
        blf.draw(font, label)


class VOLFMAPS_OT_place_landmarks(bpy.types.Operator):
    """Click pairs of matching points on the source and the target (landmarks the match must keep)"""

    bl_idname = "volfmaps.place_landmarks"
    bl_label = "Place Landmarks"
    bl_options = {"REGISTER", "UNDO"}

    def ray_from_event(self, context, event):
        """(origin, direction) in world space of the ray under the mouse, or None outside the 3D view.

        The tool is started from the sidebar, so the context's region is the sidebar's: the ray is cast in
        the view's own WINDOW region, from the mouse position relative to it."""
        from bpy_extras import view3d_utils

        region, rv3d = self._view
        if region is None:
            return None
        coord = (event.mouse_x - region.x, event.mouse_y - region.y)
        if not (0 <= coord[0] < region.width and 0 <= coord[1] < region.height):
            return None
        return (view3d_utils.region_2d_to_origin_3d(region, rv3d, coord),
                view3d_utils.region_2d_to_vector_3d(region, rv3d, coord))

    poll = classmethod(poll_pair)

    def execute(self, context):
        self.report({"ERROR"}, "Place Landmarks is interactive: run it from the VolFMaps panel in a 3D viewport. "
                               "In scripts, set the objects' 'volfmaps_landmarks' lists or use landmark_* vertex "
                               "groups")
        return {"CANCELLED"}

    def invoke(self, context, event):
        source, target = resolve_pair(context)
        self.objects = {"source": source, "target": target}
        self.picker = SurfacePicker(self.objects)
        self.edits = LandmarkEdits(stored_landmarks(source), stored_landmarks(target))
        self.dragging = False
        self._handles = []
        self._view = _view_region(context.area)
        if self._view[0] is None and not bpy.app.background:
            self.report({"WARNING"}, "Place Landmarks works in a 3D viewport: start it from the VolFMaps tab there")
            return {"CANCELLED"}
        if self._view[0] is not None and not bpy.app.background:
            space = bpy.types.SpaceView3D
            self._handles = [
                ("WINDOW", space.draw_handler_add(_draw_points, (self,), "WINDOW", "POST_VIEW")),
                ("WINDOW", space.draw_handler_add(_draw_labels, (self,), "WINDOW", "POST_PIXEL")),
            ]
        self._status(context)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _status(self, context, text: str | None = None) -> None:
        if context.area is not None:
            context.area.header_text_set(
                text or f"Landmarks: {self.edits.pairs()} pairs | {HELP}")
            context.area.tag_redraw()

    def _end(self, context) -> None:
        for _region, handle in self._handles:
            bpy.types.SpaceView3D.draw_handler_remove(handle, "WINDOW")
        self._handles = []
        if context.area is not None:
            context.area.header_text_set(None)
            context.area.tag_redraw()

    def _hit(self, context, event, roles=None):
        ray = self.ray_from_event(context, event)
        return None if ray is None else self.picker.cast(*ray, roles=roles)

    def modal(self, context, event):
        if event.type in NAVIGATION:
            return {"PASS_THROUGH"}
        if event.type == "LEFTMOUSE" and event.value == "PRESS":
            if self.ray_from_event(context, event) is None:
                return {"PASS_THROUGH"}  # outside the view: the sidebar's buttons keep working
            hit = self._hit(context, event)
            if hit is not None:
                near = self.edits.marker_near(hit.role, hit.location, self.picker)
                if near is not None:
                    self.edits.begin_move(hit.role, near)
                    self.dragging = True
                else:
                    self.edits.add(hit.role, hit.vertex)
            self._status(context)
            return {"RUNNING_MODAL"}
        if event.type == "MOUSEMOVE" and self.dragging:
            hit = self._hit(context, event, roles=(self.edits.selected[0],))
            if hit is not None:
                self.edits.move(hit.vertex)
            self._status(context)
            return {"RUNNING_MODAL"}
        if event.type == "LEFTMOUSE" and event.value == "RELEASE":
            self.dragging = False
            return {"RUNNING_MODAL"}
        if event.value != "PRESS":
            return {"RUNNING_MODAL"}
        if event.type in {"X", "DEL"}:
            self.edits.delete()
        elif event.type == "Z" and (event.ctrl or getattr(event, "oskey", False)):
            self.edits.undo()
        elif event.type in {"RET", "NUMPAD_ENTER", "SPACE"}:
            return self._finish(context)
        elif event.type in {"ESC", "RIGHTMOUSE"}:
            self._end(context)
            self.report({"INFO"}, "landmarks left as they were")
            return {"CANCELLED"}
        self._status(context)
        return {"RUNNING_MODAL"}

    def _finish(self, context):
        self._end(context)
        n = self.edits.pairs()
        for role, obj in self.objects.items():
            store_landmarks(obj, self.edits.points[role][:n])
        settings = context.scene.volfmaps
        if n:
            settings.correspondence = "landmarks"
        self.report({"INFO"}, f"{n} landmark pairs on {self.objects['source'].name} -> "
                              f"{self.objects['target'].name}" + ("; Match now uses them" if n else ""))
        return {"FINISHED"}


class VOLFMAPS_OT_clear_landmarks(bpy.types.Operator):
    """Remove the clicked landmarks of the source and the target (vertex groups are kept)"""

    bl_idname = "volfmaps.clear_landmarks"
    bl_label = "Clear Landmarks"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        source, target = resolve_pair(context)
        return any(obj is not None and stored_landmarks(obj) for obj in (source, target))

    def execute(self, context):
        source, target = resolve_pair(context)
        for obj in (source, target):
            if obj is not None:
                store_landmarks(obj, [])
        self.report({"INFO"}, "clicked landmarks removed")
        return {"FINISHED"}


CLASSES = (VOLFMAPS_OT_place_landmarks, VOLFMAPS_OT_clear_landmarks)


register, unregister = bpy.utils.register_classes_factory(CLASSES)
