/* vec_avx2.h - 4 doubles per vector, AVX2 + FMA. Included only by isa_avx2.c. */
#ifndef SHG_VEC_AVX2_H
#define SHG_VEC_AVX2_H
#include <immintrin.h>
#include <math.h>
typedef __m256d vd;
typedef __m256d vmask;
#define VW 4
static inline vd v_set1(double x) { return _mm256_set1_pd(x); }
static inline vd v_load(const double *p) { return _mm256_load_pd(p); }
static inline void v_store(double *p, vd a) { _mm256_store_pd(p, a); }
static inline vd v_add(vd a, vd b) { return _mm256_add_pd(a, b); }
static inline vd v_sub(vd a, vd b) { return _mm256_sub_pd(a, b); }
static inline vd v_mul(vd a, vd b) { return _mm256_mul_pd(a, b); }
static inline vd v_div(vd a, vd b) { return _mm256_div_pd(a, b); }
static inline vd v_fma(vd a, vd b, vd c) { return _mm256_fmadd_pd(a, b, c); }
static inline vd v_fnma(vd a, vd b, vd c) { return _mm256_fnmadd_pd(a, b, c); }
static inline vd v_sqrt(vd a) { return _mm256_sqrt_pd(a); }
static inline vd v_abs(vd a) { return _mm256_andnot_pd(_mm256_set1_pd(-0.0), a); }
static inline vd v_floor(vd a) { return _mm256_floor_pd(a); }
static inline vd v_min(vd a, vd b) { return _mm256_min_pd(a, b); }
static inline vd v_max(vd a, vd b) { return _mm256_max_pd(a, b); }
static inline vmask v_lt(vd a, vd b) { return _mm256_cmp_pd(a, b, _CMP_LT_OQ); }
static inline vmask v_le(vd a, vd b) { return _mm256_cmp_pd(a, b, _CMP_LE_OQ); }
static inline vmask v_gt(vd a, vd b) { return _mm256_cmp_pd(a, b, _CMP_GT_OQ); }
static inline vmask v_ne(vd a, vd b) { return _mm256_cmp_pd(a, b, _CMP_NEQ_UQ); }
static inline vmask m_and(vmask a, vmask b) { return _mm256_and_pd(a, b); }
static inline vmask m_or(vmask a, vmask b) { return _mm256_or_pd(a, b); }
static inline vmask m_andnot(vmask a, vmask b) { return _mm256_andnot_pd(a, b); }
static inline vd v_sel(vmask m, vd a, vd b) { return _mm256_blendv_pd(b, a, m); }
static inline int m_any(vmask m) { return _mm256_movemask_pd(m) != 0; }
static inline int m_all(vmask m) { return _mm256_movemask_pd(m) == 0xF; }
static inline vd v_loadu(const double *p) { return _mm256_loadu_pd(p); }
static inline void v_storeu(double *p, vd a) { _mm256_storeu_pd(p, a); }
static inline double v_hsum(vd a) {
    __m128d lo = _mm256_castpd256_pd128(a), hi = _mm256_extractf128_pd(a, 1);
    lo = _mm_add_pd(lo, hi);
    return _mm_cvtsd_f64(_mm_add_sd(lo, _mm_unpackhi_pd(lo, lo)));
}
/* One double, fused like v_fma (scalar tails of vector loops must round the same way). */
static inline double s_fma(double a, double b, double c) { return fma(a, b, c); }
/* Eight floats per vector (the float32 accumulation of shg_grid_desc.nodes_f32). */
typedef __m256 vs;
#define VSW 8
static inline vs vs_set1(float x) { return _mm256_set1_ps(x); }
static inline vs vs_loadu(const float *p) { return _mm256_loadu_ps(p); }
static inline void vs_storeu(float *p, vs a) { _mm256_storeu_ps(p, a); }
static inline vs vs_fma(vs a, vs b, vs c) { return _mm256_fmadd_ps(a, b, c); }
static inline vs vs_add(vs a, vs b) { return _mm256_add_ps(a, b); }
#endif
