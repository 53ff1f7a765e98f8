/*
 * main.c - the firmware kit in a microcontroller main loop (docs/firmware.md).
 *
 * Per IMU sample: read it, take the wheel speed from the encoder's last edge
 * period, run the observer on exactly the values that go on the wire (so the
 * host's shadow observer sees what this one saw), command the motor, then
 * send SENSOR with motor_force = the command computed from THIS sample
 * (protocol 1.1) and ESTIMATE. HELLO first after boot, then once a second.
 *
 * Build with -DEXAMPLE_NO_ESTIMATOR or -DEXAMPLE_NO_LINK to measure the
 * flash of each part alone (firmware/Makefile, target size). -DEXAMPLE_IMPROVED
 * runs the improved estimator instead of the paper's observer, -DEXAMPLE_BOTH
 * both: the improved one commands the motor, the paper's goes on the wire as
 * ESTIMATE (what a host's paper shadow checks).
 */
#include "board.h"
#include "ebike_estimator.h"
#include "ebike_improved.h"
#include "ebike_link.h"
#include "ebike_wire.h"

#define SAMPLE_RATE_HZ 200u
#define WHEEL_CIRCUMFERENCE_MM 2100u
#define TICKS_PER_REV 90u
#define STALE_AFTER_US 500000u
#define FIRMWARE_VERSION 0x0100u

#if defined(EXAMPLE_BOTH) && !defined(EXAMPLE_IMPROVED)
#define EXAMPLE_IMPROVED
#endif
#if defined(EXAMPLE_IMPROVED) && !defined(EXAMPLE_BOTH)
#define EXAMPLE_NO_PAPER
#endif
#ifndef EXAMPLE_NO_ESTIMATOR
#ifndef EXAMPLE_NO_PAPER
static ebike_observer observer; /* static: 424 bytes (float build) off the stack */
#endif
#ifdef EXAMPLE_IMPROVED
static ebike_improved improved; /* static: sizeof in docs/firmware.md */
#endif
#endif
#ifndef EXAMPLE_NO_LINK
static ebike_link link;
static uint8_t frame[EBIKE_FRAME_MAX]; /* one frame at a time; a DMA link wants two */
#endif

#ifndef EXAMPLE_NO_LINK
static void send_hello(uint32_t t_us, uint32_t boot_id)
{
    ebike_hello_msg hello;
    size_t n;
    hello.firmware_version = FIRMWARE_VERSION;
    hello.sample_rate_hz = SAMPLE_RATE_HZ;
    hello.wheel_circumference_mm = WHEEL_CIRCUMFERENCE_MM;
    hello.ticks_per_rev = TICKS_PER_REV;
#ifndef EXAMPLE_NO_ESTIMATOR
    hello.flags = EBIKE_HELLO_SENDS_ESTIMATE;
#else
    hello.flags = 0;
#endif
    hello.device_name = "example-bike";
    hello.boot_id = boot_id;
    n = ebike_link_hello(&link, t_us, &hello, frame, sizeof frame);
    board_link_write(frame, n);
}
#endif

/* mm/s from the encoder edge period; 0 and stale when no edge came for 0.5 s. */
static uint16_t wheel_speed_mm_s(const board_wheel *w, uint8_t *status)
{
    float v;
    if (w->period_us == 0 || w->age_us > STALE_AFTER_US) {
        *status |= EBIKE_STATUS_SPEED_STALE;
        return 0;
    }
    v = (float)WHEEL_CIRCUMFERENCE_MM * 1e6f / ((float)TICKS_PER_REV * (float)w->period_us);
    return v >= 65535.0f ? 65535u : (uint16_t)(v + 0.5f);
}

int main(void)
{
    uint32_t boot_id, last_hello_us;
    ebike_config cfg;
    ebike_mount mount;
    board_imu imu;
    int rc;

    board_init();
    boot_id = board_boot_id();
#ifndef EXAMPLE_NO_ESTIMATOR
    ebike_config_default(&cfg); /* then the bike's own masses, l, limits */
    cfg.nominal_step_us = 1000000u / SAMPLE_RATE_HZ;
#ifndef EXAMPLE_NO_PAPER
    rc = ebike_observer_init(&observer, &cfg);
    if (rc != EBIKE_OK) {
        board_fault(rc);
        return 1;
    }
#endif
#ifdef EXAMPLE_IMPROVED
    {
        ebike_improved_config icfg;
        ebike_improved_config_default(&icfg);
        /* NULL: calibrate at the first standstill; a stored ebike_calibration instead skips it */
        rc = ebike_improved_init(&improved, &cfg, &icfg, NULL);
        if (rc != EBIKE_OK) {
            board_fault(rc);
            return 1;
        }
    }
#endif
    ebike_mount_default(&mount); /* chip +x forward, +y left, +z up */
#else
    (void)cfg;
    (void)rc;
#endif
    last_hello_us = board_micros();
#ifndef EXAMPLE_NO_LINK
    ebike_link_init(&link);             /* seq 0 after every reset */
    send_hello(last_hello_us, boot_id); /* the first frame after boot */
#else
    (void)boot_id;
    (void)last_hello_us;
#endif

    while (board_imu_read(&imu)) {
        ebike_sensor_msg msg;
        ebike_sample sample;
        ebike_outputs out;
        board_wheel wheel;
        int i;
        for (i = 0; i < 3; i++) {
            msg.acc[i] = imu.acc[i];
            msg.gyr[i] = imu.gyr[i];
        }
        msg.ranges = imu.ranges;
        msg.status = imu.saturated & 0x03u;
        board_wheel_read(&wheel);
        msg.wheel_ticks = wheel.ticks;
        msg.wheel_speed_mm_s = wheel_speed_mm_s(&wheel, &msg.status);
        msg.motor_force_dN = 0;
#ifndef EXAMPLE_NO_ESTIMATOR
        /* The observer takes the wire's values: counts, mm/s, the same t_us. */
        if (ebike_wire_sample(&msg, imu.t_us, &mount, &sample) == 0) {
#ifdef EXAMPLE_BOTH
            ebike_outputs mine;
            ebike_improved_step(&improved, &sample, &mine);
            ebike_observer_step(&observer, &sample, &out);
            out.motor_force_N = mine.motor_force_N; /* the improved one drives */
#elif defined(EXAMPLE_IMPROVED)
            ebike_improved_step(&improved, &sample, &out);
#else
            ebike_observer_step(&observer, &sample, &out);
#endif
            board_motor_set_force(out.motor_force_N);
            msg.motor_force_dN = ebike_wire_force_dN(out.motor_force_N);
            if (out.motor_force_N != 0.0f) {
                msg.status |= EBIKE_STATUS_ASSIST_ACTIVE;
            }
        }
#else
        (void)sample;
        (void)out;
        (void)mount;
        (void)wheel_speed_mm_s;
#endif
#ifndef EXAMPLE_NO_LINK
        board_link_write(frame, ebike_link_sensor(&link, imu.t_us, &msg, frame, sizeof frame));
#ifndef EXAMPLE_NO_ESTIMATOR
        {
            ebike_estimate_msg est;
            ebike_wire_estimate(&out, &est);
            board_link_write(frame,
                             ebike_link_estimate(&link, imu.t_us, &est, frame, sizeof frame));
        }
#endif
        if (imu.t_us - last_hello_us >= 1000000u) { /* unsigned: survives the clock wrap */
            last_hello_us = imu.t_us;
            send_hello(imu.t_us, boot_id);
        }
#endif
    }
    return 0;
}
