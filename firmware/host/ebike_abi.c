/*
 * ebike_abi.c - host builds only: the sizes of the kit's structs, so that a
 * binding (tests/firmware, firmware/ckit.py over ctypes) can check its
 * layouts against the compiler's before it passes a pointer.
 */
#include <stddef.h>

#include "../ebike_estimator.h"
#include "../ebike_improved.h"
#include "../ebike_link.h"
#include "../ebike_wire.h"

size_t ebike_abi_size(int what);
size_t ebike_link_rows(int kind, size_t n, const uint16_t *seq, const uint32_t *t_us,
                       const void *msgs, uint8_t *frames);
void ebike_wire_estimate_rows(size_t n, const ebike_outputs *outs, ebike_estimate_msg *msgs);

/* n SENSOR (kind 0) or ESTIMATE (kind 1) frames, each with its own seq, into frames
 * (EBIKE_SENSOR_FRAME or EBIKE_ESTIMATE_FRAME bytes a row): a host frames a simulated
 * ride's rows through the link's own builders in one call. Returns the rows framed. */
size_t ebike_link_rows(int kind, size_t n, const uint16_t *seq, const uint32_t *t_us,
                       const void *msgs, uint8_t *frames)
{
    ebike_link link;
    size_t i, done = 0;
    ebike_link_init(&link);
    link.hello_sent = 1; /* the caller orders the HELLOs */
    for (i = 0; i < n; i++) {
        link.seq = seq[i];
        if (kind == 0) {
            done += ebike_link_sensor(&link, t_us[i], (const ebike_sensor_msg *)msgs + i,
                                      frames + i * EBIKE_SENSOR_FRAME, EBIKE_SENSOR_FRAME) != 0;
        } else {
            done += ebike_link_estimate(&link, t_us[i], (const ebike_estimate_msg *)msgs + i,
                                        frames + i * EBIKE_ESTIMATE_FRAME,
                                        EBIKE_ESTIMATE_FRAME) != 0;
        }
    }
    return done;
}

/* ebike_wire_estimate over n outputs. */
void ebike_wire_estimate_rows(size_t n, const ebike_outputs *outs, ebike_estimate_msg *msgs)
{
    size_t i;
    for (i = 0; i < n; i++) {
        ebike_wire_estimate(&outs[i], &msgs[i]);
    }
}
size_t ebike_improved_run_flags(ebike_improved *est, size_t n, const ebike_sample *samples,
                                ebike_outputs *outs, unsigned char *flags);

/* ebike_improved_run plus two per-sample flags the outputs struct has no room for:
 * bit 0 the sample was taken for a standstill, bit 1 the mount is still being calibrated. */
size_t ebike_improved_run_flags(ebike_improved *est, size_t n, const ebike_sample *samples,
                                ebike_outputs *outs, unsigned char *flags)
{
    size_t i;
    for (i = 0; i < n; i++) {
        ebike_improved_step(est, &samples[i], &outs[i]);
        flags[i] = (unsigned char)((est->still ? 1u : 0u) |
                                   (est->cal.state == EBIKE_CAL_CALIBRATING ? 2u : 0u));
    }
    return n;
}

size_t ebike_abi_size(int what)
{
    switch (what) {
    case 0: return sizeof(ebike_real);
    case 1: return sizeof(ebike_config);
    case 2: return sizeof(ebike_sample);
    case 3: return sizeof(ebike_outputs);
    case 4: return sizeof(ebike_observer);
    case 5: return sizeof(ebike_link);
    case 6: return sizeof(ebike_hello_msg);
    case 7: return sizeof(ebike_sensor_msg);
    case 8: return sizeof(ebike_estimate_msg);
    case 9: return offsetof(ebike_observer, coef);
    case 10: return sizeof(ebike_mount);
    case 11: return sizeof(ebike_step_coef);
    case 12: return sizeof(ebike_improved);
    case 13: return sizeof(ebike_improved_config);
    case 14: return sizeof(ebike_calibration);
    case 15: return offsetof(ebike_improved, cal);
    default: return 0;
    }
}
