"""Landmarks by clicking: the ray-cast picker, the modal tool driven with scripted clicks and keys, storage on
the objects (save and reload), merging with ``landmark_*`` vertex groups, and a match that keeps the pairs."""

from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


def _module(ext, name):
    return __import__(f"{ext.__name__}.volfmaps_addon.{name}", fromlist=["x"])


@pytest.fixture()
def spheres(ext):
    bpy.ops.wm.read_homefile(use_empty=True)
    _module(ext, "state").clear()
    objects = []
    for name, loc, scale in (("Src", (0, 0, 0), (1, 1, 1)), ("Tgt", (3, 0, 0), (1.3, 1.0, 0.8))):
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, location=loc, scale=scale)
        bpy.context.active_object.name = name
        objects.append(bpy.context.active_object)
    bpy.context.view_layer.update()
    s = bpy.context.scene.volfmaps
    s.source, s.target = objects
    s.correspondence, s.preset, s.n_eigen, s.k_final = "auto", "draft", 40, 30
    return objects


def _world(obj):
    co = np.zeros(3 * len(obj.data.vertices))
    obj.data.vertices.foreach_get("co", co)
    m = np.array(obj.matrix_world)
    return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]


def _spread_vertices(obj, count):
    """Farthest-point samples: vertices far enough apart that a click on one never selects another."""
    p = _world(obj)
    chosen = [0]
    d = np.linalg.norm(p - p[0], axis=1)
    for _ in range(count - 1):
        chosen.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(p - p[chosen[-1]], axis=1))
    return chosen


def _ray_at(obj, vertex):
    """A ray from outside through a vertex, towards the object's centre (the first surface it meets is there)."""
    p, centre = _world(obj)[vertex], np.array(obj.matrix_world.translation)
    origin = centre + 4.0 * (p - centre) / np.linalg.norm(p - centre)
    return origin, centre - origin


def test_picker_snaps_a_ray_to_the_nearest_vertex_in_world_space(ext, spheres):
    landmarks = _module(ext, "landmarks")
    src, tgt = spheres
    picker = landmarks.SurfacePicker({"source": src, "target": tgt})
    top_src, top_tgt = int(np.argmax(_world(src)[:, 2])), int(np.argmax(_world(tgt)[:, 2]))
    hit = picker.cast((0.02, 0.01, 5.0), (0, 0, -1))
    assert hit.role == "source" and hit.vertex == top_src and abs(hit.location[2] - 1.0) < 0.01
    hit = picker.cast((3.02, 0.0, 5.0), (0, 0, -1))
    assert hit.role == "target" and hit.vertex == top_tgt and abs(hit.location[2] - 0.8) < 0.01
    assert picker.cast((10.0, 0.0, 5.0), (0, 0, -1)) is None
    # along the x axis the ray meets the source first, then the target: the nearest wins, roles filter
    assert picker.cast((-5, 0, 0), (1, 0, 0)).role == "source"
    assert picker.cast((-5, 0, 0), (1, 0, 0), roles=("target",)).role == "target"


class Event(SimpleNamespace):
    def __init__(self, type, value="PRESS", ray=None, ctrl=False):
        super().__init__(type=type, value=value, ray=ray, ctrl=ctrl, oskey=False,
                         mouse_region_x=0, mouse_region_y=0)


class Context:
    def __init__(self):
        self.area = None
        self.window_manager = SimpleNamespace(handlers=[], modal_handler_add=lambda op: self.window_manager
                                              .handlers.append(op))

    def __getattr__(self, name):
        return getattr(bpy.context, name)


def _tool(ext):
    operator = _module(ext, "landmark_tool").VOLFMAPS_OT_place_landmarks

    class Tool:
        invoke, modal, _status, _end, _hit, _finish = (operator.invoke, operator.modal, operator._status,
                                                       operator._end, operator._hit, operator._finish)
        real_ray = operator.ray_from_event

        def __init__(self):
            self.reports = []

        def report(self, kind, text):
            self.reports.append((set(kind), text))

        @staticmethod
        def ray_from_event(context, event):
            return event.ray

    return Tool()


def test_clicks_drags_deletes_undo_and_enter_store_the_pairs(ext, spheres):
    landmarks = _module(ext, "landmarks")
    src, tgt = spheres
    v, w = _spread_vertices(src, 6), _spread_vertices(tgt, 6)
    context, tool = Context(), _tool(ext)

    def click(obj, vertex, kind="LEFTMOUSE", value="PRESS"):
        return tool.modal(context, Event(kind, value, ray=_ray_at(obj, vertex)))

    assert tool.invoke(context, Event("LEFTMOUSE")) == {"RUNNING_MODAL"}
    assert context.window_manager.handlers == [tool]
    assert tool.real_ray(context, Event("LEFTMOUSE")) is None  # no 3D view here: no ray, clicks pass through
    assert tool.modal(context, Event("WHEELUPMOUSE")) == {"PASS_THROUGH"}  # navigation goes to the view
    click(src, v[0])
    click(src, v[1])  # a second source click moves the point still waiting for its partner
    click(tgt, w[0])
    click(tgt, w[1])
    click(src, v[2])
    click(src, v[3])
    click(tgt, w[3])
    assert tool.edits.points == {"source": [v[1], v[2], v[3]], "target": [w[0], w[1], w[3]]}
    assert tool.modal(context, Event("X")) == {"RUNNING_MODAL"}  # the selected pair (the last) goes
    assert tool.edits.points == {"source": [v[1], v[2]], "target": [w[0], w[1]]}
    tool.modal(context, Event("Z", ctrl=True))
    assert tool.edits.points == {"source": [v[1], v[2], v[3]], "target": [w[0], w[1], w[3]]}
    # press on the second source marker, drag it to another vertex, release
    click(src, v[2])
    click(src, v[4], kind="MOUSEMOVE", value="NOTHING")
    click(src, v[4], value="RELEASE")
    assert tool.edits.points["source"] == [v[1], v[4], v[3]]
    markers = tool.edits.markers(tool.picker)
    assert [label for _, label, _ in markers] == ["1", "2", "3"] * 2
    np.testing.assert_allclose(markers[1][0], _world(src)[v[4]], atol=1e-5)
    assert landmarks.stored_landmarks(src) == []  # nothing is written before Enter
    assert tool.modal(context, Event("RET")) == {"FINISHED"}
    assert landmarks.stored_landmarks(src) == [v[1], v[4], v[3]]
    assert landmarks.stored_landmarks(tgt) == [w[0], w[1], w[3]]
    assert bpy.context.scene.volfmaps.correspondence == "landmarks"

    # Esc leaves the stored pairs as they were
    tool = _tool(ext)
    tool.invoke(context, Event("LEFTMOUSE"))
    click(src, v[5])
    click(tgt, w[5])
    tool.modal(context, Event("X"))
    tool.modal(context, Event("X"))
    assert tool.modal(context, Event("ESC")) == {"CANCELLED"}
    assert landmarks.stored_landmarks(src) == [v[1], v[4], v[3]]


def test_stored_pairs_survive_save_and_reload_and_join_the_vertex_groups(ext, spheres, tmp_path):
    landmarks = _module(ext, "landmarks")
    src, tgt = spheres
    landmarks.store_landmarks(src, [5, 6, 7])
    landmarks.store_landmarks(tgt, [15, 16])  # the third click has no partner: left out
    src.vertex_groups.new(name="landmark_nose").add([30], 1.0, "REPLACE")
    tgt.vertex_groups.new(name="landmark_nose").add([31], 1.0, "REPLACE")
    src.vertex_groups.new(name="landmark_dup").add([5], 1.0, "REPLACE")  # vertex 5 is paired already
    tgt.vertex_groups.new(name="landmark_dup").add([40], 1.0, "REPLACE")
    path = str(tmp_path / "pairs.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    src, tgt = bpy.data.objects["Src"], bpy.data.objects["Tgt"]
    np.testing.assert_array_equal(landmarks.landmark_pairs(src, tgt, "landmark"), [[5, 15], [6, 16], [30, 31]])
    assert landmarks.count_pairs(src, tgt, "landmark") == (2, 2)
    bpy.ops.volfmaps.clear_landmarks()
    assert landmarks.stored_landmarks(src) == [] and landmarks.stored_landmarks(tgt) == []
    assert len(src.vertex_groups) == 2  # the groups stay


def test_stale_or_missing_landmarks_give_clear_errors(ext, spheres):
    landmarks = _module(ext, "landmarks")
    src, tgt = spheres
    with pytest.raises(landmarks.BlenderInputError, match="Place Landmarks"):
        landmarks.landmark_pairs(src, tgt, "landmark")
    landmarks.store_landmarks(src, [3, 100000])
    landmarks.store_landmarks(tgt, [4, 5])
    with pytest.raises(landmarks.BlenderInputError, match="landmark 2 of 'Src'.*Clear the landmarks"):
        landmarks.landmark_pairs(src, tgt, "landmark")
    with pytest.raises(RuntimeError, match="interactive"):  # background runs execute, not the modal tool
        bpy.ops.volfmaps.place_landmarks()


def test_match_keeps_the_clicked_pairs(ext, spheres):
    landmarks, state = _module(ext, "landmarks"), _module(ext, "state")
    src, tgt = spheres
    chosen = _spread_vertices(src, 5)
    landmarks.store_landmarks(src, chosen)
    landmarks.store_landmarks(tgt, chosen)  # same ico sphere numbering: the true partners
    bpy.context.scene.volfmaps.correspondence = "landmarks"
    assert bpy.ops.volfmaps.match() == {"FINISHED"}
    result = state.MATCHES[("Src", "Tgt")].result
    np.testing.assert_array_equal(result.surface_map[chosen], chosen)
    # the whole map follows: same numbering, so most target vertices map to themselves or a neighbour
    error = np.linalg.norm(_world(src)[result.surface_map] - _world(src), axis=1)
    assert np.mean(error) < 0.1
