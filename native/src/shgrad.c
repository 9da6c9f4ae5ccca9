/*
 * shgrad.c - the C API: validation, light preparation, ISA dispatch, the
 * parallel loop over point blocks. The maths lives in kernel_impl.h.
 */
#include "shgrad.h"
#include "kernel.h"
#include "platform.h"
#include "threadpool.h"
#include "grid_locate.h"
#include "bvh.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Coordinates beyond this are refused: squared distances must stay far from
 * overflow, and no Blender scene is larger (its own clip limit is ~1e7). */
#define SHG_MAX_COORD 1e12
/* Radiance beyond this is refused: products with solid angles must not overflow. */
#define SHG_MAX_RADIANCE 1e30
/* A polygon whose vertices leave its best plane by more than this fraction
 * of its size is not planar; the boundary formulas need a planar light. */
#define SHG_PLANARITY_TOL 1e-6
/* Area below this fraction of size^2 is a degenerate (zero-area) polygon. */
#define SHG_AREA_TOL 1e-13

/* ------------------------------------------------------------- errors */

static SHG_THREAD_LOCAL char g_error[512];

static shg_status fail(shg_status status, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(g_error, sizeof g_error, fmt, ap);
    va_end(ap);
    return status;
}

const char *shg_last_error_message(void) { return g_error; }

/* ---------------------------------------------------------------- ISA */

static const shg_kernel *kernel_for(shg_isa isa) {
    switch (isa) {
    case SHG_ISA_SCALAR: return &shg_kernel_scalar;
#if defined(SHG_HAVE_X86_KERNELS)
    case SHG_ISA_AVX2: return &shg_kernel_avx2;
    case SHG_ISA_AVX512: return &shg_kernel_avx512;
#endif
    default: return NULL;
    }
}

const char *shg_isa_name(shg_isa isa) {
    static const char *names[SHG_ISA_COUNT] = {"scalar", "avx2", "avx512"};
    return isa >= 0 && isa < SHG_ISA_COUNT ? names[isa] : NULL;
}

shg_isa shg_isa_default(void) {
    const char *forced = getenv("SHGRAD_ISA");
    if (forced && *forced) {
        for (int i = 0; i < SHG_ISA_COUNT; i++)
            if (strcmp(forced, shg_isa_name((shg_isa)i)) == 0 && shg_isa_supported((shg_isa)i)) return (shg_isa)i;
        /* An unknown or unsupported forced path falls back to the automatic
         * choice; the binding reports the variable's value so it is seen. */
    }
    for (int i = SHG_ISA_COUNT - 1; i > 0; i--)
        if (kernel_for((shg_isa)i) && shg_isa_supported((shg_isa)i)) return (shg_isa)i;
    return SHG_ISA_SCALAR;
}

/* The kernel of a requested path (SHG_ISA_AUTO: the default one). */
static shg_status pick_kernel(shg_isa isa, const shg_kernel **out) {
    if (isa == SHG_ISA_AUTO) isa = shg_isa_default();
    *out = kernel_for(isa);
    if (!*out || !shg_isa_supported(isa))
        return fail(SHG_ERR_UNSUPPORTED_ISA, "SIMD path %s is not available on this CPU or build",
                    shg_isa_name(isa) ? shg_isa_name(isa) : "(unknown)");
    return SHG_OK;
}

/* Resets a job's counters for n units of work; SHG_ERR_CANCELLED if it was cancelled already. */
static shg_status job_begin(shg_job *job, size_t n) {
    if (!job) return SHG_OK;
    shg_atomic_store64(&job->progress, 0);
    shg_atomic_store64(&job->total, (int64_t)n);
    return shg_atomic_load32(&job->cancel) ? fail(SHG_ERR_CANCELLED, "cancelled") : SHG_OK;
}

/* Workers for n_tasks tasks: the request (<= 0: one per CPU), capped by the pool and the tasks. */
static int worker_count(int requested, size_t n_tasks) {
    int n = requested > 0 ? requested : shg_cpu_count();
    if (n > shg_pool_max_workers()) n = shg_pool_max_workers();
    if ((size_t)n > n_tasks) n = (int)n_tasks;
    return n < 1 ? 1 : n;
}

/* ------------------------------------------------------------- lights */

static int finite_within(double v, double limit) { return isfinite(v) && fabs(v) <= limit; }

/* Validates polygon `index` and returns its unit normal and size (largest
 * distance from vertex 0). */
static shg_status check_polygon(const double *p, int E, size_t index, double normal[3], double *size) {
    double nx = 0, ny = 0, nz = 0, diam = 0;
    for (int i = 0; i < E; i++)
        for (int k = 0; k < 3; k++)
            if (!finite_within(p[3 * i + k], SHG_MAX_COORD))
                return fail(SHG_ERR_INVALID_POLYGON,
                            "polygon %zu: vertex %d coordinate %g is not finite or exceeds %g in magnitude",
                            index, i, p[3 * i + k], SHG_MAX_COORD);
    /* Newell normal about vertex 0 (translation-safe: offsets first). */
    for (int i = 1; i + 1 < E; i++) {
        const double ax = p[3 * i] - p[0], ay = p[3 * i + 1] - p[1], az = p[3 * i + 2] - p[2];
        const double bx = p[3 * i + 3] - p[0], by = p[3 * i + 4] - p[1], bz = p[3 * i + 5] - p[2];
        nx += ay * bz - az * by;
        ny += az * bx - ax * bz;
        nz += ax * by - ay * bx;
    }
    for (int i = 1; i < E; i++) {
        const double dx = p[3 * i] - p[0], dy = p[3 * i + 1] - p[1], dz = p[3 * i + 2] - p[2];
        const double d = sqrt(dx * dx + dy * dy + dz * dz);
        if (d > diam) diam = d;
    }
    const double area2 = sqrt(nx * nx + ny * ny + nz * nz); /* twice the area */
    if (!(diam > 1e-100) || !(area2 > 2.0 * SHG_AREA_TOL * diam * diam))
        return fail(SHG_ERR_INVALID_POLYGON, "polygon %zu has zero area (degenerate: size %g, area %g)", index,
                    diam, 0.5 * area2);
    normal[0] = nx / area2;
    normal[1] = ny / area2;
    normal[2] = nz / area2;
    for (int i = 1; i < E; i++) {
        const double off = (p[3 * i] - p[0]) * normal[0] + (p[3 * i + 1] - p[1]) * normal[1] +
                           (p[3 * i + 2] - p[2]) * normal[2];
        if (fabs(off) > SHG_PLANARITY_TOL * diam)
            return fail(SHG_ERR_INVALID_POLYGON,
                        "polygon %zu is not planar: vertex %d lies %g off its plane (tolerance %g); "
                        "triangulate it first",
                        index, i, fabs(off), SHG_PLANARITY_TOL * diam);
    }
    *size = diam;
    return SHG_OK;
}

/* Pieces a polygon of E vertices is cut into (fans sharing vertex 0). */
static size_t piece_count(int E) {
    if (E <= SHG_PIECE_MAX) return 1;
    return (size_t)((E - 2 + (SHG_PIECE_MAX - 3)) / (SHG_PIECE_MAX - 2));
}

shg_status shg_lightset_create(const double *vertices, size_t n_vertices, const int32_t *counts,
                               size_t n_polygons, const double *radiance, const uint8_t *two_sided,
                               shg_lightset **out) {
    if (!out) return fail(SHG_ERR_INVALID_ARGUMENT, "out is NULL");
    *out = NULL;
    if (n_polygons && (!counts || !radiance))
        return fail(SHG_ERR_INVALID_ARGUMENT, "counts and radiance must not be NULL");
    if (n_vertices && !vertices) return fail(SHG_ERR_INVALID_ARGUMENT, "vertices is NULL");
    size_t total = 0, n_pieces = 0, piece_verts = 0;
    for (size_t i = 0; i < n_polygons; i++) {
        if (counts[i] < 3)
            return fail(SHG_ERR_INVALID_POLYGON, "polygon %zu has %d vertices (a polygon needs at least 3)", i,
                        (int)counts[i]);
        total += (size_t)counts[i];
        if (total > n_vertices)
            return fail(SHG_ERR_INVALID_ARGUMENT, "counts add up to more than the %zu vertices given (at polygon %zu)",
                        n_vertices, i);
        const size_t np = piece_count(counts[i]);
        n_pieces += np;
        piece_verts += (size_t)counts[i] + 2 * (np - 1);
        for (int k = 0; k < 3; k++)
            if (!finite_within(radiance[3 * i + k], SHG_MAX_RADIANCE))
                return fail(SHG_ERR_INVALID_POLYGON, "polygon %zu: radiance[%d] = %g is not finite or exceeds %g", i, k,
                            radiance[3 * i + k], SHG_MAX_RADIANCE);
    }
    if (total != n_vertices)
        return fail(SHG_ERR_INVALID_ARGUMENT, "counts add up to %zu but %zu vertices were given", total, n_vertices);

    shg_lightset *ls = calloc(1, sizeof *ls);
    if (!ls) return fail(SHG_ERR_OUT_OF_MEMORY, "out of memory creating a light set");
    ls->pieces = calloc(n_pieces ? n_pieces : 1, sizeof *ls->pieces);
    ls->verts = malloc((piece_verts ? piece_verts : 1) * 3 * sizeof(double));
    if (!ls->pieces || !ls->verts) {
        shg_lightset_destroy(ls);
        return fail(SHG_ERR_OUT_OF_MEMORY, "out of memory creating a light set of %zu polygons", n_polygons);
    }
    ls->n_polygons = n_polygons;
    const double *src = vertices;
    double *dst = ls->verts;
    shg_piece *pc = ls->pieces;
    for (size_t i = 0; i < n_polygons; i++) {
        const int E = counts[i];
        double normal[3], size = 0.0;
        shg_status st = check_polygon(src, E, i, normal, &size);
        if (st != SHG_OK) {
            shg_lightset_destroy(ls);
            return st;
        }
        /* Fan pieces: vertex 0 followed by a run of consecutive vertices,
         * each run starting where the previous one ended. */
        int start = 1;
        do {
            int stop = start + SHG_PIECE_MAX - 2; /* last vertex index of this run */
            if (E <= SHG_PIECE_MAX || stop > E - 1) stop = E - 1;
            const int count = 1 + (stop - start + 1);
            memcpy(dst, src, 3 * sizeof(double));
            memcpy(dst + 3, src + 3 * start, (size_t)(count - 1) * 3 * sizeof(double));
            pc->verts = dst;
            pc->count = count;
            pc->polygon = (int32_t)i;
            pc->two_sided = two_sided ? (two_sided[i] != 0) : 0;
            memcpy(pc->normal, normal, sizeof normal);
            pc->safe_offset = size;
            memcpy(pc->rgb, radiance + 3 * i, 3 * sizeof(double));
            dst += 3 * count;
            pc++;
            start = stop;
        } while (start < E - 1);
        src += 3 * (size_t)E;
    }
    ls->n_pieces = (size_t)(pc - ls->pieces);
    *out = ls;
    return SHG_OK;
}

void shg_lightset_destroy(shg_lightset *ls) {
    if (!ls) return;
    free(ls->pieces);
    free(ls->verts);
    free(ls->spheres);
    free(ls);
}

size_t shg_lightset_polygon_count(const shg_lightset *ls) { return ls ? ls->n_polygons : 0; }
size_t shg_lightset_sphere_count(const shg_lightset *ls) { return ls ? ls->n_spheres : 0; }

/* The sphere kernel's per-band constants (sphere_impl.h): the cap integral's polynomial
 * I_l(1 - eps) = sum_k (-1)^k C(l,k) C(l+k,k) eps^(k+1) / (2^k (k+1)) (from
 * P_l(1 - e) = 2F1(-l, l+1; 1; e/2); the integer products are exact in double). */
static void fill_sphere_consts(shg_sphere_consts *sc) {
    memset(sc, 0, sizeof *sc);
    for (int l = 0; l < SHG_MAX_BANDS; l++) {
        double cl = 1.0, clk = 1.0; /* C(l, k), C(l + k, k) */
        for (int k = 0; k <= l; k++) {
            if (k > 0) {
                cl = cl * (l - k + 1) / k;
                clk = clk * (l + k) / k;
            }
            sc->series[l][k] = (k % 2 ? -1.0 : 1.0) * (cl * clk) / (ldexp(1.0, k) * (k + 1));
        }
    }
    for (int l = 0; l <= SHG_MAX_BANDS; l++) {
        sc->inv_2lp1[l] = 1.0 / (2.0 * l + 1.0);
        sc->j_a[l] = (2.0 * l + 1.0) / (l + 1.0);
        sc->j_b[l] = l / (l + 1.0);
    }
}

shg_status shg_lightset_add_spheres(shg_lightset *ls, const double *centres, const double *radii,
                                    const double *radiance, const uint8_t *soft, size_t n_spheres,
                                    const double *cones) {
    if (!ls) return fail(SHG_ERR_INVALID_ARGUMENT, "lights is NULL");
    if (n_spheres == 0) return SHG_OK;
    if (!centres || !radii || !radiance)
        return fail(SHG_ERR_INVALID_ARGUMENT, "centres, radii and radiance must not be NULL");
    if (n_spheres > (SIZE_MAX / sizeof(shg_sphere)) - ls->n_spheres || ls->n_spheres + n_spheres > INT32_MAX)
        return fail(SHG_ERR_INVALID_ARGUMENT, "too many spheres (%zu + %zu)", ls->n_spheres, n_spheres);
    for (size_t i = 0; i < n_spheres; i++) {
        for (int k = 0; k < 3; k++)
            if (!finite_within(centres[3 * i + k], SHG_MAX_COORD))
                return fail(SHG_ERR_INVALID_SPHERE, "sphere %zu: centre coordinate %d = %g is not finite or exceeds %g",
                            i, k, centres[3 * i + k], SHG_MAX_COORD);
        if (!finite_within(radii[i], SHG_MAX_COORD) || radii[i] < 0.0)
            return fail(SHG_ERR_INVALID_SPHERE, "sphere %zu: radius %g is not a finite number in [0, %g]", i, radii[i],
                        SHG_MAX_COORD);
        for (int k = 0; k < 3; k++)
            if (!finite_within(radiance[3 * i + k], SHG_MAX_RADIANCE))
                return fail(SHG_ERR_INVALID_SPHERE, "sphere %zu: radiance[%d] = %g is not finite or exceeds %g", i, k,
                            radiance[3 * i + k], SHG_MAX_RADIANCE);
        if (!cones) continue;
        const double *cn = cones + 11 * i;
        if (isnan(cn[9]) || cn[9] > 1.0)
            return fail(SHG_ERR_INVALID_SPHERE, "sphere %zu: cone cos_half = %g is not in [-1, 1] (<= -1: no cone)",
                        i, cn[9]);
        if (cn[9] <= -1.0) continue; /* no cone: M and smooth are not read */
        double mmax = 0.0;
        for (int k = 0; k < 9; k++) {
            if (!isfinite(cn[k]))
                return fail(SHG_ERR_INVALID_SPHERE, "sphere %zu: cone matrix entry %d (row %d, column %d) = %g is not finite",
                            i, k, k / 3, k % 3, cn[k]);
            mmax = fmax(mmax, fabs(cn[k]));
        }
        if (mmax == 0.0) return fail(SHG_ERR_INVALID_SPHERE, "sphere %zu: cone matrix is zero", i);
        if (!(cn[10] > 0.0))
            return fail(SHG_ERR_INVALID_SPHERE, "sphere %zu: cone smooth = %g is not > 0 (+inf: a hard edge)", i, cn[10]);
    }
    shg_sphere *sp = realloc(ls->spheres, (ls->n_spheres + n_spheres) * sizeof *sp);
    if (!sp) return fail(SHG_ERR_OUT_OF_MEMORY, "out of memory adding %zu spheres", n_spheres);
    ls->spheres = sp;
    for (size_t i = 0; i < n_spheres; i++) {
        shg_sphere *q = sp + ls->n_spheres + i;
        memcpy(q->centre, centres + 3 * i, 3 * sizeof(double));
        q->radius = radii[i] == 0.0 ? 0.0 : radii[i]; /* (-0.0 -> 0) */
        memcpy(q->rgb, radiance + 3 * i, 3 * sizeof(double));
        q->soft = soft ? (soft[i] != 0) : 0;
        q->index = (int32_t)(ls->n_spheres + i);
        q->cone = SHG_CONE_NONE;
        q->pad_ = 0;
        memset(q->m, 0, sizeof q->m);
        q->cos_half = -1.0;
        q->smooth = 0.0;
        const double *cn = cones ? cones + 11 * i : NULL;
        if (cn && cn[9] > -1.0) {
            /* M scaled by a power of two (exact; z and grad z are invariant under M -> t M, t > 0),
             * so that q = M (x - c) neither overflows nor underflows for any finite M */
            double mmax = 0.0;
            for (int k = 0; k < 9; k++) mmax = fmax(mmax, fabs(cn[k]));
            int e;
            (void)frexp(mmax, &e); /* mmax = f 2^e, f in [0.5, 1) */
            for (int k = 0; k < 9; k++) q->m[k] = ldexp(cn[k], 1 - e);
            q->cos_half = cn[9];
            q->cone = cn[10] >= SHG_SPOT_SMOOTH_HARD ? SHG_CONE_HARD : SHG_CONE_SMOOTH;
            q->smooth = q->cone == SHG_CONE_SMOOTH ? cn[10] : 0.0;
        }
    }
    ls->n_spheres += n_spheres;
    fill_sphere_consts(&ls->sphere_consts);
    return SHG_OK;
}

/* --------------------------------------------------------------- jobs */

void shg_job_init(shg_job *job) { memset(job, 0, sizeof *job); }
void shg_job_cancel(shg_job *job) { shg_atomic_store32(&job->cancel, 1); }
int64_t shg_job_progress(const shg_job *job) { return shg_atomic_load64(&job->progress); }

/* --------------------------------------------------------- evaluation */

typedef struct eval_ctx {
    const shg_kernel *kernel;
    const shg_lightset *lights;
    const double *points;
    size_t n_points;
    size_t n_blocks;
    int n_bands;
    shg_eval_dest dest;    /* stats: per worker, in stats_all */
    double *stats_all;     /* 8 doubles per worker (3 used: a cache line each), or NULL */
    double *scratch;       /* one accumulator area per worker */
    size_t scratch_stride; /* doubles */
    shg_job *job;
    volatile int64_t next_block;
} eval_ctx;

static void eval_worker(void *arg, int worker) {
    eval_ctx *ctx = arg;
    double *acc = ctx->scratch + (size_t)worker * ctx->scratch_stride;
    const size_t width = (size_t)ctx->kernel->width;
    shg_eval_dest dest = ctx->dest;
    dest.stats = ctx->stats_all ? ctx->stats_all + 8 * (size_t)worker : NULL;
    for (;;) {
        if (ctx->job && shg_atomic_load32(&ctx->job->cancel)) return;
        const int64_t b = shg_atomic_add64(&ctx->next_block, 1) - 1;
        if ((size_t)b >= ctx->n_blocks) return;
        const size_t first = (size_t)b * width;
        ctx->kernel->eval_block(ctx->lights, ctx->points, ctx->n_points, first, ctx->n_bands, &dest, acc);
        if (ctx->job) {
            const size_t done = first + width > ctx->n_points ? ctx->n_points - first : width;
            shg_atomic_add64(&ctx->job->progress, (int64_t)done);
        }
    }
}

/* The checks and the parallel loop shared by shg_eval and shg_eval_nodes;
 * stats (or NULL) receives the maxima of the workers' dest stats. */
static shg_status eval_common(const shg_lightset *lights, const double *points, size_t n_points, int n_bands,
                              const shg_eval_dest *dest, double stats[3], int n_threads, shg_isa isa,
                              shg_job *job) {
    if (!lights) return fail(SHG_ERR_INVALID_ARGUMENT, "lights is NULL");
    if (n_bands < 1 || n_bands > SHG_MAX_BANDS)
        return fail(SHG_ERR_INVALID_ARGUMENT, "order %d is out of range: the number of SH bands must be 1..%d",
                    n_bands, SHG_MAX_BANDS);
    if (n_points && !points) return fail(SHG_ERR_INVALID_ARGUMENT, "points must not be NULL");
    const shg_kernel *kernel;
    shg_status picked = pick_kernel(isa, &kernel);
    if (picked != SHG_OK) return picked;
    for (size_t i = 0; i < 3 * n_points; i++)
        if (!finite_within(points[i], SHG_MAX_COORD))
            return fail(SHG_ERR_INVALID_ARGUMENT, "points[%zu, %d] = %g is not finite or exceeds %g in magnitude",
                        i / 3, (int)(i % 3), points[i], SHG_MAX_COORD);
    if (stats) stats[0] = stats[1] = stats[2] = 0.0;
    if (job_begin(job, n_points) != SHG_OK) return SHG_ERR_CANCELLED;
    if (n_points == 0) return SHG_OK;

    eval_ctx ctx;
    memset(&ctx, 0, sizeof ctx);
    ctx.kernel = kernel;
    ctx.lights = lights;
    ctx.points = points;
    ctx.n_points = n_points;
    ctx.n_blocks = (n_points + (size_t)kernel->width - 1) / (size_t)kernel->width;
    ctx.n_bands = n_bands;
    ctx.dest = *dest;
    ctx.job = job;
    n_threads = worker_count(n_threads, ctx.n_blocks);
    /* Round each worker's scratch to whole cache lines so workers never share one. */
    ctx.scratch_stride = (shg_acc_doubles(n_bands, kernel->width) + 7) & ~(size_t)7;
    ctx.scratch = shg_aligned_alloc((ctx.scratch_stride + 8) * (size_t)n_threads * sizeof(double));
    if (!ctx.scratch) return fail(SHG_ERR_OUT_OF_MEMORY, "out of memory for %d worker scratch areas", n_threads);
    if (stats) {
        ctx.stats_all = ctx.scratch + ctx.scratch_stride * (size_t)n_threads;
        memset(ctx.stats_all, 0, 8 * (size_t)n_threads * sizeof(double));
    }

    shg_pool_run(n_threads, eval_worker, &ctx);
    if (stats)
        for (int w = 0; w < n_threads; w++)
            for (int k = 0; k < 3; k++)
                if (ctx.stats_all[8 * w + k] > stats[k]) stats[k] = ctx.stats_all[8 * w + k];
    shg_aligned_free(ctx.scratch);
    if (job && shg_atomic_load32(&job->cancel)) return fail(SHG_ERR_CANCELLED, "cancelled");
    return SHG_OK;
}

shg_status shg_eval(const shg_lightset *lights, const double *points, size_t n_points, int n_bands,
                    double *coeffs, double *grads, int n_threads, shg_isa isa, shg_job *job) {
    if (n_points && !coeffs) return fail(SHG_ERR_INVALID_ARGUMENT, "points and coeffs must not be NULL");
    shg_eval_dest dest;
    memset(&dest, 0, sizeof dest);
    dest.coeffs = coeffs;
    dest.grads = grads;
    dest.with_grad = grads != NULL;
    return eval_common(lights, points, n_points, n_bands, &dest, NULL, n_threads, isa, job);
}

/* A grid's node rows as the kernel's destination (shg_eval_nodes' checks), into *dest. */
static shg_status nodes_dest(size_t n_points, int n_bands, double *nodes, size_t node_stride, size_t block_stride,
                             int with_grads, int accumulate, double *sq_norms, shg_eval_dest *dest) {
    if (n_points && !nodes) return fail(SHG_ERR_INVALID_ARGUMENT, "nodes must not be NULL");
    if (n_bands >= 1 && n_bands <= SHG_MAX_BANDS && block_stride < (size_t)(3 * n_bands * n_bands))
        return fail(SHG_ERR_INVALID_ARGUMENT, "block stride %zu is below 3*N*N = %d", block_stride,
                    3 * n_bands * n_bands);
    if (block_stride > SIZE_MAX / 4 || node_stride < (with_grads ? 4 : 1) * block_stride)
        return fail(SHG_ERR_INVALID_ARGUMENT, "node stride %zu is below the %d block(s) of %zu written", node_stride,
                    with_grads ? 4 : 1, block_stride);
    memset(dest, 0, sizeof *dest);
    dest->nodes = nodes;
    dest->node_stride = node_stride;
    dest->block_stride = block_stride;
    dest->with_grad = with_grads != 0;
    dest->accumulate = accumulate != 0;
    dest->sq_norms = sq_norms;
    return SHG_OK;
}

/* A colour-factor mix: 1..3 factors, 3 * n_mix finite doubles. */
static shg_status check_mix(const double *mix, int n_mix) {
    if (n_mix < 1 || n_mix > 3) return fail(SHG_ERR_INVALID_ARGUMENT, "n_mix = %d: the colour factors must be 1..3", n_mix);
    if (!mix) return fail(SHG_ERR_INVALID_ARGUMENT, "mix is NULL");
    for (int k = 0; k < 3 * n_mix; k++)
        if (!isfinite(mix[k]))
            return fail(SHG_ERR_INVALID_ARGUMENT, "mix[%d][%d] = %g is not finite", k / n_mix, k % n_mix, mix[k]);
    return SHG_OK;
}

shg_status shg_eval_nodes(const shg_lightset *lights, const double *points, size_t n_points, int n_bands,
                          double *nodes, size_t node_stride, size_t block_stride, int with_grads, int accumulate,
                          double stats[3], double *sq_norms, int n_threads, shg_isa isa, shg_job *job) {
    shg_eval_dest dest;
    const shg_status st = nodes_dest(n_points, n_bands, nodes, node_stride, block_stride, with_grads, accumulate,
                                     sq_norms, &dest);
    if (st != SHG_OK) return st;
    return eval_common(lights, points, n_points, n_bands, &dest, stats, n_threads, isa, job);
}

shg_status shg_eval_nodes_factored(const shg_lightset *lights, const double *points, size_t n_points, int n_bands,
                                   double *nodes, size_t node_stride, size_t block_stride, int with_grads,
                                   int accumulate, double stats[3], double *sq_norms, double *fac_nodes,
                                   size_t fac_node_stride, const double *mix, int n_fac, int n_threads, shg_isa isa,
                                   shg_job *job) {
    shg_status st = check_mix(mix, n_fac);
    if (st != SHG_OK) return st;
    if (n_points && !fac_nodes) return fail(SHG_ERR_INVALID_ARGUMENT, "fac_nodes must not be NULL");
    if (n_points && fac_nodes == nodes) return fail(SHG_ERR_INVALID_ARGUMENT, "fac_nodes must not be nodes");
    if (fac_node_stride < 4 * block_stride || block_stride > SIZE_MAX / 4)
        return fail(SHG_ERR_INVALID_ARGUMENT, "fac_node_stride %zu is below 4 blocks of %zu", fac_node_stride,
                    block_stride);
    if (lights)
        for (size_t p = 0; p < lights->n_pieces; p++)
            for (int c = n_fac; c < 3; c++)
                if (lights->pieces[p].rgb[c] != 0.0)
                    return fail(SHG_ERR_INVALID_ARGUMENT,
                                "polygon %d has radiance in channel %d, beyond the %d colour factor(s)",
                                lights->pieces[p].polygon, c, n_fac);
    if (lights)
        for (size_t k = 0; k < lights->n_spheres; k++)
            for (int c = n_fac; c < 3; c++)
                if (lights->spheres[k].rgb[c] != 0.0)
                    return fail(SHG_ERR_INVALID_ARGUMENT,
                                "sphere %d has radiance in channel %d, beyond the %d colour factor(s)",
                                lights->spheres[k].index, c, n_fac);
    shg_eval_dest dest;
    st = nodes_dest(n_points, n_bands, nodes, node_stride, block_stride, with_grads, accumulate, sq_norms, &dest);
    if (st != SHG_OK) return st;
    dest.fac_nodes = fac_nodes;
    dest.fac_node_stride = fac_node_stride;
    dest.mix = mix;
    dest.n_fac = n_fac;
    return eval_common(lights, points, n_points, n_bands, &dest, stats, n_threads, isa, job);
}

/* ------------------------------------------------------ interpolation */

#define SHG_INTERP_CHUNK 512 /* points per task: a few microseconds of work each */

struct shg_context {
    int n_threads;             /* as asked (<= 0: one per CPU) */
    shg_isa isa;               /* the path chosen */
    const shg_kernel *kernel;
    shg_job *job;              /* of the calls made now, or NULL */
    double *scratch;           /* the workers' areas: 64-byte aligned, scratch_cap doubles */
    size_t scratch_cap;
    size_t *chunk_first;       /* a range call's chunk table, chunk_cap entries each */
    uint32_t *chunk_count;
    size_t chunk_cap;
};

shg_status shg_context_create(int n_threads, shg_isa isa, shg_context **out) {
    if (!out) return fail(SHG_ERR_INVALID_ARGUMENT, "out is NULL");
    *out = NULL;
    const shg_kernel *kernel;
    const shg_isa chosen = isa == SHG_ISA_AUTO ? shg_isa_default() : isa;
    const shg_status st = pick_kernel(chosen, &kernel);
    if (st != SHG_OK) return st;
    shg_context *ctx = calloc(1, sizeof *ctx);
    if (!ctx) return fail(SHG_ERR_OUT_OF_MEMORY, "out of memory creating a context");
    ctx->n_threads = n_threads;
    ctx->isa = chosen;
    ctx->kernel = kernel;
    *out = ctx;
    return SHG_OK;
}

void shg_context_destroy(shg_context *ctx) {
    if (!ctx) return;
    shg_aligned_free(ctx->scratch);
    free(ctx->chunk_first);
    free(ctx->chunk_count);
    free(ctx);
}

void shg_context_set_job(shg_context *ctx, shg_job *job) {
    if (ctx) ctx->job = job;
}
shg_job *shg_context_job(const shg_context *ctx) { return ctx ? ctx->job : NULL; }
int shg_context_threads(const shg_context *ctx) { return ctx ? ctx->n_threads : 0; }
shg_isa shg_context_isa(const shg_context *ctx) { return ctx ? ctx->isa : SHG_ISA_SCALAR; }

/* At least `doubles` of scratch in ctx (its contents are not kept: every loop writes
 * before it reads, as with the fresh allocation each call once made). */
static shg_status context_scratch(shg_context *ctx, size_t doubles) {
    if (doubles <= ctx->scratch_cap) return SHG_OK;
    shg_aligned_free(ctx->scratch);
    ctx->scratch = doubles <= SIZE_MAX / sizeof(double) ? shg_aligned_alloc(doubles * sizeof(double)) : NULL;
    ctx->scratch_cap = ctx->scratch ? doubles : 0;
    return ctx->scratch ? SHG_OK : fail(SHG_ERR_OUT_OF_MEMORY, "out of memory for interpolation scratch");
}

/* A chunk table of at least n entries in ctx. */
static shg_status context_chunks(shg_context *ctx, size_t n) {
    if (n <= ctx->chunk_cap) return SHG_OK;
    free(ctx->chunk_first);
    free(ctx->chunk_count);
    ctx->chunk_first = n <= SIZE_MAX / sizeof(size_t) ? malloc(n * sizeof *ctx->chunk_first) : NULL;
    ctx->chunk_count = n <= SIZE_MAX / sizeof(size_t) ? malloc(n * sizeof *ctx->chunk_count) : NULL;
    if (!ctx->chunk_first || !ctx->chunk_count) {
        free(ctx->chunk_first);
        free(ctx->chunk_count);
        ctx->chunk_first = NULL;
        ctx->chunk_count = NULL;
        ctx->chunk_cap = 0;
        return fail(SHG_ERR_OUT_OF_MEMORY, "out of memory for %zu interpolation chunks", n);
    }
    ctx->chunk_cap = n;
    return SHG_OK;
}

typedef struct interp_ctx {
    const shg_kernel *kernel;
    const shg_grid_desc *grid;
    const double *points;
    size_t n_points, n_chunks;
    shg_interp_method method;
    double *coeffs;
    shg_radiance_out out;
    const double *transfer, *albedo;
    double *scratch;
    size_t scratch_stride;
    shg_job *job;
    const size_t *chunk_first; /* with point ranges: chunk c is chunk_first[c] .. + chunk_count[c] */
    const uint32_t *chunk_count;
    volatile int64_t next_chunk;
    volatile int64_t first_bad; /* lowest point index outside the stored cells, or INT64_MAX */
} interp_ctx;

static void interp_worker(void *arg, int worker) {
    interp_ctx *ctx = arg;
    for (;;) {
        if (ctx->job && shg_atomic_load32(&ctx->job->cancel)) return;
        const int64_t c = shg_atomic_add64(&ctx->next_chunk, 1) - 1;
        if ((size_t)c >= ctx->n_chunks) return;
        size_t first, count;
        if (ctx->chunk_first) {
            first = ctx->chunk_first[c];
            count = ctx->chunk_count[c];
        } else {
            first = (size_t)c * SHG_INTERP_CHUNK;
            count = first + SHG_INTERP_CHUNK > ctx->n_points ? ctx->n_points - first : SHG_INTERP_CHUNK;
        }
        const size_t bad = ctx->kernel->interp_range(ctx->grid, ctx->points, first, count, ctx->method, ctx->coeffs,
                                                     ctx->transfer, ctx->albedo, &ctx->out,
                                                     ctx->scratch + (size_t)worker * ctx->scratch_stride);
        if (bad != SIZE_MAX) {
            /* keep the lowest index: deterministic messages whatever the scheduling */
            int64_t cur = shg_atomic_load64(&ctx->first_bad);
            while ((int64_t)bad < cur && !shg_atomic_cas64(&ctx->first_bad, &cur, (int64_t)bad)) {
            }
        }
        if (ctx->job) shg_atomic_add64(&ctx->job->progress, (int64_t)count);
    }
}

static shg_status check_grid(const shg_grid_desc *g) {
    if (!g) return fail(SHG_ERR_INVALID_ARGUMENT, "grid is NULL");
    if (g->n_bands < 1 || g->n_bands > SHG_MAX_BANDS)
        return fail(SHG_ERR_INVALID_ARGUMENT, "grid order %d out of range 1..%d", g->n_bands, SHG_MAX_BANDS);
    if (g->blocks != 1 && g->blocks != 4 && g->blocks != 8)
        return fail(SHG_ERR_INVALID_ARGUMENT, "grid node blocks must be 1, 4 or 8 (got %d)", g->blocks);
    for (int a = 0; a < 3; a++) {
        if (g->shape[a] < 2) return fail(SHG_ERR_INVALID_ARGUMENT, "grid shape[%d] = %d: need >= 2 nodes", a, g->shape[a]);
        if (!(g->spacing[a] > 0) || !isfinite(g->spacing[a]) || !finite_within(g->lo[a], SHG_MAX_COORD))
            return fail(SHG_ERR_INVALID_ARGUMENT, "grid axis %d: bad origin %g or spacing %g", a, g->lo[a],
                        g->spacing[a]);
    }
    if (!g->node_slot || (g->n_nodes && !g->nodes)) return fail(SHG_ERR_INVALID_ARGUMENT, "grid arrays are NULL");
    if (g->block_stride < (size_t)3 * (size_t)g->n_bands * (size_t)g->n_bands)
        return fail(SHG_ERR_INVALID_ARGUMENT, "grid block stride %zu is below 3*N*N = %d", g->block_stride,
                    3 * g->n_bands * g->n_bands);
    if (g->nodes_f32 && (g->block_stride_f32 == 0 || g->block_stride_f32 % SHG_F32_BLOCK_ALIGN != 0))
        return fail(SHG_ERR_INVALID_ARGUMENT, "grid float32 block stride %zu is not a positive multiple of %d",
                    g->block_stride_f32, SHG_F32_BLOCK_ALIGN);
    return SHG_OK;
}

/* The points a call works on: [0, n_points), or the listed ranges of it. */
typedef struct point_ranges {
    const int64_t *bounds; /* NULL: all points; else [start, end) pairs, ascending, disjoint */
    size_t n;
} point_ranges;

/* An output's ranges (shgrad.h: NULL with n = 0 is every point; n = 0 otherwise none). */
static shg_status ranges_of(const int64_t *ranges, size_t n, point_ranges *pr) {
    if (!ranges && n) return fail(SHG_ERR_INVALID_ARGUMENT, "ranges is NULL");
    pr->bounds = ranges;
    pr->n = n;
    return SHG_OK;
}

#define FOR_EACH_POINT(pr, n_points, p)                                                                 \
    for (size_t r_ = 0, n_r_ = (pr).bounds ? (pr).n : 1; r_ < n_r_; r_++)                               \
        for (size_t p = (pr).bounds ? (size_t)(pr).bounds[2 * r_] : 0,                                  \
                    end_ = (pr).bounds ? (size_t)(pr).bounds[2 * r_ + 1] : (n_points);                  \
             p < end_; p++)

static shg_status check_ranges(const point_ranges *pr, size_t n_points, size_t *total) {
    *total = n_points;
    if (!pr->bounds) return SHG_OK;
    *total = 0;
    int64_t prev = 0;
    for (size_t r = 0; r < pr->n; r++) {
        const int64_t a = pr->bounds[2 * r], b = pr->bounds[2 * r + 1];
        if (a < prev || b < a || (uint64_t)b > (uint64_t)n_points)
            return fail(SHG_ERR_INVALID_ARGUMENT,
                        "point range %zu = [%lld, %lld) is not ascending, disjoint and within the %zu points", r,
                        (long long)a, (long long)b, n_points);
        *total += (size_t)(b - a);
        prev = b;
    }
    return SHG_OK;
}

/* What an output descriptor asks of the loops (interp_impl.h reads `out`): filled by
 * one prepare_* function per output kind, run by interp_run. */
typedef struct interp_plan {
    double *coeffs;          /* SHG_OUT_COEFFS, else NULL */
    const double *transfer;  /* fused: the caller's transfer rows, or NULL (made from normals) */
    const double *albedo;    /* fused */
    shg_radiance_out out;    /* fused radiance, or the float32 layout */
    point_ranges pr;
    int fused;
} interp_plan;

/* A fused output's transfer source. */
static shg_status prepare_transfer(const shg_transfer *t, const shg_grid_desc *g, size_t n_points,
                                   interp_plan *plan) {
    if (t->bands < 0 || t->bands > g->n_bands)
        return fail(SHG_ERR_INVALID_ARGUMENT, "transfer_bands = %d: must be 0 (the grid's) or 1..%d", t->bands,
                    g->n_bands);
    switch (t->kind) {
    case SHG_TRANSFER_ROWS:
    case SHG_TRANSFER_INTERLEAVED:
        if (n_points && !t->data) return fail(SHG_ERR_INVALID_ARGUMENT, "transfer data is NULL");
        plan->transfer = t->data;
        plan->out.transfer_lanes = t->kind == SHG_TRANSFER_INTERLEAVED ? SHG_TRANSFER_LANES : 0;
        break;
    case SHG_TRANSFER_NORMALS:
        if (n_points && (!t->normals || !t->band_weights))
            return fail(SHG_ERR_INVALID_ARGUMENT, "give normals and band_weights");
        plan->out.normals = t->normals;
        plan->out.band_weights = t->band_weights;
        break;
    default:
        return fail(SHG_ERR_INVALID_ARGUMENT, "transfer kind %d is unknown", (int)t->kind);
    }
    plan->out.transfer_bands = t->bands;
    return SHG_OK;
}

/* The fused outputs' radiance: albedo, radiance, rows, ranges. */
static shg_status prepare_fused(const shg_transfer *t, const double *albedo, double *radiance, const int64_t *rows,
                                const int64_t *ranges, size_t n_ranges, const shg_grid_desc *g, size_t n_points,
                                interp_plan *plan) {
    shg_status st = prepare_transfer(t, g, n_points, plan);
    if (st != SHG_OK || (st = ranges_of(ranges, n_ranges, &plan->pr)) != SHG_OK) return st;
    if (n_points && (!albedo || !radiance)) return fail(SHG_ERR_INVALID_ARGUMENT, "albedo and radiance must not be NULL");
    plan->fused = 1;
    plan->albedo = albedo;
    plan->out.radiance = radiance;
    plan->out.rows = rows;
    return SHG_OK;
}

/* The float32 outputs' layout (and the float32 node copy's stride, holding `values` per block). */
static shg_status prepare_f32(const shg_grid_desc *g, size_t n_points, float *out, size_t point_stride,
                              size_t chan_stride, size_t n_coeffs, size_t values, const int64_t *ranges,
                              size_t n_ranges, double *row_sumsq, interp_plan *plan) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands;
    if (n_coeffs < 1 || n_coeffs > nc)
        return fail(SHG_ERR_INVALID_ARGUMENT, "n_coeffs = %zu: need 1..N*N = %zu", n_coeffs, nc);
    if (chan_stride < n_coeffs)
        return fail(SHG_ERR_INVALID_ARGUMENT, "chan_stride %zu is below n_coeffs %zu (channels would overlap)",
                    chan_stride, n_coeffs);
    if (chan_stride > SIZE_MAX / 4 || point_stride < 2 * chan_stride + n_coeffs)
        return fail(SHG_ERR_INVALID_ARGUMENT,
                    "point_stride %zu is below 2*chan_stride + n_coeffs (points would overlap)", point_stride);
    if (n_points && !out) return fail(SHG_ERR_INVALID_ARGUMENT, "out is NULL");
    if (n_points && point_stride > SIZE_MAX / sizeof(float) / n_points)
        return fail(SHG_ERR_INVALID_ARGUMENT, "n_points * point_stride overflows");
    if (g->nodes_f32 && g->block_stride_f32 < values)
        return fail(SHG_ERR_INVALID_ARGUMENT, "grid float32 block stride %zu is below the %zu values read",
                    g->block_stride_f32, values);
    plan->out.coeffs_f32 = out;
    plan->out.f32_point_stride = point_stride;
    plan->out.f32_chan_stride = chan_stride;
    plan->out.f32_coeffs = n_coeffs;
    plan->out.f32_row_sumsq = row_sumsq;
    return ranges_of(ranges, n_ranges, &plan->pr);
}

static shg_status prepare_output(const shg_interp_output *o, shg_grid_desc *g, size_t n_points, interp_plan *plan) {
    const size_t nc = (size_t)g->n_bands * (size_t)g->n_bands;
    switch (o->kind) {
    case SHG_OUT_COEFFS: {
        if (n_points && !o->as.coeffs.coeffs) return fail(SHG_ERR_INVALID_ARGUMENT, "coeffs is NULL");
        plan->coeffs = o->as.coeffs.coeffs;
        return SHG_OK;
    }
    case SHG_OUT_RADIANCE: {
        const shg_out_radiance *r = &o->as.radiance;
        plan->out.accumulate = r->accumulate != 0;
        return prepare_fused(&r->transfer, r->albedo, r->radiance, r->rows, r->ranges, r->n_ranges, g, n_points,
                             plan);
    }
    case SHG_OUT_RADIANCE_CHANGE: {
        const shg_out_radiance_change *r = &o->as.radiance_change;
        shg_status st = check_mix(r->mix, r->n_mix);
        if (st != SHG_OK) return st;
        if (g->nodes_f32 && g->block_stride_f32 < nc)
            return fail(SHG_ERR_INVALID_ARGUMENT, "grid float32 block stride %zu is below N*N = %zu",
                        g->block_stride_f32, nc);
        plan->out.accumulate = 1;
        plan->out.mix = r->mix;
        plan->out.n_mix = r->n_mix;
        return prepare_fused(&r->transfer, r->albedo, r->radiance, r->rows, r->ranges, r->n_ranges, g, n_points,
                             plan);
    }
    case SHG_OUT_COEFFS_F32: {
        const shg_out_coeffs_f32 *f = &o->as.coeffs_f32;
        shg_status st = prepare_f32(g, n_points, f->out, f->point_stride, f->chan_stride, f->n_coeffs, 3 * nc,
                                    f->ranges, f->n_ranges, f->row_sumsq, plan);
        if (st != SHG_OK) return st;
        if (f->n_add_rows && (!f->add_rows || !f->addend))
            return fail(SHG_ERR_INVALID_ARGUMENT, "add_rows and addend are NULL");
        for (size_t k = 0; k < f->n_add_rows; k++)
            if (f->add_rows[k] < 0 || (size_t)f->add_rows[k] >= n_points ||
                (k && f->add_rows[k] <= f->add_rows[k - 1]))
                return fail(SHG_ERR_INVALID_ARGUMENT,
                            "add_rows[%zu] = %lld: rows must be ascending point indices below %zu", k,
                            (long long)f->add_rows[k], n_points);
        plan->out.addend = f->addend;
        plan->out.add_rows = f->n_add_rows ? f->add_rows : NULL;
        plan->out.n_add_rows = f->n_add_rows;
        return SHG_OK;
    }
    case SHG_OUT_COEFFS_F32_CHANGE: {
        const shg_out_coeffs_f32_change *f = &o->as.coeffs_f32_change;
        const shg_status st = check_mix(f->mix, f->n_mix);
        if (st != SHG_OK) return st;
        plan->out.mix = f->mix;
        plan->out.n_mix = f->n_mix;
        return prepare_f32(g, n_points, f->out, f->point_stride, f->chan_stride, f->n_coeffs,
                           (size_t)f->n_mix * nc, f->ranges, f->n_ranges, f->row_sumsq, plan);
    }
    default:
        return fail(SHG_ERR_INVALID_ARGUMENT, "output kind %d is unknown", (int)o->kind);
    }
}

/* The checks every output shares, then the parallel loop over chunks of points. */
static shg_status interp_run(shg_context *cx, const shg_grid_desc *grid, const double *points, size_t n_points,
                             shg_interp_method method, const interp_plan *plan) {
    shg_status st;
    size_t n_work;
    const point_ranges pr = plan->pr;
    if ((st = check_ranges(&pr, n_points, &n_work)) != SHG_OK) return st;
    if (method < SHG_INTERP_TRILINEAR || method > SHG_INTERP_HERMITE_FD)
        return fail(SHG_ERR_INVALID_ARGUMENT, "unknown interpolation method %d", (int)method);
    if ((method == SHG_INTERP_HERMITE && grid->blocks < 4) || (method == SHG_INTERP_HERMITE_FD && grid->blocks < 8))
        return fail(SHG_ERR_INVALID_ARGUMENT, "the grid lacks the derivatives this interpolation method needs");
    if (n_points && !points) return fail(SHG_ERR_INVALID_ARGUMENT, "points is NULL");
    const double *normals = plan->out.normals, *band_weights = plan->out.band_weights;
    if (plan->fused && !plan->transfer && band_weights) {
        for (int l = 0; l < grid->n_bands; l++)
            if (!isfinite(band_weights[l]))
                return fail(SHG_ERR_INVALID_ARGUMENT, "band_weights[%d] = %g is not finite", l, band_weights[l]);
        /* the basis is a polynomial in the normal's components: unit length
         * (to rounding) keeps it bounded; NaN fails the test too */
        int all_unit = 1;
        FOR_EACH_POINT(pr, n_points, p) {
            const double *n = normals + 3 * p, q = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
            all_unit &= fabs(q - 1.0) <= 1e-6;
        }
        if (!all_unit)
            FOR_EACH_POINT(pr, n_points, p) {
                const double *n = normals + 3 * p, q = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
                if (!(fabs(q - 1.0) <= 1e-6))
                    return fail(SHG_ERR_INVALID_ARGUMENT, "normals[%zu] = (%g, %g, %g) is not a unit vector", p, n[0],
                                n[1], n[2]);
            }
    }
    const int64_t *radiance_rows = plan->out.rows;
    if (plan->fused && radiance_rows)
        FOR_EACH_POINT(pr, n_points, p)
            if (radiance_rows[p] < 0 || (size_t)radiance_rows[p] >= n_points)
                return fail(SHG_ERR_INVALID_ARGUMENT, "radiance_rows[%zu] = %lld is not a row of the output", p,
                            (long long)radiance_rows[p]);
    shg_job *job = cx->job;
    if (job_begin(job, n_work) != SHG_OK) return SHG_ERR_CANCELLED;
    if (n_work == 0) return SHG_OK;
    const shg_kernel *kernel = cx->kernel;
    interp_ctx ctx;
    memset(&ctx, 0, sizeof ctx);
    ctx.kernel = kernel;
    ctx.grid = grid;
    ctx.points = points;
    ctx.n_points = n_points;
    ctx.n_chunks = (n_points + SHG_INTERP_CHUNK - 1) / SHG_INTERP_CHUNK;
    if (pr.bounds) {
        /* chunks that never straddle a range's end, cut where a whole-array call cuts (at
         * multiples of SHG_INTERP_CHUNK): the points of a run of whole cells then meet the
         * same chunk and lane boundaries, so get the same bits, as in that call */
        size_t n_chunks = 0;
        for (size_t r = 0; r < pr.n; r++) {
            const size_t a = (size_t)pr.bounds[2 * r], b = (size_t)pr.bounds[2 * r + 1];
            if (b > a) n_chunks += (b - 1) / SHG_INTERP_CHUNK - a / SHG_INTERP_CHUNK + 1;
        }
        if ((st = context_chunks(cx, n_chunks)) != SHG_OK) return st;
        size_t c = 0;
        for (size_t r = 0; r < pr.n; r++)
            for (size_t a = (size_t)pr.bounds[2 * r], b = (size_t)pr.bounds[2 * r + 1]; a < b;) {
                const size_t cut = (a / SHG_INTERP_CHUNK + 1) * SHG_INTERP_CHUNK, stop = cut < b ? cut : b;
                cx->chunk_first[c] = a;
                cx->chunk_count[c++] = (uint32_t)(stop - a);
                a = stop;
            }
        ctx.n_chunks = n_chunks;
        ctx.chunk_first = cx->chunk_first;
        ctx.chunk_count = cx->chunk_count;
    }
    ctx.method = method;
    ctx.coeffs = plan->coeffs;
    ctx.transfer = plan->transfer;
    ctx.albedo = plan->albedo;
    ctx.out = plan->out;
    ctx.job = job;
    ctx.first_bad = INT64_MAX;
    const int n_threads = worker_count(cx->n_threads, ctx.n_chunks);
    /* per worker: SHG_GROUP_MAX (4) points' accumulators (coefficients), or (fused,
     * interp_impl.h) the transfer of `width` points, a shared transfer vector
     * and its key (row or normal), and `width` radiances */
    {
        const size_t nc = (size_t)grid->n_bands * (size_t)grid->n_bands, lanes = (size_t)kernel->width;
        const size_t need = plan->fused ? nc * lanes + nc + (nc > 3 ? nc : 3) + 3 * lanes +
                                              (grid->nodes_f32 ? SHG_FUSED_F32_SCRATCH(nc) : 0)
                                        : 4 * (grid->block_stride > grid->block_stride_f32 ? grid->block_stride
                                                                                           : grid->block_stride_f32);
        /* (SHG_GROUP_MAX points of doubles, or of floats from the float32 copy) */
        ctx.scratch_stride = (need + 7) & ~(size_t)7;
    }
    if ((st = context_scratch(cx, ctx.scratch_stride * (size_t)n_threads)) != SHG_OK) return st;
    ctx.scratch = cx->scratch;
    shg_pool_run(n_threads, interp_worker, &ctx);
    if (ctx.first_bad != INT64_MAX) {
        /* Validation rides along with the work (a separate pass cost as much
         * as trilinear interpolation itself); the outputs are then invalid. */
        const size_t p = (size_t)ctx.first_bad;
        const double *x = points + 3 * p;
        double inv_spacing[3];
        grid_inv_spacing(grid, inv_spacing);
        grid_cell cell;
        if (!isfinite(x[0]) || !isfinite(x[1]) || !isfinite(x[2]))
            return fail(SHG_ERR_INVALID_ARGUMENT, "points[%zu] = (%g, %g, %g) is not finite", p, x[0], x[1], x[2]);
        if (grid_locate(grid, inv_spacing, x, &cell) == 1)
            return fail(SHG_ERR_INVALID_ARGUMENT, "points[%zu] = (%g, %g, %g) lies outside the grid", p, x[0], x[1],
                        x[2]);
        return fail(SHG_ERR_INVALID_ARGUMENT,
                    "points[%zu] = (%g, %g, %g) lies in a grid cell that was not evaluated (no receivers there at "
                    "build time)",
                    p, x[0], x[1], x[2]);
    }
    if (job && shg_atomic_load32(&job->cancel)) return fail(SHG_ERR_CANCELLED, "cancelled");
    return SHG_OK;
}

shg_status shg_interp_sample(shg_context *ctx, const shg_grid_desc *grid, const double *points, size_t n_points,
                             shg_interp_method method, const shg_interp_output *out) {
    if (!ctx) return fail(SHG_ERR_INVALID_ARGUMENT, "ctx is NULL");
    if (!grid) return fail(SHG_ERR_INVALID_ARGUMENT, "grid is NULL");
    if (!out) return fail(SHG_ERR_INVALID_ARGUMENT, "out (the output descriptor) is NULL");
    shg_grid_desc g = *grid;
    if (out->kind == SHG_OUT_COEFFS || out->kind == SHG_OUT_RADIANCE) {
        /* (outputs that never read the float32 copy) */
        g.nodes_f32 = NULL;
        g.block_stride_f32 = 0;
    }
    shg_status st = check_grid(&g);
    if (st != SHG_OK) return st;
    interp_plan plan;
    memset(&plan, 0, sizeof plan);
    if ((st = prepare_output(out, &g, n_points, &plan)) != SHG_OK) return st;
    return interp_run(ctx, &g, points, n_points, method, &plan);
}

/* ------------------------------------------------------------- lobes */

shg_status shg_zh2sh_matrix(int band, double *out, size_t out_len) {
    if (band < 0 || band >= SHG_MAX_BANDS)
        return fail(SHG_ERR_INVALID_ARGUMENT, "band %d out of range 0..%d", band, SHG_MAX_BANDS - 1);
    const size_t n = (size_t)(2 * band + 1) * (size_t)(2 * band + 1);
    if (!out || out_len < n) return fail(SHG_ERR_INVALID_ARGUMENT, "output for band %d needs %zu doubles", band, n);
    memcpy(out, shg_zh2sh_data + shg_zh2sh_offsets[band], n * sizeof(double));
    return SHG_OK;
}

/* ------------------------------------------- helpers for trace.c / bvh.c */

/* The occlusion code (bvh.c, trace.c) reports errors, begins jobs and sizes
 * its worker teams exactly like the entry points above. */
shg_status shg_fail_(shg_status status, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(g_error, sizeof g_error, fmt, ap);
    va_end(ap);
    return status;
}
shg_status shg_job_begin_(shg_job *job, size_t n) { return job_begin(job, n); }
int shg_worker_count_(int requested, size_t n_tasks) { return worker_count(requested, n_tasks); }
