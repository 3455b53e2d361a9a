/*
 * haptics_protocol.h - serial protocol between the teleoperation PC and the STM32F103 vibration driver.
 *
 * Shared by the firmware (stm32f103_haptics.c), the platform-independent parser (haptics_parser.c) and
 * the host test tool (host_decode.c). The Python side is admitdiff/teleop/haptics.py; docs/teleop.md has
 * the same table. Change all three together.
 *
 * Frame (multi-byte fields little-endian):
 *
 *   offset  size  field
 *   0       1     SOF0   0xAA
 *   1       1     SOF1   0x55
 *   2       1     LEN    bytes from TYPE to the last DUTY byte = 3 + 2 * COUNT   (3 .. 19)
 *   3       1     TYPE   0x01 SET_DUTY, 0x02 STOP (COUNT = 0: all motors off)
 *   4       1     SEQ    sequence number, +1 per frame, wraps 255 -> 0
 *   5       1     COUNT  number of motors N (0 .. HAPTICS_MAX_MOTORS)
 *   6       2N    DUTY   uint16 per motor, 0 .. HAPTICS_DUTY_MAX (per mille of the PWM period)
 *   6+2N    2     CRC    CRC-16/CCITT-FALSE over offsets 2 .. 5+2N (LEN .. last DUTY byte):
 *                        poly 0x1021, init 0xFFFF, MSB first, no reflection, xorout 0x0000,
 *                        check("123456789") = 0x29B1
 *
 * Length-prefixed framing, no byte stuffing: a frame with a bad LEN, TYPE, COUNT, duty or CRC is dropped
 * and the receiver searches for the next SOF0 SOF1 (after a bad LEN from the next byte, otherwise after
 * the frame's CRC).
 * Watchdog: the firmware sets every duty to 0 when no valid frame arrived for HAPTICS_WATCHDOG_MS; the
 * sender repeats the last duties at least every 50 ms as a keep-alive.
 */
#ifndef HAPTICS_PROTOCOL_H
#define HAPTICS_PROTOCOL_H

#include <stdint.h>

#define HAPTICS_SOF0            0xAAu
#define HAPTICS_SOF1            0x55u
#define HAPTICS_TYPE_SET_DUTY   0x01u
#define HAPTICS_TYPE_STOP       0x02u
#define HAPTICS_MAX_MOTORS      8u
#define HAPTICS_DUTY_MAX        1000u
#define HAPTICS_HEADER_LEN      3u                                   /* TYPE, SEQ, COUNT */
#define HAPTICS_MAX_LEN         (HAPTICS_HEADER_LEN + 2u * HAPTICS_MAX_MOTORS)
#define HAPTICS_FRAME_OVERHEAD  5u                                   /* SOF0 SOF1 LEN + CRC16 */
#define HAPTICS_CRC_INIT        0xFFFFu
#define HAPTICS_CRC_POLY        0x1021u
#define HAPTICS_BAUDRATE        115200u
#define HAPTICS_WATCHDOG_MS     200u

/* A decoded frame. */
typedef struct {
    uint8_t  type;                              /* HAPTICS_TYPE_* */
    uint8_t  seq;
    uint8_t  count;                             /* motors in duty[] */
    uint16_t duty[HAPTICS_MAX_MOTORS];          /* 0 .. HAPTICS_DUTY_MAX */
} haptics_frame_t;

/* Result of feeding one byte to the parser. */
typedef enum {
    HAPTICS_NEED_MORE = 0,                      /* no complete frame yet */
    HAPTICS_FRAME_OK = 1,                       /* *out holds a valid frame */
    HAPTICS_ERR_CRC = -1,                       /* checksum mismatch, frame dropped */
    HAPTICS_ERR_FORMAT = -2                     /* bad LEN / TYPE / COUNT / duty range, frame dropped */
} haptics_status_t;

/* Byte-wise parser state (no dynamic memory, no hardware: runs in an ISR or on a PC). */
typedef struct {
    uint8_t  state;
    uint8_t  len;                               /* LEN field */
    uint8_t  pos;                               /* bytes of body[] received */
    uint8_t  body[1u + HAPTICS_MAX_LEN];        /* LEN, TYPE, SEQ, COUNT, DUTY...: the CRC's input */
    uint16_t crc_rx;
    uint32_t frames_ok;
    uint32_t crc_errors;
    uint32_t format_errors;
} haptics_parser_t;

void             haptics_parser_init(haptics_parser_t *p);
haptics_status_t haptics_parser_feed(haptics_parser_t *p, uint8_t byte, haptics_frame_t *out);
uint16_t         haptics_crc16(const uint8_t *data, uint32_t n, uint16_t crc);
/* Encode a frame into buf (size >= HAPTICS_FRAME_OVERHEAD + HAPTICS_MAX_LEN); returns its length or 0. */
uint32_t         haptics_encode(const haptics_frame_t *f, uint8_t *buf);

#endif /* HAPTICS_PROTOCOL_H */
