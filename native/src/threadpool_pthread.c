/*
 * threadpool_pthread.c - POSIX implementation of threadpool.h, plus the
 * POSIX parts of platform.h (aligned allocation, CPU count).
 *
 * Workers are created lazily on first use and then sleep on a condition
 * variable between parallel regions, so a call costs a wake-up, not a
 * thread creation. They are detached from nothing and live until process
 * exit; a region never returns before every worker has finished its part,
 * so no worker touches a job's memory after shg_pool_run returns.
 */
#define _GNU_SOURCE
#include "threadpool.h"
#include "platform.h"

#include <pthread.h>
#include <sched.h>
#include <stdlib.h>
#include <unistd.h>

#define SHG_POOL_CAPACITY 256

static pthread_mutex_t g_region_lock = PTHREAD_MUTEX_INITIALIZER; /* one region at a time */
static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t g_wake = PTHREAD_COND_INITIALIZER;
static pthread_cond_t g_done = PTHREAD_COND_INITIALIZER;
static int g_started;            /* worker threads created so far (excluding caller) */
static unsigned long g_generation;
static int g_active;             /* workers that take part in the current region */
static int g_remaining;          /* of those, how many have not finished */
static shg_pool_fn g_fn;
static void *g_ctx;

static void *worker_main(void *arg) {
    int index = (int)(intptr_t)arg; /* 1 .. capacity-1 */
    unsigned long seen = 0;
    pthread_mutex_lock(&g_lock);
    for (;;) {
        while (g_generation == seen) pthread_cond_wait(&g_wake, &g_lock);
        seen = g_generation;
        if (index >= g_active) continue; /* not needed this time */
        shg_pool_fn fn = g_fn;
        void *ctx = g_ctx;
        pthread_mutex_unlock(&g_lock);
        fn(ctx, index);
        pthread_mutex_lock(&g_lock);
        if (--g_remaining == 0) pthread_cond_signal(&g_done);
    }
    return NULL;
}

int shg_pool_max_workers(void) { return SHG_POOL_CAPACITY; }

int shg_pool_run(int n_workers, shg_pool_fn fn, void *ctx) {
    int failed = 0;
    if (n_workers < 1) n_workers = 1;
    if (n_workers > SHG_POOL_CAPACITY) n_workers = SHG_POOL_CAPACITY;
    pthread_mutex_lock(&g_region_lock);
    pthread_mutex_lock(&g_lock);
    while (g_started < n_workers - 1) {
        pthread_t tid;
        pthread_attr_t attr;
        pthread_attr_init(&attr);
        pthread_attr_setdetachstate(&attr, PTHREAD_CREATE_DETACHED);
        /* Worker stacks hold only small frames; scratch lives on the heap. */
        pthread_attr_setstacksize(&attr, 1 << 20);
        int rc = pthread_create(&tid, &attr, worker_main, (void *)(intptr_t)(g_started + 1));
        pthread_attr_destroy(&attr);
        if (rc != 0) { failed = 1; break; }
        g_started++;
    }
    if (n_workers - 1 > g_started) n_workers = g_started + 1;
    g_fn = fn;
    g_ctx = ctx;
    g_active = n_workers;
    g_remaining = n_workers - 1;
    if (n_workers > 1) {
        g_generation++;
        pthread_cond_broadcast(&g_wake);
    }
    pthread_mutex_unlock(&g_lock);

    fn(ctx, 0);

    pthread_mutex_lock(&g_lock);
    while (g_remaining > 0) pthread_cond_wait(&g_done, &g_lock);
    pthread_mutex_unlock(&g_lock);
    pthread_mutex_unlock(&g_region_lock);
    return failed;
}

void *shg_aligned_alloc(size_t bytes) {
    void *p = NULL;
    if (bytes == 0) bytes = 64;
    if (posix_memalign(&p, 64, bytes) != 0) return NULL;
    return p;
}

void shg_aligned_free(void *p) { free(p); }

int shg_cpu_count(void) {
#ifdef CPU_COUNT
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof set, &set) == 0) {
        int n = CPU_COUNT(&set);
        if (n > 0) return n;
    }
#endif
    long n = sysconf(_SC_NPROCESSORS_ONLN);
    return n > 0 ? (int)n : 1;
}
