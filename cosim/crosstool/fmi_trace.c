/*
 * FMI 2.0 call tracer for a C/C++ co-simulation host (Linux), used by cosim/crosstool.py.
 *
 * Preloaded into the host (LD_PRELOAD=fmi_trace.so SOFTARM_FMI_TRACE=trace.txt ecos ...), it
 * interposes dlsym: when the host looks up fmi2Instantiate, fmi2ExitInitializationMode,
 * fmi2DoStep or fmi2GetReal in an FMU binary it gets a wrapper that calls the real function
 * and appends one line per call to the trace file, with every number at full precision (C99
 * hexadecimal floating point, "%a"):
 *
 *     I <id> <instanceName>               fmi2Instantiate returned a component (id: 0, 1, ..)
 *     X <id> <status>                     fmi2ExitInitializationMode
 *     S <id> <t> <h> <status>             fmi2DoStep(t, h)
 *     G <id> <vr> <value>                 one line per value of an fmi2GetReal call
 *
 * (instanceName is what the host passed: Ecos passes the FMU's path, not the SSP name.)
 *
 * It records what the host itself read from the FMUs, which the host's own result files may
 * round (the ecos CLI's CSV keeps 6 decimals). Lookups made while an FMU call is running (the
 * FMU's own dlsym calls, e.g. the status shim loading pythonfmu's library) are passed
 * through untouched, so each call is logged once, at the host's level.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_types.h"

#define MAX_LIBRARIES 64
#define MAX_INSTANCES 256

typedef fmi2Status (*exit_fn)(fmi2Component);
typedef fmi2Status (*step_fn)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
typedef fmi2Status (*get_fn)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef fmi2Component (*instantiate_fn)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                        const void *, fmi2Boolean, fmi2Boolean);

static struct {
    void *handle;
    instantiate_fn instantiate;
    exit_fn exit_init;
    step_fn step;
    get_fn get;
} libraries[MAX_LIBRARIES];
static int n_libraries = 0;

static struct {
    fmi2Component component;
    char name[1024];
} instances[MAX_INSTANCES];
static int n_instances = 0;

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static __thread int depth = 0; /* > 0 while an FMU function runs on this thread */
static FILE *out = NULL;

static void *(*real_dlsym)(void *, const char *) = NULL;

static void find_real_dlsym(void)
{
    if (real_dlsym) return;
    real_dlsym = (void *(*)(void *, const char *))dlvsym(RTLD_NEXT, "dlsym", "GLIBC_2.34");
    if (!real_dlsym)
        real_dlsym = (void *(*)(void *, const char *))dlvsym(RTLD_NEXT, "dlsym", "GLIBC_2.2.5");
}

/* call with lock held */
static FILE *trace_file(void)
{
    if (!out) {
        const char *path = getenv("SOFTARM_FMI_TRACE");
        out = fopen(path && *path ? path : "fmi_trace.txt", "w");
        if (out) setvbuf(out, NULL, _IOFBF, 1 << 20);
    }
    return out;
}

__attribute__((destructor)) static void flush_trace(void)
{
    pthread_mutex_lock(&lock);
    if (out) fflush(out);
    pthread_mutex_unlock(&lock);
}

/* call with lock held: the id of a component (the latest instance with that address) */
static int instance_id(fmi2Component c)
{
    for (int i = n_instances - 1; i >= 0; --i)
        if (instances[i].component == c) return i;
    return -1;
}

static fmi2Component do_instantiate(int slot, const char *name, int type, const char *guid,
                                    const char *resources, const void *callbacks, int visible,
                                    int logging)
{
    ++depth;
    fmi2Component c = libraries[slot].instantiate(name, type, guid, resources, callbacks,
                                                  visible, logging);
    --depth;
    if (c) {
        pthread_mutex_lock(&lock);
        if (n_instances < MAX_INSTANCES) {
            instances[n_instances].component = c;
            snprintf(instances[n_instances].name, sizeof instances[n_instances].name, "%s",
                     name ? name : "?");
            for (char *p = instances[n_instances].name; *p; ++p)
                if (*p == ' ' || *p == '\t' || *p == '\n') *p = '_';
            ++n_instances;
        }
        FILE *f = trace_file();
        int id = instance_id(c);
        if (f && id >= 0) fprintf(f, "I %d %s\n", id, instances[id].name);
        pthread_mutex_unlock(&lock);
    }
    return c;
}

static int do_exit(int slot, fmi2Component c)
{
    ++depth;
    int status = libraries[slot].exit_init(c);
    --depth;
    pthread_mutex_lock(&lock);
    FILE *f = trace_file();
    if (f) fprintf(f, "X %d %d\n", instance_id(c), status);
    pthread_mutex_unlock(&lock);
    return status;
}

static int do_step(int slot, fmi2Component c, double t, double h, int no_prior)
{
    ++depth;
    int status = libraries[slot].step(c, t, h, no_prior);
    --depth;
    pthread_mutex_lock(&lock);
    FILE *f = trace_file();
    if (f) fprintf(f, "S %d %a %a %d\n", instance_id(c), t, h, status);
    pthread_mutex_unlock(&lock);
    return status;
}

static int do_get(int slot, fmi2Component c, const unsigned int *vr, size_t n, double *v)
{
    ++depth;
    int status = libraries[slot].get(c, vr, n, v);
    --depth;
    if (status <= 1) { /* fmi2OK, fmi2Warning: the values are defined */
        pthread_mutex_lock(&lock);
        FILE *f = trace_file();
        if (f) {
            int id = instance_id(c);
            for (size_t i = 0; i < n; ++i) fprintf(f, "G %d %u %a\n", id, vr[i], v[i]);
        }
        pthread_mutex_unlock(&lock);
    }
    return status;
}

/* SLOT(s, i): the wrappers of library slot i, named with the token suffix s */
#define SLOT(s, i)                                                                             \
    static fmi2Component instantiate_##s(const char *n, int t, const char *g, const char *r,  \
                                         const void *cb, int vis, int log)                    \
    {                                                                                          \
        return do_instantiate(i, n, t, g, r, cb, vis, log);                                    \
    }                                                                                          \
    static int exit_##s(fmi2Component c) { return do_exit(i, c); }                            \
    static int step_##s(fmi2Component c, double t, double h, int p)                           \
    {                                                                                          \
        return do_step(i, c, t, h, p);                                                         \
    }                                                                                          \
    static int get_##s(fmi2Component c, const unsigned int *vr, size_t n, double *v)          \
    {                                                                                          \
        return do_get(i, c, vr, n, v);                                                         \
    }
#define SLOTS8(j)                                                                              \
    SLOT(j##0, 8 * j + 0) SLOT(j##1, 8 * j + 1) SLOT(j##2, 8 * j + 2) SLOT(j##3, 8 * j + 3)   \
    SLOT(j##4, 8 * j + 4) SLOT(j##5, 8 * j + 5) SLOT(j##6, 8 * j + 6) SLOT(j##7, 8 * j + 7)
SLOTS8(0) SLOTS8(1) SLOTS8(2) SLOTS8(3) SLOTS8(4) SLOTS8(5) SLOTS8(6) SLOTS8(7)

#define ENTRY(s) {instantiate_##s, exit_##s, step_##s, get_##s},
#define ENTRIES8(j)                                                                            \
    ENTRY(j##0) ENTRY(j##1) ENTRY(j##2) ENTRY(j##3) ENTRY(j##4) ENTRY(j##5) ENTRY(j##6) ENTRY(j##7)
static const struct {
    instantiate_fn instantiate;
    exit_fn exit_init;
    step_fn step;
    get_fn get;
} wrappers[MAX_LIBRARIES] = {ENTRIES8(0) ENTRIES8(1) ENTRIES8(2) ENTRIES8(3) ENTRIES8(4)
                                 ENTRIES8(5) ENTRIES8(6) ENTRIES8(7)};

/* call with lock held */
static int slot_of(void *handle)
{
    for (int i = 0; i < n_libraries; ++i)
        if (libraries[i].handle == handle) return i;
    if (n_libraries == MAX_LIBRARIES) return -1;
    libraries[n_libraries].handle = handle;
    return n_libraries++;
}

void *dlsym(void *handle, const char *symbol)
{
    find_real_dlsym();
    if (!real_dlsym) return NULL;
    void *fn = real_dlsym(handle, symbol);
    if (!fn || depth > 0 || handle == RTLD_DEFAULT || handle == RTLD_NEXT ||
        strncmp(symbol, "fmi2", 4) != 0)
        return fn;
    int which = strcmp(symbol, "fmi2Instantiate") == 0              ? 0
                : strcmp(symbol, "fmi2ExitInitializationMode") == 0 ? 1
                : strcmp(symbol, "fmi2DoStep") == 0                 ? 2
                : strcmp(symbol, "fmi2GetReal") == 0                ? 3
                                                                    : -1;
    if (which < 0) return fn;
    pthread_mutex_lock(&lock);
    int slot = slot_of(handle);
    void *wrapper = fn;
    if (slot >= 0) {
        switch (which) {
        case 0:
            libraries[slot].instantiate = (instantiate_fn)fn;
            wrapper = (void *)wrappers[slot].instantiate;
            break;
        case 1:
            libraries[slot].exit_init = (exit_fn)fn;
            wrapper = (void *)wrappers[slot].exit_init;
            break;
        case 2:
            libraries[slot].step = (step_fn)fn;
            wrapper = (void *)wrappers[slot].step;
            break;
        default:
            libraries[slot].get = (get_fn)fn;
            wrapper = (void *)wrappers[slot].get;
        }
    }
    pthread_mutex_unlock(&lock);
    return wrapper;
}
