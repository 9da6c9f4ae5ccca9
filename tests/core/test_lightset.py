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
