"""The preview against Cycles, scene by scene, with tolerances derived per scene.

Every scene (tests/blender/_cycles_scenes.py) is built with bpy in this process
and gives four images from the same scene camera, all with the same pixel
convention (BOX filter: a pixel is the mean over its square; the preview and
the exact images use the same SUB x SUB point samples per pixel):

  C  Cycles (blender/cycles_reference.py: direct light only, unshadowed,
     fixed seeds), rendered as two seeds at SPP/2 each and averaged. The two
     halves measure this run's Monte Carlo noise:
     sigma = rel_rmse(C_0, C_1) / 2 is the noise of their mean;
  P  the preview: collect -> plan_scene(tolerance TOL, order chosen by the
     plan) -> PreviewBake -> render_preview;
  V  the same receivers and rasteriser with the *exact* per-vertex radiance
     (Lambert's polygon formula, tests/oracle/lambert.py): the preview's
     answer without any SH;
  X  the exact image: Lambert's formula at the point each pixel sample's ray
     meets the floor (no mesh, no rasteriser, no shgrad code).

and the error is split, each part with its own tolerance (rel_rmse over the
compared pixels: covered by receivers in P and C, X fully on the floor, no
camera-visible light in the pixel or its 8 neighbours):

  convention  C vs X <= 1.3 sigma + 1e-3, mean ratio within 4 sigma / sqrt(px) + 1e-3.
              Cycles against the collected lights through an independent
              formula: power, area, colour, sidedness, camera. The 1e-3 is
              for what is neither noise nor a convention (a disk as a 60-gon:
              collect's polygon tolerance 1e-3 of the radius).
  SH          P vs V <= 1.5 (plan.truncation_error + grid), grid = the bake's
              RMS error at the vertices against exact per-vertex SH at the
              plan's order (asserted within the plan's promise TOL / 2). The
              plan's truncation estimate is its own (64 sample receivers
              against horizon-clipped Lambert); 1.5 is how far an estimate on
              64 vertices may be from the RMS over the image's pixels.
  mesh        V vs X <= 1.5 e_mid + 2e-4, e_mid = RMS over the seen mesh
              edges of (exact at the midpoint - mean of the two ends): the
              a-priori error of linear interpolation (RMS over an element is
              ~0.7 of the midpoint error for a quadratic).
  end to end  P vs C <= sqrt((tol_SH + tol_mesh)^2 + (1.3 sigma)^2), and the
              mean ratio within tol_SH + tol_mesh + 4 sigma / sqrt(px).

Measured when this was written (Cycles 5.0, 48 x 48 px, 2 cores: the module
takes ~45 s, two thirds of it Cycles): every error below its tolerance by
1.3-2x, Cycles against exact within its noise (C-X / sigma = 0.95-1.15)
except the 120-triangle scene (see OCCLUSION). SCENE_SPP gives each scene's
samples and the noise they give. test_summary_table prints this run's table
(pytest -s) and writes it, with every mutation's figures, to
<pytest basetemp>/vs_cycles_summary.json.

Mutation checks (test_*_must_fail): a preview made with a wrong convention
(radiance / pi or x 1.05, a disk without its area correction, red and blue
swapped, light colours shuffled, sidedness flipped, the camera one pixel
off or its rows flipped) must fail the end-to-end check.

GL: the preview renders in this process with moderngl on its own EGL context;
render_preview saves and restores the thread's EGL context around every GL
block (STACK.md), and nothing in this module uses Blender's gpu module; the
tests assert that the current EGL context is the same before and after.
"""
from __future__ import annotations

import ctypes
import json
import math
import sys
import time
from dataclasses import dataclass, field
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
from shgrad_addon.core import LightSet, Receivers, plan_scene, sh_eval  # noqa: E402
from shgrad_addon.core.bake import PreviewBake, ShadowInputs  # noqa: E402
from shgrad_addon.core.lights import fan_triangles  # noqa: E402
from shgrad_addon.core.metrics import relative_errors  # noqa: E402
from shgrad_addon.core.transfer import diffuse_transfer_vectors  # noqa: E402
from shgrad_addon.render.compare import comparison_mask, compare_images  # noqa: E402
from shgrad_addon.render.headless import render_preview  # noqa: E402

TOL = 0.01          # plan_scene tolerance: the plan picks the order for truncation <= TOL / 2
SUB = 4             # 4 x 4 point samples per pixel in P, V and X (box filter)

# Cycles samples per scene (two seeds at half each). Noise sigma of the mean image
# measured at these counts (seeds 0/1, 48 x 48): see each line.
SCENE_SPP = {
    "quad": 512,             # sigma ~1.5e-3
    "disk": 512,             # ~2.7e-3
    "rectangle": 256,        # ~6e-4
    "many_triangles": 2048,  # ~6e-3: 120 lights share the light samples (light tree off, see the scene)
    "grazing": 1024,         # ~5e-3
    "close": 512,            # ~3e-3
    "facing_away": 32,       # black: nothing to converge
    "scaled_x1000": 512,     # ~2.4e-3
    "far_1e4": 512,          # ~2.4e-3
}


# Cycles' unshadowed reference still lets emitters occlude each other: visible_shadow = False
# removes them from shadow rays, but a BSDF-sampled ray from the floor (the MIS half of direct
# light) stops at the first emitter it hits, so light from an emitter behind another is partly
# lost; the preview (and the exact image) sum every light unoccluded. Measured on the
# 120-triangle scene (4096 spp, light tree on or off): Cycles / exact mean 0.9982-0.9984, uniform
# over the image, while either half of the triangles alone (66 facing down, 54 up: no overlaps
# left that matter) gives 0.9998-0.9999. Allowed for in that scene's convention bounds.
OCCLUSION = {"many_triangles": 3e-3}


def _egl_current():
    try:
        egl = ctypes.CDLL("libEGL.so.1")
    except OSError:
        return None
    egl.eglGetCurrentContext.restype = ctypes.c_void_p
    return egl.eglGetCurrentContext()


def _render(cam, positions, triangles, radiance):
    before = _egl_current()
    img = np.asarray(render_preview(cam, positions, triangles, radiance, samples=SUB), np.float64)
    assert _egl_current() == before, "render_preview left another EGL context current"
    return img


@dataclass
class Result:
    name: str
    col: object
    cam: object
    fl: dict
    plan: object
    C: np.ndarray
    C_halves: tuple
    P: np.ndarray
    V: np.ndarray
    X: np.ndarray
    mask: np.ndarray
    sigma: float
    grid_error: float
    e_mid: float
    seconds: dict
    figures: dict = field(default_factory=dict)

    @property
    def tol_sh(self):
        return 1.5 * (self.plan.truncation_error + self.grid_error)

    @property
    def tol_mesh(self):
        return 1.5 * self.e_mid + 2e-4

    @property
    def px(self):
        return int(self.mask.sum())

    @property
    def tol_total(self):
        return math.hypot(self.tol_sh + self.tol_mesh + OCCLUSION.get(self.name, 0.0), 1.3 * self.sigma)

    @property
    def tol_mean(self):
        return self.tol_sh + self.tol_mesh + OCCLUSION.get(self.name, 0.0) + 4 * self.sigma / math.sqrt(max(self.px, 1))

    def rel(self, a, b) -> dict:
        return compare_images(a, b, self.mask)

    def end_to_end_failures(self, preview) -> list:
        """What fails when `preview` is compared with Cycles (empty: it passes)."""
        s = self.rel(preview, self.C)
        out = []
        if not s["rel_rmse"] <= self.tol_total:
            out.append(f"rel_rmse {s['rel_rmse']:.4g} > {self.tol_total:.4g}")
        if not abs(s["mean_ratio"] - 1) <= self.tol_mean:
            out.append(f"mean ratio {s['mean_ratio']:.4f} off by more than {self.tol_mean:.4g}")
        return out

    def preview_with(self, lights: LightSet, cam=None) -> np.ndarray:
        """The preview of other lights (a mutation) at this scene's order, from `cam` (default: the scene's)."""
        plan = plan_scene(lights, self.col.receivers, TOL, order=self.plan.order)
        rad = PreviewBake.build(plan, lights, self.col.receivers).radiance()
        return _render(cam or self.cam, self.col.receivers.positions, self.col.receiver_triangles, rad)


def _light_mask(col, cam):
    """Pixels where a camera-visible light is drawn (depth ignored: never fewer pixels than needed)."""
    vis = []
    for i, o in enumerate(col.light_owner.tolist()):
        ob = bpy.data.objects.get(col.light_objects[o].split(" [")[0])
        if ob is None or ob.visible_camera:
            vis.append(i)
    if not vis:
        return None
    sub = col.lights.subset(vis)
    return _render(cam, sub.vertices, fan_triangles(sub.counts), np.ones((len(sub.vertices), 3)))[..., 3]


def _grid_error(plan, lights, receivers, radiance) -> float:
    """RMS relative error of the bake at the vertices against exact per-vertex SH at the same order."""
    if len(plan.kept) == 0:
        return 0.0
    coeffs = sh_eval(receivers.positions, lights.subset(plan.kept), plan.order, gradients=False)
    exact = np.einsum("ki,kic->kc", diffuse_transfer_vectors(receivers.normals, plan.order), coeffs) \
        * receivers.albedo
    return relative_errors(radiance, exact)[0]


def _midpoint_error(col, cam, fl, vertex_radiance) -> float:
    """RMS over the mesh edges in view of (exact at the midpoint - mean of the ends), relative to
    the RMS vertex radiance in view: the a-priori error of linear (Gouraud) interpolation."""
    tris = col.receiver_triangles.astype(np.int64)
    edges = np.unique(np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1), axis=0)
    pos = col.receivers.positions
    w, h = cam.pixel_size()
    pix = cam.world_to_pixel(pos)
    seen = (pix[:, 0] >= -1) & (pix[:, 0] <= w + 1) & (pix[:, 1] >= -1) & (pix[:, 1] <= h + 1)
    edges = edges[seen[edges[:, 0]] & seen[edges[:, 1]]]
    if len(edges) == 0:
        return 0.0
    mid = Receivers.from_arrays(0.5 * (pos[edges[:, 0]] + pos[edges[:, 1]]), col.receivers.normals[edges[:, 0]],
                                col.receivers.albedo[edges[:, 0]])
    exact_mid = S.exact_vertex_radiance(mid, col.lights, fl["center"])
    interp = 0.5 * (vertex_radiance[edges[:, 0]] + vertex_radiance[edges[:, 1]])
    ref = math.sqrt(float(np.mean(vertex_radiance[seen] ** 2))) or 1.0
    return math.sqrt(float(np.mean((interp - exact_mid) ** 2))) / ref


def _run(name: str) -> Result:
    S.reset()
    fl = S.SCENES[name]()
    scene = bpy.context.scene
    sec = {}
    t = time.perf_counter()
    col = collect_scene(bpy.context.evaluated_depsgraph_get())
    assert col.left_out == [], col.left_out
    cam = camera_from_scene(scene)
    plan = plan_scene(col.lights, col.receivers, TOL)
    rad = PreviewBake.build(plan, col.lights, col.receivers).radiance()
    P = _render(cam, col.receivers.positions, col.receiver_triangles, rad)
    sec["preview"] = time.perf_counter() - t
    t = time.perf_counter()
    X = S.exact_image(cam, fl, col.lights, sub=SUB)
    vr = S.exact_vertex_radiance(col.receivers, col.lights, fl["center"])
    V = _render(cam, col.receivers.positions, col.receiver_triangles, vr)
    e_mid = _midpoint_error(col, cam, fl, vr)
    grid = _grid_error(plan, col.lights, col.receivers, rad)
    sec["exact"] = time.perf_counter() - t
    t = time.perf_counter()
    half = SCENE_SPP[name] // 2
    C0 = render_reference(scene, half, seed=0).astype(np.float64)
    C1 = render_reference(scene, half, seed=1).astype(np.float64)
    sec["cycles"] = time.perf_counter() - t
    C = 0.5 * (C0 + C1)
    mask = comparison_mask(P[..., 3], C[..., 3], _light_mask(col, cam)) & (X[..., 3] >= 0.999)
    sigma = compare_images(C0, C1, mask)["rel_rmse"] / 2 if np.any(C[mask][:, :3] > 0) else 0.0
    S.reset()
    return Result(name, col, cam, fl, plan, C, (C0, C1), P, V, X, mask, sigma, grid, e_mid, sec)


_CACHE: dict = {}


@pytest.fixture(scope="module")
def scenes():
    """scenes(name) -> Result, each scene built and rendered once per module."""
    def get(name):
        if name not in _CACHE:
            _CACHE[name] = _run(name)
        return _CACHE[name]
    yield get
    S.reset()


LIT = [n for n in S.SCENES if n != "facing_away"]


# --------------------------------------------------------------------------- the comparisons

@pytest.mark.parametrize("name", LIT)
def test_preview_matches_cycles(scenes, name):
    r = scenes(name)
    assert r.px > 600, f"only {r.px} pixels compared"
    conv, sh, mesh, total = r.rel(r.C, r.X), r.rel(r.P, r.V), r.rel(r.V, r.X), r.rel(r.P, r.C)
    tol_conv = 1.3 * r.sigma + 1e-3 + OCCLUSION.get(name, 0.0)
    tol_conv_mean = 4 * r.sigma / math.sqrt(r.px) + 1e-3 + OCCLUSION.get(name, 0.0)
    r.figures = dict(conv=conv["rel_rmse"], conv_mean=conv["mean_ratio"], sh=sh["rel_rmse"], mesh=mesh["rel_rmse"],
                     total=total["rel_rmse"], total_mean=total["mean_ratio"], tol_conv=tol_conv)
    # the noise is what the spp were chosen for (not a convention error hiding in a noisy image)
    assert r.sigma < 0.015, f"Cycles noise {r.sigma:.3g}: more samples needed"
    assert conv["rel_rmse"] <= tol_conv, f"Cycles vs exact {conv['rel_rmse']:.4g} > {tol_conv:.4g} (noise {r.sigma:.3g})"
    assert abs(conv["mean_ratio"] - 1) <= tol_conv_mean, f"Cycles / exact mean {conv['mean_ratio']:.5f}"
    assert r.grid_error <= TOL / 2, f"grid error {r.grid_error:.3g} over the plan's promise"
    assert sh["rel_rmse"] <= r.tol_sh, f"SH error {sh['rel_rmse']:.4g} > {r.tol_sh:.4g} (order {r.plan.order})"
    assert mesh["rel_rmse"] <= r.tol_mesh, f"mesh interpolation error {mesh['rel_rmse']:.4g} > {r.tol_mesh:.4g}"
    assert r.end_to_end_failures(r.P) == [], r.end_to_end_failures(r.P)


# The near-light and light-plane cases with shadows on (the plain quad for contrast): a flat
# floor cannot shadow itself, so the traced transfer must come out as the exact unshadowed rows
# (control variate: no ray is blocked), the preview must be the unshadowed image, and Cycles
# with shadows must match it within the same end-to-end tolerance.
SHADOWED = ["quad", "grazing", "close"]


@pytest.mark.parametrize("name", SHADOWED)
def test_light_plane_and_near_light_cases_hold_with_shadows_on(scenes, name):
    r = scenes(name)
    S.reset()
    S.SCENES[name]()
    scene = bpy.context.scene
    col = collect_scene(bpy.context.evaluated_depsgraph_get())
    occ = ShadowInputs.from_receiver_mesh(col.receivers, col.receiver_triangles, col.receiver_objects,
                                          casts_shadow=col.receiver_casts_shadow)
    assert len(occ.triangles) == len(col.receiver_triangles) > 0
    plan = plan_scene(col.lights, col.receivers, TOL, order=r.plan.order, shadows=True,
                      occluder_triangles=len(occ.triangles))
    bake = PreviewBake.build(plan, col.lights, col.receivers, shadows=occ)
    assert bake.shadowed and bake.shadow_cache.retraced == len(col.receivers)
    P = _render(r.cam, col.receivers.positions, col.receiver_triangles, bake.radiance())
    half = SCENE_SPP[name] // 2
    Cs = [render_reference(scene, half, unshadowed=False, seed=s).astype(np.float64) for s in (0, 1)]
    S.reset()
    C = 0.5 * (Cs[0] + Cs[1])
    sigma = compare_images(Cs[0], Cs[1], r.mask)["rel_rmse"] / 2
    same = r.rel(P, r.P)
    assert same["rel_rmse"] < 1e-6, f"shadowed preview differs from the unshadowed one: {same}"
    got = r.rel(P, C)
    tol = math.hypot(r.tol_sh + r.tol_mesh + OCCLUSION.get(name, 0.0), 1.3 * sigma)
    assert got["rel_rmse"] <= tol, f"vs Cycles with shadows {got['rel_rmse']:.4g} > {tol:.4g} (noise {sigma:.3g})"
    assert abs(got["mean_ratio"] - 1) <= r.tol_mean + 4 * sigma / math.sqrt(r.px), got


def test_one_sided_light_facing_away_is_black_in_both(scenes):
    away, facing = scenes("facing_away"), scenes("quad")
    assert away.px > 600 and np.array_equal(away.mask, facing.mask)
    ref = float(facing.C[facing.mask][:, :3].mean())
    cyc, pre = float(away.C[away.mask][:, :3].max()), float(away.P[away.mask][:, :3].max())
    away.figures = dict(cycles_max_over_facing_mean=cyc / ref, preview_max_over_facing_mean=pre / ref)
    assert cyc <= 1e-4 * ref, f"Cycles lights the floor from the back of a one-sided emitter: {cyc} vs {ref}"
    assert pre <= 1e-4 * ref, f"the preview does: {pre} vs {ref}"
    assert np.all(away.X[..., :3] == 0)
    assert len(away.plan.kept) == 0 and len(away.plan.dropped["facing away from every receiver"]) == 1
    # mutation: the same light taken as two-sided lights the floor like the facing version
    two = away.preview_with(LightSet.from_polygons(away.col.lights.vertices, away.col.lights.counts,
                                                   away.col.lights.radiance, two_sided=True))
    assert float(two[away.mask][:, :3].max()) > 0.5 * ref
    _MUTATIONS.append(dict(scene="facing_away", mutation="light two-sided", measure="preview max / facing mean",
                           value=float(two[away.mask][:, :3].max()) / ref, limit=1e-4, fails=True))


def test_scaled_and_far_scenes_give_the_unit_scene_image(scenes):
    # the x1000 scene and the one 1e4 from the origin are the same lighting (irradiance is scale-free):
    # their exact images agree, and so must the previews and the Cycles renders, to their tolerances
    a, b = scenes("scaled_x1000"), scenes("far_1e4")
    both = a.mask & b.mask          # the light masks may differ by a pixel where an edge meets a pixel corner
    assert both.sum() > 0.98 * max(a.px, b.px)
    rel = lambda p, q: compare_images(p, q, both)["rel_rmse"]
    # not bit-equal: Blender stores float32 vertices, 1e-3 m apart at 8e3 m (4e-4 of the image)
    assert rel(a.X, b.X) < 1e-3
    assert rel(a.P, b.P) < rel(a.X, b.X) + 0.2 * a.tol_sh
    assert rel(a.C, b.C) < 2 * 1.3 * max(a.sigma, b.sigma)   # two independent noisy renders


# --------------------------------------------------------------------------- mutations

_MUTATIONS: list = []


def _must_fail(r: Result, mutation: str, preview) -> None:
    s = r.rel(preview, r.C)
    fails = r.end_to_end_failures(preview)
    _MUTATIONS.append(dict(scene=r.name, mutation=mutation, measure="rel_rmse vs Cycles", value=s["rel_rmse"],
                           mean_ratio=s["mean_ratio"], limit=r.tol_total, fails=bool(fails)))
    assert fails, f"{r.name}: the preview with {mutation} still passes (rel_rmse {s['rel_rmse']:.4g}, " \
                  f"mean ratio {s['mean_ratio']:.4f}, tolerance {r.tol_total:.4g})"


def _with(lights: LightSet, **changes) -> LightSet:
    kw = dict(vertices=lights.vertices, counts=lights.counts, radiance=lights.radiance, two_sided=lights.two_sided)
    kw.update(changes)
    return LightSet.from_polygons(**kw)


@pytest.mark.parametrize("name", LIT)
def test_power_off_by_pi_must_fail(scenes, name):
    r = scenes(name)
    out = r.P.copy()
    out[..., :3] /= math.pi
    _must_fail(r, "radiance / pi", out)


def test_power_five_percent_high_must_fail(scenes):
    r = scenes("quad")
    out = r.P.copy()
    out[..., :3] *= 1.05
    _must_fail(r, "radiance x 1.05", out)


def test_disk_without_its_area_correction_must_fail(scenes):
    # radiance = power / (pi area): a disk taken as its bounding square (area size^2, not pi size^2 / 4)
    r = scenes("disk")
    _must_fail(r, "disk area = size^2", r.preview_with(_with(r.col.lights, radiance=r.col.lights.radiance * math.pi / 4)))


def test_colour_conventions_must_fail(scenes):
    r = scenes("rectangle")
    _must_fail(r, "light red/blue swapped", r.preview_with(_with(r.col.lights, radiance=r.col.lights.radiance[:, ::-1])))
    out = r.P.copy()
    out[..., :3] = out[..., [2, 1, 0]]
    _must_fail(r, "image red/blue swapped", out)
    m = scenes("many_triangles")
    rng = np.random.default_rng(0)
    _must_fail(m, "light colours shuffled", m.preview_with(_with(m.col.lights, radiance=m.col.lights.radiance[
        rng.permutation(len(m.col.lights))])))


def test_sidedness_must_fail(scenes):
    r = scenes("quad")
    L = r.col.lights
    flipped = np.concatenate([L.polygon(i)[::-1] for i in range(len(L))])
    _must_fail(r, "one-sided light emitting the other way", r.preview_with(_with(L, vertices=flipped)))
    m = scenes("many_triangles")
    _must_fail(m, "two-sided emitters taken as one-sided", m.preview_with(_with(m.col.lights, two_sided=False)))


# the grazing scene is mirror-symmetric top to bottom (the strip is centred on y = 0): flip its columns
FLIP = {"quad": "rows", "rectangle": "rows", "close": "rows", "grazing": "columns"}


@pytest.mark.parametrize("name", list(FLIP))
def test_camera_one_pixel_off_must_fail(scenes, name):
    r = scenes(name)
    w, h = r.cam.pixel_size()
    fac = w if r.cam.fit() == "HORIZONTAL" else h      # shift is in units of the fitted dimension
    for dx, dy in ((1, 0), (0, 1)):
        cam = r.cam.with_(shift_x=r.cam.shift_x + dx / fac, shift_y=r.cam.shift_y + dy / fac)
        img = _render(cam, r.col.receivers.positions, r.col.receiver_triangles, _bake(r))
        _must_fail(r, f"camera shifted one pixel ({dx}, {dy})", img)
    _must_fail(r, f"image {FLIP[name]} flipped", (r.P[::-1] if FLIP[name] == "rows" else r.P[:, ::-1]).copy())


def _bake(r: Result):
    return PreviewBake.build(r.plan, r.col.lights, r.col.receivers).radiance()


# --------------------------------------------------------------------------- summary

def test_summary_table(scenes, tmp_path_factory):
    """Every scene's figures in one table (printed with -s) and a JSON under pytest's basetemp."""
    rows = []
    for name in S.SCENES:
        r = scenes(name)
        rows.append(dict(scene=name, lights=len(r.col.lights), receivers=len(r.col.receivers), order=r.plan.order,
                         truncation_estimate=r.plan.truncation_error, grid_error=r.grid_error,
                         stiff_pairs=int(len(r.plan.stiff_pairs)), e_mid=r.e_mid, spp=SCENE_SPP[name],
                         sigma=r.sigma, pixels=r.px, tol_sh=r.tol_sh, tol_mesh=r.tol_mesh, tol_total=r.tol_total,
                         tol_mean=r.tol_mean, **r.figures,
                         seconds={k: round(v, 3) for k, v in r.seconds.items()}))
    path = tmp_path_factory.getbasetemp() / "vs_cycles_summary.json"
    path.write_text(json.dumps(dict(scenes=rows, mutations=_MUTATIONS), indent=1, default=float))
    head = f"{'scene':15s} {'N':>2s} {'trunc':>7s} {'grid':>7s} {'SH':>7s}/{'tol':<7s} {'mesh':>7s}/{'tol':<7s} " \
           f"{'C-X':>7s} {'sigma':>7s} {'P-C':>7s}/{'tol':<7s} {'ratio':>6s} {'spp':>5s} {'t_cyc':>5s} {'t_all':>5s}"
    lines = [head]
    for x in rows:
        s = x["seconds"]
        if "sh" in x:
            lines.append(f"{x['scene']:15s} {x['order']:2d} {x['truncation_estimate']:7.1e} {x['grid_error']:7.1e} "
                         f"{x['sh']:7.1e}/{x['tol_sh']:<7.1e} {x['mesh']:7.1e}/{x['tol_mesh']:<7.1e} "
                         f"{x['conv']:7.1e} {x['sigma']:7.1e} {x['total']:7.1e}/{x['tol_total']:<7.1e} "
                         f"{x['total_mean']:6.4f} {x['spp']:5d} {s['cycles']:5.1f} {sum(s.values()):5.1f}")
        else:
            lines.append(f"{x['scene']:15s} {x['order']:2d} (black: "
                         + ", ".join(f"{k} {v:.1e}" for k, v in x.items() if k.endswith("facing_mean")) + ")")
    lines.append("mutations:")
    lines += [f"  {m['scene']:15s} {m['mutation']:42s} {m['value']:8.3g} (limit {m['limit']:.3g}) "
              f"{'fails' if m['fails'] else 'PASSES'}" for m in _MUTATIONS]
    print("\n" + "\n".join(lines) + f"\n(written to {path})")
    assert len(rows) == len(S.SCENES)
