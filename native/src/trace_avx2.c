/* trace_avx2.c - the occlusion traversal (trace_impl.h) compiled for the
 * AVX2 path (flags in native/setup.py): 8-wide node tests in one register.
 * Chosen at run time by trace.c when shg_isa_default() allows AVX2. */
#define SHG_TRACE_FN shg_occluded_one_avx2
#define SHG_TRACE_BATCH_FN shg_occluded_batch_avx2
#include "trace_impl.h"
