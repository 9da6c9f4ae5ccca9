"""Polygon lights from their parameters: the geometry behind the Blender
collector's conversions (bpy-free, so the maths stays out of blender/).

- polygon_shape: per polygon twice the area, size and non-planarity, as the
  kernel checks them (decides whether a face is split into triangles);
- disk_side_count / area_light_polygon: Blender area lights (square,
  rectangle, disk, ellipse) as world polygons, disks and ellipses as regular
  polygons of equal area;
- area_light_radiance: the radiance Cycles gives an area light
  (Power / (pi * Area) x colour, emitted toward the light's local -Z).
Each conversion is pinned by a Cycles render in tests/blender/test_collect.py.
"""
from __future__ import annotations

import math

import numpy as np


def transform(M, pts):
    """Points (n, 3) through the 4x4 affine matrix M."""
    return pts @ M[:3, :3].T + M[:3, 3]


def polygon_shape(P, counts):
    """Per polygon of P (ragged, `counts`): twice the area, size (max distance
    from vertex 0) and the largest distance of a vertex from the Newell plane,
    all about vertex 0 like the kernel's own check."""
    n_poly = len(counts)
    starts = np.cumsum(counts) - counts
    v0 = np.repeat(P[starts], counts, axis=0)
    d = P - v0
    nxt = np.arange(len(P)) + 1
    last = starts + counts - 1
    nxt[last] = starts
    nrm = np.add.reduceat(np.cross(d, d[nxt]), starts, axis=0) if n_poly else np.zeros((0, 3))
    area2 = np.linalg.norm(nrm, axis=1)
    size = np.maximum.reduceat(np.linalg.norm(d, axis=1), starts) if n_poly else np.zeros(0)
    unit = nrm / np.where(area2 > 0, area2, 1.0)[:, None]
    off = np.abs(np.einsum("ij,ij->i", d, np.repeat(unit, counts, axis=0)))
    off = np.maximum.reduceat(off, starts) if n_poly else np.zeros(0)
    return area2, size, off


def disk_side_count(tolerance: float) -> int:
    """Sides of the equal-area polygon standing in for a disk or ellipse: its
    boundary stays within `tolerance` x radius of the true curve
    (deviation <= pi^2 / (3 N^2)), at least 8, a multiple of 4 for symmetry."""
    tol = min(max(float(tolerance), 1e-8), 0.1)
    n = math.ceil(math.pi / math.sqrt(3.0 * tol))
    return int(max(8, 4 * math.ceil(n / 4)))


def area_light_polygon(M, shape: str, size: float, size_y: float, tolerance: float):
    """World vertices (E, 3) of an area light with object matrix M (4x4),
    counter-clockwise toward its emission side (local -Z), and the world area
    Cycles divides its power by."""
    M = np.asarray(M, dtype=np.float64)
    ax = float(np.linalg.norm(M[:3, 0]))
    ay = float(np.linalg.norm(M[:3, 1]))
    sx = float(size)
    sy = float(size_y) if shape in ("RECTANGLE", "ELLIPSE") else sx
    if shape in ("SQUARE", "RECTANGLE"):
        a, b = sx / 2, sy / 2
        local = np.array([[-a, -b], [a, -b], [a, b], [-a, b]])
        area = ax * ay * sx * sy
    else:
        n = disk_side_count(tolerance)
        t = 2.0 * np.pi * np.arange(n) / n
        # circumradius of the regular n-gon with the disk's area
        grow = math.sqrt(2.0 * math.pi / (n * math.sin(2.0 * math.pi / n)))
        local = np.stack([sx / 2 * grow * np.cos(t), sy / 2 * grow * np.sin(t)], axis=1)
        area = ax * ay * math.pi * sx * sy / 4.0
    P = transform(M, np.column_stack([local, np.zeros(len(local))]))
    emit = -M[:3, 2]                       # world direction of local -Z (measured: Cycles uses this)
    newell = np.cross(P, np.roll(P, -1, axis=0)).sum(axis=0)
    if newell @ emit < 0:
        P = P[::-1].copy()
    return P, area


def area_light_radiance(color, energy: float, exposure: float, normalize: bool, area: float,
                        temperature_color=None):
    """RGB radiance of an area light, or None when a normalised light has no area."""
    c = np.array(color[:3], dtype=np.float64)
    if temperature_color is not None:
        c = c * np.array(temperature_color[:3], dtype=np.float64)
    power = float(energy) * 2.0 ** float(exposure)
    if normalize:
        return power / (math.pi * area) * c if area > 0 else None
    return power / math.pi * c


def point_light_radiance(color, energy: float, exposure: float, radius: float, temperature_color=None):
    """RGB radiance of a point light of `radius` > 0 as Cycles emits it: power P (W) spread as
    P / (4 pi) per steradian over the disk of area pi r^2 the light shows every receiver, so
    L = P / (4 pi^2 r^2) x colour (pinned against a Cycles render: tests/blender)."""
    c = np.array(color[:3], dtype=np.float64)
    if temperature_color is not None:
        c = c * np.array(temperature_color[:3], dtype=np.float64)
    power = float(energy) * 2.0 ** float(exposure)
    return power / (4.0 * math.pi ** 2 * float(radius) ** 2) * c


SUN_DISTANCE = 1e7      # a sun is previewed as a true sphere this far away (scene units)
SUN_MIN_HALF_ANGLE = 1e-6


def sun_light_sphere(axis, angle: float, color, strength: float, exposure: float, temperature_color=None):
    """(centre (3,), radius, RGB radiance) of the true sphere that stands for a sun light: a disk
    of angular diameter `angle` in the direction `axis` (the sun's local +Z, opposite to the way
    its light travels), SUN_DISTANCE from the origin, radiance Strength / (pi sin^2(angle / 2))
    so that its irradiance at normal incidence is Strength (W/m^2) x colour. Across a scene of
    size s around the origin its direction varies by s / SUN_DISTANCE and its irradiance by
    twice that: 2e-6 for a 10 m scene. Angle 0 (a delta light) is the limit of 1e-6 rad."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    half = max(0.5 * float(angle), SUN_MIN_HALF_ANGLE)
    c = np.array(color[:3], dtype=np.float64)
    if temperature_color is not None:
        c = c * np.array(temperature_color[:3], dtype=np.float64)
    E = float(strength) * 2.0 ** float(exposure)
    return a * SUN_DISTANCE, SUN_DISTANCE * math.sin(half), E / (math.pi * math.sin(half) ** 2) * c


WORLD_RADIUS = 1e11     # a constant world is previewed as a true sphere this large round the origin


# The kinds of light a scene's preview is made of, as the batch report breaks its error down by
# them: Area lights, emissive mesh faces, point, spot and sun lights, the world.
LIGHT_KINDS = ("area", "mesh", "point", "spot", "sun", "world")


def sphere_kinds(spheres) -> np.ndarray:
    """The kind (LIGHT_KINDS) of each sphere of a core.lights.Spheres: a world (world_sphere), a
    sun (sun_light_sphere), a spot (a cone), else a point light."""
    c = np.asarray(spheres.centres, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(spheres.radii, dtype=np.float64).reshape(-1)
    out = np.full(len(r), "point", dtype=object)
    if len(r):
        out[spheres.cone_rows()[:, 9] > -1] = "spot"
        out[np.linalg.norm(c, axis=1) >= 0.5 * SUN_DISTANCE] = "sun"
        out[r >= 0.5 * WORLD_RADIUS] = "world"
    return out


def distant(centres, radii) -> np.ndarray:
    """Per true sphere (centres (S, 3), radii (S,)): does it stand for light from infinity (a sun,
    sun_light_sphere; a world, world_sphere) rather than a lamp in the scene?"""
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    return (np.linalg.norm(c, axis=1) >= 0.5 * SUN_DISTANCE) | (r >= 0.5 * WORLD_RADIUS)


def world_sphere(radiance):
    """(centre, radius, radiance) of the true sphere that stands for a world of constant
    radiance: every receiver (within WORLD_RADIUS of the origin) is inside it and sees the
    radiance from every direction, as a constant Background lights it."""
    return np.zeros(3), WORLD_RADIUS, np.asarray(radiance, dtype=np.float64).reshape(3)


def spot_cone(matrix3, spot_size: float, spot_blend: float) -> np.ndarray:
    """A spot light's cone row for core.lights.Spheres: M = the inverse of its object's 3 x 3
    world matrix (row-major), cos_half = cos(spot_size / 2), smooth = 1 / ((1 - cos_half) x
    spot_blend), inf for blend 0 (a hard edge); Cycles' spot attenuation is then
    smoothstep((z - cos_half) x smooth), z the cosine from the light's local -Z of the direction
    to the receiver in that frame. Raises numpy.linalg.LinAlgError for a singular matrix."""
    Minv = np.linalg.inv(np.asarray(matrix3, dtype=np.float64))
    cos_half = math.cos(0.5 * float(spot_size))
    blend = float(spot_blend)
    smooth = math.inf if blend <= 0 or cos_half >= 1 else 1.0 / ((1.0 - cos_half) * blend)
    return np.r_[Minv.reshape(-1), cos_half, smooth]
