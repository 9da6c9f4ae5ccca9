"""The native occlusion tracer (bvh.c, trace.c) against an independent float64
reference: random scenes, rays through vertices and edges, grazing rays,
watertightness of closed meshes, tnear/tfar, scales and offsets, thread
counts, bad input, cancel."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from shgrad_addon.core import Cancelled, InvalidInputError, new_job
from shgrad_addon.core.shadow import OcclusionScene, shadowed_transfer_vectors
from oracle.meshes import icosphere


def reference_hits(verts, tris, o, d, tnear, tfar):
    """float64 Moller-Trumbore for every ray against every triangle; also a
    robustness margin (how far the ray is from an edge, a vertex or a t bound)
    so that only decisions the float32 tracer can be asked to reproduce are compared."""
    v0, v1, v2 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    e1, e2 = v1 - v0, v2 - v0
    scale = np.maximum(np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1))
    hit = np.zeros(len(o), bool)
    margin = np.full(len(o), np.inf)
    for i in range(len(o)):
        p = np.cross(d[i], e2)
        det = np.einsum("ij,ij->i", e1, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o[i] - v0
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            v = (q @ d[i]) * inv
            t = np.einsum("ij,ij->i", e2, q) * inv
        w = 1 - u - v
        ok = np.isfinite(t) & (det != 0)
        inside = ok & (u >= 0) & (v >= 0) & (w >= 0)
        hit[i] = np.any(inside & (t > tnear[i]) & (t <= tfar[i]))
        # distance to a decision boundary: barycentrics near 0, t near the limits, grazing det
        bary = np.minimum(np.minimum(np.abs(u), np.abs(v)), np.abs(w))
        tm = np.minimum(np.abs(t - tnear[i]), np.abs(t - tfar[i])) / np.maximum(np.abs(t), 1.0)
        graze = np.abs(det) / (scale ** 2 * np.linalg.norm(d[i]))
        m = np.where(ok, np.minimum(np.minimum(bary, tm), graze), 0.0)
        margin[i] = m.min()
    return hit, margin


def random_scene(rng, n_tri=300, scale=1.0, offset=0.0):
    c = rng.uniform(-1, 1, (n_tri, 1, 3))
    v = (c + rng.normal(scale=0.15, size=(n_tri, 3, 3))).reshape(-1, 3) * scale + offset
    return v, np.arange(3 * n_tri, dtype=np.int32).reshape(-1, 3)


@pytest.mark.parametrize("seed", range(3))
def test_occlusion_matches_a_float64_reference_on_random_scenes(seed):
    rng = np.random.default_rng(seed)
    v, t = random_scene(rng)
    scene = OcclusionScene.from_triangles(v, t)
    n = 400
    o = rng.uniform(-1.5, 1.5, (n, 3))
    # half the rays aimed at triangle vertices and edge points: the hard cases
    target = v[t[rng.integers(len(t), size=n)]]
    w = rng.dirichlet([1, 1, 1], n)
    w[: n // 4, :] = np.eye(3)[rng.integers(3, size=n // 4)]              # exactly at a vertex
    w[n // 4: n // 2, rng.integers(3)] = 0                                 # on an edge
    w /= w.sum(axis=1, keepdims=True)
    aim = np.einsum("ij,ijk->ik", w, target)
    d = np.where(np.arange(n)[:, None] < n // 2, aim - o, rng.normal(size=(n, 3)))
    tnear = np.zeros(n)
    tfar = np.where(rng.random(n) < 0.5, np.inf, rng.uniform(0.2, 2.0, n))
    ref, margin = reference_hits(v, t, o, d, tnear, tfar)
    got = scene.occluded(o, d, tnear, tfar)
    robust = margin > 1e-5  # float32 decisions are exact beyond a few ulps of the data
    assert robust.sum() > n // 3
    assert np.array_equal(got[robust], ref[robust])
    # (a ray aimed at the edge of an isolated triangle may go either way; on a
    # closed mesh it must hit: see the watertightness test)


@pytest.mark.parametrize("centre,radius", [((0, 0, 0), 1.0), ((1e4, -1e4, 1e4), 1.0), ((0, 0, 0), 1e-2),
                                           ((0, 0, 0), 1e4)])
def test_rays_through_shared_edges_and_vertices_of_a_closed_mesh_never_leak(centre, radius):
    v, t = icosphere(3, radius, centre)
    scene = OcclusionScene.from_triangles(v, t)
    rng = np.random.default_rng(5)
    edges = np.unique(np.sort(np.r_[t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]], axis=1), axis=0)
    lam = rng.random((len(edges), 1))
    targets = np.r_[v, v[edges[:, 0]] * lam + v[edges[:, 1]] * (1 - lam), (v[edges[:, 0]] + v[edges[:, 1]]) / 2]
    for origin in (np.asarray(centre, float), np.asarray(centre) + radius * np.array([0.3, -0.2, 0.1])):
        d = targets - origin
        hits = scene.occluded(np.broadcast_to(origin, d.shape), d)
        assert int((~hits).sum()) == 0, f"{int((~hits).sum())} of {len(d)} rays leaked"
    # random directions from random inside points
    o = np.asarray(centre) + radius * rng.uniform(-0.5, 0.5, (20000, 3))
    assert scene.occluded(o, rng.normal(size=o.shape)).all()


def test_tnear_and_tfar_bound_the_hit_distance():
    v = np.array([[-1, -1, 2.0], [1, -1, 2], [0, 1, 2]])
    scene = OcclusionScene.from_triangles(v, [[0, 1, 2]])
    o = np.zeros((4, 3))
    d = np.tile([0, 0, 1.0], (4, 1))
    got = scene.occluded(o, d, tnear=[0, 2.1, 0, 1.9], tfar=[np.inf, np.inf, 1.9, 2.1])
    assert got.tolist() == [True, False, False, True]
    # t is in units of |d|
    assert scene.occluded(o[:1], 4 * d[:1], tfar=[0.49]).tolist() == [False]
    assert scene.occluded(o[:1], 4 * d[:1], tfar=[0.51]).tolist() == [True]


def test_grazing_rays_in_the_plane_of_a_triangle_do_not_hit_and_just_above_or_below_decide_cleanly():
    v = np.array([[0, 0, 0.0], [1, 0, 0], [0, 1, 0]])
    scene = OcclusionScene.from_triangles(v, [[0, 1, 2]])
    o = np.array([[-1, 0.25, 0.0], [-1, 0.25, 1e-3], [-1, 0.25, 1e-3]])
    d = np.array([[1, 0, 0.0], [1, 0, 0], [1, 0, -1e-3 / 1.25]])  # in plane; parallel above; down through it
    assert scene.occluded(o, d).tolist() == [False, False, True]


@pytest.mark.parametrize("scale,offset", [(1e-2, 0.0), (1e4, 0.0), (1.0, 1e4), (1e-2, 1e4)])
def test_answers_do_not_depend_on_the_scene_scale_or_distance_from_the_origin(scale, offset):
    rng = np.random.default_rng(11)
    v, t = random_scene(rng, 200)
    o = rng.uniform(-1.5, 1.5, (3000, 3))
    d = rng.normal(size=o.shape)
    base = OcclusionScene.from_triangles(v, t).occluded(o, d)
    ref, margin = reference_hits(v, t, o[:300], d[:300], np.zeros(300), np.full(300, np.inf))
    robust = margin > 1e-4
    moved = OcclusionScene.from_triangles(v * scale + offset, t).occluded(o * scale + offset, d)
    assert np.array_equal(moved[:300][robust], ref[robust])
    assert (moved != base).mean() < 2e-3  # only rays within float rounding of an edge may differ


def test_results_are_bitwise_the_same_for_any_thread_count():
    v, t = icosphere(4)
    floor = np.array([[-5, -5, -1.2], [5, -5, -1.2], [5, 5, -1.2], [-5, 5, -1.2]])
    scene = OcclusionScene.from_triangles(np.r_[v, floor], np.r_[t, [[len(v), len(v) + 1, len(v) + 2],
                                                                     [len(v), len(v) + 2, len(v) + 3]]])
    rng = np.random.default_rng(2)
    o = rng.uniform(-3, 3, (50000, 3))
    d = rng.normal(size=o.shape)
    h1, h2 = scene.occluded(o, d, threads=1), scene.occluded(o, d, threads=2)
    assert np.array_equal(h1, h2)
    p = np.c_[rng.uniform(-4, 4, (300, 2)), np.full(300, -1.2)]
    n = np.tile([0, 0, 1.0], (300, 1))
    a = shadowed_transfer_vectors(scene, p, n, 4, 128, seed=3, threads=1)
    b = shadowed_transfer_vectors(scene, p, n, 4, 128, seed=3, threads=2)
    assert a.tobytes() == b.tobytes()


def test_a_receivers_rays_do_not_depend_on_its_index_or_neighbours():
    v, t = icosphere(2, 0.5, (0, 0, 1))
    scene = OcclusionScene.from_triangles(v, t)
    rng = np.random.default_rng(4)
    p = np.c_[rng.uniform(-2, 2, (64, 2)), np.zeros(64)]
    n = np.tile([0, 0, 1.0], (64, 1))
    full = shadowed_transfer_vectors(scene, p, n, 3, 64, seed=9)
    perm = rng.permutation(64)[:20]
    part = shadowed_transfer_vectors(scene, p[perm], n[perm], 3, 64, seed=9)
    assert part.tobytes() == full[perm].tobytes()
    other_seed = shadowed_transfer_vectors(scene, p, n, 3, 64, seed=10)
    assert not np.array_equal(other_seed, full)


@pytest.mark.parametrize("vertices,triangles,match", [
    ([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]], [[0, 1, 2]], r"vertices\[2\]"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]], r"triangle 0"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, -1]], r"triangle 0"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.zeros((0, 3), int), r"at least one triangle"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1]], r"shape"),
])
def test_bad_scenes_are_refused_with_a_message_naming_the_culprit(vertices, triangles, match):
    with pytest.raises(InvalidInputError, match=match):
        OcclusionScene.from_triangles(np.asarray(vertices, float), triangles)


def test_bad_rays_and_receivers_are_refused_with_a_clear_message():
    scene = OcclusionScene.from_triangles([[0, 0, 1.0], [1, 0, 1], [0, 1, 1]], [[0, 1, 2]])
    with pytest.raises(InvalidInputError, match=r"directions\[1\]"):
        scene.occluded(np.zeros((2, 3)), [[0, 0, 1.0], [0, 0, 0]])
    with pytest.raises(InvalidInputError, match=r"tnear"):
        scene.occluded(np.zeros((1, 3)), [[0, 0, 1.0]], tnear=[-1.0])
    with pytest.raises(InvalidInputError, match=r"origins\[0\]"):
        scene.occluded([[np.inf, 0, 0]], [[0, 0, 1.0]])
    with pytest.raises(InvalidInputError, match=r"normals\[0\]"):
        shadowed_transfer_vectors(scene, np.zeros((1, 3)), np.zeros((1, 3)), 3, 16)
    with pytest.raises(InvalidInputError, match=r"rays"):
        shadowed_transfer_vectors(scene, np.zeros((1, 3)), [[0, 0, 1.0]], 3, 0)
    with pytest.raises(InvalidInputError, match=r"order"):
        shadowed_transfer_vectors(scene, np.zeros((1, 3)), [[0, 0, 1.0]], 17, 16)
    # the raw binding checks buffers itself
    import shgrad_native
    with pytest.raises(ValueError, match="hits"):
        shgrad_native.occluded(scene._handle, np.zeros((2, 3)), np.ones((2, 3)), np.zeros(3, np.uint8))
    with pytest.raises(TypeError, match="scene"):
        shgrad_native.occluded(object(), np.zeros((2, 3)), np.ones((2, 3)), np.zeros(2, np.uint8))
    with pytest.raises(TypeError, match="triangles"):
        shgrad_native.scene_create(np.zeros((3, 3)), np.zeros((1, 3)))


def test_progress_and_cancel_work_from_another_thread_with_the_gil_released():
    v, t = icosphere(4, 1.0, (0, 0, 2))
    scene = OcclusionScene.from_triangles(v, t)
    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(-3, 3, (40000, 2)), np.zeros(40000)]
    n = np.tile([0, 0, 1.0], (len(p), 1))
    job = new_job()
    seen, failure = [], []

    def work():
        try:
            shadowed_transfer_vectors(scene, p, n, 3, 256, job=job, threads=1)
        except BaseException as exc:
            failure.append(exc)
    th = threading.Thread(target=work)
    th.start()
    deadline = time.time() + 20
    while job.progress == 0 and time.time() < deadline and th.is_alive():
        time.sleep(0.002)
    seen.append(job.progress)
    job.cancel()
    th.join(20)
    assert not th.is_alive()
    assert seen[0] > 0 and job.total == len(p)
    assert failure and isinstance(failure[0], Cancelled)
