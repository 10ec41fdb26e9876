"""The interactive path of the long-running operators: ``invoke`` starts a worker, ``modal`` drains it on timer
ticks, Esc cancels.

Background Blender (the bpy wheel) has no event loop and runs ``invoke`` as ``execute``, so these tests drive
the operators' own ``invoke`` and ``modal`` with scripted events: a window manager and a workspace that record
what the status bar would show, and TIMER / ESC events.
"""

import time
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")


class WindowManager:
    def __init__(self):
        self.timers, self.progress, self.handlers, self.ended = [], [], [], False

    def event_timer_add(self, step, window=None):
        self.timers.append(step)
        return "timer"

    def event_timer_remove(self, timer):
        self.timers.remove(0.1)

    def progress_begin(self, low, high):
        self.progress.append(low)

    def progress_update(self, value):
        self.progress.append(value)

    def progress_end(self):
        self.ended = True

    def modal_handler_add(self, operator):
        self.handlers.append(operator)


class Workspace:
    def __init__(self):
        self.status = []

    def status_text_set(self, text):
        self.status.append(text)


class Context:
    """bpy.context with a window, a recording window manager and workspace."""

    def __init__(self):
        self.window, self.window_manager, self.workspace = object(), WindowManager(), Workspace()

    def __getattr__(self, name):
        return getattr(bpy.context, name)


@pytest.fixture()
def driver(ext, monkeypatch):
    """A Match operator object outside Blender's operator machinery, in a scene with two ico spheres."""
    ops = __import__(f"{ext.__name__}.volfmaps_addon.operators", fromlist=["x"])
    jobs = __import__(f"{ext.__name__}.volfmaps_addon.jobs", fromlist=["x"])
    state = __import__(f"{ext.__name__}.volfmaps_addon.state", fromlist=["x"])
    monkeypatch.setattr(jobs, "bpy", SimpleNamespace(app=SimpleNamespace(background=False)))
    bpy.ops.wm.read_homefile(use_empty=True)
    state.clear()
    for name, loc, scale in (("Src", (0, 0, 0), (1, 1, 1)), ("Tgt", (3, 0, 0), (1.3, 1.0, 0.8))):
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, location=loc, scale=scale)
        bpy.context.active_object.name = name
    s = bpy.context.scene.volfmaps
    s.source, s.target = bpy.data.objects["Src"], bpy.data.objects["Tgt"]
    s.correspondence, s.preset, s.n_eigen, s.k_final = "auto", "draft", 40, 30

    class Match(ops._PairOperator):
        apply = ops.VOLFMAPS_OT_match.apply

        def __init__(self):
            self.reports = []

        def report(self, kind, text):
            self.reports.append((set(kind), text))

    return Match, state


def _tick(operator, context, timeout=300.0):
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        status = operator.modal(context, SimpleNamespace(type="TIMER", value="NOTHING"))
        if status != {"RUNNING_MODAL"}:
            return status
        time.sleep(0.05)
    raise AssertionError("the modal operator did not finish")


def _positions(obj):
    co = np.zeros(3 * len(obj.data.vertices))
    obj.data.vertices.foreach_get("co", co)
    return co


def test_progress_reaches_the_status_bar_and_the_match_lands(driver):
    Match, state = driver
    context, op = Context(), Match()
    assert op.invoke(context, SimpleNamespace(type="LEFTMOUSE", value="PRESS")) == {"RUNNING_MODAL"}
    assert context.window_manager.handlers == [op] and context.window_manager.timers == [0.1]
    # a key other than Esc passes through and changes nothing
    assert op.modal(context, SimpleNamespace(type="A", value="PRESS")) == {"PASS_THROUGH"}
    assert _tick(op, context) == {"FINISHED"}
    shown = [t for t in context.workspace.status if t]
    assert shown and all(t.startswith("VolFMaps: ") and "Esc to cancel" in t for t in shown)
    assert context.workspace.status[-1] is None  # the status bar is given back
    assert context.window_manager.ended and context.window_manager.timers == []
    assert max(context.window_manager.progress) > 0
    assert ("Src", "Tgt") in state.MATCHES
    assert any("matched Src -> Tgt" in text for _, text in op.reports)


def test_esc_cancels_and_changes_nothing(driver):
    Match, state = driver
    before = {o.name: _positions(o) for o in bpy.data.objects}
    report_before = bpy.context.scene.volfmaps.last_report
    context, op = Context(), Match()
    assert op.invoke(context, SimpleNamespace(type="LEFTMOUSE", value="PRESS")) == {"RUNNING_MODAL"}
    assert op.modal(context, SimpleNamespace(type="ESC", value="PRESS")) == {"PASS_THROUGH"}
    assert _tick(op, context, timeout=60.0) == {"CANCELLED"}
    assert any(kind == {"WARNING"} and "cancelled" in text for kind, text in op.reports)
    assert ("Src", "Tgt") not in state.MATCHES
    assert sorted(o.name for o in bpy.data.objects) == sorted(before)
    for o in bpy.data.objects:
        np.testing.assert_array_equal(_positions(o), before[o.name])
    assert bpy.context.scene.volfmaps.last_report == report_before
    assert context.window_manager.ended and context.workspace.status[-1] is None
