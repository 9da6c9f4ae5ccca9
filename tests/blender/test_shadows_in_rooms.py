"""Shadows in a room: a ceiling behind a ceiling light, against Cycles.

Cycles' shadow rays end at the light, so geometry behind a near-field light never shadows
it; the preview's visibility ends at the lights too (core/light_surfaces.py). The scene:
the 2 x 2 m floor, a plate 0.5 m over it (a real shadow), a ceiling 1.2 m up facing down,
and a 0.5 m Area light 5 cm under the ceiling, facing down; an orthographic camera at 1 m,
under the light, looking down (the ceiling is behind it).

  1. With the ceiling casting shadows the preview matches Cycles, plate shadow included
     (with visibility traced to infinity, as before, its mean was 1.7 % of Cycles').
  2. With the ceiling's Ray Visibility > Shadow off, Cycles' image is the same and so is
     the preview's, to its estimator's noise.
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
    return dict(P=P, halves=halves, C=0.5 * (halves[0] + halves[1]), occluders=len(occ.triangles),
                triangles=len(col.receiver_triangles))


@pytest.fixture(scope="module")
def room():
    out = {casts: preview_and_cycles(casts) for casts in (True, False)}
    S.reset()
    return out


def _checked(r, mask, label):
    sigma = compare_images(r["halves"][0], r["halves"][1], mask)["rel_rmse"] / 2
    err = compare_images(r["P"], r["C"], mask)
    print(label, err, "sigma", sigma)
    assert err["rel_rmse"] <= math.hypot(E_MODEL, 1.3 * sigma), (err, sigma)
    assert abs(err["mean_ratio"] - 1) < 0.05, err
    return sigma


def test_a_ceiling_behind_the_light_does_not_shadow_it(room):
    on, off = room[True], room[False]
    assert on["occluders"] == on["triangles"] and off["occluders"] < off["triangles"]
    mask = comparison_mask(off["P"][..., 3], off["C"][..., 3]) & comparison_mask(on["P"][..., 3], on["C"][..., 3])
    assert mask.sum() > 1500
    _checked(on, mask, "ceiling casts shadows:")


def test_with_the_ceilings_shadow_off_cycles_and_the_preview_are_unchanged(room):
    on, off = room[True], room[False]
    mask = comparison_mask(off["P"][..., 3], off["C"][..., 3]) & comparison_mask(on["P"][..., 3], on["C"][..., 3])
    sigma = _checked(off, mask, "ceiling casts no shadow:")
    # Cycles is unchanged by the flag: its shadow rays end at the light, before the ceiling
    same = compare_images(on["C"], off["C"], mask)
    assert same["rel_rmse"] <= 3 * math.sqrt(2) * sigma, (same, sigma)
    # and so is the preview: every ray the ceiling could stop ends at the panel's plane first
    prev = compare_images(on["P"], off["P"], mask)
    assert prev["rel_rmse"] <= 0.01, prev
