/* vec_scalar.h - the "vector" of one double, for the portable baseline path.
 * Included only by isa_scalar.c. a*b+c stays unfused: x86-64-v2 has no FMA
 * and a library fma() would be slow; the file is built with
 * -ffp-contract=off so the compiler does not fuse behind our back either. */
#ifndef SHG_VEC_SCALAR_H
#define SHG_VEC_SCALAR_H
#include <math.h>
typedef double vd;
typedef int vmask;
#define VW 1
static inline vd v_set1(double x) { return x; }
static inline vd v_load(const double *p) { return *p; }
static inline void v_store(double *p, vd a) { *p = a; }
static inline vd v_add(vd a, vd b) { return a + b; }
static inline vd v_sub(vd a, vd b) { return a - b; }
static inline vd v_mul(vd a, vd b) { return a * b; }
static inline vd v_div(vd a, vd b) { return a / b; }
static inline vd v_fma(vd a, vd b, vd c) { return a * b + c; }   /* a*b+c */
static inline vd v_fnma(vd a, vd b, vd c) { return c - a * b; }  /* c-a*b */
static inline vd v_sqrt(vd a) { return sqrt(a); }
static inline vd v_abs(vd a) { return fabs(a); }
static inline vd v_floor(vd a) { return floor(a); }
static inline vd v_min(vd a, vd b) { return a < b ? a : b; }
static inline vd v_max(vd a, vd b) { return a > b ? a : b; }
static inline vmask v_lt(vd a, vd b) { return a < b; }
static inline vmask v_le(vd a, vd b) { return a <= b; }
static inline vmask v_gt(vd a, vd b) { return a > b; }
static inline vmask v_ne(vd a, vd b) { return a != b; }
static inline vmask m_and(vmask a, vmask b) { return a && b; }
static inline vmask m_or(vmask a, vmask b) { return a || b; }
static inline vmask m_andnot(vmask a, vmask b) { return !a && b; } /* ~a & b */
static inline vd v_sel(vmask m, vd a, vd b) { return m ? a : b; }   /* m ? a : b */
static inline int m_any(vmask m) { return m != 0; }
static inline int m_all(vmask m) { return m != 0; }
static inline vd v_loadu(const double *p) { return *p; }
static inline void v_storeu(double *p, vd a) { *p = a; }
static inline double v_hsum(vd a) { return a; }
static inline double s_fma(double a, double b, double c) { return a * b + c; } /* unfused, as v_fma */
/* One float (the float32 accumulation of shg_grid_desc.nodes_f32), unfused as v_fma. */
typedef float vs;
#define VSW 1
static inline vs vs_set1(float x) { return x; }
static inline vs vs_loadu(const float *p) { return *p; }
static inline void vs_storeu(float *p, vs a) { *p = a; }
static inline vs vs_fma(vs a, vs b, vs c) { return a * b + c; }
static inline vs vs_add(vs a, vs b) { return a + b; }
#endif
