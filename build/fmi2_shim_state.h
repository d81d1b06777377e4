/*
 * fmi2_shim_state.h - the FMI 2.0 FMU states: handed out, checked and restored with the state
 * machine's state, serialized in shim_state_frame.h's frame. Included by fmi2_status_shim.c
 * (one translation unit).
 */

/* An FMU-state argument that is not a state this instance handed out: refused. */
static fmi2Status foreign_state(const ShimComponent *s, const char *function, const void *state)
{
    char text[512];
    snprintf(text, sizeof text, "%s refused: FMUstate %s", function, state == NULL
             ? "is NULL" : "is not an FMU state of this instance (not from its "
             "fmi2GetFMUstate / fmi2DeSerializeFMUstate, or already freed)");
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, s->instance_name, fmi2Error,
                    "logStatusError", text);
    return fmi2Error;
}

/* fmi2Error with the message `text`. */
static fmi2Status shim_error(const ShimComponent *s, const char *text)
{
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, s->instance_name, fmi2Error,
                    "logStatusError", text);
    return fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    BEGIN_LIVE_CALL(s, c, fmi2GetFMUstate);
    if (FMUstate == NULL)
        return foreign_state(s, "fmi2GetFMUstate", NULL);
    fmi2FMUstate reused = *FMUstate;
    if (reused != NULL && registry_find(&s->saved, reused) == NULL)
        return foreign_state(s, "fmi2GetFMUstate", reused);
    fmi2Status status = end_call(s, inner_lib.GetFMUstate(s->inner, FMUstate));
    if (status > fmi2Warning)
        return status;
    if (*FMUstate != reused)
        registry_drop(&s->saved, reused);
    if (registry_put(&s->saved, *FMUstate, s->state) != 0)
        return shim_error(s, "fmi2GetFMUstate: out of memory");
    return status;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    BEGIN_LIVE_CALL(s, c, fmi2SetFMUstate);
    SavedState *saved = registry_find(&s->saved, FMUstate);
    if (saved == NULL)
        return foreign_state(s, "fmi2SetFMUstate", FMUstate);
    unsigned machine = saved->machine;
    fmi2Status status = end_call(s, inner_lib.SetFMUstate(s->inner, FMUstate));
    if (status <= fmi2Warning) /* SHIM_TO_fmi2SetFMUstate_CS: the recorded state */
        s->state = machine;
    return status;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    BEGIN_LIVE_CALL(s, c, fmi2FreeFMUstate);
    if (FMUstate == NULL)
        return foreign_state(s, "fmi2FreeFMUstate", NULL);
    if (*FMUstate == NULL)
        return fmi2OK; /* nothing to free */
    if (registry_find(&s->saved, *FMUstate) == NULL)
        return foreign_state(s, "fmi2FreeFMUstate", *FMUstate);
    fmi2FMUstate state = *FMUstate;
    fmi2Status status = end_call(s, inner_lib.FreeFMUstate(s->inner, FMUstate));
    if (status <= fmi2Warning) {
        registry_drop(&s->saved, state);
        *FMUstate = NULL;
    }
    return status;
}

/* ---------------------------------------------------------------------------
 * Serialized FMU states: a frame checked before pythonfmu sees the bytes
 *
 * pythonfmu 0.7.0 answers a Python exception while deserializing with fmi2Fatal
 * and, in PySlaveInstance::handle_py_exception, releases the instance's Python
 * objects (class, instance, log queue) without forgetting them: every later
 * call, and the destructor, use or release them again (a crash after a few).
 * The slaves never raise there, but they cannot tell a corrupted number from a
 * good one. So the shim frames what the inner serializes:
 *
 *   bytes 0-7    "SRFMUST1"
 *   bytes 8-14   payload size (little endian)
 *   byte  15     the state machine's state recorded with the FMU state
 *   bytes 16-19  CRC-32 of the payload (little endian)
 *   bytes 20-23  CRC-32 of the model identifier (this library's file name)
 *   bytes 24-    the inner's serialized state
 *
 * and fmi2DeSerializeFMUstate refuses (fmi2Error, message, *FMUstate untouched)
 * bytes that are truncated, corrupted or from another model before forwarding.
 * ------------------------------------------------------------------------- */

#define STATE_MAGIC "SRFMUST1" /* the frame of shim_state_frame.h */

static fmi2Status state_error(const ShimComponent *s, const char *model, const char *what)
{
    char text[512];
    snprintf(text, sizeof text, "%s: %s", model, what);
    if (s->host_logger != NULL)
        log_to_host(s->host_logger, s->host_environment, model, fmi2Error,
                    "logStatusError", text);
    return fmi2Error;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate,
                                      size_t *size)
{
    if (size != NULL)
        *size = 0;
    BEGIN_LIVE_CALL(s, c, fmi2SerializedFMUstateSize);
    if (size == NULL)
        return shim_error(s, "fmi2SerializedFMUstateSize refused: size is NULL");
    if (registry_find(&s->saved, FMUstate) == NULL)
        return foreign_state(s, "fmi2SerializedFMUstateSize", FMUstate);
    fmi2Status status = end_call(s, inner_lib.SerializedFMUstateSize(s->inner, FMUstate, size));
    if (status == fmi2OK || status == fmi2Warning)
        *size += STATE_HEADER;
    return status;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    char model[256];
    BEGIN_LIVE_CALL(s, c, fmi2SerializeFMUstate);
    SavedState *saved = registry_find(&s->saved, FMUstate);
    if (saved == NULL)
        return foreign_state(s, "fmi2SerializeFMUstate", FMUstate);
    unsigned machine = saved->machine;
    if (serializedState == NULL || size < STATE_HEADER)
        return state_error(s, state_model_identifier(model, sizeof model),
                           "fmi2SerializeFMUstate: the buffer is smaller than "
                           "fmi2SerializedFMUstateSize");
    unsigned char *frame = (unsigned char *)serializedState;
    fmi2Status status = end_call(s, inner_lib.SerializeFMUstate(
        s->inner, FMUstate, serializedState + STATE_HEADER, size - STATE_HEADER));
    if (status != fmi2OK && status != fmi2Warning)
        return status;
    write_state_frame(frame, size, STATE_MAGIC, state_model_identifier(model, sizeof model),
                      machine);
    return status;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c,
                                   const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate)
{
    char model[256];
    BEGIN_LIVE_CALL(s, c, fmi2DeSerializeFMUstate);
    state_model_identifier(model, sizeof model);
    const unsigned char *frame = (const unsigned char *)serializedState;
    if (FMUstate == NULL)
        return state_error(s, model, "fmi2DeSerializeFMUstate: FMUstate is NULL");
    const char *problem = state_frame_problem(frame, size, STATE_MAGIC, model,
                                              SHIM_N_MACHINE_STATES);
    if (problem != NULL) {
        char text[256];
        snprintf(text, sizeof text, "fmi2DeSerializeFMUstate refused: %s", problem);
        return state_error(s, model, text);
    }
    fmi2FMUstate reused = *FMUstate;
    if (reused != NULL && registry_find(&s->saved, reused) == NULL)
        return foreign_state(s, "fmi2DeSerializeFMUstate", reused);
    fmi2Status status = end_call(s, inner_lib.DeSerializeFMUstate(
        s->inner, serializedState + STATE_HEADER, size - STATE_HEADER, FMUstate));
    if (status > fmi2Warning)
        return status;
    if (*FMUstate != reused)
        registry_drop(&s->saved, reused);
    if (registry_put(&s->saved, *FMUstate, state_frame_machine(frame)) != 0)
        return shim_error(s, "fmi2DeSerializeFMUstate: out of memory");
    return status;
}


