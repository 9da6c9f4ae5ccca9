"""Incremental outputs: what a light edit lets a bake leave as it was.

An output (the per-vertex radiance, the glossy coefficient texture) is written cell by cell of
the grid. Interpolation is linear in the node data, so an edit's change anywhere in a cell is
bounded by the change of its 8 corner nodes (SHGrid.change_bound_per_cell), times what the
output does with it (core/bake.py: albedo x transfer band norms; core/bake_glossy.py: the
coefficient vector itself). Each cell keeps the sum of these bounds since it was last written
(FollowedOutput.pending); settle() rewrites exactly the cells whose sum exceeds the tolerance
x the output's RMS, until none does. So every entry stays within that of a full write, however
many edits went by.

A cell whose skipped change is small can take the edit's own change added (a third of the work
of recomputing it for one colour factor) instead: what it then leaves out is what it left out
before, plus the rounding of the add. The two outputs differ in policy only (SettlePolicy):
the radiance may give up and shade everything, makes room for later edits with an upkeep pass,
and adds a jumped light's change wherever the bound allows; the texture does none of these.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from .grid_layout import diffuse_band_weights

if TYPE_CHECKING:
    from .bake import PreviewBake

F32_ROWS_PER_NODE = 16   # rows (glossy rows, vertices) per grid node from which a write accumulates in float32

# What adding an edit's change costs per entry, relative to recomputing it, by the number of
# colour factors: measured on the shadowed demo (shade_change against shade_ranges over every
# vertex, same process) 0.39 for one factor at 1.3 M vertices, 0.78 for two at 400 k; three
# cost as much as a recompute (0.99), which then wins. The figures carry a margin over those.
CHANGE_COST = {1: 0.45, 2: 0.8}


@dataclass(frozen=True)
class ShadeReport:
    """What one incremental write (PreviewBake.radiance(), glossy_coefficients_f32) did."""
    full: bool          # every entry (a full write) or only the cells an edit changed enough
    cells: int          # cells holding receivers that were recomputed or had the edit's change added
    vertices: int       # entries recomputed (a cell met in two passes counts twice)
    skipped: float      # bound on the change still left out at any entry, relative to the output's RMS
    added: int = 0      # entries that had the edit's change added (grid.shade_change), not recomputed

    @property
    def touched(self) -> int:
        """Entries written, recomputed or by their change."""
        return self.vertices + self.added


class ShadeAll(Exception):
    """An incremental write found that most of its output changed: a full one is cheaper."""


@dataclass(eq=False)
class FollowedOutput:
    """An output kept up to date incrementally: the array (weakly: a caller that drops it stops
    the bookkeeping), its layout key, per cell holding receivers the summed bounds on how far
    the exact values moved since the cell was last written, and the output's sum of squares
    (its RMS is the scale the tolerance is relative to)."""
    ref: weakref.ref     # the array that owns the memory (a reshaped view is a new object each time)
    at: tuple            # (address, shape, strides) of the view written
    key: object
    pending: np.ndarray
    sumsq: float         # sum of squares of the output as it stands
    # The light edits since the output was last brought up to date, and the one edit's own
    # node change (grid_layout.NodeChange) with its per-cell bound when there was exactly one:
    # a cell it moved too far can then get that change added, not be recomputed.
    edits: int = 0
    edit: "tuple | None" = None

    @classmethod
    def of(cls, out: np.ndarray, n_cells: int, sumsq: float, key=None) -> "FollowedOutput":
        """Starts following `out`, just written in full: nothing pending anywhere."""
        owner, at = cls.where(out)
        return cls(weakref.ref(owner), at, key, np.zeros(n_cells), sumsq)

    @staticmethod
    def where(out: np.ndarray):
        owner = out
        while isinstance(owner.base, np.ndarray):
            owner = owner.base
        return owner, (out.__array_interface__["data"][0], out.shape, out.strides)

    def is_for(self, out, key=None) -> bool:
        owner, at = self.where(out)
        return self.ref() is owner and self.at == at and self.key == key

    def record_edit(self, change, bound: np.ndarray) -> None:
        """An edit moved each cell's exact values by at most `bound` (C,); its node change
        (grid_layout.NodeChange, or None when not kept) may be added where that is cheaper."""
        self.pending += bound
        self.edits += 1
        self.edit = (change, bound) if self.edits == 1 and change is not None else None

    def take_edit(self, factors_allowed=CHANGE_COST):
        """The one edit since the last write whose change can be added (None: recompute), and
        forget the edits."""
        edit = self.edit if self.edits == 1 else None
        self.edit, self.edits = None, 0
        if edit is not None and edit[0].mix.shape[1] not in factors_allowed:
            return None
        return edit

    def rms(self, count: int) -> float:
        return float(np.sqrt(max(self.sumsq, 0.0) / count))

    def bring_up_to_date(self, tol: float, count: int, write, on_pass=None) -> "ShadeReport | None":
        """Rewrites every cell whose pending bound exceeds tol x RMS, until none does (rewriting
        may lower the RMS): write(cells) keeps sumsq current and returns ((entries rewritten,
        entries that had a change added), the cells' bounds still pending). None if that does
        not settle (the caller then writes everything). count: entries of the output."""
        cells, entries = 0, np.zeros(2, np.int64)
        # the RMS is the output's own, which may be off by the threshold itself:
        # t = tol / (1 + tol) of it keeps every entry within tol x the exact values' RMS
        t = tol / (1 + tol)
        for _ in range(8):
            threshold = t * self.rms(count)
            if on_pass is not None:
                on_pass(threshold)   # (a writer may want to know how far below it a cell stays)
            sel = np.flatnonzero(self.pending > threshold)
            if sel.size == 0:
                rms = self.rms(count)
                return ShadeReport(False, cells, int(entries[0]),
                                   float(self.pending.max(initial=0.0) / rms) if rms > 0 else 0.0, int(entries[1]))
            counted, left = write(sel)
            entries += np.asarray(counted)
            self.pending[sel] = left   # 0 where rewritten exactly; what is still left out where a change was added
            cells += sel.size
        return None


@dataclass(frozen=True)
class SettlePolicy:
    """How one output trades recomputing against adding an edit's change (see the module's note).

    room: a cell takes the edit's change when what it would still leave out is at most this
      share of the threshold (every cell recomputed then settles at least the rest, and a cell
      never hovers at the threshold, taking every later edit);
    big_edit: when recomputing would cost more than this share of a full write, the change goes
      in wherever the bound allows (room 1); None: never;
    give_up: when the pass would cost more than this share of a full write, ShadeAll is raised
      (the whole-array pass costs no more and skips the bookkeeping); None: never;
    change_cost: the cost of an add relative to a recompute, by colour factors (what big_edit
      and give_up weigh)."""
    room: float = 0.5
    big_edit: float | None = None
    give_up: float | None = None
    change_cost: dict | None = None


@dataclass
class Writer:
    """What settle() asks of an output. Cells are positions in the bake's cell list, ascending.
    entries_in(cells) -> entries they hold (the cost of a pass over them);
    recompute(cells, threshold) -> (entries written, bounds left pending per cell);
    add_change(cells, edit) -> extra left pending per cell (the add's own rounding), for cells
      that hold entries;
    sumsq() -> the output's sum of squares after the writes."""
    entries_in: Callable
    recompute: Callable
    add_change: Callable
    sumsq: Callable


def settle(followed: FollowedOutput, writer: Writer, policy: SettlePolicy, tol: float, count: int,
           n_cells: int, full_cost: float) -> "tuple[ShadeReport | None, float, float]":
    """Brings `followed` up to date through `writer` (FollowedOutput.bring_up_to_date), adding
    the one edit's change where the policy allows. Returns (report or None when it did not
    settle, the last pass's threshold, the cost spent in entries). Raises ShadeAll (policy
    give_up)."""
    edit = followed.take_edit()
    factors = 0 if edit is None else edit[0].mix.shape[1]
    cost_of = policy.change_cost or {}
    added = np.zeros(n_cells, bool)     # cells that got the change added in this call
    spent, threshold = [0.0], [0.0]

    def split(sel, before, room):
        by_change = ((before <= room * threshold[0]) & ~added[sel] if edit is not None
                     else np.zeros(sel.size, bool))
        n_redo, n_add = writer.entries_in(sel[~by_change]), writer.entries_in(sel[by_change])
        return by_change, n_redo, n_add, n_redo + n_add * cost_of.get(factors, 1.0)

    def write(sel):
        before = followed.pending[sel] - edit[1][sel] if edit is not None else None
        by_change, n_redo, n_add, cost = split(sel, before, policy.room)
        if policy.big_edit is not None and cost > policy.big_edit * full_cost and edit is not None:
            # a big edit (a light jumped): the change goes in wherever the bound allows it,
            # and the upkeep of later edits makes the room again
            by_change, n_redo, n_add, cost = split(sel, before, 1.0)
        if policy.give_up is not None and cost > policy.give_up * full_cost:
            raise ShadeAll
        left = np.zeros(sel.size)
        if n_add:
            cells = sel[by_change]
            extra = writer.add_change(cells, edit)
            added[cells] = True
            # what is left out there is what was before this edit (its own change is in)
            left[by_change] = np.maximum(before[by_change], 0.0) + extra
        if n_redo:
            _, left[~by_change] = writer.recompute(sel[~by_change], threshold[0])
        spent[0] += cost
        followed.sumsq = writer.sumsq()
        return (n_redo, n_add), left

    report = followed.bring_up_to_date(tol, count, write, on_pass=lambda t: threshold.__setitem__(0, t))
    return report, threshold[0], spent[0]


def upkeep(followed: FollowedOutput, writer: Writer, report: ShadeReport, threshold: float, budget: float,
           cell_sizes: np.ndarray, count: int) -> ShadeReport:
    """An edit that cost less than its budget (entries) spends the rest recomputing the cells
    with the most skipped change: they then have room for later edits' changes to be added or
    skipped, so a light jumped across the room is mostly added, not recomputed."""
    if budget <= 0 or threshold <= 0:
        return report
    # (above half the threshold: what would keep a cell from taking a later edit's change)
    cand = np.flatnonzero(followed.pending > 0.5 * threshold)
    if cand.size == 0:
        return report
    most = cand[np.argsort(-followed.pending[cand], kind="stable")]
    take = np.sort(most[:int(np.searchsorted(np.cumsum(cell_sizes[most]), budget, side="right"))])
    if take.size == 0:
        return report
    n, _ = writer.recompute(take, threshold)
    followed.pending[take] = 0.0
    followed.sumsq = writer.sumsq()
    rms = followed.rms(count)
    return ShadeReport(False, report.cells + int(take.size), report.vertices + n,
                       float(followed.pending.max(initial=0.0) / rms) if rms > 0 else 0.0, report.added)


def runs(cells: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(R, 2) [start, end) ranges covering the entries of ascending `cells` (cell c holds
    start[c]..end[c], consecutive cells adjacent), one per run of consecutive cells."""
    if cells.size == 0:
        return np.zeros((0, 2), np.int64)
    brk = np.flatnonzero(np.diff(cells) != 1) + 1
    first, last = cells[np.r_[0, brk]], cells[np.r_[brk - 1, cells.size - 1]]
    return np.stack([start[first], end[last]], 1).astype(np.int64)


class EditBounds:
    """What bounds an edit's effect on the radiance, per cell holding receivers: gain (C, 3, N),
    a bound on albedo x ||t_l(v)||_2 over its vertices per channel and band l, as (largest
    albedo) x (largest band norm), no (M, 3, N) array; the cells' corner node slots the change
    bounds gather from; and update's (K, 4, 3, N) node change norms (kept: fresh pages cost more
    than the edit's own bookkeeping). Made at the first edit that needs them (albedo and
    transfer are light-independent), anew when the shadowed rows change."""

    def __init__(self, bake: "PreviewBake"):
        self._bake = bake
        self._gain = self._amax = self._corners = self._change = None

    def corners(self) -> np.ndarray:
        if self._corners is None:
            self._corners = self._bake.grid.cell_corner_slots(self._bake.cells.keys)
        return self._corners

    def change_scratch(self) -> np.ndarray:
        if self._change is None:
            b = self._bake
            self._change = np.zeros((len(b.grid.node_index), 4, 3, b.plan.order))
        return self._change

    def gain(self, rows: np.ndarray | None = None) -> np.ndarray:
        """rows: the interleaved shadowed rows in cell order (None: the bake's, if shadowed)."""
        if self._gain is None:
            b, c = self._bake, self._bake.cells
            N = b.plan.order
            if rows is None and b.shadows is not None:
                rows = b.shadows.sorted
            if rows is not None:   # band by band through one buffer (interleaved rows)
                M = len(c.order)
                buf = np.empty((rows.shape[0], rows.shape[2]))
                tmax = np.zeros((len(c), N))   # (bands past the rows' own weigh nothing)
                for l in range(b.plan.diffuse_bands):
                    band = rows[:, l * l:(l + 1) * (l + 1)]
                    np.sqrt(np.einsum("gil,gil->gl", band, band, out=buf), out=buf)
                    tmax[:, l] = np.maximum.reduceat(buf.reshape(-1)[:M], c.start)
            else:   # the kernel's unit-normal transfer: the same band norms at every vertex
                w = diffuse_band_weights(N, b.plan.diffuse_bands)
                l = np.arange(N)
                tmax = np.broadcast_to(np.abs(w) * np.sqrt((2 * l + 1) / (4 * np.pi)), (len(c), N))
            self._amax = np.maximum.reduceat(c.albedo, c.start, axis=0)   # (C, 3)
            # (1 + 1e-12): the rounding of the shading itself
            self._gain = self._amax[:, :, None] * tmax[:, None, :] * (1 + 1e-12)
            self.corners()
        return self._gain

    def rows_changed(self, rows: np.ndarray) -> None:
        """The shadowed rows were replaced: their band norms anew, here, not at the first edit."""
        self._gain = None
        self.gain(rows)

    def rows_patched(self, changed: np.ndarray, rows: np.ndarray) -> None:
        """Receivers `changed` got new rows (diffuse bands): their cells' bounds are raised to
        cover them (a bound may stay above the rows)."""
        if self._gain is None:
            return
        b = self._bake
        norms = np.zeros((len(changed), b.plan.order))
        for l in range(b.plan.diffuse_bands):
            norms[:, l] = np.sqrt(np.square(rows[:, l * l:(l + 1) ** 2]).sum(axis=1))
        cells = b.cells.positions_of(changed)
        np.maximum.at(self._gain, cells, self._amax[cells][:, :, None] * norms[:, None, :] * (1 + 1e-12))
