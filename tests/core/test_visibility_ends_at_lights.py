"""Visibility that ends at the lights (core/light_surfaces.py, native shg_shadowed_transfer's
`lights`): against a plane-geometry quadrature of the visibility Cycles' shadow rays see
(a ray is unoccluded when it meets the light before any occluder), for a panel under a
ceiling, a flush-mounted panel and a panel seen from behind; a bulb inside a closed shade;
the widened surfaces that keep band-limited light; and exactness under random light edits
through the cache (the same rays as a fresh bake's, bit for bit)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from oracle.meshes import icosphere, sheet
from oracle.plane_visibility import (CEILING, FLOOR_POINTS, ORDER, RAYS, TOL, UP, ceiling_blocks, ceiling_mesh,
                                     hits_square, panel, quadrature_transfer)
from shgrad_addon.core import InvalidInputError, InvalidTypeError, LightSet, Receivers, plan_scene
from shgrad_addon.core.bake import PreviewBake, ShadowInputs
from shgrad_addon.core.light_surfaces import LightSurfaces
from shgrad_addon.core.lights import Spheres
from shgrad_addon.core.shadow import LightEnds, OcclusionScene, ShadowedTransferCache, shadowed_transfer_vectors
from shgrad_addon.core.transfer import diffuse_transfer_vectors

def ends_of(lights, *args):
    return LightEnds.of(LightSurfaces.of(lights, *args))


@pytest.mark.parametrize("z", [1.9, CEILING], ids=["panel-under-the-ceiling", "flush-mounted"])
def test_a_ceiling_behind_a_panel_no_longer_shadows_it(z):
    """Cycles' visibility: a ray toward the panel is unoccluded (the ceiling lies behind it,
    or exactly in its plane when flush-mounted); a ray toward the bare ceiling is occluded."""
    cv, ct = ceiling_mesh()
    scene = OcclusionScene.from_triangles(cv, ct)
    ends = ends_of(panel(z))
    got = shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, ORDER, RAYS, ends=ends)
    for x, T in zip(FLOOR_POINTS, got):
        want = quadrature_transfer(x, lambda x, w: hits_square(x, w, z, 0.3) | ~ceiling_blocks(x, w))
        np.testing.assert_allclose(T, want, atol=TOL)
    # visibility to infinity, as before, loses the panel: the test can tell the two apart
    old = shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, ORDER, RAYS)
    assert np.abs(old - got).max() > 5 * TOL


def test_a_panel_seen_from_behind_ends_nothing():
    """A one-sided panel facing the ceiling: rays from the floor meet its back, which emits
    nothing and (a light, not geometry) occludes nothing: the same bits as no light at all."""
    cv, ct = ceiling_mesh()
    scene = OcclusionScene.from_triangles(cv, ct)
    got = shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, ORDER, 1024, ends=ends_of(panel(1.9, facing_down=False)))
    assert np.array_equal(got, shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, ORDER, 1024))
    # two-sided, the same panel ends the floor's rays again
    both = shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, ORDER, 1024,
                                     ends=ends_of(panel(1.9, facing_down=False, two_sided=True)))
    front = shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, ORDER, 1024, ends=ends_of(panel(1.9)))
    np.testing.assert_allclose(both, front, atol=1e-15)


def test_a_bulb_in_a_closed_shade_stays_hidden_and_one_inside_an_open_one_lights():
    """A sphere light inside a closed spherical shade: the shade is between the floor and the bulb, so it
    still occludes (the same bits as without the light's surface). With the shade's bottom
    open, rays into the shade end at the bulb."""
    v, t = icosphere(2, 0.3, (0.0, 0.0, 1.0))
    bulb = LightSet.empty().with_spheres(Spheres.of([[0.0, 0.0, 1.0]], [0.1], [[10.0, 10.0, 10.0]], soft=False))
    shade = OcclusionScene.from_triangles(v, t.astype(np.int32))
    ends = ends_of(bulb)
    got = shadowed_transfer_vectors(shade, FLOOR_POINTS, UP, ORDER, 1024, ends=ends)
    assert np.array_equal(got, shadowed_transfer_vectors(shade, FLOOR_POINTS, UP, ORDER, 1024))
    below = v[t].mean(axis=1)[:, 2] < 0.85            # cut the shade's bottom cap away
    open_shade = OcclusionScene.from_triangles(v, t[~below].astype(np.int32))
    x = FLOOR_POINTS[:1]
    lit = shadowed_transfer_vectors(open_shade, x, UP[:1], ORDER, RAYS, ends=ends)
    dark = shadowed_transfer_vectors(open_shade, x, UP[:1], ORDER, RAYS)
    # straight up from (0, 0, 0) the bulb fills a cone of half-angle asin(0.1) (the icosphere
    # circumscribes it): at least that cone's cosine-weighted share of Y00 comes back
    assert lit[0, 0] - dark[0, 0] >= 0.9 * 0.1 ** 2 * 0.5 / math.sqrt(math.pi)


def test_a_mounted_panel_keeps_its_ceiling_out_of_its_way_but_not_a_plate_in_front():
    """The ceiling 0.1 behind the panel is its mounting: the slab round the panel's plane
    (over all the receivers) makes every floor ray toward the ceiling visible, so the floor
    sees the exact unshadowed transfer. A plate hung 0.3 under the ceiling, in front of
    the plane, still shadows; and a panel 1.0 under the ceiling (more than MOUNT_REACH x its
    bounding radius away) gets no slab."""
    cv, ct = ceiling_mesh()
    scene = OcclusionScene.from_triangles(cv, ct)
    lo, hi = np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, CEILING])
    s = LightSurfaces.of(panel(1.9), lo, hi, scene)
    assert s.slabs == 1
    got = shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, 9, 1024, ends=LightEnds.of(s))
    np.testing.assert_allclose(got, diffuse_transfer_vectors(UP, 9), atol=1e-13)
    # the slab: the panel's plane over the receivers' bounds (half their diagonal + the panel's
    # bounding radius about the bounds' centre), 1.5 x the gap deep, rounded up to R / 64
    near = s.mount_vertices[:4]
    R = math.hypot(0.3, 0.3)
    half = 0.5 * np.linalg.norm(hi - lo) + R
    np.testing.assert_allclose(near[:, 2], 1.9, rtol=1e-7)     # (the plane rounded to float32)
    np.testing.assert_allclose(np.abs(near[:, :2]), half, rtol=1e-7)    # (its axes are x and y here)
    depth = s.back_vertices[0, 2] - near[0, 2]
    assert 1.5 * 0.1 + 1e-3 * R <= depth <= 1.5 * 0.1 + 1e-3 * R + R / 32
    # slid along the ceiling, the panel keeps the same slab, bit for bit
    moved = LightSurfaces.of(LightSet.from_polygons(panel(1.9).vertices + [0.2, -0.1, 0.0], [4], [[5.0] * 3]),
                             lo, hi, scene)
    assert np.array_equal(moved.mount_vertices, s.mount_vertices) and np.array_equal(moved.back_vertices,
                                                                                    s.back_vertices)
    # a plate in front of the plane shadows the floor under it as it did
    pv, pt, _ = sheet(1.7, -0.5, 0.5, -0.5, 0.5, 2, False)
    both = OcclusionScene.from_triangles(np.r_[cv, pv], np.r_[ct, pt + len(cv)].astype(np.int32))
    s2 = LightSurfaces.of(panel(1.9), lo, hi, both)
    x = FLOOR_POINTS[:1]
    with_plate = shadowed_transfer_vectors(both, x, UP[:1], ORDER, RAYS, ends=LightEnds.of(s2))
    want = quadrature_transfer(x[0], lambda x, w: ~hits_square(x, w, 1.7, 0.5))
    np.testing.assert_allclose(with_plate[0], want, atol=TOL)
    assert not LightSurfaces.of(panel(1.0), lo, hi, scene).slabs


def test_a_recessed_panel_is_seen_through_its_hole_only_and_a_panel_on_the_floor_gives_finite_rows():
    """Recessed: the ceiling has a 0.6 m hole and the panel sits 5 cm above it, in the hole: a
    floor ray reaches it only through the hole (the quadrature's visibility). Touching: a panel
    lying on the floor, facing up, over receivers in its own plane: finite rows, never NaN."""
    v, t, _ = sheet(CEILING, -1.0, 1.0, -1.0, 1.0, 10, False)
    c = v[t].mean(axis=1)
    keep = ~((np.abs(c[:, 0]) < 0.3) & (np.abs(c[:, 1]) < 0.3))     # the hole: 0.6 x 0.6
    scene = OcclusionScene.from_triangles(v, t[keep].astype(np.int32))
    ends = ends_of(panel(CEILING + 0.05, half=0.3))
    got = shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, ORDER, RAYS, ends=ends)

    def visible(x, w):
        t_c = (CEILING - x[2]) / w[:, 2]
        p = x[None, :2] + t_c[:, None] * w[:, :2]
        in_hole = (np.abs(p[:, 0]) < 0.3) & (np.abs(p[:, 1]) < 0.3)
        return (in_hole & hits_square(x, w, CEILING + 0.05, 0.3)) | ~ceiling_blocks(x, w)

    for x, T in zip(FLOOR_POINTS, got):
        np.testing.assert_allclose(T, quadrature_transfer(x, visible), atol=TOL)
    fv, ft, fn = sheet(0.0, -1, 1, -1, 1, 6, True)
    floor = OcclusionScene.from_triangles(fv, ft.astype(np.int32))
    lying = ends_of(panel(0.0, half=0.5, facing_down=False))
    rows = shadowed_transfer_vectors(floor, fv, fn, ORDER, 256, ends=lying)
    assert np.isfinite(rows).all()
    np.testing.assert_allclose(rows, diffuse_transfer_vectors(fn, ORDER), atol=1e-12)   # nothing occludes


def _room():
    fv, ft, fn = sheet(0.0, -1, 1, -1, 1, 12, True)
    cv, ct, cn = sheet(CEILING, -1, 1, -1, 1, 12, False)
    pv, pt, pn = sheet(0.8, -0.3, 0.2, -0.3, 0.2, 2, True)    # a table top
    V = np.r_[fv, cv, pv]
    T = np.r_[ft, ct + len(fv), pt + len(fv) + len(cv)].astype(np.int32)
    N = np.r_[fn, cn, pn]
    return V, T, N


def _random_lights(rng, n_poly, n_sph):
    P = []
    for _ in range(n_poly):
        x, y = rng.uniform(-0.8, 0.8, 2)
        z = rng.choice([1.9, CEILING, 1.2])
        h = rng.uniform(0.05, 0.3)
        P.append(np.array([[x - h, y - h, z], [x - h, y + h, z], [x + h, y + h, z], [x + h, y - h, z]]))
    # a third of them emitting faces of meshes (they hide the others: the cache's through rows)
    ls = LightSet.from_polygons(np.concatenate(P) if P else np.zeros((0, 3)), [4] * n_poly,
                                np.full((n_poly, 3), 3.0), two_sided=rng.random(n_poly) < 0.3,
                                occludes=rng.random(n_poly) < 0.35)
    if n_sph:
        ls = ls.with_spheres(Spheres.of(np.c_[rng.uniform(-0.8, 0.8, (n_sph, 2)), rng.uniform(0.3, 1.8, n_sph)],
                                        rng.uniform(0.02, 0.2, n_sph), np.full((n_sph, 3), 2.0)))
    return ls


def _edit(rng, ls):
    """One random edit: move, add or delete a polygon or a sphere."""
    P, S = len(ls), len(ls.spheres)
    kind = rng.integers(6)
    if kind == 0 and P:                       # move a polygon
        i = int(rng.integers(P))
        v = ls.vertices.copy()
        v[4 * i:4 * i + 4] += rng.normal(0, 0.2, 3) * [1, 1, 0.2]
        return LightSet.from_polygons(v, ls.counts, ls.radiance, ls.two_sided, spheres=ls.spheres,
                                      occludes=ls.occludes)
    if kind == 1:                             # add a polygon
        return LightSet.concatenate(ls, _random_lights(rng, 1, 0)).with_spheres(ls.spheres)
    if kind == 2 and P > 1:                   # delete a polygon
        i = int(rng.integers(P))
        return ls.subset(np.r_[0:i, i + 1:P]).with_spheres(ls.spheres)
    if kind == 3 and S:                       # move a sphere
        c = ls.spheres.centres.copy()
        c[int(rng.integers(S))] += rng.normal(0, 0.2, 3)
        return ls.with_spheres(Spheres.of(c, ls.spheres.radii, ls.spheres.radiance, ls.spheres.soft))
    if kind == 4:                             # add a sphere
        return ls.with_spheres(Spheres.concatenate(ls.spheres, _random_lights(rng, 0, 1).spheres))
    if S > 1:                                 # delete a sphere
        j = int(rng.integers(S))
        return ls.with_spheres(ls.spheres.take(np.r_[0:j, j + 1:S]))
    return ls.scaled(1.5)                     # a recolour: nothing moves


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_after_random_light_edits_the_cache_equals_a_fresh_trace(seed):
    """40 moves, adds and deletes of polygons (lamps' and emitting faces') and spheres: each
    step re-traces only the receivers whose rays can meet a changed surface, and the vectors
    and through-emitter rows equal a fresh cache's full trace of the final lights bit for bit
    (the same rays, the same surfaces)."""
    rng = np.random.default_rng(seed)
    V, T, N = _room()
    ls = _random_lights(rng, 3, 2)
    cache = ShadowedTransferCache(5, 64, seed=seed)
    cache.compute(V, T, V, N, lights=ls)
    partial = 0
    for step in range(40):
        ls = _edit(rng, ls)
        got = cache.relight(ls)
        partial += 0 < cache.retraced < len(V)
    new = ShadowedTransferCache(5, 64, seed=seed)
    fresh = new.compute(V, T, V, N, lights=ls)
    assert np.array_equal(got, fresh)
    assert (cache.through is None) == (new.through is None)
    if new.through is not None:
        assert np.array_equal(cache.through, new.through) and np.any(new.through != 0)
    assert partial >= 5, "the edits should re-trace only part of the receivers"


def test_a_recolour_traces_nothing_and_bad_lights_are_refused():
    V, T, N = _room()
    ls = _random_lights(np.random.default_rng(7), 2, 1)
    cache = ShadowedTransferCache(3, 32)
    first = cache.compute(V, T, V, N, lights=ls)
    again = cache.relight(ls.scaled(3.0))
    assert again is first and cache.retraced == 0 and cache.changed.size == 0
    with pytest.raises(InvalidTypeError, match="lights must be a LightSet"):
        cache.compute(V, T, V, N, lights="panel")
    with pytest.raises(InvalidTypeError, match="ends must be a LightEnds"):
        shadowed_transfer_vectors(OcclusionScene.from_triangles(V, T), V[:2], N[:2], 3, 16, ends=ls)


def _ceiling_room():
    """Floor [-1, 1]^2 at z = 0 (normal up) and a ceiling at z = 2 (normal down): both
    receivers and occluders, listed as two objects."""
    fv, ft, fn = sheet(0.0, -1, 1, -1, 1, 16, True)
    cv, ct, cn = sheet(CEILING, -1, 1, -1, 1, 16, False)
    rec = Receivers.from_arrays(np.r_[fv, cv], np.r_[fn, cn], 0.8)
    return rec, np.r_[ft, ct + len(fv)], [("Floor", 0, len(fv)), ("Ceiling", len(fv), len(cv))]


def test_a_bake_under_a_ceiling_panel_gives_the_floor_its_unshadowed_light():
    """Through PreviewBake: the ceiling casts shadows and stands 0.1 behind the panel, and
    nothing else occludes the floor, so every floor receiver gets the exact unshadowed rows
    (the control variate's answer when no ray is occluded); the same with the ceiling's
    shadows switched off (casts_shadow), which now changes nothing there."""
    rec, tris, objs = _ceiling_room()
    ls = panel(1.9)
    on = ShadowInputs.from_receiver_mesh(rec, tris, objs)
    off = ShadowInputs.from_receiver_mesh(rec, tris, objs, casts_shadow=[True, False])
    assert len(off.triangles) == len(tris) // 2
    assert off.objects["Ceiling"].triangles[0] == off.objects["Ceiling"].triangles[1]   # kept, empty
    plan = plan_scene(ls, rec, 0.02, shadows=True, occluder_triangles=len(tris))
    plain = PreviewBake.build(plan, ls, rec).radiance()
    floor = slice(0, objs[0][2])
    for shadows in (on, off):
        got = PreviewBake.build(plan, ls, rec, shadows=shadows).radiance()
        np.testing.assert_allclose(got[floor], plain[floor], rtol=1e-9, atol=1e-12)


def test_casts_shadow_must_match_the_objects():
    rec, tris, objs = _ceiling_room()
    with pytest.raises(InvalidInputError, match="casts_shadow has 1 entries for 2 receiver objects"):
        ShadowInputs.from_receiver_mesh(rec, tris, objs, casts_shadow=[True])


def test_an_update_traces_again_exactly_the_receivers_whose_rays_meet_a_box():
    """update_shadowed_transfer finds the rays that may meet a box in the rays' own sample space
    (the band of elevations the box's bounding cone spans) before the box test: the receivers
    it traces again are exactly those shg_transfer_rays_meet_boxes finds (no ray lost to the
    pruning), for random boxes near, around and far from random receivers; with nothing
    changed, the rows keep their bits."""
    from shgrad_addon.core import _native
    from shgrad_addon.core.shadow import ray_code_bytes, update_shadowed_transfer

    rng = np.random.default_rng(5)
    V, T, N = _room()
    scene = OcclusionScene.from_triangles(V, T)
    p, n = np.ascontiguousarray(V[::3]), np.ascontiguousarray(N[::3])
    rays = 128
    codes = np.empty((len(p), ray_code_bytes(rays)), np.uint8)
    rows = shadowed_transfer_vectors(scene, p, n, 4, rays, seed=3, codes=codes)
    for _ in range(12):
        c = rng.uniform([-1, -1, 0], [1, 1, 2])
        h = rng.uniform(0.01, 0.6, 3) * (rng.random(3) < 0.8) + 1e-3
        boxes = np.r_[c - h, c + h][None, :]
        want = np.zeros(len(p), np.uint8)
        _native.call("transfer_rays_meet_boxes", p, n, rays, 3, boxes, want)
        got_rows, got_codes = rows.copy(), codes.copy()
        state = update_shadowed_transfer(scene, p, n, 4, rays, 3, boxes, got_rows, got_codes)
        np.testing.assert_array_equal(state >= 1, want.astype(bool))
        assert not np.any(state == 2) and np.array_equal(got_rows, rows) and np.array_equal(got_codes, codes)


def test_a_settle_of_a_few_rows_shades_as_a_fresh_bake():
    """A small free panel moved during a drag (retrace=False) changes the rows of the receivers
    some of whose rays met it or meet it now (a few: the settle patches those rows and the
    stiff corrections at them alone, under a low panel whose cells are stiff, with a world
    too); the settled bake then shades as a fresh bake of the moved lights with the same plan,
    to rounding."""
    rec, tris, objs = _ceiling_room()
    low = panel(0.25, half=0.35, x=-0.3)
    world = np.zeros((4, 3))
    world[0] = 0.3
    lights = LightSet.concatenate(panel(1.2, half=0.05, x=0.4), low).with_environment(world)
    plan = plan_scene(lights, rec, 0.02, shadows=True, occluder_triangles=len(tris))
    sh = ShadowInputs.from_receiver_mesh(rec, tris, objs)
    bake = PreviewBake.build(plan, lights, rec, shadows=sh)
    assert bake.corrections.entries, "the low panel should have stiff cells"
    bake.radiance()
    moved = LightSet.concatenate(panel(1.2, half=0.05, x=-0.2), low).with_environment(world)
    bake.update(moved, retrace=False)
    assert bake.visibility_stale
    changed = bake.settle_visibility()
    assert 0 < changed < len(rec) // 4, changed
    fresh = PreviewBake.build(plan, moved, rec, shadows=sh)
    np.testing.assert_array_equal(bake.shadow_cache.vectors, fresh.shadow_cache.vectors)
    want = fresh.radiance()
    np.testing.assert_allclose(bake.radiance(), want, rtol=0, atol=1e-11 * np.abs(want).max())


def test_a_bulb_under_the_ceiling_keeps_its_light_and_a_closed_shade_still_hides_it():
    """A 5 cm bulb 10 cm under the ceiling: rays from the floor seldom meet the bulb itself, and
    the ceiling just behind it would take its band-limited light away; its mounting slab (the
    plane through the bulb, parallel to the ceiling) keeps every floor ray toward the ceiling
    visible, so the floor sees the unshadowed transfer. A bulb inside a closed shade with a
    ceiling above gets no slab (something surrounds it): the shade shadows as before, bit for
    bit."""
    cv, ct = ceiling_mesh()
    scene = OcclusionScene.from_triangles(cv, ct)
    lo, hi = np.array([-1.0, -1.0, 0.0]), np.array([1.0, 1.0, CEILING])
    bulb = LightSet.empty().with_spheres(Spheres.of([[0.1, -0.2, CEILING - 0.1]], [0.05], [[10.0] * 3]))
    s = LightSurfaces.of(bulb, lo, hi, scene)
    assert s.slabs == 1
    # through the bulb, level to the tracer's float32 hit distances (3e-6 over the 3 m face)
    np.testing.assert_allclose(s.mount_vertices[:4, 2], CEILING - 0.1, atol=1e-5)
    got = shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, 9, 1024, ends=LightEnds.of(s))
    np.testing.assert_allclose(got, diffuse_transfer_vectors(UP, 9), atol=1e-13)
    without = shadowed_transfer_vectors(scene, FLOOR_POINTS, UP, 9, 1024, ends=LightEnds.of(LightSurfaces.of(bulb)))
    assert np.abs(without - got).max() > 0.1                  # (without the slab the ceiling occludes)
    # in a closed shade of radius 0.3 under the ceiling
    v, t = icosphere(2, 0.3, (0.0, 0.0, 1.0))
    shade_bulb = LightSet.empty().with_spheres(Spheres.of([[0.0, 0.0, 1.0]], [0.1], [[10.0] * 3], soft=False))
    both = OcclusionScene.from_triangles(np.r_[cv, v], np.r_[ct, t + len(cv)].astype(np.int32))
    enclosed = LightSurfaces.of(shade_bulb, lo, hi, both)
    assert enclosed.slabs == 0                   # the shade surrounds it: it is no mounting
    shaded = shadowed_transfer_vectors(both, FLOOR_POINTS, UP, ORDER, 1024, ends=LightEnds.of(enclosed))
    assert np.array_equal(shaded, shadowed_transfer_vectors(both, FLOOR_POINTS, UP, ORDER, 1024))
