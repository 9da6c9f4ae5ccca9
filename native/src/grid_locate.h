/*
 * grid_locate.h - where a point falls in a shg_grid_desc and with which
 * corner slots: shared by validation (shgrad.c) and every ISA's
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

/* The node slots of cell idx's corners into cell->slot: 0 when all 8 are
 * stored, 2 when one is missing. */
static inline int grid_slots(const shg_grid_desc *g, const int64_t idx[3], grid_cell *cell) {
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

/* 1/spacing per axis: every caller of grid_locate takes it from here, so
 * validation and every interpolation path divide by the same numbers. */
static inline void grid_inv_spacing(const shg_grid_desc *g, double inv[3]) {
    for (int a = 0; a < 3; a++) inv[a] = 1.0 / g->spacing[a];
}

/* inv_spacing = 1/spacing per axis, computed once by the caller (no division
 * per point); validation and interpolation use the same numbers, so they
 * agree on every cell. 0 when the point is in the box and all 8 corners are stored; 1 outside
 * the box; 2 in a cell with a missing corner. */
static inline int grid_locate(const shg_grid_desc *g, const double inv_spacing[3], const double *x,
                              grid_cell *cell);

/* grid_locate's first half: the cell index and local coordinates of x (1 outside the box). */
static inline int grid_index(const shg_grid_desc *g, const double inv_spacing[3], const double *x, int64_t idx[3],
                             double t[3]) {
    for (int a = 0; a < 3; a++) {
        const double f = (x[a] - g->lo[a]) * inv_spacing[a]; /* NaN/Inf end up outside */
        const double last = (double)(g->shape[a] - 2);
        if (!(f >= -SHG_GRID_SLACK && f <= last + 1 + SHG_GRID_SLACK)) return 1;
        double fl = floor(f);
        fl = fl < 0 ? 0 : fl > last ? last : fl;
        idx[a] = (int64_t)fl;
        t[a] = f - fl;
    }
    return 0;
}

static inline int grid_locate(const shg_grid_desc *g, const double inv_spacing[3], const double *x,
                              grid_cell *cell) {
    int64_t idx[3];
    if (grid_index(g, inv_spacing, x, idx, cell->t)) return 1;
    return grid_slots(g, idx, cell);
}

#endif
