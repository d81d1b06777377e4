/*
 * c_host_common.h - what tests/fmi2_c_host.c and tests/fmi3_c_host.c share: their
 * command line, loading the binary with dlopen, resolving its functions and the LOG line.
 */
#include <dlfcn.h>
#include <link.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* "(null)" on the command line stands for a NULL pointer */
static const char *arg(const char *text) { return strcmp(text, "(null)") == 0 ? NULL : text; }

/* print a logged message verbatim (the FMUs pass finished text) */
static void print_log(int status, const char *category, const char *message)
{
    printf("LOG %d %s %s\n", status, category ? category : "(null)",
           message ? message : "(null)");
    fflush(stdout);
}

static int count_libpython(struct dl_phdr_info *info, size_t size, void *data)
{
    (void)size;
    if (info->dlpi_name != NULL && strstr(info->dlpi_name, "/libpython") != NULL)
        ++*(int *)data;
    return 0;
}

/* After each instance: "RSS <kB>" (resident memory, /proc/self/statm) and
 * "LIBPYTHON <n>" (how many libpython files are loaded in the process). */
static void print_process_facts(void)
{
    long pages = -1, resident = -1;
    FILE *f = fopen("/proc/self/statm", "r");
    if (f != NULL) {
        if (fscanf(f, "%ld %ld", &pages, &resident) != 2)
            resident = -1;
        fclose(f);
    }
    int n = 0;
    dl_iterate_phdr(count_libpython, &n);
    printf("RSS %ld\nLIBPYTHON %d\n", resident < 0 ? -1 : resident * (sysconf(_SC_PAGESIZE) / 1024), n);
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
