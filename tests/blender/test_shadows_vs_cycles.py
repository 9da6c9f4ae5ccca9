"""Shadowed previews against Cycles with shadows (direct light only).

Each scene is built with bpy (tests/blender/_cycles_scenes.py, SHADOW_SCENES):
a diffuse floor (subdivided, normal +Z), an occluder that is itself a
receiver, an Area light, and an orthographic camera from above. Three
images from the scene camera, 48 x 48 px:

  C  Cycles with shadows (render_reference(..., unshadowed=False): direct light
     only, BOX filter, fixed seeds), as two seeds at SPP/2 averaged; the two
     halves measure this run's noise: sigma = rel_rmse(C_0, C_1) / 2;
  P  the shadowed preview: collect -> plan_scene(shadows=True) -> PreviewBake
     (shadows = the receivers' triangles, fixed seed) -> render_preview;
  U  the unshadowed preview of the same scene (the shadow must be there: P is
     much closer to C than U is).

Tolerance of P vs C (rel_rmse over receiver pixels seen in both, no light in
the pixel or its neighbours), per scene:

  sqrt(e_model^2 + (1.3 sigma)^2),   e_model = e_sh + e_rays + e_mesh

  e_sh    SH truncation of a shadowed transfer row at the order used: a
          visibility edge is a step, its SH series converges slowly, so a
          shadow at order N is blurred by ~pi/N rad; the measured part of the
          error at each order is in the SCENES table (this is the term that
          dominates, and why shadowed scenes are tested at N = 9 as well);
  e_rays  Monte Carlo error of the traced rows: rays_for_tolerance(tol) keeps
          the visible fraction's RMS error <= tol (0.01: 256 rays);
  e_mesh  Gouraud interpolation between vertices 4 cm apart, across a
          penumbra (measured with exact unshadowed lighting on the same mesh
          in tests/blender/test_vs_cycles.py: ~2e-3).

e_model per scene and order is set from the errors measured when this was
written (printed by the tests; Cycles 5.0) with a 1.3-1.5x margin, and the
scene table says what each term contributes. The emitter test has an emissive
panel between another light and the floor: the panel's faces hide that light
as in Cycles (core/bake.py, "emitters in front of lamps").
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
from shgrad_addon.core.shadow import ShadowedTransferCache  # noqa: E402
from shgrad_addon.render.compare import compare_images, comparison_mask  # noqa: E402
from shgrad_addon.render.headless import render_preview  # noqa: E402

SPP = 512          # per image, as two seeds of SPP / 2
RES = 48
TOL = 0.01


# --------------------------------------------------------------------------- scenes
# (tests/blender/_cycles_scenes.py: shared with bench/report_prt.py, which measures them by SH order)

SCENES = S.SHADOW_SCENES


def _camera():
    S.shadow_camera(RES)


# --------------------------------------------------------------------------- measuring

def _render_preview_of(scene, col, radiance):
    cam = camera_from_scene(scene, bpy.context.evaluated_depsgraph_get())
    return np.asarray(render_preview(cam, col.receivers.positions, col.receiver_triangles, radiance,
                                     exposure=0.0, samples=4), np.float64)


def measure(name, orders=(None,)) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    SCENES[name]()
    _camera()
    scene = bpy.context.scene
    col = collect_scene(bpy.context.evaluated_depsgraph_get())
    halves = [render_reference(scene, SPP // 2, unshadowed=False, seed=s).astype(np.float64) for s in (1, 2)]
    C = 0.5 * (halves[0] + halves[1])
    occ = ShadowInputs.from_receiver_mesh(col.receivers, col.receiver_triangles, col.receiver_objects)
    out = dict(scene=name, rows=[])
    for order in orders:
        plan = plan_scene(col.lights, col.receivers, TOL, order=order, shadows=True,
                          occluder_triangles=len(col.receiver_triangles))
        P = _render_preview_of(scene, col, PreviewBake.build(plan, col.lights, col.receivers,
                                                             shadows=occ).radiance())
        U = _render_preview_of(scene, col, PreviewBake.build(plan, col.lights, col.receivers).radiance())
        mask = comparison_mask(P[..., 3], C[..., 3])
        other_seed = PreviewBake.build(plan, col.lights, col.receivers, shadows=occ,
                                       shadow_cache=ShadowedTransferCache(plan.order, plan.shadow_rays, seed=1))
        P1 = _render_preview_of(scene, col, other_seed.radiance())
        row = dict(order=plan.order, rays=plan.shadow_rays, pixels=int(mask.sum()),
                   sigma=compare_images(halves[0], halves[1], mask)["rel_rmse"] / 2,
                   shadowed=compare_images(P, C, mask)["rel_rmse"],
                   unshadowed=compare_images(U, C, mask)["rel_rmse"],
                   mean_ratio=compare_images(P, C, mask)["mean_ratio"],
                   rays_noise=compare_images(P, P1, mask)["rel_rmse"] / math.sqrt(2))
        out["rows"].append(row)
    print(name, out["rows"])
    return out


# --------------------------------------------------------------------------- tests

# scene: {order: e_model}, 1.3-1.5x what was measured (Cycles 5.0, 48 px, 512 spp, 256 rays, seed 0).
# Measured rel_rmse P vs C by order (3, 5, 7, 9, 13) -- the SH truncation of the shadow dominates:
#   soft    0.196 0.141 0.082 0.053 0.035   (unshadowed preview 0.25; plan picks 9)
#   contact 0.124 0.066 0.041 0.028 0.015   (unshadowed 0.22; plan picks 9)
#   partial 0.103 0.065 0.049 0.046 0.045   (unshadowed 0.35; plan picks 7; mesh-limited past 7)
# Cycles noise sigma 0.25-0.36 %; ray noise of the preview (two seeds) 0.3-1.8 %, growing with the
# order (higher bands of a row have larger Monte Carlo variance).
BUDGET = {
    "soft": {9: 0.075, 13: 0.05},
    "contact": {9: 0.04, 13: 0.022},
    "partial": {7: 0.065, 13: 0.06},
}
RAY_NOISE = 0.025   # measured <= 0.018 (soft, order 13)


@pytest.mark.parametrize("name", ["soft", "contact", "partial"])
def test_shadowed_preview_matches_cycles_with_shadows(name):
    res = measure(name, orders=tuple(BUDGET[name]))
    for row, (order, e_model) in zip(res["rows"], BUDGET[name].items()):
        tol = math.hypot(e_model, 1.3 * row["sigma"])
        assert row["order"] == order
        assert row["shadowed"] <= tol, (name, row, tol)
        assert row["rays_noise"] <= RAY_NOISE, (name, row)
        # the shadow is really there: far closer than the unshadowed preview
        assert row["shadowed"] < 0.5 * row["unshadowed"], (name, row)


def test_an_emitter_between_a_light_and_the_floor_shadows_it_in_the_preview():
    """A dim emissive panel (strength 1.5) under a 100 W light: Cycles shows the panel's shadow
    of the light. The panel's faces are geometry (LightSet.occludes): the floor's rays that end
    on it carry the through rows, and the light behind it is taken off them (core/bake.py,
    "emitters in front of lamps"). Measured: 0.088 (mean ratio 0.990) at N = 9, 0.064 (1.028)
    at N = 13; with the panel hiding nothing it was 0.485 (1.20). The ray noise (two seeds)
    is 1.5-1.9 %: the through rows' Monte Carlo error, times a light 20 x the panel's."""
    rows = measure("emitter", orders=(9, 13))["rows"]
    for row, bound in zip(rows, (0.10, 0.08)):
        assert row["shadowed"] <= math.hypot(bound, 1.3 * row["sigma"]), row
        assert abs(row["mean_ratio"] - 1) <= 0.05, row
        assert row["shadowed"] < 0.25 * row["unshadowed"], row     # the shadow is there
        assert row["rays_noise"] <= RAY_NOISE, row
