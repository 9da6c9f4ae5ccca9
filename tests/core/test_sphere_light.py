"""Sphere and point lights (core/sphere_light.py) against independent references:
direct quadrature of Le*Y_lm over the cap, finite differences, mpmath at
50 digits for tiny spheres, the solid-angle identity, and scipy's SH at the poles."""
from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
from oracle.sh import sh_basis as scipy_basis
from oracle.sh import sh_basis_mp

from shgrad_addon.core import sphere_light as sl
from shgrad_addon.core.basis import sh_basis
from shgrad_addon.core.errors import InvalidInputError, InvalidTypeError
from shgrad_addon.core.sphere_light import point_sh, point_sh_grad, sphere_sh, sphere_sh_grad

Y00 = 0.5 / math.sqrt(math.pi)


def _frame(w):
    a = np.array([1.0, 0, 0]) if abs(w[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(w, a)
    u /= np.linalg.norm(u)
    return u, np.cross(w, u)


def quadrature_coeffs(x, centre, radius, order):
    """Integral of Y_lm over the cap seen from x: Gauss-Legendre in cos(theta) about w, trapezoid in phi.
    Y_lm is a polynomial of degree <= N-1 on the sphere, so 32 x 48 nodes are exact to rounding."""
    v = centre - x
    d = np.linalg.norm(v)
    w = v / d
    mu = math.sqrt(1 - (radius / d) ** 2)
    t, wt = np.polynomial.legendre.leggauss(32)
    t = 0.5 * (t + 1) * (1 - mu) + mu
    wt = 0.5 * wt * (1 - mu)
    nphi = 48
    phi = 2 * np.pi * np.arange(nphi) / nphi
    T, PHI = np.meshgrid(t, phi, indexing="ij")
    W = np.repeat(wt[:, None], nphi, axis=1) * (2 * np.pi / nphi)
    u, vv = _frame(w)
    st = np.sqrt(1 - T ** 2)
    om = T[..., None] * w + st[..., None] * (np.cos(PHI)[..., None] * u + np.sin(PHI)[..., None] * vv)
    return W.reshape(-1) @ sh_basis(order, om.reshape(-1, 3))


def _configs(rng, n):
    out = []
    for _ in range(n):
        c = rng.normal(size=3)
        r = rng.uniform(0.1, 1.0)
        dirn = rng.normal(size=3)
        dirn /= np.linalg.norm(dirn)
        d = r * rng.uniform(1.2, 8.0)
        out.append((c + d * dirn, c, r))
    return out


@pytest.mark.parametrize("order", [9, 16])
def test_coefficients_match_quadrature_over_the_cap(order):
    rng = np.random.default_rng(order)
    lights_c = rng.normal(size=(2, 3))
    radii = np.array([0.4, 0.9])
    le = np.array([[1.0, 0.5, 2.0], [0.3, -1.0, 4.0]])
    pts = lights_c[0] + rng.normal(size=(6, 3)) * 3
    pts[0] = lights_c[1] + [0, 0, 0.95]                       # a big cap (d = 1.06 r)
    pts[1] = lights_c[0] + [0, 0, 400.0]                      # a small one
    got = sphere_sh(pts, lights_c, radii, le, order)
    for i, x in enumerate(pts):
        want = sum(quadrature_coeffs(x, lights_c[k], radii[k], order)[:, None] * le[k] for k in range(2))
        scale = np.abs(want).max()
        np.testing.assert_allclose(got[i], want, rtol=1e-10, atol=1e-10 * scale)
    for x, c, r in _configs(rng, 6):
        want = quadrature_coeffs(x, c, r, order)
        got1 = sphere_sh(x[None], c[None], [r], [[1.0, 1.0, 1.0]], order)[0, :, 1]
        np.testing.assert_allclose(got1, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())


def _fd4(f, x, h):
    """Fourth-order central differences of f (R^3 -> array) at x: array + (3,) [..., xyz]."""
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        cols.append((-f(x + 2 * e) + 8 * f(x + e) - 8 * f(x - e) + f(x - 2 * e)) / (12 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("order", [9, 16])
def test_gradients_match_finite_differences(order):
    rng = np.random.default_rng(100 + order)
    le = np.array([[1.0, 2.0, -0.5]])
    for x, c, r in _configs(rng, 8):
        _, g = sphere_sh_grad(x[None], c[None], [r], le, order)
        d = np.linalg.norm(c - x)
        fd = _fd4(lambda p: sphere_sh(p[None], c[None], [r], le, order)[0], x, 1e-3 * d)
        err = np.abs(g[0] - fd).max() / np.abs(fd).max()
        assert err <= 1e-6, (x, c, r, err)


def test_point_light_matches_basis_and_finite_differences():
    rng = np.random.default_rng(7)
    cen = rng.normal(size=(2, 3))
    inten = np.array([[1.0, 2.0, 3.0], [0.5, 0.0, -1.0]])
    pts = rng.normal(size=(5, 3)) * 2
    c, g = point_sh_grad(pts, cen, inten, 9)
    np.testing.assert_array_equal(c, point_sh(pts, cen, inten, 9))
    for i, x in enumerate(pts):
        want = 0
        for k in range(2):
            v = cen[k] - x
            d = np.linalg.norm(v)
            want = want + sh_basis(9, (v / d)[None])[0][:, None] * inten[k] / d ** 2
        np.testing.assert_allclose(c[i], want, rtol=1e-13, atol=1e-14)
        fd = _fd4(lambda p: point_sh(p[None], cen, inten, 9)[0], x, 1e-4)
        assert np.abs(g[i] - fd).max() <= 1e-6 * np.abs(fd).max()


def _mp_coeffs(x, c, r, order):
    """L_lm / Le at 50 digits: mpmath quadrature of P_l(1 - e) over e in [0, 1 - cos alpha], times Y_lm(w)."""
    v = [mpmath.mpf(float(c[j])) - mpmath.mpf(float(x[j])) for j in range(3)]
    d = mpmath.sqrt(sum(t * t for t in v))
    s = mpmath.mpf(float(r)) / d
    eps = s * s / (1 + mpmath.sqrt(1 - s * s))
    Y = sh_basis_mp(order, [t / d for t in v])
    out = []
    for l in range(order):
        zl = 2 * mpmath.pi * mpmath.quad(lambda e: mpmath.legendre(l, 1 - e), [0, eps])
        out.extend(zl * Y[l * l + l + m] for m in range(-l, l + 1))
    return out


@pytest.mark.parametrize("ratio", [1e-6, 1e-9, 1e-12])
def test_tiny_spheres_match_mpmath(ratio):
    order = 16
    x = np.array([0.3, -0.2, 0.1])
    c = np.array([1.1, 0.7, -0.4])
    r = ratio * np.linalg.norm(c - x)
    le = np.array([[1.0, 2.0, 3.0]])
    got, grad = sphere_sh_grad(x[None], c[None], [r], le, order)
    with mpmath.workdps(50):
        want = np.array([float(t) for t in _mp_coeffs(x, c, r, order)])
    # gradient: central differences of the closed form at 100 digits (it loses ~2 log10(d/r)
    # digits to cancellation near cos(alpha) = 1), step 1e-30: truncation ~1e-60
    with mpmath.workdps(100):
        h = mpmath.mpf("1e-30")
        fd = np.zeros((order * order, 3))
        for j in range(3):
            xp = [mpmath.mpf(float(t)) for t in x]
            xm = list(xp)
            xp[j] += h
            xm[j] -= h
            cp = _mp_coeffs_at(xp, c, r, order)
            cm = _mp_coeffs_at(xm, c, r, order)
            fd[:, j] = [float((a - b) / (2 * h)) for a, b in zip(cp, cm)]
    for l in range(order):
        band = slice(l * l, (l + 1) ** 2)
        scale = np.abs(want[band]).max()
        np.testing.assert_allclose(got[0, band, 2], 3 * want[band], rtol=1e-9, atol=1e-12 * 3 * scale)
        gscale = np.abs(fd[band]).max()
        np.testing.assert_allclose(grad[0, band, 0], fd[band], rtol=1e-9, atol=1e-12 * gscale)


def _mp_coeffs_at(x_mp, c, r, order):
    """As _mp_coeffs for an mpmath receiver point, with the closed form (P_{l-1} - P_{l+1})/(2l+1) at 50 digits."""
    v = [mpmath.mpf(float(c[j])) - x_mp[j] for j in range(3)]
    d = mpmath.sqrt(sum(t * t for t in v))
    mu = mpmath.sqrt(1 - (mpmath.mpf(float(r)) / d) ** 2)
    Y = sh_basis_mp(order, [t / d for t in v])
    out = []
    for l in range(order):
        il = 1 - mu if l == 0 else (mpmath.legendre(l - 1, mu) - mpmath.legendre(l + 1, mu)) / (2 * l + 1)
        out.extend(2 * mpmath.pi * il * Y[l * l + l + m] for m in range(-l, l + 1))
    return out


def test_band_zero_is_radiance_times_solid_angle():
    rng = np.random.default_rng(3)
    le = np.array([[1.0, 2.0, 3.0]])
    for x, c, r in _configs(rng, 10) + [(np.zeros(3), np.array([0, 0, 1e7]), 1.0)]:
        d = np.linalg.norm(c - x)
        s2 = (r / d) ** 2
        omega = 2 * np.pi * s2 / (1 + math.sqrt(1 - s2))       # 2 pi (1 - cos alpha)
        got = sphere_sh(x[None], c[None], [r], le, 4)[0, 0]
        np.testing.assert_allclose(got, le[0] * omega * Y00, rtol=1e-14)


def test_vanishing_radius_tends_to_a_point_light_of_intensity_pi_r2_le():
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(4, 3)) * 2
    cen = np.array([[0.2, 0.1, 0.3]])
    le = np.array([[1.0, 0.5, 2.0]])
    pc, pg = point_sh_grad(pts, cen, le, 9)
    errs = []
    for r in (1e-2, 1e-3, 1e-4):
        c, g = sphere_sh_grad(pts, cen, [r], le, 9)
        scale = np.pi * r * r
        errs.append((np.abs(c / scale - pc).max() / np.abs(pc).max(), np.abs(g / scale - pg).max() / np.abs(pg).max()))
    # the relative difference is O((N r / d)^2): a factor 100 per factor 10 in r
    for (c1, g1), (c2, g2) in zip(errs, errs[1:]):
        assert c2 < c1 / 50 and g2 < g1 / 50
    assert errs[-1][0] < 1e-6 and errs[-1][1] < 1e-6


def test_receivers_on_inside_and_at_the_centre_are_finite():
    cen = np.array([[0.0, 0.0, 0.0]])
    le = np.array([[1.0, 2.0, 3.0]])
    r = 2.0
    pts = np.array([[0, 0, 2.0], [0, 2.0, 0], [0.5, -0.3, 0.2], [0, 0, 0], [1e-300, 0, 0],
                    [0, 0, 2.0 * (1 + 1e-15)], [0, 0, 2.0 * (1 + 1e-9)]])
    for order in (1, 9, 16):
        c, g = sphere_sh_grad(pts, cen, [r], le, order)
        assert np.isfinite(c).all() and np.isfinite(g).all()
        full = np.zeros((order * order, 3))
        full[0] = 4 * np.pi * Y00 * le[0]
        for i in range(5):                           # d <= r: the emitter fills every direction
            np.testing.assert_allclose(c[i], full, atol=1e-15)
            assert not g[i].any()
        # just outside: a hemisphere, band 0 = 2 pi Y00 Le
        np.testing.assert_allclose(c[5, 0], 2 * np.pi * Y00 * le[0], rtol=1e-6)
        np.testing.assert_allclose(c[6, 0], 2 * np.pi * Y00 * le[0], rtol=1e-3)
    # radius 0 adds nothing, even at its centre; a point light at the receiver adds nothing
    c, g = sphere_sh_grad(np.zeros((1, 3)), cen, [0.0], le, 9)
    assert not c.any() and not g.any()
    c, g = point_sh_grad(np.zeros((1, 3)), cen, le, 9)
    assert not c.any() and not g.any()


@pytest.mark.parametrize("axis", [(0, 0, 1), (0, 0, -1), (1, 0, 0), (-1, 0, 0)])
def test_exact_axis_directions(axis):
    w = np.array(axis, dtype=np.float64)
    order = 16
    Y, G = sl.sh_basis_gradient(order, w[None])
    np.testing.assert_allclose(Y[0], scipy_basis(order, w[None])[0], atol=1e-13)
    # tangential derivative along two tangent directions, from the scipy basis
    u, v = _frame(w)
    for t in (u, v):
        h = 1e-4
        def f(a):
            p = np.cos(a) * w + np.sin(a) * t
            return scipy_basis(order, p[None])[0]
        fd = (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)
        np.testing.assert_allclose(G[0] @ t, fd, atol=1e-7 * np.abs(fd).max())
    assert np.abs(G[0] @ w).max() < 1e-13          # tangential
    # the whole sphere-light gradient with the light exactly along the axis
    x = np.array([0.1, -0.2, 0.3])
    c = x + 3.0 * w
    le = np.array([[1.0, 1.0, 1.0]])
    coef, grad = sphere_sh_grad(x[None], c[None], [0.8], le, order)
    assert np.isfinite(grad).all()
    fd = _fd4(lambda p: sphere_sh(p[None], c[None], [0.8], le, order)[0], x, 3e-3)
    assert np.abs(grad[0] - fd).max() <= 1e-6 * np.abs(fd).max()
    np.testing.assert_allclose(coef[0, :, 0], quadrature_coeffs(x, c, 0.8, order), atol=1e-12)


def test_basis_gradient_matches_scipy_at_random_directions():
    rng = np.random.default_rng(11)
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    Y, G = sl.sh_basis_gradient(16, d)
    np.testing.assert_allclose(Y, scipy_basis(16, d), atol=2e-14)
    np.testing.assert_allclose(np.einsum("ncj,nj->nc", G, d), 0, atol=1e-12)


def test_lights_sum_and_chunking_does_not_change_results(monkeypatch):
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(37, 3)) * 3
    cen = rng.normal(size=(3, 3))
    radii = np.array([0.3, 0.0, 0.5])
    le = rng.uniform(0, 2, size=(3, 3))
    c, g = sphere_sh_grad(pts, cen, radii, le, 5)
    c1 = sum(sphere_sh_grad(pts, cen[k:k + 1], radii[k:k + 1], le[k:k + 1], 5)[0] for k in range(3))
    np.testing.assert_allclose(c, c1, rtol=1e-14, atol=1e-15)
    monkeypatch.setattr(sl, "_CHUNK_VALUES", 100)                  # 4 points per chunk
    c2, g2 = sphere_sh_grad(pts, cen, radii, le, 5)
    np.testing.assert_array_equal(c, c2)
    np.testing.assert_array_equal(g, g2)
    # empty inputs
    c, g = sphere_sh_grad(np.zeros((0, 3)), cen, radii, le, 3)
    assert c.shape == (0, 9, 3) and g.shape == (0, 9, 3, 3)
    c = sphere_sh(pts, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), 3)
    assert c.shape == (37, 9, 3) and not c.any()


GOOD = dict(points=np.zeros((2, 3)), centres=np.ones((1, 3)), radii=np.array([0.5]), radiance=np.ones((1, 3)), order=4)


@pytest.mark.parametrize("change, error, match", [
    (dict(order=0), InvalidInputError, "order"),
    (dict(order=17), InvalidInputError, "order"),
    (dict(order=4.0), InvalidTypeError, "order"),
    (dict(order=True), InvalidTypeError, "order"),
    (dict(points=np.zeros((2, 2))), InvalidInputError, "points"),
    (dict(points=np.array([[0, 0, np.nan]])), InvalidInputError, r"points\[0\]"),
    (dict(points=np.zeros((2, 3), dtype=complex)), InvalidTypeError, "points"),
    (dict(centres=np.array([[1, 1, np.inf]])), InvalidInputError, r"centres\[0\]"),
    (dict(radii=np.array([-1.0])), InvalidInputError, r"radii\[0\].*negative"),
    (dict(radii=np.array([np.nan])), InvalidInputError, r"radii\[0\].*not finite"),
    (dict(radii=np.array([0.5, 0.5])), InvalidInputError, "radii must have shape"),
    (dict(radii=np.array(["a"])), InvalidTypeError, "radii"),
    (dict(radiance=np.ones((2, 3))), InvalidInputError, "radiance must have shape"),
    (dict(radiance=np.array([[1, np.nan, 1]])), InvalidInputError, r"radiance\[0\]"),
])
def test_bad_input_is_refused_with_a_named_error(change, error, match):
    args = {**GOOD, **change}
    for fn in (sphere_sh, sphere_sh_grad):
        with pytest.raises(error, match=match):
            fn(args["points"], args["centres"], args["radii"], args["radiance"], args["order"])


@pytest.mark.parametrize("change, error, match", [
    (dict(intensity=np.ones((1, 2))), InvalidInputError, "intensity must have shape"),
    (dict(intensity=np.array([[np.inf, 1, 1]])), InvalidInputError, r"intensity\[0\]"),
    (dict(order=99), InvalidInputError, "order"),
    (dict(points=[[0, 0]]), InvalidInputError, "points"),
])
def test_bad_point_light_input_is_refused(change, error, match):
    args = {**dict(points=np.zeros((2, 3)), centres=np.ones((1, 3)), intensity=np.ones((1, 3)), order=4), **change}
    for fn in (point_sh, point_sh_grad):
        with pytest.raises(error, match=match):
            fn(args["points"], args["centres"], args["intensity"], args["order"])


# --------------------------------------------------------------------------- soft spheres

def soft_quadrature_coeffs(x, centre, radius, order):
    """Integral of Y_lm(omega) / (w.omega) over the cap tan(beta) = r/d about w seen from x: Gauss-Legendre
    in u = log(t), t = w.omega (dt / t = du: the 1/t weight is absorbed), trapezoid in phi."""
    v = centre - x
    d = np.linalg.norm(v)
    w = v / d
    s = radius / d
    mu = 1.0 / math.sqrt(1.0 + s * s)
    lo = -0.5 * math.log1p(s * s)                           # log(mu)
    u, wt = np.polynomial.legendre.leggauss(64)
    u = 0.5 * (u + 1) * (0.0 - lo) + lo
    wt = 0.5 * wt * (0.0 - lo)
    t = np.exp(u)
    nphi = 48
    phi = 2 * np.pi * np.arange(nphi) / nphi
    T, PHI = np.meshgrid(t, phi, indexing="ij")
    W = np.repeat(wt[:, None], nphi, axis=1) * (2 * np.pi / nphi)
    e1, e2 = _frame(w)
    st = np.sqrt((1 - T) * (1 + T))
    om = T[..., None] * w + st[..., None] * (np.cos(PHI)[..., None] * e1 + np.sin(PHI)[..., None] * e2)
    assert mu <= t.min()
    return W.reshape(-1) @ sh_basis(order, om.reshape(-1, 3))


def _soft_configs(rng, n):
    """(receiver, centre, radius) with r/d from 1e-2 to 50 (the disk nearly fills the hemisphere)."""
    out = []
    for _ in range(n):
        c = rng.normal(size=3)
        r = rng.uniform(0.1, 1.0)
        dirn = rng.normal(size=3)
        dirn /= np.linalg.norm(dirn)
        d = r * 10 ** rng.uniform(-1.7, 2.0)
        out.append((c + d * dirn, c, r))
    return out


@pytest.mark.parametrize("order", [1, 4, 9, 16])
def test_soft_coefficients_match_quadrature_of_le_over_t(order):
    rng = np.random.default_rng(200 + order)
    for x, c, r in _soft_configs(rng, 8) + [(np.array([0.0, 0, 0.3]), np.zeros(3), 2.0)]:
        want = soft_quadrature_coeffs(x, c, r, order)
        got = sphere_sh(x[None], c[None], [r], [[1.0, 2.0, -1.0]], order, soft=True)[0]
        for ch, k in enumerate((1.0, 2.0, -1.0)):
            np.testing.assert_allclose(got[:, ch], k * want, rtol=1e-10, atol=1e-10 * np.abs(k * want).max())


@pytest.mark.parametrize("order", [4, 9, 16])
def test_soft_gradients_match_finite_differences(order):
    rng = np.random.default_rng(300 + order)
    le = np.array([[1.0, 2.0, -0.5]])
    for x, c, r in _soft_configs(rng, 8):
        _, g = sphere_sh_grad(x[None], c[None], [r], le, order, soft=True)
        d = np.linalg.norm(c - x)
        fd = _fd4(lambda p: sphere_sh(p[None], c[None], [r], le, order, soft=True)[0], x, 1e-3 * d)
        err = np.abs(g[0] - fd).max() / np.abs(fd).max()
        assert err <= 1e-6, (x, c, r, err)


def _mp_soft_zonal(l_max, s):
    """J_l(mu) = integral_mu^1 P_l(t)/t dt, l < l_max, by mpmath quadrature in e = 1 - t (tan(beta) = s)."""
    mu = 1 / mpmath.sqrt(1 + s * s)
    eps = 1 - mu
    return [mpmath.quad(lambda e: mpmath.legendre(l, 1 - e) / (1 - e), [0, eps]) for l in range(l_max)]


def _mp_soft_coeffs_at(x_mp, c, r, order):
    """L_lm / Le of a soft sphere for an mpmath receiver, from the closed form (J_0 = log(1/mu), J_1 = 1 - mu,
    the recurrence from I_l = (P_{l-1} - P_{l+1})/(2l+1)) at the working precision."""
    v = [mpmath.mpf(float(c[j])) - x_mp[j] for j in range(3)]
    d = mpmath.sqrt(sum(t * t for t in v))
    s = mpmath.mpf(float(r)) / d
    mu = 1 / mpmath.sqrt(1 + s * s)
    I = [1 - mu] + [(mpmath.legendre(l - 1, mu) - mpmath.legendre(l + 1, mu)) / (2 * l + 1) for l in range(1, order)]
    J = [-mpmath.log(mu), 1 - mu]
    for l in range(1, order - 1):
        J.append(((2 * l + 1) * I[l] - l * J[l - 1]) / (l + 1))
    Y = sh_basis_mp(order, [t / d for t in v])
    out = []
    for l in range(order):
        out.extend(2 * mpmath.pi * J[l] * Y[l * l + l + m] for m in range(-l, l + 1))
    return out


@pytest.mark.parametrize("ratio", [1e-6, 1e-9, 0.3, 20.0])
def test_soft_spheres_match_mpmath(ratio):
    """Tiny (and big) soft spheres: coefficients against mpmath quadrature of P_l/t at 50 digits, gradients
    against central differences of the closed form at 100 digits."""
    order = 16
    x = np.array([0.3, -0.2, 0.1])
    c = np.array([1.1, 0.7, -0.4])
    r = ratio * np.linalg.norm(c - x)
    le = np.array([[1.0, 2.0, 3.0]])
    got, grad = sphere_sh_grad(x[None], c[None], [r], le, order, soft=True)
    with mpmath.workdps(50):
        v = [mpmath.mpf(float(c[j])) - mpmath.mpf(float(x[j])) for j in range(3)]
        d = mpmath.sqrt(sum(t * t for t in v))
        J = _mp_soft_zonal(order, mpmath.mpf(float(r)) / d)
        Y = sh_basis_mp(order, [t / d for t in v])
        want = np.array([float(2 * mpmath.pi * J[l] * Y[l * l + l + m]) for l in range(order) for m in range(-l, l + 1)])
    with mpmath.workdps(100):
        h = mpmath.mpf("1e-30")
        fd = np.zeros((order * order, 3))
        for j in range(3):
            xp = [mpmath.mpf(float(t)) for t in x]
            xm = list(xp)
            xp[j] += h
            xm[j] -= h
            cp = _mp_soft_coeffs_at(xp, c, r, order)
            cm = _mp_soft_coeffs_at(xm, c, r, order)
            fd[:, j] = [float((a - b) / (2 * h)) for a, b in zip(cp, cm)]
    for l in range(order):
        band = slice(l * l, (l + 1) ** 2)
        scale = np.abs(want[band]).max()
        np.testing.assert_allclose(got[0, band, 2], 3 * want[band], rtol=1e-10, atol=1e-12 * 3 * scale)
        gscale = np.abs(fd[band]).max()
        np.testing.assert_allclose(grad[0, band, 0], fd[band], rtol=1e-9, atol=1e-12 * gscale)


def test_soft_band_zero_is_pi_log1p_s2_and_the_zonal_recurrence_holds():
    rng = np.random.default_rng(4)
    le = np.array([[1.0, 2.0, 3.0]])
    for x, c, r in _soft_configs(rng, 10) + [(np.zeros(3), np.array([0, 0, 1e7]), 1.0)]:
        s2 = (r / np.linalg.norm(c - x)) ** 2
        got = sphere_sh(x[None], c[None], [r], le, 4, soft=True)[0, 0]
        np.testing.assert_allclose(got, le[0] * math.pi * math.log1p(s2) * Y00, rtol=1e-14)
    # g_l against mpmath over a sweep of s, straight from _soft_cap (relative to the largest g_l)
    s = np.array([1e-9, 1e-4, 0.05, 0.1, 0.3, 1.0, 3.0, 10.0, 1e3, 1e6])
    g, p, mu, sin2 = sl._soft_cap(s, 16)
    with mpmath.workdps(40):
        for i, si in enumerate(s):
            want = np.array([float(2 * mpmath.pi * t) for t in _mp_soft_zonal(16, mpmath.mpf(float(si)))])
            np.testing.assert_allclose(g[i], want, rtol=1e-12, atol=1e-14 * np.abs(want).max())
            np.testing.assert_allclose(mu[i], 1 / math.sqrt(1 + si * si), rtol=1e-15)
            np.testing.assert_allclose(sin2[i], si * si / (1 + si * si), rtol=1e-15)


def test_soft_and_hard_spheres_agree_to_order_s2_and_mix_per_light():
    rng = np.random.default_rng(6)
    pts = rng.normal(size=(5, 3)) * 2 + [0, 0, 6]
    cen = np.zeros((1, 3))
    le = np.array([[1.0, 0.5, 2.0]])
    errs = []
    for r in (1e-1, 1e-2, 1e-3):
        ch, gh = sphere_sh_grad(pts, cen, [r], le, 9)
        cs, gs = sphere_sh_grad(pts, cen, [r], le, 9, soft=True)
        errs.append((np.abs(cs - ch).max() / np.abs(ch).max(), np.abs(gs - gh).max() / np.abs(gh).max()))
    for (c1, g1), (c2, g2) in zip(errs, errs[1:]):
        assert c2 < c1 / 50 and g2 < g1 / 50
    # a soft flag per light: each light as its own call
    cen = rng.normal(size=(3, 3))
    radii = np.array([0.3, 0.4, 0.5])
    les = rng.uniform(0, 2, size=(3, 3))
    soft = np.array([True, False, True])
    c, g = sphere_sh_grad(pts, cen, radii, les, 5, soft=soft)
    c1 = sum(sphere_sh_grad(pts, cen[k:k + 1], radii[k:k + 1], les[k:k + 1], 5, soft=bool(soft[k]))[0] for k in range(3))
    g1 = sum(sphere_sh_grad(pts, cen[k:k + 1], radii[k:k + 1], les[k:k + 1], 5, soft=bool(soft[k]))[1] for k in range(3))
    np.testing.assert_allclose(c, c1, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(g, g1, rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(sphere_sh(pts, cen, radii, les, 5, soft=np.array([1, 0, 1], np.uint8)), c)
    assert not np.array_equal(sphere_sh(pts, cen, radii, les, 5, soft=True), c)


def test_soft_receivers_near_and_at_the_centre_are_finite():
    cen = np.array([[0.0, 0.0, 0.0]])
    le = np.array([[1.0, 2.0, 3.0]])
    pts = np.array([[0, 0, 0.0], [0, 0, 2.0], [0.5, -0.3, 0.2], [1e-300, 0, 0], [0, 1e-9, 0], [0, 0, 1e6]])
    for order in (1, 9, 16):
        c, g = sphere_sh_grad(pts, cen, [2.0], le, order, soft=True)
        assert np.isfinite(c).all() and np.isfinite(g).all()
        assert not c[0].any() and not g[0].any()          # at the centre: nothing
        assert not c[3].any() and not g[3].any()          # (and where d^2 underflows)
        # everywhere else band 0 is pi log1p(s^2) Le Y00: no inside case, no hemisphere limit
        for i in (1, 2, 4, 5):
            s2 = (2.0 / np.linalg.norm(pts[i])) ** 2
            np.testing.assert_allclose(c[i, 0], math.pi * math.log1p(s2) * Y00 * le[0], rtol=1e-13)


@pytest.mark.parametrize("soft, error, match", [
    (np.array([True, False]), InvalidInputError, r"soft must be a bool or have shape \(1,\)"),
    (np.array([2]), InvalidInputError, r"soft\[0\] = 2"),
    (np.array([0.5]), InvalidTypeError, "soft must be a bool"),
    ("yes", InvalidTypeError, "soft must be a bool"),
])
def test_bad_soft_flags_are_refused(soft, error, match):
    for fn in (sphere_sh, sphere_sh_grad):
        with pytest.raises(error, match=match):
            fn(GOOD["points"], GOOD["centres"], GOOD["radii"], GOOD["radiance"], GOOD["order"], soft=soft)


# --------------------------------------------------------------------------- spot lights (cones=)

def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _cone_row(W, spot_size, blend):
    """One cones row from a light's world matrix W (3x3 linear part), spot_size, spot_blend."""
    ch = math.cos(spot_size / 2)
    smooth = math.inf if blend == 0 else 1.0 / ((1.0 - ch) * blend)
    return np.concatenate([np.linalg.inv(W).ravel(), [ch, smooth]])


def _a_independent(x, c, W, spot_size, blend):
    """Cycles' spot attenuation from the light's local direction, solved with the world matrix."""
    local = np.linalg.solve(W, x - c)
    z = -local[2] / math.sqrt(local @ local)
    ch = math.cos(spot_size / 2)
    if blend == 0:
        return 1.0 if z > ch else 0.0
    t = (z - ch) / ((1.0 - ch) * blend)
    return 0.0 if t <= 0 else 1.0 if t >= 1 else 3 * t * t - 2 * t * t * t


def _cone_points(rng, c, W, cos_lo, cos_hi, n, dist=(1.5, 6.0)):
    """Points whose local direction (W^-1 (x - c), normalised) has -z uniform in [cos_lo, cos_hi]."""
    z = rng.uniform(cos_lo, cos_hi, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    st = np.sqrt(1 - z * z)
    local = np.column_stack([st * np.cos(phi), st * np.sin(phi), -z]) * rng.uniform(*dist, n)[:, None]
    return c + local @ W.T


SPOTS = [  # (scale of the world matrix, spot_size, blend)
    ((1.0, 1.0, 1.0), math.radians(60), 0.15),
    ((1.0, 2.5, 0.6), math.radians(75), 1.0),
    ((0.7, 0.4, 1.8), math.radians(150), 0.15),
    ((1.3, 1.0, 0.5), math.radians(40), 0.0),
]


@pytest.mark.parametrize("scale, size, blend", SPOTS)
def test_spot_attenuation_matches_an_independent_implementation(scale, size, blend):
    rng = np.random.default_rng(int(size * 100) + int(blend * 10))
    c = rng.normal(size=3)
    W = _rotation(rng) @ np.diag(scale)
    cone = _cone_row(W, size, blend)
    pts = np.concatenate([rng.normal(size=(40, 3)) * 4 + c, _cone_points(rng, c, W, math.cos(size / 2) - 0.2, 1, 60)])
    a = sl.spot_attenuation(pts, c[None], cone[None])[:, 0]
    want = np.array([_a_independent(x, c, W, size, blend) for x in pts])
    np.testing.assert_allclose(a, want, rtol=1e-12, atol=1e-13)
    assert (a > 0).any() and (a < 1).any() and ((a > 0) & (a < 1)).any() == (blend > 0)
    if blend == 0:
        assert set(np.unique(a)) <= {0.0, 1.0}


@pytest.mark.parametrize("order", [1, 4, 9, 16])
@pytest.mark.parametrize("soft", [False, True])
@pytest.mark.parametrize("scale, size, blend", SPOTS[:3])
def test_spot_gradients_match_finite_differences(scale, size, blend, soft, order):
    rng = np.random.default_rng(order + 7 * soft + int(size * 10))
    c = rng.normal(size=3)
    r = 0.3
    W = _rotation(rng) @ np.diag(scale)
    cone = _cone_row(W, size, blend)[None]
    ch = math.cos(size / 2)
    band = (1 - ch) * blend                          # the z range of the smooth edge
    # in the band (away from its ends, where smoothstep'' jumps), and well inside the cone
    pts = np.concatenate([_cone_points(rng, c, W, ch + 0.1 * band, ch + 0.9 * band, 6),
                          _cone_points(rng, c, W, min(ch + 1.3 * band, 0.5 * (1 + ch + band)), 1, 2)])
    le = np.array([[1.0, 2.0, -0.5]])
    a, ga = sl.spot_attenuation_grad(pts, c[None], cone)
    assert ((a > 0.02) & (a < 0.98)).sum() >= 6
    for x in pts:
        d = np.linalg.norm(c - x)
        _, g = sphere_sh_grad(x[None], c[None], [r], le, order, soft=soft, cones=cone)
        fd = _fd4(lambda p: sphere_sh(p[None], c[None], [r], le, order, soft=soft, cones=cone)[0], x, 1e-4 * d)
        err = np.abs(g[0] - fd).max() / np.abs(fd).max()
        assert err <= 1e-6, (x, err)
        fa = _fd4(lambda p: sl.spot_attenuation(p[None], c[None], cone)[0], x, 1e-4 * d)
        assert np.abs(ga[np.flatnonzero((pts == x).all(1))[0]] - fa).max() <= 1e-6 * max(np.abs(fa).max(), 1 / d)


def test_a_cone_multiplies_values_and_obeys_the_product_rule():
    rng = np.random.default_rng(31)
    c = rng.normal(size=(2, 3))
    W = [_rotation(rng) @ np.diag([1.0, 1.7, 0.8]), _rotation(rng)]
    cones = np.stack([_cone_row(W[0], 1.2, 0.3), _cone_row(W[1], 2.0, 0.5)])
    le = np.array([[1.0, 0.5, 2.0], [-0.3, 1.0, 0.2]])
    radii = np.array([0.4, 0.2])
    soft = np.array([False, True])
    pts = np.concatenate([_cone_points(rng, c[k], W[k], 0.0, 1.0, 15) for k in range(2)])
    for k in range(2):
        sel = slice(k, k + 1)
        c0, g0 = sphere_sh_grad(pts, c[sel], radii[sel], le[sel], 9, soft=soft[sel])
        c1, g1 = sphere_sh_grad(pts, c[sel], radii[sel], le[sel], 9, soft=soft[sel], cones=cones[sel])
        a, ga = sl.spot_attenuation_grad(pts, c[sel], cones[sel])
        np.testing.assert_allclose(c1, a[:, 0, None, None] * c0, rtol=1e-14, atol=0)
        want = a[:, 0, None, None, None] * g0 + c0[..., None] * ga[:, 0, None, None, :]
        np.testing.assert_allclose(g1, want, rtol=1e-13, atol=1e-15 * np.abs(want).max())
    # two spots in one call are the sum of each
    c2, g2 = sphere_sh_grad(pts, c, radii, le, 9, soft=soft, cones=cones)
    parts = [sphere_sh_grad(pts, c[k:k + 1], radii[k:k + 1], le[k:k + 1], 9, soft=soft[k:k + 1],
                            cones=cones[k:k + 1]) for k in range(2)]
    np.testing.assert_allclose(c2, parts[0][0] + parts[1][0], rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(g2, parts[0][1] + parts[1][1], rtol=1e-14, atol=1e-300)


def test_no_cone_rows_give_exactly_the_coneless_result():
    rng = np.random.default_rng(32)
    c = rng.normal(size=(4, 3))
    radii = rng.uniform(0.1, 0.5, 4)
    le = rng.uniform(0, 2, (4, 3))
    soft = np.array([0, 1, 0, 1], bool)
    pts = rng.normal(size=(30, 3)) * 3
    cones = np.zeros((4, 11))
    cones[:, 9] = [-1.0, -1.5, -np.inf, -1.0]
    cones[1, :9] = np.nan                            # (not read)
    cones[3, :9] = np.eye(3).ravel()
    cones[3, 10] = 3.0
    for order in (1, 9):
        want = sphere_sh_grad(pts, c, radii, le, order, soft=soft)
        got = sphere_sh_grad(pts, c, radii, le, order, soft=soft, cones=cones)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    assert np.array_equal(sl.spot_attenuation(pts, c, cones), np.ones((30, 4)))
    assert np.array_equal(sl.spot_attenuation(pts, c, None), np.ones((30, 4)))


@pytest.mark.parametrize("soft", [False, True])
def test_a_hard_edge_gives_zero_or_the_coneless_result(soft):
    rng = np.random.default_rng(33 + soft)
    c = rng.normal(size=3)
    W = _rotation(rng) @ np.diag([1.0, 0.5, 2.0])
    ch = math.cos(0.6)
    pts = _cone_points(rng, c, W, ch - 0.3, 1.0, 40)
    for smooth in (math.inf, 1e100, 1e300):
        cone = np.concatenate([np.linalg.inv(W).ravel(), [ch, smooth]])[None]
        a, ga = sl.spot_attenuation_grad(pts, c[None], cone)
        assert set(np.unique(a)) == {0.0, 1.0} and not ga.any()
        c0, g0 = sphere_sh_grad(pts, c[None], [0.3], [[1.0, 2.0, 3.0]], 9, soft=soft)
        c1, g1 = sphere_sh_grad(pts, c[None], [0.3], [[1.0, 2.0, 3.0]], 9, soft=soft, cones=cone)
        lit = a[:, 0] == 1.0
        assert np.array_equal(c1[lit], c0[lit]) and np.array_equal(g1[lit], g0[lit])
        assert not c1[~lit].any() and not g1[~lit].any()


def test_inside_a_hard_sphere_there_is_no_attenuation():
    c = np.zeros((1, 3))
    cone = _cone_row(np.eye(3), math.radians(30), 0.2)[None]    # along -z
    pts = np.array([[0, 0, 0.5], [0.3, 0, 0], [0, 0, -0.9], [0, 0, 0], [0, 0, 1.5], [0, 0, -1.5]])
    c1, g1 = sphere_sh_grad(pts, c, [1.0], [[1.0, 1.0, 1.0]], 4, cones=cone)
    c0, g0 = sphere_sh_grad(pts, c, [1.0], [[1.0, 1.0, 1.0]], 4)
    assert np.array_equal(c1[:4], c0[:4]) and not g1[:4].any()
    assert not c1[4].any() and not g1[4].any()                 # outside, behind the spot
    assert np.array_equal(c1[5], c0[5]) and np.array_equal(g1[5], g0[5])   # outside, on its axis
    # a soft sphere has no inside: its centre gets nothing, near it the cone applies
    c2, g2 = sphere_sh_grad(pts, c, [1.0], [[1.0, 1.0, 1.0]], 4, soft=True, cones=cone)
    assert np.isfinite(c2).all() and np.isfinite(g2).all()
    assert not c2[[0, 1, 3, 4]].any() and c2[2, 0, 0] > 0


@pytest.mark.parametrize("row, match", [
    (dict(shape=(1, 10)), r"cones must have shape \(1, 11\)"),
    (dict(at=9, value=np.nan), r"cones\[0\]: cos_half = nan"),
    (dict(at=9, value=1.5), r"cones\[0\]: cos_half = 1.5 is not in \[-1, 1\]"),
    (dict(at=4, value=np.nan), r"cones\[0\]: matrix .* is not finite"),
    (dict(at=0, value=np.inf), r"cones\[0\]: matrix .* is not finite"),
    (dict(zero=True), r"cones\[0\]: matrix is zero"),
    (dict(at=10, value=0.0), r"cones\[0\]: smooth = 0.0 is not > 0"),
    (dict(at=10, value=-2.0), r"cones\[0\]: smooth = -2.0"),
    (dict(at=10, value=np.nan), r"cones\[0\]: smooth = nan"),
])
def test_bad_cones_are_refused(row, match):
    cone = _cone_row(np.eye(3), 1.0, 0.2)[None]
    if "shape" in row:
        cone = np.zeros(row["shape"])
    elif row.get("zero"):
        cone[0, :9] = 0.0
    else:
        cone[0, row["at"]] = row["value"]
    for fn in (sphere_sh, sphere_sh_grad):
        with pytest.raises(InvalidInputError, match=match):
            fn(GOOD["points"], GOOD["centres"], GOOD["radii"], GOOD["radiance"], GOOD["order"], cones=cone)
    with pytest.raises(InvalidInputError, match=match):
        sl.spot_attenuation(GOOD["points"], GOOD["centres"], cone)
    with pytest.raises(InvalidTypeError, match="cones"):
        sphere_sh(GOOD["points"], GOOD["centres"], GOOD["radii"], GOOD["radiance"], 4, cones=[["a"] * 11])
