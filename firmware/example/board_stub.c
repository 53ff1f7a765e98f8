/*
 * board_stub.c - board.h without a board: a deterministic simulated ride
 * (stand 1 s, accelerate at 1 m/s^2 to 6 m/s, ride on), frames to stdout.
 * For host runs (tests/firmware/test_example.py pipes it into the bridge)
 * and, built with -DBOARD_STUB_NO_STDIO, for flash and RAM measurements.
 */
#include "board.h"

#ifndef BOARD_STUB_NO_STDIO
#include <stdio.h>
#include <stdlib.h>
#endif

#define RATE_HZ 200u
#define COUNTS_PER_G 16393.0f /* +-2 g: 0.061 mg per count */
#define COUNTS_PER_DPS 114.3f /* +-245 dps: 8.75 mdps per count */

static uint32_t n_samples = 2u * 60u * RATE_HZ;
static uint32_t k;
static uint32_t rng = 12345u;
static float distance_m;
static float next_edge_m = 2.1f / 90.0f;
static uint32_t last_edge_us;
static uint32_t period_us;
static uint16_t ticks;

static float noise(float amplitude)
{
    rng = rng * 1664525u + 1013904223u;
    return amplitude * ((float)(rng >> 8) / 8388608.0f - 1.0f);
}

static uint32_t now_us(void)
{
    return 100000u + k * (1000000u / RATE_HZ);
}

static float speed_at(float t)
{
    return t < 1.0f ? 0.0f : (t < 7.0f ? t - 1.0f : 6.0f);
}

void board_init(void)
{
#ifndef BOARD_STUB_NO_STDIO
    const char *n = getenv("BOARD_STUB_SAMPLES");
    if (n != NULL) {
        n_samples = (uint32_t)strtoul(n, NULL, 10);
    }
#endif
}

uint32_t board_boot_id(void) { return 0x5EED0001u; }
uint32_t board_micros(void) { return now_us(); }

int board_imu_read(board_imu *imu)
{
    float t = (float)k / (float)RATE_HZ;
    float accel = (t >= 1.0f && t < 7.0f) ? 1.0f : 0.0f;
    float v0 = speed_at(t), v1;
    if (k >= n_samples) {
        return 0;
    }
    k++;
    imu->t_us = now_us();
    imu->acc[0] = (int16_t)(accel / 9.80665f * COUNTS_PER_G + noise(60.0f));
    imu->acc[1] = (int16_t)noise(60.0f);
    imu->acc[2] = (int16_t)(COUNTS_PER_G + noise(60.0f));
    imu->gyr[0] = (int16_t)noise(20.0f);
    imu->gyr[1] = (int16_t)noise(20.0f);
    imu->gyr[2] = (int16_t)noise(20.0f);
    imu->ranges = 0;
    imu->saturated = 0;
    /* encoder: an edge every circumference / ticks_per_rev of travel, timed in between
     * samples as a capture timer would (speed linear over the step) */
    v1 = speed_at((float)k / (float)RATE_HZ);
    {
        float d0 = distance_m;
        float d1 = d0 + 0.5f * (v0 + v1) / (float)RATE_HZ;
        float t0 = (float)(imu->t_us - 1000000u / RATE_HZ);
        while (next_edge_m <= d1 && d1 > d0) {
            float t_edge = t0 + (next_edge_m - d0) / (d1 - d0) * (1e6f / (float)RATE_HZ);
            uint32_t edge_us = (uint32_t)(t_edge + 0.5f);
            ticks++;
            period_us = edge_us - last_edge_us;
            last_edge_us = edge_us;
            next_edge_m += 2.1f / 90.0f;
        }
        distance_m = d1;
    }
    (void)COUNTS_PER_DPS;
    return 1;
}

void board_wheel_read(board_wheel *wheel)
{
    wheel->ticks = ticks;
    wheel->period_us = ticks >= 2 ? period_us : 0;
    wheel->age_us = now_us() - last_edge_us;
}

void board_motor_set_force(float force_N) { (void)force_N; }

void board_link_write(const uint8_t *data, size_t len)
{
#ifndef BOARD_STUB_NO_STDIO
    fwrite(data, 1, len, stdout);
#else
    volatile uint8_t sink;
    size_t i;
    for (i = 0; i < len; i++) {
        sink = data[i];
    }
    (void)sink;
#endif
}

void board_fault(int code)
{
#ifndef BOARD_STUB_NO_STDIO
    fprintf(stderr, "board_fault(%d)\n", code);
#else
    (void)code;
#endif
}
