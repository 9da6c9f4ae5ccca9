/*
 * shgrad.h - public C API of the shgrad native kernel.
 *
 * Analytic spherical-harmonic (SH) lighting coefficients of uniform planar
 * polygonal lights and of sphere lights, and their analytic spatial
 * gradients, evaluated at many points (MATH.md sections 2 and 3).
 *
 * Naming: every symbol is shg_<object>_<verb> (or shg_<verb> for free
 * functions); enums have explicit values; every array is passed as a pointer
 * with an explicit element count. Nothing here aborts: every entry point
 * returns an shg_status, and shg_last_error_message() gives the detail of the
 * last failure on the calling thread.
 *
 * Conventions (DESIGN.md):
 *   - real orthonormal SH without the Condon-Shortley phase, flat index
 *     i = l*l + l + m, N bands (l = 0..N-1), 1 <= N <= SHG_MAX_BANDS;
 *   - lighting coefficients describe incident radiance over the whole sphere
 *     (no horizon clipping);
 *   - a one-sided light emits toward its right-hand (Newell) normal, i.e. on
 *     the side from which its vertices appear counter-clockwise.
 *
 * Precision: the lights, points and grid nodes, the float64 outputs and the
 * arithmetic that makes them are IEEE double: float32 loses every digit on
 * small lights (MATH.md 7.1); double costs about 2x in SIMD width on CPU,
 * which we accept. float32 appears in exactly these places:
 *   - grid sampling's float32 outputs (SHG_OUT_COEFFS_F32,
 *     SHG_OUT_COEFFS_F32_CHANGE) store float32, each value the float64 result
 *     rounded once, unless the grid carries a float32 node copy
 *     (shg_grid_desc.nodes_f32);
 *   - with that copy, those outputs and SHG_OUT_RADIANCE_CHANGE accumulate in
 *     float32 (trilinear and hermite, conditions per output), within
 *     SHG_F32_ACCUMULATION_GAMMA and SHG_F32_CHANGE_GAMMA of the float64
 *     results; the radiance they add to stays float64;
 *   - occlusion (shg_scene, shg_occluded, shg_shadowed_transfer*): the BVH and
 *     the ray-triangle tests are float32, relative to the scene's centre;
 *     positions, transfer rows and everything else stay double.
 */
#ifndef SHGRAD_H
#define SHGRAD_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define SHG_VERSION_STRING "0.1.0"
#define SHG_MAX_BANDS 16

typedef enum shg_status {
    SHG_OK = 0,
    SHG_ERR_INVALID_ARGUMENT = 1, /* bad shape, size, NaN/Inf, order out of range */
    SHG_ERR_INVALID_POLYGON = 2,  /* degenerate, non-planar or too few vertices */
    SHG_ERR_OUT_OF_MEMORY = 3,
    SHG_ERR_CANCELLED = 4,        /* shg_job_cancel() was called during the work */
    SHG_ERR_UNSUPPORTED_ISA = 5,  /* a forced SIMD path this CPU cannot run */
    SHG_ERR_INTERNAL = 6,
    SHG_ERR_INVALID_SPHERE = 7    /* a sphere light's centre, radius or radiance is not usable */
} shg_status;

typedef enum shg_isa {
    SHG_ISA_AUTO = -1,
    SHG_ISA_SCALAR = 0,
    SHG_ISA_AVX2 = 1,   /* AVX2 + FMA, 4 doubles per lane group */
    SHG_ISA_AVX512 = 2, /* AVX-512F, 8 doubles per lane group */
    SHG_ISA_COUNT = 3
} shg_isa;

/* Detail of the last error on this thread (never NULL; "" when none). */
const char *shg_last_error_message(void);

/* Name of an ISA ("scalar", "avx2", "avx512"); NULL when out of range. */
const char *shg_isa_name(shg_isa isa);
/* Nonzero when this CPU and OS can run the ISA's code path. */
int shg_isa_supported(shg_isa isa);
/* The path used for SHG_ISA_AUTO: the best supported one, unless the
 * environment variable SHGRAD_ISA (scalar | avx2 | avx512) forces one. */
shg_isa shg_isa_default(void);

/* ---------------------------------------------------------------- lights */

/* Opaque, immutable once created; safe to share between threads. */
typedef struct shg_lightset shg_lightset;

/*
 * Creates a light set from P planar polygons.
 *   vertices   : n_vertices * 3 doubles, xyz of each vertex, polygons stored
 *                one after the other;
 *   counts     : n_polygons vertex counts (each >= 3, sum == n_vertices);
 *   radiance   : n_polygons * 3 doubles, RGB radiance (finite);
 *   two_sided  : n_polygons bytes (0 = one-sided), or NULL for all one-sided.
 * Validates every polygon: finite coordinates of magnitude <= 1e12, nonzero
 * area, planarity within 1e-6 of its size. On failure returns
 * SHG_ERR_INVALID_POLYGON and the message names the polygon index.
 * P = 0 is allowed (an empty set lights nothing).
 */
shg_status shg_lightset_create(const double *vertices, size_t n_vertices,
                               const int32_t *counts, size_t n_polygons,
                               const double *radiance, const uint8_t *two_sided,
                               shg_lightset **out);
void shg_lightset_destroy(shg_lightset *lights);
size_t shg_lightset_polygon_count(const shg_lightset *lights);

/*
 * Appends S sphere lights (Blender point lights) to a light set; every entry
 * point that takes the set then evaluates its spheres as well as its polygons.
 * Call it right after shg_lightset_create, before the set is shared with other
 * threads or evaluated: it is the one call that changes a set, and it is not
 * safe against concurrent use of the same set.
 *   centres  : S * 3 doubles, finite, magnitude <= 1e12;
 *   radii    : S doubles, finite, 0 <= r <= 1e12;
 *   radiance : S * 3 doubles, RGB radiance (finite, |.| <= 1e30);
 *   soft     : S bytes (nonzero = soft), or NULL for all hard.
 * A receiver x sees centre c at d = |c - x| in direction w = (c - x)/d:
 *   hard (soft = 0, a uniform sphere: Cycles' point light with Soft Falloff
 *     off): radiance L on the cap sin(alpha) = r/d about w; a receiver inside
 *     or on the sphere (d <= r) gets L from every direction (band 0 only:
 *     4 pi L Y_00, gradient 0);
 *   soft (Cycles' default "Soft Falloff"): the disk of radius r facing the
 *     receiver, its directions carrying radiance L / cos(theta) (theta from
 *     w): the profile L / t on the cap tan(beta) = r/d; no inside case.
 * Radius 0 contributes nothing (a delta light is the caller's business: give
 * it a tiny radius), nor does a sphere at a receiver closer than 1e-150 to its
 * centre (except the inside of a hard sphere). The gradient of a hard sphere
 * grows like 1/sqrt(d - r) just outside it (the cap's rim), and is finite.
 *   cones    : NULL (no sphere has a cone), or S * 11 doubles per sphere:
 *              M (3x3, row-major), cos_half, smooth: spot lights.
 * A spot light is its sphere times Cycles' spot attenuation (kernel/light/spot.h),
 * taken at the direction from the centre (Cycles: per sampled point of the
 * disk; the difference is O(r/d)):
 *     a(x) = smoothstep((z - cos_half) * smooth),  z = -q_z / |q|,  q = M (x - c),
 *     smoothstep(u) = 0 (u <= 0), u^2 (3 - 2u) (0 < u < 1), 1 (u >= 1),
 * M the inverse of the light's world matrix's linear part (it shines along its
 * local -Z), cos_half = cos(spot_size / 2), smooth = 1 / ((1 - cos_half) *
 * spot_blend); smooth = +inf (blend 0; also any smooth >= 1e100) is a hard
 * edge: a = 1 where z > cos_half, else 0, with gradient 0 (the discontinuity is
 * the caller's). Coefficients a S, gradients a grad S + S grad a, grad a =
 * smoothstep'(u) smooth grad z, grad z = -M^T (e_z/|q| - q q_z/|q|^3). Inside a
 * hard sphere (d <= r) there is no attenuation (a = 1, as Cycles). A receiver
 * with |q|^2 <= 1e-300 (M scaled so that its largest entry is in [1, 2); at
 * the centre or in a singular M's null space) gets a = 0. A sphere with
 * cos_half <= -1 (-inf included) has no cone: a = 1 exactly, its M and smooth
 * not read. Otherwise M's entries must be finite and not all zero,
 * cos_half <= 1, smooth > 0 (+inf allowed); NaN is refused.
 * On failure nothing is appended; SHG_ERR_INVALID_SPHERE names the sphere's
 * index in this call's arrays (SHG_ERR_INVALID_ARGUMENT: NULL arrays or a
 * NULL set). S = 0 does nothing. Factored evaluation (shg_eval_nodes_factored)
 * applies its radiance rule to spheres too.
 */
shg_status shg_lightset_add_spheres(shg_lightset *lights, const double *centres, const double *radii,
                                    const double *radiance, const uint8_t *soft, size_t n_spheres,
                                    const double *cones);
/* Spheres in the set (all of them, radius 0 included). */
size_t shg_lightset_sphere_count(const shg_lightset *lights);

/* ------------------------------------------------------------------ jobs */

/*
 * Progress and cancellation shared between the thread doing the work and
 * any other thread. Zero-initialise (shg_job_init) before use; the caller
 * owns the memory. progress counts finished points out of total.
 */
typedef struct shg_job {
    volatile int64_t progress;
    volatile int64_t total;
    volatile int32_t cancel;
    int32_t reserved_;
} shg_job;

void shg_job_init(shg_job *job);
void shg_job_cancel(shg_job *job);
int64_t shg_job_progress(const shg_job *job);

/* ------------------------------------------------------------ evaluation */

/*
 * For n_points points (n_points * 3 doubles, xyz) writes the SH lighting
 * coefficients summed over all lights (polygons, then spheres), each weighted
 * by its RGB radiance:
 *   coeffs : n_points * N*N * 3 doubles, layout [point][coefficient][rgb];
 *   grads  : n_points * N*N * 3 * 3 doubles, layout [point][coefficient][rgb][xyz]
 *            (d/dx, d/dy, d/dz of each coefficient), or NULL to skip them
 *            (about half the work).
 * n_threads <= 0 means one per CPU. isa selects the SIMD path
 * (SHG_ISA_AUTO for shg_isa_default()). job may be NULL.
 * Results are deterministic: the same bits for any thread count.
 * On SHG_ERR_CANCELLED the output arrays hold partial results.
 */
shg_status shg_eval(const shg_lightset *lights, const double *points, size_t n_points,
                    int n_bands, double *coeffs, double *grads,
                    int n_threads, shg_isa isa, shg_job *job);

/*
 * shg_eval written straight into a grid's node blocks (the layout of
 * shg_grid_desc below), for building and incrementally updating grids:
 * point p's row is nodes + p * node_stride; its 3*N*N values go to block 0
 * ([rgb][coefficient]) and, with with_grads, d/dx, d/dy, d/dz to blocks
 * 1..3 (block b at + b * block_stride). accumulate = 0 stores them,
 * nonzero adds them to what the rows hold (old + new, one rounding: the
 * same bits as evaluating with shg_eval and adding). Nothing else of a row
 * is written. stats (3 doubles, or NULL): max over the block-0 entries
 * written of |old entry|, |evaluated value| and |new entry|. sq_norms
 * (n_points * 4 * 3 * N doubles, or NULL): the sum of squares over band l's
 * 2l+1 coefficients of what is written or added, per point, block (0 value,
 * 1..3 gradient), channel and band, is added to
 * sq_norms[((p * 4 + b) * 3 + ch) * N + l] (a caller's bound on how far an
 * update moved each node).
 * node_stride >= (with_grads ? 4 : 1) * block_stride, block_stride >= 3*N*N.
 * On SHG_ERR_CANCELLED some rows hold the new values and some the old: a
 * caller that must keep its grid intact on cancel evaluates into a copy.
 */
shg_status shg_eval_nodes(const shg_lightset *lights, const double *points, size_t n_points, int n_bands,
                          double *nodes, size_t node_stride, size_t block_stride, int with_grads, int accumulate,
                          double stats[3], double *sq_norms, int n_threads, shg_isa isa, shg_job *job);

/*
 * shg_eval_nodes for lights whose radiance lies along colour factors: every
 * polygon's and sphere's radiance is zero in channels n_fac..2 (1 <= n_fac <= 3; else
 * SHG_ERR_INVALID_ARGUMENT naming the polygon or sphere), its channel j standing for the
 * colour (mix[0 * n_fac + j], mix[1 * n_fac + j], mix[2 * n_fac + j]). Channel j of
 * what is evaluated is stored to fac_nodes (point p's row at p * fac_node_stride >=
 * 4 * block_stride, blocks as in nodes; channels j < n_fac of blocks 0..3 only), and nodes, stats and sq_norms get the RGB change,
 * channel c = sum_j mix[c * n_fac + j] x channel j. A light edit evaluates its changed
 * polygons so (a moved light: one factor, its colour), keeping the change aside at a
 * third of the size for shading it (shg_interp_sample, SHG_OUT_RADIANCE_CHANGE) and spending a
 * third of the per-node work of three channels.
 */
shg_status shg_eval_nodes_factored(const shg_lightset *lights, const double *points, size_t n_points, int n_bands,
                                   double *nodes, size_t node_stride, size_t block_stride, int with_grads,
                                   int accumulate, double stats[3], double *sq_norms, double *fac_nodes,
                                   size_t fac_node_stride, const double *mix, int n_fac, int n_threads, shg_isa isa,
                                   shg_job *job);

/* ------------------------------------------------------ grid sampling */

/*
 * A context for grid sampling (shg_interp_sample): the worker count, the SIMD
 * path, the job of the calls made with it, and scratch memory those calls
 * reuse (grown when a call needs more and kept until shg_context_destroy, so
 * a call allocates nothing once the context has grown to its size). Opaque.
 *
 * Thread safety: a context is used by ONE calling thread at a time (the
 * scratch and the job belong to the call in progress): give each thread that
 * samples grids its own context. Different contexts may be used at the same
 * time from different threads. The work of one call still runs on the
 * context's n_threads workers.
 */
typedef struct shg_context shg_context;

/*
 * n_threads <= 0 means one per CPU. isa selects the SIMD path; SHG_ISA_AUTO
 * is shg_isa_default(), read now (SHGRAD_ISA included). Fails with
 * SHG_ERR_UNSUPPORTED_ISA when this CPU or build cannot run the path, and
 * SHG_ERR_OUT_OF_MEMORY; *out is NULL then.
 */
shg_status shg_context_create(int n_threads, shg_isa isa, shg_context **out);
void shg_context_destroy(shg_context *ctx); /* NULL: nothing */
/* The job (progress, cancellation) of the calls made with ctx from now on, or
 * NULL for none. The caller keeps the job alive while a call uses it. */
void shg_context_set_job(shg_context *ctx, shg_job *job);
shg_job *shg_context_job(const shg_context *ctx);
int shg_context_threads(const shg_context *ctx); /* as given to shg_context_create */
shg_isa shg_context_isa(const shg_context *ctx); /* the path chosen (never SHG_ISA_AUTO) */

typedef enum shg_interp_method {
    SHG_INTERP_TRILINEAR = 0, /* values only, 8 corners */
    SHG_INTERP_HERMITE = 1,   /* tricubic Hermite from values + gradients (MATH.md 4.3 variant A) */
    SHG_INTERP_HERMITE_FD = 2 /* + cross-derivatives xy, xz, yz, xyz (variant B) */
} shg_interp_method;

/*
 * A regular grid of nodes lo + (i, j, k) * spacing, i < shape[0] etc., of
 * which only some are stored (a sparse grid: only the corners of cells that
 * hold receivers). node_slot[(i * shape[1] + j) * shape[2] + k] is the node's
 * row in `nodes`, or -1 when it was not evaluated. Each stored node holds
 * `blocks` consecutive blocks of `block_stride` doubles, each starting with
 * 3*N*N values channel-major ([rgb][coefficient], so that the fused PRT
 * contraction runs over contiguous coefficients) and padded (the padding is
 * never read into results; a stride that is a multiple of 8 lets every SIMD
 * path keep a point's accumulators in registers):
 *   block 0 the value, 1..3 d/dx, d/dy, d/dz, and with blocks == 8 also
 *   4..7 the cross-derivatives d2/dxdy, d2/dxdz, d2/dydz, d3/dxdydz.
 * A grid whose channels are colour factors (a light edit's change,
 * shg_eval_nodes_factored's fac_nodes) has the same layout; the change outputs
 * below read its first n_mix channels only.
 */
typedef struct shg_grid_desc {
    double lo[3];
    double spacing[3];
    int32_t shape[3];         /* nodes per axis, each >= 2 */
    const int32_t *node_slot; /* shape[0]*shape[1]*shape[2] entries */
    const double *nodes;      /* n_nodes * blocks * block_stride */
    size_t n_nodes;
    size_t block_stride;      /* >= 3*N*N */
    int n_bands;
    int blocks;               /* 1 (values only), 4 or 8 */
    /* Optional (NULL: none): a float32 copy of the value and gradient blocks,
     * n_nodes * min(blocks, 4) * block_stride_f32 floats in the same layout,
     * block_stride_f32 a multiple of SHG_F32_BLOCK_ALIGN holding every value
     * the call reads. Read only by the outputs SHG_OUT_COEFFS_F32,
     * SHG_OUT_COEFFS_F32_CHANGE and SHG_OUT_RADIANCE_CHANGE, under the
     * conditions their doc blocks give, which then accumulate in float32
     * (twice the lanes per instruction) within the bounds below; every other
     * output ignores it, and the float64 results keep their bits. */
    const float *nodes_f32;
    size_t block_stride_f32;
} shg_grid_desc;

/* float32 node copies: block strides in multiples of this many floats (one
 * AVX-512 vector), and the bound of their accumulation error relative to the
 * corner magnitude (SHG_OUT_COEFFS_F32): 40 roundings of 2^-24 (32
 * multiply-adds of the eight corners' four blocks, the copy, the weight, the
 * mix), gamma_40 = 40u/(1-40u). */
#define SHG_F32_BLOCK_ALIGN 16
#define SHG_F32_ACCUMULATION_GAMMA 2.3841915e-06
/* ... and of the float32 change added to fused radiance (SHG_OUT_RADIANCE_CHANGE):
 * the weight, transfer and node roundings and the 25 + 32 multiply-adds of N <= 16
 * bands' active coefficients stay below gamma_(256 + 32 + 8), rounded up. */
#define SHG_F32_CHANGE_GAMMA 1.7644e-05

/* Points per block of interleaved transfer rows (SHG_TRANSFER_INTERLEAVED). */
#define SHG_TRANSFER_LANES 8

/*
 * Outputs of shg_interp_sample. Each call interpolates the grid's
 * coefficients L_i,c(p) (coefficient i < N*N, channel c) at every point it
 * works on and hands them to ONE output, an shg_interp_output: its kind and
 * the plain struct of that kind (the doc block of each says what it writes,
 * the array layout and its rules). A new output is a new kind.
 *
 * Rules shared by the kinds that have them:
 *   ranges, n_ranges: NULL (with n_ranges = 0; more is refused): every point
 *     0..n_points-1; else n_ranges pairs [ranges[2r], ranges[2r+1]),
 *     ascending, disjoint and within n_points (else SHG_ERR_INVALID_ARGUMENT
 *     naming "point range r"): only those points are read and written
 *     (n_ranges = 0: none). What redoes the cells a light edit changed, in
 *     place.
 *   rows (fused radiance): rows[p] (< n_points, else SHG_ERR_INVALID_ARGUMENT
 *     naming it) is the radiance row of point p, or rows = NULL: row p. Points
 *     can then be given in cell order (much faster) and the results land in
 *     the caller's order (rows should be a permutation of 0..n_points-1).
 */
typedef enum shg_interp_output_kind {
    SHG_OUT_COEFFS = 0,            /* float64 coefficients (shg_out_coeffs) */
    SHG_OUT_RADIANCE = 1,          /* fused PRT radiance, stored or accumulated (shg_out_radiance) */
    SHG_OUT_RADIANCE_CHANGE = 2,   /* fused radiance of colour factors, mixed and added (shg_out_radiance_change) */
    SHG_OUT_COEFFS_F32 = 3,        /* float32 coefficients into a caller's layout (shg_out_coeffs_f32) */
    SHG_OUT_COEFFS_F32_CHANGE = 4  /* a float32 change mixed and added there (shg_out_coeffs_f32_change) */
} shg_interp_output_kind;

/*
 * SHG_OUT_COEFFS: the interpolated coefficients of every point,
 *   coeffs : n_points * N*N * 3 doubles, layout [point][coefficient][rgb].
 */
typedef struct shg_out_coeffs {
    double *coeffs;
} shg_out_coeffs;

/*
 * The transfer vector t(p) that the fused outputs contract each point's
 * coefficients with, of Nt = bands bands (0: the grid's N; 1..N: Nt*Nt
 * coefficients, contracted with each channel's first Nt*Nt: diffuse shading at
 * its own order on a grid that glossy receivers need at more bands):
 *   SHG_TRANSFER_ROWS: data is [point][coefficient], n_points * Nt*Nt doubles.
 *   SHG_TRANSFER_INTERLEAVED: data is interleaved in blocks of
 *     L = SHG_TRANSFER_LANES points, point p's coefficient i at
 *     data[(p / L * Nt*Nt + i) * L + p % L] (ceil(n_points / L) * Nt*Nt * L
 *     doubles): the SIMD lanes read it as it lies, with no transpose (a third
 *     of a light edit's shading otherwise), and points never share a transfer
 *     vector (bits may differ from the row form's where rows repeat).
 *   SHG_TRANSFER_NORMALS: unshadowed diffuse receivers, the vector made from
 *     each point's unit normal (normals: n_points * 3 doubles, |n|^2 within
 *     1e-6 of 1, else SHG_ERR_INVALID_ARGUMENT naming it) instead of read:
 *       t_i = band_weights[l] * Y_lm(normals[p])   (i = l*l + l + m, l < Nt)
 *     band_weights: N finite doubles, e.g. lambda_l / pi, the clamped-cosine
 *     factors. Saves the n_points * N*N transfer array; bands whose weight is
 *     0 cost nothing.
 * Points of one cell with bitwise the same row (ROWS) or normal (NORMALS) share
 * the contraction with the cell's corners (a flat receiver); their bits do not
 * depend on it.
 */
typedef enum shg_transfer_kind {
    SHG_TRANSFER_ROWS = 0,
    SHG_TRANSFER_INTERLEAVED = 1,
    SHG_TRANSFER_NORMALS = 2
} shg_transfer_kind;

typedef struct shg_transfer {
    shg_transfer_kind kind;
    int bands;                  /* Nt: 0 (the grid's N) or 1..N */
    const double *data;         /* ROWS, INTERLEAVED */
    const double *normals;      /* NORMALS */
    const double *band_weights; /* NORMALS */
} shg_transfer;

/*
 * SHG_OUT_RADIANCE: fused PRT shading, the interpolated coefficients never
 * stored: for each point p (of the ranges)
 *   radiance[rows[p]][c] = albedo[p][c] * sum_i t_i(p) L_i,c(p)
 * or, with accumulate nonzero, += (the value added to what the row holds).
 *   albedo, radiance : n_points * 3 doubles;
 *   rows, ranges     : as above (no other radiance row is written, nothing of
 *                      the points outside the ranges is read).
 * A range that begins and ends where the points' grid cell changes (a run of
 * whole cells, points in cell order) gets the bits a call without ranges gives
 * those points; other ranges agree with it to rounding (points may take
 * another lane path).
 */
typedef struct shg_out_radiance {
    shg_transfer transfer;
    const double *albedo;
    double *radiance;
    const int64_t *rows;
    int accumulate;
    const int64_t *ranges;
    size_t n_ranges;
} shg_out_radiance;

/*
 * SHG_OUT_RADIANCE_CHANGE: SHG_OUT_RADIANCE for a grid whose channels are
 * colour factors, added to the radiance instead of stored: for each point p
 * (of the ranges)
 *   radiance[rows[p]][c] += albedo[p][c] * sum_j mix[c * n_mix + j] * R_j(p)
 * where R_j(p) = sum_i t_i(p) L_i,j(p) is the fused form on the grid's channel
 * j < n_mix (1..3; the other channels are not read). What shades a light
 * edit's change: the change of one light's polygons (or of several of one
 * colour) is that colour times one channel of geometry, so the work is a third
 * of a full shade. mix: 3 * n_mix finite doubles. transfer, albedo, radiance,
 * rows and ranges as SHG_OUT_RADIANCE.
 * float32: with grid->nodes_f32 (the change's float32 copy, its block stride
 * >= N*N), n_mix = 1, SHG_TRANSFER_INTERLEAVED and trilinear or hermite, the
 * sums run in float32 lanes (twice as many per instruction), groups of lanes
 * in one cell at a time (the others, and the ragged ends, in float64): each
 * point's added radiance in channel c is then within
 *   SHG_F32_CHANGE_GAMMA * |albedo[p][c] mix[c]| * sum_l |t_l(p)| * B_l
 * of the float64 one, |t_l| the 2-norm of its transfer's band l and B_l the
 * largest over the cell's corners of |value_l| + sum over axes of
 * spacing/3 * |d/d axis_l| of the change (the bound an edit's bookkeeping
 * already has). A point's bits then depend on its lane group, whose width is
 * the path's float32 vector: they may differ between SIMD paths.
 */
typedef struct shg_out_radiance_change {
    shg_transfer transfer;
    const double *albedo;
    double *radiance;
    const int64_t *rows;
    const double *mix;
    int n_mix;
    const int64_t *ranges;
    size_t n_ranges;
} shg_out_radiance_change;

/*
 * SHG_OUT_COEFFS_F32: the coefficients written as float32 straight into a
 * caller's layout (e.g. a GPU texture): point p's coefficient i < n_coeffs of
 * channel ch (0..2) goes to
 *   out[p * point_stride + ch * chan_stride + i],
 * nothing else of `out` is written. n_coeffs <= N*N keeps the first bands (a
 * lower order); chan_stride >= n_coeffs and point_stride >= 2 * chan_stride +
 * n_coeffs (nothing overlaps). Each value is the float64 coefficient
 * SHG_OUT_COEFFS gives, rounded once to float32.
 *   add_rows, n_add_rows, addend: points carrying a float64 addend (e.g. the
 *     exact corrections of stiff cells): for the points add_rows[0..n_add_rows)
 *     (strictly ascending indices below n_points; n_add_rows = 0: none), each
 *     value written is (interpolated coefficient + addend[p][i][ch]) in
 *     float64, rounded once to float32. addend: n_points * N*N * 3 doubles,
 *     [point][coefficient][rgb]; only the listed points' rows are read.
 *   ranges: as above; only those points are written.
 *   row_sumsq (n_points doubles, or NULL): row_sumsq[p] is set to the sum of
 *     squares of the float32 values written, for each point written.
 * float32 accumulation: with grid->nodes_f32 (block stride >= 3*N*N) and
 * trilinear or hermite (hermite_fd keeps float64), the sums run in float32
 * from the copy: each channel's written coefficient vector (its first
 * n_coeffs) is then within SHG_F32_ACCUMULATION_GAMMA * max over the cell's
 * corners of (|value| + sum over axes of spacing/3 * |d/d axis|) (trilinear:
 * |value|; 2-norms over those coefficients) of the float64 one (addends are
 * added in float64 before the one rounding).
 */
typedef struct shg_out_coeffs_f32 {
    float *out;
    size_t point_stride, chan_stride, n_coeffs;
    const int64_t *add_rows;
    size_t n_add_rows;
    const double *addend;
    const int64_t *ranges;
    size_t n_ranges;
    double *row_sumsq;
} shg_out_coeffs_f32;

/*
 * SHG_OUT_COEFFS_F32_CHANGE: SHG_OUT_COEFFS_F32's write for a grid whose
 * channels are colour factors (as SHG_OUT_RADIANCE_CHANGE), added to what
 * `out` holds: for each point p (of the ranges), each value becomes
 *   (float)((double)out[...] + sum_j mix[ch * n_mix + j] * L_i,j(p))
 * the texture rows a light edit's change reaches, at a third of the work of
 * rewriting them for one factor. mix: 3 * n_mix finite doubles, n_mix 1..3.
 * Layout, ranges and row_sumsq as SHG_OUT_COEFFS_F32.
 * float32 accumulation: with grid->nodes_f32 (block stride >= n_mix*N*N),
 * n_mix = 1 (more factors keep float64) and trilinear or hermite, the change
 * is summed in float32 and added in float32: within the bound of
 * SHG_OUT_COEFFS_F32's, in addition to the one rounding of the sum.
 */
typedef struct shg_out_coeffs_f32_change {
    float *out;
    size_t point_stride, chan_stride, n_coeffs;
    const double *mix;
    int n_mix;
    const int64_t *ranges;
    size_t n_ranges;
    double *row_sumsq;
} shg_out_coeffs_f32_change;

/* An output: the kind, and the member of `as` named after it. */
typedef struct shg_interp_output {
    shg_interp_output_kind kind;
    union {
        shg_out_coeffs coeffs;                       /* SHG_OUT_COEFFS */
        shg_out_radiance radiance;                   /* SHG_OUT_RADIANCE */
        shg_out_radiance_change radiance_change;     /* SHG_OUT_RADIANCE_CHANGE */
        shg_out_coeffs_f32 coeffs_f32;               /* SHG_OUT_COEFFS_F32 */
        shg_out_coeffs_f32_change coeffs_f32_change; /* SHG_OUT_COEFFS_F32_CHANGE */
    } as;
} shg_interp_output;

/*
 * Interpolates the grid with `method` at n_points points (n_points * 3
 * doubles, xyz; only the points an output's ranges name are read) into the
 * output `out`, on ctx's workers and SIMD path, reusing its scratch
 * (SHG_ERR_OUT_OF_MEMORY when it cannot grow). ctx's job (or none) counts the
 * points worked on and may cancel the call: then SHG_ERR_CANCELLED and the
 * output holds partial results.
 * Points must lie in the grid's box (to 1e-9 of a cell) and in cells whose
 * 8 corners are stored; otherwise SHG_ERR_INVALID_ARGUMENT names the first
 * (the output's contents are then unspecified). The method must be supported
 * by `blocks` (trilinear: any; hermite: >= 4; hermite_fd: 8). Any other bad
 * argument (a NULL array the output needs, an unknown kind, a bad stride)
 * is SHG_ERR_INVALID_ARGUMENT naming it, before anything is written.
 * Determinism: the same bits for any thread count and for a context new or
 * reused; the paths with fused multiply-adds (avx2, avx512) give the same
 * bits as each other (except SHG_OUT_RADIANCE_CHANGE's float32 lanes, above),
 * and the scalar path, whose multiply-adds are unfused, agrees with them to
 * rounding.
 */
shg_status shg_interp_sample(shg_context *ctx, const shg_grid_desc *grid, const double *points, size_t n_points,
                             shg_interp_method method, const shg_interp_output *out);

/* ------------------------------------------------------- occlusion */

/*
 * An occlusion scene: triangles in a 4-wide BVH (float32 relative to the
 * scene's centre, watertight ray-triangle test), for shadow rays and the
 * shadowed diffuse transfer. Opaque, immutable once created; safe to share
 * between threads. Built on the calling thread (about 1 s per 1 M triangles).
 */
typedef struct shg_scene shg_scene;

/*
 * vertices  : n_vertices * 3 doubles (finite, magnitude <= 1e12);
 * triangles : n_triangles * 3 int32 vertex indices (each in 0..n_vertices-1).
 * n_triangles = 0 is refused (an empty scene occludes nothing: use the
 * unshadowed transfer). Degenerate (zero-area) triangles are accepted and
 * can never be hit. Errors name the first bad vertex or triangle.
 */
shg_status shg_scene_create(const double *vertices, size_t n_vertices, const int32_t *triangles,
                            size_t n_triangles, shg_scene **out);
void shg_scene_destroy(shg_scene *scene);
size_t shg_scene_triangle_count(const shg_scene *scene);
/* Bounds of the triangles, the centre the float coordinates are relative to,
 * and the tree's size (any pointer may be NULL). */
shg_status shg_scene_info(const shg_scene *scene, double lo[3], double hi[3], double centre[3], size_t *n_nodes,
                          size_t *n_leaves, int *depth);

/*
 * For n_rays rays o + t d (origins, directions: n_rays * 3 doubles; d need
 * not be unit, t is in units of |d|) writes hits_out[i] = 1 when some
 * triangle is hit at t in (tnear[i], tfar[i]], else 0. tnear/tfar may be NULL
 * (0 and +inf). Any-hit traversal: stops at the first hit found. The answer
 * is that of the float32 ray (o - centre, d) rounded once, so it is the same
 * for any thread count. progress counts rays.
 */
shg_status shg_occluded(const shg_scene *scene, const double *origins, const double *directions,
                        const double *tnear, const double *tfar, size_t n_rays, uint8_t *hits_out,
                        int n_threads, shg_job *job);

/*
 * Shadowed diffuse transfer (MATH.md 5.1) of n_points receivers
 * (positions, normals: n_points * 3 doubles; normals need not be unit but
 * must be nonzero), albedo not applied:
 *   transfer_out[p][i] = (1/pi) int Y_i(w) V(x_p, w) max(0, n_p.w) dw,
 * n_points * N*N doubles, the same normalisation as the unshadowed
 * diffuse_transfer_vectors (lambda_l Y_i(n) / pi) to which it reduces when
 * nothing is hit.
 * Rays: rays_per_point cosine-weighted directions per receiver from the
 * Hammersley set (u1 = (k + 1/2)/R, u2 = radical inverse of k), toroidally
 * shifted per receiver by a hash of seed and the bits of its position and
 * normal (deterministic, independent of order, subsets and thread count).
 * Estimator: (1/R) sum of Y_i over the visible rays, or, when fewer rays are
 * occluded than visible, the exact unshadowed transfer minus (1/R) sum over
 * the occluded rays (exact for an unoccluded receiver).
 * Self-intersection: each ray starts at x + delta n with
 *   delta = offset_scale * 2^-15 * max(|x - centre|_inf, extent / 16),
 * where centre and extent (largest side) are the scene's bounds: 256 float
 * ulps of the coordinates the tracer works with (offset_scale 1 is the
 * default; 0 starts on the surface). progress counts receivers.
 * ends: NULL (every ray traced to infinity), or where rays end, as scenes
 * of their own whose triangles count only when met from their front (their
 * winding's side). ends->surfaces: the lights' surfaces, wound to face where
 * they emit (a two-sided light: both windings); a ray's visibility ends
 * where it first meets one: occluders count only short of that point (by a
 * relative 2^-10, so geometry coplanar with a light never shadows it), as
 * Cycles' shadow rays end at the light. ends->mounts / mount_backs: slabs
 * round lights mounted on a surface just behind them (a panel under a
 * ceiling, a strip on a wall), as the slab's near face (in the light's
 * plane, widened) and its far face (just past the mounting surface, facing
 * the same way). A ray that meets a near face before any light surface is
 * occluded by what lies short of the face; past it, an occluder inside the
 * slab is the mounting, which never shadows its light (the ray is
 * visible); past an empty slab the ray goes on. A ray meeting nothing is
 * traced to infinity (world light).
 * ends->emitters: the surfaces of lights that are geometry too (emitting
 * faces of meshes, which in Cycles stop every other light's shadow rays),
 * wound likewise, ending rays met from the front as `surfaces` do; a ray
 * meeting one from behind (where no winding faces it: a one-sided emitter's
 * back) is occluded there. through_out (NULL: not wanted): the part of
 * transfer_out carried by the visible rays that end on one of them,
 *   through_out[p][i] = (1/R) sum of Y_i over those rays
 * (n_points * N*N doubles): what the emitters hide of every light but
 * themselves.
 * Deterministic: the same bits for any thread count.
 */
typedef struct shg_light_ends {
    const shg_scene *surfaces;    /* the lights' own surfaces, or NULL */
    const shg_scene *mounts;      /* the mounting slabs' near faces, or NULL */
    const shg_scene *mount_backs; /* their far faces (with mounts, else NULL) */
    const shg_scene *emitters;    /* surfaces of lights that are also occluders, or NULL */
} shg_light_ends;

shg_status shg_shadowed_transfer(const shg_scene *scene, const shg_light_ends *ends, const double *positions,
                                 const double *normals, size_t n_points, int n_bands, int rays_per_point,
                                 uint64_t seed, double offset_scale, double *transfer_out, double *through_out,
                                 uint8_t *codes_out, int n_threads, shg_job *job);

/*
 * codes_out (NULL: not wanted) above: each ray's outcome, 2 bits a ray (0
 * occluded, 1 visible, 2 visible through an emitter; ray k in bits 2(k%4) of
 * byte k/4), (rays_per_point + 3) / 4 bytes a receiver.
 *
 * shg_shadowed_transfer_update: the rows shg_shadowed_transfer gives for
 * `ends`, from the rows and codes of an earlier call with the same scene,
 * receivers, bands, rays, seed and offset whose ends differed only inside the
 * n_boxes boxes (lo xyz, hi xyz): only the rays that meet a box (from x itself,
 * as shg_transfer_rays_meet_boxes tests them; every ray of a receiver inside
 * one) are traced again, and a receiver any of whose rays changed outcome gets
 * its rows summed anew from its codes: the same bits as a fresh call.
 * transfer_inout, through_inout (NULL when the earlier call had none) and
 * codes_inout are updated in place; changed_out[p]: 0 where no ray of p met
 * a box, 1 where some did but none changed outcome, 2 where one changed (its
 * rows summed anew). On error or cancel they may be partly updated: pass
 * copies.
 */
shg_status shg_shadowed_transfer_update(const shg_scene *scene, const shg_light_ends *ends, const double *positions,
                                        const double *normals, size_t n_points, int n_bands, int rays_per_point,
                                        uint64_t seed, double offset_scale, const double *boxes, size_t n_boxes,
                                        double *transfer_inout, double *through_inout, uint8_t *codes_inout,
                                        uint8_t *changed_out, int n_threads, shg_job *job);

/*
 * For incremental updates: mask_out[p] = 1 when one of the rays that
 * shg_shadowed_transfer shoots from receiver p (same rays_per_point and seed;
 * from x itself, t >= 0) meets one of the n_boxes boxes (n_boxes * 6 doubles,
 * lo xyz then hi xyz), or p lies inside one. A receiver with mask 0 cannot
 * see a change of the triangles inside those boxes.
 */
shg_status shg_transfer_rays_meet_boxes(const double *positions, const double *normals, size_t n_points,
                                        int rays_per_point, uint64_t seed, const double *boxes, size_t n_boxes,
                                        uint8_t *mask_out, int n_threads, shg_job *job);

/* -------------------------------------------------------- lobe set data */

/* The nested zonal lobe directions (band l uses the first 2l+1 of them) and
 * the ZH->SH matrices A_l = (2l+1)/(4 pi) inv(M_l), M_l[d][m] = Y_lm(w_d),
 * exposed so that tests can recompute their conditioning independently. */
size_t shg_lobe_count(void);                          /* 2*SHG_MAX_BANDS-1 */
void shg_lobe_directions(double *out);                /* shg_lobe_count()*3 */
/* Copies A_l, (2l+1)^2 doubles, row = m+l (coefficient), column = lobe. */
shg_status shg_zh2sh_matrix(int band, double *out, size_t out_len);

#ifdef __cplusplus
}
#endif
#endif /* SHGRAD_H */
