"""The bpy-free Camera frames images exactly as Blender does.

The reference is Blender itself, run in a fresh interpreter (so nothing this
process imports can change its state): ``bpy_extras.object_utils.
world_to_camera_view`` for where points land in the image and
``Object.calc_matrix_camera`` for the projection matrix, over perspective and
orthographic cameras, every sensor fit, non-square resolutions, pixel aspect
!= 1, shift, a resolution percentage, and rotated, translated, non-uniformly
scaled cameras. Blender's mathutils computes in float32, so agreement is
bounded by float32 rounding (~1e-7 relative), not by the model.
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

from shgrad_addon.core.errors import InvalidInputError
from shgrad_addon.render.camera import Camera

ROOT = Path(__file__).resolve().parents[2]

# Blender's results are float32: world_to_camera_view chains a float32
# matrix inverse, a float32 view frame and a division, each ~6e-8 relative;
# so errors are relative to the coordinate (points reach several image widths
# outside the frame): 2e-6 x (1 + |value|) is ~80 float32 ulps (measured worst 2.4e-6).
TOL_IMAGE = 5e-6
TOL_DEPTH_REL = 2e-6
TOL_MATRIX_REL = 2e-6

# (camera type, sensor fit, resolution x, y, percentage, pixel aspect x, y, shift x, y)
SETTINGS = [
    ("PERSP", "AUTO", 1920, 1080, 100, 1.0, 1.0, 0.0, 0.0),
    ("PERSP", "AUTO", 640, 960, 100, 1.0, 1.0, 0.15, -0.1),     # portrait: AUTO fits the height
    ("PERSP", "AUTO", 800, 600, 100, 2.0, 1.0, 0.0, 0.0),       # pixel aspect turns the fit vertical
    ("PERSP", "AUTO", 1000, 500, 50, 1.0, 1.7, -0.2, 0.3),
    ("PERSP", "HORIZONTAL", 640, 960, 100, 1.0, 1.0, 0.25, 0.05),
    ("PERSP", "HORIZONTAL", 1280, 720, 100, 1.3, 1.0, 0.0, -0.3),
    ("PERSP", "VERTICAL", 1280, 720, 100, 1.0, 1.0, -0.1, 0.2),
    ("PERSP", "VERTICAL", 480, 640, 200, 1.0, 2.5, 0.3, 0.0),
    ("ORTHO", "AUTO", 1920, 1080, 100, 1.0, 1.0, 0.0, 0.0),
    ("ORTHO", "AUTO", 600, 900, 100, 1.0, 1.0, 0.2, 0.1),
    ("ORTHO", "HORIZONTAL", 600, 900, 100, 1.5, 1.0, -0.3, 0.2),
    ("ORTHO", "VERTICAL", 1024, 512, 50, 1.0, 1.25, 0.1, -0.25),
]

BLENDER_SCRIPT = r"""
import json, sys
import numpy as np
import bpy
from mathutils import Matrix, Euler, Vector
from bpy_extras.object_utils import world_to_camera_view
from shgrad_addon.blender.camera import camera_from_scene
from shgrad_addon.core.errors import InvalidInputError

settings = json.loads(sys.argv[1])
rng = np.random.default_rng(7)
scene = bpy.context.scene
results = []
for k, (typ, fit, rx, ry, pct, ax, ay, sx, sy) in enumerate(settings):
    cam = bpy.data.cameras.new(f"cam{k}")
    obj = bpy.data.objects.new(f"cam{k}", cam)
    scene.collection.objects.link(obj)
    scene.camera = obj
    cam.type, cam.sensor_fit = typ, fit
    cam.lens = float(rng.uniform(18, 120))
    cam.sensor_width, cam.sensor_height = float(rng.uniform(20, 40)), float(rng.uniform(15, 30))
    cam.ortho_scale = float(rng.uniform(2, 12))
    cam.shift_x, cam.shift_y = sx, sy
    cam.clip_start, cam.clip_end = float(rng.uniform(0.05, 0.5)), float(rng.uniform(50, 500))
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = rx, ry, pct
    r.pixel_aspect_x, r.pixel_aspect_y = ax, ay
    # rotated, translated and non-uniformly scaled (scale must not change the framing)
    rot = Euler(tuple(rng.uniform(-3, 3, 3))).to_matrix().to_4x4()
    obj.matrix_world = (Matrix.Translation(tuple(rng.uniform(-5, 5, 3))) @ rot
                        @ Matrix.Diagonal((*rng.uniform(0.3, 3, 3), 1.0)))
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    c = camera_from_scene(scene)
    # points in front of the camera, most inside the frame, some well outside it
    m = np.array(obj.matrix_world.normalized())
    depth = rng.uniform(c.clip_start + 0.1, 30, 200)
    local = np.stack([rng.uniform(-0.8, 0.8, 200) * depth, rng.uniform(-0.8, 0.8, 200) * depth, -depth], 1)
    if typ == "ORTHO":
        local[:, :2] = rng.uniform(-1.2, 1.2, (200, 2)) * cam.ortho_scale
    pts = local @ m[:3, :3].T + m[:3, 3]
    pts = pts.astype(np.float32).astype(np.float64)    # exactly what mathutils will hold
    ref = [list(world_to_camera_view(scene, obj, Vector(p))) for p in pts]
    w, h = c.pixel_size()
    winmat = obj.calc_matrix_camera(dg, x=w, y=h, scale_x=r.pixel_aspect_x, scale_y=r.pixel_aspect_y)
    fields = {f: (np.asarray(getattr(c, f)).tolist()) for f in c.__dataclass_fields__}
    set_values = dict(lens=cam.lens, sensor_width=cam.sensor_width, sensor_height=cam.sensor_height,
                      ortho_scale=cam.ortho_scale, clip_start=cam.clip_start, clip_end=cam.clip_end)
    results.append(dict(fields=fields, points=pts.tolist(), ref=ref, winmat=[list(row) for row in winmat],
                        set_values=set_values, matrix_world=[list(row) for row in obj.matrix_world]))

# the evaluated camera: a constraint moves it, camera_from_scene sees the result
target = bpy.data.objects.new("target", None)
scene.collection.objects.link(target)
target.location = (3.0, -2.0, 7.0)
con = scene.camera.constraints.new('COPY_LOCATION')
con.target = target
bpy.context.view_layer.update()
evaluated = camera_from_scene(scene, bpy.context.evaluated_depsgraph_get()).matrix_world[:3, 3].tolist()

scene.camera = None
try:
    camera_from_scene(scene)
    no_camera = None
except InvalidInputError as exc:
    no_camera = str(exc)
print(json.dumps(dict(results=results, evaluated=evaluated, no_camera=no_camera)))
"""


@pytest.fixture(scope="module")
def blender():
    pytest.importorskip("bpy")
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="shgrad-camera-"),
               PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", BLENDER_SCRIPT, json.dumps(SETTINGS)], capture_output=True,
                          text=True, timeout=120, env=env, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("k", range(len(SETTINGS)), ids=["-".join(map(str, s[:5])) for s in SETTINGS])
def test_points_land_where_blender_puts_them(blender, k):
    case = blender["results"][k]
    cam = Camera(**case["fields"])
    got = cam.world_to_camera_view(np.array(case["points"]))
    ref = np.array(case["ref"])
    assert np.max(np.abs(got[:, :2] - ref[:, :2]) / (1 + np.abs(ref[:, :2]))) < TOL_IMAGE
    np.testing.assert_allclose(got[:, 2], ref[:, 2], rtol=TOL_DEPTH_REL, atol=1e-6)
    # and the OpenGL path: clip space -> NDC -> image units, through view_projection
    h = np.c_[case["points"], np.ones(len(ref))] @ cam.view_projection().T
    ndc = h[:, :3] / h[:, 3:]
    assert np.max(np.abs((ndc[:, :2] + 1) / 2 - ref[:, :2]) / (1 + np.abs(ref[:, :2]))) < TOL_IMAGE
    assert np.all(np.abs(ndc[:, 2]) <= 1)     # between the clip planes


@pytest.mark.parametrize("k", range(len(SETTINGS)), ids=["-".join(map(str, s[:5])) for s in SETTINGS])
def test_projection_matrix_is_blenders_render_matrix(blender, k):
    case = blender["results"][k]
    cam = Camera(**case["fields"])
    winmat = np.array(case["winmat"])
    scale = np.abs(winmat).max()
    assert np.abs(cam.projection_matrix() - winmat).max() < TOL_MATRIX_REL * scale


@pytest.mark.parametrize("k", range(len(SETTINGS)), ids=["-".join(map(str, s[:5])) for s in SETTINGS])
def test_camera_from_scene_copies_every_setting(blender, k):
    typ, fit, rx, ry, pct, ax, ay, sx, sy = SETTINGS[k]
    f = blender["results"][k]["fields"]
    assert (f["type"], f["sensor_fit"], f["resolution_x"], f["resolution_y"], f["resolution_percentage"]) == \
        (typ, fit, rx, ry, pct)
    np.testing.assert_allclose([f["pixel_aspect_x"], f["pixel_aspect_y"], f["shift_x"], f["shift_y"]],
                               [ax, ay, sx, sy], rtol=1e-6)
    for name, value in blender["results"][k]["set_values"].items():
        assert f[name] == value
    np.testing.assert_array_equal(f["matrix_world"], blender["results"][k]["matrix_world"])  # scale kept


def test_camera_from_scene_reads_the_evaluated_camera_and_refuses_no_camera(blender):
    np.testing.assert_allclose(blender["evaluated"], [3.0, -2.0, 7.0], atol=1e-6)
    assert blender["no_camera"] and "has no camera" in blender["no_camera"]


# -- bpy-free properties ------------------------------------------------------------
def test_look_at_points_the_camera_and_keeps_up_up():
    cam = Camera.look_at((0, -5, 2), (0, 0, 2), resolution_x=200, resolution_y=100)
    v = cam.world_to_camera_view([[0, 0, 2], [0, 0, 3], [1, 0, 2]])
    np.testing.assert_allclose(v[0], [0.5, 0.5, 5.0], atol=1e-12)        # the target is the image centre
    assert v[1, 1] > 0.5 and abs(v[1, 0] - 0.5) < 1e-12                   # +Z world is up in the image
    assert v[2, 0] > 0.5 and abs(v[2, 1] - 0.5) < 1e-12                   # +X world is right (looking +Y)
    with pytest.raises(InvalidInputError):
        Camera.look_at((0, 0, 5), (0, 0, 0), up=(0, 0, 1))                # up parallel to the view


def test_framing_formulas_on_hand_checked_cases():
    # 36 mm sensor on a 36 mm lens: the fitted width spans 1 unit at distance 1 (90 degrees half... 2 atan(1/2))
    cam = Camera(lens=36.0, sensor_width=36.0, resolution_x=400, resolution_y=200, clip_start=0.5)
    l, r, b, t = cam.viewplane()
    np.testing.assert_allclose([l, r, b, t], [-0.25, 0.25, -0.125, 0.125])  # at the near plane, 0.5 away
    # shift 0.5 moves the frame by half of the fitted (larger) dimension
    np.testing.assert_allclose(cam.with_(shift_x=0.5).viewplane()[:2], [0.0, 0.5])
    np.testing.assert_allclose(cam.with_(shift_y=0.5).viewplane()[2:], [0.125, 0.375])
    # orthographic: the fitted dimension spans ortho_scale
    o = Camera(type="ORTHO", ortho_scale=4.0, resolution_x=100, resolution_y=300)
    np.testing.assert_allclose(o.viewplane(), [-2 / 3, 2 / 3, -2.0, 2.0])
    # near plane -> NDC z = -1, far -> +1
    for c in (cam, o):
        p = c.projection_matrix()
        for z, ndc in ((c.clip_start, -1.0), (c.clip_end, 1.0)):
            h = p @ [0.0, 0.0, -z, 1.0]
            assert abs(h[2] / h[3] - ndc) < 1e-12


def test_pixel_size_rounds_the_percentage_down_like_blender():
    assert Camera(resolution_x=1921, resolution_y=1081, resolution_percentage=37).pixel_size() == (710, 399)
    with pytest.raises(InvalidInputError, match="empty"):
        Camera(resolution_x=1, resolution_y=1, resolution_percentage=50)


def test_scale_in_matrix_world_does_not_change_the_image():
    a = Camera.look_at((1, -4, 3), (0, 0, 0))
    m = a.matrix_world @ np.diag([2.0, 0.5, 3.0, 1.0])
    b = a.with_(matrix_world=m)
    np.testing.assert_allclose(b.view_projection(), a.view_projection(), atol=1e-14)


def test_panoramic_and_bad_cameras_are_refused_clearly():
    with pytest.raises(InvalidInputError, match="panoramic"):
        Camera(type="PANO")
    with pytest.raises(InvalidInputError, match="clip_start"):
        Camera(clip_start=0.0)
    with pytest.raises(InvalidInputError, match="sensor_fit"):
        Camera(sensor_fit="DIAGONAL")
    with pytest.raises(InvalidInputError, match="4x4"):
        Camera(matrix_world=np.eye(3))
