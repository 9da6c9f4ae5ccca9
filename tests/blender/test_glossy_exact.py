"""The glossy floor against an exact GGX integral: where the preview's glossy error comes from.

Scenes: tests/blender/_cycles_scenes.glossy_floor_scene at roughness 0.7 and 0.4 (a Glossy
BSDF floor, colour 0.8, under a one-sided 1 x 0.5 m rectangle light, seen obliquely).
Four images from the scene camera, 48 x 48, one sample at each pixel centre:

  X  exact: at the floor point under each pixel centre, the GGX reflection of the light
     (D GGX with alpha = r^2, height-correlated Smith G2, F = colour: the Glossy BSDF)
     integrated over the light's area by a 48 x 48 midpoint rule -- numpy, no SH, no shgrad;
  V  the same exact value at every receiver vertex (its own view direction), Gouraud-shaded
     by the preview's rasteriser: X plus the mesh's interpolation error;
  P  the preview (collect -> plan at N = 8 -> PreviewBake -> glossy.draw_inputs -> render);
  C  Cycles, 512 spp.

C vs X checks the conventions (Cycles' GGX, the light's radiance) against an independent
formula; V vs X is the mesh; P vs V is the lobe's representation alone (three zonal lobes,
bands < 8): the number the lobe table is for. Measured when written: C-X 0.0018 / 0.0042,
V-X 0.0043 / 0.0165, P-V 0.022 / 0.20 (with one zonal lobe it was 0.19 / 0.25).
"""
from __future__ import annotations

import sys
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
from shgrad_addon.core import glossy, plan_scene  # noqa: E402
from shgrad_addon.core.bake import PreviewBake  # noqa: E402
from shgrad_addon.render.compare import compare_images, comparison_mask  # noqa: E402
from shgrad_addon.render.headless import render_preview  # noqa: E402

RES, SPP, COLOUR = 48, 512, 0.8
# roughness: bounds for (C vs X, V vs X, P vs V), ~1.4x what was measured (C vs X: 3x, it is noise)
BOUNDS = {0.7: (0.006, 0.007, 0.031), 0.4: (0.012, 0.024, 0.27)}


def ggx_reflectance(wi, wo, alpha):
    """f(wi, wo) max(0, n.wi) for n = z, F = 1 (Cycles' GGX with height-correlated Smith G2)."""
    a2 = alpha * alpha
    h = wi + wo
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    ci, co, ch = wi[..., 2], wo[..., 2], h[..., 2]
    D = a2 / (np.pi * (ch * ch * (a2 - 1) + 1) ** 2)

    def lam(c):
        c2 = np.maximum(c * c, 1e-300)
        return 0.5 * (np.sqrt(1 + a2 * (1 - c2) / c2) - 1)
    G = 1 / (1 + lam(ci) + lam(co))
    return np.where((ci > 0) & (co > 0), D * G / (4 * np.maximum(co, 1e-300)), 0.0)


def exact_glossy(points, eye, light, radiance, roughness, m=48):
    """Reflected radiance at floor points (n = +z) toward `eye` from the one-sided polygon
    `light` (a parallelogram v0, v1, v2, v3), by the midpoint rule over its area."""
    v0, v1, _, v3 = light
    e1, e2 = v1 - v0, v3 - v0
    s = (np.arange(m) + 0.5) / m
    y = (v0 + s[:, None, None] * e1 + s[None, :, None] * e2).reshape(-1, 3)
    nl = np.cross(e1, e2)
    area = np.linalg.norm(nl)
    nl = nl / area
    out = np.empty(len(points))
    for k, x in enumerate(points):
        d = y - x
        r2 = np.einsum("ij,ij->i", d, d)
        wi = d / np.sqrt(r2)[:, None]
        wo = (eye - x) / np.linalg.norm(eye - x)
        facing = np.maximum(-(wi @ nl), 0.0)          # cosine at the light (nl: its emitting side)
        f = ggx_reflectance(wi, np.broadcast_to(wo, wi.shape), max(roughness ** 2, 1e-4))
        out[k] = np.sum(f * facing / r2) * area / len(y) * radiance * COLOUR
    return out


def images(roughness):
    S.glossy_floor_scene(roughness, RES)
    sc = bpy.context.scene
    dg = bpy.context.evaluated_depsgraph_get()
    col = collect_scene(dg)
    cam = camera_from_scene(sc, dg)
    assert len(col.lights) == 1 and not col.lights.two_sided[0]
    light, L = col.lights.polygon(0), float(col.lights.radiance[0, 0])
    # one-sided: it emits along its right-hand normal, which must face the floor (down)
    assert np.cross(light[1] - light[0], light[3] - light[0])[2] < 0
    eye = np.asarray(sc.camera.matrix_world.translation, np.float64)
    C = render_reference(sc, SPP, seed=1).astype(np.float64)
    plan = plan_scene(col.lights, col.receivers, 0.01, order=8)
    bake = PreviewBake.build(plan, col.lights, col.receivers)
    P = np.asarray(render_preview(cam, col.receivers.positions, col.receiver_triangles, bake.radiance(),
                                  glossy=glossy.draw_inputs(bake), samples=1), np.float64)
    org, dirs = S.pixel_rays(cam, 1)
    o, d = org.reshape(-1, 3), dirs.reshape(-1, 3)
    t = -o[:, 2] / d[:, 2]
    p = o + t[:, None] * d
    hit = (t > 0) & (np.abs(p[:, 0]) <= 2) & (np.abs(p[:, 1]) <= 2)
    ex = np.zeros(len(o))
    ex[hit] = exact_glossy(p[hit], eye, light, L, roughness)
    X = np.zeros(P.shape)
    X[..., :3] = ex.reshape(RES, RES)[..., None]
    X[..., 3] = hit.reshape(RES, RES)
    vx = exact_glossy(col.receivers.positions, eye, light, L, roughness)
    V = np.asarray(render_preview(cam, col.receivers.positions, col.receiver_triangles,
                                  np.repeat(vx[:, None], 3, axis=1), samples=1), np.float64)
    mask = comparison_mask(P[..., 3], C[..., 3]) & (X[..., 3] > 0.5)
    S.reset()
    return dict(C=C, P=P, V=V, X=X, mask=mask)


@pytest.mark.parametrize("roughness", sorted(BOUNDS))
def test_glossy_error_is_the_lobes_and_cycles_is_exact_ggx(roughness):
    im = images(roughness)
    assert im["mask"].sum() > 1000
    rel = {k: compare_images(im[a], im[b], im["mask"]) for k, (a, b) in
           {"C-X": ("C", "X"), "V-X": ("V", "X"), "P-V": ("P", "V"), "P-C": ("P", "C")}.items()}
    print(roughness, {k: round(v["rel_rmse"], 4) for k, v in rel.items()})
    b_conv, b_mesh, b_lobe = BOUNDS[roughness]
    assert rel["C-X"]["rel_rmse"] <= b_conv, rel["C-X"]
    assert abs(rel["C-X"]["mean_ratio"] - 1) <= b_conv, rel["C-X"]
    assert rel["V-X"]["rel_rmse"] <= b_mesh, rel["V-X"]
    assert rel["P-V"]["rel_rmse"] <= b_lobe, rel["P-V"]
