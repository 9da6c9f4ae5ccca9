/*
 * kernel.h - what the per-ISA kernels share with the dispatcher.
 *
 * A light set is stored as "pieces": polygons of at most SHG_PIECE_MAX
 * vertices. Larger polygons are cut into fans of pieces that share the
 * polygon's first vertex; SH integrals are additive over such a signed
 * decomposition (each piece covers its part of the polygon with the winding
 * number of the plane), so the sum is the polygon's integral while the
 * kernel's per-light scratch stays a fixed, cache-sized array.
 */
#ifndef SHG_KERNEL_H
#define SHG_KERNEL_H

#include <stddef.h>
#include <stdint.h>

#include "shgrad.h"

#define SHG_PIECE_MAX 24
#define SHG_NLOBES 31 /* 2*SHG_MAX_BANDS-1 */

typedef struct shg_piece {
    const double *verts;  /* count*3 doubles */
    int32_t count;        /* 3..SHG_PIECE_MAX */
    int32_t polygon;      /* index of the polygon it came from (for messages) */
    int32_t two_sided;
    int32_t pad_;
    double normal[3];     /* the parent polygon's unit right-hand normal */
    double safe_offset;   /* a distance in front of the plane where evaluation is benign */
    double rgb[3];
} shg_piece;

/* Spot cones of sphere lights (shg_sphere.cone). */
#define SHG_CONE_NONE 0   /* no attenuation */
#define SHG_CONE_SMOOTH 1 /* smoothstep((z - cos_half) smooth) */
#define SHG_CONE_HARD 2   /* z > cos_half ? 1 : 0 (smooth = +inf, or >= SHG_SPOT_SMOOTH_HARD) */
/* A finite smooth at or above this is a hard edge: the smooth band would be
 * narrower than z's rounding, and grad a could overflow. */
#define SHG_SPOT_SMOOTH_HARD 1e100

/* A sphere light (shg_lightset_add_spheres): uniform radiance rgb on the cap it
 * subtends (soft = 0), or the disk of its radius facing the receiver with
 * radiance rgb / cos(theta) (soft = 1, Cycles' "Soft Falloff"); sphere_impl.h.
 * A spot (cone != SHG_CONE_NONE) is that times Cycles' spot attenuation at the
 * direction q = M (x - c) (m: M scaled by a power of two, max |m_ij| in [1, 2),
 * which leaves z = -q_z/|q| and its gradient unchanged). */
typedef struct shg_sphere {
    double centre[3];
    double radius;        /* >= 0; 0 contributes nothing */
    double rgb[3];
    int32_t soft;
    int32_t index;        /* position in the set's spheres (for messages) */
    int32_t cone;         /* SHG_CONE_* */
    int32_t pad_;
    double m[9];          /* row-major, cone only */
    double cos_half;      /* in [-1, 1], cone only */
    double smooth;        /* > 0, finite (SHG_CONE_SMOOTH only) */
} shg_sphere;

/* Per-band constants of the sphere kernel, filled once per light set
 * (shg_lightset_add_spheres) so that no block recomputes them. */
typedef struct shg_sphere_consts {
    /* I_l(1 - eps) = sum_k series[l][k] eps^(k+1) (k <= l): the cap integral's exact polynomial */
    double series[SHG_MAX_BANDS][SHG_MAX_BANDS];
    double inv_2lp1[SHG_MAX_BANDS + 1]; /* 1 / (2l + 1) */
    double j_a[SHG_MAX_BANDS + 1];      /* (2l + 1) / (l + 1) */
    double j_b[SHG_MAX_BANDS + 1];      /* l / (l + 1) */
} shg_sphere_consts;

struct shg_lightset {
    size_t n_polygons;
    size_t n_pieces;
    shg_piece *pieces;
    double *verts;        /* storage for all pieces' vertices */
    size_t n_spheres;
    shg_sphere *spheres;  /* NULL when none */
    shg_sphere_consts sphere_consts;
};

/* Where a block's results go: the public layout (coeffs, and grads when not
 * NULL), or, when nodes is not NULL, a grid's node blocks (shg_grid_desc):
 * point p's value at nodes[p * node_stride + ch * N*N + i] and, with_grad,
 * d/dx, d/dy, d/dz in the next three blocks (+ (1 + xyz) * block_stride),
 * stored or (accumulate) added to what is there. stats (nodes only, or
 * NULL): running maxima of |value before|, |value written or added| and
 * |value after| over the block-0 entries written. sq_norms (nodes only, or
 * NULL): per point, block b < 4, channel and band l, the sum of squares of the
 * values written or added is added to sq_norms[((p * 4 + b) * 3 + ch) * N + l]
 * (each point belongs to one worker's lane group: no races). */
typedef struct shg_eval_dest {
    double *coeffs, *grads;
    double *nodes;
    size_t node_stride, block_stride;
    int with_grad, accumulate;
    double *stats;    /* 3 doubles */
    double *sq_norms; /* n_points * 4 * 3 * N */
    /* nodes only, or n_fac = 0: the lights' channels j < n_fac are colour factors
     * (each light's radiance lies along one channel); they are stored as they are to
     * fac_nodes (rows fac_node_stride apart, blocks as in nodes), and nodes, stats and sq_norms get RGB:
     * channel c = sum_j mix[c * n_fac + j] x factor j. */
    double *fac_nodes;
    size_t fac_node_stride;
    const double *mix;
    int n_fac;
} shg_eval_dest;

/* Evaluates points [first, first+width) of the (n_points,3) array `points`
 * (lanes past n_points are padded with the last point and not written), over
 * every piece, and writes their coefficients (and gradients) to `dst`.
 * `acc` is scratch of shg_kernel.acc_doubles(N) doubles, 64-byte aligned. */
typedef void (*shg_block_fn)(const struct shg_lightset *lights, const double *points,
                             size_t n_points, size_t first, int n_bands,
                             const shg_eval_dest *dst, double *acc);

/* Where and how an interpolation's results are written: what shgrad.c makes of
 * the public output descriptor (shg_interp_output, one prepare_* per kind) for
 * the loops of interp_impl.h. Fused radiance (SHG_OUT_RADIANCE*), or the
 * float32 layout (SHG_OUT_COEFFS_F32*); SHG_OUT_COEFFS uses none of it. */
typedef struct shg_radiance_out {
    double *radiance;
    const int64_t *rows; /* NULL: row p */
    int accumulate;
    /* Unshadowed diffuse receivers (transfer == NULL): the transfer vector of
     * a point is band_weights[l] * Y_lm(normal), made on the fly. */
    const double *normals;
    const double *band_weights;
    /* Coefficients as float32 in the caller's layout (coeffs == NULL and
     * coeffs_f32 != NULL): point p's coefficient i < f32_coeffs of channel ch
     * lands at coeffs_f32[p * f32_point_stride + ch * f32_chan_stride + i]
     * (the rest of the caller's array is left alone). */
    float *coeffs_f32;
    size_t f32_point_stride, f32_chan_stride, f32_coeffs;
    /* float32 output only: the points add_rows[0..n_add_rows) (ascending) get
     * addend[p][i][ch] (float64, [point][coefficient][rgb]) added before rounding. */
    const double *addend;
    const int64_t *add_rows;
    size_t n_add_rows;
    /* float32 output only, or NULL: f32_row_sumsq[p] = the sum of squares of the values
     * written for point p (as rounded), so a caller can keep the output's norm. */
    double *f32_row_sumsq;
    /* the change outputs: 0, the grid's 3 channels are R, G, B; else the grid's first
     * n_mix (1..3) channels are colour factors and radiance channel c takes
     * sum_j mix[c * n_mix + j] x channel j (SHG_OUT_RADIANCE_CHANGE). */
    const double *mix;
    int n_mix;
    /* fused radiance with transfer rows: 0, [point][coefficient]; SHG_TRANSFER_LANES,
     * interleaved (SHG_TRANSFER_INTERLEAVED) */
    int transfer_lanes;
    /* fused radiance: the transfer's bands Nt (1..N; 0: N): rows of Nt*Nt coefficients,
     * contracted with the grid's first Nt*Nt coefficients of each channel */
    int transfer_bands;
} shg_radiance_out;

/* Interpolates points [first, first+count) of a validated grid
 * (interp_impl.h); returns the first point outside the stored cells, or SIZE_MAX. */
typedef size_t (*shg_interp_fn)(const shg_grid_desc *grid, const double *points, size_t first, size_t count,
                              shg_interp_method method, double *coeffs, const double *transfer,
                              const double *albedo, const shg_radiance_out *out, double *scratch);

typedef struct shg_kernel {
    const char *name;
    int width;                   /* points per block (SIMD lanes) */
    shg_block_fn eval_block;
    shg_interp_fn interp_range;
} shg_kernel;

/* Doubles of scratch a block needs: N*N*(3 + 9) accumulators per lane. */
static inline size_t shg_acc_doubles(int n_bands, int width) {
    /* the lights' ZH sums (12 N*N vectors), then (node outputs) each lane's emitted
     * blocks, staged per node so that they reach the node rows in whole vectors */
    return (size_t)n_bands * (size_t)n_bands * 24u * (size_t)width;
}

/* Doubles of fused-interpolation scratch the float32 change (interp_impl.h) keeps ahead
 * of interp_fused_n's: nc transfer coefficients of up to 16 float lanes, and the cell's
 * 4 blocks x nc coefficients x 8 corners as floats. */
#define SHG_FUSED_F32_SCRATCH(nc) (((size_t)(nc) * 24u + 15u) & ~(size_t)7)

extern const shg_kernel shg_kernel_scalar;
#if defined(SHG_HAVE_X86_KERNELS)
extern const shg_kernel shg_kernel_avx2;
extern const shg_kernel shg_kernel_avx512;
#endif

/* The lobe set (lobes.c, from the generated lobes_data.h). */
extern const double (*const shg_lobes)[3];
extern const double *const shg_zh2sh_data;
extern const int *const shg_zh2sh_offsets;

#endif
