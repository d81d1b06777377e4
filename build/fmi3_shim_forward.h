/*
 * fmi3_shim_forward.h - the plain FMI 3.0 functions: forwarded to the inner after their checks
 * (generated from fmpy's fmi3FunctionTypes.h into fmi3_forwarders.h), and the argument checks
 * the hand-written functions use too. Included by fmi3_status_shim.c (one translation
 * unit), after its state checks.
 */

/* Macros of the generated forwarders (fmi3_forwarders.h). */
#define SHIM_FORWARD(instance, name, checks, call)                             \
    do {                                                                       \
        SHIM_BEGIN(instance, name)                                             \
        checks                                                                 \
        return SHIM_MOVE(name, end_call(s_, call));                            \
    } while (0)

#define SHIM_UNSUPPORTED(instance, name)                                       \
    do {                                                                       \
        SHIM_BEGIN(instance, name)                                             \
        return shim_message(s_, fmi3Error, "%s is not supported by this FMU "  \
                            "(pythonfmu3 0.3.4 does not implement it)", fn_);  \
    } while (0)

/* An output argument written on every return path: a defined value first. */
#define SHIM_PRESET(pointer)                                                   \
    if ((pointer) != NULL)                                                     \
        *(pointer) = 0;

#define SHIM_CHECK_VALUES(n_refs, n_values)                                    \
    if ((n_values) != (n_refs))                                                \
        return shim_message(s_, fmi3Error, "%s: nValues = %zu must equal "     \
                            "nValueReferences = %zu (all variables of this FMU are scalars)", \
                            fn_, (size_t)(n_values), (size_t)(n_refs));

#define SHIM_CHECK_COUNT(n, field)                                             \
    if ((n) != s_->field)                                                      \
        return shim_message(s_, fmi3Error, "%s: " #n " = %zu, but this FMU has %zu", \
                            fn_, (size_t)(n), s_->field);

#define SHIM_CHECK_ARRAY(array, n)                                             \
    if ((array) == NULL && (n) > 0)                                            \
        return shim_message(s_, fmi3Error, "%s: " #array " is NULL (" #n " = %zu)", \
                            fn_, (size_t)(n));

#define SHIM_CHECK_POINTER(pointer)                                            \
    if ((pointer) == NULL)                                                     \
        return shim_message(s_, fmi3Error, "%s: " #pointer " is NULL", fn_);

#define SHIM_FORWARDERS
#include "fmi3_forwarders.h" /* the plain functions */
