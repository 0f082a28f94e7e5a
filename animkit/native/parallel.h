/* Threads shared by the kernels: fn(ctx, lo, hi, worker) on `threads` contiguous slices of
 * lo..hi, slice 0 on the calling thread (so one thread is the serial code path). A thread that
 * cannot be started has its slice run by the caller instead: the results are the same, only the
 * time differs. Callers clamp `threads` to 1..PARALLEL_MAX_THREADS and to the item count. */
#ifndef ANIMKIT_NATIVE_PARALLEL_H
#define ANIMKIT_NATIVE_PARALLEL_H

#include <Python.h>
#include <pthread.h>

#define PARALLEL_MAX_THREADS 64

typedef void (*SliceFn)(void *ctx, Py_ssize_t lo, Py_ssize_t hi, int worker);

typedef struct {
    SliceFn fn;
    void *ctx;
    Py_ssize_t lo, hi;
    int worker;
} Slice;

static void *run_slice(void *arg)
{
    const Slice *sl = arg;
    sl->fn(sl->ctx, sl->lo, sl->hi, sl->worker);
    return NULL;
}

static void parallel_slices(SliceFn fn, void *ctx, Py_ssize_t lo, Py_ssize_t hi, int threads)
{
    Slice slices[PARALLEL_MAX_THREADS];
    pthread_t ids[PARALLEL_MAX_THREADS];
    int started[PARALLEL_MAX_THREADS];
    if (threads < 1) threads = 1;
    if (threads > PARALLEL_MAX_THREADS) threads = PARALLEL_MAX_THREADS;
    for (int k = 0; k < threads; k++) {
        slices[k] = (Slice){fn, ctx, lo + (hi - lo) * k / threads, lo + (hi - lo) * (k + 1) / threads, k};
        started[k] = k > 0 && pthread_create(&ids[k], NULL, run_slice, &slices[k]) == 0;
    }
    for (int k = 0; k < threads; k++)
        if (!started[k]) run_slice(&slices[k]);
    for (int k = 1; k < threads; k++)
        if (started[k]) pthread_join(ids[k], NULL);
}

#endif
