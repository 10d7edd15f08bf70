#include "fw_codec.h"

uint32_t fw_crc32(const uint8_t *p, size_t n)
{
    uint32_t crc = 0xFFFFFFFFu;
    size_t i;
    int b;
    for (i = 0; i < n; i++) {
        crc ^= p[i];
        for (b = 0; b < 8; b++)
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return crc ^ 0xFFFFFFFFu;
}

size_t fw_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    size_t code_idx = 0, o = 1, i;
    uint8_t code = 1;
    if (cap < 1)
        return 0;
    for (i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_idx] = code;
            code_idx = o;
            code = 1;
            if (o >= cap)
                return 0;
            o++;
            continue;
        }
        if (o >= cap)
            return 0;
        out[o++] = in[i];
        code++;
        if (code == 0xFF) {
            out[code_idx] = code;
            code_idx = o;
            code = 1;
            if (o >= cap)
                return 0;
            o++;
        }
    }
    out[code_idx] = code;
    return o;
}

int fw_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_len)
{
    size_t i = 0, o = 0, end, j;
    uint8_t code;
    while (i < n) {
        code = in[i];
        if (code == 0)
            return -1;
        i++;
        end = i + (size_t)code - 1u;
        if (end > n)
            return -1;
        for (j = i; j < end; j++) {
            if (in[j] == 0)
                return -1;
            if (o >= cap)
                return -2;
            out[o++] = in[j];
        }
        i = end;
        if (code != 0xFF && i < n) {
            if (o >= cap)
                return -2;
            out[o++] = 0;
        }
    }
    *out_len = o;
    return 0;
}

size_t fw_encode_frame(uint8_t ver, uint8_t type, uint16_t seq, const uint8_t *payload, size_t k,
                       uint8_t *out, size_t cap)
{
    uint8_t frame[FW_MAX_FRAME];
    size_t len, i, enc;
    if (k + FW_MIN_FRAME > FW_MAX_FRAME)
        return 0;
    frame[0] = ver;
    frame[1] = type;
    fw_put_u16(frame + 2, seq);
    for (i = 0; i < k; i++)
        frame[4 + i] = payload[i];
    len = 4 + k;
    fw_put_u32(frame + len, fw_crc32(frame, len));
    len += 4;
    if (cap < 1)
        return 0;
    enc = fw_cobs_encode(frame, len, out, cap - 1);
    if (enc == 0)
        return 0;
    out[enc] = 0;
    return enc + 1;
}

void fw_rx_reset(fw_rx *rx)
{
    rx->len = 0;
    rx->overflow = 0;
}

fw_rx_result fw_rx_byte(fw_rx *rx, uint8_t byte, uint8_t frame[FW_MAX_FRAME], size_t *len)
{
    uint8_t raw[FW_MAX_ENCODED];
    size_t n = 0;
    int rc;
    if (byte != 0) {
        if (rx->overflow)
            return FW_RX_NONE;
        if (rx->len >= FW_MAX_ENCODED) {
            rx->overflow = 1;
            rx->len = 0;
            return FW_RX_NONE;
        }
        rx->buf[rx->len++] = byte;
        return FW_RX_NONE;
    }
    if (rx->overflow) {
        fw_rx_reset(rx);
        return FW_RX_OVERSIZE;
    }
    if (rx->len == 0)
        return FW_RX_EMPTY;
    rc = fw_cobs_decode(rx->buf, rx->len, raw, sizeof raw, &n);
    rx->len = 0;
    if (rc == -1)
        return FW_RX_COBS;
    if (rc != 0 || n > FW_MAX_FRAME)
        return FW_RX_OVERSIZE;
    if (n < FW_MIN_FRAME)
        return FW_RX_UNDERSIZE;
    if (fw_crc32(raw, n - 4) != fw_get_u32(raw + n - 4))
        return FW_RX_CRC;
    for (rc = 0; (size_t)rc < n; rc++)
        frame[rc] = raw[rc];
    *len = n;
    return FW_RX_OK;
}

uint16_t fw_get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (p[1] << 8));
}

uint32_t fw_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

void fw_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

void fw_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}
