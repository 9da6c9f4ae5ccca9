"""The embedded procedural demo scene: no .blend needed.

A "stained-glass" ceiling of coloured triangle lights over a floor of
receiver points. Scalable by `lights` and `resolution`; later issues grow
it to the seed's size (~700 lights, ~1.3 M vertices).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lights import LightSet


@dataclass(frozen=True)
class DemoScene:
    lights: LightSet
    positions: np.ndarray  # (K, 3) receiver points
    normals: np.ndarray    # (K, 3)
    albedo: np.ndarray     # (K, 3)
    resolution: int


def stained_glass(lights: int = 48, resolution: int = 32, height: float = 2.0, seed: int = 5) -> DemoScene:
    """Triangles tiling a disc of radius 1.5 at `height`, facing down (one-sided),
    each with a saturated colour, above a 3 x 3 m floor sampled at resolution^2 points."""
    rng = np.random.default_rng(seed)
    ring = max(3, lights)
    ang = np.linspace(0, 2 * np.pi, ring + 1)
    radius = 1.5
    tris = []
    for i in range(ring):
        a0, a1 = ang[i], ang[i + 1]
        inner = 0.35 + 0.3 * (i % 3)
        # Clockwise seen from above = counter-clockwise seen from below: emits downward.
        tris.append([[inner * np.cos(a0), inner * np.sin(a0), height],
                     [radius * np.cos(a1), radius * np.sin(a1), height],
                     [radius * np.cos(a0), radius * np.sin(a0), height]])
    hue = rng.uniform(0, 1, ring)
    colour = np.clip(np.abs(((hue[:, None] * 6 + np.array([0, 4, 2])) % 6) - 3) - 1, 0, 1)  # HSV wheel
    lights_ = LightSet.from_polygons(np.array(tris).reshape(-1, 3), [3] * ring, 4.0 * (0.15 + colour))
    g = (np.arange(resolution) + 0.5) / resolution * 3.0 - 1.5
    xx, yy = np.meshgrid(g, g, indexing="xy")
    pos = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], 1)
    return DemoScene(lights_, pos, np.tile([0.0, 0.0, 1.0], (pos.shape[0], 1)),
                     np.full((pos.shape[0], 3), 0.8), resolution)
