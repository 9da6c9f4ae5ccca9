"""Pure-numpy references for grid interpolation (MATH.md 4.3), written
directly from the formulas, one point at a time: trilinear on values, and
tricubic Hermite with derivative-order set S (variant A: value + gradient;
variant B: all 8 mixed derivatives)."""
import itertools

import numpy as np

ORDERS_A = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
ORDERS_B = ORDERS_A + [(1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 1, 1)]


def hermite_1d(t):
    """phi[alpha][i]: alpha = corner (0/1), i = derivative order (0 value, 1 slope)."""
    return [[2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t], [-2 * t**3 + 3 * t**2, t**3 - t**2]]


def interpolate(lo, spacing, node_at, point, method):
    """node_at(i, j, k, order) -> array of the node's derivative of that order (value for (0,0,0))."""
    f = (np.asarray(point) - lo) / spacing
    cell = np.floor(f).astype(int)
    t = f - cell
    total = 0.0
    for corner in itertools.product((0, 1), repeat=3):
        idx = cell + np.array(corner)
        if method == "trilinear":
            w = np.prod([t[a] if corner[a] else 1 - t[a] for a in range(3)])
            total = total + w * node_at(*idx, (0, 0, 0))
            continue
        for order in (ORDERS_A if method == "hermite" else ORDERS_B):
            w = 1.0
            for a in range(3):
                w *= hermite_1d(t[a])[corner[a]][order[a]] * spacing[a] ** order[a]
            total = total + w * node_at(*idx, order)
    return total
