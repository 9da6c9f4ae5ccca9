"""The viewport overlay's glossy shader variant (Blender's gpu module, offscreen) against
core.glossy.shade, the numpy evaluation of the same formula, at every floor vertex
(the same set-up as tests/render/test_glossy_shader.py: pixel centres on the vertices
of a floor parallel to the image plane). Runs in a fresh interpreter like
tests/blender/test_overlay.py, whose helpers it reuses."""
from __future__ import annotations

import importlib.util
import pickle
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
from shgrad_addon.core.receivers import Receivers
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
rows = bake.glossy.index
m = bake.glossy.material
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


_spec_gpu = importlib.util.spec_from_file_location(
    "_shgrad_gpu_interp_helpers", Path(__file__).parents[1] / "render" / "test_glossy_gpu_interp.py")


def test_overlay_interpolates_glossy_coefficients_on_the_gpu_and_follows_an_edit(tmp_path, monkeypatch):
    """GLOSSY_INTERPOLATION = "gpu" (what a hardware GPU gets; llvmpipe here is a software one,
    where "auto" keeps the CPU's texture): the compute pass through Blender's gpu module writes
    the float64 coefficients within the pass's bound, stiff corrections included, and again
    after a light edit (one more pass, the per-bake texture kept); the picture equals the one
    drawn from the CPU's texture."""
    helpers = importlib.util.module_from_spec(_spec_gpu)
    _spec_gpu.loader.exec_module(helpers)
    monkeypatch.setenv("SHGRAD_TEST_OUT", str(tmp_path / "out.pkl"))
    out = _ov._run(_ov.GPU_PRELUDE + """
import pickle
from shgrad_addon.core import glossy
from shgrad_addon.core.bake import PreviewBake
sys.path.insert(0, os.path.join(os.getcwd(), "tests", "render"))
import test_glossy_gpu_interp as T
gpu_ready()
pos, tris, bake = T._bake("hermite")
res = {"auto_on_gpu": overlay.interpolates_on_gpu(), "device": gpu.platform.device_type_get(),
       "stiff_rows": len(bake.corrections.glossy_rows())}
vp = Matrix(T.Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3.5], [0, 0, 0, 1]], float),
                     lens=30.0, resolution_x=40, resolution_y=40).view_projection().tolist())
off = gpu.types.GPUOffScreen(40, 40, format='RGBA32F')

def draw(key, mode, version):
    overlay.GLOSSY_INTERPOLATION = mode
    rad = bake.radiance()
    state = type("P", (), dict(bake=bake, radiance_version=version, geometry_version=0))()
    gd = overlay._glossy_for(key, state)
    with off.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        e = overlay.draw_preview(key, pos, tris, rad, vp, exposure=-1.0, srgb_target=False, glossy=gd,
                                 radiance_version=version, view_origin=(0.0, 0.0, 3.5, 1.0))
        img = read_float(fb, 40, 40)
    tex = np.array(e.glossy_textures[0].read().to_list(), np.float32).reshape(gd.texture_shape)
    return e, gd, tex, img

e, gd, tex0, img0 = draw("gpu", "gpu", 0)
kept = e._per_bake["texture"][1]
_, cpu_gd, _, cpu0 = draw("cpu", "cpu", 0)
res["kinds"] = [type(gd).__name__, type(cpu_gd).__name__]
bake.update(T._lights(0.35))
e, gd1, tex1, img1 = draw("gpu", "gpu", 1)
res["same_texture_object"] = e._per_bake["texture"][1] is kept
res["interpolations"] = e.interpolations
_, _, _, cpu1 = draw("cpu", "cpu", 1)
with open(os.environ["SHGRAD_TEST_OUT"], "wb") as f:
    pickle.dump(dict(tex=[tex0, tex1], img=[img0, img1], cpu=[cpu0, cpu1], order=gd.order), f)
off.free()
print(json.dumps(res))
""")
    assert out["device"] == "SOFTWARE" and out["auto_on_gpu"] is False   # llvmpipe: the CPU's texture by default
    assert out["kinds"] == ["GlossyNodes", "GlossyDraw"] and out["stiff_rows"] > 0
    assert out["same_texture_object"] and out["interpolations"] == 2
    got = pickle.loads((tmp_path / "out.pkl").read_bytes())
    # the same bake, made again here (deterministic): the child's GPU rows against its coefficients
    _, _, bake = helpers._bake("hermite")
    helpers._check_rows(got["tex"][0], bake, got["order"])
    bake.update(helpers._lights(0.35))
    want = helpers._check_rows(got["tex"][1], bake, got["order"])
    assert np.abs(helpers._coefficients(got["tex"][0], got["order"], len(bake.glossy.index)) - want).max() \
        > 1e-2 * np.abs(want).max()                                   # the edit shows in the texture
    for img, cpu in zip(got["img"], got["cpu"]):
        assert img[..., 3].mean() > 0.5
        np.testing.assert_allclose(img, cpu, rtol=0, atol=2e-5 * np.abs(cpu).max())
