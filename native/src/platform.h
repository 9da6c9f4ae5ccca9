/*
 * platform.h - the only place that knows about the compiler and the OS.
 *
 * Everything else in native/src is plain C11. Ports to another toolchain
 * (MSVC, Apple clang) change this file and threadpool_*.c, nothing else.
 */
#ifndef SHG_PLATFORM_H
#define SHG_PLATFORM_H

#include <stddef.h>
#include <stdint.h>

#if defined(_MSC_VER)
#  include <intrin.h>
#  define SHG_THREAD_LOCAL __declspec(thread)
#  define SHG_RESTRICT __restrict
#  define SHG_INLINE static __forceinline
#else
#  define SHG_THREAD_LOCAL _Thread_local
#  define SHG_RESTRICT restrict
#  define SHG_INLINE static inline __attribute__((always_inline))
#endif

/* Hints that the line at p is about to be written or read (no-ops where unknown). */
#if defined(__GNUC__)
#  define SHG_PREFETCH_W(p) __builtin_prefetch((const void *)(p), 1)
#  define SHG_PREFETCH_R(p) __builtin_prefetch((const void *)(p), 0)
#else
#  define SHG_PREFETCH_W(p) ((void)(p))
#  define SHG_PREFETCH_R(p) ((void)(p))
#endif

/* Unroll the next loop completely: register-resident accumulator arrays stay
 * in registers only when their loops are fully unrolled, and gcc stops
 * unrolling by itself at 16 trips. */
#if defined(__clang__)
#  define SHG_UNROLL_FULL _Pragma("unroll")
#elif defined(__GNUC__)
#  define SHG_UNROLL_FULL _Pragma("GCC unroll 32")
#else
#  define SHG_UNROLL_FULL
#endif

/* Relaxed-enough atomics on plain int64/int32 cells: progress counters and
 * cancel flags are read by another thread while the work runs. */
static inline int64_t shg_atomic_add64(volatile int64_t *p, int64_t v) {
#if defined(_MSC_VER)
    return _InterlockedExchangeAdd64((volatile long long *)p, v) + v;
#else
    return __atomic_add_fetch(p, v, __ATOMIC_ACQ_REL);
#endif
}
static inline int64_t shg_atomic_load64(const volatile int64_t *p) {
#if defined(_MSC_VER)
    return _InterlockedOr64((volatile long long *)p, 0);
#else
    return __atomic_load_n(p, __ATOMIC_ACQUIRE);
#endif
}
static inline void shg_atomic_store64(volatile int64_t *p, int64_t v) {
#if defined(_MSC_VER)
    _InterlockedExchange64((volatile long long *)p, v);
#else
    __atomic_store_n(p, v, __ATOMIC_RELEASE);
#endif
}
/* Compare-and-swap: if *p == *expected set *p = desired and return 1, else
 * load *p into *expected and return 0. */
static inline int shg_atomic_cas64(volatile int64_t *p, int64_t *expected, int64_t desired) {
#if defined(_MSC_VER)
    const int64_t seen = _InterlockedCompareExchange64((volatile long long *)p, desired, *expected);
    if (seen == *expected) return 1;
    *expected = seen;
    return 0;
#else
    return __atomic_compare_exchange_n(p, expected, desired, 0, __ATOMIC_ACQ_REL, __ATOMIC_ACQUIRE);
#endif
}
static inline int32_t shg_atomic_load32(const volatile int32_t *p) {
#if defined(_MSC_VER)
    return _InterlockedOr((volatile long *)p, 0);
#else
    return __atomic_load_n(p, __ATOMIC_ACQUIRE);
#endif
}
static inline void shg_atomic_store32(volatile int32_t *p, int32_t v) {
#if defined(_MSC_VER)
    _InterlockedExchange((volatile long *)p, v);
#else
    __atomic_store_n(p, v, __ATOMIC_RELEASE);
#endif
}

/* 64-byte aligned allocation (one cache line; enough for AVX-512 loads). */
void *shg_aligned_alloc(size_t bytes);
void shg_aligned_free(void *p);

/* Number of logical CPUs this process may use (>= 1). */
int shg_cpu_count(void);

#endif /* SHG_PLATFORM_H */
