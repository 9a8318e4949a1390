/* A strict FMI 2.0 host for the tests: its logger builds strings from every argument
   (strlen on the category and instance name crash on NULL, as some hosts do) and
   fmi2Instantiate must return NULL or an instance, never abort.
   Usage: c_host_strict BINARY RESOURCE_URI GUID; exit 4 = instantiate returned NULL. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                   fmi2String m, ...) {
    va_list ap;
    (void)e;
    fprintf(stderr, "[%d] (%zu:%zu) ", (int)s, strlen(n), strlen(c));
    va_start(ap, m);
    vfprintf(stderr, m, ap);
    va_end(ap);
    fprintf(stderr, "\n");
}

int main(int argc, char **argv) {
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    void *lib;
    fmi2Component c;
    if (argc != 4) return 2;
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    fmi2InstantiateTYPE *inst = (fmi2InstantiateTYPE *)dlsym(lib, "fmi2Instantiate");
    fmi2FreeInstanceTYPE *freei = (fmi2FreeInstanceTYPE *)dlsym(lib, "fmi2FreeInstance");
    c = inst("strict", fmi2CoSimulation, argv[3], argv[2], &cb, fmi2False, fmi2False);
    fflush(stderr);
    if (!c) _Exit(4);
    freei(c);
    _Exit(0);
}
