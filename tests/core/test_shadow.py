"""Shadowed diffuse transfer (core/shadow.py): the estimator against closed
forms (no occluder, a large plane, a coaxial disk for every coefficient,
Lambert's form factor of squares), its convergence rate and the ray-count
rule, self-intersection at several scales, and the geometry cache."""
from __future__ import annotations

import math

import numpy as np
import pytest

from shgrad_addon.core import Cancelled, InvalidInputError, new_job
from shgrad_addon.core.shadow import (ObjectRanges, OcclusionScene, ShadowedTransferCache, rays_for_tolerance,
                                      shadowed_transfer_vectors)
from shgrad_addon.core.transfer import diffuse_transfer_vectors
from oracle.meshes import icosphere

Y00 = 0.5 / math.sqrt(math.pi)


def disk(h, r, n=512, centre=(0.0, 0.0)):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    v = np.c_[centre[0] + r * np.cos(a), centre[1] + r * np.sin(a), np.full(n, h)]
    v = np.r_[[[centre[0], centre[1], h]], v]
    t = np.c_[np.zeros(n, int), 1 + np.arange(n), 1 + (np.arange(n) + 1) % n]
    return v, t.astype(np.int32)


def grid_mesh(n, half, z=0.0):
    u = np.linspace(-half, half, n + 1)
    x, y = np.meshgrid(u, u, indexing="ij")
    v = np.c_[x.ravel(), y.ravel(), np.full(x.size, z)]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    return v, np.r_[np.c_[a, a + n + 1, a + n + 2], np.c_[a, a + n + 2, a + 1]].astype(np.int32)


def coaxial_disk_transfer(order, cos_d):
    """T_l0 = 2 K_l int_0^cos_d t P_l(t) dt for a receiver looking straight at a disk that hides
    directions within the cone cos(theta) > cos_d (normal +z; every m != 0 term vanishes)."""
    x, w = np.polynomial.legendre.leggauss(order + 2)
    t, w = 0.5 * cos_d * (x + 1), 0.5 * cos_d * w
    out = np.zeros(order * order)
    P = [np.ones_like(t), t]
    for l in range(2, order):
        P.append(((2 * l - 1) * t * P[-1] - (l - 1) * P[-2]) / l)
    for l in range(order):
        out[l * l + l] = 2 * math.sqrt((2 * l + 1) / (4 * math.pi)) * np.sum(w * t * P[l])
    return out


def test_with_nothing_in_the_hemisphere_the_transfer_is_exactly_the_unshadowed_one():
    # the only triangle lies where no receiver's hemisphere reaches: normals tilt less than
    # 30 degrees from +z, so a ray reaching z = -5 is over 8 units sideways, past the triangle
    scene = OcclusionScene.from_triangles([[-1, -1, -5.0], [1, -1, -5], [0, 1, -5]], [[0, 1, 2]])
    rng = np.random.default_rng(0)
    tilt = rng.uniform(0, 0.5, 200) * np.exp(2j * np.pi * rng.random(200))
    n = np.c_[tilt.real, tilt.imag, np.ones(200)]
    p = np.c_[rng.uniform(-1, 1, (200, 2)), rng.uniform(0, 1, 200)]
    for order in (1, 3, 6, 16):
        got = shadowed_transfer_vectors(scene, p, n, order, 64)
        np.testing.assert_allclose(got, diffuse_transfer_vectors(n, order), rtol=0, atol=1e-15)


def test_under_a_large_plane_the_transfer_vanishes():
    v = np.array([[-1e4, -1e4, 1.0], [1e4, -1e4, 1], [1e4, 1e4, 1], [-1e4, 1e4, 1]])
    scene = OcclusionScene.from_triangles(v, [[0, 1, 2], [0, 2, 3]])
    rng = np.random.default_rng(1)
    p = np.c_[rng.uniform(-3, 3, (50, 2)), np.zeros(50)]
    n = np.tile([0, 0, 1.0], (50, 1))  # every ray goes up: all hit, but for ~1e-8 of the cosine weight
    T = shadowed_transfer_vectors(scene, p, n, 4, 256)
    assert np.abs(T).max() < 1e-6


def test_under_a_coaxial_disk_every_coefficient_matches_the_closed_form():
    """Visible cosine-weighted fraction under a disk of angular radius theta_d:
    (1/pi) int_{theta > theta_d} cos dw = cos^2 theta_d = 1 - sin^2 theta_d = h^2 / (h^2 + r^2),
    so T_00 = Y_00 (1 - sin^2 theta_d); the higher bands follow from the zonal integral."""
    h_disk, r = 1.0, 0.8
    v, t = disk(h_disk, r)
    scene = OcclusionScene.from_triangles(v, t)
    heights = np.linspace(0.0, 0.7, 8)
    p = np.c_[np.zeros((8, 2)), heights]
    n = np.tile([0, 0, 1.0], (8, 1))
    order, R = 4, 4096
    T = shadowed_transfer_vectors(scene, p, n, order, R, seed=1)
    for k, z in enumerate(heights):
        h = h_disk - z
        cos_d = h / math.hypot(h, r)
        ref = coaxial_disk_transfer(order, cos_d)
        assert abs(ref[0] - Y00 * (1 - r * r / (h * h + r * r))) < 1e-14
        # 4096 stratified rays: C R^-3/4 = 1.3e-3 of Y_00 (RMS); 4x that bounds single draws
        np.testing.assert_allclose(T[k], ref, rtol=0, atol=6e-3 * Y00)


def lambert_blocked_fraction(x, n, quad):
    """Form factor (= blocked cosine-weighted fraction) of a polygon seen from x with normal n."""
    v = quad - x
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    total = 0.0
    for i in range(len(v)):
        a, b = v[i], v[(i + 1) % len(v)]
        g = np.cross(a, b)
        total += math.atan2(np.linalg.norm(g), a @ b) * (n @ g) / np.linalg.norm(g)
    return abs(total) / (2 * math.pi)


def square_scene(rng):
    c = np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(0.6, 1.5)]
    a = rng.uniform(0, np.pi)
    u = np.array([math.cos(a), math.sin(a), 0]) * rng.uniform(0.3, 1.0)
    w = np.cross([0, 0, 1.0], u)
    tilt = rng.uniform(-0.3, 0.3)
    w = w + np.array([0, 0, tilt])
    quad = np.array([c - u - w, c + u - w, c + u + w, c - u + w])
    return quad


def dc_errors(R, seeds, n_scenes=6, per_scene=24):
    """Errors of the visible fraction T_00 / Y_00 against Lambert, receivers under random squares
    and coaxial disks (edges at every angle, occluded fractions from ~0 to ~0.9)."""
    rng = np.random.default_rng(7)
    errs = []
    for s in range(n_scenes):
        quad = square_scene(rng)
        scene = OcclusionScene.from_triangles(quad, [[0, 1, 2], [0, 2, 3]])
        p = np.c_[rng.uniform(-1.2, 1.2, (per_scene, 2)), np.zeros(per_scene)]
        n = np.tile([0, 0, 1.0], (per_scene, 1))
        ref = np.array([1 - lambert_blocked_fraction(x, n[0], quad) for x in p])
        for seed in seeds:
            T = shadowed_transfer_vectors(scene, p, n, 1, R, seed=seed)
            errs.append(T[:, 0] / Y00 - ref)
    return np.concatenate(errs)


def test_the_error_falls_at_the_stratified_rate_and_the_ray_count_rule_holds():
    """RMS error of the visible fraction vs rays: the fitted exponent is below -0.6
    (plain Monte Carlo gives -0.5; stratified sampling of an indicator -0.75), and
    at R = rays_for_tolerance(tol) the RMS error is below tol (the rule's C = 0.6 holds)."""
    Rs = [64, 256, 1024, 4096]
    rms = [float(np.sqrt(np.mean(dc_errors(R, seeds=range(4)) ** 2))) for R in Rs]
    slope = np.polyfit(np.log(Rs), np.log(rms), 1)[0]
    assert slope < -0.6, (slope, rms)
    # C R^-3/4 bounds the RMS at every R (C = 0.6, the constant rays_for_tolerance uses)
    for R, e in zip(Rs, rms):
        assert e <= 0.6 * R ** -0.75, (R, e)
    for tol in (3e-2, 1e-2):
        R = rays_for_tolerance(tol)
        e = float(np.sqrt(np.mean(dc_errors(R, seeds=range(4, 8)) ** 2)))
        assert e <= tol, (tol, R, e)


def test_rays_for_tolerance_states_its_rule():
    assert rays_for_tolerance(1e-2) == 256
    assert rays_for_tolerance(1e-1) == 16
    Rs = [rays_for_tolerance(t) for t in (0.3, 0.1, 0.03, 0.01, 0.003, 0.001)]
    assert Rs == sorted(Rs) and all(R & (R - 1) == 0 for R in Rs)
    for bad in (0, -1, 1.5, float("nan")):
        with pytest.raises(InvalidInputError):
            rays_for_tolerance(bad)


@pytest.mark.parametrize("scale,offset", [(1.0, 0.0), (1e-2, 0.0), (1e4, 0.0), (1.0, 1e4), (1e-2, 1e4)])
def test_receivers_on_the_occluders_never_shadow_themselves_at_any_scale(scale, offset):
    """Floor vertices (normal +z) and convex-sphere vertices (radial normals) see
    their own mesh only below the horizon: any hit would be self-intersection."""
    fv, ft = grid_mesh(16, 2.0)
    sv, st = icosphere(2, 0.5, (0.0, 0.0, 3.0))
    sn = (sv - [0.0, 0.0, 3.0]) / 0.5
    v = np.r_[fv, sv] * scale + offset
    t = np.r_[ft, st + len(fv)]
    scene = OcclusionScene.from_triangles(v, t)
    # floor receivers far from the sphere's shadow see nothing; sphere vertices see only the floor
    far = np.ones(len(fv), bool)
    p_floor, n_floor = fv[far] * scale + offset, np.tile([0, 0, 1.0], (int(far.sum()), 1))
    top = sn[:, 2] > 0.3  # upper sphere vertices: their hemisphere holds no floor
    p_sph, n_sph = sv[top] * scale + offset, sn[top]
    T = shadowed_transfer_vectors(OcclusionScene.from_triangles(sv * scale + offset, st), p_sph, n_sph, 3, 256)
    np.testing.assert_allclose(T, diffuse_transfer_vectors(n_sph, 3), rtol=0, atol=1e-14)  # no ray hit
    Tf = shadowed_transfer_vectors(OcclusionScene.from_triangles(fv * scale + offset, ft), p_floor, n_floor, 3, 256)
    np.testing.assert_allclose(Tf, diffuse_transfer_vectors(n_floor, 3), rtol=0, atol=1e-14)
    # together: the floor's DC under the sphere matches the unit-scale answer to sampling noise
    Tall = shadowed_transfer_vectors(scene, p_floor, n_floor, 1, 256)
    ref = shadowed_transfer_vectors(OcclusionScene.from_triangles(np.r_[fv, sv], t), fv[far], n_floor, 1, 256)
    assert np.abs(Tall - ref).max() < 0.05 * Y00


@pytest.mark.parametrize("scale,offset", [(1e-2, 0.0), (1e4, 0.0), (1.0, 1e4)])
def test_the_disk_closed_form_holds_at_other_scales_and_far_from_the_origin(scale, offset):
    v, t = disk(1.0, 0.8)
    scene = OcclusionScene.from_triangles(v * scale + offset, t)
    heights = np.linspace(0.0, 0.7, 8)
    p = np.c_[np.zeros((8, 2)), heights] * scale + offset
    T = shadowed_transfer_vectors(scene, p, np.tile([0, 0, 1.0], (8, 1)), 1, 1024)
    h = 1.0 - heights
    ref = Y00 * h * h / (h * h + 0.64)
    assert np.abs(T[:, 0] - ref).max() < 1e-2 * Y00


# --------------------------------------------------------------------- cache

def three_objects(c_shift=(0.0, 0.0, 0.0)):
    """Floor (receivers + occluder) and two spheres (receivers + occluders) far apart."""
    fv, ft = grid_mesh(20, 10.0)
    objs, verts, tris, recv_p, recv_n = {}, [fv], [ft], [fv], [np.tile([0, 0, 1.0], (len(fv), 1))]
    objs["floor"] = ObjectRanges((0, len(fv)), (0, len(ft)))
    base_v, base_t, base_r = len(fv), len(ft), len(fv)
    for name, centre in (("B", (-6.0, 0.0, 1.0)), ("C", tuple(np.add((6.0, 0.0, 1.0), c_shift)))):
        sv, st = icosphere(2, 0.8, centre)
        verts.append(sv)
        tris.append(st + base_v)
        recv_p.append(sv)
        recv_n.append((sv - centre) / 0.8)
        objs[name] = ObjectRanges((base_r, base_r + len(sv)), (base_t, base_t + len(st)))
        base_v += len(sv)
        base_t += len(st)
        base_r += len(sv)
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(recv_p), np.concatenate(recv_n), objs


def test_the_cache_never_retraces_unchanged_geometry():
    v, t, p, n, objs = three_objects()
    cache = ShadowedTransferCache(order=3, rays=64)
    first = cache.compute(v, t, p, n, objs)
    assert cache.retraced == len(p) and "full" in cache.message
    again = cache.compute(v.copy(), t.copy(), p.copy(), n.copy(), objs)  # e.g. after a light edit
    assert again is first and cache.retraced == 0 and "cached" in cache.message


def test_editing_one_object_retraces_only_it_and_what_its_rays_reach_and_equals_a_full_retrace():
    v, t, p, n, objs = three_objects()
    cache = ShadowedTransferCache(order=3, rays=64, seed=5)
    cache.compute(v, t, p, n, objs)
    v2, t2, p2, n2, objs2 = three_objects(c_shift=(0.0, 1.5, 0.0))  # move sphere C (bounds unchanged)
    inc = cache.compute(v2, t2, p2, n2, objs2)
    c0, c1 = objs2["C"].receivers
    assert len(p) // 10 < cache.retraced < len(p) - (objs2["B"].receivers[1] - objs2["B"].receivers[0])
    assert "changed" in cache.message
    full = ShadowedTransferCache(order=3, rays=64, seed=5).compute(v2, t2, p2, n2, objs2)
    assert inc.tobytes() == full.tobytes()
    # sphere B's receivers were not re-traced (C is outside every one of their rays)
    b0, b1 = objs2["B"].receivers
    fresh_b = cache.vectors[b0:b1]
    assert fresh_b.tobytes() == full[b0:b1].tobytes()


def test_without_a_per_object_layout_the_cache_retraces_everything_and_says_so():
    v, t, p, n, _ = three_objects()
    cache = ShadowedTransferCache(order=2, rays=32)
    cache.compute(v, t, p, n)
    v2, t2, p2, n2, _ = three_objects(c_shift=(0.0, 1.0, 0.0))
    cache.compute(v2, t2, p2, n2)
    assert cache.retraced == len(p2) and "no per-object layout" in cache.message


def test_a_cancelled_compute_leaves_the_previous_vectors_and_state():
    v, t, p, n, objs = three_objects()
    cache = ShadowedTransferCache(order=3, rays=64)
    before = cache.compute(v, t, p, n, objs)
    key, message = cache.traced_for, cache.message
    job = new_job()
    job.cancel()
    v2, t2, p2, n2, objs2 = three_objects(c_shift=(0.0, 1.0, 0.0))
    with pytest.raises(Cancelled):
        cache.compute(v2, t2, p2, n2, objs2, job=job)
    assert cache.vectors is before and cache.traced_for == key and cache.message == message
    # and the unchanged geometry is still served from the cache
    assert cache.compute(v, t, p, n, objs) is before


def test_bad_geometry_reaches_the_caller_as_a_clear_error():
    v, t, p, n, objs = three_objects()
    cache = ShadowedTransferCache(order=2, rays=16)
    bad = v.copy()
    bad[5, 1] = np.nan
    with pytest.raises(InvalidInputError, match=r"vertices\[5\]"):
        cache.compute(bad, t, p, n, objs)
    with pytest.raises(InvalidInputError, match="outside"):
        cache.compute(v, t, p, n, {"floor": ObjectRanges((0, len(p) + 1), (0, 1))})
    assert cache.vectors is None
