"""Environments: incident radiance that is the same at every point (a world of any node tree),
as SH coefficients for LightSet.environment.

The map is equirectangular, rows top-down: row y of H spans elevations
pi (1/2 - y/H) .. pi (1/2 - (y+1)/H) above the xy plane (the top row looks up +Z); column x
of W spans u = x/W .. (x+1)/W with direction (cos e sin(2 pi (u - 1/2)), cos e cos(2 pi (u -
1/2)), sin e): the middle column looks along +Y, three quarters across along +X. This is what
blender/world_probe.py renders (a panoramic Cycles camera turned to look up +Z), and each pixel
holds the radiance averaged over its cell, so the projection integrates exactly over each
cell's solid angle (a product rule in elevation and azimuth, samples per cell given by `sub`).
"""
from __future__ import annotations

import numpy as np

from .basis import sh_basis
from .errors import InvalidInputError

MAX_BANDS = 16


def map_directions(height: int, width: int, sub: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(directions (height*sub, width*sub, 3), solid angle of each (same shape)): `sub` x `sub`
    points per map cell (a midpoint rule in azimuth, in sin(elevation) in elevation), whose
    solid angles sum to each cell's exactly."""
    H, W = int(height) * sub, int(width) * sub
    # elevation edges equal in angle; within a cell, points equal in sin(e) (equal solid angle)
    edges = np.pi * (0.5 - np.arange(int(height) + 1) / int(height))
    s_top, s_bot = np.sin(edges[:-1]), np.sin(edges[1:])
    frac = (np.arange(sub) + 0.5) / sub
    s = (s_top[:, None] + (s_bot - s_top)[:, None] * frac[None]).reshape(-1)        # sin(e), top-down
    ds = np.repeat((s_top - s_bot) / sub, sub)
    u = (np.arange(W) + 0.5) / W
    az = 2 * np.pi * (u - 0.5)
    c = np.sqrt(np.clip(1 - s * s, 0, 1))
    d = np.stack([c[:, None] * np.sin(az)[None], c[:, None] * np.cos(az)[None], np.broadcast_to(s[:, None], (H, W))],
                 axis=-1)
    omega = ds[:, None] * np.full(W, 2 * np.pi / W)[None]
    return d, omega


def project_equirect(image, bands: int = MAX_BANDS, sub: int = 2) -> np.ndarray:
    """SH coefficients (bands*bands, 3) of an equirectangular radiance map (H, W, 3) laid out as
    the module docstring says, each cell's radiance taken as constant over it."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] < 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise InvalidInputError(f"an environment map must be (H, W, 3), got shape {img.shape}")
    if not np.all(np.isfinite(img[..., :3])):
        raise InvalidInputError("the environment map has non-finite pixels")
    if not 1 <= int(bands) <= MAX_BANDS:
        raise InvalidInputError(f"bands must be 1..{MAX_BANDS}, got {bands}")
    H, W = img.shape[:2]
    d, omega = map_directions(H, W, sub)
    L = np.repeat(np.repeat(img[..., :3], sub, axis=0), sub, axis=1)
    Y = sh_basis(int(bands), d.reshape(-1, 3))                                 # (P, N*N)
    return np.einsum("pi,pc->ic", Y * omega.reshape(-1, 1), L.reshape(-1, 3))
