/* isa_scalar.c - the kernel compiled for the scalar path (flags in native/setup.py). */
#include "vec_scalar.h"
#define SHG_ISA_NAME "scalar"
#define SHG_KERNEL_SYMBOL shg_kernel_scalar
#include "kernel_impl.h"
#include "interp_impl.h"

const shg_kernel SHG_KERNEL_SYMBOL = {SHG_ISA_NAME, VW, eval_block, interp_range};
