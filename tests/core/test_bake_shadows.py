"""PreviewBake with shadowed transfer (build(..., shadows=ShadowInputs)): the
unshadowed path untouched, shading and stiff corrections with the traced rows,
light edits that never trace, geometry edits through the same cache, cancel
during the trace, and what the plan says about shadows."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from shgrad_addon.core import Cancelled, LightSet, Receivers, new_job, plan_scene, sh_eval
from shgrad_addon.core import _native
from shgrad_addon.core.bake import PreviewBake, ShadowInputs, shadowed_transfer
from shgrad_addon.core.shadow import ShadowedTransferCache, rays_for_tolerance
from shgrad_addon.core.transfer import diffuse_transfer_vectors

# what re-tracing the transfer costs ("occluded" rays are also the light-dependent
# behind-the-light check of a bake, which a light edit never runs; counted apart)
TRACER_CALLS = {"shadowed_transfer", "scene_create", "transfer_rays_meet_boxes"}


def grid(n, half, z=0.0, centre=(0.0, 0.0)):
    u = np.linspace(-half, half, n + 1)
    x, y = np.meshgrid(u + centre[0], u + centre[1], indexing="ij")
    v = np.c_[x.ravel(), y.ravel(), np.full(x.size, z)]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    return v, np.r_[np.c_[a, a + n + 1, a + n + 2], np.c_[a, a + n + 2, a + 1]]


def scene(plate_z=0.5, plate_shift=0.0):
    """A 2 x 2 floor (z = 0) and a 0.6 x 0.6 plate (two faces, both receivers) under two lights;
    one light 0.35 over the floor so that some cells are stiff."""
    fv, ft = grid(24, 1.0)
    pv, pt = grid(4, 0.3, plate_z, centre=(plate_shift, 0.0))
    top_n, bot_n = np.tile([0, 0, 1.0], (len(pv), 1)), np.tile([0, 0, -1.0], (len(pv), 1))
    pos = np.r_[fv, pv, pv]
    nrm = np.r_[np.tile([0, 0, 1.0], (len(fv), 1)), top_n, bot_n]
    tris = np.r_[ft, pt + len(fv), pt[:, ::-1] + len(fv) + len(pv)]
    rec = Receivers.from_arrays(pos, nrm, 0.8)
    objects = [("Floor", 0, len(fv)), ("Plate", len(fv), 2 * len(pv))]
    return rec, tris, objects


def lights(shift=0.0, strength=4.0):
    sq = np.array([[-0.3, -0.3, 1.4], [-0.3, 0.3, 1.4], [0.3, 0.3, 1.4], [0.3, -0.3, 1.4]])   # CW from above: faces down
    near = np.array([[0.6, -0.7, 0.35], [0.6, -0.5, 0.35], [0.8, -0.5, 0.35], [0.8, -0.7, 0.35]])
    v = np.r_[sq + [shift, 0, 0], near]
    return LightSet.from_polygons(v, [4, 4], [[strength, strength, strength], [2.0, 1.5, 1.0]], two_sided=False)


@pytest.fixture
def tracer_calls(monkeypatch):
    """Counts native tracer calls (BVH build, rays, transfer) made through the core gateway."""
    count = {"n": 0}
    real = _native.call

    def counting(name, *a, **kw):
        if name in TRACER_CALLS:
            count["n"] += 1
        return real(name, *a, **kw)

    monkeypatch.setattr(_native, "call", counting)
    return count


def shadowed_bake(tol=0.02, **kw):
    rec, tris, objs = scene(**kw)
    ls = lights()
    plan = plan_scene(ls, rec, tol, shadows=True, occluder_triangles=len(tris), verify_samples=64)
    sh = ShadowInputs.from_receiver_mesh(rec, tris, objs)
    return PreviewBake.build(plan, ls, rec, shadows=sh), plan, rec, tris, objs, ls


def test_without_shadows_the_bake_is_bitwise_what_it_was():
    rec, tris, objs = scene()
    ls = lights()
    plan = plan_scene(ls, rec, 0.02, verify_samples=64)
    a = PreviewBake.build(plan, ls, rec).radiance()
    b = PreviewBake.build(plan, ls, rec, shadows=None).radiance()
    assert np.array_equal(a, b)
    assert not PreviewBake.build(plan, ls, rec).shadowed
    # and the plan without shadows says nothing about them and costs nothing more
    assert plan.shadow_rays == 0 and plan.shadow_seconds == 0 and not any("shadows" in n for n in plan.notes)


def test_occluders_that_hide_nothing_give_the_unshadowed_radiance():
    rec, tris, objs = scene()
    ls = lights()
    plan = plan_scene(ls, rec, 0.02, verify_samples=64, shadows=True)
    far = ShadowInputs(np.array([[0, 1, 2]]), np.array([[0, 0, -50.0], [1, 0, -50], [0, 1, -50]]))
    b = PreviewBake.build(plan, ls, rec, shadows=far)
    assert b.shadowed
    ref = PreviewBake.build(plan, ls, rec).radiance()
    # the control variate returns the exact unshadowed vector for a receiver none of whose rays hit
    np.testing.assert_allclose(b.radiance(), ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())


def test_shadowed_shading_and_stiff_corrections_use_the_traced_rows():
    bake, plan, rec, tris, objs, ls = shadowed_bake()
    assert plan.stiff_receivers > 0, "the scene must exercise the stiff corrections"
    T = bake.shadows.transfer
    # exact PRT with the same transfer rows: albedo * T . L_exact at every vertex
    exact = np.einsum("ki,kic->kc", T, sh_eval(rec.positions, ls, plan.order, gradients=False)) * rec.albedo
    got = bake.radiance()
    lum = lambda a: a @ [0.2126, 0.7152, 0.0722]
    rms = np.sqrt(np.mean((lum(got) - lum(exact)) ** 2)) / np.sqrt(np.mean(lum(exact) ** 2))
    assert rms <= plan.tolerance, rms      # the grid's promise (tolerance / 2 on its samples) with margin
    # the stiff vertices (corrected with the shadowed rows) meet the tolerance on their own
    verts = bake.corrections.rows()
    rms_stiff = np.sqrt(np.mean((lum(got[verts]) - lum(exact[verts])) ** 2)) / np.sqrt(np.mean(lum(exact[verts]) ** 2))
    assert rms_stiff <= plan.tolerance, rms_stiff
    unshadowed = diffuse_transfer_vectors(rec.normals[verts], plan.order)
    assert not np.allclose(T[verts], unshadowed), "stiff vertices should be partly shadowed here"
    # under the plate the floor is darker than the unshadowed preview
    plain = PreviewBake.build(plan, ls, rec).radiance()
    under = (np.abs(rec.positions[:, 0]) < 0.2) & (np.abs(rec.positions[:, 1]) < 0.2) & (rec.positions[:, 2] == 0)
    assert lum(got[under]).mean() < 0.5 * lum(plain[under]).mean()


def test_light_edits_with_shadows_match_a_fresh_bake_and_trace_only_for_moves(tracer_calls):
    """Visibility ends at the lights (core/light_surfaces.py): a moved light re-traces the
    receivers its old and new surfaces can reach; a dimmed one traces nothing. Either way the
    result is a fresh bake's, whose new cache traces every receiver."""
    bake, plan, rec, tris, objs, ls = shadowed_bake()
    sh = ShadowInputs.from_receiver_mesh(rec, tris, objs)
    assert tracer_calls["n"] > 0, "the counter must see the bake's own trace"
    for edit, moved in ((lights(shift=0.25), True), (lights(shift=0.25, strength=7.0), False), (lights(), True)):
        before = tracer_calls["n"]
        bake.update(edit)
        got = bake.radiance()
        assert (tracer_calls["n"] > before) == moved, bake.shadow_cache.message
        fresh = PreviewBake.build(plan, edit, rec, shadows=sh)
        np.testing.assert_array_equal(bake.shadows.transfer, fresh.shadows.transfer)
        np.testing.assert_allclose(got, fresh.radiance(), rtol=1e-9, atol=1e-9 * np.abs(got).max())
    before = tracer_calls["n"]
    bake.rebuild()
    assert tracer_calls["n"] == before


def test_a_geometry_edit_through_the_same_cache_retraces_only_what_it_must():
    bake, plan, rec, tris, objs, ls = shadowed_bake()
    cache = bake.shadow_cache
    rec2, tris2, objs2 = scene(plate_shift=0.15)          # the plate moves; the floor does not
    plan2 = plan_scene(ls, rec2, 0.02, shadows=True, order=plan.order, verify_samples=64)
    sh2 = ShadowInputs.from_receiver_mesh(rec2, tris2, objs2)
    b2 = PreviewBake.build(plan2, ls, rec2, shadows=sh2, shadow_cache=cache)
    assert b2.shadow_cache is cache
    assert 0 < cache.retraced < len(rec2), cache.message
    full = PreviewBake.build(plan2, ls, rec2, shadows=sh2)   # a fresh cache: everything traced
    assert np.array_equal(b2.shadows.transfer, full.shadows.transfer)
    assert np.array_equal(b2.radiance(), full.radiance())


def test_a_cancel_during_the_trace_keeps_the_previous_bake():
    bake, plan, rec, tris, objs, ls = shadowed_bake()
    before = bake.radiance().copy()
    cache = bake.shadow_cache
    state = (cache.vectors, cache.message, cache.traced_for)
    # new geometry with many receivers, so the trace is long enough to be caught in the middle
    fv, ft = grid(260, 1.0)
    rec2 = Receivers.from_arrays(np.r_[fv, rec.positions], np.r_[np.tile([0, 0, 1.0], (len(fv), 1)), rec.normals])
    tris2 = np.r_[ft, tris + len(fv)]
    plan2 = plan_scene(ls, rec2, 0.02, shadows=True, order=plan.order, verify_samples=0)
    sh2 = ShadowInputs.from_receiver_mesh(rec2, tris2, [("Big", 0, len(fv)), ("Rest", len(fv), len(rec))])
    job = new_job()
    seen = {}

    def cancel_mid_trace():
        t_end = time.time() + 30
        while time.time() < t_end:
            if int(job.total) == len(rec2) and 0 < int(job.progress) < int(job.total):
                seen["progress"] = int(job.progress)
                job.cancel()
                return
            time.sleep(0.0005)

    watcher = threading.Thread(target=cancel_mid_trace)
    watcher.start()
    with pytest.raises(Cancelled):
        shadowed_transfer(plan2, rec2, sh2, cache, job=job)
    watcher.join()
    assert "progress" in seen, "the trace ended before it could be cancelled"
    assert (cache.vectors, cache.message, cache.traced_for) == state
    assert np.array_equal(bake.radiance(), before)
    # the cache still works for the old geometry: nothing re-traced
    again = PreviewBake.build(plan, ls, rec, shadows=ShadowInputs.from_receiver_mesh(rec, tris, objs),
                              shadow_cache=cache)
    assert cache.retraced == 0 and np.array_equal(again.radiance(), before)


def test_the_plan_states_rays_memory_and_time_for_shadows():
    rec, tris, objs = scene()
    ls = lights()
    plain = plan_scene(ls, rec, 0.01, verify_samples=0)
    sh = plan_scene(ls, rec, 0.01, verify_samples=0, shadows=True, occluder_triangles=len(tris))
    assert sh.shadow_rays == rays_for_tolerance(0.01) == 256
    from shgrad_addon.core.planner import BVH_BYTES_PER_TRIANGLE
    extra = 2 * len(rec) * sh.order ** 2 * 8 + len(tris) * BVH_BYTES_PER_TRIANGLE
    assert sh.memory_bytes - plain.memory_bytes == extra
    note = [n for n in sh.notes if n.startswith("shadows:")]
    assert note and "256 rays" in note[0] and "estimated trace" in note[0] and sh.shadow_seconds > 0
    none = plan_scene(ls, rec, 0.01, verify_samples=0, shadows=True, occluder_triangles=0)
    assert none.shadow_rays == 0 and any("no occluder" in n for n in none.notes)


def test_receiver_mesh_objects_give_the_cache_its_ranges():
    rec, tris, objs = scene()
    sh = ShadowInputs.from_receiver_mesh(rec, tris, objs)
    assert list(sh.objects) == ["Floor", "Plate"]
    f, p = sh.objects["Floor"], sh.objects["Plate"]
    assert f.receivers == (0, objs[0][2]) and p.receivers == (objs[1][1], objs[1][1] + objs[1][2])
    assert f.triangles == (0, 2 * 24 * 24) and p.triangles == (2 * 24 * 24, len(tris))
    assert ShadowInputs.from_receiver_mesh(rec, tris).objects is None


def test_a_cache_of_another_order_or_ray_count_is_replaced():
    bake, plan, rec, tris, objs, ls = shadowed_bake()
    other = ShadowedTransferCache(plan.order + 2, 64, seed=7)
    vec, cache = shadowed_transfer(plan, rec, ShadowInputs.from_receiver_mesh(rec, tris, objs), other)
    assert cache is not other and (cache.order, cache.rays, cache.seed) == (plan.order, plan.shadow_rays, 7)
