/*
 * ebike_wire.h - between wire units and the estimator's SI units.
 *
 * SENSOR counts -> ebike_sample (full-scale codes, the IMU mount), and
 * ebike_outputs -> the SENSOR motor_force field and the ESTIMATE message,
 * rounded to nearest-even and saturated to int16 exactly as the Python side
 * (firmware_bridge.samples, ebike_viz.sim) does.
 */
#ifndef EBIKE_WIRE_H
#define EBIKE_WIRE_H

#include <stdint.h>

#include "ebike_estimator.h"
#include "ebike_link.h"

#ifdef __cplusplus
extern "C" {
#endif

/* bike axis i (forward, left, up) = sign[i] * chip axis axis[i]: "+y,-x,+z" is
 * axis = {1, 0, 2}, sign = {+1, -1, +1}. Only proper rotations make sense. */
typedef struct {
    uint8_t axis[3];
    int8_t sign[3];
} ebike_mount;

/* The protocol's default mounting "+x,+y,+z". */
void ebike_mount_default(ebike_mount *mount);

/*
 * The SI sample of one SENSOR message: counts times the sensitivity of its
 * own full-scale codes, chip axes to bike axes, wheel speed mm/s -> m/s, the
 * stale status bit -> EBIKE_SAMPLE_SPEED_STALE. Returns 0, or -1 for the
 * reserved gyro code 3 (nothing written).
 */
int ebike_wire_sample(const ebike_sensor_msg *msg, uint32_t t_us, const ebike_mount *mount,
                      ebike_sample *s);

/* A force in N as the SENSOR motor_force field (0.1 N, saturated). */
int16_t ebike_wire_force_dN(ebike_real force_N);

/* The ESTIMATE message of one step's outputs (mm/s^2, mm/s, 0.01 deg). */
void ebike_wire_estimate(const ebike_outputs *out, ebike_estimate_msg *msg);

#ifdef __cplusplus
}
#endif

#endif /* EBIKE_WIRE_H */
