/* Framing of the wire protocol: CRC-32C (table form, in flash) and COBS. */
#ifndef PIPEBOT_WIRE_H
#define PIPEBOT_WIRE_H
#include <stdint.h>

/* CRC-32C (Castagnoli) of n bytes, as PROTOCOL.md section 4.1. */
uint32_t crc32c(const uint8_t *p, uint8_t n);
/* COBS-encodes n < 254 raw bytes into out (n + 1 bytes); returns the encoded length. */
uint8_t cobs_encode(const uint8_t *raw, uint8_t n, uint8_t *out);
/* COBS-decodes n bytes (no zeros); returns the raw length or -1 if malformed or > max. */
int16_t cobs_decode(const uint8_t *in, uint8_t n, uint8_t *raw, uint8_t max);

static inline void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void put32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}
static inline uint16_t get16(const uint8_t *p) { return (uint16_t)p[0] | ((uint16_t)p[1] << 8); }
static inline uint32_t get32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
#endif
