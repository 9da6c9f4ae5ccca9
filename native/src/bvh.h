/*
 * bvh.h - the occlusion scene: an 8-wide bounding volume hierarchy over
 * triangles, shared by bvh.c (the build) and trace.c (traversal, the public
 * occlusion and shadowed-transfer entry points).
 *
 * Precision. Everything the traversal reads is float32, stored relative to
 * the scene's centre `centre` (double): a scene 1e4 units from the origin
 * keeps float32's 24 bits for its own extent instead of spending them on the
 * offset. Conversions round boxes outward, so a float box always contains
 * the float triangles inside it; the triangle test (Woop, Benthin & Wald
 * 2013) is watertight on those float triangles. Rays arrive in double and are
 * rounded once to float relative to `centre`.
 *
 * Layout. A node holds eight children's boxes as structure-of-arrays
 * (box[2*axis + 0] = lower bounds, box[2*axis + 1] = upper bounds of the
 * eight children on that axis), so one child test is one 8-lane operation
 * (one AVX2 register, two SSE ones in the baseline; vec_f8.h). A child
 * >= 0 is an inner node; a child < 0 is a leaf: one group of up to eight
 * triangles, index ~child. Unused slots have an empty box (+inf, -inf) and
 * are never entered. 256 bytes per node: four cache lines, aligned. Nodes
 * and groups are stored in depth-first order of the build. (Nodes quantised
 * to bytes, 128 bytes each, were measured: 5 % more nodes and 16 % more
 * groups visited through the looser boxes and the decode cost more than
 * the halved node traffic saved, -10 % rays/s; not kept.)
 */
#ifndef SHG_BVH_H
#define SHG_BVH_H

#include <stddef.h>
#include <stdint.h>

#include "shgrad.h"

#define SHG_BVH_WIDTH 8
#define SHG_LEAF_MAX 8        /* triangles per leaf: one SIMD group */
#define SHG_TRACE_STACK 1024 /* traversal stack; the build bounds the depth to fit (bvh.c) */

/* Hints to fetch two cache lines or one ahead of use. */
#if defined(__GNUC__) || defined(__clang__)
#  define SHG_PREFETCH(p) (__builtin_prefetch((const char *)(p)), __builtin_prefetch((const char *)(p) + 64))
#  define SHG_PREFETCH1(p) __builtin_prefetch((const char *)(p))
#else
#  define SHG_PREFETCH(p) ((void)(p))
#  define SHG_PREFETCH1(p) ((void)(p))
#endif

typedef struct shg_node {
    float box[6][SHG_BVH_WIDTH];
    int32_t child[SHG_BVH_WIDTH];
    int32_t pad_[8];
} shg_node;

/* Up to eight triangles; v[vertex][axis][lane]. Lanes past the leaf's count
 * are NaN, for which every comparison of the test is false (never a hit).
 * 288 bytes, 32-byte aligned (one 8-lane load per row). Tested as one
 * 8-lane group (vec_f8.h). (Groups of four, 192 bytes with the input
 * triangle indexes the traversal never read: more leaves and a deeper tree,
 * see bvh.c.) */
typedef struct shg_tri8 {
    float v[3][3][SHG_LEAF_MAX];
} shg_tri8;

struct shg_scene {
    double centre[3];      /* float coordinates are relative to this */
    double lo[3], hi[3];   /* bounds of the triangles (world, double) */
    double extent;         /* largest side of the bounds */
    size_t n_triangles;    /* input triangles (degenerate ones included) */
    shg_node *nodes;       /* nodes[0] is the root */
    size_t n_nodes;
    shg_tri8 *groups;
    size_t n_groups;
    int depth;             /* deepest node level (root = 1) */
    void *arena;           /* when not NULL: one mapping holding nodes and groups (bvh.c) */
    size_t arena_bytes;
};

/* A ray in the scene's float frame (relative to centre). */
typedef struct ray_f {
    float o[3];
    float d[3];
    float tnear, tfar;
} ray_f;

/* trace_impl.h, once per ISA: 1 when some triangle is hit with t in
 * (tnear, tfar]; the same answer from every one. */
int shg_occluded_one_base(const struct shg_scene *s, const ray_f *r);
int shg_occluded_one_avx2(const struct shg_scene *s, const ray_f *r);
/* The same answers for n rays at once, several in flight (trace_impl.h). */
void shg_occluded_batch_base(const struct shg_scene *s, const ray_f *rays, size_t n, uint8_t *hits);
void shg_occluded_batch_avx2(const struct shg_scene *s, const ray_f *rays, size_t n, uint8_t *hits);

/* bvh.c: builds nodes and groups of `s` from world-space triangles (already
 * validated: finite, indices in range). Sets centre/lo/hi/extent too. */
shg_status shg_bvh_build(struct shg_scene *s, const double *vertices, const int32_t *triangles,
                         size_t n_triangles);

/* bvh.c: frees the scene's nodes and groups (wherever the build put them). */
void shg_bvh_free(struct shg_scene *s);

/* shgrad.c: internal helpers shared with trace.c (same semantics as there). */
shg_status shg_fail_(shg_status status, const char *fmt, ...);
shg_status shg_job_begin_(shg_job *job, size_t n);
int shg_worker_count_(int requested, size_t n_tasks);

#endif
