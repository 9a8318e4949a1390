/*
 * FMI 2.0 co-simulation shim around pythonfmu's native library.
 *
 * Written for this project. It forwards every FMI call to pythonfmu's library,
 * which the FMU ships next to this one as "pythonfmu-export.so", and adds two
 * things pythonfmu 0.7.0 lacks:
 *
 *  1. Status: the Python slave never raises (pythonfmu would free the slave on a
 *     Python exception and then use it again); it logs refusals at status
 *     fmi2Error instead. The shim watches the log messages emitted during a call
 *     and returns fmi2Error for any call that logged one.
 *  2. libpython: a non-Python host has no Python symbols loaded; the shim loads
 *     libpython (RTLD_GLOBAL) before pythonfmu's library unless Python's symbols
 *     are already present (a Python host). Its name is set at build time
 *     (LIBPYTHON) and can be overridden with $PNEUMATIC_FMU_LIBPYTHON.
 *
 *  3. Categories: pythonfmu logs some messages with category NULL; hosts that build
 *     a string from it crash. The shim always passes a string ("" for none).
 *  4. State bytes: pythonfmu deserializes on the class, where the slave cannot log.
 *     The slave returns a placeholder {"__invalid_state__": reason} for bytes it
 *     refuses; the shim logs the reason, frees it and returns fmi2Error.
 *  5. Exit: pythonfmu 0.7.0 keeps its interpreter state in a global shared_ptr that a
 *     C++ static destructor frees at exit, and then its library destructor assigns
 *     to the freed object again (valgrind: "Invalid read ... in
 *     finalizePythonInterpreter", block freed by __run_exit_handlers). That use
 *     after free corrupts the heap; glibc aborts later ("corrupted double-linked
 *     list") in whichever library frees next, often scipy's libgfortran, which
 *     numba loads. The shim registers an atexit handler right after loading
 *     pythonfmu's library, so it runs before that static destructor, and releases
 *     the state there through pythonfmu's own finalizePythonInterpreter(): the
 *     static destructor and the library destructor then see an empty pointer.
 *  6. Instantiate: a failure is a NULL return with a message through the host's
 *     logger, also when the Python home the host points at has no standard library
 *     (Py_Initialize would abort the process).
 *
 * Logging: the inner instance always logs; the shim passes error-level messages
 * to the host's logger always, and the others only while the host has logging on.
 */
#define _GNU_SOURCE
#include <ctype.h>
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef LIBPYTHON
#define LIBPYTHON "libpython3.so"
#endif
#define INVALID_STATE_KEY "__invalid_state__"

/* the few Python C-API functions the shim uses, found at run time */
typedef int (*gil_ensure_t)(void);
typedef void (*gil_release_t)(int);
typedef void *(*dict_get_t)(void *, const char *);
typedef const char *(*as_utf8_t)(void *);
typedef void (*err_clear_t)(void);
typedef int (*is_init_t)(void);

typedef struct {
    fmi2Component inner;
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions mine;
    int host_logging;
    int error_logged;
    char name[256];
} Shim;

static void *inner_lib = NULL;
static void (*p_finalize_python)(void) = NULL;

static void release_python_state(void) {
    if (p_finalize_python) p_finalize_python();
}

/* Every FMI 2.0 function the inner library exports, listed once: X(fn) for each. */
#define FMI2_FUNCTIONS(X) \
    X(fmi2GetTypesPlatform) X(fmi2GetVersion) X(fmi2SetDebugLogging) \
    X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetupExperiment) \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate) \
    X(fmi2Reset) X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) \
    X(fmi2GetString) X(fmi2SetReal) X(fmi2SetInteger) X(fmi2SetBoolean) \
    X(fmi2SetString) X(fmi2GetFMUstate) X(fmi2SetFMUstate) X(fmi2FreeFMUstate) \
    X(fmi2SerializedFMUstateSize) X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate) \
    X(fmi2GetDirectionalDerivative) X(fmi2SetRealInputDerivatives) \
    X(fmi2GetRealOutputDerivatives) X(fmi2DoStep) X(fmi2CancelStep) \
    X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus) \
    X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)

#define INNER(fn) static fn##TYPE *p_##fn = NULL;
FMI2_FUNCTIONS(INNER)

static char load_error[8192];

/* With PYTHONHOME set, Py_Initialize aborts the process unless the home holds the
   standard library: look for its encodings package first (lib/pythonX.Y, the
   version from the libpython that is loaded). */
static int python_home_usable(void *libpy) {
    const char *home = getenv("PYTHONHOME");
    const unsigned long *ver;
    char dir[2048];
    char *colon;
    FILE *f;
    is_init_t is_init;
    if (!home || !*home) return 1;
    is_init = (is_init_t)dlsym(libpy ? libpy : RTLD_DEFAULT, "Py_IsInitialized");
    if (is_init && is_init()) return 1;
    /* Py_Version (3.11+) is the version as 0xMMmmppXX */
    ver = (const unsigned long *)dlsym(libpy ? libpy : RTLD_DEFAULT, "Py_Version");
    snprintf(dir, sizeof(dir), "%s", home);
    colon = strchr(dir, ':');
    if (colon) *colon = 0;
    {
        char probe[2200];
        if (!ver) return 1;  /* Python < 3.11: cannot tell, let it try */
        snprintf(probe, sizeof(probe), "%s/lib/python%lu.%lu/encodings/__init__.py", dir,
                 (*ver >> 24) & 0xff, (*ver >> 16) & 0xff);
        f = fopen(probe, "r");
        if (!f) {
            snprintf(load_error, sizeof(load_error), "PYTHONHOME = '%s' has no Python "
                     "standard library (no %s): Python would abort; point PYTHONHOME at "
                     "the prefix of a Python with numpy and numba", home, probe);
            return 0;
        }
        fclose(f);
    }
    return 1;
}

static int load_inner(void) {
    Dl_info info;
    char path[4096];
    char *slash;
    const char *libpy;
    void *libpy_handle = NULL;
    load_error[0] = 0;
    if (inner_lib) return 1;
    if (!dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {
        libpy = getenv("PNEUMATIC_FMU_LIBPYTHON");
        if (!libpy || !*libpy) libpy = LIBPYTHON;
        libpy_handle = dlopen(libpy, RTLD_NOW | RTLD_GLOBAL);
        if (!libpy_handle) {
            snprintf(load_error, sizeof(load_error), "cannot load %s: %s (set "
                     "PNEUMATIC_FMU_LIBPYTHON)", libpy, dlerror());
            return 0;
        }
    }
    if (!python_home_usable(libpy_handle)) return 0;
    snprintf(load_error, sizeof(load_error), "cannot load pythonfmu's library "
             "pythonfmu-export.so next to the FMU binary");
    if (!dladdr((void *)&load_inner, &info) || !info.dli_fname) return 0;
    if (strlen(info.dli_fname) >= sizeof(path) - 32) return 0;
    strcpy(path, info.dli_fname);
    slash = strrchr(path, '/');
    if (!slash) return 0;
    strcpy(slash + 1, "pythonfmu-export.so");
    inner_lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!inner_lib) {
        snprintf(load_error, sizeof(load_error), "cannot load %s: %s", path, dlerror());
        return 0;
    }
#define LOAD(fn) p_##fn = (fn##TYPE *)dlsym(inner_lib, #fn); if (!p_##fn) return 0;
    FMI2_FUNCTIONS(LOAD)
    p_finalize_python = (void (*)(void))dlsym(inner_lib, "finalizePythonInterpreter");
    if (p_finalize_python) atexit(release_python_state);
    return 1;
}

static void shim_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                        fmi2String category, fmi2String message, ...) {
    Shim *s = (Shim *)env;
    if (!s) return;
    if (status >= fmi2Error) s->error_logged = 1;
    if (s->host.logger && (status >= fmi2Error || s->host_logging)) {
        /* the message goes out as the format string (hosts such as fmpy print it
           without formatting), so any '%' in it is doubled */
        char buf[4096];
        size_t j = 0;
        const char *m = message ? message : "";
        for (; *m && j + 2 < sizeof(buf); ++m) {
            if (*m == '%') buf[j++] = '%';
            buf[j++] = *m;
        }
        buf[j] = 0;
        s->host.logger(s->host.componentEnvironment, instance ? instance : s->name, status,
                       category ? category : "", buf);
    }
}

/* the message of a state placeholder {"__invalid_state__": reason}, or NULL */
static const char *invalid_state_reason(void *state, char *out, size_t n) {
    gil_ensure_t ensure = (gil_ensure_t)dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    gil_release_t release = (gil_release_t)dlsym(RTLD_DEFAULT, "PyGILState_Release");
    dict_get_t get = (dict_get_t)dlsym(RTLD_DEFAULT, "PyDict_GetItemString");
    as_utf8_t utf8 = (as_utf8_t)dlsym(RTLD_DEFAULT, "PyUnicode_AsUTF8");
    err_clear_t clear = (err_clear_t)dlsym(RTLD_DEFAULT, "PyErr_Clear");
    const char *found = NULL;
    int gil;
    void *item;
    if (!state || !ensure || !release || !get || !utf8 || !clear) return NULL;
    gil = ensure();
    item = get(state, INVALID_STATE_KEY);  /* NULL for a non-dict or a missing key */
    if (item) {
        const char *text = utf8(item);
        snprintf(out, n, "%s", text ? text : "fmi2DeSerializeFMUstate refused the bytes");
        if (!text) clear();
        found = out;
    }
    release(gil);
    return found;
}

static fmi2Status finish(Shim *s, fmi2Status status) {
    if (s->error_logged && status < fmi2Error) status = fmi2Error;
    s->error_logged = 0;
    return status;
}

#define S(c) ((Shim *)(c))
#define FORWARD(call) do { Shim *s_ = S(c); if (!s_) return fmi2Error; \
    s_->error_logged = 0; return finish(s_, call); } while (0)

/* pythonfmu 0.7.0 crashes in its constructor (a NULL Python object called) when the
   resource folder lacks slavemodule.txt: check the folder first. */
static int resources_usable(const char *uri, char *why, size_t n) {
    char dir[4096];
    char probe[4200];
    const char *p = uri;
    size_t j = 0;
    FILE *f;
    if (!uri || !*uri) {
        snprintf(why, n, "no resource location given");
        return 0;
    }
    if (strncmp(p, "file://", 7) == 0) p += 7;
    else if (strncmp(p, "file:", 5) == 0) p += 5;
    for (; *p && j + 1 < sizeof(dir); ++p) {
        if (p[0] == '%' && isxdigit((unsigned char)p[1]) && isxdigit((unsigned char)p[2])) {
            char hex[3] = {p[1], p[2], 0};
            dir[j++] = (char)strtol(hex, NULL, 16);
            p += 2;
        } else {
            dir[j++] = *p;
        }
    }
    dir[j] = 0;
    while (j > 1 && dir[j - 1] == '/') dir[--j] = 0;
    snprintf(probe, sizeof(probe), "%s/slavemodule.txt", dir);
    f = fopen(probe, "r");
    if (!f) {
        snprintf(why, n, "the resource location '%.1000s' has no slavemodule.txt: expected "
                 "the FMU's extracted resources folder", uri);
        return 0;
    }
    fclose(f);
    return 1;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Shim *s;
    char why[1200];
    if (!resources_usable(resources, why, sizeof(why))) {
        if (functions && functions->logger)
            functions->logger(functions->componentEnvironment,
                              instanceName ? instanceName : "", fmi2Error, "logStatusError",
                              "fmi2Instantiate failed: %s", why);
        return NULL;
    }
    if (!load_inner()) {
        if (functions && functions->logger)
            functions->logger(functions->componentEnvironment,
                              instanceName ? instanceName : "", fmi2Error, "logStatusError",
                              "fmi2Instantiate failed: %s", load_error);
        return NULL;
    }
    s = (Shim *)calloc(1, sizeof(Shim));
    if (!s) return NULL;
    if (functions) s->host = *functions;
    s->mine = s->host;
    s->mine.logger = shim_logger;
    s->mine.componentEnvironment = s;
    s->host_logging = loggingOn ? 1 : 0;
    snprintf(s->name, sizeof(s->name), "%s", instanceName ? instanceName : "");
    s->inner = p_fmi2Instantiate(instanceName, fmuType, guid, resources, &s->mine, visible,
                                 fmi2True);
    if (!s->inner) {
        if (s->host.logger)
            s->host.logger(s->host.componentEnvironment, s->name, fmi2Error, "logStatusError",
                           "fmi2Instantiate failed: pythonfmu could not create the slave "
                           "(see the message before; a non-Python host needs PYTHONHOME and "
                           "PYTHONPATH pointing at a Python with numpy and numba)");
        free(s);
        return NULL;
    }
    return s;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    p_fmi2FreeInstance(S(c)->inner);
    free(c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[]) {
    (void)n; (void)categories;
    if (!c) return fmi2Error;
    S(c)->host_logging = on ? 1 : 0;  /* the inner instance keeps logging */
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDef, fmi2Real stop) {
    FORWARD(p_fmi2SetupExperiment(s_->inner, tolDef, tol, start, stopDef, stop));
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    FORWARD(p_fmi2EnterInitializationMode(s_->inner));
}
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    FORWARD(p_fmi2ExitInitializationMode(s_->inner));
}
fmi2Status fmi2Terminate(fmi2Component c) { FORWARD(p_fmi2Terminate(s_->inner)); }
fmi2Status fmi2Reset(fmi2Component c) { FORWARD(p_fmi2Reset(s_->inner)); }

#define GETSET(T, NAME, Q) \
fmi2Status NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, Q T value[]) { \
    FORWARD(p_##NAME(s_->inner, vr, n, value)); }
GETSET(fmi2Real, fmi2GetReal, )
GETSET(fmi2Integer, fmi2GetInteger, )
GETSET(fmi2Boolean, fmi2GetBoolean, )
GETSET(fmi2String, fmi2GetString, )
GETSET(fmi2Real, fmi2SetReal, const)
GETSET(fmi2Integer, fmi2SetInteger, const)
GETSET(fmi2Boolean, fmi2SetBoolean, const)
GETSET(fmi2String, fmi2SetString, const)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st) {
    FORWARD(p_fmi2GetFMUstate(s_->inner, st));
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) {
    FORWARD(p_fmi2SetFMUstate(s_->inner, st));
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st) {
    FORWARD(p_fmi2FreeFMUstate(s_->inner, st));
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *size) {
    FORWARD(p_fmi2SerializedFMUstateSize(s_->inner, st, size));
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte bytes[],
                                 size_t size) {
    FORWARD(p_fmi2SerializeFMUstate(s_->inner, st, bytes, size));
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *st) {
    Shim *s = S(c);
    fmi2Status status;
    char why[1024];
    static const fmi2Byte none[1] = {0};
    if (!s || !st) return fmi2Error;
    s->error_logged = 0;
    /* a NULL buffer is passed on as an empty one: the slave refuses it */
    status = p_fmi2DeSerializeFMUstate(s->inner, bytes ? bytes : none, bytes ? size : 0, st);
    if (status <= fmi2Warning && *st && invalid_state_reason(*st, why, sizeof(why))) {
        p_fmi2FreeFMUstate(s->inner, st);
        *st = NULL;
        s->error_logged = 0;
        shim_logger(s, s->name, fmi2Error, "logStatusError", why);
        status = fmi2Error;
    }
    return finish(s, status);
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    FORWARD(p_fmi2GetDirectionalDerivative(s_->inner, u, nu, z, nz, dv, dz));
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    FORWARD(p_fmi2SetRealInputDerivatives(s_->inner, vr, n, order, value));
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[],
                                        fmi2Real value[]) {
    FORWARD(p_fmi2GetRealOutputDerivatives(s_->inner, vr, n, order, value));
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    FORWARD(p_fmi2DoStep(s_->inner, t, h, noSetPrior));
}
fmi2Status fmi2CancelStep(fmi2Component c) { FORWARD(p_fmi2CancelStep(s_->inner)); }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    FORWARD(p_fmi2GetStatus(s_->inner, k, v));
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    FORWARD(p_fmi2GetRealStatus(s_->inner, k, v));
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    FORWARD(p_fmi2GetIntegerStatus(s_->inner, k, v));
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    FORWARD(p_fmi2GetBooleanStatus(s_->inner, k, v));
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    FORWARD(p_fmi2GetStringStatus(s_->inner, k, v));
}
