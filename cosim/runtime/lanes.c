/* Lanes: the master's fmi2DoStep calls of one communication step on several threads at once
 * (cosim/runtime/lanes.py, Master(threads=N)).
 *
 * The blocks are given lane by lane; lane 0 runs on the calling thread, every other lane on a
 * worker thread of its own that lives as long as the lanes. In a lane the blocks step in
 * their order and, as in the serial loop, a block that returns more than fmi2Warning ends
 * its lane's step (the blocks after it are not stepped: status -1). The other lanes step on;
 * the caller reports the failure after all lanes are done.
 *
 * Waiting: a thread waiting for the other side (a worker for the next step, the caller for a
 * worker's end) spins for up to SPIN_NS, then sleeps on a condition variable, so a worker
 * costs no CPU once the loop pauses for longer. SPIN_NS is far above the caller's work
 * between two steps (tens of us) because a wake-up from sleep costs more than the step it
 * would save on a virtual machine (README, Performance: "Two threads"). The publish/wait pair
 * is Dekker's (sequentially consistent atomics on both sides), so no wake-up is lost.
 * Workers block every signal: a SIGINT reaches the main thread, whose handler (Python's)
 * records it for the master's next check.
 *
 * Each worker's CPU time (CLOCK_THREAD_CPUTIME_ID, its spinning included) is kept for the
 * master's loop_cpu_time, which is otherwise the calling thread's alone. */
#include <pthread.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <time.h>

#define EXPORT __attribute__((visibility("default")))
#define SPIN_NS 2000000L

typedef int (*do_step_fn)(void *component, double t, double h, int no_set_prior_state);

typedef struct {
    atomic_uint value;
    atomic_int sleepers;
    pthread_mutex_t mutex;
    pthread_cond_t cond;
} event;

typedef struct {
    int first, count;          /* this lane's blocks: [first, first + count) */
    event start, done;         /* start.value: the step asked for; done.value: the step done */
    double cpu_s;              /* the worker's thread CPU time after its last step */
    pthread_t thread;
    struct lanes *owner;
} lane;

typedef struct lanes {
    int n_lanes, n_blocks;
    do_step_fn *fns;
    void **components;
    int *statuses;             /* per block, of the last step */
    double t, h;
    unsigned step;             /* steps asked for so far */
    atomic_int quit;
    lane *lane;
} lanes;

static long long now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void pause_cpu(void)
{
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__)
    __asm__ __volatile__("yield");
#endif
}

static int event_init(event *e)
{
    atomic_init(&e->value, 0);
    atomic_init(&e->sleepers, 0);
    if (pthread_mutex_init(&e->mutex, NULL)) return -1;
    if (pthread_cond_init(&e->cond, NULL)) {
        pthread_mutex_destroy(&e->mutex);
        return -1;
    }
    return 0;
}

static void event_destroy(event *e)
{
    pthread_cond_destroy(&e->cond);
    pthread_mutex_destroy(&e->mutex);
}

static void event_publish(event *e, unsigned value)
{
    atomic_store(&e->value, value);
    if (atomic_load(&e->sleepers)) {
        pthread_mutex_lock(&e->mutex);
        pthread_cond_broadcast(&e->cond);
        pthread_mutex_unlock(&e->mutex);
    }
}

static void event_wait(event *e, unsigned value)
{
    long long give_up = 0;
    for (unsigned i = 0; atomic_load(&e->value) != value; i++) {
        if ((i & 63) == 0) {
            long long t = now_ns();
            if (!give_up) give_up = t + SPIN_NS;
            else if (t > give_up) break;
        }
        pause_cpu();
    }
    if (atomic_load(&e->value) == value) return;
    pthread_mutex_lock(&e->mutex);
    atomic_fetch_add(&e->sleepers, 1);
    while (atomic_load(&e->value) != value) pthread_cond_wait(&e->cond, &e->mutex);
    atomic_fetch_sub(&e->sleepers, 1);
    pthread_mutex_unlock(&e->mutex);
}

static void run_lane(lanes *p, const lane *l)
{
    int i = l->first, end = l->first + l->count;
    for (; i < end; i++) {
        int status = p->fns[i](p->components[i], p->t, p->h, 1);
        p->statuses[i] = status;
        if (status > 1) { /* fmi2Warning */
            i++;
            break;
        }
    }
    for (; i < end; i++) p->statuses[i] = -1;
}

static double thread_cpu_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void *worker(void *arg)
{
    lane *l = arg;
    lanes *p = l->owner;
    sigset_t all;
    sigfillset(&all);
    pthread_sigmask(SIG_BLOCK, &all, NULL);
    for (unsigned step = 1;; step++) {
        event_wait(&l->start, step);
        if (atomic_load(&p->quit)) break;
        run_lane(p, l);
        l->cpu_s = thread_cpu_s();
        event_publish(&l->done, step);
    }
    l->cpu_s = thread_cpu_s();
    return NULL;
}

EXPORT void lanes_free(lanes *p);

/* The lanes over fns/components (n_blocks entries, lane by lane: lane k has sizes[k]
 * blocks), its workers started; NULL when memory or a thread cannot be had. */
EXPORT lanes *lanes_new(int n_lanes, const int *sizes, do_step_fn *fns, void **components)
{
    if (n_lanes < 1) return NULL;
    lanes *p = calloc(1, sizeof(lanes));
    if (!p) return NULL;
    p->n_lanes = n_lanes;
    atomic_init(&p->quit, 0);
    p->lane = calloc((size_t)n_lanes, sizeof(lane));
    int first = 0;
    for (int k = 0; k < n_lanes; k++) first += sizes[k];
    p->n_blocks = first;
    p->fns = calloc((size_t)first + 1, sizeof(do_step_fn));
    p->components = calloc((size_t)first + 1, sizeof(void *));
    p->statuses = calloc((size_t)first + 1, sizeof(int));
    if (!p->lane || !p->fns || !p->components || !p->statuses) {
        free(p->lane), free(p->fns), free(p->components), free(p->statuses), free(p);
        return NULL;
    }
    for (int i = 0; i < first; i++) p->fns[i] = fns[i], p->components[i] = components[i];
    first = 0;
    for (int k = 0; k < n_lanes; k++) {
        lane *l = &p->lane[k];
        l->first = first, l->count = sizes[k], l->owner = p;
        first += sizes[k];
    }
    for (int k = 1; k < n_lanes; k++) {
        lane *l = &p->lane[k];
        if (event_init(&l->start)) goto fail;
        if (event_init(&l->done)) {
            event_destroy(&l->start);
            goto fail;
        }
        if (pthread_create(&l->thread, NULL, worker, l)) {
            event_destroy(&l->start), event_destroy(&l->done);
            goto fail;
        }
        p->n_lanes = k + 1; /* the lanes lanes_free must stop */
        continue;
    fail:
        p->n_lanes = k;
        lanes_free(p);
        return NULL;
    }
    return p;
}

/* One step of every block from t by h; statuses[i] per block (in the lanes' order), -1 for
 * a block its lane did not reach. Returns the highest status. */
EXPORT int lanes_step(lanes *p, double t, double h, int *statuses)
{
    p->t = t, p->h = h;
    unsigned step = ++p->step;
    for (int k = 1; k < p->n_lanes; k++) event_publish(&p->lane[k].start, step);
    run_lane(p, &p->lane[0]);
    for (int k = 1; k < p->n_lanes; k++) event_wait(&p->lane[k].done, step);
    int worst = 0;
    for (int i = 0; i < p->n_blocks; i++) {
        statuses[i] = p->statuses[i];
        if (p->statuses[i] > worst) worst = p->statuses[i];
    }
    return worst;
}

/* The workers' CPU time so far (s), spinning included. */
EXPORT double lanes_worker_cpu_s(const lanes *p)
{
    double total = 0.0;
    for (int k = 1; k < p->n_lanes; k++) total += p->lane[k].cpu_s;
    return total;
}

/* Stop and join the workers, free everything. */
EXPORT void lanes_free(lanes *p)
{
    if (!p) return;
    atomic_store(&p->quit, 1);
    unsigned step = p->step + 1;
    for (int k = 1; k < p->n_lanes; k++) event_publish(&p->lane[k].start, step);
    for (int k = 1; k < p->n_lanes; k++) {
        pthread_join(p->lane[k].thread, NULL);
        event_destroy(&p->lane[k].start);
        event_destroy(&p->lane[k].done);
    }
    free(p->lane), free(p->fns), free(p->components), free(p->statuses), free(p);
}
