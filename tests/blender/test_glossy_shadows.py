"""Shadowed glossy previews (the specular occlusion of core/glossy.py) against Cycles with shadows.

Scene: tests/blender/_cycles_scenes.glossy_floor_scene (a Glossy BSDF floor under a 1 x 0.5 m
rectangle light, seen obliquely) with a 0.5 m diffuse plate 0.5 m over the floor, placed on
the path from the highlight to the light, so that its shadow falls across the highlight.
64 x 64 px; Cycles 512 spp with shadows (render_reference(unshadowed=False)); the preview
shadowed (ShadowInputs of the receivers, N = 8) through the real GLSL (render_preview with
glossy.draw_inputs), and, for contrast, the same bake's lobe without the occlusion (the
unshadowed glossy lobe over the shadowed diffuse plate).

Measured when written (Cycles 5.0): roughness 0.7: 0.124 against 0.384 without the occlusion
(mean ratio 1.02 against 1.20); roughness 0.4: 0.39 against 1.09 (1.10 against 1.66). What is
left: the occlusion is the diffuse visibility of the light, not the lobe's, and the shadow is
band-limited at N = 8; bounds ~1.3x the measured errors.
"""
from __future__ import annotations

import sys
from dataclasses import replace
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
from shgrad_addon.core import glossy, plan_scene  # noqa: E402
from shgrad_addon.core.bake import PreviewBake, ShadowInputs  # noqa: E402
from shgrad_addon.render.compare import compare_images, comparison_mask  # noqa: E402
from shgrad_addon.render.headless import render_preview  # noqa: E402

RES, SPP = 64, 512
BOUNDS = {0.7: 0.16, 0.4: 0.5}


def measure(roughness):
    S.glossy_floor_scene(roughness, RES)
    v, f = S.grid_quads(0.0, -0.33, 0.5, 0.25, 0.25, 6)
    S.mesh("Plate", v, f, [S.diffuse((0.7, 0.7, 0.7), name="Plate")])
    sc = bpy.context.scene
    dg = bpy.context.evaluated_depsgraph_get()
    col = collect_scene(dg)
    cam = camera_from_scene(sc, dg)
    C = render_reference(sc, SPP, unshadowed=False, seed=1).astype(np.float64)
    occ = ShadowInputs.from_receiver_mesh(col.receivers, col.receiver_triangles, col.receiver_objects,
                                          casts_shadow=col.receiver_casts_shadow)
    plan = plan_scene(col.lights, col.receivers, 0.01, order=8, shadows=True, occluder_triangles=len(occ.triangles))
    bake = PreviewBake.build(plan, col.lights, col.receivers, shadows=occ)
    rad = bake.radiance()
    gd = glossy.draw_inputs(bake)
    assert np.any(bake.glossy_visibility_rows(gd.order) != 0)
    P = render_preview(cam, col.receivers.positions, col.receiver_triangles, rad, glossy=gd, samples=2)
    # the same bake's lobe without the occlusion: zero visibility rows (s = 1) in a copy of the texture
    tex = gd.texture.copy()
    glossy.write_header(tex, len(bake.glossy.index), glossy.texels_per_vertex(gd.order),
                         bake.glossy.material["roughness"], bake.glossy.material["f0"],
                         bake.glossy.material["f90"], bake.glossy.material["f0d"], None, gd.order)
    U = render_preview(cam, col.receivers.positions, col.receiver_triangles, rad,
                       glossy=replace(gd, texture=tex, source=None), samples=2)
    S.reset()
    mask = comparison_mask(P[..., 3], C[..., 3])
    return compare_images(P, C, mask), compare_images(U, C, mask)


@pytest.mark.parametrize("roughness", sorted(BOUNDS))
def test_specular_occlusion_brings_the_shadowed_highlight_close_to_cycles(roughness):
    occluded, lit = measure(roughness)
    print(roughness, round(occluded["rel_rmse"], 4), round(occluded["mean_ratio"], 4),
          "without occlusion", round(lit["rel_rmse"], 4), round(lit["mean_ratio"], 4))
    assert occluded["rel_rmse"] <= BOUNDS[roughness], occluded
    assert occluded["rel_rmse"] < 0.5 * lit["rel_rmse"], (occluded, lit)
    assert abs(occluded["mean_ratio"] - 1) < abs(lit["mean_ratio"] - 1)
