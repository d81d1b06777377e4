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

/* glibc 2.34 moved these into libc under new symbol versions; the old ones
 * stay available, and binding to them keeps the shim loadable on glibc 2.17+. */
#if defined(__GLIBC__) && defined(__x86_64__)
__asm__(".symver dlopen,dlopen@GLIBC_2.2.5");
__asm__(".symver dlclose,dlclose@GLIBC_2.2.5");
__asm__(".symver dlsym,dlsym@GLIBC_2.2.5");
__asm__(".symver dladdr,dladdr@GLIBC_2.2.5");
__asm__(".symver dlerror,dlerror@GLIBC_2.2.5");
__asm__(".symver pthread_once,pthread_once@GLIBC_2.2.5");
#endif

/* Suffix that turns this library's file name into the inner library's. */
#define INNER_SUFFIX "_pythonfmu.so"

/* SHIM_INNER_FUNCTIONS: the FMI functions forwarded to the inner library, generated from
 * fmpy's fmi2FunctionTypes.h (build/shim.py fmi2_forwarders; never stored). Not in the list:
 * fmi2GetTypesPlatform and fmi2GetVersion (answered from the FMI 2.0 headers), fmi2SetDebugLogging
 * (recorded by the shim, never forwarded) and the Model Exchange functions. */
#include "fmi2_forwarders.h"

static struct {
    void *handle; /* NULL if loading failed; then `error` says why */
    char error[SHIM_PATH_MAX + 1024];
#define SHIM_DECLARE_POINTER(name) fmi2##name##TYPE *name;
    SHIM_INNER_FUNCTIONS(SHIM_DECLARE_POINTER)
#undef SHIM_DECLARE_POINTER
} inner_lib;

static pthread_once_t inner_lib_once = PTHREAD_ONCE_INIT;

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

/* pthread_once routine: open the inner library and resolve its functions. */
static void load_inner(void)
{
    /* "<dir>/<MODEL_NAME>.so" -> "<dir>/<MODEL_NAME>_pythonfmu.so" */
    char path[SHIM_PATH_MAX];
    if (inner_library_path((void *)&load_inner, "fmi2_status_shim", INNER_SUFFIX, path,
                           sizeof path, inner_lib.error, sizeof inner_lib.error) != 0)
        return;

    void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (handle == NULL) {
        snprintf(inner_lib.error, sizeof inner_lib.error,
                 "fmi2_status_shim: cannot load %s: %s", path, dlerror());
        return;
    }

#define SHIM_RESOLVE(name)                                                     \
    inner_lib.name = (fmi2##name##TYPE *)dlsym(handle, "fmi2" #name);          \
    if (inner_lib.name == NULL) {                                              \
        snprintf(inner_lib.error, sizeof inner_lib.error,                      \
                 "fmi2_status_shim: %s does not export fmi2" #name, path);     \
        dlclose(handle);                                                       \
        return;                                                                \
    }
    SHIM_INNER_FUNCTIONS(SHIM_RESOLVE)
#undef SHIM_RESOLVE

    inner_lib.handle = handle;

    finalize_inner_before_exit(handle, (void *)&load_inner); /* see shim_common.h */
}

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

/* Macros of the generated forwarders (fmi2_forwarders.h): FMI function `name` (a token)
 * of instance `c`, its `checks`, then `call` to the inner and the state transition. */
#define SHIM_FORWARD(c, name, checks, call)                                    \
    do {                                                                       \
        BEGIN_LIVE_CALL(s_, c, name);                                          \
        const char *fn_ = #name;                                               \
        (void)fn_;                                                             \
        checks                                                                 \
        return MOVE(s_, name, end_call(s_, call));                             \
    } while (0)

/* An array with a count > 0 must not be NULL (pythonfmu would read through it). */
#define SHIM_CHECK_ARRAY(array, n)                                             \
    if ((array) == NULL && (n) > 0)                                            \
        return null_argument(s_, fn_, #array, #n, n);

#define SHIM_FORWARDERS
#include "fmi2_forwarders.h" /* the plain functions */

/* ---------------------------------------------------------------------------
 * Direct calls: fmi2SetReal, fmi2GetReal and fmi2DoStep without pythonfmu's C++
 *
 * pythonfmu 0.7.0 spends about as long in its bridge as the slave spends in
 * Python on a master's step: per call it builds every argument with
 * Py_BuildValue, looks the method up by name, and builds three attribute names
 * to poll the log queue. For these three calls, the ones a master makes at
 * every step, the shim calls the same Python methods of the same slave object
 * itself, with the same arguments (lists of value references cast to int, as
 * pythonfmu does, and of floats; two floats), and then does what pythonfmu
 * does after the call: it passes the slave's queued messages to the logger in
 * their order and empties the queue; a Python exception becomes fmi2Fatal with
 * pythonfmu's message ("Fatal py exception encountered: [doStep] ..."); a
 * do_step that returns false gives fmi2Discard; it keeps fmi2LastSuccessfulTime
 * and fmi2Terminated, which fmi2GetRealStatus and fmi2GetBooleanStatus answer.
 * The rules of the shim (above) then apply unchanged. docs/design.md, section 9.
 *
 * The slave object comes from the FMU's own package: its __init__ offers itself
 * (pythonfmu_compat.offer_direct_calls) and right after pythonfmu's
 * fmi2Instantiate or fmi2Reset, on the same thread and holding the GIL, the
 * shim takes it (pythonfmu_compat.direct_calls, module SHIM_PY_MODULE, which
 * checks that it is alive and has this instance's name). The
 * Python C API functions are looked up at run time in the process (they are
 * there: pythonfmu runs on them) and only those of the stable ABI are used.
 * Whenever anything of this is missing, or SPACEROBOT_DIRECT_CALLS=0 is set,
 * the calls go through pythonfmu as before, with the same results.
 * ------------------------------------------------------------------------- */

#ifndef SHIM_PY_MODULE
#error "compile with -DSHIM_PY_MODULE='\"<package>.pythonfmu_compat\"'"
#endif

/* The Python C API functions the direct calls use (all of the stable ABI). */
#define SHIM_PY_FUNCTIONS(X)                                                   \
    X(int, Py_IsInitialized, (void))                                           \
    X(int, PyGILState_Ensure, (void))                                          \
    X(void, PyGILState_Release, (int))                                         \
    X(PyObject *, PyImport_ImportModule, (const char *))                       \
    X(PyObject *, PyObject_GetAttrString, (PyObject *, const char *))          \
    X(PyObject *, PyObject_GetAttr, (PyObject *, PyObject *))                  \
    X(PyObject *, PyObject_CallFunctionObjArgs, (PyObject *, ...))             \
    X(int, PyObject_IsTrue, (PyObject *))                                      \
    X(PyObject *, PyObject_Repr, (PyObject *))                                 \
    X(PyObject *, PyTuple_GetItem, (PyObject *, long))                         \
    X(long, PyTuple_Size, (PyObject *))                                        \
    X(PyObject *, PyList_New, (long))                                          \
    X(int, PyList_SetItem, (PyObject *, long, PyObject *))                     \
    X(PyObject *, PyList_GetItem, (PyObject *, long))                          \
    X(long, PyList_Size, (PyObject *))                                         \
    X(int, PyList_SetSlice, (PyObject *, long, long, PyObject *))              \
    X(PyObject *, PyLong_FromLong, (long))                                     \
    X(long, PyLong_AsLong, (PyObject *))                                       \
    X(PyObject *, PyFloat_FromDouble, (double))                                \
    X(double, PyFloat_AsDouble, (PyObject *))                                  \
    X(PyObject *, PyUnicode_AsUTF8String, (PyObject *))                        \
    X(PyObject *, PyUnicode_InternFromString, (const char *))                  \
    X(PyObject *, PyUnicode_FromString, (const char *))                        \
    X(char *, PyBytes_AsString, (PyObject *))                                  \
    X(PyObject *, PyErr_Occurred, (void))                                      \
    X(void, PyErr_Fetch, (PyObject **, PyObject **, PyObject **))              \
    X(void, PyErr_Clear, (void))                                               \
    X(void, Py_IncRef, (PyObject *))                                           \
    X(void, Py_DecRef, (PyObject *))

static struct {
    int ok; /* every function found */
#define SHIM_PY_POINTER(ret, name, args) ret(*name) args;
    SHIM_PY_FUNCTIONS(SHIM_PY_POINTER)
#undef SHIM_PY_POINTER
    PyObject *none;                     /* Py_None, from the slave's log messages */
    PyObject *name_msg, *name_category, *name_status; /* interned, made once */
} py;

static pthread_once_t py_once = PTHREAD_ONCE_INIT;

static void load_python_api(void)
{
#define SHIM_PY_RESOLVE(ret, name, args)                                       \
    *(void **)&py.name = dlsym(RTLD_DEFAULT, #name);                           \
    if (py.name == NULL)                                                       \
        return;
    SHIM_PY_FUNCTIONS(SHIM_PY_RESOLVE)
#undef SHIM_PY_RESOLVE
    py.none = (PyObject *)dlsym(RTLD_DEFAULT, "_Py_NoneStruct");
    if (py.none != NULL)
        py.ok = 1;
}

enum { DIRECT_SET_REAL, DIRECT_GET_REAL, DIRECT_DO_STEP, DIRECT_LOG_QUEUE };

/* Drop the direct calls of `s` (its next calls go through pythonfmu). */
static void direct_release(ShimComponent *s)
{
    if (s->direct[0] == NULL)
        return;
    if (py.Py_IsInitialized()) {
        int gil = py.PyGILState_Ensure();
        for (int i = 0; i < 4; ++i)
            py.Py_DecRef(s->direct[i]);
        py.PyGILState_Release(gil);
    }
    memset(s->direct, 0, sizeof s->direct);
}

/* Take the slave that pythonfmu has just constructed on this thread (see above). */
static void direct_acquire(ShimComponent *s)
{
    direct_release(s);
    const char *wish = getenv("SPACEROBOT_DIRECT_CALLS");
    if (wish != NULL && strcmp(wish, "0") == 0)
        return;
    pthread_once(&py_once, load_python_api);
    if (!py.ok || !py.Py_IsInitialized())
        return;
    int gil = py.PyGILState_Ensure();
    if (py.name_msg == NULL) { /* under the GIL: made once */
        py.name_msg = py.PyUnicode_InternFromString("msg");
        py.name_category = py.PyUnicode_InternFromString("category");
        py.name_status = py.PyUnicode_InternFromString("status");
    }
    PyObject *calls = NULL;
    PyObject *module = py.PyImport_ImportModule(SHIM_PY_MODULE);
    if (module != NULL && py.name_msg != NULL && py.name_category != NULL &&
        py.name_status != NULL) {
        PyObject *take = py.PyObject_GetAttrString(module, "direct_calls");
        PyObject *name = take == NULL ? NULL : py.PyUnicode_FromString(s->instance_name);
        if (name != NULL)
            calls = py.PyObject_CallFunctionObjArgs(take, name, NULL);
        if (name != NULL)
            py.Py_DecRef(name);
        if (take != NULL)
            py.Py_DecRef(take);
    }
    if (module != NULL)
        py.Py_DecRef(module);
    if (calls != NULL && calls != py.none && py.PyTuple_Size(calls) == 4) {
        for (int i = 0; i < 4; ++i) {
            s->direct[i] = py.PyTuple_GetItem(calls, i);
            py.Py_IncRef(s->direct[i]);
        }
    }
    if (calls != NULL)
        py.Py_DecRef(calls);
    if (py.PyErr_Occurred() != NULL)
        py.PyErr_Clear(); /* no direct calls: pythonfmu's path */
    py.PyGILState_Release(gil);
}

/* The end of a direct call that returned `result` (a new reference, or NULL
 * after an exception), under the GIL: what pythonfmu does after its call. */
static fmi2Status direct_finish(ShimComponent *s, PyObject *result, const char *what)
{
    if (result == NULL) { /* PySlaveInstance::handle_py_exception */
        PyObject *type = NULL, *value = NULL, *traceback = NULL;
        py.PyErr_Fetch(&type, &value, &traceback);
        const char *repr_text = "unknown error";
        PyObject *repr = NULL, *bytes = NULL;
        if (value != NULL && (repr = py.PyObject_Repr(value)) != NULL &&
            (bytes = py.PyUnicode_AsUTF8String(repr)) != NULL)
            repr_text = py.PyBytes_AsString(bytes);
        size_t size = strlen(what) + strlen(repr_text) + 64;
        char *text = malloc(size);
        if (text != NULL)
            snprintf(text, size, "Fatal py exception encountered: %s\n%s", what, repr_text);
        shim_logger(s, s->instance_name, fmi2Fatal, NULL,
                    text != NULL ? text : "Fatal py exception encountered");
        free(text);
        PyObject *refs[] = {bytes, repr, type, value, traceback};
        for (size_t i = 0; i < sizeof refs / sizeof refs[0]; ++i)
            if (refs[i] != NULL)
                py.Py_DecRef(refs[i]);
        py.PyErr_Clear();
        return fmi2Fatal;
    }
    py.Py_DecRef(result);
    /* PySlaveInstance::clearLogBuffer */
    PyObject *queue = s->direct[DIRECT_LOG_QUEUE];
    long n = py.PyList_Size(queue);
    for (long i = 0; i < n; ++i) {
        PyObject *msg = py.PyList_GetItem(queue, i);
        PyObject *text = msg == NULL ? NULL : py.PyObject_GetAttr(msg, py.name_msg);
        PyObject *category = msg == NULL ? NULL : py.PyObject_GetAttr(msg, py.name_category);
        PyObject *status = msg == NULL ? NULL : py.PyObject_GetAttr(msg, py.name_status);
        PyObject *text_bytes = text == NULL ? NULL : py.PyUnicode_AsUTF8String(text);
        PyObject *category_bytes = category == NULL || category == py.none
                                       ? NULL : py.PyUnicode_AsUTF8String(category);
        long level = status == NULL ? -1 : py.PyLong_AsLong(status);
        if (text_bytes != NULL && level >= fmi2OK && level <= fmi2Pending)
            shim_logger(s, s->instance_name, (fmi2Status)level,
                        category_bytes == NULL ? NULL : py.PyBytes_AsString(category_bytes),
                        py.PyBytes_AsString(text_bytes));
        else
            shim_logger(s, s->instance_name, fmi2Error, NULL,
                        "fmi2_status_shim: a message the slave logged cannot be read");
        PyObject *refs[] = {text, category, status, text_bytes, category_bytes};
        for (size_t k = 0; k < sizeof refs / sizeof refs[0]; ++k)
            if (refs[k] != NULL)
                py.Py_DecRef(refs[k]);
        if (py.PyErr_Occurred() != NULL)
            py.PyErr_Clear();
    }
    if (n > 0)
        py.PyList_SetSlice(queue, 0, n, NULL);
    if (py.PyErr_Occurred() != NULL)
        py.PyErr_Clear();
    return fmi2OK;
}

/* The value references as a Python list of ints, cast to int as pythonfmu does. */
static PyObject *direct_vr_list(const fmi2ValueReference vr[], size_t n)
{
    PyObject *list = py.PyList_New((long)n);
    for (size_t i = 0; list != NULL && i < n; ++i) {
        PyObject *item = py.PyLong_FromLong((long)(int)vr[i]); /* Py_BuildValue("i") */
        if (item == NULL || py.PyList_SetItem(list, (long)i, item) != 0) {
            py.Py_DecRef(list);
            list = NULL;
        }
    }
    return list;
}

static fmi2Status direct_set_real(ShimComponent *s, const fmi2ValueReference vr[],
                                  size_t nvr, const fmi2Real value[])
{
    int gil = py.PyGILState_Ensure();
    PyObject *result = NULL;
    PyObject *vrs = direct_vr_list(vr, nvr);
    PyObject *values = vrs == NULL ? NULL : py.PyList_New((long)nvr);
    for (size_t i = 0; values != NULL && i < nvr; ++i) {
        PyObject *item = py.PyFloat_FromDouble(value[i]);
        if (item == NULL || py.PyList_SetItem(values, (long)i, item) != 0) {
            py.Py_DecRef(values);
            values = NULL;
        }
    }
    if (values != NULL)
        result = py.PyObject_CallFunctionObjArgs(s->direct[DIRECT_SET_REAL], vrs,
                                                 values, NULL);
    if (vrs != NULL)
        py.Py_DecRef(vrs);
    if (values != NULL)
        py.Py_DecRef(values);
    fmi2Status status = direct_finish(s, result, "[setReal] PyObject_CallMethod");
    py.PyGILState_Release(gil);
    return status;
}

static fmi2Status direct_get_real(ShimComponent *s, const fmi2ValueReference vr[],
                                  size_t nvr, fmi2Real value[])
{
    int gil = py.PyGILState_Ensure();
    PyObject *result = NULL;
    PyObject *vrs = direct_vr_list(vr, nvr);
    if (vrs != NULL) {
        result = py.PyObject_CallFunctionObjArgs(s->direct[DIRECT_GET_REAL], vrs,
                                                 NULL);
        py.Py_DecRef(vrs);
    }
    for (size_t i = 0; result != NULL && i < nvr; ++i) {
        PyObject *item = py.PyList_GetItem(result, (long)i);
        double x = item == NULL ? -1.0 : py.PyFloat_AsDouble(item);
        if (x == -1.0 && py.PyErr_Occurred() != NULL) { /* not a list of nvr numbers */
            py.Py_DecRef(result);
            result = NULL;
        } else {
            value[i] = x;
        }
    }
    fmi2Status status = direct_finish(s, result, "[getReal] PyObject_CallMethod");
    py.PyGILState_Release(gil);
    return status;
}

/* What pythonfmu's fmi2DoStep records of a step from t over h that returned `status`
 * (before the shim's rules): fmi2LastSuccessfulTime and fmi2Terminated. The shim keeps
 * both for direct and forwarded steps alike, so it answers the two inquiries itself. */
static fmi2Status record_step(ShimComponent *s, fmi2Status status, fmi2Real t, fmi2Real h)
{
    if (status == fmi2OK) {
        s->last_successful_time = t + h;
    } else if (status == fmi2Discard) {
        s->last_successful_time = t;
        s->wants_to_terminate = 1;
    }
    return status;
}

static fmi2Status direct_do_step(ShimComponent *s, fmi2Real t, fmi2Real h)
{
    int gil = py.PyGILState_Ensure();
    PyObject *result = NULL;
    PyObject *pt = py.PyFloat_FromDouble(t);
    PyObject *ph = pt == NULL ? NULL : py.PyFloat_FromDouble(h);
    if (ph != NULL)
        result = py.PyObject_CallFunctionObjArgs(s->direct[DIRECT_DO_STEP], pt, ph,
                                                 NULL);
    if (pt != NULL)
        py.Py_DecRef(pt);
    if (ph != NULL)
        py.Py_DecRef(ph);
    int ok = 1;
    if (result != NULL) {
        ok = py.PyObject_IsTrue(result); /* -1: an exception, fmi2Fatal */
        if (ok < 0) {
            py.Py_DecRef(result);
            result = NULL;
        }
    }
    fmi2Status status = direct_finish(s, result, "[doStep] PyObject_CallMethod");
    py.PyGILState_Release(gil);
    if (status != fmi2OK)
        return status;
    return record_step(s, ok ? fmi2OK : fmi2Discard, t, h);
}

/* Like SHIM_FORWARD, with the direct call `call` when the instance has direct calls (neither
 * moves the state machine); an array NULL with nvr > 0 is refused. */
#define FORWARD_DIRECT(name, call, c, vr, nvr, value)                          \
    do {                                                                       \
        BEGIN_LIVE_CALL(s_, c, fmi2##name);                                    \
        if ((nvr) > 0 && ((vr) == NULL || (value) == NULL))                    \
            return null_array(s_, "fmi2" #name);                               \
        if (s_->direct[0] != NULL)                                             \
            return end_call(s_, call(s_, vr, nvr, value));                     \
        return end_call(s_, inner_lib.name(s_->inner, vr, nvr, value));        \
    } while (0)

/* ---------------------------------------------------------------------------
 * Arguments of fmi2Instantiate (see the rules at the top)
 * ------------------------------------------------------------------------- */

/* Log an instantiation error (status fmi2Error) to the host, if it gave a logger. */
static void instantiate_error(const fmi2CallbackFunctions *functions,
                              fmi2String instanceName, const char *format, ...)
{
    if (functions == NULL || functions->logger == NULL)
        return;
    char text[2 * SHIM_PATH_MAX];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    log_to_host(functions->logger, functions->componentEnvironment,
                instanceName != NULL ? instanceName : "(null)", fmi2Error,
                "logStatusError", text);
}

static int hex_value(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

/* Turn fmuResourceLocation into an absolute local path (no trailing '/').
 * Returns 0, or -1 with the reason in `why`. */
static int resource_path(const char *uri, char *path, size_t size, char *why,
                         size_t why_size)
{
    const char *expected = "expected a file URI of the resources folder such as "
                           "file:///abs/path/resources";
    if (uri == NULL || *uri == '\0') {
        snprintf(why, why_size, "fmuResourceLocation is %s; %s",
                 uri == NULL ? "NULL" : "empty", expected);
        return -1;
    }
    const char *colon = strchr(uri, ':');
    size_t scheme = colon == NULL ? 0 : (size_t)(colon - uri);
    if (scheme == 0 || strcspn(uri, "/?#") < scheme) {
        snprintf(why, why_size, "fmuResourceLocation '%s' is not a URI; %s", uri, expected);
        return -1;
    }
    if (scheme != 4 || strncasecmp(uri, "file", 4) != 0) {
        snprintf(why, why_size, "fmuResourceLocation '%s': scheme '%.*s' is not "
                 "supported, only file: (%s)", uri, (int)scheme, uri, expected);
        return -1;
    }
    const char *p = colon + 1;
    if (p[0] == '/' && p[1] == '/') {      /* file://authority/path */
        const char *host = p + 2;
        size_t host_len = strcspn(host, "/?#");
        if (host_len != 0 && !(host_len == 9 && strncasecmp(host, "localhost", 9) == 0)) {
            snprintf(why, why_size, "fmuResourceLocation '%s': host '%.*s' is not "
                     "supported, only a local path (file:///..., file://localhost/...)",
                     uri, (int)host_len, host);
            return -1;
        }
        p = host + host_len;
    }
    if (*p != '/') {
        snprintf(why, why_size, "fmuResourceLocation '%s' has no absolute path; %s",
                 uri, expected);
        return -1;
    }
    if (strpbrk(p, "?#") != NULL) {
        snprintf(why, why_size, "fmuResourceLocation '%s' has a query or fragment "
                 "('?' or '#'; write %%3F or %%23 in a path); %s", uri, expected);
        return -1;
    }
    size_t n = 0;
    for (; *p; ++p) {
        char c = *p;
        if (c == '%') {
            int hi = hex_value(p[1]), lo = hi < 0 ? -1 : hex_value(p[2]);
            if (hi < 0 || lo < 0) {
                snprintf(why, why_size, "fmuResourceLocation '%s': malformed percent "
                         "escape at offset %d (use %%XX with two hex digits, %%25 for '%%')",
                         uri, (int)(p - uri));
                return -1;
            }
            c = (char)(hi * 16 + lo);
            if (c == '\0') {
                snprintf(why, why_size, "fmuResourceLocation '%s': %%00 is not allowed "
                         "in a path", uri);
                return -1;
            }
            p += 2;
        }
        if (n + 1 >= size) {
            snprintf(why, why_size, "fmuResourceLocation '%s' is too long", uri);
            return -1;
        }
        path[n++] = c;
    }
    while (n > 1 && path[n - 1] == '/')
        --n;
    path[n] = '\0';

    /* pythonfmu crashes the host if the folder lacks its slave module. */
    return is_slave_resources("fmuResourceLocation", uri, path, why, why_size) ? 0 : -1;
}

/* The location given to pythonfmu for `path`: "file://" + path, or a symlink
 * to it in a new private folder (stored in s->link_dir) if pythonfmu would
 * misread the path (see the rules at the top). Returns 0 or -1 with `why`. */
static int pythonfmu_location(ShimComponent *s, const char *path, char *location,
                              size_t size, char *why, size_t why_size)
{
    if (strstr(path, "%20") == NULL && is_utf8((const unsigned char *)path)) {
        if ((size_t)snprintf(location, size, "file://%s", path) >= size) {
            snprintf(why, why_size, "resource path '%s' is too long", path);
            return -1;
        }
        return 0;
    }
    char link[320];
    if (make_private_link("fmi2shim-", path, link, sizeof link, &s->link_dir, why,
                          why_size) != 0)
        return -1;
    snprintf(location, size, "file://%s", link);
    return 0;
}

static void remove_link(ShimComponent *s)
{
    remove_private_link(&s->link_dir);
}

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




/* An FMU-state argument that is not a state this instance handed out: refused. */
static fmi2Status foreign_state(const ShimComponent *s, const char *function, const void *state)
{
    char text[512];
    snprintf(text, sizeof text, "%s refused: FMUstate %s", function, state == NULL
             ? "is NULL" : "is not an FMU state of this instance (not from its "
             "fmi2GetFMUstate / fmi2DeSerializeFMUstate, or already freed)");
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, s->instance_name, fmi2Error,
                    "logStatusError", text);
    return fmi2Error;
}

/* fmi2Error with the message `text`. */
static fmi2Status shim_error(const ShimComponent *s, const char *text)
{
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, s->instance_name, fmi2Error,
                    "logStatusError", text);
    return fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    BEGIN_LIVE_CALL(s, c, fmi2GetFMUstate);
    if (FMUstate == NULL)
        return foreign_state(s, "fmi2GetFMUstate", NULL);
    fmi2FMUstate reused = *FMUstate;
    if (reused != NULL && registry_find(&s->saved, reused) == NULL)
        return foreign_state(s, "fmi2GetFMUstate", reused);
    fmi2Status status = end_call(s, inner_lib.GetFMUstate(s->inner, FMUstate));
    if (status > fmi2Warning)
        return status;
    if (*FMUstate != reused)
        registry_drop(&s->saved, reused);
    if (registry_put(&s->saved, *FMUstate, s->state) != 0)
        return shim_error(s, "fmi2GetFMUstate: out of memory");
    return status;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    BEGIN_LIVE_CALL(s, c, fmi2SetFMUstate);
    SavedState *saved = registry_find(&s->saved, FMUstate);
    if (saved == NULL)
        return foreign_state(s, "fmi2SetFMUstate", FMUstate);
    unsigned machine = saved->machine;
    fmi2Status status = end_call(s, inner_lib.SetFMUstate(s->inner, FMUstate));
    if (status <= fmi2Warning) /* SHIM_TO_fmi2SetFMUstate_CS: the recorded state */
        s->state = machine;
    return status;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    BEGIN_LIVE_CALL(s, c, fmi2FreeFMUstate);
    if (FMUstate == NULL)
        return foreign_state(s, "fmi2FreeFMUstate", NULL);
    if (*FMUstate == NULL)
        return fmi2OK; /* nothing to free */
    if (registry_find(&s->saved, *FMUstate) == NULL)
        return foreign_state(s, "fmi2FreeFMUstate", *FMUstate);
    fmi2FMUstate state = *FMUstate;
    fmi2Status status = end_call(s, inner_lib.FreeFMUstate(s->inner, FMUstate));
    if (status <= fmi2Warning) {
        registry_drop(&s->saved, state);
        *FMUstate = NULL;
    }
    return status;
}

/* ---------------------------------------------------------------------------
 * Serialized FMU states: a frame checked before pythonfmu sees the bytes
 *
 * pythonfmu 0.7.0 answers a Python exception while deserializing with fmi2Fatal
 * and, in PySlaveInstance::handle_py_exception, releases the instance's Python
 * objects (class, instance, log queue) without forgetting them: every later
 * call, and the destructor, use or release them again (a crash after a few).
 * The slaves never raise there, but they cannot tell a corrupted number from a
 * good one. So the shim frames what the inner serializes:
 *
 *   bytes 0-7    "SRFMUST1"
 *   bytes 8-14   payload size (little endian)
 *   byte  15     the state machine's state recorded with the FMU state
 *   bytes 16-19  CRC-32 of the payload (little endian)
 *   bytes 20-23  CRC-32 of the model identifier (this library's file name)
 *   bytes 24-    the inner's serialized state
 *
 * and fmi2DeSerializeFMUstate refuses (fmi2Error, message, *FMUstate untouched)
 * bytes that are truncated, corrupted or from another model before forwarding.
 * ------------------------------------------------------------------------- */

#define STATE_MAGIC "SRFMUST1" /* the frame of shim_common.h */

static fmi2Status state_error(const ShimComponent *s, const char *model, const char *what)
{
    char text[512];
    snprintf(text, sizeof text, "%s: %s", model, what);
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, model, fmi2Error,
                    "logStatusError", text);
    return fmi2Error;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate,
                                      size_t *size)
{
    if (size != NULL)
        *size = 0;
    BEGIN_LIVE_CALL(s, c, fmi2SerializedFMUstateSize);
    if (size == NULL)
        return shim_error(s, "fmi2SerializedFMUstateSize refused: size is NULL");
    if (registry_find(&s->saved, FMUstate) == NULL)
        return foreign_state(s, "fmi2SerializedFMUstateSize", FMUstate);
    fmi2Status status = end_call(s, inner_lib.SerializedFMUstateSize(s->inner, FMUstate, size));
    if (status == fmi2OK || status == fmi2Warning)
        *size += STATE_HEADER;
    return status;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    char model[256];
    BEGIN_LIVE_CALL(s, c, fmi2SerializeFMUstate);
    SavedState *saved = registry_find(&s->saved, FMUstate);
    if (saved == NULL)
        return foreign_state(s, "fmi2SerializeFMUstate", FMUstate);
    unsigned machine = saved->machine;
    if (serializedState == NULL || size < STATE_HEADER)
        return state_error(s, state_model_identifier(model, sizeof model),
                           "fmi2SerializeFMUstate: the buffer is smaller than "
                           "fmi2SerializedFMUstateSize");
    unsigned char *frame = (unsigned char *)serializedState;
    fmi2Status status = end_call(s, inner_lib.SerializeFMUstate(
        s->inner, FMUstate, serializedState + STATE_HEADER, size - STATE_HEADER));
    if (status != fmi2OK && status != fmi2Warning)
        return status;
    write_state_frame(frame, size, STATE_MAGIC, state_model_identifier(model, sizeof model),
                      machine);
    return status;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c,
                                   const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate)
{
    char model[256];
    BEGIN_LIVE_CALL(s, c, fmi2DeSerializeFMUstate);
    state_model_identifier(model, sizeof model);
    const unsigned char *frame = (const unsigned char *)serializedState;
    if (FMUstate == NULL)
        return state_error(s, model, "fmi2DeSerializeFMUstate: FMUstate is NULL");
    const char *problem = state_frame_problem(frame, size, STATE_MAGIC, model,
                                              SHIM_N_MACHINE_STATES);
    if (problem != NULL) {
        char text[256];
        snprintf(text, sizeof text, "fmi2DeSerializeFMUstate refused: %s", problem);
        return state_error(s, model, text);
    }
    fmi2FMUstate reused = *FMUstate;
    if (reused != NULL && registry_find(&s->saved, reused) == NULL)
        return foreign_state(s, "fmi2DeSerializeFMUstate", reused);
    fmi2Status status = end_call(s, inner_lib.DeSerializeFMUstate(
        s->inner, serializedState + STATE_HEADER, size - STATE_HEADER, FMUstate));
    if (status > fmi2Warning)
        return status;
    if (*FMUstate != reused)
        registry_drop(&s->saved, reused);
    if (registry_put(&s->saved, *FMUstate, state_frame_machine(frame)) != 0)
        return shim_error(s, "fmi2DeSerializeFMUstate: out of memory");
    return status;
}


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
