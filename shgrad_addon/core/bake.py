"""PreviewBake: a plan carried out: the grid, the stiff-cell corrections and the receivers'
transfer, giving per-vertex PRT radiance and following light edits incrementally.

radiance(v) = albedo * t(v) . [ interp(grid of all kept lights)(v)
              + sum over lights L stiff at v's cell of ( exact_L(v) - interp_L(v) ) ]

The parts, each in the module that owns it:
  - the receivers grouped by grid cell, and the copies shading reads (core/cells.py);
  - the stiff corrections (core/corrections.py);
  - glossy receivers and their coefficient texture (core/bake_glossy.py: `glossy`);
  - shadowed transfer rows, their settle after a light moved, and the lamp light emitters hide
    (core/bake_shadows.py: `shadows`, None when unshadowed);
  - incremental shading after light edits (core/incremental.py): each cell's bound on how far
    the radiance moved since it was shaded, Cauchy-Schwarz per band l of the change of the
    cell's 8 corner nodes times |albedo| * ||t_l(v)||_2 (EditBounds), and the one settle loop
    that reshades exactly the cells whose bound exceeds edit_tolerance x the RMS radiance.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import glossy_materials
from .bake_glossy import GlossyRows
from .bake_shadows import BakeShadows, ShadowInputs, shadowed_transfer
from .cells import CellOrder
from .corrections import Corrections
from .errors import InvalidInputError, InvalidTypeError
from .grid import SHGrid
from .grid_layout import F32_CHANGE_GAMMA
from . import incremental as policy
from .incremental import (CHANGE_COST, EditBounds, FollowedOutput, SettlePolicy, ShadeAll,
                          ShadeReport, Writer, settle, upkeep)
from .lights import LightSet, in_plane, light_geometry, polygon_difference, polygon_keys, sphere_difference
from .receivers import Receivers
from .sh import sh_eval
from .shadow import ShadowedTransferCache
from .stiffness import stiff_pairs
from .transfer import diffuse_transfer_vectors

if TYPE_CHECKING:   # (the plan is data here: nothing of plan.py runs)
    from .plan import BakePlan

__all__ = ["PreviewBake", "ShadeReport", "ShadowInputs", "shadowed_transfer"]

# The radiance may give up and shade everything (most of it changed: the whole-array pass costs
# no more and skips the bookkeeping), adds a jumped light's change wherever the bound allows it
# (an edit costing over a fifth of a full shade), and spends what an edit left of 5 % of a full
# shade on the cells with the most skipped change (upkeep).
RADIANCE_POLICY = SettlePolicy(room=0.5, big_edit=0.2, give_up=0.6, change_cost=CHANGE_COST)
UPKEEP_SHARE = 0.05
STIFF_ROWS_BYTES = 64 << 20     # what the unshadowed rows of stiff cells may keep cached


@dataclass(eq=False)
class PreviewBake:
    plan: "BakePlan"
    receivers: Receivers
    lights: LightSet            # all lights of the scene (the plan's `kept` index into them)
    grid: SHGrid
    method: str
    cells: CellOrder = None
    plan_lights: LightSet = None                # the lights the plan was made for (its `kept` indexes them)
    shadow_cache: ShadowedTransferCache = None  # shadowed bakes: the cache their transfer came from (pass it on)
    # incremental shading: the largest change an incremental shade may leave out at a vertex,
    # relative to the RMS radiance; None: the plan's tolerance / 4; 0: every shade recomputes
    # every vertex
    edit_tolerance: float | None = None
    last_shade: ShadeReport | None = None       # what the latest radiance() call recomputed
    diffuse_albedo: np.ndarray = None           # (M, 3) the receivers' albedo less what glossy lobes take
    corrections: Corrections = None
    glossy: GlossyRows = None
    shadows: BakeShadows | None = None
    bounds: EditBounds = None
    followed: FollowedOutput | None = None      # the radiance array incremental shades keep up to date
    _rows_by_cells: dict = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, plan: "BakePlan", lights: LightSet, receivers: Receivers, *, method: str = "hermite",
              job=None, shadows: ShadowInputs | None = None, shadow_cache: ShadowedTransferCache | None = None,
              threads: int | None = None) -> "PreviewBake":
        """shadows: occluder triangles (ShadowInputs) for shadowed diffuse transfer, traced
        through `shadow_cache` (a previous bake's .shadow_cache: only changed objects and what
        their rays reach re-trace; a new cache when None or when its order or ray count differ
        from the plan's). None: unshadowed, exactly as without the argument. job: progress and
        cancel of every stage (the trace counts receivers); a cancel raises Cancelled and
        leaves the cache as it was."""
        if not isinstance(lights, LightSet):
            raise InvalidTypeError(f"lights must be a LightSet, got {type(lights).__name__}")
        grid = SHGrid.build(lights.kept(plan.kept), plan.lo, plan.hi, plan.shape, plan.order,
                            receivers=receivers.positions, job=job)
        bake = cls(plan, receivers, lights, grid, method, plan_lights=lights)
        # diffuse albedo: the receivers' own, except where a glossy material takes part of it
        # (Principled metallic, Glossy BSDF): see core/glossy.py
        f0, f90, f0d, bake.diffuse_albedo = glossy_materials.material_weights(receivers)
        bake.cells = CellOrder.of(receivers.positions, receivers.normals, bake.diffuse_albedo, plan.lo,
                                  plan.spacing, plan.shape)
        bake.glossy = GlossyRows(bake, f0, f90, f0d)
        bake.corrections = Corrections(len(receivers), bake.glossy.row, len(bake.glossy), plan.order ** 2,
                                       bake.mark_vertices)
        bake.bounds = EditBounds(bake)
        if shadows is not None:
            vectors, bake.shadow_cache = shadowed_transfer(plan, receivers, shadows, shadow_cache, lights=lights,
                                                           job=job, threads=threads)
            if vectors is not None:   # (no occluder triangle: the unshadowed transfer is the exact answer)
                bake.shadows = BakeShadows(bake, vectors, bake.shadow_cache, job, threads)
        by_light: dict = {}
        for cell, light in plan.stiff_pairs.tolist():
            by_light.setdefault(light, []).append(cell)
        for light, cells_ in by_light.items():   # (a light index past the polygons is a sphere: LightSet.one)
            bake._add_stiff(lights.one(light), np.array(cells_, dtype=np.int64), job)
        return bake

    # ------------------------------------------------------------ views

    @property
    def shadowed(self) -> bool:
        return self.shadows is not None

    @property
    def shadow_band_error(self):
        """shadow.shadow_band_limit's estimate at the plan's order (None: unshadowed)."""
        return None if self.shadows is None else self.shadows.band_error

    @property
    def visibility_stale(self) -> bool:
        """A shadowed bake whose lights moved, were added or removed since its visibility was
        traced (update(..., retrace=False)): the transfer still ends rays where the lights
        were; settle_visibility() makes it exact."""
        return self.shadows is not None and self.shadows.stale

    @property
    def hidden_by_emitters(self) -> int:
        """Receivers some of whose light from lamps an emitter in front of them hides."""
        return 0 if self.shadows is None else self.shadows.hidden_by_emitters

    @property
    def incremental_tolerance(self) -> float:
        """What an incremental shade may leave out at a vertex, relative to the RMS radiance
        (edit_tolerance, or the plan's tolerance / 4 when that is None)."""
        tol = self.plan.tolerance / 4 if self.edit_tolerance is None else float(self.edit_tolerance)
        if not (np.isfinite(tol) and tol >= 0):
            raise InvalidInputError(f"edit_tolerance must be a finite number >= 0, got {self.edit_tolerance}")
        return tol

    def kept_lights(self) -> LightSet:
        """The lights the grid evaluates: the plan's kept polygons as they are now, every sphere."""
        return self.lights.kept(self.kept_indices(self.lights, []))

    def kept_indices(self, lights: LightSet, added) -> np.ndarray:
        """The plan's kept polygons as they are in `lights`: unchanged kept ones plus every added
        one."""
        plan, old = self.plan, self.plan_lights
        dropped = np.setdiff1d(np.arange(len(old)), plan.kept)
        if dropped.size == 0:  # the plan dropped nothing: every polygon of `lights` is kept
            return np.arange(len(lights), dtype=np.int64)
        old_keys = polygon_keys(old)
        dropped_keys = {old_keys[i] for i in dropped.tolist()}
        added = set(added)
        new_keys = polygon_keys(lights)
        return np.array([j for j in range(len(lights)) if j in added or new_keys[j] not in dropped_keys],
                        dtype=np.int64)

    # ------------------------------------------------------------ stiff corrections

    def exact_minus_interpolated(self, light: LightSet, cells: np.ndarray, verts: np.ndarray, job=None):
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

    def _add_stiff(self, light: LightSet, cells: np.ndarray, job=None) -> None:
        verts = self.cells.vertices_in(cells)
        if verts.size == 0:
            return
        diff = self.exact_minus_interpolated(light, cells, verts, job)
        nd = self.plan.diffuse_bands ** 2   # (the diffuse shading's bands: the grid may carry more for glossy)
        transfer = (self._unshadowed_rows(cells, verts) if self.shadows is None
                    else self.shadows.transfer[verts, :nd])
        corr = np.einsum("ki,kic->kc", transfer, diff[:, :nd]) * self.diffuse_albedo[verts]
        self.corrections.add(light.key(0), verts, corr, diff)

    def _unshadowed_rows(self, cells: np.ndarray, verts: np.ndarray) -> np.ndarray:
        """Unshadowed transfer rows of the vertices of `cells` (a light's stiff cells), kept by
        cell set: the same light re-derived (a rebuild, a light moved and moved back) or a
        light with the same stiff cells needs them again, and the normals never change."""
        cache, key = self._rows_by_cells, cells.tobytes()
        rows = cache.get(key)
        if rows is None:
            rows = diffuse_transfer_vectors(self.receivers.normals[verts], self.plan.diffuse_bands)
            if sum(r.nbytes for r in cache.values()) + rows.nbytes <= STIFF_ROWS_BYTES:
                cache[key] = rows
        return rows

    def _stiff_cells(self, lights: LightSet):
        """(light index, flat cells) for each light of `lights` (polygons and spheres, the shared
        index space: LightSet.one) that is stiff somewhere (plan's criteria)."""
        plan = self.plan
        occ = np.stack(np.unravel_index(plan.occupied, tuple(np.array(plan.shape) - 1)), 1)
        pairs = stiff_pairs(np.arange(lights.light_count), light_geometry(lights), plan.lo, plan.spacing, occ,
                            plan.occupied, plan.cell_field, plan.stiff_tolerance)
        for j in np.unique(pairs[:, 1]).tolist():
            yield j, pairs[pairs[:, 1] == j, 0]

    def rebuild(self, job=None) -> None:
        """Everything from scratch for the current lights (same grid geometry and field
        reference): exact grid, stiff pairs and their corrections."""
        self.grid.rebuild(job)
        kept = self.kept_lights()
        self.corrections.clear()
        self.followed = self.glossy.followed = None   # everything recomputed: next shades are full
        if self.shadows is not None:
            self.shadows.rederive(kept, job)
        for light, cells in self._stiff_cells(kept):
            self._add_stiff(kept.one(light), cells, job)

    # ------------------------------------------------------------ radiance

    def radiance(self, out: np.ndarray | None = None, *, incremental: bool = False) -> np.ndarray:
        """RGB radiance (M, 3) at every receiver, in the receivers' order.

        out: an (M, 3) C-contiguous float64 array to write into and return (a viewport keeps
        one: a fresh 1.3 M-vertex array costs its page faults again at every light edit).

        incremental: when `out` is the array this bake's previous radiance() call returned,
        untouched since, only the cells whose change since then may exceed edit_tolerance x
        the RMS radiance are recomputed (core/incremental.py); every vertex is then within
        that of a full shade. Any other `out` (or none) gets a full shade. last_shade says
        which was done."""
        M = len(self.receivers)
        if out is None:
            out = np.empty((M, 3))
        elif not (isinstance(out, np.ndarray) and out.shape == (M, 3) and out.dtype == np.float64
                  and out.flags.c_contiguous):
            raise InvalidTypeError(f"out must be a C-contiguous float64 array of shape ({M}, 3)")
        if incremental and self.followed is not None and self.followed.is_for(out):
            return self._shade_changed_cells(out)
        c = self.cells
        if self.shadows is not None:   # the traced transfer rows, in cell order
            self._shade(out, np.array([[0, M]]))
        else:
            self.grid.diffuse_radiance(c.positions, c.normals, c.albedo, self.method, rows=c.order, add_to=out,
                                       accumulate=False, bands=self.plan.diffuse_bands)
        rows = self.corrections.rows()
        out[rows] += self.corrections.correction[rows]  # the corrected vertices only (a few %), not a pass over all
        flat = out.reshape(-1)
        self.followed = self.follow(out, float(flat @ flat))
        self.last_shade = ShadeReport(True, len(self.cells), M, 0.0)
        return out

    def _transfer_kind(self) -> dict:
        return (dict(transfer=self.shadows.sorted) if self.shadows is not None
                else dict(normals=self.cells.normals, bands=self.plan.diffuse_bands))

    def _shade(self, out: np.ndarray, ranges: np.ndarray) -> None:
        c = self.cells
        self.grid.shade_ranges(c.positions, c.albedo, c.order, out, ranges, self.method, **self._transfer_kind())

    def follow(self, out: np.ndarray, sumsq: float, key=None) -> FollowedOutput | None:
        """Starts following `out` (just written in full). None when nothing may ever be skipped
        (edit_tolerance 0): light edits then skip the bounds too."""
        if self.incremental_tolerance == 0:
            return None
        # what light edits work in, made (and its pages touched) now rather than at the first edit
        if self.method in ("trilinear", "hermite"):
            self.grid.reserve_change()
        self.bounds.change_scratch()
        self.bounds.gain()
        return FollowedOutput.of(out, len(self.cells), sumsq, key)

    def mark_vertices(self, verts: np.ndarray) -> None:
        """Cells of `verts` (their corrections or rows changed) are recomputed at the next shade."""
        for f in (self.followed, self.glossy.followed):
            if f is not None and len(verts):
                f.pending[self.cells.positions_of(verts)] = np.inf

    def _shade_changed_cells(self, out: np.ndarray) -> np.ndarray:
        M, c, kind = len(self.receivers), self.cells, self._transfer_kind()
        flat = out.reshape(-1)
        count = self.corrections.count

        def recompute(cells, threshold):
            ranges = c.ranges(cells)
            self._shade(out, ranges)
            rows = c.receivers_of(ranges)   # their corrections (work in proportion to them)
            fix = rows[count[rows] > 0]
            out[fix] += self.corrections.correction[fix]
            return int((ranges[:, 1] - ranges[:, 0]).sum()), 0.0

        def add_change(cells, edit):
            n = c.entries(cells)
            # many adds of one factor on stored (shadowed) transfer rows: float32 lanes, whose
            # error (shgrad.h) is F32_CHANGE_GAMMA of the edit's own bound in the cell
            f32 = (edit[0].mix.shape[1] == 1 and "transfer" in kind
                   and n >= policy.F32_ROWS_PER_NODE * len(edit[0].nodes))
            self.grid.shade_change(c.positions, c.albedo, c.order, out, c.ranges(cells), self.method,
                                   change=edit[0], accumulation="float32" if f32 else "float64", **kind)
            return F32_CHANGE_GAMMA * edit[1][cells] if f32 else 0.0

        writer = Writer(entries_in=c.entries, recompute=recompute, add_change=add_change,
                        sumsq=lambda: float(flat @ flat))
        try:
            report, threshold, spent = settle(self.followed, writer, RADIANCE_POLICY, self.incremental_tolerance,
                                              3 * M, len(c), float(M))
        except ShadeAll:
            report = None
        if report is None:   # most cells changed (or, never seen, the RMS kept falling): shade everything
            return self.radiance(out)
        self.last_shade = upkeep(self.followed, writer, report, threshold, UPKEEP_SHARE * M - spent, c.sizes, 3 * M)
        return out

    # ------------------------------------------------------------ glossy receivers (core/bake_glossy.py)

    def glossy_coefficients(self) -> np.ndarray:
        """Lighting coefficients (G, N*N, 3) at the glossy receivers (rows in glossy.index
        order): the grid's interpolation plus the stiff cells' exact corrections, so a glossy
        highlight near a light sees the same exact lighting as the diffuse shading there."""
        return self.glossy.coefficients()

    def glossy_coefficients_f32(self, out: np.ndarray, *, offset: int, point_stride: int, chan_stride: int,
                                n_coeffs: int, incremental: bool = False) -> np.ndarray:
        """glossy_coefficients() rounded to float32 and written straight into the flat float32
        array `out` (the GPU texture's layout, see core/glossy.py): glossy row g's coefficient
        i < n_coeffs of channel c at out[offset + g * point_stride + c * chan_stride + i];
        nothing else is written. One native pass (in cell order, no float64 intermediate): the
        grid's interpolation, accumulated in float32 (twice the SIMD lanes; each row then within
        F32_ACCUMULATION_GAMMA x its cell's corner magnitude of the float64 coefficients, a bound
        the bookkeeping carries; cells where it would matter, next to lights, and
        edit_tolerance 0 keep float64: each value then the float64 coefficient rounded once),
        with the few stiff-corrected rows' float64 corrections added before the rounding.
        Returns out.

        incremental: when `out` is the array this bake's previous call wrote (same layout),
        untouched since, only the rows of cells whose coefficients may have changed by more
        than edit_tolerance x the RMS coefficient norm (per row and channel, over the glossy
        rows) are rewritten; every row is then within that of a full write (a bound on the
        coefficient vector, so on any lobe's reflection of it by Cauchy-Schwarz). The same holds
        of a full write against the float64 coefficients. glossy.last_write says which was done."""
        return self.glossy.coefficients_f32(out, offset=offset, point_stride=point_stride, chan_stride=chan_stride,
                                            n_coeffs=n_coeffs, incremental=incremental)

    def glossy_interp_points(self) -> np.ndarray:
        """(G, 4) float64 per glossy row (glossy.index order): its local coordinates t in its
        cell, by the native interpolator's arithmetic ((x - lo) * (1/spacing) minus the clamped
        floor), and the cell's position in the bake's cell list: what an interpolation of the
        glossy coefficients elsewhere (the GPU's, core/glossy.py draw_nodes) reads per row.
        Light-independent."""
        return self.glossy.interp_points()

    def glossy_interp_cells(self) -> tuple:
        """The light-dependent rest of that interpolation, for the cells of the bake's cell list:
        (corners (C, 8) node slots of each cell's corners, first_fix (C,) the first row in the
        corrections of a cell whose glossy rows carry stiff corrections, else -1, first_row (C,)
        the cell's first glossy row, runs (R, 2) [start, end) glossy rows whose corrections are
        laid end to end: all rows of such cells, in order). The interpolated coefficients of row
        g in cell c, plus corrections.glossy_correction[g] where first_fix[c] >= 0, are
        glossy_coefficients(); the corrections' row first_fix[c] + g - first_row[c] holds it.
        The stiff corrections move with the lights: this changes with
        corrections.glossy_version (and is kept until then)."""
        return self.glossy.interp_cells()

    def glossy_visibility_rows(self, order: int) -> np.ndarray | None:
        """(G, order*order) shadowed minus unshadowed diffuse transfer at the glossy receivers
        (glossy.index order), None when the bake is unshadowed: what the glossy shader's
        specular occlusion reads (core/glossy.py). Light-independent: written once per bake."""
        return self.glossy.visibility_rows(order)

    # ------------------------------------------------------------ light edits

    def settle_visibility(self, job=None) -> int:
        """Shadowed bakes: visibility ends at the lights, so a light moved, added or removed
        changes the rows of the receivers with an occluder beyond its old or new surface. The
        cache re-traces the receivers whose rays can meet those surfaces (a cache that has
        traced these lights already, e.g. in a background thread, traces nothing); the rows
        that changed, the stiff corrections made with them and their shading follow. Returns
        the number of receivers whose rows changed. Raises Cancelled (nothing changed)."""
        return 0 if self.shadows is None else self.shadows.settle(job)

    def update(self, lights: LightSet, job=None, *, retrace: bool = True) -> int:
        """Follows a light edit: re-evaluates only the changed polygons on the grid and
        re-derives the stiff corrections of those polygons (their stiff cells from the plan's
        criteria with the current field estimate). Returns the number of polygons evaluated.
        Lights the plan dropped stay dropped until the next plan (a moved light may need one:
        see plan_scene). Shadowed bakes then settle their visibility (settle_visibility), unless
        retrace is False: a drag step keeps the rows it has (visibility_stale says so) and the
        caller settles once the drag stops."""
        removed, added = polygon_difference(self.lights, lights)
        s_removed, s_added = sphere_difference(self.lights.spheres, lights.spheres)
        kept_new = lights.kept(self.kept_indices(lights, added))
        if self.followed is not None and self.followed.ref() is None:
            self.followed = None    # the caller dropped the array: stop the bookkeeping
        if self.glossy.followed is not None and self.glossy.followed.ref() is None:
            self.glossy.followed = None
        followed = [f for f in (self.followed, self.glossy.followed) if f is not None]
        change = None
        if followed:   # bound what this edit changes
            self.bounds.gain()
            change = self.bounds.change_scratch()
            change.fill(0.0)
        # the change itself is kept (as colour factors) when an output is followed: cells it moves
        # too far then get it added (shade_change), a third of recomputing them for one light
        keep = bool(followed) and self.method in ("trilinear", "hermite")
        evaluated = self.grid.update(kept_new, job=job, change=change, keep_change=keep)
        if change is not None and evaluated:
            bound = self.grid.change_bound_per_cell(change, self.bounds.corners(), self.method)   # (C, 3, N)
            if self.followed is not None:   # radiance: Cauchy-Schwarz band by band
                self.followed.record_edit(self.grid.last_change,
                                          np.einsum("ckl,ckl->ck", bound, self.bounds.gain()).max(axis=1))
            if self.glossy.followed is not None:  # the coefficient vector's norm
                self.glossy.followed.record_edit(self.grid.last_change,
                                                 np.sqrt(np.square(bound).sum(axis=2)).max(axis=1))
        for key in [self.lights.key(i) for i in removed] + [self.lights.spheres.key(j) for j in s_removed]:
            self.corrections.drop_latest(key)   # one copy of this light goes away, with its correction
        if added or s_added:
            new = lights.subset(added).with_spheres(lights.spheres.take(s_added))
            for light, cells in self._stiff_cells(new):
                self._add_stiff(new.one(light), cells, job)
        if self.shadows is not None:
            self.shadows.follow_lamps(self.lights, lights, removed, added, s_removed, s_added, job)
            moved = bool(removed or added or s_removed or s_added)
            if not moved and self.shadows.visibility_lights is self.lights:
                self.shadows.visibility_lights = lights     # (a recolour ends the same rays)
        self.lights = lights
        if retrace:
            self.settle_visibility(job)
        return evaluated

