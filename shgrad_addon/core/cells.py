"""CellOrder: a bake's receivers grouped by the grid cell that holds them.

Receivers are shaded in cell order: consecutive vertices then share their corner nodes in
cache (in arbitrary order shading is ~4x slower), and grouped by cell (CSR), a light's stiff
vertices or an edit's changed cells are a few slices. The copies the shading reads (positions,
normals, diffuse albedo) are kept in that order.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .grid_layout import cell_of_points, flat_cell_index
from .incremental import runs


@dataclass(frozen=True, eq=False)
class CellOrder:
    cell_of: np.ndarray     # (M,) flat grid cell of each receiver, receivers' order
    order: np.ndarray       # (M,) receiver indices in cell order (a stable sort of cell_of)
    keys: np.ndarray        # (C,) flat index of each cell holding receivers, ascending
    start: np.ndarray       # (C,) cell c holds order[start[c]:end[c]]
    end: np.ndarray
    positions: np.ndarray   # (M, 3) the receivers' positions in cell order
    normals: np.ndarray     # (M, 3) ... their unit normals
    albedo: np.ndarray      # (M, 3) ... their diffuse albedo (core/glossy.py material_weights)

    @classmethod
    def of(cls, positions, normals, albedo, lo, spacing, shape) -> "CellOrder":
        cell_of = flat_cell_index(cell_of_points(positions, lo, spacing, shape), shape)
        order = np.argsort(cell_of, kind="stable")
        keys, start = np.unique(cell_of[order], return_index=True)
        end = np.r_[start[1:], len(order)]
        take = lambda a: np.ascontiguousarray(a[order])   # noqa: E731
        return cls(cell_of, order, keys, start, end, take(positions), take(normals), take(albedo))

    def __len__(self) -> int:
        """Cells holding receivers."""
        return len(self.keys)

    @property
    def sizes(self) -> np.ndarray:
        return self.end - self.start

    def vertices_in(self, cells: np.ndarray) -> np.ndarray:
        """Receivers (their indices, in cell order) of the flat grid cells `cells` (ascending;
        cells holding none are skipped)."""
        keys = self.keys
        pos = np.searchsorted(keys, cells)
        pos = pos[(pos < len(keys)) & (keys[np.minimum(pos, len(keys) - 1)] == cells)]
        return np.concatenate([self.order[a:b] for a, b in zip(self.start[pos], self.end[pos])]) \
            if len(pos) else np.zeros(0, dtype=np.int64)

    def positions_of(self, receivers: np.ndarray) -> np.ndarray:
        """Positions in `keys` of the cells of `receivers` (work in proportion to them: an
        (M,) map would cost its fresh pages at the first edit)."""
        return np.searchsorted(self.keys, self.cell_of[receivers])

    def ranges(self, cells: np.ndarray) -> np.ndarray:
        """(R, 2) [start, end) ranges of cell-ordered receivers covering the cells at ascending
        positions `cells`."""
        return runs(cells, self.start, self.end)

    def entries(self, cells: np.ndarray) -> int:
        """Receivers in the cells at positions `cells`."""
        return int((self.end[cells] - self.start[cells]).sum())

    def receivers_of(self, ranges: np.ndarray) -> np.ndarray:
        """The receivers (their indices) of cell-ordered ranges, in that order."""
        lengths = ranges[:, 1] - ranges[:, 0]
        n = int(lengths.sum())
        return self.order[np.repeat(ranges[:, 0] - np.r_[0, np.cumsum(lengths)[:-1]], lengths) + np.arange(n)]

    @functools.cached_property
    def place(self) -> np.ndarray:
        """(M,) each receiver's place in cell order (the inverse of `order`)."""
        at = np.empty(len(self.order), np.int64)
        at[self.order] = np.arange(len(self.order))
        return at
