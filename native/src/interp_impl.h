/*
 * interp_impl.h - grid interpolation loops, compiled once per ISA (included
 * by isa_*.c after kernel_impl.h). Plain C over contiguous [coefficient][rgb]
 * rows: the compiler vectorises the inner loops with the file's ISA flags,
 * and since -ffp-contract=off keeps every product and sum separate and in
 * the same order, every ISA gives the same bits.
 */
#include "grid_locate.h"

/* acc[q] += sum_b w[b] * block_b[q] for one corner. */
static inline void add_corner(double *SHG_RESTRICT acc, const double *SHG_RESTRICT node, const double *w, int nb,
                              size_t nq) {
    if (nb == 1) {
        const double w0 = w[0];
        for (size_t q = 0; q < nq; q++) acc[q] += w0 * node[q];
    } else if (nb == 4) {
        const double w0 = w[0], w1 = w[1], w2 = w[2], w3 = w[3];
        const double *b1 = node + nq, *b2 = node + 2 * nq, *b3 = node + 3 * nq;
        for (size_t q = 0; q < nq; q++) acc[q] += ((w0 * node[q] + w1 * b1[q]) + (w2 * b2[q] + w3 * b3[q]));
    } else {
        for (int b = 0; b < nb; b += 4) {
            const double *b0 = node + (size_t)b * nq;
            const double w0 = w[b], w1 = w[b + 1], w2 = w[b + 2], w3 = w[b + 3];
            const double *b1 = b0 + nq, *b2 = b0 + 2 * nq, *b3 = b0 + 3 * nq;
            for (size_t q = 0; q < nq; q++) acc[q] += ((w0 * b0[q] + w1 * b1[q]) + (w2 * b2[q] + w3 * b3[q]));
        }
    }
}

/* Points [first, first+count): coefficients, or fused radiance. `scratch`
 * holds N*N*3 doubles. Points were validated before (grid_locate == 0). */
static void interp_range(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                         shg_interp_method method, double *coeffs, const double *transfer, const double *albedo,
                         double *radiance, double *scratch) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands, nq = 3 * nc;
    const size_t stride = (size_t)g->blocks * nq;
    for (size_t p = first; p < first + count; p++) {
        grid_cell cell;
        double w[8][8];
        grid_locate(g, points + 3 * p, &cell);
        const int nb = grid_weights(g, &cell, method, w);
        double *acc = coeffs ? coeffs + p * nq : scratch;
        for (size_t q = 0; q < nq; q++) acc[q] = 0.0;
        for (int c = 0; c < 8; c++) add_corner(acc, g->nodes + (size_t)cell.slot[c] * stride, w[c], nb, nq);
        if (!coeffs) {
            const double *t = transfer + p * nc;
            double r = 0.0, gg = 0.0, bb = 0.0;
            for (size_t i = 0; i < nc; i++) {
                r += t[i] * acc[3 * i];
                gg += t[i] * acc[3 * i + 1];
                bb += t[i] * acc[3 * i + 2];
            }
            radiance[3 * p] = albedo[3 * p] * r;
            radiance[3 * p + 1] = albedo[3 * p + 1] * gg;
            radiance[3 * p + 2] = albedo[3 * p + 2] * bb;
        }
    }
}
