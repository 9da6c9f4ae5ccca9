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

/* One point, for a compile-time `nq` when called from the switch below:
 * then the accumulator is a handful of vector registers, not memory. */
SHG_INLINE int interp_point(const shg_grid_desc *g, const double inv_spacing[3], const double *x,
                            shg_interp_method method, size_t nc, size_t nq, size_t stride, double *acc) {
    grid_cell cell;
    double w[8][8];
    if (grid_locate(g, inv_spacing, x, &cell) != 0) return 0;
    const int nb = grid_weights(g, &cell, method, w);
    for (size_t q = 0; q < nq; q++) acc[q] = 0.0;
    for (int c = 0; c < 8; c++) add_corner(acc, g->nodes + (size_t)cell.slot[c] * stride, w[c], nb, nq);
    (void)nc;
    return 1;
}

SHG_INLINE void emit_point(size_t p, size_t nc, size_t nq, const double *acc, double *coeffs, const double *transfer,
                           const double *albedo, double *radiance) {
    if (coeffs) {
        double *out = coeffs + p * nq; /* public layout [coefficient][rgb] */
        for (size_t i = 0; i < nc; i++) {
            out[3 * i] = acc[i];
            out[3 * i + 1] = acc[nc + i];
            out[3 * i + 2] = acc[2 * nc + i];
        }
        return;
    }
    const double *t = transfer + p * nc;
    for (int ch = 0; ch < 3; ch++) {
        const double *a = acc + (size_t)ch * nc;
        double r = 0.0;
        for (size_t i = 0; i < nc; i++) r += t[i] * a[i];
        radiance[3 * p + ch] = albedo[3 * p + ch] * r;
    }
}

SHG_INLINE size_t interp_loop(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                              shg_interp_method method, size_t nc, double *coeffs, const double *transfer,
                              const double *albedo, double *radiance, double *scratch) {
    const size_t nq = 3 * nc, stride = (size_t)g->blocks * nq;
    const double inv_spacing[3] = {1.0 / g->spacing[0], 1.0 / g->spacing[1], 1.0 / g->spacing[2]};
    size_t bad = SIZE_MAX;
    for (size_t p = first; p < first + count; p++) {
        if (!interp_point(g, inv_spacing, points + 3 * p, method, nc, nq, stride, scratch)) {
            if (bad == SIZE_MAX) bad = p;
            for (size_t q = 0; q < nq; q++) scratch[q] = 0.0;
        }
        emit_point(p, nc, nq, scratch, coeffs, transfer, albedo, radiance);
    }
    return bad;
}

/* Register-resident variant: when each channel is exactly NVC vectors
 * (N*N = NVC * VW) and the 3*NVC accumulators fit in registers, a point is
 * 8 corners x blocks x 3*NVC fused multiply-adds with no memory traffic but
 * the node rows themselves. (N = 4 on AVX-512 and AVX2, N = 2 on AVX2.) */
SHG_INLINE size_t interp_loop_regs(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                   shg_interp_method method, const int NVC, double *coeffs, const double *transfer,
                                   const double *albedo, double *radiance, double *scratch) {
    const size_t nc = (size_t)NVC * VW, nq = 3 * nc, stride = (size_t)g->blocks * nq;
    const double inv_spacing[3] = {1.0 / g->spacing[0], 1.0 / g->spacing[1], 1.0 / g->spacing[2]};
    size_t bad = SIZE_MAX;
    for (size_t p = first; p < first + count; p++) {
        grid_cell cell;
        double w[8][8];
        vd acc[12];
        for (int v = 0; v < 3 * NVC; v++) acc[v] = v_set1(0.0);
        if (grid_locate(g, inv_spacing, points + 3 * p, &cell) != 0) {
            if (bad == SIZE_MAX) bad = p;
        } else {
            const int nb = grid_weights(g, &cell, method, w);
            for (int c = 0; c < 8; c++) {
                const double *node = g->nodes + (size_t)cell.slot[c] * stride;
                for (int b = 0; b < nb; b++) {
                    const vd wb = v_set1(w[c][b]);
                    const double *blk = node + (size_t)b * nq;
                    for (int v = 0; v < 3 * NVC; v++) acc[v] = v_fma(wb, v_loadu(blk + (size_t)v * VW), acc[v]);
                }
            }
        }
        if (coeffs) {
            for (int v = 0; v < 3 * NVC; v++) v_storeu(scratch + (size_t)v * VW, acc[v]);
            emit_point(p, nc, nq, scratch, coeffs, transfer, albedo, radiance);
            continue;
        }
        const double *t = transfer + p * nc;
        for (int ch = 0; ch < 3; ch++) {
            vd sum = v_mul(v_loadu(t), acc[ch * NVC]);
            for (int v = 1; v < NVC; v++) sum = v_fma(v_loadu(t + (size_t)v * VW), acc[ch * NVC + v], sum);
            _Alignas(64) double lanes[VW];
            v_store(lanes, sum);
            double r = 0.0;
            for (int k = 0; k < VW; k++) r += lanes[k];
            radiance[3 * p + ch] = albedo[3 * p + ch] * r;
        }
    }
    return bad;
}

/* Points [first, first+count): coefficients, or fused radiance. `scratch`
 * holds 3*N*N doubles. Returns the index of the first point that is not in
 * a stored cell (its outputs are zero), or SIZE_MAX when all were. The
 * low orders, where per-point overhead dominates, get specialised loops. */
static size_t interp_range(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                           shg_interp_method method, double *coeffs, const double *transfer, const double *albedo,
                           double *radiance, double *scratch) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands;
    if (nc % VW == 0 && nc / VW == 1 && VW > 1)
        return interp_loop_regs(g, points, first, count, method, 1, coeffs, transfer, albedo, radiance, scratch);
    if (nc % VW == 0 && nc / VW == 2)
        return interp_loop_regs(g, points, first, count, method, 2, coeffs, transfer, albedo, radiance, scratch);
    if (nc % VW == 0 && nc / VW == 4)
        return interp_loop_regs(g, points, first, count, method, 4, coeffs, transfer, albedo, radiance, scratch);
    switch (g->n_bands) {
    case 1: return interp_loop(g, points, first, count, method, 1, coeffs, transfer, albedo, radiance, scratch);
    case 2: return interp_loop(g, points, first, count, method, 4, coeffs, transfer, albedo, radiance, scratch);
    case 3: return interp_loop(g, points, first, count, method, 9, coeffs, transfer, albedo, radiance, scratch);
    case 4: return interp_loop(g, points, first, count, method, 16, coeffs, transfer, albedo, radiance, scratch);
    case 5: return interp_loop(g, points, first, count, method, 25, coeffs, transfer, albedo, radiance, scratch);
    default:
        return interp_loop(g, points, first, count, method, (size_t)g->n_bands * (size_t)g->n_bands, coeffs,
                           transfer, albedo, radiance, scratch);
    }
}
