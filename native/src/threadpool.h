/*
 * threadpool.h - a small private worker pool.
 *
 * Private on purpose: Blender bundles TBB, macOS builds bundle their own
 * libomp, and OpenMP inside add-ons has caused duplicate-runtime aborts
 * (STACK.md). The interface is deliberately tiny so that a Windows-threads
 * implementation is one more file (threadpool_pthread.c is the POSIX one).
 *
 * shg_pool_run(n_workers, fn, ctx) calls fn(ctx, worker_index) once on each of
 * n_workers threads (the calling thread is worker 0) and returns when all
 * have returned. Work distribution is the caller's business (an atomic
 * counter over tasks); the pool only provides threads. Calls are serialised:
 * one parallel region at a time per process.
 */
#ifndef SHG_THREADPOOL_H
#define SHG_THREADPOOL_H

typedef void (*shg_pool_fn)(void *ctx, int worker);

/* Returns 0 on success, nonzero if threads could not be created (the work
 * then still runs, on fewer workers, so the caller need not handle it). */
int shg_pool_run(int n_workers, shg_pool_fn fn, void *ctx);

/* Upper bound on useful n_workers (the pool's capacity). */
int shg_pool_max_workers(void);

#endif
