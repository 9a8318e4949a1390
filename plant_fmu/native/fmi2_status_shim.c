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
 *     (Py_Initialize would abort the process). It refuses what pythonfmu would crash
 *     on or accept silently: a NULL instance name (a std::string built from NULL
 *     aborts the host), a NULL or wrong GUID (FMU_GUID, compiled in by the build from
 *     modelDescription.xml), an fmuType other than fmi2CoSimulation, NULL callbacks or
 *     logger (stderr then: there is no logger).
 *  7. The C contract: every fmi2Component and fmi2FMUstate handed out is a block of
 *     this shim's, listed while live (see "registry" below); a NULL, foreign, freed or
 *     other instance's pointer, and each NULL pointer argument, is an fmi2Error with
 *     a message, never dereferenced. Serialized states carry a header (magic, length,
 *     CRC-32) checked before any byte past it is read. The build links the shim with
 *     -z nodelete: a host that unloads and reloads the FMU (fmpy does at every
 *     fmi2FreeInstance) keeps the registry, so the freed blocks it keeps are released
 *     at most DEAD_KEPT at a time instead of forgotten at each unload, and the atexit
 *     handler of point 5 runs at exit only, not at each unload.
 *
 * Logging: the inner instance always logs; the shim passes error-level messages
 * to the host's logger always, and the others only while the host has logging on.
 */
#define _GNU_SOURCE
#include <ctype.h>
#include <dlfcn.h>
#include <pthread.h>
#include <stdint.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef LIBPYTHON
#define LIBPYTHON "libpython3.so"
#endif
#define INVALID_STATE_KEY "__invalid_state__"
#ifndef FMU_GUID
#error "FMU_GUID (the guid of modelDescription.xml) must be defined by the build"
#endif

/* the few Python C-API functions the shim uses, found at run time */
typedef int (*gil_ensure_t)(void);
typedef void (*gil_release_t)(int);
typedef void *(*dict_get_t)(void *, const char *);
typedef const char *(*as_utf8_t)(void *);
typedef void (*err_clear_t)(void);
typedef int (*is_init_t)(void);

struct State;

typedef struct Shim {
    unsigned long magic;
    fmi2Component inner;
    fmi2CallbackFunctions host;
    fmi2CallbackFunctions mine;
    int host_logging;
    int error_logged;
    struct State *states;  /* the live states this instance handed out */
    char name[256];
} Shim;

typedef struct State {
    unsigned long magic;
    Shim *owner;
    fmi2FMUstate inner;    /* pythonfmu's state (a Python object) */
    struct State *prev, *next;
} State;

#define SHIM_MAGIC 0x50435949u  /* "PCYI" */
#define STATE_MAGIC 0x50435953u /* "PCYS" */
#define DEAD_MAGIC 0xdeadu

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

/* ---- registry of live instances and states -------------------------------------
   Every fmi2Component and fmi2FMUstate this library hands out is a block of its own,
   kept in a list of live ones; a pointer is compared against those lists before it
   is touched, so a NULL, foreign, freed or other instance's pointer is refused, never
   dereferenced. Freed blocks are kept (not given back to malloc) for the last
   DEAD_KEPT frees, so that a stale pointer cannot meet a new block at its address
   and is named as freed; older ones are released and a stale pointer to them is
   only "not live". */
#define DEAD_KEPT 1024

static pthread_mutex_t registry = PTHREAD_MUTEX_INITIALIZER;
static Shim *live_instances[4096];
static size_t n_live = 0;
static void *dead[DEAD_KEPT];
static size_t dead_next = 0;

static void bury(void *block) {  /* with the registry locked */
    free(dead[dead_next]);
    dead[dead_next] = block;
    dead_next = (dead_next + 1) % DEAD_KEPT;
}

static int is_dead(const void *p) {  /* with the registry locked */
    size_t i;
    for (i = 0; i < DEAD_KEPT; ++i)
        if (dead[i] == p) return 1;
    return 0;
}

static Shim *find_live(const void *c) {  /* with the registry locked */
    size_t i;
    for (i = 0; i < n_live; ++i)
        if (live_instances[i] == c) return live_instances[i];
    return NULL;
}

static void fmt_message(char *buf, size_t n, const char *fn, const char *fmt, va_list ap) {
    int k = snprintf(buf, n, "%s refused: ", fn);
    if (k < 0) k = 0;
    if ((size_t)k < n) vsnprintf(buf + k, n - (size_t)k, fmt, ap);
}

/* a refusal of a live instance: fmi2Error with a message through its host's logger */
static fmi2Status refuse(Shim *s, const char *fn, const char *fmt, ...) {
    char buf[2048];
    va_list ap;
    va_start(ap, fmt);
    fmt_message(buf, sizeof(buf), fn, fmt, ap);
    va_end(ap);
    shim_logger(s, s->name, fmi2Error, "logStatusError", buf);
    s->error_logged = 0;
    return fmi2Error;
}

/* a refusal without a live instance to log through: the most recently instantiated
   live instance's logger (the same host, as a rule), else stderr */
static void refuse_unowned(const char *fn, const char *fmt, ...) {
    char buf[2048];
    Shim *via = NULL;
    fmi2CallbackFunctions host;
    char name[256];
    va_list ap;
    va_start(ap, fmt);
    fmt_message(buf, sizeof(buf), fn, fmt, ap);
    va_end(ap);
    pthread_mutex_lock(&registry);
    if (n_live) {
        via = live_instances[n_live - 1];
        host = via->host;
        snprintf(name, sizeof(name), "%s", via->name);
    }
    pthread_mutex_unlock(&registry);
    if (via && host.logger) {
        /* the message goes out as the format string: no '%' left in it */
        char *q;
        for (q = buf; *q; ++q)
            if (*q == '%') *q = '#';
        host.logger(host.componentEnvironment, name, fmi2Error, "logStatusError", buf);
    } else {
        fprintf(stderr, "PneumaticCylinder FMU: %s\n", buf);
        fflush(stderr);
    }
}

/* the live instance c, or NULL after logging why it is refused */
static Shim *instance(fmi2Component c, const char *fn) {
    Shim *s;
    int was_dead;
    if (!c) {
        refuse_unowned(fn, "the instance (fmi2Component) is NULL");
        return NULL;
    }
    pthread_mutex_lock(&registry);
    s = find_live(c);
    was_dead = s ? 0 : is_dead(c);
    pthread_mutex_unlock(&registry);
    if (!s) {
        if (was_dead)
            refuse_unowned(fn, "the instance %p was freed (fmi2FreeInstance)", c);
        else
            refuse_unowned(fn, "%p is not an instance of this FMU (not returned by its "
                           "fmi2Instantiate)", c);
        return NULL;
    }
    s->error_logged = 0;
    return s;
}

/* the live state st of instance s, or NULL after logging why it is refused */
static State *state_of(Shim *s, fmi2FMUstate st, const char *fn) {
    State *x;
    State *found = NULL;
    int other = 0, was_dead = 0;
    size_t i;
    if (!st) {
        refuse(s, fn, "the FMU state is NULL");
        return NULL;
    }
    pthread_mutex_lock(&registry);
    for (x = s->states; x; x = x->next)
        if ((void *)x == st) { found = x; break; }
    if (!found) {
        for (i = 0; i < n_live && !other; ++i)
            for (x = live_instances[i]->states; x; x = x->next)
                if ((void *)x == st) { other = 1; break; }
        was_dead = is_dead(st);
    }
    pthread_mutex_unlock(&registry);
    if (found) return found;
    if (other)
        refuse(s, fn, "the FMU state %p belongs to another instance (move a state between "
               "instances with fmi2SerializeFMUstate and fmi2DeSerializeFMUstate)", st);
    else if (was_dead)
        refuse(s, fn, "the FMU state %p was freed (fmi2FreeFMUstate)", st);
    else
        refuse(s, fn, "%p is not an FMU state of this instance (not returned by its "
               "fmi2GetFMUstate or fmi2DeSerializeFMUstate)", st);
    return NULL;
}

static State *new_state(Shim *s, fmi2FMUstate inner) {
    State *x = (State *)calloc(1, sizeof(State));
    if (!x) return NULL;
    x->magic = STATE_MAGIC;
    x->owner = s;
    x->inner = inner;
    pthread_mutex_lock(&registry);
    x->next = s->states;
    if (s->states) s->states->prev = x;
    s->states = x;
    pthread_mutex_unlock(&registry);
    return x;
}

/* pythonfmu's new state ``inner`` (returned with ``status``) handed to the host as
   ``*st``: into ``reuse`` (a live state of this instance the host asked to overwrite,
   its old contents freed) or a new block; on a failure ``inner`` is freed */
static fmi2Status adopt_state(Shim *s, const char *fn, fmi2Status status,
                              fmi2FMUstate inner, State *reuse, fmi2FMUstate *st) {
    State *x;
    if (status > fmi2Warning || !inner) {
        if (inner) p_fmi2FreeFMUstate(s->inner, &inner);
        return status > fmi2Warning ? status : refuse(s, fn, "pythonfmu returned no state");
    }
    if (reuse) {
        fmi2FMUstate old = reuse->inner;
        reuse->inner = inner;
        if (old) p_fmi2FreeFMUstate(s->inner, &old);
        return status;
    }
    x = new_state(s, inner);
    if (!x) {
        p_fmi2FreeFMUstate(s->inner, &inner);
        return refuse(s, fn, "out of memory");
    }
    *st = x;
    return status;
}

static void drop_state(Shim *s, State *x) {
    fmi2FMUstate inner = x->inner;
    pthread_mutex_lock(&registry);
    if (x->prev) x->prev->next = x->next;
    else s->states = x->next;
    if (x->next) x->next->prev = x->prev;
    x->magic = DEAD_MAGIC;
    x->inner = NULL;
    bury(x);
    pthread_mutex_unlock(&registry);
    if (inner) p_fmi2FreeFMUstate(s->inner, &inner);
}

#define LIVE(fn) Shim *s = instance(c, #fn); if (!s) return fmi2Error
#define FORWARD(fn, call) do { LIVE(fn); return finish(s, call); } while (0)
#define NEED(ptr, what) if (!(ptr)) return refuse(s, fn_, "%s is NULL", what)
#define NEED_N(ptr, what) if (n > 0 && !(ptr)) \
    return refuse(s, fn_, "%s is NULL with %zu values", what, n)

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

/* what fmi2Instantiate refuses before anything is loaded, or NULL */
static const char *instantiate_refusal(fmi2String name, fmi2Type type, fmi2String guid,
                                       fmi2String resources, char *why, size_t n) {
    if (!name) return "the instance name is NULL";
    if (type != fmi2CoSimulation) {
        snprintf(why, n, "fmuType = %d: this FMU is for co-simulation only (fmi2CoSimulation "
                 "= %d); it has no model exchange interface", (int)type, (int)fmi2CoSimulation);
        return why;
    }
    if (!guid) return "the GUID is NULL; expected the guid of modelDescription.xml (" FMU_GUID ")";
    if (strcmp(guid, FMU_GUID) != 0) {
        snprintf(why, n, "GUID '%.200s' is not this FMU's: expected '%s' (the guid of its "
                 "modelDescription.xml)", guid, FMU_GUID);
        return why;
    }
    if (!resources_usable(resources, why, n)) return why;
    return NULL;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Shim *s;
    char why[1200];
    const char *refused;
    const char *who = instanceName ? instanceName : "";
    if (!functions || !functions->logger) {
        fprintf(stderr, "PneumaticCylinder FMU: fmi2Instantiate failed: %s; FMI 2.0 requires "
                "the callback functions with a logger\n",
                functions ? "the callback functions have no logger" :
                "the callback functions are NULL");
        fflush(stderr);
        return NULL;
    }
    refused = instantiate_refusal(instanceName, fmuType, guid, resources, why, sizeof(why));
    if (!refused && !load_inner()) refused = load_error;
    if (refused) {
        /* the whole message as the format string, '%' doubled: hosts such as fmpy
           print the format string without formatting it */
        char msg[2600];
        size_t j = 0;
        const char *m;
        memcpy(msg, "fmi2Instantiate failed: ", 24);
        j = 24;
        for (m = refused; *m && j + 3 < sizeof(msg); ++m) {
            if (*m == '%') msg[j++] = '%';
            msg[j++] = *m;
        }
        msg[j] = 0;
        functions->logger(functions->componentEnvironment, who, fmi2Error, "logStatusError",
                          msg);
        return NULL;
    }
    pthread_mutex_lock(&registry);
    s = n_live < sizeof(live_instances) / sizeof(live_instances[0])
        ? (Shim *)calloc(1, sizeof(Shim)) : NULL;
    pthread_mutex_unlock(&registry);
    if (!s) {
        functions->logger(functions->componentEnvironment, who, fmi2Error, "logStatusError",
                          "fmi2Instantiate failed: out of memory or more than 4096 live "
                          "instances");
        return NULL;
    }
    s->magic = SHIM_MAGIC;
    s->host = *functions;
    s->mine = s->host;
    s->mine.logger = shim_logger;
    s->mine.componentEnvironment = s;
    s->host_logging = loggingOn ? 1 : 0;
    snprintf(s->name, sizeof(s->name), "%s", instanceName);
    s->inner = p_fmi2Instantiate(instanceName, fmuType, guid, resources, &s->mine, visible,
                                 fmi2True);
    if (!s->inner) {
        s->host.logger(s->host.componentEnvironment, s->name, fmi2Error, "logStatusError",
                       "fmi2Instantiate failed: pythonfmu could not create the slave "
                       "(see the message before; a non-Python host needs PYTHONHOME and "
                       "PYTHONPATH pointing at a Python with numpy and numba)");
        free(s);
        return NULL;
    }
    pthread_mutex_lock(&registry);
    live_instances[n_live++] = s;
    pthread_mutex_unlock(&registry);
    return s;
}

void fmi2FreeInstance(fmi2Component c) {
    Shim *s;
    size_t i;
    if (!c) return;  /* FMI 2.0: a NULL instance is ignored */
    s = instance(c, "fmi2FreeInstance");
    if (!s) return;
    while (s->states) drop_state(s, s->states);
    pthread_mutex_lock(&registry);
    for (i = 0; i < n_live; ++i)
        if (live_instances[i] == s) {
            memmove(live_instances + i, live_instances + i + 1,
                    (n_live - i - 1) * sizeof(live_instances[0]));
            --n_live;
            break;
        }
    pthread_mutex_unlock(&registry);
    p_fmi2FreeInstance(s->inner);
    pthread_mutex_lock(&registry);
    s->magic = DEAD_MAGIC;
    s->inner = NULL;
    bury(s);
    pthread_mutex_unlock(&registry);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[]) {
    static const char *fn_ = "fmi2SetDebugLogging";
    size_t i;
    LIVE(fmi2SetDebugLogging);
    NEED_N(categories, "the category array");
    for (i = 0; i < n; ++i)
        if (!categories[i]) return refuse(s, fn_, "category %zu of %zu is NULL", i, n);
    s->host_logging = on ? 1 : 0;  /* the inner instance keeps logging */
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDef, fmi2Real stop) {
    FORWARD(fmi2SetupExperiment,
            p_fmi2SetupExperiment(s->inner, tolDef, tol, start, stopDef, stop));
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    FORWARD(fmi2EnterInitializationMode, p_fmi2EnterInitializationMode(s->inner));
}
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    FORWARD(fmi2ExitInitializationMode, p_fmi2ExitInitializationMode(s->inner));
}
fmi2Status fmi2Terminate(fmi2Component c) { FORWARD(fmi2Terminate, p_fmi2Terminate(s->inner)); }
fmi2Status fmi2Reset(fmi2Component c) { FORWARD(fmi2Reset, p_fmi2Reset(s->inner)); }

#define GETSET(T, NAME, Q) \
fmi2Status NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, Q T value[]) { \
    static const char *fn_ = #NAME; \
    LIVE(NAME); \
    NEED_N(vr, "the value reference array"); \
    NEED_N(value, "the value array"); \
    return finish(s, p_##NAME(s->inner, vr, n, value)); }
GETSET(fmi2Real, fmi2GetReal, )
GETSET(fmi2Integer, fmi2GetInteger, )
GETSET(fmi2Boolean, fmi2GetBoolean, )
GETSET(fmi2String, fmi2GetString, )
GETSET(fmi2Real, fmi2SetReal, const)
GETSET(fmi2Integer, fmi2SetInteger, const)
GETSET(fmi2Boolean, fmi2SetBoolean, const)

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String value[]) {
    static const char *fn_ = "fmi2SetString";
    size_t i;
    LIVE(fmi2SetString);
    NEED_N(vr, "the value reference array");
    NEED_N(value, "the value array");
    for (i = 0; i < n; ++i)
        if (!value[i]) return refuse(s, fn_, "string %zu of %zu is NULL", i, n);
    return finish(s, p_fmi2SetString(s->inner, vr, n, value));
}

/* ---- FMU states ------------------------------------------------------------------
   A state is a State block around pythonfmu's (a Python object). */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st) {
    static const char *fn_ = "fmi2GetFMUstate";
    State *x = NULL;
    fmi2FMUstate inner = NULL;
    fmi2Status status;
    LIVE(fmi2GetFMUstate);
    NEED(st, "the pointer to the FMU state");
    /* FMI 2.0: a non-NULL *st is a state this instance handed out, to be overwritten */
    if (*st && !(x = state_of(s, *st, fn_))) return fmi2Error;
    status = finish(s, p_fmi2GetFMUstate(s->inner, &inner));
    return adopt_state(s, fn_, status, inner, x, st);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) {
    static const char *fn_ = "fmi2SetFMUstate";
    State *x;
    LIVE(fmi2SetFMUstate);
    x = state_of(s, st, fn_);
    if (!x) return fmi2Error;
    return finish(s, p_fmi2SetFMUstate(s->inner, x->inner));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st) {
    static const char *fn_ = "fmi2FreeFMUstate";
    State *x;
    LIVE(fmi2FreeFMUstate);
    if (!st || !*st) return fmi2OK;  /* FMI 2.0: a NULL state is ignored */
    x = state_of(s, *st, fn_);
    if (!x) return fmi2Error;
    drop_state(s, x);
    *st = NULL;
    return finish(s, fmi2OK);
}

/* Serialized form: STATE_HEADER bytes, then the slave's bytes (JSON):
   0..7 the magic "PCYLST\0\1", 8..15 the payload's length, 16..19 its CRC-32 (IEEE,
   zlib's), 20..23 zero; integers little-endian. fmi2DeSerializeFMUstate reads the
   header first and then exactly the length it names: bytes this FMU did not write,
   cut or edited are refused without reading past what the header claims. */
#define STATE_HEADER 24
static const unsigned char STATE_MAGIC_BYTES[8] = {'P', 'C', 'Y', 'L', 'S', 'T', 0, 1};

static uint32_t crc32_of(const unsigned char *p, size_t n) {
    static uint32_t table[256];
    static int ready = 0;
    uint32_t crc = 0xffffffffu;
    size_t i;
    if (!ready) {
        uint32_t k, j, v;
        for (k = 0; k < 256; ++k) {
            for (v = k, j = 0; j < 8; ++j) v = (v & 1) ? 0xedb88320u ^ (v >> 1) : v >> 1;
            table[k] = v;
        }
        ready = 1;
    }
    for (i = 0; i < n; ++i) crc = table[(crc ^ p[i]) & 0xff] ^ (crc >> 8);
    return crc ^ 0xffffffffu;
}

static void put_le(unsigned char *p, uint64_t v, int n) {
    int i;
    for (i = 0; i < n; ++i) p[i] = (unsigned char)(v >> (8 * i));
}

static uint64_t get_le(const unsigned char *p, int n) {
    uint64_t v = 0;
    int i;
    for (i = n - 1; i >= 0; --i) v = (v << 8) | p[i];
    return v;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *size) {
    static const char *fn_ = "fmi2SerializedFMUstateSize";
    State *x;
    size_t n = 0;
    fmi2Status status;
    LIVE(fmi2SerializedFMUstateSize);
    NEED(size, "the size pointer");
    x = state_of(s, st, fn_);
    if (!x) return fmi2Error;
    status = finish(s, p_fmi2SerializedFMUstateSize(s->inner, x->inner, &n));
    if (status <= fmi2Warning) *size = STATE_HEADER + n;
    return status;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte bytes[],
                                 size_t size) {
    static const char *fn_ = "fmi2SerializeFMUstate";
    State *x;
    size_t n = 0;
    fmi2Status status;
    unsigned char *out = (unsigned char *)bytes;
    LIVE(fmi2SerializeFMUstate);
    NEED(bytes, "the byte buffer");
    x = state_of(s, st, fn_);
    if (!x) return fmi2Error;
    status = finish(s, p_fmi2SerializedFMUstateSize(s->inner, x->inner, &n));
    if (status > fmi2Warning) return status;
    if (size != STATE_HEADER + n)
        return refuse(s, fn_, "size = %zu bytes, but the state serializes to %zu "
                      "(fmi2SerializedFMUstateSize)", size, STATE_HEADER + n);
    status = finish(s, p_fmi2SerializeFMUstate(s->inner, x->inner, bytes + STATE_HEADER, n));
    if (status > fmi2Warning) return status;
    memcpy(out, STATE_MAGIC_BYTES, 8);
    put_le(out + 8, n, 8);
    put_le(out + 16, crc32_of(out + STATE_HEADER, n), 4);
    put_le(out + 20, 0, 4);
    return status;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *st) {
    static const char *fn_ = "fmi2DeSerializeFMUstate";
    const unsigned char *in = (const unsigned char *)bytes;
    fmi2FMUstate inner = NULL;
    State *reuse = NULL;
    State *x;
    uint64_t n;
    fmi2Status status;
    char why[1024];
    LIVE(fmi2DeSerializeFMUstate);
    NEED(st, "the pointer to the FMU state");
    NEED(bytes, "the byte buffer");
    if (size < STATE_HEADER || memcmp(in, STATE_MAGIC_BYTES, 8) != 0)
        return refuse(s, fn_, "the bytes are not a serialized state of this FMU (%zu bytes "
                      "without its %d-byte header; serialize with fmi2SerializeFMUstate)",
                      size, STATE_HEADER);
    n = get_le(in + 8, 8);
    if (n != size - STATE_HEADER)
        return refuse(s, fn_, "size = %zu bytes, but the serialized state is %llu bytes "
                      "(its header); pass exactly the bytes fmi2SerializeFMUstate wrote",
                      size, (unsigned long long)(n + STATE_HEADER));
    if (get_le(in + 16, 4) != crc32_of(in + STATE_HEADER, (size_t)n) || get_le(in + 20, 4))
        return refuse(s, fn_, "the serialized state's checksum does not match: the bytes "
                      "were changed after fmi2SerializeFMUstate wrote them");
    /* a non-NULL *st is overwritten: reused if it is a live state of this instance */
    if (*st) {
        pthread_mutex_lock(&registry);
        for (x = s->states; x; x = x->next)
            if ((void *)x == *st) { reuse = x; break; }
        pthread_mutex_unlock(&registry);
    }
    status = p_fmi2DeSerializeFMUstate(s->inner, bytes + STATE_HEADER, (size_t)n, &inner);
    if (status <= fmi2Warning && inner && invalid_state_reason(inner, why, sizeof(why))) {
        p_fmi2FreeFMUstate(s->inner, &inner);
        s->error_logged = 0;
        shim_logger(s, s->name, fmi2Error, "logStatusError", why);
        return fmi2Error;
    }
    return adopt_state(s, fn_, finish(s, status), inner, reuse, st);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    static const char *fn_ = "fmi2GetDirectionalDerivative";
    LIVE(fmi2GetDirectionalDerivative);
    if ((nu && (!u || !dv)) || (nz && (!z || !dz)))
        return refuse(s, fn_, "a reference or value array is NULL with %zu unknowns and %zu "
                      "knowns", nz, nu);
    return finish(s, p_fmi2GetDirectionalDerivative(s->inner, u, nu, z, nz, dv, dz));
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    static const char *fn_ = "fmi2SetRealInputDerivatives";
    LIVE(fmi2SetRealInputDerivatives);
    NEED_N(vr, "the value reference array");
    NEED_N(order, "the order array");
    NEED_N(value, "the value array");
    return finish(s, p_fmi2SetRealInputDerivatives(s->inner, vr, n, order, value));
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[],
                                        fmi2Real value[]) {
    static const char *fn_ = "fmi2GetRealOutputDerivatives";
    LIVE(fmi2GetRealOutputDerivatives);
    NEED_N(vr, "the value reference array");
    NEED_N(order, "the order array");
    NEED_N(value, "the value array");
    return finish(s, p_fmi2GetRealOutputDerivatives(s->inner, vr, n, order, value));
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    FORWARD(fmi2DoStep, p_fmi2DoStep(s->inner, t, h, noSetPrior));
}
fmi2Status fmi2CancelStep(fmi2Component c) { FORWARD(fmi2CancelStep, p_fmi2CancelStep(s->inner)); }

#define STATUS(T, NAME) \
fmi2Status NAME(fmi2Component c, const fmi2StatusKind k, T *v) { \
    static const char *fn_ = #NAME; \
    LIVE(NAME); \
    NEED(v, "the value pointer"); \
    return finish(s, p_##NAME(s->inner, k, v)); }
STATUS(fmi2Status, fmi2GetStatus)
STATUS(fmi2Real, fmi2GetRealStatus)
STATUS(fmi2Integer, fmi2GetIntegerStatus)
STATUS(fmi2Boolean, fmi2GetBooleanStatus)
STATUS(fmi2String, fmi2GetStringStatus)
