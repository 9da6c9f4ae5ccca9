"""Real spherical harmonics in shgrad's convention (MATH.md section 1).

Orthonormal, without the Condon-Shortley phase, flat index l*l + l + m:
  m > 0: sqrt(2) K_lm P_l^m(cos t) cos(m p),  m < 0: sqrt(2) K_l|m| P_l^|m|(cos t) sin(|m| p),
  m = 0: K_l0 P_l(cos t).
Evaluated from Cartesian directions with recurrences only (no trigonometry,
no factorials that overflow): (x + i y)^m carries the azimuthal part and the
associated Legendre polynomials are built upward in l for each m.
float64 throughout; stable to l = 16 and well beyond.
"""
from __future__ import annotations

import math

import numpy as np


def sh_index(l: int, m: int) -> int:
    return l * l + l + m


def sh_basis(order: int, directions) -> np.ndarray:
    """Y (K, order*order) at unit directions (K, 3)."""
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions must have shape (K, 3), got {d.shape}")
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    out = np.zeros((d.shape[0], order * order))
    cos_m, sin_m = np.ones_like(x), np.zeros_like(x)  # Re, Im of (x + i y)^m
    pmm = np.ones_like(x)                              # (2m-1)!!, the polynomial part of P_m^m
    for m in range(order):
        if m > 0:
            cos_m, sin_m = x * cos_m - y * sin_m, x * sin_m + y * cos_m
            pmm = pmm * (2 * m - 1)
        # P_l^m / (1 - z^2)^(m/2) for l = m, m+1, ...: Bonnet-like recurrence in l.
        p_prev, p_cur = np.zeros_like(x), pmm
        for l in range(m, order):
            if l > m:
                p_prev, p_cur = p_cur, ((2 * l - 1) * z * p_cur - (l + m - 1) * p_prev) / (l - m)
            k = math.sqrt((2 * l + 1) / (4 * math.pi) / math.prod(range(l - m + 1, l + m + 1)))
            if m == 0:
                out[:, sh_index(l, 0)] = k * p_cur
            else:
                out[:, sh_index(l, m)] = math.sqrt(2) * k * p_cur * cos_m
                out[:, sh_index(l, -m)] = math.sqrt(2) * k * p_cur * sin_m
    return out


def legendre(n_max: int, t) -> np.ndarray:
    """P_0..P_n_max at t, shape (n_max + 1,) + t.shape (Bonnet's recurrence)."""
    t = np.asarray(t, dtype=np.float64)
    out = np.empty((n_max + 1,) + t.shape)
    out[0] = 1.0
    if n_max >= 1:
        out[1] = t
    for n in range(2, n_max + 1):
        out[n] = ((2 * n - 1) * t * out[n - 1] - (n - 1) * out[n - 2]) / n
    return out
