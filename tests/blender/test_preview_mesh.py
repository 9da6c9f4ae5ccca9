"""The preview mesh in the operator path, on a scene built the ordinary way: a 4-vertex
plane floor under an area light is refined before planning, the panel says what was added,
and after a light moves far the re-check refines where the light went (and only then)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import _ui_helpers as H  # noqa: E402
from oracle.lambert import polygon_irradiance  # noqa: E402


@pytest.fixture
def scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    H.register_addon()
    sc = bpy.context.scene
    bpy.ops.mesh.primitive_plane_add(size=8.0)                       # 4 vertices, normal +Z
    light = bpy.data.lights.new("Area", type='AREA')
    light.size, light.energy = 0.5, 200.0
    ob = bpy.data.objects.new("Area", light)
    ob.location = (1.0, 0.5, 1.0)
    sc.collection.objects.link(ob)
    bpy.context.view_layer.update()
    return sc


def _state():
    from shgrad_addon.blender import state
    return state


def _floor_error(preview, light_ob, rng, n=6000):
    """Relative RMS of the preview's interpolated floor radiance against Lambert's formula at
    points drawn uniformly over the floor (the area light as Cycles emits it)."""
    c = preview.collected
    name, first, count = next(r for r in c.receiver_objects if r[0] == "Plane")
    T = c.receiver_triangles.astype(np.int64)
    T = T[(T[:, 0] >= first) & (T[:, 0] < first + count)]
    P = c.receivers.positions
    a = 0.5 * np.linalg.norm(np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]), axis=1)
    ti = rng.choice(len(T), n, p=a / a.sum())
    w = rng.dirichlet([1, 1, 1], n)
    pts = (P[T[ti]] * w[:, :, None]).sum(1)
    got = (preview.radiance[T[ti], 0] * w).sum(1)
    L = c.lights
    poly = L.polygon(0)
    want = 0.8 / np.pi * L.radiance[0, 0] * polygon_irradiance(pts, np.tile([0, 0, 1.0], (n, 1)), poly)
    return float(np.sqrt(np.mean((got - want) ** 2)) / np.sqrt(np.mean(want ** 2)))


def test_a_four_vertex_floor_is_refined_and_the_panel_says_so(scene):
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    preview = _state().get(scene.name)
    r = preview.collected.refinement
    assert r.original_vertices == 4 and r.added > 100
    assert len(preview.radiance) == len(preview.collected.receivers) == 4 + r.added
    err = _floor_error(preview, bpy.data.objects["Area"], np.random.default_rng(0))
    # the order's SH truncation and the grid are in the preview too: the tolerance, with room for them
    assert err < 2 * preview.plan.tolerance, err
    assert any("sample points added" in line for line in H.draw_panel())
    assert any("receivers refined" in n for n in preview.plan.notes)


def test_after_a_light_moves_far_the_recheck_refines_where_it_went(scene):
    from shgrad_addon.blender import baking

    bpy.ops.shgrad.bake()
    first = _state().get(scene.name)
    bpy.data.objects["Area"].location = (-2.5, -2.0, 0.8)
    bpy.context.view_layer.update()                    # the live handler follows the edit
    moved = _state().get(scene.name)
    assert moved is first and moved.updates >= 1
    stale = _floor_error(moved, bpy.data.objects["Area"], np.random.default_rng(1))
    # the re-check once edits pause (its timer, run here by hand: no event loop in background mode)
    baking._refine_due[scene.name] = 0.0
    assert baking.refining(scene.name)
    baking.refine_when_idle(scene.name, threaded=False)
    refined = _state().get(scene.name)
    assert not baking.refining(scene.name)
    assert refined is not first and len(refined.collected.receivers) > len(first.collected.receivers)
    # the first bake's points are kept, object by object (refinement only adds)
    c0, c1 = first.collected, refined.collected
    for (name, f0, n0), (_, f1, n1) in zip(c0.receiver_objects, c1.receiver_objects):
        np.testing.assert_array_equal(c1.receivers.positions[f1:f1 + n0], c0.receivers.positions[f0:f0 + n0])
    err = _floor_error(refined, bpy.data.objects["Area"], np.random.default_rng(1))
    assert err < 2 * refined.plan.tolerance < stale, (err, stale)
    # nothing moved since: the next re-check changes nothing and says so
    baking._refine_due[scene.name] = 0.0
    baking.refine_when_idle(scene.name, threaded=False)
    assert _state().get(scene.name) is refined
    assert "still meet the tolerance" in _state().message(scene.name)[1]


def test_a_material_with_backface_culling_keeps_its_front_and_is_culled_from_behind():
    """Two planes lit from below only (the light under them faces up). The plain one is flipped
    to its lit back, as Cycles shades it; the one whose material has Backface Culling keeps its
    front (unlit) and the headless preview, seen from below, does not draw it."""
    from shgrad_addon.render.camera import Camera
    from shgrad_addon.render.headless import render_preview

    bpy.ops.wm.read_factory_settings(use_empty=True)
    H.register_addon()
    sc = bpy.context.scene
    for name, x, culling in (("Plain", -1.5, False), ("Culled", 1.5, True)):
        bpy.ops.mesh.primitive_plane_add(size=2.5, location=(x, 0.0, 0.0))
        ob = bpy.context.active_object
        ob.name = name
        mat = bpy.data.materials.new(name)
        mat.use_nodes = True
        mat.use_backface_culling = culling
        ob.data.materials.append(mat)
        light = bpy.data.lights.new(f"{name}Light", type='AREA')
        light.size, light.energy = 0.4, 100.0
        lo = bpy.data.objects.new(f"{name}Light", light)
        lo.location, lo.rotation_euler = (x, 0.0, -0.6), (np.pi, 0.0, 0.0)     # facing up
        sc.collection.objects.link(lo)
    bpy.context.view_layer.update()
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    c = _state().get(sc.name).collected
    rad = _state().get(sc.name).radiance
    ranges = {name: (first, count) for name, first, count in c.receiver_objects}
    P, N = c.receivers.positions, c.receivers.normals
    for name in ("Plain", "Culled"):
        first, count = ranges[name]
        rows = slice(first, first + count)
        assert c.receivers.culled[rows].all() == (name == "Culled")
        assert np.all(N[rows, 2] < -0.99) == (name == "Plain")     # flipped to face the light
        lit = rad[rows, 0].max()
        assert (lit > 0.05) == (name == "Plain"), (name, lit)
    # seen from below: the plain plane shows its lit side, the culled one is not drawn at all
    cam = Camera.look_at(eye=(0.0, 0.0, -4.0), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                         type="ORTHO", ortho_scale=8.0, resolution_x=96, resolution_y=64)
    img = render_preview(cam, P, c.receiver_triangles, rad, culled=c.receivers.culled)
    image_x = cam.matrix_world[:3, 0]                       # world direction of the image's +x
    col = lambda x: int((0.5 + x * image_x[0] / 8.0) * 96)  # noqa: E731
    plain, culled = img[32, col(-1.5)], img[32, col(1.5)]
    assert plain[3] == 1.0 and plain[0] > 0
    assert culled[3] == 0.0, culled


def test_a_dense_first_bake_shows_at_once_and_its_preview_mesh_follows(scene, monkeypatch):
    """Above DEFER_PREVIEW_MESH_VERTICES (lowered here to reach the 4-vertex floor) an interactive
    first bake shades the receivers as collected, with no preview-mesh cost, and schedules the
    re-check at once; the re-check then refines and re-bakes to the tolerance."""
    from shgrad_addon.blender import baking
    from shgrad_addon.blender import state as st

    monkeypatch.setattr(st, "DEFER_PREVIEW_MESH_VERTICES", 3)
    collected, settings = baking.collect_for_bake(scene)
    job = st.BakeJob(collected, settings, defer_dense=True)
    baking.running[scene.name] = job
    job.run()
    level, _ = baking.finish_bake(scene, job)
    first = _state().get(scene.name)
    assert level == 'INFO' and job.deferred_mesh and len(first.collected.receivers) == 4
    assert "preview mesh deferred" in first.plan.notes[0] and baking.refining(scene.name)
    baking.refine_when_idle(scene.name, threaded=False)
    refined = _state().get(scene.name)
    assert refined is not first and len(refined.collected.receivers) > 100
    err = _floor_error(refined, bpy.data.objects["Area"], np.random.default_rng(2))
    assert err < 2 * refined.plan.tolerance, err


def test_a_world_changed_live_is_rendered_outside_the_handler_and_then_previewed(scene):
    """Handlers never render: a world edited to a texture after the bake is left out by the
    live update (its map missing), then render_wanted_worlds (a timer in the UI; called here)
    renders its map and re-syncs, and the preview lights with it."""
    from shgrad_addon.blender import handlers, world_probe

    world = bpy.data.worlds.new("Live")
    if world.node_tree is None:
        world.use_nodes = True
    scene.world = world
    bpy.context.view_layer.update()
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    before = _state().get(scene.name).radiance.copy()
    nt = world.node_tree
    grad = nt.nodes.new("ShaderNodeTexGradient")      # a world brighter one way: not a constant colour
    nt.links.new(grad.outputs["Color"], nt.nodes["Background"].inputs["Color"])
    bpy.context.view_layer.update()
    p = _state().get(scene.name)
    assert world.name in world_probe.wanted
    assert any("World 'Live'" == name for name, _ in p.light_left_out)
    handlers.render_wanted_worlds(scene.name)
    p = _state().get(scene.name)
    assert p.bake.lights.environment is not None and not world_probe.wanted
    assert not any("World 'Live'" == name for name, _ in p.light_left_out)
    assert not np.allclose(p.radiance, before)


def test_moving_only_a_point_light_updates_the_live_preview_like_a_fresh_bake(scene):
    """The live handler compares light fingerprints: spheres (and environments) are part of
    them, so a point light moved on its own is followed (it was not, at first)."""
    bpy.ops.object.light_add(type='POINT', location=(-1.0, -1.0, 0.8))
    lamp = bpy.context.active_object if bpy.context.active_object.type == 'LIGHT' else bpy.data.objects["Point"]
    lamp.data.energy = 300.0
    bpy.context.view_layer.update()
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    first = _state().get(scene.name)
    before, updates = first.radiance.copy(), first.updates
    bpy.data.objects["Point"].location = (1.5, 1.0, 0.6)
    bpy.context.view_layer.update()
    moved = _state().get(scene.name)
    assert moved is first and moved.updates == updates + 1
    assert not np.allclose(moved.radiance, before)
    from shgrad_addon.core.bake import PreviewBake

    fresh = PreviewBake.build(moved.plan, moved.bake.lights, moved.bake.receivers)
    fresh.rebuild()
    want = fresh.radiance()
    assert np.sqrt(np.mean((moved.radiance - want) ** 2)) <= 2 * moved.bake.incremental_tolerance * \
        np.sqrt(np.mean(want ** 2)) + 1e-12
