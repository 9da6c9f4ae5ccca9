"""The glossy coefficients interpolated on the GPU instead: what the GPU pass reads.

Rather than the per-vertex coefficient texture (core/glossy.py draw_inputs), the draw can carry
the grid's nodes at the glossy cells' corners, each glossy row's local coordinates in its cell,
and the stiff corrections laid end to end; a compute pass interpolates them. A light edit then
uploads the changed nodes only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import glossy   # (its layout constants are read when called: tests may shrink them)


# The GPU pass sums in float32: each written coefficient vector is within this factor times its
# cell's corner magnitude (SHGrid.float32_magnitude_per_cell, plus the correction's norm where a
# stiff correction is added) of the float64 coefficients. Why: 64 products of a weight (itself
# made from t in a few float32 operations, relative error <= 8u) and a node value, summed in
# float32, then one addition and the correction's rounding: gamma_80 (u = 2^-24) with room for
# drivers that contract multiply-adds differently (each contraction only removes a rounding).
GPU_INTERP_GAMMA = 80 * 2.0 ** -24 / (1 - 80 * 2.0 ** -24)


@dataclass
class GlossyNodes:
    """What the glossy shader variant needs when the GPU interpolates the glossy coefficients
    itself (render/shaders/glossy_interp.glsl, a compute pass per light edit, then the same
    draw as a GlossyDraw's): a light edit uploads `nodes`, `cells` and `corrections`, a few
    MB, where a GlossyDraw uploads its whole per-vertex texture (227 MiB at 391 k glossy
    vertices, N = 6), and the CPU does no per-vertex work for it.

    Per bake (the same objects while `source` stays): normals, gloss_index (as GlossyDraw);
    statics: per glossy row its header texels then its visibility rows (glossy.HEADER_TEXELS + quads
    texels), which the pass copies into the drawn texture (glossy.texture_shape, made on the GPU:
    the host never holds it); points: per glossy row (t.xyz, cell). Per edit: cells (3 texels
    per cell: corner slots 0-3, 4-7, (first correction row or -1, first glossy row, 0, 0)) and
    corrections (3 quads texels per corrected row), both the previous draw's same arrays while
    no stiff correction changes (most edits: the drawing paths then upload only the nodes);
    nodes (node s, block b, coefficient texel k at texel (s * blocks + b) * 3 quads + k).
    rows: G; blocks: node blocks the bake's method reads; spacing: the grid's cell size. All
    texel arrays glossy.TEXTURE_WIDTH wide."""
    normals: np.ndarray
    gloss_index: np.ndarray
    statics: np.ndarray
    texture_shape: tuple
    points: np.ndarray
    cells: np.ndarray
    nodes: np.ndarray
    corrections: np.ndarray
    table: np.ndarray
    order: int
    rows: int
    blocks: int
    spacing: tuple
    source: object = None
    corrections_version: int = -1   # the bake's glossy_correction_version that cells and corrections are of

    def edit_nbytes(self, previous: "GlossyNodes | None" = None) -> int:
        """What a light edit uploads: the nodes, and cells and corrections unless they are the
        same arrays as `previous`'s (no stiff correction changed)."""
        same = previous is not None and previous.corrections is self.corrections
        return int(self.nodes.nbytes + (0 if same else self.cells.nbytes + self.corrections.nbytes))

    @property
    def texture_nbytes(self) -> int:
        """The drawn texture's size on the GPU (what a GlossyDraw uploads at every edit)."""
        return int(np.prod(self.texture_shape)) * 4

    @property
    def nbytes(self) -> int:
        """What the host holds."""
        return int(self.normals.nbytes + self.gloss_index.nbytes + self.statics.nbytes + self.points.nbytes
                   + self.table.nbytes + self.edit_nbytes())


def _texels(count: int, what: str) -> np.ndarray:
    """A zeroed (H, glossy.TEXTURE_WIDTH, 4) float32 array holding at least `count` texels (one row at
    least); InvalidInputError naming `what` past glossy.MAX_TEXTURE_ROWS rows."""
    rows = max(1, -(-int(count) // glossy.TEXTURE_WIDTH))
    if rows > glossy.MAX_TEXTURE_ROWS:
        from .errors import InvalidInputError

        raise InvalidInputError(f"the glossy {what} need {rows} texture rows (at most {glossy.MAX_TEXTURE_ROWS}): "
                                f"lower the order or the grid's resolution")
    return np.zeros((rows, glossy.TEXTURE_WIDTH, 4), np.float32)


def _quad_rows(out: np.ndarray, rows: int, quads: int) -> np.ndarray:
    """out's first rows x 3 quads texels as (rows, 3, 4 quads) floats: [row][channel][coefficient]."""
    return out.reshape(-1)[:rows * 12 * quads].reshape(rows, 3, 4 * quads)


def draw_nodes(bake, *, order: int | None = None, window_kind: str = glossy.DEFAULT_WINDOW,
               previous: GlossyNodes | None = None) -> GlossyNodes | None:
    """GlossyNodes for a PreviewBake (None when it has no glossy receiver), `order` as in
    draw_inputs. What the GPU pass writes from them is glossy_coefficients()[:, :N*N] (the
    grid's interpolation plus the stiff corrections), each coefficient vector within
    GPU_INTERP_GAMMA x (its cell's magnitude + its correction's norm) of it. `previous` (of the same bake and order):
    its per-bake arrays are reused, so a light edit makes only the per-edit ones."""
    from .grid_layout import METHOD_BLOCKS

    gi = bake.glossy.index
    if len(gi) == 0:
        return None
    N = glossy.draw_order(bake, order)
    G, nn, quads = len(gi), N * N, (N * N + 3) // 4
    same = previous is not None and previous.source is bake.glossy.token and previous.order == N
    shape = glossy.texture_shape(G, N)
    if same:
        normals, index, statics, points = previous.normals, previous.gloss_index, previous.statics, previous.points
    else:
        statics = _texels(G * (glossy.HEADER_TEXELS + quads), "rows' headers")
        normals, index = glossy.per_vertex_draw(bake, N, statics, glossy.HEADER_TEXELS + quads)
        points = _texels(G, "rows' points")
        points.reshape(-1, 4)[:G] = bake.glossy_interp_points()
    version = bake.corrections.glossy_version
    if same and previous.corrections_version == version:
        cells, corrections = previous.cells, previous.corrections   # no stiff correction changed
    else:
        corners, first_fix, first_row, runs = bake.glossy_interp_cells()
        C = len(corners)
        cells = _texels(3 * C, "cells")
        per_cell = cells.reshape(-1)[:12 * C].reshape(C, 12)
        per_cell[:, :8] = corners
        per_cell[:, 8], per_cell[:, 9] = first_fix, first_row
        R = int((runs[:, 1] - runs[:, 0]).sum())
        corrections = _texels(3 * quads * R, "corrections")
        fixes, at = _quad_rows(corrections, R, quads), 0
        for a, b in runs.tolist():   # slices, not a gather: a few runs of consecutive cells
            fixes[at:at + b - a, :, :nn] = np.transpose(bake.corrections.glossy_correction[a:b, :nn], (0, 2, 1))
            at += b - a
    blocks = METHOD_BLOCKS[bake.method]
    src = bake.grid.channel_blocks(blocks)                     # (K, blocks, 3, N*N) float64
    K = src.shape[0]
    nodes = _texels(K * blocks * 3 * quads, "grid nodes")
    _quad_rows(nodes, K * blocks, quads).reshape(K, blocks, 3, 4 * quads)[..., :nn] = src[..., :nn]
    return GlossyNodes(normals, index, statics, shape, points, cells, nodes, corrections,
                       glossy.table_texture(N, window_kind), N, G, blocks, tuple(float(x) for x in bake.grid.spacing),
                       source=bake.glossy.token, corrections_version=version)
