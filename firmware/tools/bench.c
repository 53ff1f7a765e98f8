/*
 * bench.c - host timing of the firmware kit (benchmarks/bench_firmware.py builds and runs it).
 *
 * Prints, one "name value" pair a line: ns per observer step at the nominal
 * step, ns per step when every step differs (each one recomputes the step
 * coefficients), ns per coefficient recomputation alone, ns per improved
 * estimator step (steady, and with jittered steps), ns per SENSOR and
 * ESTIMATE frame built. The inputs are a synthetic ride (the step has no
 * data-dependent branches besides restart and the coefficient lookup).
 * Host figures are a proxy for a microcontroller: docs/firmware.md converts.
 * Not part of the kit: uses POSIX clock_gettime.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "ebike_estimator.h"
#include "ebike_improved.h"
#include "ebike_link.h"
#include "ebike_wire.h"

#define N 200000

static ebike_sample samples[N];
static ebike_observer obs;
static ebike_improved imp;

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static void make_ride(int jitter)
{
    uint32_t t = 1000u;
    unsigned rng = 1u;
    int k;
    for (k = 0; k < N; k++) {
        double s = (double)k * 0.01;
        samples[k].t_us = t;
        samples[k].accel_mps2[0] = (ebike_real)(0.5 * sin(0.3 * s));
        samples[k].accel_mps2[1] = (ebike_real)(0.8 * sin(0.1 * s));
        samples[k].accel_mps2[2] = (ebike_real)(9.8 + 0.2 * sin(7.0 * s));
        samples[k].gyro_radps[0] = (ebike_real)(0.05 * sin(0.5 * s));
        samples[k].gyro_radps[1] = (ebike_real)(0.02 * sin(0.7 * s));
        samples[k].gyro_radps[2] = (ebike_real)(0.3 * sin(0.1 * s));
        samples[k].speed_mps = (ebike_real)(5.0 + sin(0.05 * s));
        samples[k].flags = 0;
        rng = rng * 1103515245u + 12345u;
        /* nominal 10 ms, or 10 ms +- up to 500 us, never twice the same in a row */
        t += jitter ? 9500u + (rng >> 16) % 1000u + (unsigned)(k & 1) : 10000u;
    }
}

static double time_steps(int reps)
{
    ebike_config cfg;
    ebike_outputs out;
    double best = 1e30, sink = 0;
    int r, k;
    ebike_config_default(&cfg);
    for (r = 0; r < reps; r++) {
        double t0;
        ebike_observer_init(&obs, &cfg);
        t0 = now_ns();
        for (k = 0; k < N; k++) {
            ebike_observer_step(&obs, &samples[k], &out);
            sink += out.motor_force_N;
        }
        t0 = (now_ns() - t0) / N;
        best = t0 < best ? t0 : best;
    }
    if (sink == 12345.0) {
        puts("");
    }
    return best;
}

/* The improved estimator: started on a standstill (4 s, so that it levels and learns a
 * bias), then the synthetic ride; timed over the whole run, standstill included. */
static double time_improved(int reps)
{
    ebike_config cfg;
    ebike_improved_config icfg;
    ebike_outputs out;
    double best = 1e30, sink = 0;
    int r, k;
    ebike_config_default(&cfg);
    ebike_improved_config_default(&icfg);
    for (k = 0; k < 400; k++) {
        samples[k].speed_mps = 0;
        samples[k].gyro_radps[0] = samples[k].gyro_radps[1] = samples[k].gyro_radps[2] = 0;
    }
    for (r = 0; r < reps; r++) {
        double t0;
        ebike_improved_init(&imp, &cfg, &icfg, NULL);
        t0 = now_ns();
        for (k = 0; k < N; k++) {
            ebike_improved_step(&imp, &samples[k], &out);
            sink += out.motor_force_N;
        }
        t0 = (now_ns() - t0) / N;
        best = t0 < best ? t0 : best;
    }
    if (sink == 12345.0) {
        puts("");
    }
    return best;
}

int main(void)
{
    ebike_config cfg;
    ebike_step_coef coef;
    ebike_link link;
    ebike_sensor_msg msg = {{1, 2, 16393}, {3, -4, 5}, 5000, 123, 250, 0, 0};
    ebike_estimate_msg est = {{-9806, 10, -200}, 30, 5000, 100, -250, 300};
    uint8_t frame[EBIKE_FRAME_MAX];
    double t0, best[3], sink = 0;
    size_t bytes = 0;
    int k, r;

    make_ride(0);
    printf("step_fixed_ns %.1f\n", time_steps(5));
    make_ride(1);
    printf("step_varying_ns %.1f\n", time_steps(5));
    printf("recomputes_per_step %.3f\n", (double)obs.recomputes / N);
    printf("improved_varying_ns %.1f\n", time_improved(5));
    make_ride(0);
    printf("improved_fixed_ns %.1f\n", time_improved(5));
    printf("improved_calibration %u\n", (unsigned)imp.cal.state);

    ebike_config_default(&cfg);
    ebike_observer_init(&obs, &cfg);
    best[0] = best[1] = best[2] = 1e30;
    for (r = 0; r < 5; r++) { /* best of 5, as for the steps: the host may be busy */
        t0 = now_ns();
        for (k = 0; k < N; k++) {
            ebike_step_coef_compute(&obs, 9000u + (uint32_t)(k % 2000), &coef);
            sink += coef.em1_r;
        }
        t0 = (now_ns() - t0) / N;
        best[0] = t0 < best[0] ? t0 : best[0];

        ebike_link_init(&link);
        link.hello_sent = 1;
        t0 = now_ns();
        for (k = 0; k < N; k++) {
            msg.acc[0] = (int16_t)k;
            bytes += ebike_link_sensor(&link, (uint32_t)k, &msg, frame, sizeof frame);
        }
        t0 = (now_ns() - t0) / N;
        best[1] = t0 < best[1] ? t0 : best[1];
        t0 = now_ns();
        for (k = 0; k < N; k++) {
            est.v_mm_s = (int16_t)k;
            bytes += ebike_link_estimate(&link, (uint32_t)k, &est, frame, sizeof frame);
        }
        t0 = (now_ns() - t0) / N;
        best[2] = t0 < best[2] ? t0 : best[2];
    }
    printf("coef_recompute_ns %.1f\n", best[0]);
    printf("sensor_frame_ns %.1f\n", best[1]);
    printf("estimate_frame_ns %.1f\n", best[2]);
    printf("sizeof_observer %u\n", (unsigned)sizeof(ebike_observer));
    printf("sizeof_improved %u\n", (unsigned)sizeof(ebike_improved));
    printf("sizeof_real %u\n", (unsigned)sizeof(ebike_real));
    if (sink == 0.5 || bytes == 1) {
        puts("");
    }
    return 0;
}
