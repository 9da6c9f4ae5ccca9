"""PreviewBake: a plan carried out: the grid, the stiff-cell corrections and
the receivers' transfer, giving per-vertex PRT radiance and following light
edits incrementally.

radiance(v) = albedo * t(v) . [ interp(grid of all kept lights)(v)
              + sum over lights L stiff at v's cell of ( exact_L(v) - interp_L(v) ) ]

interp_L is the same interpolation applied to L's own node values on the
same nodes, so interp(all) - interp_L is exactly the interpolation of every
light but L (interpolation is linear in node data): a stiff light is taken
out of that cell's interpolation and added back exactly at its receivers.

Shadows (build(..., shadows=ShadowInputs(...))): t(v) is then the shadowed
transfer row of v (core/shadow.py, traced once per geometry through a
ShadowedTransferCache) instead of the unshadowed vector the kernel makes from
the normal, in the shading and in the stiff corrections alike. Rays end at the
first light surface they meet (core/light_surfaces.py), so a light moved, added
or removed re-traces the receivers whose rays can meet it (settle_visibility);
a recolour traces nothing. Occluders are the receivers' own triangles; emitting
faces of meshes end rays and hide the lamps behind them (see ShadowInputs and
"emitters in front of lamps").

Light edits, incrementally (radiance(out, incremental=True) after update):
interpolation is linear in the node data, so the change a light edit makes at
any point of a cell is bounded, band by band, by the change of the cell's 8
corner nodes (SHGrid.change_bound_per_cell), and the change of a vertex's
radiance by the sum over bands l of that times |albedo| * ||t_l(v)||_2
(Cauchy-Schwarz per band: 2-5x tighter than over all coefficients at once).
Each cell holding receivers keeps the sum of these bounds since it was last
shaded; a shade recomputes exactly the cells whose sum exceeds edit_tolerance
x the RMS radiance (and every cell whose stiff corrections changed) and leaves
the rest as they were. So every
vertex stays within edit_tolerance x RMS of a full shade, however many edits
went by, and an edit of one small light among hundreds reshades the few cells
its change is large in instead of every vertex.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import glossy as _glossy
from .errors import InvalidInputError, InvalidTypeError
from .grid import (F32_ACCUMULATION_GAMMA, F32_CHANGE_GAMMA, SHGrid, cell_of_points, diffuse_band_weights,
                   flat_cell_index, interleaved_transfer)
from .lights import (LightSet, environment_change, in_plane, light_geometry, polygon_difference, polygon_keys,
                     sphere_difference)
from .receivers import Receivers
from .sh import sh_eval
from .shadow import ObjectRanges, ShadowedTransferCache, rays_for_tolerance, shadow_band_limit
from .stiffness import stiff_pairs
from .transfer import diffuse_transfer_vectors

if TYPE_CHECKING:   # (the plan is data here: nothing of plan.py runs)
    from .plan import BakePlan


@dataclass(eq=False)
class PreviewBake:
    plan: BakePlan
    receivers: Receivers
    lights: LightSet            # all lights of the scene (the plan's `kept` index into them)
    grid: SHGrid
    method: str
    cell_of: np.ndarray         # (M,) flat cell index of each receiver
    stiff: dict = field(default_factory=dict)   # polygon key -> [(vertex indices, radiance correction (V, 3))]
    correction: np.ndarray = None               # (M, 3) sum of all stiff corrections
    plan_lights: LightSet = None                # the lights the plan was made for (its `kept` indexes them)
    shadow_cache: ShadowedTransferCache = None  # shadowed bakes: the cache their transfer came from (pass it on)
    # incremental shading (see the module's note): the largest change an incremental shade
    # may leave out at a vertex, relative to the RMS radiance; None: the plan's tolerance / 4;
    # 0: every shade recomputes every vertex
    edit_tolerance: float | None = None
    last_shade: "ShadeReport | None" = None     # what the latest radiance() call recomputed

    # shadowed bakes only (None: unshadowed, the kernel makes t(v) from the normal)
    _shadow_transfer = None     # (M, N*N) shadowed transfer rows, receivers' order (the cache's array)
    _transfer_sorted = None     # the same rows in cell order, interleaved for the fused shading's lanes
                                # (grid.interleaved_transfer: (ceil(M/8), N*N, 8))
    shadow_band_error = None    # shadow.shadow_band_limit's estimate at the plan's order

    @classmethod
    def build(cls, plan: BakePlan, lights: LightSet, receivers: Receivers, *, method: str = "hermite",
              job=None, shadows: "ShadowInputs | None" = None, shadow_cache: ShadowedTransferCache | None = None,
              threads: int | None = None) -> "PreviewBake":
        """shadows: occluder triangles (ShadowInputs) for shadowed diffuse transfer, traced
        through `shadow_cache` (a previous bake's .shadow_cache: only changed objects and what
        their rays reach re-trace; a new cache when None or when its order or ray count differ
        from the plan's). None: unshadowed, exactly as without the argument. job: progress and
        cancel of every stage (the trace counts receivers); a cancel raises Cancelled and
        leaves the cache as it was."""
        if not isinstance(lights, LightSet):
            raise InvalidTypeError(f"lights must be a LightSet, got {type(lights).__name__}")
        kept = lights.kept(plan.kept)
        grid = SHGrid.build(kept, plan.lo, plan.hi, plan.shape, plan.order, receivers=receivers.positions, job=job)
        cell_of = flat_cell_index(cell_of_points(receivers.positions, plan.lo, plan.spacing, plan.shape), plan.shape)
        # Receivers are shaded in cell order (consecutive vertices then share
        # their corner nodes in cache; in arbitrary order shading is ~4x slower)
        # and grouped by cell (CSR), so a light's stiff vertices are a few slices.
        order = np.argsort(cell_of, kind="stable")
        # Unshadowed diffuse: the kernel makes each vertex's transfer vector
        # from its normal (no (M, N*N) array: 260 MB at 1.3 M vertices, N = 5).
        bake = cls(plan, receivers, lights, grid, method, cell_of)
        bake._nrm_sorted = np.ascontiguousarray(receivers.normals[order])
        bake._pos_sorted = np.ascontiguousarray(receivers.positions[order])
        # Diffuse albedo: the receivers' own, except where a glossy material takes part of
        # it (Principled metallic, Glossy BSDF): see core/glossy.py
        bake._setup_glossy(order)
        bake._albedo_sorted = np.ascontiguousarray(bake._diffuse_albedo[order])
        cells_sorted = cell_of[order]
        bake._cell_order = order
        bake._cell_keys, bake._cell_start = np.unique(cells_sorted, return_index=True)
        bake._cell_end = np.r_[bake._cell_start[1:], len(order)]
        bake.correction = np.zeros((len(receivers), 3))
        by_light: dict = {}
        bake.plan_lights = lights
        if shadows is not None:
            bake._set_shadows(shadows, shadow_cache, job, threads)
        for cell, light in plan.stiff_pairs.tolist():
            by_light.setdefault(light, []).append(cell)
        for light, cells_ in by_light.items():   # (a light index past the polygons is a sphere: LightSet.one)
            bake._add_stiff(lights.one(light), np.array(cells_, dtype=np.int64), job)
        return bake

    def _vertices_in(self, cells: np.ndarray) -> np.ndarray:
        pos = np.searchsorted(self._cell_keys, cells)
        pos = pos[(pos < len(self._cell_keys)) & (self._cell_keys[np.minimum(pos, len(self._cell_keys) - 1)] == cells)]
        return np.concatenate([self._cell_order[a:b] for a, b in zip(self._cell_start[pos], self._cell_end[pos])]) \
            if len(pos) else np.zeros(0, dtype=np.int64)

    def _add_stiff(self, light: LightSet, cells: np.ndarray, job=None) -> None:
        verts = self._vertices_in(cells)
        if verts.size == 0:
            return
        diff = self._exact_minus_interpolated(light, cells, verts, job)
        nd = self.plan.diffuse_bands ** 2   # (the diffuse shading's bands: the grid may carry more for glossy)
        transfer = (self._unshadowed_rows(cells, verts) if self._shadow_transfer is None
                    else self._shadow_transfer[verts, :nd])
        corr = np.einsum("ki,kic->kc", transfer, diff[:, :nd]) * self._diffuse_albedo[verts]
        key = light.key(0)
        self.stiff.setdefault(key, []).append((verts, corr))
        self.correction[verts] += corr  # verts are distinct: cells partition the receivers
        self._stiff_count()[verts] += 1
        self._mark_vertices(verts)
        self._rows_cache = None
        # the same exact-minus-interpolated difference, as coefficients, for glossy receivers
        # (kept in step with `stiff`: one entry per stiff entry, maybe empty)
        g = self._glossy_row[verts]
        sel = g >= 0
        self.stiff_glossy.setdefault(key, []).append((g[sel], diff[sel]))
        if sel.any():
            self.glossy_correction[g[sel]] += diff[sel]
            self.glossy_correction_version += 1

    def _exact_minus_interpolated(self, light: LightSet, cells: np.ndarray, verts: np.ndarray, job=None):
        """(V, N*N, 3) the exact lighting coefficients of `light` at receivers `verts` minus its
        share of the grid's interpolation there (`cells`: theirs): what a stiff correction adds."""
        pos = self.receivers.positions[verts]
        own = self.grid.part_for(light, cells, job=job, method=self.method)
        exact = sh_eval(pos, light, self.plan.order, gradients=False, job=job)
        # a receiver in the light's own plane (a surface that emits and reflects: its own
        # vertices) sees it edge-on and gets nothing from it; the kernel, evaluating at a point
        # on the polygon, would give it the half-space of light just above it
        exact[in_plane(light, pos)] = 0.0
        return exact - own.interpolate(pos, self.method)

    _STIFF_ROWS_BYTES = 64 << 20     # what the unshadowed rows of stiff cells may keep cached

    def _unshadowed_rows(self, cells: np.ndarray, verts: np.ndarray) -> np.ndarray:
        """Unshadowed transfer rows of the vertices of `cells` (a light's stiff cells), kept by
        cell set: the same light re-derived (a rebuild, a light moved and moved back) or a
        light with the same stiff cells needs them again, and the normals never change."""
        cache = self.__dict__.setdefault("_rows_by_cells", {})
        key = cells.tobytes()
        rows = cache.get(key)
        if rows is None:
            rows = diffuse_transfer_vectors(self.receivers.normals[verts], self.plan.diffuse_bands)
            used = sum(r.nbytes for r in cache.values())
            if used + rows.nbytes <= self._STIFF_ROWS_BYTES:
                cache[key] = rows
        return rows

    def _stiff_cells(self, lights: LightSet):
        """(light index, flat cells) for each light of `lights` (polygons and spheres, the shared
        index space: LightSet.one) that is stiff somewhere (plan's criteria)."""
        last = np.array(self.plan.shape) - 2
        occ = np.stack(np.unravel_index(self.plan.occupied, tuple(last + 1)), 1)
        pairs = stiff_pairs(np.arange(lights.light_count), light_geometry(lights), self.plan.lo,
                             self.plan.spacing, occ, self.plan.occupied, self.plan.cell_field,
                             self.plan.stiff_tolerance)
        for j in np.unique(pairs[:, 1]).tolist():
            yield j, pairs[pairs[:, 1] == j, 0]

    def rebuild(self, job=None) -> None:
        """Everything from scratch for the current lights (same grid geometry and
        field reference): exact grid, stiff pairs and their corrections."""
        self.grid.rebuild(job)
        self._rederive_stiff(self._kept_lights(), job)

    def _rederive_stiff(self, kept: LightSet, job=None) -> None:
        """Every stiff pair and its correction anew for the lights `kept` (the grid as it is)."""
        self.stiff, self.correction = {}, np.zeros_like(self.correction)
        self._stiff_count().fill(0)
        self._followed_shade = self._followed_glossy = None   # everything recomputed: next shades are full
        self.stiff_glossy, self.glossy_correction = {}, np.zeros_like(self.glossy_correction)
        self.glossy_correction_version += 1
        self._rows_cache = None
        self._blocked_rows = None   # (its share of `correction` went with it)
        self._take_through(self._through_all, kept, job)
        for light, cells in self._stiff_cells(kept):
            self._add_stiff(kept.one(light), cells, job)

    def radiance(self, out: np.ndarray | None = None, *, incremental: bool = False) -> np.ndarray:
        """RGB radiance (M, 3) at every receiver, in the receivers' order.

        out: an (M, 3) C-contiguous float64 array to write into and return
        (a viewport keeps one: a fresh 1.3 M-vertex array costs its page
        faults again at every light edit).

        incremental: when `out` is the array this bake's previous radiance() call
        returned, untouched since, only the cells whose change since then may exceed
        edit_tolerance x the RMS radiance are recomputed (the module's note); every
        vertex is then within that of a full shade. Any other `out` (or none) gets a
        full shade. last_shade says which was done."""
        M = len(self.receivers)
        if out is None:
            out = np.empty((M, 3))
        elif not (isinstance(out, np.ndarray) and out.shape == (M, 3) and out.dtype == np.float64
                  and out.flags.c_contiguous):
            raise InvalidTypeError(f"out must be a C-contiguous float64 array of shape ({M}, 3)")
        if incremental and self._followed_shade is not None and self._followed_shade.is_for(out):
            return self._shade_changed_cells(out)
        if self._transfer_sorted is not None:   # shadowed: the traced transfer rows, in cell order
            self.grid.shade_ranges(self._pos_sorted, self._albedo_sorted, self._cell_order, out,
                                   np.array([[0, M]]), self.method, transfer=self._transfer_sorted)
        else:
            self.grid.diffuse_radiance(self._pos_sorted, self._nrm_sorted, self._albedo_sorted, self.method,
                                       rows=self._cell_order, add_to=out, accumulate=False,
                                       bands=self.plan.diffuse_bands)
        rows = self._corrected_rows()
        out[rows] += self.correction[rows]  # the stiff cells' vertices only (a few %), not a pass over all
        self._followed_shade = self._follow(out, lambda: float(out.reshape(-1) @ out.reshape(-1)))
        self.last_shade = ShadeReport(True, len(self._cell_keys), M, 0.0)
        return out

    # ------------------------------------------------------------ incremental shading

    _followed_shade = None    # _Followed: the radiance array an incremental shade keeps up to date
    _followed_glossy = None   # _Followed: the glossy coefficient texture likewise

    @property
    def incremental_tolerance(self) -> float:
        """What an incremental shade may leave out at a vertex, relative to the RMS radiance
        (edit_tolerance, or the plan's tolerance / 4 when that is None)."""
        tol = self.plan.tolerance / 4 if self.edit_tolerance is None else float(self.edit_tolerance)
        if not (np.isfinite(tol) and tol >= 0):
            raise InvalidInputError(f"edit_tolerance must be a finite number >= 0, got {self.edit_tolerance}")
        return tol

    def _follow(self, out: np.ndarray, sumsq, key=None) -> "_Followed | None":
        """Starts following `out` (just written in full): no pending change anywhere. None when
        nothing may ever be skipped (edit_tolerance 0): light edits then skip the bounds too."""
        if self.incremental_tolerance == 0:
            return None
        # what light edits work in, made (and its pages touched) now rather than at the first edit
        if self.method in ("trilinear", "hermite"):
            self.grid.reserve_change()
        self._change_scratch()
        self._cell_gain()
        owner, at = _Followed.where(out)
        return _Followed(weakref.ref(owner), at, key, np.zeros(len(self._cell_keys)), sumsq())

    def _change_scratch(self) -> np.ndarray:
        """update's (K, 4, 3, N) node change norms (kept: fresh pages cost more than the edit's
        own bookkeeping here)."""
        change = self.__dict__.get("_change")
        if change is None:
            change = self._change = np.empty((self.grid._node_blocks.shape[0], 4, 3, self.plan.order))
            change.fill(0.0)
        return change

    def _cell_gain(self) -> np.ndarray:
        """(C, 3, N) per cell holding receivers: a bound on albedo x ||t_l(v)||_2 over its vertices
        per channel and band l, as (largest albedo) x (largest band norm): no (M, 3, N) array.
        Made at the first edit that needs it (albedo and transfer are light-independent),
        with the cells' corner rows (_corners) the change bounds gather from."""
        gain = self.__dict__.get("_gain")
        if gain is None:
            N = self.plan.order
            if self._transfer_sorted is not None:   # band by band through one buffer (interleaved rows)
                T, M = self._transfer_sorted, len(self._cell_order)
                buf = np.empty((T.shape[0], T.shape[2]))
                tmax = np.zeros((len(self._cell_keys), N))   # (bands past the rows' own weigh nothing)
                for l in range(self.plan.diffuse_bands):
                    band = T[:, l * l:(l + 1) * (l + 1)]
                    np.sqrt(np.einsum("gil,gil->gl", band, band, out=buf), out=buf)
                    tmax[:, l] = np.maximum.reduceat(buf.reshape(-1)[:M], self._cell_start)
            else:   # the kernel's unit-normal transfer: the same band norms at every vertex
                w = diffuse_band_weights(N, self.plan.diffuse_bands)
                l = np.arange(N)
                tmax = np.broadcast_to(np.abs(w) * np.sqrt((2 * l + 1) / (4 * np.pi)), (len(self._cell_keys), N))
            amax = self._amax = np.maximum.reduceat(self._albedo_sorted, self._cell_start, axis=0)   # (C, 3)
            # (1 + 1e-12): the rounding of the shading itself
            gain = self._gain = amax[:, :, None] * tmax[:, None, :] * (1 + 1e-12)
            self._corners = self.grid.cell_corner_slots(self._cell_keys)
        return gain

    def _cell_positions(self, receivers: np.ndarray) -> np.ndarray:
        """Positions in _cell_keys of the cells of `receivers` (work in proportion to them: an
        (M,) map would cost its fresh pages at the first edit)."""
        return np.searchsorted(self._cell_keys, self.cell_of[receivers])

    def _mark_vertices(self, verts: np.ndarray) -> None:
        """Cells of `verts` (their stiff corrections changed) are recomputed at the next shade."""
        for f in (self._followed_shade, self._followed_glossy):
            if f is not None and len(verts):
                f.pending[self._cell_positions(verts)] = np.inf

    # What adding an edit's change costs per vertex, relative to recomputing it, by the
    # number of colour factors: measured on the shadowed demo (shade_change against
    # shade_ranges over every vertex, same process) 0.39 for one factor at 1.3 M vertices,
    # 0.78 for two at 400 k; three cost as much as a recompute (0.99), which then wins
    _CHANGE_COST = {1: 0.45, 2: 0.8}

    def _shade_changed_cells(self, out: np.ndarray) -> np.ndarray:
        followed, M = self._followed_shade, len(self.receivers)
        count = self._stiff_count()
        flat = out.reshape(-1)
        kind = (dict(transfer=self._transfer_sorted) if self._transfer_sorted is not None
                else dict(normals=self._nrm_sorted, bands=self.plan.diffuse_bands))
        # the one edit since the last shade, when its change was kept with fewer than 3 factors
        edit = followed.edit if followed.edits == 1 else None
        followed.edit, followed.edits = None, 0
        factors = 0 if edit is None else edit[0].mix.shape[1]
        if factors not in self._CHANGE_COST:
            edit = None
        added = np.zeros(len(self._cell_keys), bool)   # cells that got the change added in this call
        spent = [0.0]   # vertices recomputed, or their change added (at its relative cost)

        def redo(ranges, n):
            self.grid.shade_ranges(self._pos_sorted, self._albedo_sorted, self._cell_order, out, ranges,
                                   self.method, **kind)
            # the stiff corrections of the vertices just shaded (work in proportion to those)
            lengths = ranges[:, 1] - ranges[:, 0]
            idx = np.repeat(ranges[:, 0] - np.r_[0, np.cumsum(lengths)[:-1]], lengths) + np.arange(n)
            rows = self._cell_order[idx]
            fix = rows[count[rows] > 0]
            out[fix] += self.correction[fix]

        def shade(sel):
            # a cell gets this edit's change added when what it would still leave out (the
            # changes skipped before it) is at most half the threshold: every cell recomputed
            # then settles at least half a threshold of skipped changes, and a cell never hovers
            # at the threshold, taking every later edit. Recomputed: the rest (and cells whose
            # stiff corrections changed, inf, or that got the change added already)
            def split(room):
                by_change = ((before <= room * threshold[0]) & ~added[sel] if edit is not None
                             else np.zeros(sel.size, bool))
                r_redo = _runs(sel[~by_change], self._cell_start, self._cell_end)
                r_add = _runs(sel[by_change], self._cell_start, self._cell_end)
                n_redo, n_add = int((r_redo[:, 1] - r_redo[:, 0]).sum()), int((r_add[:, 1] - r_add[:, 0]).sum())
                return by_change, r_redo, r_add, n_redo, n_add, n_redo + n_add * self._CHANGE_COST.get(factors, 1.0)

            before = followed.pending[sel] - edit[1][sel] if edit is not None else None
            by_change, r_redo, r_add, n_redo, n_add, cost = split(0.5)
            if cost > self._BIG_EDIT * M and edit is not None:
                # a big edit (a light jumped): the change goes in wherever the bound allows it,
                # and the upkeep of later edits makes the room again
                by_change, r_redo, r_add, n_redo, n_add, cost = split(1.0)
            if cost > 0.6 * M:
                raise _ShadeAll   # most of it: the whole-array pass costs no more and skips the bookkeeping
            add = sel[by_change]
            left = np.zeros(sel.size)
            if n_add:
                # many adds of one factor on stored (shadowed) transfer rows: float32 lanes, whose
                # error (shgrad.h) is F32_CHANGE_GAMMA of the edit's own bound in the cell
                f32 = (factors == 1 and "transfer" in kind and n_add >= _F32_ROWS_PER_NODE * len(edit[0].nodes))
                self.grid.shade_change(self._pos_sorted, self._albedo_sorted, self._cell_order, out, r_add,
                                       self.method, change=edit[0], accumulation="float32" if f32 else "float64",
                                       **kind)
                added[add] = True
                # what is left out there is what was before this edit (its own change is in)
                left[by_change] = np.maximum(before[by_change], 0.0) + (F32_CHANGE_GAMMA * edit[1][add] if f32 else 0.0)
            if n_redo:
                redo(r_redo, n_redo)
            spent[0] += cost
            followed.sumsq = float(flat @ flat)
            return (n_redo, n_add), left

        threshold = [0.0]   # the threshold of the pass under way (bring_up_to_date's `on_pass`)
        try:
            report = followed.bring_up_to_date(self.incremental_tolerance, 3 * M, shade,
                                               on_pass=lambda t: threshold.__setitem__(0, t))
        except _ShadeAll:
            report = None
        if report is None:   # most cells changed (or, never seen, the RMS kept falling): shade everything
            return self.radiance(out)
        self.last_shade = self._upkeep(out, report, threshold[0], self._UPKEEP_SHARE * M - spent[0], redo)
        return out

    # An edit that cost less than this share of a full shade spends the rest recomputing the
    # cells with the most skipped change: they then have room for later edits' changes to be
    # added or skipped, so a light jumped across the room is mostly added, not recomputed.
    _UPKEEP_SHARE = 0.05
    _BIG_EDIT = 0.2   # (share of a full shade's cost)

    def _upkeep(self, out, report: "ShadeReport", threshold: float, budget: float, redo) -> "ShadeReport":
        followed = self._followed_shade
        if budget <= 0 or threshold <= 0:
            return report
        # (above half the threshold: what would keep a cell from taking a later edit's change)
        cand = np.flatnonzero(followed.pending > 0.5 * threshold)
        if cand.size == 0:
            return report
        most = cand[np.argsort(-followed.pending[cand], kind="stable")]
        sizes = (self._cell_end - self._cell_start)[most]
        take = np.sort(most[:int(np.searchsorted(np.cumsum(sizes), budget, side="right"))])
        if take.size == 0:
            return report
        ranges = _runs(take, self._cell_start, self._cell_end)
        n = int((ranges[:, 1] - ranges[:, 0]).sum())
        redo(ranges, n)
        followed.pending[take] = 0.0
        flat = out.reshape(-1)
        followed.sumsq = float(flat @ flat)
        rms = followed._rms(3 * len(self.receivers))
        return ShadeReport(False, report.cells + int(take.size), report.vertices + n,
                           float(followed.pending.max(initial=0.0) / rms) if rms > 0 else 0.0, report.added)

    # ------------------------------------------------------------ glossy receivers

    def _setup_glossy(self, cell_order: np.ndarray) -> None:
        """Glossy receivers (core/glossy.py), listed in cell order (their interpolation then
        shares corner nodes in cache like the diffuse shading), with their material weights."""
        rec = self.receivers
        f0, f90, f0d, albedo = _glossy.material_weights(rec)
        self._diffuse_albedo = albedo
        chosen = np.zeros(len(rec), bool)
        chosen[_glossy.glossy_indices(rec)] = True
        self.glossy_index = cell_order[chosen[cell_order]]        # (G,) receiver index of each glossy row
        self._glossy_row = np.full(len(rec), -1, dtype=np.int64)  # receiver -> glossy row, -1: not glossy
        self._glossy_row[self.glossy_index] = np.arange(len(self.glossy_index))
        self._glossy_pos = np.ascontiguousarray(rec.positions[self.glossy_index])
        gi = self.glossy_index
        roughness = np.asarray(rec.roughness, np.float64)[gi] if rec.roughness is not None else np.zeros(len(gi))
        multi = np.asarray(rec.multiscatter, bool)[gi] if getattr(rec, "multiscatter", None) is not None \
            else np.zeros(len(gi), bool)
        fms = np.where(multi[:, None], _glossy.multiscatter_fresnel(roughness, f0[gi], f90[gi]), 0.0)
        self.glossy_material = dict(roughness=roughness, f0=f0[gi], f90=f90[gi], f0d=f0d[gi], fms=fms)
        self.stiff_glossy = {}
        self.glossy_correction = np.zeros((len(gi), self.plan.order ** 2, 3))
        self.glossy_correction_version = 0   # counts the changes of glossy_correction (what draws of it key on)
        self.glossy_token = object()   # names this bake's glossy rows and materials (glossy.GlossyDraw.source)

    def glossy_coefficients(self) -> np.ndarray:
        """Lighting coefficients (G, N*N, 3) at the glossy receivers (rows in `glossy_index`
        order): the grid's interpolation plus the stiff cells' exact corrections, so a glossy
        highlight near a light sees the same exact lighting as the diffuse shading there."""
        if len(self.glossy_index) == 0:
            return np.zeros((0, self.plan.order ** 2, 3))
        out = self.grid.interpolate(self._glossy_pos, self.method)
        rows = self.glossy_corrected_rows()
        out[rows] += self.glossy_correction[rows]   # the stiff cells' glossy rows only, as radiance() does
        return out

    def glossy_corrected_rows(self) -> np.ndarray:
        """Glossy rows (indices into `glossy_index`) that carry a stiff correction, ascending
        (follows _corrected_rows: recomputed when the corrections change)."""
        receivers = self._corrected_rows()
        cached = getattr(self, "_glossy_rows_cache", None)
        if cached is None or cached[0] is not receivers:
            g = self._glossy_row[receivers]
            cached = self._glossy_rows_cache = (receivers, np.sort(g[g >= 0]))
        return cached[1]

    def glossy_coefficients_f32(self, out: np.ndarray, *, offset: int, point_stride: int, chan_stride: int,
                                n_coeffs: int, incremental: bool = False) -> np.ndarray:
        """glossy_coefficients() rounded to float32 and written straight into the flat float32
        array `out` (the GPU texture's layout, see core/glossy.py): glossy row g's coefficient
        i < n_coeffs of channel c at out[offset + g * point_stride + c * chan_stride + i];
        nothing else is written. One native pass (in cell order, no float64 intermediate): the
        grid's interpolation, accumulated in float32 (twice the SIMD lanes; each row then within
        F32_ACCUMULATION_GAMMA x its cell's corner magnitude of the float64 coefficients, a bound
        the bookkeeping below carries; cells where it would matter, next to lights, and
        edit_tolerance 0 keep float64: each value then the float64 coefficient rounded once),
        with the few stiff-corrected rows' float64 corrections added before the rounding.
        Returns out.

        incremental: when `out` is the array this bake's previous call wrote (same layout),
        untouched since, only the rows of cells whose coefficients may have changed by more
        than edit_tolerance x the RMS coefficient norm (per row and channel, over the glossy
        rows) are rewritten; every row is then within that of a full write (a bound on the
        coefficient vector, so on any lobe's reflection of it by Cauchy-Schwarz). The same holds
        of a full write against the float64 coefficients.
        last_glossy_write says which was done."""
        G = len(self.glossy_index)
        if G == 0:
            return out
        layout = (int(offset), int(point_stride), int(chan_stride), int(n_coeffs))

        # each glossy row's sum of squares as written (the native pass gives it): the texture's
        # RMS coefficient norm, the scale edit_tolerance is relative to, without re-reading it
        row_sq = self.__dict__.get("_glossy_row_sq")
        if row_sq is None:
            row_sq = self._glossy_row_sq = np.zeros(G)

        # float32 accumulation (twice the SIMD lanes) unless nothing may be left out; what it
        # may leave out of a rewritten row joins the cell's pending bound like any change
        acc = "float32" if self.incremental_tolerance > 0 and self.method != "hermite_fd" else "float64"
        starts, ends = self._glossy_cells()
        magnitude = []   # float32_magnitude_per_cell, once per call (the nodes hold still meanwhile)
        # the float32 pass first copies the nodes and bounds its error per cell (both ~K x N^2,
        # 4 ms at 2685 nodes, N = 6): worth it from about 14 rows per node (measured), so
        # smaller writes stay float64
        f32_rows = _F32_ROWS_PER_NODE * self.grid._node_blocks.shape[0]

        def rows_in(cells):
            return int((ends[cells] - starts[cells]).sum())

        def f32_error(cells):
            if acc == "float64":
                return np.zeros(cells.size)
            if not magnitude:
                m = F32_ACCUMULATION_GAMMA * self.grid.float32_magnitude_per_cell(self._corners, self.method,
                                                                                   n_coeffs)
                magnitude.append(np.where(ends > starts, m, 0.0))
            return magnitude[0][cells]

        def ranges_of(cells):
            r = _runs(cells, starts, ends)
            return r[r[:, 1] > r[:, 0]]

        def write(ranges=None, change=None, accumulation=acc):
            rows = self.glossy_corrected_rows()
            extra = (dict(change=change) if change is not None else
                     dict(add_rows=rows, addend=self.glossy_correction) if len(rows) else {})
            self.grid.interpolate_f32(self._glossy_pos, out, offset=offset, point_stride=point_stride,
                                      chan_stride=chan_stride, n_coeffs=n_coeffs, method=self.method, ranges=ranges,
                                      row_sumsq=row_sq, accumulation=accumulation, **extra)

        def rewrite_cells(cells, threshold, float32_written=False):
            """Rewrites the cells' rows: in float32 where what that leaves out stays below a
            quarter of the threshold (room for edits), in float64 elsewhere (cells whose
            corners dwarf the RMS: near a light). float32_written: they were all just written
            in float32 (a full write), only the float64 ones remain. Returns the bounds left
            pending."""
            err = f32_error(cells) if float32_written or rows_in(cells) >= f32_rows else np.zeros(cells.size)
            exact = err > 0.25 * threshold
            parts = [(cells[exact], "float64")]
            if not float32_written:
                parts.append((cells[~exact], acc if err.any() else "float64"))
            for part, accumulation in parts:
                r = ranges_of(part)
                if len(r):
                    write(r, accumulation=accumulation)
            return np.where(exact, 0.0, err)

        followed = self._followed_glossy
        if incremental and followed is not None and followed.is_for(out, layout):
            edit = followed.edit if followed.edits == 1 else None
            followed.edit, followed.edits = None, 0
            if edit is not None and edit[0].mix.shape[1] not in self._CHANGE_COST:
                edit = None
            added = np.zeros(len(self._cell_keys), bool)
            threshold = [0.0]
            # a change of one colour factor is added in float32 too (shgrad.h): its own bound
            # (the edit's per-cell one) times gamma joins what the add leaves out
            f32_add = acc == "float32" and edit is not None and edit[0].mix.shape[1] == 1

            def rewrite(sel):
                # as the radiance's cells (_shade_changed_cells): a cell with room below the
                # threshold gets the edit's change added to its float32 rows; each add rounds
                # once more, so 2^-23 of the cell's largest row norm joins what it leaves out
                before = followed.pending[sel] - edit[1][sel] if edit is not None else None
                # (no big-edit rule here, unlike the radiance's: without an upkeep pass the
                # texture's cells then hover at the threshold, and drags cost 2x; measured)
                by_change = ((before <= 0.5 * threshold[0]) & ~added[sel] if edit is not None
                             else np.zeros(sel.size, bool))
                redo, add = ranges_of(sel[~by_change]), ranges_of(sel[by_change])
                left = np.zeros(sel.size)
                if len(add):
                    cells = sel[by_change]
                    add_gamma = F32_ACCUMULATION_GAMMA if f32_add and rows_in(cells) >= f32_rows else 0.0
                    write(add, change=edit[0], accumulation=acc if add_gamma else "float64")
                    added[cells] = True
                    # each cell's largest row norm (glossy rows lie in cell order, covering every row)
                    big = np.zeros(len(self._cell_keys))
                    has = np.flatnonzero(ends > starts)
                    big[has] = np.sqrt(np.maximum.reduceat(row_sq, starts[has]))
                    left[by_change] = (np.maximum(before[by_change], 0.0) + 2.0 ** -23 * big[cells]
                                       + add_gamma * edit[1][cells])
                if len(redo):
                    left[~by_change] = rewrite_cells(sel[~by_change], threshold[0])
                followed.sumsq = float(row_sq.sum())
                count = lambda r: int((r[:, 1] - r[:, 0]).sum())   # noqa: E731
                return (count(redo), count(add)), left

            report = followed.bring_up_to_date(self.incremental_tolerance, 3 * G, rewrite,
                                               on_pass=lambda t: threshold.__setitem__(0, t))
            if report is not None:
                self.last_glossy_write = report
                return out
        write()
        followed = self._followed_glossy = self._follow(out, lambda: float(row_sq.sum()), layout)
        if followed is not None and acc == "float32":
            # what the float32 pass left out, per cell, as pending; cells where that would eat
            # into the threshold are rewritten in float64 now
            tol = self.incremental_tolerance
            threshold = tol / (1 + tol) * followed._rms(3 * G)
            followed.pending[:] = rewrite_cells(np.arange(len(self._cell_keys)), threshold, float32_written=True)
            followed.sumsq = float(row_sq.sum())
        self.last_glossy_write = ShadeReport(True, len(self._cell_keys), G, 0.0)
        return out

    last_glossy_write = None   # ShadeReport of the latest glossy_coefficients_f32 call (rows, not vertices)

    def glossy_interp_points(self) -> np.ndarray:
        """(G, 4) float64 per glossy row (glossy_index order): its local coordinates t in its
        cell, by the native interpolator's arithmetic ((x - lo) * (1/spacing) minus the clamped
        floor), and the cell's position in the bake's cell list: what an interpolation of the
        glossy coefficients elsewhere (the GPU's, core/glossy.py draw_nodes) reads per row.
        Light-independent."""
        g = self.grid
        f = (self._glossy_pos - g.lo) * (1.0 / np.asarray(g.spacing, dtype=np.float64))
        cells = cell_of_points(self._glossy_pos, g.lo, g.spacing, g.shape)
        return np.c_[f - cells, self._cell_positions(self.glossy_index)]

    def glossy_interp_cells(self) -> tuple:
        """The light-dependent rest of that interpolation, for the cells of the bake's cell list:
        (corners (C, 8) node slots of each cell's corners, first_fix (C,) the first row in the
        corrections of a cell whose glossy rows carry stiff corrections, else -1, first_row (C,)
        the cell's first glossy row, runs (R, 2) [start, end) glossy rows whose corrections are
        laid end to end: all rows of such cells, in order). The interpolated coefficients of row
        g in cell c, plus glossy_correction[g] where first_fix[c] >= 0, are
        glossy_coefficients(); the corrections' row first_fix[c] + g - first_row[c] holds it.
        The stiff corrections move with the lights: this changes with
        glossy_correction_version (and is kept until then)."""
        cached = self.__dict__.get("_interp_cells")
        if cached is not None and cached[0] == self.glossy_correction_version:
            return cached[1]
        self._cell_gain()   # (makes _corners)
        starts, ends = self._glossy_cells()
        fixed = np.zeros(len(self._cell_keys), bool)
        rows = self.glossy_corrected_rows()
        if len(rows):
            fixed[self._cell_positions(self.glossy_index[rows])] = True
        fixed &= ends > starts
        counts = np.where(fixed, ends - starts, 0)
        first_fix = np.where(fixed, np.cumsum(counts) - counts, -1)
        result = (self._corners, first_fix, starts, _runs(np.flatnonzero(fixed), starts, ends))
        self._interp_cells = (self.glossy_correction_version, result)
        return result

    def _glossy_cells(self):
        """Per cell holding receivers, its glossy rows [start, end) (glossy rows are in cell order)."""
        cached = self.__dict__.get("_glossy_cell_rows")
        if cached is None:
            cell = self._cell_positions(self.glossy_index)
            at = np.arange(len(self._cell_keys))
            cached = self._glossy_cell_rows = (np.searchsorted(cell, at, "left"), np.searchsorted(cell, at, "right"))
        return cached

    def glossy_visibility_rows(self, order: int) -> np.ndarray | None:
        """(G, order*order) shadowed minus unshadowed diffuse transfer at the glossy receivers
        (glossy_index order), None when the bake is unshadowed: what the glossy shader's
        specular occlusion reads (core/glossy.py). Light-independent: written once per bake."""
        if self._shadow_transfer is None or len(self.glossy_index) == 0:
            return None
        gi, nn = self.glossy_index, order * order
        return self._shadow_transfer[gi, :nn] - diffuse_transfer_vectors(self.receivers.normals[gi], order)

    # ------------------------------------------------------------ shadows

    @property
    def shadowed(self) -> bool:
        return self._shadow_transfer is not None

    def _set_shadows(self, shadows, cache, job, threads) -> None:
        vectors, cache = shadowed_transfer(self.plan, self.receivers, shadows, cache, lights=self.lights, job=job,
                                           threads=threads)
        self.shadow_cache = cache
        self._visibility_lights = self.lights
        if vectors is None:   # no occluder triangle: the unshadowed transfer is the exact answer
            return
        self._take_transfer(vectors)
        self._take_through(cache.through, self.lights.kept(self.plan.kept), job)
        # what the SH band limit does to the shadows (the plan's estimate is unshadowed)
        self.shadow_band_error = shadow_band_limit(cache.band_pilot(self.receivers.positions, self.receivers.normals,
                                                                    threads=threads),
                                                   self.grid.lights, self.receivers.positions, self._diffuse_albedo,
                                                   threads=threads)

    _visibility_lights = None   # the lights the shadowed rows end at (visibility_stale)

    def _take_transfer(self, vectors: np.ndarray) -> None:
        self._shadow_transfer = vectors
        self._transfer_sorted = interleaved_transfer(vectors[self._cell_order, :self.plan.diffuse_bands ** 2])
        self.__dict__.pop("_gain", None)
        self._cell_gain()   # the rows' band norms for incremental shading: here, not at the first edit
        # glossy drawings carry visibility rows made from the transfer: a new token redraws them
        self.glossy_token = object()

    @property
    def visibility_stale(self) -> bool:
        """A shadowed bake whose lights moved, were added or removed since its visibility was
        traced (update(..., retrace=False)): the transfer still ends rays where the lights
        were; settle_visibility() makes it exact."""
        return self._shadow_transfer is not None and self._visibility_lights is not self.lights

    def settle_visibility(self, job=None) -> int:
        """Shadowed bakes: visibility ends at the lights, so a light moved, added or removed
        changes the rows of the receivers with an occluder beyond its old or new surface. The
        cache re-traces the receivers whose rays can meet those surfaces (a cache that has
        traced these lights already, e.g. in a background thread, traces nothing); the rows
        that changed, the stiff corrections made with them and their shading follow. Returns
        the number of receivers whose rows changed. Raises Cancelled (nothing changed)."""
        if self._shadow_transfer is None or not self.visibility_stale:
            return 0
        lights = self.lights
        vectors = self.shadow_cache.relight(lights, job=job)
        self._visibility_lights = lights
        before = self._shadow_transfer
        if self.shadow_cache.through is not self._through_all:   # (rows ending on an emitter changed too)
            self._take_through(self.shadow_cache.through, self._kept_lights(), job)
        if vectors is before:
            return 0
        # (by comparison: the cache may have been brought up to date by a worker thread already)
        changed = np.flatnonzero(np.any(vectors != before, axis=1))
        if changed.size == 0:
            self._shadow_transfer = vectors
            return 0
        if changed.size * 4 < len(self.receivers):   # (the usual settle: a few rows)
            self._patch_transfer(vectors, changed)
        else:
            self._take_transfer(vectors)
        self._mark_vertices(changed)
        self._restiff_rows(changed, job)
        return int(changed.size)

    def _patch_transfer(self, vectors: np.ndarray, changed: np.ndarray) -> None:
        """_take_transfer for rows `changed` alone: their lanes in the interleaved rows, and the
        band-norm bounds of their cells raised to cover them (a bound may stay above the rows)."""
        self._shadow_transfer = vectors
        nd = self.plan.diffuse_bands ** 2
        at = self._sorted_at()[changed]
        self._transfer_sorted[at // 8, :, at % 8] = vectors[changed, :nd]
        gain = self.__dict__.get("_gain")
        if gain is not None:
            rows = vectors[changed, :nd]
            N = self.plan.order
            norms = np.zeros((len(changed), N))
            for l in range(self.plan.diffuse_bands):
                norms[:, l] = np.sqrt(np.square(rows[:, l * l:(l + 1) ** 2]).sum(axis=1))
            cells = self._cell_positions(changed)
            np.maximum.at(gain, cells, self._amax[cells][:, :, None] * norms[:, None, :] * (1 + 1e-12))
        self.glossy_token = object()

    def _sorted_at(self) -> np.ndarray:
        """(M,) each receiver's place in cell order (the inverse of _cell_order)."""
        at = self.__dict__.get("_sorted_inverse")
        if at is None:
            at = self._sorted_inverse = np.empty(len(self._cell_order), np.int64)
            at[self._cell_order] = np.arange(len(self._cell_order))
        return at

    def _restiff_rows(self, changed: np.ndarray, job=None) -> None:
        """The stiff corrections at the receivers `changed` (whose transfer rows changed), made
        anew with their new rows: exact minus interpolated light does not depend on the rows, so
        only those receivers' cells are evaluated again."""
        hit = np.zeros(len(self.receivers), dtype=bool)
        hit[changed] = True
        kept = None
        nd = self.plan.diffuse_bands ** 2
        for key, entries in self.stiff.items():
            for verts, corr in entries:
                sel = np.flatnonzero(hit[verts])
                if sel.size == 0:
                    continue
                if kept is None:
                    kept = self._kept_lights()
                    index = {kept.key(i): i for i in range(len(kept) + len(kept.spheres))}   # (no world)
                v = verts[sel]
                diff = self._exact_minus_interpolated(kept.one(index[key]), np.unique(self.cell_of[v]), v, job)
                new = np.einsum("ki,kic->kc", self._shadow_transfer[v, :nd], diff[:, :nd]) * self._diffuse_albedo[v]
                self.correction[v] += new - corr[sel]
                corr[sel] = new
        self._mark_vertices(changed)

    # ------------------------------------------------------------ emitters in front of lamps
    #
    # In Cycles an emitting mesh face is geometry: it stops the shadow rays of every other
    # light, while a Light object stops none. The one visibility of shadowed PRT ends a ray
    # on the first light surface it meets, so the rays that end on an emitter's face would
    # see every light in their direction. The cache traces, with the vectors, the part of
    # each carried by those rays (through rows C); the lamps' light is taken off it:
    #     radiance = albedo * [ t . L_all  -  C . exact_lamps ]
    # (the lamps' own stiff corrections are made with t, so near them t . interp + t .
    # (exact - interp) - C . exact = (t - C) . exact). Lamp edits follow by linearity; the
    # light of emitters behind other emitters is kept (C hides lamps only).

    _through_all = None    # the cache's through rows this bake's hidden light was made from
    _blocked_rows = None   # receivers with a non-zero through row (None: none)
    _blocked_through = None   # (R, nd) their through rows, diffuse bands
    _blocked = None        # (R, 3) the lamp light they hide, as a correction (in `correction`)

    def _kept_lights(self) -> LightSet:
        return self.lights.kept(_kept_indices(self.plan, self.plan_lights, self.lights, []))

    @property
    def hidden_by_emitters(self) -> int:
        """Receivers some of whose light from lamps an emitter in front of them hides."""
        return 0 if self._blocked_rows is None else int(self._blocked_rows.size)

    def _take_through(self, through, kept: LightSet, job=None) -> None:
        """The hidden lamp light anew, for the through rows `through` (None: nothing hidden)."""
        rows = self._blocked_rows
        if rows is not None:
            self.correction[rows] -= self._blocked
            self._stiff_count()[rows] -= 1
            self._mark_vertices(rows)
        self._blocked_rows = self._blocked_through = self._blocked = None
        self._through_all = through
        self._rows_cache = None
        if through is None:
            return
        nd = self.plan.diffuse_bands ** 2
        rows = np.flatnonzero(np.any(through[:, :nd] != 0, axis=1))
        if rows.size == 0:
            return
        self._blocked_rows, self._blocked_through = rows, np.ascontiguousarray(through[rows, :nd])
        self._blocked = np.zeros((rows.size, 3))
        self._stiff_count()[rows] += 1
        self._hide_lamps(kept.lamps(), job)

    def _hide_lamps(self, lamps: LightSet, job=None) -> None:
        """Adds what the emitters hide of `lamps` (radiance may be negative: a removed lamp)."""
        rows = self._blocked_rows
        if rows is None or lamps.light_count == 0:
            return
        nd_bands = self.plan.diffuse_bands
        coeffs = sh_eval(self.receivers.positions[rows], lamps, nd_bands, gradients=False, job=job)
        hidden = -np.einsum("ki,kic->kc", self._blocked_through, coeffs) * self._diffuse_albedo[rows]
        self._blocked += hidden
        self.correction[rows] += hidden
        self._mark_vertices(rows)

    def _follow_lamps(self, old: LightSet, new: LightSet, removed, added, s_removed, s_added, job=None) -> None:
        """A light edit's change of the lamps (kept ones: the plan's dropped polygons light
        nothing), as one signed set, hidden where the emitters hide lamps."""
        if self._blocked_rows is None:
            return
        kept_old = set(_kept_indices(self.plan, self.plan_lights, old, []).tolist())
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
            self._hide_lamps(LightSet.concatenate(*parts), job)

    def _drop_stiff_entry(self, key) -> None:
        """Takes the latest stiff entry of light `key` away, with its corrections."""
        verts, corr = self.stiff[key].pop()
        self.correction[verts] -= corr
        self._stiff_count()[verts] -= 1
        self._mark_vertices(verts)
        self._rows_cache = None
        rows, cdiff = self.stiff_glossy[key].pop()
        if len(rows):
            self.glossy_correction[rows] -= cdiff
            self.glossy_correction_version += 1

    def _corrected_rows(self) -> np.ndarray:
        """Receivers that carry a stiff correction, ascending (cached until the corrections change)."""
        if getattr(self, "_rows_cache", None) is None:
            self._rows_cache = np.flatnonzero(self._stiff_count())
        return self._rows_cache

    def _stiff_count(self) -> np.ndarray:
        """(M,) int32: how many stiff entries correct each receiver (kept with `stiff`: a scan of
        it is cheaper than a sort of every entry's vertices after each edit)."""
        count = self.__dict__.get("_stiff_counts")
        if count is None:
            count = self._stiff_counts = np.zeros(len(self.receivers), np.int32)
        return count

    def update(self, lights: LightSet, job=None, *, retrace: bool = True) -> int:
        """Follows a light edit: re-evaluates only the changed polygons on the grid
        and re-derives the stiff corrections of those polygons (their stiff cells
        from the plan's criteria with the current field estimate). Returns the
        number of polygons evaluated. Lights the plan dropped stay dropped until
        the next plan (a moved light may need one: see plan_scene). Shadowed bakes
        then settle their visibility (settle_visibility), unless retrace is False: a
        drag step keeps the rows it has (visibility_stale says so) and the caller
        settles once the drag stops."""
        removed, added = polygon_difference(self.lights, lights)
        s_removed, s_added = sphere_difference(self.lights.spheres, lights.spheres)
        kept_new = lights.kept(_kept_indices(self.plan, self.plan_lights, lights, added))
        change = None
        if self._followed_shade is not None and self._followed_shade.ref() is None:
            self._followed_shade = None    # the caller dropped the array: stop the bookkeeping
        if self._followed_glossy is not None and self._followed_glossy.ref() is None:
            self._followed_glossy = None
        if self._followed_shade is not None or self._followed_glossy is not None:   # bound what this edit changes
            self._cell_gain()
            change = self._change_scratch()
            change.fill(0.0)
        # the change itself is kept (as colour factors) when radiance is followed: cells it moves
        # too far then get it added (shade_change), a third of recomputing them for one light
        keep = ((self._followed_shade is not None or self._followed_glossy is not None)
                and self.method in ("trilinear", "hermite"))
        evaluated = self.grid.update(kept_new, job=job, change=change, keep_change=keep)
        if change is not None and evaluated:
            bound = self.grid.change_bound_per_cell(change, self._corners, self.method)   # (C, 3, N) per band
            followed = self._followed_shade
            if followed is not None:   # radiance: Cauchy-Schwarz band by band
                edit_bound = np.einsum("ckl,ckl->ck", bound, self._gain).max(axis=1)
                followed.pending += edit_bound
                followed.edits += 1
                followed.edit = ((self.grid.last_change, edit_bound)
                                 if followed.edits == 1 and self.grid.last_change is not None else None)
            if self._followed_glossy is not None:  # the coefficient vector's norm
                fg = self._followed_glossy
                glossy_bound = np.sqrt(np.square(bound).sum(axis=2)).max(axis=1)
                fg.pending += glossy_bound
                fg.edits += 1
                fg.edit = ((self.grid.last_change, glossy_bound)
                           if fg.edits == 1 and self.grid.last_change is not None else None)
        gone = [self.lights.key(i) for i in removed] + [self.lights.spheres.key(j) for j in s_removed]
        for key in gone:
            if self.stiff.get(key):  # one copy of this polygon goes away, with its correction
                self._drop_stiff_entry(key)
        if added or s_added:
            new = lights.subset(added).with_spheres(lights.spheres.take(s_added))
            for light, cells in self._stiff_cells(new):
                self._add_stiff(new.one(light), cells, job)
        self._follow_lamps(self.lights, lights, removed, added, s_removed, s_added, job)
        moved = bool(removed or added or s_removed or s_added)
        if not moved and self._visibility_lights is self.lights:
            self._visibility_lights = lights     # (a recolour ends the same rays)
        self.lights = lights
        if retrace:
            self.settle_visibility(job)
        return evaluated


class _ShadeAll(Exception):
    """An incremental shade found that most of its output changed: a full one is cheaper."""


_F32_ROWS_PER_NODE = 16   # rows (glossy rows, vertices) per grid node from which a write accumulates in float32


@dataclass(eq=False)
class _Followed:
    """An output an incremental shade keeps up to date: the array (weakly: a caller that
    drops it stops the bookkeeping), its layout key, per cell holding receivers the summed
    bounds on how far the exact values moved since the cell was last written, and the
    output's sum of squares (its RMS is the scale edit_tolerance is relative to)."""
    ref: weakref.ref     # the array that owns the memory (a reshaped view is a new object each time)
    at: tuple            # (address, shape, strides) of the view written
    key: object
    pending: np.ndarray
    sumsq: float         # sum of squares of the output as it stands
    # The light edits since the output was last brought up to date, and the one edit's own
    # node change (grid.NodeChange) with its per-cell bound when there was exactly one:
    # a cell it moved too far can then get that change added, not be recomputed.
    edits: int = 0
    edit: "tuple | None" = None

    @staticmethod
    def where(out: np.ndarray):
        owner = out
        while isinstance(owner.base, np.ndarray):
            owner = owner.base
        return owner, (out.__array_interface__["data"][0], out.shape, out.strides)

    def is_for(self, out, key=None) -> bool:
        owner, at = self.where(out)
        return self.ref() is owner and self.at == at and self.key == key

    def bring_up_to_date(self, tol: float, count: int, write, on_pass=None) -> "ShadeReport | None":
        """Rewrites (write(cells) -> entries written, keeping sumsq current, or ((entries
        rewritten, entries that had a change added), the cells' bounds still pending)) every cell whose pending bound exceeds tol x RMS, until
        none does (rewriting may lower the RMS). None if that does not settle (the caller
        then writes everything)."""
        cells, entries = 0, np.zeros(2, np.int64)   # entries rewritten, entries that had a change added
        # the RMS is the output's own, which may be off by the threshold itself:
        # t = tol / (1 + tol) of it keeps every entry within tol x the exact values' RMS
        t = tol / (1 + tol)
        for _ in range(8):
            threshold = t * self._rms(count)
            if on_pass is not None:
                on_pass(threshold)   # (a writer may want to know how far below it a cell stays)
            sel = np.flatnonzero(self.pending > threshold)
            if sel.size == 0:
                rms = self._rms(count)
                return ShadeReport(False, cells, int(entries[0]),
                                   float(self.pending.max(initial=0.0) / rms) if rms > 0 else 0.0, int(entries[1]))
            written = write(sel)
            counted, left = written if isinstance(written, tuple) else (written, 0.0)
            entries += np.asarray(counted) * (1, 1) if np.ndim(counted) else (counted, 0)
            self.pending[sel] = left   # 0 where rewritten exactly; what is still left out where a change was added
            cells += sel.size
        return None

    def _rms(self, count: int) -> float:
        return float(np.sqrt(max(self.sumsq, 0.0) / count))


def _runs(cells: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(R, 2) [start, end) ranges covering the entries of ascending `cells` (cell c holds
    start[c]..end[c], consecutive cells adjacent), one per run of consecutive cells."""
    if cells.size == 0:
        return np.zeros((0, 2), np.int64)
    brk = np.flatnonzero(np.diff(cells) != 1) + 1
    first, last = cells[np.r_[0, brk]], cells[np.r_[brk - 1, cells.size - 1]]
    return np.stack([start[first], end[last]], 1).astype(np.int64)


@dataclass(frozen=True)
class ShadeReport:
    """What one PreviewBake.radiance() call recomputed."""
    full: bool          # every vertex (a full shade) or only the cells an edit changed enough
    cells: int          # cells holding receivers that were recomputed or had the edit's change added
    vertices: int       # receivers recomputed (a cell met in two passes counts twice)
    skipped: float      # bound on the change still left out at any vertex, relative to the RMS radiance
    added: int = 0      # receivers that had the edit's change added (grid.shade_change), not recomputed

    @property
    def touched(self) -> int:
        """Receivers written, recomputed or by their change."""
        return self.vertices + self.added


@dataclass(frozen=True)
class ShadowInputs:
    """Occluders for shadowed transfer: triangles (T, 3) int indices into vertices (V, 3),
    and optionally objects {key: ObjectRanges((first receiver, end), (first triangle, end))}
    so that a geometry edit re-traces only the changed objects' receivers and the receivers
    whose rays reach them (core/shadow.ShadowedTransferCache).

    Emitters: the add-on and the bake command give the receivers' triangles only
    (from_receiver_mesh). An emitting face of a mesh is no occluder here but a light
    surface that ends rays (core/light_surfaces.py) and, being geometry
    (LightSet.occludes), hides the lamps behind it (the bake's "emitters in front of
    lamps"); a face that also reflects is a receiver, and so an occluder as well, which
    changes nothing where rays end on its own light surface."""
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


def shadowed_transfer(plan: BakePlan, receivers: Receivers, shadows: ShadowInputs,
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


def _kept_indices(plan: BakePlan, old: LightSet, new: LightSet, added) -> np.ndarray:
    """The plan's kept polygons as they are in `new`: unchanged kept ones plus every added one."""
    dropped = np.setdiff1d(np.arange(len(old)), plan.kept)
    if dropped.size == 0:  # the plan dropped nothing: every polygon of `new` is kept
        return np.arange(len(new), dtype=np.int64)
    old_keys = polygon_keys(old)
    dropped_keys = {old_keys[i] for i in dropped.tolist()}
    added = set(added)
    new_keys = polygon_keys(new)
    return np.array([j for j in range(len(new)) if j in added or new_keys[j] not in dropped_keys], dtype=np.int64)
