/*
 * fmi2_shim_forward.h - the plain FMI 2.0 functions: forwarded to the inner after their checks
 * (generated from fmpy's fmi2FunctionTypes.h into fmi2_forwarders.h). Included by
 * fmi2_status_shim.c (one translation unit), after its state checks.
 */

/* Macros of the generated forwarders (fmi2_forwarders.h): FMI function `name` (a token)
 * of instance `c`, its `checks`, then `call` to the inner and the state transition. */
#define SHIM_FORWARD(c, name, checks, call)                                    \
    do {                                                                       \
        BEGIN_LIVE_CALL(s_, c, name);                                          \
        const char *fn_ = #name;                                               \
        (void)fn_;                                                             \
        checks                                                                 \
        return MOVE(s_, name, end_call(s_, call));                             \
    } while (0)

/* An array with a count > 0 must not be NULL (pythonfmu would read through it). */
#define SHIM_CHECK_ARRAY(array, n)                                             \
    if ((array) == NULL && (n) > 0)                                            \
        return null_argument(s_, fn_, #array, #n, n);

#define SHIM_FORWARDERS
#include "fmi2_forwarders.h" /* the plain functions */

