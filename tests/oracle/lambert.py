"""Exact irradiance of a uniform polygonal light on a Lambertian point (Lambert's formula).

    E(x, n) = L / 2 * sum_i  theta_i * (n . g_i),
    theta_i = angle between a_i = v_i - x and a_{i+1},  g_i = unit(a_i x a_{i+1})

(the boundary form of the cosine-weighted solid angle, i.e. pi times the
point-to-polygon form factor). Independent of the SH code: no basis, no
recurrence, only the polygon's edges. Valid when the polygon lies entirely on
the positive side of the receiver's tangent plane (no horizon clipping); the
function checks that and raises otherwise, so a test cannot silently use it
outside its domain.
"""
from __future__ import annotations

import numpy as np

__all__ = ["polygon_irradiance", "newell"]


def newell(V):
    V = np.asarray(V, dtype=np.float64)
    W = np.roll(V, -1, axis=0)
    return 0.5 * np.cross(V, W).sum(axis=0)        # area-weighted normal (CCW side)


def polygon_irradiance(points, normals, V, one_sided=True):
    """Irradiance (M,) from polygon V (E,3) of unit radiance at points (M,3) with unit normals (M,3).

    One-sided: only points on the CCW (right-hand normal) side receive light."""
    x = np.atleast_2d(np.asarray(points, dtype=np.float64))
    n = np.atleast_2d(np.asarray(normals, dtype=np.float64))
    V = np.asarray(V, dtype=np.float64)
    a = V[None, :, :] - x[:, None, :]                       # (M, E, 3)
    height = np.einsum("mej,mj->me", a, n)
    if np.any(height <= 0):
        raise ValueError("polygon crosses a receiver's horizon: Lambert's formula needs clipping here")
    b = np.roll(a, -1, axis=1)
    c = np.cross(a, b)
    cn = np.linalg.norm(c, axis=2)
    theta = np.arctan2(cn, np.einsum("mej,mej->me", a, b))
    g = c / np.where(cn > 0, cn, 1.0)[..., None]
    E = 0.5 * np.einsum("me,me->m", theta, np.einsum("mej,mj->me", g, n))
    # E > 0 when the polygon is CW seen from x; the polygon's CCW side faces x iff it appears CCW from x.
    front = (newell(V) @ (x - V[0]).T) > 0                  # x on the CCW (emitting) side
    E = np.abs(E)
    if one_sided:
        E = np.where(front, E, 0.0)
    return E
