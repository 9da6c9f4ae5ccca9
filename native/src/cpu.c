/*
 * cpu.c - which SIMD paths this CPU and OS can run.
 *
 * A path is usable only if cpuid reports the instructions AND the OS saves
 * the wider registers on context switches (XCR0 via xgetbv); checking cpuid
 * alone crashes on kernels or hypervisors that disable AVX state.
 */
#include "kernel.h"
#include "shgrad.h"

#if defined(SHG_HAVE_X86_KERNELS)
#  if defined(_MSC_VER)
#    include <intrin.h>
static void cpuid(int leaf, int sub, unsigned r[4]) {
    int v[4];
    __cpuidex(v, leaf, sub);
    for (int i = 0; i < 4; i++) r[i] = (unsigned)v[i];
}
static unsigned long long xgetbv0(void) { return _xgetbv(0); }
#  else
#    include <cpuid.h>
static void cpuid(int leaf, int sub, unsigned r[4]) {
    r[0] = r[1] = r[2] = r[3] = 0;
    __cpuid_count(leaf, sub, r[0], r[1], r[2], r[3]);
}
static unsigned long long xgetbv0(void) {
    unsigned lo, hi;
    __asm__ volatile("xgetbv" : "=a"(lo), "=d"(hi) : "c"(0));
    return ((unsigned long long)hi << 32) | lo;
}
#  endif

static int detect(shg_isa isa) {
    unsigned r[4];
    cpuid(0, 0, r);
    const unsigned max_leaf = r[0];
    if (max_leaf < 7) return 0;
    cpuid(1, 0, r);
    const int osxsave = (r[2] >> 27) & 1, avx = (r[2] >> 28) & 1, fma = (r[2] >> 12) & 1;
    if (!osxsave || !avx) return 0;
    const unsigned long long xcr0 = xgetbv0();
    const int ymm_state = (xcr0 & 0x6) == 0x6;           /* SSE + AVX state */
    const int zmm_state = (xcr0 & 0xe6) == 0xe6;         /* + opmask, ZMM_Hi256, Hi16_ZMM */
    cpuid(7, 0, r);
    const int avx2 = (r[1] >> 5) & 1, avx512f = (r[1] >> 16) & 1;
    if (isa == SHG_ISA_AVX2) return ymm_state && avx2 && fma;
    if (isa == SHG_ISA_AVX512) return zmm_state && avx512f && avx2 && fma;
    return 0;
}
#endif

int shg_isa_supported(shg_isa isa) {
    if (isa == SHG_ISA_SCALAR) return 1;
#if defined(SHG_HAVE_X86_KERNELS)
    static int cached[SHG_ISA_COUNT] = {0, -1, -1};
    if (isa < 0 || isa >= SHG_ISA_COUNT) return 0;
    if (cached[isa] < 0) cached[isa] = detect(isa);
    return cached[isa];
#else
    return 0;
#endif
}
