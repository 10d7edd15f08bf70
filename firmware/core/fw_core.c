#include "fw_core.h"

/* a - b in device ms, wrap-safe: negative when b lies ahead of a (modulo 2^32). */
static int32_t ms_diff(uint32_t a, uint32_t b)
{
    uint32_t d = a - b;
    if (d < 0x80000000u)
        return (int32_t)d;
    return -(int32_t)(0xFFFFFFFFu - d) - 1;
}

static int16_t get_i16(const uint8_t *p)
{
    uint16_t v = fw_get_u16(p);
    return v >= 0x8000u ? (int16_t)((int32_t)v - 0x10000) : (int16_t)v;
}

/* u16 seq is newer than last: 1 .. 32768 ahead modulo 65536. */
static int seq_newer(uint16_t seq, uint16_t last)
{
    uint16_t d = (uint16_t)(seq - last);
    return d >= 1u && d <= 32768u;
}

static void log_event(fw_state *fw, uint8_t kind, uint32_t t_ms, uint16_t faults)
{
    fw_event *e;
    if (fw->ev_count >= FW_EVENTS) {
        fw->ev_lost++;
        return;
    }
    e = &fw->ev[(fw->ev_head + fw->ev_count) % FW_EVENTS];
    e->kind = kind;
    e->t_ms = t_ms;
    e->faults = faults;
    fw->ev_count++;
}

int fw_pop_event(fw_state *fw, fw_event *ev)
{
    if (fw->ev_count == 0)
        return 0;
    *ev = fw->ev[fw->ev_head];
    fw->ev_head = (uint8_t)((fw->ev_head + 1u) % FW_EVENTS);
    fw->ev_count--;
    return 1;
}

static int any_cmd(const fw_state *fw)
{
    uint8_t j;
    for (j = 0; j < fw->cfg.m; j++)
        if (fw->cmd[j])
            return 1;
    return 0;
}

void fw_valves_at(const fw_state *fw, uint32_t now_ms, uint16_t *valve)
{
    uint8_t j;
    int held = fw->armed && any_cmd(fw) && ms_diff(now_ms, fw->cmd_until) < 0;
    for (j = 0; j < fw->cfg.m; j++)
        valve[j] = held ? fw->cmd[j] : 0u;
}

/* Exhaust both muscles and disarm; latch `fault`. While armed, log the moment: first the ttl's end
 * if it had already exhausted the muscles, then this vent. */
static void vent(fw_state *fw, uint16_t fault, uint32_t now_ms)
{
    uint8_t j;
    if (fw->armed) {
        if (any_cmd(fw) && ms_diff(fw->cmd_until, now_ms) <= 0)
            log_event(fw, FW_EV_TTL, fw->cmd_until, 0);
        log_event(fw, FW_EV_VENT, now_ms, fault);
    }
    fw->armed = 0;
    for (j = 0; j < FW_MAX_M; j++)
        fw->cmd[j] = 0;
    fw->faults = (uint16_t)(fw->faults | fault);
}

static void power_on(fw_state *fw, uint32_t boot_id)
{
    uint8_t j;
    fw->boot_id = boot_id;
    fw->armed = 0;
    fw->faults = 0;
    fw->conditions = 0;
    for (j = 0; j < FW_MAX_M; j++) {
        fw->p_limit[j] = 0;
        fw->slew[j] = 0;
        fw->cmd[j] = 0;
        fw->out.valve[j] = 0;
    }
    for (j = 0; j < FW_MAX_N; j++) {
        fw->angle_min[j] = 0;
        fw->angle_max[j] = 0;
    }
    fw->last_seq = 0;
    fw->last_cmd_seq = 0;
    fw->cmd_until = 0;
    fw->last_valid = 0;
    fw->rx_err_n = 0;
    fw->rx_err_head = 0;
    fw->hello_pending = 1;
    fw_rx_reset(&fw->rx);
}

int fw_init(fw_state *fw, const fw_config *cfg, uint32_t boot_id)
{
    uint8_t *p = (uint8_t *)fw;
    size_t i;
    for (i = 0; i < sizeof *fw; i++)
        p[i] = 0;
    if (cfg->n < 1 || cfg->n > FW_MAX_N || cfg->m < 1 || cfg->m > FW_MAX_M || cfg->period_ms == 0
        || cfg->watchdog_ms == 0 || 8u + 4u * cfg->m + 4u * cfg->n > FW_MAX_FRAME)
        return -1;
    fw->cfg = *cfg;
    fw->next_telem = cfg->period_ms;
    fw->in.angle_ok = 1;
    fw->in.pressure_ok = 1;
    power_on(fw, boot_id);
    return 0;
}

void fw_reboot(fw_state *fw, uint32_t boot_id, uint32_t now_ms)
{
    if (fw->armed)
        log_event(fw, FW_EV_RESET, now_ms, 0);
    power_on(fw, boot_id);
}

int fw_watchdog_due(const fw_state *fw, uint32_t *due_ms)
{
    if (!fw->armed)
        return 0;
    *due_ms = fw->last_valid + fw->cfg.watchdog_ms + 1u;
    return 1;
}

uint32_t fw_next_due(const fw_state *fw)
{
    uint32_t due = fw->next_telem, wd;
    if (fw_watchdog_due(fw, &wd) && ms_diff(wd, due) < 0)
        due = wd;
    if (fw->armed && any_cmd(fw) && ms_diff(fw->cmd_until, due) < 0)
        due = fw->cmd_until;
    return due;
}

uint32_t fw_rx_dropped(const fw_state *fw)
{
    uint32_t total = 0;
    int k;
    for (k = FW_RX_COBS; k < FW_RX_KINDS; k++)
        total += fw->rx_counts[k];
    return total;
}

/* ------------------------------------------------------------------ output */

typedef struct {
    uint8_t *buf;
    size_t cap, len;
} tx_buf;

static void emit(fw_state *fw, tx_buf *tx, uint8_t type, const uint8_t *payload, size_t k)
{
    size_t n = fw_encode_frame(fw->cfg.proto_version, type, fw->tx_seq, payload, k, tx->buf + tx->len,
                               tx->cap - tx->len);
    if (n == 0) {
        fw->tx_dropped++;
        return;
    }
    tx->len += n;
    fw->tx_seq = (uint16_t)(fw->tx_seq + 1u);
}

static void send_hello(fw_state *fw, tx_buf *tx)
{
    uint8_t p[12 + 2 * FW_MAX_M];
    uint8_t j;
    fw_put_u32(p, fw->boot_id);
    fw_put_u16(p + 4, fw->cfg.fw_version);
    p[6] = fw->cfg.n;
    p[7] = fw->cfg.m;
    fw_put_u16(p + 8, fw->cfg.period_ms);
    fw_put_u16(p + 10, fw->cfg.watchdog_ms);
    for (j = 0; j < fw->cfg.m; j++)
        fw_put_u16(p + 12 + 2 * j, fw->cfg.p_ceiling[j]);
    emit(fw, tx, FW_HELLO, p, 12u + 2u * fw->cfg.m);
}

static void send_ack(fw_state *fw, tx_buf *tx, uint16_t seq, uint8_t type)
{
    uint8_t p[3];
    fw_put_u16(p, seq);
    p[2] = type;
    emit(fw, tx, FW_ACK, p, sizeof p);
}

static void send_nack(fw_state *fw, tx_buf *tx, uint16_t seq, uint8_t type, uint8_t reason)
{
    uint8_t p[4];
    fw_put_u16(p, seq);
    p[2] = type;
    p[3] = reason;
    emit(fw, tx, FW_NACK, p, sizeof p);
}

static void send_telem(fw_state *fw, tx_buf *tx, uint32_t now_ms)
{
    uint8_t p[9 + 2 * FW_MAX_N + 2 * FW_MAX_M];
    uint8_t i, n = fw->cfg.n, m = fw->cfg.m;
    fw_put_u32(p, now_ms);
    p[4] = fw->armed;
    fw_put_u16(p + 5, fw->faults);
    fw_put_u16(p + 7, fw->last_cmd_seq);
    for (i = 0; i < n; i++)
        fw_put_u16(p + 9 + 2 * i, (uint16_t)fw->angle[i]);
    for (i = 0; i < m; i++)
        fw_put_u16(p + 9 + 2 * n + 2 * i, fw->pressure[i]);
    emit(fw, tx, FW_TELEM, p, 9u + 2u * n + 2u * m);
}

/* ------------------------------------------------------------------ rules */

static void expire(fw_state *fw, uint32_t now_ms)
{
    if (fw->armed && ms_diff(now_ms, fw->last_valid) > (int32_t)fw->cfg.watchdog_ms)
        vent(fw, FW_F_WATCHDOG, now_ms);
}

static void on_arm(fw_state *fw, tx_buf *tx, uint16_t seq, const uint8_t *p, uint32_t now_ms)
{
    uint8_t i, n = fw->cfg.n, m = fw->cfg.m;
    const uint8_t *lim = p, *lo = p + 2 * m, *hi = p + 2 * m + 2 * n, *slew = p + 2 * m + 4 * n;
    int refuse = 0;
    for (i = 0; i < m; i++)
        if (fw_get_u16(lim + 2 * i) > fw->cfg.p_ceiling[i]) {
            send_nack(fw, tx, seq, FW_ARM, FW_R_ABOVE_CEILING);
            return;
        }
    if (!fw->in.angle_ok || !fw->in.pressure_ok)   /* a sensor reads invalid now (the drivers' flags) */
        refuse = 1;
    for (i = 0; i < m; i++)       /* an over-pressure still measured against the limits asked for */
        if ((uint32_t)fw->pressure[i] > (uint32_t)fw_get_u16(lim + 2 * i) + FW_OVERPRESSURE_MARGIN)
            refuse = 1;
    if (refuse) {
        send_nack(fw, tx, seq, FW_ARM, FW_R_FAULT_LATCHED);
        return;
    }
    for (i = 0; i < n; i++)
        if (get_i16(lo + 2 * i) >= get_i16(hi + 2 * i))
            refuse = 1;
    for (i = 0; i < m; i++)
        if (fw_get_u16(slew + 2 * i) == 0)
            refuse = 1;
    if (refuse) {
        send_nack(fw, tx, seq, FW_ARM, FW_R_OUT_OF_RANGE);
        return;
    }
    fw->armed = 1;
    fw->faults = 0;
    for (i = 0; i < m; i++) {
        fw->p_limit[i] = fw_get_u16(lim + 2 * i);
        fw->slew[i] = fw_get_u16(slew + 2 * i);
        fw->cmd[i] = 0;
    }
    for (i = 0; i < n; i++) {
        fw->angle_min[i] = get_i16(lo + 2 * i);
        fw->angle_max[i] = get_i16(hi + 2 * i);
    }
    fw->last_seq = seq;
    fw->cmd_until = now_ms;
    fw->last_valid = now_ms;
    send_ack(fw, tx, seq, FW_ARM);
}

static void on_cmd(fw_state *fw, tx_buf *tx, uint16_t seq, const uint8_t *p, uint32_t now_ms)
{
    uint8_t j, m = fw->cfg.m;
    uint16_t ttl = fw_get_u16(p), held[FW_MAX_M], want, lo, hi;
    uint32_t ref = fw_get_u32(p + 2);
    int32_t age;
    int cut = 0;
    if (!fw->armed) {
        send_nack(fw, tx, seq, FW_CMD, FW_R_NOT_ARMED);
        return;
    }
    if (!seq_newer(seq, fw->last_seq)) {
        send_nack(fw, tx, seq, FW_CMD, FW_R_STALE);
        return;
    }
    for (j = 0; j < m; j++)
        if (fw_get_u16(p + 6 + 2 * j) > fw->cfg.p_ceiling[j])
            ttl = 0;
    if (ttl == 0 || ttl > FW_TTL_MAX_MS) {
        vent(fw, FW_F_CMD_RANGE, now_ms);
        send_nack(fw, tx, seq, FW_CMD, FW_R_OUT_OF_RANGE);
        return;
    }
    age = ms_diff(now_ms, ref);
    if (age < 0 || age > (int32_t)ttl) {     /* decided too long ago, or ahead of the device clock */
        send_nack(fw, tx, seq, FW_CMD, FW_R_STALE);
        return;
    }
    fw_valves_at(fw, now_ms, held);
    for (j = 0; j < m; j++) {
        want = fw_get_u16(p + 6 + 2 * j);
        if (want > fw->p_limit[j])
            want = fw->p_limit[j];                            /* clamped, not refused */
        lo = held[j] > fw->slew[j] ? (uint16_t)(held[j] - fw->slew[j]) : 0u;
        hi = (uint32_t)held[j] + fw->slew[j] > 0xFFFFu ? 0xFFFFu : (uint16_t)(held[j] + fw->slew[j]);
        fw->cmd[j] = want < lo ? lo : (want > hi ? hi : want);
        cut |= fw->cmd[j] != want;
    }
    fw->slew_limited += (uint32_t)cut;
    fw->cmd_until = ref + ttl;
    fw->last_valid = now_ms;
    fw->last_seq = seq;
    fw->last_cmd_seq = seq;
}

static void rx_error(fw_state *fw, uint32_t now_ms)
{
    uint8_t oldest = fw->rx_err_head;          /* with the ring full, the slot written next is the oldest */
    if (fw->rx_err_n == FW_RX_ERROR_LIMIT && ms_diff(now_ms, fw->rx_err_t[oldest]) < (int32_t)FW_RX_ERROR_WINDOW_MS)
        vent(fw, fw->armed ? FW_F_FRAME_ERRORS : 0u, now_ms);
    fw->rx_err_t[fw->rx_err_head] = now_ms;
    fw->rx_err_head = (uint8_t)((fw->rx_err_head + 1u) % FW_RX_ERROR_LIMIT);
    if (fw->rx_err_n < FW_RX_ERROR_LIMIT)
        fw->rx_err_n++;
}

static void on_frame(fw_state *fw, tx_buf *tx, const uint8_t *frame, size_t len, uint32_t now_ms)
{
    uint8_t type = frame[1];
    uint16_t seq = fw_get_u16(frame + 2);
    size_t k = len - 8u, want;
    uint8_t n = fw->cfg.n, m = fw->cfg.m;
    fw_rx_result why = FW_RX_OK;
    if (frame[0] != FW_PROTO_VERSION)
        why = FW_RX_VERSION;
    else if (type == FW_ARM)
        want = 4u * m + 4u * n, why = k == want ? FW_RX_OK : FW_RX_LENGTH;
    else if (type == FW_CMD)
        want = 6u + 2u * m, why = k == want ? FW_RX_OK : FW_RX_LENGTH;
    else if (type == FW_VENT || type == FW_PING)
        why = k == 0 ? FW_RX_OK : FW_RX_LENGTH;
    else
        why = FW_RX_TYPE;
    fw->rx_counts[why]++;
    if (why != FW_RX_OK) {
        rx_error(fw, now_ms);
        return;
    }
    switch (type) {
    case FW_ARM:
        on_arm(fw, tx, seq, frame + 4, now_ms);
        break;
    case FW_CMD:
        on_cmd(fw, tx, seq, frame + 4, now_ms);
        break;
    case FW_VENT:
        vent(fw, FW_F_VENT_REQUESTED, now_ms);
        send_ack(fw, tx, seq, FW_VENT);
        break;
    default: /* FW_PING */
        if (!fw->armed) {
            send_hello(fw, tx);
        } else {
            fw->last_valid = now_ms;
            send_ack(fw, tx, seq, FW_PING);
        }
        break;
    }
}

/* A fresh sample: the sensor, range and over-pressure checks, then the TELEM if one is due. */
static void supervise(fw_state *fw, tx_buf *tx, uint32_t now_ms)
{
    uint8_t i, n = fw->cfg.n, m = fw->cfg.m;
    for (i = 0; i < n; i++)
        fw->angle[i] = fw->in.angle[i];
    for (i = 0; i < m; i++)
        fw->pressure[i] = fw->in.pressure[i];
    fw->conditions = (uint16_t)((fw->in.angle_ok ? 0u : FW_F_ANGLE_SENSOR)
                                | (fw->in.pressure_ok ? 0u : FW_F_PRESSURE_SENSOR));
    if (fw->conditions)
        vent(fw, fw->conditions, now_ms);
    if (fw->armed) {
        int out = 0, over = 0;
        for (i = 0; i < n; i++)
            out |= fw->angle[i] < fw->angle_min[i] || fw->angle[i] > fw->angle_max[i];
        for (i = 0; i < m; i++)
            over |= (uint32_t)fw->pressure[i] > (uint32_t)fw->p_limit[i] + FW_OVERPRESSURE_MARGIN;
        if (out)
            vent(fw, FW_F_ANGLE_RANGE, now_ms);
        else if (over)
            vent(fw, FW_F_OVERPRESSURE, now_ms);
    }
    if (ms_diff(now_ms, fw->next_telem) >= 0) {
        send_telem(fw, tx, now_ms);
        fw->next_telem += fw->cfg.period_ms;
        if (ms_diff(now_ms, fw->next_telem) >= 0)       /* fell behind: no burst of TELEMs */
            fw->next_telem = now_ms + fw->cfg.period_ms;
    }
}

size_t fw_step(fw_state *fw, uint32_t now_ms, const uint8_t *rx, size_t rx_len, uint8_t *tx, size_t tx_cap)
{
    tx_buf out;
    uint8_t frame[FW_MAX_FRAME];
    size_t i, len = 0;
    fw_rx_result r;
    out.buf = tx;
    out.cap = tx ? tx_cap : 0;
    out.len = 0;
    if (fw->hello_pending) {
        fw->hello_pending = 0;
        send_hello(fw, &out);
    }
    expire(fw, now_ms);
    for (i = 0; i < rx_len; i++) {
        r = fw_rx_byte(&fw->rx, rx[i], frame, &len);
        if (r == FW_RX_NONE)
            continue;
        if (r == FW_RX_OK) {
            on_frame(fw, &out, frame, len, now_ms);
            continue;
        }
        fw->rx_counts[r]++;
        if (r != FW_RX_EMPTY)
            rx_error(fw, now_ms);
    }
    if (fw->in.fresh) {
        fw->in.fresh = 0;
        supervise(fw, &out, now_ms);
    }
    fw_valves_at(fw, now_ms, fw->out.valve);
    return out.len;
}
