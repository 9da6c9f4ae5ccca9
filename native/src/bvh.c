/*
 * bvh.c - builds the 8-wide occlusion BVH of bvh.h.
 *
 * Top-down binned SAH (surface area heuristic): a range of triangles is cut
 * in two at the best of 32 bins per axis over the triangles' centroids, and
 * a node of (up to) eight children is grown by cutting, seven times, the
 * child of the largest SAH cost, area times triangles (the largest area
 * alone: a deeper, less balanced tree, 2-5 % more nodes visited per ray).
 * Children of more than SHG_LEAF_SPLIT (4) triangles are cut while the node
 * has free slots; then those of at most SHG_LEAF_MAX (8) become leaves (one
 * 8-lane group each) and larger ones inner nodes. Measured against leaves of
 * at most four (4-lane groups): a level less, half the nodes, 10-20 % more
 * rays per CPU-second; cutting down to 2 or 1 triangles while slots remain
 * visits 5 % fewer groups but takes 30-40 % more group memory, no faster.
 *
 * Depth bound: after SHG_SAH_DEPTH binary cuts a range is halved by count
 * instead, so no path has more than SHG_SAH_DEPTH + 32 cuts and no node
 * level more than that; the traversal stack (7 entries per level + 1) fits.
 *
 * Deterministic: no randomness, no threads; the same input gives the same
 * tree, bit for bit.
 */
#if defined(__linux__) && !defined(_DEFAULT_SOURCE)
#  define _DEFAULT_SOURCE /* madvise, MAP_ANONYMOUS */
#endif
#include "bvh.h"
#include "platform.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#if defined(__linux__)
#  include <sys/mman.h>
#endif

#define SHG_BINS 32
#define SHG_LEAF_SPLIT 4 /* see the top of the file */
#define SHG_SAH_DEPTH 100

typedef struct box3f { float lo[3], hi[3]; } box3f;

static void box_empty(box3f *b) {
    for (int a = 0; a < 3; a++) { b->lo[a] = INFINITY; b->hi[a] = -INFINITY; }
}
static void box_grow(box3f *b, const box3f *o) {
    for (int a = 0; a < 3; a++) {
        if (o->lo[a] < b->lo[a]) b->lo[a] = o->lo[a];
        if (o->hi[a] > b->hi[a]) b->hi[a] = o->hi[a];
    }
}
static double box_area(const box3f *b) {
    const double dx = (double)b->hi[0] - b->lo[0], dy = (double)b->hi[1] - b->lo[1], dz = (double)b->hi[2] - b->lo[2];
    if (!(dx >= 0) || !(dy >= 0) || !(dz >= 0)) return 0.0;
    return dx * dy + dy * dz + dz * dx;
}

typedef struct build_ctx {
    const float *tri;       /* n * 9 floats: the triangles relative to the centre */
    box3f *pbox;            /* per triangle */
    float *cent;            /* per triangle centroid, 3 floats */
    int32_t *index;         /* permutation being partitioned */
    int32_t *prim_id;       /* input index of each kept triangle */
    shg_node *nodes;
    size_t n_nodes, cap_nodes;
    shg_tri8 *groups;
    size_t n_groups, cap_groups;
    int max_level;
    int failed;             /* out of memory */
} build_ctx;

typedef struct range {
    size_t begin, end;
    box3f box;
    int cuts;               /* binary cuts above this range */
} range;

static void range_box(const build_ctx *c, range *r) {
    box_empty(&r->box);
    for (size_t i = r->begin; i < r->end; i++) box_grow(&r->box, &c->pbox[c->index[i]]);
}

/* Cuts r into two non-empty halves (r has >= 2 triangles). */
static void split_range(build_ctx *c, const range *r, range *left, range *right) {
    const size_t n = r->end - r->begin;
    float clo[3] = {INFINITY, INFINITY, INFINITY}, chi[3] = {-INFINITY, -INFINITY, -INFINITY};
    for (size_t i = r->begin; i < r->end; i++) {
        const float *p = c->cent + 3 * (size_t)c->index[i];
        for (int a = 0; a < 3; a++) {
            if (p[a] < clo[a]) clo[a] = p[a];
            if (p[a] > chi[a]) chi[a] = p[a];
        }
    }
    size_t mid = r->begin + n / 2; /* fallback: halve by count */
    int best_axis = -1, best_bin = 0;
    if (r->cuts < SHG_SAH_DEPTH) {
        double best_cost = INFINITY;
        for (int a = 0; a < 3; a++) {
            const double ext = (double)chi[a] - clo[a];
            if (!(ext > 0)) continue;
            const double scale = SHG_BINS / ext * (1.0 - 1e-7);
            size_t count[SHG_BINS] = {0};
            box3f bb[SHG_BINS];
            for (int b = 0; b < SHG_BINS; b++) box_empty(&bb[b]);
            for (size_t i = r->begin; i < r->end; i++) {
                const int32_t t = c->index[i];
                int b = (int)(((double)c->cent[3 * (size_t)t + a] - clo[a]) * scale);
                b = b < 0 ? 0 : b >= SHG_BINS ? SHG_BINS - 1 : b;
                count[b]++;
                box_grow(&bb[b], &c->pbox[t]);
            }
            /* right-to-left sweep of areas, then left-to-right costs */
            double right_area[SHG_BINS];
            size_t right_count[SHG_BINS];
            box3f acc;
            box_empty(&acc);
            size_t cnt = 0;
            for (int b = SHG_BINS - 1; b > 0; b--) {
                box_grow(&acc, &bb[b]);
                cnt += count[b];
                right_area[b] = box_area(&acc);
                right_count[b] = cnt;
            }
            box_empty(&acc);
            cnt = 0;
            for (int b = 0; b < SHG_BINS - 1; b++) {
                box_grow(&acc, &bb[b]);
                cnt += count[b];
                if (cnt == 0 || right_count[b + 1] == 0) continue;
                const double cost = box_area(&acc) * (double)cnt + right_area[b + 1] * (double)right_count[b + 1];
                if (cost < best_cost) {
                    best_cost = cost;
                    best_axis = a;
                    best_bin = b;
                }
            }
        }
    }
    if (best_axis >= 0) {
        const int a = best_axis;
        const double scale = SHG_BINS / ((double)chi[a] - clo[a]) * (1.0 - 1e-7);
        size_t i = r->begin, j = r->end;
        while (i < j) {
            const int32_t t = c->index[i];
            int b = (int)(((double)c->cent[3 * (size_t)t + a] - clo[a]) * scale);
            b = b < 0 ? 0 : b >= SHG_BINS ? SHG_BINS - 1 : b;
            if (b <= best_bin) {
                i++;
            } else {
                j--;
                c->index[i] = c->index[j];
                c->index[j] = t;
            }
        }
        if (i > r->begin && i < r->end) mid = i;
    }
    left->begin = r->begin;
    left->end = mid;
    right->begin = mid;
    right->end = r->end;
    left->cuts = right->cuts = r->cuts + 1;
    range_box(c, left);
    range_box(c, right);
}

static int32_t make_leaf(build_ctx *c, const range *r) {
    if (c->n_groups == c->cap_groups) {
        size_t cap = c->cap_groups ? 2 * c->cap_groups : 1024;
        shg_tri8 *g = shg_aligned_alloc(cap * sizeof *g);
        if (!g) { c->failed = 1; return 0; }
        if (c->groups) memcpy(g, c->groups, c->n_groups * sizeof *g);
        shg_aligned_free(c->groups);
        c->groups = g;
        c->cap_groups = cap;
    }
    shg_tri8 *g = &c->groups[c->n_groups];
    for (int k = 0; k < SHG_LEAF_MAX; k++) {
        const size_t i = r->begin + (size_t)k;
        if (i < r->end) {
            const int32_t t = c->index[i];
            for (int v = 0; v < 3; v++)
                for (int a = 0; a < 3; a++) g->v[v][a][k] = c->tri[9 * (size_t)t + 3 * v + a];
        } else {
            for (int v = 0; v < 3; v++)
                for (int a = 0; a < 3; a++) g->v[v][a][k] = NAN;
        }
    }
    return ~(int32_t)c->n_groups++;
}

static size_t new_node(build_ctx *c) {
    if (c->n_nodes == c->cap_nodes) {
        size_t cap = c->cap_nodes ? 2 * c->cap_nodes : 1024;
        shg_node *n = shg_aligned_alloc(cap * sizeof *n);
        if (!n) { c->failed = 1; return 0; }
        if (c->nodes) memcpy(n, c->nodes, c->n_nodes * sizeof *n);
        shg_aligned_free(c->nodes);
        c->nodes = n;
        c->cap_nodes = cap;
    }
    shg_node *n = &c->nodes[c->n_nodes];
    for (int k = 0; k < SHG_BVH_WIDTH; k++) {
        for (int a = 0; a < 3; a++) {
            n->box[2 * a][k] = INFINITY;
            n->box[2 * a + 1][k] = -INFINITY;
        }
        n->child[k] = 0;
    }
    memset(n->pad_, 0, sizeof n->pad_);
    return c->n_nodes++;
}

/* Fills node `node` with the children grown from r (level = its depth). */
static void build_node(build_ctx *c, size_t node, const range *r, int level) {
    if (level > c->max_level) c->max_level = level;
    range kids[SHG_BVH_WIDTH];
    int nk = 1;
    kids[0] = *r;
    while (nk < SHG_BVH_WIDTH) {
        int pick = -1;
        double best = -1.0;
        for (int k = 0; k < nk; k++) {
            if (kids[k].end - kids[k].begin <= SHG_LEAF_SPLIT) continue;
            const double cost = box_area(&kids[k].box) * (double)(kids[k].end - kids[k].begin);
            if (cost > best) { best = cost; pick = k; }
        }
        if (pick < 0) break;
        range a, b;
        split_range(c, &kids[pick], &a, &b);
        kids[pick] = a;
        kids[nk++] = b;
    }
    for (int k = 0; k < nk && !c->failed; k++) {
        int32_t code;
        if (kids[k].end - kids[k].begin <= SHG_LEAF_MAX) {
            code = make_leaf(c, &kids[k]);
        } else {
            const size_t child = new_node(c);
            if (c->failed) return;
            build_node(c, child, &kids[k], level + 1);
            code = (int32_t)child;
        }
        shg_node *n = &c->nodes[node]; /* re-fetched: the recursion may have moved the array */
        for (int a = 0; a < 3; a++) {
            n->box[2 * a][k] = kids[k].box.lo[a];
            n->box[2 * a + 1][k] = kids[k].box.hi[a];
        }
        n->child[k] = code;
    }
}

/* Moves the finished nodes and groups into one mapping backed by 2 MiB
 * pages where the OS gives them (Linux transparent huge pages on request).
 * The traversal's reads are scattered over tens of megabytes: with 4 KiB
 * pages nearly every node and group is a TLB miss (in a virtual machine a
 * two-level page walk); with 2 MiB pages the whole tree is a few dozen TLB
 * entries. Without the mapping the arrays stay where they are. */
static void move_to_arena(struct shg_scene *s) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
    const size_t huge = (size_t)2 << 20;
    const size_t nb = s->n_nodes * sizeof(shg_node), gb = s->n_groups * sizeof(shg_tri8);
    if (nb + gb < huge) return; /* small trees fit the TLB anyway */
    const size_t bytes = (nb + gb + huge - 1) / huge * huge;
    char *raw = mmap(NULL, bytes + huge, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (raw == MAP_FAILED) return;
    /* trim to a 2 MiB-aligned range of `bytes` */
    const uintptr_t a = ((uintptr_t)raw + huge - 1) & ~(uintptr_t)(huge - 1);
    char *base = (char *)a;
    if (base > raw) munmap(raw, (size_t)(base - raw));
    if (base + bytes < raw + bytes + huge) munmap(base + bytes, (size_t)(raw + bytes + huge - (base + bytes)));
    madvise(base, bytes, MADV_HUGEPAGE); /* a hint: without it the mapping still works */
    memcpy(base, s->nodes, nb);
    memcpy(base + nb, s->groups, gb);
    shg_aligned_free(s->nodes);
    shg_aligned_free(s->groups);
    s->nodes = (shg_node *)base;
    s->groups = (shg_tri8 *)(base + nb);
    s->arena = base;
    s->arena_bytes = bytes;
#else
    (void)s;
#endif
}

void shg_bvh_free(struct shg_scene *s) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
    if (s->arena) {
        munmap(s->arena, s->arena_bytes);
        s->arena = NULL;
        s->nodes = NULL;
        s->groups = NULL;
        return;
    }
#endif
    shg_aligned_free(s->nodes);
    shg_aligned_free(s->groups);
    s->nodes = NULL;
    s->groups = NULL;
}

shg_status shg_bvh_build(struct shg_scene *s, const double *vertices, const int32_t *triangles, size_t n_triangles) {
    /* bounds and centre in double */
    for (int a = 0; a < 3; a++) { s->lo[a] = INFINITY; s->hi[a] = -INFINITY; }
    for (size_t t = 0; t < 3 * n_triangles; t++) {
        const double *p = vertices + 3 * (size_t)triangles[t];
        for (int a = 0; a < 3; a++) {
            if (p[a] < s->lo[a]) s->lo[a] = p[a];
            if (p[a] > s->hi[a]) s->hi[a] = p[a];
        }
    }
    s->extent = 0.0;
    for (int a = 0; a < 3; a++) {
        s->centre[a] = 0.5 * (s->lo[a] + s->hi[a]);
        if (s->hi[a] - s->lo[a] > s->extent) s->extent = s->hi[a] - s->lo[a];
    }
    build_ctx c;
    memset(&c, 0, sizeof c);
    float *tri = malloc((n_triangles ? n_triangles : 1) * 9 * sizeof(float));
    c.pbox = malloc((n_triangles ? n_triangles : 1) * sizeof(box3f));
    c.cent = malloc((n_triangles ? n_triangles : 1) * 3 * sizeof(float));
    c.index = malloc((n_triangles ? n_triangles : 1) * sizeof(int32_t));
    c.prim_id = malloc((n_triangles ? n_triangles : 1) * sizeof(int32_t));
    c.tri = tri;
    shg_status st = SHG_OK;
    if (!tri || !c.pbox || !c.cent || !c.index || !c.prim_id) {
        st = shg_fail_(SHG_ERR_OUT_OF_MEMORY, "out of memory building the BVH of %zu triangles", n_triangles);
        goto done;
    }
    /* Float triangles relative to the centre; those that are degenerate in
     * float (zero cross product) can never be hit and are left out. */
    size_t kept = 0;
    for (size_t t = 0; t < n_triangles; t++) {
        float *q = tri + 9 * kept;
        for (int v = 0; v < 3; v++)
            for (int a = 0; a < 3; a++)
                q[3 * v + a] = (float)(vertices[3 * (size_t)triangles[3 * t + v] + a] - s->centre[a]);
        const double e1[3] = {(double)q[3] - q[0], (double)q[4] - q[1], (double)q[5] - q[2]};
        const double e2[3] = {(double)q[6] - q[0], (double)q[7] - q[1], (double)q[8] - q[2]};
        const double cx = e1[1] * e2[2] - e1[2] * e2[1], cy = e1[2] * e2[0] - e1[0] * e2[2],
                     cz = e1[0] * e2[1] - e1[1] * e2[0];
        if (cx == 0 && cy == 0 && cz == 0) continue;
        box3f *b = &c.pbox[kept];
        for (int a = 0; a < 3; a++) {
            float lo = q[a], hi = q[a];
            for (int v = 1; v < 3; v++) {
                if (q[3 * v + a] < lo) lo = q[3 * v + a];
                if (q[3 * v + a] > hi) hi = q[3 * v + a];
            }
            b->lo[a] = lo;
            b->hi[a] = hi;
            c.cent[3 * kept + a] = 0.5f * lo + 0.5f * hi;
        }
        c.index[kept] = (int32_t)kept;
        c.prim_id[kept] = (int32_t)t;
        kept++;
    }
    {
        range root;
        root.begin = 0;
        root.end = kept;
        root.cuts = 0;
        range_box(&c, &root);
        const size_t r = new_node(&c);
        if (!c.failed && kept) build_node(&c, r, &root, 1);
        if (!kept) c.max_level = 1;
    }
    if (c.failed) {
        st = shg_fail_(SHG_ERR_OUT_OF_MEMORY, "out of memory building the BVH of %zu triangles", n_triangles);
        shg_aligned_free(c.nodes);
        shg_aligned_free(c.groups);
        goto done;
    }
    s->nodes = c.nodes;
    s->n_nodes = c.n_nodes;
    s->groups = c.groups;
    s->n_groups = c.n_groups;
    s->depth = c.max_level;
    move_to_arena(s);
done:
    free(tri);
    free(c.pbox);
    free(c.cent);
    free(c.index);
    free(c.prim_id);
    return st;
}
