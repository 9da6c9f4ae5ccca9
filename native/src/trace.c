/*
 * trace.c - occlusion rays against the BVH of bvh.h, and the fused shadowed
 * diffuse transfer (MATH.md 5.1) built on them.
 *
 * Precision: traversal and triangle test in float32 relative to the scene's
 * centre (bvh.h says why that keeps scenes far from the origin exact
 * enough); everything per receiver (directions, SH basis, sums) in double.
 * The answer of an occlusion query is a boolean fixed by the float triangle
 * test alone (boxes are conservative), so it does not depend on the tree's
 * shape, the traversal order or the thread count; the transfer sums each
 * receiver's rays in a fixed order, so its bits do not either.
 *
 * The traversal itself (trace_impl.h) is compiled per ISA: here for the
 * baseline (8-wide node tests as two SSE halves) and in trace_avx2.c with
 * AVX2; pick_occluded() chooses by shg_isa_default() (SHGRAD_ISA overrides).
 */
#include "bvh.h"
#include "platform.h"
#include "threadpool.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

/* Coordinates beyond this are refused (as for lights, shgrad.c). */
#define SHG_MAX_COORD 1e12
#define SHG_MAX_RAYS_PER_POINT (1 << 20)
/* Self-intersection offset of the fused transfer, in units of the larger of
 * |x - centre|_inf and SHG_OFFSET_FLOOR * extent (see shg_shadowed_transfer). */
#define SHG_OFFSET_REL 3.0517578125e-05 /* 2^-15: 256 float32 ulps */
#define SHG_OFFSET_FLOOR 0.0625

/* ------------------------------------------------------------- scenes */

static int finite_within(double v, double limit) { return isfinite(v) && fabs(v) <= limit; }

shg_status shg_scene_create(const double *vertices, size_t n_vertices, const int32_t *triangles, size_t n_triangles,
                            shg_scene **out) {
    if (!out) return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "out is NULL");
    *out = NULL;
    if (n_triangles == 0)
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT,
                         "an occlusion scene needs at least one triangle (with no occluders use the unshadowed "
                         "transfer)");
    if (!triangles) return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "triangles is NULL");
    if (n_vertices == 0 || !vertices) return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "vertices is empty or NULL");
    if (n_triangles > (size_t)INT32_MAX / 2 || n_vertices > (size_t)INT32_MAX)
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "too many triangles (%zu) or vertices (%zu)", n_triangles,
                         n_vertices);
    for (size_t i = 0; i < 3 * n_vertices; i++)
        if (!finite_within(vertices[i], SHG_MAX_COORD))
            return shg_fail_(SHG_ERR_INVALID_ARGUMENT,
                             "vertices[%zu, %d] = %g is not finite or exceeds %g in magnitude", i / 3, (int)(i % 3),
                             vertices[i], SHG_MAX_COORD);
    for (size_t i = 0; i < 3 * n_triangles; i++)
        if (triangles[i] < 0 || (size_t)triangles[i] >= n_vertices)
            return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "triangle %zu: vertex index %d is out of range 0..%zu", i / 3,
                             (int)triangles[i], n_vertices - 1);
    shg_scene *s = calloc(1, sizeof *s);
    if (!s) return shg_fail_(SHG_ERR_OUT_OF_MEMORY, "out of memory creating a scene");
    s->n_triangles = n_triangles;
    shg_status st = shg_bvh_build(s, vertices, triangles, n_triangles);
    if (st != SHG_OK) {
        free(s);
        return st;
    }
    *out = s;
    return SHG_OK;
}

void shg_scene_destroy(shg_scene *s) {
    if (!s) return;
    shg_bvh_free(s);
    free(s);
}

size_t shg_scene_triangle_count(const shg_scene *s) { return s ? s->n_triangles : 0; }

shg_status shg_scene_info(const shg_scene *s, double lo[3], double hi[3], double centre[3], size_t *n_nodes,
                          size_t *n_leaves, int *depth) {
    if (!s) return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "scene is NULL");
    for (int a = 0; a < 3; a++) {
        if (lo) lo[a] = s->lo[a];
        if (hi) hi[a] = s->hi[a];
        if (centre) centre[a] = s->centre[a];
    }
    if (n_nodes) *n_nodes = s->n_nodes;
    if (n_leaves) *n_leaves = s->n_groups;
    if (depth) *depth = s->depth;
    return SHG_OK;
}

/* ---------------------------------------------------------- one ray */

/* The traversal kernel per ISA (trace_impl.h): the baseline one compiled
 * here, the AVX2 one in trace_avx2.c with its own flags. Both read the same
 * tree and give the same answers (the answer is fixed by the float triangle
 * test; bvh.h), so the choice only changes the speed. */
#ifdef SHG_TRACE_STATS
SHG_THREAD_LOCAL int64_t shg_stat_nodes, shg_stat_groups;
#endif
#define SHG_TRACE_FN shg_occluded_one_base
#define SHG_TRACE_BATCH_FN shg_occluded_batch_base
#include "trace_impl.h"

typedef void (*occluded_fn)(const shg_scene *, const ray_f *, size_t, uint8_t *);

/* Light surfaces (shg_shadowed_transfer's `lights`): the distance along r to
 * the nearest triangle hit from its front, the side its winding faces
 * ((v1 - v0) x (v2 - v0) . d < 0), within (tnear, tfar]; +inf when none.
 * back not NULL: hits from behind count too, and *back says whether the
 * nearest hit is one: a hit from behind wins only when it is nearer than
 * every front hit by more than SHG_BACK_MARGIN (a two-sided surface's two
 * windings may round their t an ulp apart; its front must win there).
 * Closest-hit traversal, nearest child first, pruned by the best hit so far.
 * Only the baseline build: a light scene is small, the cost is in the
 * occluders' traversal. */
#define SHG_BACK_MARGIN 1.0009765625f /* 1 + 2^-10 */
static float nearest_hit(const shg_scene *s, const ray_f *r, int *back) {
    ray_pre p;
    ray_prepare(r, &p);
    int32_t stack[SHG_TRACE_STACK];
    int sp = 0;
    stack[sp++] = 0;
    float front = INFINITY, behind = INFINITY;
    while (sp > 0) {
        const shg_node *n = &s->nodes[stack[--sp]];
        vf8 tmin;
        unsigned mask = node_entries(n, &p, f8_set1(p.tnear), f8_set1(p.tfar), &tmin);
        float tk[SHG_BVH_WIDTH];
        f8_store(tk, tmin);
        int32_t kid[SHG_BVH_WIDTH];
        float kt[SHG_BVH_WIDTH];
        int nk = 0;
        while (mask) {
            const int k = shg_ctz_(mask);
            mask &= mask - 1;
            const int32_t c = n->child[k];
            if (c >= 0) {
                insert_by_ascending_t(kid, kt, nk++, c, tk[k]);
                continue;
            }
            const shg_tri8 *g = &s->groups[~c];
            vf8 tt, dd;
            unsigned lanes = group_lanes(g, &p, &tt, &dd);
            if (!lanes) continue;
            float T[8], D[8];
            f8_store(T, tt);
            f8_store(D, dd);
            for (; lanes; lanes &= lanes - 1) {
                const int l = shg_ctz_(lanes);
                const float t = T[l] / D[l];
                if (!(t < front)) continue;
                float e1[3], e2[3];
                for (int a = 0; a < 3; a++) {
                    e1[a] = g->v[1][a][l] - g->v[0][a][l];
                    e2[a] = g->v[2][a][l] - g->v[0][a][l];
                }
                const float facing = (e1[1] * e2[2] - e1[2] * e2[1]) * r->d[0] +
                                     (e1[2] * e2[0] - e1[0] * e2[2]) * r->d[1] +
                                     (e1[0] * e2[1] - e1[1] * e2[0]) * r->d[2];
                if (facing < 0.0f)
                    front = t;
                else if (back && t < behind)
                    behind = t;
            }
            /* (a front hit just past a hit from behind must still be found) */
            const float limit = behind * SHG_BACK_MARGIN < front ? behind * SHG_BACK_MARGIN : front;
            if (limit < p.tfar) p.tfar = limit;
        }
        /* farthest pushed first: the nearest child is popped next */
        for (int j = nk - 1; j >= 0; j--) stack[sp++] = kid[j];
    }
    if (back && behind * SHG_BACK_MARGIN < front) {
        *back = 1;
        return behind;
    }
    if (back) *back = 0;
    return front;
}

/* Rays that meet a light surface end there: the occluders a ray can meet lie
 * short of it by this fraction of the distance, so an occluder exactly
 * coplanar with a light (a flush-mounted panel, an emissive face of a
 * receiver) and float rounding between the two scenes never shadow it. */
#define SHG_LIGHT_END 0.9990234375f /* 1 - 2^-10 */

/* A ray's origin in a scene's own float frame. */
static void origin_in(const shg_scene *s, const double x[3], double delta, const double n[3], float o[3]) {
    for (int a = 0; a < 3; a++) o[a] = (float)(x[a] + delta * n[a] - s->centre[a]);
}

static float nearest_from(const shg_scene *s, const float o[3], const float d[3], float tnear, int *back) {
    ray_f r = {{o[0], o[1], o[2]}, {d[0], d[1], d[2]}, tnear, INFINITY};
    return nearest_hit(s, &r, back);
}

/* The kernel of the path shg_isa_default() picks (SHGRAD_ISA=scalar forces
 * the baseline one). */
static occluded_fn pick_occluded(void) {
#if defined(SHG_HAVE_X86_KERNELS)
    if (shg_isa_default() >= SHG_ISA_AVX2) return shg_occluded_batch_avx2;
#endif
    return shg_occluded_batch_base;
}

/* Rays handed to the batch kernel at once (a stack array per worker). */
#define SHG_RAY_BATCH 256

/* -------------------------------------------------------- ray batches */

#define SHG_RAY_CHUNK 2048

typedef struct occ_ctx {
    const shg_scene *scene;
    occluded_fn occluded;
    const double *o, *d, *tn, *tf;
    size_t n, n_chunks;
    uint8_t *hits;
    shg_job *job;
    volatile int64_t next;
} occ_ctx;

static void occ_worker(void *arg, int worker) {
    (void)worker;
    occ_ctx *c = arg;
    const double *ctr = c->scene->centre;
    for (;;) {
        if (c->job && shg_atomic_load32(&c->job->cancel)) return;
        const int64_t k = shg_atomic_add64(&c->next, 1) - 1;
        if ((size_t)k >= c->n_chunks) return;
        const size_t first = (size_t)k * SHG_RAY_CHUNK;
        const size_t last = first + SHG_RAY_CHUNK > c->n ? c->n : first + SHG_RAY_CHUNK;
        for (size_t b = first; b < last; b += SHG_RAY_BATCH) {
            const size_t nb = last - b < SHG_RAY_BATCH ? last - b : SHG_RAY_BATCH;
            ray_f rays[SHG_RAY_BATCH];
            for (size_t j = 0; j < nb; j++) {
                const size_t i = b + j;
                ray_f *r = &rays[j];
                for (int a = 0; a < 3; a++) {
                    r->o[a] = (float)(c->o[3 * i + a] - ctr[a]);
                    r->d[a] = (float)c->d[3 * i + a];
                }
                r->tnear = c->tn ? (float)c->tn[i] : 0.0f;
                r->tfar = c->tf ? (c->tf[i] > FLT_MAX ? INFINITY : (float)c->tf[i]) : INFINITY;
            }
            c->occluded(c->scene, rays, nb, c->hits + b);
        }
        if (c->job) shg_atomic_add64(&c->job->progress, (int64_t)(last - first));
    }
}

shg_status shg_occluded(const shg_scene *scene, const double *origins, const double *directions, const double *tnear,
                        const double *tfar, size_t n_rays, uint8_t *hits_out, int n_threads, shg_job *job) {
    if (!scene) return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "scene is NULL");
    if (n_rays && (!origins || !directions || !hits_out))
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "origins, directions and hits must not be NULL");
    for (size_t i = 0; i < n_rays; i++) {
        const double *o = origins + 3 * i, *d = directions + 3 * i;
        for (int a = 0; a < 3; a++)
            if (!finite_within(o[a], SHG_MAX_COORD))
                return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "origins[%zu] = (%g, %g, %g) is not finite or too large",
                                 i, o[0], o[1], o[2]);
        const double dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        if (!isfinite(dd) || !((float)fabs(d[0]) > 0 || (float)fabs(d[1]) > 0 || (float)fabs(d[2]) > 0) ||
            !(fabs(d[0]) < 1e30 && fabs(d[1]) < 1e30 && fabs(d[2]) < 1e30))
            return shg_fail_(SHG_ERR_INVALID_ARGUMENT,
                             "directions[%zu] = (%g, %g, %g) is zero, not finite or out of float range", i, d[0], d[1],
                             d[2]);
        const double lo = tnear ? tnear[i] : 0.0, hi = tfar ? tfar[i] : INFINITY;
        if (!(lo >= 0) || !isfinite(lo) || lo > FLT_MAX || isnan(hi) || !(hi >= lo))
            return shg_fail_(SHG_ERR_INVALID_ARGUMENT,
                             "ray %zu: need 0 <= tnear <= tfar (tnear finite), got tnear %g, tfar %g", i, lo, hi);
    }
    if (shg_job_begin_(job, n_rays) != SHG_OK) return SHG_ERR_CANCELLED;
    if (n_rays == 0) return SHG_OK;
    occ_ctx c;
    memset(&c, 0, sizeof c);
    c.scene = scene;
    c.o = origins;
    c.d = directions;
    c.tn = tnear;
    c.tf = tfar;
    c.n = n_rays;
    c.n_chunks = (n_rays + SHG_RAY_CHUNK - 1) / SHG_RAY_CHUNK;
    c.hits = hits_out;
    c.job = job;
    c.occluded = pick_occluded();
    shg_pool_run(shg_worker_count_(n_threads, c.n_chunks), occ_worker, &c);
    if (job && shg_atomic_load32(&job->cancel)) return shg_fail_(SHG_ERR_CANCELLED, "cancelled");
    return SHG_OK;
}

/* ------------------------------------------------- receiver directions */

/* splitmix64 finaliser: a well-mixed 64-bit hash step */
static uint64_t mix64(uint64_t z) {
    z += 0x9e3779b97f4a7c15ull;
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

static uint64_t bits_of(double x) {
    uint64_t u;
    if (x == 0) x = 0.0; /* -0 and +0 seed alike */
    memcpy(&u, &x, sizeof u);
    return u;
}

/* The receiver's Cranley-Patterson shift (s1, s2) in [0,1)^2: a hash of the
 * seed and the bits of its position and normal, so a receiver keeps its rays
 * whatever its index, its neighbours or the thread count. */
static void receiver_shift(uint64_t seed, const double x[3], const double n[3], double *s1, double *s2) {
    uint64_t h = mix64(seed ^ 0x5348475241440001ull);
    for (int a = 0; a < 3; a++) h = mix64(h ^ bits_of(x[a]));
    for (int a = 0; a < 3; a++) h = mix64(h ^ bits_of(n[a]));
    *s1 = (double)(h >> 40) * (1.0 / 16777216.0);            /* top 24 bits */
    *s2 = (double)((h >> 8) & 0xffffffu) * (1.0 / 16777216.0); /* next 24 bits */
}

static double radical_inverse2(uint32_t k) {
    k = (k << 16) | (k >> 16);
    k = ((k & 0x00ff00ffu) << 8) | ((k & 0xff00ff00u) >> 8);
    k = ((k & 0x0f0f0f0fu) << 4) | ((k & 0xf0f0f0f0u) >> 4);
    k = ((k & 0x33333333u) << 2) | ((k & 0xccccccccu) >> 2);
    k = ((k & 0x55555555u) << 1) | ((k & 0xaaaaaaaau) >> 1);
    return (double)k * (1.0 / 4294967296.0);
}

/* Orthonormal tangents of a unit normal, continuous except at n.z = -1's
 * sign flip (Duff et al. 2017, "Building an orthonormal basis, revisited"). */
static void tangent_frame(const double n[3], double t1[3], double t2[3]) {
    const double sign = n[2] >= 0 ? 1.0 : -1.0;
    const double a = -1.0 / (sign + n[2]);
    const double b = n[0] * n[1] * a;
    t1[0] = 1.0 + sign * n[0] * n[0] * a;
    t1[1] = sign * b;
    t1[2] = -sign * n[0];
    t2[0] = b;
    t2[1] = sign + n[1] * n[1] * a;
    t2[2] = -n[1];
}

/* The unshifted point set shared by every receiver: Hammersley,
 * u1 = (k + 1/2)/R, u2 = radical inverse of k; u2 enters only as the angle
 * phi = 2 pi u2, so it is tabulated as (cos, sin). */
typedef struct point_set {
    int R;
    double *u1, *cphi, *sphi;
} point_set;

static int point_set_init(point_set *ps, int R) {
    ps->R = R;
    ps->u1 = malloc((size_t)R * 3 * sizeof(double));
    if (!ps->u1) return -1;
    ps->cphi = ps->u1 + R;
    ps->sphi = ps->u1 + 2 * (size_t)R;
    for (int k = 0; k < R; k++) {
        ps->u1[k] = (k + 0.5) / R;
        const double phi = 2.0 * M_PI * radical_inverse2((uint32_t)k);
        ps->cphi[k] = cos(phi);
        ps->sphi[k] = sin(phi);
    }
    return 0;
}

/* Direction k of a receiver: cosine-weighted over the hemisphere of n,
 * u1' = frac(u1 + s1) -> sin^2(theta), phi' = phi + 2 pi s2 (the s2 shift is
 * a rotation of the tangent frame, done once per receiver). */
static void receiver_direction(const point_set *ps, int k, double s1, const double n[3], const double t1[3],
                               const double t2[3], double dir[3]) {
    double u = ps->u1[k] + s1;
    if (u >= 1.0) u -= 1.0;
    const double r = sqrt(u), z = sqrt(1.0 - u);
    const double lx = r * ps->cphi[k], ly = r * ps->sphi[k];
    for (int a = 0; a < 3; a++) dir[a] = lx * t1[a] + ly * t2[a] + z * n[a];
}

/* Normalised normal and rotated frame of a receiver; 0 if the normal is zero. */
static int receiver_frame(const double *nin, uint64_t seed, const double x[3], double n[3], double t1[3],
                          double t2[3], double *s1) {
    const double len = sqrt(nin[0] * nin[0] + nin[1] * nin[1] + nin[2] * nin[2]);
    if (!(len > 0) || !isfinite(len)) return 0;
    for (int a = 0; a < 3; a++) n[a] = nin[a] / len;
    double s2, a1[3], a2[3];
    receiver_shift(seed, x, nin, s1, &s2);
    tangent_frame(n, a1, a2);
    const double c = cos(2.0 * M_PI * s2), s = sin(2.0 * M_PI * s2);
    for (int a = 0; a < 3; a++) {
        t1[a] = c * a1[a] + s * a2[a];
        t2[a] = -s * a1[a] + c * a2[a];
    }
    return 1;
}

/* ------------------------------------------------------------- SH basis */

/* Real SH without the Condon-Shortley phase, index l*l + l + m (MATH.md 1),
 * by the same recurrences as shgrad_addon/core/basis.py: (x + i y)^m for the
 * azimuth, P_l^m / sin^m built upward in l. */
typedef struct sh_table {
    int N;
    double k[SHG_MAX_BANDS][SHG_MAX_BANDS]; /* k[l][m], sqrt(2) folded in for m > 0 */
    double lambda_over_pi[SHG_MAX_BANDS];   /* clamped-cosine band factors / pi */
} sh_table;

static void sh_table_init(sh_table *t, int N) {
    t->N = N;
    for (int l = 0; l < N; l++)
        for (int m = 0; m <= l; m++) {
            double ratio = 1.0; /* (l-m)!/(l+m)! */
            for (int j = l - m + 1; j <= l + m; j++) ratio /= j;
            t->k[l][m] = sqrt((2 * l + 1) / (4 * M_PI) * ratio) * (m > 0 ? sqrt(2.0) : 1.0);
        }
    /* lambda_l = 2 pi int_0^1 t P_l(t) dt (Funk-Hecke factor of max(0, cos)),
     * from J_l = int_0^1 P_l = (P_{l-1}(0) - P_{l+1}(0)) / (2l+1) and
     * t P_l = ((l+1) P_{l+1} + l P_{l-1}) / (2l+1). */
    double p0[SHG_MAX_BANDS + 2], J[SHG_MAX_BANDS + 1];
    p0[0] = 1.0;
    p0[1] = 0.0;
    for (int l = 2; l < SHG_MAX_BANDS + 2; l++) p0[l] = -(double)(l - 1) / l * p0[l - 2];
    J[0] = 1.0;
    for (int l = 1; l <= SHG_MAX_BANDS; l++) J[l] = (p0[l - 1] - p0[l + 1]) / (2 * l + 1);
    for (int l = 0; l < N; l++) {
        const double I = ((l + 1) * J[l + 1] + (l > 0 ? l * J[l - 1] : 0.0)) / (2 * l + 1);
        t->lambda_over_pi[l] = 2.0 * I;
    }
}

static void sh_basis(const sh_table *t, const double d[3], double *out) {
    const int N = t->N;
    const double x = d[0], y = d[1], z = d[2];
    double cm = 1.0, sm = 0.0, pmm = 1.0;
    for (int m = 0; m < N; m++) {
        if (m > 0) {
            const double c2 = x * cm - y * sm;
            sm = x * sm + y * cm;
            cm = c2;
            pmm *= (2 * m - 1);
        }
        double prev = 0.0, cur = pmm;
        for (int l = m; l < N; l++) {
            if (l > m) {
                const double next = ((2 * l - 1) * z * cur - (l + m - 1) * prev) / (l - m);
                prev = cur;
                cur = next;
            }
            const double v = t->k[l][m] * cur;
            if (m == 0) {
                out[l * l + l] = v;
            } else {
                out[l * l + l + m] = v * cm;
                out[l * l + l - m] = v * sm;
            }
        }
    }
}

/* ----------------------------------------------------------- transfer */

#define SHG_TRANSFER_CHUNK 16 /* receivers per task */

/* Ray order. Each receiver's rays are traced in its own order, receiver
 * after receiver. Tracing them coherently instead was measured (receivers in
 * Morton order, tiles of 8k-128k rays bucketed by 4-256 octahedral direction
 * cells, bit-identical results): within +-8 % rays per CPU-second, no
 * consistent gain. With 16 rays in flight the traversal is bound by the work
 * per node (about 70 cycles a visit, the same with the tree in L2), not by
 * memory; and diffuse rays share few nodes below the top levels: a cell
 * wide enough to hold many rays spans directions whose rays diverge. */

typedef struct transfer_ctx {
    const shg_scene *scene;
    shg_light_ends ends;     /* all NULL: visibility to infinity */
    occluded_fn occluded;
    const double *x, *n;
    size_t n_points, n_chunks;
    int N;
    uint64_t seed;
    double offset_scale;
    double *out;
    double *through_out;  /* NULL: not wanted */
    uint8_t *codes;       /* per-ray outcomes, code_stride bytes a receiver (NULL: not wanted) */
    size_t code_stride;
    const double *boxes;  /* update_point: where the ends changed */
    size_t n_boxes;
    uint8_t *changed;     /* update_point's output; NULL: a full trace (transfer_point) */
    point_set ps;
    sh_table sh;
    uint8_t *hit_scratch; /* 2 R bytes per worker (hit, through an emitter) */
    double *dir_scratch;  /* 3 R doubles per worker */
    double *y_scratch;    /* N*N doubles per worker (padded) */
    shg_job *job;
    volatile int64_t next;
} transfer_ctx;

/* Self-intersection offset of a receiver at x (see shg_shadowed_transfer). */
static double receiver_offset(const shg_scene *s, const double x[3], double scale) {
    double m = SHG_OFFSET_FLOOR * s->extent;
    for (int a = 0; a < 3; a++) {
        const double d = fabs(x[a] - s->centre[a]);
        if (d > m) m = d;
    }
    return scale * SHG_OFFSET_REL * m;
}

/* Visibility of nb rays (o, d in the occluders' frame; ol, om, ob, oe: the same origin in
 * the frames of the light surfaces, mounts, mount backs and emitters) that end at the
 * lights, in rounds over the rays still undecided. A round takes each ray from t0 (0 at
 * first) to the first light surface (a lamp's or an emitter's) or mounting slab it meets
 * from the front past t0:
 *   - a light surface first (or in the slab's plane): occluded iff an occluder lies in
 *     (t0, t_light) (short of it by SHG_LIGHT_END); a visible ray ending on an emitter's
 *     front sets through[j]; one meeting the back of a one-sided emitter (geometry
 *     that does not light this side) is occluded;
 *   - a slab's near face first: occluded iff an occluder lies in (t0, t_near); else visible
 *     iff one lies inside the slab (t_near, t_far]: the light's mounting; else the ray goes
 *     on from t_far, and the next round meets what lies past it (another light, another
 *     slab, or nothing: then occluded iff anything is hit, as to infinity);
 *   - neither: occluded iff anything is hit.
 * Every round's occluder tests run as one batch. */
#define SHG_MAX_SLABS 8 /* slabs one ray may pass through empty; past them it is traced on to infinity */
static void ends_batch(transfer_ctx *c, const ray_f *rays, int nb, const float ol[3], const float om[3],
                       const float ob[3], const float oe[3], uint8_t *hit, uint8_t *through) {
    const shg_scene *ls = c->ends.surfaces, *ms = c->ends.mounts, *mb = c->ends.mount_backs;
    const shg_scene *es = c->ends.emitters;
    ray_f seg[SHG_RAY_BATCH], slab[SHG_RAY_BATCH];
    float t0[SHG_RAY_BATCH], tfar_slab[SHG_RAY_BATCH];
    int live[SHG_RAY_BATCH], is_slab[SHG_RAY_BATCH], pick[SHG_RAY_BATCH];
    uint8_t h[SHG_RAY_BATCH], on_emitter[SHG_RAY_BATCH];
    int n_live = nb;
    for (int j = 0; j < nb; j++) {
        live[j] = j;
        t0[j] = 0.0f;
        through[j] = 0;
    }
    for (int round = 0; n_live > 0; round++) {
        const int last = round == SHG_MAX_SLABS;
        for (int k = 0; k < n_live; k++) {
            const int j = live[k];
            const float *d = rays[j].d;
            const float from = t0[j];
            int back = 0;
            const float tlamp = ls ? nearest_from(ls, ol, d, from, NULL) : INFINITY;
            const float te = es ? nearest_from(es, oe, d, from, &back) : INFINITY;
            /* (a lamp and an emitter at the same distance: the lamp, which hides nothing) */
            const float tl = te < tlamp ? te : tlamp;
            const float tp = ms && !last ? nearest_from(ms, om, d, from, NULL) : INFINITY;
            seg[k] = rays[j];
            seg[k].tnear = from;
            is_slab[k] = 0;
            on_emitter[k] = 0;
            if (tl < INFINITY && tl * SHG_LIGHT_END <= tp) { /* the light first (or in the slab's plane) */
                seg[k].tfar = tl * SHG_LIGHT_END;
                /* 1: ends on an emitter's front; 2: on the back of a one-sided one, an occluder */
                on_emitter[k] = te < tlamp ? (uint8_t)(1 + back) : 0;
            } else if (tp < INFINITY) {
                const float ts = nearest_from(mb, ob, d, tp * SHG_LIGHT_END, NULL);
                seg[k].tfar = tp * SHG_LIGHT_END;
                /* (a light past the plane but inside the slab ends it there; no far face: a slab
                 * seen edge-on, whose depth is nothing) */
                tfar_slab[k] = ts < tl ? ts : (tl < INFINITY ? tl * SHG_LIGHT_END : seg[k].tfar);
                is_slab[k] = 1;
            }
        }
        c->occluded(c->scene, seg, (size_t)n_live, h);
        int ns = 0;
        for (int k = 0; k < n_live; k++) {
            const int j = live[k];
            if (h[k] || !is_slab[k]) {
                hit[j] = h[k] || on_emitter[k] == 2;
                through[j] = !hit[j] && on_emitter[k] == 1;
                continue;
            }
            slab[ns] = rays[j];
            slab[ns].tnear = seg[k].tfar;
            slab[ns].tfar = tfar_slab[k];
            t0[j] = tfar_slab[k];
            pick[ns++] = j;
        }
        if (!ns) break;
        c->occluded(c->scene, slab, (size_t)ns, h);
        n_live = 0;
        for (int k = 0; k < ns; k++) {
            if (h[k]) { /* the mounting: visible */
                hit[pick[k]] = 0;
                continue;
            }
            live[n_live++] = pick[k]; /* an empty slab: on from its far face */
        }
    }
}

/* A receiver's frame and its ray origins in every scene's frame. */
typedef struct receiver_rays {
    double n[3], t1[3], t2[3], s1;
    float o[3], ol[3], om[3], ob[3], oe[3];
} receiver_rays;

static void receiver_setup(const transfer_ctx *c, size_t i, receiver_rays *rr) {
    const double *x = c->x + 3 * i;
    receiver_frame(c->n + 3 * i, c->seed, x, rr->n, rr->t1, rr->t2, &rr->s1); /* normals validated non-zero */
    const double delta = receiver_offset(c->scene, x, c->offset_scale);
    memset(rr->ol, 0, sizeof rr->ol);
    memset(rr->om, 0, sizeof rr->om);
    memset(rr->ob, 0, sizeof rr->ob);
    memset(rr->oe, 0, sizeof rr->oe);
    origin_in(c->scene, x, delta, rr->n, rr->o);
    if (c->ends.surfaces) origin_in(c->ends.surfaces, x, delta, rr->n, rr->ol);
    if (c->ends.emitters) origin_in(c->ends.emitters, x, delta, rr->n, rr->oe);
    if (c->ends.mounts) {
        origin_in(c->ends.mounts, x, delta, rr->n, rr->om);
        origin_in(c->ends.mount_backs, x, delta, rr->n, rr->ob);
    }
}

/* Visibility (hit: 1 occluded) and through-emitter flags of nb rays of directions dirs
 * (3 doubles each) from the receiver of rr, wherever the rays end. */
static void trace_rays(transfer_ctx *c, const receiver_rays *rr, const double *dirs, int nb, uint8_t *hit,
                       uint8_t *through) {
    ray_f rays[SHG_RAY_BATCH];
    for (int j = 0; j < nb; j++) {
        ray_f *r = &rays[j];
        for (int a = 0; a < 3; a++) {
            r->o[a] = rr->o[a];
            r->d[a] = (float)dirs[3 * j + a];
        }
        r->tnear = 0.0f;
        r->tfar = INFINITY;
    }
    if (!c->ends.surfaces && !c->ends.mounts && !c->ends.emitters) {
        c->occluded(c->scene, rays, (size_t)nb, hit);
        memset(through, 0, (size_t)nb);
        return;
    }
    ends_batch(c, rays, nb, rr->ol, rr->om, rr->ob, rr->oe, hit, through);
}

/* The rows of receiver i from its rays' outcomes. */
static void rows_from_rays(transfer_ctx *c, size_t i, const receiver_rays *rr, const uint8_t *hit,
                           const uint8_t *through, const double *dirs, double *y) {
    const int R = c->ps.R, nc = c->N * c->N;
    double *T = c->out + (size_t)nc * i;
    int n_hit = 0;
    for (int k = 0; k < R; k++) n_hit += hit[k];
    /* With cosine-weighted directions, pdf = cos/pi, so
     *   T_i = (1/pi) int Y_i V cos  ~  (1/R) sum_k V_k Y_i(w_k).
     * Sum whichever class of rays is smaller: the visible ones, or the
     * occluded ones subtracted from the exact unoccluded transfer
     * lambda_l Y_i(n) / pi (a control variate: exact when nothing is hit). */
    const int sum_visible = 2 * n_hit > R;
    for (int j = 0; j < nc; j++) T[j] = 0.0;
    for (int k = 0; k < R; k++) {
        if ((hit[k] != 0) == sum_visible) continue;
        sh_basis(&c->sh, dirs + 3 * k, y);
        for (int j = 0; j < nc; j++) T[j] += y[j];
    }
    const double inv = 1.0 / R;
    if (sum_visible) {
        for (int j = 0; j < nc; j++) T[j] *= inv;
    } else {
        sh_basis(&c->sh, rr->n, y);
        for (int l = 0; l < c->N; l++)
            for (int j = l * l; j < (l + 1) * (l + 1); j++) T[j] = c->sh.lambda_over_pi[l] * y[j] - T[j] * inv;
    }
    if (c->through_out) {
        double *C = c->through_out + (size_t)nc * i;
        for (int j = 0; j < nc; j++) C[j] = 0.0;
        for (int k = 0; k < R; k++) {
            if (!through[k]) continue;
            sh_basis(&c->sh, dirs + 3 * k, y);
            for (int j = 0; j < nc; j++) C[j] += y[j];
        }
        for (int j = 0; j < nc; j++) C[j] *= inv;
    }
}

/* A ray's outcome as 2 bits: 0 occluded, 1 visible, 2 visible through an emitter. */
static uint8_t ray_code(uint8_t hit, uint8_t through) { return hit ? 0 : (through ? 2 : 1); }

static void store_codes(uint8_t *codes, const uint8_t *hit, const uint8_t *through, int R) {
    memset(codes, 0, (size_t)(R + 3) / 4);
    for (int k = 0; k < R; k++) codes[k >> 2] |= (uint8_t)(ray_code(hit[k], through[k]) << (2 * (k & 3)));
}

static void transfer_point(transfer_ctx *c, size_t i, uint8_t *hit, uint8_t *through, double *dirs, double *y) {
    const int R = c->ps.R;
    receiver_rays rr;
    receiver_setup(c, i, &rr);
    for (int k = 0; k < R; k++) receiver_direction(&c->ps, k, rr.s1, rr.n, rr.t1, rr.t2, dirs + 3 * k);
    for (int b = 0; b < R; b += SHG_RAY_BATCH) {
        const int nb = R - b < SHG_RAY_BATCH ? R - b : SHG_RAY_BATCH;
        trace_rays(c, &rr, dirs + 3 * b, nb, hit + b, through + b);
    }
    rows_from_rays(c, i, &rr, hit, through, dirs, y);
    if (c->codes) store_codes(c->codes + (size_t)c->code_stride * i, hit, through, R);
}

/* Does the ray o + t d, t >= 0, meet the box b (lo xyz, hi xyz)? Slabs, with a relative slack. */
static int ray_meets_box(const double o[3], const double d[3], const double *b) {
    double t0 = 0.0, t1 = INFINITY;
    for (int a = 0; a < 3; a++) {
        if (d[a] == 0.0) {
            if (o[a] < b[a] || o[a] > b[3 + a]) return 0;
            continue;
        }
        const double inv = 1.0 / d[a];
        double ta = (b[a] - o[a]) * inv, tb = (b[3 + a] - o[a]) * inv;
        if (ta > tb) { const double s = ta; ta = tb; tb = s; }
        if (ta > t0) t0 = ta;
        if (tb < t1) t1 = tb;
        if (t0 > t1 * (1.0 + 1e-9)) return 0;
    }
    return 1;
}

/* Flags (flag[k] = 1) the rays of a receiver that may meet box b: within the cone round the
 * box's bounding sphere, so with sin^2(theta) = u in the band that cone spans about the
 * normal. Only the rays of that band are made (u_k = frac((k + 1/2)/R + s1) runs through it
 * as a run of k mod R), and each then passes the cone and the box test. Conservative: the
 * cone and the band are widened by a margin above rounding. */
static void flag_rays_meeting(const point_set *ps, const receiver_rays *rr, const double x[3], const double *b,
                              uint8_t *flag) {
    const int R = ps->R;
    double c[3], v[3], r2 = 0.0, d2 = 0.0, vn = 0.0;
    for (int a = 0; a < 3; a++) {
        c[a] = 0.5 * (b[a] + b[3 + a]);
        const double h = 0.5 * (b[3 + a] - b[a]);
        r2 += h * h;
        v[a] = c[a] - x[a];
        d2 += v[a] * v[a];
        vn += v[a] * rr->n[a];
    }
    const double r = sqrt(r2) * (1.0 + 1e-9) + 1e-300, d = sqrt(d2);
    if (!(d > r * 1.000001)) { /* at or inside the sphere: every ray to the box test */
        for (int k = 0; k < R; k++) {
            if (flag[k]) continue;
            double dir[3];
            receiver_direction(ps, k, rr->s1, rr->n, rr->t1, rr->t2, dir);
            flag[k] = (uint8_t)ray_meets_box(x, dir, b);
        }
        return;
    }
    const double alpha = asin(r / d) * (1.0 + 1e-9) + 1e-12, cos_alpha = cos(alpha);
    const double theta = acos(fmax(-1.0, fmin(1.0, vn / d)));
    const double lo_t = theta - alpha, hi_t = theta + alpha;
    if (lo_t >= 0.5 * M_PI) return; /* the whole sphere below the horizon */
    const double s_lo = lo_t <= 0.0 ? 0.0 : sin(lo_t), s_hi = hi_t >= 0.5 * M_PI ? 1.0 : sin(hi_t);
    const double u_lo = fmax(0.0, s_lo * s_lo - 1e-12), u_hi = fmin(1.0, s_hi * s_hi + 1e-12);
    /* the k with (k + 1/2)/R in [u_lo - s1, u_hi - s1] mod 1: from the first at or above u_lo on */
    double start = (u_lo - rr->s1) * R - 0.5;
    start -= floor(start / R) * R;
    int k0 = (int)ceil(start) - 1;
    const int count = (int)ceil((u_hi - u_lo) * R) + 3;
    const double inv_d = 1.0 / d;
    for (int j = 0; j < count && j < R + 2; j++) {
        int k = k0 + j;
        k = ((k % R) + R) % R;
        double u = ps->u1[k] + rr->s1;
        if (u >= 1.0) u -= 1.0;
        if (u < u_lo || u > u_hi || flag[k]) continue;
        double dir[3];
        receiver_direction(ps, k, rr->s1, rr->n, rr->t1, rr->t2, dir);
        if ((dir[0] * v[0] + dir[1] * v[1] + dir[2] * v[2]) * inv_d < cos_alpha - 1e-9) continue;
        flag[k] = (uint8_t)ray_meets_box(x, dir, b);
    }
}

/* Incremental (shg_shadowed_transfer_update): only the rays that may meet a box are traced
 * again; a receiver any of whose rays changed outcome gets its rows summed anew. */
static void update_point(transfer_ctx *c, size_t i, uint8_t *hit, uint8_t *through, double *dirs, double *y) {
    const int R = c->ps.R;
    const double *x = c->x + 3 * i;
    receiver_rays rr;
    receiver_setup(c, i, &rr);
    uint8_t *flag = hit; /* (scratch until the rows are summed) */
    memset(flag, 0, (size_t)R);
    for (size_t b = 0; b < c->n_boxes; b++) {
        const double *bx = c->boxes + 6 * b;
        int in = 1;
        for (int a = 0; a < 3; a++) in &= x[a] >= bx[a] && x[a] <= bx[3 + a];
        if (in) { /* a box round the receiver itself: every ray */
            memset(flag, 1, (size_t)R);
            break;
        }
        flag_rays_meeting(&c->ps, &rr, x, bx, flag);
    }
    int pick[SHG_RAY_BATCH], n_pick = 0, changed = 0, traced = 0;
    double cand[3 * SHG_RAY_BATCH];
    uint8_t h[SHG_RAY_BATCH], t[SHG_RAY_BATCH];
    uint8_t *codes = c->codes + (size_t)c->code_stride * i;
    for (int k = 0; k < R; k++) {
        if (flag[k]) {
            receiver_direction(&c->ps, k, rr.s1, rr.n, rr.t1, rr.t2, cand + 3 * n_pick);
            pick[n_pick++] = k;
        }
        if (n_pick == SHG_RAY_BATCH || (k == R - 1 && n_pick)) {
            trace_rays(c, &rr, cand, n_pick, h, t);
            traced = 1;
            for (int j = 0; j < n_pick; j++) {
                const int r = pick[j], sh = 2 * (r & 3);
                const uint8_t now = ray_code(h[j], t[j]);
                if (((codes[r >> 2] >> sh) & 3) == now) continue;
                codes[r >> 2] = (uint8_t)((codes[r >> 2] & ~(3 << sh)) | (now << sh));
                changed = 1;
            }
            n_pick = 0;
        }
    }
    c->changed[i] = (uint8_t)(changed ? 2 : traced);
    if (!changed) return;
    for (int k = 0; k < R; k++) {
        receiver_direction(&c->ps, k, rr.s1, rr.n, rr.t1, rr.t2, dirs + 3 * k);
        const int code = (codes[k >> 2] >> (2 * (k & 3))) & 3;
        hit[k] = code == 0;
        through[k] = code == 2;
    }
    rows_from_rays(c, i, &rr, hit, through, dirs, y);
}

static void transfer_worker(void *arg, int worker) {
    transfer_ctx *c = arg;
    const int R = c->ps.R;
    const size_t stride = (size_t)((R + 63) & ~63);
    uint8_t *hit = c->hit_scratch + (size_t)worker * 2 * stride, *through = hit + stride;
    double *dirs = c->dir_scratch + (size_t)worker * 3 * (size_t)R;
    double *y = c->y_scratch + (size_t)worker * SHG_MAX_BANDS * SHG_MAX_BANDS;
    for (;;) {
        if (c->job && shg_atomic_load32(&c->job->cancel)) return;
        const int64_t k = shg_atomic_add64(&c->next, 1) - 1;
        if ((size_t)k >= c->n_chunks) return;
        const size_t first = (size_t)k * SHG_TRANSFER_CHUNK;
        const size_t last = first + SHG_TRANSFER_CHUNK > c->n_points ? c->n_points : first + SHG_TRANSFER_CHUNK;
        for (size_t i = first; i < last; i++)
            (c->changed ? update_point : transfer_point)(c, i, hit, through, dirs, y);
        if (c->job) shg_atomic_add64(&c->job->progress, (int64_t)(last - first));
    }
}

static shg_status check_receivers(const double *positions, const double *normals, size_t n_points) {
    if (n_points && (!positions || !normals))
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "positions and normals must not be NULL");
    for (size_t i = 0; i < n_points; i++) {
        const double *x = positions + 3 * i, *n = normals + 3 * i;
        for (int a = 0; a < 3; a++)
            if (!finite_within(x[a], SHG_MAX_COORD))
                return shg_fail_(SHG_ERR_INVALID_ARGUMENT,
                                 "positions[%zu] = (%g, %g, %g) is not finite or exceeds %g in magnitude", i, x[0],
                                 x[1], x[2], SHG_MAX_COORD);
        const double len2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
        if (!isfinite(len2) || !(len2 > 1e-200))
            return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "normals[%zu] = (%g, %g, %g) is zero or not finite", i, n[0],
                             n[1], n[2]);
    }
    return SHG_OK;
}

/* Validates and runs c (its outputs and mode set by the caller) over the receivers. */
static shg_status run_transfer(transfer_ctx *c, const shg_scene *scene, const shg_light_ends *ends,
                               const double *positions, const double *normals, size_t n_points, int n_bands,
                               int rays_per_point, uint64_t seed, double offset_scale, int n_threads, shg_job *job) {
    if (!scene) return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "scene is NULL");
    if (ends && !ends->mounts != !ends->mount_backs)
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "mounts and mount_backs must be given together");
    if (n_bands < 1 || n_bands > SHG_MAX_BANDS)
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "order %d is out of range: the number of SH bands must be 1..%d",
                         n_bands, SHG_MAX_BANDS);
    if (rays_per_point < 1 || rays_per_point > SHG_MAX_RAYS_PER_POINT)
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "rays_per_point %d is out of range 1..%d", rays_per_point,
                         SHG_MAX_RAYS_PER_POINT);
    if (!(offset_scale >= 0) || !(offset_scale <= 1e6))
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "offset_scale %g is out of range 0..1e6", offset_scale);
    if (n_points && !c->out) return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "transfer_out is NULL");
    shg_status st = check_receivers(positions, normals, n_points);
    if (st != SHG_OK) return st;
    if (shg_job_begin_(job, n_points) != SHG_OK) return SHG_ERR_CANCELLED;
    if (n_points == 0) return SHG_OK;
    c->scene = scene;
    if (ends) c->ends = *ends;
    c->x = positions;
    c->n = normals;
    c->n_points = n_points;
    c->n_chunks = (n_points + SHG_TRANSFER_CHUNK - 1) / SHG_TRANSFER_CHUNK;
    c->N = n_bands;
    c->seed = seed;
    c->offset_scale = offset_scale;
    c->code_stride = ((size_t)rays_per_point + 3) / 4;
    c->job = job;
    c->occluded = pick_occluded();
    sh_table_init(&c->sh, n_bands);
    const int workers = shg_worker_count_(n_threads, c->n_chunks);
    const size_t R = (size_t)rays_per_point;
    c->hit_scratch = malloc((size_t)workers * 2 * ((R + 63) & ~(size_t)63));
    c->dir_scratch = malloc((size_t)workers * 3 * R * sizeof(double));
    c->y_scratch = malloc((size_t)workers * SHG_MAX_BANDS * SHG_MAX_BANDS * sizeof(double));
    if (!c->hit_scratch || !c->dir_scratch || !c->y_scratch || point_set_init(&c->ps, rays_per_point)) {
        free(c->hit_scratch); free(c->dir_scratch); free(c->y_scratch); free(c->ps.u1);
        return shg_fail_(SHG_ERR_OUT_OF_MEMORY, "out of memory for %d workers of %d rays", workers, rays_per_point);
    }
    shg_pool_run(workers, transfer_worker, c);
    free(c->hit_scratch); free(c->dir_scratch); free(c->y_scratch); free(c->ps.u1);
    if (job && shg_atomic_load32(&job->cancel)) return shg_fail_(SHG_ERR_CANCELLED, "cancelled");
    return SHG_OK;
}

shg_status shg_shadowed_transfer(const shg_scene *scene, const shg_light_ends *ends, const double *positions,
                                 const double *normals, size_t n_points, int n_bands, int rays_per_point,
                                 uint64_t seed, double offset_scale, double *transfer_out, double *through_out,
                                 uint8_t *codes_out, int n_threads, shg_job *job) {
    transfer_ctx c;
    memset(&c, 0, sizeof c);
    c.out = transfer_out;
    c.through_out = through_out;
    c.codes = codes_out;
    return run_transfer(&c, scene, ends, positions, normals, n_points, n_bands, rays_per_point, seed, offset_scale,
                        n_threads, job);
}

static shg_status check_boxes(const double *boxes, size_t n_boxes) {
    if (n_boxes && !boxes) return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "boxes is NULL");
    for (size_t b = 0; b < n_boxes; b++)
        for (int a = 0; a < 3; a++)
            if (!finite_within(boxes[6 * b + a], SHG_MAX_COORD) || !finite_within(boxes[6 * b + 3 + a], SHG_MAX_COORD) ||
                !(boxes[6 * b + a] <= boxes[6 * b + 3 + a]))
                return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "box %zu is not finite or has lo > hi on axis %d", b, a);
    return SHG_OK;
}

shg_status shg_shadowed_transfer_update(const shg_scene *scene, const shg_light_ends *ends, const double *positions,
                                        const double *normals, size_t n_points, int n_bands, int rays_per_point,
                                        uint64_t seed, double offset_scale, const double *boxes, size_t n_boxes,
                                        double *transfer_inout, double *through_inout, uint8_t *codes_inout,
                                        uint8_t *changed_out, int n_threads, shg_job *job) {
    if (n_points && (!codes_inout || !changed_out))
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "codes_inout and changed_out must not be NULL");
    shg_status st = check_boxes(boxes, n_boxes);
    if (st != SHG_OK) return st;
    transfer_ctx c;
    memset(&c, 0, sizeof c);
    c.out = transfer_inout;
    c.through_out = through_inout;
    c.codes = codes_inout;
    c.boxes = boxes;
    c.n_boxes = n_boxes;
    c.changed = changed_out;
    return run_transfer(&c, scene, ends, positions, normals, n_points, n_bands, rays_per_point, seed, offset_scale,
                        n_threads, job);
}

/* ------------------------------------------- which rays cross which boxes */

typedef struct boxes_ctx {
    const double *x, *n, *boxes;
    size_t n_points, n_boxes, n_chunks;
    uint64_t seed;
    point_set ps;
    uint8_t *mask;
    shg_job *job;
    volatile int64_t next;
} boxes_ctx;

static void boxes_worker(void *arg, int worker) {
    (void)worker;
    boxes_ctx *c = arg;
    for (;;) {
        if (c->job && shg_atomic_load32(&c->job->cancel)) return;
        const int64_t k = shg_atomic_add64(&c->next, 1) - 1;
        if ((size_t)k >= c->n_chunks) return;
        const size_t first = (size_t)k * SHG_TRANSFER_CHUNK;
        const size_t last = first + SHG_TRANSFER_CHUNK > c->n_points ? c->n_points : first + SHG_TRANSFER_CHUNK;
        for (size_t i = first; i < last; i++) {
            const double *x = c->x + 3 * i;
            double n[3], t1[3], t2[3], s1, d[3];
            receiver_frame(c->n + 3 * i, c->seed, x, n, t1, t2, &s1);
            uint8_t any = 0;
            for (size_t b = 0; b < c->n_boxes && !any; b++) {
                /* a box around the receiver itself is always crossed */
                const double *bx = c->boxes + 6 * b;
                int inside = 1;
                for (int a = 0; a < 3; a++) inside &= x[a] >= bx[a] && x[a] <= bx[3 + a];
                if (inside) { any = 1; break; }
                for (int r = 0; r < c->ps.R && !any; r++) {
                    receiver_direction(&c->ps, r, s1, n, t1, t2, d);
                    any = (uint8_t)ray_meets_box(x, d, bx);
                }
            }
            c->mask[i] = any;
        }
        if (c->job) shg_atomic_add64(&c->job->progress, (int64_t)(last - first));
    }
}

shg_status shg_transfer_rays_meet_boxes(const double *positions, const double *normals, size_t n_points,
                                        int rays_per_point, uint64_t seed, const double *boxes, size_t n_boxes,
                                        uint8_t *mask_out, int n_threads, shg_job *job) {
    if (rays_per_point < 1 || rays_per_point > SHG_MAX_RAYS_PER_POINT)
        return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "rays_per_point %d is out of range 1..%d", rays_per_point,
                         SHG_MAX_RAYS_PER_POINT);
    if (n_points && !mask_out) return shg_fail_(SHG_ERR_INVALID_ARGUMENT, "mask_out is NULL");
    shg_status st = check_boxes(boxes, n_boxes);
    if (st != SHG_OK) return st;
    st = check_receivers(positions, normals, n_points);
    if (st != SHG_OK) return st;
    if (shg_job_begin_(job, n_points) != SHG_OK) return SHG_ERR_CANCELLED;
    if (n_points == 0) return SHG_OK;
    boxes_ctx c;
    memset(&c, 0, sizeof c);
    c.x = positions;
    c.n = normals;
    c.boxes = boxes;
    c.n_points = n_points;
    c.n_boxes = n_boxes;
    c.n_chunks = (n_points + SHG_TRANSFER_CHUNK - 1) / SHG_TRANSFER_CHUNK;
    c.seed = seed;
    c.mask = mask_out;
    c.job = job;
    if (point_set_init(&c.ps, rays_per_point))
        return shg_fail_(SHG_ERR_OUT_OF_MEMORY, "out of memory for %d rays", rays_per_point);
    shg_pool_run(shg_worker_count_(n_threads, c.n_chunks), boxes_worker, &c);
    free(c.ps.u1);
    if (job && shg_atomic_load32(&job->cancel)) return shg_fail_(SHG_ERR_CANCELLED, "cancelled");
    return SHG_OK;
}
