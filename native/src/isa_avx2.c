/* isa_avx2.c - the kernel compiled for the avx2 path (flags in native/setup.py). */
#include "vec_avx2.h"
#define SHG_ISA_NAME "avx2"
#define SHG_KERNEL_SYMBOL shg_kernel_avx2
#include "kernel_impl.h"
#include "interp_impl.h"

const shg_kernel SHG_KERNEL_SYMBOL = {SHG_ISA_NAME, VW, eval_block, interp_range};
