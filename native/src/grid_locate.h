/*
 * grid_locate.h - where a point falls in a shg_grid_desc and with which
 * corner weights: shared by validation (shgrad.c) and every ISA's
 * interpolation loop (interp_impl.h), so both agree on cells exactly.
 */
#ifndef SHG_GRID_LOCATE_H
#define SHG_GRID_LOCATE_H

#include "shgrad.h"

#include <math.h>

/* A point may lie this far (in cells) outside the box: rounding of bounds. */
#define SHG_GRID_SLACK 1e-9

typedef struct grid_cell {
    int32_t slot[8];   /* corner (a,b,c) at index a*4 + b*2 + c */
    double t[3];       /* local coordinates in [0,1] (up to the slack) */
} grid_cell;

/* inv_spacing = 1/spacing per axis, computed once by the caller (no division
 * per point); validation and interpolation use the same numbers, so they
 * agree on every cell. 0 when the point is in the box and all 8 corners are stored; 1 outside
 * the box; 2 in a cell with a missing corner. */
static inline int grid_locate(const shg_grid_desc *g, const double inv_spacing[3], const double *x,
                              grid_cell *cell) {
    int32_t idx[3];
    for (int a = 0; a < 3; a++) {
        const double f = (x[a] - g->lo[a]) * inv_spacing[a]; /* NaN/Inf end up outside */
        const int32_t last = g->shape[a] - 2;
        if (!(f >= -SHG_GRID_SLACK && f <= last + 1 + SHG_GRID_SLACK)) return 1;
        double fl = floor(f);
        if (fl < 0) fl = 0;
        if (fl > last) fl = last;
        idx[a] = (int32_t)fl;
        cell->t[a] = f - fl;
    }
    for (int c = 0; c < 8; c++) {
        const int64_t i = idx[0] + (c >> 2), j = idx[1] + ((c >> 1) & 1), k = idx[2] + (c & 1);
        const int32_t s = g->node_slot[(i * g->shape[1] + j) * g->shape[2] + k];
        if (s < 0 || (size_t)s >= g->n_nodes) return 2;
        cell->slot[c] = s;
    }
    return 0;
}

/* Per corner, the weights of the node blocks (value, d/dx, d/dy, d/dz,
 * d2/dxdy, d2/dxdz, d2/dydz, d3/dxdydz) for the method: the products of the
 * 1D cubic Hermite basis H_0 = 2t^3 - 3t^2 + 1, H_1 = 3t^2 - 2t^3 (values)
 * and G_0 = t^3 - 2t^2 + t, G_1 = t^3 - t^2 (derivatives, times the spacing),
 * MATH.md 4.3; trilinear uses the linear hat functions on values only. */
static inline int grid_weights(const shg_grid_desc *g, const grid_cell *cell, shg_interp_method method,
                               double w[8][8]) {
    double phi[3][2][2]; /* [axis][corner 0/1][value, derivative] */
    for (int a = 0; a < 3; a++) {
        const double t = cell->t[a], t2 = t * t, t3 = t2 * t, h = g->spacing[a];
        if (method == SHG_INTERP_TRILINEAR) {
            phi[a][0][0] = 1.0 - t;
            phi[a][1][0] = t;
            phi[a][0][1] = phi[a][1][1] = 0.0;
        } else {
            phi[a][0][0] = 2 * t3 - 3 * t2 + 1;
            phi[a][1][0] = 3 * t2 - 2 * t3;
            phi[a][0][1] = h * (t3 - 2 * t2 + t);
            phi[a][1][1] = h * (t3 - t2);
        }
    }
    /* (dx, dy, dz) derivative orders of each block */
    static const int order[8][3] = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1},
                                    {1, 1, 0}, {1, 0, 1}, {0, 1, 1}, {1, 1, 1}};
    const int nb = method == SHG_INTERP_TRILINEAR ? 1 : method == SHG_INTERP_HERMITE ? 4 : 8;
    for (int c = 0; c < 8; c++) {
        const int ca = c >> 2, cb = (c >> 1) & 1, cc = c & 1;
        for (int b = 0; b < nb; b++)
            w[c][b] = phi[0][ca][order[b][0]] * phi[1][cb][order[b][1]] * phi[2][cc][order[b][2]];
    }
    return nb;
}

#endif
