"""LightSet construction: equivalent inputs build equivalent light sets."""
from __future__ import annotations

import numpy as np
import pytest

from shgrad_addon.core import InvalidInputError, LightSet, sh_eval


def test_from_triangles_equals_from_polygons():
    rng = np.random.default_rng(2)
    tris = rng.normal(size=(5, 3, 3)) + [0, 0, 3]
    rad = rng.uniform(0, 1, (5, 3))
    a = LightSet.from_triangles(tris, rad, two_sided=True)
    b = LightSet.from_polygons(tris.reshape(-1, 3), [3] * 5, rad, two_sided=True)
    pts = rng.normal(size=(4, 3))
    np.testing.assert_array_equal(sh_eval(pts, a, 4, False), sh_eval(pts, b, 4, False))


def test_from_triangles_refuses_other_shapes():
    with pytest.raises(InvalidInputError, match=r"triangles must have shape \(P, 3, 3\)"):
        LightSet.from_triangles(np.zeros((2, 4, 3)), np.ones((2, 3)))


def test_two_sided_may_be_per_polygon():
    tri = np.array([[[0, 0, 1.0], [0, 1, 1], [1, 0, 1]], [[0, 0, -1.0], [1, 0, -1], [0, 1, -1]]])
    lights = LightSet.from_triangles(tri, np.ones((2, 3)), two_sided=[False, True])
    assert lights.two_sided.tolist() == [False, True]
    assert "1 two-sided" in repr(lights)


def test_the_arrays_of_a_light_set_cannot_be_changed_behind_its_back():
    lights = LightSet.from_triangles(np.array([[[0, 0, 1.0], [0, 1, 1], [1, 0, 1]]]), np.ones((1, 3)))
    with pytest.raises(ValueError):
        lights.vertices[0, 0] = 5.0
    np.testing.assert_array_equal(lights.polygon(0), [[0, 0, 1.0], [0, 1, 1], [1, 0, 1]])


def test_fan_triangles_cover_each_polygon_from_its_first_vertex():
    from shgrad_addon.core.lights import fan_triangles

    counts = [3, 5, 4, 60, 3]
    want, start = [], 0
    for c in counts:
        want += [[start, start + i, start + i + 1] for i in range(1, c - 1)]
        start += c
    got = fan_triangles(counts)
    assert got.dtype == np.uint32 and got.tolist() == want
    assert fan_triangles([]).shape == (0, 3)


def test_lights_split_by_kind_add_up_to_the_whole_bake():
    """LightSet.only() keeps every surface and blackens the rest: with one plan, the bakes of a
    partition of the lights (polygons, spot and point spheres, the world's SH) add up to the
    whole set's radiance to rounding, glossy coefficients included; and sphere_kinds names each
    sphere's kind."""
    from shgrad_addon.core import Receivers, Spheres, plan_scene
    from shgrad_addon.core.bake import PreviewBake
    from shgrad_addon.core.light_shapes import SUN_DISTANCE, sphere_kinds, sun_light_sphere
    from shgrad_addon.core.lights import NO_CONE

    g = np.linspace(-1, 1, 11)
    pos = np.array([(x, y, 0.0) for y in g for x in g])
    bsdf = (np.arange(len(pos)) % 3 == 0).astype(np.int8)        # a third glossy (Principled)
    rec = Receivers.from_arrays(pos, np.tile([0, 0, 1.0], (len(pos), 1)), 0.7, bsdf=bsdf, roughness=0.4)
    quad = np.array([[-.3, -.3, .8], [.3, -.3, .8], [.3, .3, .8], [-.3, .3, .8]])[::-1]
    sun_c, sun_r, sun_L = sun_light_sphere(np.array([0.2, 0.1, 1.0]), 0.05, (1, 1, 1), 2.0, 0.0)
    spot = np.r_[np.eye(3).reshape(-1), 0.7, 8.0]
    spheres = Spheres.of([[.5, .4, .6], [-.4, .2, .9], sun_c], [0.05, 0.08, sun_r],
                         [[40.0, 30, 20], [60, 60, 60], sun_L], [True, True, False], [NO_CONE, spot, NO_CONE])
    lights = LightSet.from_polygons(np.concatenate([quad, quad + [.8, 0, .1]]), [4, 4], [[2, 2, 2], [1, .5, .2]],
                                    [False, True], spheres, environment=np.r_[[[0.3, 0.3, 0.3]], np.zeros((8, 3)) + .02],
                                    occludes=[True, False])
    assert sphere_kinds(lights.spheres).tolist() == ["point", "spot", "sun"]
    assert np.linalg.norm(sun_c) >= 0.5 * SUN_DISTANCE
    plan = plan_scene(lights, rec, 0.02, order=5)
    whole = PreviewBake.build(plan, lights, rec)
    P, S = len(lights.counts), len(lights.spheres)
    parts = [lights.only(np.arange(P) == 0, np.zeros(S, bool), False),
             lights.only(np.arange(P) == 1, np.arange(S) == 0, False),
             lights.only(np.zeros(P, bool), np.arange(S) >= 1, False),
             lights.only(np.zeros(P, bool), np.zeros(S, bool), True)]
    for p in parts:   # the surfaces stay as they were
        np.testing.assert_array_equal(p.vertices, lights.vertices)
        np.testing.assert_array_equal(p.occludes, lights.occludes)
        np.testing.assert_array_equal(p.spheres.radii, lights.spheres.radii)
    bakes = [PreviewBake.build(plan, p, rec) for p in parts]
    total = sum(b.radiance() for b in bakes)
    ref = whole.radiance()
    assert all(np.abs(b.radiance()).max() > 1e-3 * np.abs(ref).max() for b in bakes)   # each part lights
    np.testing.assert_allclose(total, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    gl = sum(b.glossy_coefficients() for b in bakes)
    np.testing.assert_allclose(gl, whole.glossy_coefficients(), rtol=1e-9,
                               atol=1e-12 * np.abs(whole.glossy_coefficients()).max())
    with pytest.raises(InvalidInputError, match=r"only\(\) needs \(2,\) polygon"):
        lights.only([True], np.zeros(S, bool), False)
