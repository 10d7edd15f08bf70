/* The device rules of docs/protocol.md section 4.1 as one pure step function over one struct.
 *
 * fw_step(fw, now_ms, rx, rx_len, tx, tx_cap) is the whole firmware: it fires the timers due at
 * now_ms (the watchdog, 1 ms resolution), consumes the host's bytes, supervises a fresh sensor
 * sample if the caller left one in fw->in, writes the replies and the TELEM due into tx, and
 * leaves the valve set-points for now_ms in fw->out. It touches nothing but *fw, rx and tx: no
 * clock, no hardware, no allocation. fw_hal.h drives it from a board's HAL.
 *
 * Device-side choices where the page leaves room are the Python emulator's (tracker_lite/hw/
 * emulator.py module docstring); the conformance tests run both against the same checks. */
#ifndef FW_CORE_H
#define FW_CORE_H

#include <stddef.h>
#include <stdint.h>

#include "fw_codec.h"

#ifdef __cplusplus
extern "C" {
#endif

#define FW_MAX_N 4u
#define FW_MAX_M 4u
#define FW_FW_VERSION 2u
#define FW_RX_ERROR_LIMIT 8u           /* more than this many bad frames ... */
#define FW_RX_ERROR_WINDOW_MS 1000u    /* ... within this much device time: fault 0x0080 */
#define FW_OVERPRESSURE_MARGIN 200u    /* 20 kPa above p_limit measured: vent */
#define FW_TTL_MAX_MS 1000u
#define FW_EVENTS 16u

/* TELEM fault bits. */
#define FW_F_WATCHDOG 0x0001u
#define FW_F_OVERPRESSURE 0x0002u
#define FW_F_ANGLE_RANGE 0x0004u
#define FW_F_ANGLE_SENSOR 0x0008u
#define FW_F_PRESSURE_SENSOR 0x0010u
#define FW_F_VENT_REQUESTED 0x0020u
#define FW_F_CMD_RANGE 0x0040u
#define FW_F_FRAME_ERRORS 0x0080u

/* NACK reasons. */
#define FW_R_NOT_ARMED 1u
#define FW_R_STALE 2u
#define FW_R_OUT_OF_RANGE 3u
#define FW_R_FAULT_LATCHED 4u
#define FW_R_ABOVE_CEILING 5u

typedef struct {
    uint8_t n, m;                      /* joints, muscles: 1 and 2 on the paper's rigs */
    uint16_t period_ms;                /* TELEM period: 100 */
    uint16_t watchdog_ms;              /* 300 */
    uint16_t fw_version;               /* announced in HELLO */
    uint8_t proto_version;             /* the `ver` of every frame sent: FW_PROTO_VERSION */
    uint16_t p_ceiling[FW_MAX_M];      /* 0.1 kPa */
} fw_config;

/* Something the valves did while armed, for a test bench's log (the ESP32 may ignore them). */
typedef enum { FW_EV_VENT = 1, FW_EV_TTL = 2, FW_EV_RESET = 3 } fw_event_kind;
typedef struct {
    uint32_t t_ms;
    uint16_t faults;                   /* FW_EV_VENT: the fault that vented (0x0020: the host's VENT) */
    uint8_t kind;
} fw_event;

typedef struct {
    /* inputs: the caller fills a sample and sets `fresh`; fw_step consumes it */
    struct {
        int16_t angle[FW_MAX_N];       /* 0.01 deg */
        uint16_t pressure[FW_MAX_M];   /* 0.1 kPa */
        uint8_t angle_ok, pressure_ok; /* 0: the sensor reads invalid (ARM reads these at once;
                                          the vent comes with the next fresh sample) */
        uint8_t fresh;
    } in;
    /* outputs: the set-point each valve must hold now (0: exhaust) */
    struct {
        uint16_t valve[FW_MAX_M];
    } out;

    fw_config cfg;
    uint32_t boot_id;
    uint8_t armed;
    uint16_t faults;                   /* latched, sent in TELEM */
    uint16_t conditions;               /* persisting: sensor invalid */
    uint16_t p_limit[FW_MAX_M], slew[FW_MAX_M];
    int16_t angle_min[FW_MAX_N], angle_max[FW_MAX_N];
    uint16_t last_seq, last_cmd_seq, tx_seq;
    uint16_t cmd[FW_MAX_M];            /* the accepted set-point, held until cmd_until */
    uint32_t cmd_until, last_valid;
    int16_t angle[FW_MAX_N];           /* the last sample */
    uint16_t pressure[FW_MAX_M];
    uint32_t rx_err_t[FW_RX_ERROR_LIMIT];
    uint8_t rx_err_n, rx_err_head;
    uint32_t next_telem;
    uint8_t hello_pending;
    fw_rx rx;

    uint32_t rx_counts[FW_RX_KINDS];   /* by fw_rx_result; FW_RX_OK counts valid, known frames */
    uint32_t slew_limited;             /* CMDs whose set-point the slew limit cut */
    uint32_t tx_dropped;               /* frames that did not fit tx */
    fw_event ev[FW_EVENTS];
    uint8_t ev_head, ev_count;
    uint32_t ev_lost;
} fw_state;

/* Power-on: vented, disarmed, faults clear, HELLO pending. Returns 0, or -1 for a config the
 * frames cannot carry (n, m out of 1..FW_MAX_N/M, a zero period or watchdog). */
int fw_init(fw_state *fw, const fw_config *cfg, uint32_t boot_id);

/* A reset seen from outside (the host build's "reboot"): as power-on, with a new boot_id; the TELEM
 * schedule and the counters carry on. A vent while armed is logged as FW_EV_RESET at now_ms. */
void fw_reboot(fw_state *fw, uint32_t boot_id, uint32_t now_ms);

/* One step at device time now_ms; returns the bytes written to tx (whole frames only: a frame that
 * does not fit is dropped and counted in tx_dropped). Give it tx_cap >= FW_MAX_WIRE * (frames in rx
 * + 2) to never drop. */
size_t fw_step(fw_state *fw, uint32_t now_ms, const uint8_t *rx, size_t rx_len, uint8_t *tx, size_t tx_cap);

/* The set-points the valves hold at now_ms: the accepted CMD until its ttl, else 0 (pure). */
void fw_valves_at(const fw_state *fw, uint32_t now_ms, uint16_t *valve);

/* The earliest device ms at which fw_step must run even without input: the watchdog's expiry,
 * the ttl's end, the next TELEM (pure). */
uint32_t fw_next_due(const fw_state *fw);

/* 1 while the watchdog runs, with *due_ms the first ms at which it fires (last valid + watchdog + 1). */
int fw_watchdog_due(const fw_state *fw, uint32_t *due_ms);

/* Take the oldest logged event; returns 0 when there is none. */
int fw_pop_event(fw_state *fw, fw_event *ev);

/* Total frames dropped by a rule of section 2.3 (not counting empty ones). */
uint32_t fw_rx_dropped(const fw_state *fw);

#ifdef __cplusplus
}
#endif

#endif
