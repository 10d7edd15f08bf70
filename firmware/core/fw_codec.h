/* The framing of docs/protocol.md section 2: CRC-32, COBS, and a stream decoder that drops
 * (and classifies) every malformed frame and resumes after the next 0x00 delimiter.
 * Portable C99, no allocation, no I/O. */
#ifndef FW_CODEC_H
#define FW_CODEC_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define FW_PROTO_VERSION 2u
#define FW_MAX_FRAME 64u                   /* decoded bytes: header + payload + crc */
#define FW_MIN_FRAME 8u                    /* header (4) + crc (4) */
#define FW_MAX_ENCODED (FW_MAX_FRAME + 2u) /* COBS bytes before a delimiter; more is oversize */
#define FW_MAX_WIRE (FW_MAX_ENCODED + 1u)  /* one encoded frame with its delimiter */

/* Message types (section 3). */
enum {
    FW_HELLO = 0x01, FW_TELEM = 0x02, FW_ACK = 0x03, FW_NACK = 0x04,
    FW_ARM = 0x10, FW_CMD = 0x11, FW_VENT = 0x12, FW_PING = 0x13
};

/* What became of the bytes up to one delimiter (section 2.3), in the host codec's names. */
typedef enum {
    FW_RX_NONE = 0,     /* no delimiter yet */
    FW_RX_OK,           /* a CRC-valid frame of 8..64 bytes (version and type not yet judged) */
    FW_RX_EMPTY,        /* two delimiters in a row: ignored, not an error */
    FW_RX_COBS,
    FW_RX_OVERSIZE,
    FW_RX_UNDERSIZE,
    FW_RX_CRC,
    FW_RX_VERSION,
    FW_RX_TYPE,
    FW_RX_LENGTH,
    FW_RX_KINDS
} fw_rx_result;

typedef struct {
    uint8_t buf[FW_MAX_ENCODED];
    uint8_t len;
    uint8_t overflow;           /* more than FW_MAX_ENCODED bytes since the last delimiter */
} fw_rx;

/* CRC-32 (IEEE 802.3, reflected 0xEDB88320, init and final XOR 0xFFFFFFFF); "123456789" -> 0xCBF43926. */
uint32_t fw_crc32(const uint8_t *p, size_t n);

/* COBS-encode n bytes into out (no delimiter); returns the length, or 0 if cap is too small. */
size_t fw_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);

/* Decode one COBS block (without its delimiter) into out; returns 0 and sets *out_len, or -1 if
 * a code byte runs past the block or the block holds a 0x00, or -2 if the result exceeds cap. */
int fw_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_len);

/* Header + payload + CRC, COBS-encoded and delimited, into out; returns the wire length or 0 if it
 * does not fit cap or the frame would exceed FW_MAX_FRAME. */
size_t fw_encode_frame(uint8_t ver, uint8_t type, uint16_t seq, const uint8_t *payload, size_t k,
                       uint8_t *out, size_t cap);

void fw_rx_reset(fw_rx *rx);

/* Feed one byte. On a delimiter returns what the block was; FW_RX_OK fills frame[0..*len) with the
 * decoded frame (CRC checked, at most FW_MAX_FRAME bytes). Every other byte returns FW_RX_NONE. */
fw_rx_result fw_rx_byte(fw_rx *rx, uint8_t byte, uint8_t frame[FW_MAX_FRAME], size_t *len);

/* Little-endian helpers. */
uint16_t fw_get_u16(const uint8_t *p);
uint32_t fw_get_u32(const uint8_t *p);
void fw_put_u16(uint8_t *p, uint16_t v);
void fw_put_u32(uint8_t *p, uint32_t v);

#ifdef __cplusplus
}
#endif

#endif
