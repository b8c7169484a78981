/*
 * A minimal C co-simulation host, as system simulators load FMUs: dlopen the FMU binary, call the fmi2 functions,
 * print the outputs as CSV. Used by tests/test_fmu_c_host.py.
 *
 * usage: host UNZIPDIR GUID VR_VOLTAGE VR_STROKE VR_CHARGE VR_CAPACITANCE STEPS VMAX [UNZIPDIR2]
 * Runs STEPS steps of a voltage ramp from 0 to VMAX; with UNZIPDIR2, a second copy of the FMU is loaded in the same
 * process and stepped alongside (the same numbers must come out of both).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef int fmi2Status;
typedef struct {
    void (*logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

typedef fmi2Component (*Instantiate)(const char *, int, const char *, const char *, const fmi2CallbackFunctions *, int, int);
typedef fmi2Status (*Setup)(fmi2Component, int, double, double, int, double);
typedef fmi2Status (*Plain)(fmi2Component);
typedef fmi2Status (*SetReal)(fmi2Component, const fmi2ValueReference *, size_t, const double *);
typedef fmi2Status (*GetReal)(fmi2Component, const fmi2ValueReference *, size_t, double *);
typedef fmi2Status (*DoStep)(fmi2Component, double, double, int);
typedef void (*Free)(fmi2Component);

static void logger(void *env, const char *name, fmi2Status status, const char *cat, const char *msg, ...)
{
    (void)env;
    va_list ap;
    va_start(ap, msg);
    fprintf(stderr, "[%s %d %s] ", name, status, cat);
    vfprintf(stderr, msg, ap);
    fprintf(stderr, "\n");
    va_end(ap);
}

typedef struct {
    void *lib;
    fmi2Component c;
    SetReal setReal;
    GetReal getReal;
    DoStep doStep;
    Plain terminate;
    Free freeInstance;
} Fmu;

static void *sym(void *lib, const char *name)
{
    void *p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "missing %s\n", name); exit(3); }
    return p;
}

static int load(Fmu *f, const char *dir, const char *guid, const char *inst)
{
    static fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    char path[4096], uri[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/DielectricTube.so", dir);
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 0; }
    f->c = ((Instantiate)sym(f->lib, "fmi2Instantiate"))(inst, 1, guid, uri, &cb, 0, 0);
    if (!f->c) { fprintf(stderr, "instantiate failed\n"); return 0; }
    f->setReal = (SetReal)sym(f->lib, "fmi2SetReal");
    f->getReal = (GetReal)sym(f->lib, "fmi2GetReal");
    f->doStep = (DoStep)sym(f->lib, "fmi2DoStep");
    f->terminate = (Plain)sym(f->lib, "fmi2Terminate");
    f->freeInstance = (Free)sym(f->lib, "fmi2FreeInstance");
    if (((Setup)sym(f->lib, "fmi2SetupExperiment"))(f->c, 0, 0.0, 0.0, 0, 0.0) > 1) return 0;
    if (((Plain)sym(f->lib, "fmi2EnterInitializationMode"))(f->c) > 1) return 0;
    if (((Plain)sym(f->lib, "fmi2ExitInitializationMode"))(f->c) > 1) return 0;
    return 1;
}

int main(int argc, char **argv)
{
    if (argc < 9) { fprintf(stderr, "usage: host DIR GUID VRV VRS VRQ VRC STEPS VMAX [DIR2]\n"); return 2; }
    const char *guid = argv[2];
    fmi2ValueReference vr_v = atoi(argv[3]);
    fmi2ValueReference outs[3] = {atoi(argv[4]), atoi(argv[5]), atoi(argv[6])};
    int steps = atoi(argv[7]);
    double vmax = atof(argv[8]);
    int n = argc > 9 ? 2 : 1;
    Fmu f[2];
    for (int k = 0; k < n; k++)
        if (!load(&f[k], argv[1 + 8 * k], guid, k ? "second" : "first")) return 1;
    printf("time,voltage,stroke,charge,capacitance%s\n", n > 1 ? ",stroke2,charge2,capacitance2" : "");
    double h = 1.0 / steps;
    for (int i = 1; i <= steps; i++) {
        double v = vmax * i / steps, y[2][3];
        for (int k = 0; k < n; k++) {
            if (f[k].setReal(f[k].c, &vr_v, 1, &v) > 1) return 4;
            if (f[k].doStep(f[k].c, (i - 1) * h, h, 1) > 1) return 5;
            if (f[k].getReal(f[k].c, outs, 3, y[k]) > 1) return 6;
        }
        printf("%.17g,%.17g,%.17g,%.17g,%.17g", i * h, v, y[0][0], y[0][1], y[0][2]);
        if (n > 1) printf(",%.17g,%.17g,%.17g", y[1][0], y[1][1], y[1][2]);
        printf("\n");
    }
    for (int k = 0; k < n; k++) {
        f[k].terminate(f[k].c);
        f[k].freeInstance(f[k].c);
    }
    fflush(stdout);
    return 0;
}
