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
    int64_t idx[3];
    for (int a = 0; a < 3; a++) {
        const double f = (x[a] - g->lo[a]) * inv_spacing[a]; /* NaN/Inf end up outside */
        const double last = (double)(g->shape[a] - 2);
        if (!(f >= -SHG_GRID_SLACK && f <= last + 1 + SHG_GRID_SLACK)) return 1;
        double fl = floor(f);
        fl = fl < 0 ? 0 : fl > last ? last : fl;
        idx[a] = (int64_t)fl;
        cell->t[a] = f - fl;
    }
    /* corner (a,b,c) = base + a*sx + b*sy + c */
    const int64_t sy = g->shape[2], sx = (int64_t)g->shape[1] * g->shape[2];
    const int32_t *base = g->node_slot + idx[0] * sx + idx[1] * sy + idx[2];
    const int64_t off[8] = {0, 1, sy, sy + 1, sx, sx + 1, sx + sy, sx + sy + 1};
    int32_t any_missing = 0;
    for (int c = 0; c < 8; c++) {
        const int32_t s = base[off[c]];
        cell->slot[c] = s;
        any_missing |= s < 0 || (size_t)s >= g->n_nodes;
    }
    return any_missing ? 2 : 0;
}

/* Per corner, the weights of the node blocks (value, d/dx, d/dy, d/dz,
 * d2/dxdy, d2/dxdz, d2/dydz, d3/dxdydz) for the method: the products of the
 * 1D cubic Hermite basis H_0 = 2t^3 - 3t^2 + 1, H_1 = 3t^2 - 2t^3 (values)
 * and G_0 = t^3 - 2t^2 + t, G_1 = t^3 - t^2 (derivatives, times the spacing),
 * MATH.md 4.3; trilinear uses the linear hat functions on values only. */
static inline int grid_weights(const shg_grid_desc *g, const grid_cell *cell, shg_interp_method method,
                               double w[8][8]) {
    double v[3][2], d[3][2]; /* [axis][corner]: value basis, derivative basis * spacing */
    for (int a = 0; a < 3; a++) {
        const double t = cell->t[a];
        if (method == SHG_INTERP_TRILINEAR) {
            v[a][0] = 1.0 - t;
            v[a][1] = t;
            d[a][0] = d[a][1] = 0.0;
        } else {
            const double t2 = t * t, t3 = t2 * t, h = g->spacing[a];
            v[a][0] = 2 * t3 - 3 * t2 + 1;
            v[a][1] = 3 * t2 - 2 * t3;
            d[a][0] = h * (t3 - 2 * t2 + t);
            d[a][1] = h * (t3 - t2);
        }
    }
    const int nb = method == SHG_INTERP_TRILINEAR ? 1 : method == SHG_INTERP_HERMITE ? 4 : 8;
    for (int c = 0; c < 8; c++) {
        const int i = c >> 2, j = (c >> 1) & 1, k = c & 1;
        const double vx = v[0][i], vy = v[1][j], vz = v[2][k];
        w[c][0] = vx * vy * vz;
        if (nb == 1) continue;
        const double dx = d[0][i], dy = d[1][j], dz = d[2][k];
        w[c][1] = dx * vy * vz;
        w[c][2] = vx * dy * vz;
        w[c][3] = vx * vy * dz;
        if (nb == 4) continue;
        w[c][4] = dx * dy * vz;
        w[c][5] = dx * vy * dz;
        w[c][6] = vx * dy * dz;
        w[c][7] = dx * dy * dz;
    }
    return nb;
}

#endif
