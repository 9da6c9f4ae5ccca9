/* vec_f8.h - eight floats per vector, for the 8-wide node test of the ray
 * tracer (trace_impl.h). With AVX2 (trace_avx2.c is compiled with -mavx2)
 * one 256-bit register; in the baseline build two 4-float halves of
 * vec_f4.h. Both compute the same floats lane by lane (no fused
 * multiply-adds; min/max return the second operand when either is NaN, as
 * in vec_f4.h), so the two builds of the traversal agree bit for bit. Like
 * the other vec_*.h files this is the only place with intrinsics for its
 * type. */
#ifndef SHG_VEC_F8_H
#define SHG_VEC_F8_H

#include <stdint.h>
#include "platform.h"
#include "vec_f4.h"

/* index of the lowest set bit of a nonzero mask */
#if defined(__GNUC__) || defined(__clang__)
SHG_INLINE int shg_ctz_(unsigned m) { return __builtin_ctz(m); }
#else
SHG_INLINE int shg_ctz_(unsigned m) {
    int k = 0;
    while (!(m & 1u)) { m >>= 1; k++; }
    return k;
}
#endif

#if defined(__AVX2__)
#  include <immintrin.h>
typedef __m256 vf8;
SHG_INLINE vf8 f8_set1(float x) { return _mm256_set1_ps(x); }
SHG_INLINE vf8 f8_load(const float *p) { return _mm256_load_ps(p); } /* 32-byte aligned */
SHG_INLINE void f8_store(float *p, vf8 a) { _mm256_storeu_ps(p, a); }
SHG_INLINE vf8 f8_sub(vf8 a, vf8 b) { return _mm256_sub_ps(a, b); }
SHG_INLINE vf8 f8_mul(vf8 a, vf8 b) { return _mm256_mul_ps(a, b); }
SHG_INLINE vf8 f8_min(vf8 a, vf8 b) { return _mm256_min_ps(a, b); }
SHG_INLINE vf8 f8_max(vf8 a, vf8 b) { return _mm256_max_ps(a, b); }
SHG_INLINE vf8 f8_le(vf8 a, vf8 b) { return _mm256_cmp_ps(a, b, _CMP_LE_OQ); }
SHG_INLINE int f8_movemask(vf8 m) { return _mm256_movemask_ps(m); } /* bit k = lane k */
SHG_INLINE vf8 f8_add(vf8 a, vf8 b) { return _mm256_add_ps(a, b); }
SHG_INLINE vf8 f8_xor(vf8 a, vf8 b) { return _mm256_xor_ps(a, b); }
SHG_INLINE vf8 f8_and(vf8 a, vf8 b) { return _mm256_and_ps(a, b); }
SHG_INLINE vf8 f8_or(vf8 a, vf8 b) { return _mm256_or_ps(a, b); }
SHG_INLINE vf8 f8_abs(vf8 a) { return _mm256_andnot_ps(_mm256_set1_ps(-0.0f), a); }
SHG_INLINE vf8 f8_signbits(vf8 a) { return _mm256_and_ps(_mm256_set1_ps(-0.0f), a); }
SHG_INLINE vf8 f8_lt(vf8 a, vf8 b) { return _mm256_cmp_ps(a, b, _CMP_LT_OQ); }
SHG_INLINE vf8 f8_gt(vf8 a, vf8 b) { return _mm256_cmp_ps(a, b, _CMP_GT_OQ); }
SHG_INLINE vf8 f8_eq(vf8 a, vf8 b) { return _mm256_cmp_ps(a, b, _CMP_EQ_OQ); }
/* bit k = sign bit of p[k] (8 int32, 32-byte aligned): which children are leaves */
SHG_INLINE unsigned i8_signmask(const int32_t *p) {
    return (unsigned)_mm256_movemask_ps(_mm256_castsi256_ps(_mm256_load_si256((const __m256i *)p)));
}
#else
typedef struct { vf4 lo, hi; } vf8;
SHG_INLINE vf8 f8_set1(float x) { vf8 r = {f4_set1(x), f4_set1(x)}; return r; }
SHG_INLINE vf8 f8_load(const float *p) { vf8 r = {f4_load(p), f4_load(p + 4)}; return r; }
SHG_INLINE void f8_store(float *p, vf8 a) { f4_store(p, a.lo); f4_store(p + 4, a.hi); }
#  define F8_PAIR(fn) vf8 r = {fn(a.lo, b.lo), fn(a.hi, b.hi)}; return r
SHG_INLINE vf8 f8_sub(vf8 a, vf8 b) { F8_PAIR(f4_sub); }
SHG_INLINE vf8 f8_mul(vf8 a, vf8 b) { F8_PAIR(f4_mul); }
SHG_INLINE vf8 f8_min(vf8 a, vf8 b) { F8_PAIR(f4_min); }
SHG_INLINE vf8 f8_max(vf8 a, vf8 b) { F8_PAIR(f4_max); }
SHG_INLINE vf8 f8_le(vf8 a, vf8 b) { F8_PAIR(f4_le); }
SHG_INLINE vf8 f8_add(vf8 a, vf8 b) { F8_PAIR(f4_add); }
SHG_INLINE vf8 f8_xor(vf8 a, vf8 b) { F8_PAIR(f4_xor); }
SHG_INLINE vf8 f8_and(vf8 a, vf8 b) { F8_PAIR(f4_and); }
SHG_INLINE vf8 f8_or(vf8 a, vf8 b) { F8_PAIR(f4_or); }
SHG_INLINE vf8 f8_lt(vf8 a, vf8 b) { F8_PAIR(f4_lt); }
SHG_INLINE vf8 f8_gt(vf8 a, vf8 b) { F8_PAIR(f4_gt); }
SHG_INLINE vf8 f8_eq(vf8 a, vf8 b) { F8_PAIR(f4_eq); }
SHG_INLINE vf8 f8_abs(vf8 a) { vf8 r = {f4_abs(a.lo), f4_abs(a.hi)}; return r; }
SHG_INLINE vf8 f8_signbits(vf8 a) { vf8 r = {f4_signbits(a.lo), f4_signbits(a.hi)}; return r; }
#  undef F8_PAIR
SHG_INLINE int f8_movemask(vf8 m) { return f4_movemask(m.lo) | (f4_movemask(m.hi) << 4); }
SHG_INLINE unsigned i8_signmask(const int32_t *p) {
    unsigned m = 0;
    for (int k = 0; k < 8; k++) m |= (unsigned)(p[k] < 0) << k;
    return m;
}
#endif

#endif
