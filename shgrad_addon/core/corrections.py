"""Corrections: exact light added where interpolation is not good enough.

A light stiff in a cell (core/stiffness.py) is taken out of that cell's interpolation and added
exactly at its receivers: the correction albedo x t . (exact_L - interp_L) per receiver, and,
for glossy receivers, the coefficient difference itself. interp_L is the same interpolation
applied to L's own node values, so interp(all) - interp_L is exactly the interpolation of every
light but L (interpolation is linear in node data).

Entries are kept per light (its polygon key), one per copy of the light, so an edit takes
exactly the entries of the lights it removed. Other exact terms that shading adds where it adds
these (the lamp light emitters hide, core/bake_shadows.py) join the same sums with add_extra.
"""
from __future__ import annotations

from typing import Callable

import numpy as np


class Corrections:
    def __init__(self, n_receivers: int, glossy_row: np.ndarray, n_glossy: int, n_coeffs: int,
                 on_change: Callable[[np.ndarray], None]):
        self._glossy_row = glossy_row        # receiver -> glossy row, -1: not glossy
        self._on_change = on_change          # receivers whose corrections changed (to reshade)
        self._shape = (n_receivers, n_glossy, n_coeffs)
        self.glossy_version = -1   # counts glossy_correction's changes (what draws of it key on)
        self.clear()

    def clear(self) -> None:
        M, G, nc = self._shape
        self.entries: dict = {}          # light key -> [(receivers (V,), radiance correction (V, 3))]
        self.glossy_entries: dict = {}   # light key -> [(glossy rows (W,), coefficient correction (W, N*N, 3))]
        self.correction = np.zeros((M, 3))             # the sum of every radiance correction
        self.glossy_correction = np.zeros((G, nc, 3))  # ... of every coefficient correction
        self.glossy_version += 1
        self.count = np.zeros(M, np.int32)   # entries correcting each receiver (a scan beats a sort per edit)
        self._rows = self._glossy_rows = None

    def add(self, key, verts: np.ndarray, corr: np.ndarray, coefficients: np.ndarray) -> None:
        """A stiff light's entry: radiance corrections `corr` at receivers `verts` (distinct),
        and its coefficient difference (V, N*N, 3) for those that are glossy."""
        self.entries.setdefault(key, []).append((verts, corr))
        self.correction[verts] += corr
        self.count[verts] += 1
        g = self._glossy_row[verts]
        sel = g >= 0
        self.glossy_entries.setdefault(key, []).append((g[sel], coefficients[sel]))
        if sel.any():
            self.glossy_correction[g[sel]] += coefficients[sel]
            self.glossy_version += 1
        self._rows = None
        self._on_change(verts)

    def drop_latest(self, key) -> bool:
        """Takes the latest entry of light `key` away; False when it has none."""
        if not self.entries.get(key):
            return False
        verts, corr = self.entries[key].pop()
        self.correction[verts] -= corr
        self.count[verts] -= 1
        rows, coefficients = self.glossy_entries[key].pop()
        if len(rows):
            self.glossy_correction[rows] -= coefficients
            self.glossy_version += 1
        self._rows = None
        self._on_change(verts)
        return True

    def replace_at(self, key, index: int, sel: np.ndarray, new: np.ndarray) -> None:
        """Entry `index` of light `key` gets radiance corrections `new` at its receivers `sel`
        (positions in the entry), e.g. made anew with changed transfer rows."""
        verts, corr = self.entries[key][index]
        self.correction[verts[sel]] += new - corr[sel]
        corr[sel] = new

    def add_extra(self, rows: np.ndarray, delta: np.ndarray) -> None:
        """Adds `delta` (R, 3) to the corrections of receivers `rows` (distinct)."""
        self.correction[rows] += delta
        self._on_change(rows)

    def count_extra(self, rows: np.ndarray, count: int) -> None:
        """A term other than the stiff entries starts (+1) or ends (-1) at receivers `rows`."""
        self.count[rows] += count
        self._rows = None

    def rows(self) -> np.ndarray:
        """Receivers that carry a correction, ascending (kept until the corrections change)."""
        if self._rows is None:
            self._rows = np.flatnonzero(self.count)
        return self._rows

    def glossy_rows(self) -> np.ndarray:
        """Glossy rows that carry a correction, ascending (follows rows())."""
        receivers = self.rows()
        if self._glossy_rows is None or self._glossy_rows[0] is not receivers:
            g = self._glossy_row[receivers]
            self._glossy_rows = (receivers, np.sort(g[g >= 0]))
        return self._glossy_rows[1]
