"""Shadowed diffuse PRT transfer (MATH.md 5.1) from occlusion rays.

    T_i(x) = (1/pi) * integral of Y_i(w) V(x, w) max(0, n.w) dw      (albedo applied later)

the same normalisation as transfer.diffuse_transfer_vectors, to which it
reduces when nothing occludes. The rays are traced by the native BVH
(native/src/bvh.c, trace.c); this module validates, picks the ray count from
a tolerance and caches the vectors by geometry, so light edits never re-trace
and a geometry edit re-traces only the receivers it can affect.

Estimator (native shg_shadowed_transfer): R cosine-weighted directions per
receiver from the Hammersley set with a per-receiver random toroidal shift
(a hash of the seed and the receiver's position and normal bits, so the rays
of a receiver never depend on its index, its neighbours or the thread
count); T = (1/R) sum of Y_i over the visible rays, or the exact unshadowed
vector minus (1/R) sum over the occluded rays when those are fewer (a
control variate: exact for unoccluded receivers, 0 for fully occluded ones).
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from . import _native
from ._arrays import real_array, xyz_array
from .errors import InvalidInputError, InvalidTypeError
from .light_surfaces import LightSurfaces
from .lights import LightSet

MAX_RAYS = 1 << 20

# Error model of the visible (cosine-weighted) fraction f of one receiver,
# f = T_00 / Y_00 (what shadowing does to uniform light; every coefficient's
# error is of the same size, |Y_i| <= |Y_00| * sqrt(2l+1) bounds it):
#   plain Monte Carlo: each ray is a Bernoulli(f) trial, RMS error
#     sqrt(f (1 - f) / R) <= 1 / (2 sqrt(R));
#   stratified (Hammersley + random shift): visibility is an indicator with a
#     boundary, whose error falls as R^-3/4: RMS <= C / R^(3/4). Measured
#     (tests/core/test_shadow.py, receivers under random squares, R = 16..16384):
#     exponent -0.755, RMS * R^(3/4) = 0.33-0.35; C = 0.6 leaves a 1.8x margin
#     for occluders with more edge per solid angle (at R = 256 the measured RMS
#     is 5.3e-3 and the 95th percentile of single receivers 1.06e-2).
STRATIFIED_C = 0.6


def rays_for_tolerance(tol: float) -> int:
    """Rays per receiver so that the RMS error of its visible fraction is <= tol.

    Rule: the least power of two R (at least 16) with min(1/(2 sqrt R), C R^-3/4) <= tol,
    C = 0.6 (stratified rate; measured 0.34, see the error model above). Powers of two
    keep the Hammersley set a (0, m, 2)-net. tol = 1e-2 gives 256 rays (plain Monte
    Carlo would need 2500).
    """
    tol = float(tol)
    if not (0 < tol < 1) or not math.isfinite(tol):
        raise InvalidInputError(f"tolerance must lie in (0, 1), got {tol}")
    need = min((STRATIFIED_C / tol) ** (4.0 / 3.0), 1.0 / (4.0 * tol * tol))
    R = 16
    while R < need and R < MAX_RAYS:
        R *= 2
    return R


class OcclusionScene:
    """Triangles in the native BVH, for occlusion rays and shadowed transfer. Immutable."""

    def __init__(self, handle, n_triangles: int):
        self._handle = handle
        self.n_triangles = n_triangles

    @classmethod
    def from_triangles(cls, vertices, triangles) -> "OcclusionScene":
        """vertices (V, 3) float; triangles (T, 3) int vertex indices, T >= 1.

        NaN/Inf vertices, indices out of range and an empty triangle list raise
        InvalidInputError naming the culprit. Zero-area triangles are kept (and never hit).
        """
        verts = xyz_array(np.reshape(vertices, (-1, 3)) if np.size(vertices) == 0 else vertices, "vertices")
        tri = np.asarray(triangles)
        if tri.dtype.kind not in "iu":
            raise InvalidTypeError(f"triangles must hold integer vertex indices, got dtype {tri.dtype}")
        tri = tri.reshape(-1, 3) if tri.size == 0 else tri
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise InvalidInputError(f"triangles must have shape (T, 3), got {tri.shape}")
        if tri.shape[0] == 0:
            raise InvalidInputError("an occlusion scene needs at least one triangle "
                                    "(with no occluders use the unshadowed transfer)")
        bad = (tri < 0) | (tri >= verts.shape[0])
        if bad.any():
            row = int(np.flatnonzero(bad.any(axis=1))[0])
            raise InvalidInputError(f"triangle {row} = {tri[row].tolist()} has a vertex index outside "
                                    f"0..{verts.shape[0] - 1}")
        handle = _native.call("scene_create", verts, np.ascontiguousarray(tri, dtype=np.int32))
        return cls(handle, int(tri.shape[0]))

    def info(self) -> dict:
        """triangles, lo, hi, centre (the float coordinates are relative to it), nodes, leaves, depth."""
        return _native.call("scene_info", self._handle)

    def occluded(self, origins, directions, tnear=None, tfar=None, *, threads: int | None = None,
                 job=None) -> np.ndarray:
        """bool (M,): is some triangle hit at t in (tnear, tfar] along o + t d (d need not be unit)."""
        o = xyz_array(origins, "origins")
        d = xyz_array(directions, "directions")
        if d.shape != o.shape:
            raise InvalidInputError(f"directions must have shape {o.shape}, got {d.shape}")
        lim = []
        for name, v in (("tnear", tnear), ("tfar", tfar)):
            if v is None:
                lim.append(None)
                continue
            arr = np.ascontiguousarray(np.broadcast_to(real_array(v, name), (o.shape[0],)))
            lim.append(arr)
        hits = np.zeros(o.shape[0], dtype=np.uint8)
        _native.call("occluded", self._handle, o, d, hits, tnear=lim[0], tfar=lim[1],
                     threads=_threads(threads), job=job)
        return hits.astype(bool)


def _threads(threads) -> int:
    if threads is None:
        return 0
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise InvalidInputError(f"threads must be None or a positive int, got {threads!r}")
    return int(threads)


def _check_order_rays(order, rays):
    for name, v, lo, hi in (("order", order, 1, _native.module().MAX_ORDER), ("rays", rays, 1, MAX_RAYS)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise InvalidTypeError(f"{name} must be an int, got {type(v).__name__}")
        if not lo <= int(v) <= hi:
            raise InvalidInputError(f"{name} must lie in {lo}..{hi}, got {v}")


def _receivers(positions, normals):
    p = xyz_array(positions, "positions")
    n = xyz_array(normals, "normals")
    if n.shape != p.shape:
        raise InvalidInputError(f"normals must have shape {p.shape}, got {n.shape}")
    zero = np.flatnonzero(~(np.einsum("ij,ij->i", n, n) > 1e-200))
    if zero.size:
        raise InvalidInputError(f"normals[{int(zero[0])}] = {n[zero[0]].tolist()} is zero")
    return p, n


@dataclass(frozen=True)
class LightEnds:
    """Where rays end (native shg_light_ends): the light surfaces, the mounting slabs and the
    emitters' surfaces of a light_surfaces.LightSurfaces, each as an OcclusionScene (None
    where it has none)."""
    surfaces: "OcclusionScene | None"
    mounts: "OcclusionScene | None" = None
    mount_backs: "OcclusionScene | None" = None
    emitters: "OcclusionScene | None" = None

    @classmethod
    def of(cls, s: LightSurfaces) -> "LightEnds | None":
        if not len(s) and not s.slabs:
            return None

        def scene(v, t):
            return OcclusionScene.from_triangles(v, t) if len(t) else None

        return cls(scene(s.vertices, s.triangles), scene(s.mount_vertices, s.mount_triangles),
                   scene(s.back_vertices, s.mount_triangles), scene(s.emitter_vertices, s.emitter_triangles))

    def handles(self) -> dict:
        return {k: None if v is None else v._handle
                for k, v in (("surfaces", self.surfaces), ("mounts", self.mounts), ("mount_backs", self.mount_backs),
                             ("emitters", self.emitters))}


def shadowed_transfer_vectors(scene: OcclusionScene, positions, normals, order: int, rays: int, seed: int = 0,
                              job=None, *, threads: int | None = None, offset_scale: float = 1.0,
                              ends: LightEnds | None = None, through: np.ndarray | None = None,
                              codes: np.ndarray | None = None) -> np.ndarray:
    """Albedo-free shadowed diffuse transfer (K, order*order), float64.

    rays per receiver (rays_for_tolerance picks it); seed selects the random
    shifts (same seed, same bits, for any thread count); offset_scale scales
    the self-intersection offset delta = 2^-15 * max(|x - centre|_inf, extent/16)
    along the normal (shgrad.h, shg_shadowed_transfer). ends: where each ray's
    visibility ends (LightEnds of the scene's lights); None traces to infinity.
    through: a (K, order*order) float64 array that receives the part of each row
    carried by the visible rays that end on an emitter's surface (ends.emitters):
    what those emitters hide of the other lights (zero where there are none).
    codes: a (K, ray_code_bytes(rays)) uint8 array that receives each ray's outcome (2 bits
    a ray: occluded, visible, visible through an emitter), what update_shadowed_transfer
    starts from.
    job: progress in receivers, cancel() raises Cancelled and nothing is returned.
    """
    if not isinstance(scene, OcclusionScene):
        raise InvalidTypeError(f"scene must be an OcclusionScene, got {type(scene).__name__}")
    if ends is not None and not isinstance(ends, LightEnds):
        raise InvalidTypeError(f"ends must be a LightEnds or None, got {type(ends).__name__}")
    _check_order_rays(order, rays)
    p, n = _receivers(positions, normals)
    N = int(order)
    out = np.empty((p.shape[0], N * N))
    _check_out(through, out.shape, np.float64, "through")
    _check_out(codes, (p.shape[0], ray_code_bytes(rays)), np.uint8, "codes")
    _native.call("shadowed_transfer", scene._handle, p, n, N, int(rays), int(seed) & (2 ** 64 - 1),
                 float(offset_scale), out, threads=_threads(threads), job=job, through=through, codes=codes,
                 **(ends.handles() if ends is not None else {}))
    return out


def ray_code_bytes(rays: int) -> int:
    """Bytes of per-ray outcome codes a receiver (2 bits a ray)."""
    return (int(rays) + 3) // 4


def _check_out(a, shape, dtype, name) -> None:
    if a is not None and not (isinstance(a, np.ndarray) and a.shape == tuple(shape) and a.dtype == dtype
                              and a.flags.c_contiguous and a.flags.writeable):
        raise InvalidTypeError(f"{name} must be a writable C-contiguous {np.dtype(dtype).name} array of shape "
                               f"{tuple(shape)}")


def update_shadowed_transfer(scene: OcclusionScene, positions, normals, order: int, rays: int, seed: int,
                             boxes, vectors: np.ndarray, codes: np.ndarray, through: np.ndarray | None = None,
                             *, ends: LightEnds | None = None, offset_scale: float = 1.0, job=None,
                             threads: int | None = None) -> np.ndarray:
    """Brings rows traced by shadowed_transfer_vectors (with `codes`) up to date with new ends
    that differ from the old ones only inside `boxes` (B, 6): only the rays that meet a box are
    traced again, and a receiver any of whose rays changed gets its rows summed anew from its
    codes, the same bits as a fresh trace. vectors, codes and through (when traced) are updated
    in place (on a cancel or error partly: pass copies). Returns (K,) uint8: 0 where no ray
    met a box, 1 where some were traced again and none changed, 2 where one changed."""
    if not isinstance(scene, OcclusionScene):
        raise InvalidTypeError(f"scene must be an OcclusionScene, got {type(scene).__name__}")
    _check_order_rays(order, rays)
    p, n = _receivers(positions, normals)
    N = int(order)
    if vectors is None or codes is None:
        raise InvalidTypeError("vectors and codes are required: the rows and codes to bring up to date")
    _check_out(vectors, (p.shape[0], N * N), np.float64, "vectors")
    _check_out(through, (p.shape[0], N * N), np.float64, "through")
    _check_out(codes, (p.shape[0], ray_code_bytes(rays)), np.uint8, "codes")
    b = np.ascontiguousarray(np.asarray(boxes, dtype=np.float64).reshape(-1, 6))
    changed = np.zeros(p.shape[0], np.uint8)
    _native.call("shadowed_transfer", scene._handle, p, n, N, int(rays), int(seed) & (2 ** 64 - 1),
                 float(offset_scale), vectors, threads=_threads(threads), job=job, through=through, codes=codes,
                 boxes=b, changed=changed, **(ends.handles() if ends is not None else {}))
    return changed


# --------------------------------------------------------------------- cache

@dataclass(frozen=True)
class ObjectRanges:
    """Where one object's data lies in the concatenated arrays: receiver vertices
    [receivers[0], receivers[1]) and occluder triangles [triangles[0], triangles[1])."""
    receivers: tuple
    triangles: tuple


def _digest(*arrays) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        if a.size:     # (a zero-size view cannot be cast: an object without occluder triangles)
            h.update(memoryview(a).cast("B"))
    return h.digest()


class ShadowedTransferCache:
    """Shadowed transfer vectors kept until the geometry or the light surfaces change.

    compute(vertices, triangles, positions, normals, lights=L) returns the cached
    vectors when the occluder triangles, the receivers, the surfaces of the lights
    (light_surfaces: where visibility ends; their radiance does not matter), the
    order, the ray count and the seed are unchanged. Otherwise it re-traces only:
      - receivers some of whose rays meet the old or the new bounding box of a
        moved, added or removed light's surface;
      - with `objects` (object key -> ObjectRanges): the receivers of objects
        whose receivers or triangles changed (or are new), and receivers of
        unchanged objects some of whose rays meet the old or the new bounding box
        of a changed, new or removed object's triangles;
    and copies every other receiver's vector from the previous result: the same
    rays from the same receivers through unchanged triangles, ending at unchanged
    lights. When it cannot bound the change (no previous objects, settings
    changed) it re-traces everything and says why in `message`. `changed` holds
    the receivers whose vectors the latest compute changed (None: maybe all). A cancelled
    or failed compute leaves the previous vectors and state as they were.

    through: where some lights are geometry (LightSet.occludes: emitting mesh faces) and
    others are not (lamps(): Light objects, spheres, the world), the through-emitter rows
    (M, N*N) kept with the vectors (shadowed_transfer_vectors' `through`): the part of each
    vector the emitters hide from the lamps. None where no emitter can hide a lamp.
    """

    def __init__(self, order: int, rays: int, seed: int = 0, offset_scale: float = 1.0):
        _check_order_rays(order, rays)
        self.order, self.rays, self.seed, self.offset_scale = int(order), int(rays), int(seed), float(offset_scale)
        self.vectors = None
        self.through = None
        self.codes = None         # (M, ray_code_bytes(rays)) uint8: every ray's outcome, for ray-level updates
        self.scene = None         # the OcclusionScene the vectors were traced against (kept for checks)
        self._pilot = None        # band_pilot of the same geometry (shadow_band_limit), made on demand
        self.ends = None          # the LightEnds the vectors end at (None: rays go to infinity)
        self.message = "empty"
        self.retraced = 0
        self.changed = None
        self._key = None
        self._objects = None      # key -> (ObjectRanges, receiver digest, triangle digest, bbox or None)
        self._surfaces = None     # the LightSurfaces the vectors end at
        self._inputs = None       # (vertices, triangles, positions, normals, objects) of the vectors

    def _settings(self):
        return (self.order, self.rays, self.seed, self.offset_scale)

    @property
    def traced_for(self):
        """(digest of the geometry, settings) the rows were traced for; None before any trace."""
        return self._key

    def compute(self, vertices, triangles, positions, normals, objects: dict | None = None, *,
                lights: LightSet | None = None, job=None, threads: int | None = None) -> np.ndarray:
        """lights: the scene's lights, whose surfaces end the rays (None: to infinity)."""
        verts = xyz_array(np.reshape(vertices, (-1, 3)) if np.size(vertices) == 0 else vertices, "vertices")
        tri = np.ascontiguousarray(np.asarray(triangles).reshape(-1, 3))
        p, n = _receivers(positions, normals)
        if lights is not None and not isinstance(lights, LightSet):
            raise InvalidTypeError(f"lights must be a LightSet or None, got {type(lights).__name__}")
        return self._compute(verts, tri, p, n, objects, (_digest(verts, tri, p, n), self._settings()), lights, job,
                             threads)

    def _compute(self, verts, tri, p, n, objects, key, lights, job, threads) -> np.ndarray:
        """compute() on validated inputs whose digest key is `key`."""
        same_geometry = key == self._key
        scene = self.scene if same_geometry else OcclusionScene.from_triangles(verts, tri)
        surfaces = (LightSurfaces.of(lights, p.min(axis=0), p.max(axis=0), scene)
                    if lights is not None and len(p) else LightSurfaces.none())
        light_boxes = surfaces.changed_boxes(self._surfaces) if self._surfaces is not None else None
        wants_through = (lights is not None and len(surfaces.emitter_triangles) > 0
                         and lights.lamps().light_count > 0)
        no_through = wants_through and self.through is None and self.vectors is not None
        if same_geometry and light_boxes is not None and len(light_boxes) == 0 and not no_through:
            self.message, self.retraced, self.changed = "cached: geometry and lights unchanged, nothing re-traced", 0, \
                np.zeros(0, np.int64)
            if not wants_through:
                self.through = None
            return self.vectors
        ends = LightEnds.of(surfaces)
        per_obj = self._describe(objects, verts, tri, p, n) if objects is not None else None
        N2, CB = self.order * self.order, ray_code_bytes(self.rays)
        through = None
        if no_through:   # (no through rows to copy: every receiver traces them)
            plan, why = None, "emitters now hide other lights: their rows are traced for every receiver"
        elif same_geometry and light_boxes is not None and self.codes is not None:
            # the lights moved, the geometry did not: only the rays that meet a changed light
            # surface are traced again (each receiver's ray outcomes are kept as codes)
            out, codes = self.vectors.copy(), self.codes.copy()
            through = self.through.copy() if wants_through else None
            state = update_shadowed_transfer(scene, p, n, self.order, self.rays, self.seed,
                                             self._grown(scene, p, light_boxes), out, codes, through, ends=ends,
                                             offset_scale=self.offset_scale, job=job, threads=threads)
            changed = np.flatnonzero(state == 2)
            retraced = int(np.count_nonzero(state))
            message = (f"re-traced the rays of {retraced} of {p.shape[0]} receivers that meet "
                       f"{len(light_boxes)} moved, added or removed light surface(s); {changed.size} changed")
            plan = False
        elif same_geometry:
            plan, why = self._light_plan(scene, p, n, light_boxes, job, threads)
        else:
            plan, why = self._incremental_plan(per_obj, scene, p, n, light_boxes, job, threads)
        if plan is None:
            through = np.empty((p.shape[0], N2)) if wants_through else None
            codes = np.empty((p.shape[0], CB), np.uint8)
            out = shadowed_transfer_vectors(scene, p, n, self.order, self.rays, self.seed, job,
                                            threads=threads, offset_scale=self.offset_scale, ends=ends,
                                            through=through, codes=codes)
            retraced, message, changed = p.shape[0], f"full re-trace of {p.shape[0]} receivers: {why}", None
        elif plan is not False:
            redo, copies = plan
            out = np.empty((p.shape[0], N2))
            codes = np.empty((p.shape[0], CB), np.uint8)
            through = np.empty((p.shape[0], N2)) if wants_through else None
            for new_sl, old_sl in copies:
                out[new_sl] = self.vectors[old_sl]
                codes[new_sl] = self.codes[old_sl]
                if through is not None:
                    through[new_sl] = self.through[old_sl]
            idx = np.flatnonzero(redo)
            if idx.size:
                part = np.empty((idx.size, N2)) if through is not None else None
                part_codes = np.empty((idx.size, CB), np.uint8)
                out[idx] = shadowed_transfer_vectors(scene, p[idx], n[idx], self.order, self.rays, self.seed, job,
                                                     threads=threads, offset_scale=self.offset_scale, ends=ends,
                                                     through=part, codes=part_codes)
                codes[idx] = part_codes
                if part is not None:
                    through[idx] = part
            retraced, message = int(idx.size), f"re-traced {idx.size} of {p.shape[0]} receivers: {why}"
            # (a re-traced receiver whose rays meet nothing beyond the moved lights keeps its bits)
            if same_geometry:
                differs = np.any(out[idx] != self.vectors[idx], axis=1)
                if through is not None:
                    differs |= np.any(through[idx] != self.through[idx], axis=1)
                changed = idx[differs]
            else:
                changed = None
        # only now, with every native call done, replace the state
        self.vectors, self._key, self._objects, self.scene, self.ends = out, key, per_obj, scene, ends
        self.through, self.codes = through, codes
        self._surfaces, self._inputs = surfaces, (verts, tri, p, n, objects)
        if changed is None or changed.size:   # (the pilot is traced through the same geometry and lights)
            self._pilot = None
        self.retraced, self.message, self.changed = retraced, message, changed
        return out

    def relight(self, lights: LightSet, *, job=None, threads: int | None = None) -> np.ndarray:
        """compute() for the same geometry as the latest one and new lights: re-traces only the
        rays that can meet a moved, added or removed light surface. The arrays the latest
        compute was given are taken as they are, not digested again: they must not have been
        written to since (call compute for new geometry)."""
        if self._inputs is None:
            raise InvalidInputError("relight needs a previous compute of the geometry")
        if lights is not None and not isinstance(lights, LightSet):
            raise InvalidTypeError(f"lights must be a LightSet or None, got {type(lights).__name__}")
        verts, tri, p, n, objects = self._inputs
        # (the inputs the latest compute validated and digested: 0.3 s at 1.3 M receivers)
        return self._compute(verts, tri, p, n, objects, self._key, lights, job, threads)

    def _light_plan(self, scene, p, n, light_boxes, job, threads):
        """Same geometry, other light surfaces: (redo mask, [(all, all)]) from the changed boxes."""
        if light_boxes is None:
            return None, "no light surfaces traced before"
        redo = self._rays_meet(scene, p, n, light_boxes, np.zeros(p.shape[0], dtype=bool), job, threads)
        return (redo, [(slice(None), slice(None))]), f"{len(light_boxes)} light surface(s) moved, added or removed"

    def band_pilot(self, positions, normals, *, threads: int | None = None) -> "BandPilot | None":
        """band_pilot of the cached geometry at this cache's order (traced once per geometry:
        light edits and re-bakes of the same geometry reuse it). None before any compute."""
        if self.scene is None:
            return None
        if self._pilot is None:
            self._pilot = band_pilot(self.scene, positions, normals, self.order, seed=self.seed, threads=threads,
                                     ends=self.ends)
        return self._pilot

    @staticmethod
    def _describe(objects, verts, tri, p, n):
        out = {}
        for k, r in objects.items():
            if not isinstance(r, ObjectRanges):
                r = ObjectRanges(*r)
            (r0, r1), (t0, t1) = r.receivers, r.triangles
            if not (0 <= r0 <= r1 <= p.shape[0] and 0 <= t0 <= t1 <= tri.shape[0]):
                raise InvalidInputError(f"object {k!r}: ranges {r} fall outside the arrays "
                                        f"({p.shape[0]} receivers, {tri.shape[0]} triangles)")
            tv = verts[tri[t0:t1]].reshape(-1, 3)
            box = np.r_[tv.min(axis=0), tv.max(axis=0)] if len(tv) else None
            out[k] = (r, _digest(p[r0:r1], n[r0:r1]), _digest(tv), box)
        return out

    def _incremental_plan(self, per_obj, scene, p, n, light_boxes, job, threads):
        """(redo mask, [(new slice, old slice)]) or (None, why)."""
        if self.vectors is None:
            return None, "nothing cached yet"
        if self._key[1] != self._settings():
            return None, "order, rays or seed changed"
        if light_boxes is None:
            return None, "no light surfaces traced before"
        if per_obj is None or self._objects is None:
            return None, "no per-object layout to bound the change"
        covered = np.zeros(p.shape[0], dtype=bool)
        for r, *_ in per_obj.values():
            covered[r.receivers[0]:r.receivers[1]] = True
        if not covered.all():
            return None, "some receivers belong to no object"
        old = self._objects
        changed = [k for k, v in per_obj.items() if k not in old or old[k][1:3] != v[1:3]]
        removed = [k for k in old if k not in per_obj]
        boxes = []
        for k in changed + removed:
            for src in (old.get(k), per_obj.get(k)):
                if src is not None and src[3] is not None:
                    boxes.append(src[3])
        boxes = np.array(boxes, dtype=np.float64).reshape(-1, 6)
        if boxes.size and not np.isfinite(boxes).all():
            return None, "a changed object's bounds are not finite"
        redo = np.zeros(p.shape[0], dtype=bool)
        copies = []
        for k, (r, *_rest) in per_obj.items():
            sl = slice(*r.receivers)
            if k in changed:
                redo[sl] = True
            else:
                copies.append((sl, slice(*old[k][0].receivers)))
        boxes = np.concatenate([boxes, light_boxes])
        redo = self._rays_meet(scene, p, n, boxes, redo, job, threads)
        what = f"{len(changed)} changed/new and {len(removed)} removed object(s)"
        if len(light_boxes):
            what += f", {len(light_boxes)} light surface(s) moved, added or removed"
        return (redo, copies), what

    def _grown(self, scene, p, boxes):
        """`boxes` grown so that a ray's box test from x itself stays conservative: rays start
        delta along the normal (native offset rule), so by twice the largest delta."""
        info = scene.info()
        c = np.asarray(info["centre"])
        extent = float(np.max(np.subtract(info["hi"], info["lo"])))
        far = max(float(np.abs(p - c).max(initial=0.0)), extent / 16)
        margin = 2 * self.offset_scale * 2.0 ** -15 * far + 1e-9 * extent
        return boxes + np.r_[[-margin] * 3, [margin] * 3]

    def _rays_meet(self, scene, p, n, boxes, redo, job, threads):
        """redo, with every receiver not in it yet whose rays meet one of `boxes` added."""
        if not boxes.size:
            return redo
        boxes = self._grown(scene, p, boxes)
        idx = np.flatnonzero(~redo)
        if idx.size:
            mask = np.zeros(idx.size, dtype=np.uint8)
            _native.call("transfer_rays_meet_boxes", p[idx], n[idx], self.rays, self.seed & (2 ** 64 - 1),
                         np.ascontiguousarray(boxes), mask, threads=_threads(threads), job=job)
            redo[idx[mask.astype(bool)]] = True
        return redo


# ------------------------------------------------------------- band limit

@dataclass(frozen=True)
class BandPilot:
    """Receivers traced at a higher order for shadow_band_limit: indices into the receivers,
    their transfer rows at reference_order (rays each) and the order they were traced for."""
    index: np.ndarray
    transfer: np.ndarray
    order: int
    reference_order: int


def band_pilot(scene: OcclusionScene, positions, normals, order: int, *, extra_bands: int = 4,
               samples: int = 128, rays: int = 4096, seed: int = 0, threads: int | None = None,
               ends: LightEnds | None = None) -> BandPilot:
    """The geometry half of shadow_band_limit (the trace), to keep while lights change."""
    from .sh import MAX_ORDER

    p, n = _receivers(positions, normals)
    N = int(order)
    ref = min(N + int(extra_bands), MAX_ORDER)
    idx = np.unique(np.linspace(0, max(p.shape[0] - 1, 0), min(p.shape[0], int(samples))).astype(np.int64))
    T = (shadowed_transfer_vectors(scene, p[idx], n[idx], ref, int(rays), seed, threads=threads, ends=ends)
         if idx.size else np.zeros((0, ref * ref)))
    return BandPilot(idx, T, N, ref)


def shadow_band_limit(pilot: BandPilot, lights, positions, albedo, *, threads: int | None = None) -> dict:
    """Estimated error of shadowed diffuse PRT from its SH band limit, at the pilot's order and below.

    A visibility edge is a step, whose SH series converges slowly (~1/N), so a shadow
    at order N is blurred by about pi/N rad; the plan's truncation estimate (unshadowed
    lighting) does not see it. The pilot (band_pilot) holds a fixed strided subset of
    the receivers traced at reference order N_ref = N + extra_bands with many rays; here
    their exact lighting coefficients at N_ref are evaluated, and the result is
      {"order": N, "reference_order": N_ref, "by_order": {n: e_n for n = 1..N}}
    with e_n the relative RMS luminance difference of the order-n radiance (transfer and
    lighting both truncated, as the preview shades) from the reference-order one: the
    error that bands n .. N_ref - 1 make, a lower estimate of the whole band-limit error
    (the series goes on past N_ref). Measured against a Monte Carlo oracle of the
    shadowed radiance (tests/core/test_shadow_behind_lights.py): within ~20 % of the
    preview's actual error at N = 3..9.
    """
    from .sh import sh_eval

    N, ref = pilot.order, pilot.reference_order
    out = {"order": N, "reference_order": ref, "by_order": {}}
    idx = pilot.index
    if len(lights) == 0 or idx.size == 0:
        return out
    p = xyz_array(positions, "positions")
    L = sh_eval(p[idx], lights, ref, gradients=False, threads=threads)          # (K, ref^2, 3)
    alb = np.broadcast_to(np.asarray(albedo, np.float64), p.shape)[idx]
    weight = alb * np.array([0.2126, 0.7152, 0.0722])            # luminance of albedo x radiance
    # each coefficient's share of each sample's luminance, then partial sums by order
    per_coeff = np.einsum("ki,kic,kc->ki", pilot.transfer, L, weight)
    by_band = np.add.reduceat(per_coeff, np.arange(ref) ** 2, axis=1)   # band l: coefficients l^2 .. (l+1)^2 - 1
    partial = np.cumsum(by_band, axis=1)       # partial[:, n-1] = order-n radiance
    full = partial[:, -1]
    scale = np.sqrt(np.mean(full * full))
    if not scale > 0:
        return out
    for k in range(1, N + 1):
        out["by_order"][k] = float(np.sqrt(np.mean((partial[:, k - 1] - full) ** 2)) / scale)
    return out


def describe_band_limit(estimate: dict | None) -> str:
    """One line for the user about shadow_band_limit's estimate ('' when there is none)."""
    if not estimate or estimate["order"] not in estimate.get("by_order", {}):
        return ""
    N, ref = estimate["order"], estimate["reference_order"]
    e = estimate["by_order"][N]
    return (f"the shadowed preview at order {N} is band-limited: estimated error >= {100 * e:.1f} % RMS "
            f"(what bands {N}..{ref - 1} add to lighting x visibility; shadow edges blur by "
            f"~{180 / max(N, 1):.0f} deg; a higher order sharpens them)")
