"""Glossy previews against Cycles (direct light only, unshadowed, tiny images, fixed seed).

Scenes: a floor of Glossy BSDF (GGX, colour 0.8) at roughness 0.2, 0.4 and 0.7 under a
rectangular area light, seen at a glancing angle so the light's reflection is in view;
and a smooth metallic sphere (Principled, metallic 1, roughness 0.4, GGX). The preview
is the full pipeline: collect_scene -> plan_scene -> PreviewBake -> core.glossy.draw_inputs
-> render_preview (the shared GLSL's glossy variant, per-vertex lobe). Cycles: 48 x 48,
256 spp, seed 1, through cycles_reference.render_reference. One Blender subprocess runs
every scene (about 20 s; bpy state is process-global).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("bpy")
pytest.importorskip("moderngl")
ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import os, sys, time, tempfile
ROOT = sys.argv[1]
sys.path[:0] = [ROOT, ROOT + "/tests", ROOT + "/tests/blender"]
import bpy, json, numpy as np
import _cycles_scenes as S
from shgrad_addon.blender.collect import collect_scene
from shgrad_addon.blender.camera import camera_from_scene
from shgrad_addon.blender.cycles_reference import render_reference
from shgrad_addon.core import plan_scene, glossy
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.render.headless import render_preview
from shgrad_addon.render.compare import comparison_mask, compare_images

# the scenes: _cycles_scenes.py (shared with bench/report_prt.py)
floor_scene, sphere_scene = S.glossy_floor_scene, S.metal_sphere_scene

def run(scene_fn, r, orders, windows=("none",), res=48, spp=256, tol=0.01):
    scene_fn(r, res)
    sc = bpy.context.scene
    t0 = time.perf_counter(); ref = render_reference(sc, spp, seed=1); tc = time.perf_counter() - t0
    dg = bpy.context.evaluated_depsgraph_get()
    col = collect_scene(dg); cam = camera_from_scene(sc, dg)
    out = dict(cycles_s=tc)
    auto = plan_scene(col.lights, col.receivers, tol)
    out["auto_order"] = auto.order; out["glossy_order"] = auto.glossy_order; out["notes"] = [n for n in auto.notes if "glossy" in n]
    for N in orders:
        plan = plan_scene(col.lights, col.receivers, tol, order=N)
        bake = PreviewBake.build(plan, col.lights, col.receivers)
        rad = bake.radiance()
        for w in windows:
            gd = glossy.draw_inputs(bake, window_kind=w)
            img = render_preview(cam, col.receivers.positions, col.receiver_triangles, rad, glossy=gd, samples=2)
            mask = comparison_mask(img[..., 3], ref[..., 3])
            c = compare_images(img, ref, mask)
            out[f"N{N}_{w}"] = (round(c["rel_rmse"], 4), round(c["mean_ratio"], 4))
    return out


res = {}
for r in (0.2, 0.4, 0.7):
    res[f"floor{r}"] = run(floor_scene, r, (4, 8), ("none", "hanning"))
res["sphere0.4"] = run(sphere_scene, 0.4, (4, 8), ("none", "hanning"))
# Cycles' own noise at 256 spp: a second seed, RMSE between the two / sqrt(2), relative
for name, fn, r in (("floor0.7", floor_scene, 0.7), ("sphere0.4", sphere_scene, 0.4)):
    fn(r, 48)
    sc = bpy.context.scene
    a, b = render_reference(sc, 256, seed=1), render_reference(sc, 256, seed=2)
    m = (a[..., 3] > 0.999) & (b[..., 3] > 0.999)
    res[name]["noise"] = float(np.sqrt(np.mean((a[m, :3] - b[m, :3]) ** 2) / 2 / np.mean(a[m, :3] ** 2)))
print("RESULT " + json.dumps(res))
"""


@pytest.fixture(scope="module")
def results():
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="shgrad-glossy-cycles-"))
    proc = subprocess.run([sys.executable, "-c", CHILD, str(ROOT)], capture_output=True, text=True, timeout=600,
                          env=env, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    line = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")][-1]
    out = json.loads(line[len("RESULT "):])
    print(json.dumps(out, indent=1))
    return out


# Tolerances on relative RMSE over the covered pixels at N = 8 bands (what the plan picks:
# the shader's limit). Each is the measured error plus ~30-40 %, and the measured error is
# accounted for as follows (Cycles' own noise at 256 spp, measured here with a second
# seed, is 0.1 % on the floor and 1.4 % on the sphere). Cycles itself matches an exact GGX
# integral over the light (numpy, per pixel) to 0.2-0.4 % on these floors, and the exact
# lobe evaluated per vertex and Gouraud-shaded is within 0.4 % (r = 0.7) / 1.7 % (r = 0.4)
# of it: what is left is the lobe's representation.
#  - roughness 0.7 (measured 0.022, mean ratio 1.005; 0.19 with one zonal lobe): the
#    three-lobe sum follows the lobe's asymmetry at this oblique view; truncation is
#    negligible (0.03 % of the lobe's energy lies beyond N = 8);
#  - roughness 0.4 (measured 0.20; 0.25 with one lobe): band truncation (8 % of the
#    lobe's energy beyond N = 8; 0.59 at N = 4);
#  - roughness 0.2 (measured 0.63): too sharp for 8 bands (77 % of the energy beyond): the
#    plan says so in a note, and the highlight is a blurred, ringing blob: only checked
#    loosely (the note is the real check);
#  - metallic sphere, roughness 0.4 (measured 0.12, mean ratio 1.07; 0.14 with one lobe):
#    as the floor at 0.4, with the view spread over every angle.
TOLERANCE = {"floor0.2": 0.80, "floor0.4": 0.27, "floor0.7": 0.03, "sphere0.4": 0.16}


@pytest.mark.parametrize("name", sorted(TOLERANCE))
def test_glossy_preview_matches_cycles_within_its_tolerance(results, name):
    r = results[name]
    rmse, ratio = r["N8_none"]
    assert rmse <= TOLERANCE[name], r
    assert 0.75 <= ratio <= 1.35, r


def test_sharper_lobes_need_more_bands_and_the_plan_says_when_it_cannot_afford_them(results):
    assert any("too sharp" in n for n in results["floor0.2"]["notes"])
    assert any("too sharp" in n for n in results["floor0.4"]["notes"])
    assert not any("too sharp" in n for n in results["floor0.7"]["notes"])
    # more bands help the sharper lobes, not the rough one
    assert results["floor0.4"]["N8_none"][0] < 0.7 * results["floor0.4"]["N4_none"][0]
    assert results["sphere0.4"]["N8_none"][0] < 0.7 * results["sphere0.4"]["N4_none"][0]


def test_windowing_is_off_by_default_because_it_does_not_lower_the_error(results):
    from shgrad_addon.core import glossy

    assert glossy.DEFAULT_WINDOW == "none"
    worse = [n for n in TOLERANCE if results[n]["N8_hanning"][0] >= results[n]["N8_none"][0]]
    assert len(worse) >= 3, results
