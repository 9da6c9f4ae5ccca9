"""shgrad.bake's modal path (invoke, then a window timer driving modal until the worker
ends) and the timer-polled background re-bake, on scenes built with bpy.

Tests run bpy as a module (bpy.app.background is True, no window, no event loop), so
the operator's own invoke/modal/cancel functions are called on a stand-in for the
operator instance with a stand-in window manager, and the TIMER/ESC events are fed by
hand, the way Blender's event loop would. Everything else is real: the bpy data, the
depsgraph and the live handler, the worker thread and its native bake.

An edit "mid-bake" is made while the worker is held at its first step (a gate around
the preview-mesh refinement), so it lands while the job runs whatever the machine's
speed; the live handler skips edits then, and the end of the bake must apply them.
"""
from __future__ import annotations

import inspect
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _ui_helpers as H  # noqa: E402

TIMER = SimpleNamespace(type='TIMER', value='NOTHING')
ESC = SimpleNamespace(type='ESC', value='PRESS')


def _mods():
    from shgrad_addon.blender import baking, state
    from shgrad_addon.blender.operators import bake as bake_op
    return baking, state, bake_op


class _WindowManager:
    """What invoke/modal ask of context.window_manager: the timer, the progress bar, the modal handler."""

    def __init__(self):
        self.timers, self.removed, self.progress, self.handlers = [], [], [], []
        self.progress_range = self.progress_ended = None

    def event_timer_add(self, step, window=None):
        assert window is not None and step > 0
        self.timers.append(object())
        return self.timers[-1]

    def event_timer_remove(self, timer):
        assert timer in self.timers
        self.removed.append(timer)

    def progress_begin(self, lo, hi):
        self.progress_range, self.progress_ended = (lo, hi), False

    def progress_update(self, value):
        self.progress.append(value)

    def progress_end(self):
        self.progress_ended = True

    def modal_handler_add(self, op):
        self.handlers.append(op)


class _Workspace:
    def __init__(self):
        self.status = []

    def status_text_set(self, text):
        self.status.append(text)


def _context():
    """The context Blender hands a modal operator in a window; the scene and depsgraph are the real ones."""
    return SimpleNamespace(scene=bpy.context.scene, window=object(), window_manager=_WindowManager(),
                           workspace=_Workspace(), evaluated_depsgraph_get=bpy.context.evaluated_depsgraph_get)


def _operator():
    """An object with SHGRAD_OT_bake's own methods (a registered Operator cannot be instantiated
    from Python): what Blender would call them on, with report() recorded."""
    _, _, bake_op = _mods()
    methods = {k: v for k, v in vars(bake_op.SHGRAD_OT_bake).items() if inspect.isfunction(v)}
    cls = type("BakeOperator", (), {**methods, "report": lambda self, kind, text: self.reports.append((kind, text))})
    op = cls()
    op.reports = []
    return op


@pytest.fixture
def with_a_window(monkeypatch):
    """bpy as the operator module sees it, but for bpy.app.background: False, so invoke goes modal."""
    _, _, bake_op = _mods()

    class _Bpy:
        app = SimpleNamespace(background=False)

        def __getattr__(self, name):
            return getattr(bpy, name)

    monkeypatch.setattr(bake_op, "bpy", _Bpy())


@pytest.fixture
def gate(monkeypatch):
    """Holds every bake's worker at its first step (refinement) until gate.set()."""
    _, state, _ = _mods()
    event, real = threading.Event(), state.pipeline.preview_mesh

    def held(*args, **kw):
        assert event.wait(60), "the test never let the worker go"
        return real(*args, **kw)

    monkeypatch.setattr(state.pipeline, "preview_mesh", held)
    yield event
    event.set()


def _start(op, ctx):
    assert op.invoke(ctx, TIMER) == {'RUNNING_MODAL'}
    assert ctx.window_manager.handlers == [op] and len(ctx.window_manager.timers) == 1
    baking, _, _ = _mods()
    assert baking.running[ctx.scene.name] is op._job
    return op._job


def _drive(op, ctx, timeout=120.0, each=None):
    """Feeds TIMER events until modal ends (what the window timer does); returns modal's result."""
    end = time.monotonic() + timeout
    while True:
        result = op.modal(ctx, TIMER)
        if result != {'RUNNING_MODAL'}:
            return result
        if each is not None:
            each()
        assert time.monotonic() < end, "the bake never ended"
        time.sleep(0.001)


def _edit(fn):
    fn()
    bpy.context.view_layer.update()   # depsgraph_update_post, as an edit in the UI would run it


def _assert_follows_the_scene_lights(preview):
    """The preview's lights are the scene's as they are now, and its radiance is theirs."""
    baking, state, _ = _mods()
    lights = baking.collect_lights(bpy.context.evaluated_depsgraph_get())[0]
    assert state.light_fingerprint(preview.bake.lights) == state.light_fingerprint(lights)
    assert preview.light_fingerprint == state.light_fingerprint(lights)
    assert not preview.stale, preview.stale
    live = preview.radiance.copy()
    preview.bake.rebuild()                      # every light re-evaluated from scratch on the same grid
    fresh = preview.bake.radiance()
    rms = float(np.sqrt(np.mean(fresh ** 2)))
    assert np.abs(live - fresh).max() <= preview.bake.incremental_tolerance * rms + 1e-9 * np.abs(fresh).max()


def _area_centre(lights):
    """Centre of the Area light's polygon (the only light with 4 vertices above z = 1.4)."""
    starts = np.concatenate([[0], np.cumsum(lights.counts)])
    polys = [lights.vertices[a:b] for a, b in zip(starts[:-1], starts[1:])]
    return next(p.mean(axis=0) for p in polys if p[:, 2].min() > 1.4)


def test_the_timer_drives_a_rising_progress_bar_that_the_panel_shows(with_a_window):
    baking, state, _ = _mods()
    scene = H.build_scene(floor_cuts=120, quads=3)
    scene.shgrad.order_mode = 'FIXED'
    scene.shgrad.order = 12                     # enough native work for many timer ticks
    op, ctx = _operator(), _context()
    job = _start(op, ctx)
    wm = ctx.window_manager
    assert wm.progress_range == (0, 1000) and ctx.workspace.status == ["shgrad: planning  (Esc to cancel)"]
    panel = []

    def look():
        if not job.done():
            panel.extend(t for t in H.draw_panel() if t.startswith("Baking:"))

    assert _drive(op, ctx, each=look) == {'FINISHED'}
    assert wm.progress == sorted(wm.progress) and wm.progress[-1] <= 1000
    assert any(0 < v < 1000 for v in wm.progress), wm.progress
    pcts = [int(t.split("%")[0].split()[-1]) for t in panel]
    assert panel and all(t.endswith("% (Esc cancels)") for t in panel)
    assert any(0 < p < 100 for p in pcts), panel
    assert any(t.startswith("shgrad: baking ") and t.endswith("%  (Esc to cancel)") for t in ctx.workspace.status)
    # the end: timer and bar gone, status cleared, the new preview in, the panel back to its buttons
    assert wm.removed == wm.timers and wm.progress_ended and ctx.workspace.status[-1] is None
    assert scene.name not in baking.running
    assert state.get(scene.name).plan.order == 12
    assert op.reports[-1][0] == {'INFO'} and state.message(scene.name)[0] == 'INFO'
    lines = H.draw_panel()
    assert "op shgrad.bake" in lines and not any(t.startswith("Baking:") for t in lines)


def test_esc_cancels_and_keeps_the_previous_preview_bitwise(with_a_window, gate):
    baking, state, _ = _mods()
    scene = H.build_scene()
    gate.set()
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    gate.clear()
    before = state.get(scene.name)
    snapshot, version = before.radiance.copy(), before.radiance_version
    scene.shgrad.order_mode = 'FIXED'
    scene.shgrad.order = 7                     # a finished bake would differ
    op, ctx = _operator(), _context()
    job = _start(op, ctx)
    assert op.modal(ctx, ESC) == {'RUNNING_MODAL'}
    assert job.cancelled and ctx.workspace.status[-1] == "shgrad: cancelling  (Esc to cancel)"
    assert op.modal(ctx, TIMER) == {'RUNNING_MODAL'}       # still running: the worker is held
    assert ctx.workspace.status[-1] == "shgrad: cancelling  (Esc to cancel)"
    gate.set()
    assert _drive(op, ctx) == {'CANCELLED'}
    kept = state.get(scene.name)
    assert kept is before and kept.radiance_version == version and not kept.stale
    assert kept.radiance.tobytes() == snapshot.tobytes()
    assert kept.plan.order != 7
    assert scene.name not in baking.running and ctx.window_manager.progress_ended
    assert op.reports[-1][0] == {'WARNING'} and "cancelled" in op.reports[-1][1]
    assert state.message(scene.name)[0] == 'CANCELLED'


def test_a_light_moved_during_a_cancelled_bake_is_applied_to_the_kept_preview(with_a_window, gate):
    """The live handler skipped the edit while the bake ran: the kept preview must not show the old light."""
    _, state, _ = _mods()
    scene = H.build_scene()
    gate.set()
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    gate.clear()
    before = state.get(scene.name)
    op, ctx = _operator(), _context()
    _start(op, ctx)
    _edit(lambda: setattr(bpy.data.objects["Area"].location, "x", -0.6))
    assert before.updates == 0                  # skipped: a bake of this scene is in flight
    op.modal(ctx, ESC)
    gate.set()
    assert _drive(op, ctx) == {'CANCELLED'}
    kept = state.get(scene.name)
    assert kept is before and kept.updates == 1
    assert np.isclose(_area_centre(kept.bake.lights)[0], -0.6)
    _assert_follows_the_scene_lights(kept)


def test_a_receiver_moved_during_a_cancelled_bake_marks_the_kept_preview_stale(with_a_window, gate):
    """... and does not re-bake (auto re-bake on): that would undo the user's Esc."""
    baking, state, _ = _mods()
    scene = H.build_scene()
    assert scene.shgrad.auto_rebake
    gate.set()
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    gate.clear()
    before = state.get(scene.name)
    op, ctx = _operator(), _context()
    _start(op, ctx)
    _edit(lambda: setattr(bpy.data.objects["Floor"].location, "z", -0.25))
    op.modal(ctx, ESC)
    gate.set()
    assert _drive(op, ctx) == {'CANCELLED'}
    assert state.get(scene.name) is before and "Receivers changed" in before.stale
    assert scene.name not in baking.running
    assert any(t == before.stale for t in H.draw_panel())


def test_a_light_moved_mid_bake_is_applied_when_the_bake_ends_with_info(with_a_window, gate):
    _, state, _ = _mods()
    scene = H.build_scene()
    op, ctx = _operator(), _context()
    _start(op, ctx)
    _edit(lambda: setattr(bpy.data.objects["Area"].location, "x", -0.6))
    gate.set()
    assert _drive(op, ctx) == {'FINISHED'}
    assert state.message(scene.name)[0] == 'INFO'
    preview = state.get(scene.name)
    assert np.isclose(_area_centre(preview.collected.lights)[0], 0.4)   # baked where it was ...
    assert np.isclose(_area_centre(preview.bake.lights)[0], -0.6)       # ... and moved when installed
    _assert_follows_the_scene_lights(preview)


def test_the_background_rebake_timer_applies_a_light_moved_mid_bake_too(gate):
    """The re-bake the live handler starts (no operator: bpy.app.timers polls it) ends the same way."""
    baking, state, _ = _mods()
    scene = H.build_scene()
    collected, settings = baking.collect_for_bake(scene)
    job = baking.start_job(scene, collected, settings, threaded=True)
    _edit(lambda: setattr(bpy.data.objects["Area"].location, "x", -0.6))
    gate.set()
    end = time.monotonic() + 120
    while baking._poll_background_job(scene.name, job) is not None:   # the timer's calls
        assert time.monotonic() < end
        time.sleep(0.01)
    level, text = state.message(scene.name)
    assert level == 'INFO', text
    preview = state.get(scene.name)
    assert np.isclose(_area_centre(preview.collected.lights)[0], 0.4)
    assert np.isclose(_area_centre(preview.bake.lights)[0], -0.6)
    _assert_follows_the_scene_lights(preview)
