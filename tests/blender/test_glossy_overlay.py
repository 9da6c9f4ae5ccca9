"""The viewport overlay's glossy shader variant (Blender's gpu module, offscreen) against
core.glossy.shade, the numpy evaluation of the same formula, at every floor vertex
(the same set-up as tests/render/test_glossy_shader.py: pixel centres on the vertices
of a floor parallel to the image plane). Runs in a fresh interpreter like
tests/blender/test_overlay.py, whose helpers it reuses."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")

_spec = importlib.util.spec_from_file_location("_shgrad_overlay_helpers", Path(__file__).with_name("test_overlay.py"))
_ov = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_ov)


def test_overlay_glossy_variant_equals_the_numpy_formula():
    out = _ov._run(_ov.GPU_PRELUDE + """
from shgrad_addon.core import LightSet, glossy, plan_scene
from shgrad_addon.core.bake import PreviewBake
from shgrad_addon.core.plan import Receivers
from shgrad_addon.render.camera import Camera
gpu_ready()
pos, tris = plane(20, -2.0, 2.0, 0.0)
bsdf = np.where(pos[:, 0] < 0, 1, 2)
rec = Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), [0.6, 0.5, 0.4], bsdf=bsdf,
                            roughness=0.3 + 0.5 * (pos[:, 1] + 2) / 4, metallic=0.7, specular_colour=[0.9, 0.7, 0.5])
V = np.array([[-0.6, -0.4, 1.2], [-0.6, 0.6, 1.4], [0.7, 0.6, 1.4], [0.7, -0.4, 1.2]])
lights = LightSet.from_polygons(V, [4], [[3.0, 2.5, 2.0]])
bake = PreviewBake.build(plan_scene(lights, rec, 0.05, order=6, verify_samples=0), lights, rec)
rad = bake.radiance()
gd = glossy.draw_inputs(bake)
cam = Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3.0], [0, 0, 0, 1]]),
             lens=36 * 3 / 4.1, resolution_x=41, resolution_y=41)
vp = Matrix(cam.view_projection().tolist())
off = gpu.types.GPUOffScreen(41, 41, format='RGBA32F')
with off.bind():
    fb = gpu.state.active_framebuffer_get()
    fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
    overlay.draw_preview("g", pos, tris, rad, vp, exposure=-2.0, srgb_target=False, glossy=gd,
                         view_origin=(0.0, 0.0, 3.0, 1.0))
    img = read_float(fb, 41, 41)
off.free()
rows = bake.glossy_index
m = bake.glossy_material
want = rad.copy()
want[rows] = glossy.shade(bake.glossy_coefficients()[:, :36], rec.normals[rows], pos[rows], (0, 0, 3.0, 1.0),
                          m["roughness"], m["f0"], m["f90"], m["f0d"], rad[rows])
print(json.dumps({"img": img.tolist(), "pos": pos.tolist(), "want": want.tolist(), "rad": rad.tolist()}))
""")
    img, pos, want, rad = (np.array(out[k]) for k in ("img", "pos", "want", "rad"))
    assert np.abs(want - rad).max() > 0.05 * want.max()
    inner = np.all(np.abs(pos[:, :2]) < 1.99, axis=1)
    i = np.round((pos[:, 0] + 2.05) / 0.1 - 0.5).astype(int)
    j = np.round((pos[:, 1] + 2.05) / 0.1 - 0.5).astype(int)     # read_color rows are bottom-up
    # display-encoded (Standard view transform at exposure -2): float32 shading plus the encode
    np.testing.assert_allclose(img[j, i, :3][inner], _ov._standard(want, -2.0)[inner], atol=2e-3)
