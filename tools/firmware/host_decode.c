/*
 * host_decode.c - PC tool: decode a haptics byte stream from stdin with the firmware's own parser.
 *
 *   gcc -std=c99 -Wall -Wextra -O2 -o host_decode host_decode.c haptics_parser.c
 *   ./host_decode < capture.bin
 *
 * Prints one line per valid frame "FRAME type=<t> seq=<s> count=<n> duty=<d0>,<d1>,...", one line per
 * rejected frame "ERROR crc" / "ERROR format", and at the end "STATS ok=<n> crc=<n> format=<n>".
 * With the argument "--encode <seq> <d0> [<d1> ...]" it writes one SET_DUTY frame to stdout instead.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "haptics_protocol.h"

static int encode_main(int argc, char **argv)
{
    haptics_frame_t f;
    memset(&f, 0, sizeof f);
    f.type = HAPTICS_TYPE_SET_DUTY;
    f.seq = (uint8_t)strtoul(argv[2], NULL, 10);
    f.count = (uint8_t)(argc - 3);
    if (f.count > HAPTICS_MAX_MOTORS) {
        fprintf(stderr, "at most %u duties\n", HAPTICS_MAX_MOTORS);
        return 2;
    }
    for (int i = 0; i < f.count; ++i)
        f.duty[i] = (uint16_t)strtoul(argv[3 + i], NULL, 10);
    uint8_t buf[HAPTICS_FRAME_OVERHEAD + HAPTICS_MAX_LEN];
    uint32_t n = haptics_encode(&f, buf);
    fwrite(buf, 1, n, stdout);
    return n ? 0 : 1;
}

int main(int argc, char **argv)
{
    if (argc >= 3 && strcmp(argv[1], "--encode") == 0)
        return encode_main(argc, argv);
    haptics_parser_t p;
    haptics_frame_t f;
    haptics_parser_init(&p);
    int c;
    while ((c = getchar()) != EOF) {
        haptics_status_t st = haptics_parser_feed(&p, (uint8_t)c, &f);
        if (st == HAPTICS_FRAME_OK) {
            printf("FRAME type=%u seq=%u count=%u duty=", f.type, f.seq, f.count);
            for (uint8_t i = 0; i < f.count; ++i)
                printf(i ? ",%u" : "%u", f.duty[i]);
            printf("\n");
        } else if (st == HAPTICS_ERR_CRC) {
            printf("ERROR crc\n");
        } else if (st == HAPTICS_ERR_FORMAT) {
            printf("ERROR format\n");
        }
    }
    printf("STATS ok=%lu crc=%lu format=%lu\n", (unsigned long)p.frames_ok, (unsigned long)p.crc_errors,
           (unsigned long)p.format_errors);
    return 0;
}
