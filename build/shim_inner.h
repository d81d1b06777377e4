/*
 * shim_inner.h - the inner library (pythonfmu's) beside the shim: its path, and its
 * interpreter finalised before the process's exit handlers. Part of shim_common.h.
 */
#ifndef SHIM_INNER_H
#define SHIM_INNER_H

/* pythonfmu 0.7.0's and pythonfmu3 0.3.4's exit-time use-after-free: the interpreter
 * state is a global std::shared_ptr whose C++ static destructor runs at exit *before* the
 * library's __attribute__((destructor)) finalizePythonInterpreter(), which then writes into
 * the freed block (valgrind: invalid read in finalizePythonInterpreter; intermittent
 * "corrupted double-linked list" aborts after all work was done). Calling
 * finalizePythonInterpreter() from an atexit handler registered right after the inner
 * library is loaded (after its static constructors) runs it before that static destructor
 * (exit handlers run in reverse order), so both later resets find the state already
 * released. The shim pins itself (RTLD_NODELETE) so the handler's code stays mapped when a
 * host unloads the FMU before exit; the inner library cannot be unloaded anyway (it has
 * GNU_UNIQUE symbols). `self`: an address inside the shim. */
static void (*inner_finalize)(void);

static void finalize_inner_at_exit(void)
{
    if (inner_finalize != NULL)
        inner_finalize();
}

static void finalize_inner_before_exit(void *inner_handle, void *self)
{
    Dl_info info;
    inner_finalize = (void (*)(void))dlsym(inner_handle, "finalizePythonInterpreter");
    if (inner_finalize != NULL && dladdr(self, &info) &&
        dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE) != NULL)
        atexit(finalize_inner_at_exit);
}

/* "<dir>/<MODEL_NAME>.so" (the library holding `self`) -> "<dir>/<MODEL_NAME><suffix>"
 * into `path`; 0, or -1 with the reason in `error`. */
static int inner_library_path(void *self, const char *shim_name, const char *suffix, char *path,
                              size_t size, char *error, size_t error_size)
{
    Dl_info info;
    if (!dladdr(self, &info) || info.dli_fname == NULL) {
        snprintf(error, error_size, "%s: cannot determine the path of the shim library",
                 shim_name);
        return -1;
    }
    size_t stem = strlen(info.dli_fname);
    if (stem > 3 && strcmp(info.dli_fname + stem - 3, ".so") == 0)
        stem -= 3;
    if ((size_t)snprintf(path, size, "%.*s%s", (int)stem, info.dli_fname, suffix) >= size) {
        snprintf(error, error_size, "%s: path of the inner library too long", shim_name);
        return -1;
    }
    return 0;
}

#endif /* SHIM_INNER_H */
