/*
 * ebike_link.h - the device side of the bike telemetry wire protocol,
 * version 1, revision 1.1 (docs/protocol.md).
 *
 *     frame = COBS(payload || crc16le) 0x00
 *     crc   = CRC-16/CCITT-FALSE over payload (check value 0x29B1)
 *
 * Every builder writes one complete wire frame (COBS, then the 0x00
 * delimiter) into the caller's buffer and returns its length in bytes, or 0
 * when the buffer is too small or an argument is out of range; nothing is
 * sent and seq does not advance then. EBIKE_FRAME_MAX bytes always suffice.
 *
 * Boot rule (protocol 1.1): after a reset, call ebike_link_init() (seq = 0)
 * and send a HELLO before any other frame, then one HELLO a second, with a
 * boot_id that changes at every boot. The link enforces the first part:
 * SENSOR, ESTIMATE and LOG builders return 0 until a HELLO has been built.
 *
 * No malloc, no I/O, no global state: one ebike_link per serial port.
 */
#ifndef EBIKE_LINK_H
#define EBIKE_LINK_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define EBIKE_PROTOCOL_VERSION 1u
#define EBIKE_MSG_HELLO 0x01u
#define EBIKE_MSG_SENSOR 0x10u
#define EBIKE_MSG_ESTIMATE 0x20u
#define EBIKE_MSG_LOG 0x30u

#define EBIKE_HEADER_SIZE 8u
#define EBIKE_MIN_PAYLOAD 8u
#define EBIKE_MAX_PAYLOAD 254u
#define EBIKE_HELLO_PAYLOAD 37u     /* 8 + 29, revision 1.1 */
#define EBIKE_HELLO_V10_PAYLOAD 33u /* 8 + 25, revision 1.0 (no boot_id) */
#define EBIKE_SENSOR_PAYLOAD 28u
#define EBIKE_ESTIMATE_PAYLOAD 24u
#define EBIKE_LOG_MAX_TEXT 200u
#define EBIKE_DEVICE_NAME_LEN 16u

/* Wire size of a frame carrying n payload bytes: COBS of n + 2 (CRC), plus 0x00. */
#define EBIKE_FRAME_SIZE(n) ((n) + 2u + 1u + ((n) + 2u) / 254u + 1u)
/* Enough for any frame of this protocol (payload 254 bytes: 259). */
#define EBIKE_FRAME_MAX EBIKE_FRAME_SIZE(EBIKE_MAX_PAYLOAD)
#define EBIKE_SENSOR_FRAME EBIKE_FRAME_SIZE(EBIKE_SENSOR_PAYLOAD)     /* 32 */
#define EBIKE_ESTIMATE_FRAME EBIKE_FRAME_SIZE(EBIKE_ESTIMATE_PAYLOAD) /* 28 */
#define EBIKE_HELLO_FRAME EBIKE_FRAME_SIZE(EBIKE_HELLO_PAYLOAD)       /* 41 */

/* SENSOR status bits. */
#define EBIKE_STATUS_ACCEL_SATURATED 0x01u
#define EBIKE_STATUS_GYRO_SATURATED 0x02u
#define EBIKE_STATUS_SPEED_STALE 0x04u
#define EBIKE_STATUS_ASSIST_ACTIVE 0x08u

/* HELLO flags. */
#define EBIKE_HELLO_SENDS_ESTIMATE 0x01u

typedef struct {
    uint16_t seq;       /* of the next frame; +1 (mod 65536) for every frame built */
    uint8_t hello_sent; /* a HELLO went out since ebike_link_init() */
} ebike_link;

typedef struct {
    uint16_t firmware_version; /* major << 8 | minor */
    uint16_t sample_rate_hz;   /* nominal SENSOR rate, 50 to 1000 */
    uint16_t wheel_circumference_mm;
    uint16_t ticks_per_rev;
    uint8_t flags;           /* EBIKE_HELLO_SENDS_ESTIMATE */
    const char *device_name; /* UTF-8, NUL-terminated, at most 16 bytes; NULL = empty */
    uint32_t boot_id;        /* changes at every boot; 0 = unknown */
} ebike_hello_msg;

typedef struct {
    int16_t acc[3]; /* raw counts, chip axes */
    int16_t gyr[3]; /* raw counts, chip axes */
    uint16_t wheel_speed_mm_s;
    uint16_t wheel_ticks;
    int16_t motor_force_dN; /* 0.1 N, the command computed from THIS sample (1.1) */
    uint8_t ranges;         /* bits 0-1 accel code, bits 2-3 gyro code (3 is reserved) */
    uint8_t status;         /* EBIKE_STATUS_* */
} ebike_sensor_msg;

typedef struct {
    int16_t g_s_mm_s2[3]; /* paper sensor frame: X_s up, Y_s right, Z_s forward */
    int16_t a_lpf_mm_s2;
    int16_t v_mm_s;
    int16_t accel_mm_s2;
    int16_t roll_cdeg;
    int16_t pitch_cdeg;
} ebike_estimate_msg;

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0. */
uint16_t ebike_crc16(const uint8_t *data, size_t len);
/* Continue a CRC over more bytes (start with crc = 0xFFFF). */
uint16_t ebike_crc16_update(uint16_t crc, const uint8_t *data, size_t len);

/*
 * COBS-encode len bytes (no 0x00 in the output, no delimiter added).
 * Returns the encoded length, or 0 if it does not fit in cap bytes.
 * The output may not overlap the input. At most len + 1 + len / 254 bytes.
 */
size_t ebike_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);
/*
 * Inverse of ebike_cobs_encode (tests, loopback). Returns the decoded length,
 * or (size_t)-1 on a malformed block (a 0x00 code, a block past the end) or
 * when the result does not fit in cap bytes.
 */
size_t ebike_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);

/* seq = 0, no HELLO sent yet: call once after every reset. */
void ebike_link_init(ebike_link *link);

/*
 * One frame COBS(payload || crc) 0x00 for any payload of 8 to 254 bytes
 * (its header is the caller's business; seq is not touched). Returns the
 * frame length or 0.
 */
size_t ebike_frame_payload(const uint8_t *payload, size_t len, uint8_t *out, size_t cap);

/* HELLO, revision 1.1 (29-byte body with boot_id). */
size_t ebike_link_hello(ebike_link *link, uint32_t t_us, const ebike_hello_msg *msg,
                        uint8_t *out, size_t cap);
/* HELLO as a revision 1.0 device sends it (25-byte body, boot_id ignored). */
size_t ebike_link_hello_v10(ebike_link *link, uint32_t t_us, const ebike_hello_msg *msg,
                            uint8_t *out, size_t cap);
/* SENSOR; t_us is when the IMU sample was taken. */
size_t ebike_link_sensor(ebike_link *link, uint32_t t_us, const ebike_sensor_msg *msg,
                         uint8_t *out, size_t cap);
/* ESTIMATE; t_us equals that of the SENSOR sample it was computed from. */
size_t ebike_link_estimate(ebike_link *link, uint32_t t_us, const ebike_estimate_msg *msg,
                           uint8_t *out, size_t cap);
/* LOG: level 0 debug .. 3 error, text_len <= 200 bytes of UTF-8 (need not be NUL-terminated). */
size_t ebike_link_log(ebike_link *link, uint32_t t_us, uint8_t level, const char *text,
                      size_t text_len, uint8_t *out, size_t cap);

#ifdef __cplusplus
}
#endif

#endif /* EBIKE_LINK_H */
