"""Every feature on every path (issue 20): for each row below -- a small scene built the ordinary
way and the options it bakes with -- the same preview comes out of

  (a) the viewport: ``bpy.ops.shgrad.bake`` with the panel set, and the overlay's own draw
      callback drawn offscreen from the scene camera (Blender's gpu module, headless);
  (b) the batch command: ``python -m shgrad_addon bake`` with the same options as flags, its
      lighting cache and its preview EXR; and the cache drawn again by the headless renderer;
  (c) the core API as the README shows it: collect, refine, ShadowInputs, plan_scene and
      PreviewBake.build called directly (not through core/pipeline.py).

Numbers (the preview mesh, its radiance, the glossy coefficients the shader reads) agree to
rounding; pictures to the pixel tolerance stated at PICTURE_TOLERANCE. A row also names the
features it must show, so a path that drops one fails even where the others agree with it.

The matrix is data: a new feature adds a row to ROWS.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
import _coarse_scenes as S  # noqa: E402
from _parity import features as _features  # noqa: E402

RESOLUTION = (64, 48)

# name, scene (tests/blender/_coarse_scenes.py), bake options (core/settings.py names), features
ROWS = [
    ("diffuse", "floor_lights", dict(), {"area lights", "emissive meshes"}),
    ("emitters seen", "cornell_box_in", dict(order=5), {"emitters drawn"}),
    ("shadows", "cornell_box_in", dict(shadows=True, order=5), {"shadows", "emitters drawn"}),
    ("glossy", "materials", dict(), {"glossy"}),
    ("glossy shadowed", "materials", dict(shadows=True, order=6), {"glossy", "shadows"}),
    ("metals (issue 20)", "metals", dict(), {"glossy", "area lights", "emissive meshes"}),
    ("point lights", "point_lights", dict(), {"point lights"}),
    ("spot lights", "spot_lights", dict(), {"point lights", "cones"}),
    ("sun", "sun_floor", dict(), {"sun"}),
    ("world", "world_floor", dict(), {"world"}),
    ("world map", "hdri_floor", dict(), {"world"}),
    ("together", "room", dict(shadows=True, tolerance=0.02), {"shadows", "emitters drawn", "emissive meshes",
                                                              "area lights"}),
]

# Pictures: the overlay (Blender's GL) and the headless renderer (moderngl) run the same GLSL on
# the same vertex data, both on Mesa's llvmpipe here; what may differ is float32 rounding in the
# shaders and, in principle, which triangle covers a pixel centre lying exactly on an edge.
# Measured over the rows at 64 x 48: the same pixels covered, every display value (0..1, exposure
# 0) within 1.9e-5 (the glossy rows; 1e-6 elsewhere). A GPU driver may round otherwise: the
# bound keeps a factor 5 above what was measured.
PICTURE_TOLERANCE = 1e-4


VIEWPORT_AND_CORE = """
import sys, json
sys.path[:0] = [{root!r}, {here!r}, {tests!r}]
import bpy, gpu, numpy as np
from mathutils import Matrix
bpy.ops.wm.open_mainfile(filepath={blend!r}, load_ui=False, use_scripts=False)
import _ui_helpers as H
H.register_addon()
from gpu_warmup import make_gpu_usable
make_gpu_usable()
from shgrad_addon.blender import overlay, state
from shgrad_addon.blender.camera import camera_from_scene
from shgrad_addon.core.glossy import draw_inputs, unpack_draw
from shgrad_addon.render.faces import emitter_mesh
from _parity import features
options = json.loads({options!r})
scene = bpy.context.scene
p = scene.shgrad
for name, value in options.items():
    if name == "order":
        p.order_mode, p.order = 'FIXED', value
    else:
        setattr(p, name, value)
assert bpy.ops.shgrad.bake() == {{'FINISHED'}}, state.message(scene.name)
preview = state.get(scene.name)
depsgraph = bpy.context.evaluated_depsgraph_get()
cam = camera_from_scene(scene, depsgraph)
W, H_ = cam.pixel_size()
off = gpu.types.GPUOffScreen(W, H_, format='RGBA32F')
with off.bind():
    fb = gpu.state.active_framebuffer_get()
    fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
    with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
        gpu.matrix.load_matrix(Matrix(cam.view_matrix().tolist()))
        gpu.matrix.load_projection_matrix(Matrix(cam.projection_matrix().tolist()))
        overlay._draw_callback()
    img = np.zeros((H_, W, 4), np.float32)
    fb.read_color(0, 0, W, H_, 4, 0, 'FLOAT', data=gpu.types.Buffer('FLOAT', (H_, W, 4), img))
off.free()
assert overlay.is_enabled(), "the overlay switched itself off after a drawing error"

def glossy_of(bake):
    d = draw_inputs(bake)
    return (np.zeros((0, 0, 3), np.float32), np.zeros(0, np.int64)) if d is None else \\
        (unpack_draw(d)["coefficients"], unpack_draw(d)["receivers"])

vg, vr = glossy_of(preview.bake)
e = emitter_mesh(preview.bake.lights, preview.light_seen)
from shgrad_addon.core.settings import BakeSettings
s = BakeSettings.from_values(options)
# (c) the core API, step by step as the README shows it
from shgrad_addon.blender.collect import collect_scene
from shgrad_addon.core import plan_scene
from shgrad_addon.core.bake import PreviewBake, ShadowInputs
from shgrad_addon.core.refine import refined_scene
col = collect_scene(depsgraph, polygon_tolerance=s.polygon_tolerance)
col, _ = refined_scene(col, s.tolerance, shadows=s.shadows)
casters = ShadowInputs.from_receiver_mesh(col.receivers, col.receiver_triangles, col.receiver_objects,
                                          casts_shadow=col.receiver_casts_shadow) if s.shadows else None
plan = plan_scene(col.lights, col.receivers, s.tolerance, order=s.order, max_nodes_per_axis=s.grid_detail,
                  shadows=s.shadows, occluder_triangles=len(casters.triangles) if casters is not None else 0)
core = PreviewBake.build(plan, col.lights, col.receivers, shadows=casters)
cg, cr = glossy_of(core)
lights = preview.bake.lights
np.savez({out!r}, viewport_image=img[::-1], viewport_positions=preview.collected.receivers.positions,
         viewport_radiance=preview.radiance, viewport_glossy=vg, viewport_glossy_rows=vr,
         viewport_order=preview.bake.plan.order, core_positions=col.receivers.positions, core_radiance=core.radiance(),
         core_glossy=cg, core_glossy_rows=cr, core_order=plan.order,
         features=json.dumps(dict(
             viewport=sorted(features(lights, preview.bake.shadowed, len(vr), len(e[1]),
                                      preview.bake.hidden_by_emitters)),
             core=sorted(features(col.lights, core.shadowed, len(cr), len(e[1]), core.hidden_by_emitters)))))
print("done")
"""


def _viewport_and_core(blend: Path, options: dict, out: Path):
    body = VIEWPORT_AND_CORE.format(root=str(ROOT), here=str(HERE), tests=str(HERE.parent), blend=str(blend),
                                    options=json.dumps(options), out=str(out))
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="shgrad-parity-"))
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(body)], capture_output=True, text=True,
                          timeout=600, env=env, cwd=str(ROOT))
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    with np.load(out, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _flags(options: dict) -> list:
    from shgrad_addon.core.settings import OPTION

    out = []
    for name, value in options.items():
        flag = OPTION[name].flag
        out += [flag] if value is True else [f"--no-{flag[2:]}"] if value is False else [flag, str(value)]
    return out


def _display(linear):
    """What the overlay writes for a linear preview pixel (exposure 0): RGB clamped to 0..1."""
    return np.clip(linear[..., :3], 0.0, 1.0)


@pytest.mark.parametrize("row", ROWS, ids=[r[0] for r in ROWS])
def test_every_path_previews_the_same(row, tmp_path):
    from shgrad_addon.core.cache_file import load_cache
    from shgrad_addon.core.glossy import unpack_draw
    from shgrad_addon.render.headless import render_preview
    import OpenImageIO as oiio

    name, scene, options, features = row
    info = S.build(scene, resolution=RESOLUTION, path=tmp_path / "scene.blend")
    # (b) the batch command
    r = S.bake(info["blend"], tmp_path / "batch", preview_samples=1, extra=_flags(options))
    assert r["rc"] == 0, r["stderr"]
    frame = r["frame"]
    cache = load_cache(tmp_path / "batch" / frame["files"]["cache"])
    img = oiio.ImageBuf(str(tmp_path / "batch" / frame["files"]["preview_exr"]))
    batch_image = np.asarray(img.get_pixels(oiio.FLOAT)).reshape(img.spec().height, img.spec().width, 4)
    # (a) the viewport and (c) the core API, in a fresh interpreter (bpy's GPU state is global)
    v = _viewport_and_core(Path(info["blend"]), options, tmp_path / "paths.npz")

    # the numbers: one preview mesh, one radiance, one set of glossy coefficients
    assert int(v["viewport_order"]) == int(v["core_order"]) == cache.order == r["report"]["plans"][0]["order"]
    for path in ("viewport", "core"):
        np.testing.assert_array_equal(v[f"{path}_positions"], cache.receiver_positions, err_msg=path)
        scale = max(float(np.abs(cache.receiver_radiance).max()), 1e-30)
        np.testing.assert_allclose(v[f"{path}_radiance"], cache.receiver_radiance, rtol=1e-9, atol=1e-12 * scale,
                                   err_msg=path)
        stored = unpack_draw(d) if (d := cache.glossy_draw()) is not None else None
        if stored is None:
            assert len(v[f"{path}_glossy_rows"]) == 0, path
        else:
            np.testing.assert_array_equal(v[f"{path}_glossy_rows"], stored["receivers"], err_msg=path)
            g = float(np.abs(stored["coefficients"]).max())
            np.testing.assert_allclose(v[f"{path}_glossy"], stored["coefficients"], rtol=1e-5, atol=1e-6 * g,
                                       err_msg=path)

    # the features each path shows: what the row names, on every path
    found = json.loads(str(v["features"]))
    batch_found = _features(cache.lights, "shadows" in frame, len(cache.glossy["receivers"]),
                            len(cache.emitters_triangles), frame.get("shadows", {}).get("hidden_by_emitters", 0))
    for path, got in (("viewport", set(found["viewport"])), ("core", set(found["core"])), ("batch", batch_found)):
        assert features <= got, f"{path} lacks {features - got}"
    assert set(found["viewport"]) == set(found["core"])

    # the pictures: the batch preview drawn again from its cache alone, then against the overlay
    again = np.asarray(render_preview(_camera(info["blend"]), **cache.drawing(), samples=1), np.float32)
    np.testing.assert_array_equal(again, batch_image)
    overlay = v["viewport_image"]
    covered = batch_image[..., 3] > 0.5
    assert covered.sum() > 0.2 * covered.size
    np.testing.assert_array_equal(overlay[..., 3] > 0.5, covered)
    diff = np.abs(overlay[..., :3] - _display(batch_image))[covered]
    assert float(diff.max()) <= PICTURE_TOLERANCE, float(diff.max())


def _camera(blend):
    """The scene camera of `blend` as the batch command sees it."""
    from shgrad_addon.blender.camera import camera_from_scene

    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False, use_scripts=False)
    return camera_from_scene(bpy.context.scene, bpy.context.evaluated_depsgraph_get())
