/*
 * fmi2_status_shim.c - FMI 2.0 co-simulation front end for pythonfmu 0.7.0 FMUs.
 *
 * Why: pythonfmu's binary turns every Python exception into fmi2Fatal (after
 * which FMI allows no further use of the instance), and a do_step returning
 * False into fmi2Discard. A Python slave therefore cannot answer a bad input
 * or parameter with fmi2Error while staying usable. This shim makes that
 * possible:
 *
 *   binaries/linux64/<MODEL_NAME>.so            this shim (what the host loads)
 *   binaries/linux64/<MODEL_NAME>_pythonfmu.so  pythonfmu's libpythonfmu-export.so
 *
 * The shim exports the complete FMI 2.0 co-simulation API and forwards every
 * call to the inner library next to itself (found with dladdr, opened once with
 * RTLD_NOW | RTLD_LOCAL). The plain forwarders are generated at build time from fmpy's
 * fmi2FunctionTypes.h (build/shim.py fmi2_forwarders, included below as fmi2_forwarders.h,
 * never stored); the functions with rules of their own are written here. The inner instance is created with its own logger
 * callback (shim_logger, componentEnvironment = the shim's per-instance
 * ShimComponent) and always with loggingOn = fmi2True, because pythonfmu only
 * passes the messages of Fmi2Slave.log() on when logging is on.
 *
 * Rules:
 *   - A message of status fmi2Error or fmi2Fatal logged by the inner during a
 *     call marks that call as failed: an inner result of fmi2OK, fmi2Warning
 *     or fmi2Discard becomes fmi2Error (fmi2Fatal stays fmi2Fatal). So a slave
 *     fails a call with self.log(msg, Fmi2Status.error) and a normal return.
 *   - Messages reach the host logger if the host asked for logging
 *     (fmi2Instantiate / fmi2SetDebugLogging, including the category filter)
 *     or if their status is fmi2Warning or worse, whatever the host asked.
 *     fmi2SetDebugLogging only records the host's wish; inner logging stays on.
 *   - Every message carries a category declared in modelDescription.xml:
 *     pythonfmu's own messages (no category) get logStatus<Status> or logAll.
 *   - The host's logger receives the message text as its format argument with
 *     every '%' doubled, so a printf-style host logger prints it verbatim.
 *     The variadic arguments the shim logger receives are not used: pythonfmu
 *     passes finished text (from Python or C++ exceptions) as the "format"
 *     and no arguments, so formatting it with vsnprintf would read
 *     nonexistent arguments whenever the text contains a '%'.
 *
 * fmi2Instantiate checks its arguments before anything reaches pythonfmu
 * (whose own handling crashes the host on most legal resource URIs) and
 * returns NULL with a message (status fmi2Error) when:
 *   - instanceName is NULL or blank, fmuType is not fmi2CoSimulation, or
 *     fmuGUID differs from the GUID of this build (SHIM_MODEL_GUID, compiled
 *     in from modelDescription.xml);
 *   - fmuResourceLocation is NULL, empty, not a file URI, malformed (bad
 *     percent escape, %00, a query or fragment, a host other than localhost,
 *     a relative path) or names a folder that does not exist or does not hold
 *     this FMU's slave module.
 *   Accepted forms (RFC 3986 / FMI 2.0): file:///abs, file:/abs and
 *   file://localhost/abs, with percent escapes decoded as bytes (so %20, %25
 *   and UTF-8 sequences work; unescaped characters are taken as they are).
 *   pythonfmu is given the decoded plain form file:///abs. It strips
 *   "file://" and replaces every "%20" by a space, so a decoded path that
 *   itself contains "%20" (or is not UTF-8, which its Python call cannot
 *   take) is handed over as a symlink "resources" in a fresh private folder
 *   under $TMPDIR (or /tmp), removed again by fmi2FreeInstance.
 *   An error logged by the slave while it is being constructed (e.g. a
 *   missing numpy) makes fmi2Instantiate return NULL as well: the shim asks
 *   the new instance for zero String values, which delivers those messages.
 *
 * The state machine (fmu_runtime/fmi_states.py, generated into fmi2_states.h;
 * docs/design.md, section 15): every function first checks that the instance is in one of
 * the states its table entry allows; a call outside them returns fmi2Error with the message
 * "<function> is not allowed in <state> (allowed in: <states>)", changes nothing, and the
 * instance stays usable. A call that returns fmi2OK or fmi2Warning moves the instance to
 * the state its entry names (a failed call leaves it where it was: after a failed
 * fmi2ExitInitializationMode it is still in InitializationMode). FMU states are checked
 * against the ones this instance handed out (NULL, freed or foreign ones give fmi2Error)
 * and fmi2SetFMUstate restores the state machine's state recorded with them. Output
 * arguments (the status inquiries', the state size) are written on every return path.
 *
 * After fmi2Fatal the inner instance is never called again, not even by
 * fmi2FreeInstance: pythonfmu 0.7.0 releases the instance's Python objects
 * when it reports fmi2Fatal and releases them a second time when the instance
 * is freed, which corrupts the interpreter (a later, unrelated crash in the
 * garbage collector). The shim answers every later call with fmi2Fatal and a
 * message, and fmi2FreeInstance leaks the inner C++ object instead.
 *
 * Portability: the dl* functions and pthread_once are bound to their
 * GLIBC_2.2.5 versions (.symver below) and the shim links libdl.so.2 and
 * libpthread.so.0, their home before glibc 2.34 (build_fmus.SHIM_LIBS), so it
 * needs no symbol version newer than GLIBC_2.17 whatever glibc it is compiled
 * on (x86_64).
 *
 * A host without Python: before the inner library is opened, shim_python.h
 * brings up an interpreter (fmi2Instantiate returns NULL with a list of what it
 * tried if none is usable).
 *
 * Threading: FMI 2.0 forbids calling one instance from several threads at the
 * same time, and the inner logs synchronously, before its call returns. All
 * mutable state is per instance (ShimComponent). The only globals are the
 * inner library handle and its function pointers, written once under
 * pthread_once and read-only afterwards.
 *
 * Sources: this file (the instance, logging, the state checks, the life cycle, the step)
 * and the headers it includes, a file per concern: shim_*.h shared with the other FMI
 * version, fmi2_shim_*.h its own (docs/design.md, section 9, "The shims' sources").
 *
 * Build (done by build_fmus.py; the FMI headers are the ones shipped by fmpy; <generated>
 * holds fmi2_states.h, build/shim.py state_table_header):
 *   cc -shared -fPIC -O2 -fvisibility=hidden -I<fmpy>/c-code -I<generated> \
 *      '-DSHIM_MODEL_GUID="<guid>"' -o <MODEL_NAME>.so fmi2_status_shim.c \
 *      -l:libdl.so.2 -l:libpthread.so.0 (with --no-as-needed)
 */

#define _GNU_SOURCE /* dladdr */
#include <dirent.h>
#include <dlfcn.h>
#include <errno.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

#include "fmi2Functions.h"
#include "shim_common.h" /* shared with fmi3_status_shim.c */
#include "shim_python.h" /* a Python for a host without one */
#include "fmi2_states.h" /* generated from fmu_runtime/fmi_states.py (state_table_header) */

#ifndef SHIM_MODEL_GUID
#error "compile with -DSHIM_MODEL_GUID='\"<guid of modelDescription.xml>\"'"
#endif

#include "shim_glibc.h" /* dl* and pthread_once of GLIBC_2.2.5 */

/* Suffix that turns this library's file name into the inner library's. */
#define INNER_SUFFIX "_pythonfmu.so"

/* SHIM_INNER_FUNCTIONS: the FMI functions forwarded to the inner library, generated from
 * fmpy's fmi2FunctionTypes.h (build/shim.py fmi2_forwarders; never stored). Not in the list:
 * fmi2GetTypesPlatform and fmi2GetVersion (answered from the FMI 2.0 headers), fmi2SetDebugLogging
 * (recorded by the shim, never forwarded) and the Model Exchange functions. */
#include "fmi2_forwarders.h"

#define SHIM_NAME "fmi2_status_shim"
#define SHIM_FMI "fmi2"
#define SHIM_INNER_TYPE(name) fmi2##name##TYPE
#include "shim_inner_lib.h" /* inner_lib, load_inner */

typedef struct _object PyObject; /* Python's, opaque (the direct calls below) */

/* One FMU instance as seen by the host. */
typedef struct {
    fmi2Component inner;                   /* the pythonfmu instance */
    fmi2CallbackFunctions inner_callbacks; /* given to the inner; pythonfmu keeps
                                              the pointer, so it lives as long as
                                              the instance */
    fmi2CallbackLogger host_logger;        /* may be NULL: messages dropped */
    fmi2ComponentEnvironment host_environment;
    fmi2Boolean host_logging_on;
    size_t n_categories;                   /* 0: host logs all categories */
    char **categories;
    int error_logged;                      /* fmi2Error/fmi2Fatal logged in
                                              the current call */
    char *link_dir;                        /* private folder holding the
                                              "resources" symlink, or NULL */
    int dead;                              /* the inner returned fmi2Fatal */
    char *instance_name;                   /* for the direct calls' messages */
    PyObject *direct[4];                   /* the direct calls (below): the slave's
                                              set_real, get_real, do_step and
                                              log_queue, owned references; NULL:
                                              every call goes through pythonfmu */
    double last_successful_time;           /* fmi2LastSuccessfulTime and */
    int wants_to_terminate;                /* fmi2Terminated as pythonfmu keeps them
                                              (record_step, at every doStep) */
    unsigned state;                        /* the state machine's (SHIM_STATE_...) */
    StateRegistry saved;                   /* the FMU states handed out */
} ShimComponent;

static int host_wants_category(const ShimComponent *s, fmi2String category)
{
    return wants_category(s->host_logging_on, s->n_categories, s->categories, category);
}

/* Pass `text` to the host logger as a format string that prints verbatim. */
static void log_to_host(fmi2CallbackLogger logger, fmi2ComponentEnvironment env,
                        fmi2String instanceName, fmi2Status status,
                        fmi2String category, const char *text)
{
    size_t n_percent = 0;
    for (const char *p = text; *p; ++p)
        n_percent += (*p == '%');
    if (n_percent == 0) {
        logger(env, instanceName, status, category, text);
        return;
    }

    char *escaped = malloc(strlen(text) + n_percent + 1);
    if (escaped == NULL) {
        logger(env, instanceName, status, category,
               "(message dropped: out of memory while escaping '%%')");
        return;
    }
    char *q = escaped;
    for (const char *p = text; *p; ++p) {
        *q++ = *p;
        if (*p == '%')
            *q++ = '%';
    }
    *q = '\0';
    logger(env, instanceName, status, category, escaped);
    free(escaped);
}

/* The logger given to the inner instance (see the rules at the top). */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String instanceName,
                        fmi2Status status, fmi2String category,
                        fmi2String message, ...)
{
    ShimComponent *s = (ShimComponent *)env;
    int severe = status == fmi2Warning || status == fmi2Discard ||
                 status == fmi2Error || status == fmi2Fatal;

    if (status == fmi2Error || status == fmi2Fatal)
        s->error_logged = 1;
    if (s->host_logger == NULL || message == NULL)
        return;
    if (category == NULL || category[0] == '\0')
        category = status_category(status); /* pythonfmu's own (C++) messages */
    if (severe || host_wants_category(s, category))
        log_to_host(s->host_logger, s->host_environment, instanceName, status,
                    category, message);
}

static void free_categories(ShimComponent *s)
{
    free_category_list(&s->categories, &s->n_categories);
}

/* Start of a forwarded call: forget errors logged by earlier calls. */
static ShimComponent *begin_call(fmi2Component c)
{
    ShimComponent *s = (ShimComponent *)c;
    if (s != NULL)
        s->error_logged = 0;
    return s;
}

/* End of a forwarded call: an error logged during it makes it fail. */
static fmi2Status end_call(ShimComponent *s, fmi2Status status)
{
    return (fmi2Status)call_status(&s->dead, s->error_logged, status);
}

/* A call on an instance that had fmi2Fatal: refused (see the rules at the top). */
static fmi2Status refuse_dead(const ShimComponent *s, const char *function)
{
    char text[256];
    snprintf(text, sizeof text, "fmi2_status_shim: %s refused: this instance had a "
             "fatal error (fmi2Fatal) and can only be freed", function);
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, "", fmi2Fatal, "logStatusFatal",
                    text);
    return fmi2Fatal;
}

/* A call with nvr > 0 and a NULL array (pythonfmu would read through it): refused. */
static fmi2Status null_array(fmi2Component c, const char *function)
{
    ShimComponent *s = (ShimComponent *)c;
    if (s == NULL)
        return fmi2Error;
    char text[256];
    snprintf(text, sizeof text, "fmi2_status_shim: %s refused: nvr > 0 with a NULL value "
             "reference or value array", function);
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, s->instance_name, fmi2Error,
                    "logStatusError", text);
    return fmi2Error;
}

/* A call with a NULL `array` of `n` > 0 elements (pythonfmu would read through it): refused. */
static fmi2Status null_argument(const ShimComponent *s, const char *function, const char *array,
                                const char *count, size_t n)
{
    char text[256];
    snprintf(text, sizeof text, "fmi2_status_shim: %s refused: %s is NULL (%s = %zu)",
             function, array, count, n);
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, s->instance_name, fmi2Error,
                    "logStatusError", text);
    return fmi2Error;
}

/* A call outside the states its table entry allows (`allowed`): refused, nothing changes. */
static fmi2Status refuse_state(const ShimComponent *s, const char *function,
                               const char *allowed)
{
    char text[512];
    snprintf(text, sizeof text, "%s is not allowed in %s (allowed in: %s)", function,
             machine_state_name(s->state, shim_state_names, SHIM_N_MACHINE_STATES), allowed);
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, s->instance_name, fmi2Error,
                    "logStatusError", text);
    return fmi2Error;
}

/* The state check of FMI function `name` (a token, e.g. fmi2DoStep) on `s`. */
#define CHECK_STATE(s, name)                                                   \
    if (!(SHIM_MASK_##name##_CS & (s)->state))                                 \
        return refuse_state(s, #name, SHIM_ALLOWED_##name##_CS)

/* `status` of FMI function `name` on `s`, after its transition (if OK or Warning). */
#define MOVE(s, name, status)                                                  \
    ((fmi2Status)machine_move(&(s)->state, SHIM_TO_##name##_CS, (int)(status)))

/* The start of a call of FMI function `name` (a token) on instance `c`, as `s`: a NULL
 * instance gives fmi2Error, an instance that had fmi2Fatal is refused, a call outside
 * its states (fmi2_states.h) is refused. */
#define BEGIN_LIVE_CALL(s, c, name)                                            \
    ShimComponent *s = begin_call(c);                                          \
    if (s == NULL)                                                             \
        return fmi2Error;                                                      \
    if (s->dead)                                                               \
        return refuse_dead(s, #name);                                          \
    CHECK_STATE(s, name)

#include "fmi2_shim_forward.h" /* the plain forwarders */

#include "fmi2_shim_direct.h" /* fmi2SetReal, fmi2GetReal, fmi2DoStep without pythonfmu's C++ */

#include "fmi2_shim_uri.h" /* fmi2Instantiate's resource URI */

/* ---------------------------------------------------------------------------
 * Common functions
 * ------------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                               size_t nCategories, const fmi2String categories[])
{
    ShimComponent *s = (ShimComponent *)c;
    if (s == NULL)
        return fmi2Error;
    CHECK_STATE(s, fmi2SetDebugLogging);

    char **copy = NULL;
    if (copy_categories(nCategories, categories, &copy) != 0)
        return fmi2Error;
    free_categories(s);
    s->categories = copy;
    s->n_categories = nCategories;
    s->host_logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                              fmi2String fmuGUID, fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    if (instanceName == NULL || instanceName[strspn(instanceName, " \t\r\n")] == '\0') {
        instantiate_error(functions, instanceName, "fmi2Instantiate: instanceName is %s; "
                          "FMI 2.0 requires a non-empty name",
                          instanceName == NULL ? "NULL" : "blank");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        instantiate_error(functions, instanceName, "fmi2Instantiate: fmuType %d is not "
                          "supported; this FMU is for co-simulation only (fmi2CoSimulation)",
                          (int)fmuType);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, SHIM_MODEL_GUID) != 0) {
        instantiate_error(functions, instanceName, "fmi2Instantiate: fmuGUID '%s' does not "
                          "match the GUID of this FMU's modelDescription.xml, '%s' (was "
                          "modelDescription.xml taken from another build?)",
                          fmuGUID == NULL ? "(NULL)" : fmuGUID, SHIM_MODEL_GUID);
        return NULL;
    }
    char path[SHIM_PATH_MAX], why[2 * SHIM_PATH_MAX];
    if (resource_path(fmuResourceLocation, path, sizeof path, why, sizeof why) != 0) {
        instantiate_error(functions, instanceName, "fmi2Instantiate: %s", why);
        return NULL;
    }

    int python = shim_python_ensure(path, why, sizeof why); /* see shim_python.h */
    if (python != 0 && functions != NULL && functions->logger != NULL)
        log_to_host(functions->logger, functions->componentEnvironment, instanceName,
                    python < 0 ? fmi2Error : fmi2Warning,
                    python < 0 ? "logStatusError" : "logStatusWarning", why);
    if (python < 0)
        return NULL;

    pthread_once(&inner_lib_once, load_inner);
    if (inner_lib.handle == NULL) {
        if (functions != NULL && functions->logger != NULL)
            log_to_host(functions->logger, functions->componentEnvironment,
                        instanceName, fmi2Fatal, "logStatusFatal", inner_lib.error);
        return NULL;
    }

    ShimComponent *s = calloc(1, sizeof *s);
    if (s == NULL) {
        instantiate_error(functions, instanceName, "fmi2_status_shim: out of memory");
        return NULL;
    }
    char location[SHIM_PATH_MAX + 16];
    if (pythonfmu_location(s, path, location, sizeof location, why, sizeof why) != 0) {
        instantiate_error(functions, instanceName, "fmi2Instantiate: %s", why);
        free(s);
        return NULL;
    }
    if (functions != NULL) {
        s->host_logger = functions->logger;
        s->host_environment = functions->componentEnvironment;
        s->inner_callbacks.allocateMemory = functions->allocateMemory;
        s->inner_callbacks.freeMemory = functions->freeMemory;
    }
    s->host_logging_on = loggingOn;
    s->inner_callbacks.logger = shim_logger;
    s->inner_callbacks.stepFinished = NULL; /* no asynchronous doStep */
    s->inner_callbacks.componentEnvironment = s;

    s->inner = inner_lib.Instantiate(instanceName, fmuType, fmuGUID, location,
                                     &s->inner_callbacks, visible, fmi2True);
    if (s->inner != NULL) {
        /* Deliver what the slave logged while being constructed (pythonfmu
         * passes messages on only at the end of a call): an error fails here. */
        s->error_logged = 0;
        fmi2Status status = inner_lib.GetString(s->inner, NULL, 0, NULL);
        if (s->error_logged || status > fmi2Warning) {
            if (status != fmi2Fatal) /* after fmi2Fatal: leak, never free twice */
                inner_lib.FreeInstance(s->inner);
            s->inner = NULL;
        }
        s->error_logged = 0;
    }
    if (s->inner != NULL) {
        s->state = SHIM_STATE_Instantiated;
        s->last_successful_time = __builtin_nan(""); /* as pythonfmu starts */
        s->instance_name = strdup(instanceName);
        if (s->instance_name == NULL) {
            inner_lib.FreeInstance(s->inner);
            s->inner = NULL;
        }
    }
    if (s->inner == NULL) {
        remove_link(s);
        free(s);
        return NULL;
    }
    direct_acquire(s);
    return s;
}

void fmi2FreeInstance(fmi2Component c)
{
    ShimComponent *s = (ShimComponent *)c;
    if (s == NULL || !(SHIM_MASK_fmi2FreeInstance_CS & s->state)) /* (allowed in every state) */
        return;
    direct_release(s);
    registry_free(&s->saved);
    if (!s->dead)
        inner_lib.FreeInstance(s->inner);
    free(s->instance_name);
    remove_link(s);
    free_categories(s);
    free(s);
}





fmi2Status fmi2Reset(fmi2Component c)
{
    BEGIN_LIVE_CALL(s, c, fmi2Reset);
    fmi2Status status = MOVE(s, fmi2Reset, end_call(s, inner_lib.Reset(s->inner)));
    if (s->dead)
        direct_release(s);
    else
        direct_acquire(s); /* pythonfmu has constructed the slave again */
    return status;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[],
                       size_t nvr, fmi2Real value[])
{
    FORWARD_DIRECT(GetReal, direct_get_real, c, vr, nvr, value);
}




fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[],
                       size_t nvr, const fmi2Real value[])
{
    FORWARD_DIRECT(SetReal, direct_set_real, c, vr, nvr, value);
}




#include "fmi2_shim_state.h" /* FMU states: get, set, free, serialize */

/* ---------------------------------------------------------------------------
 * Co-simulation functions
 * ------------------------------------------------------------------------- */



fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    BEGIN_LIVE_CALL(s, c, fmi2DoStep);
    if (s->direct[0] != NULL)
        return end_call(s, direct_do_step(s, currentCommunicationPoint, communicationStepSize));
    return end_call(s, record_step(s, inner_lib.DoStep(s->inner, currentCommunicationPoint,
                                                       communicationStepSize,
                                                       noSetFMUStatePriorToCurrentPoint),
                                   currentCommunicationPoint, communicationStepSize));
}


/* The status inquiries write *value on every return path: a defined value first (OK,
 * 0, fmi2False, ""), then what the shim or the inner answers. */
#define STATUS_INQUIRY(name, c, kind, value, preset)                           \
    do {                                                                       \
        if ((value) != NULL)                                                   \
            *(value) = (preset);                                               \
        BEGIN_LIVE_CALL(s_, c, fmi2##name);                                    \
        if ((value) == NULL)                                                   \
            return shim_error(s_, "fmi2" #name " refused: value is NULL");     \
        SHIM_ANSWER                                                            \
        return end_call(s_, inner_lib.name(s_->inner, kind, value));           \
    } while (0)

#define SHIM_ANSWER
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s,
                         fmi2Status *value)
{
    STATUS_INQUIRY(GetStatus, c, s, value, fmi2OK);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Integer *value)
{
    STATUS_INQUIRY(GetIntegerStatus, c, s, value, 0);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                               fmi2String *value)
{
    STATUS_INQUIRY(GetStringStatus, c, s, value, "");
}
#undef SHIM_ANSWER

#define SHIM_ANSWER                                                            \
    if (s == fmi2LastSuccessfulTime) {                                         \
        *value = s_->last_successful_time;                                     \
        return fmi2OK;                                                         \
    }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s,
                             fmi2Real *value)
{
    STATUS_INQUIRY(GetRealStatus, c, s, value, 0.0);
}
#undef SHIM_ANSWER

#define SHIM_ANSWER                                                            \
    if (s == fmi2Terminated) {                                                 \
        *value = s_->wants_to_terminate ? fmi2True : fmi2False;                \
        return fmi2OK;                                                         \
    }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Boolean *value)
{
    STATUS_INQUIRY(GetBooleanStatus, c, s, value, fmi2False);
}
#undef SHIM_ANSWER
