/* A minimal non-Python FMI 2.0 host for the tests: load the FMU binary, run mode 1
   for 200 ms, print the final position. Usage: c_host BINARY RESOURCE_URI GUID */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                   fmi2String m, ...) {
    va_list ap;
    (void)e; (void)n; (void)c;
    va_start(ap, m);
    fprintf(stderr, "[%d] ", (int)s);
    vfprintf(stderr, m, ap);
    fprintf(stderr, "\n");
    va_end(ap);
}

int main(int argc, char **argv) {
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    void *lib;
    fmi2Component c;
    fmi2ValueReference vin[4], vy;
    fmi2Boolean on[4] = {fmi2True, fmi2False, fmi2False, fmi2True};
    fmi2Real y = -1.0;
    int k;
    if (argc != 7) return 2;
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
#define F(name) name##TYPE *name = (name##TYPE *)dlsym(lib, #name)
    F(fmi2Instantiate); F(fmi2SetupExperiment); F(fmi2EnterInitializationMode);
    F(fmi2ExitInitializationMode); F(fmi2SetBoolean); F(fmi2DoStep); F(fmi2GetReal);
    F(fmi2FreeInstance); F(fmi2Terminate);
    vin[0] = (fmi2ValueReference)atoi(argv[4]);
    for (k = 1; k < 4; ++k) vin[k] = vin[0] + k;
    vy = (fmi2ValueReference)atoi(argv[5]);
    (void)argv[6];
    c = fmi2Instantiate("c_host", fmi2CoSimulation, argv[3], argv[2], &cb, fmi2False,
                        fmi2False);
    if (!c) return 4;
    if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK) return 5;
    if (fmi2EnterInitializationMode(c) != fmi2OK) return 5;
    if (fmi2ExitInitializationMode(c) != fmi2OK) return 5;
    for (k = 0; k < 200; ++k) {
        if (fmi2SetBoolean(c, vin, 4, on) != fmi2OK) return 6;
        if (fmi2DoStep(c, k * 1e-3, 1e-3, fmi2True) != fmi2OK) return 7;
    }
    if (fmi2GetReal(c, &vy, 1, &y) != fmi2OK) return 8;
    printf("y=%.17g\n", y);
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    fflush(stdout);
    _Exit(0);
}
