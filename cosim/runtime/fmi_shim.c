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
 *
 * Two more repairs of pythonfmu's layer, for every host:
 *  - Logging. pythonfmu hands every message (the slave's log lines, exception texts) to the
 *    host's fmi2CallbackLogger as the printf *format*, so a '%' in an instance name, a path or
 *    a value crashes or leaks the host's stack. Each instance gets callbacks of its own whose
 *    logger doubles every '%' before calling the host's logger: a formatting host prints the
 *    text unchanged, a host that does not format sees "%%".
 *  - The resource location. pythonfmu only decodes "%20" and strips "file://", and crashes
 *    when the folder it gets does not exist (a path with '+' or non-ASCII characters, which
 *    hosts percent-encode). The shim decodes the URI completely (file:///p, file:/p,
 *    file://localhost/p, or a plain path; percent-encoded or not) and gives pythonfmu the
 *    plain path of a folder that holds slavemodule.txt, or fails fmi2Instantiate with a
 *    logged message.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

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

/* ---------------------------------------------------------------- logging without formats */

/* Per instance: the host's callbacks and the ones pythonfmu gets (logger = escape_logger,
 * componentEnvironment = this record). Kept in a list to be freed with the instance. */
typedef struct Wrapper {
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions own;
    fmi2Component component;
    struct Wrapper *next;
} Wrapper;

static Wrapper *wrappers = NULL;
static pthread_mutex_t wrappers_lock = PTHREAD_MUTEX_INITIALIZER;

/* Log text through the host's logger as plain text: every '%' doubled. */
static void log_plain(const fmi2CallbackFunctions *f, fmi2String instance, fmi2Status status,
                      fmi2String category, fmi2String text)
{
    if (!f || !f->logger) return;
    if (!text) text = "";
    size_t n = strlen(text), percents = 0;
    for (size_t i = 0; i < n; i++) percents += text[i] == '%';
    if (!percents) {
        f->logger(f->componentEnvironment, instance, status, category, text);
        return;
    }
    char small[1024];
    char *buf = n + percents < sizeof small ? small : malloc(n + percents + 1);
    if (!buf) {
        f->logger(f->componentEnvironment, instance, status, category,
                  "(a log message with '%%' was dropped: out of memory)");
        return;
    }
    char *o = buf;
    for (size_t i = 0; i < n; i++) {
        *o++ = text[i];
        if (text[i] == '%') *o++ = '%';
    }
    *o = '\0';
    f->logger(f->componentEnvironment, instance, status, category, buf);
    if (buf != small) free(buf);
}

/* pythonfmu never passes format arguments: the "format" is the message itself. */
static void escape_logger(void *env, fmi2String instance, fmi2Status status, fmi2String category,
                          fmi2String message, ...)
{
    const Wrapper *w = env;
    log_plain(&w->host, instance, status, category, message);
}

/* ---------------------------------------------------------------- resource location */

static int hex_value(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* Percent-decode src into dst (size n); 0 if src has a malformed escape or does not fit. */
static int percent_decode(const char *src, char *dst, size_t n)
{
    size_t o = 0;
    for (const char *p = src; *p; p++) {
        int c = (unsigned char)*p;
        if (c == '%') {
            int hi = hex_value(p[1]), lo = hi < 0 ? -1 : hex_value(p[2]);
            if (hi < 0 || lo < 0) return 0;
            c = hi * 16 + lo;
            if (c == 0) return 0;
            p += 2;
        }
        if (o + 1 >= n) return 0;
        dst[o++] = (char)c;
    }
    dst[o] = '\0';
    return 1;
}

static int holds_slave(const char *folder)
{
    char path[4200];
    struct stat st;
    if ((size_t)snprintf(path, sizeof path, "%s/slavemodule.txt", folder) >= sizeof path) return 0;
    return stat(path, &st) == 0 && S_ISREG(st.st_mode);
}

/* The plain path of the resource folder that `location` names, in `out`; else 0 and a reason
 * in `why`. */
static int resource_folder(const char *location, char *out, size_t n, char *why, size_t nwhy)
{
    if (!location || !*location) {
        snprintf(why, nwhy, "fmuResourceLocation is missing");
        return 0;
    }
    const char *path = location;
    if (strncmp(path, "file://", 7) == 0) {
        path += 7;
        if (strncmp(path, "localhost/", 10) == 0) path += 9;
        else if (*path != '/') path = strchr(path, '/'); /* file://host/path: the path */
    } else if (strncmp(path, "file:", 5) == 0) {
        path += 5;
    }
    if (!path || !*path) {
        snprintf(why, nwhy, "fmuResourceLocation '%s' names no folder", location);
        return 0;
    }
    /* percent-encoded (what a URI should be) first, then the text as it is (a host that
     * passed an unencoded path with a literal '%') */
    if (percent_decode(path, out, n) && holds_slave(out)) return 1;
    if (strlen(path) < n && holds_slave(path)) {
        snprintf(out, n, "%s", path);
        return 1;
    }
    snprintf(why, nwhy, "fmuResourceLocation '%s' is not a folder holding the FMU's resources"
             " (no slavemodule.txt in '%s')", location, percent_decode(path, out, n) ? out : path);
    return 0;
}

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String resources, const fmi2CallbackFunctions *f,
                                     fmi2Boolean visible, fmi2Boolean logging)
{
    pthread_once(&once, load);
    if (!p_fmi2Instantiate) {
        log_plain(f, name, fmi2Fatal, "", load_error);
        return NULL;
    }
    if (!name) {
        log_plain(f, "", fmi2Error, "logStatusError", "fmi2Instantiate: instanceName is NULL");
        return NULL;
    }
    char folder[4096], why[4096 + 600];
    if (!resource_folder(resources, folder, sizeof folder, why, sizeof why)) {
        char message[sizeof why + 32];
        snprintf(message, sizeof message, "fmi2Instantiate: %s", why);
        log_plain(f, name, fmi2Error, "logStatusError", message);
        return NULL;
    }
    if (strstr(folder, "%20") || strstr(folder, "file://")) {
        /* pythonfmu would decode or strip these once more */
        char message[sizeof folder + 200];
        snprintf(message, sizeof message, "fmi2Instantiate: pythonfmu cannot load an FMU from "
                 "'%s' (the path contains '%%20' or 'file://'): extract it elsewhere", folder);
        log_plain(f, name, fmi2Error, "logStatusError", message);
        return NULL;
    }
    Wrapper *w = calloc(1, sizeof *w);
    if (!w) return NULL;
    if (f) w->host = *f;
    w->own = w->host;
    w->own.logger = escape_logger;
    w->own.componentEnvironment = w;
    fmi2Component c = p_fmi2Instantiate(name, type, guid, folder, &w->own, visible, logging);
    if (!c) {
        free(w);
        return NULL;
    }
    w->component = c;
    pthread_mutex_lock(&wrappers_lock);
    w->next = wrappers;
    wrappers = w;
    pthread_mutex_unlock(&wrappers_lock);
    return c;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    if (!c) return;
    Wrapper *w = NULL;
    pthread_mutex_lock(&wrappers_lock);
    for (Wrapper **p = &wrappers; *p; p = &(*p)->next) {
        if ((*p)->component == c) {
            w = *p;
            *p = w->next;
            break;
        }
    }
    pthread_mutex_unlock(&wrappers_lock);
    if (p_fmi2FreeInstance) p_fmi2FreeInstance(c);
    free(w); /* after pythonfmu, which may still log while freeing */
}
