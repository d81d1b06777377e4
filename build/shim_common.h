/*
 * shim_common.h - what fmi2_status_shim.c and fmi3_status_shim.c share: the parts that do
 * not depend on the FMI version (docs/design.md, sections 9 and 11). Included once by each
 * shim (static functions only); the FMI status values are passed as ints (0 OK .. 4 Fatal,
 * the same in FMI 2.0 and 3.0).
 */
#ifndef SHIM_COMMON_H
#define SHIM_COMMON_H

#include <dirent.h>
#include <dlfcn.h>
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define SHIM_PATH_MAX 4096

/* The declared log category of a message of `status` that came without one. */
static const char *status_category(int status)
{
    switch (status) {
    case 1: return "logStatusWarning";
    case 2: return "logStatusDiscard";
    case 3: return "logStatusError";
    case 4: return "logStatusFatal";
    default: return "logAll";
    }
}

/* The status of a forwarded call that returned `status`: an inner Fatal (4) marks the
 * instance dead; an error logged during the call turns OK, Warning, Discard into Error (3). */
static int call_status(int *dead, int error_logged, int status)
{
    if (status == 4)
        *dead = 1;
    if (error_logged && status >= 0 && status <= 2)
        return 3;
    return status;
}

/* 1 if the host wants messages of `category`: logging on and (no filter or listed). */
static int wants_category(int logging_on, size_t n, char *const *list, const char *category)
{
    if (!logging_on)
        return 0;
    if (n == 0)
        return 1;
    for (size_t i = 0; i < n; ++i)
        if (category != NULL && strcmp(list[i], category) == 0)
            return 1;
    return 0;
}

static void free_category_list(char ***list, size_t *n)
{
    for (size_t i = 0; i < *n; ++i)
        free((*list)[i]);
    free(*list);
    *list = NULL;
    *n = 0;
}

/* A copy of the host's category list (NULL entries become ""); 0, or -1 (out of memory). */
static int copy_categories(size_t n, const char *const categories[], char ***out)
{
    char **copy = NULL;
    if (n > 0) {
        copy = calloc(n, sizeof *copy);
        if (copy == NULL)
            return -1;
        for (size_t i = 0; i < n; ++i) {
            copy[i] = strdup(categories[i] != NULL ? categories[i] : "");
            if (copy[i] == NULL) {
                for (size_t j = 0; j < i; ++j)
                    free(copy[j]);
                free(copy);
                return -1;
            }
        }
    }
    *out = copy;
    return 0;
}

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

/* 1 if the NUL-terminated bytes are well-formed UTF-8 (RFC 3629: no overlong
 * forms, no surrogates, nothing above U+10FFFF), which Python decodes. */
static int is_utf8(const unsigned char *p)
{
    while (*p) {
        unsigned char c = p[0], d = p[1];
        int n = c < 0x80 ? 0 : (c >> 5) == 0x6 ? 1 : (c >> 4) == 0xe ? 2
                : (c >> 3) == 0x1e ? 3 : -1;
        if (n < 0 || (n == 1 && c < 0xc2) || (c == 0xe0 && d < 0xa0) ||
            (c == 0xed && d >= 0xa0) || (c == 0xf0 && d < 0x90) ||
            (c == 0xf4 && d >= 0x90) || c > 0xf4)
            return 0;
        for (int i = 1; i <= n; ++i)
            if ((p[i] & 0xc0) != 0x80)
                return 0;
        p += n + 1;
    }
    return 1;
}

/* The first line of `<resources>/slavemodule.txt` (the slave's module name, pythonfmu's
 * convention) into `module`; "" if the file is missing or empty. */
static void read_slave_module(const char *resources, char *module, size_t size)
{
    char file[SHIM_PATH_MAX + 32];
    module[0] = '\0';
    snprintf(file, sizeof file, "%s/slavemodule.txt", resources);
    FILE *f = fopen(file, "r");
    if (f == NULL)
        return;
    if (fgets(module, (int)size, f) == NULL)
        module[0] = '\0';
    fclose(f);
    module[strcspn(module, "\r\n")] = '\0';
}

/* 1 if `path` (no trailing '/') is a readable folder holding slavemodule.txt that names a
 * module file in it (pythonfmu and pythonfmu3 crash the host otherwise); else 0 with the
 * reason in `why`, prefixed by "<argument> '<value>': " (the argument the host passed). */
static int is_slave_resources(const char *argument, const char *value, const char *path,
                              char *why, size_t why_size)
{
    DIR *dir = opendir(path);
    if (dir == NULL) {
        snprintf(why, why_size, "%s '%s': cannot open the folder '%s': %s", argument, value,
                 path, strerror(errno));
        return 0;
    }
    closedir(dir);
    char module[256], file[SHIM_PATH_MAX + sizeof module + 8];         /* path/module.py */
    read_slave_module(path, module, sizeof module);
    int found = 0;
    if (module[0] != '\0' && strchr(module, '/') == NULL) {
        snprintf(file, sizeof file, "%s/%s.py", path, module);
        found = access(file, R_OK) == 0;
    }
    if (!found)
        snprintf(why, why_size, "%s '%s': the folder '%s' is not the resources folder of this "
                 "FMU (no readable slavemodule.txt naming a module file in it)", argument, value,
                 path);
    return found;
}

/* A symlink "resources" to `path` in a new private folder "<TMPDIR or /tmp>/<prefix>XXXXXX"
 * (for a path the inner library would misread): the link's path into `link` (size > 320),
 * the folder into *link_dir (strdup). 0, or -1 with `why`. */
static int make_private_link(const char *prefix, const char *path, char *link, size_t size,
                             char **link_dir, char *why, size_t why_size)
{
    const char *base = getenv("TMPDIR");
    if (base == NULL || base[0] != '/' || strchr(base, '%') != NULL ||
        strstr(base, "file://") != NULL || !is_utf8((const unsigned char *)base) ||
        strlen(base) > 256)
        base = "/tmp";
    char dir[300];
    snprintf(dir, sizeof dir, "%s/%sXXXXXX", base, prefix);
    if (mkdtemp(dir) == NULL) {
        snprintf(why, why_size, "cannot create a folder in %s for a symlink to the "
                 "resource path '%s': %s", base, path, strerror(errno));
        return -1;
    }
    snprintf(link, size, "%s/resources", dir);
    if (symlink(path, link) != 0) {
        snprintf(why, why_size, "cannot create a symlink in %s to the resource path "
                 "'%s': %s", dir, path, strerror(errno));
        rmdir(dir);
        return -1;
    }
    *link_dir = strdup(dir);
    if (*link_dir == NULL) {
        unlink(link);
        rmdir(dir);
        snprintf(why, why_size, "out of memory");
        return -1;
    }
    return 0;
}

static void remove_private_link(char **link_dir)
{
    if (*link_dir == NULL)
        return;
    char link[320];
    snprintf(link, sizeof link, "%s/resources", *link_dir);
    unlink(link);
    rmdir(*link_dir);
    free(*link_dir);
    *link_dir = NULL;
}

/* ---------------------------------------------------------------------------
 * Serialized FMU states: a frame checked before the inner library sees the bytes
 *
 *   bytes 0-7    the magic of the shim's FMI version ("SRFMUST1" / "SRFMUST3")
 *   bytes 8-14   payload size (little endian)
 *   byte  15     the state machine's state recorded with the FMU state (1 + the index of
 *                the state in the generated fmi<2|3>_states.h; fmu_runtime/fmi_states.py)
 *   bytes 16-19  CRC-32 of the payload (little endian)
 *   bytes 20-23  CRC-32 of the model identifier (this library's file name)
 *   bytes 24-    the inner's serialized state
 * ------------------------------------------------------------------------- */

#define STATE_HEADER 24

static uint32_t crc32_of(const unsigned char *p, size_t n)
{
    uint32_t crc = 0xFFFFFFFFu;
    while (n--) {
        crc ^= *p++;
        for (int k = 0; k < 8; ++k)
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

/* Model identifier (file name of this library without ".so") into buf. */
static const char *state_model_identifier(char *buf, size_t n)
{
    Dl_info info;
    const char *name = "unknown";
    if (dladdr((void *)&crc32_of, &info) && info.dli_fname != NULL) {
        const char *slash = strrchr(info.dli_fname, '/');
        name = slash != NULL ? slash + 1 : info.dli_fname;
    }
    size_t len = strlen(name);
    if (len > 3 && strcmp(name + len - 3, ".so") == 0)
        len -= 3;
    snprintf(buf, n, "%.*s", (int)len, name);
    return buf;
}

static void put_le(unsigned char *p, uint64_t v, int nbytes)
{
    for (int i = 0; i < nbytes; ++i)
        p[i] = (unsigned char)(v >> (8 * i));
}

static uint64_t get_le(const unsigned char *p, int nbytes)
{
    uint64_t v = 0;
    for (int i = 0; i < nbytes; ++i)
        v |= (uint64_t)p[i] << (8 * i);
    return v;
}

/* Write the header of a frame of `size` bytes whose payload the inner has written;
 * `machine` is the bit of the state machine's state recorded with the FMU state. */
static void write_state_frame(unsigned char *frame, size_t size, const char *magic,
                              const char *model, unsigned machine)
{
    memcpy(frame, magic, 8);
    put_le(frame + 8, (uint64_t)(size - STATE_HEADER), 7);
    frame[15] = (unsigned char)(1 + __builtin_ctz(machine));
    put_le(frame + 16, crc32_of(frame + STATE_HEADER, size - STATE_HEADER), 4);
    put_le(frame + 20, crc32_of((const unsigned char *)model, strlen(model)), 4);
}

/* Why `frame` is not a serialized state of `model` (NULL if it is one); the state
 * machine has `n_machine_states` states. */
static const char *state_frame_problem(const unsigned char *frame, size_t size,
                                       const char *magic, const char *model,
                                       int n_machine_states)
{
    if (frame == NULL || size < STATE_HEADER || memcmp(frame, magic, 8) != 0)
        return "not a serialized FMU state of this model (no state header)";
    if (get_le(frame + 8, 7) != (uint64_t)(size - STATE_HEADER))
        return "the serialized state is truncated or has extra bytes";
    if (frame[15] < 1 || frame[15] > n_machine_states)
        return "the serialized state is corrupted (no state machine state)";
    if (get_le(frame + 20, 4) != crc32_of((const unsigned char *)model, strlen(model)))
        return "the serialized state belongs to another model";
    if (get_le(frame + 16, 4) != crc32_of(frame + STATE_HEADER, size - STATE_HEADER))
        return "the serialized state is corrupted (checksum mismatch)";
    return NULL;
}

/* The state machine's state (a bit) recorded in a frame that passed state_frame_problem. */
static unsigned state_frame_machine(const unsigned char *frame)
{
    return 1u << (frame[15] - 1);
}

/* ---------------------------------------------------------------------------
 * The FMI state machine (fmu_runtime/fmi_states.py; docs/design.md, section 15)
 *
 * The generated fmi<2|3>_states.h gives each state a bit (SHIM_STATE_<name>) and each
 * function and instance kind the mask of its allowed states (SHIM_MASK_<function>_<kind>),
 * the state after it succeeded (SHIM_TO_..., 0: unchanged, -1: the restored FMU state's)
 * and the allowed states as text (SHIM_ALLOWED_...). The shims check the mask at the entry
 * of every function and apply SHIM_TO after an OK or Warning.
 * ------------------------------------------------------------------------- */

/* The name of the state `bit` among `names` (the generated shim_state_names). */
static const char *machine_state_name(unsigned bit, const char *const names[], int n)
{
    for (int i = 0; i < n; ++i)
        if (bit == 1u << i)
            return names[i];
    return "an unknown state";
}

/* `status` (an FMI status as int); the instance moves to `to` (> 0) if it is OK or Warning. */
static int machine_move(unsigned *state, int to, int status)
{
    if (to > 0 && status <= 1)
        *state = (unsigned)to;
    return status;
}

/* The FMU states an instance handed out (fmi*GetFMUState, fmi*DeSerializeFMUState), each
 * with the state machine's state it records: a pointer that is not among them (NULL, freed,
 * another instance's) is refused with Error before the inner library sees it. */
typedef struct {
    void *state;
    unsigned machine;
} SavedState;

typedef struct {
    SavedState *items;
    size_t n, capacity;
} StateRegistry;

static SavedState *registry_find(StateRegistry *r, const void *state)
{
    for (size_t i = 0; state != NULL && i < r->n; ++i)
        if (r->items[i].state == state)
            return &r->items[i];
    return NULL;
}

/* Record `state` (or update its entry); 0, or -1 (out of memory). */
static int registry_put(StateRegistry *r, void *state, unsigned machine)
{
    SavedState *found = registry_find(r, state);
    if (found != NULL) {
        found->machine = machine;
        return 0;
    }
    if (r->n == r->capacity) {
        size_t capacity = r->capacity ? 2 * r->capacity : 8;
        SavedState *items = realloc(r->items, capacity * sizeof *items);
        if (items == NULL)
            return -1;
        r->items = items;
        r->capacity = capacity;
    }
    r->items[r->n].state = state;
    r->items[r->n].machine = machine;
    r->n++;
    return 0;
}

static void registry_drop(StateRegistry *r, const void *state)
{
    SavedState *found = registry_find(r, state);
    if (found != NULL)
        *found = r->items[--r->n];
}

static void registry_free(StateRegistry *r)
{
    free(r->items);
    r->items = NULL;
    r->n = r->capacity = 0;
}

#endif /* SHIM_COMMON_H */
