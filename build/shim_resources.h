/*
 * shim_resources.h - the FMU's resources folder: is it this FMU's (slavemodule.txt), and a private
 * link to it for paths pythonfmu cannot take. Part of shim_common.h.
 */
#ifndef SHIM_RESOURCES_H
#define SHIM_RESOURCES_H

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

/* What the inner library is given for this FMU's resources folder `path`: `head` + path +
 * `tail` ("file://" + path for pythonfmu, path + "/" for pythonfmu3), or the same around a
 * symlink to `path` in a new private folder (`prefix`..., stored in *link_dir, removed with
 * remove_private_link) when the inner would misread `path`: it contains "%20" (pythonfmu
 * and pythonfmu3 replace it by a space), is not UTF-8 (their Python call cannot take it)
 * or, with `file_uri_misread`, contains "file://" (pythonfmu3 strips it wherever it is).
 * Returns 0, or -1 with the reason in `why`. */
static int inner_location(const char *path, const char *head, const char *tail,
                          int file_uri_misread, const char *prefix, char **link_dir, char *out,
                          size_t size, char *why, size_t why_size)
{
    if (strstr(path, "%20") == NULL && !(file_uri_misread && strstr(path, "file://") != NULL) &&
        is_utf8((const unsigned char *)path)) {
        if ((size_t)snprintf(out, size, "%s%s%s", head, path, tail) >= size) {
            snprintf(why, why_size, "resource path '%s' is too long", path);
            return -1;
        }
        return 0;
    }
    char link[320];
    if (make_private_link(prefix, path, link, sizeof link, link_dir, why, why_size) != 0)
        return -1;
    snprintf(out, size, "%s%s%s", head, link, tail);
    return 0;
}

#endif /* SHIM_RESOURCES_H */
