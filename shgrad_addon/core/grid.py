"""SHGrid: SH lighting coefficients and their analytic gradients on a sparse
3D grid, interpolated at receivers (MATH.md 4; Wu et al. 2020).

The grid's nodes are lo + (i, j, k) * spacing. Only the corners of cells that
contain receivers are evaluated and stored ("leave out what the scene does
not need"). Each stored node holds 8 blocks of 3*N*N numbers (channel-major,
padded to a multiple of 8: the layout the native interpolator streams; `values`,
`gradients` and `block()` give the public [coefficient][rgb] views): the value,
d/dx, d/dy, d/dz (analytic, from the kernel), and the cross-derivatives
d2/dxdy, d2/dxdz, d2/dydz, d3/dxdydz (finite differences of the analytic
gradients, for "hermite_fd"). Precision: float64 throughout (the nodes are
few; the interpolation is the per-vertex cost; the kernel needs float64 for
small lights, MATH.md 7.1).

Lighting is linear in the lights, so update() re-evaluates only the lights
that changed (new minus old) and adds the difference; a bound on the
accumulated rounding triggers an exact rebuild before it could reach 1e-11
of the field. The native kernel writes straight into the node blocks
(shg_eval_nodes): an edit adds the changed lights' values in place, with the
maxima the drift bound needs from the same pass, so its cost is the kernel's
alone (no (K, 4, S) temporary, no transposes, no whole-grid numpy passes).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _native
from ._arrays import real_array, xyz_array, xyz_array_unchecked
from .errors import InvalidInputError, InvalidTypeError
from .grid_layout import (BLOCKS, F32_BLOCK_ALIGN, METHODS, FiniteDifferences, NodeChange, block_stride,
                          check_accumulation, colour_factors, corner_offsets, corners_of_cells_holding,
                          diffuse_band_weights, largest_over_corners, transfer_kind)
from .lights import LightSet, Spheres, environment_difference, polygon_difference, sphere_difference
from .sh import INTERRUPTIBLE_PAIRS, MAX_ORDER

# Relative size of the rounding drift that update() tolerates before it
# rebuilds exactly; the promise is 1e-10 against a full rebuild.
DRIFT_LIMIT = 1e-11
_EPS = np.finfo(np.float64).eps


@dataclass(eq=False)
class SHGrid:
    lo: np.ndarray          # (3,) first node
    spacing: np.ndarray     # (3,) node spacing per axis
    shape: tuple            # nodes per axis
    order: int              # SH bands N
    node_slot: np.ndarray   # (nx, ny, nz) int32: row in `nodes`, -1 where not stored
    node_index: np.ndarray  # (K, 3) grid indices of the stored nodes
    node_blocks: np.ndarray  # (K, 8, S): per block 3*N*N values [rgb][coefficient], zero-padded to S; blocks
                             # 4..7 may be stale (cross_terms_stale): `nodes` fills them
    lights: LightSet        # the lights the nodes currently represent
    updates_since_rebuild: int = 0
    drift_bound: float = 0.0
    # Blocks 4..7 (FD cross terms) are derived from the gradients and only
    # "hermite_fd" reads them, so builds and light edits leave them stale
    # (an edit then costs its own evaluation, not an FD pass over every node)
    # and they are filled on first use.
    cross_terms_stale: bool = False
    threads: int | None = None   # native threads (None: all cores)
    isa: str | None = None       # SIMD path of the native calls (None: the default)
    _cache: dict = field(default_factory=dict, repr=False)   # FD stencils (depend only on the stored nodes)

    # ------------------------------------------------------------ build

    @classmethod
    def build(cls, lights: LightSet, lo, hi, shape, order: int, *, receivers=None, threads=None, isa=None,
              job=None) -> "SHGrid":
        """Evaluates `lights` at the grid's nodes.

        lo, hi: the box (3,) the grid spans; shape: nodes per axis (each >= 2);
        receivers: (M, 3) points -- when given, only the corners of cells that
        hold a receiver are evaluated and stored. On Cancelled (through `job`)
        nothing is returned, so whatever grid the caller had stays intact.
        """
        if not isinstance(lights, LightSet):
            raise InvalidTypeError(f"lights must be a LightSet, got {type(lights).__name__}")
        lo = real_array(lo, "lo").reshape(-1)
        hi = real_array(hi, "hi").reshape(-1)
        shp = np.asarray(shape)
        if lo.shape != (3,) or hi.shape != (3,) or shp.shape != (3,):
            raise InvalidInputError("lo, hi and shape must each have 3 entries")
        if shp.dtype.kind not in "iu" or np.any(shp < 2):
            raise InvalidInputError(f"shape must be 3 integers >= 2 (nodes per axis), got {shape}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all() and np.all(hi > lo)):
            raise InvalidInputError(f"the grid box needs finite lo < hi on every axis, got lo={lo}, hi={hi}")
        if not 1 <= int(order) <= MAX_ORDER:
            raise InvalidInputError(f"order must be the number of SH bands, 1..{MAX_ORDER}, got {order}")
        shape = tuple(int(s) for s in shp)
        spacing = (hi - lo) / (np.array(shape) - 1)
        if receivers is None:
            index = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
        else:
            index = corners_of_cells_holding(xyz_array(receivers, "receivers"), lo, spacing, shape)
        slot = np.full(shape, -1, dtype=np.int32)
        slot[tuple(index.T)] = np.arange(index.shape[0], dtype=np.int32)
        grid = cls(lo, spacing, shape, int(order), slot, index,
                   np.zeros((index.shape[0], BLOCKS, block_stride(int(order)))), lights,
                   threads=threads, isa=isa)
        grid._eval_into(grid.node_blocks, lights, job)   # a fresh array: a cancel loses nothing
        grid.cross_terms_stale = True
        return grid

    def part_for(self, lights: LightSet, cells: np.ndarray, job=None, method: str = "hermite_fd") -> "SHGrid":
        """A grid holding only `lights`' contribution, on this grid's nodes around
        `cells` (flat cell indices): the corners of those cells and, for
        "hermite_fd", every stored node within two steps of them, so that the
        finite-difference cross terms at the corners use exactly this grid's
        stencils. Interpolating it with `method` in those cells gives exactly
        `lights`' share of interpolating this grid (interpolation and
        differences are linear in the node data). The part's node data lives in a
        buffer this grid keeps and reuses: it is valid until the next part_for call."""
        last = np.array(self.shape) - 2
        occ = np.stack(np.unravel_index(np.asarray(cells, dtype=np.int64), tuple(last + 1)), 1)
        reach = np.arange(-2, 4) if method == "hermite_fd" else np.arange(0, 2)  # corners are at +0/+1
        steps = np.stack(np.meshgrid(reach, reach, reach, indexing="ij"), -1).reshape(-1, 3)
        idx = (occ[:, None, :] + steps[None, :, :]).reshape(-1, 3)
        idx = idx[np.all((idx >= 0) & (idx < np.array(self.shape)), axis=1)]
        want = np.zeros(self.shape, dtype=bool)
        want[tuple(idx.T)] = True
        want &= self.node_slot >= 0
        index = np.argwhere(want)
        slot = np.full(self.shape, -1, dtype=np.int32)
        slot[tuple(index.T)] = np.arange(index.shape[0], dtype=np.int32)
        # A stiff light's part near it is thousands of nodes of 8 blocks (113 MB at 7 k nodes,
        # N = 9): fresh zeros would cost their page faults at every drag step (0.5 s there,
        # 20 x the kernel's own time), so the pages are kept and only cleared.
        size = index.shape[0] * BLOCKS * block_stride(self.order)
        buf = self._cache.get("part_blocks")
        if buf is None or buf.size < size:
            buf = self._cache["part_blocks"] = np.zeros(size)
        blocks = buf[:size].reshape(index.shape[0], BLOCKS, block_stride(self.order))
        blocks.fill(0.0)
        part = SHGrid(self.lo, self.spacing, self.shape, self.order, slot, index, blocks, lights,
                      threads=self.threads, isa=self.isa)
        part._eval_into(part.node_blocks, lights, job)
        part.cross_terms_stale = True
        return part

    # ---------------------------------------------------------- evaluate

    @property
    def nodes(self) -> np.ndarray:
        """All node blocks (K, 8, S), cross terms included (computed now if stale)."""
        self._ensure_cross_terms()
        return self.node_blocks

    @nodes.setter
    def nodes(self, data: np.ndarray) -> None:
        """Replaces all node data, cross terms included as given."""
        self.node_blocks = data
        self.cross_terms_stale = False

    def _differences(self) -> FiniteDifferences:
        """The finite differences over the stored nodes (kept: the stored nodes never change)."""
        fd = self._cache.get("differences")
        if fd is None:
            fd = self._cache["differences"] = FiniteDifferences(self.node_index, self.node_slot, self.shape,
                                                                 self.spacing)
        return fd

    def _ensure_cross_terms(self) -> None:
        if self.cross_terms_stale:
            self._differences().cross_derivatives(self.node_blocks)
            self.cross_terms_stale = False

    def block(self, b: int) -> np.ndarray:
        """Node block b (0 value, 1-3 d/dx d/dy d/dz, 4-7 cross terms) as (K, N*N, 3) (a view)."""
        nc = self.order ** 2
        data = self.node_blocks if b < 4 else self.nodes
        return data[:, b, :3 * nc].reshape(-1, 3, nc).transpose(0, 2, 1)

    def channel_blocks(self, blocks: int) -> np.ndarray:
        """The first `blocks` node blocks as (K, blocks, 3, N*N) [node, block, rgb, coefficient]
        (a view; cross terms computed now if stale and asked for)."""
        nc = self.order ** 2
        data = self.node_blocks if blocks <= 4 else self.nodes
        return data[:, :blocks, :3 * nc].reshape(-1, blocks, 3, nc)

    @property
    def values(self) -> np.ndarray:
        """Node coefficients (K, N*N, 3) (a view)."""
        return self.block(0)

    @property
    def gradients(self) -> np.ndarray:
        """Node gradients (K, N*N, 3, 3) [node, coefficient, rgb, xyz]."""
        return np.stack([self.block(1 + a) for a in range(3)], axis=-1)

    def node_positions(self) -> np.ndarray:
        """World positions (K, 3) of the stored nodes (made once: the stored nodes never change)."""
        pos = self._cache.get("positions")
        if pos is None:
            pos = self._cache["positions"] = np.ascontiguousarray(self.lo + self.node_index * self.spacing)
            pos.setflags(write=False)
        return pos

    def _eval_into(self, blocks: np.ndarray, lights: LightSet, job=None, accumulate: bool = False,
                   sq_norms: np.ndarray | None = None, factors: "NodeChange | None" = None):
        """Kernel values and gradients of `lights` at the stored nodes, written natively
        into blocks 0..3 of `blocks` (K, B >= 4, S) (stored, or added with accumulate);
        returns (max |old|, max |value|, max |new|) over the block-0 entries. sq_norms
        (K, 4, 3, N): each node's, block's, channel's and band's sum of squares of the values
        is added. factors: `lights` carry colour factors (radiance along channels < r of
        factors.mix (3, r)): `blocks` gets their RGB, factors.nodes the factors themselves."""
        if lights.light_count == 0:
            if not accumulate:
                blocks[:, :4] = 0.0
            if factors is not None:
                factors.nodes[:, :4] = 0.0
            return (0.0, 0.0, 0.0)
        if len(lights) == 0 and len(lights.spheres) == 0:   # an environment alone
            if not accumulate:
                blocks[:, :4] = 0.0
            self._add_environment(blocks, lights.environment)
            return (0.0, 0.0, 0.0)
        args = (lights._handle, self.node_positions(), self.order, blocks)
        kwargs = dict(grads=True, accumulate=accumulate, threads=int(self.threads or 0),
                      isa=self.isa, **({} if sq_norms is None else dict(sq_norms=sq_norms)),
                      **({} if factors is None else dict(factor_nodes=factors.nodes, mix=factors.mix)))
        if blocks.shape[0] * lights.light_count < INTERRUPTIBLE_PAIRS:
            out = _native.call("eval_nodes", *args, job=job, **kwargs)
        else:
            out = _native.call_interruptibly("eval_nodes", *args, job=job if job is not None else _native.new_job(),
                                             **kwargs)
        self._add_environment(blocks, lights.environment)
        return out

    def _add_environment(self, blocks: np.ndarray, environment) -> None:
        """An environment's coefficients (the same at every point, no gradient) into block 0 of
        every node (channel-major, as the kernel writes it); the Hermite interpolant of a
        constant is that constant, so every interpolation carries it exactly."""
        if environment is None:
            return
        nc = self.order ** 2
        env = np.zeros((nc, 3))
        env[:min(nc, len(environment))] = environment[:nc]
        blocks[:, 0, :3 * nc] += env.T.reshape(-1)[None, :]

    def _evaluate(self, lights: LightSet, job=None, cross: bool = True, sq_norms=None, factors=None) -> np.ndarray:
        """Node blocks for `lights`: kernel values and gradients, then (cross=True,
        all 8 blocks) the FD cross terms, else only blocks 0..3 (K, 4, S). sq_norms,
        factors: as _eval_into."""
        K, S = self.node_blocks.shape[0], self.node_blocks.shape[2]
        out = np.zeros((K, BLOCKS if cross else 4, S))
        self._eval_into(out, lights, job, sq_norms=sq_norms, factors=factors)
        if cross:
            self._differences().cross_derivatives(out)
        return out

    # ------------------------------------------------------- interpolate

    def _sample(self, fn, points, method, *outputs, nodes=None, **options):
        """One native interpolation, shgrad_native.<fn> (interp_coeffs, interp_fused, ...: one per
        output kind, each taking its kind's outputs and options), of `nodes` (default: this grid's
        blocks, all 8 in; each method reads the ones it needs) on this thread's Context."""
        if method not in METHODS:
            raise InvalidInputError(f"method must be one of {sorted(METHODS)}, got {method!r}")
        if nodes is None:
            if method == "hermite_fd":
                self._ensure_cross_terms()
            nodes = self.node_blocks
        _native.call(fn, _native.thread_context(self.threads, self.isa), self.lo, self.spacing,
                     self.node_slot, nodes, self.order, points, METHODS[method], *outputs, **options)

    def interpolate(self, points, method: str = "hermite", *, out: np.ndarray | None = None) -> np.ndarray:
        """Coefficients (M, N*N, 3) at points inside stored cells (into `out`, a C-contiguous
        float64 array of that shape, when given)."""
        pts = xyz_array_unchecked(points, "points")
        if out is None:
            out = np.empty((pts.shape[0], self.order ** 2, 3))
        self._sample("interp_coeffs", pts, method, out)
        return out

    def interpolate_f32(self, points, out: np.ndarray, *, offset: int, point_stride: int, chan_stride: int,
                        n_coeffs: int, method: str = "hermite", add_rows=None, addend=None,
                        ranges=None, row_sumsq=None, change: "NodeChange | None" = None,
                        accumulation: str = "float64") -> np.ndarray:
        """interpolate() written as float32 straight into a flat float32 array `out` (e.g. a
        GPU texture's texels, reshaped to 1-D): point p's coefficient i < n_coeffs of channel
        c goes to out[offset + p * point_stride + c * chan_stride + i], nothing else is
        written. Each value is interpolate()'s float64 one rounded to float32; n_coeffs <= N*N
        keeps the first bands. add_rows (R,) int64 ascending point indices with addend
        (M, N*N, 3) float64: those points get (interpolated + addend[p]) in float64, rounded
        once (only their addend rows are read). ranges (R, 2) int64 [start, end), ascending and
        disjoint: only those points are written (and read). row_sumsq (M,) float64: each written
        point's sum of squares of its float32 values is stored there. change (a NodeChange,
        update(keep_change=True)): the change is interpolated instead, mixed into RGB and added
        to the float32 values there ((float)(old + change), no add_rows).

        accumulation="float32" (trilinear and hermite; a change of one colour factor): the sums
        run in float32 over a float32 copy of the node blocks read, twice the SIMD lanes, so
        each value is no longer the float64 one rounded once: each channel's written
        coefficient vector is within F32_ACCUMULATION_GAMMA x float32_magnitude_per_cell() of
        its cell (shgrad.h, shg_grid_desc.nodes_f32). Other cases keep float64. Returns out."""
        if method not in METHODS:
            raise InvalidInputError(f"method must be one of {sorted(METHODS)}, got {method!r}")
        if not (isinstance(out, np.ndarray) and out.dtype == np.float32 and out.ndim == 1
                and out.flags.c_contiguous and out.flags.writeable):
            raise InvalidInputError("out must be a writable C-contiguous 1-D float32 array")
        pts = xyz_array_unchecked(points, "points")
        if method == "hermite_fd":
            self._ensure_cross_terms()
        extra = {} if add_rows is None else dict(add_rows=add_rows, addend=addend)
        if ranges is not None:
            extra["ranges"] = np.ascontiguousarray(ranges, dtype=np.int64).reshape(-1, 2)
        if row_sumsq is not None:
            extra["row_sumsq"] = row_sumsq
        nodes, fn, mix = self.node_blocks, "interp_coeffs_f32", ()
        if change is not None:
            if method not in ("trilinear", "hermite"):
                raise InvalidInputError(f"a change interpolates with 'trilinear' or 'hermite', got {method!r}")
            if add_rows is not None:
                raise InvalidInputError("a change is added to what out holds: not with add_rows")
            nodes, fn, mix = change.nodes, "interp_coeffs_f32_change", (change.mix,)
        check_accumulation(accumulation)
        if accumulation == "float32" and method != "hermite_fd" and (change is None or change.mix.shape[1] == 1):
            extra["nodes_f32"] = self._float32_copy(nodes, (change.mix.shape[1] if change is not None else 3)
                                                    * self.order ** 2)
        self._sample(fn, pts, method, out, int(offset), int(point_stride), int(chan_stride), int(n_coeffs), *mix,
                     nodes=nodes, **extra)
        return out

    def _float32_copy(self, nodes: np.ndarray, values: int) -> np.ndarray:
        """The first `values` of blocks 0..3 of `nodes` (K, B, S) as the float32 copy the native
        float32 accumulation reads: (K, min(B, 4), S32), S32 the first multiple of
        SHGF32_BLOCK_ALIGN (16) >= values. Into a kept buffer (zero padding, pages touched
        once), copied afresh at each call: the nodes change at every light edit."""
        K, B = nodes.shape[0], min(nodes.shape[1], 4)
        shape = (K, B, -(-values // F32_BLOCK_ALIGN) * F32_BLOCK_ALIGN)
        buf = self._cache.get(("nodes_f32", shape))
        if buf is None:
            buf = self._cache[("nodes_f32", shape)] = np.zeros(shape, np.float32)
        np.copyto(buf[:, :, :values], nodes[:, :B, :values], casting="same_kind")
        return buf

    def float32_magnitude_per_cell(self, corner_slots: np.ndarray, method: str,
                                   n_coeffs: int | None = None) -> np.ndarray:
        """(C,): per cell (its corners' rows, cell_corner_slots), the largest over its corners
        and channels of ||value|| + sum over axes of spacing/3 x ||d/d axis|| (trilinear:
        ||value||), 2-norms over the first n_coeffs coefficients (default N*N) of the grid's
        nodes: what F32_ACCUMULATION_GAMMA multiplies into the bound on a float32-accumulated
        row (interpolate_f32(accumulation="float32")). Why: a coefficient summed in float32 is
        within gamma x sum_k |w_k| |x_k| of its float64 value, and by change_bound_per_cell's
        weight argument sum_k |w_k| ||x_k|| is at most this."""
        nc = self.order ** 2
        n = nc if n_coeffs is None else int(n_coeffs)
        K = self.node_blocks.shape[0]
        blocks = 1 if method == "trilinear" else 4
        rows = self.node_blocks[:, :blocks, :3 * nc].reshape(K, blocks, 3, nc)[..., :n]
        norms = np.sqrt(np.einsum("kbci,kbci->kbc", rows, rows))          # (K, blocks, 3)
        node = norms[:, 0] if blocks == 1 else norms[:, 0] + np.einsum("a,kac->kc", self.spacing / 3.0, norms[:, 1:])
        return largest_over_corners(node.max(axis=1), corner_slots)

    def radiance(self, points, transfer, albedo, method: str = "hermite", *, rows=None, add_to=None) -> np.ndarray:
        """Fused PRT shading: RGB radiance (M, 3) = albedo * sum_i transfer_i L_i(x),
        without materialising the (M, N*N, 3) coefficients. transfer (M, N*N),
        e.g. core.transfer.diffuse_transfer_vectors(normals, N); albedo (M, 3).

        rows: (M,) int64, the output row of each point (a permutation), so that
        points can be given in cell order (much faster) and results come back
        in the caller's order; add_to: an (M, 3) float64 array the radiance is
        added into (and returned) instead of a new one. Vertices that share a
        cell and a transfer vector (a flat receiver) share most of the work."""
        pts = xyz_array_unchecked(points, "points")
        M, nc = pts.shape[0], self.order ** 2
        tr = real_array(transfer, "transfer")
        if tr.shape != (M, nc):
            raise InvalidInputError(f"transfer must have shape ({M}, {nc}), got {tr.shape}")
        return self._fused(pts, method, albedo, rows, add_to, transfer=tr)

    def diffuse_radiance(self, points, normals, albedo, method: str = "hermite", *, rows=None,
                         add_to=None, accumulate: bool = True, bands: int | None = None) -> np.ndarray:
        """radiance() for unshadowed diffuse receivers, with each vertex's
        transfer vector made in the kernel from its unit normal (the same
        vectors as diffuse_transfer_vectors, to rounding): no (M, N*N)
        transfer array, and the clamped cosine's zero bands cost nothing.
        accumulate=False overwrites add_to instead of adding to it. bands: the transfer's bands
        (default: the grid's)."""
        pts = xyz_array_unchecked(points, "points")
        nrm = xyz_array_unchecked(normals, "normals")
        if nrm.shape != pts.shape:
            raise InvalidInputError(f"normals must have shape {pts.shape}, got {nrm.shape}")
        weights = diffuse_band_weights(self.order, bands)
        return self._fused(pts, method, albedo, rows, add_to, normals=nrm, band_weights=weights,
                           accumulate=accumulate)

    def shade_ranges(self, points, albedo, rows, out, ranges, method: str = "hermite", *, transfer=None,
                     normals=None, bands: int | None = None) -> np.ndarray:
        """radiance() (transfer (M, Nt*Nt), Nt <= N, or interleaved_transfer's form) or
        diffuse_radiance() (normals (M, 3), `bands` bands) for the points
        in `ranges` only ((R, 2) int64 [start, end), ascending, disjoint): point p's radiance
        is stored to out[rows[p]] (out (M, 3), rows (M,) a permutation), every other row of
        `out` is left as it is and no other point is read: what reshades the cells a light
        edit changed. A range that is a run of whole cells (points in cell order) gets the
        bits the whole-array call gives those points; other ranges agree to rounding."""
        pts = xyz_array_unchecked(points, "points")
        kind = transfer_kind(self.order, transfer, normals, bands)
        if rows is None:
            raise InvalidInputError("rows are required with ranges")
        return self._fused(pts, method, albedo, rows, out, accumulate=False,
                           ranges=np.ascontiguousarray(ranges, dtype=np.int64).reshape(-1, 2), **kind)

    def _fused(self, pts, method, albedo, rows, add_to, accumulate=True, **transfer) -> np.ndarray:
        M = pts.shape[0]
        alb = real_array(albedo, "albedo")
        if alb.shape != (M, 3):
            alb = np.ascontiguousarray(np.broadcast_to(alb, (M, 3)))
        if add_to is not None:
            if not (isinstance(add_to, np.ndarray) and add_to.shape == (M, 3) and add_to.dtype == np.float64
                    and add_to.flags.c_contiguous):
                raise InvalidInputError(f"add_to must be a C-contiguous float64 array of shape ({M}, 3)")
            out = add_to
        else:
            out = np.empty((M, 3))
        row_index = None if rows is None else np.ascontiguousarray(rows, dtype=np.int64)
        if row_index is not None and row_index.shape != (M,):
            raise InvalidInputError(f"rows must have shape ({M},), got {row_index.shape}")
        self._sample("interp_fused", pts, method, alb, out, rows=row_index,
                     accumulate=add_to is not None and accumulate, **transfer)
        return out

    # ------------------------------------------------------------ update

    def shade_change(self, points, albedo, rows, out, ranges, method: str = "hermite", *, transfer=None,
                     normals=None, change: "NodeChange", bands: int | None = None,
                     accumulation: str = "float64") -> np.ndarray:
        """Adds what the last update changed to the radiance of the points in `ranges`:
        shade_ranges() of the change's nodes (update(keep_change=True): last_change), its
        colour factors mixed into RGB and added to out[rows[p]]. A moved light's change is
        one factor, a third of a full shade's work. Not for "hermite_fd" (its cross terms
        are not in the change).

        accumulation="float32" (one colour factor, interleaved transfer rows): the sums run in
        float32 lanes over a float32 copy of the change, twice as many per instruction; each
        added value is then within F32_CHANGE_GAMMA x |albedo mix| x sum_l ||t_l|| B_l of the
        float64 one (B_l: change_bound_per_cell's band bound of the change; shgrad.h)."""
        if method not in ("trilinear", "hermite"):
            raise InvalidInputError(f"shade_change interpolates with 'trilinear' or 'hermite', got {method!r}")
        check_accumulation(accumulation)
        pts = xyz_array_unchecked(points, "points")
        kind = transfer_kind(self.order, transfer, normals, bands)
        interleaved = kind.get("transfer") is not None and kind["transfer"].ndim == 3   # (interleaved_transfer)
        if accumulation == "float32" and change.mix.shape[1] == 1 and interleaved:
            kind["nodes_f32"] = self._float32_copy(change.nodes, self.order ** 2)
        alb = real_array(albedo, "albedo")
        self._sample("interp_fused_change", pts, method, alb, out, np.ascontiguousarray(rows, dtype=np.int64),
                     np.ascontiguousarray(ranges, dtype=np.int64).reshape(-1, 2), change.mix, nodes=change.nodes,
                     **kind)
        return out

    last_change = None   # NodeChange of the latest update(keep_change=True), None when it has none

    def reserve_change(self) -> np.ndarray:
        """The (K, 4, S) buffer update(keep_change=True) keeps a change in, made (and its pages
        touched) once: fresh pages cost ~30 us each here, which a first edit should not pay."""
        buf = self._cache.get("factor_nodes")
        if buf is None:
            buf = self._cache["factor_nodes"] = np.empty((self.node_blocks.shape[0], 4, self.node_blocks.shape[2]))
            buf.fill(0.0)
            self._sq_norms()   # (and the per-node norms' scratch, likewise)
        return buf

    def _sq_norms(self) -> np.ndarray:
        """update's (K, 4, 3, N) scratch for the kernel's per-node change norms (kept)."""
        K, N = self.node_blocks.shape[0], self.order
        sq = self._cache.get("sq_norms")
        if sq is None or sq.shape != (K, 4, 3, N):
            sq = self._cache["sq_norms"] = np.empty((K, 4, 3, N))
            sq.fill(0.0)
        return sq

    def update(self, lights: LightSet, job=None, change: np.ndarray | None = None, keep_change: bool = False) -> int:
        """Makes the grid represent `lights`, evaluating only the polygons and spheres that
        differ from the current set (moved, recoloured, added or deleted ones:
        new minus old). Returns how many lights were evaluated. On Cancelled
        the grid is unchanged.

        change: a (K, 4, 3, N) float64 array into which each stored node's change is
        added as norms: change[k, b, c, l] += || new - old ||_2 over band l's 2l+1
        coefficients of channel c of block b (0 the value, 1..3 d/dx, d/dy, d/dz),
        summed by the kernel in the same pass: what a caller needs to bound how far
        any interpolation moved (change_bound_per_cell).

        keep_change: the changed polygons are evaluated as colour factors (colour_factors)
        and the change of blocks 0..3 is kept in last_change (a buffer the next update
        overwrites), for shading the change alone (shade_change). last_change is None after
        an update without it, one that changed nothing, or one that ended in a rebuild."""
        if not isinstance(lights, LightSet):
            raise InvalidTypeError(f"lights must be a LightSet, got {type(lights).__name__}")
        K, N = self.node_blocks.shape[0], self.order
        if change is not None and not (isinstance(change, np.ndarray) and change.shape == (K, 4, 3, N)
                                       and change.dtype == np.float64):
            raise InvalidInputError(f"change must be a float64 array of shape ({K}, 4, 3, {N})")
        removed, added = polygon_difference(self.lights, lights)
        s_removed, s_added = sphere_difference(self.lights.spheres, lights.spheres)
        env_delta = environment_difference(self.lights.environment, lights.environment, self.order)
        if not removed and not added and not s_removed and not s_added and env_delta is None:
            self.lights = lights
            return 0
        if env_delta is not None:
            # the same change at every node: added to the values; every cell moved by it, so the
            # change bound says so and no colour-factor change is kept (the next shade is full)
            self.node_blocks[:, 0, :3 * N * N] += env_delta.T.reshape(-1)[None, :]
            if change is not None:
                bands = np.sqrt(np.stack([np.square(env_delta[l * l:(l + 1) ** 2]).sum(0) for l in range(N)], 1))
                change[:, 0] += bands[None]
            self.cross_terms_stale = True
            keep_change = False
            if not removed and not added and not s_removed and not s_added:
                self.lights = lights
                self.last_change = None
                return 1
        self.last_change = None
        # new minus old, as one light set (the removed ones' radiance negated)
        (v_old, c_old, r_old, t_old), (v_new, c_new, r_new, t_new) = self.lights.arrays(removed), lights.arrays(added)
        vertices, counts = np.concatenate([v_old, v_new]), np.concatenate([c_old, c_new])
        radiance, two_sided = np.concatenate([-r_old, r_new]), np.concatenate([t_old, t_new])
        old_s, new_s = self.lights.spheres.take(s_removed), lights.spheres.take(s_added)
        s_radiance = np.concatenate([-old_s.radiance, new_s.radiance])
        factors = None
        if keep_change:
            both, mix = colour_factors(np.concatenate([radiance, s_radiance]))
            radiance, s_radiance = both[:len(radiance)], both[len(radiance):]
            factors = NodeChange(self.reserve_change(), mix)
        delta_spheres = (Spheres.of(np.concatenate([old_s.centres, new_s.centres]),
                                    np.concatenate([old_s.radii, new_s.radii]), s_radiance,
                                    np.concatenate([old_s.soft, new_s.soft]),
                                    np.concatenate([old_s.cone_rows(), new_s.cone_rows()])
                                    if old_s.cones is not None or new_s.cones is not None else None)
                         if len(s_radiance) else None)
        delta_lights = LightSet.from_polygons(vertices, counts, radiance, two_sided, delta_spheres)
        nodes = self.node_blocks
        sq = None
        if change is not None:   # kept between edits: first writes to fresh pages cost ~30 us a page here
            sq = self._sq_norms()
            sq.fill(0.0)
        if job is None:
            # in place: old + new, the same bits as adding a separate delta, in the kernel's own pass
            scale, delta_max, new_max = self._eval_into(nodes, delta_lights, accumulate=True, sq_norms=sq,
                                                        factors=factors)
        else:
            # a cancellable edit evaluates aside first, so that a cancel leaves the grid untouched
            delta = self._evaluate(delta_lights, job, cross=False, sq_norms=sq, factors=factors)
            scale = np.abs(nodes[:, 0]).max(initial=0.0)
            delta_max = np.abs(delta[:, 0]).max(initial=0.0)
            nodes[:, :4] += delta
            new_max = np.abs(nodes[:, 0]).max(initial=0.0)
        if change is not None:
            change += np.sqrt(sq)
        self.cross_terms_stale = True
        self.lights = lights
        self.updates_since_rebuild += 1
        # Each update rounds every node once, to about eps of the larger of the
        # old field and the change; the sum bounds the drift from a rebuild.
        self.drift_bound += 4 * _EPS * (max(scale, 1e-300) + delta_max)
        if self.drift_bound > DRIFT_LIMIT * max(new_max, 1e-300):
            self.rebuild(job)   # (the nodes moved by more than the kept change: none is kept)
        else:
            self.last_change = factors
        return len(removed) + len(added) + len(s_removed) + len(s_added) + (env_delta is not None)

    def cell_corner_slots(self, cells: np.ndarray) -> np.ndarray:
        """(C, 8) rows in the node arrays of the 8 corners of each flat cell index (all stored
        for cells that hold receivers)."""
        last = np.array(self.shape) - 2
        idx = np.stack(np.unravel_index(np.asarray(cells, dtype=np.int64), tuple(last + 1)), 1)
        return np.stack([self.node_slot[tuple((idx + o).T)] for o in corner_offsets()], 1).astype(np.int64)

    def change_bound_per_cell(self, change: np.ndarray, corner_slots: np.ndarray, method: str) -> np.ndarray:
        """(C, 3, N): for each cell (its corners' rows, cell_corner_slots), channel and band, a
        bound on || interp(new) - interp(old) ||_2 over the band's coefficients at any point of
        the cell, from node change norms (update's `change`, (K, 4, 3, N)).

        Why it holds: each coefficient's interpolation is a fixed linear combination of the
        corner data, with weights w_c >= 0 summing to 1 on the values (trilinear; for tricubic
        Hermite from values and gradients, variant A, products of h00 = (1-t)^2 (1+2t) and
        h01 = t^2 (3-2t)) and, for Hermite, spacing x h10 = t (1-t)^2 or h11 = -t^2 (1-t)
        times the other axes' value weights on a gradient. Since h10 / h00 = t / (1+2t) and
        |h11| / h01 = (1-t) / (3-2t) are both <= 1/3, a corner's gradient weight along an axis
        is at most spacing/3 times its value weight w_c, so the triangle inequality gives
        max over corners of ( ||dvalue|| + sum over axes of spacing/3 * ||dgradient|| ):
        one per-node quantity, gathered once per corner. Band by band likewise (each band's
        coefficients interpolate with the same weights). "hermite_fd" also reads
        finite-difference cross terms of a wider stencil: no bound here (inf)."""
        if method == "hermite_fd":
            return np.full((corner_slots.shape[0], 3, self.order), np.inf)
        if method == "trilinear":
            node = change[:, 0]
        else:
            node = change[:, 0] + np.einsum("a,kacl->kcl", self.spacing / 3.0, change[:, 1:])   # (K, 3, N)
        return largest_over_corners(node, corner_slots)   # (C, 3, N)

    def rebuild(self, job=None) -> None:
        """Re-evaluates every light exactly (clears the drift of incremental updates)."""
        fresh = np.zeros((self.node_blocks.shape[0], 4, self.node_blocks.shape[2]))
        self._eval_into(fresh, self.lights, job)
        self.node_blocks[:, :4] = fresh  # (the old data survives a cancel)
        self.cross_terms_stale = True
        self.updates_since_rebuild = 0
        self.drift_bound = 0.0

    @property
    def memory_bytes(self) -> int:
        return int(self.node_blocks.nbytes + self.node_slot.nbytes + self.node_index.nbytes)
