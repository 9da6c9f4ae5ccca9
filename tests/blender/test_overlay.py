"""The viewport overlay's real shader, drawn offscreen headless.

bpy's GPU state is process-global (and a Workbench render is needed before the
gpu module draws in background mode: STACK.md), so each scenario runs in a
fresh interpreter and reports JSON on its last stdout line. Expected pixels
are computed here, independently of shgrad's own view-transform code.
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

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent

pytest.importorskip("bpy")


def _oetf(x):
    """sRGB transfer function (IEC 61966-2-1), written out again here on purpose."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.abs(x) ** (1 / 2.4) - 0.055)


def _standard(radiance, exposure):
    return _oetf(np.clip(radiance * 2.0 ** exposure, 0.0, 1.0))


def _run(body: str, timeout=120) -> dict:
    prelude = f"""
import os, sys, json, tempfile
sys.path[:0] = [{str(ROOT)!r}, {str(HERE)!r}, {str(HERE.parent)!r}]
"""
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="shgrad-overlay-"))
    proc = subprocess.run([sys.executable, "-c", prelude + textwrap.dedent(body)], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=str(ROOT))
    if proc.returncode != 0:
        raise AssertionError(f"subprocess failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


GPU_PRELUDE = """
import bpy, gpu, numpy as np
from mathutils import Matrix
import _ui_helpers as H
H.register_addon()
from shgrad_addon.blender import overlay

from gpu_warmup import make_gpu_usable as gpu_ready

def read_float(fb, w, h):
    # into a numpy-backed Buffer: np.asarray(read_color()) would scramble rows (STACK.md)
    arr = np.zeros((h, w, 4), np.float32)
    fb.read_color(0, 0, w, h, 4, 0, 'FLOAT', data=gpu.types.Buffer('FLOAT', (h, w, 4), arr))
    return arr

def plane(n, lo, hi, z):
    t = np.linspace(lo, hi, n + 1)
    X, Y = np.meshgrid(t, t)
    pos = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    tris = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            tris += [(a, a + 1, a + n + 2), (a, a + n + 2, a + n + 1)]
    return pos, np.array(tris, np.uint32)
"""


def test_overlay_shader_draws_the_standard_view_transform_and_tests_depth():
    out = _run(GPU_PRELUDE + """
W = H_ = 40
gpu_ready()
# Plane A (z = 0) spans x, y in [-1, 1]: with view_projection = identity its
# world x, y are NDC, so pixel (i, j) samples x = (2 i + 1) / W - 1. Radiance is
# affine in x, y, which linear interpolation over any triangulation reproduces
# exactly; it crosses the sRGB toe (< 0.0031308) and the clamp (> 1).
pos, tris = plane(4, -1.0, 1.0, 0.0)
rad = np.stack([0.001 + 0.6 * (pos[:, 0] + 1), 0.05 + 0.2 * (pos[:, 1] + 1), np.full(len(pos), 0.002)], 1)
# Plane B in front (NDC z = -0.5, nearer with LESS_EQUAL) over the upper right quadrant only
posb, trisb = plane(2, 0.0, 1.0, -0.5)
radb = np.tile([0.3, 0.0, 0.7], (len(posb), 1))
vp = Matrix.Identity(4)
off = gpu.types.GPUOffScreen(W, H_, format='RGBA32F')
res = {}
with off.bind():
    fb = gpu.state.active_framebuffer_get()
    for exposure in (0.0, 1.0, -3.0):
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        overlay.draw_preview("A", pos, tris, rad, vp, exposure=exposure, srgb_target=False)
        res[f"plain{exposure}"] = read_float(fb, W, H_).tolist()
    # depth: B drawn first, then A; and A first, then B: B wins where it covers A both times
    for order in ("BA", "AB"):
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        for key in order:
            if key == "A":
                overlay.draw_preview("A", pos, tris, rad, vp, exposure=0.0, srgb_target=False)
            else:
                overlay.draw_preview("B", posb, trisb, radb, vp, exposure=0.0, srgb_target=False)
        res[f"depth{order}"] = read_float(fb, W, H_).tolist()
    res["depth_test_after"] = gpu.state.depth_test_get()
off.free()
# the viewport's target: an sRGB-encoded attachment (Blender's overlay buffer is SRGBA8);
# the shader hands over linear values and the hardware encodes them
tex = gpu.types.GPUTexture((W, H_), format='SRGB8_A8')
dep = gpu.types.GPUTexture((W, H_), format='DEPTH_COMPONENT32F')
fb = gpu.types.GPUFrameBuffer(color_slots=tex, depth_slot=dep)
with fb.bind():
    fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
    overlay.draw_preview("A", pos, tris, rad, vp, exposure=0.0, srgb_target=True)
res["srgb_bytes"] = np.array(tex.read().to_list(), dtype=np.int64).reshape(H_, W, 4).tolist()
res["uploads"] = overlay._cache["A"].uploads
print(json.dumps(res))
""")
    W = 40
    x = (2 * np.arange(W) + 1) / W - 1                       # pixel-centre NDC coordinates
    X, Y = np.meshgrid(x, x)                                 # rows bottom-up, as read_color returns them
    lin = np.stack([0.001 + 0.6 * (X + 1), 0.05 + 0.2 * (Y + 1), np.full_like(X, 0.002)], -1)
    for exposure in (0.0, 1.0, -3.0):
        img = np.array(out[f"plain{exposure}"])
        np.testing.assert_allclose(img[..., :3], _standard(lin, exposure), atol=2e-4,
                                   err_msg=f"exposure {exposure}")
        assert np.all(img[..., 3] == 1.0)
    for order in ("BA", "AB"):
        img = np.array(out[f"depth{order}"])
        front, rest = (X > 0) & (Y > 0), (X < 0) | (Y < 0)
        np.testing.assert_allclose(img[front][:, :3], np.tile(_standard(np.array([0.3, 0.0, 0.7]), 0.0),
                                                              (front.sum(), 1)), atol=2e-4, err_msg=order)
        np.testing.assert_allclose(img[rest][:, :3], _standard(lin[rest], 0.0), atol=2e-4, err_msg=order)
    assert out["depth_test_after"] == 'NONE'                # state restored after drawing
    srgb = np.array(out["srgb_bytes"])[..., :3]
    assert np.abs(srgb - np.round(_standard(lin, 0.0) * 255)).max() <= 1
    assert out["uploads"] == 1   # many draws of unchanged radiance: one upload


def test_radiance_is_uploaded_only_when_it_changes():
    out = _run(GPU_PRELUDE + """
gpu_ready()
pos, tris = plane(3, -1.0, 1.0, 0.0)
rad = np.full((len(pos), 3), 0.5)
off = gpu.types.GPUOffScreen(8, 8, format='RGBA32F')
res = {}
with off.bind():
    e = overlay.draw_preview("k", pos, tris, rad, Matrix.Identity(4), geometry_version=1, radiance_version=1)
    first_positions = e.positions
    for _ in range(3):
        overlay.draw_preview("k", pos, tris, rad, Matrix.Identity(4), geometry_version=1, radiance_version=1)
    res["after_redraws"] = e.uploads
    overlay.draw_preview("k", pos, tris, rad * 2, Matrix.Identity(4), geometry_version=1, radiance_version=2)
    res["after_edit"] = e.uploads
    res["positions_kept"] = e.positions is first_positions
    overlay.draw_preview("k", pos, tris, rad, Matrix.Identity(4), geometry_version=2, radiance_version=2)
    res["after_rebake"] = e.uploads
    res["positions_rebuilt"] = e.positions is not first_positions
off.free()
overlay.disable()
res["freed"] = not overlay._cache and overlay._shader is None and not overlay.is_enabled()
print(json.dumps(res))
""")
    assert out == {"after_redraws": 1, "after_edit": 2, "positions_kept": True, "after_rebake": 3,
                   "positions_rebuilt": True, "freed": True}


def test_viewport_draw_callback_shows_the_baked_preview():
    """The real POST_VIEW callback on a baked scene, with a top-down orthographic view in which
    every other pixel centre is a floor vertex: those pixels carry that vertex's radiance."""
    out = _run(GPU_PRELUDE + """
scene = H.build_scene(floor_cuts=20, floor_size=4.0)      # vertices every 0.2 from -2 to 2
# a diffuse floor (no material would be Principled, whose dielectric highlight is view-dependent)
mat = bpy.data.materials.new("Matte")
mat.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
bpy.data.objects["Floor"].data.materials.append(mat)
# the emissive quads above the floor would be drawn over it (the camera sees them): hide them from
# camera rays, as the floor's pixels are what this compares (test_emitters_are_drawn... draws them)
for ob in bpy.data.objects:
    if ob.name.startswith("Glow"):
        ob.visible_camera = False
bpy.context.view_layer.update()
scene.shgrad.exposure = -1.0
gpu_ready()
assert bpy.ops.shgrad.bake() == {'FINISHED'}
from shgrad_addon.blender import state
p = state.get(scene.name)
W = 41                                                    # pixel size 0.1, centres at -2.0 + 0.1 k
s = 1 / 2.05
off = gpu.types.GPUOffScreen(W, W, format='RGBA32F')
with off.bind():
    fb = gpu.state.active_framebuffer_get()
    fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
    with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
        gpu.matrix.load_matrix(Matrix.Identity(4))
        # camera above the floor looking down -Z: NDC z = -z/10 (floor at depth 0.5, lights nearer)
        gpu.matrix.load_projection_matrix(Matrix(((s, 0, 0, 0), (0, s, 0, 0), (0, 0, -0.1, 0), (0, 0, 0, 1))))
        overlay._draw_callback()
    img = read_float(fb, W, W)
print(json.dumps({"img": img.tolist(), "pos": p.collected.receivers.positions.tolist(),
                  "rad": p.radiance.tolist(), "enabled": overlay.is_enabled()}))
""")
    img = np.array(out["img"])
    pos, rad = np.array(out["pos"]), np.array(out["rad"])
    assert out["enabled"]                                   # no drawing error switched it off
    # vertices on the floor's outline lie exactly on triangle edges that the
    # rasterizer's fill rule may leave out: compare the interior ones
    inner = np.all(np.abs(pos[:, :2]) < 1.99, axis=1)
    # and only vertices at pixel centres (refinement adds some between them)
    fi, fj = ((pos[:, :2] + 2.05) / 0.1 - 0.5).T
    inner &= (np.abs(fi - np.round(fi)) < 1e-6) & (np.abs(fj - np.round(fj)) < 1e-6)
    pos, rad = pos[inner], rad[inner]
    i = np.round((pos[:, 0] + 2.05) / 0.1 - 0.5).astype(int)
    j = np.round((pos[:, 1] + 2.05) / 0.1 - 0.5).astype(int)
    assert len(pos) > 300
    # the callback targets Blender's sRGB-encoded overlay buffer: it writes clamped, exposed linear values
    expected = np.clip(rad * 2.0 ** -1.0, 0, 1)
    np.testing.assert_allclose(img[j, i, :3], expected, atol=2e-3 * max(1.0, expected.max()))
    assert np.all(img[j, i, 3] == 1.0)


def test_headless_glsl_compiles_in_a_plain_gl_context():
    """The same sources, completed by render/glsl.py, in moderngl (the next issue's renderer)."""
    out = _run("""
import numpy as np, moderngl
from shgrad_addon.render import glsl
ctx = moderngl.create_standalone_context(backend='egl')
with ctx:
    vs, fs = glsl.standalone_sources()
    prog = ctx.program(vertex_shader=vs, fragment_shader=fs)
    prog["view_projection"].write(np.eye(4, dtype='f4').tobytes())
    prog["exposure"].value = 0.0
    prog["depth_bias"].value = 0.0
    prog["srgb_target"].value = 0
    pos = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], 'f4')
    rad = np.tile(np.array([0.18, 0.0031308, 2.0], 'f4'), (4, 1))
    vbo = ctx.buffer(np.hstack([pos, rad]).astype('f4').tobytes())
    ibo = ctx.buffer(np.array([0, 1, 2, 0, 2, 3], 'i4').tobytes())
    vao = ctx.vertex_array(prog, [(vbo, '3f 3f', 'pos', 'radiance')], ibo)
    fbo = ctx.simple_framebuffer((4, 4), components=4, dtype='f4')
    fbo.use(); fbo.clear(); vao.render()
    px = np.frombuffer(fbo.read(components=4, dtype='f4'), 'f4').reshape(4, 4, 4)
print(json.dumps(px[1, 1].tolist()))
""")
    np.testing.assert_allclose(out[:3], _standard(np.array([0.18, 0.0031308, 2.0]), 0.0), atol=1e-5)


def test_a_face_shaded_on_both_sides_shows_the_side_the_view_is_on():
    """Through Blender's gpu module (draw_range with back-face culling for faces with a back
    copy, render/faces.py): a square whose front (red, counter-clockwise in x, y) has a
    reversed back copy over its own vertices (blue) shows red from one side and blue from the
    other; a square without a back copy shows its one radiance from both."""
    out = _run(GPU_PRELUDE + """
W = 16
gpu_ready()
pos, tris = plane(2, -1.0, 1.0, 0.0)
n = len(pos)
pos2 = np.concatenate([pos, pos])
tris2 = np.concatenate([tris, tris[:, ::-1] + n]).astype(np.uint32)
rad2 = np.concatenate([np.tile([1.0, 0.0, 0.0], (n, 1)), np.tile([0.0, 0.0, 1.0], (n, 1))])
res = {}
off = gpu.types.GPUOffScreen(W, W, format='RGBA32F')
with off.bind():
    fb = gpu.state.active_framebuffer_get()
    # identity: counter-clockwise in x, y is counter-clockwise on screen (the front);
    # mirrored in x, the same triangles turn clockwise: the back is seen
    for name, vp in (("front", Matrix.Identity(4)), ("back", Matrix.Scale(-1.0, 4, (1, 0, 0)))):
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        overlay.draw_preview("two", pos2, tris2, rad2, vp, exposure=0.0, srgb_target=False)
        res["two_" + name] = read_float(fb, W, W).tolist()
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        overlay.draw_preview("one", pos, tris, rad2[:n], vp, exposure=0.0, srgb_target=False)
        res["one_" + name] = read_float(fb, W, W).tolist()
    res["culling_after"] = gpu.state.face_culling_get() if hasattr(gpu.state, "face_culling_get") else "NONE"
off.free()
res["culled"] = overlay._cache["two"].culled
print(json.dumps(res))
""")
    assert out["culled"] == 16
    for name, colour in (("front", (1, 0, 0)), ("back", (0, 0, 1))):
        img = np.array(out["two_" + name])
        assert np.all(img[..., 3] == 1.0), name
        np.testing.assert_allclose(img[..., :3], np.broadcast_to(colour, img[..., :3].shape), atol=1e-6)
        one = np.array(out["one_" + name])
        np.testing.assert_allclose(one[..., :3], np.broadcast_to((1, 0, 0), one[..., :3].shape), atol=1e-6)
    assert out["culling_after"] == "NONE"


def test_emitters_the_camera_sees_are_drawn_with_their_emission_and_follow_a_light_edit():
    """An emissive quad (Emission shader, visible to camera) is drawn by the overlay with the
    radiance it emits; one hidden from camera rays is not; moving the light moves its drawing."""
    out = _run(GPU_PRELUDE + """
scene = H.build_scene(floor_cuts=4, floor_size=4.0, quads=2, area_light=False)
bpy.data.objects["Glow1"].visible_camera = False
bpy.context.view_layer.update()
gpu_ready()
assert bpy.ops.shgrad.bake() == {'FINISHED'}
from shgrad_addon.blender import state
p = state.get(scene.name)
W = 64
s = 1 / 2.0
def draw():
    off = gpu.types.GPUOffScreen(W, W, format='RGBA32F')
    with off.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
            gpu.matrix.load_matrix(Matrix.Identity(4))
            gpu.matrix.load_projection_matrix(Matrix(((s, 0, 0, 0), (0, s, 0, 0), (0, 0, -0.1, 0), (0, 0, 0, 1))))
            overlay._draw_callback()
        img = read_float(fb, W, W)
    off.free()
    return img
g0 = bpy.data.objects["Glow0"]
res = {"before": draw().tolist(), "seen": p.light_seen.tolist(),
       "centre0": list(g0.matrix_world.translation), "lights": p.bake.lights.radiance.tolist()}
g0.location.x += 1.0
bpy.context.view_layer.update()
res["after"] = draw().tolist()
res["centre1"] = list(g0.matrix_world.translation)
res["updates"] = state.get(scene.name).updates
print(json.dumps(res))
""")
    assert out["seen"] == [True, False] and out["updates"] >= 1
    L = np.array(out["lights"][0])                        # Glow0's emitted radiance (the bake's light)
    expected = np.clip(L, 0, 1)                           # exposure 0, clamped linear (sRGB target)
    W, half = 64, 2.0                                      # NDC x = world x / 2
    for key, c in (("before", out["centre0"]), ("after", out["centre1"])):
        img = np.array(out[key])
        i = int((c[0] / half + 1) / 2 * W)
        j = int((c[1] / half + 1) / 2 * W)
        np.testing.assert_allclose(img[j, i, :3], expected, atol=2e-3)
    # where Glow0 was and is no more: the floor shows again
    img0, img1 = np.array(out["before"]), np.array(out["after"])
    c = out["centre0"]
    i, j = int((c[0] / half + 1) / 2 * W), int((c[1] / half + 1) / 2 * W)
    assert np.abs(img1[j, i, :3] - expected).max() > 0.05
