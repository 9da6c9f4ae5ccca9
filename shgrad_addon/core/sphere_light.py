"""SH lighting of uniformly emitting spheres (and their radius-0 limit, point
lights), with analytic spatial gradients. Pure float64 numpy.

Conventions are those of sh_eval (MATH.md section 1): real orthonormal SH
without the Condon-Shortley phase, flat index l*l + l + m, coefficients of the
incident radiance over the whole sphere of directions (no horizon clipping),
coeffs (M, N*N, 3) [point, coefficient, rgb] and grads (M, N*N, 3, 3)
[point, coefficient, rgb, xyz], summed over lights.

Sphere (centre c, radius r, radiance Le) seen from x: d = |c - x|,
w = (c - x)/d, sin(alpha) = s = r/d, mu = cos(alpha) = sqrt((1 - s)(1 + s)).
The incident radiance is Le on the cap {omega : w.omega >= mu}, 0 elsewhere.
By Funk-Hecke, the projection of a zonal function f(w.omega) onto Y_lm is
Y_lm(w) * 2 pi * integral_{-1}^{1} f(t) P_l(t) dt, so

    L_lm(x) = Le * g_l(mu) * Y_lm(w),   g_l(mu) = 2 pi * I_l(mu),
    I_l(mu) = integral_mu^1 P_l(t) dt = 1 - mu (l = 0),
              (P_{l-1}(mu) - P_{l+1}(mu)) / (2l + 1) (l >= 1).

Band 0 is Le * (solid angle 2 pi (1 - mu)) * Y_00. For small caps,
eps = 1 - mu = s^2 / (1 + mu) (no cancellation) and I_l is evaluated as the
exact polynomial  I_l = sum_k (-1)^k C(l,k) C(l+k,k) eps^(k+1) / (2^k (k+1)),
which follows from P_l(1 - e) = 2F1(-l, l+1; 1; e/2).

Gradient (grad d = -w, dw/dx = -(I - w w^T)/d, d mu/dd = s^2/(d mu),
dg_l/dmu = -2 pi P_l(mu)):

    dL_lm/dx = Le * [ 2 pi P_l(mu) s^2/(d mu) * Y_lm(w) * w
                      - g_l(mu)/d * (I - w w^T) grad Y_lm(w) ].

grad Y_lm is the gradient of the polynomial extension
Y_lm = k_lm Q_l^m(z) Re/Im (x + i y)^m with Q_l^m = d^m P_l / dz^m, so
dQ_l^m/dz = Q_l^{m+1}: no angles, no division, exact at the poles.

Receivers inside or on the sphere (d <= r, also d = 0) see the emitter in
every direction: L_00 = Le * 4 pi * Y_00, every other coefficient 0, gradient
0. This matches Cycles' sphere lights (kernel/light/point.h samples the whole
sphere when d^2 <= r^2). Note that L is discontinuous at d = r (hemisphere
from outside, full sphere inside) and its gradient grows like
1/sqrt(d - r) just outside. A sphere of radius 0 contributes nothing.

Soft spheres (soft=True; Cycles' default "Soft Falloff" of a point light): the
light is a disk of radius r facing the receiver, and its directions carry
radiance Le / cos(theta), theta measured from w. So the incident radiance is
the zonal function Le / t of t = w.omega on the cap tan(beta) = s = r/d,
mu = cos(beta) = 1/sqrt(1 + s^2), and

    L_lm(x) = Le * g_l(mu) * Y_lm(w),   g_l(mu) = 2 pi * J_l(mu),
    J_l(mu) = integral_mu^1 P_l(t)/t dt:
    J_0 = log(1/mu) = log1p(s^2)/2,  J_1 = 1 - mu = s^2 / (q (q + 1)), q = sqrt(1 + s^2),
    J_{l+1} = ((2l + 1) I_l(mu) - l J_{l-1}) / (l + 1)

(integrate (2l + 1) t P_l = (l + 1) P_{l+1} + l P_{l-1} divided by t over
[mu, 1]); with I_l from the polynomial in eps for small caps, the recurrence
keeps ~1e-15 relative accuracy from s = 1e-9 to s = 1e4 (its homogeneous
factor l/(l + 1) < 1 damps errors, and (2l + 1) I_l - l J_{l-1} cancels at
most a factor ~2). Gradient (d mu/dd = s^2 mu^3 / d, dg_l/dmu = -2 pi P_l(mu)/mu):

    dL_lm/dx = Le * [ 2 pi P_l(mu) s^2 mu^2 / d * Y_lm(w) * w
                      - g_l(mu)/d * (I - w w^T) grad Y_lm(w) ].

There is no inside: any d > 0 sees a cap below 90 degrees (band 0 grows like
log(r/d) as d -> 0); a receiver at the centre (d = 0) gets nothing. For small s
a soft sphere and a hard one agree to O(s^2) relative: both tend to the point
light of intensity pi r^2 Le.

Point light of intensity I (radiance integrated over the emitter's projected
area, so a small sphere is a point light with I = pi r^2 Le): the incident
radiance is (I/d^2) delta(omega - w), so

    L_lm = I/d^2 * Y_lm(w),
    dL_lm/dx = I/d^3 * [ 2 Y_lm(w) w - (I - w w^T) grad Y_lm(w) ].

At d = 0 (the receiver is at the point light) the point light contributes 0.

Spot lights (cones=, one row of 11 numbers per sphere: M row-major (9),
cos_half, smooth) are a sphere times Cycles' spot attenuation
(intern/cycles/kernel/light/spot.h), evaluated at the direction from the
centre to the receiver:

    a(x) = smoothstep((z - cos_half) * smooth),  smoothstep(u) = u^2 (3 - 2u) on [0, 1]
           (0 below, 1 above),   z = -q_z / |q|,   q = M (x - c),

M the inverse of the light object's world matrix's linear part (the light
shines along its local -Z; a non-uniform scale gives an elliptical cone),
cos_half = cos(spot_size / 2), smooth = 1 / ((1 - cos_half) spot_blend), +inf
for blend 0: a hard edge, a = 1 where z > cos_half, else 0 (smooth >= 1e100 is
taken as +inf too: the band of the smooth edge is then below z's rounding).
Cycles evaluates a at each sampled point of the light's disk; using the centre
is an error of order r/d. The coefficients and gradients become

    a S,   grad(a S) = a grad S + S grad a,   grad a = smoothstep'(u) smooth grad z,
    grad z = -M^T (e_z / |q| - q q_z / |q|^3),

with grad a = 0 for a hard edge (the caller treats the discontinuity). Inside a
hard sphere (d <= r) Cycles applies no attenuation: a = 1 there. A receiver with
q = 0 (at the centre, or in a singular M's null space) gets a = 0. A row whose
cos_half <= -1 has no cone (a = 1 exactly; its M and smooth are not read).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from ._arrays import real_array, xyz_array
from .errors import InvalidInputError, InvalidTypeError

MAX_ORDER = 16

# Below this 1 - cos(alpha) the cap integrals come from the polynomial in eps
# (terms bounded by (l(l+1) eps/2)^k/k!^2: no cancellation worth speaking of);
# above it Bonnet's recurrence loses at most ~1e-14 relative to eps.
_SERIES_EPS = 1e-2

# A cone's smooth at or above this is a hard edge (smooth = +inf): the smooth band is then
# narrower than z's rounding, and grad a would overflow.
SPOT_SMOOTH_HARD = 1e100

# Temporaries per chunk are a few times this many float64 values per light.
_CHUNK_VALUES = 1 << 18


# --------------------------------------------------------------------------- basis

def sh_basis_gradient(order: int, directions) -> tuple[np.ndarray, np.ndarray]:
    """Y (M, N*N) and the tangential gradient grad Y (M, N*N, 3) at unit directions (M, 3).

    The gradient is the surface gradient on the unit sphere (orthogonal to
    the direction), so d/dx Y(w(x)) = (dw/dx)^T grad Y. Stable at w = +-z.
    """
    w = np.asarray(directions, dtype=np.float64)
    Y, G = _basis_grad_t(int(order), w)
    return Y.T.copy(), G.transpose(2, 1, 0).copy()


def _basis_grad_t(order: int, w: np.ndarray, want_grad: bool = True):
    """Y (N*N, M) and tangential grad Y (3, N*N, M) (None unless want_grad): the transposed layout,
    contiguous per coefficient."""
    x, y, z = w[:, 0], w[:, 1], w[:, 2]
    n = x.shape[0]
    nc = order * order
    Y = np.empty((nc, n))
    G = np.empty((3, nc, n)) if want_grad else None
    # Q[m][l - m] = d^m P_l/dz^m (z), polynomial, positive at z = 1; the recurrence of basis.py.
    Q = []
    pmm = np.ones_like(z)
    for m in range(order):
        if m > 0:
            pmm = pmm * (2 * m - 1)
        col = [pmm]
        p_prev, p_cur = np.zeros_like(z), pmm
        for l in range(m + 1, order):
            p_prev, p_cur = p_cur, ((2 * l - 1) * z * p_cur - (l + m - 1) * p_prev) / (l - m)
            col.append(p_cur)
        Q.append(col)
    # C[m] + i S[m] = (x + i y)^m
    C, S = [np.ones_like(x)], [np.zeros_like(x)]
    for m in range(1, order):
        C.append(x * C[-1] - y * S[-1])
        S.append(x * S[-1] + y * C[-2])
    zero = np.zeros_like(z)
    for l in range(order):
        for m in range(l + 1):
            k = math.sqrt((2 * l + 1) / (4 * math.pi) / math.prod(range(l - m + 1, l + m + 1)))
            q = Q[m][l - m]
            qz = Q[m + 1][l - m - 1] if m < l else zero
            i0 = l * l + l
            if m == 0:
                Y[i0] = k * q
                if not want_grad:
                    continue
                G[0, i0] = 0.0
                G[1, i0] = 0.0
                G[2, i0] = k * qz
                continue
            k *= math.sqrt(2.0)
            kq = k * q
            Y[i0 + m] = kq * C[m]
            Y[i0 - m] = kq * S[m]
            if not want_grad:
                continue
            kqm = kq * m
            G[0, i0 + m] = kqm * C[m - 1]
            G[1, i0 + m] = -kqm * S[m - 1]
            G[2, i0 + m] = k * qz * C[m]
            G[0, i0 - m] = kqm * S[m - 1]
            G[1, i0 - m] = kqm * C[m - 1]
            G[2, i0 - m] = k * qz * S[m]
    if not want_grad:
        return Y, None
    # tangential part: G - w (w . G)
    radial = G[0] * x + G[1] * y + G[2] * z
    G[0] -= radial * x
    G[1] -= radial * y
    G[2] -= radial * z
    return Y, G


# --------------------------------------------------------------------------- cap integrals

@functools.lru_cache(maxsize=None)
def _series_matrix(order: int) -> np.ndarray:
    """A[k, l] with I_l(1 - eps) = sum_k A[k, l] eps^(k+1), k = 0..order-1 (exact polynomial)."""
    A = np.zeros((order, order))
    for l in range(order):
        for k in range(l + 1):
            A[k, l] = (-1) ** k * math.comb(l, k) * math.comb(l + k, k) / (2.0 ** k * (k + 1))
    return A


def _cap(s: np.ndarray, order: int):
    """For sin(alpha) = s in [0, 1): g_l = 2 pi I_l(mu) (n, order), P_l(mu) (n, order), mu (n,)."""
    mu = np.sqrt((1.0 - s) * (1.0 + s))
    eps = s * s / (1.0 + mu)
    I, P = _cap_integrals(mu, eps, order)
    return 2.0 * np.pi * I.T, P[:order].T, mu


def _soft_cap(s: np.ndarray, order: int):
    """For tan(beta) = s >= 0 (the soft sphere's disk): g_l = 2 pi J_l(mu) (n, order),
    P_l(mu) (n, order), mu = cos(beta) (n,) and s^2 mu^2 = sin^2(beta) (n,)."""
    lo = s <= 1.0
    sl = np.where(lo, s, 1.0)                 # the branch for s <= 1 ...
    t = 1.0 / np.where(lo, 1.0, s)            # ... and 1/s for s > 1 (nothing overflows)
    q = np.sqrt(1.0 + sl * sl)
    qt = np.sqrt(1.0 + t * t)
    mu = np.where(lo, 1.0 / q, t / qt)
    eps = np.where(lo, sl * sl / (q * (q + 1.0)), 1.0 - mu)   # (1 - mu >= 0.29 for s > 1)
    sin2 = np.where(lo, sl * sl / (1.0 + sl * sl), 1.0 / (1.0 + t * t))
    I, P = _cap_integrals(mu, eps, order)
    J = np.empty_like(I)
    J[0] = np.where(lo, 0.5 * np.log1p(sl * sl), 0.5 * np.log1p(t * t) - np.log(t))
    if order > 1:
        J[1] = eps
    for l in range(1, order - 1):
        J[l + 1] = ((2 * l + 1) * I[l] - l * J[l - 1]) / (l + 1)
    return 2.0 * np.pi * J.T, P[:order].T, mu, sin2


def _cap_integrals(mu: np.ndarray, eps: np.ndarray, order: int):
    """I_l = integral_mu^1 P_l(t) dt (order, n) for eps = 1 - mu, and P_0..P_order at mu (order + 1, n)."""
    # Bonnet's recurrence, P_0 .. P_order
    P = np.empty((order + 1, mu.shape[0]))
    P[0] = 1.0
    P[1] = mu
    for l in range(2, order + 1):
        P[l] = ((2 * l - 1) * mu * P[l - 1] - (l - 1) * P[l - 2]) / l
    I = np.empty((order, mu.shape[0]))
    I[0] = eps
    for l in range(1, order):
        I[l] = (P[l - 1] - P[l + 1]) / (2 * l + 1)
    small = eps < _SERIES_EPS
    if small.any():
        e = eps[small]
        powers = np.empty((e.shape[0], order))
        powers[:, 0] = e
        for k in range(1, order):
            powers[:, k] = powers[:, k - 1] * e
        I[:, small] = (powers @ _series_matrix(order)).T
    return I, P


def cap_zonal_coefficients(sin_half_angle, order: int) -> np.ndarray:
    """g_l = 2 pi integral_{cos alpha}^1 P_l(t) dt, shape (n, order), for caps of
    half-angle alpha with sin(alpha) = sin_half_angle in [0, 1] (cos alpha >= 0).
    The SH coefficients of radiance 1 on the cap about w are g_l Y_lm(w)."""
    s = np.atleast_1d(np.asarray(sin_half_angle, dtype=np.float64))
    if s.ndim != 1 or not np.all((s >= 0) & (s <= 1)):
        raise InvalidInputError("sin_half_angle must be values in [0, 1]")
    return _cap(s, _check_order(order))[0]


# --------------------------------------------------------------------------- validation

def _check_order(order) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise InvalidTypeError(f"order must be an int (number of SH bands), got {type(order).__name__}")
    if not 1 <= int(order) <= MAX_ORDER:
        raise InvalidInputError(f"order must be the number of SH bands, 1..{MAX_ORDER}, got {order}")
    return int(order)


def _check_rgb(value, name: str, k: int) -> np.ndarray:
    arr = real_array(value, name)
    if arr.shape != (k, 3):
        raise InvalidInputError(f"{name} must have shape ({k}, 3), one RGB row per light, got {arr.shape}")
    return xyz_array(arr, name)     # (names the first non-finite row)


def _check_soft(soft, k: int) -> np.ndarray:
    """soft: a bool for every light, or one per light ((k,) bool, or integers 0/1)."""
    if isinstance(soft, (bool, np.bool_)):
        return np.full(k, bool(soft))
    arr = np.asarray(soft)
    if arr.dtype.kind not in "biu":
        raise InvalidTypeError(f"soft must be a bool or a bool array, got dtype {arr.dtype}")
    if arr.shape != (k,):
        raise InvalidInputError(f"soft must be a bool or have shape ({k},), one per centre, got {arr.shape}")
    bad = np.flatnonzero((arr != 0) & (arr != 1))
    if bad.size:
        raise InvalidInputError(f"soft[{int(bad[0])}] = {arr[bad[0]]} is not a bool (0 or 1)")
    return arr.astype(bool)


def _check_cones(cones, k: int):
    """cones: None, or (k, 11) rows M (row-major 9), cos_half, smooth. Returns None or a
    float64 (k, 11) copy in which rows without a cone (cos_half <= -1) have cos_half = -inf."""
    if cones is None:
        return None
    arr = real_array(cones, "cones").copy()
    if arr.shape != (k, 11):
        raise InvalidInputError(f"cones must have shape ({k}, 11), one row (M row-major, cos_half, smooth) "
                                f"per centre, got {arr.shape}")
    for i in range(k):
        ch, sm = arr[i, 9], arr[i, 10]
        if np.isnan(ch) or ch > 1.0:
            raise InvalidInputError(f"cones[{i}]: cos_half = {ch} is not in [-1, 1] (<= -1: no cone)")
        if ch <= -1.0:
            arr[i, 9] = -np.inf
            continue
        m = arr[i, :9]
        if not np.isfinite(m).all():
            raise InvalidInputError(f"cones[{i}]: matrix {m.tolist()} is not finite")
        if not np.any(m != 0):
            raise InvalidInputError(f"cones[{i}]: matrix is zero")
        if not sm > 0.0:
            raise InvalidInputError(f"cones[{i}]: smooth = {sm} is not > 0 (+inf: a hard edge)")
    return arr


def _spot_one(x, c, cone, want_grad):
    """Spot attenuation a (n,) of one cone row at points x (n, 3), and grad a (n, 3) or None."""
    n = x.shape[0]
    if not cone[9] > -1.0:
        return np.ones(n), (np.zeros((n, 3)) if want_grad else None)
    M = cone[:9].reshape(3, 3)
    cos_half, smooth = float(cone[9]), float(cone[10])
    q = (x - c[None, :]) @ M.T
    nq = np.sqrt(np.einsum("ij,ij->i", q, q))
    pos = nq > 0
    nq_s = np.where(pos, nq, 1.0)
    z = np.where(pos, -q[:, 2] / nq_s, -np.inf)
    hard = smooth >= SPOT_SMOOTH_HARD
    if hard:
        a = np.where(z > cos_half, 1.0, 0.0)
    else:
        u = np.clip((z - cos_half) * smooth, 0.0, 1.0)
        a = u * u * (3.0 - 2.0 * u)
    if not want_grad:
        return a, None
    if hard:
        return a, np.zeros((n, 3))
    # grad z = -M^T (e_z/|q| - q q_z/|q|^3), from the unit q/|q| (no |q|^3 to underflow)
    qh = q / nq_s[:, None]
    t = -qh * (qh[:, 2] / nq_s)[:, None]
    t[:, 2] += 1.0 / nq_s
    gz = -(t @ M)
    da = np.where(pos, 6.0 * u * (1.0 - u) * smooth, 0.0)
    return a, gz * da[:, None]


def spot_attenuation(points, centres, cones) -> np.ndarray:
    """Cycles' spot attenuation a (M, K) of cones (K, 11) (M row-major, cos_half, smooth) about
    centres (K, 3) at points (M, 3), taken at the direction from the centre (module docstring).
    Rows with cos_half <= -1 have no cone: a = 1."""
    pts = xyz_array(points, "points")
    cen = xyz_array(centres, "centres")
    cn = _check_cones(cones, cen.shape[0])
    if cn is None:
        return np.ones((pts.shape[0], cen.shape[0]))
    return np.stack([_spot_one(pts, cen[j], cn[j], False)[0] for j in range(cen.shape[0])], axis=1) \
        if cen.shape[0] else np.ones((pts.shape[0], 0))


def spot_attenuation_grad(points, centres, cones) -> tuple[np.ndarray, np.ndarray]:
    """(a (M, K), grad a (M, K, 3)) of spot_attenuation; grad a = 0 for a hard edge."""
    pts = xyz_array(points, "points")
    cen = xyz_array(centres, "centres")
    K = cen.shape[0]
    cn = _check_cones(cones, K)
    a = np.ones((pts.shape[0], K))
    g = np.zeros((pts.shape[0], K, 3))
    if cn is not None:
        for j in range(K):
            a[:, j], g[:, j] = _spot_one(pts, cen[j], cn[j], True)
    return a, g


def _check_sphere_args(points, centres, radii, radiance, order, soft=False):
    n = _check_order(order)
    pts = xyz_array(points, "points")
    cen = xyz_array(centres, "centres")
    k = cen.shape[0]
    rad = real_array(radii, "radii")
    if rad.shape != (k,):
        raise InvalidInputError(f"radii must have shape ({k},), one per centre, got {rad.shape}")
    bad = np.flatnonzero(~np.isfinite(rad))
    if bad.size:
        raise InvalidInputError(f"radii[{int(bad[0])}] = {rad[bad[0]]} is not finite")
    neg = np.flatnonzero(rad < 0)
    if neg.size:
        raise InvalidInputError(f"radii[{int(neg[0])}] = {rad[neg[0]]} is negative")
    le = _check_rgb(radiance, "radiance", k)
    return pts, cen, rad, le, n, _check_soft(soft, k)


# --------------------------------------------------------------------------- kernels

def _chunks(m: int, order: int):
    step = max(1, _CHUNK_VALUES // (order * order))
    for a in range(0, m, step):
        yield slice(a, min(m, a + step))


def _frame(x: np.ndarray, c: np.ndarray):
    v = c[None, :] - x
    d = np.sqrt(np.einsum("ij,ij->i", v, v))
    pos = d > 0
    d_safe = np.where(pos, d, 1.0)
    w = v / d_safe[:, None]
    w[~pos] = (0.0, 0.0, 1.0)
    return d, d_safe, pos, w


def _sphere_one(x, c, r, order, want_grad, soft=False, cone=None):
    """Per unit radiance: coefficient part (N*N, n) and gradient part (3, N*N, n) or None;
    times the spot attenuation of `cone` (an (11,) row, or None)."""
    if soft:
        coef, G, inside = (*_soft_sphere_one(x, c, r, order, want_grad), None)
    else:
        coef, G, inside = _hard_sphere_one(x, c, r, order, want_grad)
    if cone is None or not cone[9] > -1.0:
        return coef, G
    a, ga = _spot_one(x, c, cone, want_grad)
    if inside is not None:            # inside a hard sphere Cycles does not attenuate
        a[inside] = 1.0
        if want_grad:
            ga[inside] = 0.0
    if want_grad:
        G *= a
        for j in range(3):
            G[j] += coef * ga[:, j]
    coef *= a
    return coef, G


def _hard_sphere_one(x, c, r, order, want_grad):
    """_sphere_one for a hard sphere, without a cone; also the mask of receivers inside."""
    d, d_safe, pos, w = _frame(x, c)
    inside = ~pos | (r >= d)
    s = np.where(inside, 0.0, r / d_safe)
    inside |= s >= 1.0          # r/d rounds to 1: the cap is a hemisphere or more
    s[inside] = 0.0
    g, p, mu = _cap(s, order)
    g[inside, 0] = 4.0 * np.pi
    g[inside, 1:] = 0.0
    band = np.repeat(np.arange(order), 2 * np.arange(order) + 1)
    Y, G = _basis_grad_t(order, w, want_grad)
    gb = g.T[band]                       # (N*N, n)
    coef = gb * Y
    if not want_grad:
        return coef, None, inside
    # direction term -g_l/d (I - w w^T) grad Y  (G is already tangential)
    gb /= -d_safe
    G *= gb
    # half-angle term 2 pi P_l(mu) s^2/(d mu) Y w
    h = 2.0 * np.pi * p * np.where(inside, 0.0, s * s / (d_safe * np.where(inside, 1.0, mu)))[:, None]
    hy = h.T[band]
    hy *= Y
    for j in range(3):
        G[j] += hy * w[:, j]
    if inside.any():
        G[:, :, inside] = 0.0
    return coef, G, inside


def _soft_sphere_one(x, c, r, order, want_grad):
    """_sphere_one for a soft sphere (the disk facing x, radiance Le / cos theta)."""
    d, d_safe, pos, w = _frame(x, c)
    s = np.where(pos, r / d_safe, 0.0)
    g, p, _, sin2 = _soft_cap(s, order)
    g[~pos] = 0.0                          # at the centre: nothing
    band = np.repeat(np.arange(order), 2 * np.arange(order) + 1)
    Y, G = _basis_grad_t(order, w, want_grad)
    gb = g.T[band]
    coef = gb * Y
    if not want_grad:
        return coef, None
    gb /= -d_safe
    G *= gb
    # half-angle term 2 pi P_l(mu) s^2 mu^2 / d * Y w
    h = 2.0 * np.pi * p * np.where(pos, sin2 / d_safe, 0.0)[:, None]
    hy = h.T[band]
    hy *= Y
    for j in range(3):
        G[j] += hy * w[:, j]
    return coef, G


def _point_one(x, c, order, want_grad):
    d, d_safe, pos, w = _frame(x, c)
    Y, G = _basis_grad_t(order, w, want_grad)
    inv2 = np.where(pos, 1.0 / (d_safe * d_safe), 0.0)
    coef = Y * inv2
    if not want_grad:
        return coef, None
    inv3 = inv2 / d_safe
    grad = (2.0 * Y)[None] * w.T[:, None, :] - G
    grad *= inv3
    return coef, grad


def _accumulate(m, order, want_grad, per_light):
    """Sums per_light(slice) -> iterable of (coef (N*N, n), grad (3, N*N, n), rgb (3,)) into the outputs."""
    nc = order * order
    coeffs = np.empty((m, nc, 3))
    grads = np.empty((m, nc, 3, 3)) if want_grad else None
    for sl in _chunks(m, order):
        c_out = coeffs[sl]
        g_out = grads[sl] if want_grad else None
        first = True
        for coef, grad, rgb in per_light(sl):
            ct = coef.T[:, :, None]                       # (n, N*N, 1)
            if first:
                np.multiply(ct, rgb, out=c_out)
            else:
                c_out += ct * rgb
            if want_grad:
                gt = np.ascontiguousarray(grad.transpose(2, 1, 0))[:, :, None, :]   # (n, N*N, 1, 3 xyz)
                if first:
                    np.multiply(gt, rgb[:, None], out=g_out)
                else:
                    g_out += gt * rgb[:, None]
            first = False
        if first:                                         # no lights
            c_out.fill(0.0)
            if want_grad:
                g_out.fill(0.0)
    return coeffs, grads


def _sphere(points, centres, radii, radiance, order, want_grad, soft=False, cones=None):
    pts, cen, rad, le, n, soft = _check_sphere_args(points, centres, radii, radiance, order, soft)
    cn = _check_cones(cones, cen.shape[0])
    lights = [j for j in range(cen.shape[0]) if rad[j] > 0 and np.any(le[j] != 0)]

    def per_light(sl):
        for j in lights:
            coef, grad = _sphere_one(pts[sl], cen[j], float(rad[j]), n, want_grad, bool(soft[j]),
                                     None if cn is None else cn[j])
            yield coef, grad, le[j]

    return _accumulate(pts.shape[0], n, want_grad, per_light)


def _point(points, centres, intensity, order, want_grad):
    n = _check_order(order)
    pts = xyz_array(points, "points")
    cen = xyz_array(centres, "centres")
    inten = _check_rgb(intensity, "intensity", cen.shape[0])
    lights = [j for j in range(cen.shape[0]) if np.any(inten[j] != 0)]

    def per_light(sl):
        for j in lights:
            coef, grad = _point_one(pts[sl], cen[j], n, want_grad)
            yield coef, grad, inten[j]

    return _accumulate(pts.shape[0], n, want_grad, per_light)


# --------------------------------------------------------------------------- public API

def sphere_sh(points, centres, radii, radiance, order: int, soft=False, cones=None) -> np.ndarray:
    """SH coefficients (M, N*N, 3) of uniformly emitting spheres at `points` (M, 3).

    centres (K, 3), radii (K,) >= 0, radiance (K, 3) RGB (W sr^-1 m^-2, may be
    negative), order = N bands (1..16). Summed over lights. soft: a bool, or
    (K,) bools: a soft sphere is Cycles' "Soft Falloff" point light (a disk of
    radius r facing the receiver, radiance Le / cos theta). See the module
    docstring for the formulas and for receivers inside a sphere. cones: None, or
    (K, 11) rows (M row-major (9), cos_half, smooth): spot lights, each sphere times
    Cycles' spot attenuation (spot_attenuation; cos_half <= -1: no cone).
    """
    return _sphere(points, centres, radii, radiance, order, False, soft, cones)[0]


def sphere_sh_grad(points, centres, radii, radiance, order: int, soft=False,
                   cones=None) -> tuple[np.ndarray, np.ndarray]:
    """(coeffs (M, N*N, 3), grads (M, N*N, 3, 3) [point, coefficient, rgb, xyz]) of spheres, as sphere_sh."""
    return _sphere(points, centres, radii, radiance, order, True, soft, cones)


def point_sh(points, centres, intensity, order: int) -> np.ndarray:
    """SH coefficients (M, N*N, 3) of point lights of RGB intensity (K, 3) (W sr^-1 per channel):
    L_lm = I / d^2 * Y_lm(w). A sphere of radius r and radiance Le tends to intensity pi r^2 Le."""
    return _point(points, centres, intensity, order, False)[0]


def point_sh_grad(points, centres, intensity, order: int) -> tuple[np.ndarray, np.ndarray]:
    """(coeffs (M, N*N, 3), grads (M, N*N, 3, 3)) of point lights, as point_sh."""
    return _point(points, centres, intensity, order, True)
