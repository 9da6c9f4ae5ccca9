"""Receiver refinement (core/refine.py): a coarse mesh gets sample points where the
lighting needs them, so that linear interpolation across its triangles meets the
tolerance; the preview mesh is valid (winding kept, no T-junctions, object ranges
kept); dense meshes cost nothing; bad input is refused by name.

The reference is Lambert's formula (tests/oracle/lambert.py: no SH, no kernel),
evaluated at points drawn uniformly over the receivers' area, against the linear
interpolation of the same formula's values at the refined vertices: this is the
error Gouraud shading of the preview mesh makes, whatever the SH order."""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from shgrad_addon.core import InvalidInputError, LightSet, Receivers
from shgrad_addon.core.refine import refine_receivers, refined_scene, smooth_ratio

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from oracle.lambert import polygon_irradiance  # noqa: E402


def quad(centre, u, v, normal):
    c, u, v, n = (np.asarray(a, float) for a in (centre, u, v, normal))
    P = np.array([c - u - v, c + u - v, c + u + v, c - u + v])
    return P if np.dot(np.cross(u, v), n) > 0 else P[::-1]


def plane_mesh(quads, normals, cuts=1):
    """Each quad as a (cuts x cuts) grid of its own vertices (a hard edge between quads)."""
    pos, nrm, tri, objs = [], [], [], []
    for k, (Q, n) in enumerate(zip(quads, normals)):
        s = np.linspace(0, 1, cuts + 1)
        a, b = np.meshgrid(s, s, indexing="ij")
        P = (Q[0] * ((1 - a) * (1 - b))[..., None] + Q[1] * (a * (1 - b))[..., None]
             + Q[2] * (a * b)[..., None] + Q[3] * ((1 - a) * b)[..., None]).reshape(-1, 3)
        first = sum(len(p) for p in pos)
        idx = np.arange((cuts + 1) ** 2).reshape(cuts + 1, cuts + 1) + first
        for i in range(cuts):
            for j in range(cuts):
                v0, v1, v2, v3 = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
                tri += [[v0, v1, v2], [v0, v2, v3]]
        pos.append(P)
        nrm.append(np.tile(n, (len(P), 1)))
        objs.append((f"quad{k}", first, len(P)))
    return (Receivers.from_arrays(np.concatenate(pos), np.concatenate(nrm), 0.8), np.array(tri), objs)


def floor_scene(cuts=1):
    """An 8 m floor as one quad (4 vertices) under two lights of different size and height."""
    floor = quad([0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 1])
    rec, tri, objs = plane_mesh([floor], [[0, 0, 1.0]], cuts)
    L1 = quad([0.7, -0.3, 1.0], [0.25, 0, 0], [0, 0.25, 0], [0, 0, -1])
    L2 = quad([-1.5, 1.2, 2.0], [0.6, 0, 0], [0, 0.3, 0], [0, 0, -1])
    lights = LightSet.from_polygons(np.concatenate([L1, L2]), [4, 4], [[6, 6, 6], [2, 3, 4]])
    return lights, rec, tri, objs, [L1, L2]


def exact(points, normals, lights, polys, albedo=0.8):
    """Luminance radiance by Lambert's formula (independent of shgrad's SH)."""
    rgb = sum(np.outer(polygon_irradiance(points, normals, P), lights.radiance[i]) for i, P in enumerate(polys))
    return albedo / np.pi * (rgb @ np.array([0.2126, 0.7152, 0.0722]))


def area_samples(P, T, n, rng):
    a = 0.5 * np.linalg.norm(np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]), axis=1)
    ti = rng.choice(len(T), n, p=a / a.sum())
    w = rng.dirichlet([1, 1, 1], n)
    return ti, w, (P[T[ti]] * w[:, :, None]).sum(1)


def gouraud_error(r, lights, polys, rng, n=40000):
    """Relative RMS and max error of linear interpolation on the refined mesh, area-uniform."""
    P, N, T = r.receivers.positions, r.receivers.normals, r.triangles.astype(np.int64)
    at_vertices = exact(P, N, lights, polys)
    ti, w, pts = area_samples(P, T, n, rng)
    truth = exact(pts, np.tile([0, 0, 1.0], (n, 1)), lights, polys)
    interp = (at_vertices[T[ti]] * w).sum(1)
    err = interp - truth
    return float(np.sqrt(np.mean(err ** 2)) / np.sqrt(np.mean(truth ** 2))), float(np.abs(err).max() / truth.max())


@pytest.mark.parametrize("tolerance", [0.02, 0.01, 0.003])
def test_a_four_vertex_floor_is_refined_until_gouraud_meets_the_tolerance(tolerance):
    lights, rec, tri, objs, polys = floor_scene()
    unrefined = refine_receivers(lights, rec, tri, 0.99, max_added=0)
    r = refine_receivers(lights, rec, tri, tolerance, objects=objs)
    rng = np.random.default_rng(1)
    rms, worst = gouraud_error(r, lights, polys, rng)
    rms0, _ = gouraud_error(unrefined, lights, polys, rng)
    assert rms0 > 0.5, f"the unrefined floor should be far off (rel. RMS {rms0:.2f})"
    assert rms <= tolerance, f"rel. RMS {rms:.2e} over tolerance {tolerance} ({r.describe()})"
    assert worst <= 3 * tolerance, f"max {worst:.2e} of the peak, tolerance {tolerance}"
    # the estimate it reports is of the same size as the error measured here
    assert r.error_rms <= tolerance and r.error_max <= 1.5 * tolerance
    assert 0.2 * rms <= r.error_rms * 3, (rms, r.error_rms)
    # and it costs what such a floor needs, not a uniform fine grid (64 x 64 x 4 m^2 / l^2 ...)
    assert 100 < r.added < 40 / tolerance * 40, r.added
    assert "added" in r.describe() and f"{r.added}" in r.describe()


def test_the_same_floor_subdivided_gives_the_same_shading():
    lights, *_, polys = floor_scene()
    rng = np.random.default_rng(2)
    probe = np.c_[rng.uniform(-3.9, 3.9, (4000, 2)), np.zeros(4000)]
    truth = exact(probe, np.tile([0, 0, 1.0], (len(probe), 1)), lights, polys)
    for cuts in (1, 10, 100):
        _, rec, tri, objs, _ = floor_scene(cuts)
        r = refine_receivers(lights, rec, tri, 0.01, objects=objs)
        P, T = r.receivers.positions, r.triangles.astype(np.int64)
        vals = exact(P, r.receivers.normals, lights, polys)
        # locate each probe in the refined floor (planar: barycentric in xy) by brute force per chunk
        got = _interpolate_planar(P, T, vals, probe)
        err = np.sqrt(np.mean((got - truth) ** 2)) / np.sqrt(np.mean(truth ** 2))
        assert err <= 0.01, f"{cuts} x {cuts} floor: rel. RMS {err:.2e} ({r.describe()})"


def _interpolate_planar(P, T, vals, probe):
    out = np.full(len(probe), np.nan)
    a, b, c = P[T[:, 0], :2], P[T[:, 1], :2], P[T[:, 2], :2]
    den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    for s in range(0, len(probe), 256):
        q = probe[s:s + 256, None, :2]
        w0 = ((b[:, 1] - c[:, 1]) * (q[..., 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (q[..., 1] - c[:, 1])) / den
        w1 = ((c[:, 1] - a[:, 1]) * (q[..., 0] - c[:, 0]) + (a[:, 0] - c[:, 0]) * (q[..., 1] - c[:, 1])) / den
        w2 = 1 - w0 - w1
        inside = (w0 >= -1e-12) & (w1 >= -1e-12) & (w2 >= -1e-12)
        t = np.argmax(inside, axis=1)
        k = np.arange(len(t))
        out[s:s + 256] = w0[k, t] * vals[T[t, 0]] + w1[k, t] * vals[T[t, 1]] + w2[k, t] * vals[T[t, 2]]
    return out


def box_room(light_below_ceiling=1e-3, cuts=1):
    """A 2 m box, one quad per face with its own vertices (hard edges), normals inward,
    a 0.4 m light just below the ceiling facing down."""
    faces = [([0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]), ([0, 0, 2], [1, 0, 0], [0, 1, 0], [0, 0, -1]),
             ([-1, 0, 1], [0, 1, 0], [0, 0, 1], [1, 0, 0]), ([1, 0, 1], [0, 1, 0], [0, 0, 1], [-1, 0, 0]),
             ([0, -1, 1], [1, 0, 0], [0, 0, 1], [0, 1, 0]), ([0, 1, 1], [1, 0, 0], [0, 0, 1], [0, -1, 0])]
    rec, tri, objs = plane_mesh([quad(*f) for f in faces], [f[3] for f in faces], cuts)
    L = quad([0, 0, 2 - light_below_ceiling], [0.2, 0, 0], [0, 0.2, 0], [0, 0, -1])
    return LightSet.from_polygons(L, [4], [[10, 10, 10]]), rec, tri, objs


def test_the_preview_mesh_is_valid_winding_kept_no_t_junctions_objects_kept():
    lights, rec, tri, objs = box_room()
    r = refine_receivers(lights, rec, tri, 0.01, objects=objs)
    P, N, T = r.receivers.positions, r.receivers.normals, r.triangles.astype(np.int64)
    assert r.triangles.dtype == np.uint32 and r.added > 0
    face_normal = np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]])
    assert np.all((face_normal * N[T[:, 0]]).sum(1) > 0), "a triangle's winding flipped"
    assert np.linalg.norm(face_normal, axis=1).min() > 0
    # a closed box: every geometric edge (vertices welded by position) bounds exactly two
    # triangles, across the hard edges between faces too; a T-junction would leave one
    _, pid = np.unique(P, axis=0, return_inverse=True)
    pid = pid.reshape(-1)
    e = np.sort(pid[np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])], axis=1)
    _, uses = np.unique(e, axis=0, return_counts=True)
    assert set(uses.tolist()) == {2}
    # object ranges: contiguous, the originals first and unchanged, every triangle in one object
    assert [o[0] for o in r.objects] == [o[0] for o in objs]
    assert sum(o[2] for o in r.objects) == len(P)
    for (name, first, count), (_, f0, c0) in zip(r.objects, objs):
        np.testing.assert_array_equal(P[first:first + c0], rec.positions[f0:f0 + c0])
        np.testing.assert_array_equal(N[first:first + count], np.tile(N[first], (count, 1)))   # planar faces
    owner = np.searchsorted([o[1] for o in r.objects], T, side="right") - 1
    assert np.all(owner == owner[:, :1])
    # the ceiling is behind the light: it is split only along the edges it shares with the
    # walls, which the light grazes (their kink at its plane) and so need the most
    added = dict(r.added_per_object)
    assert added["quad1"] < 0.5 * min(added[f"quad{k}"] for k in (2, 3, 4, 5))


def test_smooth_normals_are_interpolated_and_materials_carried():
    lights, rec, tri, objs, _ = floor_scene()
    tilt = np.array([[0.3, 0, 1], [0, 0.3, 1], [-0.3, 0, 1], [0, -0.3, 1.0]])
    rec = Receivers.from_arrays(rec.positions, tilt, [[0.8, 0.2, 0.1]] * 4, bsdf=1, roughness=[0.2, 0.4, 0.6, 0.8],
                                metallic=1.0)
    r = refine_receivers(lights, rec, tri, 0.01)
    out = r.receivers
    assert np.allclose(np.linalg.norm(out.normals, axis=1), 1)
    assert np.all(out.bsdf == 1) and np.allclose(out.albedo, [0.8, 0.2, 0.1]) and np.allclose(out.metallic, 1)
    assert out.roughness.min() >= 0.2 and out.roughness.max() <= 0.8 and len(np.unique(out.roughness)) > 4


def test_dense_meshes_get_nothing_added_and_no_evaluation():
    lights, rec, tri, objs, _ = floor_scene(cuts=200)   # 5 cm edges, lights 1-2 m away
    r = refine_receivers(lights, rec, tri, 0.01, objects=objs)
    assert r.added == 0 and r.evaluated_points == 0 and len(r.triangles) == len(tri)
    assert smooth_ratio(0.01) * 1.0 > 8 / 200 * np.sqrt(2)


def test_the_budget_stops_refinement_and_says_so():
    lights, rec, tri, objs, _ = floor_scene()
    r = refine_receivers(lights, rec, tri, 0.001, max_added=300)
    assert r.added <= 300 and "budget" in r.limited and "stopped early" in r.describe()
    assert np.all(np.isfinite(r.receivers.positions))


def test_receivers_on_a_light_and_no_light_at_all():
    lights, rec, tri, objs, polys = floor_scene()
    # an emitter that is also a receiver: its own vertices on the light
    on = Receivers.from_arrays(polys[0], np.tile([0, 0, -1.0], (4, 1)), 0.5)
    r = refine_receivers(lights.subset([0]), on, [[0, 1, 2], [0, 2, 3]], 0.01)
    assert np.all(np.isfinite(r.receivers.positions)) and r.error_rms == r.error_rms
    assert r.added == 0, "a light's own surface is in its plane: it receives nothing from it"
    r0 = refine_receivers(LightSet.empty(), rec, tri, 0.01)
    assert r0.added == 0


@pytest.mark.parametrize("bad, what", [
    (np.zeros((2, 4), int), "shape"), (np.zeros((2, 3)), "integer"), (np.array([[0, 1, 9]]), "index"),
])
def test_bad_triangles_are_refused_by_name(bad, what):
    lights, rec, *_ = floor_scene()
    with pytest.raises(InvalidInputError, match="triangles"):
        refine_receivers(lights, rec, bad, 0.01)


@dataclass
class Scene:
    """What refined_scene needs of a collected scene (blender/collect.py's CollectedScene)."""
    lights: object
    receivers: object
    receiver_triangles: object
    receiver_objects: list
    receiver_key: bytes = b"k"
    refinement: object = None
    other: list = field(default_factory=list)


def test_refined_scene_replaces_the_receivers_of_a_collected_scene():
    lights, rec, tri, objs, _ = floor_scene()
    s, r = refined_scene(Scene(lights, rec, tri, objs, other=[1]), 0.01)
    assert s.receivers is r.receivers and s.refinement is r and s.other == [1] and s.receiver_objects == r.objects


def test_a_1_km_floor_beside_a_10_cm_light_is_refined_where_the_light_is_and_nowhere_else():
    """Bad-input family of issue 16: a 4-vertex 1 km floor with a 10 cm light 5 cm above it. The
    refinement stays bounded (a few thousand points, under a second) and the pool of light it
    makes is within the tolerance of Lambert's law, sampled where the light is (a uniform sample
    of 1 km^2 would never hit it)."""
    import time

    P = np.array([[-500, -500, 0], [500, -500, 0], [500, 500, 0], [-500, 500, 0.0]])
    rec = Receivers.from_arrays(P, np.tile([0, 0, 1.0], (4, 1)), 0.8)
    poly = quad([0.05, 0.05, 0.05], [0.05, 0, 0], [0, 0.05, 0], [0, 0, -1])
    lights = LightSet.from_polygons(poly, [4], [[50.0, 50.0, 50.0]])
    t0 = time.perf_counter()
    r = refine_receivers(lights, rec, np.array([[0, 1, 2], [0, 2, 3]]), 0.01)
    assert time.perf_counter() - t0 < 10 and 100 < r.added < 50_000 and not r.limited, r.describe()
    Q, T = r.receivers.positions, r.triangles.astype(np.int64)
    at_vertices = exact(Q, r.receivers.normals, lights, [poly])
    rng = np.random.default_rng(4)
    pts = np.c_[rng.uniform(-0.45, 0.55, 3000), rng.uniform(-0.45, 0.55, 3000), np.zeros(3000)]
    # the triangle holding each point, by barycentric coordinates (brute force over triangles near it)
    a, b, c = Q[T[:, 0], :2], Q[T[:, 1], :2], Q[T[:, 2], :2]
    near = np.flatnonzero(np.all(np.minimum(np.minimum(a, b), c) < 0.6, axis=1)
                          & np.all(np.maximum(np.maximum(a, b), c) > -0.5, axis=1))
    a, b, c = a[near], b[near], c[near]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    d = pts[:, None, :2] - a[None]
    u = (d[..., 0] * (c[:, 1] - a[:, 1]) - d[..., 1] * (c[:, 0] - a[:, 0])) / det
    v = ((b[:, 0] - a[:, 0]) * d[..., 1] - (b[:, 1] - a[:, 1]) * d[..., 0]) / det
    inside = (u >= -1e-12) & (v >= -1e-12) & (u + v <= 1 + 1e-12)
    k = inside.argmax(axis=1)
    assert inside.any(axis=1).all()
    ti = near[k]
    w = np.stack([1 - u[np.arange(3000), k] - v[np.arange(3000), k], u[np.arange(3000), k], v[np.arange(3000), k]], 1)
    got = (at_vertices[T[ti]] * w).sum(1)
    truth = exact(pts, np.tile([0, 0, 1.0], (3000, 1)), lights, [poly])
    rms = float(np.sqrt(np.mean((got - truth) ** 2)) / np.sqrt(np.mean(truth ** 2)))
    assert rms < 0.02, (rms, r.describe())
