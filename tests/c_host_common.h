/*
 * c_host_common.h - what tests/fmi2_c_host.c and tests/fmi3_c_host.c share: their
 * command line, loading the binary with dlopen, resolving its functions and the LOG line.
 */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* "(null)" on the command line stands for a NULL pointer */
static const char *arg(const char *text) { return strcmp(text, "(null)") == 0 ? NULL : text; }

/* print a logged message verbatim (the FMUs pass finished text) */
static void print_log(int status, const char *category, const char *message)
{
    printf("LOG %d %s %s\n", status, category ? category : "(null)",
           message ? message : "(null)");
    fflush(stdout);
}

/* Check the argument count and dlopen argv[1]: the library, or NULL after printing why
 * (*exit_code: 1 for a wrong usage, 2 for a binary that cannot be loaded). */
static void *open_binary(int argc, char **argv, const char *usage, int *exit_code)
{
    if (argc < 7) {
        fprintf(stderr, "usage: %s %s\n", argv[0], usage);
        *exit_code = 1;
        return NULL;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        *exit_code = 2;
    }
    return lib;
}

/* declare `name`, the FMU's function PREFIX##name (of type PREFIX##name##TYPE), or return 2 */
#define RESOLVE_FROM(lib, prefix, name)                                        \
    prefix##name##TYPE *name = (prefix##name##TYPE *)dlsym(lib, #prefix #name); \
    if (name == NULL) {                                                        \
        fprintf(stderr, "missing " #prefix #name "\n");                        \
        return 2;                                                              \
    }
