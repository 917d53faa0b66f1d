/*
 * A do-nothing FMI 2.0 co-simulation FMU in C with the plant's interface: 3 Real inputs
 * (value references 0-2), 12 Real outputs (3-14). The benchmark (cosim/bench_cosim.py) times
 * the master's per-step calls on it through fmpy: what the FMI interface costs when no Python
 * bridge (pythonfmu) sits behind it.
 */
#include <stdlib.h>

#include "fmi2_types.h"

#define N_VARIABLES 15

typedef struct {
    fmi2Real values[N_VARIABLES];
} Instance;

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String resources, const void *callbacks,
                                     fmi2Boolean visible, fmi2Boolean logging)
{
    (void)name; (void)type; (void)guid; (void)resources; (void)callbacks; (void)visible;
    (void)logging;
    return calloc(1, sizeof(Instance));
}

EXPORT void fmi2FreeInstance(fmi2Component c) { free(c); }

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                              fmi2Real value[])
{
    Instance *inst = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_VARIABLES) return fmi2Error;
        value[i] = inst->values[vr[i]];
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                              const fmi2Real value[])
{
    Instance *inst = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= N_VARIABLES) return fmi2Error;
        inst->values[vr[i]] = value[i];
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nosp)
{
    (void)c; (void)t; (void)h; (void)nosp;
    return fmi2OK;
}

/* The rest of the API: accepted and ignored, or refused where it would need real work. */
#define OK_STUB(name, ...) \
    EXPORT fmi2Status name(__VA_ARGS__) { return fmi2OK; }
#define ERROR_STUB(name, ...) \
    EXPORT fmi2Status name(__VA_ARGS__) { return fmi2Error; }

OK_STUB(fmi2SetDebugLogging, fmi2Component c, fmi2Boolean on, size_t n, const fmi2String k[])
OK_STUB(fmi2SetupExperiment, fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0,
        fmi2Boolean sd, fmi2Real t1)
OK_STUB(fmi2EnterInitializationMode, fmi2Component c)
OK_STUB(fmi2ExitInitializationMode, fmi2Component c)
OK_STUB(fmi2Terminate, fmi2Component c)
OK_STUB(fmi2Reset, fmi2Component c)
ERROR_STUB(fmi2GetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t n,
           fmi2Integer v[])
ERROR_STUB(fmi2GetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n,
           fmi2Boolean v[])
ERROR_STUB(fmi2GetString, fmi2Component c, const fmi2ValueReference vr[], size_t n,
           fmi2String v[])
ERROR_STUB(fmi2SetInteger, fmi2Component c, const fmi2ValueReference vr[], size_t n,
           const fmi2Integer v[])
ERROR_STUB(fmi2SetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n,
           const fmi2Boolean v[])
ERROR_STUB(fmi2SetString, fmi2Component c, const fmi2ValueReference vr[], size_t n,
           const fmi2String v[])
ERROR_STUB(fmi2GetFMUstate, fmi2Component c, fmi2FMUstate *s)
ERROR_STUB(fmi2SetFMUstate, fmi2Component c, fmi2FMUstate s)
ERROR_STUB(fmi2FreeFMUstate, fmi2Component c, fmi2FMUstate *s)
ERROR_STUB(fmi2SerializedFMUstateSize, fmi2Component c, fmi2FMUstate s, size_t *n)
ERROR_STUB(fmi2SerializeFMUstate, fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
ERROR_STUB(fmi2DeSerializeFMUstate, fmi2Component c, const fmi2Byte b[], size_t n,
           fmi2FMUstate *s)
ERROR_STUB(fmi2GetDirectionalDerivative, fmi2Component c, const fmi2ValueReference u[],
           size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
           fmi2Real dz[])
ERROR_STUB(fmi2SetRealInputDerivatives, fmi2Component c, const fmi2ValueReference vr[],
           size_t n, const fmi2Integer order[], const fmi2Real v[])
ERROR_STUB(fmi2GetRealOutputDerivatives, fmi2Component c, const fmi2ValueReference vr[],
           size_t n, const fmi2Integer order[], fmi2Real v[])
ERROR_STUB(fmi2CancelStep, fmi2Component c)
ERROR_STUB(fmi2GetStatus, fmi2Component c, fmi2StatusKind kind, fmi2Status *v)
ERROR_STUB(fmi2GetRealStatus, fmi2Component c, fmi2StatusKind kind, fmi2Real *v)
ERROR_STUB(fmi2GetIntegerStatus, fmi2Component c, fmi2StatusKind kind, fmi2Integer *v)
ERROR_STUB(fmi2GetBooleanStatus, fmi2Component c, fmi2StatusKind kind, fmi2Boolean *v)
ERROR_STUB(fmi2GetStringStatus, fmi2Component c, fmi2StatusKind kind, fmi2String *v)
