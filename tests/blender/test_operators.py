"""shgrad.bake / shgrad.clear end to end in background mode, on scenes built with bpy."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _ui_helpers as H  # noqa: E402  (a plain module beside the tests, not a package)
from shgrad_addon.core import Cancelled, sh_eval  # noqa: E402
from shgrad_addon.core.transfer import diffuse_transfer  # noqa: E402


@pytest.fixture
def scene():
    return H.build_scene()


def _state():
    from shgrad_addon.blender import state
    return state


def test_bake_operator_gives_radiance_that_matches_exact_evaluation(scene):
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    preview = _state().get(scene.name)
    c = preview.collected
    assert preview.radiance.shape == (len(c.receivers), 3)
    assert np.all(np.isfinite(preview.radiance))
    assert preview.radiance.max() > 0
    # independent check: exact SH evaluation at every 7th vertex, shaded with the same order
    plan = preview.plan
    idx = np.arange(0, len(c.receivers), 7)
    kept = c.lights.subset(plan.kept)
    coeffs = sh_eval(c.receivers.positions[idx], kept, plan.order, gradients=False)
    exact = np.einsum("kic,kic->kc", coeffs, diffuse_transfer(c.receivers.normals[idx], c.receivers.albedo[idx],
                                                              plan.order))
    rel = np.linalg.norm(preview.radiance[idx] - exact) / np.linalg.norm(exact)
    assert rel <= plan.tolerance, rel
    # the panel's numbers are there
    assert preview.bake_seconds > 0 and plan.nodes > 0 and plan.memory_bytes > 0
    level, text = _state().message(scene.name)
    assert level == 'INFO' and "baked 4 of 4 lights" in text


def test_fixed_order_and_grid_detail_reach_the_plan(scene):
    scene.shgrad.order_mode = 'FIXED'
    scene.shgrad.order = 3
    scene.shgrad.grid_detail = 8
    bpy.ops.shgrad.bake()
    plan = _state().get(scene.name).plan
    assert plan.order == 3
    assert max(plan.shape) <= 8


def test_a_cancelled_bake_leaves_the_previous_preview_bitwise(scene):
    from shgrad_addon.blender import baking
    bpy.ops.shgrad.bake()
    before = _state().get(scene.name)
    snapshot = before.radiance.copy()
    bpy.data.objects["Area"].data.energy = 400.0   # a different scene, so a finished bake would differ
    bpy.context.view_layer.update()
    after_edit = _state().get(scene.name).radiance.copy()   # the live handler followed the edit

    # a job cancelled before it starts
    collected, settings = baking.collect_for_bake(scene)
    job = baking.state.BakeJob(collected, settings)
    job.cancel()
    baking.running[scene.name] = job
    job.run()
    assert isinstance(job.error, Cancelled) and job.result is None
    level, _ = baking.finish_bake(scene, job)
    assert level == 'CANCELLED'
    kept = _state().get(scene.name)
    assert kept is before and np.array_equal(kept.radiance, after_edit)
    assert scene.name not in baking.running

    # a job cancelled while the worker thread runs the native bake
    job = baking.start_job(scene, collected, settings, threaded=True)
    while job.phase != "baking" and not job.done():
        pass
    job.cancel()
    job.join(30)
    assert job.done()
    level, _ = baking.finish_bake(scene, job)
    if level == 'CANCELLED':   # the tiny bake may have finished before the cancel landed
        assert _state().get(scene.name) is before
        assert np.array_equal(_state().get(scene.name).radiance, after_edit)
    assert not np.array_equal(snapshot, after_edit)


def test_a_cancel_mid_bake_stops_the_native_work(scene):
    """A bigger floor, cancelled as soon as the native grid evaluation reports progress."""
    from shgrad_addon.blender import baking
    scene = H.build_scene(floor_cuts=120, quads=3)
    bpy.ops.shgrad.bake()
    before = _state().get(scene.name)
    snapshot = before.radiance.copy()
    scene.shgrad.order_mode = 'FIXED'
    scene.shgrad.order = 12        # much more native work than the first bake
    collected, settings = baking.collect_for_bake(scene)
    job = baking.start_job(scene, collected, settings, threaded=True)
    while not job.done() and not (job.phase == "baking" and job.job.progress > 0):
        pass
    job.cancel()
    job.join(60)
    assert job.done()
    level, message = baking.finish_bake(scene, job)
    assert level == 'CANCELLED', message
    assert _state().get(scene.name) is before
    assert np.array_equal(before.radiance, snapshot)


def test_a_bake_abandoned_by_a_file_load_is_never_installed(scene):
    from shgrad_addon.blender import baking, handlers
    collected, settings = baking.collect_for_bake(scene)
    job = baking.start_job(scene, collected, settings, threaded=True)
    handlers.on_load_pre()            # what loading a file does while a bake runs: stop and wait
    assert job.done() and scene.name not in baking.running
    level, _ = baking.finish_bake(scene, job)
    assert level == 'CANCELLED' and _state().get(scene.name) is None


def test_a_scene_without_lights_reports_an_error_and_keeps_the_preview(scene):
    bpy.ops.shgrad.bake()
    before = _state().get(scene.name)
    snapshot = before.radiance.copy()
    for name in ("Glow0", "Glow1", "Glow2", "Area"):
        bpy.data.objects.remove(bpy.data.objects[name])
    narrow = bpy.data.lights.new("Narrow", 'AREA')
    narrow.spread = 1.0                                        # a narrow spread: not previewed
    scene.collection.objects.link(bpy.data.objects.new("Narrow", narrow))
    bpy.context.view_layer.update()
    with pytest.raises(RuntimeError, match="no previewable lights"):
        bpy.ops.shgrad.bake()
    kept = _state().get(scene.name)
    assert kept is before and np.array_equal(kept.radiance, snapshot)
    level, text = _state().message(scene.name)
    assert level == 'ERROR' and "no previewable lights" in text


def test_a_light_with_nan_coordinates_is_named_and_the_preview_kept(scene):
    bpy.ops.shgrad.bake()
    before = _state().get(scene.name)
    snapshot = before.radiance.copy()
    scene.shgrad.live_update = False   # the bake's own check, not the live handler's
    bpy.data.objects["Glow1"].location.x = float("nan")
    bpy.context.view_layer.update()
    try:
        bpy.ops.shgrad.bake()
    except RuntimeError as exc:
        assert "Glow1" in str(exc)
    else:  # collect may leave a non-finite light out instead of refusing the scene: then it must say so
        preview = _state().get(scene.name)
        assert any(name == "Glow1" for name, _ in preview.light_left_out)
        assert np.all(np.isfinite(preview.radiance))
        return
    kept = _state().get(scene.name)
    assert kept is before and np.array_equal(kept.radiance, snapshot)


def test_clear_removes_the_preview_and_polls_follow(scene):
    assert not bpy.ops.shgrad.clear.poll()        # nothing to clear yet
    assert bpy.ops.shgrad.bake.poll()
    bpy.ops.shgrad.bake()
    assert bpy.ops.shgrad.clear.poll()
    from shgrad_addon.blender import overlay
    assert overlay.is_enabled()                   # a preview to show: the draw handler is in
    assert bpy.ops.shgrad.clear() == {'FINISHED'}
    assert _state().get(scene.name) is None
    assert not overlay.is_enabled()               # and out again, GPU objects dropped
    assert not bpy.ops.shgrad.clear.poll()


def test_bake_poll_refuses_while_a_bake_runs(scene):
    from shgrad_addon.blender import baking
    baking.running[scene.name] = object()
    try:
        assert not bpy.ops.shgrad.bake.poll()
        assert not bpy.ops.shgrad.clear.poll()
    finally:
        baking.running.pop(scene.name)
    assert bpy.ops.shgrad.bake.poll()


def test_preview_toggle_adds_and_removes_the_draw_handler(scene):
    from shgrad_addon.blender import overlay
    bpy.ops.shgrad.bake()
    assert overlay.is_enabled()
    scene.shgrad.show_preview = False
    assert not overlay.is_enabled()
    scene.shgrad.show_preview = True
    assert overlay.is_enabled()


def test_operators_have_labels_and_descriptions_for_search():
    H.register_addon()
    for op in (bpy.ops.shgrad.bake, bpy.ops.shgrad.clear):
        rna = op.get_rna_type()
        assert rna.name and rna.description


def test_panel_shows_settings_buttons_and_what_the_plan_decided(scene):
    before = H.draw_panel()
    assert "op shgrad.bake" in before and "No preview baked" in before
    bpy.ops.object.light_add(type='POINT', location=(0, 0, 3))
    narrow = bpy.data.lights.new("Narrow", 'AREA')
    narrow.spread = 1.0                                       # a narrow spread: not previewed
    scene.collection.objects.link(bpy.data.objects.new("Narrow", narrow))
    bpy.context.view_layer.update()
    bpy.ops.shgrad.bake()
    text = "\n".join(H.draw_panel())
    for prop in ("order_mode", "order", "tolerance", "grid_detail", "show_preview", "exposure"):
        assert f"prop {prop}" in text
    assert "Lights: 5 found, 5 previewed, 1 objects left out" in text
    assert "by type: 4 polygons (emissive faces, area lights), 1 point" in text
    assert "Narrow" in text                       # listed as not previewed, with the reason
    for word in ("Grid:", "Memory:", "Bake:", "Estimated error:", "SH order"):
        assert word in text


def test_panel_says_how_many_glossy_vertices_there_are_and_where_their_coefficients_are_interpolated(scene):
    from shgrad_addon.blender import overlay
    from shgrad_addon.core import glossy

    floor = bpy.data.objects["Floor"]
    mat = bpy.data.materials.new("Metal")   # (node-based by default in Blender 5)
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Metallic"].default_value = 0.8
    bsdf.inputs["Roughness"].default_value = 0.4
    floor.data.materials.append(mat)
    bpy.context.view_layer.update()
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    bake = _state().get(scene.name).bake
    lines = [t for t in H.draw_panel() if t.startswith("Glossy:")]
    assert lines == [f"Glossy: {len(bake.glossy.index)} vertices at {glossy.draw_order(bake, None)} bands, "
                     f"interpolated {overlay.glossy_interpolation_label()}"]
    assert overlay.glossy_interpolation_label().startswith(("on the CPU", "on the GPU"))
    # the whole floor is glossy metal: its vertices and the sample points refinement added to it
    rows = next(r for r in _state().get(scene.name).collected.receiver_objects if r[0] == "Floor")
    assert len(bake.glossy.index) == rows[2] >= len(floor.data.vertices)
