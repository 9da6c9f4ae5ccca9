"""Area-integral oracles, independent of the boundary recurrence.

The SH coefficient of a uniform unit-radiance light is
    L_lm(x) = int_{Omega_P(x)} Y_lm(w) dw = int_P Y_lm(w(p)) h / r(p)^3 dA(p),
w(p) = (p - x)/r, r = |p - x|, h = distance from x to the light's plane
(dw = cos(theta) dA / r^2 with cos(theta) = h / r).

polygon_sh_quad : signed fan triangulation (exact for concave polygons: the
                  signed triangle areas add up to the polygon's winding-number
                  weighted area), each triangle Duffy-mapped to the unit
                  square, tensor Gauss-Legendre, optional 4^k subdivision.
polygon_sh_mc   : uniform area samples by rejection in the polygon's plane
                  (even-odd test), returns (mean, standard error).
Both apply the same one-sided rule as the boundary oracles.
"""

import numpy as np

from .ref64 import newell_normal
from .sh import sh_basis

__all__ = ["polygon_sh_quad", "polygon_sh_quad_grad_fd", "polygon_sh_mc", "plane_frame"]


def plane_frame(V):
    """(origin, e1, e2, n) with n the unit Newell normal of V."""
    V = np.asarray(V, dtype=np.float64)
    n = newell_normal(V)
    n = n / np.linalg.norm(n)
    helper = np.eye(3)[np.argmin(np.abs(n))]
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return V[0], e1, e2, n


def _visible(x, V, one_sided):
    n = newell_normal(V)
    side = float(n @ (np.asarray(x, dtype=np.float64) - V[0]))
    return not (side == 0 or (one_sided and side < 0))


def _subdivide(tris, levels):
    for _ in range(levels):
        A, B, C = tris[:, 0], tris[:, 1], tris[:, 2]
        ab, bc, ca = (A + B) / 2, (B + C) / 2, (C + A) / 2
        tris = np.concatenate([np.stack(t, axis=1) for t in
                               ((A, ab, ca), (ab, B, bc), (ca, bc, C), (bc, ca, ab))])
    return tris


def _quad_nodes(x, V, n, subdiv):
    """Nodes p (Q,3) and signed weights dA (Q,) over the polygon."""
    V = np.asarray(V, dtype=np.float64)
    _, _, _, nrm = plane_frame(V)
    tris = np.stack([np.broadcast_to(V[0], V[1:-1].shape), V[1:-1], V[2:]], axis=1)
    tris = _subdivide(tris, subdiv)
    A, B, C = tris[:, 0], tris[:, 1], tris[:, 2]
    area2 = np.cross(B - A, C - A) @ nrm              # signed, relative to n
    g, w = np.polynomial.legendre.leggauss(n)
    g, w = 0.5 * (g + 1), 0.5 * w
    U, Vv = np.meshgrid(g, g, indexing="ij")
    WU = np.outer(w, w)
    U, Vv, WU = U.ravel(), Vv.ravel(), WU.ravel()
    # Duffy: p = A + u (B - A) + u v (C - B), dA = u |2 area| du dv
    P = (A[:, None, :] + U[None, :, None] * (B - A)[:, None, :]
         + (U * Vv)[None, :, None] * (C - B)[:, None, :])
    wt = area2[:, None] * U[None, :] * WU[None, :]
    return P.reshape(-1, 3), wt.ravel(), nrm


def polygon_sh_quad(x, V, N, n=40, subdiv=0, one_sided=True):
    """Unit-radiance SH coefficients (N*N,) by area quadrature.

    n Gauss-Legendre points per direction of each (sub)triangle; the error
    decays geometrically at a rate set by (distance to plane)/(triangle size)."""
    x = np.asarray(x, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    if not _visible(x, V, one_sided):
        return np.zeros(N * N)
    P, wt, nrm = _quad_nodes(x, V, n, subdiv)
    d = P - x
    r = np.linalg.norm(d, axis=1)
    h = abs(float(nrm @ (V[0] - x)))
    # the fan's signed areas are taken relative to the polygon's own Newell
    # normal, so they add up to +area whatever the winding
    f = wt * h / r ** 3
    return f @ sh_basis(N, d)


def polygon_sh_quad_grad_fd(x, V, N, step=1e-3, **kw):
    """dL/dx (N*N,3) by 4th-order central differences of polygon_sh_quad.
    Truncation ~ step^4 |L^(5)| / 30, rounding ~ 1e-16 / step."""
    x = np.asarray(x, dtype=np.float64)
    G = np.zeros((N * N, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = step
        f = [polygon_sh_quad(x + j * e, V, N, **kw) for j in (-2, -1, 1, 2)]
        G[:, k] = (f[0] - 8 * f[1] + 8 * f[2] - f[3]) / (12 * step)
    return G


def _inside_even_odd(pts, poly):
    """pts (S,2), poly (E,2): even-odd rule, vectorised over points."""
    xs, ys = pts[:, 0:1], pts[:, 1:2]
    x0, y0 = poly[:, 0][None, :], poly[:, 1][None, :]
    x1, y1 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    cond = (y0 > ys) != (y1 > ys)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x0 + (ys - y0) * (x1 - x0) / (y1 - y0)
    cross = cond & (xs < xint)
    return (np.sum(cross, axis=1) % 2) == 1


def polygon_sh_mc(x, V, N, n, rng, one_sided=True, batch=50000):
    """Monte Carlo estimate of the unit-radiance SH coefficients with n uniform
    area samples: returns (mean (N*N,), standard error (N*N,))."""
    x = np.asarray(x, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    if not _visible(x, V, one_sided):
        return np.zeros(N * N), np.zeros(N * N)
    o, e1, e2, nrm = plane_frame(V)
    uv = np.stack([(V - o) @ e1, (V - o) @ e2], axis=1)
    area = abs(float(np.linalg.norm(newell_normal(V)))) / 2
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    h = abs(float(nrm @ (V[0] - x)))
    s1 = np.zeros(N * N)
    s2 = np.zeros(N * N)
    got = 0
    while got < n:
        cand = lo + (hi - lo) * rng.random((batch, 2))
        cand = cand[_inside_even_odd(cand, uv)][: n - got]
        p = o + cand[:, 0:1] * e1 + cand[:, 1:2] * e2
        d = p - x
        r = np.linalg.norm(d, axis=1)
        f = (area * h / r ** 3)[:, None] * sh_basis(N, d)
        s1 += f.sum(axis=0)
        s2 += (f * f).sum(axis=0)
        got += len(cand)
    mean = s1 / n
    var = np.maximum(s2 / n - mean * mean, 0.0) * n / (n - 1)
    return mean, np.sqrt(var / n)
