/*
 * Status shim for pythonfmu 0.7 FMUs (Linux).
 *
 * pythonfmu's native layer can only return fmi2OK, fmi2Discard (do_step() returned False) or
 * fmi2Fatal (a Python exception escaped, after which the instance is destroyed). This library
 * becomes binaries/linux64/<modelIdentifier>.so; it loads the original pythonfmu library
 * (renamed REAL_LIBRARY, same folder) and forwards every FMI call to it. During a call the
 * Python slave may call softarm_report_status(status) (through ctypes); the shim then returns
 * max(status returned by pythonfmu, reported status) instead of fmi2OK / fmi2Discard.
 *
 * The reported status is thread-local: pythonfmu runs the Python code on the caller's thread.
 *
 * If SOFTARM_LIBPYTHON is defined and the process has no Python symbols (a C/C++ host), that
 * libpython is loaded with RTLD_GLOBAL first so that pythonfmu's library can bind to it.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef REAL_LIBRARY
#define REAL_LIBRARY "libpythonfmu-export.so"
#endif

#include "fmi2_types.h"

typedef struct {
    void (*logger)(void *env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...);
    void *allocateMemory, *freeMemory, *stepFinished;
    void *componentEnvironment;
} fmi2CallbackFunctions;

static __thread int reported = fmi2OK;

EXPORT void softarm_report_status(int status)
{
    if (status > reported) reported = status;
}

/* X(name, parameter list, argument list) for every FMI function returning fmi2Status. */
#define STATUS_FUNCTIONS(X)                                                                      \
    X(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String k[]),   \
      (c, on, n, k))                                                                             \
    X(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0,         \
                            fmi2Boolean sd, fmi2Real t1), (c, td, tol, t0, sd, t1))              \
    X(fmi2EnterInitializationMode, (fmi2Component c), (c))                                       \
    X(fmi2ExitInitializationMode, (fmi2Component c), (c))                                        \
    X(fmi2Terminate, (fmi2Component c), (c))                                                     \
    X(fmi2Reset, (fmi2Component c), (c))                                                         \
    X(fmi2GetReal, (fmi2Component c, const fmi2ValueReference r[], size_t n, fmi2Real v[]),     \
      (c, r, n, v))                                                                              \
    X(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference r[], size_t n,                  \
                       fmi2Integer v[]), (c, r, n, v))                                           \
    X(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference r[], size_t n,                  \
                       fmi2Boolean v[]), (c, r, n, v))                                           \
    X(fmi2GetString, (fmi2Component c, const fmi2ValueReference r[], size_t n, fmi2String v[]), \
      (c, r, n, v))                                                                              \
    X(fmi2SetReal, (fmi2Component c, const fmi2ValueReference r[], size_t n,                     \
                    const fmi2Real v[]), (c, r, n, v))                                           \
    X(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference r[], size_t n,                  \
                       const fmi2Integer v[]), (c, r, n, v))                                     \
    X(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference r[], size_t n,                  \
                       const fmi2Boolean v[]), (c, r, n, v))                                     \
    X(fmi2SetString, (fmi2Component c, const fmi2ValueReference r[], size_t n,                   \
                      const fmi2String v[]), (c, r, n, v))                                       \
    X(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))                               \
    X(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))                                \
    X(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))                              \
    X(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *n), (c, s, n))      \
    X(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n),         \
      (c, s, b, n))                                                                              \
    X(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t n,                   \
                                fmi2FMUstate *s), (c, b, n, s))                                  \
    X(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu, \
                                     const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], \
                                     fmi2Real dz[]), (c, u, nu, z, nz, dv, dz))                  \
    X(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference r[], size_t n,    \
                                    const fmi2Integer o[], const fmi2Real v[]), (c, r, n, o, v)) \
    X(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference r[], size_t n,   \
                                     const fmi2Integer o[], fmi2Real v[]), (c, r, n, o, v))      \
    X(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nosp), (c, t, h, nosp)) \
    X(fmi2CancelStep, (fmi2Component c), (c))                                                    \
    X(fmi2GetStatus, (fmi2Component c, fmi2StatusKind k, fmi2Status *v), (c, k, v))              \
    X(fmi2GetRealStatus, (fmi2Component c, fmi2StatusKind k, fmi2Real *v), (c, k, v))            \
    X(fmi2GetIntegerStatus, (fmi2Component c, fmi2StatusKind k, fmi2Integer *v), (c, k, v))      \
    X(fmi2GetBooleanStatus, (fmi2Component c, fmi2StatusKind k, fmi2Boolean *v), (c, k, v))      \
    X(fmi2GetStringStatus, (fmi2Component c, fmi2StatusKind k, fmi2String *v), (c, k, v))

#define DECLARE(name, params, args) static fmi2Status(*p_##name) params;
STATUS_FUNCTIONS(DECLARE)
static fmi2Component (*p_fmi2Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                          const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
static void (*p_fmi2FreeInstance)(fmi2Component);

static pthread_once_t once = PTHREAD_ONCE_INIT;
static char load_error[1200] = "";

/*
 * Exit-time heap corruption in pythonfmu 0.7's library (issue 10, point 7).
 *
 * libpythonfmu-export.so keeps its interpreter guard in a namespace-scope
 *     std::shared_ptr<PyState> pyState;          (PySlaveInstance.cpp)
 * whose C++ destructor is registered with __cxa_atexit when the library is loaded, and it also
 * has an ELF destructor
 *     __attribute__((destructor)) void onLibraryUnload() { finalizePythonInterpreter(); }
 *     void finalizePythonInterpreter() { pyState = nullptr; }
 * At exit() glibc runs the __cxa_atexit handlers first (__run_exit_handlers): ~shared_ptr
 * deletes the 128-byte control block holding the PyState (and, in a C/C++ host, runs
 * Py_Finalize) but leaves the pointer in pyState. Then _dl_fini runs the ELF destructors and
 * `pyState = nullptr` releases that dangling control block a second time: it decrements the
 * use count at offset 8, a write into freed memory (valgrind: "Invalid read of size 4 at
 * finalizePythonInterpreter ... 8 bytes inside a block of size 128 free'd by operator delete
 * in __run_exit_handlers, alloc'd in pythonfmu::createInstance"). What that write hits depends
 * on the allocator's state: harmless while the chunk sits in the tcache (it lands on the
 * tcache key); when the chunk is in a bin it decrements the bin's back pointer, and a later
 * free that consolidates with it aborts in unlink ("corrupted double-linked list"). That free
 * is libgfortran's unit-list cleanup (numpy's OpenBLAS), whose ELF destructor runs after
 * pythonfmu's in _dl_fini (gdb/backtrace: abort <- free <- libgfortran <- _dl_call_fini <-
 * _dl_fini <- exit). Which bin the chunk lands in depends on everything the process
 * allocated before (paths, environment, output buffering, numba, logger proxy), hence the
 * path- and timing-dependent aborts in fmpy hosts and in the ecos CLI.
 *
 * Work-around: right after loading pythonfmu's library, register an atexit handler that calls
 * its (exported) finalizePythonInterpreter(). Handlers run in reverse order of registration,
 * so ours runs before the __cxa_atexit destructor of pyState: the control block is released
 * once, normally (Py_Finalize on pythonfmu's own thread where it owns the interpreter, as
 * before), and pyState is left empty, so its destructor and the later ELF destructor find
 * nothing to release. The shim pins itself (RTLD_NODELETE) because the handler is its code
 * and must run at exit(), not when a host such as fmpy dlcloses the FMU after
 * fmi2FreeInstance (pythonfmu's library stays loaded anyway: the shim never closes it).
 */
static void (*p_finalizePythonInterpreter)(void);

static void release_python_state(void)
{
    if (p_finalizePythonInterpreter) p_finalizePythonInterpreter();
}

static void release_python_state_before_exit_destructors(void *real_library, const char *self)
{
    *(void **)(&p_finalizePythonInterpreter) = dlsym(real_library, "finalizePythonInterpreter");
    if (!p_finalizePythonInterpreter) return; /* another pythonfmu: nothing known to guard */
    if (!dlopen(self, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE)) return;
    atexit(release_python_state);
}

static void load(void)
{
#ifdef SOFTARM_LIBPYTHON
    if (!dlsym(RTLD_DEFAULT, "Py_IsInitialized")) dlopen(SOFTARM_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL);
#endif
    Dl_info self;
    char path[1024];
    if (!dladdr((void *)&softarm_report_status, &self) || !self.dli_fname) {
        snprintf(load_error, sizeof load_error, "status shim: cannot locate itself");
        return;
    }
    snprintf(path, sizeof path, "%s", self.dli_fname);
    char *slash = strrchr(path, '/');
    size_t dir = slash ? (size_t)(slash - path + 1) : 0;
    snprintf(path + dir, sizeof path - dir, "%s", REAL_LIBRARY);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        snprintf(load_error, sizeof load_error, "status shim: %s", dlerror());
        return;
    }
#define LOAD(name, params, args) *(void **)(&p_##name) = dlsym(lib, #name);
    STATUS_FUNCTIONS(LOAD)
    LOAD(fmi2Instantiate, , )
    LOAD(fmi2FreeInstance, , )
    release_python_state_before_exit_destructors(lib, self.dli_fname);
}

#define FORWARD(name, params, args)                                                              \
    EXPORT fmi2Status name params                                                                \
    {                                                                                            \
        if (!p_##name) return fmi2Error;                                                         \
        reported = fmi2OK;                                                                       \
        fmi2Status shim_status_ = p_##name args;                                                 \
        int shim_reported_ = reported;                                                           \
        reported = fmi2OK;                                                                       \
        if (shim_reported_ > shim_status_ && shim_status_ < fmi2Fatal) return shim_reported_;    \
        return shim_status_;                                                                     \
    }
STATUS_FUNCTIONS(FORWARD)

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String resources, const fmi2CallbackFunctions *f,
                                     fmi2Boolean visible, fmi2Boolean logging)
{
    pthread_once(&once, load);
    if (!p_fmi2Instantiate) {
        if (f && f->logger) f->logger(f->componentEnvironment, name, fmi2Fatal, "", load_error);
        return NULL;
    }
    return p_fmi2Instantiate(name, type, guid, resources, f, visible, logging);
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    if (p_fmi2FreeInstance) p_fmi2FreeInstance(c);
}
