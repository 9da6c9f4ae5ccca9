/*
 * interp_impl.h - grid interpolation loops, compiled once per ISA (included
 * by isa_*.c after kernel_impl.h), over contiguous [coefficient][rgb] rows,
 * VW of them at a time with explicit fused multiply-adds (AVX paths) — the
 * cost of a preview frame is these loops. Paths agree to rounding.
 */
#include "grid_locate.h"

/* Per corner, the weights of the node blocks (value, d/dx, d/dy, d/dz,
 * d2/dxdy, d2/dxdz, d2/dydz, d3/dxdydz) for the method, per lane: products
 * of the 1D cubic Hermite basis H_0 = 2t^3 - 3t^2 + 1, H_1 = 3t^2 - 2t^3
 * (values) and G_0 = t^3 - 2t^2 + t, G_1 = t^3 - t^2 (derivatives, times the
 * spacing), MATH.md 4.3; trilinear uses the linear hat functions on values
 * only. The one formula for every path: the point-at-a-time loops call it
 * with t broadcast to all lanes, so both paths give a point the same bits.
 * Returns the number of blocks per corner the method reads. */
SHG_INLINE int corner_weights(const vd t[3], const double spacing[3], shg_interp_method method, vd w[8][8]) {
    vd v[3][2], d[3][2]; /* [axis][corner]: value basis, derivative basis * spacing */
    const vd one = v_set1(1.0), two = v_set1(2.0), three = v_set1(3.0);
    for (int a = 0; a < 3; a++) {
        if (method == SHG_INTERP_TRILINEAR) {
            v[a][0] = v_sub(one, t[a]);
            v[a][1] = t[a];
            d[a][0] = d[a][1] = v_set1(0.0);
        } else {
            const vd t2 = v_mul(t[a], t[a]), t3 = v_mul(t2, t[a]), h = v_set1(spacing[a]);
            v[a][0] = v_add(v_sub(v_mul(two, t3), v_mul(three, t2)), one);
            v[a][1] = v_sub(v_mul(three, t2), v_mul(two, t3));
            d[a][0] = v_mul(h, v_add(v_sub(t3, v_mul(two, t2)), t[a]));
            d[a][1] = v_mul(h, v_sub(t3, t2));
        }
    }
    const int nb = method == SHG_INTERP_TRILINEAR ? 1 : method == SHG_INTERP_HERMITE ? 4 : 8;
    for (int c = 0; c < 8; c++) {
        const int i = c >> 2, j = (c >> 1) & 1, k = c & 1;
        const vd vx = v[0][i], vy = v[1][j], vz = v[2][k];
        w[c][0] = v_mul(v_mul(vx, vy), vz);
        if (nb == 1) continue;
        const vd dx = d[0][i], dy = d[1][j], dz = d[2][k];
        w[c][1] = v_mul(v_mul(dx, vy), vz);
        w[c][2] = v_mul(v_mul(vx, dy), vz);
        w[c][3] = v_mul(v_mul(vx, vy), dz);
        if (nb == 4) continue;
        w[c][4] = v_mul(v_mul(dx, dy), vz);
        w[c][5] = v_mul(v_mul(dx, vy), dz);
        w[c][6] = v_mul(v_mul(vx, dy), dz);
        w[c][7] = v_mul(v_mul(dx, dy), dz);
    }
    return nb;
}

/* acc[q] += sum_b w[b] * block_b[q] for one corner, in blocks of four
 * (value + gradient, then the cross terms), VW lanes of q at a time. */
SHG_INLINE void add_corner(double *SHG_RESTRICT acc, const double *SHG_RESTRICT node, const vd *w, int nb,
                              size_t nq) {
    double ws[8]; /* lane 0: the tails below are scalar */
    for (int b = 0; b < nb; b++) {
        double lanes[VW];
        v_storeu(lanes, w[b]);
        ws[b] = lanes[0];
    }
    if (nb == 1) {
        const vd w0 = w[0];
        size_t q = 0;
        for (; q + VW <= nq; q += VW) v_storeu(acc + q, v_fma(w0, v_loadu(node + q), v_loadu(acc + q)));
        for (; q < nq; q++) acc[q] = s_fma(ws[0], node[q], acc[q]);
        return;
    }
    for (int b = 0; b < nb; b += 4) {
        const double *b0 = node + (size_t)b * nq, *b1 = b0 + nq, *b2 = b0 + 2 * nq, *b3 = b0 + 3 * nq;
        const vd w0 = w[b], w1 = w[b + 1], w2 = w[b + 2], w3 = w[b + 3];
        size_t q = 0;
        for (; q + VW <= nq; q += VW) {
            vd s = v_fma(w0, v_loadu(b0 + q), v_loadu(acc + q));
            s = v_fma(w1, v_loadu(b1 + q), s);
            s = v_fma(w2, v_loadu(b2 + q), s);
            v_storeu(acc + q, v_fma(w3, v_loadu(b3 + q), s));
        }
        for (; q < nq; q++) {
            double t = s_fma(ws[b], b0[q], acc[q]);
            t = s_fma(ws[b + 1], b1[q], t);
            t = s_fma(ws[b + 2], b2[q], t);
            acc[q] = s_fma(ws[b + 3], b3[q], t);
        }
    }
}

/* The outputs of one point from its accumulated [rgb][coefficient] row. */
SHG_INLINE void emit_point(size_t p, size_t nc, const double *acc, double *coeffs, const double *transfer,
                           const double *albedo, const shg_radiance_out *out) {
    if (coeffs) {
        double *out = coeffs + p * 3 * nc; /* public layout [coefficient][rgb] */
        for (size_t i = 0; i < nc; i++) {
            out[3 * i] = acc[i];
            out[3 * i + 1] = acc[nc + i];
            out[3 * i + 2] = acc[2 * nc + i];
        }
        return;
    }
    const double *t = transfer + p * nc;
    double *row = out->radiance + 3 * (out->rows ? (size_t)out->rows[p] : p);
    for (int ch = 0; ch < 3; ch++) {
        const double *a = acc + (size_t)ch * nc;
        double r = 0.0;
        for (size_t i = 0; i < nc; i++) r += t[i] * a[i];
        row[ch] = albedo[3 * p + ch] * r + (out->accumulate ? row[ch] : 0.0);
    }
}

/* The cell and corner weights of point p: the number of node blocks the
 * method reads, or 0 (and `bad` updated) when p is outside the stored cells. */
SHG_INLINE int locate_and_weigh(const shg_grid_desc *g, const double inv_spacing[3], const double *points, size_t p,
                                shg_interp_method method, grid_cell *cell, vd w[8][8], size_t *bad) {
    if (grid_locate(g, inv_spacing, points + 3 * p, cell) != 0) {
        if (*bad == SIZE_MAX) *bad = p;
        return 0;
    }
    const vd t[3] = {v_set1(cell->t[0]), v_set1(cell->t[1]), v_set1(cell->t[2])};
    return corner_weights(t, g->spacing, method, w);
}

/* Any block stride: accumulators in memory (scratch). */
static size_t interp_loop_memory(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                 shg_interp_method method, double *coeffs, const double *transfer,
                                 const double *albedo, const shg_radiance_out *out, double *scratch) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands, bs = g->block_stride;
    const size_t stride = (size_t)g->blocks * bs;
    const double inv_spacing[3] = {1.0 / g->spacing[0], 1.0 / g->spacing[1], 1.0 / g->spacing[2]};
    size_t bad = SIZE_MAX;
    for (size_t p = first; p < first + count; p++) {
        grid_cell cell;
        vd w[8][8];
        for (size_t q = 0; q < bs; q++) scratch[q] = 0.0;
        const int nb = locate_and_weigh(g, inv_spacing, points, p, method, &cell, w, &bad);
        if (nb)
            for (int c = 0; c < 8; c++) add_corner(scratch, g->nodes + (size_t)cell.slot[c] * stride, w[c], nb, bs);
        emit_point(p, nc, scratch, coeffs, transfer, albedo, out);
    }
    return bad;
}

/* Block stride = NV vectors (NV <= 12, a compile-time constant through the
 * switch below): a point is 8 corners x blocks x NV fused multiply-adds on
 * register-resident accumulators, reading only the node rows. */
SHG_INLINE size_t interp_loop_regs(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                   shg_interp_method method, const int NV, double *coeffs, const double *transfer,
                                   const double *albedo, const shg_radiance_out *out, double *scratch) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands, bs = (size_t)NV * VW;
    const size_t stride = (size_t)g->blocks * bs;
    const double inv_spacing[3] = {1.0 / g->spacing[0], 1.0 / g->spacing[1], 1.0 / g->spacing[2]};
    size_t bad = SIZE_MAX;
    for (size_t p = first; p < first + count; p++) {
        grid_cell cell;
        vd w[8][8];
        vd acc[12];
        for (int v = 0; v < NV; v++) acc[v] = v_set1(0.0);
        const int nb = locate_and_weigh(g, inv_spacing, points, p, method, &cell, w, &bad);
        if (nb) {
            for (int c = 0; c < 8; c++) {
                const double *node = g->nodes + (size_t)cell.slot[c] * stride;
                for (int b = 0; b < nb; b++) {
                    const vd wb = w[c][b];
                    const double *blk = node + (size_t)b * bs;
                    for (int v = 0; v < NV; v++) acc[v] = v_fma(wb, v_loadu(blk + (size_t)v * VW), acc[v]);
                }
            }
        }
        for (int v = 0; v < NV; v++) v_storeu(scratch + (size_t)v * VW, acc[v]);
        emit_point(p, nc, scratch, coeffs, transfer, albedo, out);
    }
    return bad;
}

/* Points one at a time (any order, any stride): coefficients or fused radiance. */
static size_t interp_points(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                            shg_interp_method method, double *coeffs, const double *transfer, const double *albedo,
                            const shg_radiance_out *out, double *scratch) {
    const size_t bs = g->block_stride;
    if (bs % VW == 0) {
        switch (bs / VW) {
#define SHG_REGS_CASE(nv) \
    case nv: return interp_loop_regs(g, points, first, count, method, nv, coeffs, transfer, albedo, out, scratch);
            SHG_REGS_CASE(1) SHG_REGS_CASE(2) SHG_REGS_CASE(3) SHG_REGS_CASE(4) SHG_REGS_CASE(5) SHG_REGS_CASE(6)
            SHG_REGS_CASE(7) SHG_REGS_CASE(8) SHG_REGS_CASE(9) SHG_REGS_CASE(10) SHG_REGS_CASE(11) SHG_REGS_CASE(12)
#undef SHG_REGS_CASE
        default: break;
        }
    }
    return interp_loop_memory(g, points, first, count, method, coeffs, transfer, albedo, out, scratch);
}

#if VW > 1
/*
 * Fused radiance, VW points per vector lane set. A bake shades receivers in
 * cell order, so VW consecutive points nearly always share one cell; then
 * their corner data is common (broadcast from memory) and only the weights,
 * transfer and results differ per lane. Everything runs vertically: the
 * weights are not broadcast one by one, the PRT contraction needs no
 * horizontal sums, and the padding of the node rows is skipped. Per lane the
 * operations are exactly those of interp_points (the same multiply-adds in
 * the same order, the same unfused contraction), so a point's result never
 * depends on which path or which neighbours it had.
 */
#if VW >= 8
#define SHG_LANE_ROWS 24 /* accumulators of one chunk: 24 of the 32 zmm registers */
#else
#define SHG_LANE_ROWS 12 /* 12 of the 16 ymm registers */
#endif

/* Rows [j0, j0 + QC) of the interpolated [rgb][coefficient] vector for the
 * VW lanes, contracted at once into rad[channel]; (ch, i) is row j0's place. */
SHG_INLINE void lane_rows(const double *const corner[8], int nb, size_t bs, const vd w[8][8], size_t j0,
                          const int QC, const double *tt, size_t nc, size_t n3, size_t *ch, size_t *i, vd rad[3]) {
    vd acc[SHG_LANE_ROWS];
    SHG_UNROLL_FULL
    for (int j = 0; j < QC; j++) acc[j] = v_set1(0.0);
    for (int c = 0; c < 8; c++) {
        for (int b = 0; b < nb; b++) {
            const vd wcb = w[c][b];
            const double *row = corner[c] + (size_t)b * bs + j0;
            SHG_UNROLL_FULL
            for (int j = 0; j < QC; j++) acc[j] = v_fma(wcb, v_set1(row[j]), acc[j]);
        }
    }
    SHG_UNROLL_FULL
    for (int j = 0; j < QC; j++) {
        if (j0 + (size_t)j >= n3) break; /* padding rows */
        rad[*ch] = v_add(rad[*ch], v_mul(v_loadu(tt + *i * VW), acc[j]));
        if (++*i == nc) *i = 0, ++*ch;
    }
}

static size_t interp_fused_lanes(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                 shg_interp_method method, const double *transfer, const double *albedo,
                                 const shg_radiance_out *out, double *scratch) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands, n3 = 3 * nc, bs = g->block_stride;
    const size_t rows4 = (n3 + 3) & ~(size_t)3, stride = (size_t)g->blocks * bs;
    if (rows4 > bs) return interp_points(g, points, first, count, method, NULL, transfer, albedo, out, scratch);
    const double inv_spacing[3] = {1.0 / g->spacing[0], 1.0 / g->spacing[1], 1.0 / g->spacing[2]};
    double *tt = scratch + ((bs + 7) & ~(size_t)7), *radbuf = tt + nc * VW;
    size_t bad = SIZE_MAX, p = first;
    const size_t end = first + count;
    for (; p + VW <= end; p += VW) {
        /* Where the VW points fall, as grid_locate does it, lane-wise. */
        const double *x = points + 3 * p;
        vd t[3];
        int64_t idx[3];
        int shared = 1;
        for (int a = 0; a < 3 && shared; a++) {
            double xa[VW], fl_lanes[VW];
            for (int l = 0; l < VW; l++) xa[l] = x[3 * l + a];
            const vd f = v_mul(v_sub(v_loadu(xa), v_set1(g->lo[a])), v_set1(inv_spacing[a]));
            const double last = (double)(g->shape[a] - 2);
            /* outside the box or NaN (ordered compares fail): the point path names it */
            const vmask inside = m_and(v_le(v_set1(-SHG_GRID_SLACK), f), v_le(f, v_set1(last + 1 + SHG_GRID_SLACK)));
            const vd fl = v_min(v_max(v_floor(f), v_set1(0.0)), v_set1(last));
            v_storeu(fl_lanes, fl);
            shared = m_all(inside) && !m_any(v_ne(fl, v_set1(fl_lanes[0])));
            idx[a] = (int64_t)fl_lanes[0];
            t[a] = v_sub(f, fl);
        }
        grid_cell cell0;
        if (shared) shared = grid_slots(g, idx, &cell0) == 0;
        if (!shared) { /* a cell border, or a point outside the stored cells: one point at a time */
            const size_t b = interp_points(g, points, p, VW, method, NULL, transfer, albedo, out, scratch);
            if (b < bad) bad = b;
            continue;
        }
        vd w[8][8];
        const int nb = corner_weights(t, g->spacing, method, w);
        for (int l = 0; l < VW; l++) {
            const double *tl = transfer + (p + (size_t)l) * nc;
            for (size_t i = 0; i < nc; i++) tt[i * VW + l] = tl[i];
        }
        const double *corner[8];
        for (int c = 0; c < 8; c++) corner[c] = g->nodes + (size_t)cell0.slot[c] * stride;
        vd rad[3] = {v_set1(0.0), v_set1(0.0), v_set1(0.0)};
        size_t ch = 0, i = 0;
        for (size_t j0 = 0; j0 < rows4; j0 += SHG_LANE_ROWS) {
            const size_t qc = rows4 - j0 < SHG_LANE_ROWS ? rows4 - j0 : SHG_LANE_ROWS;
            switch (qc) {
#define SHG_LANE_CASE(q) \
    case q: lane_rows(corner, nb, bs, w, j0, q, tt, nc, n3, &ch, &i, rad); break;
                SHG_LANE_CASE(4) SHG_LANE_CASE(8) SHG_LANE_CASE(12)
#if SHG_LANE_ROWS > 12
                SHG_LANE_CASE(16) SHG_LANE_CASE(20) SHG_LANE_CASE(24)
#endif
#undef SHG_LANE_CASE
            default: break; /* qc is a multiple of 4 up to SHG_LANE_ROWS */
            }
        }
        for (int c = 0; c < 3; c++) v_storeu(radbuf + (size_t)c * VW, rad[c]);
        for (int l = 0; l < VW; l++) {
            const size_t q = p + (size_t)l;
            double *row = out->radiance + 3 * (out->rows ? (size_t)out->rows[q] : q);
            for (int c = 0; c < 3; c++)
                row[c] = albedo[3 * q + c] * radbuf[(size_t)c * VW + l] + (out->accumulate ? row[c] : 0.0);
        }
    }
    if (p < end) {
        const size_t b = interp_points(g, points, p, end - p, method, NULL, transfer, albedo, out, scratch);
        if (b < bad) bad = b;
    }
    return bad;
}
#endif

/* Points [first, first+count): coefficients, or fused radiance. `scratch`
 * is sized by shg_interp (shgrad.c). Returns the index of the first
 * point that is not in a stored cell (its outputs are zero), or SIZE_MAX. */
static size_t interp_range(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                           shg_interp_method method, double *coeffs, const double *transfer, const double *albedo,
                           const shg_radiance_out *out, double *scratch) {
#if VW > 1
    if (!coeffs) return interp_fused_lanes(g, points, first, count, method, transfer, albedo, out, scratch);
#endif
    return interp_points(g, points, first, count, method, coeffs, transfer, albedo, out, scratch);
}
