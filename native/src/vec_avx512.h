/* vec_avx512.h - 8 doubles per vector, AVX-512F. Included only by isa_avx512.c. */
#ifndef SHG_VEC_AVX512_H
#define SHG_VEC_AVX512_H
#include <immintrin.h>
#include <math.h>
typedef __m512d vd;
typedef __mmask8 vmask;
#define VW 8
static inline vd v_set1(double x) { return _mm512_set1_pd(x); }
static inline vd v_load(const double *p) { return _mm512_load_pd(p); }
static inline void v_store(double *p, vd a) { _mm512_store_pd(p, a); }
static inline vd v_add(vd a, vd b) { return _mm512_add_pd(a, b); }
static inline vd v_sub(vd a, vd b) { return _mm512_sub_pd(a, b); }
static inline vd v_mul(vd a, vd b) { return _mm512_mul_pd(a, b); }
static inline vd v_div(vd a, vd b) { return _mm512_div_pd(a, b); }
static inline vd v_fma(vd a, vd b, vd c) { return _mm512_fmadd_pd(a, b, c); }
static inline vd v_fnma(vd a, vd b, vd c) { return _mm512_fnmadd_pd(a, b, c); }
static inline vd v_sqrt(vd a) { return _mm512_sqrt_pd(a); }
static inline vd v_abs(vd a) { return _mm512_abs_pd(a); }
static inline vd v_floor(vd a) { return _mm512_roundscale_pd(a, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC); }
static inline vd v_min(vd a, vd b) { return _mm512_min_pd(a, b); }
static inline vd v_max(vd a, vd b) { return _mm512_max_pd(a, b); }
static inline vmask v_lt(vd a, vd b) { return _mm512_cmp_pd_mask(a, b, _CMP_LT_OQ); }
static inline vmask v_le(vd a, vd b) { return _mm512_cmp_pd_mask(a, b, _CMP_LE_OQ); }
static inline vmask v_gt(vd a, vd b) { return _mm512_cmp_pd_mask(a, b, _CMP_GT_OQ); }
static inline vmask v_ne(vd a, vd b) { return _mm512_cmp_pd_mask(a, b, _CMP_NEQ_UQ); }
static inline vmask m_and(vmask a, vmask b) { return (vmask)(a & b); }
static inline vmask m_or(vmask a, vmask b) { return (vmask)(a | b); }
static inline vmask m_andnot(vmask a, vmask b) { return (vmask)(~a & b); }
static inline vd v_sel(vmask m, vd a, vd b) { return _mm512_mask_blend_pd(m, b, a); }
static inline int m_any(vmask m) { return m != 0; }
static inline int m_all(vmask m) { return m == 0xFF; }
static inline vd v_loadu(const double *p) { return _mm512_loadu_pd(p); }
static inline void v_storeu(double *p, vd a) { _mm512_storeu_pd(p, a); }
static inline double v_hsum(vd a) { return _mm512_reduce_add_pd(a); }
/* One double, fused like v_fma (scalar tails of vector loops must round the same way). */
static inline double s_fma(double a, double b, double c) { return fma(a, b, c); }
/* Sixteen floats per vector (the float32 accumulation of shg_grid_desc.nodes_f32). */
typedef __m512 vs;
#define VSW 16
static inline vs vs_set1(float x) { return _mm512_set1_ps(x); }
static inline vs vs_loadu(const float *p) { return _mm512_loadu_ps(p); }
static inline void vs_storeu(float *p, vs a) { _mm512_storeu_ps(p, a); }
static inline vs vs_fma(vs a, vs b, vs c) { return _mm512_fmadd_ps(a, b, c); }
static inline vs vs_add(vs a, vs b) { return _mm512_add_ps(a, b); }
#endif
