"""LightSet: uniform planar polygonal lights, and sphere lights, as plain arrays.

A LightSet is immutable. It keeps the arrays it was built from (so later
stages, e.g. incremental grid updates, can diff two sets) and the native
handle in which every light has been validated and prepared once.

Two kinds of light share a set: P polygons (the set's len, its indices, every
per-polygon array) and S spheres (Blender's point lights: `spheres`, a Spheres
of plain arrays). Every evaluation through the native handle (sh_eval, the
grid) sums both. Code that works on polygon geometry sees the polygons only;
where a light index must name either kind (a plan's stiff pairs), index P + j
is sphere j (`LightSet.one`).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from . import _native
from ._arrays import offsets, real_array, xyz_array
from .errors import InvalidInputError


# a cone that covers every direction: identity M, cos_half -2 (so (z - cos_half) x smooth >= 1)
NO_CONE = np.r_[np.eye(3).reshape(-1), -2.0, 1.0]
NO_CONE.setflags(write=False)


@dataclass(frozen=True, eq=False)
class Spheres:
    """S uniformly emitting spheres: centres (S, 3), radii (S,) > 0, radiance (S, 3) as Cycles
    renders it, soft (S,) bool. soft: Cycles' Soft Falloff (on by default for point and spot
    lights): the light is a disk of the radius facing each receiver whose directions carry
    radiance L / cos (theta from the centre's direction); off: a true sphere (a receiver
    inside it sees L everywhere).

    cones (S, 11) or None: spot lights, Cycles' spot attenuation smoothstep((z - cos_half) x
    smooth) toward a receiver x, z = -q_z / |q|, q = M (x - centre): per sphere M row-major (the
    inverse of the light's world matrix, 9), cos_half = cos(spot_size / 2), smooth = 1 /
    ((1 - cos_half) x spot_blend) (inf: a hard edge); a row with cos_half <= -1 has no cone
    (NO_CONE). None: no sphere has one."""
    centres: np.ndarray
    radii: np.ndarray
    radiance: np.ndarray
    soft: np.ndarray
    cones: np.ndarray | None = None

    @classmethod
    def of(cls, centres, radii, radiance, soft=True, cones=None) -> "Spheres":
        c = xyz_array(np.reshape(centres, (-1, 3)) if np.size(centres) == 0 else centres, "sphere centres")
        S = c.shape[0]
        r = real_array(radii, "sphere radii") if np.size(radii) else np.zeros(0)
        if r.shape != (S,):
            raise InvalidInputError(f"sphere radii must have shape ({S},), got {r.shape}")
        bad = np.flatnonzero(~(np.isfinite(r) & (r > 0)))
        if bad.size:
            i = int(bad[0])
            raise InvalidInputError(f"sphere {i}: radius {r[i]!r} is not a positive finite number")
        L = xyz_array(radiance, "sphere radiance") if np.size(radiance) else np.zeros((0, 3))   # finite RGB rows
        if L.shape != (S, 3):
            raise InvalidInputError(f"sphere radiance must have shape ({S}, 3), got {L.shape}")
        soft = np.asarray(soft)
        if soft.dtype.kind not in "biu":
            raise InvalidInputError(f"sphere soft must be a bool or (S,) bools, got dtype {soft.dtype}")
        soft = np.ascontiguousarray(np.broadcast_to(soft.astype(bool), (S,)))
        if cones is not None:
            cones = np.array(cones, dtype=np.float64).reshape(-1, 11) if np.size(cones) else np.zeros((0, 11))
            if cones.shape != (S, 11):
                raise InvalidInputError(f"sphere cones must have shape ({S}, 11), got {cones.shape}")
            bad = np.flatnonzero(~np.isfinite(cones[:, :10]).all(axis=1) | ~(cones[:, 10] > 0))
            if bad.size:
                raise InvalidInputError(f"sphere {int(bad[0])}: its cone {cones[int(bad[0])].tolist()} is not a finite "
                                        f"matrix, cosine and positive smoothness")
            if np.all(cones[:, 9] <= -1):
                cones = None
        out = cls(np.ascontiguousarray(c), np.ascontiguousarray(r, np.float64), np.ascontiguousarray(L), soft,
                  None if cones is None else np.ascontiguousarray(cones))
        for a in (out.centres, out.radii, out.radiance, out.soft) + (() if out.cones is None else (out.cones,)):
            a.setflags(write=False)
        return out

    def cone_rows(self) -> np.ndarray:
        """(S, 11): every sphere's cone, NO_CONE where it has none."""
        return np.tile(NO_CONE, (len(self), 1)) if self.cones is None else self.cones

    @classmethod
    def none(cls) -> "Spheres":
        return cls.of(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))

    def __len__(self) -> int:
        return int(self.radii.shape[0])

    def take(self, indices) -> "Spheres":
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        return Spheres.of(self.centres[idx], self.radii[idx], self.radiance[idx], self.soft[idx],
                          None if self.cones is None else self.cones[idx])

    def key(self, j: int) -> bytes:
        """What sphere j is, bit for bit (an update diffs two sets by these)."""
        return (b"sphere" + self.centres[j].tobytes() + self.radii[j:j + 1].tobytes() + self.radiance[j].tobytes()
                + bytes([bool(self.soft[j])]) + self.cone_rows()[j].tobytes())

    @staticmethod
    def concatenate(*parts: "Spheres") -> "Spheres":
        cones = np.concatenate([p.cone_rows() for p in parts]) if any(p.cones is not None for p in parts) else None
        return Spheres.of(np.concatenate([p.centres for p in parts]), np.concatenate([p.radii for p in parts]),
                          np.concatenate([p.radiance for p in parts]), np.concatenate([p.soft for p in parts]),
                          cones)


_NO_SPHERES = None


def _no_spheres() -> Spheres:
    global _NO_SPHERES
    if _NO_SPHERES is None:
        _NO_SPHERES = Spheres.none()
    return _NO_SPHERES


MAX_ENVIRONMENT_BANDS = 16


def _environment_array(environment) -> np.ndarray | None:
    """An environment's SH coefficients, validated: (E*E, 3), 1 <= E <= 16, finite; or None."""
    if environment is None:
        return None
    env = np.array(environment, dtype=np.float64)
    E = int(round(np.sqrt(env.shape[0]))) if env.ndim == 2 else 0
    if env.ndim != 2 or env.shape[1] != 3 or E * E != env.shape[0] or not 1 <= E <= MAX_ENVIRONMENT_BANDS:
        raise InvalidInputError(f"environment must be (E*E, 3) SH coefficients, 1 <= E <= {MAX_ENVIRONMENT_BANDS}, "
                                f"got shape {env.shape}")
    if not np.all(np.isfinite(env)):
        raise InvalidInputError("environment coefficients must be finite")
    env.setflags(write=False)
    return env


@dataclass(frozen=True, eq=False)
class LightSet:
    """P planar polygons with RGB radiance.

    vertices (V, 3) float64, world space; counts (P,) int32, vertices per
    polygon, consecutive in `vertices`; radiance (P, 3) float64, as Cycles
    renders it (W sr^-1 m^-2 per channel); two_sided (P,) bool; occludes (P,) bool:
    the polygon is a face of a mesh, geometry that stops every other light's shadow
    rays in Cycles (an emissive mesh), where the shape of a Light object stops
    nothing (see lamps()).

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
    spheres: Spheres = field(default_factory=_no_spheres)
    # (E*E, 3) SH coefficients (this package's convention) of incident radiance that is the same at
    # every point: a world of any node tree, projected (core/environment.py). None: no such light.
    environment: np.ndarray | None = None
    occludes: np.ndarray = field(default=None, repr=False)

    @classmethod
    def from_polygons(cls, vertices, counts, radiance, two_sided=False, spheres: Spheres | None = None,
                      environment=None, *, occludes=False) -> "LightSet":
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
        occ = np.asarray(occludes)
        if occ.dtype.kind not in "biu" or occ.ndim > 1 or (occ.ndim == 1 and occ.shape != (P,)):
            raise InvalidInputError(f"occludes must be a bool or ({P},) bools, got {occ.dtype} of shape {occ.shape}")
        occ = np.ascontiguousarray(np.broadcast_to(occ.astype(bool), (P,)))
        cnt32 = np.ascontiguousarray(cnt, dtype=np.int32)
        handle = _native.call("lightset_create", verts, cnt32, rad, two.view(np.uint8))
        for a in (verts, cnt32, rad, two, occ):
            a.setflags(write=False)
        env = _environment_array(environment)
        if spheres is None or len(spheres) == 0:
            return cls(verts, cnt32, rad, two, handle, _no_spheres(), env, occ)
        if not isinstance(spheres, Spheres):
            raise InvalidInputError(f"spheres must be a Spheres, got {type(spheres).__name__}")
        _native.call("lightset_add_spheres", handle, spheres.centres, spheres.radii, spheres.radiance,
                     spheres.soft.view(np.uint8), cones=spheres.cones)
        return cls(verts, cnt32, rad, two, handle, spheres, env, occ)

    @classmethod
    def from_spheres(cls, centres, radii, radiance, soft=True) -> "LightSet":
        """Sphere lights only (Spheres.of validates them)."""
        return cls.from_polygons(np.zeros((0, 3)), np.zeros(0, np.int32), np.zeros((0, 3)),
                                 spheres=Spheres.of(centres, radii, radiance, soft))

    def with_spheres(self, spheres: Spheres) -> "LightSet":
        """These polygons with `spheres` (instead of this set's own)."""
        if spheres is self.spheres:
            return self
        return LightSet.from_polygons(self.vertices, self.counts, self.radiance, self.two_sided, spheres,
                                      self.environment, occludes=self.occludes)

    def with_environment(self, environment) -> "LightSet":
        """These polygons and spheres with `environment` ((E*E, 3) SH coefficients, or None)."""
        if environment is None and self.environment is None:
            return self
        return LightSet(self.vertices, self.counts, self.radiance, self.two_sided, self._handle, self.spheres,
                        _environment_array(environment), self.occludes)

    @property
    def light_count(self) -> int:
        """Polygons, spheres and the environment (one light)."""
        return len(self) + len(self.spheres) + (self.environment is not None)

    def kept(self, indices) -> "LightSet":
        """The polygons at `indices` with every sphere: what a plan's `kept` leaves to evaluate."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size == len(self) and np.array_equal(idx, np.arange(len(self))):
            return self
        return LightSet.from_polygons(*self.arrays(idx), self.spheres, self.environment,
                                      occludes=self.occludes[idx])

    def one(self, index: int) -> "LightSet":
        """The single light at `index` in the shared index space: polygon index (< len), or
        sphere index - len."""
        i = int(index)
        if i < len(self):
            return self.subset([i])
        return LightSet.empty().with_spheres(self.spheres.take([i - len(self)]))

    def key(self, index: int) -> bytes:
        """What light `index` (shared index space) is, bit for bit."""
        i = int(index)
        if i >= len(self):
            return self.spheres.key(i - len(self))
        return polygon_key(self, i, int(self.starts[i]))

    @classmethod
    def from_triangles(cls, triangles, radiance, two_sided=False, *, occludes=False) -> "LightSet":
        """P triangles given as a (P, 3, 3) array [triangle, corner, xyz]."""
        tris = np.asarray(triangles)
        if tris.ndim != 3 or tris.shape[1:] != (3, 3):
            raise InvalidInputError(f"triangles must have shape (P, 3, 3), got {tris.shape}")
        return cls.from_polygons(tris.reshape(-1, 3), np.full(tris.shape[0], 3), radiance, two_sided,
                                 occludes=occludes)

    @classmethod
    def empty(cls) -> "LightSet":
        return cls.from_polygons(np.zeros((0, 3)), np.zeros(0, np.int32), np.zeros((0, 3)))

    def subset(self, indices) -> "LightSet":
        """The polygons at `indices`, in that order, without spheres (kept: with them). This set
        itself when that is all of it: a LightSet never changes."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if (idx.size == len(self) and np.array_equal(idx, np.arange(len(self))) and len(self.spheres) == 0
                and self.environment is None):
            return self
        return LightSet.from_polygons(*self.arrays(idx), occludes=self.occludes[idx])

    def lamps(self) -> "LightSet":
        """The lights that are not geometry: the polygons that do not occlude (Light objects'
        shapes), every sphere and the environment. In Cycles a mesh face stops shadow rays and
        a Light object stops none: an emitting face in front of these hides them (the
        shadowed transfer's through-emitter rows, core/shadow.py)."""
        if not self.occludes.any():
            return self
        keep = np.flatnonzero(~self.occludes)
        return LightSet.from_polygons(*self.arrays(keep), self.spheres, self.environment)

    def arrays(self, indices) -> tuple:
        """(vertices, counts, radiance, two_sided) of the polygons at `indices`, in that order:
        what from_polygons takes, gathered without a loop per polygon."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        starts = self.starts
        counts = self.counts[idx].astype(np.int64)
        first_out = offsets(counts)[:-1]
        rows = np.repeat(starts[idx] - first_out, counts) + np.arange(int(counts.sum()))
        return self.vertices[rows], self.counts[idx], self.radiance[idx], self.two_sided[idx]

    def scaled(self, factor: float) -> "LightSet":
        """The same lights with radiance times `factor` (-1 gives the set to subtract)."""
        sp = self.spheres
        spheres = Spheres.of(sp.centres, sp.radii, sp.radiance * factor, sp.soft, sp.cones) if len(sp) else None
        env = None if self.environment is None else self.environment * factor
        return LightSet.from_polygons(self.vertices, self.counts, self.radiance * factor, self.two_sided, spheres,
                                      env, occludes=self.occludes)

    def only(self, polygons, spheres, environment: bool) -> "LightSet":
        """The same lights, those not selected black: polygons (P,) and spheres (S,) bools say
        which keep their radiance, environment whether the world does. Every surface stays where
        it is (what ends or stops shadow rays is unchanged), so by linearity the radiance each
        selection gives adds up to the whole set's."""
        keep_p = np.asarray(polygons, dtype=bool).reshape(-1)
        keep_s = np.asarray(spheres, dtype=bool).reshape(-1)
        if keep_p.shape != (len(self.counts),) or keep_s.shape != (len(self.spheres),):
            raise InvalidInputError(f"only() needs ({len(self.counts)},) polygon and ({len(self.spheres)},) sphere "
                                    f"bools, got {keep_p.shape} and {keep_s.shape}")
        sp = self.spheres
        spheres_out = Spheres.of(sp.centres, sp.radii, sp.radiance * keep_s[:, None], sp.soft, sp.cones) \
            if len(sp) else None
        env = self.environment if environment else None
        return LightSet.from_polygons(self.vertices, self.counts, self.radiance * keep_p[:, None], self.two_sided,
                                      spheres_out, env, occludes=self.occludes)

    @staticmethod
    def concatenate(*sets: "LightSet") -> "LightSet":
        spheres = [s.spheres for s in sets if len(s.spheres)]
        envs = [s.environment for s in sets if s.environment is not None]
        env = None
        if envs:   # radiance adds: the sum, at the largest order
            env = np.zeros((max(len(e) for e in envs), 3))
            for e in envs:
                env[:len(e)] += e
        return LightSet.from_polygons(np.concatenate([s.vertices for s in sets]),
                                      np.concatenate([s.counts for s in sets]),
                                      np.concatenate([s.radiance for s in sets]),
                                      np.concatenate([s.two_sided for s in sets]),
                                      Spheres.concatenate(*spheres) if spheres else None, env,
                                      occludes=np.concatenate([s.occludes for s in sets]))

    def __repr__(self) -> str:
        return (f"LightSet({len(self)} polygons, {self.vertices.shape[0]} vertices, "
                f"{int(self.two_sided.sum())} two-sided, {len(self.spheres)} spheres"
                + (f", an environment of {int(round(np.sqrt(len(self.environment))))} bands)"
                   if self.environment is not None else ")"))

    def __len__(self) -> int:
        return int(self.counts.shape[0])

    @functools.cached_property
    def starts(self) -> np.ndarray:
        """(P + 1,) int64: polygon i's vertices are rows starts[i]:starts[i + 1] of `vertices`."""
        starts = offsets(self.counts)
        starts.setflags(write=False)
        return starts

    def polygon(self, i: int) -> np.ndarray:
        """Vertices (E, 3) of polygon i."""
        start = int(self.starts[i])
        return self.vertices[start:start + int(self.counts[i])]


def polygon_key(lights: "LightSet", i: int, start: int) -> bytes:
    """What polygon i (its vertices from row `start`) is, bit for bit: vertices, radiance, sides,
    whether it occludes."""
    return (lights.vertices[start:start + int(lights.counts[i])].tobytes() + lights.radiance[i].tobytes()
            + bytes([bool(lights.two_sided[i]) | bool(lights.occludes[i]) << 1]))


def fan_triangles(counts) -> np.ndarray:
    """Triangles (T, 3) uint32 covering polygons stored one after another (a LightSet's
    vertices, counts): the fan (s, s + i, s + i + 1) of every polygon starting at vertex s."""
    counts = np.asarray(counts, dtype=np.int64).reshape(-1)
    starts = offsets(counts)[:-1]
    per = np.maximum(counts - 2, 0)
    owner = np.repeat(np.arange(len(counts)), per)
    i = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per) + 1   # 1 .. count-2 per polygon
    s = starts[owner]
    return np.stack([s, s + i, s + i + 1], axis=1).astype(np.uint32).reshape(-1, 3)


def polygon_geometry(lights: "LightSet"):
    """Per polygon: vertex starts, centroid, bounding radius about it, unit
    Newell normal and area (fan from the first vertex), without a loop per polygon."""
    counts = lights.counts.astype(np.int64)
    starts = lights.starts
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
    PLANE_EPSILON of its size, the kernel's own planarity limit): they see it edge-on. A sphere
    (a set without polygons) has no plane: none."""
    if len(light) == 0:
        return np.zeros(len(np.asarray(points).reshape(-1, 3)), bool)
    _, centre, radius, normal, _ = polygon_geometry(light)
    height = (np.asarray(points, dtype=np.float64) - centre[0]) @ normal[0]
    return np.abs(height) <= PLANE_EPSILON * radius[0]


@dataclass(frozen=True)
class LightGeometry:
    """Per light of a set in the shared index space (polygons, then spheres): what the plan's
    stiffness model needs. centre (L, 3), bounding radius (L,), unit normal (L, 3; zero for a
    sphere), area (L,: a sphere's is pi r^2, the disk it shows), radiance (L, 3), two_sided
    (L,), sphere (L,) bool, soft (L,) bool (a soft sphere; False for polygons), cone (L, 11): a
    spot's cone (Spheres.cones), NO_CONE for every other light."""
    centre: np.ndarray
    radius: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    radiance: np.ndarray
    two_sided: np.ndarray
    sphere: np.ndarray
    soft: np.ndarray
    cone: np.ndarray

    def take(self, indices) -> "LightGeometry":
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        return LightGeometry(*(getattr(self, f)[idx] for f in ("centre", "radius", "normal", "area", "radiance",
                                                               "two_sided", "sphere", "soft", "cone")))

    def __len__(self) -> int:
        return int(self.radius.shape[0])


def light_geometry(lights: "LightSet") -> LightGeometry:
    """LightGeometry of every polygon and sphere of `lights` (shared index space)."""
    _, centroid, radius, normal, area = polygon_geometry(lights)
    sp = lights.spheres
    S = len(sp)
    return LightGeometry(np.concatenate([centroid, sp.centres]), np.concatenate([radius, sp.radii]),
                         np.concatenate([normal, np.zeros((S, 3))]), np.concatenate([area, np.pi * sp.radii ** 2]),
                         np.concatenate([lights.radiance, sp.radiance]),
                         np.concatenate([lights.two_sided, np.ones(S, bool)]),
                         np.concatenate([np.zeros(len(lights), bool), np.ones(S, bool)]),
                         np.concatenate([np.zeros(len(lights), bool), sp.soft]),
                         np.concatenate([np.tile(NO_CONE, (len(lights), 1)), sp.cone_rows()]))


# ------------------------------------------------------------ identity and set difference
#
# A light edit is followed by evaluating what changed: the polygons (and spheres) of the old
# set missing from the new one, negated, and those of the new set missing from the old one.
# Identity is bit for bit (polygon_key), so a light moved and moved back is the same light.

def polygon_keys(lights: "LightSet") -> list:
    """polygon_key of every polygon of `lights`, in order."""
    starts = lights.starts
    return [polygon_key(lights, i, int(starts[i])) for i in range(len(lights))]


def _changed_in_place(old: "LightSet", new: "LightSet"):
    """When both sets list polygons of the same sizes in the same order (a light moved,
    resized or recoloured), the indices whose polygon differs bit for bit, found without a
    Python loop; None when the layouts differ."""
    if len(old) != len(new) or not np.array_equal(old.counts, new.counts):
        return None
    if len(old) == 0:
        return np.zeros(0, dtype=np.int64)
    vert_diff = np.any(_bits(old.vertices) != _bits(new.vertices), axis=1)
    changed = np.logical_or.reduceat(vert_diff, old.starts[:-1])
    changed |= np.any(_bits(old.radiance) != _bits(new.radiance), axis=1)
    changed |= (old.two_sided != new.two_sided) | (old.occludes != new.occludes)
    return np.flatnonzero(changed)


def _bits(a) -> np.ndarray:
    """float64 data as int64 bit patterns: -0.0 differs from 0.0, as in the bytes of a key."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _multiset_difference(old_keys, new_keys):
    pool: dict = {}
    for i, k in enumerate(old_keys):
        pool.setdefault(k, []).append(i)
    added = []
    for j, k in enumerate(new_keys):
        bucket = pool.get(k)
        if bucket:
            bucket.pop()
        else:
            added.append(j)
    return sorted(i for bucket in pool.values() for i in bucket), added


def polygon_difference(old: "LightSet", new: "LightSet"):
    """Indices of polygons of `old` missing from `new`, and of `new` missing from `old` (as
    multisets of exact polygons: vertices, radiance, sidedness, occlusion). Same layout (the
    usual light edit): the polygons changed in place, which is the multiset difference or, if
    an edit only reordered equal polygons, a superset of it (still exact, as old and new are
    both evaluated)."""
    in_place = _changed_in_place(old, new)
    if in_place is not None:
        return in_place.tolist(), in_place.tolist()
    return _multiset_difference(polygon_keys(old), polygon_keys(new))


def sphere_difference(old: Spheres, new: Spheres):
    """Indices of spheres of `old` missing from `new` and of `new` missing from `old` (multisets
    of exact spheres); same count: those that changed in place (as polygon_difference)."""
    if len(old) == len(new):
        changed = (np.any(_bits(old.centres) != _bits(new.centres), axis=1) | (_bits(old.radii) != _bits(new.radii))
                   | np.any(_bits(old.radiance) != _bits(new.radiance), axis=1) | (old.soft != new.soft)
                   | np.any(_bits(old.cone_rows()) != _bits(new.cone_rows()), axis=1))
        idx = np.flatnonzero(changed).tolist()
        return idx, idx
    return _multiset_difference([old.key(i) for i in range(len(old))], [new.key(j) for j in range(len(new))])


def environment_difference(old, new, order: int):
    """(N*N, 3) new minus old environment at `order` bands, or None when they are the same."""
    if old is None and new is None:
        return None
    nc = order * order
    a, b = np.zeros((nc, 3)), np.zeros((nc, 3))
    if old is not None:
        a[:min(nc, len(old))] = old[:nc]
    if new is not None:
        b[:min(nc, len(new))] = new[:nc]
    if old is not None and new is not None and np.array_equal(a, b):
        return None
    return b - a


def environment_change(old, new):
    """new minus old environment coefficients (at the larger size), None when the same."""
    if old is None and new is None:
        return None
    size = max(0 if old is None else len(old), 0 if new is None else len(new))
    diff = np.zeros((size, 3))
    if new is not None:
        diff[:len(new)] += new
    if old is not None:
        diff[:len(old)] -= old
    return diff if np.any(diff != 0) else None
