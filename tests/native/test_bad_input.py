"""Bad input gets one clear error naming the argument or polygon, never a
crash, never NaN. Checked at both doors: the core API (array-likes) and the
raw binding (strict buffers)."""
from __future__ import annotations

import numpy as np
import pytest
import shgrad_native

from shgrad_addon.core import InvalidInputError, InvalidTypeError, LightSet, sh_eval

TRI = np.array([[0, 0, 1.0], [1, 0, 1], [0, 1, 1]])


def tri_lights(**kw):
    return LightSet.from_polygons(TRI, [3], [[1, 1, 1]], **kw)


# ------------------------------------------------------------ core API

@pytest.mark.parametrize("verts,counts,rad,message", [
    (TRI[:2], [2], [[1, 1, 1]], "polygon 0 has 2 vertices"),
    (TRI, [3, 0], [[1, 1, 1], [1, 1, 1]], "polygon 1 has 0 vertices"),
    (TRI, [4], [[1, 1, 1]], "counts add up to 4 but 3 vertices"),
    (np.array([[0, 0, 1.0], [np.nan, 0, 1], [0, 1, 1]]), [3], [[1, 1, 1]], r"vertices\[1\]"),
    (np.array([[0, 0, 1.0], [np.inf, 0, 1], [0, 1, 1]]), [3], [[1, 1, 1]], r"vertices\[1\]"),
    (TRI, [3], [[1, np.nan, 1]], "polygon 0: radiance"),
    (TRI, [3], [[1, 1]], r"radiance must have shape \(1, 3\)"),
    (TRI[:, :2], [3], [[1, 1, 1]], r"vertices must have shape \(n, 3\)"),
    (np.array([[0, 0, 0.0], [1, 1, 1], [2, 2, 2]]), [3], [[1, 1, 1]], "polygon 0 has zero area"),
    (np.array([[0, 0, 0.0], [0, 0, 0], [0, 0, 0]]), [3], [[1, 1, 1]], "polygon 0 has zero area"),
    (np.array([[0, 0, 0.0], [1, 0, 0], [1, 1, 0.3], [0, 1, 0]]), [4], [[1, 1, 1]], "polygon 0 is not planar"),
    (np.vstack([TRI, [[0, 0, 0], [1, 0, 0], [1e13, 1, 0]]]), [3, 3], [[1, 1, 1]] * 2, "polygon 1: vertex 2"),
    (TRI, [3], [[1e300, 1, 1]], "polygon 0: radiance"),
])
def test_bad_lights_are_refused_naming_the_polygon(verts, counts, rad, message):
    with pytest.raises(ValueError, match=message):
        LightSet.from_polygons(verts, counts, rad)


def test_bad_light_errors_belong_to_the_core_family():
    with pytest.raises(InvalidInputError):
        LightSet.from_polygons(TRI, [2], [[1, 1, 1]])


@pytest.mark.parametrize("bad", [np.array(["a", "b", "c"] * 3).reshape(3, 3), TRI.astype(complex), TRI > 0])
def test_lights_of_the_wrong_dtype_are_a_type_error(bad):
    with pytest.raises(InvalidTypeError, match="vertices must hold real numbers"):
        LightSet.from_polygons(bad, [3], [[1, 1, 1]])


def test_float32_and_integer_inputs_are_accepted_and_widened():
    a = LightSet.from_polygons(TRI.astype(np.float32), np.array([3], np.uint8), np.ones((1, 3), np.float32))
    b = tri_lights()
    pts = np.array([[0.2, 0.2, 0.0]])
    np.testing.assert_array_equal(sh_eval(pts, a, 3, False), sh_eval(pts, b, 3, False))


@pytest.mark.parametrize("points,message", [
    (np.zeros((4, 2)), r"points must have shape \(n, 3\)"),
    (np.zeros(3), r"points must have shape \(n, 3\)"),
    (np.array([[0, 0, 0], [0, np.nan, 0]]), r"points\[1\]"),
    (np.array([[0, 0, 0], [0, 0, -np.inf]]), r"points\[1\]"),
    (np.array([[0, 0, 1e13]]), r"points\[0, 2\]"),
])
def test_bad_points_are_refused_naming_the_row(points, message):
    with pytest.raises(ValueError, match=message):
        sh_eval(points, tri_lights(), 3)


@pytest.mark.parametrize("order", [0, -1, 17, 100])
def test_order_out_of_range_is_refused(order):
    with pytest.raises(ValueError, match="order must be the number of SH bands, 1..16"):
        sh_eval(np.zeros((1, 3)), tri_lights(), order)


@pytest.mark.parametrize("order", [3.0, "3", None, True])
def test_order_of_the_wrong_type_is_a_type_error(order):
    with pytest.raises(TypeError, match="order must be an int"):
        sh_eval(np.zeros((1, 3)), tri_lights(), order)


def test_lights_must_be_a_lightset():
    with pytest.raises(TypeError, match="lights must be a LightSet"):
        sh_eval(np.zeros((1, 3)), TRI, 3)


def test_empty_inputs_are_valid_and_give_empty_or_zero_results():
    empty = LightSet.empty()
    c, g = sh_eval(np.zeros((2, 3)), empty, 4)
    assert c.shape == (2, 16, 3) and g.shape == (2, 16, 3, 3)
    assert not c.any() and not g.any()
    c, g = sh_eval(np.zeros((0, 3)), tri_lights(), 4)
    assert c.shape == (0, 16, 3) and g.shape == (0, 16, 3, 3)


# ---------------------------------------------------------- raw binding

def raw_lights():
    return shgrad_native.lightset_create(TRI.copy(), np.array([3], np.int32), np.ones((1, 3)), None)


def outputs(m, n):
    return np.zeros((m, n * n, 3)), np.zeros((m, n * n, 3, 3))


def test_the_binding_refuses_the_wrong_dtype_naming_the_argument():
    c, g = outputs(1, 3)
    with pytest.raises(TypeError, match="points must have dtype float64"):
        shgrad_native.eval(raw_lights(), np.zeros((1, 3), np.float32), 3, c, g)
    with pytest.raises(TypeError, match="counts must have dtype int32"):
        shgrad_native.lightset_create(TRI.copy(), np.array([3], np.int64), np.ones((1, 3)), None)
    with pytest.raises(TypeError, match="points must be a float64 array"):
        shgrad_native.eval(raw_lights(), [[0.0, 0.0, 0.0]], 3, c, g)


def test_the_binding_refuses_wrong_shapes_and_strides():
    c, g = outputs(2, 3)
    pts = np.zeros((2, 3))
    with pytest.raises(ValueError, match="coeffs has extent 9 along axis 1, expected 16"):
        shgrad_native.eval(raw_lights(), pts, 4, c, None)
    with pytest.raises(ValueError, match="grads must have 4 dimension"):
        shgrad_native.eval(raw_lights(), pts, 3, c, c)
    with pytest.raises(ValueError, match="points must be a C-contiguous"):
        shgrad_native.eval(raw_lights(), np.zeros((2, 6))[:, ::2], 3, c, g)
    with pytest.raises(ValueError, match="coeffs must be a C-contiguous, writable"):
        ro = c.copy()
        ro.setflags(write=False)
        shgrad_native.eval(raw_lights(), pts, 3, ro, g)
    with pytest.raises(ValueError, match="radiance has extent 2 along axis 0, expected 1"):
        shgrad_native.lightset_create(TRI.copy(), np.array([3], np.int32), np.ones((2, 3)), None)


def test_the_binding_refuses_a_foreign_light_handle():
    c, g = outputs(1, 3)
    with pytest.raises(TypeError, match="lights must be a light set"):
        shgrad_native.eval(object(), np.zeros((1, 3)), 3, c, g)


def test_the_binding_checks_values_too():
    c, g = outputs(1, 3)
    with pytest.raises(ValueError, match="not finite"):
        shgrad_native.eval(raw_lights(), np.array([[np.nan, 0, 0]]), 3, c, g)
    with pytest.raises(ValueError, match="order must be"):
        shgrad_native.eval(raw_lights(), np.zeros((1, 3)), 0, np.zeros((1, 0, 3)), None)
