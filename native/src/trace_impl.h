/*
 * trace_impl.h - the occlusion traversal of one ray, included once per ISA:
 * by trace.c (baseline, SHG_TRACE_FN = shg_occluded_one_base) and by
 * trace_avx2.c (compiled with -mavx2, SHG_TRACE_FN = shg_occluded_one_avx2).
 * The node test is 8 lanes (vec_f8.h: one AVX2 register, or two SSE
 * registers in the baseline), the triangle test 8 lanes too; both
 * without fused multiply-adds, so every build computes the same floats.
 */
#include "bvh.h"
#include "platform.h"
#include "vec_f4.h"
#include "vec_f8.h"

#include <float.h>
#include <math.h>

#if !defined(SHG_TRACE_FN) || !defined(SHG_TRACE_BATCH_FN)
#  error "define SHG_TRACE_FN and SHG_TRACE_BATCH_FN before including trace_impl.h"
#endif

/* Rays in flight per thread in the batch traversal (see SHG_TRACE_BATCH_FN). */
#ifndef SHG_TRACE_SLOTS
#  define SHG_TRACE_SLOTS 16
#endif

/* Inner child c (entry distance t) into kid/kt[0..n], which stay sorted by
 * ascending t: popped from the back of a stack, the farthest comes first.
 * Farthest entry first, for occlusion: measured on the bench scenes (a
 * floor, spheres and a cloud of small triangles; rays leaving receivers on
 * those surfaces) 9-28 % fewer nodes and groups visited per ray than
 * nearest first. The nearest box is mostly the receiver's own surrounding
 * (entry 0, the ray leaving it), where an occluder is least likely; far
 * boxes that the ray still enters hold what stands in its way. */
static inline void insert_by_ascending_t(int32_t *kid, float *kt, int n, int32_t c, float t) {
    int j = n;
    while (j > 0 && kt[j - 1] > t) {
        kid[j] = kid[j - 1];
        kt[j] = kt[j - 1];
        j--;
    }
    kid[j] = c;
    kt[j] = t;
}

/* Per-ray constants of the traversal and of the watertight test. */
typedef struct ray_pre {
    vf8 ox, oy, oz, idx, idy, idz;
    int near[3], far[3]; /* box rows of the entry and exit planes per axis */
    int kx, ky, kz;
    float sx, sy, sz;
    float o[3];
    float tnear, tfar;
} ray_pre;

SHG_INLINE void ray_prepare(const ray_f *r, ray_pre *p) {
    float inv[3];
    for (int a = 0; a < 3; a++) {
        /* a zero component becomes a tiny one: 1/d stays finite, so no 0*inf */
        const float d = fabsf(r->d[a]) < 1e-30f ? (r->d[a] < 0 ? -1e-30f : 1e-30f) : r->d[a];
        inv[a] = 1.0f / d;
        p->near[a] = 2 * a + (d < 0);
        p->far[a] = 2 * a + (d >= 0);
        p->o[a] = r->o[a];
    }
    p->ox = f8_set1(r->o[0]);
    p->oy = f8_set1(r->o[1]);
    p->oz = f8_set1(r->o[2]);
    p->idx = f8_set1(inv[0]);
    p->idy = f8_set1(inv[1]);
    p->idz = f8_set1(inv[2]);
    /* watertight test: kz = the dominant axis, shear the other two onto it */
    const float ax = fabsf(r->d[0]), ay = fabsf(r->d[1]), az = fabsf(r->d[2]);
    p->kz = ax > ay ? (ax > az ? 0 : 2) : (ay > az ? 1 : 2);
    p->kx = (p->kz + 1) % 3;
    p->ky = (p->kx + 1) % 3;
    p->sz = 1.0f / r->d[p->kz];
    p->sx = r->d[p->kx] * p->sz;
    p->sy = r->d[p->ky] * p->sz;
    p->tnear = r->tnear;
    p->tfar = r->tfar;
}

/* Edge function e = bx*ay - by*ax of the sheared vertices, redone in double
 * where the float result is exactly zero (Woop et al. 2013, section 4): the
 * products of floats are exact in double, so only the subtraction rounds.
 * A nonzero double result is kept with its sign even if it underflows float. */
static float edge_double(float ax, float ay, float bx, float by) {
    const double e = (double)bx * (double)ay - (double)by * (double)ax;
    float f = (float)e;
    if (f == 0.0f && e != 0.0) f = e > 0 ? FLT_MIN : -FLT_MIN;
    return f;
}

/* The lanes of a group whose triangle the ray hits with t in (tnear, tfar]
 * (bit k for lane k); the hit of lane k is at t = tt[k] / dd[k]. */
SHG_INLINE unsigned group_lanes(const shg_tri8 *g, const ray_pre *p, vf8 *tt_out, vf8 *dd_out) {
    const vf8 sx = f8_set1(p->sx), sy = f8_set1(p->sy), sz = f8_set1(p->sz);
    const vf8 okx = f8_set1(p->o[p->kx]), oky = f8_set1(p->o[p->ky]), okz = f8_set1(p->o[p->kz]);
    const vf8 az = f8_sub(f8_load(g->v[0][p->kz]), okz);
    const vf8 bz = f8_sub(f8_load(g->v[1][p->kz]), okz);
    const vf8 cz = f8_sub(f8_load(g->v[2][p->kz]), okz);
    const vf8 ax = f8_sub(f8_sub(f8_load(g->v[0][p->kx]), okx), f8_mul(sx, az));
    const vf8 ay = f8_sub(f8_sub(f8_load(g->v[0][p->ky]), oky), f8_mul(sy, az));
    const vf8 bx = f8_sub(f8_sub(f8_load(g->v[1][p->kx]), okx), f8_mul(sx, bz));
    const vf8 by = f8_sub(f8_sub(f8_load(g->v[1][p->ky]), oky), f8_mul(sy, bz));
    const vf8 cx = f8_sub(f8_sub(f8_load(g->v[2][p->kx]), okx), f8_mul(sx, cz));
    const vf8 cy = f8_sub(f8_sub(f8_load(g->v[2][p->ky]), oky), f8_mul(sy, cz));
    vf8 u = f8_sub(f8_mul(cx, by), f8_mul(cy, bx));
    vf8 v = f8_sub(f8_mul(ax, cy), f8_mul(ay, cx));
    vf8 w = f8_sub(f8_mul(bx, ay), f8_mul(by, ax));
    const vf8 zero = f8_set1(0.0f);
    const int zeros = f8_movemask(f8_or(f8_or(f8_eq(u, zero), f8_eq(v, zero)), f8_eq(w, zero)));
    if (zeros) {
        union { vf8 align_; float f[8]; } Ub, Vb, Wb; /* 32-byte aligned for f8_load */
        float *U = Ub.f, *V = Vb.f, *W = Wb.f, AX[8], AY[8], BX[8], BY[8], CX[8], CY[8];
        f8_store(U, u); f8_store(V, v); f8_store(W, w);
        f8_store(AX, ax); f8_store(AY, ay); f8_store(BX, bx); f8_store(BY, by); f8_store(CX, cx); f8_store(CY, cy);
        for (int k = 0; k < 8; k++) {
            if (!((zeros >> k) & 1)) continue;
            U[k] = edge_double(BX[k], BY[k], CX[k], CY[k]);
            V[k] = edge_double(CX[k], CY[k], AX[k], AY[k]);
            W[k] = edge_double(AX[k], AY[k], BX[k], BY[k]);
        }
        u = f8_load(U); v = f8_load(V); w = f8_load(W);
    }
    /* inside: no edge function of either sign against the others */
    const vf8 neg = f8_or(f8_or(f8_lt(u, zero), f8_lt(v, zero)), f8_lt(w, zero));
    const vf8 pos = f8_or(f8_or(f8_gt(u, zero), f8_gt(v, zero)), f8_gt(w, zero));
    const int outside = f8_movemask(f8_and(neg, pos));
    if (outside == 0xFF) return 0u;
    const vf8 det = f8_add(f8_add(u, v), w);
    const vf8 t = f8_add(f8_add(f8_mul(u, f8_mul(sz, az)), f8_mul(v, f8_mul(sz, bz))), f8_mul(w, f8_mul(sz, cz)));
    /* t / det in (tnear, tfar], sign of det folded into t */
    const vf8 sign = f8_signbits(det);
    const vf8 tt = f8_xor(t, sign), dd = f8_abs(det);
    const vf8 ok = f8_and(f8_and(f8_gt(tt, f8_mul(f8_set1(p->tnear), dd)), f8_le(tt, f8_mul(f8_set1(p->tfar), dd))),
                          f8_gt(dd, zero));
    *tt_out = tt;
    *dd_out = dd;
    return (unsigned)f8_movemask(ok) & ~(unsigned)outside & 0xFFu;
}

/* Any hit among the (up to) eight triangles of a group with t in (tnear, tfar]. */
SHG_INLINE int group_hit(const shg_tri8 *g, const ray_pre *p) {
    vf8 tt, dd;
    return group_lanes(g, p, &tt, &dd) != 0;
}

/* The children of node n that the ray enters within (tnear, tfar] (bit k for child k), with
 * their entry distances. The exit distance is widened by 2^-20: float slab distances carry
 * a few ulps of error, and a box must never be skipped that its float triangles would hit. */
SHG_INLINE unsigned node_entries(const shg_node *n, const ray_pre *p, vf8 tnear, vf8 tfar, vf8 *tmin_out) {
    const vf8 t0x = f8_mul(f8_sub(f8_load(n->box[p->near[0]]), p->ox), p->idx);
    const vf8 t1x = f8_mul(f8_sub(f8_load(n->box[p->far[0]]), p->ox), p->idx);
    const vf8 t0y = f8_mul(f8_sub(f8_load(n->box[p->near[1]]), p->oy), p->idy);
    const vf8 t1y = f8_mul(f8_sub(f8_load(n->box[p->far[1]]), p->oy), p->idy);
    const vf8 t0z = f8_mul(f8_sub(f8_load(n->box[p->near[2]]), p->oz), p->idz);
    const vf8 t1z = f8_mul(f8_sub(f8_load(n->box[p->far[2]]), p->oz), p->idz);
    const vf8 tmin = f8_max(f8_max(t0x, t0y), f8_max(t0z, tnear));
    const vf8 tmax = f8_mul(f8_min(f8_min(t1x, t1y), f8_min(t1z, tfar)), f8_set1(1.0f + 9.5367431640625e-07f));
    *tmin_out = tmin;
    return (unsigned)f8_movemask(f8_le(tmin, tmax));
}

/* Counters for profiling builds (-DSHG_TRACE_STATS): nodes and groups visited. */
#ifdef SHG_TRACE_STATS
extern SHG_THREAD_LOCAL int64_t shg_stat_nodes, shg_stat_groups;
#  define SHG_STAT(x) (x)
#else
#  define SHG_STAT(x) ((void)0)
#endif

/* 1 when some triangle of the scene is hit with t in (tnear, tfar]. */
int SHG_TRACE_FN(const shg_scene *s, const ray_f *r) {
    ray_pre p;
    ray_prepare(r, &p);
    int32_t stack[SHG_TRACE_STACK];
    int sp = 0;
    stack[sp++] = 0;
    const vf8 tnear = f8_set1(p.tnear), tfar = f8_set1(p.tfar);
    const shg_node *nodes = s->nodes;
    while (sp > 0) {
        const shg_node *n = &nodes[stack[--sp]];
        SHG_STAT(shg_stat_nodes++);
        vf8 tmin;
        unsigned mask = node_entries(n, &p, tnear, tfar, &tmin);
        if (!mask) continue;
        /* leaves now (any hit ends the ray); inner children pushed near to
         * far, so the farthest is entered first (insert_by_ascending_t) */
        float tk[SHG_BVH_WIDTH];
        f8_store(tk, tmin);
        int32_t kid[SHG_BVH_WIDTH];
        float kt[SHG_BVH_WIDTH];
        int nk = 0;
        while (mask) {
            const int k = shg_ctz_(mask);
            mask &= mask - 1;
            const int32_t c = n->child[k];
            if (c < 0) {
                SHG_STAT(shg_stat_groups++);
                if (group_hit(&s->groups[~c], &p)) return 1;
            } else {
                insert_by_ascending_t(kid, kt, nk++, c, tk[k]);
            }
        }
        for (int j = 0; j < nk; j++) stack[sp++] = kid[j];
    }
    return 0;
}

/* ------------------------------------------------------ ray batches */

/* The batch traversal keeps SHG_TRACE_SLOTS rays in flight and advances them
 * in turn, one node or group each: the next item of a ray is prefetched when
 * it is popped and visited only after the other rays have had their step, so
 * the cache misses of several rays overlap instead of following each other
 * (a ray's walk through a tree larger than the caches is a chain of misses,
 * each address known only once the previous node is read). Each ray's answer
 * is the one SHG_TRACE_FN gives: the same float tests, in a different order
 * across rays only. */
typedef struct trace_slot {
    ray_pre p;
    size_t ray;     /* the ray being traced; SIZE_MAX when the slot is idle */
    int32_t item;   /* the next thing to visit: a node (>= 0) or a group (~g) */
    int sp;
    int32_t *stack; /* this slot's part of the shared stack block */
} trace_slot;

SHG_INLINE void prefetch_item(const shg_scene *s, int32_t item) {
    if (item >= 0) {
        const char *q = (const char *)&s->nodes[item];
        SHG_PREFETCH(q);
        SHG_PREFETCH(q + 128);
    } else {
        const char *q = (const char *)&s->groups[~item];
        SHG_PREFETCH(q);
        SHG_PREFETCH(q + 128);
        SHG_PREFETCH1(q + 256); /* the (up to) five lines of its 288 bytes */
    }
}

/* Visits the slot's item: 1 when it decides the ray is occluded. Children of
 * a node go on the stack: inner ones near to far, then the leaves, so the
 * leaves are tested first (any hit ends the ray) and then the farthest node
 * (see insert_by_ascending_t). */
SHG_INLINE int slot_visit(const shg_scene *s, trace_slot *sl) {
    const ray_pre *p = &sl->p;
    if (sl->item < 0) return group_hit(&s->groups[~sl->item], p);
    const shg_node *n = &s->nodes[sl->item];
    SHG_STAT(shg_stat_nodes++);
    vf8 tmin;
    const unsigned mask = node_entries(n, p, f8_set1(p->tnear), f8_set1(p->tfar), &tmin);
    if (!mask) return 0;
    const unsigned leaves = mask & i8_signmask(n->child);
    unsigned inner = mask & ~leaves;
    int32_t *st = sl->stack + sl->sp;
    if (inner) {
        const int k0 = shg_ctz_(inner);
        inner &= inner - 1;
        if (!inner) {
            *st++ = n->child[k0];
        } else {
            float tk[SHG_BVH_WIDTH];
            f8_store(tk, tmin);
            const int k1 = shg_ctz_(inner);
            inner &= inner - 1;
            if (!inner) { /* two: the nearer below the farther */
                const int far = tk[k1] > tk[k0] ? k1 : k0;
                *st++ = n->child[far == k0 ? k1 : k0];
                *st++ = n->child[far];
            } else {
                int32_t kid[SHG_BVH_WIDTH];
                float kt[SHG_BVH_WIDTH];
                int nk = 0;
                insert_by_ascending_t(kid, kt, nk++, n->child[k0], tk[k0]);
                insert_by_ascending_t(kid, kt, nk++, n->child[k1], tk[k1]);
                while (inner) {
                    const int k = shg_ctz_(inner);
                    inner &= inner - 1;
                    insert_by_ascending_t(kid, kt, nk++, n->child[k], tk[k]);
                }
                for (int j = 0; j < nk; j++) *st++ = kid[j];
            }
        }
    }
    /* leaves on top: tested first, any hit ends the ray */
    for (unsigned m = leaves; m; m &= m - 1) *st++ = n->child[shg_ctz_(m)];
    sl->sp = (int)(st - sl->stack);
    return 0;
}

/* hits[i] = 1 when ray i hits some triangle with t in (tnear, tfar]. */
void SHG_TRACE_BATCH_FN(const shg_scene *s, const ray_f *rays, size_t n, uint8_t *hits) {
    trace_slot slots[SHG_TRACE_SLOTS];
    /* The slots' stacks in one block, each as deep as this tree needs (a
     * node visit pops one entry and pushes at most 8: 7 per level + 1).
     * Compact, not SHG_TRACE_STACK apart: stacks (and slot states) 4 KiB
     * apart would all fall into the same few L1 sets. */
    int32_t stack_block[SHG_TRACE_SLOTS * SHG_TRACE_STACK];
    int depth = s->depth < 1 ? 1 : s->depth;
    size_t stride = (size_t)(7 * depth + 8 + 15) & ~(size_t)15;
    if (stride > SHG_TRACE_STACK) stride = SHG_TRACE_STACK;
    size_t next = 0;
    int active = 0;
    for (int k = 0; k < SHG_TRACE_SLOTS; k++) {
        trace_slot *sl = &slots[k];
        sl->stack = stack_block + (size_t)k * stride;
        if (next < n) {
            ray_prepare(&rays[next], &sl->p);
            sl->ray = next++;
            sl->item = 0;
            sl->sp = 0;
            active++;
        } else {
            sl->ray = SIZE_MAX;
        }
    }
    while (active > 0) {
        for (int k = 0; k < SHG_TRACE_SLOTS; k++) {
            trace_slot *sl = &slots[k];
            if (sl->ray == SIZE_MAX) continue;
            SHG_STAT(sl->item < 0 ? shg_stat_groups++ : 0);
            const int hit = slot_visit(s, sl);
            if (!hit && sl->sp > 0) {
                sl->item = sl->stack[--sl->sp];
                prefetch_item(s, sl->item);
                continue;
            }
            hits[sl->ray] = (uint8_t)hit;
            if (next < n) { /* the slot takes the next ray, from the root */
                ray_prepare(&rays[next], &sl->p);
                sl->ray = next++;
                sl->item = 0;
                sl->sp = 0;
            } else {
                sl->ray = SIZE_MAX;
                active--;
            }
        }
    }
}
