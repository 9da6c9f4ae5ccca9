"""Polygons with more vertices than one kernel piece (SHG_PIECE_MAX = 24) are
cut into fans; the sum must be the polygon's integral. Checked against the
closed form of a disk seen on its axis (a regular E-gon approaches it like
1/E^2) and against the float64 oracle off axis, convex and concave."""
from __future__ import annotations

import numpy as np
import pytest
from oracle.geometry import relerr
from oracle.ref64 import polygon_sh

from shgrad_addon.core import LightSet, sh_eval


def regular_polygon(E, radius=1.0, z=1.0, phase=0.3):
    a = phase + 2 * np.pi * np.arange(E) / E
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.full(E, z)], 1)


def disk_zonal(order, h, R):
    """On-axis SH of a unit-radiance disk: L_l0 = 2 pi sqrt((2l+1)/4pi) int_{cos t0}^1 P_l, others 0."""
    mu0 = h / np.hypot(h, R)
    out = np.zeros(order * order)
    for l in range(order):
        P = np.polynomial.legendre.Legendre.basis(l).integ()
        out[l * l + l] = 2 * np.pi * np.sqrt((2 * l + 1) / (4 * np.pi)) * (P(1.0) - P(mu0))
    return out


@pytest.mark.parametrize("E", [25, 97, 1000, 100_000])
def test_a_many_sided_regular_polygon_converges_to_the_disk(E):
    V = regular_polygon(E)[::-1]  # clockwise from above: emits downward, toward the point below
    lights = LightSet.from_polygons(V, [E], [[1.0, 1.0, 1.0]])
    c = sh_eval(np.zeros((1, 3)), lights, 8, gradients=False)[0, :, 0]
    ref = disk_zonal(8, 1.0, 1.0)
    # a regular E-gon inscribed in the disk misses ~ (2 pi^2 / 3) / E^2 of its
    # area near the rim; 20/E^2 covers that with margin, floored at rounding
    assert relerr(c, ref) <= max(20.0 / E**2, 1e-12)


@pytest.mark.parametrize("E,concave", [(30, False), (60, True), (301, True)])
def test_fan_pieces_sum_to_the_whole_polygon_off_axis(E, concave):
    V = regular_polygon(E, z=1.2)
    if concave:
        V[::2, :2] *= 0.55  # a star: every other vertex pulled in
    rng = np.random.default_rng(E)
    pts = rng.uniform(-1.5, 1.5, (6, 3))
    pts[:, 2] = rng.uniform(-0.5, 0.8, 6)
    lights = LightSet.from_polygons(V, [E], [[1.0, 1.0, 1.0]], two_sided=True)
    c, g = sh_eval(pts, lights, 9)
    for m, x in enumerate(pts):
        L, G = polygon_sh(x, V, 9, one_sided=False)
        assert relerr(c[m, :, 0], L) <= 1e-10
        assert relerr(g[m, :, 0, :], G) <= 1e-9
