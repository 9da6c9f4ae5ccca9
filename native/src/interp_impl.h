/*
 * interp_impl.h - grid interpolation loops, compiled once per ISA (included
 * by isa_*.c after kernel_impl.h), over contiguous [coefficient][rgb] rows,
 * VW of them at a time with explicit fused multiply-adds (AVX paths) — the
 * cost of a preview frame is these loops. Paths agree to rounding.
 */
#include "grid_locate.h"

/* acc[q] += sum_b w[b] * block_b[q] for one corner, in blocks of four
 * (value + gradient, then the cross terms), VW lanes of q at a time. */
SHG_INLINE void add_corner(double *SHG_RESTRICT acc, const double *SHG_RESTRICT node, const double *w, int nb,
                              size_t nq) {
    if (nb == 1) {
        const vd w0 = v_set1(w[0]);
        size_t q = 0;
        for (; q + VW <= nq; q += VW) v_storeu(acc + q, v_fma(w0, v_loadu(node + q), v_loadu(acc + q)));
        for (; q < nq; q++) acc[q] += w[0] * node[q];
        return;
    }
    for (int b = 0; b < nb; b += 4) {
        const double *b0 = node + (size_t)b * nq, *b1 = b0 + nq, *b2 = b0 + 2 * nq, *b3 = b0 + 3 * nq;
        const vd w0 = v_set1(w[b]), w1 = v_set1(w[b + 1]), w2 = v_set1(w[b + 2]), w3 = v_set1(w[b + 3]);
        size_t q = 0;
        for (; q + VW <= nq; q += VW) {
            vd s = v_fma(w0, v_loadu(b0 + q), v_loadu(acc + q));
            s = v_fma(w1, v_loadu(b1 + q), s);
            s = v_fma(w2, v_loadu(b2 + q), s);
            v_storeu(acc + q, v_fma(w3, v_loadu(b3 + q), s));
        }
        for (; q < nq; q++) acc[q] += w[b] * b0[q] + w[b + 1] * b1[q] + w[b + 2] * b2[q] + w[b + 3] * b3[q];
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
                                shg_interp_method method, grid_cell *cell, double w[8][8], size_t *bad) {
    if (grid_locate(g, inv_spacing, points + 3 * p, cell) != 0) {
        if (*bad == SIZE_MAX) *bad = p;
        return 0;
    }
    return grid_weights(g, cell, method, w);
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
        double w[8][8];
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
        double w[8][8];
        vd acc[12];
        for (int v = 0; v < NV; v++) acc[v] = v_set1(0.0);
        const int nb = locate_and_weigh(g, inv_spacing, points, p, method, &cell, w, &bad);
        if (nb) {
            for (int c = 0; c < 8; c++) {
                const double *node = g->nodes + (size_t)cell.slot[c] * stride;
                for (int b = 0; b < nb; b++) {
                    const vd wb = v_set1(w[c][b]);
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

/* Points [first, first+count): coefficients, or fused radiance. `scratch`
 * holds block_stride doubles. Returns the index of the first point that is
 * not in a stored cell (its outputs are zero), or SIZE_MAX when all were. */
static size_t interp_range(const shg_grid_desc *g, const double *points, size_t first, size_t count,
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
