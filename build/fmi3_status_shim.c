/*
 * fmi3_status_shim.c - FMI 3.0 front end for pythonfmu3 0.3.4 FMUs
 * (docs/design.md, section 11; the FMI 2.0 counterpart is fmi2_status_shim.c).
 *
 * Why: pythonfmu3's binary turns every Python exception into fmi3Fatal and then
 * releases the instance's Python object without forgetting it (a later call
 * segfaults), and a Python slave cannot return fmi3Error from a setter, getter,
 * exitInitializationMode, the Model Exchange callbacks or the FMU-state functions:
 * a message logged with status error leaves the call at fmi3OK. It also aborts the
 * process in the functions it does not implement (Float32, Int8, ..., Clock, ...),
 * calls a NULL logger, drops the startTime of fmi3EnterInitializationMode, and
 * trusts every count and pointer a host passes. This shim makes the FMU behave:
 *
 *   binaries/x86_64-linux/<MODEL_NAME>.so             this shim (what the host loads)
 *   binaries/x86_64-linux/<MODEL_NAME>_pythonfmu3.so  pythonfmu3's library
 *
 * It exports the complete FMI 3.0 API. The plain forwarders are generated at build
 * time from fmpy's fmi3FunctionTypes.h (build_fmus.fmi3_forwarders, included below as
 * fmi3_forwarders.h, never stored); the functions with rules of their own are here.
 * The inner library next to the shim is opened once (dladdr, RTLD_NOW | RTLD_LOCAL).
 * The inner instance always gets the shim's logger (instanceEnvironment = the shim's
 * per-instance ShimInstance) and loggingOn = fmi3True.
 *
 * Rules:
 *   - A message of status fmi3Error or fmi3Fatal logged by the inner during a call
 *     marks that call as failed: an inner fmi3OK, fmi3Warning or fmi3Discard becomes
 *     fmi3Error (fmi3Fatal stays fmi3Fatal). So a slave fails a call with
 *     self.log(msg, Fmi3Status.error) and a normal return, and stays usable.
 *   - Messages reach the host's logger (if it gave one: NULL is allowed and harmless)
 *     if the host asked for logging (instantiate / fmi3SetDebugLogging, with the
 *     category filter) or if their status is fmi3Warning or worse, whatever it asked.
 *     Messages without a category (pythonfmu3's own) get logStatus<Status> or logAll.
 *   - After an inner fmi3Fatal the inner instance is never called again, not even by
 *     fmi3FreeInstance (which leaks it: pythonfmu3 has already released its Python
 *     object); every later call is answered with fmi3Fatal and a message.
 *   - Functions pythonfmu3 does not implement answer fmi3Error with a message;
 *     fmi3InstantiateScheduledExecution returns NULL with a message.
 *   - Counts and pointers are checked before the inner sees them: nValues must equal
 *     nValueReferences (the variables are scalars), nContinuousStates and
 *     nEventIndicators must be the model's, arrays with a non-zero count and output
 *     pointers must not be NULL; otherwise fmi3Error with a message.
 *   - fmi3EnterInitializationMode hands startTime to the slave with an
 *     fmi3SetFloat64 of the value reference SHIM_START_TIME_VR (compiled in from the
 *     package's pythonfmu_compat.START_TIME_VR; no variable of modelDescription.xml),
 *     then forwards the call. fmi3DoStep sets the output flags it cannot rely on the
 *     inner to write (eventHandlingNeeded, earlyReturn, terminateSimulation) to
 *     fmi3False first. fmi3GetFMUState frees the state a host passes for reuse.
 *   - The state machine (fmu_runtime/fmi_states.py, generated into fmi3_states.h;
 *     docs/design.md, section 15): every function first checks that the instance is in
 *     one of the states its table entry allows for the instance's kind (Co-Simulation or
 *     Model Exchange); a call outside them returns fmi3Error with the message
 *     "<function> is not allowed in <state> (allowed in: <states>)", changes nothing, and
 *     the instance stays usable. A call that returns fmi3OK or fmi3Warning moves the
 *     instance to the state its entry names; a failed call leaves it where it was (after
 *     a failed fmi3ExitInitializationMode it is still in InitializationMode).
 *     fmi3InstantiateModelExchange returns NULL unless the FMU declares Model Exchange
 *     (SHIM_MODEL_EXCHANGE, compiled in from modelDescription.xml).
 *   - FMU states are checked against the ones this instance handed out (fmi3GetFMUState,
 *     fmi3DeserializeFMUState): NULL, freed or foreign pointers give fmi3Error before
 *     pythonfmu3 sees them; fmi3SetFMUState restores the state machine's state recorded
 *     with the FMU state (also through serialization: byte 15 of the frame).
 *   - Scalar output arguments are written on every return path (a defined value first:
 *     fmi3False / 0, the communication point for lastSuccessfulTime).
 *   - Serialized states are framed (magic "SRFMUST3", payload size, CRC-32 of the
 *     payload and of the model identifier) and fmi3DeserializeFMUState refuses
 *     truncated, corrupted or foreign bytes with fmi3Error before pythonfmu3 sees them.
 *
 * fmi3Instantiate<Interface> checks its arguments first and returns NULL with a
 * message (status fmi3Error) when: instanceName is NULL or blank; instantiationToken
 * is not the one of this build (SHIM_MODEL_TOKEN, compiled in); resourcePath is
 * NULL, empty, not an absolute path (FMI 3.0 passes a path, not a URI), or names a
 * folder that does not exist or does not hold this FMU's slave module; no usable Python
 * is found for a host without one (shim_python.h: the message lists what was tried); the
 * inner library cannot be loaded; or the slave module does not import in the running
 * Python (checked by the shim: pythonfmu3 would crash the host). pythonfmu3 replaces "%20" by a space and strips "file://" in the path:
 * a path it would misread (containing "%20" or "file://", or not UTF-8) is handed
 * over as a symlink "resources" in a fresh private folder under $TMPDIR (or /tmp),
 * removed by fmi3FreeInstance. An error logged while the slave is constructed (e.g. a
 * missing numpy) makes instantiate return NULL too (the shim asks the new instance
 * for zero String values, which delivers those messages).
 *
 * Portability: dl* and pthread_once are bound to their GLIBC_2.2.5 versions and the shim
 * links libdl.so.2 and libpthread.so.0 (their home before glibc 2.34; build_fmus.SHIM_LIBS),
 * so it needs no symbol version newer than GLIBC_2.17 (x86_64) wherever it is built.
 * Threading: one instance is never called from two threads at once (FMI 3.0); all
 * mutable state is per instance; the globals are written once under pthread_once.
 *
 * Build (build_fmus.shim3_compile_command):
 *   cc -shared -fPIC -O2 -fvisibility=hidden -I<fmpy>/c-code -I<generated> \
 *      '-DSHIM_MODEL_TOKEN="<token>"' -DSHIM_START_TIME_VR=<vr>u -DSHIM_MODEL_EXCHANGE=<0|1> \
 *      -o <MODEL_NAME>.so fmi3_status_shim.c -l:libdl.so.2 -l:libpthread.so.0
 * (<generated>: fmi3_forwarders.h and fmi3_states.h, written by the build.)
 *
 * Sources: this file (the instance, logging, the state checks, the life cycle, the step)
 * and the headers it includes, a file per concern: shim_*.h shared with the other FMI
 * version, fmi3_shim_*.h its own (docs/design.md, section 9, "The shims' sources").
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
#include <unistd.h>

#include "fmi3Functions.h"
#include "shim_common.h" /* shared with fmi2_status_shim.c */
#include "shim_python.h" /* a Python for a host without one */

#ifndef SHIM_MODEL_TOKEN
#error "compile with -DSHIM_MODEL_TOKEN='\"<instantiationToken of modelDescription.xml>\"'"
#endif
#ifndef SHIM_START_TIME_VR
#error "compile with -DSHIM_START_TIME_VR=<value reference>u (pythonfmu_compat.START_TIME_VR)"
#endif
#ifndef SHIM_MODEL_EXCHANGE
#error "compile with -DSHIM_MODEL_EXCHANGE=<1 if modelDescription.xml declares Model Exchange, else 0>"
#endif

#include "shim_glibc.h" /* dl* and pthread_once of GLIBC_2.2.5 */

#define INNER_SUFFIX "_pythonfmu3.so"

#include "fmi3_forwarders.h" /* SHIM_INNER_FUNCTIONS: the functions used in the inner */
#include "fmi3_states.h"     /* generated from fmu_runtime/fmi_states.py (state_table_header) */

#define SHIM_NAME "fmi3_status_shim"
#define SHIM_FMI "fmi3"
#define SHIM_INNER_TYPE(name) fmi3##name##TYPE
#include "shim_inner_lib.h" /* inner_lib, load_inner */

/* One FMU instance as seen by the host. */
typedef struct {
    fmi3Instance inner;                 /* the pythonfmu3 instance */
    fmi3LogMessageCallback host_logger; /* may be NULL: messages dropped */
    fmi3InstanceEnvironment host_environment;
    fmi3Boolean host_logging_on;
    size_t n_categories;                /* 0: host logs all categories */
    char **categories;
    int error_logged;                   /* fmi3Error/fmi3Fatal logged in the current call */
    int dead;                           /* the inner returned fmi3Fatal */
    size_t n_states, n_event_indicators;
    char *link_dir;                     /* private folder of the "resources" symlink, or NULL */
    int model_exchange;                 /* the kind: 1 Model Exchange, 0 Co-Simulation */
    unsigned state;                     /* the state machine's (SHIM_STATE_...) */
    StateRegistry saved;                /* the FMU states handed out */
} ShimInstance;

static int host_wants_category(const ShimInstance *s, fmi3String category)
{
    return wants_category(s->host_logging_on, s->n_categories, s->categories, category);
}

/* The logger given to the inner instance (see the rules at the top). */
static void shim_logger(fmi3InstanceEnvironment env, fmi3Status status,
                        fmi3String category, fmi3String message)
{
    ShimInstance *s = (ShimInstance *)env;
    if (s == NULL)
        return;
    if (status == fmi3Error || status == fmi3Fatal)
        s->error_logged = 1;
    if (s->host_logger == NULL || message == NULL)
        return;
    if (category == NULL || category[0] == '\0')
        category = status_category(status);
    if (status != fmi3OK || host_wants_category(s, category))
        s->host_logger(s->host_environment, status, category, message);
}

/* A message of the shim itself (status fmi3Error or worse always reaches the host). */
static fmi3Status shim_message(const ShimInstance *s, fmi3Status status, const char *format, ...)
{
    if (s == NULL || s->host_logger == NULL)
        return status;
    char text[2 * SHIM_PATH_MAX];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    s->host_logger(s->host_environment, status, status_category(status), text);
    return status;
}

static ShimInstance *begin_call(fmi3Instance instance)
{
    ShimInstance *s = (ShimInstance *)instance;
    if (s != NULL)
        s->error_logged = 0;
    return s;
}

/* End of a forwarded call: an error logged during it makes it fail. */
static fmi3Status end_call(ShimInstance *s, fmi3Status status)
{
    return (fmi3Status)call_status(&s->dead, s->error_logged, status);
}

static fmi3Status refuse_dead(const ShimInstance *s, const char *function)
{
    return shim_message(s, fmi3Fatal, "fmi3_status_shim: %s refused: this instance had a "
                        "fatal error (fmi3Fatal) and can only be freed", function);
}

/* A call outside the states its table entry allows (`allowed`): refused, nothing changes. */
static fmi3Status refuse_state(const ShimInstance *s, const char *function, const char *allowed)
{
    return shim_message(s, fmi3Error, "%s is not allowed in %s (allowed in: %s)", function,
                        machine_state_name(s->state, shim_state_names, SHIM_N_MACHINE_STATES),
                        allowed);
}

/* The table entry of FMI function `name` (a token) for the kind of instance `s`. */
#define SHIM_MASK(s, name) ((s)->model_exchange ? SHIM_MASK_##name##_ME : SHIM_MASK_##name##_CS)
#define SHIM_TO(s, name) ((s)->model_exchange ? SHIM_TO_##name##_ME : SHIM_TO_##name##_CS)
#define SHIM_ALLOWED(s, name)                                                  \
    ((s)->model_exchange ? SHIM_ALLOWED_##name##_ME : SHIM_ALLOWED_##name##_CS)

/* The state check of FMI function `name` on `s`. */
#define SHIM_CHECK_STATE(s, name)                                              \
    if (!(SHIM_MASK(s, name) & (s)->state))                                    \
        return refuse_state(s, #name, SHIM_ALLOWED(s, name));

/* `status` of FMI function `name` on s_, after its transition (if OK or Warning). */
#define SHIM_MOVE(name, status)                                                \
    ((fmi3Status)machine_move(&s_->state, SHIM_TO(s_, name), (int)(status)))

/* Start of every function of an instance: s_ (NULL: fmi3Error; dead: refused; outside its
 * states: refused), fn_, for FMI function `name` (a token, e.g. fmi3DoStep). */
#define SHIM_BEGIN(instance, name)                                             \
    ShimInstance *s_ = begin_call(instance);                                   \
    const char *fn_ = #name;                                                   \
    (void)fn_;                                                                 \
    if (s_ == NULL)                                                            \
        return fmi3Error;                                                      \
    if (s_->dead)                                                              \
        return refuse_dead(s_, fn_);                                           \
    SHIM_CHECK_STATE(s_, name)

#include "fmi3_shim_forward.h" /* the plain forwarders */

/* ---------------------------------------------------------------------------
 * Instantiation
 * ------------------------------------------------------------------------- */

#include "fmi3_shim_resources.h" /* the resource path given and the one pythonfmu3 gets */

/* Checks common to both interfaces; a new ShimInstance with the inner's resource path
 * in `inner_path`, or NULL after a message. */
static ShimInstance *new_instance(fmi3String instanceName, fmi3String token,
                                  fmi3String resourcePath, fmi3Boolean loggingOn,
                                  fmi3InstanceEnvironment env, fmi3LogMessageCallback logger,
                                  char *inner_path, size_t inner_size)
{
    ShimInstance probe = {0};
    probe.host_logger = logger;
    probe.host_environment = env;
    if (instanceName == NULL || instanceName[strspn(instanceName, " \t\r\n")] == '\0') {
        shim_message(&probe, fmi3Error, "fmi3Instantiate: instanceName is %s; FMI 3.0 "
                     "requires a non-empty name", instanceName == NULL ? "NULL" : "blank");
        return NULL;
    }
    if (token == NULL || strcmp(token, SHIM_MODEL_TOKEN) != 0) {
        shim_message(&probe, fmi3Error, "%s: fmi3Instantiate: instantiationToken '%s' does "
                     "not match the one of this FMU's modelDescription.xml, '%s' (was "
                     "modelDescription.xml taken from another build?)", instanceName,
                     token == NULL ? "(NULL)" : token, SHIM_MODEL_TOKEN);
        return NULL;
    }
    char path[SHIM_PATH_MAX], why[2 * SHIM_PATH_MAX];
    if (resource_path(resourcePath, path, sizeof path, why, sizeof why) != 0) {
        shim_message(&probe, fmi3Error, "%s: fmi3Instantiate: %s", instanceName, why);
        return NULL;
    }
    int python = shim_python_ensure(path, why, sizeof why); /* see shim_python.h */
    if (python != 0)
        shim_message(&probe, python < 0 ? fmi3Error : fmi3Warning, "%s: fmi3Instantiate: %s",
                     instanceName, why);
    if (python < 0)
        return NULL;
    pthread_once(&inner_lib_once, load_inner);
    if (inner_lib.handle == NULL) {
        shim_message(&probe, fmi3Fatal, "%s: %s", instanceName, inner_lib.error);
        return NULL;
    }
    if (shim_python_import_check(path, why, sizeof why) != 0) { /* see shim_python.h */
        shim_message(&probe, fmi3Error, "%s: fmi3Instantiate: %s", instanceName, why);
        return NULL;
    }
    ShimInstance *s = calloc(1, sizeof *s);
    if (s == NULL) {
        shim_message(&probe, fmi3Error, "fmi3_status_shim: out of memory");
        return NULL;
    }
    if (inner_resource_path(s, path, inner_path, inner_size, why, sizeof why) != 0) {
        shim_message(&probe, fmi3Error, "%s: fmi3Instantiate: %s", instanceName, why);
        free(s);
        return NULL;
    }
    s->host_logger = logger;
    s->host_environment = env;
    s->host_logging_on = loggingOn;
    return s;
}

/* After the inner instantiate: deliver the constructor's messages (an error fails the
 * instantiation), learn the model's counts; returns s, or NULL after freeing it. */
static ShimInstance *finish_instance(ShimInstance *s)
{
    if (s->inner != NULL) {
        s->error_logged = 0;
        fmi3Status status = inner_lib.GetString(s->inner, NULL, 0, NULL, 0);
        if (status <= fmi3Warning && !s->error_logged)
            status = inner_lib.GetNumberOfContinuousStates(s->inner, &s->n_states);
        if (status <= fmi3Warning && !s->error_logged)
            status = inner_lib.GetNumberOfEventIndicators(s->inner, &s->n_event_indicators);
        if (s->error_logged || status > fmi3Warning) {
            if (status != fmi3Fatal) /* after fmi3Fatal: leak, never free twice */
                inner_lib.FreeInstance(s->inner);
            s->inner = NULL;
        }
        s->error_logged = 0;
    }
    if (s->inner == NULL) {
        remove_private_link(&s->link_dir);
        free(s);
        return NULL;
    }
    s->state = SHIM_STATE_Instantiated;
    return s;
}

FMI3_Export fmi3Instance fmi3InstantiateModelExchange(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage)
{
    if (!SHIM_MODEL_EXCHANGE) {
        ShimInstance probe = {0};
        probe.host_logger = logMessage;
        probe.host_environment = instanceEnvironment;
        shim_message(&probe, fmi3Error, "%s: fmi3InstantiateModelExchange: this FMU supports "
                     "Co-Simulation only (its modelDescription.xml has no <ModelExchange>)",
                     instanceName != NULL ? instanceName : "(null)");
        return NULL;
    }
    char path[SHIM_PATH_MAX + 64];
    ShimInstance *s = new_instance(instanceName, instantiationToken, resourcePath, loggingOn,
                                   instanceEnvironment, logMessage, path, sizeof path);
    if (s == NULL)
        return NULL;
    s->model_exchange = 1;
    s->inner = inner_lib.InstantiateModelExchange(instanceName, instantiationToken, path,
                                                  visible, fmi3True, s, shim_logger);
    return finish_instance(s);
}

FMI3_Export fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)intermediateUpdate; /* no intermediate updates: earlyReturn is never used */
    char path[SHIM_PATH_MAX + 64];
    ShimInstance *s = new_instance(instanceName, instantiationToken, resourcePath, loggingOn,
                                   instanceEnvironment, logMessage, path, sizeof path);
    if (s == NULL)
        return NULL;
    if (requiredIntermediateVariables == NULL)
        nRequiredIntermediateVariables = 0;
    s->inner = inner_lib.InstantiateCoSimulation(
        instanceName, instantiationToken, path, visible, fmi3True, eventModeUsed,
        earlyReturnAllowed, requiredIntermediateVariables, nRequiredIntermediateVariables,
        s, shim_logger, NULL);
    return finish_instance(s);
}

FMI3_Export fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    ShimInstance probe = {0};
    probe.host_logger = logMessage;
    probe.host_environment = instanceEnvironment;
    shim_message(&probe, fmi3Error, "%s: fmi3InstantiateScheduledExecution: this FMU "
                 "supports Co-Simulation%s only, not Scheduled Execution",
                 instanceName != NULL ? instanceName : "(null)",
                 " (and Model Exchange if its modelDescription.xml says so)");
    return NULL;
}

FMI3_Export void fmi3FreeInstance(fmi3Instance instance)
{
    ShimInstance *s = (ShimInstance *)instance;
    if (s == NULL || !(SHIM_MASK(s, fmi3FreeInstance) & s->state)) /* (allowed in every state) */
        return;
    if (!s->dead)
        inner_lib.FreeInstance(s->inner);
    registry_free(&s->saved);
    remove_private_link(&s->link_dir);
    free_category_list(&s->categories, &s->n_categories);
    free(s);
}

/* ---------------------------------------------------------------------------
 * Functions with rules of their own
 * ------------------------------------------------------------------------- */

FMI3_Export const char *fmi3GetVersion(void) { return fmi3Version; }

FMI3_Export fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn,
                                           size_t nCategories, const fmi3String categories[])
{
    ShimInstance *s = (ShimInstance *)instance;
    if (s == NULL)
        return fmi3Error;
    SHIM_CHECK_STATE(s, fmi3SetDebugLogging)
    if (nCategories > 0 && categories == NULL)
        return shim_message(s, fmi3Error, "fmi3SetDebugLogging: categories is NULL "
                            "(nCategories = %zu)", nCategories);
    char **copy = NULL;
    if (copy_categories(nCategories, categories, &copy) != 0)
        return fmi3Error;
    free_category_list(&s->categories, &s->n_categories);
    s->categories = copy;
    s->n_categories = nCategories;
    s->host_logging_on = loggingOn;
    return fmi3OK;
}

FMI3_Export fmi3Status fmi3EnterInitializationMode(fmi3Instance instance,
                                                   fmi3Boolean toleranceDefined,
                                                   fmi3Float64 tolerance, fmi3Float64 startTime,
                                                   fmi3Boolean stopTimeDefined,
                                                   fmi3Float64 stopTime)
{
    SHIM_BEGIN(instance, fmi3EnterInitializationMode)
    const fmi3ValueReference vr = SHIM_START_TIME_VR;
    fmi3Status status = end_call(s_, inner_lib.SetFloat64(s_->inner, &vr, 1, &startTime, 1));
    if (status > fmi3Warning)
        return status;
    s_->error_logged = 0;
    return SHIM_MOVE(fmi3EnterInitializationMode,
                     end_call(s_, inner_lib.EnterInitializationMode(
                         s_->inner, toleranceDefined, tolerance, startTime, stopTimeDefined,
                         stopTime)));
}

FMI3_Export fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                                  fmi3Float64 communicationStepSize,
                                  fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                  fmi3Boolean *eventHandlingNeeded,
                                  fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                                  fmi3Float64 *lastSuccessfulTime)
{
    SHIM_PRESET(eventHandlingNeeded)
    SHIM_PRESET(terminateSimulation)
    SHIM_PRESET(earlyReturn)
    if (lastSuccessfulTime != NULL)
        *lastSuccessfulTime = currentCommunicationPoint;
    SHIM_BEGIN(instance, fmi3DoStep)
    SHIM_CHECK_POINTER(eventHandlingNeeded)
    SHIM_CHECK_POINTER(terminateSimulation)
    SHIM_CHECK_POINTER(earlyReturn)
    SHIM_CHECK_POINTER(lastSuccessfulTime)
    return end_call(s_, inner_lib.DoStep(s_->inner, currentCommunicationPoint,
                                         communicationStepSize,
                                         noSetFMUStatePriorToCurrentPoint, eventHandlingNeeded,
                                         terminateSimulation, earlyReturn, lastSuccessfulTime));
}

#include "fmi3_shim_state.h" /* FMU states: get, set, free, serialize */
