"""High-precision (mpmath) reference of the same boundary algorithm as ref64.

The float64 inputs are taken as exact numbers. Everything downstream --
projection, edge frames, solid angle, the B/C/D recurrence, the rho^2 guard,
the lobe matrices (inverted in mpmath) and the SH basis of the lobes (own
recurrence, sh.sh_basis_mp) -- runs at `dps` decimal digits, so this is the
oracle for stiff cases where float64 itself loses digits: lights of 1e-6 rad
(the boundary sums cancel to O(size^2) from O(size) terms), points 1e-9 from a
light's plane, slivers, N = 16, scenes offset 1e5 from the origin.

Decisions that must be exact are made in exact rational arithmetic
(fractions.Fraction of the float64 inputs): the side of the plane (one-sided
rule, "in the plane -> 0") and "x on a vertex -> 0".

Lobes: a fixed, seeded, nested random set (band l uses the first 2l+1);
its conditioning (checked, <= ~1e3) costs only ~3 of the `dps` digits.

The rho^2 guard uses MATH.md's second-order series when rho^2 < 10^(-dps/2):
the series error (~|P_l'''(0)| rho^3) and the formula's rounding
(~10^-dps / rho) are then both ~10^(-3 dps / 4), i.e. 1e-30 at dps = 40.
"""

import functools
import math
from fractions import Fraction

import mpmath
import numpy as np

from .sh import sh_basis, sh_basis_mp

__all__ = ["polygon_sh_mp", "mp_lobe_dirs_float"]

_MAX_LOBES = 2 * 40 - 1
_SEED = 31415926


@functools.lru_cache(maxsize=None)
def _lobe_dirs_float():
    rng = np.random.default_rng(_SEED)
    W = rng.normal(size=(_MAX_LOBES, 3))
    return W


def mp_lobe_dirs_float(N):
    """The (unnormalised) float64 lobe directions used for N bands."""
    return _lobe_dirs_float()[: 2 * N - 1].copy()


@functools.lru_cache(maxsize=None)
def _setup(N, dps):
    """Unit lobe vectors (mp) and per-band A_l = (2l+1)/(4 pi) inv(M_l) (mp)."""
    Wf = mp_lobe_dirs_float(N)
    Yf = sh_basis(N, Wf)
    for l in range(N):
        cond = np.linalg.cond(Yf[: 2 * l + 1, l * l:(l + 1) ** 2])
        assert cond < 1e6, ("mp lobe set badly conditioned", l, cond)
    with mpmath.workdps(dps):
        W = []
        for w in Wf:
            wx, wy, wz = (mpmath.mpf(float(c)) for c in w)
            nr = mpmath.sqrt(wx * wx + wy * wy + wz * wz)
            W.append((wx / nr, wy / nr, wz / nr))
        Y = [sh_basis_mp(N, w) for w in W]
        A = []
        for l in range(N):
            n = 2 * l + 1
            M = mpmath.matrix(n, n)
            for dd in range(n):
                for mm in range(n):
                    M[dd, mm] = Y[dd][l * l + mm]
            Minv = mpmath.inverse(M)
            f = mpmath.mpf(2 * l + 1) / (4 * mpmath.pi)
            A.append([[f * Minv[i, j] for j in range(n)] for i in range(n)])
    return W, A


@functools.lru_cache(maxsize=None)
def _legendre_low_coeffs(l):
    """Exact c0, c1, c2 with P_l(z) = c0 + c1 z + c2 z^2 + O(z^3)."""
    c = [Fraction(0)] * (l + 3)
    for k in range(l // 2 + 1):
        c[l - 2 * k] = Fraction((-1) ** k * math.comb(l, k) * math.comb(2 * l - 2 * k, l), 2 ** l)
    return c[0], c[1], c[2]


def _sub(u, v):
    return (u[0] - v[0], u[1] - v[1], u[2] - v[2])


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _scale(u, s):
    return (u[0] * s, u[1] * s, u[2] * s)


def _norm(u):
    return mpmath.sqrt(_dot(u, u))


def _exact_side(x, V):
    """Sign of n_Newell . (x - p0), exactly, for float64 inputs."""
    X = [Fraction(float(c)) for c in x]
    P = [[Fraction(float(c)) for c in v] for v in V]
    n = [Fraction(0)] * 3
    for k in range(1, len(P) - 1):
        n = [a + b for a, b in zip(n, _cross(_sub(P[k], P[0]), _sub(P[k + 1], P[0])))]
    s = _dot(n, _sub(X, P[0]))
    nz = any(c != 0 for c in n)
    return (s > 0) - (s < 0), nz


def polygon_sh_mp(x, V, N, one_sided=True, grad=True, dps=40, inv_r="edge", as_mp=False):
    """mpmath version of ref64.polygon_sh: L (N*N,) and dL/dx (N*N,3).

    Returned as float64 numpy arrays (rounded once, at the end) or, with
    as_mp=True, as lists of mpf."""
    x = np.asarray(x, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    NN = N * N

    def zeros():
        if as_mp:
            return [mpmath.mpf(0)] * NN, ([[mpmath.mpf(0)] * 3 for _ in range(NN)] if grad else None)
        return np.zeros(NN), (np.zeros((NN, 3)) if grad else None)

    side, nonzero_area = _exact_side(x, V)
    if not nonzero_area or side == 0 or (one_sided and side < 0):
        return zeros()
    if any(np.array_equal(v, x) for v in V):
        return zeros()
    Vl = [tuple(float(c) for c in v) for v in V]
    if side > 0:
        Vl = Vl[::-1]
    E = len(Vl)
    W, A = _setup(N, dps)
    with mpmath.workdps(dps):
        mpf = mpmath.mpf
        X = tuple(mpf(c) for c in x)
        P = [tuple(mpf(c) for c in v) for v in Vl]
        d = [_sub(p, X) for p in P]
        r = [_norm(v) for v in d]
        om = [_scale(v, 1 / rr) for v, rr in zip(d, r)]
        nvec = (mpf(0),) * 3
        for k in range(1, E - 1):
            nvec = tuple(a + b for a, b in zip(nvec, _cross(_sub(P[k], P[0]), _sub(P[k + 1], P[0]))))
        nlen = _norm(nvec)
        # after the reversal x is on the side opposite to nvec
        nhat = _scale(nvec, 1 / nlen)
        h = _dot(nhat, d[0])
        # solid angle, Van Oosterom-Strackee fan with vertex differences
        Omega = mpf(0)
        for k in range(1, E - 1):
            num = _dot(d[0], _cross(_sub(P[k], P[0]), _sub(P[k + 1], P[0]))) / (r[0] * r[k] * r[k + 1])
            den = 1 + _dot(om[0], om[k]) + _dot(om[k], om[k + 1]) + _dot(om[k + 1], om[0])
            Omega += 2 * mpmath.atan2(num, den)
        # edge frames
        edges = []
        for e in range(E):
            j = (e + 1) % E
            if Vl[e] == Vl[j]:
                continue
            ell = _sub(P[j], P[e])
            cr3 = _cross(d[e], ell)
            crs = _scale(cr3, 1 / (r[e] * r[j]))
            sl = _norm(crs)
            if sl == 0:
                continue
            gam = mpmath.atan2(sl, _dot(om[e], om[j]))
            m = _scale(crs, 1 / sl)
            t0 = _cross(m, om[e])
            t1 = _cross(m, om[j])
            if inv_r == "edge":
                fe = _cross(ell, cr3)
                u = _scale(fe, 1 / _norm(fe))
                he = _norm(cr3) / _norm(ell)
            elif inv_r == "plane":
                u, he = nhat, h
            else:
                raise ValueError(inv_r)
            sg = mpmath.sin(gam)
            omc = 2 * mpmath.sin(gam / 2) ** 2
            edges.append(dict(e=e, j=j, gam=gam, m=m, t0=t0, t1=t1, sg=sg, omc=omc,
                              p=_dot(u, om[e]), q=_dot(u, t0), inv_he=1 / he))
        if grad:
            tau = mpf(10) ** (-(dps // 2))
            for ed in edges:
                gam, sg, omc = ed["gam"], ed["sg"], ed["omc"]
                cg = 1 - omc
                s2 = mpmath.sin(2 * gam)
                one_m_c3 = omc * (1 + cg + cg * cg)
                ed["I"] = dict(cc=gam / 2 + s2 / 4, ss=gam / 2 - s2 / 4, cs=sg * sg / 2,
                               ccc=sg - sg ** 3 / 3, sss=omc - one_m_c3 / 3,
                               ccs=one_m_c3 / 3, css=sg ** 3 / 3)
            low = [tuple(mpf(cf.numerator) / cf.denominator for cf in _legendre_low_coeffs(l))
                   for l in range(N)]

        nb = N if grad else max(N - 2, 1)
        K = 2 * N - 1
        S = [[None] * K for _ in range(N)]
        GS = [[None] * K for _ in range(N)]
        for dl in range(K):
            w = W[dl]
            lmin = (dl + 1) // 2           # lobe dl is used by bands l with 2l+1 > dl
            Pv = []
            for i in range(E):
                z = _dot(w, om[i])
                tab = [mpf(1), z]
                for n in range(2, nb + 2):
                    tab.append(((2 * n - 1) * z * tab[n - 1] - (n - 1) * tab[n - 2]) / n)
                Pv.append((z, tab))
            sumcB = [mpf(0)] * (nb + 1)
            gacc = [[mpf(0)] * 3 for _ in range(N)]
            for ed in edges:
                a, P0 = Pv[ed["e"]]
                a1, P1 = Pv[ed["j"]]
                b = _dot(w, ed["t0"])
                b1 = _dot(w, ed["t1"])
                c = _dot(w, ed["m"])
                gam = ed["gam"]
                B = [gam, a * ed["sg"] + b * ed["omc"]] + [None] * (nb - 1)
                D = [mpf(0), gam] + [None] * (nb - 1)
                C = [B[1]] + [None] * nb
                cc = c * c
                for n in range(2, nb + 1):
                    C[n - 1] = (-b1 * P1[n - 1] + b * P0[n - 1] - cc * D[n - 1] + (n - 1) * B[n - 2]) / n
                    B[n] = ((2 * n - 1) * C[n - 1] - (n - 1) * B[n - 2]) / n
                    D[n] = (2 * n - 1) * B[n - 1] + D[n - 2]
                for n in range(nb + 1):
                    sumcB[n] += c * B[n]
                if not grad:
                    continue
                p, q = ed["p"], ed["q"]
                PA = p * a + q * b
                PB = p * b - q * a
                rho2 = a * a + b * b
                use_series = rho2 < tau
                if use_series:
                    I = ed["I"]
                    G0 = p * ed["sg"] + q * ed["omc"]
                    G1 = a * p * I["cc"] + (a * q + b * p) * I["cs"] + b * q * I["ss"]
                    G2 = (p * (a * a * I["ccc"] + 2 * a * b * I["ccs"] + b * b * I["css"])
                          + q * (a * a * I["ccs"] + 2 * a * b * I["css"] + b * b * I["sss"]))
                else:
                    inv_rho2 = 1 / rho2
                for l in range(lmin, N):
                    if use_series:
                        c0, c1, c2 = low[l]
                        El = c0 * G0 + c1 * G1 + c2 * G2
                    else:
                        if l == 0:
                            dQ = a1 - a
                        else:
                            dQ = (P1[l + 1] - P1[l - 1] - P0[l + 1] + P0[l - 1]) / (2 * l + 1)
                        El = (PA * C[l] + PB * dQ) * inv_rho2
                    f = El * ed["inv_he"]
                    mv = ed["m"]
                    g = gacc[l]
                    g[0] += f * mv[0]
                    g[1] += f * mv[1]
                    g[2] += f * mv[2]
            Sd = [Omega]
            if N > 1:
                Sd.append(sumcB[0] / 2)
            for n in range(2, N):
                Sd.append(((2 * n - 1) * sumcB[n - 1] + (n - 2) * (n - 1) * Sd[n - 2]) / (n * (n + 1)))
            for l in range(lmin, N):
                S[l][dl] = Sd[l]
                GS[l][dl] = gacc[l]
        L = []
        G = []
        for l in range(N):
            Al = A[l]
            n = 2 * l + 1
            for i in range(n):
                row = Al[i]
                L.append(mpmath.fdot(row, S[l][:n]))
                if grad:
                    G.append([mpmath.fdot(row, [GS[l][k][c] for k in range(n)]) for c in range(3)])
        if as_mp:
            return L, (G if grad else None)
        Lf = np.array([float(v) for v in L])
        Gf = np.array([[float(v) for v in g] for g in G]) if grad else None
        return Lf, Gf
