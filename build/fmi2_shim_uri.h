/*
 * fmi2_shim_uri.h - fmi2Instantiate's arguments: the resource URI decoded and checked, the
 * location pythonfmu is given. Included by fmi2_status_shim.c (one translation unit).
 */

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

/* The location given to pythonfmu for `path`: "file://" + path, or a private link to it
 * where pythonfmu would misread the path (see the rules at the top; inner_location). */
static int pythonfmu_location(ShimComponent *s, const char *path, char *location,
                              size_t size, char *why, size_t why_size)
{
    return inner_location(path, "file://", "", 0, "fmi2shim-", &s->link_dir, location, size,
                          why, why_size);
}

static void remove_link(ShimComponent *s)
{
    remove_private_link(&s->link_dir);
}

