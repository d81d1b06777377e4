/*
 * shim_state_machine.h - the FMI state machine's moves and the registry of the FMU states an
 * instance handed out. Part of shim_common.h.
 */
#ifndef SHIM_STATE_MACHINE_H
#define SHIM_STATE_MACHINE_H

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

#endif /* SHIM_STATE_MACHINE_H */
