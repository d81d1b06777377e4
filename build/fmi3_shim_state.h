/*
 * fmi3_shim_state.h - the FMI 3.0 FMU states: handed out, checked and restored with the state
 * machine's state, serialized in shim_state_frame.h's frame. Included by fmi3_status_shim.c
 * (one translation unit).
 */

/* An FMU-state argument that is not a state this instance handed out: refused. */
static fmi3Status foreign_state(const ShimInstance *s, const char *function, const void *state)
{
    return shim_message(s, fmi3Error, "%s refused: FMUState %s", function, state == NULL
                        ? "is NULL" : "is not an FMU state of this instance (not from its "
                        "fmi3GetFMUState / fmi3DeserializeFMUState, or already freed)");
}

/* Record the FMU state *FMUState that the inner has just handed out for `reused` (the
 * host's pointer before the call); `status` or fmi3Error (out of memory). */
static fmi3Status register_state(ShimInstance *s, fmi3FMUState reused, fmi3FMUState state,
                                 unsigned machine, fmi3Status status)
{
    if (status > fmi3Warning)
        return status;
    if (state != reused)
        registry_drop(&s->saved, reused);
    if (registry_put(&s->saved, state, machine) != 0)
        return shim_message(s, fmi3Error, "fmi3_status_shim: out of memory");
    return status;
}

FMI3_Export fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    SHIM_BEGIN(instance, fmi3GetFMUState)
    SHIM_CHECK_POINTER(FMUState)
    if (*FMUState != NULL) { /* a state to reuse: pythonfmu3 would leak it */
        fmi3FMUState reused = *FMUState;
        if (registry_find(&s_->saved, reused) == NULL)
            return foreign_state(s_, fn_, reused);
        fmi3Status status = end_call(s_, inner_lib.FreeFMUState(s_->inner, FMUState));
        if (status > fmi3Warning)
            return status;
        registry_drop(&s_->saved, reused);
        *FMUState = NULL;
        s_->error_logged = 0;
    }
    fmi3Status status = end_call(s_, inner_lib.GetFMUState(s_->inner, FMUState));
    return register_state(s_, NULL, *FMUState, s_->state, status);
}

FMI3_Export fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    SHIM_BEGIN(instance, fmi3SetFMUState)
    SavedState *saved = registry_find(&s_->saved, FMUState);
    if (saved == NULL)
        return foreign_state(s_, fn_, FMUState);
    unsigned machine = saved->machine;
    fmi3Status status = end_call(s_, inner_lib.SetFMUState(s_->inner, FMUState));
    if (status <= fmi3Warning) /* SHIM_TO_fmi3SetFMUState: the recorded state */
        s_->state = machine;
    return status;
}

FMI3_Export fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    SHIM_BEGIN(instance, fmi3FreeFMUState)
    SHIM_CHECK_POINTER(FMUState)
    if (*FMUState == NULL)
        return fmi3OK; /* nothing to free */
    fmi3FMUState state = *FMUState;
    if (registry_find(&s_->saved, state) == NULL)
        return foreign_state(s_, fn_, state);
    fmi3Status status = end_call(s_, inner_lib.FreeFMUState(s_->inner, FMUState));
    if (status <= fmi3Warning) {
        registry_drop(&s_->saved, state);
        *FMUState = NULL;
    }
    return status;
}

/* ---------------------------------------------------------------------------
 * Serialized FMU states: the frame of shim_state_frame.h, checked before pythonfmu3
 * sees the bytes
 * ------------------------------------------------------------------------- */

#define STATE_MAGIC "SRFMUST3"

FMI3_Export fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                                  size_t *size)
{
    SHIM_PRESET(size)
    SHIM_BEGIN(instance, fmi3SerializedFMUStateSize)
    SHIM_CHECK_POINTER(size)
    if (registry_find(&s_->saved, FMUState) == NULL)
        return foreign_state(s_, fn_, FMUState);
    fmi3Status status = end_call(s_, inner_lib.SerializedFMUStateSize(s_->inner, FMUState, size));
    if (status == fmi3OK || status == fmi3Warning)
        *size += STATE_HEADER;
    return status;
}

FMI3_Export fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                             fmi3Byte serializedState[], size_t size)
{
    char model[256];
    SHIM_BEGIN(instance, fmi3SerializeFMUState)
    SavedState *saved = registry_find(&s_->saved, FMUState);
    if (saved == NULL)
        return foreign_state(s_, fn_, FMUState);
    unsigned machine = saved->machine;
    state_model_identifier(model, sizeof model);
    if (serializedState == NULL || size < STATE_HEADER)
        return shim_message(s_, fmi3Error, "%s: fmi3SerializeFMUState: the buffer is smaller "
                            "than fmi3SerializedFMUStateSize", model);
    size_t inner_size = 0;
    fmi3Status status = end_call(s_, inner_lib.SerializedFMUStateSize(s_->inner, FMUState,
                                                                       &inner_size));
    if (status > fmi3Warning)
        return status;
    if (inner_size != size - STATE_HEADER)
        return shim_message(s_, fmi3Error, "%s: fmi3SerializeFMUState: size = %zu, but "
                            "fmi3SerializedFMUStateSize is %zu", model, size,
                            inner_size + STATE_HEADER);
    s_->error_logged = 0;
    unsigned char *frame = (unsigned char *)serializedState;
    status = end_call(s_, inner_lib.SerializeFMUState(
        s_->inner, FMUState, serializedState + STATE_HEADER, size - STATE_HEADER));
    if (status != fmi3OK && status != fmi3Warning)
        return status;
    write_state_frame(frame, size, STATE_MAGIC, model, machine);
    return status;
}

FMI3_Export fmi3Status fmi3DeserializeFMUState(fmi3Instance instance,
                                               const fmi3Byte serializedState[], size_t size,
                                               fmi3FMUState *FMUState)
{
    char model[256];
    SHIM_BEGIN(instance, fmi3DeserializeFMUState)
    state_model_identifier(model, sizeof model);
    const unsigned char *frame = (const unsigned char *)serializedState;
    if (FMUState == NULL)
        return shim_message(s_, fmi3Error, "%s: %s: FMUState is NULL", model, fn_);
    const char *problem = state_frame_problem(frame, size, STATE_MAGIC, model,
                                              SHIM_N_MACHINE_STATES);
    if (problem != NULL)
        return shim_message(s_, fmi3Error, "%s: %s refused: %s", model, fn_, problem);
    fmi3FMUState reused = *FMUState;
    if (reused != NULL && registry_find(&s_->saved, reused) == NULL)
        return foreign_state(s_, fn_, reused);
    fmi3Status status = end_call(s_, inner_lib.DeserializeFMUState(
        s_->inner, serializedState + STATE_HEADER, size - STATE_HEADER, FMUState));
    return register_state(s_, reused, *FMUState, state_frame_machine(frame), status);
}
