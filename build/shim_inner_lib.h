/*
 * shim_inner_lib.h - the inner library (pythonfmu's or pythonfmu3's, beside the shim): opened
 * once per process (pthread_once: load_inner) with RTLD_NOW | RTLD_LOCAL, its FMI functions
 * resolved into inner_lib, or inner_lib.error saying why not. Included by each shim after
 * it has defined:
 *   SHIM_NAME             the messages' prefix ("fmi2_status_shim", "fmi3_status_shim")
 *   SHIM_FMI              the FMI functions' prefix ("fmi2", "fmi3")
 *   SHIM_INNER_TYPE(name) the type of FMI function `name` (fmi2<name>TYPE, fmi3<name>TYPE)
 *   INNER_SUFFIX          what turns the shim's file name into the inner library's
 *   SHIM_INNER_FUNCTIONS  the X-macro of the functions forwarded (the generated forwarders)
 */
#ifndef SHIM_INNER_LIB_H
#define SHIM_INNER_LIB_H

static struct {
    void *handle; /* NULL if loading failed; then `error` says why */
    char error[SHIM_PATH_MAX + 1024];
#define SHIM_DECLARE_POINTER(name) SHIM_INNER_TYPE(name) *name;
    SHIM_INNER_FUNCTIONS(SHIM_DECLARE_POINTER)
#undef SHIM_DECLARE_POINTER
} inner_lib;

static pthread_once_t inner_lib_once = PTHREAD_ONCE_INIT;

/* pthread_once routine: open the inner library and resolve its functions. */
static void load_inner(void)
{
    /* "<dir>/<MODEL_NAME>.so" -> "<dir>/<MODEL_NAME><INNER_SUFFIX>" */
    char path[SHIM_PATH_MAX];
    if (inner_library_path((void *)&load_inner, SHIM_NAME, INNER_SUFFIX, path, sizeof path,
                           inner_lib.error, sizeof inner_lib.error) != 0)
        return;
    void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (handle == NULL) {
        snprintf(inner_lib.error, sizeof inner_lib.error,
                 SHIM_NAME ": cannot load the Python FMU library %s: %s (see "
                 "documentation/externalDependencies.txt)", path, dlerror());
        return;
    }
#define SHIM_RESOLVE(name)                                                     \
    inner_lib.name = (SHIM_INNER_TYPE(name) *)dlsym(handle, SHIM_FMI #name);   \
    if (inner_lib.name == NULL) {                                              \
        snprintf(inner_lib.error, sizeof inner_lib.error,                      \
                 SHIM_NAME ": %s does not export " SHIM_FMI #name, path);      \
        dlclose(handle);                                                       \
        return;                                                                \
    }
    SHIM_INNER_FUNCTIONS(SHIM_RESOLVE)
#undef SHIM_RESOLVE
    inner_lib.handle = handle;
    finalize_inner_before_exit(handle, (void *)&load_inner); /* see shim_inner.h */
}

#endif /* SHIM_INNER_LIB_H */
