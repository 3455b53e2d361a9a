/*
 * haptics_parser.c - platform-independent frame parser and encoder for haptics_protocol.h.
 * No hardware dependencies: the firmware calls it from the USART1 ISR, the host tests compile it with gcc.
 */
#include "haptics_protocol.h"

enum { ST_SOF0 = 0, ST_SOF1, ST_LEN, ST_BODY, ST_CRC_LO, ST_CRC_HI };

uint16_t haptics_crc16(const uint8_t *data, uint32_t n, uint16_t crc)
{
    /* CRC-16/CCITT-FALSE: poly 0x1021, MSB first, no reflection, no final xor. */
    for (uint32_t i = 0; i < n; ++i) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (int b = 0; b < 8; ++b)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ HAPTICS_CRC_POLY) : (uint16_t)(crc << 1);
    }
    return crc;
}

void haptics_parser_init(haptics_parser_t *p)
{
    p->state = ST_SOF0;
    p->len = 0;
    p->pos = 0;
    p->crc_rx = 0;
    p->frames_ok = 0;
    p->crc_errors = 0;
    p->format_errors = 0;
}

static int len_valid(uint8_t len)
{
    return len >= HAPTICS_HEADER_LEN && len <= HAPTICS_MAX_LEN && ((len - HAPTICS_HEADER_LEN) % 2u) == 0u;
}

static haptics_status_t finish(haptics_parser_t *p, haptics_frame_t *out)
{
    /* body[0] = LEN, body[1] = TYPE, body[2] = SEQ, body[3] = COUNT, body[4..] = DUTY */
    if (haptics_crc16(p->body, 1u + p->len, HAPTICS_CRC_INIT) != p->crc_rx) {
        p->crc_errors++;
        return HAPTICS_ERR_CRC;
    }
    uint8_t type = p->body[1], count = p->body[3];
    if (count != (p->len - HAPTICS_HEADER_LEN) / 2u ||
        (type != HAPTICS_TYPE_SET_DUTY && type != HAPTICS_TYPE_STOP) ||
        (type == HAPTICS_TYPE_STOP && count != 0u)) {
        p->format_errors++;
        return HAPTICS_ERR_FORMAT;
    }
    haptics_frame_t f;
    f.type = type;
    f.seq = p->body[2];
    f.count = count;
    for (uint8_t i = 0; i < HAPTICS_MAX_MOTORS; ++i)
        f.duty[i] = 0;
    for (uint8_t i = 0; i < count; ++i) {
        uint16_t d = (uint16_t)(p->body[4u + 2u * i] | ((uint16_t)p->body[5u + 2u * i] << 8));
        if (d > HAPTICS_DUTY_MAX) {
            p->format_errors++;
            return HAPTICS_ERR_FORMAT;
        }
        f.duty[i] = d;
    }
    *out = f;
    p->frames_ok++;
    return HAPTICS_FRAME_OK;
}

haptics_status_t haptics_parser_feed(haptics_parser_t *p, uint8_t byte, haptics_frame_t *out)
{
    switch (p->state) {
    case ST_SOF0:
        if (byte == HAPTICS_SOF0)
            p->state = ST_SOF1;
        return HAPTICS_NEED_MORE;
    case ST_SOF1:
        if (byte == HAPTICS_SOF1)
            p->state = ST_LEN;
        else if (byte != HAPTICS_SOF0)   /* "AA AA 55" still syncs on the second AA */
            p->state = ST_SOF0;
        return HAPTICS_NEED_MORE;
    case ST_LEN:
        if (!len_valid(byte)) {
            p->format_errors++;
            p->state = (byte == HAPTICS_SOF0) ? ST_SOF1 : ST_SOF0;
            return HAPTICS_ERR_FORMAT;
        }
        p->len = byte;
        p->body[0] = byte;
        p->pos = 0;
        p->state = ST_BODY;
        return HAPTICS_NEED_MORE;
    case ST_BODY:
        p->body[1u + p->pos++] = byte;
        if (p->pos == p->len)
            p->state = ST_CRC_LO;
        return HAPTICS_NEED_MORE;
    case ST_CRC_LO:
        p->crc_rx = byte;
        p->state = ST_CRC_HI;
        return HAPTICS_NEED_MORE;
    case ST_CRC_HI:
        p->crc_rx |= (uint16_t)((uint16_t)byte << 8);
        p->state = ST_SOF0;
        return finish(p, out);
    default:
        p->state = ST_SOF0;
        return HAPTICS_NEED_MORE;
    }
}

uint32_t haptics_encode(const haptics_frame_t *f, uint8_t *buf)
{
    if (f->count > HAPTICS_MAX_MOTORS)
        return 0;
    uint8_t len = (uint8_t)(HAPTICS_HEADER_LEN + 2u * f->count);
    buf[0] = HAPTICS_SOF0;
    buf[1] = HAPTICS_SOF1;
    buf[2] = len;
    buf[3] = f->type;
    buf[4] = f->seq;
    buf[5] = f->count;
    for (uint8_t i = 0; i < f->count; ++i) {
        buf[6u + 2u * i] = (uint8_t)(f->duty[i] & 0xFFu);
        buf[7u + 2u * i] = (uint8_t)(f->duty[i] >> 8);
    }
    uint16_t crc = haptics_crc16(&buf[2], 1u + len, HAPTICS_CRC_INIT);
    buf[3u + len] = (uint8_t)(crc & 0xFFu);
    buf[4u + len] = (uint8_t)(crc >> 8);
    return HAPTICS_FRAME_OVERHEAD + len;
}
