"""Geometry helpers shared by the oracle, accuracy and stability tests."""

import math

import numpy as np
from scipy.special import eval_legendre

from .ref64 import newell_normal, rotation_matrix
from .sh import sh_basis

__all__ = [
    "random_rotation", "place_polygon", "l_shape_2d", "star_2d", "regular_2d",
    "random_convex_2d", "random_light", "lit_side_point", "biot_savart_grad_omega",
    "hemisphere_l0", "sh_rotation_matrix", "fd_gradient", "rotation_matrix",
    "relerr",
]


def relerr(a, b):
    """||a - b|| / ||b|| over all entries (Frobenius); inf if b == 0 != a."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    nb = np.linalg.norm(b)
    na = np.linalg.norm(a - b)
    if nb == 0:
        return 0.0 if na == 0 else math.inf
    return float(na / nb)


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def place_polygon(P2, center, R, scale=1.0):
    """2D polygon (E,2) in the local xy plane -> 3D: center + scale * R @ (x, y, 0).
    A counter-clockwise P2 gets Newell normal R[:, 2]."""
    P2 = np.asarray(P2, dtype=np.float64)
    P3 = np.concatenate([P2, np.zeros((len(P2), 1))], axis=1) * scale
    return np.asarray(center, dtype=np.float64) + P3 @ np.asarray(R).T


def regular_2d(E, radius=1.0, phase=0.0):
    t = phase + 2 * math.pi * np.arange(E) / E
    return radius * np.stack([np.cos(t), np.sin(t)], axis=1)


def l_shape_2d(a=1.0, b=0.45):
    """Counter-clockwise L-shape with a reflex vertex; bounding box [-a/2, a/2]^2."""
    h = a / 2
    return np.array([[-h, -h], [h, -h], [h, -h + b], [-h + b, -h + b], [-h + b, h], [-h, h]])


def star_2d(k=5, r_out=1.0, r_in=0.4, phase=0.1):
    t = phase + math.pi * np.arange(2 * k) / k
    r = np.where(np.arange(2 * k) % 2 == 0, r_out, r_in)
    return np.stack([r * np.cos(t), r * np.sin(t)], axis=1)


def random_convex_2d(rng, E, radius=1.0):
    t = np.sort(rng.uniform(0, 2 * math.pi, E))
    rr = radius * rng.uniform(0.6, 1.0, E)
    P = np.stack([rr * np.cos(t), rr * np.sin(t)], axis=1)
    # convex hull order is guaranteed by sorting angles only for star-shaped
    # sets; take the hull explicitly
    from scipy.spatial import ConvexHull
    hull = ConvexHull(P)
    return P[hull.vertices]                       # counter-clockwise


def random_light(rng, kind, x=None, dist=(1.5, 3.0), size=1.0, min_cos=0.35):
    """A random light of `kind` in {'tri', 'quad', 'convex', 'lshape', 'star'}
    seen from x (default: origin), at distance in `dist`, tilted so that its
    plane is at least min_cos * distance away from x (keeps the quadrature's
    integrand smooth). The winding is chosen so that x is on the lit side.
    Returns (x, V)."""
    x = np.zeros(3) if x is None else np.asarray(x, dtype=np.float64)
    while True:
        if kind == "tri":
            P2 = rng.uniform(-0.7, 0.7, size=(3, 2))
        elif kind == "quad":
            P2 = random_convex_2d(rng, 4, 0.7)
            if len(P2) != 4:
                continue
        elif kind == "convex":
            P2 = random_convex_2d(rng, int(rng.integers(5, 9)), 0.7)
        elif kind == "lshape":
            P2 = l_shape_2d(1.2, rng.uniform(0.3, 0.6))
        elif kind == "star":
            P2 = star_2d(int(rng.integers(4, 7)), 0.7, rng.uniform(0.25, 0.45), rng.uniform(0, 1))
        else:
            raise ValueError(kind)
        area = 0.5 * np.cross(P2[1:-1] - P2[0], P2[2:] - P2[0]).sum()
        if abs(area) < 0.05:
            continue
        R = random_rotation(rng)
        dirn = rng.normal(size=3)
        dirn /= np.linalg.norm(dirn)
        D = rng.uniform(*dist)
        center = x + D * dirn
        V = place_polygon(P2, center, R, size)
        n = newell_normal(V)
        n /= np.linalg.norm(n)
        h = float(n @ (x - V[0]))
        if abs(h) < min_cos * D:
            continue
        if h < 0:
            V = V[::-1].copy()
        return x, V


def lit_side_point(V, dist):
    """The point at `dist` along the Newell normal from the centroid of V."""
    n = newell_normal(V)
    return np.mean(V, axis=0) + dist * n / np.linalg.norm(n)


def biot_savart_grad_omega(x, V):
    """grad_x of the solid angle of polygon V seen from x, by the Biot-Savart
    line formula (MATH.md 3.4): sum_e m_e (sin b1 - sin b0) / d_e, with the
    traversal oriented so that m_e points into the projected polygon."""
    x = np.asarray(x, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    if newell_normal(V) @ (x - V[0]) > 0:
        V = V[::-1]
    g = np.zeros(3)
    E = len(V)
    for e in range(E):
        p0, p1 = V[e], V[(e + 1) % E]
        that = (p1 - p0) / np.linalg.norm(p1 - p0)
        f = p0 + ((x - p0) @ that) * that             # foot point on the edge line
        de = np.linalg.norm(x - f)
        m = np.cross(p0 - x, p1 - x)
        m /= np.linalg.norm(m)
        sb0 = (p0 - f) @ that / np.linalg.norm(p0 - x)
        sb1 = (p1 - f) @ that / np.linalg.norm(p1 - x)
        g += m * (sb1 - sb0) / de
    return g


def hemisphere_l0(N):
    """Exact upper-hemisphere SH coefficients (N*N,): only m = 0 terms,
    L_l0 = 2 pi sqrt((2l+1)/(4 pi)) int_0^1 P_l(mu) dmu (Gauss-Legendre, exact)."""
    mu, w = np.polynomial.legendre.leggauss(N + 4)
    mu, w = 0.5 * (mu + 1), 0.5 * w
    out = np.zeros(N * N)
    for l in range(N):
        out[l * l + l] = 2 * math.pi * math.sqrt((2 * l + 1) / (4 * math.pi)) * (w @ eval_legendre(l, mu))
    return out


def sh_rotation_matrix(N, Q, ndirs=None, seed=5):
    """D(Q) with Y(Q w) = D(Q) Y(w), fitted by least squares on random
    directions (so that the light rotated by Q has L' = D(Q) L)."""
    rng = np.random.default_rng(seed)
    k = ndirs or 4 * N * N + 20
    w = rng.normal(size=(k, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    Y = sh_basis(N, w)
    Yr = sh_basis(N, w @ np.asarray(Q).T)
    Dt, *_ = np.linalg.lstsq(Y, Yr, rcond=None)
    D = Dt.T
    # D is block diagonal by band; zero the rounding noise off the blocks
    mask = np.zeros_like(D, dtype=bool)
    for l in range(N):
        mask[l * l:(l + 1) ** 2, l * l:(l + 1) ** 2] = True
    D[~mask] = 0.0
    return D


def fd_gradient(f, x, step, order=4):
    """Central finite differences of a vector function f at x -> (..., 3)."""
    x = np.asarray(x, dtype=np.float64)
    cols = []
    for k in range(3):
        e = np.zeros(3)
        e[k] = step
        if order == 2:
            cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * step))
        else:
            f2m, f1m, f1p, f2p = (np.asarray(f(x + j * e)) for j in (-2, -1, 1, 2))
            cols.append((f2m - 8 * f1m + 8 * f1p - f2p) / (12 * step))
    return np.stack(cols, axis=-1)
