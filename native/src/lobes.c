/* lobes.c - the one translation unit that includes the generated lobe data
 * (tools/gen_lobes.py), so the tables exist once in the binary. */
#include "kernel.h"
#include "lobes_data.h"
#include "shgrad.h"

#include <string.h>

#if SHG_MAX_LOBES != SHG_NLOBES || SHG_MAX_ORDER != SHG_MAX_BANDS
#error "lobes_data.h does not match shgrad.h / kernel.h: rerun tools/gen_lobes.py"
#endif

const double (*const shg_lobes)[3] = shg_lobe_dirs;
const double *const shg_zh2sh_data = shg_zh2sh;
const int *const shg_zh2sh_offsets = shg_zh2sh_offset;

size_t shg_lobe_count(void) { return SHG_NLOBES; }

void shg_lobe_directions(double *out) { memcpy(out, shg_lobe_dirs, sizeof shg_lobe_dirs); }
