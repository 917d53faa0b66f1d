/* The FMI 2.0 types and the export attribute shared by this project's C files (the FMUs'
 * status shim, the FMI call tracer and the benchmark's bare FMU). */
#ifndef SOFTARM_FMI2_TYPES_H
#define SOFTARM_FMI2_TYPES_H

#include <stddef.h>

#ifdef _WIN32
#define EXPORT __declspec(dllexport)
#else
#define EXPORT __attribute__((visibility("default")))
#endif

typedef void *fmi2Component;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef int fmi2Status;
typedef int fmi2Type;
typedef int fmi2StatusKind;
typedef char fmi2Byte;
typedef const char *fmi2String;
enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal };

#endif
