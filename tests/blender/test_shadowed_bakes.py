"""Shadowed bakes through the add-on (Scene.shgrad.shadows, the shgrad.bake operator,
state.BakeJob) and the bake command (--shadows), on scenes built with bpy.

What is checked against something independent: the floor under an occluding plate is
darker than in the unshadowed bake; with the plate's Ray Visibility > Shadow off nothing
else occludes the flat floor, so the floor's radiance is the unshadowed bake's (the
estimator's control variate makes it exact); a re-bake after a light move and back gives
the first bake's bits; a ceiling just above an Area light does not shadow it.
"""
from __future__ import annotations

import re

import json
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _ui_helpers as H  # noqa: E402


def _state():
    from shgrad_addon.blender import state
    return state


def _plate(name="Plate", z=0.45, half=0.5, down=False):
    cuts, verts = 4, []
    for j in range(cuts + 1):
        for i in range(cuts + 1):
            verts.append((-half + 2 * half * i / cuts, -half + 2 * half * j / cuts, z))
    n = cuts + 1
    faces = [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i) for j in range(cuts) for i in range(cuts)]
    if down:
        faces = [tuple(reversed(f)) for f in faces]
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.update()
    return ob


@pytest.fixture
def scene():
    sc = H.build_scene(floor_cuts=24, quads=2)
    _plate()
    sc.shgrad.order_mode = 'FIXED'
    sc.shgrad.order = 5
    return sc


def _floor_rows(preview):
    name, first, count = next(r for r in preview.collected.receiver_objects if r[0] == "Floor")
    return slice(first, first + count)


def _bake(scene, shadows):
    scene.shgrad.shadows = shadows
    assert bpy.ops.shgrad.bake() == {'FINISHED'}
    return _state().get(scene.name), _state().message(scene.name)


def test_shadows_darken_the_floor_under_the_plate_and_say_what_they_cost(scene):
    plain, _ = _bake(scene, False)
    shadowed, (level, text) = _bake(scene, True)
    assert shadowed.bake.shadowed and not plain.bake.shadowed
    assert level == 'INFO', text
    assert "rays/vertex" in text and "band-limited" in text and "full re-trace" in text
    lum = lambda a: a @ [0.2126, 0.7152, 0.0722]   # noqa: E731

    def under_the_plate(preview):   # (each preview mesh its own: a shadowed one refines for the shadow too)
        floor = _floor_rows(preview)
        pos = preview.collected.receivers.positions[floor]
        under = (np.abs(pos[:, 0]) < 0.3) & (np.abs(pos[:, 1]) < 0.3)
        return lum(preview.radiance[floor][under]).mean()

    assert len(shadowed.bake.receivers) > len(plain.bake.receivers)   # sample points along the shadow
    assert under_the_plate(shadowed) < 0.7 * under_the_plate(plain)
    assert np.all(np.isfinite(shadowed.radiance))
    assert shadowed.bake.shadow_band_error["order"] == 5
    panel = "\n".join(H.draw_panel())
    assert "Shadows: 256 rays/vertex" in panel and "Shadow band limit at order 5" in panel
    assert "behind it" not in panel


def test_a_rebake_after_a_light_move_retraces_part_and_equals_a_fresh_trace(scene):
    from shgrad_addon.core.bake import ShadowInputs
    from shgrad_addon.core.shadow import ShadowedTransferCache

    first, _ = _bake(scene, True)
    bpy.data.objects["Area"].location.x += 0.3
    bpy.context.view_layer.update()
    moved, (level, text) = _bake(scene, True)
    # the preview mesh grew where the moved light needs points; visibility ends at the light,
    # so the receivers whose rays can meet its old or new surface re-trace too, not all
    grown = {r[0]: r[2] for r in moved.collected.receiver_objects}
    before = {r[0]: r[2] for r in first.collected.receiver_objects}
    assert all(grown[k] >= before[k] for k in before)
    cache = moved.bake.shadow_cache
    # the trace's own report, as the panel says it (the bake's lookup after it finds it cached)
    found = re.search(r"re-traced (?:the rays of )?(\d+) of (\d+) receivers", text)
    assert found, text
    assert 0 < int(found.group(1)) <= int(found.group(2)) == len(moved.bake.receivers), text
    # what it kept and what it re-traced is what a fresh cache traces for the moved scene
    c = moved.collected
    sh = ShadowInputs.from_receiver_mesh(c.receivers, c.receiver_triangles, c.receiver_objects,
                                         casts_shadow=c.receiver_casts_shadow)
    fresh = ShadowedTransferCache(cache.order, cache.rays, cache.seed).compute(
        sh.vertices, sh.triangles, c.receivers.positions, c.receivers.normals, sh.objects, lights=c.lights)
    np.testing.assert_array_equal(cache.vectors, fresh)


def _emitters_hide_nothing():
    """The scene's emissive quads with Ray Visibility > Shadow off: in Cycles (and the preview,
    LightSet.occludes) they then stop no other light's shadow rays, so "nothing occludes" holds
    (with it on they hide the Area light's band-limited spread toward them: 4 % of the floor's
    light in the ceiling test)."""
    for name in ("Glow0", "Glow1"):
        bpy.data.objects[name].visible_shadow = False
    bpy.context.view_layer.update()


def test_a_plate_that_casts_no_shadow_leaves_the_floor_unshadowed(scene):
    _emitters_hide_nothing()
    plain, _ = _bake(scene, False)
    bpy.data.objects["Plate"].visible_shadow = False
    bpy.context.view_layer.update()
    shadowed, _ = _bake(scene, True)
    assert shadowed.collected.receiver_casts_shadow == [True, False]
    floor = _floor_rows(shadowed)
    ref = plain.radiance[floor]
    np.testing.assert_allclose(shadowed.radiance[floor], ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_a_ceiling_behind_an_area_light_does_not_shadow_it(scene):
    """A ceiling 0.1 over the Area light, facing down: it is the light's mounting (core/
    light_surfaces.py), so with nothing else in the way the floor gets the unshadowed light,
    as in Cycles, whose shadow rays end at the light; no warning, no advice."""
    bpy.data.objects.remove(bpy.data.objects["Plate"])
    _plate("Ceiling", z=1.6, half=2.0, down=True)         # the Area light is at z = 1.5
    _emitters_hide_nothing()
    plain, _ = _bake(scene, False)
    shadowed, (level, text) = _bake(scene, True)
    assert level == 'INFO', text
    assert "Ray Visibility" not in text and not any("behind it" in line for line in H.draw_panel())
    floor = _floor_rows(shadowed)
    lum = lambda a: a @ [0.2126, 0.7152, 0.0722]   # noqa: E731
    ratio = lum(shadowed.radiance[floor]).mean() / lum(plain.radiance[floor]).mean()
    assert ratio > 0.97, ratio                      # (with visibility to infinity: ~0.05)


def test_a_drag_keeps_the_shadows_and_the_settle_makes_them_exact(scene, monkeypatch):
    """The add-on's light drag with a UI: the live handler updates with the visibility it had
    (retrace=False) and the panel says so; once edits pause, baking's settle (its worker thread,
    then its timer on the main thread, driven here by hand as Blender's timers would) makes the
    rows those of a fresh shadowed bake of the moved light, and the radiance within the
    incremental shading's bound of it."""
    import time

    from shgrad_addon.blender import baking, handlers
    from shgrad_addon.core.bake import PreviewBake, ShadowInputs

    preview, _ = _bake(scene, True)
    monkeypatch.setattr(handlers, "drags_keep_visibility", lambda: True)   # as with a UI
    for dx in (0.1, 0.1, 0.2):                                             # a drag in three steps
        bpy.data.objects["Area"].location.x += dx
        bpy.context.view_layer.update()
    bake = preview.bake
    assert bake.visibility_stale and any("refining for the moved lights" in line for line in H.draw_panel())
    end = time.monotonic() + 60
    while baking._settle_when_idle(scene.name) is not None:
        assert time.monotonic() < end
        time.sleep(0.02)
    assert not bake.visibility_stale
    c = preview.collected
    sh = ShadowInputs.from_receiver_mesh(c.receivers, c.receiver_triangles, c.receiver_objects,
                                         casts_shadow=c.receiver_casts_shadow)
    fresh = PreviewBake.build(bake.plan, bake.lights, c.receivers, shadows=sh)
    np.testing.assert_array_equal(bake.shadow_cache.vectors, fresh.shadow_cache.vectors)
    want = fresh.radiance()
    bound = bake.incremental_tolerance * np.sqrt(np.mean(want ** 2))
    np.testing.assert_allclose(_state().get(scene.name).radiance, want, rtol=0, atol=1.01 * bound + 1e-12)
