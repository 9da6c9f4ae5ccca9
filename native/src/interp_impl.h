/*
 * interp_impl.h - grid interpolation loops, compiled once per ISA (included
 * by isa_*.c after kernel_impl.h), over contiguous [coefficient][rgb] rows,
 * VW of them at a time with explicit fused multiply-adds (AVX paths) — the
 * cost of a preview frame is these loops. Paths agree to rounding.
 */
#include "grid_locate.h"

#include <string.h>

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
                              size_t bs, size_t nq) { /* blocks bs apart; their first nq values */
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
        const double *b0 = node + (size_t)b * bs, *b1 = b0 + bs, *b2 = b0 + 2 * bs, *b3 = b0 + 3 * bs;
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

/* One point's interpolated coefficients, from its [rgb][coefficient] accumulators
 * to the public layout [coefficient][rgb]. */
SHG_INLINE void emit_coefficients(size_t p, size_t nc, const double *acc, double *coeffs) {
    double *out = coeffs + p * 3 * nc;
    for (size_t i = 0; i < nc; i++) {
        out[3 * i] = acc[i];
        out[3 * i + 1] = acc[nc + i];
        out[3 * i + 2] = acc[2 * nc + i];
    }
}

/* The float32 output's addend rows (shg_radiance_out.add_rows) met so far in a
 * run of ascending points. */
typedef struct add_cursor {
    const int64_t *rows;
    size_t n, k;
} add_cursor;

/* Point p's addend row ([coefficient][rgb]), or NULL (points come in ascending order). */
SHG_INLINE const double *addend_of(add_cursor *ac, const shg_radiance_out *out, size_t p, size_t nc) {
    if (!ac) return NULL;
    while (ac->k < ac->n && (size_t)ac->rows[ac->k] < p) ac->k++;
    return ac->k < ac->n && (size_t)ac->rows[ac->k] == p ? out->addend + p * 3 * nc : NULL;
}

/* out->f32_row_sumsq[p] (when asked for): the sum of squares of point p's float32 values
 * as written at dst. Eight partial sums (a sequential one would keep the loop scalar;
 * any order is a sum of squares). */
SHG_INLINE void store_row_sumsq(size_t p, const float *dst, const shg_radiance_out *out) {
    if (!out->f32_row_sumsq) return;
    const size_t n = out->f32_coeffs;
    double part[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    for (int ch = 0; ch < 3; ch++) {
        const float *row = dst + (size_t)ch * out->f32_chan_stride;
        size_t i = 0;
        for (; i + 8 <= n; i += 8)
            for (int k = 0; k < 8; k++) part[k] += (double)row[i + (size_t)k] * (double)row[i + (size_t)k];
        for (; i < n; i++) part[0] += (double)row[i] * (double)row[i];
    }
    out->f32_row_sumsq[p] = ((part[0] + part[1]) + (part[2] + part[3])) + ((part[4] + part[5]) + (part[6] + part[7]));
}

/* One point's accumulators ([rgb][coefficient]) to whichever coefficient
 * output was asked for: the public float64 layout, or the caller's float32 one
 * (plus the point's addend, in float64, when it has one: then rounded once). */
SHG_INLINE void emit_point(size_t p, size_t nc, const double *acc, double *coeffs, const shg_radiance_out *out,
                           add_cursor *ac) {
    if (coeffs) {
        emit_coefficients(p, nc, acc, coeffs);
        return;
    }
    float *dst = out->coeffs_f32 + p * out->f32_point_stride;
    const size_t n = out->f32_coeffs;
    if (out->n_mix) { /* a change as colour factors, mixed into RGB and added to what is there */
        for (int ch = 0; ch < 3; ch++) {
            float *row = dst + (size_t)ch * out->f32_chan_stride;
            const double *mix = out->mix + ch * out->n_mix;
            if (out->n_mix == 1) { /* (a moved light: a plain loop the compiler vectorises) */
                const double m = mix[0];
                for (size_t i = 0; i < n; i++) row[i] = (float)((double)row[i] + m * acc[i]);
                continue;
            }
            for (size_t i = 0; i < n; i++) {
                double v = mix[0] * acc[i];
                for (int j = 1; j < out->n_mix; j++) v = s_fma(mix[j], acc[(size_t)j * nc + i], v);
                row[i] = (float)((double)row[i] + v);
            }
        }
    } else {
        const double *add = addend_of(ac, out, p, nc);
        for (int ch = 0; ch < 3; ch++) {
            float *row = dst + (size_t)ch * out->f32_chan_stride;
            const double *src = acc + (size_t)ch * nc;
            if (add)
                for (size_t i = 0; i < n; i++) row[i] = (float)(src[i] + add[3 * i + (size_t)ch]);
            else
                for (size_t i = 0; i < n; i++) row[i] = (float)src[i];
        }
    }
    store_row_sumsq(p, dst, out);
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

/* The values of each block a coefficient output reads: all of it, or (a change as
 * n_mix colour factors) its first n_mix channels, in whole vectors. */
SHG_INLINE size_t block_span(const shg_grid_desc *g, const shg_radiance_out *out) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands, bs = g->block_stride;
    if (!out || !out->n_mix) return bs;
    const size_t need = ((size_t)out->n_mix * nc + VW - 1) / VW * VW;
    return need < bs ? need : bs;
}

/* Any block stride: accumulators in memory (scratch). */
static size_t interp_loop_memory(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                 shg_interp_method method, double *coeffs, const shg_radiance_out *out,
                                 double *scratch, add_cursor *ac) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands, bs = g->block_stride;
    const size_t stride = (size_t)g->blocks * bs, span = block_span(g, out);
    double inv_spacing[3];
    grid_inv_spacing(g, inv_spacing);
    size_t bad = SIZE_MAX;
    for (size_t p = first; p < first + count; p++) {
        grid_cell cell;
        vd w[8][8];
        for (size_t q = 0; q < bs; q++) scratch[q] = 0.0;
        const int nb = locate_and_weigh(g, inv_spacing, points, p, method, &cell, w, &bad);
        if (nb)
            for (int c = 0; c < 8; c++)
                add_corner(scratch, g->nodes + (size_t)cell.slot[c] * stride, w[c], nb, bs, span);
        emit_point(p, nc, scratch, coeffs, out, ac);
    }
    return bad;
}

/* Block stride = a whole number of vectors: up to SHG_GROUP consecutive
 * points that share a cell (a bake gives them in cell order) are done
 * together, so each node vector is loaded once for all of them, with
 * register accumulators for SHG_GROUP_NC vectors of each point at a time.
 * Per point the multiply-adds run corner-major, block within (add_corner's
 * order): its bits do not depend on its neighbours or on the path. */
#define SHG_GROUP_MAX 4 /* scratch: shgrad.c sizes it for this many points */
#define SHG_GROUP 4
#define SHG_GROUP_NC (VW >= 8 ? 6 : 2) /* 24 accumulators of AVX-512's 32 registers, 8 of AVX2's 16 */

/* group_chunk and group_points (float64, VW lanes; and below, _f32) */
#define GROUP_SUFFIX
#define GROUP_ELEM double
#define GROUP_VEC vd
#define GROUP_LANES VW
#define GROUP_NC SHG_GROUP_NC
#define GROUP_WB 8
#define GROUP_SET1 v_set1
#define GROUP_LOADU v_loadu
#define GROUP_STOREU v_storeu
#define GROUP_FMA v_fma
#include "interp_group_impl.h"

/* The group of points starting at p: its cell, the corner weights of each point
 * (w[q]), and its size (1..SHG_GROUP points of the same cell in a row; a point
 * elsewhere, or outside, ends it), or 0 when p itself is outside the stored cells. */
SHG_INLINE int next_group(const shg_grid_desc *g, const double inv_spacing[3], const double *points, size_t p,
                          size_t end, shg_interp_method method, grid_cell *cell, vd w[SHG_GROUP][8][8],
                          int *nb, size_t *bad) {
    *nb = locate_and_weigh(g, inv_spacing, points, p, method, cell, w[0], bad);
    if (!*nb) return 0;
    int n = 1;
    while (n < SHG_GROUP && p + (size_t)n < end) {
        grid_cell other;
        if (grid_locate(g, inv_spacing, points + 3 * (p + (size_t)n), &other) != 0 ||
            memcmp(other.slot, cell->slot, sizeof cell->slot) != 0) /* (same corner rows: same data) */
            break;
        const vd t[3] = {v_set1(other.t[0]), v_set1(other.t[1]), v_set1(other.t[2])};
        corner_weights(t, g->spacing, method, w[n]);
        n++;
    }
    return n;
}

static size_t interp_loop_groups(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                 shg_interp_method method, double *coeffs, const shg_radiance_out *out,
                                 double *scratch, add_cursor *ac) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands, bs = g->block_stride;
    const size_t stride = (size_t)g->blocks * bs, span = block_span(g, out);
    double inv_spacing[3];
    grid_inv_spacing(g, inv_spacing);
    size_t bad = SIZE_MAX;
    const size_t end = first + count;
    for (size_t p = first; p < end;) {
        grid_cell cell;
        vd w[SHG_GROUP][8][8];
        int nb;
        const int n = next_group(g, inv_spacing, points, p, end, method, &cell, w, &nb, &bad);
        if (!n) {
            for (size_t q = 0; q < bs; q++) scratch[q] = 0.0;
            emit_point(p, nc, scratch, coeffs, out, ac);
            p++;
            continue;
        }
        const double *corner[8];
        for (int c = 0; c < 8; c++) corner[c] = g->nodes + (size_t)cell.slot[c] * stride;
        switch (n) {
#define SHG_GROUP_CASE(k) \
    case k: group_points(corner, (const vd(*)[8][8])w, nb, bs, k, scratch, span); break;
            SHG_GROUP_CASE(1) SHG_GROUP_CASE(2) SHG_GROUP_CASE(3) SHG_GROUP_CASE(4)
#undef SHG_GROUP_CASE
        default: break;
        }
        for (int q = 0; q < n; q++) emit_point(p + (size_t)q, nc, scratch + (size_t)q * bs, coeffs, out, ac);
        p += (size_t)n;
    }
    return bad;
}

/*
 * The float32 coefficient outputs accumulated in float32 from the grid's float32
 * copy (shg_grid_desc.nodes_f32; trilinear and hermite, a change of one colour
 * factor): group_points' loops over VSW floats, the weights rounded to float, the
 * multiply-adds in the same order per point (corner-major, block within), so a
 * point's bits still do not depend on its neighbours. Twice the lanes of the
 * float64 loop per instruction; the error it adds is bounded in shgrad.h.
 */
#define SHG_GROUP_NC_F32 (VSW >= 16 ? 6 : 2)

#define GROUP_SUFFIX _f32
#define GROUP_ELEM float
#define GROUP_VEC vs
#define GROUP_LANES VSW
#define GROUP_NC SHG_GROUP_NC_F32
#define GROUP_WB 4
#define GROUP_SET1 vs_set1
#define GROUP_LOADU vs_loadu
#define GROUP_STOREU vs_storeu
#define GROUP_FMA vs_fma
#include "interp_group_impl.h"

/* emit_point's float32 output from float32 accumulators: written as they are (a
 * listed point's float64 addend added first, then one rounding), or, for a change
 * of one colour factor, mixed and added to what is there. */
SHG_INLINE void emit_point_f32(size_t p, size_t nc, const float *acc, const shg_radiance_out *out, add_cursor *ac) {
    float *dst = out->coeffs_f32 + p * out->f32_point_stride;
    const size_t n = out->f32_coeffs;
    const double *add = out->n_mix ? NULL : addend_of(ac, out, p, nc);
    for (int ch = 0; ch < 3; ch++) {
        float *row = dst + (size_t)ch * out->f32_chan_stride;
        if (out->n_mix) {
            const float m = (float)out->mix[ch];
            for (size_t i = 0; i < n; i++) row[i] = row[i] + m * acc[i];
            continue;
        }
        const float *src = acc + (size_t)ch * nc;
        if (add)
            for (size_t i = 0; i < n; i++) row[i] = (float)((double)src[i] + add[3 * i + (size_t)ch]);
        else
            memcpy(row, src, n * sizeof *row);
    }
    store_row_sumsq(p, dst, out);
}

static size_t interp_loop_groups_f32(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                     shg_interp_method method, const shg_radiance_out *out, float *scratch,
                                     add_cursor *ac) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands, bs = g->block_stride_f32;
    const size_t stride = (size_t)(g->blocks < 4 ? g->blocks : 4) * bs;
    const size_t need = (out->n_mix ? (size_t)out->n_mix : 3) * nc, span = (need + VSW - 1) / VSW * VSW;
    double inv_spacing[3];
    grid_inv_spacing(g, inv_spacing);
    size_t bad = SIZE_MAX;
    const size_t end = first + count;
    for (size_t p = first; p < end;) {
        grid_cell cell;
        vd w[SHG_GROUP][8][8];
        int nb;
        const int n = next_group(g, inv_spacing, points, p, end, method, &cell, w, &nb, &bad);
        if (!n) {
            for (size_t q = 0; q < bs; q++) scratch[q] = 0.0f;
            emit_point_f32(p, nc, scratch, out, ac);
            p++;
            continue;
        }
        vs wf[SHG_GROUP][8][4];
        for (int q = 0; q < n; q++)
            for (int c = 0; c < 8; c++)
                for (int b = 0; b < nb; b++) {
                    double lanes[VW];
                    v_storeu(lanes, w[q][c][b]);
                    wf[q][c][b] = vs_set1((float)lanes[0]);
                }
        const float *corner[8];
        for (int c = 0; c < 8; c++) corner[c] = g->nodes_f32 + (size_t)cell.slot[c] * stride;
        switch (n) {
#define SHG_GROUP_CASE(k) \
    case k: group_points_f32(corner, (const vs(*)[8][4])wf, nb, bs, k, scratch, span); break;
            SHG_GROUP_CASE(1) SHG_GROUP_CASE(2) SHG_GROUP_CASE(3) SHG_GROUP_CASE(4)
#undef SHG_GROUP_CASE
        default: break;
        }
        for (int q = 0; q < n; q++) emit_point_f32(p + (size_t)q, nc, scratch + (size_t)q * bs, out, ac);
        p += (size_t)n;
    }
    return bad;
}

/* Interpolated coefficients of points [first, first+count) into coeffs
 * (float64, public layout) or, when coeffs is NULL, into out's float32
 * layout. `scratch`: SHG_GROUP_MAX block strides. */
static size_t interp_coefficients(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                  shg_interp_method method, double *coeffs, const shg_radiance_out *out,
                                  double *scratch) {
    add_cursor cursor, *ac = NULL;
    if (!coeffs && out->add_rows && out->n_add_rows) {
        /* the first addend row at or after `first` */
        size_t lo = 0, hi = out->n_add_rows;
        while (lo < hi) {
            const size_t mid = lo + (hi - lo) / 2;
            if ((size_t)out->add_rows[mid] < first) lo = mid + 1; else hi = mid;
        }
        cursor.rows = out->add_rows;
        cursor.n = out->n_add_rows;
        cursor.k = lo;
        ac = &cursor;
    }
    if (!coeffs && g->nodes_f32 && method != SHG_INTERP_HERMITE_FD && out->n_mix <= 1)
        return interp_loop_groups_f32(g, points, first, count, method, out, (float *)scratch, ac);
    if (VW > 1 && g->block_stride % VW == 0) /* (the scalar build runs faster on the memory loop) */
        return interp_loop_groups(g, points, first, count, method, coeffs, out, scratch, ac);
    return interp_loop_memory(g, points, first, count, method, coeffs, out, scratch, ac);
}

/*
 * Fused PRT radiance. The contraction with the transfer vector t comes first,
 * per corner block:
 *     s[b][c][ch] = sum_i t_i D_{c,b}[ch][i]          (i ascending, fused)
 *     radiance[ch] = albedo[ch] * sum_{b, c} w_{c,b} s[b][c][ch]   (b-major)
 * which is the interpolation of t . L, exactly as linear as interpolating L
 * and then contracting, but lets vertices that share a transfer vector share
 * the s sums. Receivers on a flat surface all have one normal, hence one
 * diffuse transfer vector: a run of them in one cell costs the s sums once
 * and then 8 x blocks x 3 multiply-adds per vertex instead of 8 x blocks x
 * 3 N^2. The sum over corners runs per block (b) and the blocks' partial
 * sums are then added in order, so the chains a vertex waits on stay short. Vertices come VW per vector when they share a cell (a bake gives
 * them in cell order); every path (shared s, per-lane s, one point at a
 * time) performs the same operations in the same order for a vertex, so its
 * bits never depend on its neighbours or on the path taken.
 */

/* Where a point's transfer vector comes from: rows given by the caller, or
 * (unshadowed diffuse) band_weights[l] * Y_lm(normal) made here. `active`
 * lists the coefficients that can be nonzero (a zero band weight, such as
 * the clamped cosine's odd bands above 1, drops its band). */
typedef struct transfer_src {
    const double *rows;    /* [point][coefficient], or NULL */
    int lanes;             /* 0: rows as above; SHG_TRANSFER_LANES: interleaved, point p's
                            * coefficient i at rows[(p / L * nc + i) * L + p % L] (L = lanes) */
    const double *normals; /* [point][xyz] when rows is NULL */
    size_t nc, key_len;    /* transfer coefficients (Nt*Nt); doubles that identify a point's transfer */
    size_t gnc;            /* the grid's coefficients per channel (N*N >= nc): channel offsets */
    int n_bands, n_active;
    int active[SHG_MAX_BANDS * SHG_MAX_BANDS];
    double kw[SHG_MAX_BANDS * SHG_MAX_BANDS];     /* K_lm (x sqrt 2 for m != 0) x band weight */
    double rec_a[SHG_MAX_BANDS * SHG_MAX_BANDS];  /* P_l^m = a z P_(l-1)^m - b P_(l-2)^m, at index (l, m >= 0) */
    double rec_b[SHG_MAX_BANDS * SHG_MAX_BANDS];
} transfer_src;

static void transfer_src_init(transfer_src *src, const shg_grid_desc *g, const double *rows,
                              const shg_radiance_out *out) {
    /* transfer vectors may stop below the grid's bands (diffuse shading where glossy needs more) */
    const int N = out->transfer_bands > 0 && out->transfer_bands < g->n_bands ? out->transfer_bands : g->n_bands;
    src->gnc = (size_t)g->n_bands * (size_t)g->n_bands;
    src->rows = rows;
    src->lanes = rows ? out->transfer_lanes : 0;
    src->normals = out->normals;
    src->n_bands = N;
    src->nc = (size_t)N * (size_t)N;
    src->key_len = rows ? src->nc : 3;
    src->n_active = 0;
    for (int l = 0; l < N; l++)
        for (int m = -l; m <= l; m++)
            if (rows || out->band_weights[l] != 0.0) src->active[src->n_active++] = l * l + l + m;
    if (rows) return;
    const double pi = 3.14159265358979323846;
    for (int l = 0; l < N; l++)
        for (int m = 0; m <= l; m++) {
            double span = 1.0; /* (l+m)! / (l-m)! */
            for (int j = l - m + 1; j <= l + m; j++) span *= (double)j;
            const double k = sqrt((2 * l + 1) / (4 * pi) / span) * (m ? sqrt(2.0) : 1.0) * out->band_weights[l];
            const int i = l * l + l + m;
            src->kw[i] = k;
            src->kw[l * l + l - m] = k;
            src->rec_a[i] = l > m ? (double)(2 * l - 1) / (double)(l - m) : 0.0;
            src->rec_b[i] = l > m ? (double)(l + m - 1) / (double)(l - m) : 0.0;
        }
}

/* tt[i][lane] = band weight x Y_i(n_lane), by the recurrences of
 * core/basis.py: (x + i y)^m for the azimuth, P_l^m upward in l. */
static void diffuse_transfer_lanes(const transfer_src *src, const vd n[3], double *tt) {
    const int N = src->n_bands;
    vd cm = v_set1(1.0), sm = v_set1(0.0), pmm = v_set1(1.0);
    for (int m = 0; m < N; m++) {
        if (m > 0) {
            const vd c2 = v_sub(v_mul(n[0], cm), v_mul(n[1], sm));
            sm = v_add(v_mul(n[0], sm), v_mul(n[1], cm));
            cm = c2;
            pmm = v_mul(pmm, v_set1((double)(2 * m - 1)));
        }
        vd pprev = v_set1(0.0), pcur = pmm;
        for (int l = m; l < N; l++) {
            const int i = l * l + l + m;
            if (l > m) {
                const vd next = v_sub(v_mul(v_mul(v_set1(src->rec_a[i]), n[2]), pcur), v_mul(v_set1(src->rec_b[i]), pprev));
                pprev = pcur;
                pcur = next;
            }
            const vd kp = v_mul(v_set1(src->kw[i]), pcur);
            if (m == 0) {
                v_storeu(tt + (size_t)i * VW, kp);
            } else {
                v_storeu(tt + (size_t)i * VW, v_mul(kp, cm));
                v_storeu(tt + (size_t)(l * l + l - m) * VW, v_mul(kp, sm));
            }
        }
    }
}

/* Where the interleaved rows keep point p's coefficient 0 (the rest every L doubles). */
SHG_INLINE const double *interleaved_at(const transfer_src *src, size_t p) {
    const size_t L = (size_t)src->lanes;
    return src->rows + (p / L * src->nc) * L + p % L;
}

/* The transfer of points p .. p+VW-1 (p a multiple of VW) as [coefficient][lane], lane l
 * of coefficient i at the result + i * *stride + l: the interleaved rows themselves (VW
 * divides SHG_TRANSFER_LANES, so a lane group never straddles their blocks), or made in tt. */
static const double *lanes_transfer(const transfer_src *src, size_t p, double *tt, size_t *stride) {
    if (src->lanes) {
        *stride = (size_t)src->lanes;
        return interleaved_at(src, p);
    }
    *stride = VW;
    if (src->rows) {
        for (int l = 0; l < VW; l++) {
            const double *row = src->rows + (p + (size_t)l) * src->nc;
            for (size_t i = 0; i < src->nc; i++) tt[i * VW + l] = row[i];
        }
        return tt;
    }
    vd n[3];
    for (int a = 0; a < 3; a++) {
        double lanes[VW];
        for (int l = 0; l < VW; l++) lanes[l] = src->normals[3 * (p + (size_t)l) + a];
        n[a] = v_loadu(lanes);
    }
    diffuse_transfer_lanes(src, n, tt);
    return tt;
}

/* Point p's transfer vector: the caller's row, or made in t (through tt, as
 * the lanes are, so that both give the same bits). */
static const double *point_transfer(const transfer_src *src, size_t p, double *t, double *tt) {
    if (src->lanes) {
        const double *at = interleaved_at(src, p);
        for (size_t i = 0; i < src->nc; i++) t[i] = at[i * (size_t)src->lanes];
        return t;
    }
    if (src->rows) return src->rows + p * src->nc;
    const double *x = src->normals + 3 * p;
    const vd n[3] = {v_set1(x[0]), v_set1(x[1]), v_set1(x[2])};
    diffuse_transfer_lanes(src, n, tt);
    for (size_t i = 0; i < src->nc; i++) t[i] = tt[i * VW];
    return t;
}

/* Bitwise equality of two keys (a normal, or a transfer row). */
SHG_INLINE int same_key(const double *a, const double *b, size_t n) {
    for (size_t k = 0; k < n; k++) {
        uint64_t x, y;
        memcpy(&x, a + k, sizeof x);
        memcpy(&y, b + k, sizeof y);
        if (x != y) return 0;
    }
    return 1;
}

/* The doubles that identify point p's transfer, or NULL (interleaved rows: no key, never
 * shared; sharing is for flat unshadowed receivers, whose rows are made from normals). */
SHG_INLINE const double *transfer_key(const transfer_src *src, size_t p) {
    if (src->lanes) return NULL;
    return src->rows ? src->rows + p * src->nc : src->normals + 3 * p;
}

/* The s sums of one cell for one transfer vector t (scalar: a shared set,
 * or one point's). Eight corner chains run side by side. */
SHG_INLINE void cell_sums(const double *const corner[8], int nb, size_t bs, const double *t, const transfer_src *src,
                          double s[8][8][3], const int n_ch) {
    for (int b = 0; b < nb; b++)
        for (int ch = 0; ch < n_ch; ch++) {
            double acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
            const size_t off = (size_t)b * bs + (size_t)ch * src->gnc;
            for (int k = 0; k < src->n_active; k++) {
                const size_t i = (size_t)src->active[k];
                for (int c = 0; c < 8; c++) acc[c] = s_fma(t[i], corner[c][off + i], acc[c]);
            }
            for (int c = 0; c < 8; c++) s[b][c][ch] = acc[c];
        }
}

SHG_INLINE void cell_corners(const shg_grid_desc *g, const grid_cell *cell, const double *corner[8]) {
    const size_t stride = (size_t)g->blocks * g->block_stride;
    for (int c = 0; c < 8; c++) corner[c] = g->nodes + (size_t)cell->slot[c] * stride;
}

/* Point q's radiance from its n_ch channel sums r: the channels themselves (out->n_mix
 * = 0), or mixed into RGB, sum_j mix[c][j] r[j] (a grid of n_mix colour-factored channels). */
SHG_INLINE void store_radiance(const shg_radiance_out *out, size_t q, const double *albedo, double r0, double r1,
                               double r2) {
    double *row = out->radiance + 3 * (out->rows ? (size_t)out->rows[q] : q);
    const double r[3] = {r0, r1, r2};
    if (out->n_mix) {
        const double *mix = out->mix;
        for (int c = 0; c < 3; c++) {
            double v = mix[c * out->n_mix] * r[0];
            for (int j = 1; j < out->n_mix; j++) v = s_fma(mix[c * out->n_mix + j], r[j], v);
            row[c] = albedo[3 * q + c] * v + (out->accumulate ? row[c] : 0.0);
        }
        return;
    }
    for (int c = 0; c < 3; c++) row[c] = albedo[3 * q + c] * r[c] + (out->accumulate ? row[c] : 0.0);
}

/* The s sums last computed, for one cell (slots: its 8 corners' node rows, all of
 * them: node_slot may give two nodes one row, so the corner-0 row alone does not name
 * a cell; slots[0] = -1: none) and one transfer vector (key: the normal or the
 * transfer row it came from): consecutive vertices of a flat receiver in one cell
 * reuse them, whether they come VW at a time or one by one (at the cell's borders). */
typedef struct s_cache {
    double s[8][8][3];
    int32_t slots[8];
    double *key; /* src->key_len doubles of scratch */
} s_cache;

/* Whether a cache made for the corner rows `held` serves `cell` (held[0] = -1: never). */
SHG_INLINE int same_corners(const int32_t held[8], const grid_cell *cell) {
    return held[0] == cell->slot[0] && memcmp(held + 1, cell->slot + 1, 7 * sizeof(int32_t)) == 0;
}

/* Point p alone (a cell border in a vector of points, or points not in cell order).
 * Its s sums come from `sc` when they are there (same cell and transfer key:
 * the same numbers, cell_sums being a function of those alone), else they are
 * computed and left in `sc` for the next point. */
SHG_INLINE int fused_point(const shg_grid_desc *g, const double inv_spacing[3], const double *points, size_t p,
                           shg_interp_method method, const transfer_src *src, const double *albedo,
                           const shg_radiance_out *out, double *t, double *tt, s_cache *sc, const int n_ch) {
    grid_cell cell;
    if (grid_locate(g, inv_spacing, points + 3 * p, &cell) != 0) {
        store_radiance(out, p, albedo, 0.0, 0.0, 0.0);
        return 0;
    }
    const vd tv[3] = {v_set1(cell.t[0]), v_set1(cell.t[1]), v_set1(cell.t[2])};
    vd w[8][8];
    const int nb = corner_weights(tv, g->spacing, method, w);
    const double *key = transfer_key(src, p);
    if (!key || !same_corners(sc->slots, &cell) || !same_key(sc->key, key, src->key_len)) {
        const double *corner[8];
        cell_corners(g, &cell, corner);
        if (key) memcpy(sc->key, key, src->key_len * sizeof(double));
        cell_sums(corner, nb, g->block_stride, point_transfer(src, p, t, tt), src, sc->s, n_ch);
        if (key)
            memcpy(sc->slots, cell.slot, sizeof sc->slots);
        else
            sc->slots[0] = -1;
    }
    double (*s)[8][3] = sc->s;
    double r[3] = {0.0, 0.0, 0.0};
    for (int b = 0; b < nb; b++) {
        double part[3] = {0.0, 0.0, 0.0};
        for (int c = 0; c < 8; c++) {
            double lanes[VW];
            v_storeu(lanes, w[c][b]);
            for (int ch = 0; ch < n_ch; ch++) part[ch] = s_fma(lanes[0], s[b][c][ch], part[ch]);
        }
        for (int ch = 0; ch < n_ch; ch++) r[ch] = r[ch] + part[ch];
    }
    store_radiance(out, p, albedo, r[0], r[1], r[2]);
    return 1;
}

/* VW points of one cell, each with its own transfer vector (tt: [i][lane]):
 * the s sums per lane, eight corner chains at a time. */
SHG_INLINE void lanes_own_transfer(const double *const corner[8], int nb, size_t bs, const double *tt,
                                   size_t tstride, const transfer_src *src, const vd w[8][8], vd rad[3],
                                   const int n_ch) {
    for (int b = 0; b < nb; b++)
        for (int ch = 0; ch < n_ch; ch++) {
            vd acc[8];
            for (int c = 0; c < 8; c++) acc[c] = v_set1(0.0);
            const size_t off = (size_t)b * bs + (size_t)ch * src->gnc;
            for (int k = 0; k < src->n_active; k++) {
                const size_t i = (size_t)src->active[k];
                const vd ti = v_loadu(tt + i * tstride);
                for (int c = 0; c < 8; c++) acc[c] = v_fma(ti, v_set1(corner[c][off + i]), acc[c]);
            }
            vd part = v_set1(0.0);
            for (int c = 0; c < 8; c++) part = v_fma(w[c][b], acc[c], part);
            rad[ch] = v_add(rad[ch], part);
        }
}

/* n_ch: the grid channels read (3, or out->n_mix), a constant in each instance below */
SHG_INLINE size_t interp_fused_n(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                 shg_interp_method method, const double *transfer, const double *albedo,
                                 const shg_radiance_out *out, double *scratch, const int n_ch) {
    transfer_src src;
    transfer_src_init(&src, g, transfer, out);
    const size_t nc = src.nc, bs = g->block_stride, key_bytes = src.key_len * sizeof(double);
    double inv_spacing[3];
    grid_inv_spacing(g, inv_spacing);
    /* scratch (sized in shgrad.c): tt, the shared transfer, its key (a row, or a normal: >= 3), VW radiances */
    double *tt = scratch, *shared_t = tt + nc * VW, *radbuf = shared_t + nc + (nc > 3 ? nc : 3);
    s_cache sc;
    for (int c = 0; c < 8; c++) sc.slots[c] = -1;
    sc.key = shared_t + nc;
    size_t bad = SIZE_MAX, p = first;
    const size_t end = first + count;
    /* lane groups at multiples of VW, whatever `first` is (chunks of a range call start
     * anywhere): a point then takes the path it takes in a whole-array call, and a run of
     * whole cells gets that call's bits */
    for (; p < end && p % VW; p++)
        if (!fused_point(g, inv_spacing, points, p, method, &src, albedo, out, shared_t, tt, &sc, n_ch) && p < bad) bad = p;
    for (; p + VW <= end; p += VW) {
        /* the radiance rows two groups ahead: with rows they are scattered, and an added
         * change (accumulate) waits on each one's load */
        if (out->rows && p + 3 * VW <= end)
            for (int l = 0; l < VW; l++) SHG_PREFETCH_W(out->radiance + 3 * (size_t)out->rows[p + 2 * VW + (size_t)l]);
        /* interleaved transfer rows stream from memory, a block of nc x 8 doubles per 8
         * points: the lines of the block after the next are asked for now */
        if (src.lanes && p % (size_t)src.lanes == 0 && p + 3 * (size_t)src.lanes <= end) {
            const char *ahead = (const char *)interleaved_at(&src, p + 2 * (size_t)src.lanes);
            for (size_t b = 0; b < nc * (size_t)src.lanes * sizeof(double); b += 64) SHG_PREFETCH_R(ahead + b);
        }
        /* Where the VW points fall, as grid_locate does it, lane-wise. */
        const double *x = points + 3 * p;
        vd t[3];
        int64_t idx[3];
        int same_cell = 1;
        for (int a = 0; a < 3 && same_cell; a++) {
            double xa[VW], fl_lanes[VW];
            for (int l = 0; l < VW; l++) xa[l] = x[3 * l + a];
            const vd f = v_mul(v_sub(v_loadu(xa), v_set1(g->lo[a])), v_set1(inv_spacing[a]));
            const double last = (double)(g->shape[a] - 2);
            /* outside the box or NaN (ordered compares fail): the point path names it */
            const vmask inside = m_and(v_le(v_set1(-SHG_GRID_SLACK), f), v_le(f, v_set1(last + 1 + SHG_GRID_SLACK)));
            const vd fl = v_min(v_max(v_floor(f), v_set1(0.0)), v_set1(last));
            v_storeu(fl_lanes, fl);
            same_cell = m_all(inside) && !m_any(v_ne(fl, v_set1(fl_lanes[0])));
            idx[a] = (int64_t)fl_lanes[0];
            t[a] = v_sub(f, fl);
        }
        grid_cell cell;
        if (same_cell) same_cell = grid_slots(g, idx, &cell) == 0;
        if (!same_cell) {
            for (size_t q = p; q < p + VW; q++)
                if (!fused_point(g, inv_spacing, points, q, method, &src, albedo, out, shared_t, tt, &sc, n_ch) && q < bad)
                    bad = q;
            continue;
        }
        vd w[8][8];
        const int nb = corner_weights(t, g->spacing, method, w);
        const double *corner[8];
        cell_corners(g, &cell, corner);
        /* one transfer vector for all lanes? (bitwise: flat receivers) */
        const double *key0 = transfer_key(&src, p);
        int shared = key0 != NULL;
        for (int l = 1; l < VW && shared; l++) shared = same_key(key0, transfer_key(&src, p + (size_t)l), src.key_len);
        vd rad[3] = {v_set1(0.0), v_set1(0.0), v_set1(0.0)};
        if (shared) {
            if (!same_corners(sc.slots, &cell) || !same_key(sc.key, key0, src.key_len)) {
                memcpy(sc.key, key0, key_bytes);
                cell_sums(corner, nb, bs, point_transfer(&src, p, shared_t, tt), &src, sc.s, n_ch);
                memcpy(sc.slots, cell.slot, sizeof sc.slots);
            }
            for (int b = 0; b < nb; b++) {
                vd part[3] = {v_set1(0.0), v_set1(0.0), v_set1(0.0)};
                for (int c = 0; c < 8; c++)
                    for (int ch = 0; ch < n_ch; ch++) part[ch] = v_fma(w[c][b], v_set1(sc.s[b][c][ch]), part[ch]);
                for (int ch = 0; ch < n_ch; ch++) rad[ch] = v_add(rad[ch], part[ch]);
            }
        } else {
            size_t tstride;
            const double *lt = lanes_transfer(&src, p, tt, &tstride);
            lanes_own_transfer(corner, nb, bs, lt, tstride, &src, (const vd(*)[8])w, rad, n_ch);
        }
        for (int c = 0; c < 3; c++) v_storeu(radbuf + (size_t)c * VW, rad[c]);
        for (int l = 0; l < VW; l++)
            store_radiance(out, p + (size_t)l, albedo, radbuf[l], radbuf[VW + l], radbuf[2 * VW + l]);
    }
    for (; p < end; p++)
        if (!fused_point(g, inv_spacing, points, p, method, &src, albedo, out, shared_t, tt, &sc, n_ch) && p < bad) bad = p;
    return bad;
}

/*
 * A change of one colour factor added to fused radiance with interleaved transfer
 * rows, accumulated in float32 (shg_grid_desc.nodes_f32: the change's float32 copy):
 * VSW points of one cell at a time, their corner weights (made in float64) and
 * transfer rounded to float, the contraction and the corner sums in float32 lanes (twice interp_fused_n's
 * per instruction), then the mix and the albedo in float64, added to the float64
 * radiance. Groups that straddle cells or the grid's edge, and the ragged ends, take
 * interp_fused_n's float64 path, so a point's bits depend on its group (each within
 * the bound, SHG_F32_CHANGE_GAMMA in shgrad.h).
 */
_Static_assert(VSW % VW == 0, "a float32 lane group is whole float64 vectors of corner weights");

static size_t interp_fused_change_f32(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                                      shg_interp_method method, const double *transfer, const double *albedo,
                                      const shg_radiance_out *out, double *scratch) {
    transfer_src src;
    transfer_src_init(&src, g, transfer, out);
    const size_t nc = src.nc, bs = g->block_stride_f32, L = (size_t)src.lanes;
    const size_t stride = (size_t)(g->blocks < 4 ? g->blocks : 4) * bs;
    double inv_spacing[3];
    grid_inv_spacing(g, inv_spacing);
    float *tf = (float *)scratch, *cf = tf + nc * 16; /* [coefficient][lane]; [block][coefficient][corner] */
    int32_t cached[8] = {-1, -1, -1, -1, -1, -1, -1, -1}; /* the corner rows cf holds (all 8: see s_cache) */
    double *rest = scratch + SHG_FUSED_F32_SCRATCH(nc);
    size_t bad = SIZE_MAX;
    const size_t end = first + count;
#define SHG_F64_PATH(a, n)                                                                                   \
    do {                                                                                                    \
        const size_t b_ = interp_fused_n(g, points, (a), (n), method, transfer, albedo, out, rest, 1);         \
        if (b_ < bad) bad = b_;                                                                             \
    } while (0)
    size_t p = first;
    const size_t head = (VSW - first % VSW) % VSW < count ? (VSW - first % VSW) % VSW : count;
    if (head) SHG_F64_PATH(p, head);
    p += head;
    for (; p + VSW <= end; p += VSW) {
        if (out->rows && p + 3 * VSW <= end)
            for (int l = 0; l < VSW; l++) SHG_PREFETCH_W(out->radiance + 3 * (size_t)out->rows[p + 2 * VSW + (size_t)l]);
        if (p % L == 0 && p + 3 * L <= end) {
            const char *ahead = (const char *)interleaved_at(&src, p + 2 * L);
            for (size_t b = 0; b < nc * L * sizeof(double); b += 64) SHG_PREFETCH_R(ahead + b);
        }
        /* the lanes' cell (the same for all, with its 8 corners stored) and local coordinates */
        grid_cell cell;
        double tl[3][VSW];
        int64_t idx0[3];
        int same = 1;
        for (int l = 0; l < VSW && same; l++) {
            int64_t idx[3];
            double t[3];
            same = grid_index(g, inv_spacing, points + 3 * (p + (size_t)l), idx, t) == 0 &&
                   (!l || (idx[0] == idx0[0] && idx[1] == idx0[1] && idx[2] == idx0[2]));
            if (!l) memcpy(idx0, idx, sizeof idx0);
            for (int a = 0; a < 3; a++) tl[a][l] = t[a];
        }
        if (same) same = grid_slots(g, idx0, &cell) == 0;
        if (!same) {
            SHG_F64_PATH(p, VSW);
            continue;
        }
        /* the corner weights in float64 (corner_weights, VW lanes at a time), each rounded once */
        float wl[8][4][VSW];
        int nb = 1;
        for (int l0 = 0; l0 < VSW; l0 += VW) {
            const vd t[3] = {v_loadu(tl[0] + l0), v_loadu(tl[1] + l0), v_loadu(tl[2] + l0)};
            vd w64[8][8];
            nb = corner_weights(t, g->spacing, method, w64);
            for (int c = 0; c < 8; c++)
                for (int b = 0; b < nb; b++) {
                    double lanes[VW];
                    v_storeu(lanes, w64[c][b]);
                    for (int l = 0; l < VW; l++) wl[c][b][l0 + l] = (float)lanes[l];
                }
        }
        /* the lanes' transfer, [coefficient][lane]: runs of up to L consecutive doubles of
         * one interleaved block (p is a multiple of VSW) */
        const size_t run = (size_t)VSW < L ? (size_t)VSW : L;
        for (size_t l0 = 0; l0 < (size_t)VSW; l0 += run) {
            const double *at = interleaved_at(&src, p + l0);
            for (size_t i = 0; i < nc; i++)
                for (size_t l = 0; l < run; l++) tf[i * VSW + l0 + l] = (float)at[i * L + l];
        }
        /* the cell's corner rows, [block][coefficient][corner] (one pointer for the loop below,
         * kept while consecutive groups stay in the cell) */
        if (!same_corners(cached, &cell)) {
            for (int c = 0; c < 8; c++) {
                const float *corner = g->nodes_f32 + (size_t)cell.slot[c] * stride;
                for (int b = 0; b < nb; b++)
                    for (size_t i = 0; i < nc; i++) cf[((size_t)b * nc + i) * 8 + (size_t)c] = corner[(size_t)b * bs + i];
            }
            memcpy(cached, cell.slot, sizeof cached);
        }
        vs rad = vs_set1(0.0f);
        for (int b = 0; b < nb; b++) {
            vs acc[8];
            for (int c = 0; c < 8; c++) acc[c] = vs_set1(0.0f);
            const float *d = cf + (size_t)b * nc * 8;
            for (size_t i = 0; i < nc; i++) {
                const vs ti = vs_loadu(tf + i * VSW);
                for (int c = 0; c < 8; c++) acc[c] = vs_fma(ti, vs_set1(d[i * 8 + (size_t)c]), acc[c]);
            }
            vs part = vs_set1(0.0f);
            for (int c = 0; c < 8; c++) part = vs_fma(vs_loadu(wl[c][b]), acc[c], part);
            rad = vs_add(rad, part);
        }
        float r[VSW];
        vs_storeu(r, rad);
        for (int l = 0; l < VSW; l++) {
            const size_t q = p + (size_t)l;
            double *row = out->radiance + 3 * (out->rows ? (size_t)out->rows[q] : q);
            for (int c = 0; c < 3; c++) row[c] = albedo[3 * q + c] * (out->mix[c] * (double)r[l]) + row[c];
        }
    }
    if (p < end) SHG_F64_PATH(p, end - p);
#undef SHG_F64_PATH
    return bad;
}

static size_t interp_fused(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                           shg_interp_method method, const double *transfer, const double *albedo,
                           const shg_radiance_out *out, double *scratch) {
    if (out->n_mix == 1 && out->accumulate && g->nodes_f32 && transfer && out->transfer_lanes &&
        method != SHG_INTERP_HERMITE_FD)
        return interp_fused_change_f32(g, points, first, count, method, transfer, albedo, out, scratch);
    switch (out->n_mix) {
    case 1: return interp_fused_n(g, points, first, count, method, transfer, albedo, out, scratch, 1);
    case 2: return interp_fused_n(g, points, first, count, method, transfer, albedo, out, scratch, 2);
    default: return interp_fused_n(g, points, first, count, method, transfer, albedo, out, scratch, 3);
    }
}

/* Points [first, first+count): coefficients, or fused radiance. `scratch` is
 * sized by interp_run (shgrad.c). Returns the index of the first point that
 * is not in a stored cell (its outputs are zero), or SIZE_MAX. */
static size_t interp_range(const shg_grid_desc *g, const double *points, size_t first, size_t count,
                           shg_interp_method method, double *coeffs, const double *transfer, const double *albedo,
                           const shg_radiance_out *out, double *scratch) {
    if (!coeffs && !out->coeffs_f32) return interp_fused(g, points, first, count, method, transfer, albedo, out, scratch);
    return interp_coefficients(g, points, first, count, method, coeffs, out, scratch);
}
