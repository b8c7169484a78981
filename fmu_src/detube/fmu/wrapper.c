/*
 * binaries/linux64/DielectricTube.so: the FMU's own binary, a loader in front of pythonfmu's export library, built
 * with gcc when the FMU is built (detube.fmu.build, which also writes detube_vrs.h: value references, variable
 * kinds and names). It does what pythonfmu 0.7 does not:
 *
 *  1. The FMI 2.0 co-simulation state machine (standard, section 4.2.4): each instance knows its state
 *     (instantiated, initialization mode, step mode, terminated, error), and a call the standard does not allow in
 *     that state (doStep before initialisation, setting a fixed parameter after it, a getter before
 *     enterInitializationMode, ...) returns fmi2Error with a log message; it never reaches Python.
 *  2. fmi2Status: pythonfmu reports every Python exception as fmi2Fatal and cannot return fmi2Error from
 *     exitInitializationMode. The slave never raises; it records the status its call should have in the hidden
 *     Integer variable _call_status, which this loader reads after the calls that can fail and returns (Error for a
 *     bad parameter set, Discard for a step the model refuses). fmi2Fatal is returned only where pythonfmu itself
 *     reported Fatal (a Python exception that escaped the slave: pythonfmu then drops its references to the
 *     slave, so the instance is damaged); after it only fmi2FreeInstance is accepted.
 *  3. fmi2GetDirectionalDerivative (pythonfmu has no hook for it): the slave exposes the Jacobian of the continuous
 *     outputs with respect to the inputs, from the solver's own sensitivities, as hidden Real variables; this loader
 *     contracts it with the seed vector.
 *  4. C hosts: the export library links no libpython. In a host without Python in the process, this loader opens
 *     libpython first, with RTLD_GLOBAL (extension modules such as numpy need the interpreter's symbols), and
 *     registers an exit handler that calls the library's finalizePythonInterpreter after the library's static
 *     initialisers ran, so before its static destructors: pythonfmu's unload destructor otherwise writes into an
 *     already destroyed std::shared_ptr and corrupts the heap at exit.
 *
 * In a host that already runs Python (FMPy, libcosimpy), libpython is not loaded again: the host's interpreter is
 * used. The libpython to open is DETUBE_LIBPYTHON from the environment if set, else the one of the Python that built
 * the FMU (compiled in), else libpython3.X.so.1.0 from the loader's search path.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "detube_vrs.h"

#ifndef DETUBE_LIBPYTHON
#define DETUBE_LIBPYTHON "libpython3.so"
#endif
#ifndef DETUBE_LIBPYTHON_SONAME
#define DETUBE_LIBPYTHON_SONAME "libpython3.so"
#endif

static void *export_lib = NULL;
static char load_error[1024] = "";
static void (*finalize_python)(void) = NULL;

/* pythonfmu's functions, resolved from the export library */
static fmi2InstantiateTYPE *p_instantiate;
static fmi2FreeInstanceTYPE *p_free;
static fmi2SetDebugLoggingTYPE *p_debug;
static fmi2SetupExperimentTYPE *p_setup;
static fmi2EnterInitializationModeTYPE *p_enter;
static fmi2ExitInitializationModeTYPE *p_exit;
static fmi2TerminateTYPE *p_terminate;
static fmi2ResetTYPE *p_reset;
static fmi2GetRealTYPE *p_get_real;
static fmi2GetIntegerTYPE *p_get_integer;
static fmi2GetBooleanTYPE *p_get_boolean;
static fmi2GetStringTYPE *p_get_string;
static fmi2SetRealTYPE *p_set_real;
static fmi2SetIntegerTYPE *p_set_integer;
static fmi2SetBooleanTYPE *p_set_boolean;
static fmi2SetStringTYPE *p_set_string;
static fmi2GetFMUstateTYPE *p_get_state;
static fmi2SetFMUstateTYPE *p_set_state;
static fmi2FreeFMUstateTYPE *p_free_state;
static fmi2SerializedFMUstateSizeTYPE *p_state_size;
static fmi2SerializeFMUstateTYPE *p_serialize;
static fmi2DeSerializeFMUstateTYPE *p_deserialize;
static fmi2DoStepTYPE *p_do_step;
static fmi2GetStatusTYPE *p_get_status;
static fmi2GetRealStatusTYPE *p_get_real_status;
static fmi2GetIntegerStatusTYPE *p_get_integer_status;
static fmi2GetBooleanStatusTYPE *p_get_boolean_status;
static fmi2GetStringStatusTYPE *p_get_string_status;

typedef enum { INSTANTIATED, INITIALIZATION, STEPPING, TERMINATED, FAILED, BROKEN } Phase;
static const char *const phase_name[] = {"instantiated", "initialization mode", "step mode", "terminated",
                                         "error", "fatal (pythonfmu's instance is damaged)"};

typedef struct {
    fmi2Component inner;     /* pythonfmu's instance */
    Phase phase;
    fmi2CallbackFunctions cb;
    char name[256];
} Instance;

static void finalize_at_exit(void)
{
    if (finalize_python) finalize_python();
}

#define RESOLVE(ptr, name) ptr = (name##TYPE *)dlsym(export_lib, #name)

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
    }
    snprintf(path, sizeof path, "%s/pythonfmu-export.so", dir);
    export_lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!export_lib) {
        snprintf(load_error, sizeof load_error, "cannot load %s: %s", path, dlerror());
        return;
    }
    RESOLVE(p_instantiate, fmi2Instantiate);
    RESOLVE(p_free, fmi2FreeInstance);
    RESOLVE(p_debug, fmi2SetDebugLogging);
    RESOLVE(p_setup, fmi2SetupExperiment);
    RESOLVE(p_enter, fmi2EnterInitializationMode);
    RESOLVE(p_exit, fmi2ExitInitializationMode);
    RESOLVE(p_terminate, fmi2Terminate);
    RESOLVE(p_reset, fmi2Reset);
    RESOLVE(p_get_real, fmi2GetReal);
    RESOLVE(p_get_integer, fmi2GetInteger);
    RESOLVE(p_get_boolean, fmi2GetBoolean);
    RESOLVE(p_get_string, fmi2GetString);
    RESOLVE(p_set_real, fmi2SetReal);
    RESOLVE(p_set_integer, fmi2SetInteger);
    RESOLVE(p_set_boolean, fmi2SetBoolean);
    RESOLVE(p_set_string, fmi2SetString);
    RESOLVE(p_get_state, fmi2GetFMUstate);
    RESOLVE(p_set_state, fmi2SetFMUstate);
    RESOLVE(p_free_state, fmi2FreeFMUstate);
    RESOLVE(p_state_size, fmi2SerializedFMUstateSize);
    RESOLVE(p_serialize, fmi2SerializeFMUstate);
    RESOLVE(p_deserialize, fmi2DeSerializeFMUstate);
    RESOLVE(p_do_step, fmi2DoStep);
    RESOLVE(p_get_status, fmi2GetStatus);
    RESOLVE(p_get_real_status, fmi2GetRealStatus);
    RESOLVE(p_get_integer_status, fmi2GetIntegerStatus);
    RESOLVE(p_get_boolean_status, fmi2GetBooleanStatus);
    RESOLVE(p_get_string_status, fmi2GetStringStatus);
    /* registered after the export library's static initialisers ran: runs before its static destructors. In a
     * Python host too: there the library's unload destructor makes the same stray write into freed memory, and
     * with several FMU copies in one process it corrupted the heap at exit (1 of 30 runs of 30 copies); there
     * finalizePythonInterpreter only drops pythonfmu's state, the interpreter belongs to the host. This loader is
     * linked with -z nodelete, so the handler's code is still there at exit after the host dlcloses the FMU. */
    finalize_python = (void (*)(void))dlsym(export_lib, "finalizePythonInterpreter");
    if (finalize_python) atexit(finalize_at_exit);
}

__attribute__((constructor)) static void detube_init(void) { detube_load(); }

/* ------------------------------------------------------------------------------------------------ helpers */

static void say(Instance *x, fmi2Status status, const char *fmt, ...)
{
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (x->cb.logger)
        x->cb.logger(x->cb.componentEnvironment, x->name, status,
                     status == fmi2Error ? "logStatusError" : "logStatusWarning", "%s", msg);
}

/* the status the slave recorded for its last call (0 OK, 2 Discard, 3 Error) */
static fmi2Status slave_status(Instance *x)
{
    fmi2ValueReference vr = DETUBE_VR_STATUS;
    fmi2Integer v = 0;
    if (p_get_integer(x->inner, &vr, 1, &v) > fmi2Warning) return fmi2Error;
    return (fmi2Status)v;
}

/* a forwarded call's status: pythonfmu's own (Fatal only after a Python exception that escaped the slave, which
 * leaves pythonfmu's instance damaged) combined with the slave's record of the call */
static fmi2Status settle(Instance *x, fmi2Status s)
{
    if (s == fmi2Fatal) {
        x->phase = BROKEN;
        return fmi2Fatal;
    }
    if (s == fmi2Error) return fmi2Error;
    fmi2Status p = slave_status(x);
    return p > s ? p : s;
}

/* a call that pythonfmu makes on the slave's class, not on the instance (the serialisation of FMU states): the
 * slave records nothing for it, only a Fatal from pythonfmu counts */
static fmi2Status pass_on(Instance *x, fmi2Status s)
{
    if (s == fmi2Fatal) x->phase = BROKEN;
    return s;
}

#define ALLOWED(...) allowed(x, __func__, (const Phase[]){__VA_ARGS__}, sizeof((const Phase[]){__VA_ARGS__}) / sizeof(Phase))

static int allowed(Instance *x, const char *fn, const Phase *ok, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (x->phase == ok[i]) return 1;
    say(x, fmi2Error, "%s is not allowed in %s (FMI 2.0 co-simulation state machine)", fn, phase_name[x->phase]);
    return 0;
}

#define INSTANCE(c)                                                                                  \
    Instance *x = (Instance *)(c);                                                                   \
    if (!x) return fmi2Error;                                                                        \
    if (x->phase == BROKEN) {                                                                        \
        say(x, fmi2Error, "%s: the instance had a fatal error; only fmi2FreeInstance is possible", __func__); \
        return fmi2Error;                                                                            \
    }

/* may this variable be read now, and is it of the type asked for? */
static int check_vrs(Instance *x, const char *fn, const fmi2ValueReference vr[], size_t n, char type, int set)
{
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= DETUBE_N_VARS || detube_name[vr[i]][0] == '_') {
            say(x, fmi2Error, "%s: no variable has value reference %u", fn, vr[i]);
            return 0;
        }
        if (detube_type[vr[i]] != type) {
            say(x, fmi2Error, "%s: %s (value reference %u) is not of this type", fn, detube_name[vr[i]], vr[i]);
            return 0;
        }
        if (set) {
            char k = detube_kind[vr[i]];
            int ok = (k == 'i') || (k == 'p' && (x->phase == INSTANTIATED || x->phase == INITIALIZATION));
            if (!ok) {
                say(x, fmi2Error, "%s: %s cannot be set in %s (%s)", fn, detube_name[vr[i]], phase_name[x->phase],
                    k == 'p' ? "a fixed parameter: only before exitInitializationMode"
                             : "an output or calculated parameter: never");
                return 0;
            }
        }
    }
    return 1;
}

/* ------------------------------------------------------------------------------------------------ life cycle */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    if (!p_instantiate) {
        if (cb && cb->logger)
            cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError", "DielectricTube: %s",
                       load_error[0] ? load_error : "fmi2Instantiate not found in pythonfmu-export.so");
        else
            fprintf(stderr, "DielectricTube: %s\n", load_error);
        return NULL;
    }
    if (type != fmi2CoSimulation) {
        if (cb && cb->logger)
            cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                       "DielectricTube is a co-simulation FMU only (fmi2CoSimulation), not model exchange");
        return NULL;
    }
    Instance *x = calloc(1, sizeof *x);
    if (!x) return NULL;
    /* pythonfmu keeps the callbacks' address: they live with the instance. canNotUseMemoryManagementFunctions is
     * true, so a host may give no allocator; pythonfmu uses them */
    if (cb) x->cb = *cb;
    if (!x->cb.allocateMemory || !x->cb.freeMemory) {
        x->cb.allocateMemory = calloc;
        x->cb.freeMemory = free;
    }
    x->inner = p_instantiate(name, type, guid, resources, &x->cb, visible, logging);
    if (!x->inner) {
        free(x);
        return NULL;
    }
    x->phase = INSTANTIATED;
    snprintf(x->name, sizeof x->name, "%s", name ? name : "");
    return x;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *x = (Instance *)c;
    if (!x) return;
    p_free(x->inner);
    free(x);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[])
{
    INSTANCE(c);
    return p_debug(x->inner, on, n, cat);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd,
                               fmi2Real t1)
{
    INSTANCE(c);
    if (!ALLOWED(INSTANTIATED)) return fmi2Error;
    return settle(x, p_setup(x->inner, td, tol, t0, sd, t1));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    INSTANCE(c);
    if (!ALLOWED(INSTANTIATED)) return fmi2Error;
    fmi2Status s = settle(x, p_enter(x->inner));
    if (s <= fmi2Warning) x->phase = INITIALIZATION;
    return s;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    INSTANCE(c);
    if (!ALLOWED(INITIALIZATION)) return fmi2Error;
    fmi2Status s = settle(x, p_exit(x->inner));
    if (s == fmi2Fatal) return s;
    x->phase = s <= fmi2Warning ? STEPPING : FAILED;
    return s > fmi2Warning ? fmi2Error : s;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    INSTANCE(c);
    if (!ALLOWED(STEPPING, FAILED)) return fmi2Error;
    fmi2Status s = settle(x, p_terminate(x->inner));
    if (s != fmi2Fatal) x->phase = TERMINATED;
    return s;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    INSTANCE(c);
    /* fmi2Reset after fmi2Error is how FMI 2.0 recovers: allowed in every state but a fatal one */
    fmi2Status s = p_reset(x->inner);  /* pythonfmu makes a new slave object: parameters back to their starts */
    if (s > fmi2Warning) {
        say(x, fmi2Error, "fmi2Reset failed");
        x->phase = FAILED;
        return fmi2Error;
    }
    x->phase = INSTANTIATED;
    return s;
}

/* ------------------------------------------------------------------------------------------------ values */

#define GETTER(Fn, T, ptr, code)                                                                  \
    fmi2Status Fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[])                \
    {                                                                                             \
        INSTANCE(c);                                                                              \
        if (!ALLOWED(INITIALIZATION, STEPPING, TERMINATED, FAILED)) return fmi2Error;             \
        if (!check_vrs(x, #Fn, vr, n, code, 0)) return fmi2Error;                                 \
        /* the slave records a failure (in Initialization Mode the model is computed from what was set so far, \
         * and that can fail; in any mode a defect reads as a blank value): settle returns it */             \
        return settle(x, ptr(x->inner, vr, n, v));                                                \
    }

GETTER(fmi2GetReal, fmi2Real, p_get_real, 'r')
GETTER(fmi2GetInteger, fmi2Integer, p_get_integer, 'i')
GETTER(fmi2GetBoolean, fmi2Boolean, p_get_boolean, 'b')
GETTER(fmi2GetString, fmi2String, p_get_string, 's')

#define SETTER(Fn, T, ptr, code)                                                                  \
    fmi2Status Fn(fmi2Component c, const fmi2ValueReference vr[], size_t n, const T v[])          \
    {                                                                                             \
        INSTANCE(c);                                                                              \
        if (!ALLOWED(INSTANTIATED, INITIALIZATION, STEPPING)) return fmi2Error;                   \
        if (!check_vrs(x, #Fn, vr, n, code, 1)) return fmi2Error;                                 \
        fmi2Status s = ptr(x->inner, vr, n, v);                                                   \
        return s > fmi2Warning ? settle(x, s) : s;                                                \
    }

SETTER(fmi2SetReal, fmi2Real, p_set_real, 'r')
SETTER(fmi2SetInteger, fmi2Integer, p_set_integer, 'i')
SETTER(fmi2SetBoolean, fmi2Boolean, p_set_boolean, 'b')
SETTER(fmi2SetString, fmi2String, p_set_string, 's')

/* ------------------------------------------------------------------------------------------------ stepping */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set_prior)
{
    INSTANCE(c);
    if (!ALLOWED(STEPPING)) return fmi2Error;
    if (!(h >= 0.0)) {
        say(x, fmi2Error, "fmi2DoStep: communicationStepSize = %g must be >= 0", h);
        return fmi2Error;
    }
    /* A refused step (Discard: the slave's do_step returned False) keeps the last valid state, and the instance
     * stays in step mode: the master may roll back with fmi2SetFMUstate or go on with other inputs. OK and
     * Discard come from pythonfmu directly; only a failure needs the slave's record. */
    fmi2Status s = p_do_step(x->inner, t, h, no_set_prior);
    return s == fmi2OK || s == fmi2Discard ? s : settle(x, s);
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    INSTANCE(c);
    say(x, fmi2Error, "fmi2CancelStep: doStep never returns fmi2Pending here (canRunAsynchronuously is false)");
    return fmi2Error;
}

/* status inquiries: forwarded (pythonfmu answers fmi2LastSuccessfulTime and fmi2Terminated, Error otherwise) */
#define STATUS(Fn, T, ptr)                                             \
    fmi2Status Fn(fmi2Component c, const fmi2StatusKind k, T *v)       \
    {                                                                  \
        INSTANCE(c);                                                   \
        return ptr(x->inner, k, v);                                    \
    }

STATUS(fmi2GetStatus, fmi2Status, p_get_status)
STATUS(fmi2GetRealStatus, fmi2Real, p_get_real_status)
STATUS(fmi2GetIntegerStatus, fmi2Integer, p_get_integer_status)
STATUS(fmi2GetBooleanStatus, fmi2Boolean, p_get_boolean_status)
STATUS(fmi2GetStringStatus, fmi2String, p_get_string_status)

/* ------------------------------------------------------------------------------------------------ FMU state */

/* FMU state: allowed in every state but a fatal one (FMI 2.0; fmi2SetFMUstate is a way back after an error).
 * The loader's own state is saved with the slave's (the hidden _phase) and restored with it. */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    INSTANCE(c);
    if (!s) {
        say(x, fmi2Error, "fmi2GetFMUstate: FMUstate is NULL");
        return fmi2Error;
    }
    if (*s) {  /* update a state the master holds: pythonfmu would only overwrite the pointer (a leak) */
        p_free_state(x->inner, s);
        *s = NULL;
    }
    fmi2ValueReference vr = DETUBE_VR_PHASE;
    fmi2Integer phase = (fmi2Integer)x->phase;
    if (p_set_integer(x->inner, &vr, 1, &phase) > fmi2Warning) return settle(x, fmi2Error);
    return settle(x, p_get_state(x->inner, s));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s)
{
    INSTANCE(c);
    if (!s) {
        say(x, fmi2Error, "fmi2SetFMUstate: the state is NULL");
        return fmi2Error;
    }
    fmi2Status st = settle(x, p_set_state(x->inner, s));
    if (st > fmi2Warning) return st;
    fmi2ValueReference vr = DETUBE_VR_PHASE;
    fmi2Integer phase = 0;
    if (p_get_integer(x->inner, &vr, 1, &phase) > fmi2Warning || phase < INSTANTIATED || phase > FAILED) {
        say(x, fmi2Error, "fmi2SetFMUstate: the state does not say which FMI state it was saved in");
        return fmi2Error;
    }
    x->phase = (Phase)phase;
    return st;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    Instance *x = (Instance *)c;
    if (!x || !s || !*s) return fmi2OK;
    fmi2Status st = p_free_state(x->inner, s);
    *s = NULL;  /* FMI 2.0: "returns a null pointer" */
    return st;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n)
{
    INSTANCE(c);
    if (!s || !n) {
        say(x, fmi2Error, "fmi2SerializedFMUstateSize: NULL state or size");
        return fmi2Error;
    }
    return pass_on(x, p_state_size(x->inner, s, n));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
{
    INSTANCE(c);
    if (!s || !b) {
        say(x, fmi2Error, "fmi2SerializeFMUstate: NULL state or buffer");
        return fmi2Error;
    }
    return pass_on(x, p_serialize(x->inner, s, b, n));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
{
    INSTANCE(c);
    if (!b || !s) {
        say(x, fmi2Error, "fmi2DeSerializeFMUstate: NULL buffer or state");
        return fmi2Error;
    }
    /* a byte string that is not a state of this FMU becomes a state that fmi2SetFMUstate refuses */
    return pass_on(x, p_deserialize(x->inner, b, n, s));
}

/* ------------------------------------------------------------------------------------------------ derivatives */

/* where value reference vr stands in table[0..n), or -1 */
static int position(const fmi2ValueReference *table, int n, fmi2ValueReference vr)
{
    for (int i = 0; i < n; i++)
        if (table[i] == vr) return i;
    return -1;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference unknown[], size_t n_unknown,
                                        const fmi2ValueReference known[], size_t n_known, const fmi2Real dknown[],
                                        fmi2Real dunknown[])
{
    INSTANCE(c);
    if (!ALLOWED(INITIALIZATION, STEPPING, TERMINATED, FAILED)) return fmi2Error;
    if (n_unknown > 4 * DETUBE_N_VARS || n_known > 4 * DETUBE_N_VARS) {
        say(x, fmi2Error, "fmi2GetDirectionalDerivative: %zu unknowns and %zu knowns: too many", n_unknown, n_known);
        return fmi2Error;
    }
    int row[4 * DETUBE_N_VARS], col[4 * DETUBE_N_VARS];
    for (size_t a = 0; a < n_unknown; a++) {
        row[a] = position(detube_dout, DETUBE_N_DOUT, unknown[a]);
        if (row[a] < 0) {
            say(x, fmi2Error, "fmi2GetDirectionalDerivative: no derivative of value reference %u (%s); these "
                "outputs have one: stroke, separation, actuation_strain, charge, capacitance, terminal_voltage",
                unknown[a], unknown[a] < DETUBE_N_VARS ? detube_name[unknown[a]] : "none");
            return fmi2Error;
        }
    }
    for (size_t b = 0; b < n_known; b++) {
        col[b] = position(detube_din, DETUBE_N_DIN, known[b]);
        if (col[b] < 0) {
            say(x, fmi2Error, "fmi2GetDirectionalDerivative: value reference %u (%s) is not an input; the inputs "
                "are voltage, force, charge_in", known[b], known[b] < DETUBE_N_VARS ? detube_name[known[b]] : "none");
            return fmi2Error;
        }
    }
    fmi2ValueReference vr[DETUBE_N_DOUT * DETUBE_N_DIN];
    fmi2Real jac[DETUBE_N_DOUT * DETUBE_N_DIN];
    for (int k = 0; k < DETUBE_N_DOUT * DETUBE_N_DIN; k++) vr[k] = DETUBE_VR_JACOBIAN + k;
    fmi2Status s = settle(x, p_get_real(x->inner, vr, DETUBE_N_DOUT * DETUBE_N_DIN, jac));
    if (s > fmi2Warning) return fmi2Error;
    for (size_t a = 0; a < n_unknown; a++) {
        fmi2Real sum = 0.0;
        for (size_t b = 0; b < n_known; b++) sum += jac[row[a] * DETUBE_N_DIN + col[b]] * dknown[b];
        dunknown[a] = sum;
    }
    return s;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[])
{
    INSTANCE(c);
    say(x, fmi2Error, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs is false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real v[])
{
    INSTANCE(c);
    say(x, fmi2Error, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder is 0)");
    return fmi2Error;
}
