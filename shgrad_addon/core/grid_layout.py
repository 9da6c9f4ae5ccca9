"""The sparse SH grid's layout, independent of any light: node blocks, cells and their
corners, the interleaved transfer rows the shading's lanes read, and the finite differences
that make the cross-derivative blocks ("hermite_fd") from the analytic gradients.

Every stored node holds BLOCKS blocks of block_stride(N) doubles (3*N*N values channel-major,
[rgb][coefficient], zero-padded): the value, d/dx, d/dy, d/dz, then d2/dxdy, d2/dxdz, d2/dydz,
d3/dxdydz. Cells are found with exactly the native interpolator's arithmetic.
"""
from __future__ import annotations

import numpy as np

from dataclasses import dataclass

from ._arrays import real_array, xyz_array_unchecked
from .errors import InvalidInputError
from .transfer import clamped_cosine_bands

METHODS = {"trilinear": 0, "hermite": 1, "hermite_fd": 2}
METHOD_BLOCKS = {"trilinear": 1, "hermite": 4, "hermite_fd": 8}   # node blocks each method reads
TRANSFER_LANES = 8   # SHG_TRANSFER_LANES: points per block of interleaved transfer rows
# float32 accumulation (interpolate_f32(accumulation="float32"), shgrad.h): the node copy's block
# stride unit, and the error bound per written coefficient vector relative to its cell's corner
# magnitude (40 roundings of 2^-24: gamma_40 = 40u / (1 - 40u), rounded up)
F32_BLOCK_ALIGN = 16
F32_ACCUMULATION_GAMMA = 2.3841915e-06
F32_CHANGE_GAMMA = 1.7644e-05   # SHG_F32_CHANGE_GAMMA: a float32 change added to fused radiance


def interleaved_transfer(rows: np.ndarray) -> np.ndarray:
    """Transfer rows (M, N*N) interleaved as the shading's SIMD lanes read them: (ceil(M/8),
    N*N, 8), point p's coefficient i at [p // 8, i, p % 8] (the padding lanes zero). The
    range shadings (shade_ranges, shade_change) take either form; this one reads as it lies."""
    rows = real_array(rows, "transfer")
    M, nc = rows.shape
    out = np.zeros((-(-M // TRANSFER_LANES), nc, TRANSFER_LANES))
    full = M // TRANSFER_LANES
    out[:full] = rows[:full * TRANSFER_LANES].reshape(full, TRANSFER_LANES, nc).transpose(0, 2, 1)
    if M > full * TRANSFER_LANES:
        out[full, :, :M - full * TRANSFER_LANES] = rows[full * TRANSFER_LANES:].T
    return out


def diffuse_band_weights(order: int, bands: int | None = None) -> np.ndarray:
    """The clamped cosine's band factors / pi for a grid of `order` bands, zero from `bands`
    on (diffuse shading at its own order on a grid glossy receivers need at more)."""
    w = clamped_cosine_bands(order) / np.pi
    if bands is not None:
        w[int(bands):] = 0.0
    return w


BLOCKS = 8  # value, dx, dy, dz, dxdy, dxdz, dydz, dxdydz


def block_stride(order: int) -> int:
    """Doubles per node block: 3*N*N rounded up to 8, one AVX-512 vector (and two AVX2 ones)."""
    return -(-3 * order * order // 8) * 8

def cell_of_points(points, lo, spacing, shape) -> np.ndarray:
    """Cell indices (M, 3) of points, computed with exactly the native
    interpolator's arithmetic ((x - lo) * (1/spacing), floor, clamp), so that
    Python and C always agree on which cell a point on a boundary belongs to."""
    f = (np.asarray(points, dtype=np.float64) - lo) * (1.0 / np.asarray(spacing, dtype=np.float64))
    return np.clip(np.floor(f), 0, np.array(shape) - 2).astype(np.int64)


def flat_cell_index(cells: np.ndarray, shape) -> np.ndarray:
    """Row-major flat index of cells (M, 3) in a grid of `shape` nodes."""
    last = np.array(shape) - 2
    return (cells[:, 0] * (last[1] + 1) + cells[:, 1]) * (last[2] + 1) + cells[:, 2]


def corner_offsets() -> np.ndarray:
    return np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=np.int64)


def corners_of_cells_holding(points, lo, spacing, shape) -> np.ndarray:
    """(K, 3) grid indices of every corner of the cells holding `points` (each inside the box,
    to 1e-9 of a cell; else InvalidInputError naming the first that is not)."""
    f = (points - lo) * (1.0 / spacing)
    last = np.array(shape) - 2
    outside = ((f < -1e-9) | (f > last + 1 + 1e-9)).any(1)
    if outside.any():
        bad = int(np.flatnonzero(outside)[0])
        raise InvalidInputError(f"receivers[{bad}] = {points[bad].tolist()} lies outside the grid box")
    cells = cell_of_points(points, lo, spacing, shape)
    # Occupancy arrays rather than unique() over rows: O(points + cells).
    occupied = np.zeros(tuple(last + 1), dtype=bool)
    occupied[tuple(cells.T)] = True
    corner = np.zeros(shape, dtype=bool)
    for a, b, c in corner_offsets():
        corner[a:a + last[0] + 1, b:b + last[1] + 1, c:c + last[2] + 1] |= occupied
    return np.argwhere(corner)


def largest_over_corners(node: np.ndarray, corner_slots: np.ndarray) -> np.ndarray:
    """(C, ...): per cell, the largest of a per-node quantity node (K, ...) over the cell's
    corners (corner_slots (C, 8)), corner by corner (no (C, 8, ...) temporary)."""
    at = node[corner_slots[:, 0]]
    for k in range(1, corner_slots.shape[1]):
        np.maximum(at, node[corner_slots[:, k]], out=at)
    return at


class FiniteDifferences:
    """d/d(axis) of node data over the stored nodes of a grid (node_index (K, 3), node_slot,
    shape, spacing), with the stencils cached: they depend only on which nodes are stored."""

    def __init__(self, node_index: np.ndarray, node_slot: np.ndarray, shape, spacing):
        self.node_index, self.node_slot, self.shape, self.spacing = node_index, node_slot, shape, spacing
        self._stencils: dict = {}

    def axis_derivative(self, F: np.ndarray, axis: int) -> np.ndarray:
        """d/d(axis) of node data F (K, ...) by finite differences over the stored nodes.

        Central differences where both neighbours are stored; at the border
        of the stored (sparse) region second-order one-sided differences
        (-3 F0 + 4 F1 - F2) / 2h when two neighbours on one side are stored,
        first-order ones when only one is. Every stored node is a corner of a
        stored cell, so it always has at least one neighbour along each axis.
        """
        h = self.spacing[axis]
        st = self._stencil(axis)
        D = np.zeros_like(F)
        c, f2, b2, f1, b1 = st["central"], st["fwd2"], st["bwd2"], st["fwd1"], st["bwd1"]
        D[c] = (F[st["p1"][c]] - F[st["m1"][c]]) / (2 * h)
        D[f2] = (-3 * F[f2] + 4 * F[st["p1"][f2]] - F[st["p2"][f2]]) / (2 * h)
        D[b2] = (3 * F[b2] - 4 * F[st["m1"][b2]] + F[st["m2"][b2]]) / (2 * h)
        D[f1] = (F[st["p1"][f1]] - F[f1]) / h
        D[b1] = (F[b1] - F[st["m1"][b1]]) / h
        return D

    def _stencil(self, axis: int) -> dict:
        """Neighbour rows and the stencil chosen at each stored node along `axis`
        (cached: it depends only on which nodes are stored)."""
        cache = self._stencils
        if axis in cache:
            return cache[axis]
        step = np.zeros(3, dtype=np.int64)
        step[axis] = 1

        def neighbour(k):
            idx = self.node_index + k * step
            inside = np.all((idx >= 0) & (idx < np.array(self.shape)), axis=1)
            s = np.full(idx.shape[0], -1, dtype=np.int64)
            s[inside] = self.node_slot[tuple(idx[inside].T)]
            return s

        p1, m1, p2, m2 = neighbour(1), neighbour(-1), neighbour(2), neighbour(-2)
        central = (p1 >= 0) & (m1 >= 0)
        fwd2 = ~central & (p1 >= 0) & (p2 >= 0)
        bwd2 = ~central & ~fwd2 & (m1 >= 0) & (m2 >= 0)
        fwd1 = ~central & ~fwd2 & ~bwd2 & (p1 >= 0)
        bwd1 = ~central & ~fwd2 & ~bwd2 & ~fwd1 & (m1 >= 0)
        cache[axis] = dict(p1=p1, m1=m1, p2=p2, m2=m2, central=np.flatnonzero(central), fwd2=np.flatnonzero(fwd2),
                           bwd2=np.flatnonzero(bwd2), fwd1=np.flatnonzero(fwd1), bwd1=np.flatnonzero(bwd1))
        return cache[axis]

    def cross_derivatives(self, blocks: np.ndarray) -> None:
        """Fills blocks 4..7 from the analytic gradients in blocks 1..3 (MATH.md 4.3, variant B)."""
        fx, fy, fz = blocks[:, 1], blocks[:, 2], blocks[:, 3]
        d = self.axis_derivative
        dy_fx, dx_fy = d(fx, 1), d(fy, 0)
        dz_fx, dx_fz = d(fx, 2), d(fz, 0)
        dz_fy, dy_fz = d(fy, 2), d(fz, 1)
        blocks[:, 4] = 0.5 * (dy_fx + dx_fy)
        blocks[:, 5] = 0.5 * (dz_fx + dx_fz)
        blocks[:, 6] = 0.5 * (dz_fy + dy_fz)
        blocks[:, 7] = (d(dy_fx, 2) + d(dx_fy, 2) + d(dx_fz, 1)) / 3.0


# ------------------------------------------------------------ the arguments of a shading

def check_accumulation(accumulation: str) -> None:
    if accumulation not in ("float64", "float32"):
        raise InvalidInputError(f"accumulation must be 'float64' or 'float32', got {accumulation!r}")


def transfer_kind(order: int, transfer, normals, bands: int | None = None) -> dict:
    """The interp keywords of a range shading's transfer: rows (M, Nt*Nt), Nt <= N, interleaved
    rows (interleaved_transfer), or unit normals (the unshadowed diffuse transfer made
    natively, of `bands` bands)."""
    if (transfer is None) == (normals is None):
        raise InvalidInputError("give transfer or normals")
    if normals is not None:
        return dict(normals=xyz_array_unchecked(normals, "normals"), band_weights=diffuse_band_weights(order, bands))
    return dict(transfer=real_array(transfer, "transfer"))   # (the native call tells the forms by ndim)


@dataclass(frozen=True)
class NodeChange:
    """What one grid update changed, as colour factors: nodes (K, 4, S) hold, in the node
    layout, r channels of change (values and gradients); RGB channel c of the change is
    sum_j mix[c, j] x channel j. mix (3, r), 1 <= r <= 3."""
    nodes: np.ndarray
    mix: np.ndarray


def colour_factors(radiance: np.ndarray):
    """(radiance', mix): the polygons' radiance (P, 3) as colour factors. Polygons whose
    colours agree up to sign (exactly: a moved light's old copy, negated, and its new one)
    share a factor, so radiance'[p] = +-(unit vector of its factor j < r), mix[:, j] = that
    factor's colour, and mix @ radiance'[p, :r] = radiance[p] bit for bit. More than 3 colours:
    the channels themselves (radiance' = radiance, mix = identity)."""
    rad = np.asarray(radiance, dtype=np.float64).reshape(-1, 3)
    nz = rad != 0
    lead = np.where(nz.any(axis=1), nz.argmax(axis=1), 0)
    sign = np.where(rad[np.arange(len(rad)), lead] < 0, -1.0, 1.0)
    canon = rad * sign[:, None]
    live = nz.any(axis=1)
    colours, which = np.unique(canon[live], axis=0, return_inverse=True)
    if len(colours) > 3:
        return rad.copy(), np.eye(3)
    out = np.zeros_like(rad)
    out[np.flatnonzero(live), np.asarray(which).reshape(-1)] = sign[live]
    mix = np.ascontiguousarray(colours.T) if len(colours) else np.zeros((3, 1))
    return out, mix
