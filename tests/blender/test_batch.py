"""`python -m shgrad_addon bake`: the command line run as scripts run it (a
subprocess of the venv's Python) on small .blend files built here.

Scene: a 4 x 4 m diffuse floor (albedo 0.8, 16 x 16 quads), a 1 m square
Area light (100 W) 1.5 m above it, a small two-sided emissive panel, a
perspective camera 5 m above looking down, 32 x 32 pixels. The panel can be
keyframed to move between frames 1 and 3.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from bpy_helpers import material_tree  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable


# --------------------------------------------------------------------------- scenes



def _diffuse(albedo=0.8):
    m, nt, out = material_tree("Floor")
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (albedo, albedo, albedo, 1)
    nt.links.new(d.outputs[0], out.inputs["Surface"])
    return m


def _emission(strength, color=(1, 1, 1)):
    m, nt, out = material_tree("Emit")
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (*color, 1)
    e.inputs["Strength"].default_value = strength
    nt.links.new(e.outputs[0], out.inputs["Surface"])
    return m


def _mesh(name, verts, faces, material, location=(0, 0, 0)):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in verts], [], faces)
    me.update()
    me.materials.append(material)
    ob = bpy.data.objects.new(name, me)
    ob.location = location
    bpy.context.scene.collection.objects.link(ob)
    return ob


def build_scene(path, *, lights=True, camera=True, moving=False, floor_moves=False, resolution=32, cuts=16,
                size=4.0):
    """Builds the test scene in this process's bpy and saves it to `path` (a copy: the session stays)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    n = cuts + 1
    xs = np.linspace(-size / 2, size / 2, n)
    verts = [(x, y, 0.0) for y in xs for x in xs]
    faces = [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i) for j in range(cuts) for i in range(cuts)]
    floor = _mesh("Floor", verts, faces, _diffuse(0.8))
    if floor_moves:
        floor.keyframe_insert("location", frame=1)
        floor.location = (0.0, 0.0, -0.2)
        floor.keyframe_insert("location", frame=2)
    if lights:
        L = bpy.data.lights.new("Area", "AREA")
        L.shape, L.size, L.energy = "SQUARE", 1.0, 100.0
        ob = bpy.data.objects.new("Area", L)
        ob.location = (-0.3, 0.2, 1.5)          # default orientation: emits toward -Z, onto the floor
        scene.collection.objects.link(ob)
        R = bpy.data.lights.new("Strip", "AREA")  # rectangle, coloured, non-unit power
        R.shape, R.size, R.size_y, R.energy, R.color = "RECTANGLE", 0.8, 0.3, 40.0, (0.3, 0.6, 1.0)
        ob = bpy.data.objects.new("Strip", R)
        ob.location, ob.rotation_euler = (-1.0, -1.0, 1.2), (0.3, 0.0, 0.0)
        scene.collection.objects.link(ob)
        h = 0.2
        panel = _mesh("Panel", [(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)], [(0, 1, 2, 3)], _emission(4.0, (1, .6, .3)),
                      location=(0.9, -0.6, 1.0))
        if moving:
            panel.keyframe_insert("location", frame=1)
            panel.location = (0.3, -0.9, 0.8)
            panel.keyframe_insert("location", frame=3)
    if camera:
        cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        cam.location = (0.0, 0.0, 5.0)          # default orientation: looks down -Z
        scene.collection.objects.link(cam)
        scene.camera = cam
    scene.render.resolution_x = scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.frame_start, scene.frame_end = 1, 3
    scene.frame_set(1)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return Path(path)


def bake(*args, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([PYTHON, "-m", "shgrad_addon", "bake", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    out = dict(static=build_scene(d / "static.blend"), moving=build_scene(d / "moving.blend", moving=True),
               no_lights=build_scene(d / "nolights.blend", lights=False),
               no_camera=build_scene(d / "nocamera.blend", camera=False),
               floor_moves=build_scene(d / "floor_moves.blend", floor_moves=True))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return out


def one_error_line(proc) -> str:
    """The failure line: exactly one line on stderr, nothing on stdout (--quiet)."""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert proc.stdout.strip() == "", proc.stdout
    assert lines[0].startswith("shgrad bake: error: ")
    return lines[0]


def leftovers(d: Path) -> list:
    return sorted(p.name for p in d.iterdir() if ".tmp" in p.name or p.name.startswith(".shgrad-probe"))


# --------------------------------------------------------------------------- command line contract

def test_help_lists_options_and_exit_codes():
    p = bake("--help")
    assert p.returncode == 0
    for word in ("--out", "--frames", "--order", "--tolerance", "--cycles", "--resolution-percentage",
                 "--exposure", "--quiet", "Exit codes"):
        assert word in p.stdout


def test_bad_inputs_exit_codes_and_one_line(scenes, tmp_path):
    from shgrad_addon.batch import EXIT_INPUT, EXIT_OUTPUT, EXIT_SCENE, EXIT_USAGE

    out = tmp_path / "out"
    text = tmp_path / "notes.blend"
    text.write_text("not a blend file\n")
    truncated = tmp_path / "truncated.blend"
    truncated.write_bytes(scenes["static"].read_bytes()[:3000])
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    cases = [
        ((tmp_path / "missing.blend", "--out", out), EXIT_INPUT, "no such file"),
        ((tmp_path, "--out", out), EXIT_INPUT, "not a file"),
        ((text, "--out", out), EXIT_INPUT, "not a .blend file"),
        ((truncated, "--out", out), EXIT_INPUT, "Blender cannot read"),
        ((scenes["static"], "--out", out, "--frames", "3-1"), EXIT_USAGE, "bad --frames"),
        ((scenes["static"], "--out", out, "--frames", "one"), EXIT_USAGE, "bad --frames"),
        ((scenes["static"], "--out", out, "--order", "0"), EXIT_USAGE, "--order"),
        # root ignores permission bits, so "unwritable" is a path under a regular file
        ((scenes["static"], "--out", blocker / "out"), EXIT_OUTPUT, "cannot write to the output directory"),
        ((scenes["no_lights"], "--out", out), EXIT_SCENE, "no previewable light"),
        ((scenes["no_camera"], "--out", out), EXIT_SCENE, "has no camera"),
    ]
    for args, code, words in cases:
        p = bake(*args, "--quiet")
        assert p.returncode == code, (args, p.returncode, p.stderr)
        assert words in one_error_line(p), (args, p.stderr)
    # failed runs wrote nothing that looks like a result
    if out.exists():
        assert list(out.iterdir()) == []


def test_argparse_usage_error_is_exit_2():
    p = bake("--out")   # missing values: argparse's own message, also exit 2
    assert p.returncode == 2 and "error" in p.stderr


# --------------------------------------------------------------------------- frames, cache, incremental updates

def test_frames_incremental_cache_and_fresh_bake(scenes, tmp_path):
    from shgrad_addon.core.cache_file import CACHE_FORMAT, CACHE_VERSION, load_cache
    from shgrad_addon.blender.collect import collect_scene
    from shgrad_addon.core import plan_scene
    from shgrad_addon.core.bake import PreviewBake
    from shgrad_addon.core.refine import refined_scene

    out = tmp_path / "out"
    p = bake(scenes["moving"], "--out", out, "--frames", "1-3", "--tolerance", "0.01")
    assert p.returncode == 0, p.stderr
    for f in (1, 2, 3):   # progress: a line per frame and per stage
        assert f"frame {f} ({f}/3)" in p.stdout
    assert "update" in p.stdout and "collect" in p.stdout
    names = {q.name for q in out.iterdir()}
    for f in (1, 2, 3):
        assert {f"cache_f{f:04d}.npz", f"preview_f{f:04d}.exr", f"preview_f{f:04d}.png"} <= names
    assert {"report.json", "report.md"} <= names and leftovers(out) == []
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] and [f["frame"] for f in report["frames"]] == [1, 2, 3]
    fr = report["frames"]
    assert fr[0]["replanned"] and fr[0]["polygons_evaluated"] == fr[0]["lights_found"] == 3
    # later frames: only the moved panel, as one polygon out and one in
    assert [f["replanned"] for f in fr[1:]] == [False, False]
    assert [f["polygons_evaluated"] for f in fr[1:]] == [2, 2]
    assert len(report["plans"]) == 1 and fr[0]["error_estimate"]["sh_truncation_rms"] > 0
    md = (out / "report.md").read_text()
    assert "| 3 | no | 2 |" in md and "BakePlan" in md

    caches = [load_cache(out / f"cache_f{f:04d}.npz") for f in (1, 2, 3)]
    assert all(c.version == CACHE_VERSION and c.meta["frame"] == f for c, f in zip(caches, (1, 2, 3)))
    assert caches[0].meta["shgrad_format"] == f"{CACHE_FORMAT} v{CACHE_VERSION}"
    assert not np.array_equal(caches[0].receiver_radiance, caches[2].receiver_radiance)  # the light did move

    # a fresh bake of frame 3 on the same plan: the same plan from frame 1, every
    # light of frame 3 evaluated from scratch (rebuild), in this process
    bpy.ops.wm.open_mainfile(filepath=str(scenes["moving"]))
    scene = bpy.context.scene
    try:
        scene.frame_set(1)
        c1, _ = refined_scene(collect_scene(bpy.context.evaluated_depsgraph_get()), 0.01)   # as the command does
        plan = plan_scene(c1.lights, c1.receivers, 0.01)
        assert list(plan.shape) == report["plans"][0]["grid_shape"] and plan.nodes == report["plans"][0]["nodes"]
        fresh = PreviewBake.build(plan, c1.lights, c1.receivers)
        scene.frame_set(3)
        c3 = collect_scene(bpy.context.evaluated_depsgraph_get())
        fresh.update(c3.lights)
        fresh.rebuild()
        ref = fresh.radiance()
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    got = caches[2].receiver_radiance
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * np.abs(ref).max())
    np.testing.assert_allclose(caches[2].node_blocks[:, 0], fresh.grid.values, rtol=0,
                               atol=1e-9 * np.abs(fresh.grid.values).max())
    # the preview mesh of the plan's frame (refined for its lights) is kept while the receivers stay
    np.testing.assert_array_equal(caches[2].receiver_positions, c1.receivers.positions)
    # the cached grid interpolates like the bake's own (the receivers' radiance adds only stiff corrections)
    pts = c1.receivers.positions[::7]
    np.testing.assert_allclose(caches[2].grid().interpolate(pts), fresh.grid.interpolate(pts), rtol=0,
                               atol=1e-9 * np.abs(fresh.grid.values).max())


def test_receivers_that_change_are_re_planned(scenes, tmp_path):
    p = bake(scenes["floor_moves"], "--out", tmp_path, "--frames", "1-2", "--quiet")
    assert p.returncode == 0, p.stderr
    r = json.loads((tmp_path / "report.json").read_text())
    assert [f["replanned"] for f in r["frames"]] == [True, True]
    assert [p["first_frame"] for p in r["plans"]] == [1, 2]
    assert [f["polygons_evaluated"] for f in r["frames"]] == [3, 3]


def _core_bake():
    from shgrad_addon.core import LightSet, Receivers, plan_scene
    from shgrad_addon.core.bake import PreviewBake

    g = np.linspace(-1, 1, 9)
    pos = np.array([(x, y, 0.0) for y in g for x in g])
    rec = Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), 0.7)
    quad = np.array([[-.2, -.2, .6], [.2, -.2, .6], [.2, .2, .6], [-.2, .2, .6]])[::-1]  # facing down
    lights = LightSet.from_polygons(np.concatenate([quad, quad + [.5, 0, .2]]), [4, 4], [[2, 2, 2], [1, .5, .2]],
                                    [False, True])
    plan = plan_scene(lights, rec, 0.02)
    return PreviewBake.build(plan, lights, rec), pos


def test_cache_round_trip_and_version_check(tmp_path):
    from shgrad_addon.core.cache_file import CACHE_FORMAT, CacheFormatError, load_cache, write_cache

    b, pos = _core_bake()
    rad = b.radiance()
    tris = np.array([[0, 1, 10], [0, 10, 9]], np.uint32)
    path = tmp_path / "c.npz"
    write_cache(path, b, rad, triangles=tris, meta=dict(frame=7))
    assert leftovers(tmp_path) == []
    c = load_cache(path)
    assert c.frame == 7 and c.order == b.plan.order and c.shape == tuple(b.grid.shape)
    assert c.meta["sh_convention"].startswith("real orthonormal SH") and c.meta["plan"]["nodes"] == b.plan.nodes
    np.testing.assert_array_equal(c.receiver_radiance, rad)
    np.testing.assert_array_equal(c.receiver_triangles, tris)
    np.testing.assert_array_equal(c.node_slot, b.grid.node_slot)
    np.testing.assert_array_equal(c.node_blocks[:, 0], b.grid.values)
    np.testing.assert_array_equal(np.moveaxis(c.node_blocks[:, 1:], 1, -1), b.grid.gradients)
    np.testing.assert_array_equal(c.lights.vertices, b.grid.lights.vertices)
    np.testing.assert_array_equal(c.lights.two_sided, b.grid.lights.two_sided)
    # bitwise: the cached grid is the bake's grid
    pts = 0.9 * pos[::3] + [0.01, 0.02, 0.0]   # inside the grid, off the nodes
    np.testing.assert_array_equal(c.grid().interpolate(pts), b.grid.interpolate(pts))
    # a newer version, another archive, a non-archive: refused with a reason
    with np.load(path) as z:
        d = dict(z)
    newer = tmp_path / "newer.npz"
    np.savez(newer, **dict(d, version=np.array(99)))
    with pytest.raises(CacheFormatError, match="version 99"):
        load_cache(newer)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(CacheFormatError, match="not a shgrad lighting cache"):
        load_cache(other)
    junk = tmp_path / "junk.npz"
    junk.write_text("hello")
    with pytest.raises(CacheFormatError):
        load_cache(junk)
    assert str(d["format"]) == CACHE_FORMAT


def test_interrupted_write_leaves_no_file(tmp_path):
    from shgrad_addon.core.cache_file import atomic_write

    target = tmp_path / "report.json"

    def half(tmp):
        tmp.write_text('{"half":')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, half)
    assert list(tmp_path.iterdir()) == []
    atomic_write(target, lambda tmp: tmp.write_text("{}"))
    assert target.read_text() == "{}" and leftovers(tmp_path) == []


# --------------------------------------------------------------------------- Cycles

# Tolerance for the 32 x 32 test scene against Cycles at 64 spp, measured
# (Cycles 5.0; 707 compared pixels; "converged" = 4096 spp, itself ~0.002 noisy):
#   Monte Carlo noise at 64 spp vs converged: rel. RMSE 0.0138-0.0148 (seeds 0-2;
#     an RMS over ~700 pixels x 3 channels hardly moves with the seed, and the
#     fixed seed makes the test deterministic);
#   preview vs converged: 0.0077, made of
#     SH truncation at the plan's order 7: ~0.005 (the plan's estimate 0.0043;
#       exact per-vertex shading at N = 7 gives 0.0076, so the grid adds ~nothing),
#     per-vertex (Gouraud) shading of the 0.25 m floor quads: ~0.0055 (exact
#       N = 15 on this floor 0.0057, on a 96 x 96 floor 0.0013, i.e. the
#       reference's own noise: camera, power, colour and sidedness agree);
#   expected total sqrt(0.0145^2 + 0.0077^2) = 0.0164; measured 0.0164.
# The tolerance 0.03 leaves 1.8x; what it catches (measured on these images):
# the preview one pixel off (0.07-0.10), 5 % too bright (0.048), red and blue
# swapped (0.22); a factor pi, power x2 or a light emitting the wrong way are
# far beyond. Mean ratio: MC 5e-4 + truncation/Gouraud bias 1e-3 (measured
# 1.0016), asserted within 1 %.
CYCLES_SPP = 64
REL_RMSE_TOLERANCE = 0.03
MEAN_RATIO_TOLERANCE = 0.01


def test_cycles_comparison(scenes, tmp_path):
    out = tmp_path / "out"
    p = bake(scenes["static"], "--out", out, "--cycles", CYCLES_SPP, "--quiet")
    assert p.returncode == 0, p.stderr
    assert p.stdout == ""
    names = {q.name for q in out.iterdir()}
    assert {"cycles_f0001.exr", "diff_f0001.exr", "diff_f0001.png", "preview_f0001.exr"} <= names
    assert leftovers(out) == []
    c = json.loads((out / "report.json").read_text())["frames"][0]["cycles"]
    assert c["samples"] == CYCLES_SPP
    assert c["light_pixels_excluded"] > 0 and c["pixels"] > 500, c
    assert c["rel_rmse"] < REL_RMSE_TOLERANCE, c
    assert abs(c["mean_ratio"] - 1) < MEAN_RATIO_TOLERANCE, c
    assert c["psnr"] > 35, c
    assert "Cycles comparison" in (out / "report.md").read_text()


def test_reference_render_restores_the_scene(scenes):
    from shgrad_addon.blender.cycles_reference import render_reference

    bpy.ops.wm.open_mainfile(filepath=str(scenes["static"]))
    scene = bpy.context.scene
    try:
        world = bpy.data.worlds.new("W")
        scene.world = world
        floor = bpy.data.objects["Floor"]
        before = (scene.render.engine, scene.cycles.samples, scene.cycles.pixel_filter_type,
                  scene.view_settings.view_transform, scene.render.filepath, scene.render.film_transparent,
                  floor.visible_shadow, scene.render.image_settings.file_format)
        img = render_reference(scene, 2, resolution_percentage=25)
        assert img.shape == (8, 8, 4) and img.dtype == np.float32
        assert np.isfinite(img).all() and img[..., :3].max() > 0
        after = (scene.render.engine, scene.cycles.samples, scene.cycles.pixel_filter_type,
                 scene.view_settings.view_transform, scene.render.filepath, scene.render.film_transparent,
                 floor.visible_shadow, scene.render.image_settings.file_format)
        assert after == before and scene.world == world and scene.render.resolution_percentage == 100
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)


def test_shadowed_frames_trace_once_and_report_the_band_limit(scenes, tmp_path):
    """--shadows over frames where only an emissive panel moves: the first frame traces every
    receiver, the others re-trace nothing (emitters are no occluders, lights never re-trace),
    and the report carries the ray count and the band-limit estimate."""
    out = tmp_path / "out"
    p = bake(scenes["moving"], "--out", out, "--frames", "1-3", "--shadows", "--order", "4", "--quiet")
    assert p.returncode == 0, p.stderr
    report = json.loads((out / "report.json").read_text())
    fr = report["frames"]
    assert [f["replanned"] for f in fr] == [True, False, False]
    sh = fr[0]["shadows"]
    assert sh["rays"] >= 16 and sh["retraced"] == fr[0]["receivers"]
    band = sh["band_limit"]
    assert band["order"] == 4 and band["reference_order"] == 8
    assert all(0 <= float(e) for e in band["by_order"].values())
    assert "band-limited" in sh["band_limit_note"]
    assert "band-limited" in (out / "report.md").read_text()
    assert all("shadows" not in f for f in fr[1:])    # light-only frames: an update, no trace
