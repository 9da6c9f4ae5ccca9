"""The headless renderer draws what an independent numpy rasteriser says it should.

Every GL run happens in a fresh interpreter (another test module in this
pytest process uses Blender's ``gpu``, which shares the thread's GL context
with moderngl: STACK.md). The parent builds the scenes and cameras, the
child renders them all in one process (one context, as in real use) and
pickles the images back; references are computed here from the Camera's
Blender-checked projection (``world_to_pixel``, ``world_to_camera_view``),
not from the GL matrices.
"""
from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np
import pytest

from shgrad_addon.render.camera import Camera

pytest.importorskip("moderngl")
ROOT = Path(__file__).resolve().parents[2]

CHILD = r"""
import ctypes, pickle, sys, time
import numpy as np
from shgrad_addon.render import headless

with open(sys.argv[1], "rb") as f:
    jobs = pickle.load(f)
out = {}
for name, cam, pos, tris, rad, kw, max_tile in jobs:
    headless.MAX_TILE = max_tile
    out[name] = headless.render_preview(cam, pos, tris, rad, **kw)
headless.MAX_TILE = 4096

# a receiver mesh of the demo's size: 1.3 M vertices, 2.6 M triangles
n = 1140
t = np.linspace(-2, 2, n)
X, Y = np.meshgrid(t, t)
pos = np.stack([X.ravel(), Y.ravel(), 0.1 * np.sin(3 * X.ravel())], 1)
a = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
tris = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
rad = np.abs(pos) + 0.1
cam = headless.Camera.look_at((3, -4, 3), (0, 0, 0), resolution_x=960, resolution_y=540)
headless.render_preview(cam, pos[:3], tris[:1] * 0, rad[:3])       # warm: shader compiled, context up
t0 = time.perf_counter()
big = headless.render_preview(cam, pos, tris, rad)
out["big_seconds"] = time.perf_counter() - t0
out["big_coverage"] = float(big[..., 3].mean())

egl = ctypes.CDLL("libEGL.so.1")
egl.eglGetCurrentContext.restype = ctypes.c_void_p
out["current_after"] = egl.eglGetCurrentContext()     # ours must never be left current
out["contexts"] = id(headless.context()) == id(headless._ctx)
with open(sys.argv[2], "wb") as f:
    pickle.dump(out, f)
"""


def _render_all(jobs) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp, "in.pkl"), Path(tmp, "out.pkl")
        src.write_bytes(pickle.dumps(jobs))
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        proc = subprocess.run([sys.executable, "-c", CHILD, str(src), str(dst)], capture_output=True, text=True,
                              timeout=120, env=env, cwd=str(ROOT))
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        return pickle.loads(dst.read_bytes())


# -- the independent reference ---------------------------------------------------------
def _reference(cam: Camera, pos, tris, rad, samples=1, background=(0, 0, 0, 0), margin=1e-3):
    """Nearest-surface rasterisation at the N x N sub-pixel centres, perspective-correct
    interpolation of radiance; returns (image, ambiguous) where ambiguous marks pixels with a
    sample within `margin` px of some triangle edge (the fill rule may go either way there)."""
    w, h = cam.pixel_size()
    n = samples
    xs = (np.arange(w * n) + 0.5) / n
    ys = (np.arange(h * n) + 0.5) / n
    qx, qy = np.meshgrid(xs, ys)                       # rows top-down, like the image
    qx, qy = qx.ravel(), qy.ravel()
    px = cam.world_to_pixel(pos)
    depth = cam.world_to_camera_view(pos)[:, 2]
    persp = cam.type == "PERSP"
    best = np.full(qx.size, np.inf)
    colour = np.zeros((qx.size, 3))
    ambiguous = np.zeros(qx.size, bool)
    for tri in np.asarray(tris):
        p = px[tri]
        area = (p[1, 0] - p[0, 0]) * (p[2, 1] - p[0, 1]) - (p[2, 0] - p[0, 0]) * (p[1, 1] - p[0, 1])
        if abs(area) < 1e-12:
            continue
        b = []
        for i in range(3):
            a0, a1 = p[(i + 1) % 3], p[(i + 2) % 3]
            e = ((a1[0] - a0[0]) * (qy - a0[1]) - (a1[1] - a0[1]) * (qx - a0[0])) / area
            ambiguous |= (np.abs(e * area) / np.hypot(*(a1 - a0)) < margin) & (qx > p[:, 0].min() - 1) & \
                (qx < p[:, 0].max() + 1) & (qy > p[:, 1].min() - 1) & (qy < p[:, 1].max() + 1)
            b.append(e)
        b = np.stack(b, 1)
        inside = np.all(b >= 0, axis=1)
        wts = b / depth[tri] if persp else b           # perspective-correct: affine in 1/depth
        wts = wts / wts.sum(axis=1, keepdims=True)
        z = wts @ depth[tri]
        win = inside & (z < best)
        best[win] = z[win]
        colour[win] = wts[win] @ rad[tri]
    covered = np.isfinite(best)
    img = np.where(covered[:, None], np.c_[colour, np.ones(qx.size)], np.asarray(background, float))
    img = img.reshape(h, n, w, n, 4).mean(axis=(1, 3))
    return img, ambiguous.reshape(h, n, w, n).any(axis=(1, 3)), covered.reshape(h, n, w, n).mean(axis=(1, 3))


def _plane(n, origin, du, dv, rng, jitter=0.25):
    """An n x n grid of quads over origin + s du + t dv with jittered interior vertices."""
    s, t = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    inner = (s > 0) & (s < 1) & (t > 0) & (t < 1)
    s = s + inner * rng.uniform(-jitter, jitter, s.shape) / n
    t = t + inner * rng.uniform(-jitter, jitter, t.shape) / n
    pos = origin + s.ravel()[:, None] * du + t.ravel()[:, None] * dv
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    tris = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    return pos, tris.astype(np.uint32)


def _scene():
    rng = np.random.default_rng(3)
    pa, ta = _plane(6, np.array([-1.0, -1.0, 0.0]), np.array([2.0, 0.0, 0.3]), np.array([0.0, 2.0, 0.0]), rng)
    pb, tb = _plane(3, np.array([-0.3, -0.6, 0.6]), np.array([0.9, 0.2, 0.0]), np.array([0.0, 0.8, 0.25]), rng)
    ra = rng.uniform(0.05, 3.0, (len(pa), 3))
    rb = rng.uniform(0.05, 3.0, (len(pb), 3))
    pos = np.concatenate([pa, pb])
    rad = np.concatenate([ra, rb])
    back_first = np.concatenate([ta, tb + len(pa)])
    front_first = np.concatenate([tb + len(pa), ta])
    return pos, back_first, front_first, rad


CAM_PERSP = Camera.look_at((0.8, -2.6, 2.4), (0.0, 0.0, 0.2), lens=35.0, shift_x=0.08, shift_y=-0.05,
                           resolution_x=90, resolution_y=60, pixel_aspect_x=1.2, clip_start=0.5, clip_end=20)
CAM_ORTHO = Camera.look_at((0.2, 0.1, 5.0), (0.2, 0.1, 0.0), up=(0.3, 1, 0), type="ORTHO", ortho_scale=2.7,
                           resolution_x=64, resolution_y=80, sensor_fit="HORIZONTAL", clip_start=0.1, clip_end=10)
FAR = np.array([1.0e4, -2.0e4, 5.0e3])
TRI = (np.array([[-0.71, -0.53, 0.0], [0.83, -0.37, 0.0], [0.05, 0.91, 0.0]]), np.array([[0, 1, 2]], np.uint32))
BG = (0.1, 0.2, 0.3, 1.0)


@pytest.fixture(scope="module")
def rendered():
    pos, back_first, front_first, rad = _scene()
    far_cam = CAM_PERSP.with_(matrix_world=CAM_PERSP.matrix_world + np.pad(FAR[:, None], ((0, 1), (3, 0))))
    tri_pos, tri = TRI
    jobs = [
        ("persp_back_first", CAM_PERSP, pos, back_first, rad, {}, 4096),
        ("persp_front_first", CAM_PERSP, pos, front_first, rad, {}, 4096),
        ("ortho", CAM_ORTHO, pos, back_first, rad, {}, 4096),
        ("persp_ss3_tiles", CAM_PERSP, pos, back_first, rad, dict(samples=3), 4096),
        ("persp_ss3_small_tiles", CAM_PERSP, pos, back_first, rad, dict(samples=3), 50),
        ("far", far_cam, pos + FAR, back_first, rad, {}, 4096),
        ("exposure", CAM_PERSP, pos, back_first, rad, dict(exposure=2.0), 4096),
        ("tri_bg", CAM_ORTHO, tri_pos, tri, np.tile([2.0, 1.0, 0.5], (3, 1)), dict(background=BG), 4096),
        ("tri_ss4", CAM_ORTHO, tri_pos, tri, np.tile([2.0, 1.0, 0.5], (3, 1)), dict(samples=4), 4096),
        ("empty", CAM_ORTHO, tri_pos, tri[:0], np.ones((3, 3)), dict(background=BG), 4096),
    ]
    sq_pos, sq_tri, sq_rad = _two_sided_square()
    for side, eye in (("above", (0, 0, 3)), ("below", (0, 0, -3))):
        cam = Camera.look_at(eye, (0, 0, 0), up=(0, 1, 0), type="ORTHO", ortho_scale=2.0, resolution_x=16,
                             resolution_y=16)
        jobs.append((f"two_sided_{side}", cam, sq_pos, sq_tri, sq_rad, {}, 4096))
        jobs.append((f"one_sided_{side}", cam, sq_pos[:4], sq_tri[:2], sq_rad[:4], {}, 4096))
    return dict(scene=(pos, back_first, front_first, rad), out=_render_all(jobs))


@pytest.mark.parametrize("name,cam", [("persp_back_first", CAM_PERSP), ("persp_front_first", CAM_PERSP),
                                      ("ortho", CAM_ORTHO)])
def test_pixel_centres_carry_the_interpolated_radiance_of_the_nearest_surface(rendered, name, cam):
    pos, back_first, front_first, rad = rendered["scene"]
    img = rendered["out"][name]
    w, h = cam.pixel_size()
    assert img.shape == (h, w, 4) and img.dtype == np.float32
    ref, ambiguous, _ = _reference(cam, pos, back_first, rad)
    sure = ~ambiguous
    assert sure.mean() > 0.9
    # float32 positions and interpolation on the GPU: ~1e-6 relative; 1e-4 of the largest radiance (3)
    np.testing.assert_allclose(img[sure], ref[sure], atol=3e-4, rtol=0)
    # the occluding plane really occludes: its pixels differ from what the back plane alone gives there
    back_only, amb2, cov_back = _reference(cam, pos, back_first[:72], rad)
    hidden = sure & ~amb2 & (cov_back == 1) & (np.abs(ref - back_only)[..., :3].max(-1) > 0.05)
    assert hidden.sum() > 50
    assert np.all(np.abs(img[hidden] - back_only[hidden]).max(-1) > 0.04)


def _two_sided_square():
    """A square facing +z (red) and its back over copies facing -z (blue), as core/sides.py makes
    a face lit on both sides: counter-clockwise around each copy's normal."""
    pos = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0.0]])
    front = np.array([[0, 1, 2], [0, 2, 3]])
    tri = np.concatenate([front, front[:, ::-1] + 4])
    rad = np.concatenate([np.tile([1.0, 0, 0], (4, 1)), np.tile([0, 0, 1.0], (4, 1))])
    return np.concatenate([pos, pos]), tri, rad


@pytest.mark.parametrize("side, colour", [("above", (1, 0, 0)), ("below", (0, 0, 1))])
def test_a_face_shaded_on_both_sides_shows_the_side_the_camera_is_on(rendered, side, colour):
    img = rendered["out"][f"two_sided_{side}"]
    assert np.all(img[..., 3] == 1)
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(colour, img[..., :3].shape), atol=1e-6)
    # a face with one side is drawn from both, with that side's radiance (no culling)
    one = rendered["out"][f"one_sided_{side}"]
    assert np.all(one[..., 3] == 1)
    np.testing.assert_allclose(one[..., :3], np.broadcast_to((1, 0, 0), one[..., :3].shape), atol=1e-6)


def test_drawing_order_does_not_matter(rendered):
    a, b = rendered["out"]["persp_back_first"], rendered["out"]["persp_front_first"]
    assert np.mean(np.all(a == b, axis=-1)) > 0.98     # only pixels on silhouette edges may differ


def test_supersampling_is_the_box_filter_and_tiles_are_seamless(rendered):
    pos, back_first, _, rad = rendered["scene"]
    img = rendered["out"]["persp_ss3_tiles"]
    ref, ambiguous, _ = _reference(CAM_PERSP, pos, back_first, rad, samples=3)
    np.testing.assert_allclose(img[~ambiguous], ref[~ambiguous], atol=3e-4, rtol=0)
    # 50-px tiles (16 x 16 output pixels each, at 3 x 3 samples) give the same image, up to the
    # float32 rounding of the per-tile matrices (measured 6e-6 relative); a seam would be O(1)
    np.testing.assert_allclose(rendered["out"]["persp_ss3_small_tiles"], img, atol=1e-6, rtol=2e-5)


def test_a_scene_far_from_the_origin_renders_like_one_at_it(rendered):
    far, near = rendered["out"]["far"], rendered["out"]["persp_back_first"]
    same = np.all(np.abs(far - near) < 1e-3, axis=-1)
    assert same.mean() > 0.98                          # float32 world positions at 2e4 would be ~2 mm off


def test_exposure_scales_linear_radiance_without_clamping(rendered):
    a, b = rendered["out"]["persp_back_first"], rendered["out"]["exposure"]
    np.testing.assert_allclose(b[..., :3], 4.0 * a[..., :3], rtol=1e-6)
    assert b[..., :3].max() > 4.0                      # linear: above 1, not view-transformed
    np.testing.assert_array_equal(b[..., 3], a[..., 3])


def test_alpha_is_coverage_and_uncovered_pixels_show_the_background(rendered):
    pos, tri = TRI
    rad = np.array([2.0, 1.0, 0.5])
    img = rendered["out"]["tri_bg"]
    _, amb, cov = _reference(CAM_ORTHO, pos, tri, np.tile(rad, (3, 1)), margin=1e-4)
    inside, outside = (cov == 1) & ~amb, (cov == 0) & ~amb
    assert inside.sum() > 100 and outside.sum() > 100
    np.testing.assert_allclose(img[inside], np.tile([*rad, 1.0], (inside.sum(), 1)), rtol=1e-6)
    np.testing.assert_array_equal(img[outside], np.tile(np.float32(BG), (outside.sum(), 1)))
    # 4 x 4 samples: alpha = fraction of covered sub-pixel centres, colour premultiplied over transparent black
    img4 = rendered["out"]["tri_ss4"]
    ref4, amb4, cov4 = _reference(CAM_ORTHO, pos, tri, np.tile(rad, (3, 1)), samples=4, margin=1e-4)
    edge = (cov4 > 0) & (cov4 < 1)
    assert edge.sum() > 20
    sure = ~amb4
    np.testing.assert_allclose(img4[sure][:, 3], cov4[sure], atol=1e-6)
    np.testing.assert_allclose(img4[sure][:, :3], cov4[sure][:, None] * rad, rtol=1e-5, atol=1e-6)


def test_no_triangles_gives_the_background(rendered):
    img = rendered["out"]["empty"]
    assert img.shape == (80, 64, 4)
    np.testing.assert_array_equal(img, np.broadcast_to(np.float32(BG), img.shape))


def test_a_demo_sized_mesh_renders_in_well_under_a_second_and_leaves_no_context_current(rendered):
    out = rendered["out"]
    assert 0.3 < out["big_coverage"] < 1.0
    # ~0.4 s on 2 cores with llvmpipe; bound loose for busy CI machines, tight enough to catch a 10x slip
    assert out["big_seconds"] < 3.0, out["big_seconds"]
    assert out["current_after"] is None and out["contexts"]


BLENDER_CHILD = r"""
import os, sys, json, tempfile
import numpy as np
import bpy, gpu
from shgrad_addon.render.camera import Camera
from shgrad_addon.render import headless

from gpu_warmup import make_gpu_usable as gpu_ready

def offscreen_clear(value):
    off = gpu.types.GPUOffScreen(4, 4, format='RGBA32F')
    with off.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=(value, 0.0, 0.0, 1.0))
        arr = np.zeros((4, 4, 4), np.float32)
        fb.read_color(0, 0, 4, 4, 4, 0, 'FLOAT', data=gpu.types.Buffer('FLOAT', (4, 4, 4), arr))
    off.free()
    return float(arr[0, 0, 0])

gpu_ready()
res = {"before": offscreen_clear(0.25)}
cam = Camera.look_at((0, 0, 3), (0, 0, 0), up=(0, 1, 0), type="ORTHO", ortho_scale=2.0, resolution_x=8, resolution_y=8)
pos = np.array([[-2, -2, 0], [2, -2, 0], [0, 2, 0.0]])
img = headless.render_preview(cam, pos, np.array([[0, 1, 2]]), np.full((3, 3), 0.5))
res["headless"] = float(img[4, 4, 0])
res["after"] = offscreen_clear(0.75)            # Blender's context still current and working
img = headless.render_preview(cam, pos, np.array([[0, 1, 2]]), np.full((3, 3), 0.125))
res["headless_again"] = float(img[4, 4, 0])
res["after_again"] = offscreen_clear(0.5)
print(json.dumps(res))
"""


def test_headless_rendering_leaves_blenders_gpu_context_working():
    pytest.importorskip("bpy")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")]),
               BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="shgrad-hl-"))
    proc = subprocess.run([sys.executable, "-c", BLENDER_CHILD], capture_output=True, text=True, timeout=120,
                          env=env, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    import json

    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res == {"before": 0.25, "headless": 0.5, "after": 0.75, "headless_again": 0.125, "after_again": 0.5}


def test_demo_receivers_are_triangulated_floor_and_spheres():
    pytest.importorskip("scipy")
    from shgrad_addon.core.demo_scene import SPHERES, receiver_triangles, stained_glass

    scene = stained_glass(lights=20, receivers=12000)
    tris = receiver_triangles(scene)
    pos = scene.positions
    r = scene.floor_resolution
    assert tris.dtype == np.uint32 and tris.max() < len(pos)
    floor = tris[: 2 * (r - 1) ** 2]
    assert floor.max() < r * r
    area = lambda t: 0.5 * np.linalg.norm(np.cross(pos[t[:, 1]] - pos[t[:, 0]], pos[t[:, 2]] - pos[t[:, 0]]), axis=1)
    extent = scene.floor_size * (r - 1) / r                      # vertex centres span one cell less than the floor
    assert abs(area(floor).sum() - extent ** 2) < 1e-9
    start = r * r
    for count, (_, _, _, radius) in zip(scene.sphere_counts, SPHERES):
        t = tris[(tris.min(axis=1) >= start) & (tris.max(axis=1) < start + count)]
        assert abs(area(t).sum() / (4 * np.pi * radius ** 2) - 1) < 0.02   # closed hull of the sphere's points
        start += count
    assert start == len(pos) and len(tris) == len(floor) + sum(2 * c - 4 for c in scene.sphere_counts)
