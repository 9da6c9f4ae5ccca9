"""float64 reference: SH coefficients of a uniform planar polygonal light and
their analytic gradient with respect to the evaluation point.

Re-expression of MATH.md sections 2.1-2.5 and 3.3-3.4, generalised to any
planar polygon (E >= 3, convex or concave):

* orientation from the Newell normal n (right-hand rule of the stored order);
  a one-sided light emits toward n (DESIGN.md), so a point x with
  n.(x - p0) <= 0 gets 0, and a point x on a vertex gets 0;
* the boundary traversal is reversed when n.(x - p0) > 0, so that every
  great-circle normal m_e = w_e x w_{e+1} / |.| points into the spherical
  polygon (MATH.md 2.1 item 3);
* solid angle by the Van Oosterom-Strackee fan, written with vertex
  differences (no cancellation for small lights);
* ZH integrals S_l(w) by the B/C/D boundary recurrence (MATH.md 2.4);
* ZH->SH by least squares over a lobe set of our own (every band uses all
  K > 2N-1 lobes), so the result does not depend on a particular nested set;
* gradient by the Reynolds boundary integral (MATH.md 3.2-3.4). 1/r on edge e
  is written either with the plane (1/r = n.w / h, inv_r="plane") or with the
  edge's own foot point (1/r = u_e.w / d_e, inv_r="edge", the default). The
  edge form never divides by the distance to the light plane and is exact for
  the given float64 vertices even when rounding makes them very slightly
  non-planar.
* the rho^2 guard for lobes (nearly) normal to an arc plane: second-order
  Taylor series of P_l (MATH.md 3.4), or (guard="arcquad") Gauss-Legendre
  quadrature along the arc, which is exact to rounding for these trig
  polynomials.
"""

import functools
import math

import numpy as np

from .sh import sh_basis

__all__ = ["polygon_sh", "default_lobes", "lobe_matrices", "newell_normal",
           "legendre_table", "fibonacci_dirs", "rotation_matrix"]


def newell_normal(V):
    """Twice the vector area of polygon V (E,3): right-hand normal of the order."""
    V = np.asarray(V, dtype=np.float64)
    D = V[1:] - V[0]
    return np.sum(np.cross(D[:-1], D[1:]), axis=0)


def legendre_table(nmax, z):
    """P_0..P_nmax at z (any shape) by Bonnet's recurrence -> (nmax+1,)+z.shape."""
    z = np.asarray(z, dtype=np.float64)
    P = np.empty((nmax + 1,) + z.shape)
    P[0] = 1.0
    if nmax >= 1:
        P[1] = z
    for n in range(2, nmax + 1):
        P[n] = ((2 * n - 1) * z * P[n - 1] - (n - 1) * P[n - 2]) / n
    return P


def rotation_matrix(axis, angle):
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


def fibonacci_dirs(k):
    i = np.arange(k) + 0.5
    z = 1 - 2 * i / k
    phi = i * math.pi * (3 - math.sqrt(5))
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


@functools.lru_cache(maxsize=None)
def default_lobes(N):
    """Our own least-squares lobe set: 4N+4 Fibonacci directions, rotated by a
    fixed generic rotation so that no lobe lies on a coordinate axis or plane
    (test lights are often axis-aligned; exact alignments would only exercise
    the guard, never break it)."""
    W = fibonacci_dirs(4 * N + 4) @ rotation_matrix([0.3, -0.7, 0.64], 0.917).T
    W /= np.linalg.norm(W, axis=1, keepdims=True)
    W.setflags(write=False)
    return W


def lobe_matrices(N, W, nested=False):
    """Per band l a (2l+1, K_l) matrix A_l with L_l = A_l @ S_l(W_l).

    nested=False: every band uses all K lobes, A_l = (2l+1)/(4 pi) pinv(M_l).
    nested=True : band l uses the first 2l+1 lobes, A_l = (2l+1)/(4 pi) inv(M_l)
                  (the MATH.md 2.3 sharing scheme).
    Also returns the per-band condition numbers of M_l."""
    W = np.asarray(W, dtype=np.float64)
    Y = sh_basis(N, W)
    A, conds = [], []
    for l in range(N):
        rows = slice(0, 2 * l + 1) if nested else slice(None)
        M = Y[rows, l * l:(l + 1) ** 2]
        conds.append(np.linalg.cond(M))
        A.append((2 * l + 1) / (4 * math.pi) * (np.linalg.inv(M) if nested else np.linalg.pinv(M)))
    return A, conds


@functools.lru_cache(maxsize=None)
def _default_A(N):
    return tuple(lobe_matrices(N, default_lobes(N))[0])


@functools.lru_cache(maxsize=None)
def _taylor2(l):
    """Monomial coefficients c0, c1, c2 of P_l: P_l(z) = c0 + c1 z + c2 z^2 + ..."""
    c = np.polynomial.legendre.leg2poly(np.eye(l + 1)[l])
    c = np.concatenate([c, np.zeros(3)])
    return float(c[0]), float(c[1]), float(c[2])


def _guard_series2(l, a, b, p, q, gam):
    """E_l ~ P_l(0) G0 + P_l'(0) G1 + P_l''(0)/2 G2 (MATH.md 3.4)."""
    sg, cg = np.sin(gam), np.cos(gam)
    omc = 2.0 * np.sin(0.5 * gam) ** 2            # 1 - cos(gamma), no cancellation
    s2 = np.sin(2 * gam)
    I_cc, I_ss, I_cs = gam / 2 + s2 / 4, gam / 2 - s2 / 4, sg * sg / 2
    I_ccc = sg - sg ** 3 / 3
    one_m_c3 = omc * (1 + cg + cg * cg)            # 1 - cos^3
    I_sss = omc - one_m_c3 / 3
    I_ccs = one_m_c3 / 3
    I_css = sg ** 3 / 3
    G0 = p * sg + q * omc
    G1 = a * p * I_cc + (a * q + b * p) * I_cs + b * q * I_ss
    G2 = (p * (a * a * I_ccc + 2 * a * b * I_ccs + b * b * I_css)
          + q * (a * a * I_ccs + 2 * a * b * I_css + b * b * I_sss))
    c0, c1, c2 = _taylor2(l)
    return c0 * G0 + c1 * G1 + c2 * G2


_GL_X, _GL_W = np.polynomial.legendre.leggauss(64)


def _guard_arcquad(l, a, b, p, q, gam):
    """E_l = int_0^gam P_l(a cos + b sin) (p cos + q sin) dphi by 64-point
    Gauss-Legendre: the integrand is a trig polynomial of degree l+1 <= 26 on
    an interval shorter than pi, for which 64 nodes are exact to rounding."""
    phi = 0.5 * gam[..., None] * (_GL_X + 1.0)
    wts = 0.5 * gam[..., None] * _GL_W
    c, s = np.cos(phi), np.sin(phi)
    z = a[..., None] * c + b[..., None] * s
    f = legendre_table(l, z)[l] * (p[..., None] * c + q[..., None] * s)
    return np.sum(f * wts, axis=-1)


def polygon_sh(x, V, N, one_sided=True, grad=True, lobes=None, nested=False,
               inv_r="edge", guard="series2", tau=1e-8):
    """Unit-radiance SH coefficients L (N*N,) of polygon V (E,3) seen from x,
    and (if grad) dL/dx (N*N, 3). float64 throughout.

    lobes/nested: an own lobe set (K,3) (default: default_lobes(N)), used by
    least squares or, with nested=True, MATH.md's first-2l+1 scheme.
    tau: rho^2 threshold of the guard (MATH.md: 1e-8 in float64)."""
    x = np.asarray(x, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] < 3:
        raise ValueError("V must be (E,3) with E >= 3")
    NN = N * N
    L_out = np.zeros(NN)
    G_out = np.zeros((NN, 3)) if grad else None

    nvec = newell_normal(V)
    nlen = np.linalg.norm(nvec)
    side = float(nvec @ (x - V[0]))
    if nlen == 0 or side == 0 or (one_sided and side < 0):
        return L_out, G_out
    d = V - x
    r = np.linalg.norm(d, axis=1)
    if np.any(r == 0):
        return L_out, G_out
    if side > 0:                       # x on the side n points to: reverse
        V, d, r = V[::-1], d[::-1], r[::-1]
    nhat = -np.sign(side) * nvec / nlen          # unit normal from x toward the plane
    h = abs(side) / nlen
    om = d / r[:, None]
    E = len(V)

    # ---- solid angle, Van Oosterom-Strackee fan with vertex differences
    Omega = 0.0
    for k in range(1, E - 1):
        num = d[0] @ np.cross(V[k] - V[0], V[k + 1] - V[0]) / (r[0] * r[k] * r[k + 1])
        den = 1.0 + om[0] @ om[k] + om[k] @ om[k + 1] + om[k + 1] @ om[0]
        Omega += 2.0 * math.atan2(num, den)

    # ---- edge frames (edge e: vertex e -> e+1)
    nxt = np.roll(np.arange(E), -1)
    ell = V[nxt] - V                              # 3D edge vectors
    cr3 = np.cross(d, ell)                        # = d_e x d_{e+1}
    crs = cr3 / (r * r[nxt])[:, None]             # = w_e x w_{e+1}
    sl = np.linalg.norm(crs, axis=1)
    keep = sl > 0                                 # zero-length / zero-angle edges add 0
    om_e, om_n = om[keep], om[nxt][keep]
    gam = np.arctan2(sl[keep], np.sum(om_e * om_n, axis=1))
    m = crs[keep] / sl[keep][:, None]
    t0 = np.cross(m, om_e)                        # tangent at the start of the arc
    t1 = np.cross(m, om_n)                        # tangent at the end of the arc

    if lobes is None:
        W, A = default_lobes(N), _default_A(N)
    else:
        W = np.asarray(lobes, dtype=np.float64)
        W = W / np.linalg.norm(W, axis=1, keepdims=True)
        A = lobe_matrices(N, W, nested)[0]
    K = len(W)

    a, b, c = W @ om_e.T, W @ t0.T, W @ m.T      # (K, E')
    a1, b1 = W @ om_n.T, W @ t1.T                 # z(gamma), z'(gamma)
    sg = np.sin(gam)
    omc = 2.0 * np.sin(0.5 * gam) ** 2            # 1 - cos(gamma)

    nb = N if grad else max(N - 2, 1)             # highest B index needed
    P0 = legendre_table(nb + 1, a)
    P1 = legendre_table(nb + 1, a1)
    B = np.zeros((nb + 1,) + a.shape)
    C = np.zeros_like(B)
    D = np.zeros_like(B)
    B[0] = gam
    B[1] = a * sg + b * omc
    D[1] = gam
    C[0] = B[1]
    cc = c * c
    for n in range(2, nb + 1):
        C[n - 1] = (-b1 * P1[n - 1] + b * P0[n - 1] - cc * D[n - 1] + (n - 1) * B[n - 2]) / n
        B[n] = ((2 * n - 1) * C[n - 1] - (n - 1) * B[n - 2]) / n
        D[n] = (2 * n - 1) * B[n - 1] + D[n - 2]

    S = np.zeros((N, K))
    S[0] = Omega
    if N > 1:
        S[1] = 0.5 * np.sum(c * B[0], axis=1)
    for n in range(2, N):
        S[n] = ((2 * n - 1) * np.sum(c * B[n - 1], axis=1) + (n - 2) * (n - 1) * S[n - 2]) / (n * (n + 1))

    for l in range(N):
        cols = A[l].shape[1]
        L_out[l * l:(l + 1) ** 2] = A[l] @ S[l, :cols]
    if not grad:
        return L_out, None

    # ---- gradient: grad S_l(w) = sum_e m_e / h_e * E_l^e(w)
    if inv_r == "plane":
        u = np.broadcast_to(nhat, m.shape)
        he = np.full(len(m), h)
    elif inv_r == "edge":
        fe = np.cross(ell[keep], cr3[keep])       # = |ell|^2 (foot point - x)
        u = fe / np.linalg.norm(fe, axis=1)[:, None]
        he = np.linalg.norm(cr3[keep], axis=1) / np.linalg.norm(ell[keep], axis=1)
    else:
        raise ValueError(inv_r)
    p = np.sum(u * om_e, axis=1)                  # u.w_e
    q = np.sum(u * t0, axis=1)                    # u.t_e
    PA = p * a + q * b                            # u . w_par
    PB = p * b - q * a                            # u . w_perp
    rho2 = a * a + b * b
    small = rho2 < tau
    safe = np.where(small, 1.0, rho2)
    if np.any(small):
        ks, es = np.nonzero(small)
    GS = np.zeros((N, K, 3))
    for l in range(N):
        if l == 0:
            dQ = a1 - a
        else:
            dQ = (P1[l + 1] - P1[l - 1] - P0[l + 1] + P0[l - 1]) / (2 * l + 1)
        El = (PA * C[l] + PB * dQ) / safe
        if np.any(small):
            args = (a[ks, es], b[ks, es], p[es], q[es], gam[es])
            if guard == "series2":
                El[ks, es] = _guard_series2(l, *args)
            elif guard == "arcquad":
                El[ks, es] = _guard_arcquad(l, *args)
            else:
                raise ValueError(guard)
        GS[l] = (El / he) @ m
    for l in range(N):
        cols = A[l].shape[1]
        G_out[l * l:(l + 1) ** 2] = A[l] @ GS[l, :cols]
    return L_out, G_out
