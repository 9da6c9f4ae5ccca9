"""Real orthonormal spherical harmonics, MATH.md section 1 convention.

Y_lm, no Condon-Shortley phase, flat index l*l + l + m:
    m > 0 : sqrt(2) K_lm P_l^m(cos t) cos(m p)
    m = 0 :         K_l0 P_l(cos t)
    m < 0 : sqrt(2) K_l|m| P_l^|m|(cos t) sin(|m| p)

Three independent routes:
    sh_basis        scipy.special.sph_harm_y (complex SH *with* the CS phase),
                    converted explicitly -- the primary float64 oracle;
    sh_basis_lpmv   scipy.special.lpmv (also with the CS phase), converted;
    sh_basis_recur  an own Cartesian recurrence written once, generically, and
                    run either on numpy arrays or on mpmath scalars
                    (sh_basis_mp).  Testing sh_basis_recur against sh_basis in
                    float64 validates the very code the mpmath oracle runs.
"""

import math

import mpmath
import numpy as np
from scipy import special

__all__ = ["sh_index", "sh_basis", "sh_basis_lpmv", "sh_basis_recur", "sh_basis_mp"]


def sh_index(l, m):
    return l * l + l + m


def _angles(dirs):
    d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    theta = np.arctan2(np.hypot(x, y), z)       # polar angle, accurate at the poles
    phi = np.arctan2(y, x)
    return theta, phi, z


def sh_basis(N, dirs):
    """(K, N*N) real SH at K directions (normalised here), via sph_harm_y.

    scipy's complex Y_l^m = (-1)^m K_lm P~_l^m e^{i m phi}, where P~ has no CS
    phase.  Hence for m > 0: Y_lm(real) = sqrt(2) (-1)^m Re Y_l^m and
    Y_l,-m(real) = sqrt(2) (-1)^m Im Y_l^m.
    """
    theta, phi, _ = _angles(dirs)
    out = np.zeros((theta.size, N * N))
    for l in range(N):
        out[:, sh_index(l, 0)] = special.sph_harm_y(l, 0, theta, phi).real
        for m in range(1, l + 1):
            c = special.sph_harm_y(l, m, theta, phi) * ((-1) ** m * math.sqrt(2.0))
            out[:, sh_index(l, m)] = c.real
            out[:, sh_index(l, -m)] = c.imag
    return out


def sh_basis_lpmv(N, dirs):
    """Same basis via scipy.special.lpmv (which includes (-1)^m; undone here)."""
    theta, phi, z = _angles(dirs)
    ct = np.cos(theta)
    out = np.zeros((theta.size, N * N))
    for l in range(N):
        for m in range(0, l + 1):
            K = math.sqrt((2 * l + 1) / (4 * math.pi)
                          * math.factorial(l - m) / math.factorial(l + m))
            P = (-1) ** m * special.lpmv(m, l, ct)
            if m == 0:
                out[:, sh_index(l, 0)] = K * P
            else:
                out[:, sh_index(l, m)] = math.sqrt(2.0) * K * P * np.cos(m * phi)
                out[:, sh_index(l, -m)] = math.sqrt(2.0) * K * P * np.sin(m * phi)
    return out


def _recur(N, x, y, z, sqrt, const, pi):
    """Generic Cartesian recurrence; works on numpy arrays or mpf scalars.

    P_l^m(z) = sin^m(t) * R_l^m(z) with R_m^m = (2m-1)!!,
    R_{m+1}^m = (2m+1) z R_m^m and
    (l-m) R_l^m = (2l-1) z R_{l-1}^m - (l+m-1) R_{l-2}^m.
    sin^m(t) (cos m p, sin m p) = (Re, Im) (x + i y)^m.
    `const(p, q)` returns the rational p/q in the working precision, `pi` is pi.
    """
    out = [None] * (N * N)
    four_pi = 4 * pi
    cm, sm = const(1, 1) + 0 * x, 0 * x          # Re, Im of (x+iy)^m
    dfact = const(1, 1)                           # (2m-1)!!
    for m in range(N):
        if m > 0:
            cm, sm = x * cm - y * sm, x * sm + y * cm
            dfact = dfact * (2 * m - 1)
        r_prev, r_cur = None, dfact + 0 * z
        for l in range(m, N):
            if l == m + 1:
                r_prev, r_cur = r_cur, (2 * m + 1) * z * r_cur
            elif l >= m + 2:
                r_prev, r_cur = r_cur, ((2 * l - 1) * z * r_cur - (l + m - 1) * r_prev) / (l - m)
            K2 = const((2 * l + 1) * math.factorial(l - m), math.factorial(l + m)) / four_pi
            K = sqrt(K2)
            if m == 0:
                out[sh_index(l, 0)] = K * r_cur
            else:
                out[sh_index(l, m)] = sqrt(const(2, 1)) * K * r_cur * cm
                out[sh_index(l, -m)] = sqrt(const(2, 1)) * K * r_cur * sm
    return out


def sh_basis_recur(N, dirs):
    """Own recurrence in float64, (K, N*N); validates the mpmath code path."""
    d = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    vals = _recur(N, d[:, 0], d[:, 1], d[:, 2], np.sqrt,
                  lambda p, q: np.float64(p) / q, math.pi)
    return np.stack(vals, axis=1)


def sh_basis_mp(N, w):
    """Real SH at one direction w (3 mpf or floats), normalised in mpmath.

    Returns a list of N*N mpf at the current mpmath precision."""
    x, y, z = (mpmath.mpf(c) for c in w)
    nrm = mpmath.sqrt(x * x + y * y + z * z)
    x, y, z = x / nrm, y / nrm, z / nrm
    return _recur(N, x, y, z, mpmath.sqrt, lambda p, q: mpmath.mpf(p) / q, mpmath.pi)
