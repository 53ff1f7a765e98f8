/*
 * board.h - what the example main loop needs from a board (an STM32 HAL,
 * an Arduino core, ...). board_stub.c implements it with a simulated ride
 * for host runs and for size measurements; docs/firmware.md shows each
 * function on an STM32F4 with HAL.
 */
#ifndef BOARD_H
#define BOARD_H

#include <stddef.h>
#include <stdint.h>

typedef struct {
    uint32_t t_us;  /* microsecond clock latched in the IMU data-ready interrupt */
    int16_t acc[3]; /* raw counts, chip axes */
    int16_t gyr[3];
    uint8_t ranges; /* full-scale codes as configured: bits 0-1 accel, 2-3 gyro */
    uint8_t saturated; /* bit0 accel, bit1 gyro hit full scale */
} board_imu;

typedef struct {
    uint16_t ticks;      /* encoder edges since boot (wraps) */
    uint32_t period_us;  /* between the last two edges, captured by a timer */
    uint32_t age_us;     /* since the last edge */
} board_wheel;

void board_init(void);
/* A value that changes at every boot: a counter in flash, or a random non-zero number. */
uint32_t board_boot_id(void);
/* Wait for the next IMU sample; 0 when there are no more (host runs only). */
int board_imu_read(board_imu *imu);
void board_wheel_read(board_wheel *wheel);
uint32_t board_micros(void);
/* The motor controller's force set-point, newtons. */
void board_motor_set_force(float force_N);
/* Queue bytes for the USB CDC / UART link (DMA on a real board). */
void board_link_write(const uint8_t *data, size_t len);
/* Something is wrong with the configuration: stop driving the motor. */
void board_fault(int code);

#endif /* BOARD_H */
