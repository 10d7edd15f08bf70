/* The core's self-test and decoder fuzz, built with AddressSanitizer and UBSan by `make -C firmware`:
 *   fw_selftest_san [ITERATIONS]
 * Checks the CRC check value and COBS vectors of docs/protocol.md, then feeds random and mutated
 * byte streams (valid frames, bit flips, cut and spliced frames, garbage, zero runs) to the decoder
 * and to fw_step at random times with random sensor samples, asserting after each stream that every
 * delimiter was classified exactly once (valid, empty, or a counted drop), that a valid frame after a
 * delimiter is always decoded, and that the valves never hold more than the armed limit (0 while
 * vented). Exits 1 on the first failure; a memory error aborts under the sanitizers. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/fw_core.h"

static unsigned long long rng = 0x2545F4914F6CDD1Dull;
static int failures = 0;

static uint32_t rnd(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return (uint32_t)(rng >> 11);
}

#define CHECK(cond, ...)                                                     \
    do {                                                                     \
        if (!(cond)) {                                                       \
            fprintf(stderr, "FAIL %s:%d: %s: ", __FILE__, __LINE__, #cond);  \
            fprintf(stderr, __VA_ARGS__);                                    \
            fprintf(stderr, "\n");                                           \
            failures++;                                                      \
            return;                                                          \
        }                                                                    \
    } while (0)

static void test_vectors(void)
{
    const uint8_t check[] = "123456789";
    /* docs/protocol.md section 5: the CMD example */
    const uint8_t frame[] = {0x02, 0x11, 0x07, 0x00, 0xfa, 0x00, 0x40, 0xe2, 0x01, 0x00, 0xb0, 0x04, 0x00, 0x00};
    const uint8_t wire[] = {0x04, 0x02, 0x11, 0x07, 0x02, 0xfa, 0x04, 0x40, 0xe2, 0x01, 0x03, 0xb0, 0x04,
                            0x01, 0x05, 0xda, 0x77, 0x37, 0x46, 0x00};
    uint8_t out[80], dec[300], big[254], enc[260];
    size_t n, m, i;
    CHECK(fw_crc32(check, 9) == 0xCBF43926u, "crc %08lx", (unsigned long)fw_crc32(check, 9));
    CHECK(fw_crc32(frame, sizeof frame) == 0x463777dau, "example crc");
    n = fw_encode_frame(2, 0x11, 7, frame + 4, sizeof frame - 4, out, sizeof out);
    CHECK(n == sizeof wire && memcmp(out, wire, n) == 0, "example wire bytes");
    CHECK(fw_cobs_decode(wire, sizeof wire - 1, dec, sizeof dec, &m) == 0 && m == sizeof frame + 4, "decode");
    CHECK(memcmp(dec, frame, sizeof frame) == 0, "decoded frame");
    for (i = 0; i < sizeof big; i++)
        big[i] = (uint8_t)(1 + i % 255);
    n = fw_cobs_encode(big, sizeof big, enc, sizeof enc);      /* 254 non-zero bytes: 0xFF, no implied zero */
    CHECK(n == 256 && enc[0] == 0xFF && enc[255] == 0x01, "254-byte block: %zu", n);
    CHECK(fw_cobs_decode(enc, n, dec, sizeof big, &m) == 0 && m == sizeof big, "254-byte round trip");
    CHECK(fw_cobs_encode(big, sizeof big, enc, 10) == 0, "encode must refuse a small buffer");
    {
        const uint8_t zero[] = {0x00};
        CHECK(fw_cobs_encode(zero, 1, enc, sizeof enc) == 2 && enc[0] == 1 && enc[1] == 1, "one zero");
    }
}

static const uint16_t CEIL[2] = {4000, 4000};

static void boot(fw_state *fw)
{
    fw_config cfg;
    memset(&cfg, 0, sizeof cfg);
    cfg.n = 1;
    cfg.m = 2;
    cfg.period_ms = 100;
    cfg.watchdog_ms = 300;
    cfg.fw_version = FW_FW_VERSION;
    cfg.proto_version = FW_PROTO_VERSION;
    cfg.p_ceiling[0] = CEIL[0];
    cfg.p_ceiling[1] = CEIL[1];
    if (fw_init(fw, &cfg, rnd()) != 0)
        abort();
}

/* A valid host frame of a random type with random (often sensible) fields. */
static size_t random_frame(uint8_t *out, size_t cap, uint16_t seq, uint32_t now)
{
    uint8_t p[16];
    size_t k = 0;
    uint8_t type;
    switch (rnd() % 4) {
    case 0:
        type = FW_ARM;
        fw_put_u16(p, (uint16_t)(rnd() % 5000));
        fw_put_u16(p + 2, (uint16_t)(rnd() % 5000));
        fw_put_u16(p + 4, (uint16_t)(int16_t)-(int32_t)(rnd() % 4000));
        fw_put_u16(p + 6, (uint16_t)(rnd() % 6000));
        fw_put_u16(p + 8, (uint16_t)(rnd() % 1200));
        fw_put_u16(p + 10, (uint16_t)(rnd() % 1200));
        k = 12;
        break;
    case 1:
        type = FW_CMD;
        fw_put_u16(p, (uint16_t)(rnd() % 1100));
        fw_put_u32(p + 2, rnd() % 2 ? now - rnd() % 400 : rnd());
        fw_put_u16(p + 6, (uint16_t)(rnd() % 4500));
        fw_put_u16(p + 8, (uint16_t)(rnd() % 4500));
        k = 10;
        break;
    case 2:
        type = FW_PING;
        break;
    default:
        type = rnd() % 8 ? FW_VENT : (uint8_t)rnd();
        break;
    }
    return fw_encode_frame(rnd() % 16 ? 2 : (uint8_t)rnd(), type, seq, p, k, out, cap);
}

/* One stream of pieces into buf (*out_len bytes); returns how many delimiters it holds. */
static size_t random_stream(uint8_t *buf, size_t cap, uint32_t now, uint16_t *seq, size_t *out_len)
{
    size_t len = 0, n, i, d = 0;
    uint8_t piece[FW_MAX_WIRE + 8];
    int pieces = 1 + (int)(rnd() % 12);
    while (pieces-- > 0 && len + 300 < cap) {
        switch (rnd() % 6) {
        case 0: /* garbage, zeros rare */
            n = rnd() % 120;
            for (i = 0; i < n; i++)
                buf[len++] = (uint8_t)(rnd() % 10 ? rnd() % 255 + 1 : 0);
            break;
        case 1: /* a zero run */
            n = rnd() % 5;
            for (i = 0; i < n; i++)
                buf[len++] = 0;
            break;
        case 2: /* a frame with a bit flipped, or cut short */
            n = random_frame(piece, sizeof piece, (*seq)++, now);
            if (n > 1) {
                if (rnd() % 2)
                    piece[rnd() % (n - 1)] ^= (uint8_t)(1u << (rnd() % 8));
                else
                    n = 1 + rnd() % (n - 1);
            }
            memcpy(buf + len, piece, n);
            len += n;
            break;
        case 3: /* a long run without a delimiter */
            n = 60 + rnd() % 200;
            for (i = 0; i < n; i++)
                buf[len++] = (uint8_t)(rnd() % 255 + 1);
            break;
        default: /* valid */
            n = random_frame(piece, sizeof piece, (*seq)++, now);
            memcpy(buf + len, piece, n);
            len += n;
            break;
        }
    }
    for (i = 0; i < len; i++)
        d += buf[i] == 0;
    *out_len = len;
    return d;
}

static uint32_t total(const fw_state *fw)
{
    uint32_t t = 0;
    int k;
    for (k = FW_RX_OK; k < FW_RX_KINDS; k++)
        t += fw->rx_counts[k];
    return t;
}

static void fuzz(long iters)
{
    static uint8_t stream[4096], tx[8 * 4096];
    fw_state fw;
    uint32_t now = 0, before, ok_before;
    uint16_t seq = 1, valve[FW_MAX_M];
    size_t d, n, i, cut;
    long it;
    uint8_t ping[FW_MAX_WIRE];
    boot(&fw);
    for (it = 0; it < iters; it++) {
        now += rnd() % 40;
        if (rnd() % 3 == 0) {
            fw.in.angle[0] = (int16_t)((int32_t)(rnd() % 12000) - 6000);
            fw.in.pressure[0] = (uint16_t)(rnd() % 5000);
            fw.in.pressure[1] = (uint16_t)(rnd() % 5000);
            fw.in.angle_ok = rnd() % 20 != 0;
            fw.in.pressure_ok = rnd() % 20 != 0;
            fw.in.fresh = 1;
        }
        d = random_stream(stream, sizeof stream, now, &seq, &n);
        before = total(&fw);
        cut = n ? rnd() % (n + 1) : 0;      /* split reads: the decoder carries state across steps */
        fw_step(&fw, now, stream, cut, tx, sizeof tx);
        fw_step(&fw, now, stream + cut, n - cut, tx, sizeof tx);
        CHECK(total(&fw) - before == d, "iteration %ld: %zu delimiters, %lu classified", it, d,
              (unsigned long)(total(&fw) - before));
        /* resumes at the next delimiter: a 0x00 and a valid PING are always decoded */
        ok_before = fw.rx_counts[FW_RX_OK];
        ping[0] = 0;
        n = fw_encode_frame(2, FW_PING, seq++, NULL, 0, ping + 1, sizeof ping - 1);
        fw_step(&fw, now, ping, n + 1, tx, sizeof tx);
        /* (the 0x00 may also complete a frame the stream left without its delimiter) */
        CHECK(total(&fw) - before == d + 2 && fw.rx_counts[FW_RX_OK] >= ok_before + 1,
              "iteration %ld: the PING after a delimiter was lost", it);
        fw_valves_at(&fw, now, valve);
        for (i = 0; i < 2; i++) {
            CHECK(fw.armed || valve[i] == 0, "iteration %ld: valve %zu holds %u while vented", it, i, valve[i]);
            CHECK(valve[i] <= fw.p_limit[i] && valve[i] <= CEIL[i], "iteration %ld: valve %zu at %u over the limit %u",
                  it, i, valve[i], fw.p_limit[i]);
            CHECK(fw.out.valve[i] == valve[i], "iteration %ld: out.valve differs", it);
        }
        if (rnd() % 500 == 0)
            fw_reboot(&fw, rnd(), now);
    }
    CHECK(fw.rx_counts[FW_RX_OK] > 0 && fw_rx_dropped(&fw) > 0, "the fuzz exercised nothing");
    printf("fuzz: %ld streams, %lu valid frames, %lu dropped (cobs %lu, oversize %lu, undersize %lu, crc %lu, "
           "version %lu, type %lu, length %lu), %lu empty\n", iters, (unsigned long)fw.rx_counts[FW_RX_OK],
           (unsigned long)fw_rx_dropped(&fw), (unsigned long)fw.rx_counts[FW_RX_COBS],
           (unsigned long)fw.rx_counts[FW_RX_OVERSIZE], (unsigned long)fw.rx_counts[FW_RX_UNDERSIZE],
           (unsigned long)fw.rx_counts[FW_RX_CRC], (unsigned long)fw.rx_counts[FW_RX_VERSION],
           (unsigned long)fw.rx_counts[FW_RX_TYPE], (unsigned long)fw.rx_counts[FW_RX_LENGTH],
           (unsigned long)fw.rx_counts[FW_RX_EMPTY]);
}

int main(int argc, char **argv)
{
    long iters = argc > 1 ? atol(argv[1]) : 20000;
    test_vectors();
    fuzz(iters);
    if (failures) {
        fprintf(stderr, "fw_selftest: %d failure(s)\n", failures);
        return 1;
    }
    printf("fw_selftest: ok\n");
    return 0;
}
