"""Which receiver triangles the renderers draw with back-face culling.

A face lit on both sides (core/sides.py) is two triangles over vertices at the same
places: the front, and the reversed back over copies with negated normals and their
own radiance. Those are drawn with back-face culling, so the camera's side shows and
the two never fight in depth; so are the faces of a material with Backface Culling
on, which the viewport hides from behind. Every other triangle is drawn without
culling, as it always was: from behind it shows its one side's radiance.
"""
from __future__ import annotations

import numpy as np

_MIX = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], dtype=np.uint64)


def culled_vertices(receivers):
    """Per vertex (bool), or None: whose faces the renderers cull -- a material's Backface
    Culling (Receivers.culled) and both sides of a face shaded on both (Receivers.doubled)."""
    masks = [m for m in (getattr(receivers, "culled", None), getattr(receivers, "doubled", None)) if m is not None]
    if not masks:
        return None
    return masks[0] if len(masks) == 1 else masks[0] | masks[1]


def culled_first(positions, triangles, culled=None) -> tuple[np.ndarray, int]:
    """(triangles reordered as uint32, k): the first k triangles are drawn with back-face
    culling, the rest without. Culled are the faces drawn on both sides (another triangle covers
    the same vertex positions with the opposite winding) and those all of whose vertices are
    `culled` (per vertex, bool: culled_vertices; True: every triangle).
    Vertices are welded by a 64-bit hash of their exact coordinates: meshes without two vertices
    at one place (most dense meshes) cost one sort of the hashes."""
    tri = np.ascontiguousarray(triangles, dtype=np.int64).reshape(-1, 3)
    if culled is True:
        return tri.astype(np.uint32), len(tri)
    sided = _two_sided(positions, tri)
    if culled is not None and len(tri):
        sided |= np.asarray(culled, dtype=bool)[tri].all(axis=1)
    k = int(sided.sum())
    if k == 0:
        return tri.astype(np.uint32), 0
    return np.concatenate([tri[sided], tri[~sided]]).astype(np.uint32), k


def _two_sided(positions, tri: np.ndarray) -> np.ndarray:
    """Per triangle: is it one of a pair over the same positions with opposite windings?"""
    sided = np.zeros(len(tri), bool)
    if len(tri) == 0:
        return sided
    bits = np.ascontiguousarray(positions, dtype=np.float64).view(np.uint64).reshape(-1, 3)
    with np.errstate(over="ignore"):
        h = (bits * _MIX).sum(axis=1, dtype=np.uint64) ^ (bits[:, 0] >> np.uint64(29))
    uniq, weld, uses = np.unique(h, return_inverse=True, return_counts=True)
    weld = weld.reshape(-1)
    if len(uniq) == len(h):
        return sided
    shared = uses[weld] > 1
    cand = np.flatnonzero(shared[tri].all(axis=1))
    if cand.size == 0:
        return sided
    t = weld[tri[cand]]
    first = np.argmin(t, axis=1)
    rot = np.take_along_axis(t, (first[:, None] + np.arange(3)[None, :]) % 3, axis=1)
    forward = rot[:, 1] < rot[:, 2]
    n = np.int64(len(uniq))
    face = (rot[:, 0] * n + np.minimum(rot[:, 1], rot[:, 2])) * n + np.maximum(rot[:, 1], rot[:, 2])
    both = np.intersect1d(face[forward], face[~forward])
    sided[cand[np.isin(face, both)]] = True
    return sided


def drawn_radiance(receivers, radiance: np.ndarray) -> np.ndarray:
    """What the receivers show: their shaded radiance plus what they emit themselves (a
    Principled material with emission: Receivers.emission), or the radiance as it is."""
    emission = getattr(receivers, "emission", None)
    return radiance if emission is None else radiance + emission


def emitter_mesh(lights, seen) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions (V, 3), triangles (T, 3) uint32, radiance (V, 3)) of the light polygons the
    camera sees (`seen`, per polygon: collect's light_seen) that no receiver draws, each with
    the radiance it emits. The renderers draw this mesh with back-face culling throughout: a
    one-sided polygon (an area light, a one-sided emissive face) shows from its front only and
    is invisible from behind, as in Cycles; a two-sided one comes with its reversed twin."""
    seen = np.asarray(seen, dtype=bool).reshape(-1)
    if len(lights) == 0 or seen.size != len(lights) or not seen.any():
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint32), np.zeros((0, 3))
    from ..core.lights import fan_triangles

    idx = np.flatnonzero(seen)
    verts, counts, radiance, two = lights.arrays(idx)
    counts = np.asarray(counts, dtype=np.int64)
    tri = fan_triangles(counts).astype(np.int64)
    both = np.asarray(two, dtype=bool)[np.repeat(np.arange(len(idx)), np.maximum(counts - 2, 0))]
    tris = np.concatenate([tri, tri[both][:, ::-1]])
    return np.asarray(verts, dtype=np.float64), tris.astype(np.uint32), np.repeat(radiance, counts, axis=0)
