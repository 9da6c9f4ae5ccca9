"""Sphere lights in the native light set (shg_lightset_add_spheres): every entry point
that takes a set evaluates its spheres, hard and soft, on every SIMD path, against
the float64 numpy reference shgrad_addon/core/sphere_light.py."""
from __future__ import annotations

import time

import numpy as np
import pytest

import shgrad_native as native
from shgrad_addon.core import _native, available_isas
from shgrad_addon.core.errors import Cancelled, InvalidInputError, InvalidTypeError
from shgrad_addon.core.sphere_light import sphere_sh, sphere_sh_grad, spot_attenuation

Y00 = 0.5 / np.sqrt(np.pi)
ISAS = available_isas()


# --------------------------------------------------------------------------- helpers

def _polys(verts=None, counts=None, radiance=None, two_sided=None):
    if verts is None:
        return _native.call("lightset_create", np.zeros((0, 3)), np.zeros(0, np.int32), np.zeros((0, 3)), None)
    return _native.call("lightset_create", np.ascontiguousarray(verts, np.float64),
                        np.ascontiguousarray(counts, np.int32), np.ascontiguousarray(radiance, np.float64),
                        None if two_sided is None else np.ascontiguousarray(two_sided, np.uint8))


def _set(centres, radii, radiance, soft, polys=None, cones=None):
    cap = _polys(*(polys or ()))
    kw = {} if cones is None else dict(cones=np.ascontiguousarray(cones, np.float64))
    _native.call("lightset_add_spheres", cap, np.ascontiguousarray(centres, np.float64),
                 np.ascontiguousarray(radii, np.float64), np.ascontiguousarray(radiance, np.float64),
                 np.ascontiguousarray(soft, np.uint8), **kw)
    return cap


def _eval(cap, pts, order, isa=None, threads=2, grads=True, job=None):
    pts = np.ascontiguousarray(pts, np.float64)
    c = np.full((pts.shape[0], order * order, 3), np.nan)
    g = np.full((pts.shape[0], order * order, 3, 3), np.nan) if grads else None
    _native.call("eval", cap, pts, order, c, g, threads=threads, isa=isa, job=job)
    return (c, g) if grads else c


def _band_err(got, want, order):
    """Largest over bands (and channels, axes) of max |got - want| / max |want| within the band."""
    worst = 0.0
    for l in range(order):
        sl = slice(l * l, (l + 1) ** 2)
        w, gt = want[:, sl], got[:, sl]
        # per point and channel (and axis) the band's scale
        scale = np.abs(w).max(axis=1, keepdims=True)
        ok = scale > 0
        err = np.where(ok, np.abs(gt - w) / np.where(ok, scale, 1.0), np.abs(gt - w))
        worst = max(worst, float(err.max()))
    return worst


def _scene(rng, K=6):
    cen = rng.normal(size=(K, 3))
    radii = rng.uniform(0.1, 0.8, K)
    le = rng.uniform(-0.5, 2.0, (K, 3))
    soft = (np.arange(K) % 2).astype(np.uint8)
    return cen, radii, le, soft


def _receivers(rng, cen, radii, n=40):
    """Random points, some close to the surfaces (d from 1.001 r to 20 r) and some far."""
    pts = rng.normal(size=(n, 3)) * 3
    for i in range(0, n, 3):
        k = i % cen.shape[0]
        u = rng.normal(size=3)
        pts[i] = cen[k] + u / np.linalg.norm(u) * radii[k] * 10 ** rng.uniform(0.0005, 1.3)
    return pts


def _quads(rng, P):
    c = rng.uniform(-3, 3, (P, 1, 3))
    e1 = rng.normal(size=(P, 1, 3)) * 0.3
    e2 = np.cross(e1, rng.normal(size=(P, 1, 3))) * 1.0
    e2 *= 0.3 / np.linalg.norm(e2, axis=2, keepdims=True)
    v = np.concatenate([c - e1 - e2, c + e1 - e2, c + e1 + e2, c - e1 + e2], axis=1)
    return v.reshape(-1, 3), np.full(P, 4, np.int32), rng.uniform(0.2, 2, (P, 3)), np.ones(P, np.uint8)


# --------------------------------------------------------------------------- accuracy

@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("order", [1, 4, 9, 16])
def test_spheres_match_the_numpy_reference(order, isa):
    rng = np.random.default_rng(order)
    cen, radii, le, soft = _scene(rng)
    pts = _receivers(rng, cen, radii)
    c, g = _eval(_set(cen, radii, le, soft), pts, order, isa=isa)
    rc, rg = sphere_sh_grad(pts, cen, radii, le, order, soft=soft.astype(bool))
    # each light separately too (no cancellation between lights hides an error)
    assert _band_err(c, rc, order) <= 1e-10
    assert _band_err(g, rg, order) <= 1e-10
    for k in range(cen.shape[0]):
        c1, g1 = _eval(_set(cen[k:k + 1], radii[k:k + 1], le[k:k + 1], soft[k:k + 1]), pts, order, isa=isa)
        r1, q1 = sphere_sh_grad(pts, cen[k:k + 1], radii[k:k + 1], le[k:k + 1], order, soft=bool(soft[k]))
        assert _band_err(c1, r1, order) <= 1e-10, k
        assert _band_err(g1, q1, order) <= 1e-10, k


@pytest.mark.parametrize("soft", [0, 1])
@pytest.mark.parametrize("ratio", [1e-6, 1e-9])
def test_tiny_spheres_keep_their_relative_accuracy(ratio, soft):
    order = 16
    rng = np.random.default_rng(int(-np.log10(ratio)) + 10 * soft)
    pts = rng.normal(size=(16, 3))
    cen = np.array([[1.1, 0.7, -0.4]])
    d = np.linalg.norm(cen - pts, axis=1)
    le = np.array([[1.0, 2.0, 3.0]])
    for isa in ISAS:
        for i, x in enumerate(pts):
            r = ratio * d[i]
            c, g = _eval(_set(cen, [r], le, [soft]), x[None], order, isa=isa, threads=1)
            rc, rg = sphere_sh_grad(x[None], cen, [r], le, order, soft=bool(soft))
            assert _band_err(c, rc, order) <= 1e-10
            assert _band_err(g, rg, order) <= 1e-10


def test_native_gradients_match_finite_differences_of_native_values():
    rng = np.random.default_rng(12)
    cen, radii, le, soft = _scene(rng, 4)
    cap = _set(cen, radii, le, soft)
    order = 9
    pts = _receivers(rng, cen, radii, 9)
    _, g = _eval(cap, pts, order)
    for i, x in enumerate(pts):
        h = 1e-3 * np.min(np.linalg.norm(cen - x, axis=1) - radii).clip(1e-3)
        fd = np.zeros_like(g[i])
        for a in range(3):
            e = np.zeros(3)
            e[a] = h
            f = [_eval(cap, (x + k * e)[None], order, grads=False)[0] for k in (-2, -1, 1, 2)]
            fd[..., a] = (f[0] - 8 * f[1] + 8 * f[2] - f[3]) / (12 * h)
        assert np.abs(g[i] - fd).max() <= 1e-6 * np.abs(fd).max(), i


def test_every_isa_agrees_with_scalar_and_threads_give_the_same_bits():
    rng = np.random.default_rng(5)
    cen, radii, le, soft = _scene(rng, 8)
    cap = _set(cen, radii, le, soft)
    pts = _receivers(rng, cen, radii, 101)
    for order in (1, 4, 9, 16):
        c0, g0 = _eval(cap, pts, order, isa="scalar")
        for isa in ISAS:
            c, g = _eval(cap, pts, order, isa=isa, threads=1)
            c3, g3 = _eval(cap, pts, order, isa=isa, threads=3)
            assert np.array_equal(c, c3) and np.array_equal(g, g3)
            assert _band_err(c, c0, order) <= 1e-12, (isa, order)
            assert _band_err(g, g0, order) <= 1e-12, (isa, order)


@pytest.mark.parametrize("isa", ISAS)
def test_polygons_and_spheres_in_one_set_are_the_sum_of_separate_sets(isa):
    rng = np.random.default_rng(9)
    cen, radii, le, soft = _scene(rng, 5)
    quads = _quads(rng, 4)
    pts = _receivers(rng, cen, radii, 37)
    both = _set(cen, radii, le, soft, polys=quads)
    assert native.lightset_sphere_count(both) == 5 and native.lightset_polygon_count(both) == 4
    for order in (3, 9):
        c, g = _eval(both, pts, order, isa=isa)
        cp, gp = _eval(_polys(*quads), pts, order, isa=isa)
        cs, gs = _eval(_set(cen, radii, le, soft), pts, order, isa=isa)
        scale_c, scale_g = np.abs(c).max(), np.abs(g).max()
        assert np.abs(c - (cp + cs)).max() <= 1e-13 * scale_c
        assert np.abs(g - (gp + gs)).max() <= 1e-13 * scale_g
    # two calls append: the same as one
    two = _set(cen[:2], radii[:2], le[:2], soft[:2], polys=quads)
    _native.call("lightset_add_spheres", two, cen[2:], radii[2:], le[2:], soft[2:])
    assert native.lightset_sphere_count(two) == 5
    c2, g2 = _eval(two, pts, 9, isa=isa)
    assert np.array_equal(c2, c) and np.array_equal(g2, g)


# --------------------------------------------------------------------------- special receivers

@pytest.mark.parametrize("isa", ISAS)
def test_receivers_inside_on_and_at_the_centre_are_finite(isa):
    r = 2.0
    cen = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    le = np.array([[1.0, 2.0, 3.0], [0.5, 0.5, 0.5]])
    pts = np.array([[0, 0, 2.0], [0, 2.0, 0], [0.5, -0.3, 0.2], [0, 0, 0], [1e-300, 0, 0], [1e-160, 0, 0],
                    [0, 0, 2.0 * (1 + 1e-15)], [0, 0, 2.0 * (1 + 1e-9)], [0, 0, 2.0 * (1 + 1e-3)]])
    for order in (1, 9, 16):
        hard = _set(cen[:1], [r], le[:1], [0])
        c, g = _eval(hard, pts, order, isa=isa)
        assert np.isfinite(c).all() and np.isfinite(g).all()
        full = np.zeros((order * order, 3))
        full[0] = 4 * np.pi * Y00 * le[0]
        for i in range(6):                        # d <= r: the emitter in every direction
            np.testing.assert_allclose(c[i], full, rtol=1e-15, atol=0)
            assert not g[i].any()
        np.testing.assert_allclose(c[6, 0], 2 * np.pi * Y00 * le[0], rtol=1e-6)      # a hemisphere
        rc, rg = sphere_sh_grad(pts[6:], cen[:1], [r], le[:1], order)
        assert _band_err(c[6:], rc, order) <= 1e-8     # (mu ~ 1e-7.5: the rim's 1/mu)
        assert _band_err(g[6:], rg, order) <= 1e-7
        soft = _set(cen[1:], [r], le[1:], [1])
        c, g = _eval(soft, pts, order, isa=isa)
        assert np.isfinite(c).all() and np.isfinite(g).all()
        assert not c[3:6].any() and not g[3:6].any()  # at the centre (d^2 <= 1e-300): nothing
        rc, rg = sphere_sh_grad(pts[[0, 1, 2, 6, 7, 8]], cen[1:], [r], le[1:], order, soft=True)
        assert _band_err(c[[0, 1, 2, 6, 7, 8]], rc, order) <= 1e-10
        assert _band_err(g[[0, 1, 2, 6, 7, 8]], rg, order) <= 1e-10


def test_a_receiver_very_close_to_a_soft_centre_and_radius_zero():
    cen = np.array([[0.0, 0.0, 0.0]])
    le = np.array([[1.0, 1.0, 1.0]])
    pts = np.array([[0, 0, 1e-12], [1e-140, 0, 0], [0, 3e-100, 0]])
    c, g = _eval(_set(cen, [1e12], le, [1]), pts, 9)
    assert np.isfinite(c).all() and np.isfinite(g).all()
    np.testing.assert_allclose(c[:, 0, 0], np.pi * Y00 * 2 * np.log(1e12 / np.linalg.norm(pts, axis=1)), rtol=1e-14)
    # radius 0 (hard or soft) contributes nothing, even at its centre
    c, g = _eval(_set(np.zeros((2, 3)), [0.0, -0.0], np.ones((2, 3)), [0, 1]), np.array([[0, 0, 0], [0, 0, 1.0]]), 9)
    assert not c.any() and not g.any()


# --------------------------------------------------------------------------- bad input

def _good():
    return dict(centres=np.ones((2, 3)), radii=np.array([0.5, 0.2]), radiance=np.ones((2, 3)),
                soft=np.array([0, 1], np.uint8))


@pytest.mark.parametrize("change, error, match", [
    (dict(centres=np.array([[1, 1, 1.0], [0, np.nan, 0]])), InvalidInputError, r"sphere 1: centre coordinate 1"),
    (dict(centres=np.array([[1, 1, np.inf], [0, 0, 0.0]])), InvalidInputError, r"sphere 0: centre coordinate 2"),
    (dict(centres=np.array([[1, 1, 2e12], [0, 0, 0.0]])), InvalidInputError, r"sphere 0: centre .* exceeds"),
    (dict(radii=np.array([0.5, -1.0])), InvalidInputError, r"sphere 1: radius -1"),
    (dict(radii=np.array([np.nan, 1.0])), InvalidInputError, r"sphere 0: radius nan"),
    (dict(radii=np.array([np.inf, 1.0])), InvalidInputError, r"sphere 0: radius inf"),
    (dict(radiance=np.array([[1, 1, 1.0], [1, np.nan, 1]])), InvalidInputError, r"sphere 1: radiance\[1\]"),
    (dict(radiance=np.array([[1, 1, 1e31], [1, 1, 1.0]])), InvalidInputError, r"sphere 0: radiance\[2\]"),
    (dict(centres=np.ones((2, 2))), InvalidInputError, "centres has extent 2 along axis 1"),
    (dict(centres=np.ones(6)), InvalidInputError, "centres must have 2 dimension"),
    (dict(centres=np.ones((2, 3), np.float32)), InvalidTypeError, "centres must have dtype float64"),
    (dict(centres=np.ones((2, 6))[:, ::2]), InvalidInputError, "centres must be a C-contiguous"),
    (dict(centres=[[1.0, 1, 1], [1, 1, 1]]), InvalidTypeError, "centres must be a float64 array"),
    (dict(radii=np.array([0.5])), InvalidInputError, "radii has extent 1 along axis 0, expected 2"),
    (dict(radii=np.array([1, 2], np.int64)), InvalidTypeError, "radii must have dtype float64"),
    (dict(radiance=np.ones((3, 3))), InvalidInputError, "radiance has extent 3 along axis 0"),
    (dict(radiance=np.ones((2, 4))), InvalidInputError, "radiance has extent 4 along axis 1"),
    (dict(soft=np.array([0, 1, 1], np.uint8)), InvalidInputError, "soft has extent 3"),
    (dict(soft=np.array([0, 1], np.int32)), InvalidTypeError, "soft must have dtype uint8/bool"),
])
def test_bad_spheres_are_refused_with_one_clear_error_and_nothing_appended(change, error, match):
    cap = _polys()
    args = {**_good(), **change}
    with pytest.raises(error, match=match):
        _native.call("lightset_add_spheres", cap, args["centres"], args["radii"], args["radiance"], args["soft"])
    assert native.lightset_sphere_count(cap) == 0
    c = _eval(cap, np.zeros((1, 3)), 2, grads=False)
    assert not c.any()


def test_soft_flags_may_be_bool_or_none_and_the_capsule_is_checked():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(5, 3)) * 3
    g = _good()
    a = _polys()
    _native.call("lightset_add_spheres", a, g["centres"], g["radii"], g["radiance"], np.array([False, True]))
    b = _polys()
    _native.call("lightset_add_spheres", b, g["centres"], g["radii"], g["radiance"], None)     # all hard
    c = _polys()
    _native.call("lightset_add_spheres", c, g["centres"], g["radii"], g["radiance"], np.array([0, 7], np.uint8))
    assert np.array_equal(_eval(a, pts, 4)[0], _eval(c, pts, 4)[0])                          # nonzero is soft
    np.testing.assert_allclose(_eval(b, pts, 4)[0], sphere_sh(pts, g["centres"], g["radii"], g["radiance"], 4),
                               rtol=1e-12, atol=1e-14)
    _native.call("lightset_add_spheres", a, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), None)
    assert native.lightset_sphere_count(a) == 2
    with pytest.raises(InvalidTypeError, match="light set"):
        _native.call("lightset_add_spheres", object(), g["centres"], g["radii"], g["radiance"], None)
    with pytest.raises(TypeError, match="light set"):
        native.lightset_sphere_count(3)


# --------------------------------------------------------------------------- node outputs

def _public_to_blocks(c, g, S, B=8):
    K, nc = c.shape[:2]
    out = np.zeros((K, B, S))
    out[:, 0, :3 * nc] = c.transpose(0, 2, 1).reshape(K, -1)
    for a in range(3):
        out[:, 1 + a, :3 * nc] = g[..., a].transpose(0, 2, 1).reshape(K, -1)
    return out


@pytest.mark.parametrize("spots", [False, True])
@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("order", [1, 4, 9])
def test_eval_nodes_with_spheres_stores_accumulates_and_sums_squares_by_definition(order, isa, spots):
    rng = np.random.default_rng(40 + order)
    cen, radii, le, soft = _scene(rng, 5)
    cones = _cones(np.random.default_rng(140 + order), 5) if spots else None
    cap = _set(cen, radii, le, soft, polys=_quads(rng, 2), cones=cones)
    pts = _receivers(rng, cen, radii, 29)
    if spots:
        pts = np.concatenate([pts, _cone_receivers(rng, cen, cones, 20)])[:29]
    nc = order * order
    S = -(-3 * nc // 8) * 8 + 8
    c, g = _eval(cap, pts, order, isa=isa)
    want = _public_to_blocks(c, g, S)
    # stored
    nodes = np.full((29, 8, S), 7.0)
    nodes[:, :4, :3 * nc] = np.nan
    stats = _native.call("eval_nodes", cap, pts, order, nodes, isa=isa, threads=2)
    assert np.array_equal(nodes[:, :4, :3 * nc], want[:, :4, :3 * nc])
    assert np.all(nodes[:, 4:] == 7.0) and np.all(nodes[:, :4, 3 * nc:] == 7.0)
    assert stats[1] == np.abs(want[:, 0]).max()
    # added, with the sums of squares of what was added
    old = rng.normal(size=(29, 8, S))
    nodes = old.copy()
    sq0 = rng.uniform(0, 1, (29, 4, 3, order))
    sq = sq0.copy()
    stats = _native.call("eval_nodes", cap, pts, order, nodes, accumulate=True, sq_norms=sq, isa=isa, threads=3)
    expect = old.copy()
    expect[:, :4, :3 * nc] += want[:, :4, :3 * nc]
    assert np.array_equal(nodes, expect)
    assert stats == (np.abs(old[:, 0, :3 * nc]).max(), np.abs(want[:, 0, :3 * nc]).max(),
                     np.abs(expect[:, 0, :3 * nc]).max())
    blocks = want[:, :4, :3 * nc].reshape(29, 4, 3, nc)
    want_sq = sq0 + np.stack([(blocks[..., l * l:(l + 1) ** 2] ** 2).sum(-1) for l in range(order)], axis=-1)
    np.testing.assert_allclose(sq, want_sq, rtol=1e-13, atol=0)


@pytest.mark.parametrize("spots", [False, True])
@pytest.mark.parametrize("isa", ISAS)
def test_factored_eval_nodes_with_spheres_stores_the_factor_and_its_colour(isa, spots):
    rng = np.random.default_rng(77)
    K, order = 4, 5
    cen, radii, _, soft = _scene(rng, K)
    cones = _cones(np.random.default_rng(177), K) if spots else None
    k0 = rng.uniform(0.2, 2, K)
    le1 = np.zeros((K, 3))
    le1[:, 0] = k0                                    # radiance along the one factor
    quads = _quads(rng, 2)
    quads = (quads[0], quads[1], np.column_stack([quads[2][:, 0], np.zeros(2), np.zeros(2)]), quads[3])
    cap = _set(cen, radii, le1, soft, polys=quads, cones=cones)
    pts = _receivers(rng, cen, radii, 23)
    if spots:
        pts = np.concatenate([pts[:13], _cone_receivers(rng, cen, cones, 10)])
    nc = order * order
    S = 3 * nc + 5
    mix = np.array([[0.7], [0.2], [1.5]])
    nodes = np.zeros((23, 4, S))
    fac = np.full((23, 4, S), 9.0)
    _native.call("eval_nodes", cap, pts, order, nodes, factor_nodes=fac, mix=mix, isa=isa)
    c, g = _eval(cap, pts, order, isa=isa)
    one = _public_to_blocks(c, g, S, B=4)             # channel 0 is the factor
    assert np.array_equal(fac[:, :, :nc], one[:, :, :nc])
    for ch in range(3):
        assert np.array_equal(nodes[:, :, ch * nc:(ch + 1) * nc], mix[ch, 0] * one[:, :, :nc])
    # a sphere with radiance beyond the factors is refused by name
    le_bad = le1.copy()
    le_bad[2, 1] = 0.5
    bad = _set(cen, radii, le_bad, soft, cones=cones)
    with pytest.raises(InvalidInputError, match="sphere 2 has radiance in channel 1"):
        _native.call("eval_nodes", bad, pts, order, nodes, factor_nodes=fac, mix=mix, isa=isa)


def test_jobs_count_and_cancel_sphere_work():
    rng = np.random.default_rng(3)
    cen, radii, le, soft = _scene(rng, 50)
    cap = _set(cen, radii, le, soft)
    pts = rng.uniform(-3, 3, (3000, 3))
    job = native.Job()
    _eval(cap, pts, 9, job=job)
    assert job.total == 3000 and job.progress == 3000
    job = native.Job()
    job.cancel()
    with pytest.raises(Cancelled):
        _eval(cap, pts, 9, job=job)
    assert job.progress == 0


# --------------------------------------------------------------------------- spot lights (cones=)

def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def _cone_row(W, spot_size, blend):
    """A cones row from a light's world matrix W (3x3 linear part), spot_size and spot_blend (0: smooth = inf)."""
    ch = np.cos(spot_size / 2)
    return np.concatenate([np.linalg.inv(W).ravel(), [ch, np.inf if blend == 0 else 1 / ((1 - ch) * blend)]])


def _cones(rng, K, blends=(0.15, 0.0, 1.0)):
    """Rotated, non-uniformly scaled spots of assorted sizes; blend 0 (a hard edge), 0.15 and 1."""
    rows = []
    for k in range(K):
        W = _rotation(rng) @ np.diag(rng.uniform(0.4, 2.5, 3))
        rows.append(_cone_row(W, rng.uniform(np.radians(30), np.radians(170)), blends[k % len(blends)]))
    return np.array(rows)


def _cone_z(pts, cen, cones):
    """z = -q_z/|q|, q = M (x - c): (M, K)."""
    out = np.empty((pts.shape[0], cen.shape[0]))
    for k in range(cen.shape[0]):
        q = (pts - cen[k]) @ cones[k, :9].reshape(3, 3).T
        out[:, k] = -q[:, 2] / np.linalg.norm(q, axis=1)
    return out


def _cone_receivers(rng, cen, cones, n):
    """Receivers inside, on the smooth edge of and just outside the cones (by local direction)."""
    pts = []
    for i in range(n):
        k = i % cen.shape[0]
        ch = cones[k, 9]
        band = (1 - ch) / cones[k, 10] if np.isfinite(cones[k, 10]) else 0.05
        z = np.clip(ch + band * rng.uniform(-0.5, 1.5), -1, 1)
        phi = rng.uniform(0, 2 * np.pi)
        local = np.array([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), -z])
        W = np.linalg.inv(cones[k, :9].reshape(3, 3))
        pts.append(cen[k] + W @ local * rng.uniform(0.5, 4.0) / np.linalg.norm(W @ local))
    return np.array(pts)


def _spot_scene(rng, K=6, n=60):
    cen, radii, le, soft = _scene(rng, K)
    cones = _cones(rng, K)
    pts = np.concatenate([_receivers(rng, cen, radii, n // 2), _cone_receivers(rng, cen, cones, n - n // 2)])
    # away from where a is decided by z's last bits: a hard edge, or u within 1e-5 of 0 (a's relative accuracy)
    z = _cone_z(pts, cen, cones)
    keep = np.all(np.abs(z - cones[:, 9]) > 1e-5 * (1 - cones[:, 9]), axis=1)
    return cen, radii, le, soft, cones, pts[keep]


@pytest.mark.parametrize("isa", ISAS)
@pytest.mark.parametrize("order", [1, 4, 9, 16])
def test_spots_match_the_numpy_reference(order, isa):
    rng = np.random.default_rng(300 + order)
    cen, radii, le, soft, cones, pts = _spot_scene(rng)
    a = spot_attenuation(pts, cen, cones)
    assert (a == 0).any() and (a == 1).any() and ((a > 0) & (a < 1)).sum() >= 10
    c, g = _eval(_set(cen, radii, le, soft, cones=cones), pts, order, isa=isa)
    rc, rg = sphere_sh_grad(pts, cen, radii, le, order, soft=soft.astype(bool), cones=cones)
    assert _band_err(c, rc, order) <= 1e-10
    assert _band_err(g, rg, order) <= 1e-10
    for k in range(cen.shape[0]):
        sl = slice(k, k + 1)
        c1, g1 = _eval(_set(cen[sl], radii[sl], le[sl], soft[sl], cones=cones[sl]), pts, order, isa=isa)
        r1, q1 = sphere_sh_grad(pts, cen[sl], radii[sl], le[sl], order, soft=bool(soft[k]), cones=cones[sl])
        assert _band_err(c1, r1, order) <= 1e-10, k
        assert _band_err(g1, q1, order) <= 1e-10, k
        assert np.isfinite(g1).all()


def test_spots_every_isa_agrees_with_scalar_and_threads_give_the_same_bits():
    rng = np.random.default_rng(305)
    cen, radii, le, soft, cones, pts = _spot_scene(rng, 8, 140)
    cap = _set(cen, radii, le, soft, cones=cones)
    for order in (1, 4, 9, 16):
        c0, g0 = _eval(cap, pts, order, isa="scalar")
        for isa in ISAS:
            c, g = _eval(cap, pts, order, isa=isa, threads=1)
            c3, g3 = _eval(cap, pts, order, isa=isa, threads=3)
            assert np.array_equal(c, c3) and np.array_equal(g, g3)
            assert _band_err(c, c0, order) <= 1e-12, (isa, order)
            assert _band_err(g, g0, order) <= 1e-12, (isa, order)


@pytest.mark.parametrize("isa", ISAS)
def test_no_cone_rows_and_a_hard_edge_give_exactly_the_coneless_result_or_zero(isa):
    rng = np.random.default_rng(306)
    cen, radii, le, soft, cones, pts = _spot_scene(rng, 4, 80)
    plain = _eval(_set(cen, radii, le, soft), pts, 9, isa=isa)
    none = cones.copy()
    none[:, 9] = [-1.0, -2.0, -np.inf, -1.0]
    none[1, :9] = np.nan                              # not read
    none[2, 10] = np.nan
    for cn in (none, None):
        got = _eval(_set(cen, radii, le, soft, cones=cn), pts, 9, isa=isa)
        assert np.array_equal(got[0], plain[0]) and np.array_equal(got[1], plain[1])
    # hard edges (smooth = inf, or >= 1e100): each light's result is its cone-less one or exactly 0
    for k in range(4):
        sl = slice(k, k + 1)
        one = _eval(_set(cen[sl], radii[sl], le[sl], soft[sl]), pts, 9, isa=isa)
        for smooth in (np.inf, 1e100, 1e300):
            hard = cones[sl].copy()
            hard[0, 10] = smooth
            c, g = _eval(_set(cen[sl], radii[sl], le[sl], soft[sl], cones=hard), pts, 9, isa=isa)
            lit = spot_attenuation(pts, cen[sl], hard)[:, 0] == 1.0
            assert lit.any() and not lit.all()
            assert np.array_equal(c[lit], one[0][lit]) and np.array_equal(g[lit], one[1][lit])
            assert not c[~lit].any() and not g[~lit].any()


@pytest.mark.parametrize("isa", ISAS)
def test_spots_inside_a_hard_sphere_are_not_attenuated_and_odd_receivers_are_finite(isa):
    cen = np.zeros((2, 3))
    cone = _cone_row(np.eye(3), np.radians(30), 0.2)                  # along -z
    cones = np.stack([cone, cone])
    le = np.array([[1.0, 2.0, 3.0], [0.5, 0.5, 0.5]])
    zb = cone[9] + 0.5 * (1 - cone[9]) * 0.2                       # on the smooth edge
    pts = np.array([[0, 0, 1.0], [0.5, -0.3, 0.2], [0, 0, 0], [1e-300, 0, 0], [1e-160, 0, 0], [0, 2.0, 0],
                    [0, 0, 2.0 * (1 + 1e-12)], [0, 0, -2.0 * (1 + 1e-12)], [0, 0, -3.0], [0, 0, 3.0],
                    [0, 1e-120 * np.sqrt(1 - zb * zb), -1e-120 * zb], [0, 0, -1e-120]])   # |q| tiny: no overflow
    for order in (1, 9, 16):
        c, g = _eval(_set(cen[:1], [2.0], le[:1], [0], cones=cones[:1]), pts, order, isa=isa)
        assert np.isfinite(c).all() and np.isfinite(g).all()
        full = np.zeros((order * order, 3))
        full[0] = 4 * np.pi * Y00 * le[0]
        for i in range(6):                            # d <= r: everything, no attenuation
            np.testing.assert_allclose(c[i], full, rtol=1e-15, atol=0)
            assert not g[i].any()
        assert not c[[6, 9]].any() and not g[[6, 9]].any()             # outside, behind the spot
        rc, rg = sphere_sh_grad(pts[7:9], cen[:1], [2.0], le[:1], order, cones=cones[:1])
        assert _band_err(c[7:9], rc, order) <= 1e-7 and _band_err(g[7:9], rg, order) <= 1e-6
        assert c[8, 0, 0] > 0
        c, g = _eval(_set(cen[1:], [2.0], le[1:], [1], cones=cones[1:]), pts, order, isa=isa)
        assert np.isfinite(c).all() and np.isfinite(g).all()
        assert not c[:7].any() and not g[:7].any() and not c[9].any()  # soft: at the centre nothing, else the cone
        rc, rg = sphere_sh_grad(pts[7:], cen[1:], [2.0], le[1:], order, soft=True, cones=cones[1:])
        assert _band_err(c[7:10], rc[:3], order) <= 1e-10 and _band_err(g[7:10], rg[:3], order) <= 1e-10
        for i in (10, 11):          # (by the point's scale: entries that are 0 by symmetry get ~1e-17 of it)
            assert np.abs(c[i] - rc[i - 7]).max() <= 1e-12 * np.abs(rc[i - 7]).max()
            assert np.abs(g[i] - rg[i - 7]).max() <= 1e-12 * np.abs(rg[i - 7]).max()
        assert np.abs(g[10]).max() > 1e100                             # (grad a ~ 1/|q|)


def test_a_singular_or_tiny_cone_matrix_is_scale_free_and_finite():
    rng = np.random.default_rng(308)
    cen, radii, le, soft, cones, pts = _spot_scene(rng, 3, 40)
    ref = _eval(_set(cen, radii, le, soft, cones=cones), pts, 9)
    for scale in (2.0 ** -900, 2.0 ** 900, 2.0 ** -1070):   # (a power of two: exactly the same q direction)
        scaled = cones.copy()
        scaled[:, :9] *= scale
        assert np.all(np.abs(scaled[:, :9]).max(axis=1) > 0)
        c, g = _eval(_set(cen, radii, le, soft, cones=scaled), pts, 9)
        if scale >= 2.0 ** -900:
            assert np.array_equal(c, ref[0]) and np.array_equal(g, ref[1])
        else:                                          # denormal entries: rounded, finite
            assert np.isfinite(c).all() and np.isfinite(g).all()
    singular = cones.copy()
    singular[:, 6:9] = 0.0                            # q_z = 0: z = 0 everywhere, |q| = 0 on a line
    line = cen[0] + np.outer(np.linspace(-1, 1, 5), np.cross(*singular[0, :9].reshape(3, 3)[:2]))
    c, g = _eval(_set(cen, radii, le, soft, cones=singular), np.concatenate([pts, line]), 9)
    assert np.isfinite(c).all() and np.isfinite(g).all()


def _good_cones():
    return np.stack([_cone_row(np.eye(3), 1.0, 0.2), _cone_row(np.diag([1.0, 2.0, 0.5]), 2.0, 0.0)])


def _bad_cone(at, value):
    c = _good_cones()
    c.flat[at] = value
    return c


@pytest.mark.parametrize("cones, error, match", [
    (_bad_cone(11 + 9, np.nan), InvalidInputError, r"^sphere 1: cone cos_half = nan is not in \[-1, 1\]"),
    (_bad_cone(9, 1.0 + 1e-12), InvalidInputError, r"^sphere 0: cone cos_half = 1 is not in \[-1, 1\]"),
    (_bad_cone(11 + 4, np.inf), InvalidInputError, r"^sphere 1: cone matrix entry 4 \(row 1, column 1\) = inf"),
    (_bad_cone(2, np.nan), InvalidInputError, r"^sphere 0: cone matrix entry 2 \(row 0, column 2\) = nan"),
    (np.concatenate([np.r_[np.zeros(9), 0.5, 3.0][None], _good_cones()[1:]]), InvalidInputError,
     r"^sphere 0: cone matrix is zero$"),
    (_bad_cone(10, 0.0), InvalidInputError, r"^sphere 0: cone smooth = 0 is not > 0"),
    (_bad_cone(11 + 10, -1.0), InvalidInputError, r"^sphere 1: cone smooth = -1 is not > 0"),
    (_bad_cone(10, np.nan), InvalidInputError, r"^sphere 0: cone smooth = nan"),
    (np.ones((2, 10)), InvalidInputError, "^cones has extent 10 along axis 1, expected 11$"),
    (np.ones((3, 11)), InvalidInputError, "^cones has extent 3 along axis 0, expected 2$"),
    (np.ones(22), InvalidInputError, "^cones must have 2 dimension"),
    (np.ones((2, 11), np.float32), InvalidTypeError, "^cones must have dtype float64"),
    (np.ones((2, 22))[:, ::2], InvalidInputError, "^cones must be a C-contiguous"),
    ([[1.0] * 11] * 2, InvalidTypeError, "^cones must be a float64 array"),
])
def test_bad_cones_are_refused_with_one_clear_error_and_nothing_appended(cones, error, match):
    cap = _polys()
    g = _good()
    with pytest.raises(error, match=match):
        _native.call("lightset_add_spheres", cap, g["centres"], g["radii"], g["radiance"], g["soft"], cones=cones)
    assert native.lightset_sphere_count(cap) == 0
    assert not _eval(cap, np.zeros((1, 3)), 2, grads=False).any()
    # the good ones, positionally too
    _native.call("lightset_add_spheres", cap, g["centres"], g["radii"], g["radiance"], g["soft"], _good_cones())
    assert native.lightset_sphere_count(cap) == 2


# --------------------------------------------------------------------------- speed (printed, not asserted)

def test_print_sphere_and_quad_pairs_per_second():
    rng = np.random.default_rng(0)
    M, L, order = 100_000, 20, 9
    pts = rng.uniform(-4, 4, (M, 3))
    cen, radii, le, soft = _scene(rng, L)
    sph = _set(cen, radii, le, soft)
    quads = _polys(*_quads(rng, L))
    c = np.empty((M, order * order, 3))
    g = np.empty((M, order * order, 3, 3))
    lines = []
    for isa in ISAS:
        times = []
        for cap in (sph, quads, _polys()):
            best = np.inf
            for _ in range(2):
                t0 = time.perf_counter()
                _native.call("eval", cap, pts, order, c, g, threads=0, isa=isa)
                best = min(best, time.perf_counter() - t0)
            times.append(best)
        ts, tq, t0 = times
        lines.append(f"{isa:>6}: spheres {M * L / ts / 1e6:6.2f} M pairs/s, quads {M * L / tq / 1e6:6.2f} M pairs/s "
                     f"(x{tq / ts:.1f}); less the lights' shared per-point cost ({t0 / M * 1e9:.0f} ns/point, "
                     f"ZH->SH and stores): spheres {M * L / max(ts - t0, 1e-9) / 1e6:6.2f}, quads "
                     f"{M * L / max(tq - t0, 1e-9) / 1e6:6.2f} M pairs/s (x{(tq - t0) / max(ts - t0, 1e-9):.1f})")
    print(f"\n{M} points x {L} lights, N = {order}, gradients, all threads:\n" + "\n".join(lines))


def test_print_the_cost_of_a_cone():
    """Pairs/s of the same spheres without a cone, with a cone on its smooth edge at every receiver (the
    worst case: every lane pays for grad a), and with typical spots (60 deg, blend 0.15; most receivers
    outside: blocks with no lit lane skip the sphere), N = 9 with gradients, one run."""
    rng = np.random.default_rng(0)
    M, L, order = 100_000, 20, 9
    pts = rng.uniform(-4, 4, (M, 3))
    cen, radii, le, soft = _scene(rng, L)
    edge = np.tile(np.r_[np.eye(3).ravel(), -0.999, 1 / 1.9990001], (L, 1))   # u in (0, 1) everywhere
    typical = _cones(rng, L, blends=(0.15,))
    typical[:, 9] = np.cos(np.radians(30))
    typical[:, 10] = 1 / ((1 - typical[:, 9]) * 0.15)
    sets = [("no cone", _set(cen, radii, le, soft)), ("cone, edge everywhere", _set(cen, radii, le, soft, cones=edge)),
            ("cone, 60 deg spots", _set(cen, radii, le, soft, cones=typical))]
    lit = (spot_attenuation(pts, cen, typical) > 0).mean()
    c = np.empty((M, order * order, 3))
    g = np.empty((M, order * order, 3, 3))
    lines = []
    for isa in ISAS:
        t_empty = min(_timed(lambda: _native.call("eval", _polys(), pts, order, c, g, threads=0, isa=isa))
                      for _ in range(2))
        parts = []
        for name, cap in sets:
            t = min(_timed(lambda: _native.call("eval", cap, pts, order, c, g, threads=0, isa=isa)) for _ in range(2))
            parts.append(f"{name} {M * L / t / 1e6:6.2f} ({M * L / max(t - t_empty, 1e-9) / 1e6:6.2f} less the "
                         f"per-point cost)")
        lines.append(f"{isa:>6}: " + "; ".join(parts) + " M pairs/s")
    print(f"\n{M} points x {L} spheres, N = {order}, gradients, all threads ({lit:.0%} of pairs lit by the "
          f"60 deg spots):\n" + "\n".join(lines))


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0
