/*
 * shim_log.h - a shim's messages and statuses: the category of a message that came without one,
 * a call's status after what was logged during it, the host's category filter.
 * Part of shim_common.h.
 */
#ifndef SHIM_LOG_H
#define SHIM_LOG_H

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

#endif /* SHIM_LOG_H */
