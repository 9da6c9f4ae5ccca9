"""Where a receiver's visibility toward the lights ends: the lights' own surfaces.

Cycles' shadow rays end at the light they aim for, so geometry behind a light (the
ceiling a panel hangs under, the wall a strip is mounted on, the shade round a bulb
seen from outside it) never shadows it. Shadowed PRT transfer has one visibility
function per receiver for all lights, so it ends each ray where it first meets a
light surface from the side that light emits to (native shg_shadowed_transfer's
`lights`): occluders count only short of it, and a ray that meets no light is traced
to infinity (what world and sun light need).

The surfaces, as triangles wound to face where they emit:
  - each polygon light as its fan, and once more reversed when it is two-sided;
    a polygon that occludes (a mesh's emitting face, LightSet.occludes) goes to the
    emitters instead, wound the same way: it ends rays met from its front as the
    other lights do, and those rays are told apart, for in Cycles it hides every
    light behind it (shadow.py, the through-emitter rows); a ray that meets a
    one-sided one from behind is occluded there (it is geometry);
  - each true or soft sphere (point and spot lights with a radius) as an icosphere
    circumscribing it, facing out (a ray from inside a sphere light meets no front), with
    a mounting slab for each wall or ceiling close behind it (`_bulb_slabs`);
  - no surface for radius-0 points, suns and worlds (light from infinity:
    light_shapes.distant).
`parts` names every light's surface by its geometry alone (a light dimmed or
recoloured ends the same rays), with its bounding box: what an incremental re-trace
needs to find the receivers whose rays a moved, added or removed light can reach.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .light_shapes import distant
from .lights import LightSet, fan_triangles, polygon_geometry


def _icosphere() -> tuple[np.ndarray, np.ndarray]:
    """Unit icosahedron subdivided once (42 vertices, 80 triangles, outward winding),
    scaled so that every face lies outside the unit sphere."""
    t = (1 + 5 ** 0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6),
         (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
         (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, dtype=np.float64) / np.linalg.norm(p) for p in v]
    mid: dict = {}

    def middle(a, b):
        k = (min(a, b), max(a, b))
        if k not in mid:
            m = verts[a] + verts[b]
            verts.append(m / np.linalg.norm(m))
            mid[k] = len(verts) - 1
        return mid[k]

    faces = []
    for a, b, c in f:
        ab, bc, ca = middle(a, b), middle(b, c), middle(c, a)
        faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
    V, F = np.array(verts), np.array(faces, dtype=np.int64)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    inner = np.min(np.einsum("ij,ij->i", n / np.linalg.norm(n, axis=1)[:, None], V[F[:, 0]]))
    return V / inner, F


_ICO_V, _ICO_F = _icosphere()


def _plane_axes(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit a, b with (a, b, n) right-handed."""
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(n, a)


MOUNT_REACH = 2.0       # an occluder within this x a light's bounding radius behind it is its mounting
MOUNT_PROBES = 5        # probe rays per light side: its centroid and up to four points halfway to its corners


class _Mesh:
    """Triangles gathered light by light, with each light's key and box."""

    def __init__(self):
        self.verts, self.tris, self.base = [], [], 0

    def add(self, v, t):
        self.verts.append(v)
        self.tris.append(t + self.base)
        self.base += len(v)

    def arrays(self):
        if not self.verts:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int32)
        return (np.ascontiguousarray(np.concatenate(self.verts)),
                np.ascontiguousarray(np.concatenate(self.tris), dtype=np.int32))


_SQUARE = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)


def _square(centre, normal, half):
    """A square about `centre` in the plane of `normal`, wound to face it."""
    a, b = _plane_axes(normal)
    return centre + half * np.array([-a - b, a - b, a + b, -a + b])


@dataclass(frozen=True)
class LightSurfaces:
    """Where rays end (native shg_light_ends), as triangle meshes (vertices (V, 3), triangles
    (T, 3) int32) that count only when met from their front:

      surfaces      each light's own surface, facing where it emits;
      emitters      the surfaces of the polygons that occlude, wound likewise;
      mounts        for each side of a polygon light with an occluder within MOUNT_REACH x its
                    bounding radius behind it (the ceiling above a panel, the wall behind a
                    strip: its mounting), the near face of a slab: the light's plane over the
                    whole of the receivers' bounds (band-limited light spreads ~pi/N round the
                    light, over every direction of that plane a receiver may look), facing
                    that side;
      mount_backs   the slab's far face, 1.5 x the measured gap (plus a margin) behind it,
                    facing the same way.

    A ray past a near face is visible when the first occluder it meets lies inside the slab:
    band-limited light spreads round the light, and the light's own mounting must not take
    it away there, while an occluder in front of the plane, or anything past an empty slab,
    still shadows. parts: {key: (copies, box (6,))} per light surface and per slab, the key
    made of its geometry (a slab's: its near face and depth), the box bounding it: what an
    incremental re-trace needs to find the rays a moved, added or removed light can meet.
    """
    vertices: np.ndarray
    triangles: np.ndarray
    mount_vertices: np.ndarray
    mount_triangles: np.ndarray
    back_vertices: np.ndarray
    parts: dict
    emitter_vertices: np.ndarray
    emitter_triangles: np.ndarray

    @classmethod
    def none(cls) -> "LightSurfaces":
        z = np.zeros((0, 3))
        t = np.zeros((0, 3), np.int32)
        return cls(z, t, z, t, z, {}, z, t)

    @classmethod
    def of(cls, lights: LightSet, lo=None, hi=None, occluders=None) -> "LightSurfaces":
        """The surfaces of `lights`; with the receivers' bounds lo, hi and the occluders (a
        shadow.OcclusionScene) also the mounting slabs of the polygon lights."""
        if lights.light_count == 0:
            return cls.none()
        surf, emit, mount, back = _Mesh(), _Mesh(), _Mesh(), []
        parts: dict = {}
        starts = lights.starts
        slabs = _mounting_slabs(lights, lo, hi, occluders) if occluders is not None and len(lights) else {}
        for i in range(len(lights)):
            v = lights.vertices[starts[i]:starts[i + 1]]
            fan = fan_triangles([len(v)]).astype(np.int64)
            two, occ = bool(lights.two_sided[i]), bool(lights.occludes[i])
            (emit if occ else surf).add(v, np.concatenate([fan, fan[:, ::-1]]) if two else fan)
            _count(parts, b"".join([b"e" if occ else b"p", v.tobytes(), bytes([two])]), v)
            # (a slab is a part of its own: a light slid in its plane keeps it, and only the
            # light's own surface, old and new, bounds what a re-trace must look at)
            for near, far, depth in slabs.get(i, ()):
                mount.add(near, _SQUARE)
                back.append(far)
                _count(parts, b"m" + near.tobytes() + np.float64(depth).tobytes(), np.concatenate([near, far]))
        sp = lights.spheres
        if len(sp):
            near = ~distant(sp.centres, sp.radii) & (sp.radii > 0)
            bulbs = np.flatnonzero(near)
            bulb_slabs = _bulb_slabs(sp, bulbs, lo, hi, occluders) if occluders is not None and len(bulbs) else {}
            for j in bulbs.tolist():
                v = sp.centres[j] + float(sp.radii[j]) * _ICO_V
                surf.add(v, _ICO_F)
                _count(parts, b"s" + v.tobytes(), v)
                for near_face, far, depth in bulb_slabs.get(j, ()):
                    mount.add(near_face, _SQUARE)
                    back.append(far)
                    _count(parts, b"m" + near_face.tobytes() + np.float64(depth).tobytes(),
                           np.concatenate([near_face, far]))
        sv, st = surf.arrays()
        ev, et = emit.arrays()
        mv, mt = mount.arrays()
        bv = np.ascontiguousarray(np.concatenate(back)) if back else np.zeros((0, 3))
        return cls(sv, st, mv, mt, bv, parts, ev, et)

    def __len__(self) -> int:
        """Light surface triangles, the emitters' included."""
        return len(self.triangles) + len(self.emitter_triangles)

    @property
    def slabs(self) -> int:
        return len(self.mount_triangles) // 2

    def changed_boxes(self, previous: "LightSurfaces") -> np.ndarray:
        """(B, 6) boxes of the surfaces that differ between `previous` and self (moved, added,
        removed or with another number of copies): a receiver none of whose rays meets
        them ends every ray where it did."""
        out = []
        for key in set(self.parts) | set(previous.parts):
            a, b = previous.parts.get(key), self.parts.get(key)
            if a is not None and b is not None and a[0] == b[0]:
                continue
            out.append((a or b)[1])
        return np.array(out, dtype=np.float64).reshape(-1, 6)


def _count(parts: dict, key: bytes, pts: np.ndarray) -> None:
    copies, _ = parts.get(key, (0, None))
    parts[key] = (copies + 1, np.r_[pts.min(axis=0), pts.max(axis=0)])


# A bulb's mounting: a surface within this fraction of the receivers' half-diagonal (about pi / 16,
# the angle band-limited light spreads at the finest order, seen from that far), or MOUNT_REACH x
# its radius if more, in one of the probe directions
BULB_REACH = 0.2
BULB_SLABS = 3          # at most this many per bulb (a corner: two walls and the ceiling)
BULB_APART = 0.5        # their surfaces' normals at least 60 degrees apart (cos < this)


def _first_hits(occluders, o, d, tnear, tfar, steps: int = 20) -> np.ndarray:
    """Distance along each unit d to the first occluder in (tnear, tfar] (bisection to 2^-steps
    of the reach), inf where there is none."""
    hit = occluders.occluded(o, d, tnear=tnear, tfar=tfar)
    lo, hi = np.array(tnear, np.float64), np.array(tfar, np.float64)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        h = occluders.occluded(o, d, tnear=tnear, tfar=mid)
        hi, lo = np.where(h, mid, hi), np.where(h, lo, mid)
    return np.where(hit, hi, np.inf)


def _bulb_slabs(spheres, bulbs, lo, hi, occluders) -> dict:
    """{sphere: [(near face (4, 3), far face (4, 3), depth)]}: mounting slabs of the sphere lights
    (point and spot bulbs) with a surface near them, as _mounting_slabs makes them for polygons.
    A ray seldom meets a small bulb itself, so the wall or ceiling just behind it would take
    away the light band-limited SH spreads round it. Each surface found by probes from the
    bulb's centre (the icosphere's 42 directions) gets a slab: the plane through the centre
    parallel to it (its normal from three probe hits round the nearest one), over the
    receivers' bounds, facing the room, 1.5 x the gap deep. Not when the probes also meet
    something within reach on the room's side: the bulb is then enclosed (a shade round it),
    and what encloses it must go on shadowing."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    box_centre, box_half = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    dirs = _ICO_V / np.linalg.norm(_ICO_V, axis=1, keepdims=True)
    bulbs = np.asarray(bulbs, np.int64)
    radii = spheres.radii[bulbs].astype(np.float64)
    reaches = np.maximum(MOUNT_REACH * radii, BULB_REACH * box_half)
    # every bulb's probes in one batch of rays (a scene may hold a thousand bulbs)
    K = len(dirs)
    all_gaps = _first_hits(occluders, np.repeat(spheres.centres[bulbs], K, axis=0), np.tile(dirs, (len(bulbs), 1)),
                           np.repeat(1e-6 * radii, K), np.repeat(reaches, K)).reshape(len(bulbs), K)
    out: dict = {}
    for b, j in enumerate(bulbs.tolist()):
        c, r, reach, gaps = spheres.centres[j], float(radii[b]), float(reaches[b]), all_gaps[b]
        taken: list = []
        for k in np.argsort(gaps).tolist():
            if not np.isfinite(gaps[k]) or len(taken) == BULB_SLABS:
                break
            u = dirs[k]
            # the surface's own plane, from three hits round this probe (a probe direction is up to
            # ~16 degrees off the surface's normal, and the slab spans the receivers' bounds)
            a, b = _plane_axes(u)
            fan = np.array([u, u + 0.1 * a, u + 0.1 * b])
            fan /= np.linalg.norm(fan, axis=1, keepdims=True)
            t = _first_hits(occluders, np.broadcast_to(c, fan.shape), fan, np.full(3, 1e-6 * r),
                            np.full(3, 2 * reach), steps=52)   # (to rounding: the plane spans the bounds)
            if not np.all(np.isfinite(t)):
                continue
            p = c + t[:, None] * fan
            n = np.cross(p[1] - p[0], p[2] - p[0])
            if np.linalg.norm(n) == 0:
                continue
            n = n / np.linalg.norm(n)
            if n @ (c - p[0]) < 0:
                n = -n                                   # facing the bulb, away from its surface
            if any(n @ m > BULB_APART for m, _ in taken):
                continue                                 # the same surface seen from another probe
            if np.any(np.isfinite(gaps[dirs @ n > BULB_APART])):
                continue   # a surface on the other side as well: a shade round the bulb, not a mounting
            gap = float(n @ (c - p[0]))
            if not 0 <= gap <= reach:
                continue
            taken.append((n, gap))
        if taken:
            out[j] = [_slab(n, c, gap, r, box_centre, box_half) for n, gap in taken]
    return out


def _mounting_slabs(lights: LightSet, lo, hi, occluders) -> dict:
    """{polygon: [(near face (4, 3), far face (4, 3), depth)]} for the sides of the polygon
    lights with an occluder within MOUNT_REACH x their bounding radius behind them, found by
    probe rays from points of the light (just in front of it, so that a coplanar surface
    counts) straight back, the gap to it by bisection of the probes' reach."""
    _, centroid, radius, normal, _ = polygon_geometry(lights)
    starts = lights.starts
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    box_centre, box_half = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    sides = [(i, s) for i in range(len(lights)) for s in ((1.0, -1.0) if lights.two_sided[i] else (1.0,))
             if radius[i] > 0]
    if not sides:
        return {}
    origins, dirs, owner, lift = [], [], [], []
    for k, (i, s) in enumerate(sides):
        v = lights.vertices[starts[i]:starts[i + 1]]
        pts = [centroid[i]] + [centroid[i] + 0.5 * (p - centroid[i]) for p in v[:MOUNT_PROBES - 1]]
        up = 1e-4 * radius[i]   # probes start this far in front of the light
        for p in pts:
            origins.append(p + s * up * normal[i])
            dirs.append(-s * normal[i])
            owner.append(k)
            lift.append(up)
    o, d, owner, lift = np.array(origins), np.array(dirs), np.array(owner), np.array(lift)
    limit = MOUNT_REACH * radius[[i for i, _ in sides]][owner] + lift
    # something in the light's own plane (a flush mounting; an emissive face, which is its own
    # light) is within 2 lifts; the mounting proper is the first thing past that
    flush = occluders.occluded(o, d, tfar=2 * lift)
    hit = occluders.occluded(o, d, tnear=2 * lift, tfar=limit)
    gap_lo, gap_hi = 2 * lift, limit.copy()
    for _ in range(20):     # the distance to the first occluder past the plane, to 2^-20 of the reach
        mid = 0.5 * (gap_lo + gap_hi)
        h = occluders.occluded(o, d, tnear=2 * lift, tfar=mid)
        gap_hi = np.where(h, mid, gap_hi)
        gap_lo = np.where(h, gap_lo, mid)
    out: dict = {}
    for k, (i, s) in enumerate(sides):
        mine = owner == k
        if not (hit[mine].any() or flush[mine].any()):
            continue
        gap = float(np.max((gap_hi - lift)[mine & hit])) if hit[mine].any() else 0.0   # the farthest probe's
        out.setdefault(i, []).append(_slab(s * normal[i], centroid[i], gap, radius[i], box_centre, box_half))
    return out


def _slab(normal, point, gap, radius, box_centre, box_half) -> tuple:
    """(near face (4, 3), far face (4, 3), depth) of a mounting slab: the plane through `point`
    facing `normal` over the whole of the receivers' bounds (every direction a light's
    band-limited spread can take), 1.5 x `gap` deep. It depends on the plane and gap only,
    rounded (the plane to float32, the depth up to a 64th of the light's radius): a light slid
    along its ceiling or wall keeps the same slab, bit for bit, and re-traces only what its own
    surface reaches."""
    n = np.asarray(normal, np.float64).astype(np.float32).astype(np.float64)
    n /= np.linalg.norm(n)
    offset = float(np.float32(n @ point))
    q = 2.0 ** np.floor(np.log2(radius / 64))
    depth = q * np.ceil((1.5 * gap + 1e-3 * radius) / q)
    foot = box_centre - (n @ box_centre - offset) * n
    near = _square(foot, n, box_half + radius)
    return near, near - depth * n, depth
