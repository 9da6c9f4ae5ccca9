"""GlossyRows: a bake's glossy receivers and the lighting coefficients their lobes read.

The glossy shader (core/glossy.py) reflects each glossy receiver's interpolated lighting
coefficients by its lobe. The rows are listed in cell order (their interpolation then shares
corner nodes in cache like the diffuse shading) and carry the stiff cells' exact coefficient
differences (core/corrections.py), so a highlight near a light sees the same exact lighting as
the diffuse shading there. The coefficient texture follows light edits incrementally
(core/incremental.py: per cell, the bound on the coefficient vector's change).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import glossy as _glossy
from . import glossy_materials
from .grid_layout import F32_ACCUMULATION_GAMMA, cell_of_points
from . import incremental as policy
from .incremental import FollowedOutput, SettlePolicy, ShadeReport, Writer, runs, settle
from .transfer import diffuse_transfer_vectors

if TYPE_CHECKING:
    from .bake import PreviewBake

# (no big-edit rule here, unlike the radiance's: without an upkeep pass the texture's cells then
# hover at the threshold, and drags cost 2x; measured)
TEXTURE_POLICY = SettlePolicy(room=0.5)


class GlossyRows:
    """index (G,): the receiver of each glossy row; material: per row roughness, f0, f90, f0d,
    fms (core/glossy.py); token: names these rows and materials (glossy.GlossyDraw.source: a
    new token redraws what is made from them); last_write: the ShadeReport of the latest
    coefficients_f32 call (rows, not vertices)."""

    def __init__(self, bake: "PreviewBake", f0, f90, f0d):
        rec, order = bake.receivers, bake.cells.order
        self._bake = bake
        chosen = np.zeros(len(rec), bool)
        chosen[glossy_materials.glossy_indices(rec)] = True
        self.index = order[chosen[order]]
        self.row = np.full(len(rec), -1, dtype=np.int64)   # receiver -> glossy row, -1: not glossy
        self.row[self.index] = np.arange(len(self.index))
        self.positions = np.ascontiguousarray(rec.positions[self.index])
        gi = self.index
        roughness = np.asarray(rec.roughness, np.float64)[gi] if rec.roughness is not None else np.zeros(len(gi))
        multi = np.asarray(rec.multiscatter, bool)[gi] if getattr(rec, "multiscatter", None) is not None \
            else np.zeros(len(gi), bool)
        fms = np.where(multi[:, None], _glossy.multiscatter_fresnel(roughness, f0[gi], f90[gi]), 0.0)
        self.material = dict(roughness=roughness, f0=f0[gi], f90=f90[gi], f0d=f0d[gi], fms=fms)
        self.token = object()
        self.followed: FollowedOutput | None = None
        self.last_write: ShadeReport | None = None
        self._row_sq = None
        self._cell_rows = None
        self._interp_cells = None

    def __len__(self) -> int:
        return len(self.index)

    def new_token(self) -> None:
        """What draws are made from changed (the visibility rows): they are made again."""
        self.token = object()

    def coefficients(self) -> np.ndarray:
        """Lighting coefficients (G, N*N, 3) at the glossy rows: the grid's interpolation plus
        the stiff cells' exact corrections."""
        b = self._bake
        if len(self) == 0:
            return np.zeros((0, b.plan.order ** 2, 3))
        out = b.grid.interpolate(self.positions, b.method)
        rows = b.corrections.glossy_rows()
        out[rows] += b.corrections.glossy_correction[rows]   # the stiff cells' glossy rows only
        return out

    def coefficients_f32(self, out: np.ndarray, *, offset: int, point_stride: int, chan_stride: int,
                         n_coeffs: int, incremental: bool = False) -> np.ndarray:
        """PreviewBake.glossy_coefficients_f32 (its doc says the layout and the bounds)."""
        b, G = self._bake, len(self)
        if G == 0:
            return out
        layout = (int(offset), int(point_stride), int(chan_stride), int(n_coeffs))
        # each row's sum of squares as written (the native pass gives it): the texture's RMS
        # coefficient norm, the scale edit_tolerance is relative to, without re-reading it
        if self._row_sq is None:
            self._row_sq = np.zeros(G)
        row_sq = self._row_sq
        # float32 accumulation (twice the SIMD lanes) unless nothing may be left out; what it
        # may leave out of a rewritten row joins the cell's pending bound like any change
        acc = "float32" if b.incremental_tolerance > 0 and b.method != "hermite_fd" else "float64"
        starts, ends = self._cells()
        magnitude = []   # float32_magnitude_per_cell, once per call (the nodes hold still meanwhile)
        # the float32 pass first copies the nodes and bounds its error per cell (both ~K x N^2,
        # 4 ms at 2685 nodes, N = 6): worth it from about 14 rows per node (measured), so
        # smaller writes stay float64
        f32_rows = policy.F32_ROWS_PER_NODE * len(b.grid.node_index)

        def rows_in(cells):
            return int((ends[cells] - starts[cells]).sum())

        def f32_error(cells):
            if acc == "float64":
                return np.zeros(cells.size)
            if not magnitude:
                m = F32_ACCUMULATION_GAMMA * b.grid.float32_magnitude_per_cell(b.bounds.corners(), b.method,
                                                                                n_coeffs)
                magnitude.append(np.where(ends > starts, m, 0.0))
            return magnitude[0][cells]

        def ranges_of(cells):
            r = runs(cells, starts, ends)
            return r[r[:, 1] > r[:, 0]]

        def write(ranges=None, change=None, accumulation=acc):
            rows = b.corrections.glossy_rows()
            extra = (dict(change=change) if change is not None else
                     dict(add_rows=rows, addend=b.corrections.glossy_correction) if len(rows) else {})
            b.grid.interpolate_f32(self.positions, out, offset=offset, point_stride=point_stride,
                                   chan_stride=chan_stride, n_coeffs=n_coeffs, method=b.method, ranges=ranges,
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

        followed = self.followed
        if incremental and followed is not None and followed.is_for(out, layout):
            # a change of one colour factor is added in float32 too (shgrad.h): its own bound
            # (the edit's per-cell one) times gamma joins what the add leaves out
            f32_add = acc == "float32" and followed.edits == 1 and followed.edit is not None \
                and followed.edit[0].mix.shape[1] == 1

            def add_change(cells, edit):
                # each add rounds once more, so 2^-23 of the cell's largest row norm joins what
                # it leaves out
                add_gamma = F32_ACCUMULATION_GAMMA if f32_add and rows_in(cells) >= f32_rows else 0.0
                write(ranges_of(cells), change=edit[0], accumulation=acc if add_gamma else "float64")
                big = np.zeros(len(starts))   # each cell's largest row norm (rows lie in cell order)
                has = np.flatnonzero(ends > starts)
                big[has] = np.sqrt(np.maximum.reduceat(row_sq, starts[has]))
                return 2.0 ** -23 * big[cells] + add_gamma * edit[1][cells]

            writer = Writer(entries_in=rows_in, add_change=add_change, sumsq=lambda: float(row_sq.sum()),
                            recompute=lambda cells, threshold: (rows_in(cells), rewrite_cells(cells, threshold)))
            report, _, _ = settle(followed, writer, TEXTURE_POLICY, b.incremental_tolerance, 3 * G, len(starts),
                                  float(G))
            if report is not None:
                self.last_write = report
                return out
        write()
        followed = self.followed = b.follow(out, float(row_sq.sum()), layout)
        if followed is not None and acc == "float32":
            # what the float32 pass left out, per cell, as pending; cells where that would eat
            # into the threshold are rewritten in float64 now
            tol = b.incremental_tolerance
            threshold = tol / (1 + tol) * followed.rms(3 * G)
            followed.pending[:] = rewrite_cells(np.arange(len(starts)), threshold, float32_written=True)
            followed.sumsq = float(row_sq.sum())
        self.last_write = ShadeReport(True, len(starts), G, 0.0)
        return out

    def interp_points(self) -> np.ndarray:
        """PreviewBake.glossy_interp_points."""
        g = self._bake.grid
        f = (self.positions - g.lo) * (1.0 / np.asarray(g.spacing, dtype=np.float64))
        cells = cell_of_points(self.positions, g.lo, g.spacing, g.shape)
        return np.c_[f - cells, self._bake.cells.positions_of(self.index)]

    def interp_cells(self) -> tuple:
        """PreviewBake.glossy_interp_cells."""
        b = self._bake
        version = b.corrections.glossy_version
        if self._interp_cells is not None and self._interp_cells[0] == version:
            return self._interp_cells[1]
        starts, ends = self._cells()
        fixed = np.zeros(len(starts), bool)
        rows = b.corrections.glossy_rows()
        if len(rows):
            fixed[b.cells.positions_of(self.index[rows])] = True
        fixed &= ends > starts
        counts = np.where(fixed, ends - starts, 0)
        first_fix = np.where(fixed, np.cumsum(counts) - counts, -1)
        result = (b.bounds.corners(), first_fix, starts, runs(np.flatnonzero(fixed), starts, ends))
        self._interp_cells = (version, result)
        return result

    def _cells(self):
        """Per cell holding receivers, its glossy rows [start, end) (rows are in cell order)."""
        if self._cell_rows is None:
            cell = self._bake.cells.positions_of(self.index)
            at = np.arange(len(self._bake.cells))
            self._cell_rows = (np.searchsorted(cell, at, "left"), np.searchsorted(cell, at, "right"))
        return self._cell_rows

    def visibility_rows(self, order: int) -> np.ndarray | None:
        """PreviewBake.glossy_visibility_rows."""
        b = self._bake
        if b.shadows is None or len(self) == 0:
            return None
        gi, nn = self.index, order * order
        return b.shadows.transfer[gi, :nn] - diffuse_transfer_vectors(b.receivers.normals[gi], order)

