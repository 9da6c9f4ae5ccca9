"""Live updates: light edits through the depsgraph handler equal a fresh bake and
evaluate only the changed polygons; receiver edits re-plan; undo, save and
reload never crash and never leave a stale preview."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _ui_helpers as H  # noqa: E402


@pytest.fixture
def scene():
    s = H.build_scene()
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    return s


def _preview(scene):
    from shgrad_addon.blender import state
    return state.get(scene.name)


def _assert_equals_fresh_bake(preview):
    """rebuild() re-evaluates every light from scratch on the same grid: the reference for an update.
    The grid follows edits exactly (a full shade of it equals the fresh bake to 1e-9); the live
    radiance is an incremental shade, within the bake's edit tolerance x RMS of a full one."""
    live = preview.radiance.copy()
    updated = preview.bake.radiance()
    preview.bake.rebuild()
    fresh = preview.bake.radiance()
    scale = np.abs(fresh).max()
    assert np.abs(updated - fresh).max() <= 1e-9 * scale
    rms = float(np.sqrt(np.mean(fresh ** 2)))
    assert np.abs(live - fresh).max() <= preview.bake.incremental_tolerance * rms + 1e-9 * scale


def _edit(fn):
    fn()
    bpy.context.view_layer.update()   # runs depsgraph_update_post, as an edit in the UI would


def test_moving_a_light_updates_only_that_light(scene):
    p = _preview(scene)
    before = p.radiance.copy()
    version = p.radiance_version
    _edit(lambda: setattr(bpy.data.objects["Area"].location, "x", 0.9))
    assert p.updates == 1 and p.radiance_version == version + 1
    assert p.last_update_polygons <= 2          # the old polygon out, the new one in; 3 others untouched
    assert not np.array_equal(before, p.radiance)
    # the handler shades incrementally (here every cell changed beyond the bound: all of them) ...
    assert p.bake.last_shade.touched == len(p.bake.receivers)
    reshaded = [t for t in H.draw_panel() if t.startswith("Reshaded")]
    assert len(reshaded) == 1 and f"{100 * p.bake.last_shade.touched / len(p.bake.receivers):.0f} %" in reshaded[0]
    _assert_equals_fresh_bake(p)                # ... within the edit tolerance of a full shade


def test_changing_strength_and_colour_follows(scene):
    p = _preview(scene)
    _edit(lambda: setattr(bpy.data.objects["Area"].data, "energy", 120.0))
    assert p.last_update_polygons <= 2
    _assert_equals_fresh_bake(p)
    mat = bpy.data.materials["Em1"]
    _edit(lambda: setattr(mat.node_tree.nodes["Emission"].inputs["Strength"], "default_value", 9.0))
    assert p.updates == 2 and p.last_update_polygons <= 2
    _assert_equals_fresh_bake(p)


def test_changing_the_shape_of_an_area_light_follows(scene):
    p = _preview(scene)
    light = bpy.data.objects["Area"].data
    def reshape():
        light.shape = 'RECTANGLE'
        light.size_y = 1.1
    _edit(reshape)
    assert p.updates == 1 and p.last_update_polygons <= 2
    _assert_equals_fresh_bake(p)


def test_deleting_and_adding_lights_follows(scene):
    p = _preview(scene)
    _edit(lambda: bpy.data.objects.remove(bpy.data.objects["Glow0"]))
    assert p.updates == 1 and p.last_update_polygons == 1
    assert len(p.bake.lights) == 3
    _assert_equals_fresh_bake(p)
    def add():
        H.add_quad("Glow9", (0.5, -0.5, 1.1), 0.4, H.emission_material("Em9", (0.2, 1.0, 0.3), 5.0))
    _edit(add)
    assert p.updates == 2 and p.last_update_polygons == 1
    assert len(p.bake.lights) == 4
    _assert_equals_fresh_bake(p)


def test_unrelated_updates_are_ignored_cheaply(scene):
    p = _preview(scene)
    _edit(lambda: setattr(scene, "frame_current", 7))
    _edit(lambda: setattr(scene.shgrad, "exposure", 1.5))
    assert p.updates == 0 and not p.stale


def test_receiver_geometry_change_replans(scene):
    p = _preview(scene)
    floor = bpy.data.objects["Floor"]
    def lift():
        floor.location.z = -0.25
    _edit(lift)
    new = _preview(scene)
    assert new is not p                           # re-planned and re-baked (inline in background mode)
    assert not new.stale
    assert np.allclose(new.collected.receivers.positions[:, 2], -0.25)
    assert new.geometry_version > p.geometry_version


def test_receiver_change_without_auto_rebake_marks_the_preview_stale(scene):
    scene.shgrad.auto_rebake = False
    p = _preview(scene)
    _edit(lambda: setattr(bpy.data.objects["Floor"], "scale", (1.5, 1.0, 1.0)))
    assert _preview(scene) is p and "Receivers changed" in p.stale
    bpy.ops.shgrad.bake()
    assert not _preview(scene).stale


def test_a_bad_light_edit_keeps_the_preview_and_says_why(scene):
    p = _preview(scene)
    snapshot = p.radiance.copy()
    _edit(lambda: setattr(bpy.data.objects["Glow2"].location, "y", float("nan")))
    assert _preview(scene) is p
    if p.stale:   # collect refused the scene: the preview is kept, hidden, and the panel names the light
        assert "Glow2" in p.stale
        assert np.array_equal(p.radiance, snapshot)
    else:         # collect left the bad light out: the preview follows and the panel lists it
        assert any(name == "Glow2" for name, _ in p.light_left_out)
        assert len(p.bake.lights) == 3 and np.all(np.isfinite(p.radiance))
    _edit(lambda: setattr(bpy.data.objects["Glow2"].location, "y", 0.1))
    assert not p.stale and len(p.bake.lights) == 4
    _assert_equals_fresh_bake(p)


def test_undo_handler_rechecks_keys(scene):
    from shgrad_addon.blender import handlers
    p = _preview(scene)
    scene.shgrad.live_update = False              # as if the edit arrived only through undo's data swap
    bpy.data.objects["Area"].location.y = -0.4
    bpy.context.view_layer.update()
    assert p.updates == 0
    handlers.on_undo_redo(scene)
    assert p.updates == 1
    _assert_equals_fresh_bake(p)
    bpy.data.objects["Floor"].location.x = 0.3     # a receiver change seen only at undo: re-bake
    bpy.context.view_layer.update()
    handlers.on_undo_redo(scene)
    assert _preview(scene) is not p


def test_save_and_reload_drop_the_preview(scene, tmp_path):
    from shgrad_addon.blender import overlay, state
    path = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    assert _preview(scene) is not None             # saving keeps the preview
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    assert state.get(scene.name) is None and not state.scene_names()
    assert not overlay.is_enabled()
    assert scene.shgrad.tolerance == pytest.approx(0.01)   # settings were saved with the file
    bpy.context.view_layer.update()                 # handlers stay registered and quiet
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    assert _preview(scene) is not None


def test_light_edit_latency_on_a_moderate_scene(capsys):
    """~40 k receiver vertices, 40 lights: time of the handler for one moved light."""
    scene = H.build_scene(floor_cuts=200, quads=39)
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    p = _preview(scene)
    light = bpy.data.objects["Area"]
    times = []
    for i in range(5):
        t0 = time.perf_counter()
        _edit(lambda: setattr(light.location, "x", 0.1 * i))
        times.append(time.perf_counter() - t0)
    assert p.updates >= 4
    emitter = bpy.data.objects["Glow20"]           # an emissive quad, one light of 40
    _edit(lambda: setattr(emitter.location, "z", emitter.location.z + 0.01))   # a small nudge of it:
    shade = p.bake.last_shade                       # only the cells it changed enough (here: maybe none)
    assert not shade.full and shade.vertices < len(p.collected.receivers) and 0 < shade.skipped < 2.5e-3
    _assert_equals_fresh_bake(p)
    with capsys.disabled():
        print(f"\n[shgrad] light edit: {len(p.collected.receivers)} vertices, {len(p.bake.lights)} lights: "
              f"update() + radiance {1000 * p.last_update_seconds:.1f} ms; view_layer.update() incl. handler "
              f"median {1000 * sorted(times)[2]:.1f} ms")
    assert sorted(times)[2] < 1.0
