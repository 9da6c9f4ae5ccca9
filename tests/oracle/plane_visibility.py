"""Plane-geometry quadrature of shadowed transfer for the light-ends tests (tests/core):
a ceiling, square panels over the floor, the visibility Cycles' shadow rays see, and the
tolerance of the stratified estimator against it."""
from __future__ import annotations

import math

import numpy as np

from shgrad_addon.core import LightSet

from .meshes import sheet
from .sh import sh_basis

CEILING = 2.0
ORDER = 4


def ceiling_mesh(x1=1.0, z=CEILING):
    v, t, _ = sheet(z, -1.0, x1, -1.0, 1.0, 8, False)
    return v, t.astype(np.int32)


def panel(z, half=0.3, facing_down=True, two_sided=False, x=0.0):
    sq = np.array([[x - half, -half, z], [x - half, half, z], [x + half, half, z], [x + half, -half, z]])
    if not facing_down:   # (as listed, counter-clockwise seen from below: it faces down)
        sq = sq[::-1]
    return LightSet.from_polygons(sq, [4], [[5.0, 5.0, 5.0]], two_sided=two_sided)


def quadrature_transfer(x, visible, order=ORDER, n=600):
    """(1/pi) int Y_i V max(0, w.z) dw over the upper hemisphere: cosine-weighted midpoint rule
    in (u1, u2) (w = (sqrt(u1) cos 2 pi u2, sqrt(u1) sin 2 pi u2, sqrt(1 - u1)))."""
    u = (np.arange(n) + 0.5) / n
    u1, u2 = np.meshgrid(u, u, indexing="ij")
    r = np.sqrt(u1.ravel())
    w = np.c_[r * np.cos(2 * np.pi * u2.ravel()), r * np.sin(2 * np.pi * u2.ravel()), np.sqrt(1 - u1.ravel())]
    V = visible(x, w).astype(np.float64)
    return (sh_basis(order, w) * V[:, None]).mean(axis=0)


def hits_square(x, w, z, half, cx=0.0):
    """Does the ray x + t w (upward) cross the plane z inside |x - cx|, |y| <= half?"""
    t = (z - x[2]) / w[:, 2]
    p = x[None, :2] + t[:, None] * w[:, :2]
    return (np.abs(p[:, 0] - cx) <= half) & (np.abs(p[:, 1]) <= half)


def ceiling_blocks(x, w, x1=1.0):
    t = (CEILING - x[2]) / w[:, 2]
    p = x[None, :2] + t[:, None] * w[:, :2]
    return (p[:, 0] >= -1.0) & (p[:, 0] <= x1) & (np.abs(p[:, 1]) <= 1.0)


FLOOR_POINTS = np.array([[0.0, 0.0, 0.0], [0.35, -0.2, 0.0], [-0.6, 0.5, 0.0], [0.8, 0.8, 0.0]])
UP = np.tile([0.0, 0.0, 1.0], (len(FLOOR_POINTS), 1))
RAYS = 8192
# stratified estimator: RMS of the visible fraction <= 0.6 R^-3/4 (core/shadow.py); every
# coefficient's error is at most sqrt(2l+1) times Y00's share; 4 x that bound
TOL = 4 * 0.6 * RAYS ** -0.75 * math.sqrt(2 * ORDER - 1) * 0.5 / math.sqrt(math.pi)
