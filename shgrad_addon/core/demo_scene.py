"""The embedded procedural demo scene: no .blend needed.

A stained-glass rose window of coloured triangle lights under a ceiling,
a few tilted coloured "LED" triangles hanging low among the objects (near
lights whose planes cut the receivers: the stiff cases), lighting a floor
and three spheres. Scalable from a few lights and a few thousand vertices
(tests) to the seed's size (713 lights, ~1.3 M vertices).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lights import LightSet
from .receivers import Receivers

SPHERES = ((-0.8, -0.5, 0.35, 0.35), (0.7, 0.6, 0.3, 0.3), (0.3, -0.9, 0.25, 0.25))  # x, y, z, radius


@dataclass(frozen=True)
class DemoScene:
    lights: LightSet
    receivers: Receivers
    floor_resolution: int   # the first floor_resolution^2 receivers are the floor, row-major in y then x
    floor_size: float
    sphere_counts: tuple = ()   # receivers after the floor: this many per sphere of SPHERES, in order

    @property
    def positions(self):
        return self.receivers.positions

    @property
    def normals(self):
        return self.receivers.normals

    @property
    def albedo(self):
        return self.receivers.albedo


def _hsv_colours(hue: np.ndarray, saturation: float = 0.85) -> np.ndarray:
    wheel = np.clip(np.abs(((hue[:, None] * 6 + np.array([0, 4, 2])) % 6) - 3) - 1, 0, 1)
    return (1 - saturation) + saturation * wheel


def _sphere_points(count: int, cx, cy, cz, r):
    i = np.arange(count) + 0.5
    z = 1 - 2 * i / count
    phi = np.pi * (1 + 5 ** 0.5) * i
    n = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    keep = n[:, 2] * r + cz > 1e-3  # above the floor
    return np.array([cx, cy, cz]) + r * n[keep], n[keep]


def stained_glass(lights: int = 713, receivers: int = 1_300_000, seed: int = 5, floor_size: float = 4.0,
                  near_fraction: float = 0.03) -> DemoScene:
    rng = np.random.default_rng(seed)
    n_near = max(0, int(round(near_fraction * lights))) if lights >= 10 else 0
    n_window = max(1, lights - n_near)
    # Rose window: concentric rings of triangles at z = 2.4, clockwise seen from
    # above = counter-clockwise from below, so they emit downward (one-sided).
    rings = max(1, int(np.sqrt(n_window / 6)))
    per_ring = np.diff(np.round(np.linspace(0, n_window, rings + 1)).astype(int))
    tris = []
    for k, m in enumerate(per_ring):
        r0, r1 = 1.6 * k / rings, 1.6 * (k + 1) / rings
        segments = m if k == 0 else max(1, (m + 1) // 2)  # the centre is a fan; rings are pairs of triangles
        a = np.linspace(0, 2 * np.pi, segments + 1) + 0.37 * k

        def at(r, t):
            return [r * np.cos(t), r * np.sin(t), 2.4]

        for j in range(segments):
            tris.append(np.array([at(r0, a[j]), at(r1, a[j]), at(r1, a[j + 1])]))
            if k > 0:
                tris.append(np.array([at(r0, a[j]), at(r1, a[j + 1]), at(r0, a[j + 1])]))
    tris = [t if np.cross(t[1] - t[0], t[2] - t[0])[2] < 0 else t[[0, 2, 1]] for t in tris]  # all face down
    window = np.array(tris)[:n_window]
    window_rad = 6.0 * _hsv_colours(rng.uniform(0, 1, len(window)))
    # Low LED triangles: small, tilted at random, two-sided, among the objects.
    centres = rng.uniform([-1.6, -1.6, 0.2], [1.6, 1.6, 0.9], (n_near, 1, 3))
    near = centres + rng.normal(size=(n_near, 3, 3)) * 0.08
    near_rad = 3.0 * _hsv_colours(rng.uniform(0, 1, n_near))
    all_tris = np.concatenate([window, near]) if n_near else window
    two = np.r_[np.zeros(len(window), bool), np.ones(n_near, bool)]
    light_set = LightSet.from_triangles(all_tris, np.concatenate([window_rad, near_rad]) if n_near else window_rad, two)
    # Receivers: ~70 % floor grid, the rest on three spheres.
    res = max(2, int(np.sqrt(0.7 * receivers)))
    g = (np.arange(res) + 0.5) / res * floor_size - floor_size / 2
    xx, yy = np.meshgrid(g, g, indexing="xy")
    floor_pos = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], 1)
    pos, nrm = [floor_pos], [np.tile([0.0, 0.0, 1.0], (floor_pos.shape[0], 1))]
    rest = max(0, receivers - floor_pos.shape[0])
    for cx, cy, cz, r in SPHERES:
        p, n = _sphere_points(max(8, int(rest * r * r / sum(s[3] ** 2 for s in SPHERES))), cx, cy, cz, r)
        pos.append(p)
        nrm.append(n)
    pos_parts = pos
    pos, nrm = np.concatenate(pos), np.concatenate(nrm)
    albedo = np.full((pos.shape[0], 3), 0.8)
    albedo[floor_pos.shape[0]:] = [0.9, 0.85, 0.75]
    return DemoScene(light_set, Receivers.from_arrays(pos, nrm, albedo), res, floor_size,
                     tuple(len(p) for p in pos_parts[1:]))


def floor_triangles(resolution: int, first: int = 0) -> np.ndarray:
    """(2 (r-1)^2, 3) uint32 triangles of an r x r row-major vertex grid starting at index `first`."""
    r = int(resolution)
    a = (np.arange(r - 1)[:, None] * r + np.arange(r - 1)[None, :]).ravel() + first
    return np.concatenate([np.stack([a, a + 1, a + r + 1], 1), np.stack([a, a + r + 1, a + r], 1)]).astype(np.uint32)


def receiver_triangles(scene: DemoScene, spheres: bool = True) -> np.ndarray:
    """Triangles over the demo's receiver vertices (for drawing them): the floor grid, and each
    sphere's points joined by their convex hull (points on a sphere: the hull is their
    spherical Delaunay triangulation). The hull also bridges the small hole cut where a sphere
    meets the floor; that patch faces the floor and is hidden from any camera above it.

    The sphere part needs scipy (imported here only: the demo and tests have it, Blender's
    Python need not); spheres=False gives the floor alone (the demo's choice without scipy)."""
    parts = [floor_triangles(scene.floor_resolution)]
    if spheres and scene.sphere_counts:
        from scipy.spatial import ConvexHull

        start = scene.floor_resolution ** 2
        for count in scene.sphere_counts:
            if count >= 4:
                hull = ConvexHull(scene.positions[start:start + count])
                parts.append(hull.simplices.astype(np.uint32) + np.uint32(start))
            start += count
    return np.concatenate(parts)
