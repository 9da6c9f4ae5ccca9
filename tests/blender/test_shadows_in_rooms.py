"""Shadows in a room: a ceiling behind a ceiling light, against Cycles.

PRT visibility is traced to infinity and does not depend on the lights (that is what
lets a light move without a re-trace), so geometry *behind* a near-field light shadows
it in the preview, where Cycles' shadow rays stop at the light. The scene: the 2 x 2 m
floor, a plate 0.5 m over it (a real shadow), a ceiling 1.2 m up facing down, and a
0.5 m Area light 5 cm under the ceiling, facing down; an orthographic camera at 1 m,
under the light, looking down (the ceiling is behind it).

  1. With the ceiling casting shadows the preview loses the light (the bake warns and
     names the light and the ceiling); Cycles does not.
  2. With the ceiling's Ray Visibility > Shadow off -- the workaround the warning gives --
     Cycles' image is the same (its shadow rays stop at the light before the ceiling),
     the preview has no warning and matches Cycles like the open scenes of
     test_shadows_vs_cycles.py, plate shadow included.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytest.importorskip("moderngl")
pytest.importorskip("OpenImageIO")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _cycles_scenes as S  # noqa: E402
from shgrad_addon.blender.camera import camera_from_scene  # noqa: E402
from shgrad_addon.blender.collect import collect_scene  # noqa: E402
from shgrad_addon.blender.cycles_reference import render_reference  # noqa: E402
from shgrad_addon.core import plan_scene  # noqa: E402
from shgrad_addon.core.bake import PreviewBake, ShadowInputs  # noqa: E402
from shgrad_addon.core.shadow import describe_blocked_behind  # noqa: E402
from shgrad_addon.render.compare import compare_images, comparison_mask  # noqa: E402
from shgrad_addon.render.headless import render_preview  # noqa: E402

RES = 48
SPP = 512           # two seeds of SPP / 2
TOL = 0.01
ORDER = 9           # as the open shadow scenes (their soft shadow: 0.053 at N = 9)
# measured when written (Cycles 5.0, 48 px, 512 spp, 256 rays, N = 9; Cycles noise sigma 2.2e-3): preview
# vs Cycles rel_rmse 0.037 (mean ratio 1.010) with the ceiling out of the occluders, 0.98 (mean ratio
# 0.017) with it in. The budget is the soft-shadow scene's at N = 9 (0.075).
E_MODEL = 0.075


def build_room():
    S.reset()
    S.floor((0, 0, 0), 1.0, 48, (0.8, 0.8, 0.8))
    v, f = S.grid_quads(0.3, 0.0, 0.5, 0.2, 0.2, 6)
    S.mesh("Plate", v, f, [S.diffuse((0.7, 0.7, 0.7), name="Plate")])
    v, f = S.grid_quads(0.0, 0.0, 1.2, 1.0, 1.0, 16)
    ceiling = S.mesh("Ceiling", v, [tuple(reversed(q)) for q in f], [S.diffuse((0.7, 0.7, 0.7), name="Ceiling")])
    S.area_light("Panel", "SQUARE", 0.5, 80.0, (-0.2, 0.0, 1.15), camera_visible=False)
    S.camera((0, 0, 1.0), (0, 0, 0), RES, ortho_scale=2.0, clip=(0.05, 5.0), up=(0, 1, 0))
    return ceiling


def preview_and_cycles(ceiling_casts: bool):
    ceiling = build_room()
    ceiling.visible_shadow = ceiling_casts
    scene = bpy.context.scene
    dg = bpy.context.evaluated_depsgraph_get()
    col = collect_scene(dg)
    occ = ShadowInputs.from_receiver_mesh(col.receivers, col.receiver_triangles, col.receiver_objects,
                                          casts_shadow=col.receiver_casts_shadow)
    plan = plan_scene(col.lights, col.receivers, TOL, order=ORDER, shadows=True,
                      occluder_triangles=len(occ.triangles))
    bake = PreviewBake.build(plan, col.lights, col.receivers, shadows=occ)
    cam = camera_from_scene(scene, dg)
    P = np.asarray(render_preview(cam, col.receivers.positions, col.receiver_triangles, bake.radiance(),
                                  exposure=0.0, samples=4), np.float64)
    halves = [render_reference(scene, SPP // 2, unshadowed=False, seed=s).astype(np.float64) for s in (1, 2)]
    warning = describe_blocked_behind(bake.shadow_blocked, lambda j: col.light_objects[col.light_owner[j]])
    return dict(P=P, halves=halves, C=0.5 * (halves[0] + halves[1]), warning=warning, blocked=bake.shadow_blocked,
                occluders=len(occ.triangles), triangles=len(col.receiver_triangles))


@pytest.fixture(scope="module")
def room():
    out = {casts: preview_and_cycles(casts) for casts in (True, False)}
    S.reset()
    return out


def test_a_ceiling_behind_the_light_is_warned_about_and_darkens_only_the_preview(room):
    r = room[True]
    assert r["occluders"] == r["triangles"]
    assert "'Panel'" in r["warning"] and "'Ceiling'" in r["warning"], r["warning"]
    assert r["blocked"][0].fraction > 0.9
    mask = comparison_mask(r["P"][..., 3], r["C"][..., 3])
    err = compare_images(r["P"], r["C"], mask)
    print("ceiling occludes:", err)
    assert err["mean_ratio"] < 0.2, err     # the light is (nearly) gone from the preview


def test_with_the_ceilings_shadow_off_the_preview_matches_cycles(room):
    on, off = room[True], room[False]
    assert off["occluders"] < off["triangles"] and off["warning"] == "" and off["blocked"] == []
    mask = comparison_mask(off["P"][..., 3], off["C"][..., 3]) & comparison_mask(on["P"][..., 3], on["C"][..., 3])
    assert mask.sum() > 1500
    sigma = compare_images(off["halves"][0], off["halves"][1], mask)["rel_rmse"] / 2
    # Cycles is unchanged by the flag: its shadow rays end at the light, before the ceiling
    same = compare_images(on["C"], off["C"], mask)
    assert same["rel_rmse"] <= 3 * math.sqrt(2) * sigma, (same, sigma)
    err = compare_images(off["P"], off["C"], mask)
    print("ceiling casts no shadow:", err, "sigma", sigma)
    assert err["rel_rmse"] <= math.hypot(E_MODEL, 1.3 * sigma), (err, sigma)
    assert abs(err["mean_ratio"] - 1) < 0.05, err
