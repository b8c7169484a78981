/*
 * binaries/linux64/DielectricTube.so: a thin loader in front of pythonfmu's export library, built with gcc when
 * the FMU is built (detube.fmu.build). It solves the three problems that keep a plain pythonfmu FMU out of C hosts
 * on Linux (FMUComplianceChecker, fmusim, C-based simulators):
 *
 *  1. undefined Python symbols: the export library links no libpython. In a host without Python in the process,
 *     this loader opens libpython first, so that the export library's Python symbols resolve;
 *  2. RTLD_GLOBAL: libpython is opened with RTLD_GLOBAL, so that extension modules (math, numpy, scipy) imported
 *     later by the embedded interpreter find the interpreter's symbols;
 *  3. the abort at exit: pythonfmu's library assigns to an already destroyed global std::shared_ptr from its
 *     unload destructor, corrupting the heap after numpy's finalisation. This loader registers an atexit handler
 *     that calls the library's finalizePythonInterpreter after the library's static initialisers have run, so it
 *     runs before the C++ static destructors (exit handlers run last-registered first) and leaves the pointer null.
 *
 * In a host that already runs Python (FMPy), libpython is not loaded again: the host's interpreter is used; the
 * exit handler is registered all the same (see below). Every fmi2 function is forwarded unchanged. The libpython to open is DETUBE_LIBPYTHON from
 * the environment if set, else the one of the Python that built the FMU (compiled in), else libpython3.X.so.1.0
 * from the loader's search path.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef DETUBE_LIBPYTHON
#define DETUBE_LIBPYTHON "libpython3.so"
#endif
#ifndef DETUBE_LIBPYTHON_SONAME
#define DETUBE_LIBPYTHON_SONAME "libpython3.so"
#endif

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef int fmi2Status; /* fmi2OK = 0, fmi2Warning, fmi2Discard, fmi2Error = 3, fmi2Fatal, fmi2Pending */
typedef int fmi2Type;
typedef int fmi2StatusKind;
typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define fmi2Error 3

static void *export_lib = NULL;
static char load_error[1024] = "";
static int owns_python = 0;
static void (*finalize_python)(void) = NULL;

/* every fmi2 function that returns a status, forwarded unchanged */
#define FMI_STATUS_FUNCTIONS(X) \
    X(fmi2Status, fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]), (c, on, n, cat)) \
    X(fmi2Status, fmi2SetupExperiment, (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1), (c, td, tol, t0, sd, t1)) \
    X(fmi2Status, fmi2EnterInitializationMode, (fmi2Component c), (c)) \
    X(fmi2Status, fmi2ExitInitializationMode, (fmi2Component c), (c)) \
    X(fmi2Status, fmi2Terminate, (fmi2Component c), (c)) \
    X(fmi2Status, fmi2Reset, (fmi2Component c), (c)) \
    X(fmi2Status, fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (c, vr, n, v)) \
    X(fmi2Status, fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (c, vr, n, v)) \
    X(fmi2Status, fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (c, vr, n, v)) \
    X(fmi2Status, fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (c, vr, n, v)) \
    X(fmi2Status, fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]), (c, vr, n, v)) \
    X(fmi2Status, fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]), (c, vr, n, v)) \
    X(fmi2Status, fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]), (c, vr, n, v)) \
    X(fmi2Status, fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]), (c, vr, n, v)) \
    X(fmi2Status, fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s)) \
    X(fmi2Status, fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s)) \
    X(fmi2Status, fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s)) \
    X(fmi2Status, fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *n), (c, s, n)) \
    X(fmi2Status, fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n), (c, s, b, n)) \
    X(fmi2Status, fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s), (c, b, n, s)) \
    X(fmi2Status, fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]), (c, u, nu, k, nk, dk, du)) \
    X(fmi2Status, fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]), (c, vr, n, o, v)) \
    X(fmi2Status, fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]), (c, vr, n, o, v)) \
    X(fmi2Status, fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nosp), (c, t, h, nosp)) \
    X(fmi2Status, fmi2CancelStep, (fmi2Component c), (c)) \
    X(fmi2Status, fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (c, k, v)) \
    X(fmi2Status, fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (c, k, v)) \
    X(fmi2Status, fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (c, k, v)) \
    X(fmi2Status, fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (c, k, v)) \
    X(fmi2Status, fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (c, k, v))

#define DECLARE_POINTER(ret, name, params, args) static ret(*p_##name) params = NULL;
FMI_STATUS_FUNCTIONS(DECLARE_POINTER)
static void (*p_fmi2FreeInstance)(fmi2Component) = NULL;
static fmi2Component (*p_fmi2Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                          fmi2Boolean, fmi2Boolean) = NULL;

static void finalize_at_exit(void)
{
    if (finalize_python) finalize_python();
}

static void detube_load(void)
{
    Dl_info info;
    char dir[PATH_MAX], path[PATH_MAX + 64];
    if (!dladdr((void *)&detube_load, &info) || !info.dli_fname) {
        snprintf(load_error, sizeof load_error, "cannot locate the FMU binary");
        return;
    }
    strncpy(dir, info.dli_fname, sizeof dir - 1);
    dir[sizeof dir - 1] = 0;
    char *slash = strrchr(dir, '/');
    if (slash) *slash = 0; else strcpy(dir, ".");

    if (!dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {
        /* a host without Python: bring in libpython, globally */
        const char *candidates[3] = {getenv("DETUBE_LIBPYTHON"), DETUBE_LIBPYTHON, DETUBE_LIBPYTHON_SONAME};
        void *py = NULL;
        for (int i = 0; i < 3 && !py; i++)
            if (candidates[i] && *candidates[i]) py = dlopen(candidates[i], RTLD_NOW | RTLD_GLOBAL);
        if (!py) {
            snprintf(load_error, sizeof load_error,
                     "cannot load libpython (tried $DETUBE_LIBPYTHON, %s, %s): %s; set DETUBE_LIBPYTHON to the "
                     "libpython of a Python 3 with numpy and scipy", DETUBE_LIBPYTHON, DETUBE_LIBPYTHON_SONAME,
                     dlerror());
            return;
        }
        owns_python = 1;
    }
    snprintf(path, sizeof path, "%s/pythonfmu-export.so", dir);
    export_lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!export_lib) {
        snprintf(load_error, sizeof load_error, "cannot load %s: %s", path, dlerror());
        return;
    }
#define RESOLVE(ret, name, params, args) p_##name = (ret(*) params)dlsym(export_lib, #name);
    FMI_STATUS_FUNCTIONS(RESOLVE)
    p_fmi2FreeInstance = (void (*)(fmi2Component))dlsym(export_lib, "fmi2FreeInstance");
    p_fmi2Instantiate = (fmi2Component(*)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                          fmi2Boolean, fmi2Boolean))dlsym(export_lib, "fmi2Instantiate");
    /* registered after the export library's static initialisers ran: runs before its static destructors. In a
     * Python host too: there the library's unload destructor makes the same stray write into freed memory, and
     * with several FMU copies in one process it corrupted the heap at exit (1 of 30 runs of 30 copies); there
     * finalizePythonInterpreter only drops pythonfmu's state, the interpreter belongs to the host. This loader is
     * linked with -z nodelete, so the handler's code is still there at exit after the host dlcloses the FMU. */
    finalize_python = (void (*)(void))dlsym(export_lib, "finalizePythonInterpreter");
    if (finalize_python) atexit(finalize_at_exit);
}

__attribute__((constructor)) static void detube_init(void) { detube_load(); }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    if (!p_fmi2Instantiate) {
        if (cb && cb->logger)
            cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError", "DielectricTube: %s",
                       load_error[0] ? load_error : "fmi2Instantiate not found in pythonfmu-export.so");
        else
            fprintf(stderr, "DielectricTube: %s\n", load_error);
        return NULL;
    }
    return p_fmi2Instantiate(name, type, guid, resources, cb, visible, logging);
}

#define FORWARD_STATUS(ret, name, params, args) \
    ret name params { return p_##name ? p_##name args : (ret)fmi2Error; }

const char *fmi2GetTypesPlatform(void) { return "default"; }
const char *fmi2GetVersion(void) { return "2.0"; }
void fmi2FreeInstance(fmi2Component c) { if (p_fmi2FreeInstance) p_fmi2FreeInstance(c); }

FMI_STATUS_FUNCTIONS(FORWARD_STATUS)
