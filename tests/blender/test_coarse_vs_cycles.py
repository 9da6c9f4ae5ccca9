"""The preview against Cycles on coarse meshes, as artists build them (issue 16).

Scenes from tests/blender/_coarse_scenes.py, built with ordinary operators (a plane floor of 4
vertices, single-quad walls, Blender's primitives, Principled BSDF materials, Area lights and
emissive meshes), saved as .blend files and baked by the batch command as scripts run it:

    python -m shgrad_addon bake SCENE.blend --out DIR --cycles SPP --preview-samples 4 --quiet

(4 x 4 preview samples per pixel, box-filtered like Cycles: at 1 sample the pixel-centre sampling
alone costs a few % along edges at these resolutions). From its report.json (frames[0]["cycles"],
over the compared pixels: receivers in both images, not next to a directly seen light):

  test_coarse_scene_matches_cycles[floor_lights | cornell_box_in | cornell_box_out | default_like | room]
      rel. RMSE <= 0.05 and |mean ratio - 1| <= 0.03, and the preview covers what Cycles covers
      (>= 99 % of Cycles' fully covered pixels), so that nothing is compared away;
  test_coarse_floor_matches_subdivided_floor
      the 4-vertex floor's preview against the 100 x 100 subdivided floor's (same lights, same
      camera, no Cycles): rel. RMSE <= 0.02 over the pixels both cover.

A preview that shades the artist's vertices only (Gouraud over quads metres wide) fails these;
that is the point: they are the target of issue 16, not a record of today's numbers.

Measured when written (Cycles 5.0, 2 cores):
  - Cycles noise of one render at SCENE_SPP (rel. RMSE between seeds 0 and 1 / sqrt 2):
    floor_lights ~0.6 %, cornell_box_in ~0.5 %, room ~0.7 % (64 spp: 1.1 %, 0.8 %, 1.7 %);
  - the same scenes with every single-quad wall subdivided 64 x 64 and every cube face 16 x 16
    (the receivers dense enough for per-vertex shading): cornell_box_in 0.026 (mean ratio 1.005),
    room 0.008 (1.000); floor_lights_subdivided against Cycles 0.004-0.007; so the bounds leave
    room for Cycles noise and the SH error, and a preview that samples a coarse mesh where shading
    needs it can meet them;
  - the coarse scenes before receiver refinement (04f9d44, vertex shading only): rel. RMSE
    floor_lights 0.974, cornell_box_in 0.767, room 0.729 (mean ratios 0.04, 0.34, 0.31); with
    the first refinement wired into the batch command (working tree after c29379c): 0.008,
    0.027, 0.010 (bench/report_coarse.py prints the table); cornell_box_out 0.956 until receivers
    were shaded on the side the lights reach, then 0.025 like the inward box; default_like 0.064
    (mean ratio 1.058: no dielectric layer) until every Principled surface kept it, then 0.014;
  - the module: 15-35 s (four bakes, three with Cycles ~6 s together; the rest is mostly the
    room's refinement, 0.6-20 s in the working trees it was run on).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
pytest.importorskip("moderngl")
oiio = pytest.importorskip("OpenImageIO")

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _coarse_scenes as C  # noqa: E402
from shgrad_addon.render.compare import compare_images, comparison_mask  # noqa: E402

# Cycles noise 0.4-0.7 %, see above; cornell_box_out is the box with every wall's normals out of it
# (two-sided receivers), default_like keeps Principled's default specular (its dielectric layer)
SCENE_SPP = {"point_lights": 128, "spot_lights": 128, "point_lights_nodes": 128, "factory_default": 128, "sun_floor": 64, "world_floor": 1024, "hdri_floor": 1024, "floor_lights": 128, "cornell_box_in": 128, "cornell_box_out": 128, "default_like": 128, "room": 256}
MAX_REL_RMSE = 0.05
MAX_MEAN_RATIO_OFF = 0.03
MIN_COVERAGE = 0.99          # of Cycles' fully covered pixels, the preview covers at least this fraction
MAX_FLOOR_REL_RMSE = 0.02    # the 4-vertex floor's preview against the subdivided floor's


def _read_rgba(path) -> np.ndarray:
    buf = oiio.ImageBuf(str(path))
    assert not buf.has_error, f"cannot read {path}: {buf.geterror()}"
    return np.asarray(buf.get_pixels(oiio.FLOAT), np.float64)


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """name -> the bake of that scene (built, saved, baked once per module; with Cycles when the
    scene has an entry in SCENE_SPP)."""
    work = tmp_path_factory.mktemp("coarse")
    done = {}

    def get(name):
        if name not in done:
            info = C.build(name, path=work / f"{name}.blend")
            out = work / name
            r = C.bake(info["blend"], out, SCENE_SPP.get(name), timeout=300)
            r.update(info=info, out=out)
            if r["rc"] != 0 or r["frame"] is None:
                tail = "\n".join(r["stderr"].strip().splitlines()[-6:])
                pytest.fail(f"{name}: the batch command failed (exit {r['rc']}): {r['command']}\n{tail}")
            done[name] = r
        return done[name]

    yield get
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _figures(name, r) -> str:
    f = r["frame"]
    c = f["cycles"]
    s = f["seconds"]
    bake_s = C.bake_seconds(f)
    return (f"{name}: rel. RMSE {c['rel_rmse']:.4f} (bound {MAX_REL_RMSE}), mean ratio {c['mean_ratio']:.4f} "
            f"(bound 1 +- {MAX_MEAN_RATIO_OFF}), PSNR {c['psnr']:.1f} dB over {c['pixels']} / {c['pixels_total']} px; "
            f"{f['receivers']} receivers, {f['triangles']} triangles, {f['lights_found']} lights, "
            f"bake {bake_s:.3f} s, Cycles {c['samples']} spp {s.get('cycles render', float('nan')):.2f} s")


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SCENE_SPP))
def test_coarse_scene_matches_cycles(baked, name):
    r = baked(name)
    c = r["frame"]["cycles"]
    prev = _read_rgba(r["out"] / r["frame"]["files"]["preview_exr"])
    cyc = _read_rgba(r["out"] / r["frame"]["files"]["cycles_exr"])
    full = cyc[..., 3] >= 0.999
    coverage = float((prev[..., 3][full] >= 0.999).mean()) if full.any() else float("nan")
    figures = _figures(name, r) + f"; the preview covers {coverage:.4f} of Cycles' covered pixels"
    print(figures)
    failed = []
    if not coverage >= MIN_COVERAGE:
        failed.append(f"coverage {coverage:.4f} < {MIN_COVERAGE}")
    if not c["rel_rmse"] <= MAX_REL_RMSE:
        failed.append(f"rel. RMSE {c['rel_rmse']:.4f} > {MAX_REL_RMSE}")
    if not abs(c["mean_ratio"] - 1.0) <= MAX_MEAN_RATIO_OFF:
        failed.append(f"mean ratio {c['mean_ratio']:.4f} off 1 by more than {MAX_MEAN_RATIO_OFF}")
    assert not failed, "; ".join(failed) + "\n" + figures + f"\n(images: {r['out']})"


@pytest.mark.slow
def test_coarse_floor_matches_subdivided_floor(baked):
    coarse, dense = baked("floor_lights"), baked("floor_lights_subdivided")
    assert coarse["info"]["camera"] == dense["info"]["camera"]
    p = _read_rgba(coarse["out"] / coarse["frame"]["files"]["preview_exr"])
    q = _read_rgba(dense["out"] / dense["frame"]["files"]["preview_exr"])
    assert p.shape == q.shape
    mask = comparison_mask(p[..., 3], q[..., 3])
    s = compare_images(p, q, mask)
    figures = (f"floor_lights ({coarse['frame']['receivers']} receivers) against floor_lights_subdivided "
               f"({dense['frame']['receivers']} receivers), previews only: rel. RMSE {s['rel_rmse']:.4f} "
               f"(bound {MAX_FLOOR_REL_RMSE}), mean ratio {s['mean_ratio']:.4f} over {s['pixels']} / "
               f"{s['pixels_total']} px")
    print(figures)
    assert s["pixels"] >= 0.9 * mask.size, figures + ": the previews cover too little of the image to compare"
    assert s["rel_rmse"] <= MAX_FLOOR_REL_RMSE, figures + f"\n(images: {coarse['out']}, {dense['out']})"


MAX_SHADOWED_REL_RMSE = 0.08     # issue 18's bounds for shadowed previews
MAX_SHADOWED_MEAN_OFF = 0.05


# Shadowed bounds per scene: (rel. RMSE, |mean ratio - 1|).
# Point, spot, sun and world lights (issue 18): the cube's shadows on the 4-vertex floor from a soft,
# a true-sphere and a radius-0 point light, and the factory scene's cube (its faces shadow nothing of
# each other), traced through the same visibility as polygon lights: issue 18's bounds.
# Interiors (issue 17): every light has a ceiling or a wall behind it. With visibility traced to
# infinity the preview lost them (Cornell box rel. RMSE 0.98, mean ratio 0.035; room 1.00, mean
# 0.0006); with visibility that ends at the lights (mounting slabs) and a preview mesh refined for
# the shadowed radiance they measured, when written (bench/report_coarse.py --shadows): Cornell box
# in 0.084 (mean 1.001), out 0.085 (1.001), room 0.079 (0.949). Bounds: those x 1.25, the means
# within 3 % (the room: 7.5 %, 1.5 x its offset).
SHADOWED = {name: (MAX_SHADOWED_REL_RMSE, MAX_SHADOWED_MEAN_OFF)
            for name in ("point_lights", "spot_lights", "factory_default", "sun_floor", "world_floor", "hdri_floor")}
SHADOWED.update(cornell_box_in=(0.105, 0.03), cornell_box_out=(0.106, 0.03), room=(0.099, 0.075))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SHADOWED))
def test_shadowed_previews_match_cycles(tmp_path, name):
    info = C.build(name, path=tmp_path / f"{name}.blend")
    r = C.bake(info["blend"], tmp_path / "out", SCENE_SPP[name], timeout=300, extra=("--shadows",))
    assert r["rc"] == 0 and r["frame"] is not None, r["stderr"][-2000:]
    c = r["frame"]["cycles"]
    figures = _figures(name + " shadowed", r)
    print(figures)
    assert r["frame"]["shadows"], figures
    max_rel, max_mean_off = SHADOWED[name]
    assert c["rel_rmse"] <= max_rel and abs(c["mean_ratio"] - 1) <= max_mean_off, figures


@pytest.mark.slow
@pytest.mark.parametrize("name", ["floor_lights", "cornell_box_in", "room"])
def test_the_whole_picture_matches_cycles_emitters_included(baked, name):
    """No pixel masked for lights: the emitters the camera sees (emissive panels and strips,
    area lights set visible to camera, seen from behind in floor_lights: invisible as in
    Cycles) are drawn with their emission, and emissive receivers (the room's Principled
    strips) with their emission on top of what they reflect, not lit by themselves."""
    r = baked(name)
    p = _read_rgba(r["out"] / r["frame"]["files"]["preview_exr"])
    q = _read_rgba(r["out"] / r["frame"]["files"]["cycles_exr"])
    s = compare_images(p, q, comparison_mask(p[..., 3], q[..., 3]))
    figures = (f"{name}, whole picture: rel. RMSE {s['rel_rmse']:.4f} (bound {MAX_REL_RMSE}), mean ratio "
               f"{s['mean_ratio']:.4f} over {s['pixels']} / {s['pixels_total']} px")
    print(figures)
    assert s["pixels"] >= 0.85 * s["pixels_total"], figures
    assert s["rel_rmse"] <= MAX_REL_RMSE and abs(s["mean_ratio"] - 1) <= MAX_MEAN_RATIO_OFF, figures
    # the lighting cache carries what receivers emit: the strips' emission, nothing elsewhere
    from shgrad_addon.core.cache_file import load_cache

    c = load_cache(r["out"] / r["frame"]["files"]["cache"])
    emitting = np.any(c.receiver_emission > 0, axis=1)
    assert emitting.any() == (name == "room"), name
    if emitting.any():
        np.testing.assert_allclose(c.receiver_emission[emitting].max(axis=0), [8.0, 7.6, 6.8], rtol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("name, spheres, environment", [("point_lights", 3, False), ("spot_lights", 2, False),
                                                        ("sun_floor", 1, False), ("hdri_floor", 0, True)])
def test_the_lighting_cache_carries_sphere_lights_and_the_environment(baked, name, spheres, environment):
    """The batch command's lighting cache (version 2) holds what its grid was baked from: the
    scene's point, spot and sun lights as spheres (spots with their cones) and a textured world
    as SH; the cached grid interpolates at a receiver like the preview's own radiance says."""
    from shgrad_addon.core.cache_file import load_cache

    r = baked(name)
    c = load_cache(r["out"] / r["frame"]["files"]["cache"])
    assert len(c.lights.spheres) == spheres and (c.lights.environment is not None) == environment
    if name == "spot_lights":
        assert c.lights.spheres.cones is not None and np.all(c.lights.spheres.cones[:, 9] > -1)
    if environment:
        assert c.lights.environment.shape == (256, 3) and c.lights.environment[0, 0] > 0


def test_the_cycles_comparison_breaks_the_error_down_by_material_kind(tmp_path):
    """bake --cycles on a diffuse floor, a gold and a plastic sphere: report.json's by_material
    names the kinds in the picture, they partition the compared pixels (their squared errors
    add up to the whole one's), and the gold sphere's centre pixel is counted as metal."""
    info = C.build("materials", path=tmp_path / "materials.blend")
    r = C.bake(info["blend"], tmp_path / "out", 32, timeout=300)
    assert r["rc"] == 0 and r["frame"] is not None, r["stderr"][-2000:]
    c = r["frame"]["cycles"]
    kinds = c["by_material"]
    assert set(kinds) == {"diffuse", "dielectric", "metal"}, kinds
    assert sum(k["pixels"] for k in kinds.values()) == c["pixels"]
    assert abs(sum(k["error_share"] for k in kinds.values()) - 1) < 1e-9, kinds
    assert kinds["metal"]["pixels"] > 100 and kinds["dielectric"]["pixels"] > 100, kinds
    assert all(k["rel_rmse"] >= 0 and k["mean_ratio"] > 0 for k in kinds.values()), kinds
    assert "By material kind" in (tmp_path / "out" / "report.md").read_text()
    print("materials by kind:", kinds, "whole:", c["rel_rmse"], c["mean_ratio"])


# --------------------------------------------------------------------------- by light kind

KINDS = ["area", "mesh", "point", "spot", "sun", "world"]


@pytest.mark.parametrize("shadows", [False, True], ids=["unshadowed", "shadowed"])
def test_cycles_renders_of_each_light_kind_add_up_to_the_whole(shadows, tmp_path):
    """The reference for the light-kind breakdown: render_reference(kinds={k}) for each kind of
    the light_kinds scene adds up to the whole render, to Cycles' noise (measured at 64 spp,
    camera-visible emitters off: mean 1.0004 both ways, rel. RMSE 0.022 / 0.023), unshadowed
    and shadowed. A light only made invisible to diffuse rays would fail it: Cycles still spends
    samples on it (a constant world alone came out up to 4.9 % dark)."""
    from shgrad_addon.blender.cycles_reference import render_reference

    C.build("light_kinds", resolution=(64, 48))
    for name in ("Panel", "Rect"):          # the emitters' own pixels would be in every kind's render
        bpy.data.objects[name].visible_camera = False
    bpy.context.view_layer.update()
    scene = bpy.context.scene
    whole = render_reference(scene, 64, unshadowed=not shadows)
    parts = [render_reference(scene, 64, unshadowed=not shadows, kinds={k}) for k in KINDS]
    lum = lambda a: a[..., :3].astype(np.float64) @ [0.2126, 0.7152, 0.0722]   # noqa: E731
    m = whole[..., 3] > 0.999
    assert m.mean() > 0.8
    assert all(lum(p)[m].mean() > 0.01 * lum(whole)[m].mean() for p in parts)   # every kind lights the floor
    total = sum(lum(p) for p in parts)
    ratio = total[m].mean() / lum(whole)[m].mean()
    rel = np.sqrt(np.mean((total[m] - lum(whole)[m]) ** 2)) / lum(whole)[m].mean()
    assert abs(ratio - 1) < 0.005 and rel < 0.05, (ratio, rel)
    # and the scene is as it was: nothing hidden, no collection or object left behind
    assert not any(ob.hide_render for ob in scene.objects) and scene.world is not None
    assert "shgrad-lights-nothing" not in bpy.data.collections and "shgrad-lit-by-nothing" not in bpy.data.objects


def test_the_cycles_comparison_breaks_the_error_down_by_light_kind(tmp_path):
    """bake --cycles --by-light-kind on one light of each kind: report.json's by_light_kind names
    every kind with one light, each compared alone. Measured at 32 spp, 64 x 48: rel. RMSE 0.007
    (area) to 0.030 (the emissive quad, whose light is 2 % of the picture's), mean ratios
    0.998-1.005; asserted with room for Cycles' noise."""
    info = C.build("light_kinds", resolution=(64, 48), path=tmp_path / "light_kinds.blend")
    r = C.bake(info["blend"], tmp_path / "out", 32, timeout=600, extra=["--by-light-kind"])
    assert r["rc"] == 0 and r["frame"] is not None, r["stderr"][-2000:]
    kinds = r["frame"]["cycles"]["by_light_kind"]
    assert list(kinds) == KINDS, kinds
    assert all(v["lights"] == 1 and v["pixels"] == r["frame"]["cycles"]["pixels"] for v in kinds.values()), kinds
    assert abs(sum(v["error_share"] for v in kinds.values()) - 1) < 1e-9
    for k, v in kinds.items():
        assert v["rel_rmse"] < (0.06 if k == "mesh" else 0.035), (k, v)
        assert abs(v["mean_ratio"] - 1) < 0.015, (k, v)
    assert "By light kind" in (tmp_path / "out" / "report.md").read_text()
    # without the flag the report has no breakdown (it costs a bake and a render per kind)
    r = C.bake(info["blend"], tmp_path / "plain", 8, timeout=600)
    assert r["rc"] == 0 and "by_light_kind" not in r["frame"]["cycles"]


# --------------------------------------------------------------------------- glossy, through the batch command

# A 4-vertex floor of Principled metal (base 0.8) or dark dielectric (base 0.05, Specular IOR Level
# 0.5) as the material panel makes it (Multiscatter GGX), under a rectangle light at a glancing
# view; bake --cycles 256, 48 x 48, 2 x 2 preview samples. Measured 2026-12-21 (rel. RMSE, mean
# ratio): metal 0.638 (1.30) / 0.210 (1.03) / 0.024 (1.005) at roughness 0.2 / 0.4 / 0.7 (before
# Multiscatter GGX was previewed: 0.638 / 0.221 / 0.239, mean 0.77 at 0.7); dielectric 0.649 (1.20) /
# 0.220 (0.99) / 0.075 (0.98) (with Schlick through the exact F0: 0.665 / 0.266 / 0.111, means
# 0.92 at 0.4 and 0.7). The dense-floor Glossy BSDF figures of test_glossy_vs_cycles.py are 0.63 /
# 0.20 / 0.022: at 0.2 and 0.4 the 8-band limit on the lobe is the error, at 0.7 the per-vertex
# lobe over the refined floor's 593 points.
GLOSSY_BATCH_LIMITS = {("metal", 0.2): 0.70, ("metal", 0.4): 0.24, ("metal", 0.7): 0.03,
                       ("dielectric", 0.2): 0.72, ("dielectric", 0.4): 0.25, ("dielectric", 0.7): 0.09}


@pytest.mark.parametrize("kind,roughness", sorted(GLOSSY_BATCH_LIMITS), ids=lambda v: str(v))
def test_glossy_floors_through_the_batch_command_match_cycles_per_roughness(kind, roughness, tmp_path):
    C.glossy_floor(kind, roughness)
    blend = tmp_path / "floor.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    r = C.bake(blend, tmp_path / "out", 256, preview_samples=2, timeout=600)
    assert r["rc"] == 0 and r["frame"] is not None, r["stderr"][-2000:]
    c = r["frame"]["cycles"]
    assert set(c["by_material"]) == {kind}, c["by_material"]
    got = c["by_material"][kind]
    print(f"glossy {kind} {roughness}: rel. RMSE {got['rel_rmse']:.4f}, mean ratio {got['mean_ratio']:.4f}")
    assert got["rel_rmse"] <= GLOSSY_BATCH_LIMITS[(kind, roughness)], got
    if roughness >= 0.7:
        assert abs(got["mean_ratio"] - 1) < (0.03 if kind == "metal" else 0.05), got


def test_issue_20s_scene_states_its_error_per_material_and_the_band_limit_behind_it(tmp_path):
    """The scene issue 20 was filed on (a brushed-metal floor at roughness 0.35, a gold and a
    plastic sphere, an Area light, an emissive panel) had come out black in the batch preview
    (rel. RMSE 1.00, mean 0.3 %). Measured 2026-12-21 at 128 spp: the dielectric (the plastic
    sphere) 0.019 (mean 1.011); the metals 0.434 (mean 1.27), which is the glossy band limit the
    plan states: roughness 0.35 leaves 35 % of the lobe's energy beyond the shader's 8 bands, and
    the blurred, ringing highlight is clamped at 0."""
    info = C.build("metals", path=tmp_path / "metals.blend")
    r = C.bake(info["blend"], tmp_path / "out", 128, timeout=600)
    assert r["rc"] == 0 and r["frame"] is not None, r["stderr"][-2000:]
    c = r["frame"]["cycles"]
    kinds = c["by_material"]
    assert set(kinds) == {"metal", "dielectric"}, kinds
    assert kinds["dielectric"]["rel_rmse"] < 0.04 and abs(kinds["dielectric"]["mean_ratio"] - 1) < 0.03, kinds
    assert kinds["metal"]["rel_rmse"] < 0.5 and 0.9 < kinds["metal"]["mean_ratio"] < 1.4, kinds
    notes = r["report"]["plans"][0]["notes"]
    assert any("roughness 0.35 is too sharp for 8 bands" in n for n in notes), notes
    assert "By material kind" in (tmp_path / "out" / "report.md").read_text()


def test_bulbs_near_walls_keep_their_light_with_shadows(tmp_path):
    """bulbs_room: three point-light bulbs 5-30 cm off a wall or the ceiling, shadows on, 256 spp.
    Measured 2026-12-21: 0.102 (mean 0.889); before bulbs had mounting slabs 0.133 (mean 0.56),
    the ceiling and walls just behind them taking their band-limited light away."""
    info = C.build("bulbs_room", path=tmp_path / "bulbs.blend")
    r = C.bake(info["blend"], tmp_path / "out", 256, timeout=600, extra=["--shadows"])
    assert r["rc"] == 0 and r["frame"] is not None, r["stderr"][-2000:]
    c = r["frame"]["cycles"]
    print("bulbs_room shadowed:", c["rel_rmse"], c["mean_ratio"])
    assert c["rel_rmse"] < 0.12 and c["mean_ratio"] > 0.86, c
