/*
 * Status shim for pythonfmu 0.7 FMUs (linux64 and win64, one source).
 *
 * pythonfmu's native layer can only return fmi2OK, fmi2Discard (do_step() returned False) or
 * fmi2Fatal (a Python exception escaped, after which the instance is destroyed). This library
 * becomes binaries/linux64/<modelIdentifier>.so (compiled with cc) and
 * binaries/win64/<modelIdentifier>.dll (cross-compiled with mingw-w64); it loads the original
 * pythonfmu library (renamed REAL_LIBRARY, same folder) and forwards every FMI call to it.
 * During a call the Python slave may call softarm_report_status(status) (through ctypes); the
 * shim then returns max(status returned by pythonfmu, reported status) instead of fmi2OK /
 * fmi2Discard. The reported status is thread-local: pythonfmu runs the Python code on the
 * caller's thread.
 *
 * Finding Python at run time. The binary holds no path of the machine that built it, and it
 * does not link libpython: pythonfmu's library has undefined references to the Python C API
 * (Linux; no NEEDED entry) or imports python3.dll (Windows), so it is loaded only once a
 * Python of the FMU's version is in the process, lazily, at the first fmi2Instantiate. The
 * FMU's version X.Y is recorded by the build in resources/softarm_host.txt ("python X.Y",
 * plus one "module NAME" line per package the FMU's code imports, e.g. numpy). Tried in
 * this order, the first that is found is used:
 *   (a) the Python already in the process: dlsym(RTLD_DEFAULT, "Py_IsInitialized") (a Python
 *       host, a libpython loaded with RTLD_GLOBAL, or a statically linked python executable),
 *       located with dladdr; on Windows GetModuleHandle("pythonXY.dll"). If it is another
 *       version nothing else is tried: a process cannot hold two interpreters;
 *   (b) by name: dlopen("libpythonX.Y.so.1.0", RTLD_NOW | RTLD_GLOBAL) (the dynamic loader's
 *       search: LD_LIBRARY_PATH, ld.so.cache, /lib, /usr/lib); on Windows
 *       LoadLibrary("pythonXY.dll") (the DLL search order, PATH included);
 *   (c) the environment variable SOFTARM_LIBPYTHON, the path of a libpythonX.Y.so or
 *       pythonXY.dll.
 * A library found by (b) or (c) must report version X.Y (Py_GetVersion) or it is not used.
 * On Windows python3.dll, which pythonfmu's DLL imports, is then loaded from the folder of
 * pythonXY.dll. If the process's Python is not initialized (a C/C++ host), the shim starts it
 * (as Py_InitializeEx(0): no signal handlers; a failure to start is an error, not an abort)
 * on a thread of its own, as pythonfmu would, and on Linux finalizes it on that thread at
 * exit. Then, at every fmi2Instantiate, it imports each "module" of softarm_host.txt and the
 * FMU's script (resources on sys.path): pythonfmu hangs or crashes the host when that import
 * fails.
 * When no Python is found, its version differs, it cannot start, or an import fails,
 * fmi2Instantiate returns NULL after one fmi2Error line to the host's logger naming what was
 * tried and what is missing (see find_python and imports_work); the shim never exits or
 * aborts the host. A host without Python of its own also gets the line on stderr, and every
 * call on a NULL instance returns fmi2Error (fmi2GetReal with NaN values): the ecos CLI shows
 * FMU log lines only at debug level and goes on with a NULL instance, ignoring all statuses,
 * so it would otherwise write a CSV of zeros and exit 0.
 *
 * With compiled kernels, the shim also serves the stepping calls itself, without Python: see
 * "the compiled step path" below (softarm_fast, softarm_fast_attach).
 *
 * More repairs of pythonfmu's layer, for every host:
 *  - Logging. pythonfmu hands every message (the slave's log lines, exception texts) to the
 *    host's fmi2CallbackLogger as the printf *format*, so a '%' in an instance name, a path or
 *    a value crashes or leaks the host's stack. Each instance gets callbacks of its own whose
 *    logger doubles every '%' before calling the host's logger: a formatting host prints the
 *    text unchanged, a host that does not format sees "%%".
 *    pythonfmu also drops every message, errors included, unless the host instantiated with
 *    loggingOn (fmpy's default is off; CoFmuPy cannot turn it on) and, after
 *    fmi2SetDebugLogging with categories, every message of another category. The shim keeps
 *    pythonfmu's logging on and filters itself, as the Reference-FMUs do: every message of
 *    status fmi2Warning or worse reaches the host whatever loggingOn and the categories say;
 *    fmi2OK lines only with logging on and, if categories were given, in one of them.
 *  - The resource location. pythonfmu only decodes "%20" and strips "file://", and crashes
 *    when the folder it gets does not exist (a path with '+' or non-ASCII characters, which
 *    hosts percent-encode). The shim decodes the URI completely (file:///p, file:/p,
 *    file://localhost/p, or a plain path; percent-encoded or not, a '%' not followed by two
 *    hex digits standing for itself; on Windows file:///C:/p, file://server/share/p) and
 *    gives pythonfmu the plain path of a folder that holds slavemodule.txt, or fails
 *    fmi2Instantiate with a logged message.
 *  - The GUID. pythonfmu ignores fmuGUID. The shim compares it with the guid of the FMU's
 *    modelDescription.xml (beside the resource folder, so a copy whose XML was rewritten with
 *    a GUID of its own, softarm export-ssp --embed-parameters, checks its own; a host that
 *    extracted only resources/ and binaries/ is checked against the build's record in
 *    resources/softarm_host.txt) and fails fmi2Instantiate naming both when they differ, as
 *    the Reference-FMUs do ("Wrong GUID").
 *  - FMU states. pythonfmu's fmi2GetFMUstate makes a new state even when the host hands back
 *    one it got before for re-use, and leaks the old one; fmi2FreeFMUstate does not set the
 *    host's pointer to NULL; a NULL state crashes its Python call (fmi2Fatal); and it runs
 *    fmi2DeSerializeFMUstate on the slave's class, which cannot tell which instance it is
 *    for (softarm_calling_instance tells it). See "FMU states" below.
 */
#ifdef _WIN32
#define WIN32_LEAN_AND_MEAN
#include <windows.h>
#else
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <sys/stat.h>
#endif
#include <ctype.h>
#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef REAL_LIBRARY
#ifdef _WIN32
#define REAL_LIBRARY "pythonfmu-export.dll"
#else
#define REAL_LIBRARY "libpythonfmu-export.so"
#endif
#endif
#define HOST_FILE "softarm_host.txt"
#define LIBPYTHON_VARIABLE "SOFTARM_LIBPYTHON"
#define MAX_MODULES 16

#include "fmi2_types.h"

/* The path rules of fmuResourceLocation (resource_folder): Windows' (drive letters, UNC
 * paths) in the win64 binary, Linux's in the linux64 one. tests/test_shim_uri.py compiles
 * this file for Linux with SOFTARM_WINDOWS_PATHS=1 to test the Windows rules here. */
#ifndef SOFTARM_WINDOWS_PATHS
#ifdef _WIN32
#define SOFTARM_WINDOWS_PATHS 1
#else
#define SOFTARM_WINDOWS_PATHS 0
#endif
#endif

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

/* ================================================================ platform layer */

#ifdef _WIN32
typedef HMODULE library;
typedef SRWLOCK lock_type;
#define LOCK_INITIALIZER SRWLOCK_INIT
static void lock(lock_type *l) { AcquireSRWLockExclusive(l); }
static void unlock(lock_type *l) { ReleaseSRWLockExclusive(l); }
static void *symbol(library lib, const char *name) { return (void *)GetProcAddress(lib, name); }

/* The last Windows error as text: "error 126: The specified module could not be found." */
static void last_error(char *out, size_t n)
{
    DWORD code = GetLastError();
    char text[512] = "";
    FormatMessageA(FORMAT_MESSAGE_FROM_SYSTEM | FORMAT_MESSAGE_IGNORE_INSERTS, NULL, code, 0,
                   text, sizeof text, NULL);
    size_t len = strlen(text);
    while (len && (text[len - 1] == '\n' || text[len - 1] == '\r' || text[len - 1] == ' '))
        text[--len] = '\0';
    snprintf(out, n, "error %lu: %s", (unsigned long)code, text);
}

static int to_wide(const char *utf8, wchar_t *out, int n)
{
    return MultiByteToWideChar(CP_UTF8, MB_ERR_INVALID_CHARS, utf8, -1, out, n) > 0;
}

static int to_utf8(const wchar_t *wide, char *out, int n)
{
    return WideCharToMultiByte(CP_UTF8, 0, wide, -1, out, n, NULL, NULL) > 0;
}

/* LoadLibrary of a UTF-8 name (a bare name: the DLL search order) or path (its own folder
 * first, for the libraries it imports); NULL and the reason in `why`. */
static library open_library(const char *name, char *why, size_t n)
{
    wchar_t wide[2048];
    if (!to_wide(name, wide, 2048)) {
        snprintf(why, n, "not a valid UTF-8 name");
        return NULL;
    }
    int is_path = strchr(name, '/') || strchr(name, '\\');
    library lib = is_path ? LoadLibraryExW(wide, NULL, LOAD_WITH_ALTERED_SEARCH_PATH)
                          : LoadLibraryW(wide);
    if (!lib) last_error(why, n);
    return lib;
}

static void close_library(library lib) { FreeLibrary(lib); }

static int library_file(library lib, char *out, size_t n)
{
    wchar_t wide[2048];
    DWORD len = GetModuleFileNameW(lib, wide, 2048);
    return len > 0 && len < 2048 && to_utf8(wide, out, (int)n);
}

/* The file of a Python library (for messages). */
static int python_file(library lib, char *out, size_t n) { return library_file(lib, out, n); }

/* The Python DLL already in the process, of any version 3.x: 1, its handle and file. */
static int python_in_process(library *lib, char *file, size_t n)
{
    for (int minor = 0; minor < 100; minor++) {
        wchar_t name[32];
        swprintf(name, 32, L"python3%d.dll", minor);
        if ((*lib = GetModuleHandleW(name))) return library_file(*lib, file, n) || 1;
    }
    return 0;
}

static int self_file(char *out, size_t n)
{
    HMODULE self;
    if (!GetModuleHandleExW(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS |
                                GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                            (LPCWSTR)(void *)&softarm_report_status, &self))
        return 0;
    return library_file(self, out, n);
}

static int is_regular_file(const char *path)
{
    wchar_t wide[4200];
    if (!to_wide(path, wide, 4200)) return 0;
    DWORD attributes = GetFileAttributesW(wide);
    return attributes != INVALID_FILE_ATTRIBUTES && !(attributes & FILE_ATTRIBUTE_DIRECTORY);
}

static FILE *open_text(const char *path)
{
    wchar_t wide[4200];
    return to_wide(path, wide, 4200) ? _wfopen(wide, L"r") : NULL;
}

#define LIBPYTHON_NAME "python%d%d.dll"
#else
typedef void *library;
typedef pthread_mutex_t lock_type;
#define LOCK_INITIALIZER PTHREAD_MUTEX_INITIALIZER
static void lock(lock_type *l) { pthread_mutex_lock(l); }
static void unlock(lock_type *l) { pthread_mutex_unlock(l); }
static void *symbol(library lib, const char *name) { return dlsym(lib, name); }

static library open_library(const char *name, char *why, size_t n)
{
    library lib = dlopen(name, RTLD_NOW | RTLD_GLOBAL);
    if (!lib) snprintf(why, n, "%s", dlerror());
    return lib;
}

static void close_library(library lib) { dlclose(lib); }

static int file_of_address(void *address, char *out, size_t n)
{
    Dl_info info;
    if (!dladdr(address, &info) || !info.dli_fname) return 0;
    return (size_t)snprintf(out, n, "%s", info.dli_fname) < n;
}

static int self_file(char *out, size_t n)
{
    return file_of_address((void *)&softarm_report_status, out, n);
}

static int python_file(library lib, char *out, size_t n)
{
    return file_of_address(dlsym(lib, "Py_GetVersion"), out, n);
}

/* The Python already in the global namespace (a Python host, a libpython loaded globally, a
 * statically linked python executable): 1, RTLD_DEFAULT and its file. */
static int python_in_process(library *lib, char *file, size_t n)
{
    void *probe = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (!probe) return 0;
    *lib = RTLD_DEFAULT;
    return file_of_address(probe, file, n) || 1;
}

static int is_regular_file(const char *path)
{
    struct stat st;
    return stat(path, &st) == 0 && S_ISREG(st.st_mode);
}

static FILE *open_text(const char *path) { return fopen(path, "r"); }

#define LIBPYTHON_NAME "libpython%d.%d.so.1.0"
#endif

/* ================================================================ the compiled step path */

/* An FMU whose Python slave has compiled kernels attaches a softarm_fast context to its
 * instance (softarm_fast_attach, through ctypes, during an FMI call). While the slave keeps
 * it armed, the shim serves the calls of the stepping loop itself, without Python:
 *   fmi2SetReal  inputs only, all finite: the values go into the workspace ws;
 *   fmi2GetReal  inputs and outputs only: stale outputs are computed first, by outputs(ws);
 *   fmi2DoStep   t at the end of the previous step, 0 < h <= max_h, t + h <= stop_limit:
 *                step(t, h, ws).
 * outputs and step are numba cfuncs over the same kernels the Python slave runs, so a call
 * gives the same floats either way. Anything else, and any call these decline (a status
 * other than 0, or a non-finite value anywhere in ws[0:n_mutable] afterwards, which is then
 * put back as it was), goes to pythonfmu as before: pull() first brings the slave up to date
 * from ws, and push() afterwards writes the slave's state back into ws and sets armed. So
 * every error is reported by the Python slave with its own message and status, and the
 * results do not depend on which path served a call (tests/test_fast_path.py).
 * ws layout (softarm/fastpath.py): ws[0] the time of the next step, ws[1] 1 while the outputs
 * are stale, then the block's fields. */
#define SOFTARM_FAST_VERSION 2

typedef struct {
    int version;  /* SOFTARM_FAST_VERSION */
    int armed;    /* set by push(): the shim may serve calls */
    int c_ahead;  /* set by the shim: ws changed since the last pull() */
    int n_vr;     /* entries of set_slot and get_slot */
    int n_mutable;
    int reserved;
    double *ws;
    double *snapshot;        /* n_mutable doubles */
    const int *set_slot;     /* per value reference: its ws index if fast-settable, else -1 */
    const int *get_slot;     /* per value reference: its ws index if fast-gettable, else -1 */
    int (*step)(double t, double h, double *ws);
    int (*outputs)(double *ws); /* NULL: no outputs to compute */
    void (*pull)(void);
    void (*push)(void);
    double max_h;            /* longer steps take the slave's path (its substep limit) */
    double time_tolerance;   /* relative, as BlockSlave.TIME_TOLERANCE */
    double calls_fast, calls_python; /* diagnostics */
    double stop_limit;       /* steps ending later take the slave's path (it refuses them):
                              * stopTime plus the tolerance, or +inf when none is defined */
} softarm_fast;

/* Per instance: the host's callbacks and the ones pythonfmu gets (logger = escape_logger,
 * componentEnvironment = this record). The record is the fmi2Component the host holds;
 * pythonfmu's own is `component`. Kept in a list to be freed with the instance. */
typedef struct Wrapper {
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions own;
    fmi2Component component;
    softarm_fast *fast;
    char *name;               /* the instance name, for the shim's own log lines */
    fmi2Boolean logging_on;   /* the host's loggingOn / fmi2SetDebugLogging (see wanted) */
    char **categories;        /* fmi2SetDebugLogging's categories (none: all) */
    size_t n_categories;
    fmi2FMUstate *states;     /* the FMU states this instance returned and that are not freed */
    size_t n_states, room_states;
    struct Wrapper *next;
} Wrapper;

static __thread Wrapper *calling = NULL; /* the instance whose call pythonfmu is running */

static void log_plain(const fmi2CallbackFunctions *f, fmi2String instance, fmi2Status status,
                      fmi2String category, fmi2String text);

/* The instance whose call pythonfmu is running on this thread (NULL outside an FMI call), an
 * opaque key for the Python slave: pythonfmu runs fmi2DeSerializeFMUstate on the slave's
 * class, not on the slave, and the class finds the slave by it (softarm/fmi.py). */
EXPORT void *softarm_calling_instance(void) { return calling; }

/* The Python slave of the instance being called attaches its context; 0 when there is none
 * (called outside an FMI call) or the version differs. */
EXPORT int softarm_fast_attach(softarm_fast *f)
{
    if (!calling || (f && f->version != SOFTARM_FAST_VERSION)) return 0;
    calling->fast = f;
    return 1;
}

static void before_python(Wrapper *w)
{
    calling = w;
    softarm_fast *f = w->fast;
    if (f) {
        f->armed = 0;
        f->calls_python += 1;
        if (f->c_ahead) {
            f->c_ahead = 0;
            f->pull();
        }
    }
}

static void after_python(Wrapper *w)
{
    if (w->fast) w->fast->push();
    calling = NULL;
}

static int all_finite(const double *x, int n)
{
    double sum = 0.0;
    for (int i = 0; i < n; i++) sum += x[i] * 0.0; /* nan for inf or nan, else 0 */
    return sum == 0.0;
}

/* 1 when the callback that returned status_of_call succeeded and left ws[0:n_mutable]
 * finite; else 0, with ws[0:n_mutable] put back from the snapshot taken before it. */
static int guarded(softarm_fast *f, int status_of_call)
{
    if (status_of_call == 0 && all_finite(f->ws, f->n_mutable)) return 1;
    memcpy(f->ws, f->snapshot, sizeof(double) * (size_t)f->n_mutable);
    return 0;
}

static int fast_set(softarm_fast *f, const fmi2ValueReference r[], size_t n, const fmi2Real v[])
{
    if (!f->armed || (n && (!r || !v))) return 0;
    for (size_t i = 0; i < n; i++)
        if (r[i] >= (fmi2ValueReference)f->n_vr || f->set_slot[r[i]] < 0 || !isfinite(v[i]))
            return 0;
    for (size_t i = 0; i < n; i++) f->ws[f->set_slot[r[i]]] = v[i];
    f->ws[1] = 1.0;
    f->c_ahead = 1;
    f->calls_fast += 1;
    return 1;
}

static int fast_get(softarm_fast *f, const fmi2ValueReference r[], size_t n, fmi2Real v[])
{
    if (!f->armed || (n && (!r || !v))) return 0;
    for (size_t i = 0; i < n; i++)
        if (r[i] >= (fmi2ValueReference)f->n_vr || f->get_slot[r[i]] < 0) return 0;
    double *ws = f->ws;
    if (ws[1] != 0.0) {
        if (f->outputs) {
            memcpy(f->snapshot, ws, sizeof(double) * (size_t)f->n_mutable);
            if (!guarded(f, f->outputs(ws))) return 0;
        }
        ws[1] = 0.0;
        f->c_ahead = 1;
    }
    for (size_t i = 0; i < n; i++) v[i] = ws[f->get_slot[r[i]]];
    f->calls_fast += 1;
    return 1;
}

static int fast_step(softarm_fast *f, fmi2Real t, fmi2Real h)
{
    double *ws = f->ws;
    if (!f->armed || !(h > 0.0 && h <= f->max_h && isfinite(h)) || !isfinite(t)) return 0;
    if (t != ws[0] && fabs(t - ws[0]) > f->time_tolerance * fmax(1.0, fabs(t))) return 0;
    if (t + h > f->stop_limit) return 0;
    memcpy(f->snapshot, ws, sizeof(double) * (size_t)f->n_mutable);
    if (!guarded(f, f->step(t, h, ws))) return 0;
    ws[0] = t + h;
    ws[1] = 1.0;
    f->c_ahead = 1;
    f->calls_fast += 1;
    return 1;
}

/* ================================================================ forwarding */

/* X(name, parameter list, argument list) for every FMI function returning fmi2Status that
 * the shim forwards to pythonfmu (FORWARD below; fmi2SetDebugLogging is the shim's alone: see
 * wanted). */
#define STATUS_FUNCTIONS(X)                                                                      \
    X(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0,         \
                            fmi2Boolean sd, fmi2Real t1), (c, td, tol, t0, sd, t1))              \
    X(fmi2EnterInitializationMode, (fmi2Component c), (c))                                       \
    X(fmi2ExitInitializationMode, (fmi2Component c), (c))                                        \
    X(fmi2Terminate, (fmi2Component c), (c))                                                     \
    X(fmi2Reset, (fmi2Component c), (c))                                                         \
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
    X(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))                                \
    X(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *n), (c, s, n))      \
    X(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n),         \
      (c, s, b, n))                                                                              \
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

/* pythonfmu's functions that the shim calls from functions of its own ("FMU states" below;
 * fmi2GetReal). */
#define OWN_FUNCTIONS(X)                                                                         \
    X(fmi2GetReal, (fmi2Component c, const fmi2ValueReference r[], size_t n, fmi2Real v[]),    \
      (c, r, n, v))                                                                              \
    X(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))                               \
    X(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))                              \
    X(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t n,                   \
                                fmi2FMUstate *s), (c, b, n, s))

#define DECLARE(name, params, args) static fmi2Status(*p_##name) params;
STATUS_FUNCTIONS(DECLARE)
OWN_FUNCTIONS(DECLARE)
static fmi2Component (*p_fmi2Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                          const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
static void (*p_fmi2FreeInstance)(fmi2Component);

/* Around every call into pythonfmu: the step path hands its state over (before_python,
 * after_python), and the status the slave reported during the call is folded into
 * pythonfmu's (fmi2Error, which pythonfmu cannot return itself; never over fmi2Fatal). */
static void enter_python(Wrapper *w)
{
    before_python(w);
    reported = fmi2OK;
}

static fmi2Status leave_python(Wrapper *w, fmi2Status status)
{
    int slave = reported;
    reported = fmi2OK;
    after_python(w);
    return slave > status && status < fmi2Fatal ? slave : status;
}

/* The host's fmi2Component is the shim's Wrapper; pythonfmu gets its own component. */
#define FORWARD(name, params, args)                                                              \
    EXPORT fmi2Status name params                                                                \
    {                                                                                            \
        Wrapper *w_ = (Wrapper *)c;                                                              \
        if (!p_##name || !w_) return fmi2Error; /* c: NULL after a failed fmi2Instantiate */   \
        c = w_->component;                                                                       \
        BEFORE_##name                                                                            \
        enter_python(w_);                                                                        \
        return leave_python(w_, p_##name args);                                                  \
    }
/* What the shim does before a call goes to pythonfmu: the compiled step path serves it (see
 * softarm_fast), or a NULL FMU state is refused (what a refused fmi2GetFMUstate or
 * fmi2DeSerializeFMUstate leaves; pythonfmu's Python call would fail on it: fmi2Fatal). */
#define BEFORE_fmi2SetReal if (w_->fast && fast_set(w_->fast, r, n, v)) return fmi2OK;
#define BEFORE_fmi2DoStep if (w_->fast && fast_step(w_->fast, t, h)) return fmi2OK;
#define BEFORE_fmi2SetFMUstate if (!s) return no_state(w_, "fmi2SetFMUstate", "nothing changed");
#define BEFORE_fmi2SerializedFMUstateSize                                                        \
    if (!s) return no_state(w_, "fmi2SerializedFMUstateSize", "no size");
#define BEFORE_fmi2SerializeFMUstate                                                             \
    if (!s) return no_state(w_, "fmi2SerializeFMUstate", "nothing written");
#define BEFORE_fmi2SetupExperiment
#define BEFORE_fmi2EnterInitializationMode
#define BEFORE_fmi2ExitInitializationMode
#define BEFORE_fmi2Terminate
/* pythonfmu's fmi2Reset makes a new slave: the old one's context is not to be used again */
#define BEFORE_fmi2Reset w_->fast = NULL;
#define BEFORE_fmi2GetInteger
#define BEFORE_fmi2GetBoolean
#define BEFORE_fmi2GetString
#define BEFORE_fmi2SetInteger
#define BEFORE_fmi2SetBoolean
#define BEFORE_fmi2SetString
#define BEFORE_fmi2GetDirectionalDerivative
#define BEFORE_fmi2SetRealInputDerivatives
#define BEFORE_fmi2GetRealOutputDerivatives
#define BEFORE_fmi2CancelStep
#define BEFORE_fmi2GetStatus
#define BEFORE_fmi2GetRealStatus
#define BEFORE_fmi2GetIntegerStatus
#define BEFORE_fmi2GetBooleanStatus
#define BEFORE_fmi2GetStringStatus

static fmi2Status no_state(const Wrapper *w, const char *call, const char *consequence)
{
    char message[300];
    snprintf(message, sizeof message, "%s: FMUstate is NULL (no state: was fmi2GetFMUstate or "
             "fmi2DeSerializeFMUstate refused?); %s", call, consequence);
    log_plain(&w->host, w->name, fmi2Error, "logStatusError", message);
    return fmi2Error;
}

STATUS_FUNCTIONS(FORWARD)

/* As the others, and NaN for every value asked of no instance: hosts such as the ecos CLI go
 * on after fmi2Instantiate returned NULL, ignore the statuses, and would write zeros. */
EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference r[], size_t n,
                              fmi2Real v[])
{
    Wrapper *w = (Wrapper *)c;
    if (!p_fmi2GetReal || !w) {
        for (size_t i = 0; v && i < n; i++) v[i] = NAN;
        return fmi2Error;
    }
    if (w->fast && fast_get(w->fast, r, n, v)) return fmi2OK;
    enter_python(w);
    return leave_python(w, p_fmi2GetReal(w->component, r, n, v));
}

/* ================================================================ FMU states */

/* pythonfmu's FMU state is a Python object (the slave's FmuState, softarm/fmustate.py):
 * fmi2GetFMUstate and fmi2DeSerializeFMUstate store a new reference to one in *FMUstate
 * whatever it held, fmi2FreeFMUstate releases one. FMI 2.0 lets the host hand back a state it
 * got before ("*FMUstate points to a previously returned FMUstate ... fmi2GetFMUstate
 * typically reuses the memory of this FMUstate ... and returns the same pointer"), which
 * pythonfmu leaked, about 3 kB a call. So each instance keeps the states it returned and has
 * not freed; when the host hands one of them back, the Python slave gets it
 * (softarm_reusable_state) and refills it in place, and the host gets the same pointer back.
 * A pointer that is not a live state of this instance is not touched: a new state is made. A
 * call that fails leaves *FMUstate as the host passed it. */
static __thread fmi2FMUstate reusable = NULL;

/* During fmi2GetFMUstate and fmi2DeSerializeFMUstate, the state the host handed back for
 * re-use (a live state of this instance), else NULL. */
EXPORT void *softarm_reusable_state(void) { return reusable; }

static int holds_state(const Wrapper *w, fmi2FMUstate s)
{
    for (size_t i = 0; s && i < w->n_states; i++)
        if (w->states[i] == s) return 1;
    return 0;
}

/* A state that cannot be remembered (out of memory) is merely never re-used. */
static void remember_state(Wrapper *w, fmi2FMUstate s)
{
    if (holds_state(w, s)) return;
    if (w->n_states == w->room_states) {
        size_t room = w->room_states ? 2 * w->room_states : 8;
        fmi2FMUstate *grown = realloc(w->states, room * sizeof *grown);
        if (!grown) return;
        w->states = grown;
        w->room_states = room;
    }
    w->states[w->n_states++] = s;
}

static void forget_state(Wrapper *w, fmi2FMUstate s)
{
    for (size_t i = 0; i < w->n_states; i++) {
        if (w->states[i] == s) {
            w->states[i] = w->states[--w->n_states];
            return;
        }
    }
}

/* After pythonfmu stored its result in *s: `given` is what the host passed in *s, `handed`
 * the same when it is a live state of this instance (else NULL). */
static fmi2Status settle_state(Wrapper *w, fmi2FMUstate *s, fmi2FMUstate given,
                               fmi2FMUstate handed, fmi2Status status)
{
    fmi2FMUstate result = *s;
    if (result == given) {
        /* the slave refilled the state handed back, to which pythonfmu added a reference; or
         * pythonfmu stored nothing (a Python exception, fmi2Fatal) */
        if (handed && status < fmi2Error) p_fmi2FreeFMUstate(w->component, &result);
        return status;
    }
    if (status >= fmi2Error) { /* refused: what pythonfmu made goes, the host's pointer stays */
        if (result) p_fmi2FreeFMUstate(w->component, &result);
        *s = given;
        return status;
    }
    if (handed) { /* a new state in its place: the host no longer holds the one it handed */
        forget_state(w, handed);
        p_fmi2FreeFMUstate(w->component, &handed);
    }
    if (result) remember_state(w, result);
    return status;
}

static fmi2Status no_place(const Wrapper *w, const char *call)
{
    char message[200];
    snprintf(message, sizeof message, "%s: FMUstate is NULL (no place to store the state)",
             call);
    log_plain(&w->host, w->name, fmi2Error, "logStatusError", message);
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    Wrapper *w = (Wrapper *)c;
    if (!p_fmi2GetFMUstate || !w) return fmi2Error;
    if (!s) return no_place(w, "fmi2GetFMUstate");
    fmi2FMUstate given = *s, handed = holds_state(w, given) ? given : NULL;
    enter_python(w);
    reusable = handed;
    fmi2Status status = p_fmi2GetFMUstate(w->component, s);
    reusable = NULL;
    return settle_state(w, s, given, handed, leave_python(w, status));
}

/* The slave refuses bytes that are not a state of this FMU here, with fmi2Error and a log
 * line (softarm/fmi.py); the host then keeps what it passed in *s. */
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                          fmi2FMUstate *s)
{
    Wrapper *w = (Wrapper *)c;
    if (!p_fmi2DeSerializeFMUstate || !w) return fmi2Error;
    if (!s) return no_place(w, "fmi2DeSerializeFMUstate");
    fmi2FMUstate given = *s, handed = holds_state(w, given) ? given : NULL;
    enter_python(w);
    reusable = handed;
    fmi2Status status = p_fmi2DeSerializeFMUstate(w->component, b, n, s);
    reusable = NULL;
    return settle_state(w, s, given, handed, leave_python(w, status));
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    Wrapper *w = (Wrapper *)c;
    if (!p_fmi2FreeFMUstate || !w) return fmi2Error;
    if (!s || !*s) return fmi2OK; /* FMI 2.0: a NULL pointer is ignored */
    forget_state(w, *s);
    enter_python(w);
    fmi2Status status = leave_python(w, p_fmi2FreeFMUstate(w->component, s));
    if (status < fmi2Error) *s = NULL; /* FMI 2.0: "returns a null pointer in FMUstate" */
    return status;
}

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

/* ================================================================ host requirements */

/* resources/softarm_host.txt, as the build wrote it. */
typedef struct {
    int major, minor;                 /* the FMU's CPython version */
    char modules[MAX_MODULES][64];    /* packages its code imports (numpy, ...) */
    int n_modules;
    char text[64 + MAX_MODULES * 66]; /* "CPython 3.11 with numpy" */
} Requirements;

static int read_requirements(const char *folder, Requirements *r, char *why, size_t n)
{
    char path[4200];
    snprintf(path, sizeof path, "%s/%s", folder, HOST_FILE);
    FILE *file = open_text(path);
    if (!file) {
        snprintf(why, n, "%s is missing: the FMU was not built by softarm-cosim's build", path);
        return 0;
    }
    char line[256];
    memset(r, 0, sizeof *r);
    r->major = -1;
    while (fgets(line, sizeof line, file)) {
        line[strcspn(line, "\r\n")] = '\0';
        char name[64];
        if (sscanf(line, "python %d.%d", &r->major, &r->minor) == 2) continue;
        if (sscanf(line, "module %63s", name) == 1 && r->n_modules < MAX_MODULES)
            snprintf(r->modules[r->n_modules++], sizeof r->modules[0], "%s", name);
    }
    fclose(file);
    if (r->major < 0) {
        snprintf(why, n, "%s names no Python version ('python X.Y')", path);
        return 0;
    }
    int o = snprintf(r->text, sizeof r->text, "CPython %d.%d", r->major, r->minor);
    for (int i = 0; i < r->n_modules; i++)
        o += snprintf(r->text + o, sizeof r->text - o, "%s%s", i ? ", " : " with ", r->modules[i]);
    return 1;
}

/* ================================================================ finding Python */

typedef void PyObject;
static struct {
    const char *(*GetVersion)(void);
    int (*IsInitialized)(void);
    void (*InitializeEx)(int);
    int (*FinalizeEx)(void);
    void *(*SaveThread)(void);
    void (*RestoreThread)(void *);
    int (*GILState_Ensure)(void);
    void (*GILState_Release)(int);
    PyObject *(*ImportModule)(const char *);
    void (*Err_Fetch)(PyObject **, PyObject **, PyObject **);
    void (*Err_NormalizeException)(PyObject **, PyObject **, PyObject **);
    void (*Err_Clear)(void);
    PyObject *(*Object_Str)(PyObject *);
    PyObject *(*Object_GetAttrString)(PyObject *, const char *);
    const char *(*Unicode_AsUTF8)(PyObject *);
    PyObject *(*Unicode_DecodeFSDefault)(const char *);
    PyObject *(*Sys_GetObject)(const char *);
    int (*List_Insert)(PyObject *, ptrdiff_t, PyObject *);
    PyObject *(*List_GetItem)(PyObject *, ptrdiff_t);
    int (*Sequence_DelItem)(PyObject *, ptrdiff_t);
    void (*DecRef)(PyObject *);
} py;

static char python_used[1400] = ""; /* "Python 3.11.7 at /path (already in the process)" */
static library python_library;      /* where its C API functions are looked up */
static int host_has_python = 0;     /* a Python host, whose logger is where errors go */

/* Whether the host process has a Python of its own (before the shim loads any). */
static int process_has_python(void)
{
    library lib;
    char file[8];
    return python_in_process(&lib, file, sizeof file);
}

/* Bind the C API functions the shim calls; 0 and the missing name in `why`. */
static int bind_python(library lib, char *why, size_t n)
{
#define BIND(field, name)                                                                        \
    if (!(*(void **)&py.field = symbol(lib, name))) {                                            \
        snprintf(why, n, "it has no %s", name);                                                  \
        return 0;                                                                                \
    }
    BIND(GetVersion, "Py_GetVersion") BIND(IsInitialized, "Py_IsInitialized")
    BIND(InitializeEx, "Py_InitializeEx") BIND(FinalizeEx, "Py_FinalizeEx")
    BIND(SaveThread, "PyEval_SaveThread") BIND(RestoreThread, "PyEval_RestoreThread")
    BIND(GILState_Ensure, "PyGILState_Ensure") BIND(GILState_Release, "PyGILState_Release")
    BIND(ImportModule, "PyImport_ImportModule") BIND(Err_Fetch, "PyErr_Fetch")
    BIND(Err_NormalizeException, "PyErr_NormalizeException") BIND(Err_Clear, "PyErr_Clear")
    BIND(Object_Str, "PyObject_Str") BIND(Object_GetAttrString, "PyObject_GetAttrString")
    BIND(Unicode_AsUTF8, "PyUnicode_AsUTF8")
    BIND(Unicode_DecodeFSDefault, "PyUnicode_DecodeFSDefault")
    BIND(Sys_GetObject, "PySys_GetObject") BIND(List_Insert, "PyList_Insert")
    BIND(List_GetItem, "PyList_GetItem") BIND(Sequence_DelItem, "PySequence_DelItem")
    BIND(DecRef, "Py_DecRef")
#undef BIND
    return 1;
}

/* 1 if Py_GetVersion() of `lib` is major.minor; else 0 and "is Python 3.12.1, not 3.11". */
static int version_matches(library lib, const Requirements *r, char *why, size_t n)
{
    const char *(*get_version)(void);
    *(void **)&get_version = symbol(lib, "Py_GetVersion");
    if (!get_version) {
        snprintf(why, n, "it has no Py_GetVersion");
        return 0;
    }
    const char *version = get_version();
    char want[16];
    int len = snprintf(want, sizeof want, "%d.%d", r->major, r->minor);
    if (strncmp(version, want, len) == 0 && !isdigit((unsigned char)version[len])) return 1;
    snprintf(why, n, "is Python %.*s, not %s", (int)strcspn(version, " "), version, want);
    return 0;
}

/* Append "; " (after the first) and the formatted text to `tried`. */
#define TRIED(...)                                                                               \
    do {                                                                                         \
        size_t used_ = strlen(tried);                                                            \
        snprintf(tried + used_, sizeof tried - used_, "%s", used_ ? "; " : "");                  \
        used_ = strlen(tried);                                                                   \
        snprintf(tried + used_, sizeof tried - used_, __VA_ARGS__);                              \
    } while (0)

/* Find and bind a Python of the FMU's version in the order (a), (b), (c) of the header
 * comment; 0 and the message in `why`. */
static int find_python(const Requirements *r, char *why, size_t n)
{
    char tried[3000] = "", reason[1200], name[64], file[1024] = "?";
    library lib = NULL;
    const char *how = NULL;
    snprintf(name, sizeof name, LIBPYTHON_NAME, r->major, r->minor);
    if (python_in_process(&lib, file, sizeof file)) {
        if (!version_matches(lib, r, reason, sizeof reason)) {
            TRIED("the host process (its Python, %s, %s: a second Python cannot be loaded into "
                  "it)", file, reason);
            snprintf(why, n, "no usable Python for this FMU, which needs %s. Tried: %s", r->text,
                     tried);
            return 0;
        }
        how = "already in the process";
    } else {
        TRIED("the host process (no Python loaded)");
    }
    if (!how) {
        lib = open_library(name, reason, sizeof reason);
        if (lib && !version_matches(lib, r, reason, sizeof reason)) {
            close_library(lib);
            lib = NULL;
        }
        if (lib) {
            if (!python_file(lib, file, sizeof file)) snprintf(file, sizeof file, "%s", name);
            how = "found by name";
        } else {
            TRIED("%s by name (%s)", name, reason);
        }
    }
    if (!how) {
        const char *override = getenv(LIBPYTHON_VARIABLE);
        if (!override || !*override) {
            TRIED("%s (not set)", LIBPYTHON_VARIABLE);
        } else {
            lib = open_library(override, reason, sizeof reason);
            if (lib && !version_matches(lib, r, reason, sizeof reason)) {
                close_library(lib);
                lib = NULL;
            }
            if (lib) {
                snprintf(file, sizeof file, "%s", override);
                how = "from " LIBPYTHON_VARIABLE;
            } else {
                TRIED("%s=%s (%s)", LIBPYTHON_VARIABLE, override, reason);
            }
        }
    }
    if (!how) {
        snprintf(why, n, "no usable Python for this FMU, which needs %s. Tried: %s. Install "
#ifdef _WIN32
                 "that Python, put the folder of %s on PATH or set %s to its path",
#else
                 "that Python's shared library, put its folder on LD_LIBRARY_PATH or set %s "
                 "to the path of %s",
#endif
                 r->text, tried,
#ifdef _WIN32
                 name, LIBPYTHON_VARIABLE
#else
                 LIBPYTHON_VARIABLE, name
#endif
        );
        return 0;
    }
    python_library = lib;
    if (!bind_python(lib, reason, sizeof reason)) {
        snprintf(why, n, "the Python at %s (%s) cannot serve this FMU: %s", file, how, reason);
        return 0;
    }
#ifdef _WIN32
    /* pythonfmu's DLL imports python3.dll, the stable ABI's forwarder, which lives beside
     * pythonXY.dll: load it from there, so that the import resolves to the loaded module. */
    if (!GetModuleHandleW(L"python3.dll")) {
        char forwarder[1100];
        snprintf(forwarder, sizeof forwarder, "%s", file);
        char *slash = strrchr(forwarder, '\\');
        if (!slash) slash = strrchr(forwarder, '/');
        size_t dir = slash ? (size_t)(slash - forwarder + 1) : 0;
        snprintf(forwarder + dir, sizeof forwarder - dir, "python3.dll");
        if (!open_library(forwarder, reason, sizeof reason)) {
            snprintf(why, n, "the Python at %s (%s) has no python3.dll beside it (%s), which "
                     "pythonfmu's DLL imports", file, how, reason);
            return 0;
        }
    }
#endif
    const char *version = py.GetVersion();
    snprintf(python_used, sizeof python_used, "Python %.*s at %s (%s)",
             (int)strcspn(version, " "), version, file, how);
    return 1;
}

/* ================================================================ starting Python */

/* In a C/C++ host the shim starts the interpreter (before pythonfmu, which then leaves it
 * alone) so that it can check the FMU's imports first. As pythonfmu's own PyState does, it
 * initializes and (Linux, at exit) finalizes it on one thread of its own: Py_FinalizeEx must
 * run on the thread that initialized. On Windows it is not finalized: exit handlers of a DLL
 * run under the loader lock, where joining a thread deadlocks.
 *
 * It initializes as Py_InitializeEx(0) does (the "compat" configuration of Py_Initialize,
 * without signal handlers: the host keeps its SIGINT), but through Py_InitializeFromConfig,
 * which returns a failure (no standard library under PYTHONHOME, say) instead of aborting the
 * process as Py_InitializeEx does. PyConfig stays opaque here: a buffer far larger than the
 * struct, of which only install_signal_handlers is set, the fifth int (after _config_init,
 * isolated, use_environment, dev_mode), as it is in CPython 3.8 to 3.13. PyStatus is
 * declared as in cpython/initconfig.h (unchanged since 3.8). */
typedef struct {
    int type; /* 0 ok, 1 error, 2 exit */
    const char *func;
    const char *err_msg;
    int exitcode;
} PyStatus;
#define PYCONFIG_INSTALL_SIGNAL_HANDLERS 4

static union {
    char bytes[16384];
    void *pointer;
    long double number;
} py_config;
static char python_start_error[600] = ""; /* why the interpreter did not start, once and for all */

static int initialize_python(void)
{
    void (*init_compat_config)(void *);
    PyStatus (*initialize_from_config)(const void *);
    void (*clear_config)(void *);
    *(void **)&init_compat_config = symbol(python_library, "_PyConfig_InitCompatConfig");
    *(void **)&initialize_from_config = symbol(python_library, "Py_InitializeFromConfig");
    *(void **)&clear_config = symbol(python_library, "PyConfig_Clear");
    if (!init_compat_config || !initialize_from_config || !clear_config) {
        py.InitializeEx(0); /* a Python without them: it aborts the process on failure */
        return 1;
    }
    init_compat_config(&py_config);
    ((int *)&py_config)[PYCONFIG_INSTALL_SIGNAL_HANDLERS] = 0;
    PyStatus status = initialize_from_config(&py_config);
    clear_config(&py_config);
    if (status.type == 0) return 1;
    if (status.type == 2)
        snprintf(python_start_error, sizeof python_start_error, "it asked to exit with %d",
                 status.exitcode);
    else
        snprintf(python_start_error, sizeof python_start_error, "%s%s%s",
                 status.func ? status.func : "", status.func ? ": " : "",
                 status.err_msg ? status.err_msg : "failed");
    return 0;
}

static int python_started = 0;
#ifdef _WIN32
static DWORD WINAPI own_python(LPVOID started)
{
    if (initialize_python()) py.SaveThread();
    SetEvent((HANDLE)started);
    return 0;
}

static void start_python(void)
{
    HANDLE started = CreateEventW(NULL, TRUE, FALSE, NULL);
    HANDLE thread = started ? CreateThread(NULL, 0, own_python, started, 0, NULL) : NULL;
    if (thread) {
        WaitForSingleObject(started, INFINITE);
        CloseHandle(thread);
        python_started = !*python_start_error;
    } else {
        last_error(python_start_error, sizeof python_start_error);
    }
    if (started) CloseHandle(started);
}

#else
static pthread_t python_thread;
static pthread_mutex_t python_lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t python_signal = PTHREAD_COND_INITIALIZER;
static int python_phase = 0; /* 0 not started, 1 running, 2 stop requested, 3 failed */

static void *own_python(void *unused)
{
    (void)unused;
    int ok = initialize_python();
    void *state = ok ? py.SaveThread() : NULL;
    pthread_mutex_lock(&python_lock);
    python_phase = ok ? 1 : 3;
    pthread_cond_broadcast(&python_signal);
    while (ok && python_phase != 2) pthread_cond_wait(&python_signal, &python_lock);
    pthread_mutex_unlock(&python_lock);
    if (ok) {
        py.RestoreThread(state);
        py.FinalizeEx();
    }
    return NULL;
}

static void start_python(void)
{
    int error = pthread_create(&python_thread, NULL, own_python, NULL);
    if (error) {
        snprintf(python_start_error, sizeof python_start_error, "%s", strerror(error));
        return;
    }
    pthread_mutex_lock(&python_lock);
    while (python_phase == 0) pthread_cond_wait(&python_signal, &python_lock);
    pthread_mutex_unlock(&python_lock);
    if (python_phase == 1) {
        python_started = 1;
    } else {
        pthread_join(python_thread, NULL);
    }
}

static void stop_python(void)
{
    if (!python_started) return;
    pthread_mutex_lock(&python_lock);
    python_phase = 2;
    pthread_cond_broadcast(&python_signal);
    pthread_mutex_unlock(&python_lock);
    pthread_join(python_thread, NULL);
    python_started = 0;
}
#endif

/* ================================================================ exit (Linux) */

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
 * once, normally, and pyState is left empty, so its destructor and the later ELF destructor
 * find nothing to release. The same handler then finalizes the interpreter if the shim
 * started it (on its own thread, as pythonfmu did). The shim pins itself (RTLD_NODELETE)
 * because the handler is its code and must run at exit(), not when a host such as fmpy
 * dlcloses the FMU after fmi2FreeInstance (pythonfmu's library stays loaded anyway: the shim
 * never closes it).
 */
#ifndef _WIN32
static void (*p_finalizePythonInterpreter)(void);

static void at_exit(void)
{
    if (p_finalizePythonInterpreter) p_finalizePythonInterpreter();
    stop_python();
}
#endif

static void release_python_state_before_exit_destructors(library real_library, const char *self)
{
#ifdef _WIN32
    (void)real_library, (void)self; /* pythonfmu's DllMain releases it; no ELF destructors */
#else
    *(void **)(&p_finalizePythonInterpreter) = dlsym(real_library, "finalizePythonInterpreter");
    if (!dlopen(self, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE)) return;
    atexit(at_exit);
#endif
}

/* ================================================================ loading pythonfmu */

static lock_type load_lock = LOCK_INITIALIZER;
static int loaded = 0;
static Requirements requirements;

/* Find Python, then load pythonfmu's library beside this one (once); 0 and why not. */
static int load(const char *folder, char *why, size_t n)
{
    if (loaded) return 1;
    if (!read_requirements(folder, &requirements, why, n)) return 0;
    if (!find_python(&requirements, why, n)) return 0;
    char path[2048], reason[1200];
    if (!self_file(path, sizeof path)) {
        snprintf(why, n, "the status shim cannot locate its own file");
        return 0;
    }
    char *slash = strrchr(path, '/');
#ifdef _WIN32
    if (!slash || (strrchr(path, '\\') && strrchr(path, '\\') > slash)) slash = strrchr(path, '\\');
#endif
    size_t dir = slash ? (size_t)(slash - path + 1) : 0;
    snprintf(path + dir, sizeof path - dir, "%s", REAL_LIBRARY);
#ifdef _WIN32
    library lib = open_library(path, reason, sizeof reason);
#else
    library lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) snprintf(reason, sizeof reason, "%s", dlerror());
#endif
    if (!lib) {
        snprintf(why, n, "cannot load pythonfmu's library %s with %s: %s", path, python_used,
                 reason);
        return 0;
    }
#define LOAD(name, params, args) *(void **)(&p_##name) = symbol(lib, #name);
    STATUS_FUNCTIONS(LOAD)
    OWN_FUNCTIONS(LOAD)
    LOAD(fmi2Instantiate, , )
    LOAD(fmi2FreeInstance, , )
    if (!*python_start_error && !py.IsInitialized()) start_python();
    if (*python_start_error) {
        snprintf(why, n, "%s could not start: %s", python_used, python_start_error);
        return 0;
    }
    char self[2048];
    if (self_file(self, sizeof self)) release_python_state_before_exit_destructors(lib, self);
    loaded = 1;
    return 1;
}

/* "ModuleNotFoundError: No module named 'numpy'" for the pending exception (cleared). */
static void describe_exception(char *out, size_t n)
{
    PyObject *type = NULL, *value = NULL, *trace = NULL;
    py.Err_Fetch(&type, &value, &trace);
    py.Err_NormalizeException(&type, &value, &trace);
    PyObject *name = type ? py.Object_GetAttrString(type, "__name__") : NULL;
    PyObject *text = value ? py.Object_Str(value) : NULL;
    const char *name_utf8 = name ? py.Unicode_AsUTF8(name) : NULL;
    const char *text_utf8 = text ? py.Unicode_AsUTF8(text) : NULL;
    snprintf(out, n, "%s: %s", name_utf8 ? name_utf8 : "exception", text_utf8 ? text_utf8 : "");
    PyObject *objects[] = {name, text, type, value, trace};
    for (size_t i = 0; i < sizeof objects / sizeof *objects; i++)
        if (objects[i]) py.DecRef(objects[i]);
    py.Err_Clear();
}

/* Import every required module, then the FMU's script with the resources on sys.path (as
 * pythonfmu will); 0 and the message in `why`. */
static int imports_work(const char *folder, char *why, size_t n)
{
    char script[256] = "", path[4200], failure[1500] = "";
    snprintf(path, sizeof path, "%s/slavemodule.txt", folder);
    FILE *file = open_text(path);
    if (file) {
        if (!fgets(script, sizeof script, file)) script[0] = '\0';
        fclose(file);
        script[strcspn(script, "\r\n")] = '\0';
    }
    const char *missing = NULL;
    int state = py.GILState_Ensure();
    for (int i = 0; i < requirements.n_modules && !missing; i++) {
        PyObject *module = py.ImportModule(requirements.modules[i]);
        if (module) {
            py.DecRef(module);
        } else {
            describe_exception(failure, sizeof failure);
            missing = requirements.modules[i];
        }
    }
    if (!missing && *script) {
        PyObject *sys_path = py.Sys_GetObject("path"); /* borrowed */
        PyObject *entry = py.Unicode_DecodeFSDefault(folder);
        if (sys_path && entry && py.List_Insert(sys_path, 0, entry) == 0) {
            PyObject *module = py.ImportModule(script);
            if (module) {
                py.DecRef(module);
            } else {
                describe_exception(failure, sizeof failure);
                missing = script;
            }
            if (py.List_GetItem(sys_path, 0) == entry) py.Sequence_DelItem(sys_path, 0);
        } else {
            py.Err_Clear();
        }
        if (entry) py.DecRef(entry);
    }
    py.GILState_Release(state);
    if (!missing) return 1;
    snprintf(why, n, "the FMU's Python cannot import %s (%s): this FMU needs %s; it got %s: "
             "%s", missing, failure, requirements.text, python_used, host_has_python
             ? "install what is missing in the host's Python"
             : "put the site-packages folder that holds it on PYTHONPATH");
    return 0;
}

/* ================================================================ logging without formats */

static Wrapper *wrappers = NULL;
static lock_type wrappers_lock = LOCK_INITIALIZER;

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

/* Whether a message of the slave (or of pythonfmu, whose own logging the shim keeps on) goes
 * to the host: every warning and error, whatever the host asked (as the Reference-FMUs do);
 * an fmi2OK line with logging on, and in one of fmi2SetDebugLogging's categories if it named
 * any (pythonfmu files fmi2OK lines under "logAll"). */
static int wanted(const Wrapper *w, fmi2Status status, fmi2String category)
{
    if (status >= fmi2Warning) return 1;
    if (!w->logging_on) return 0;
    if (!w->n_categories) return 1;
    for (size_t i = 0; category && i < w->n_categories; i++)
        if (strcmp(w->categories[i], category) == 0) return 1;
    return 0;
}

/* pythonfmu never passes format arguments: the "format" is the message itself. */
static void escape_logger(void *env, fmi2String instance, fmi2Status status, fmi2String category,
                          fmi2String message, ...)
{
    const Wrapper *w = env;
    if (wanted(w, status, category)) log_plain(&w->host, instance, status, category, message);
}

static char *duplicate(const char *text)
{
    size_t n = strlen(text) + 1;
    char *copy = malloc(n);
    return copy ? memcpy(copy, text, n) : NULL;
}

static void free_categories(char **categories, size_t n)
{
    for (size_t i = 0; categories && i < n; i++) free(categories[i]);
    free(categories);
}

/* The shim's alone (see wanted): pythonfmu keeps logging everything to escape_logger. */
EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                                      const fmi2String k[])
{
    Wrapper *w = (Wrapper *)c;
    if (!w) return fmi2Error;
    char **copy = n ? calloc(n, sizeof *copy) : NULL;
    const char *problem = n && !copy ? "out of memory" : NULL;
    for (size_t i = 0; !problem && i < n; i++) {
        if (!k || !k[i]) problem = "a category is NULL";
        else if (!(copy[i] = duplicate(k[i]))) problem = "out of memory";
    }
    if (problem) {
        free_categories(copy, n);
        char message[200];
        snprintf(message, sizeof message, "fmi2SetDebugLogging: %s; nothing changed", problem);
        log_plain(&w->host, w->name, fmi2Error, "logStatusError", message);
        return fmi2Error;
    }
    free_categories(w->categories, w->n_categories);
    w->categories = copy;
    w->n_categories = n;
    w->logging_on = on;
    return fmi2OK;
}

/* ================================================================ resource location */

static int hex_value(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* The plain path that `src` (a resource location without its scheme) names, in dst (size n):
 * with `decode`, "%XY" with two hex digits is the byte XY and a '%' not followed by two hex
 * digits stands for itself (a host that passed a path unencoded, "100%"); then, with the
 * Windows rules, "/C:/p" (from file:///C:/p) is "C:/p". 0 if it does not fit or decodes to a
 * NUL byte. */
static int plain_path(const char *src, int decode, char *dst, size_t n)
{
    size_t o = 0;
    for (const char *p = src; *p; p++) {
        int c = (unsigned char)*p;
        int hi = c == '%' && decode ? hex_value(p[1]) : -1, lo = hi < 0 ? -1 : hex_value(p[2]);
        if (hi >= 0 && lo >= 0) {
            c = hi * 16 + lo;
            if (c == 0) return 0;
            p += 2;
        }
        if (o + 1 >= n) return 0;
        dst[o++] = (char)c;
    }
    dst[o] = '\0';
#if SOFTARM_WINDOWS_PATHS
    if (dst[0] == '/' && isalpha((unsigned char)dst[1]) && dst[2] == ':')
        memmove(dst, dst + 1, o);
#endif
    return 1;
}

static int holds_slave(const char *folder)
{
    char path[4200];
    if ((size_t)snprintf(path, sizeof path, "%s/slavemodule.txt", folder) >= sizeof path) return 0;
    return is_regular_file(path);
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
#if SOFTARM_WINDOWS_PATHS
        else if (*path != '/') path -= 2; /* file://server/share/p: the UNC path //server/... */
#else
        else if (*path != '/') path = strchr(path, '/'); /* file://host/path: the path */
#endif
    } else if (strncmp(path, "file:", 5) == 0) {
        path += 5;
    }
    if (!path || !*path) {
        snprintf(why, nwhy, "fmuResourceLocation '%s' names no folder", location);
        return 0;
    }
    /* decoded (what a URI should be) first, then the text as it is (a host that passed an
     * unencoded path holding what reads as an escape, a folder named "%41") */
    if (plain_path(path, 1, out, n) && holds_slave(out)) return 1;
    if (plain_path(path, 0, out, n) && holds_slave(out)) return 1;
    snprintf(why, nwhy, "fmuResourceLocation '%s' is not a folder holding the FMU's resources"
             " (no slavemodule.txt in '%s')", location, plain_path(path, 1, out, n) ? out : path);
    return 0;
}

/* 0 and why when pythonfmu cannot use `folder` (it would decode or strip parts once more;
 * on Windows it opens files through the ANSI code page and puts the path on sys.path as
 * UTF-8, which only agree on ASCII). */
static int pythonfmu_accepts(const char *folder, char *why, size_t n)
{
    if (strstr(folder, "%20") || strstr(folder, "file://")) {
        snprintf(why, n, "pythonfmu cannot load an FMU from '%s' (the path contains '%%20' or "
                 "'file://'): extract it elsewhere", folder);
        return 0;
    }
#ifdef _WIN32
    for (const char *p = folder; *p; p++) {
        if ((unsigned char)*p >= 0x80) {
            snprintf(why, n, "pythonfmu's Windows library cannot load an FMU from '%s' (a path "
                     "with non-ASCII characters): extract it under an ASCII path", folder);
            return 0;
        }
    }
#endif
    return 1;
}

/* ================================================================ the GUID */

/* The XML text value[0:n] with the five predefined entities decoded, into out (size size). */
static void xml_text(const char *value, size_t n, char *out, size_t size)
{
    static const char *const entities[][2] = {{"&amp;", "&"}, {"&lt;", "<"}, {"&gt;", ">"},
                                              {"&quot;", "\""}, {"&apos;", "'"}};
    size_t o = 0;
    for (size_t i = 0; i < n && o + 1 < size; i++) {
        char c = value[i];
        for (size_t e = 0; c == '&' && e < sizeof entities / sizeof *entities; e++) {
            size_t len = strlen(entities[e][0]);
            if (i + len <= n && strncmp(value + i, entities[e][0], len) == 0) {
                c = entities[e][1][0];
                i += len - 1;
                break;
            }
        }
        out[o++] = c;
    }
    out[o] = '\0';
}

/* The guid attribute of the fmiModelDescription element of the modelDescription.xml at
 * `path` (the root element opens the file: its first 64 kB are read), in `guid`: 1; 0 when
 * it has none (why in `why`); -1 when the file cannot be read. */
static int guid_of_description(const char *path, char *guid, size_t n, char *why, size_t nwhy)
{
    FILE *file = open_text(path);
    if (!file) return -1;
    static const size_t size = 65536;
    char *text = malloc(size + 1);
    size_t got = text ? fread(text, 1, size, file) : 0;
    fclose(file);
    if (!text) {
        snprintf(why, nwhy, "cannot check fmuGUID: out of memory");
        return 0;
    }
    text[got] = '\0';
    const char *p = strstr(text, "<fmiModelDescription");
    int found = 0;
    for (p = p ? p + strlen("<fmiModelDescription") : ""; *p && !found;) {
        /* the attributes: name = "value" or name = 'value', up to the end of the tag */
        while (isspace((unsigned char)*p)) p++;
        const char *name = p;
        while (*p && !isspace((unsigned char)*p) && !strchr("=>/", *p)) p++;
        size_t name_length = (size_t)(p - name);
        while (isspace((unsigned char)*p)) p++;
        if (!name_length || *p != '=') break;
        for (p++; isspace((unsigned char)*p); p++) {}
        char quote = *p;
        const char *end = quote == '"' || quote == '\'' ? strchr(p + 1, quote) : NULL;
        if (!end) break;
        if (name_length == 4 && strncmp(name, "guid", 4) == 0) {
            xml_text(p + 1, (size_t)(end - p - 1), guid, n);
            found = 1;
        }
        p = end + 1;
    }
    free(text);
    if (!found) snprintf(why, nwhy, "cannot check fmuGUID: %s has no fmiModelDescription "
                         "element with a guid", path);
    return found;
}

/* The GUID the build recorded in the resource folder's softarm_host.txt ("guid ..."; a copy
 * with other start values records its own, cosim/runtime/startvalues.py), in `guid`; else 0. */
static int guid_of_build(const char *folder, char *guid, size_t n)
{
    char path[4200], line[600];
    snprintf(path, sizeof path, "%s/%s", folder, HOST_FILE);
    FILE *file = open_text(path);
    int found = 0;
    while (file && !found && fgets(line, sizeof line, file)) {
        line[strcspn(line, "\r\n")] = '\0';
        if (strncmp(line, "guid ", 5) == 0) found = snprintf(guid, n, "%s", line + 5) < (int)n;
    }
    if (file) fclose(file);
    return found;
}

/* This FMU's GUID, in `guid`, and where it comes from, in `source`: the modelDescription.xml
 * beside the resource folder, or, when the host did not extract it (fmpy's simulate_fmu
 * extracts resources/ and binaries/ only), the build's record. Else 0 and why. */
static int own_guid(const char *folder, char *guid, size_t n, const char **source, char *why,
                    size_t nwhy)
{
    char path[4200];
    snprintf(path, sizeof path, "%s/../modelDescription.xml", folder);
    int found = guid_of_description(path, guid, n, why, nwhy);
    *source = "modelDescription.xml";
    if (found >= 0) return found;
    *source = "the build's record in resources/" HOST_FILE;
    if (guid_of_build(folder, guid, n)) return 1;
    snprintf(why, nwhy, "cannot check fmuGUID: the resource folder %s has neither "
             "../modelDescription.xml nor a guid in " HOST_FILE, folder);
    return 0;
}

/* 1 when the host's fmuGUID is this FMU's; else 0 and why (the Reference-FMUs' "Wrong
 * GUID", naming both). */
static int guid_matches(const char *given, const char *folder, char *why, size_t n)
{
    char own[512];
    const char *source;
    if (!own_guid(folder, own, sizeof own, &source, why, n)) return 0;
    if (given && strcmp(given, own) == 0) return 1;
    if (given)
        snprintf(why, n, "wrong GUID: the host passed fmuGUID '%s', this FMU's GUID is '%s' "
                 "(%s); nothing instantiated", given, own, source);
    else
        snprintf(why, n, "wrong GUID: the host passed no fmuGUID (NULL), this FMU's GUID is "
                 "'%s' (%s); nothing instantiated", own, source);
    return 0;
}

/* ================================================================ instances */

/* The host's logger gets the error; so does stderr when the host has no logger or no Python
 * of its own: C/C++ hosts such as the ecos CLI show FMU log lines at debug level only and go
 * on with a NULL instance, so without it the run would look fine. */
static void log_error(const fmi2CallbackFunctions *f, fmi2String name, const char *what)
{
    char message[6000];
    snprintf(message, sizeof message, "fmi2Instantiate: %s", what);
    log_plain(f, name, fmi2Error, "logStatusError", message);
    if (!f || !f->logger || !host_has_python) {
        fprintf(stderr, "FMU instance '%s': %s\n", name, message);
        fflush(stderr);
    }
}

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String resources, const fmi2CallbackFunctions *f,
                                     fmi2Boolean visible, fmi2Boolean logging)
{
    if (!name) {
        log_plain(f, "", fmi2Error, "logStatusError", "fmi2Instantiate: instanceName is NULL");
        return NULL;
    }
    lock(&load_lock);
    if (!loaded) host_has_python = process_has_python();
    unlock(&load_lock);
    char folder[4096], why[4096 + 1600];
    if (!resource_folder(resources, folder, sizeof folder, why, sizeof why) ||
        !pythonfmu_accepts(folder, why, sizeof why) ||
        !guid_matches(guid, folder, why, sizeof why)) {
        log_error(f, name, why);
        return NULL;
    }
    lock(&load_lock);
    int ready = load(folder, why, sizeof why);
    unlock(&load_lock);
    if (!ready || !imports_work(folder, why, sizeof why)) {
        log_error(f, name, why);
        return NULL;
    }
    Wrapper *w = calloc(1, sizeof *w);
    if (!w || !(w->name = duplicate(name))) {
        free(w);
        log_error(f, name, "out of memory");
        return NULL;
    }
    if (f) w->host = *f;
    w->own = w->host;
    w->own.logger = escape_logger;
    w->own.componentEnvironment = w;
    w->logging_on = logging;
    /* pythonfmu's logging on for good: the shim filters (wanted). `calling` during the call:
     * the slave's constructor learns its key (softarm_calling_instance). */
    calling = w;
    fmi2Component c = p_fmi2Instantiate(name, type, guid, folder, &w->own, visible, 1);
    calling = NULL;
    if (!c) {
        free(w->name);
        free(w);
        return NULL;
    }
    w->component = c;
    lock(&wrappers_lock);
    w->next = wrappers;
    wrappers = w;
    unlock(&wrappers_lock);
    return (fmi2Component)w;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Wrapper *w = (Wrapper *)c;
    if (!w) return;
    lock(&wrappers_lock);
    for (Wrapper **p = &wrappers; *p; p = &(*p)->next) {
        if (*p == w) {
            *p = w->next;
            break;
        }
    }
    unlock(&wrappers_lock);
    w->fast = NULL; /* the slave that owns it is freed now: no more pull() or push() */
    if (p_fmi2FreeInstance) p_fmi2FreeInstance(w->component);
    /* after pythonfmu, which may still log while freeing; the FMU states are the host's */
    free_categories(w->categories, w->n_categories);
    free(w->states);
    free(w->name);
    free(w);
}
