/* vec_f4.h - four floats per vector, for the ray tracer (trace.c).
 *
 * The occlusion BVH is 4-wide with float32 boxes (bvh.h), so one child test
 * is one 4-lane float operation: SSE, which every x86-64 CPU has (the
 * x86-64-v2 baseline adds SSE4.1 blends), so the tracer needs no run-time
 * dispatch. Elsewhere the same vocabulary is four plain floats. Like the
 * other vec_*.h files this is the only place with intrinsics for its type.
 * No fused multiply-adds anywhere (the build uses -ffp-contract=off): the
 * watertight triangle test relies on a*b - c*d being computed the same way
 * for both triangles that share an edge. */
#ifndef SHG_VEC_F4_H
#define SHG_VEC_F4_H

#include <stdint.h>
#include "platform.h"

#if defined(__SSE4_1__) || (defined(_MSC_VER) && (defined(_M_X64) || defined(_M_AMD64)))
#  include <smmintrin.h>
typedef __m128 vf4;
SHG_INLINE vf4 f4_set1(float x) { return _mm_set1_ps(x); }
SHG_INLINE vf4 f4_load(const float *p) { return _mm_load_ps(p); }
SHG_INLINE void f4_store(float *p, vf4 a) { _mm_store_ps(p, a); }
SHG_INLINE vf4 f4_add(vf4 a, vf4 b) { return _mm_add_ps(a, b); }
SHG_INLINE vf4 f4_sub(vf4 a, vf4 b) { return _mm_sub_ps(a, b); }
SHG_INLINE vf4 f4_mul(vf4 a, vf4 b) { return _mm_mul_ps(a, b); }
/* min/max return the second operand when either is NaN (SSE semantics,
 * reproduced by the portable branch). */
SHG_INLINE vf4 f4_min(vf4 a, vf4 b) { return _mm_min_ps(a, b); }
SHG_INLINE vf4 f4_max(vf4 a, vf4 b) { return _mm_max_ps(a, b); }
SHG_INLINE vf4 f4_xor(vf4 a, vf4 b) { return _mm_xor_ps(a, b); }
SHG_INLINE vf4 f4_and(vf4 a, vf4 b) { return _mm_and_ps(a, b); }
SHG_INLINE vf4 f4_or(vf4 a, vf4 b) { return _mm_or_ps(a, b); }
SHG_INLINE vf4 f4_abs(vf4 a) { return _mm_andnot_ps(_mm_set1_ps(-0.0f), a); }
SHG_INLINE vf4 f4_signbits(vf4 a) { return _mm_and_ps(_mm_set1_ps(-0.0f), a); }
/* comparisons give all-ones lanes where true */
SHG_INLINE vf4 f4_lt(vf4 a, vf4 b) { return _mm_cmplt_ps(a, b); }
SHG_INLINE vf4 f4_le(vf4 a, vf4 b) { return _mm_cmple_ps(a, b); }
SHG_INLINE vf4 f4_gt(vf4 a, vf4 b) { return _mm_cmpgt_ps(a, b); }
SHG_INLINE vf4 f4_eq(vf4 a, vf4 b) { return _mm_cmpeq_ps(a, b); }
SHG_INLINE int f4_movemask(vf4 m) { return _mm_movemask_ps(m); } /* bit k = lane k */
SHG_INLINE float f4_lane(vf4 a, int k) {
    float t[4];
    _mm_storeu_ps(t, a);
    return t[k];
}
#else
#  include <string.h>
typedef struct { float v[4]; } vf4;
#  define F4_MAP(expr) vf4 r; for (int k = 0; k < 4; k++) r.v[k] = (expr); return r
SHG_INLINE vf4 f4_set1(float x) { F4_MAP(x); }
SHG_INLINE vf4 f4_load(const float *p) { F4_MAP(p[k]); }
SHG_INLINE void f4_store(float *p, vf4 a) { for (int k = 0; k < 4; k++) p[k] = a.v[k]; }
SHG_INLINE vf4 f4_add(vf4 a, vf4 b) { F4_MAP(a.v[k] + b.v[k]); }
SHG_INLINE vf4 f4_sub(vf4 a, vf4 b) { F4_MAP(a.v[k] - b.v[k]); }
SHG_INLINE vf4 f4_mul(vf4 a, vf4 b) { F4_MAP(a.v[k] * b.v[k]); }
SHG_INLINE vf4 f4_min(vf4 a, vf4 b) { F4_MAP(a.v[k] < b.v[k] ? a.v[k] : b.v[k]); }
SHG_INLINE vf4 f4_max(vf4 a, vf4 b) { F4_MAP(a.v[k] > b.v[k] ? a.v[k] : b.v[k]); }
SHG_INLINE uint32_t f4_bits_(float x) { uint32_t u; memcpy(&u, &x, 4); return u; }
SHG_INLINE float f4_float_(uint32_t u) { float x; memcpy(&x, &u, 4); return x; }
SHG_INLINE vf4 f4_xor(vf4 a, vf4 b) { F4_MAP(f4_float_(f4_bits_(a.v[k]) ^ f4_bits_(b.v[k]))); }
SHG_INLINE vf4 f4_and(vf4 a, vf4 b) { F4_MAP(f4_float_(f4_bits_(a.v[k]) & f4_bits_(b.v[k]))); }
SHG_INLINE vf4 f4_or(vf4 a, vf4 b) { F4_MAP(f4_float_(f4_bits_(a.v[k]) | f4_bits_(b.v[k]))); }
SHG_INLINE vf4 f4_abs(vf4 a) { F4_MAP(f4_float_(f4_bits_(a.v[k]) & 0x7fffffffu)); }
SHG_INLINE vf4 f4_signbits(vf4 a) { F4_MAP(f4_float_(f4_bits_(a.v[k]) & 0x80000000u)); }
#  define F4_CMP(op) F4_MAP(f4_float_((a.v[k] op b.v[k]) ? 0xffffffffu : 0u))
SHG_INLINE vf4 f4_lt(vf4 a, vf4 b) { F4_CMP(<); }
SHG_INLINE vf4 f4_le(vf4 a, vf4 b) { F4_CMP(<=); }
SHG_INLINE vf4 f4_gt(vf4 a, vf4 b) { F4_CMP(>); }
SHG_INLINE vf4 f4_eq(vf4 a, vf4 b) { F4_CMP(==); }
SHG_INLINE int f4_movemask(vf4 m) {
    int r = 0;
    for (int k = 0; k < 4; k++) r |= (int)(f4_bits_(m.v[k]) >> 31) << k;
    return r;
}
SHG_INLINE float f4_lane(vf4 a, int k) { return a.v[k]; }
#  undef F4_CMP
#  undef F4_MAP
#endif

#endif
