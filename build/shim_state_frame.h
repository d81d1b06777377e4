/*
 * shim_state_frame.h - the frame of a serialized FMU state (magic, size, CRCs, the state
 * machine's state), checked before the inner sees the bytes. Part of shim_common.h.
 */
#ifndef SHIM_STATE_FRAME_H
#define SHIM_STATE_FRAME_H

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

#endif /* SHIM_STATE_FRAME_H */
