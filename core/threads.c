/* threads.c -- the persistent worker pool of the threaded pair kernel
 * (parallel.threads > 1; docs/performance.md).
 *
 * One pool per st_sim, created at the first evaluation that asks for threads
 * and joined in st_sim_free. A job is a function over a fixed number of
 * chunks; workers and the caller take chunks from a shared counter, so which
 * thread runs a chunk varies from run to run: callers (forces.c) write each
 * chunk's results to places only that chunk writes, and reduce in a fixed
 * order, so the results never depend on the thread count or the schedule.
 * Workers wait on a condition variable between jobs (a short spin first,
 * since a step issues two jobs per force evaluation). */
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>

#include "internal.h"

typedef struct {
    struct st_pool *p;
    int index;               /* 1 .. nworkers (the caller is 0) */
} warg;

struct st_pool {
    int nthreads;            /* including the caller */
    int nworkers, started;
    pthread_t *tid;
    warg *args;
    pthread_mutex_t mu;
    pthread_cond_t go, done;
    long gen;                /* job counter (under mu; read by spinning workers via agen) */
    atomic_long agen;
    int stop;
    st_pool_fn fn;
    void *ctx;
    int nchunks;
    atomic_int next;         /* next chunk to hand out */
    atomic_int active;       /* workers still in the current job */
};

#define SPIN 20000
#if defined(__x86_64__) || defined(__i386__)
#define CPU_RELAX() __builtin_ia32_pause()
#else
#define CPU_RELAX() ((void)0)
#endif

static void run_chunks(struct st_pool *p, int self) {
    int c;
    while ((c = atomic_fetch_add_explicit(&p->next, 1, memory_order_relaxed)) < p->nchunks) p->fn(p->ctx, c, self);
}

static void *worker(void *arg) {
    struct st_pool *p = ((warg *)arg)->p;
    int self = ((warg *)arg)->index;
    long seen = 0;
    for (;;) {
        for (int k = 0; k < SPIN && atomic_load_explicit(&p->agen, memory_order_acquire) == seen; k++)
            CPU_RELAX();
        pthread_mutex_lock(&p->mu);
        while (!p->stop && p->gen == seen) pthread_cond_wait(&p->go, &p->mu);
        if (p->stop) {
            pthread_mutex_unlock(&p->mu);
            return NULL;
        }
        seen = p->gen;
        pthread_mutex_unlock(&p->mu);
        run_chunks(p, self);
        if (atomic_fetch_sub_explicit(&p->active, 1, memory_order_acq_rel) == 1) {
            pthread_mutex_lock(&p->mu);
            pthread_cond_signal(&p->done);
            pthread_mutex_unlock(&p->mu);
        }
    }
}

void st_pool_free(struct st_pool *p) {
    if (!p) return;
    pthread_mutex_lock(&p->mu);
    p->stop = 1;
    pthread_cond_broadcast(&p->go);
    pthread_mutex_unlock(&p->mu);
    for (int t = 0; t < p->started; t++) pthread_join(p->tid[t], NULL);
    pthread_cond_destroy(&p->go);
    pthread_cond_destroy(&p->done);
    pthread_mutex_destroy(&p->mu);
    free(p->tid);
    free(p->args);
    free(p);
}

static struct st_pool *pool_new(int threads) {
    struct st_pool *p = calloc(1, sizeof *p);
    if (!p) return NULL;
    p->nthreads = threads;
    p->nworkers = threads - 1;
    p->tid = calloc((size_t)p->nworkers, sizeof *p->tid);
    p->args = calloc((size_t)p->nworkers, sizeof *p->args);
    pthread_mutex_init(&p->mu, NULL);
    pthread_cond_init(&p->go, NULL);
    pthread_cond_init(&p->done, NULL);
    atomic_init(&p->agen, 0);
    atomic_init(&p->next, 0);
    atomic_init(&p->active, 0);
    if (p->tid && p->args)
        for (int t = 0; t < p->nworkers; t++) {
            p->args[t] = (warg){p, t + 1};
            if (pthread_create(&p->tid[t], NULL, worker, &p->args[t])) break;
            p->started++;
        }
    return p;
}

void st_pool_run(st_sim *s, int threads, int nchunks, st_pool_fn fn, void *ctx) {
    struct st_pool *p = s->pool;
    if (threads > 1 && (!p || p->nthreads != threads)) {
        st_pool_free(p);
        p = s->pool = pool_new(threads);
    }
    if (threads <= 1 || !p || p->started == 0) { /* no workers: everything in the caller */
        for (int c = 0; c < nchunks; c++) fn(ctx, c, 0);
        return;
    }
    pthread_mutex_lock(&p->mu);
    p->fn = fn;
    p->ctx = ctx;
    p->nchunks = nchunks;
    atomic_store_explicit(&p->next, 0, memory_order_relaxed);
    atomic_store_explicit(&p->active, p->started, memory_order_relaxed);
    p->gen++;
    atomic_store_explicit(&p->agen, p->gen, memory_order_release);
    pthread_cond_broadcast(&p->go);
    pthread_mutex_unlock(&p->mu);
    run_chunks(p, 0);
    for (int k = 0; k < SPIN && atomic_load_explicit(&p->active, memory_order_acquire) > 0; k++)
        CPU_RELAX();
    if (atomic_load_explicit(&p->active, memory_order_acquire) > 0) {
        pthread_mutex_lock(&p->mu);
        while (atomic_load_explicit(&p->active, memory_order_acquire) > 0) pthread_cond_wait(&p->done, &p->mu);
        pthread_mutex_unlock(&p->mu);
    }
}
