/* A strict FMI 2.0 host for the tests: its logger builds strings from every argument
   (strlen on the category and instance name crash on NULL, as some hosts do) and
   fmi2Instantiate must return NULL or an instance, never abort.

   Usage: c_host_strict BINARY RESOURCE_URI GUID [contract]
   Without "contract": instantiate and free once; exit 4 = instantiate returned NULL.
   With "contract": every case of the FMI 2.0 C contract the FMU must refuse (each
   pointer argument NULL in turn, NULL/foreign/freed instances and states, size
   mismatches, a wrong GUID, model exchange). Each case prints one line to stdout:
     CASE <name> status=<returned status> logged=<error messages logged during it>
   A crash ends the process (the driver sees the signal and the last case started,
   which is printed to stderr before the call). */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

static int errors_logged = 0;

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                   fmi2String m, ...) {
    va_list ap;
    (void)e;
    if (s >= fmi2Error) ++errors_logged;
    fprintf(stderr, "[%d] (%zu:%zu) ", (int)s, strlen(n), strlen(c));
    va_start(ap, m);
    vfprintf(stderr, m, ap);
    va_end(ap);
    fprintf(stderr, "\n");
}

static void *lib;
#define F(name) ((name##TYPE *)sym(#name))
static void *sym(const char *name) {
    void *p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "missing %s\n", name); _Exit(3); }
    return p;
}

static const char *current = "";
static void start(const char *name) {
    current = name;
    errors_logged = 0;
    fprintf(stderr, "START %s\n", name);
    fflush(stderr);
}
static void done(int status) {
    printf("CASE %s status=%d logged=%d\n", current, status, errors_logged);
    fflush(stdout);
}
/* a case whose call returns a status */
#define CASE(name, call) do { start(name); done((int)(call)); } while (0)

static fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
static const char *uri, *guid;

static fmi2Component make(const char *name) {
    fmi2Component c = F(fmi2Instantiate)(name, fmi2CoSimulation, guid, uri, &cb, fmi2False,
                                         fmi2False);
    if (!c) { fprintf(stderr, "instantiate %s failed\n", name); _Exit(5); }
    return c;
}

static void ready(fmi2Component c) {
    if (F(fmi2SetupExperiment)(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK ||
        F(fmi2EnterInitializationMode)(c) != fmi2OK ||
        F(fmi2ExitInitializationMode)(c) != fmi2OK) {
        fprintf(stderr, "initialization failed\n");
        _Exit(6);
    }
}

/* an instantiate case: prints status=0 for an instance (then freed), 3 for NULL */
static void inst_case(const char *name, fmi2String iname, fmi2Type type, fmi2String g,
                      fmi2String res, const fmi2CallbackFunctions *f) {
    fmi2Component c;
    start(name);
    c = F(fmi2Instantiate)(iname, type, g, res, f, fmi2False, fmi2False);
    done(c ? 0 : 3);
    if (c) F(fmi2FreeInstance)(c);
}

static int contract(void) {
    fmi2Component c, other, freed;
    fmi2FMUstate st = NULL, st2 = NULL, other_st = NULL, dead = NULL, back = NULL;
    fmi2ValueReference vr[1] = {0};
    fmi2Real r[1];
    fmi2Integer i[1];
    fmi2Boolean b[1];
    fmi2String s[1] = {"x"};
    fmi2String nulls[1] = {NULL};
    fmi2Integer order[1] = {1};
    fmi2Status status;
    fmi2Real rs;
    fmi2Integer is;
    fmi2Boolean bs;
    fmi2String ss;
    size_t size = 0;
    fmi2Byte *bytes;
    static int foreign_block[64];
    void *foreign = foreign_block;
    fmi2CallbackFunctions no_logger = {NULL, calloc, free, NULL, NULL};
    char wrong_guid[256];

    /* -- no instance yet: there is no logger, the message goes to stderr -- */
    CASE("nolive_dostep_null_instance", F(fmi2DoStep)(NULL, 0.0, 1e-3, fmi2True));
    CASE("nolive_getreal_foreign_instance", F(fmi2GetReal)(foreign, vr, 1, r));

    /* -- fmi2Instantiate -- */
    inst_case("instantiate_null_name", NULL, fmi2CoSimulation, guid, uri, &cb);
    inst_case("instantiate_null_guid", "x", fmi2CoSimulation, NULL, uri, &cb);
    snprintf(wrong_guid, sizeof(wrong_guid), "%s0", guid);
    inst_case("instantiate_wrong_guid", "x", fmi2CoSimulation, wrong_guid, uri, &cb);
    inst_case("instantiate_empty_guid", "x", fmi2CoSimulation, "", uri, &cb);
    inst_case("instantiate_model_exchange", "x", fmi2ModelExchange, guid, uri, &cb);
    inst_case("instantiate_bad_type", "x", (fmi2Type)7, guid, uri, &cb);
    inst_case("instantiate_null_resources", "x", fmi2CoSimulation, guid, NULL, &cb);
    /* no logger to report through: these two write to stderr (logged=0 expected) */
    inst_case("instantiate_null_functions", "x", fmi2CoSimulation, guid, uri, NULL);
    inst_case("instantiate_null_logger", "x", fmi2CoSimulation, guid, uri, &no_logger);

    c = make("strict");
    other = make("other");
    freed = make("freed");
    F(fmi2FreeInstance)(freed);
    ready(c);
    ready(other);

    /* -- the instance argument: NULL, foreign, freed, for every function -- */
#define BAD_INSTANCE(tag, h) \
    CASE("setup_" tag, F(fmi2SetupExperiment)(h, fmi2False, 0.0, 0.0, fmi2False, 0.0)); \
    CASE("enter_" tag, F(fmi2EnterInitializationMode)(h)); \
    CASE("exit_" tag, F(fmi2ExitInitializationMode)(h)); \
    CASE("terminate_" tag, F(fmi2Terminate)(h)); \
    CASE("reset_" tag, F(fmi2Reset)(h)); \
    CASE("debug_" tag, F(fmi2SetDebugLogging)(h, fmi2True, 0, NULL)); \
    CASE("getreal_" tag, F(fmi2GetReal)(h, vr, 1, r)); \
    CASE("getinteger_" tag, F(fmi2GetInteger)(h, vr, 1, i)); \
    CASE("getboolean_" tag, F(fmi2GetBoolean)(h, vr, 1, b)); \
    CASE("getstring_" tag, F(fmi2GetString)(h, vr, 1, s)); \
    CASE("setreal_" tag, F(fmi2SetReal)(h, vr, 1, r)); \
    CASE("setinteger_" tag, F(fmi2SetInteger)(h, vr, 1, i)); \
    CASE("setboolean_" tag, F(fmi2SetBoolean)(h, vr, 1, b)); \
    CASE("setstring_" tag, F(fmi2SetString)(h, vr, 1, s)); \
    CASE("getstate_" tag, F(fmi2GetFMUstate)(h, &back)); \
    CASE("setstate_" tag, F(fmi2SetFMUstate)(h, st)); \
    CASE("freestate_" tag, F(fmi2FreeFMUstate)(h, &st)); \
    CASE("statesize_" tag, F(fmi2SerializedFMUstateSize)(h, st, &size)); \
    CASE("serialize_" tag, F(fmi2SerializeFMUstate)(h, st, (fmi2Byte *)r, 8)); \
    CASE("deserialize_" tag, F(fmi2DeSerializeFMUstate)(h, (fmi2Byte *)r, 8, &back)); \
    CASE("dirder_" tag, F(fmi2GetDirectionalDerivative)(h, vr, 1, vr, 1, r, r)); \
    CASE("setinder_" tag, F(fmi2SetRealInputDerivatives)(h, vr, 1, order, r)); \
    CASE("getoutder_" tag, F(fmi2GetRealOutputDerivatives)(h, vr, 1, order, r)); \
    CASE("dostep_" tag, F(fmi2DoStep)(h, 0.0, 1e-3, fmi2True)); \
    CASE("cancel_" tag, F(fmi2CancelStep)(h)); \
    CASE("status_" tag, F(fmi2GetStatus)(h, fmi2DoStepStatus, &status)); \
    CASE("realstatus_" tag, F(fmi2GetRealStatus)(h, fmi2LastSuccessfulTime, &rs)); \
    CASE("integerstatus_" tag, F(fmi2GetIntegerStatus)(h, fmi2DoStepStatus, &is)); \
    CASE("booleanstatus_" tag, F(fmi2GetBooleanStatus)(h, fmi2Terminated, &bs)); \
    CASE("stringstatus_" tag, F(fmi2GetStringStatus)(h, fmi2PendingStatus, &ss));

    if (F(fmi2GetFMUstate)(c, &st) != fmi2OK || !st) { fprintf(stderr, "no state\n"); return 7; }
    BAD_INSTANCE("null_instance", NULL)
    BAD_INSTANCE("foreign_instance", (fmi2Component)foreign)
    BAD_INSTANCE("freed_instance", freed)
    start("free_foreign_instance");  /* void: must log and return */
    F(fmi2FreeInstance)((fmi2Component)foreign);
    done(errors_logged ? 3 : 0);
    start("free_freed_instance");
    F(fmi2FreeInstance)(freed);
    done(errors_logged ? 3 : 0);

    /* -- each pointer argument NULL in turn, on a live instance -- */
    CASE("debug_null_categories", F(fmi2SetDebugLogging)(c, fmi2True, 1, NULL));
    CASE("debug_null_category", F(fmi2SetDebugLogging)(c, fmi2True, 1, nulls));
    CASE("getreal_null_vr", F(fmi2GetReal)(c, NULL, 1, r));
    CASE("getreal_null_values", F(fmi2GetReal)(c, vr, 1, NULL));
    CASE("getinteger_null_vr", F(fmi2GetInteger)(c, NULL, 1, i));
    CASE("getinteger_null_values", F(fmi2GetInteger)(c, vr, 1, NULL));
    CASE("getboolean_null_vr", F(fmi2GetBoolean)(c, NULL, 1, b));
    CASE("getboolean_null_values", F(fmi2GetBoolean)(c, vr, 1, NULL));
    CASE("getstring_null_vr", F(fmi2GetString)(c, NULL, 1, s));
    CASE("getstring_null_values", F(fmi2GetString)(c, vr, 1, NULL));
    CASE("setreal_null_vr", F(fmi2SetReal)(c, NULL, 1, r));
    CASE("setreal_null_values", F(fmi2SetReal)(c, vr, 1, NULL));
    CASE("setinteger_null_vr", F(fmi2SetInteger)(c, NULL, 1, i));
    CASE("setinteger_null_values", F(fmi2SetInteger)(c, vr, 1, NULL));
    CASE("setboolean_null_vr", F(fmi2SetBoolean)(c, NULL, 1, b));
    CASE("setboolean_null_values", F(fmi2SetBoolean)(c, vr, 1, NULL));
    CASE("setstring_null_vr", F(fmi2SetString)(c, NULL, 1, s));
    CASE("setstring_null_values", F(fmi2SetString)(c, vr, 1, NULL));
    CASE("setstring_null_string", F(fmi2SetString)(c, vr, 1, nulls));
    CASE("getstate_null", F(fmi2GetFMUstate)(c, NULL));
    CASE("setstate_null", F(fmi2SetFMUstate)(c, NULL));
    CASE("statesize_null_state", F(fmi2SerializedFMUstateSize)(c, NULL, &size));
    CASE("statesize_null_size", F(fmi2SerializedFMUstateSize)(c, st, NULL));
    CASE("serialize_null_state", F(fmi2SerializeFMUstate)(c, NULL, (fmi2Byte *)r, 8));
    CASE("serialize_null_bytes", F(fmi2SerializeFMUstate)(c, st, NULL, 8));
    CASE("deserialize_null_bytes", F(fmi2DeSerializeFMUstate)(c, NULL, 8, &back));
    CASE("deserialize_null_state", F(fmi2DeSerializeFMUstate)(c, (fmi2Byte *)r, 8, NULL));
    CASE("dirder_null_u", F(fmi2GetDirectionalDerivative)(c, NULL, 1, vr, 1, r, r));
    CASE("dirder_null_dz", F(fmi2GetDirectionalDerivative)(c, vr, 1, vr, 1, r, NULL));
    CASE("setinder_null_order", F(fmi2SetRealInputDerivatives)(c, vr, 1, NULL, r));
    CASE("getoutder_null_values", F(fmi2GetRealOutputDerivatives)(c, vr, 1, order, NULL));
    CASE("status_null", F(fmi2GetStatus)(c, fmi2DoStepStatus, NULL));
    CASE("realstatus_null", F(fmi2GetRealStatus)(c, fmi2LastSuccessfulTime, NULL));
    CASE("integerstatus_null", F(fmi2GetIntegerStatus)(c, fmi2DoStepStatus, NULL));
    CASE("booleanstatus_null", F(fmi2GetBooleanStatus)(c, fmi2Terminated, NULL));
    CASE("stringstatus_null", F(fmi2GetStringStatus)(c, fmi2PendingStatus, NULL));

    /* -- documented no-ops (fmi2OK, nothing logged) -- */
    CASE("ok_freestate_null_pointer", F(fmi2FreeFMUstate)(c, NULL));
    back = NULL;
    CASE("ok_freestate_null_state", F(fmi2FreeFMUstate)(c, &back));
    CASE("ok_getreal_zero_null", F(fmi2GetReal)(c, NULL, 0, NULL));
    start("ok_free_null_instance");
    F(fmi2FreeInstance)(NULL);
    done(errors_logged ? 3 : 0);

    /* -- states: foreign, freed, freed twice, another instance's -- */
    back = foreign;
    CASE("getstate_foreign_in", F(fmi2GetFMUstate)(c, &back));
    CASE("setstate_foreign", F(fmi2SetFMUstate)(c, foreign));
    back = foreign;
    CASE("freestate_foreign", F(fmi2FreeFMUstate)(c, &back));
    CASE("statesize_foreign", F(fmi2SerializedFMUstateSize)(c, foreign, &size));
    CASE("serialize_foreign", F(fmi2SerializeFMUstate)(c, foreign, (fmi2Byte *)r, 8));
    if (F(fmi2GetFMUstate)(c, &dead) != fmi2OK) return 7;
    back = dead;
    if (F(fmi2FreeFMUstate)(c, &back) != fmi2OK || back) return 7;
    CASE("setstate_freed", F(fmi2SetFMUstate)(c, dead));
    back = dead;
    CASE("freestate_twice", F(fmi2FreeFMUstate)(c, &back));
    back = dead;
    CASE("getstate_freed_in", F(fmi2GetFMUstate)(c, &back));
    CASE("statesize_freed", F(fmi2SerializedFMUstateSize)(c, dead, &size));
    CASE("serialize_freed", F(fmi2SerializeFMUstate)(c, dead, (fmi2Byte *)r, 8));
    if (F(fmi2GetFMUstate)(other, &other_st) != fmi2OK) return 7;
    CASE("setstate_other_instance", F(fmi2SetFMUstate)(c, other_st));
    back = other_st;
    CASE("freestate_other_instance", F(fmi2FreeFMUstate)(c, &back));

    /* -- serialized bytes: size mismatches, foreign and edited bytes -- */
    if (F(fmi2SerializedFMUstateSize)(c, st, &size) != fmi2OK || size < 32) return 7;
    bytes = (fmi2Byte *)calloc(1, size + 64);
    CASE("serialize_small_size", F(fmi2SerializeFMUstate)(c, st, bytes, size - 1));
    CASE("serialize_large_size", F(fmi2SerializeFMUstate)(c, st, bytes, size + 1));
    if (F(fmi2SerializeFMUstate)(c, st, bytes, size) != fmi2OK) return 7;
    CASE("deserialize_larger_size", F(fmi2DeSerializeFMUstate)(c, bytes, size + 64, &back));
    CASE("deserialize_huge_size",
         F(fmi2DeSerializeFMUstate)(c, bytes, (size_t)1 << 40, &back));
    CASE("deserialize_short", F(fmi2DeSerializeFMUstate)(c, bytes, size - 1, &back));
    CASE("deserialize_header_only", F(fmi2DeSerializeFMUstate)(c, bytes, 24, &back));
    CASE("deserialize_zero", F(fmi2DeSerializeFMUstate)(c, bytes, 0, &back));
    CASE("deserialize_foreign_bytes",
         F(fmi2DeSerializeFMUstate)(c, (const fmi2Byte *)foreign_block, sizeof(foreign_block),
                                    &back));
    bytes[size - 2] ^= 1;
    CASE("deserialize_edited", F(fmi2DeSerializeFMUstate)(c, bytes, size, &back));
    bytes[size - 2] ^= 1;
    bytes[9] ^= 0x40;  /* the length field */
    CASE("deserialize_wrong_length", F(fmi2DeSerializeFMUstate)(c, bytes, size, &back));
    bytes[9] ^= 0x40;

    /* -- the instance still works: a round trip restores and steps -- */
    back = NULL;
    if (F(fmi2DeSerializeFMUstate)(c, bytes, size, &back) != fmi2OK || !back) return 8;
    if (F(fmi2SetFMUstate)(c, back) != fmi2OK) return 8;
    st2 = back;  /* a live state given to fmi2GetFMUstate is overwritten in place */
    if (F(fmi2GetFMUstate)(c, &st2) != fmi2OK || st2 != back) return 8;
    st2 = back;  /* deserializing into a live state overwrites it in place */
    if (F(fmi2DeSerializeFMUstate)(c, bytes, size, &st2) != fmi2OK || st2 != back) return 8;
    if (F(fmi2SetFMUstate)(c, back) != fmi2OK) return 8;
    if (F(fmi2DoStep)(c, 0.0, 1e-3, fmi2True) != fmi2OK) return 8;
    if (F(fmi2GetBoolean)(c, vr, 1, b) != fmi2OK) return 8;
    st2 = back;
    if (F(fmi2FreeFMUstate)(c, &st2) != fmi2OK || st2) return 8;
    free(bytes);
    printf("ROUNDTRIP ok\n");

    /* freeing an instance frees its states: they are refused afterwards */
    F(fmi2FreeInstance)(other);
    CASE("setstate_of_freed_instance", F(fmi2SetFMUstate)(c, other_st));
    F(fmi2FreeFMUstate)(c, &st);
    F(fmi2FreeInstance)(c);
    printf("END\n");
    fflush(stdout);
    return 0;
}

int main(int argc, char **argv) {
    fmi2Component c;
    if (argc != 4 && argc != 5) return 2;
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    uri = argv[2];
    guid = argv[3];
    if (argc == 5 && strcmp(argv[4], "contract") == 0) {
        int rc = contract();
        fflush(stdout);
        fflush(stderr);
        _Exit(rc);
    }
    c = F(fmi2Instantiate)("strict", fmi2CoSimulation, guid, uri, &cb, fmi2False, fmi2False);
    fflush(stderr);
    if (!c) _Exit(4);
    F(fmi2FreeInstance)(c);
    _Exit(0);
}
