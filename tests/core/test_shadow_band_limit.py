"""The band-limit estimate of shadowed previews (core/shadow.shadow_band_limit) against
the preview's actual error, measured with an independent Monte Carlo oracle.

Scene: a 2 x 2 floor, a 0.4 m plate 0.5 m over it (both faces receivers and occluders),
and a 0.5 m square light at 1.3 m, beside the plate: the floor holds a soft shadow. The
oracle is the shadowed irradiance integral over the light's area (40 000 uniform points,
relative noise ~0.5 %), with the plate test done by plane geometry, not by the tracer;
the preview is the whole shadowed bake at order n. The estimate must be within
[0.6, 1.4] x the actual error at n = 3, 5, 7 (measured when written: 0.99, 1.20, 0.98)
and fall with n; it must not re-trace on a light edit (its pilot is kept by geometry).
"""
from __future__ import annotations

import numpy as np
import pytest

from oracle.meshes import sheet
from shgrad_addon.core import LightSet, Receivers, plan_scene
from shgrad_addon.core.bake import PreviewBake, ShadowInputs

ALBEDO, RADIANCE = 0.8, 10.0
PLATE_Z, PLATE_HALF, PLATE_X = 0.5, 0.2, -0.1
LIGHT_Z, LIGHT_HALF, LIGHT_X = 1.3, 0.25, -0.5


def light(shift=0.0):
    x, h = LIGHT_X + shift, LIGHT_HALF
    sq = np.array([[x - h, -h, LIGHT_Z], [x - h, h, LIGHT_Z], [x + h, h, LIGHT_Z], [x + h, -h, LIGHT_Z]])  # faces down
    return LightSet.from_polygons(sq, [4], [[RADIANCE] * 3])


@pytest.fixture(scope="module")
def scene():
    fv, ft, fn = sheet(0.0, -1, 1, -1, 1, 32, True)
    top = sheet(PLATE_Z, PLATE_X - PLATE_HALF, PLATE_X + PLATE_HALF, -PLATE_HALF, PLATE_HALF, 4, True)
    bot = sheet(PLATE_Z, PLATE_X - PLATE_HALF, PLATE_X + PLATE_HALF, -PLATE_HALF, PLATE_HALF, 4, False)
    pos = np.r_[fv, top[0], bot[0]]
    tris = np.r_[ft, top[1] + len(fv), bot[1] + len(fv) + len(top[0])]
    rec = Receivers.from_arrays(pos, np.r_[fn, top[2], bot[2]], ALBEDO)
    return rec, tris, np.arange(len(fv))


def oracle(points, shift=0.0):
    """Shadowed radiance of floor points (normal +z) by Monte Carlo over the light's area."""
    rng = np.random.default_rng(0)
    m, h = 40_000, LIGHT_HALF
    u = rng.random((m, 2))
    y = np.c_[LIGHT_X + shift - h + 2 * h * u[:, 0], -h + 2 * h * u[:, 1], np.full(m, LIGHT_Z)]
    out = []
    for x in points:
        d = y - x
        r2 = np.einsum("ij,ij->i", d, d)
        cos = d[:, 2] / np.sqrt(r2)              # at the floor (+z) and at the light (-z), equal here
        t = (PLATE_Z - x[2]) / d[:, 2]
        q = x + t[:, None] * d
        blocked = (np.abs(q[:, 0] - PLATE_X) <= PLATE_HALF) & (np.abs(q[:, 1]) <= PLATE_HALF)
        out.append(ALBEDO * RADIANCE / np.pi * (2 * h) ** 2 * np.mean(cos * cos / r2 * ~blocked))
    return np.array(out)


def test_the_estimate_tracks_the_actual_error_of_the_shadowed_preview(scene):
    rec, tris, floor = scene
    sub = floor[::37]
    exact = oracle(rec.positions[sub])
    sh = ShadowInputs.from_receiver_mesh(rec, tris)
    last = np.inf
    for n in (3, 5, 7):
        plan = plan_scene(light(), rec, 0.01, order=n, shadows=True, occluder_triangles=len(tris))
        bake = PreviewBake.build(plan, light(), rec, shadows=sh)
        got = bake.radiance()[sub, 0]
        actual = np.sqrt(np.mean((got - exact) ** 2)) / np.sqrt(np.mean(exact ** 2))
        est = bake.shadow_band_error
        assert est["order"] == n and est["reference_order"] == n + 4
        e = est["by_order"][n]
        assert 0.6 * actual <= e <= 1.4 * actual, (n, actual, e)
        assert e < last
        last = e
        # lower orders of the same estimate are larger still (the series converges)
        assert est["by_order"][1] > est["by_order"][n]


def test_a_light_edit_keeps_the_pilot_and_updates_the_estimate(scene):
    rec, tris, _ = scene
    sh = ShadowInputs.from_receiver_mesh(rec, tris)
    plan = plan_scene(light(), rec, 0.01, order=5, shadows=True, occluder_triangles=len(tris))
    first = PreviewBake.build(plan, light(), rec, shadows=sh)
    pilot = first.shadow_cache.band_pilot(rec.positions, rec.normals)
    moved = PreviewBake.build(plan, light(0.6), rec, shadows=sh, shadow_cache=first.shadow_cache)
    # nothing stands behind the light, so where its rays end changes no visibility: no re-trace
    assert moved.shadow_cache.changed is not None and moved.shadow_cache.changed.size == 0
    assert moved.shadow_cache.band_pilot(rec.positions, rec.normals) is pilot
    # the light now stands over the plate's far side: a different shadow, a different estimate
    assert moved.shadow_band_error["by_order"][5] != first.shadow_band_error["by_order"][5]
