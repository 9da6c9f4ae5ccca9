/*
 * fuzz_api.c - drives the C API with random and hostile polygons and points.
 * Built by sanitize.sh with AddressSanitizer + UndefinedBehaviorSanitizer:
 * any out-of-bounds access, leak or UB aborts the run. Every call must end
 * in SHG_OK with finite outputs, or in a clean error code with a message.
 *
 * usage: fuzz_api [iterations]
 */
#include "shgrad.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static unsigned long long rng_state = 88172645463325252ull;
static unsigned long long next_u64(void) { /* xorshift64 */
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return rng_state;
}
static double uniform(void) { return (double)(next_u64() >> 11) * (1.0 / 9007199254740992.0); }
static int below(int n) { return (int)(next_u64() % (unsigned long long)n); }

static const double specials[] = {0.0, -0.0, 1.0, -1.0, 1e-300, 5e-324, 1e-12, 1e12, 1e13, 1e300, -1e300,
                                  NAN, INFINITY, -INFINITY};

static double hostile(void) {
    return below(4) == 0 ? specials[below((int)(sizeof specials / sizeof specials[0]))] : uniform() * 4 - 2;
}

/* Sphere lights draw from their own stream, so that the other cases stay the ones they were. */
static unsigned long long sphere_state = 0x9E3779B97F4A7C15ull;
static unsigned long long sphere_u64(void) {
    sphere_state ^= sphere_state << 13;
    sphere_state ^= sphere_state >> 7;
    sphere_state ^= sphere_state << 17;
    return sphere_state;
}
static double s_uniform(void) { return (double)(sphere_u64() >> 11) * (1.0 / 9007199254740992.0); }
static int s_below(int n) { return (int)(sphere_u64() % (unsigned long long)n); }
static double s_hostile(void) {
    return s_below(4) == 0 ? specials[s_below((int)(sizeof specials / sizeof specials[0]))] : s_uniform() * 4 - 2;
}

/* Spot cones draw from theirs (so that the sphere cases stay the ones they were too). */
static unsigned long long cone_state = 0xD1B54A32D192ED03ull;
static unsigned long long cone_u64(void) {
    cone_state ^= cone_state << 13;
    cone_state ^= cone_state >> 7;
    cone_state ^= cone_state << 17;
    return cone_state;
}
static double c_uniform(void) { return (double)(cone_u64() >> 11) * (1.0 / 9007199254740992.0); }
static int c_below(int n) { return (int)(cone_u64() % (unsigned long long)n); }
static double c_hostile(void) {
    return c_below(4) == 0 ? specials[c_below((int)(sizeof specials / sizeof specials[0]))] : c_uniform() * 4 - 2;
}
/* One sphere's cone row (M row-major, cos_half, smooth): valid, none, degenerate or hostile. */
static void fuzz_cone(double *cn) {
    const int kind = c_below(8);
    for (int k = 0; k < 9; k++) cn[k] = kind == 6 ? c_hostile() : kind == 5 ? (k % 4 == 0) * 1e-300 : c_uniform() * 2 - 1;
    if (kind == 4) cn[0] = cn[1] = cn[2] = 0.0; /* singular */
    cn[9] = kind == 0 ? -1.0 - c_uniform() : kind == 7 ? c_hostile() : c_uniform() * 2 - 1;
    const double smooths[] = {INFINITY, 1e100, 1e300, 1.0, 50.0, 1e-3};
    cn[10] = kind == 7 ? c_hostile() : smooths[c_below(6)];
}

/* Occlusion scenes (bvh.c, trace.c): random, degenerate and hostile
 * triangles, bad indices; rays and receivers with hostile values; every
 * entry point must end in SHG_OK with 0/1 hits and finite transfer, or in a
 * clean refusal with a message. */
static int fuzz_occlusion(int iterations, int *ok_out, int *refused_out) {
    int ok = 0, refused = 0;
    for (int it = 0; it < iterations; it++) {
        const int V = below(40), T = below(30);
        double *verts = malloc((size_t)(V > 0 ? V : 1) * 3 * sizeof(double));
        int32_t *tris = malloc((size_t)(T > 0 ? T : 1) * 3 * sizeof(int32_t));
        const int style = below(6);
        for (int k = 0; k < 3 * V; k++)
            verts[k] = style == 0 ? (below(10) ? uniform() : hostile()) : style == 1 ? (uniform() * 2 - 1) * 1e4 + 1e4
                     : style == 2 ? floor(uniform() * 3) : uniform() * 2 - 1; /* 2: many coincident vertices and edges */
        const int bad_index = below(5) == 0;
        for (int k = 0; k < 3 * T; k++)
            tris[k] = !bad_index || below(12) ? (V > 0 ? below(V) : 0) : below(2 * V + 3) - V - 1;
        shg_scene *scene = NULL;
        shg_status st = shg_scene_create(V ? verts : NULL, (size_t)V, tris, (size_t)T, &scene);
        if (st != SHG_OK) {
            if (scene || !shg_last_error_message()[0] || st != SHG_ERR_INVALID_ARGUMENT) {
                fprintf(stderr, "scene_create: status %d, handle %p, message '%s'\n", st, (void *)scene,
                        shg_last_error_message());
                return 1;
            }
            refused++;
            free(verts); free(tris);
            continue;
        }
        const int M = 1 + below(40);
        double *o = malloc((size_t)M * 3 * sizeof(double)), *d = malloc((size_t)M * 3 * sizeof(double));
        double *tn = malloc((size_t)M * sizeof(double)), *tf = malloc((size_t)M * sizeof(double));
        uint8_t *hits = malloc((size_t)M);
        for (int k = 0; k < 3 * M; k++) {
            o[k] = below(8) ? uniform() * 4 - 2 : hostile();
            d[k] = below(8) ? uniform() * 2 - 1 : hostile();
        }
        for (int k = 0; k < M; k++) {
            tn[k] = below(8) ? uniform() * 0.1 : hostile();
            tf[k] = below(8) ? 1 + uniform() * 10 : hostile();
        }
        st = shg_occluded(scene, o, d, below(2) ? tn : NULL, below(2) ? tf : NULL, (size_t)M, hits, 1 + below(3),
                          NULL);
        if (st == SHG_OK) {
            for (int k = 0; k < M; k++)
                if (hits[k] > 1) { fprintf(stderr, "hit flag %d\n", hits[k]); return 1; }
            ok++;
        } else if (st != SHG_ERR_INVALID_ARGUMENT) {
            fprintf(stderr, "occluded: unexpected status %d: %s\n", st, shg_last_error_message());
            return 1;
        } else {
            refused++;
        }
        const int N = below(18), R = below(40) - 2;
        double *tr = malloc((size_t)M * (size_t)(N > 0 ? N * N : 1) * sizeof(double));
        double *th = malloc((size_t)M * (size_t)(N > 0 ? N * N : 1) * sizeof(double));
        double off = below(6) ? uniform() * 2 : hostile();
        shg_light_ends ends = {below(2) ? scene : NULL, NULL, NULL, below(2) ? scene : NULL};
        if (below(2)) ends.mounts = ends.mount_backs = scene;   /* the scene itself as light surfaces */
        st = shg_shadowed_transfer(scene, below(4) ? &ends : NULL, o, d, (size_t)M, N, R, next_u64(), off, tr,
                                       below(2) ? th : NULL, NULL, 1 + below(3), NULL);
        if (st == SHG_OK) {
            for (size_t k = 0; k < (size_t)M * (size_t)(N * N); k++)
                if (!isfinite(tr[k])) { fprintf(stderr, "non-finite transfer at occlusion iteration %d\n", it); return 1; }
            ok++;
        } else if (st != SHG_ERR_INVALID_ARGUMENT) {
            fprintf(stderr, "shadowed_transfer: unexpected status %d: %s\n", st, shg_last_error_message());
            return 1;
        } else {
            refused++;
        }
        double boxes[12];
        for (int k = 0; k < 12; k++) boxes[k] = below(6) ? uniform() * 4 - 2 : hostile();
        for (int k = 0; k < 3; k++) /* mostly well-ordered boxes */
            if (below(4) && boxes[k] > boxes[3 + k]) { const double t = boxes[k]; boxes[k] = boxes[3 + k]; boxes[3 + k] = t; }
        st = shg_transfer_rays_meet_boxes(o, d, (size_t)M, R, next_u64(), boxes, (size_t)below(3), hits, 1 + below(3), NULL);
        if (st == SHG_OK) ok++;
        else if (st != SHG_ERR_INVALID_ARGUMENT) {
            fprintf(stderr, "rays_meet_boxes: unexpected status %d: %s\n", st, shg_last_error_message());
            return 1;
        } else refused++;
        shg_scene_destroy(scene);
        free(verts); free(tris); free(o); free(d); free(tn); free(tf); free(hits); free(tr); free(th);
    }
    *ok_out = ok;
    *refused_out = refused;
    return 0;
}

/* Grid sampling (shg_interp_sample) on a context of n_threads and isa (a refused isa is the
 * status): half the time a fresh one, else one kept per isa across iterations, so that
 * scratch grown for one grid is reused by the next (ASan sees any undersized reuse). */
static shg_context *g_kept[SHG_ISA_COUNT + 1];

static shg_status sample(const shg_grid_desc *g, const double *pts, size_t M, shg_interp_method method,
                         const shg_interp_output *out, int n_threads, shg_isa isa) {
    const int slot = (int)isa + 1, keep = slot >= 0 && slot <= SHG_ISA_COUNT && below(2);
    shg_context *ctx = keep ? g_kept[slot] : NULL;
    shg_status st = SHG_OK;
    if (!ctx) st = shg_context_create(n_threads, isa, &ctx);
    if (st != SHG_OK) return st;
    if (keep) g_kept[slot] = ctx;
    st = shg_interp_sample(ctx, g, pts, M, method, out);
    if (!keep) shg_context_destroy(ctx);
    return st;
}

/* The fused radiance output of transfer rows (or, with normals, made from them). */
static shg_interp_output radiance_out(const double *transfer, const double *normals, const double *weights,
                                      const double *albedo, double *rad, const int64_t *rows, int accumulate,
                                      const int64_t *ranges, size_t n_ranges) {
    shg_interp_output o;
    memset(&o, 0, sizeof o);
    o.kind = SHG_OUT_RADIANCE;
    o.as.radiance.transfer.kind = normals ? SHG_TRANSFER_NORMALS : SHG_TRANSFER_ROWS;
    o.as.radiance.transfer.data = transfer;
    o.as.radiance.transfer.normals = normals;
    o.as.radiance.transfer.band_weights = weights;
    o.as.radiance.albedo = albedo;
    o.as.radiance.radiance = rad;
    o.as.radiance.rows = rows;
    o.as.radiance.accumulate = accumulate;
    o.as.radiance.ranges = ranges;
    o.as.radiance.n_ranges = n_ranges;
    return o;
}

/* A change of n_mix colour factors on interleaved transfer rows, added to radiance. */
static shg_interp_output change_out(const double *inter, const double *albedo, const double *mix, int n_mix,
                                    double *rad, const int64_t *rows, const int64_t *ranges, size_t n_ranges) {
    shg_interp_output o;
    memset(&o, 0, sizeof o);
    o.kind = SHG_OUT_RADIANCE_CHANGE;
    o.as.radiance_change.transfer.kind = SHG_TRANSFER_INTERLEAVED;
    o.as.radiance_change.transfer.data = inter;
    o.as.radiance_change.albedo = albedo;
    o.as.radiance_change.radiance = rad;
    o.as.radiance_change.rows = rows;
    o.as.radiance_change.mix = mix;
    o.as.radiance_change.n_mix = n_mix;
    o.as.radiance_change.ranges = ranges;
    o.as.radiance_change.n_ranges = n_ranges;
    return o;
}

/* float32 coefficients into a caller's layout. */
static shg_interp_output f32_out(float *out, size_t ps, size_t cs, size_t n) {
    shg_interp_output o;
    memset(&o, 0, sizeof o);
    o.kind = SHG_OUT_COEFFS_F32;
    o.as.coeffs_f32.out = out;
    o.as.coeffs_f32.point_stride = ps;
    o.as.coeffs_f32.chan_stride = cs;
    o.as.coeffs_f32.n_coeffs = n;
    return o;
}

int main(int argc, char **argv) {
    const int iterations = argc > 1 ? atoi(argv[1]) : 1000;
    int ok = 0, refused = 0, sphere_evals = 0, sphere_refusals = 0;
    for (int it = 0; it < iterations; it++) {
        const int P = below(4);
        int32_t counts[4];
        int V = 0;
        for (int i = 0; i < P; i++) {
            counts[i] = below(60) - 2; /* includes < 3 and > SHG_PIECE_MAX */
            if (counts[i] > 0) V += counts[i];
        }
        double *verts = malloc((size_t)(V > 0 ? V : 1) * 3 * sizeof(double));
        double radiance[12];
        uint8_t sided[4];
        const int style = below(5);
        for (int k = 0; k < V; k++) {
            double x = uniform() * 2 - 1, y = uniform() * 2 - 1;
            switch (style) {
            case 0: verts[3 * k] = x; verts[3 * k + 1] = y; verts[3 * k + 2] = 1.5; break;           /* planar */
            case 1: verts[3 * k] = x * 1e-7; verts[3 * k + 1] = y * 1e-7; verts[3 * k + 2] = 1e-4; break; /* tiny */
            case 2: verts[3 * k] = hostile(); verts[3 * k + 1] = hostile(); verts[3 * k + 2] = hostile(); break;
            case 3: verts[3 * k] = 0.25; verts[3 * k + 1] = 0.5; verts[3 * k + 2] = 1.0; break;      /* one point */
            default: verts[3 * k] = x; verts[3 * k + 1] = y; verts[3 * k + 2] = x * y; break;         /* curved */
            }
        }
        for (int i = 0; i < 3 * P; i++) radiance[i] = below(6) ? uniform() : hostile();
        for (int i = 0; i < P; i++) sided[i] = (uint8_t)below(2);
        /* Sometimes lie about the vertex count. */
        const size_t claimed = (size_t)V + (size_t)(below(8) == 0 ? below(3) : 0);
        shg_lightset *ls = NULL;
        shg_status st = shg_lightset_create(claimed ? verts : NULL, claimed, counts, (size_t)P, radiance, sided, &ls);
        if (claimed > (size_t)V && st == SHG_OK) {
            fprintf(stderr, "accepted a vertex count larger than the counts\n");
            return 1;
        }
        if (st != SHG_OK) {
            if (ls != NULL || shg_last_error_message()[0] == 0) {
                fprintf(stderr, "error %d without message or with a handle\n", st);
                return 1;
            }
            refused++;
            free(verts);
            continue;
        }
        /* Sphere lights on top, hard and soft, some hostile (refused by index, nothing appended). */
        if (s_below(2)) {
            const int S = s_below(6);
            double cen[18], rr[6], srad[18];
            uint8_t soft[6];
            for (int i = 0; i < S; i++) {
                for (int k = 0; k < 3; k++) {
                    cen[3 * i + k] = s_below(12) ? s_uniform() * 4 - 2 : s_hostile();
                    srad[3 * i + k] = s_below(12) ? s_uniform() : s_hostile();
                }
                rr[i] = s_below(10) ? (s_below(4) ? s_uniform() : s_uniform() * 1e-7) : s_below(2) ? 0.0 : s_hostile();
                soft[i] = (uint8_t)s_below(3); /* any nonzero byte is soft */
            }
            const int nulls = s_below(20) == 0;
            double cones[66];
            const int with_cones = c_below(2);
            for (int i = 0; i < S; i++) fuzz_cone(cones + 11 * i);
            const shg_status ss = shg_lightset_add_spheres(ls, nulls ? NULL : cen, rr, srad, s_below(4) ? soft : NULL,
                                                           (size_t)S, with_cones ? cones : NULL);
            sphere_refusals += ss != SHG_OK;
            if (ss == SHG_OK ? shg_lightset_sphere_count(ls) != (size_t)S
                             : (shg_lightset_sphere_count(ls) != 0 || !shg_last_error_message()[0] ||
                                (ss != SHG_ERR_INVALID_SPHERE && ss != SHG_ERR_INVALID_ARGUMENT))) {
                fprintf(stderr, "add_spheres: status %d, %zu spheres, message '%s'\n", ss, shg_lightset_sphere_count(ls),
                        shg_last_error_message());
                return 1;
            }
        }
        const int M = 1 + below(20), N = below(18); /* N out of range sometimes */
        double *pts = malloc((size_t)M * 3 * sizeof(double));
        for (int k = 0; k < 3 * M; k++) pts[k] = below(10) ? uniform() * 4 - 2 : hostile();
        const size_t nc = (size_t)(N > 0 ? N * N : 1);
        double *coeffs = malloc((size_t)M * nc * 3 * sizeof(double));
        double *grads = malloc((size_t)M * nc * 9 * sizeof(double));
        /* (grads zeroed first: finite whether or not this call writes them; the draws below
         * stay in the order they always had, so the cases after them stay the same) */
        memset(grads, 0, (size_t)M * nc * 9 * sizeof(double));
        st = shg_eval(ls, pts, (size_t)M, N, coeffs, below(2) ? grads : NULL, 1 + below(3),
                      (shg_isa)(below(4) - 1), NULL);
        if (st == SHG_OK) {
            for (size_t k = 0; k < (size_t)M * nc * 3; k++)
                if (!isfinite(coeffs[k])) {
                    fprintf(stderr, "non-finite coefficient at iteration %d (%zu spheres)\n", it,
                            shg_lightset_sphere_count(ls));
                    return 1;
                }
            /* spheres (spots included) alone: finite gradients as well */
            if (P == 0)
                for (size_t k = 0; k < (size_t)M * nc * 9; k++)
                    if (!isfinite(grads[k])) {
                        fprintf(stderr, "non-finite sphere gradient at iteration %d (%zu spheres)\n", it,
                                shg_lightset_sphere_count(ls));
                        return 1;
                    }
            ok++;
            sphere_evals += shg_lightset_sphere_count(ls) > 0;
        } else if (st != SHG_ERR_INVALID_ARGUMENT && st != SHG_ERR_UNSUPPORTED_ISA) {
            fprintf(stderr, "unexpected status %d: %s\n", st, shg_last_error_message());
            return 1;
        } else {
            refused++;
        }
        if (N >= 1 && N <= SHG_MAX_BANDS && below(2)) {
            /* the factored node form: lights along one factor (or lying about it), hostile mix;
             * RGB nodes must be mix x the factor stored aside, both finite */
            const size_t bs = 3 * nc + (size_t)below(3), ns = 4 * bs + (size_t)below(2) * bs;
            double *nodes = calloc((size_t)M * ns, sizeof(double)), *fac = calloc((size_t)M * 4 * bs, sizeof(double));
            double mix[9], rad1[12];
            for (int k = 0; k < 9; k++) mix[k] = below(8) ? uniform() * 2 - 1 : hostile();
            for (int i = 0; i < P; i++) {
                rad1[3 * i] = below(8) ? uniform() : hostile();
                rad1[3 * i + 1] = below(10) ? 0.0 : uniform(); /* sometimes beyond the one factor */
                rad1[3 * i + 2] = 0.0;
            }
            shg_lightset *l1 = NULL;
            if (shg_lightset_create(verts, (size_t)V, counts, (size_t)P, rad1, sided, &l1) == SHG_OK) {
                if (s_below(2)) { /* spheres along the factor too (sometimes beyond it: refused) */
                    const double c1[6] = {s_uniform(), s_uniform(), s_uniform() + 1, -s_uniform(), s_uniform(), -1};
                    const double r1[2] = {0.1 + s_uniform(), s_uniform() * 1e-6};
                    const double e1[6] = {s_uniform(), 0, 0, s_uniform(), s_below(10) ? 0.0 : s_uniform(), 0};
                    const uint8_t s1[2] = {(uint8_t)s_below(2), (uint8_t)s_below(2)};
                    double k1[22];
                    for (int i = 0; i < 22; i++) k1[i] = 0.0;
                    k1[0] = k1[4] = k1[8] = 1.0; /* a valid spot along -z, and no cone */
                    k1[9] = c_uniform() * 2 - 1;
                    k1[10] = c_below(2) ? INFINITY : 1.0 + c_uniform() * 10;
                    k1[20] = -1.0;
                    if (shg_lightset_add_spheres(l1, c1, r1, e1, s1, 2, c_below(2) ? k1 : NULL) != SHG_OK) {
                        fprintf(stderr, "add_spheres refused valid spheres: %s\n", shg_last_error_message());
                        return 1;
                    }
                }
                const int nf = below(10) ? 1 : below(5) - 1;
                const shg_status sf = shg_eval_nodes_factored(l1, pts, (size_t)M, N, nodes, ns, bs, 1, below(2), NULL,
                                                              NULL, fac, 4 * bs, mix, nf, 1 + below(3),
                                                              (shg_isa)(below(4) - 1), NULL);
                if (sf == SHG_OK) {
                    for (int k = 0; k < M; k++)
                        for (int b = 0; b < 4; b++)
                            for (size_t i = 0; i < nc; i++) {
                                const double f = fac[(size_t)k * 4 * bs + (size_t)b * bs + i];
                                for (int ch = 0; ch < 3; ch++) {
                                    const double v = nodes[(size_t)k * ns + (size_t)b * bs + (size_t)ch * nc + i];
                                    /* (several factors: only finiteness is checked) */
                                    if (!isfinite(v) || !isfinite(f) ||
                                        (nf == 1 && fabs(v - mix[ch] * f) > 1e-12 * (fabs(v) + 1e-300) + 1e-300)) {
                                        fprintf(stderr, "factored nodes differ at iteration %d: %.17g vs %.17g x %.17g\n", it,
                                                v, mix[ch * nf], f);
                                        return 1;
                                    }
                                }
                            }
                } else if (sf != SHG_ERR_INVALID_ARGUMENT && sf != SHG_ERR_UNSUPPORTED_ISA) {
                    fprintf(stderr, "unexpected factored status %d: %s\n", sf, shg_last_error_message());
                    return 1;
                }
                shg_lightset_destroy(l1);
            }
            free(nodes); free(fac);
        }
        shg_lightset_destroy(ls);
        free(verts); free(pts); free(coeffs); free(grads);
    }
    /* Grid interpolation: random shapes, sparse slot maps (some -1, some out
     * of range), hostile points and strides, every method and output form. */
    int interp_ok = 0, interp_refused = 0, f32_accumulated = 0, f32_changes = 0;
    for (int it = 0; it < iterations; it++) {
        shg_grid_desc g;
        memset(&g, 0, sizeof g);
        const int sane = below(4) != 0; /* most grids valid, so the loops themselves get exercised */
        for (int a = 0; a < 3; a++) {
            g.shape[a] = sane ? 2 + below(4) : below(5);
            g.lo[a] = sane || below(2) ? uniform() * 2 - 1 : hostile();
            g.spacing[a] = sane || below(2) ? 0.1 + uniform() : hostile();
        }
        g.n_bands = sane ? 1 + below(16) : below(18);
        g.blocks = sane ? 8 : (int[]){1, 4, 8, 3}[below(4)];
        const size_t n3 = (size_t)(g.n_bands > 0 ? 3 * g.n_bands * g.n_bands : 3);
        g.block_stride = n3 + (size_t)below(9) - (!sane && below(4) == 0 ? 2 : 0);
        const size_t cells = (size_t)(g.shape[0] > 0 ? g.shape[0] : 1) * (size_t)(g.shape[1] > 0 ? g.shape[1] : 1) *
                             (size_t)(g.shape[2] > 0 ? g.shape[2] : 1);
        g.n_nodes = (size_t)(1 + below(20));
        int32_t *slot = malloc(cells * sizeof(int32_t));
        for (size_t k = 0; k < cells; k++)
            slot[k] = sane ? below((int)g.n_nodes) : below(6) ? below((int)g.n_nodes + 2) - 1 : below(1000) - 500;
        g.node_slot = slot;
        double *nodes = malloc((g.n_nodes ? g.n_nodes : 1) * (size_t)g.blocks * (g.block_stride + 16) * sizeof(double));
        for (size_t k = 0; k < (g.n_nodes ? g.n_nodes : 1) * (size_t)g.blocks * (g.block_stride + 16); k++)
            nodes[k] = uniform();
        g.nodes = nodes;
        const int M = 1 + below(30);
        double *pts = malloc((size_t)M * 3 * sizeof(double));
        for (int k = 0; k < 3 * M; k++) {
            const int a = k % 3;
            const double extent = g.spacing[a] * (g.shape[a] - 1);
            pts[k] = sane && below(20) ? g.lo[a] + uniform() * extent : below(4) ? uniform() * 4 - 2 : hostile();
        }
        const size_t nq = (g.n_bands > 0 ? (size_t)g.n_bands * (size_t)g.n_bands : 1);
        double *coeffs = malloc((size_t)M * nq * 3 * sizeof(double));
        double *transfer = malloc((size_t)M * nq * sizeof(double));
        double *albedo = malloc((size_t)M * 3 * sizeof(double));
        double *rad = calloc((size_t)M * 3, sizeof(double));
        int64_t *rows = malloc((size_t)M * sizeof(int64_t));
        for (size_t k = 0; k < (size_t)M * nq; k++) transfer[k] = uniform();
        for (int k = 0; k < 3 * M; k++) albedo[k] = uniform();
        for (int k = 0; k < M; k++) rows[k] = sane || below(12) ? (M - 1 - k) : below(3 * M) - M;
        const int fused = below(2), diffuse = fused && below(2);
        const shg_interp_method method = (shg_interp_method)(sane ? below(3) : below(4) - (below(9) == 0));
        shg_status st;
        if (diffuse) { /* normals in place of transfer rows: unit, or hostile; band weights with zeros */
            double *normals = malloc((size_t)M * 3 * sizeof(double));
            double weights[SHG_MAX_BANDS + 1];
            for (int k = 0; k < M; k++) { /* unit, or (rarely) anything */
                double *n = normals + 3 * k, q = 0;
                for (int a = 0; a < 3; a++) q += (n[a] = uniform() * 2 - 1) * n[a];
                for (int a = 0; a < 3; a++) n[a] = q > 0 && (sane || below(4)) ? n[a] / sqrt(q) : hostile();
            }
            for (int l = 0; l <= SHG_MAX_BANDS; l++) weights[l] = below(3) ? uniform() : sane || below(6) ? 0.0 : hostile();
            const shg_interp_output o = radiance_out(NULL, normals, weights, albedo, rad, below(2) ? rows : NULL,
                                                     below(2), NULL, 0);
            st = sample(&g, pts, (size_t)M, method, &o, 1 + below(3), (shg_isa)(below(4) - 1));
            free(normals);
        } else {
            shg_interp_output o = radiance_out(transfer, NULL, NULL, albedo, rad, below(2) ? rows : NULL, below(2),
                                               NULL, 0);
            if (!fused) {
                memset(&o, 0, sizeof o);
                o.kind = SHG_OUT_COEFFS;
                o.as.coeffs.coeffs = coeffs;
            }
            st = sample(&g, pts, (size_t)M, method, &o, 1 + below(3), (shg_isa)(below(4) - 1));
        }
        if (st == SHG_OK && fused && !diffuse && below(2)) {
            /* the range form: random (sometimes hostile) ranges; rows must be a permutation here.
             * Points it shades must get the whole call's bits; others must stay untouched. */
            int64_t ranges[8];
            const size_t nr = (size_t)below(5);
            int64_t at = 0;
            for (size_t r = 0; r < nr; r++) {
                const int64_t a = at + below(M + 1 - (int)at > 0 ? M + 1 - (int)at : 1);
                const int64_t b = a + below(M + 1 - (int)a > 0 ? M + 1 - (int)a : 1);
                ranges[2 * r] = sane || below(6) ? a : below(3 * M) - M;
                ranges[2 * r + 1] = sane || below(6) ? b : below(3 * M) - M;
                at = b;
            }
            int64_t *perm = malloc((size_t)M * sizeof(int64_t));
            for (int k = 0; k < M; k++) perm[k] = M - 1 - k;
            double *whole = calloc((size_t)M * 3, sizeof(double)), *part = malloc((size_t)M * 3 * sizeof(double));
            for (int k = 0; k < 3 * M; k++) part[k] = -7.0;
            const shg_interp_output ow = radiance_out(transfer, NULL, NULL, albedo, whole, perm, 0, NULL, 0);
            const shg_interp_output orr = radiance_out(transfer, NULL, NULL, albedo, part, perm, 0, ranges, nr);
            const shg_status sw = sample(&g, pts, (size_t)M, method, &ow, 1, SHG_ISA_AUTO);
            const shg_status sr = sample(&g, pts, (size_t)M, method, &orr, 1 + below(3), (shg_isa)(below(4) - 1));
            if (sr == SHG_OK && sw == SHG_OK) {
                for (int p = 0; p < M; p++) {
                    int inside = 0;
                    for (size_t r = 0; r < nr; r++) inside |= p >= ranges[2 * r] && p < ranges[2 * r + 1];
                    for (int ch = 0; ch < 3; ch++) {
                        /* (arbitrary ranges: equal to rounding; runs of whole cells are checked
                         * bit for bit in tests/core/test_incremental_shading.py) */
                        const double got = part[3 * perm[p] + ch], want = whole[3 * perm[p] + ch];
                        if (inside ? !(fabs(got - want) <= 1e-12 * (fabs(want) + 1e-300)) : got != -7.0) {
                            fprintf(stderr, "range shading differs at interpolation iteration %d: p %d of %d, inside %d, got %.17g want %.17g, method %d, ranges %zu\n", it, p, M, inside, got, whole[3 * perm[p] + ch], (int)method, nr);
                            for (size_t r = 0; r < nr; r++) fprintf(stderr, "  [%lld, %lld)\n", (long long)ranges[2*r], (long long)ranges[2*r+1]);
                            return 1;
                        }
                    }
                }
            } else if (sr != SHG_OK && sr != SHG_ERR_INVALID_ARGUMENT && sr != SHG_ERR_UNSUPPORTED_ISA) {
                fprintf(stderr, "unexpected range shading status %d: %s\n", sr, shg_last_error_message());
                return 1;
            }
            if (sr == SHG_OK && sw == SHG_OK && below(2)) {
                /* the added form on interleaved rows with mix = identity: whole + (-7) inside the
                 * ranges, -7 elsewhere; and a hostile mix or n_mix is refused by name */
                const size_t L = SHG_TRANSFER_LANES, blocks = ((size_t)M + L - 1) / L;
                double *inter = calloc(blocks * nq * L, sizeof(double));
                for (int k = 0; k < M; k++)
                    for (size_t i = 0; i < nq; i++) inter[((size_t)k / L * nq + i) * L + (size_t)k % L] = transfer[(size_t)k * nq + i];
                double eye[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
                const int nm = below(8) ? 3 : below(6) - 1;
                const int spoilt = below(10) == 0;
                if (spoilt) eye[below(9)] = hostile();
                for (int k = 0; k < 3 * M; k++) part[k] = -7.0;
                const shg_interp_output oa = change_out(inter, albedo, eye, nm, part, perm, ranges, nr);
                const shg_status sa = sample(&g, pts, (size_t)M, method, &oa, 1 + below(3), (shg_isa)(below(4) - 1));
                if (sa == SHG_OK && nm == 3 && !spoilt) {
                    for (int p = 0; p < M; p++) {
                        int inside = 0;
                        for (size_t r = 0; r < nr; r++) inside |= p >= ranges[2 * r] && p < ranges[2 * r + 1];
                        for (int ch = 0; ch < 3; ch++) {
                            const double got = part[3 * perm[p] + ch], want = inside ? whole[3 * perm[p] + ch] - 7.0 : -7.0;
                            if (!(fabs(got - want) <= 1e-12 * (fabs(want) + 1.0))) {
                                fprintf(stderr, "added range shading differs at iteration %d: got %.17g want %.17g\n", it, got, want);
                                return 1;
                            }
                        }
                    }
                } else if (sa != SHG_OK && sa != SHG_ERR_INVALID_ARGUMENT && sa != SHG_ERR_UNSUPPORTED_ISA) {
                    fprintf(stderr, "unexpected added range status %d: %s\n", sa, shg_last_error_message());
                    return 1;
                }
                if (method != SHG_INTERP_HERMITE_FD) {
                    /* one colour factor (channel 0, a random colour) added in float64, then in
                     * float32 lanes from a float32 copy of channel 0 (its stride sometimes no
                     * multiple of 16, or short: refused): within the stated bound, with nodes in
                     * [0, 1) (band l's corner bound below sqrt(2l+1) (1 + spacing)) */
                    const int nb32 = g.blocks < 4 ? g.blocks : 4;
                    const size_t bs32 = (nq + 15) / 16 * 16 + (below(8) == 0 ? 8 : 0) - (below(10) == 0 ? 16 : 0);
                    float *n32 = calloc((g.n_nodes ? g.n_nodes : 1) * (size_t)nb32 * (bs32 + 1), sizeof(float));
                    for (size_t k = 0; k < g.n_nodes; k++)
                        for (int b = 0; b < nb32; b++)
                            for (size_t q = 0; q < nq && q < bs32; q++)
                                n32[(k * (size_t)nb32 + (size_t)b) * bs32 + q] =
                                    (float)nodes[(k * (size_t)g.blocks + (size_t)b) * g.block_stride + q];
                    shg_grid_desc g32 = g;
                    g32.nodes_f32 = n32;
                    g32.block_stride_f32 = bs32;
                    const double colour[3] = {uniform() * 2 - 1, uniform() * 2, -uniform()};
                    double *f64 = malloc((size_t)M * 3 * sizeof(double)), *f32 = malloc((size_t)M * 3 * sizeof(double));
                    for (int k = 0; k < 3 * M; k++) f64[k] = f32[k] = -7.0;
                    const shg_interp_output o64 = change_out(inter, albedo, colour, 1, f64, perm, ranges, nr);
                    const shg_interp_output o32 = change_out(inter, albedo, colour, 1, f32, perm, ranges, nr);
                    const shg_status s64 = sample(&g, pts, (size_t)M, method, &o64, 1 + below(3), (shg_isa)(below(4) - 1));
                    const shg_status s32 = sample(&g32, pts, (size_t)M, method, &o32, 1 + below(3), (shg_isa)(below(4) - 1));
                    if (s64 == SHG_OK && s32 == SHG_OK) {
                        double most = 0.0;
                        for (int a = 0; a < 3; a++) most = fmax(most, g.spacing[a]);
                        for (int p = 0; p < M; p++) {
                            double scale = 0.0;
                            for (int l = 0; l < g.n_bands; l++) {
                                double tl = 0.0;
                                for (int i = l * l; i < (l + 1) * (l + 1); i++)
                                    tl += transfer[(size_t)p * nq + (size_t)i] * transfer[(size_t)p * nq + (size_t)i];
                                scale += sqrt(tl) * sqrt(2.0 * l + 1.0) * (1.0 + most);
                            }
                            for (int ch = 0; ch < 3; ch++) {
                                const double got = f32[3 * perm[p] + ch], want = f64[3 * perm[p] + ch];
                                const double bound = SHG_F32_CHANGE_GAMMA * fabs(albedo[3 * p + ch] * colour[ch]) * scale;
                                if (!(fabs(got - want) <= bound + 1e-15 * fabs(want))) {
                                    fprintf(stderr, "float32 change off at iteration %d: got %.17g want %.17g\n", it, got, want);
                                    return 1;
                                }
                            }
                        }
                        f32_changes++;
                    } else if ((s64 != SHG_OK && s64 != SHG_ERR_INVALID_ARGUMENT && s64 != SHG_ERR_UNSUPPORTED_ISA) ||
                               (s32 != SHG_OK && s32 != SHG_ERR_INVALID_ARGUMENT && s32 != SHG_ERR_UNSUPPORTED_ISA)) {
                        fprintf(stderr, "unexpected float32 change status %d / %d: %s\n", s64, s32, shg_last_error_message());
                        return 1;
                    }
                    free(n32); free(f64); free(f32);
                }
                free(inter);
            }
            free(perm); free(whole); free(part);
        }
        if (st == SHG_OK && !fused && below(2)) {
            /* the float32 layout form: random (sometimes overlapping) strides into a buffer
             * sized exactly for them (ASan names any write past it); each value must be the
             * float64 coefficient just computed, rounded once */
            const size_t n = nq - (size_t)below((int)nq) * (below(3) == 0), cs = n + (size_t)below(5) - (below(8) == 0);
            const size_t ps = 2 * cs + n + (size_t)below(9) - (below(8) == 0 ? 1 + (size_t)below(3) : 0);
            const size_t len = (size_t)(M - 1) * ps + 2 * cs + n;
            float *f32 = malloc((len ? len : 1) * sizeof(float));
            const shg_interp_output o2 = f32_out(f32, ps, cs, n);
            const shg_status s2 = sample(&g, pts, (size_t)M, method, &o2, 1 + below(3), (shg_isa)(below(4) - 1));
            if (s2 == SHG_OK) {
                for (int p = 0; p < M; p++)
                    for (int ch = 0; ch < 3; ch++)
                        for (size_t i = 0; i < n; i++)
                            if (f32[(size_t)p * ps + (size_t)ch * cs + i] != (float)coeffs[((size_t)p * nq + i) * 3 + (size_t)ch]) {
                                fprintf(stderr, "float32 coefficients differ at interpolation iteration %d\n", it);
                                return 1;
                            }
            } else if (s2 != SHG_ERR_INVALID_ARGUMENT && s2 != SHG_ERR_UNSUPPORTED_ISA) {
                fprintf(stderr, "unexpected float32 interpolation status %d: %s\n", s2, shg_last_error_message());
                return 1;
            }
            /* again accumulated in float32 from a float32 copy of blocks 0..3 (shg_grid_desc.nodes_f32),
             * its stride sometimes no multiple of 16 or short of the values read (refused by name):
             * within the stated bound of the float64 coefficient (nodes in [0, 1): every corner
             * magnitude below 3 * (1 + spacing) per value) */
            const int nb32 = g.blocks < 4 ? g.blocks : 4;
            const size_t bs32 = (g.block_stride + 15) / 16 * 16 + (below(8) == 0 ? (size_t)below(3) * 8 : 0) -
                                (below(10) == 0 ? 16 : 0);
            float *n32 = malloc((g.n_nodes ? g.n_nodes : 1) * (size_t)nb32 * (bs32 + 1) * sizeof(float));
            for (size_t k = 0; k < g.n_nodes; k++)
                for (int b = 0; b < nb32; b++)
                    for (size_t q = 0; q < bs32 + 1; q++)
                        n32[(k * (size_t)nb32 + (size_t)b) * bs32 + q] =
                            q < g.block_stride ? (float)nodes[(k * (size_t)g.blocks + (size_t)b) * g.block_stride + q] : 0.0f;
            shg_grid_desc g32 = g;
            g32.nodes_f32 = n32;
            g32.block_stride_f32 = bs32;
            const shg_interp_output o3 = f32_out(f32, ps, cs, n);
            const shg_status s3 = sample(&g32, pts, (size_t)M, method, &o3, 1 + below(3), (shg_isa)(below(4) - 1));
            if (s3 == SHG_OK) {
                double most = 0.0;
                for (int a = 0; a < 3; a++) most = fmax(most, g.spacing[a]);
                const double bound = SHG_F32_ACCUMULATION_GAMMA * 3.0 * (1.0 + most) * sqrt((double)n);
                for (int p = 0; p < M; p++)
                    for (int ch = 0; ch < 3; ch++)
                        for (size_t i = 0; i < n; i++) {
                            const double want = coeffs[((size_t)p * nq + i) * 3 + (size_t)ch];
                            if (!(fabs((double)f32[(size_t)p * ps + (size_t)ch * cs + i] - want) <= bound)) {
                                fprintf(stderr, "float32-accumulated coefficients off at interpolation iteration %d\n", it);
                                return 1;
                            }
                        }
                f32_accumulated++;
            } else if (s3 != SHG_ERR_INVALID_ARGUMENT && s3 != SHG_ERR_UNSUPPORTED_ISA) {
                fprintf(stderr, "unexpected float32-accumulation status %d: %s\n", s3, shg_last_error_message());
                return 1;
            }
            free(n32);
            free(f32);
        }
        if (st == SHG_OK) {
            for (int k = 0; k < 3 * M; k++)
                if (fused && !isfinite(rad[k])) {
                    fprintf(stderr, "non-finite radiance at interpolation iteration %d\n", it);
                    return 1;
                }
            interp_ok++;
        } else if (st != SHG_ERR_INVALID_ARGUMENT && st != SHG_ERR_UNSUPPORTED_ISA) {
            fprintf(stderr, "unexpected interpolation status %d: %s\n", st, shg_last_error_message());
            return 1;
        } else {
            interp_refused++;
        }
        free(slot); free(nodes); free(pts); free(coeffs); free(transfer); free(albedo); free(rad); free(rows);
    }
    for (int k = 0; k <= SHG_ISA_COUNT; k++) shg_context_destroy(g_kept[k]);
    printf("fuzz: spheres ok (%d evaluations with spheres, %d sphere sets refused)\n", sphere_evals, sphere_refusals);
    if (iterations >= 200 && sphere_evals == 0) {
        fprintf(stderr, "sphere lights were never evaluated\n");
        return 1;
    }
    int occ_ok = 0, occ_refused = 0;
    if (fuzz_occlusion(iterations, &occ_ok, &occ_refused)) return 1;
    printf("fuzz: occlusion ok (%d calls, %d clean refusals)\n", occ_ok, occ_refused);
    printf("fuzz: ok (%d evaluations, %d clean refusals; %d interpolations, %d clean refusals, %d of them also "
           "accumulated in float32, %d changes added in float32)\n", ok, refused, interp_ok, interp_refused,
           f32_accumulated, f32_changes);
    if (iterations >= 200 && (f32_accumulated == 0 || f32_changes == 0)) {
        fprintf(stderr, "the float32 accumulation was never exercised\n");
        return 1;
    }
    return 0;
}
