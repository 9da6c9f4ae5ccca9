"""Shadowed bakes: occluders, the traced transfer rows, and what follows them.

t(v), the transfer row a receiver's shading contracts with the lighting, is then the shadowed
row of v (core/shadow.py, traced once per geometry through a ShadowedTransferCache) instead of
the unshadowed vector the kernel makes from the normal, in the shading and in the stiff
corrections alike. Rays end at the first light surface they meet (core/light_surfaces.py), so
a light moved, added or removed re-traces the receivers whose rays can meet it (settle); a
recolour traces nothing.

Emitters in front of lamps. In Cycles an emitting mesh face is geometry: it stops the shadow
rays of every other light, while a Light object stops none. The one visibility of shadowed PRT
ends a ray on the first light surface it meets, so the rays that end on an emitter's face would
see every light in their direction. The cache traces, with the vectors, the part of each
carried by those rays (through rows C); the lamps' light is taken off it:
    radiance = albedo * [ t . L_all  -  C . exact_lamps ]
(the lamps' own stiff corrections are made with t, so near them t . interp + t . (exact -
interp) - C . exact = (t - C) . exact). Lamp edits follow by linearity; the light of emitters
behind other emitters is kept (C hides lamps only).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import InvalidInputError, InvalidTypeError
from .grid_layout import TRANSFER_LANES, interleaved_transfer
from .lights import LightSet, environment_change
from .receivers import Receivers
from .sh import sh_eval
from .shadow import ObjectRanges, ShadowedTransferCache, rays_for_tolerance, shadow_band_limit

if TYPE_CHECKING:
    from .bake import PreviewBake
    from .plan import BakePlan


@dataclass(frozen=True)
class ShadowInputs:
    """Occluders for shadowed transfer: triangles (T, 3) int indices into vertices (V, 3),
    and optionally objects {key: ObjectRanges((first receiver, end), (first triangle, end))}
    so that a geometry edit re-traces only the changed objects' receivers and the receivers
    whose rays reach them (core/shadow.ShadowedTransferCache).

    Emitters: the add-on and the bake command give the receivers' triangles only
    (from_receiver_mesh). An emitting face of a mesh is no occluder here but a light
    surface that ends rays (core/light_surfaces.py) and, being geometry
    (LightSet.occludes), hides the lamps behind it (the module's note); a face that also
    reflects is a receiver, and so an occluder as well, which changes nothing where rays end
    on its own light surface."""
    triangles: np.ndarray
    vertices: np.ndarray
    objects: dict | None = None

    @classmethod
    def from_receiver_mesh(cls, receivers: Receivers, triangles, receiver_objects=None, *,
                           casts_shadow=None) -> "ShadowInputs":
        """The receivers' own triangles as occluders (collect's receiver_triangles, which index
        the receivers' vertices and are listed object by object). receiver_objects: collect's
        [(name, first vertex, count)], for per-object re-tracing; the object of a triangle is
        the one owning its first vertex. casts_shadow: one bool per receiver object (collect's
        receiver_casts_shadow, Blender's Ray Visibility > Shadow): the triangles of objects
        marked False are no occluders (the object is still a receiver)."""
        tri = np.ascontiguousarray(np.asarray(triangles).reshape(-1, 3), dtype=np.int64)
        objects = None
        if receiver_objects and len(tri):
            first = np.array([int(r[1]) for r in receiver_objects], dtype=np.int64)
            count = np.array([int(r[2]) for r in receiver_objects], dtype=np.int64)
            owner = np.searchsorted(first, tri[:, 0], side="right") - 1
            if casts_shadow is not None:
                casts = np.asarray(casts_shadow, dtype=bool).reshape(-1)
                if casts.shape != first.shape:
                    raise InvalidInputError(f"casts_shadow has {casts.size} entries for "
                                            f"{first.size} receiver objects")
                keep = casts[np.clip(owner, 0, len(casts) - 1)] & (owner >= 0)
                tri, owner = tri[keep], owner[keep]
            if np.all(np.diff(owner) >= 0) and np.all(np.diff(first) >= 0):   # listed object by object
                t_end = np.searchsorted(owner, np.arange(len(first)), side="right")
                t_start = np.r_[0, t_end[:-1]]
                objects, seen = {}, {}
                for k, r in enumerate(receiver_objects):
                    name = str(r[0])
                    seen[name] = seen.get(name, 0) + 1
                    key = name if seen[name] == 1 else f"{name} #{seen[name]}"
                    objects[key] = ObjectRanges((int(first[k]), int(first[k] + count[k])),
                                                (int(t_start[k]), int(t_end[k])))
        return cls(tri, receivers.positions, objects)


def shadowed_transfer(plan: "BakePlan", receivers: Receivers, shadows: ShadowInputs,
                      cache: ShadowedTransferCache | None = None, *, lights: LightSet | None = None, job=None,
                      threads: int | None = None):
    """(vectors, cache): albedo-free shadowed transfer rows (M, N*N) of the receivers (their
    order) at the plan's order and ray count (plan.shadow_rays, else rays_for_tolerance of
    the plan's tolerance), through `cache` when its settings match, else a new cache with
    its seed. Each ray's visibility ends at the first surface of `lights` it meets
    (core/light_surfaces.py; None: traced to infinity). vectors is None when there is no
    occluder triangle. Raises Cancelled (the cache unchanged) when the job is cancelled."""
    if not isinstance(shadows, ShadowInputs):
        raise InvalidTypeError(f"shadows must be a ShadowInputs, got {type(shadows).__name__}")
    rays = int(getattr(plan, "shadow_rays", 0) or rays_for_tolerance(plan.tolerance))
    if cache is None or (cache.order, cache.rays) != (plan.order, rays):
        cache = ShadowedTransferCache(plan.order, rays, seed=0 if cache is None else cache.seed)
    if len(shadows.triangles) == 0:
        cache.message, cache.retraced = "no occluder triangles: unshadowed transfer", 0
        return None, cache
    vectors = cache.compute(shadows.vertices, shadows.triangles, receivers.positions, receivers.normals,
                            objects=shadows.objects, lights=lights, job=job, threads=threads)
    return vectors, cache


class BakeShadows:
    """A shadowed bake's transfer rows and the state that follows them (PreviewBake.shadows).

    transfer (M, N*N): the rows, receivers' order (the cache's array); sorted: the diffuse
    bands of the same rows in cell order, interleaved for the fused shading's lanes
    (grid_layout.interleaved_transfer); band_error: shadow.shadow_band_limit's estimate at the plan's
    order; visibility_lights: the lights the rows end rays at."""

    def __init__(self, bake: "PreviewBake", vectors: np.ndarray, cache: ShadowedTransferCache, job=None,
                 threads=None):
        self._bake = bake
        self.cache = cache
        self.visibility_lights = bake.lights
        self.through_all = None    # the cache's through rows the hidden light was made from
        self.blocked_rows = None   # receivers with a non-zero through row (None: none)
        self._blocked_through = None   # (R, nd) their through rows, diffuse bands
        self._blocked = None           # (R, 3) the lamp light they hide, as a correction
        self.take_transfer(vectors)
        self.take_through(cache.through, bake.kept_lights(), job)
        # what the SH band limit does to the shadows (the plan's estimate is unshadowed)
        rec = bake.receivers
        self.band_error = shadow_band_limit(cache.band_pilot(rec.positions, rec.normals, threads=threads),
                                            bake.grid.lights, rec.positions, bake.diffuse_albedo, threads=threads)

    def take_transfer(self, vectors: np.ndarray) -> None:
        b = self._bake
        self.transfer = vectors
        self.sorted = interleaved_transfer(vectors[b.cells.order, :b.plan.diffuse_bands ** 2])
        b.bounds.rows_changed(self.sorted)
        b.glossy.new_token()   # glossy drawings carry visibility rows made from the transfer

    @property
    def stale(self) -> bool:
        return self.visibility_lights is not self._bake.lights

    def settle(self, job=None) -> int:
        """PreviewBake.settle_visibility."""
        b = self._bake
        if not self.stale:
            return 0
        lights = b.lights
        vectors = self.cache.relight(lights, job=job)
        self.visibility_lights = lights
        before = self.transfer
        if self.cache.through is not self.through_all:   # (rows ending on an emitter changed too)
            self.take_through(self.cache.through, b.kept_lights(), job)
        if vectors is before:
            return 0
        # (by comparison: the cache may have been brought up to date by a worker thread already)
        changed = np.flatnonzero(np.any(vectors != before, axis=1))
        if changed.size == 0:
            self.transfer = vectors
            return 0
        if changed.size * 4 < len(b.receivers):   # (the usual settle: a few rows)
            self._patch(vectors, changed)
        else:
            self.take_transfer(vectors)
        b.mark_vertices(changed)
        self._restiff_rows(changed, job)
        return int(changed.size)

    def _patch(self, vectors: np.ndarray, changed: np.ndarray) -> None:
        """take_transfer for rows `changed` alone: their lanes in the interleaved rows, and the
        band-norm bounds of their cells raised to cover them (a bound may stay above the rows)."""
        b = self._bake
        self.transfer = vectors
        nd = b.plan.diffuse_bands ** 2
        at = b.cells.place[changed]
        self.sorted[at // TRANSFER_LANES, :, at % TRANSFER_LANES] = vectors[changed, :nd]
        b.bounds.rows_patched(changed, vectors[changed, :nd])
        b.glossy.new_token()

    def _restiff_rows(self, changed: np.ndarray, job=None) -> None:
        """The stiff corrections at the receivers `changed` (whose transfer rows changed), made
        anew with their new rows: exact minus interpolated light does not depend on the rows, so
        only those receivers' cells are evaluated again."""
        b = self._bake
        hit = np.zeros(len(b.receivers), dtype=bool)
        hit[changed] = True
        kept = None
        nd = b.plan.diffuse_bands ** 2
        for key, entries in b.corrections.entries.items():
            for k, (verts, _) in enumerate(entries):
                sel = np.flatnonzero(hit[verts])
                if sel.size == 0:
                    continue
                if kept is None:
                    kept = b.kept_lights()
                    index = {kept.key(i): i for i in range(len(kept) + len(kept.spheres))}   # (no world)
                v = verts[sel]
                diff = b.exact_minus_interpolated(kept.one(index[key]), np.unique(b.cells.cell_of[v]), v, job)
                new = np.einsum("ki,kic->kc", self.transfer[v, :nd], diff[:, :nd]) * b.diffuse_albedo[v]
                b.corrections.replace_at(key, k, sel, new)
        b.mark_vertices(changed)

    # ------------------------------------------------------------ emitters in front of lamps

    @property
    def hidden_by_emitters(self) -> int:
        return 0 if self.blocked_rows is None else int(self.blocked_rows.size)

    def rederive(self, kept: LightSet, job=None) -> None:
        """The hidden lamp light anew after the bake's corrections were cleared (a rebuild): the
        old share went with them."""
        self.blocked_rows = None
        self.take_through(self.through_all, kept, job)

    def take_through(self, through, kept: LightSet, job=None) -> None:
        """The hidden lamp light anew, for the through rows `through` (None: nothing hidden)."""
        corrections = self._bake.corrections
        rows = self.blocked_rows
        if rows is not None:
            corrections.add_extra(rows, -self._blocked)
            corrections.count_extra(rows, -1)
        self.blocked_rows = self._blocked_through = self._blocked = None
        self.through_all = through
        if through is None:
            return
        nd = self._bake.plan.diffuse_bands ** 2
        rows = np.flatnonzero(np.any(through[:, :nd] != 0, axis=1))
        if rows.size == 0:
            return
        self.blocked_rows, self._blocked_through = rows, np.ascontiguousarray(through[rows, :nd])
        self._blocked = np.zeros((rows.size, 3))
        corrections.count_extra(rows, +1)
        self.hide_lamps(kept.lamps(), job)

    def hide_lamps(self, lamps: LightSet, job=None) -> None:
        """Adds what the emitters hide of `lamps` (radiance may be negative: a removed lamp)."""
        b = self._bake
        rows = self.blocked_rows
        if rows is None or lamps.light_count == 0:
            return
        coeffs = sh_eval(b.receivers.positions[rows], lamps, b.plan.diffuse_bands, gradients=False, job=job)
        hidden = -np.einsum("ki,kic->kc", self._blocked_through, coeffs) * b.diffuse_albedo[rows]
        self._blocked += hidden
        b.corrections.add_extra(rows, hidden)

    def follow_lamps(self, old: LightSet, new: LightSet, removed, added, s_removed, s_added, job=None) -> None:
        """A light edit's change of the lamps (kept ones: the plan's dropped polygons light
        nothing), as one signed set, hidden where the emitters hide lamps."""
        if self.blocked_rows is None:
            return
        kept_old = set(self._bake.kept_indices(old, []).tolist())
        gone = [i for i in removed if i in kept_old and not old.occludes[i]]
        come = [j for j in added if not new.occludes[j]]
        parts = []
        if come or s_added:
            parts.append(new.subset(come).with_spheres(new.spheres.take(s_added)))
        if gone or s_removed:
            parts.append(old.subset(gone).with_spheres(old.spheres.take(s_removed)).scaled(-1.0))
        env = environment_change(old.environment, new.environment)
        if env is not None:
            parts.append(LightSet.empty().with_environment(env))
        if parts:
            self.hide_lamps(LightSet.concatenate(*parts), job)
