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
 * RTLD_NOW | RTLD_LOCAL). The inner instance is created with its own logger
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
 * After fmi2Fatal the inner instance is never called again, not even by
 * fmi2FreeInstance: pythonfmu 0.7.0 releases the instance's Python objects
 * when it reports fmi2Fatal and releases them a second time when the instance
 * is freed, which corrupts the interpreter (a later, unrelated crash in the
 * garbage collector). The shim answers every later call with fmi2Fatal and a
 * message, and fmi2FreeInstance leaks the inner C++ object instead.
 *
 * Portability: the dl* functions and pthread_once are bound to their
 * GLIBC_2.2.5 versions (.symver below), so the shim needs no symbol version
 * newer than GLIBC_2.17 whatever glibc it is compiled on (x86_64).
 *
 * Threading: FMI 2.0 forbids calling one instance from several threads at the
 * same time, and the inner logs synchronously, before its call returns. All
 * mutable state is per instance (ShimComponent). The only globals are the
 * inner library handle and its function pointers, written once under
 * pthread_once and read-only afterwards.
 *
 * Build (done by build_fmus.py; the FMI headers are the ones shipped by fmpy):
 *   cc -shared -fPIC -O2 -fvisibility=hidden -I<fmpy>/c-code \
 *      '-DSHIM_MODEL_GUID="<guid>"' -o <MODEL_NAME>.so fmi2_status_shim.c \
 *      -ldl -pthread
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

/* FMI functions forwarded to the inner library. Not in the list:
 * fmi2GetTypesPlatform and fmi2GetVersion (answered from the FMI 2.0 headers)
 * and fmi2SetDebugLogging (recorded by the shim, never forwarded). */
#define SHIM_INNER_FUNCTIONS(X)                                                \
    X(Instantiate) X(FreeInstance) X(SetupExperiment)                          \
    X(EnterInitializationMode) X(ExitInitializationMode) X(Terminate) X(Reset) \
    X(GetReal) X(GetInteger) X(GetBoolean) X(GetString)                        \
    X(SetReal) X(SetInteger) X(SetBoolean) X(SetString)                        \
    X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate) X(SerializedFMUstateSize)    \
    X(SerializeFMUstate) X(DeSerializeFMUstate) X(GetDirectionalDerivative)    \
    X(SetRealInputDerivatives) X(GetRealOutputDerivatives) X(DoStep)           \
    X(CancelStep) X(GetStatus) X(GetRealStatus) X(GetIntegerStatus)            \
    X(GetBooleanStatus) X(GetStringStatus)

static struct {
    void *handle; /* NULL if loading failed; then `error` says why */
    char error[SHIM_PATH_MAX + 1024];
#define SHIM_DECLARE_POINTER(name) fmi2##name##TYPE *name;
    SHIM_INNER_FUNCTIONS(SHIM_DECLARE_POINTER)
#undef SHIM_DECLARE_POINTER
} inner_lib;

static pthread_once_t inner_lib_once = PTHREAD_ONCE_INIT;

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

/* Forward FMI function `name` of instance `c`; a NULL instance gives fmi2Error. */
#define FORWARD(name, c, ...)                                                  \
    do {                                                                       \
        ShimComponent *s_ = begin_call(c);                                     \
        if (s_ == NULL)                                                        \
            return fmi2Error;                                                  \
        if (s_->dead)                                                          \
            return refuse_dead(s_, "fmi2" #name);                              \
        return end_call(s_, inner_lib.name(s_->inner, __VA_ARGS__));           \
    } while (0)

#define FORWARD0(name, c)                                                      \
    do {                                                                       \
        ShimComponent *s_ = begin_call(c);                                     \
        if (s_ == NULL)                                                        \
            return fmi2Error;                                                  \
        if (s_->dead)                                                          \
            return refuse_dead(s_, "fmi2" #name);                              \
        return end_call(s_, inner_lib.name(s_->inner));                        \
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
    if (s->inner == NULL) {
        remove_link(s);
        free(s);
        return NULL;
    }
    return s;
}

void fmi2FreeInstance(fmi2Component c)
{
    ShimComponent *s = (ShimComponent *)c;
    if (s == NULL)
        return;
    if (!s->dead)
        inner_lib.FreeInstance(s->inner);
    remove_link(s);
    free_categories(s);
    free(s);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    FORWARD(SetupExperiment, c, toleranceDefined, tolerance, startTime,
            stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    FORWARD0(EnterInitializationMode, c);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    FORWARD0(ExitInitializationMode, c);
}

fmi2Status fmi2Terminate(fmi2Component c) { FORWARD0(Terminate, c); }

fmi2Status fmi2Reset(fmi2Component c) { FORWARD0(Reset, c); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[],
                       size_t nvr, fmi2Real value[])
{
    FORWARD(GetReal, c, vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, fmi2Integer value[])
{
    FORWARD(GetInteger, c, vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, fmi2Boolean value[])
{
    FORWARD(GetBoolean, c, vr, nvr, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[],
                         size_t nvr, fmi2String value[])
{
    FORWARD(GetString, c, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[],
                       size_t nvr, const fmi2Real value[])
{
    FORWARD(SetReal, c, vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, const fmi2Integer value[])
{
    FORWARD(SetInteger, c, vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[],
                          size_t nvr, const fmi2Boolean value[])
{
    FORWARD(SetBoolean, c, vr, nvr, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[],
                         size_t nvr, const fmi2String value[])
{
    FORWARD(SetString, c, vr, nvr, value);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    FORWARD(GetFMUstate, c, FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    FORWARD(SetFMUstate, c, FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    FORWARD(FreeFMUstate, c, FMUstate);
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
 *   bytes 8-15   payload size (little endian)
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
    ShimComponent *s = begin_call(c);
    if (s == NULL || size == NULL)
        return fmi2Error;
    fmi2Status status = end_call(s, inner_lib.SerializedFMUstateSize(s->inner, FMUstate, size));
    if (status == fmi2OK || status == fmi2Warning)
        *size += STATE_HEADER;
    return status;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    char model[256];
    ShimComponent *s = begin_call(c);
    if (s == NULL)
        return fmi2Error;
    if (serializedState == NULL || size < STATE_HEADER)
        return state_error(s, state_model_identifier(model, sizeof model),
                           "fmi2SerializeFMUstate: the buffer is smaller than "
                           "fmi2SerializedFMUstateSize");
    unsigned char *frame = (unsigned char *)serializedState;
    fmi2Status status = end_call(s, inner_lib.SerializeFMUstate(
        s->inner, FMUstate, serializedState + STATE_HEADER, size - STATE_HEADER));
    if (status != fmi2OK && status != fmi2Warning)
        return status;
    write_state_frame(frame, size, STATE_MAGIC, state_model_identifier(model, sizeof model));
    return status;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c,
                                   const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate)
{
    char model[256];
    ShimComponent *s = begin_call(c);
    if (s == NULL)
        return fmi2Error;
    state_model_identifier(model, sizeof model);
    const unsigned char *frame = (const unsigned char *)serializedState;
    if (FMUstate == NULL)
        return state_error(s, model, "fmi2DeSerializeFMUstate: FMUstate is NULL");
    const char *problem = state_frame_problem(frame, size, STATE_MAGIC, model);
    if (problem != NULL) {
        char text[256];
        snprintf(text, sizeof text, "fmi2DeSerializeFMUstate refused: %s", problem);
        return state_error(s, model, text);
    }
    return end_call(s, inner_lib.DeSerializeFMUstate(s->inner, serializedState + STATE_HEADER,
                                                     size - STATE_HEADER, FMUstate));
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c,
                                        const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown,
                                        const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    FORWARD(GetDirectionalDerivative, c, vUnknown_ref, nUnknown, vKnown_ref,
            nKnown, dvKnown, dvUnknown);
}

/* ---------------------------------------------------------------------------
 * Co-simulation functions
 * ------------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c,
                                       const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[],
                                       const fmi2Real value[])
{
    FORWARD(SetRealInputDerivatives, c, vr, nvr, order, value);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c,
                                        const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[])
{
    FORWARD(GetRealOutputDerivatives, c, vr, nvr, order, value);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    FORWARD(DoStep, c, currentCommunicationPoint, communicationStepSize,
            noSetFMUStatePriorToCurrentPoint);
}

fmi2Status fmi2CancelStep(fmi2Component c) { FORWARD0(CancelStep, c); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s,
                         fmi2Status *value)
{
    FORWARD(GetStatus, c, s, value);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s,
                             fmi2Real *value)
{
    FORWARD(GetRealStatus, c, s, value);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Integer *value)
{
    FORWARD(GetIntegerStatus, c, s, value);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Boolean *value)
{
    FORWARD(GetBooleanStatus, c, s, value);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                               fmi2String *value)
{
    FORWARD(GetStringStatus, c, s, value);
}
