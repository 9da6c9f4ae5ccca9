"""LightSet: uniform planar polygonal lights as plain arrays.

A LightSet is immutable. It keeps the arrays it was built from (so later
stages, e.g. incremental grid updates, can diff two sets) and the native
handle in which every polygon has been validated and prepared once.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _native
from ._arrays import real_array, xyz_array
from .errors import InvalidInputError


@dataclass(frozen=True, eq=False)
class LightSet:
    """P planar polygons with RGB radiance.

    vertices (V, 3) float64, world space; counts (P,) int32, vertices per
    polygon, consecutive in `vertices`; radiance (P, 3) float64, as Cycles
    renders it (W sr^-1 m^-2 per channel); two_sided (P,) bool.

    A one-sided polygon emits on the side from which its vertices appear
    counter-clockwise (toward its right-hand normal); two-sided ones emit on
    both sides. Radiance may be negative: lighting is linear in the lights,
    and a negative copy of a light is how an update removes it.
    """

    vertices: np.ndarray
    counts: np.ndarray
    radiance: np.ndarray
    two_sided: np.ndarray
    _handle: object = field(repr=False, compare=False)

    @classmethod
    def from_polygons(cls, vertices, counts, radiance, two_sided=False) -> "LightSet":
        """Validates and prepares polygons; raises InvalidInputError (a ValueError) naming the polygon."""
        verts = xyz_array(np.reshape(vertices, (-1, 3)) if np.size(vertices) == 0 else vertices, "vertices")
        cnt = real_array(counts, "counts", dtype=np.int64)
        if cnt.ndim != 1:
            raise InvalidInputError(f"counts must have shape (P,), got {cnt.shape}")
        if np.any(np.asarray(counts) != cnt):
            raise InvalidInputError("counts must be whole numbers")
        small = np.flatnonzero(cnt < 3)
        if small.size:
            i = int(small[0])
            raise InvalidInputError(f"polygon {i} has {int(cnt[i])} vertices (a polygon needs at least 3)")
        if int(cnt.sum()) != verts.shape[0]:
            raise InvalidInputError(f"counts add up to {int(cnt.sum())} but {verts.shape[0]} vertices were given")
        if cnt.size and cnt.max() > np.iinfo(np.int32).max:
            raise InvalidInputError("a polygon has too many vertices")
        P = cnt.shape[0]
        rad = real_array(radiance, "radiance")
        if rad.shape != (P, 3):
            raise InvalidInputError(f"radiance must have shape ({P}, 3), got {rad.shape}")
        bad = ~np.isfinite(rad).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InvalidInputError(f"polygon {i}: radiance {rad[i].tolist()} is not finite")
        two = np.asarray(two_sided)
        if two.dtype.kind not in "biu":
            raise InvalidInputError(f"two_sided must be a bool or (P,) bools, got dtype {two.dtype}")
        two = np.ascontiguousarray(np.broadcast_to(two.astype(bool), (P,)))
        cnt32 = np.ascontiguousarray(cnt, dtype=np.int32)
        handle = _native.call("lightset_create", verts, cnt32, rad, two.view(np.uint8))
        for a in (verts, cnt32, rad, two):
            a.setflags(write=False)
        return cls(verts, cnt32, rad, two, handle)

    @classmethod
    def from_triangles(cls, triangles, radiance, two_sided=False) -> "LightSet":
        """P triangles given as a (P, 3, 3) array [triangle, corner, xyz]."""
        tris = np.asarray(triangles)
        if tris.ndim != 3 or tris.shape[1:] != (3, 3):
            raise InvalidInputError(f"triangles must have shape (P, 3, 3), got {tris.shape}")
        return cls.from_polygons(tris.reshape(-1, 3), np.full(tris.shape[0], 3), radiance, two_sided)

    @classmethod
    def empty(cls) -> "LightSet":
        return cls.from_polygons(np.zeros((0, 3)), np.zeros(0, np.int32), np.zeros((0, 3)))

    def subset(self, indices) -> "LightSet":
        """The polygons at `indices`, in that order (this set itself when that is all of them:
        a LightSet never changes)."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size == len(self) and np.array_equal(idx, np.arange(len(self))):
            return self
        return LightSet.from_polygons(*self.arrays(idx))

    def arrays(self, indices) -> tuple:
        """(vertices, counts, radiance, two_sided) of the polygons at `indices`, in that order:
        what from_polygons takes, gathered without a loop per polygon."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        starts = np.concatenate([[0], np.cumsum(self.counts)])
        counts = self.counts[idx].astype(np.int64)
        first_out = np.concatenate([[0], np.cumsum(counts)[:-1]]) if len(idx) else np.zeros(0, np.int64)
        rows = np.repeat(starts[idx] - first_out, counts) + np.arange(int(counts.sum()))
        return self.vertices[rows], self.counts[idx], self.radiance[idx], self.two_sided[idx]

    def scaled(self, factor: float) -> "LightSet":
        """The same polygons with radiance times `factor` (-1 gives the set to subtract)."""
        return LightSet.from_polygons(self.vertices, self.counts, self.radiance * factor, self.two_sided)

    @staticmethod
    def concatenate(*sets: "LightSet") -> "LightSet":
        return LightSet.from_polygons(np.concatenate([s.vertices for s in sets]),
                                      np.concatenate([s.counts for s in sets]),
                                      np.concatenate([s.radiance for s in sets]),
                                      np.concatenate([s.two_sided for s in sets]))

    def __repr__(self) -> str:
        return (f"LightSet({len(self)} polygons, {self.vertices.shape[0]} vertices, "
                f"{int(self.two_sided.sum())} two-sided)")

    def __len__(self) -> int:
        return int(self.counts.shape[0])

    def polygon(self, i: int) -> np.ndarray:
        """Vertices (E, 3) of polygon i."""
        start = int(self.counts[:i].sum())
        return self.vertices[start:start + int(self.counts[i])]


def fan_triangles(counts) -> np.ndarray:
    """Triangles (T, 3) uint32 covering polygons stored one after another (a LightSet's
    vertices, counts): the fan (s, s + i, s + i + 1) of every polygon starting at vertex s."""
    counts = np.asarray(counts, dtype=np.int64).reshape(-1)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    per = np.maximum(counts - 2, 0)
    owner = np.repeat(np.arange(len(counts)), per)
    i = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per) + 1   # 1 .. count-2 per polygon
    s = starts[owner]
    return np.stack([s, s + i, s + i + 1], axis=1).astype(np.uint32).reshape(-1, 3)


def polygon_geometry(lights: "LightSet"):
    """Per polygon: vertex starts, centroid, bounding radius about it, unit
    Newell normal and area (fan from the first vertex), without a loop per polygon."""
    counts = lights.counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)])
    P = len(counts)
    if P == 0:
        return starts, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    V = lights.vertices
    owner = np.repeat(np.arange(P), counts)
    centroid = np.add.reduceat(V, starts[:-1], axis=0) / counts[:, None]
    radius = np.maximum.reduceat(np.linalg.norm(V - centroid[owner], axis=1), starts[:-1])
    # fan triangles (v0, v_k, v_k+1) for k = 1 .. count-2 of every polygon
    rel = V - V[starts[:-1]][owner]
    k = np.arange(len(V)) - starts[:-1][owner]
    fan = np.flatnonzero((k >= 1) & (k <= counts[owner] - 2))
    nv = np.zeros((P, 3))
    np.add.at(nv, owner[fan], 0.5 * np.cross(rel[fan], rel[fan + 1]))
    area = np.linalg.norm(nv, axis=1)
    normal = nv / np.maximum(area, 1e-300)[:, None]
    return starts, centroid, radius, normal, area


PLANE_EPSILON = 1e-6   # within this x a light's bounding radius of its plane, a point is in it


def in_plane(light: "LightSet", points) -> np.ndarray:
    """(M,) bool: the points that lie in the plane of the single polygon `light` (to within
    PLANE_EPSILON of its size, the kernel's own planarity limit): they see it edge-on."""
    _, centre, radius, normal, _ = polygon_geometry(light)
    height = (np.asarray(points, dtype=np.float64) - centre[0]) @ normal[0]
    return np.abs(height) <= PLANE_EPSILON * radius[0]
