/*
 * fmi3_shim_resources.h - the instantiate functions' resourcePath: checked, and the path pythonfmu3
 * is given (a private link where it would misread it). Included by fmi3_status_shim.c
 * (one translation unit).
 */

/* Check resourcePath (an absolute path of this FMU's resources folder) and copy it
 * without trailing '/' into `path`. Returns 0, or -1 with the reason in `why`. */
static int resource_path(const char *resource, char *path, size_t size, char *why,
                         size_t why_size)
{
    const char *expected = "expected the absolute path of the FMU's resources folder, "
                           "such as /tmp/unzipped/resources/";
    if (resource == NULL || *resource == '\0') {
        snprintf(why, why_size, "resourcePath is %s; %s",
                 resource == NULL ? "NULL" : "empty", expected);
        return -1;
    }
    if (resource[0] != '/') {
        snprintf(why, why_size, "resourcePath '%s' is not an absolute path (FMI 3.0 passes "
                 "a path, not a URI); %s", resource, expected);
        return -1;
    }
    size_t n = strlen(resource);
    if (n >= size) {
        snprintf(why, why_size, "resourcePath '%s' is too long", resource);
        return -1;
    }
    memcpy(path, resource, n + 1);
    while (n > 1 && path[n - 1] == '/')
        path[--n] = '\0';
    return is_slave_resources("resourcePath", resource, path, why, why_size) ? 0 : -1;
}

/* The path given to pythonfmu3: `path` + "/", or a private link to it (s->link_dir) where
 * pythonfmu3 would misread it (inner_location). Returns 0 or -1 with `why`. */
static int inner_resource_path(ShimInstance *s, const char *path, char *out, size_t size,
                               char *why, size_t why_size)
{
    return inner_location(path, "", "/", 1, "fmi3shim-", &s->link_dir, out, size, why, why_size);
}
