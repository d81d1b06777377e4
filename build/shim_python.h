/*
 * shim_python.h - the shims bring up a Python interpreter in a process that has none
 * (a C/C++ host), before pythonfmu's or pythonfmu3's library is loaded (docs/design.md,
 * section "The FMI status shim"). Included once by fmi2_status_shim.c and
 * fmi3_status_shim.c (static functions only); each shim calls shim_python_ensure() in its
 * instantiate path, after the resource path is known and before the inner library is
 * opened.
 *
 * pythonfmu 0.7.0 and pythonfmu3 0.3.4 initialise Python only when Py_IsInitialized() is
 * false and then use whatever interpreter runs, and their libraries name no libpython as
 * NEEDED: the Python C-API symbols must already be in the process when the inner library
 * is opened (RTLD_NOW). So:
 *
 *   - If the process already has a libpython (Py_IsInitialized found with
 *     dlsym(RTLD_DEFAULT): a Python host such as fmpy, libcosimpy or ecospy, another FMU
 *     of ours that brought one up, or LD_PRELOAD as `spacerobot env` prints), that Python
 *     runs the FMU, unchanged; only if it is not initialised yet (LD_PRELOAD) the shim
 *     initialises it as pythonfmu would (Py_InitializeEx(0): PYTHONHOME and PYTHONPATH
 *     apply) and releases the GIL, so that the slave module can be checked before the
 *     inner library sees it (shim_python_import_check).
 *   - Otherwise candidates are tried in this order, the first usable one is taken:
 *       1. the python executable named by $SPACEROBOT_PYTHON (an explicit override);
 *       2. the interpreter that built the FMU, named in <resources>/build_python.txt,
 *          if it still exists;
 *       3. the first "python3" in the folders of $PATH (/usr/bin:/bin if unset).
 *     Each is run (posix_spawn, no shell, stdin /dev/null, SHIM_PROBE_TIMEOUT_S s at
 *     most) with a short script that prints its version, ABI flags, shared-library
 *     settings (Py_ENABLE_SHARED, LIBDIR, INSTSONAME, LDLIBRARY, MULTIARCH), base_prefix,
 *     executable, sys.path and site-packages folders, and whether numpy imports. It is
 *     refused if it cannot be run, is not CPython 3.SHIM_PYTHON_MIN_MINOR or newer
 *     (what the FMU's Python code needs; pythonfmu's libraries use only C-API functions
 *     that every CPython 3 exports), is a debug or free-threaded build (another object
 *     layout than the inner libraries were compiled for), has no shared libpython, or
 *     cannot import numpy; or if its libpython cannot be loaded or lacks a function used
 *     here.
 *   - The chosen libpython is opened with RTLD_GLOBAL (so the inner library and extension
 *     modules such as numpy's find its symbols), its home is set to the candidate's
 *     base_prefix and its program name to the candidate's executable (a venv's pyvenv.cfg
 *     is found from there), it is initialised without signal handlers
 *     (Py_InitializeEx(0)), the candidate's site-packages folders and any other sys.path
 *     entries it had are added (site.addsitedir, so .pth files work), and the GIL is
 *     released (PyEval_SaveThread): pythonfmu takes it with PyGILState_Ensure in every
 *     call. The interpreter is never finalised (neither does pythonfmu finalise one it did
 *     not start).
 *   - This runs once per shim library (pthread_once); a second FMU of ours in the process
 *     finds the first one's libpython and uses it, so all share one interpreter. (The first
 *     instantiations of two different FMUs made at the same instant on two threads are not
 *     serialised against each other.)
 *   - If no candidate is usable, every instantiate returns NULL with a message that lists
 *     each candidate and why it was refused, and what to install. A refused candidate
 *     before the one used is reported once, as a warning.
 */
#ifndef SHIM_PYTHON_H
#define SHIM_PYTHON_H

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <stdarg.h>
#include <spawn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>
#include <wchar.h>

extern char **environ;

#ifndef SHIM_PYTHON_MIN_MINOR
#define SHIM_PYTHON_MIN_MINOR 10 /* build_fmus.PYTHON_REQUIREMENT: CPython >= 3.10 */
#endif
#define SHIM_PYTHON_ENV "SPACEROBOT_PYTHON"
#define SHIM_BUILD_PYTHON_FILE "build_python.txt"
#define SHIM_PROBE_TIMEOUT_S 30
#define SHIM_PROBE_OUTPUT_MAX 65536

/* The probe: one "key=value" line each (values are paths or versions; a path with a
 * newline is not reported). Written for any Python, so an old one still says its version. */
static const char shim_python_probe[] =
    "import sys\n"
    "w = sys.stdout.write\n"
    "w('version=%d.%d.%d\\n' % tuple(sys.version_info[:3]))\n"
    "w('implementation=%s\\n' % getattr(getattr(sys, 'implementation', None), 'name', '?'))\n"
    "w('abiflags=%s\\n' % getattr(sys, 'abiflags', ''))\n"
    "try:\n"
    "    import sysconfig\n"
    "    v = sysconfig.get_config_var\n"
    "    for k in ('Py_ENABLE_SHARED', 'Py_GIL_DISABLED', 'LIBDIR', 'INSTSONAME',\n"
    "              'LDLIBRARY', 'MULTIARCH'):\n"
    "        w('%s=%s\\n' % (k, v(k) or ''))\n"
    "    w('base_prefix=%s\\n' % getattr(sys, 'base_prefix', sys.prefix))\n"
    "    w('executable=%s\\n' % sys.executable)\n"
    "    import site\n"
    "    for p in site.getsitepackages() + [site.getusersitepackages()]:\n"
    "        if '\\n' not in p: w('site=%s\\n' % p)\n"
    "    for p in sys.path:\n"
    "        if p and '\\n' not in p: w('path=%s\\n' % p)\n"
    "except Exception as e:\n"
    "    w('error=%s: %s\\n' % (type(e).__name__, str(e).replace('\\n', ' ')))\n"
    "try:\n"
    "    import numpy\n"
    "    w('numpy=%s\\n' % numpy.__version__)\n"
    "except Exception as e:\n"
    "    w('numpy_error=%s: %s\\n' % (type(e).__name__, str(e).split('\\n')[0]))\n"
    "sys.stdout.flush()\n";

static struct {
    int state;                   /* 0 not run, 1 usable Python in the process, -1 none */
    char resources[SHIM_PATH_MAX];
    char message[16384];         /* why none is usable, or the refusals before the one used */
    int warning_pending;         /* message holds refusals to report once */
    void *libpython;             /* the libpython the shim loaded, or NULL */
} shim_py;

static pthread_once_t shim_py_once = PTHREAD_ONCE_INIT;
static pthread_mutex_t shim_py_mutex = PTHREAD_MUTEX_INITIALIZER;

/* printf-append to shim_py.message (truncated, never overflowing). */
static void shim_py_note(const char *format, ...) __attribute__((format(printf, 1, 2)));
static void shim_py_note(const char *format, ...)
{
    size_t used = strlen(shim_py.message);
    if (used + 1 >= sizeof shim_py.message)
        return;
    va_list ap;
    va_start(ap, format);
    vsnprintf(shim_py.message + used, sizeof shim_py.message - used, format, ap);
    va_end(ap);
}

/* What the probe printed about one candidate. */
typedef struct {
    char *text;                     /* the probe's whole output (malloc) */
    const char *lines[1024];        /* "key=value" lines, pointers into text */
    size_t n;
} ShimProbe;

static const char *probe_value(const ShimProbe *p, const char *key)
{
    size_t k = strlen(key);
    for (size_t i = 0; i < p->n; ++i)
        if (strncmp(p->lines[i], key, k) == 0 && p->lines[i][k] == '=')
            return p->lines[i] + k + 1;
    return NULL;
}

static double shim_py_now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* Run `python` with the probe; 0 with p filled, or -1 with the reason in `why`. */
static int run_probe(const char *python, ShimProbe *p, char *why, size_t why_size)
{
    memset(p, 0, sizeof *p);
    int out[2];
    if (pipe2(out, O_CLOEXEC) != 0) {
        snprintf(why, why_size, "cannot create a pipe: %s", strerror(errno));
        return -1;
    }
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_adddup2(&actions, out[1], 1);
    posix_spawn_file_actions_adddup2(&actions, out[1], 2);
    char *argv[] = {(char *)python, (char *)"-c", (char *)shim_python_probe, NULL};
    pid_t pid;
    int rc = posix_spawn(&pid, python, &actions, NULL, argv, environ);
    posix_spawn_file_actions_destroy(&actions);
    close(out[1]);
    if (rc != 0) {
        close(out[0]);
        snprintf(why, why_size, "cannot be run: %s", strerror(rc));
        return -1;
    }
    size_t size = 0, cap = 4096;
    p->text = malloc(cap);
    int timed_out = 0;
    double deadline = shim_py_now() + SHIM_PROBE_TIMEOUT_S;
    while (p->text != NULL) {
        int left = (int)((deadline - shim_py_now()) * 1000.0);
        if (left <= 0) {
            timed_out = 1;
            break;
        }
        struct pollfd fd = {out[0], POLLIN, 0};
        int ready = poll(&fd, 1, left);
        if (ready < 0 && errno == EINTR)
            continue;
        if (ready <= 0) {
            timed_out = ready == 0;
            break;
        }
        if (size + 1 >= cap) {
            if (cap >= SHIM_PROBE_OUTPUT_MAX)
                break;
            char *bigger = realloc(p->text, cap * 2);
            if (bigger == NULL)
                break;
            p->text = bigger;
            cap *= 2;
        }
        ssize_t got = read(out[0], p->text + size, cap - 1 - size);
        if (got < 0 && errno == EINTR)
            continue;
        if (got <= 0)
            break;
        size += (size_t)got;
    }
    close(out[0]);
    if (timed_out)
        kill(pid, SIGKILL);
    int status = 0;
    pid_t waited;
    do
        waited = waitpid(pid, &status, 0);
    while (waited < 0 && errno == EINTR);
    if (p->text == NULL) {
        snprintf(why, why_size, "out of memory");
        return -1;
    }
    p->text[size] = '\0';
    if (timed_out) {
        snprintf(why, why_size, "did not answer within %d s", SHIM_PROBE_TIMEOUT_S);
        return -1;
    }
    for (char *line = p->text; *line && p->n < sizeof p->lines / sizeof p->lines[0];) {
        char *end = strchr(line, '\n');
        if (end != NULL)
            *end = '\0';
        if (strchr(line, '=') != NULL)
            p->lines[p->n++] = line;
        if (end == NULL)
            break;
        line = end + 1;
    }
    if (probe_value(p, "version") == NULL) {
        char first[200] = "";
        sscanf(p->text, "%199[^\n]", first);
        if (waited == pid && WIFEXITED(status) && WEXITSTATUS(status) == 127)
            snprintf(why, why_size, "cannot be run (exit status 127)%s%s",
                     first[0] ? ": " : "", first);
        else
            snprintf(why, why_size, "is not a Python that runs the check (%s)",
                     first[0] ? first : "no output");
        return -1;
    }
    return 0;
}

/* The shared libpython a probe describes, into `lib`; 0, or -1 with `why`. */
static int probe_libpython(const ShimProbe *p, char *lib, size_t size, char *why,
                           size_t why_size)
{
    const char *shared = probe_value(p, "Py_ENABLE_SHARED");
    const char *libdir = probe_value(p, "LIBDIR"), *multiarch = probe_value(p, "MULTIARCH");
    const char *base = probe_value(p, "base_prefix");
    const char *names[2] = {probe_value(p, "INSTSONAME"), probe_value(p, "LDLIBRARY")};
    for (int i = 0; i < 2; ++i) {
        const char *name = names[i];
        if (name == NULL || strncmp(name, "libpython", 9) != 0 || strstr(name, ".so") == NULL)
            continue;
        const char *dirs[3][2] = {{libdir, ""}, {libdir, multiarch}, {base, "lib"}};
        for (int d = 0; d < 3; ++d) {
            if (dirs[d][0] == NULL || dirs[d][0][0] != '/' || dirs[d][1] == NULL)
                continue;
            snprintf(lib, size, "%s/%s%s%s", dirs[d][0], dirs[d][1], dirs[d][1][0] ? "/" : "",
                     name);
            if (access(lib, R_OK) == 0)
                return 0;
        }
    }
    snprintf(why, why_size, "has no shared libpython (Py_ENABLE_SHARED=%s, LIBDIR %s, "
             "INSTSONAME %s: no such file; a Python built with --enable-shared is needed, "
             "on Debian/Ubuntu the package libpython3.X)",
             shared && shared[0] ? shared : "0", libdir && libdir[0] ? libdir : "(none)",
             names[0] && names[0][0] ? names[0] : "(none)");
    return -1;
}

/* Why a probed candidate cannot run the FMU (NULL if it can). */
static const char *probe_refusal(const ShimProbe *p, char *why, size_t why_size)
{
    int major = 0, minor = 0;
    const char *version = probe_value(p, "version");
    sscanf(version, "%d.%d", &major, &minor);
    const char *impl = probe_value(p, "implementation");
    const char *abiflags = probe_value(p, "abiflags");
    const char *gil = probe_value(p, "Py_GIL_DISABLED");
    if (major != 3 || minor < SHIM_PYTHON_MIN_MINOR)
        snprintf(why, why_size, "is Python %s; this FMU needs CPython 3.%d or newer", version,
                 SHIM_PYTHON_MIN_MINOR);
    else if (impl != NULL && strcmp(impl, "cpython") != 0)
        snprintf(why, why_size, "is %s %s, not CPython", impl, version);
    else if ((abiflags != NULL && (strchr(abiflags, 'd') || strchr(abiflags, 't'))) ||
             (gil != NULL && strcmp(gil, "1") == 0))
        snprintf(why, why_size, "is a debug or free-threaded build of Python %s (ABI flags "
                 "'%s'); a regular build is needed", version, abiflags ? abiflags : "");
    else if (probe_value(p, "error") != NULL)
        snprintf(why, why_size, "is Python %s but cannot describe itself (%s)", version,
                 probe_value(p, "error"));
    else if (probe_value(p, "numpy") == NULL)
        snprintf(why, why_size, "is Python %s without numpy (%s)", version,
                 probe_value(p, "numpy_error") ? probe_value(p, "numpy_error") : "no answer");
    else
        return NULL;
    return why;
}

/* Python source of a str literal holding the bytes of `s` (any bytes, as os.fsdecode). */
static void py_literal(char *out, size_t size, const char *s)
{
    size_t used = (size_t)snprintf(out, size, "_fsdecode(bytes.fromhex('");
    for (const unsigned char *c = (const unsigned char *)s; *c && used + 8 < size; ++c)
        used += (size_t)snprintf(out + used, size - used, "%02x", *c);
    snprintf(out + used, size - used, "'))");
}

/* The bootstrap functions, looked up in the libpython that was opened. */
typedef struct {
    int (*Py_IsInitialized)(void);
    wchar_t *(*Py_DecodeLocale)(const char *, size_t *);
    void (*Py_SetPythonHome)(const wchar_t *);
    void (*Py_SetProgramName)(const wchar_t *);
    void (*Py_InitializeEx)(int);
    int (*PyRun_SimpleString)(const char *);
    void *(*PyEval_SaveThread)(void);
} ShimPyBoot;

/* Open the candidate's libpython and initialise it; 0, or -1 with `why` (nothing loaded). */
static int start_python(const ShimProbe *p, const char *lib, char *why, size_t why_size)
{
    void *handle = dlopen(lib, RTLD_NOW | RTLD_GLOBAL);
    if (handle == NULL) {
        snprintf(why, why_size, "its libpython %s cannot be loaded: %s", lib, dlerror());
        return -1;
    }
    ShimPyBoot f;
#define SHIM_PY_BOOT(name)                                                     \
    *(void **)&f.name = dlsym(handle, #name);                                  \
    if (f.name == NULL) {                                                      \
        snprintf(why, why_size, "its libpython %s has no " #name, lib);       \
        dlclose(handle);                                                       \
        return -1;                                                             \
    }
    SHIM_PY_BOOT(Py_IsInitialized) SHIM_PY_BOOT(Py_DecodeLocale)
    SHIM_PY_BOOT(Py_SetPythonHome) SHIM_PY_BOOT(Py_SetProgramName)
    SHIM_PY_BOOT(Py_InitializeEx) SHIM_PY_BOOT(PyRun_SimpleString)
    SHIM_PY_BOOT(PyEval_SaveThread)
#undef SHIM_PY_BOOT
    if (f.Py_IsInitialized()) {     /* another FMU brought up this very libpython */
        shim_py.libpython = handle;
        return 0;
    }
    /* Python keeps these two pointers: they live as long as the process. */
    wchar_t *home = f.Py_DecodeLocale(probe_value(p, "base_prefix"), NULL);
    wchar_t *program = f.Py_DecodeLocale(probe_value(p, "executable"), NULL);
    if (home == NULL || program == NULL) {
        snprintf(why, why_size, "its home or executable path cannot be decoded");
        return -1;              /* libpython stays loaded, uninitialised: harmless */
    }
    f.Py_SetPythonHome(home);
    f.Py_SetProgramName(program);
    f.Py_InitializeEx(0);
    /* The candidate's site-packages (site.addsitedir: .pth files work) and any other
     * entries of its sys.path, in its order, where missing. */
    size_t cap = 4096;          /* each entry: its hex literal and < 200 bytes of code */
    for (size_t i = 0; i < p->n; ++i)
        cap += 2 * strlen(p->lines[i]) + 256;
    char *code = malloc(cap), literal[2 * SHIM_PATH_MAX + 64];
    if (code != NULL) {
        size_t used = (size_t)snprintf(code, cap, "import site as _site, sys as _sys\n"
                                       "from os import fsdecode as _fsdecode\n"
                                       "_sites = set()\n");
        for (size_t i = 0; i < p->n && used < cap; ++i)
            if (strncmp(p->lines[i], "site=", 5) == 0) {
                py_literal(literal, sizeof literal, p->lines[i] + 5);
                used += (size_t)snprintf(code + used, cap - used, "_sites.add(%s)\n", literal);
            }
        for (size_t i = 0; i < p->n && used < cap; ++i)
            if (strncmp(p->lines[i], "path=", 5) == 0) {
                py_literal(literal, sizeof literal, p->lines[i] + 5);
                used += (size_t)snprintf(
                    code + used, cap - used, "_p = %s\nif _p not in _sys.path:\n"
                    "    _site.addsitedir(_p) if _p in _sites else _sys.path.append(_p)\n",
                    literal);
            }
        if (used < cap && (size_t)snprintf(code + used, cap - used, "del _site, _sys, "
                                           "_fsdecode, _sites\nglobals().pop('_p', None)\n")
                              < cap - used)
            f.PyRun_SimpleString(code);    /* never a truncated script */
        free(code);
    }
    f.PyEval_SaveThread(); /* release the GIL; the thread state stays the main one */
    shim_py.libpython = handle;
    return 0;
}

/* 1 if `path` is an executable file (no stat(): it needs GLIBC_2.33 when built on a newer
 * glibc); else 0 with errno set (ENOTDIR-free: EISDIR for a folder). */
static int is_executable_file(const char *path)
{
    if (access(path, X_OK) != 0)
        return 0;
    int fd = open(path, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (fd >= 0) {
        close(fd);
        errno = EISDIR;
        return 0;
    }
    return 1;
}

/* The candidate's path from <resources>/build_python.txt into `out` ("" if none). */
static void build_python(const char *resources, char *out, size_t size)
{
    char file[SHIM_PATH_MAX + 64];
    snprintf(file, sizeof file, "%s/%s", resources, SHIM_BUILD_PYTHON_FILE);
    out[0] = '\0';
    FILE *f = fopen(file, "r");
    if (f == NULL)
        return;
    if (fgets(out, (int)size, f) == NULL)
        out[0] = '\0';
    fclose(f);
    out[strcspn(out, "\r\n")] = '\0';
}

/* The first executable "python3" in $PATH into `out` ("" if none). */
static void python3_on_path(char *out, size_t size)
{
    const char *path = getenv("PATH");
    if (path == NULL)
        path = "/usr/bin:/bin";
    out[0] = '\0';
    while (*path) {
        size_t n = strcspn(path, ":");
        if (n > 0 && n < size - 16) {
            snprintf(out, size, "%.*s/python3", (int)n, path);
            if (out[0] == '/' && is_executable_file(out))
                return;
        }
        path += n;
        if (*path == ':')
            ++path;
    }
    out[0] = '\0';
}

/* Try one candidate; 1 if Python now runs in the process, else 0 (reason noted). */
static int try_candidate(int number, const char *label, const char *python)
{
    char why[SHIM_PATH_MAX + 512], lib[SHIM_PATH_MAX];
    shim_py_note("\n  %d. %s", number, label);
    if (python == NULL || python[0] == '\0') {
        shim_py_note(": none");
        return 0;
    }
    shim_py_note(" %s: ", python);
    if (python[0] != '/') {
        shim_py_note("refused: not an absolute path");
        return 0;
    }
    if (!is_executable_file(python)) {
        shim_py_note("refused: not an executable file (%s)", strerror(errno));
        return 0;
    }
    ShimProbe probe;
    int ok = run_probe(python, &probe, why, sizeof why) == 0;
    const char *refusal = ok ? probe_refusal(&probe, why, sizeof why) : why;
    if (refusal == NULL && probe_libpython(&probe, lib, sizeof lib, why, sizeof why) != 0)
        refusal = why;
    if (refusal == NULL && start_python(&probe, lib, why, sizeof why) != 0)
        refusal = why;
    if (refusal != NULL)
        shim_py_note("refused: %s", refusal);
    else
        shim_py_note("used (Python %s, %s)", probe_value(&probe, "version"), lib);
    free(probe.text);
    return refusal == NULL;
}

static void shim_python_start(void)
{
    int (*present)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (present != NULL) { /* a libpython is in the process: use it as it is */
        void (*init)(int) = (void (*)(int))dlsym(RTLD_DEFAULT, "Py_InitializeEx");
        void *(*save)(void) = (void *(*)(void))dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
        if (!present() && init != NULL && save != NULL) {
            init(0);    /* preloaded, not started: as pythonfmu would (PYTHONHOME etc.) */
            save();
        }
        shim_py.state = 1;
        return;
    }
    snprintf(shim_py.message, sizeof shim_py.message, "this process has no Python; the "
             "FMU looked for one (docs: documentation/externalDependencies.txt):");
    char python[SHIM_PATH_MAX];
    const char *override = getenv(SHIM_PYTHON_ENV);
    int found = try_candidate(1, "$" SHIM_PYTHON_ENV, override);
    if (!found) {
        build_python(shim_py.resources, python, sizeof python);
        found = try_candidate(2, "the Python that built the FMU", python);
    }
    if (!found) {
        python3_on_path(python, sizeof python);
        found = try_candidate(3, "python3 on PATH", python);
        if (python[0] == '\0')
            shim_py_note(" (PATH=%s)", getenv("PATH") ? getenv("PATH") : "(unset)");
    }
    if (found) {
        shim_py.state = 1;
        /* worth a warning only if a named candidate was refused before the one used */
        shim_py.warning_pending = strstr(shim_py.message, "refused:") != NULL;
        return;
    }
    shim_py.state = -1;
    shim_py_note("\nInstall Python 3.%d or newer with numpy and a shared libpython, e.g. "
                 "'apt-get install python3-numpy libpython3-dev' (Debian/Ubuntu) or "
                 "'python3 -m pip install -r %s/requirements.txt', or name such a python in "
                 "$" SHIM_PYTHON_ENV ".", SHIM_PYTHON_MIN_MINOR, shim_py.resources);
}

/* Make sure a Python runs in the process before the inner library is loaded (see the top).
 * `resources`: this instance's resource folder (build_python.txt). Returns 0 (ready),
 * 1 (ready; `message` holds refusals to log once as a warning) or -1 (no Python: `message`
 * says what was tried). */
static int shim_python_ensure(const char *resources, char *message, size_t size)
{
    pthread_mutex_lock(&shim_py_mutex);
    if (shim_py.state == 0 && shim_py.resources[0] == '\0')
        snprintf(shim_py.resources, sizeof shim_py.resources, "%s", resources);
    pthread_mutex_unlock(&shim_py_mutex);
    pthread_once(&shim_py_once, shim_python_start);
    int result = shim_py.state == 1 ? 0 : -1;
    pthread_mutex_lock(&shim_py_mutex);
    if (result == 0 && shim_py.warning_pending) {
        shim_py.warning_pending = 0;
        result = 1;
    }
    if (result != 0 && size > 0) {
        size_t n = strnlen(shim_py.message, size - 1);
        memcpy(message, shim_py.message, n);
        message[n] = '\0';
    }
    pthread_mutex_unlock(&shim_py_mutex);
    return result;
}

/* pythonfmu3 0.3.4 crashes the host (SIGSEGV in PySlaveInstance) when the slave module
 * does not import in the running Python (e.g. a Python 3.9 host: the FMU's code needs
 * 3.10); pythonfmu 0.7.0 returns NULL. The FMI 3.0 shim therefore imports the module
 * named in <resources>/slavemodule.txt itself first, with `resources` at the front of
 * sys.path as pythonfmu3 puts it (and taken out again: pythonfmu3 inserts it itself); the
 * module stays in sys.modules, so pythonfmu3's own import finds it. 0 if it imports (or
 * no Python is initialised), -1 with the Python error in `why`. */
__attribute__((unused)) static int shim_python_import_check(const char *resources, char *why,
                                                             size_t size)
{
    typedef struct _object PyObj;
    struct {
        int (*Py_IsInitialized)(void);
        int (*PyGILState_Ensure)(void);
        void (*PyGILState_Release)(int);
        const char *(*Py_GetVersion)(void);
        PyObj *(*PyImport_ImportModule)(const char *);
        PyObj *(*PyObject_GetAttrString)(PyObj *, const char *);
        PyObj *(*PyUnicode_DecodeFSDefault)(const char *);
        int (*PyList_Insert)(PyObj *, long, PyObj *);
        PyObj *(*PyObject_CallFunctionObjArgs)(PyObj *, ...);
        void (*PyErr_Fetch)(PyObj **, PyObj **, PyObj **);
        void (*PyErr_Clear)(void);
        PyObj *(*PyObject_Str)(PyObj *);
        const char *(*PyUnicode_AsUTF8)(PyObj *);
        void (*Py_DecRef)(PyObj *);
    } f;
#define SHIM_PY_FIND(name)                                                     \
    *(void **)&f.name = dlsym(RTLD_DEFAULT, #name);                            \
    if (f.name == NULL)                                                        \
        return 0;
    SHIM_PY_FIND(Py_IsInitialized) SHIM_PY_FIND(PyGILState_Ensure)
    SHIM_PY_FIND(PyGILState_Release) SHIM_PY_FIND(Py_GetVersion)
    SHIM_PY_FIND(PyImport_ImportModule) SHIM_PY_FIND(PyObject_GetAttrString)
    SHIM_PY_FIND(PyUnicode_DecodeFSDefault) SHIM_PY_FIND(PyList_Insert)
    SHIM_PY_FIND(PyObject_CallFunctionObjArgs) SHIM_PY_FIND(PyErr_Fetch)
    SHIM_PY_FIND(PyErr_Clear) SHIM_PY_FIND(PyObject_Str) SHIM_PY_FIND(PyUnicode_AsUTF8)
    SHIM_PY_FIND(Py_DecRef)
#undef SHIM_PY_FIND
    if (!f.Py_IsInitialized())
        return 0;
    char module[256];
    read_slave_module(resources, module, sizeof module);   /* shim_resources.h */
    if (module[0] == '\0')
        return 0;               /* is_slave_resources has refused this folder already */
    int result = 0;
    int gil = f.PyGILState_Ensure();
    PyObj *sys = f.PyImport_ImportModule("sys");
    PyObj *path = sys != NULL ? f.PyObject_GetAttrString(sys, "path") : NULL;
    PyObj *item = path != NULL ? f.PyUnicode_DecodeFSDefault(resources) : NULL;
    int inserted = item != NULL && f.PyList_Insert(path, 0, item) == 0;
    PyObj *imported = inserted ? f.PyImport_ImportModule(module) : NULL;
    if (inserted && imported == NULL) {
        PyObj *type = NULL, *value = NULL, *traceback = NULL;
        f.PyErr_Fetch(&type, &value, &traceback);
        PyObj *type_name = type != NULL ? f.PyObject_GetAttrString(type, "__name__") : NULL;
        PyObj *text = value != NULL ? f.PyObject_Str(value) : NULL;
        const char *t = type_name != NULL ? f.PyUnicode_AsUTF8(type_name) : NULL;
        const char *v = text != NULL ? f.PyUnicode_AsUTF8(text) : NULL;
        char version[32] = "";
        sscanf(f.Py_GetVersion(), "%31s", version);
        snprintf(why, size, "the Python that runs this FMU (Python %s) cannot import its "
                 "module '%s': %s: %s (this FMU needs CPython 3.%d or newer with numpy)",
                 version, module, t ? t : "error", v ? v : "(no message)",
                 SHIM_PYTHON_MIN_MINOR);
        PyObj *objects[] = {type, value, traceback, type_name, text};
        for (int i = 0; i < 5; ++i)
            if (objects[i] != NULL)
                f.Py_DecRef(objects[i]);
        f.PyErr_Clear();
        result = -1;
    }
    if (inserted) {             /* take our entry out again */
        PyObj *remove = f.PyObject_GetAttrString(path, "remove");
        PyObj *done = remove != NULL ? f.PyObject_CallFunctionObjArgs(remove, item, NULL) : NULL;
        if (done != NULL)
            f.Py_DecRef(done);
        if (remove != NULL)
            f.Py_DecRef(remove);
    }
    PyObj *objects[] = {imported, item, path, sys};
    for (int i = 0; i < 4; ++i)
        if (objects[i] != NULL)
            f.Py_DecRef(objects[i]);
    f.PyErr_Clear();
    f.PyGILState_Release(gil);
    return result;
}

#endif /* SHIM_PYTHON_H */
