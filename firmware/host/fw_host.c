/* The firmware core behind a pseudo-terminal, with a simple plant: a rig to point the host at.
 *
 *   fw_host [--speed X] [--seed N] [--watchdog-ms W] [--p-ceiling-kpa P] [--fw-version V]
 *           [--proto-version V] [--control] [--duration S]
 *
 * Prints "PTY <path>" on stdout, then runs the core (firmware/core) on that pty until SIGINT or
 * SIGTERM. Device time runs `speed` times faster than wall time, advances one period per tick and
 * at most one period between ticks (a starved process slows the device down instead of making its
 * watchdog jump), exactly like tracker_lite/hw/emulator.py, so both devices can run the same tests.
 * The plant is the emulator's ToyPlant: first-order pressures, an angle following their difference,
 * stepped once per period with what the valves hold at the tick.
 *
 * The watchdog is serviced as a discrete event: the loop wakes at its due ms, and when bytes or a
 * tick are handled later than that, the core is first stepped at the due ms itself.
 *
 * --control: a test bench on stdin/stdout, one line each way (replies in order):
 *   now                 -> NOW <device ms>
 *   snap                -> SNAP armed faults boot_id valve0 valve1 t_ms slew_limited tx_dropped
 *                          rx_ok rx_empty rx_cobs rx_oversize rx_undersize rx_crc rx_version rx_type rx_length
 *   inject <bits>       -> OK   persisting sensor faults (0x0008 angle, 0x0010 pressure; 0 clears)
 *   sensor <kind> <v>   -> OK   stuck | offset deg | stale | leak kPa | none
 *   reboot | vanish     -> OK   a reset (new boot_id) | the device disappears (master closed)
 *   reading <0|1>       -> OK   stop / resume draining the host's bytes
 *   silent <0|1>        -> OK   stop / resume sending anything
 *   delay <ms> <once>   -> OK   hold the host's bytes back by ms of device time
 *   raw <hex>           -> OK   write bytes to the host as they are
 *   quit                -> (exits)
 * and unprompted: RX <t> <hex frame> (a CRC-valid frame from the host, decoded), TX <hex wire>
 * (a non-TELEM frame sent), EV <t> <kind> <faults> (a logged valve event of the core).
 */
#define _XOPEN_SOURCE 600
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../core/fw_core.h"

#define N_J 1
#define N_M 2
#define TX_CAP 4096
#define RX_PIECE 256
#define DELAYED 256
#define CHUNK 512

typedef struct {
    double due;
    size_t len;
    uint8_t data[CHUNK];
} delayed_chunk;

static struct {
    fw_state fw;
    int master, slave, control;
    double speed, start_wall, tick_wall, period_wall;
    uint32_t tick_ms;
    /* plant */
    double a, angle, pressure[N_M];
    int16_t angle_raw;
    uint16_t pressure_raw[N_M];
    /* injected faults */
    int angle_ok, pressure_ok, stuck, has_offset, stale, has_leak, reading, silent;
    int16_t stuck_raw;
    double offset_deg, leak_kpa;
    uint8_t stale_payload[FW_MAX_FRAME];
    size_t stale_len;
    int have_stale;
    double delay_s;
    int delay_once;
    delayed_chunk q[DELAYED];
    size_t q_head, q_n;
    fw_rx rx_log, tx_log;
    uint64_t rng;
    uint32_t tx_write_dropped;
} H;

static volatile sig_atomic_t stop_flag = 0;

static void on_signal(int sig)
{
    (void)sig;
    stop_flag = 1;
}

static double mono(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static uint32_t next_boot_id(void)
{
    H.rng ^= H.rng << 13;
    H.rng ^= H.rng >> 7;
    H.rng ^= H.rng << 17;
    return (uint32_t)(H.rng >> 16);
}

static uint32_t device_now(void)
{
    double elapsed = (mono() - H.tick_wall) * H.speed * 1000.0;
    if (elapsed > H.fw.cfg.period_ms)
        elapsed = H.fw.cfg.period_ms;
    if (elapsed < 0)
        elapsed = 0;
    return H.tick_ms + (uint32_t)elapsed;
}

static double wall_of(uint32_t device_ms)
{
    return H.tick_wall + (double)(int32_t)(device_ms - H.tick_ms) / 1000.0 / H.speed;
}

static void put_hex(const uint8_t *p, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++)
        printf("%02x", p[i]);
}

static void write_raw(const uint8_t *p, size_t n)
{
    ssize_t w;
    if (H.master < 0 || n == 0)
        return;
    w = write(H.master, p, n);
    if (w < 0 || (size_t)w != n)
        H.tx_write_dropped++;
}

/* Send the core's output: frame by frame, a "stale" sensor repeating its first TELEM's sample. */
static void transmit(const uint8_t *tx, size_t n)
{
    uint8_t frame[FW_MAX_FRAME], wire[FW_MAX_WIRE];
    size_t i, start = 0, len = 0, w;
    fw_rx_result r;
    for (i = 0; i < n; i++) {
        r = fw_rx_byte(&H.tx_log, tx[i], frame, &len);
        if (r == FW_RX_NONE)
            continue;
        if (H.silent) {
            start = i + 1;
            continue;
        }
        if (r == FW_RX_OK && frame[1] == FW_TELEM && H.stale) {
            if (!H.have_stale) {
                H.stale_len = len - 8;
                memcpy(H.stale_payload, frame + 4, H.stale_len);
                H.have_stale = 1;
            }
            w = fw_encode_frame(frame[0], FW_TELEM, fw_get_u16(frame + 2), H.stale_payload, H.stale_len,
                                wire, sizeof wire);
            write_raw(wire, w);
        } else {
            write_raw(tx + start, i + 1 - start);
            if (H.control && r == FW_RX_OK && frame[1] != FW_TELEM) {
                printf("TX ");
                put_hex(tx + start, i + 1 - start);
                printf("\n");
            }
        }
        start = i + 1;
    }
    if (!H.stale)
        H.have_stale = 0;
}

static void drain_events(void)
{
    fw_event ev;
    while (fw_pop_event(&H.fw, &ev))
        if (H.control)
            printf("EV %lu %u %u\n", (unsigned long)ev.t_ms, (unsigned)ev.kind, (unsigned)ev.faults);
}

static void step(uint32_t now, const uint8_t *rx, size_t n)
{
    static uint8_t tx[TX_CAP];
    size_t done = 0, piece, out;
    do {
        piece = n - done > RX_PIECE ? RX_PIECE : n - done;
        out = fw_step(&H.fw, now, rx ? rx + done : NULL, piece, tx, sizeof tx);
        transmit(tx, out);
        done += piece;
    } while (done < n);
    drain_events();
}

/* Fire the watchdog at its own ms if it fell due at or before now. */
static void timers(uint32_t now)
{
    uint32_t due;
    if (fw_watchdog_due(&H.fw, &due) && (int32_t)(now - due) >= 0)
        step(due, NULL, 0);
}

static int16_t clip_i16(double x)
{
    x = nearbyint(x);
    return (int16_t)(x < -32768.0 ? -32768.0 : (x > 32767.0 ? 32767.0 : x));
}

static uint16_t clip_u16(double x)
{
    x = nearbyint(x);
    return (uint16_t)(x < 0.0 ? 0.0 : (x > 65535.0 ? 65535.0 : x));
}

/* What the sensors report, after injected faults, as the core's next sample. */
static void sample(void)
{
    int16_t angle = H.angle_raw;
    uint16_t p0 = H.pressure_raw[0];
    if (H.stuck)
        angle = H.stuck_raw;
    if (H.has_offset)
        angle = clip_i16(angle + H.offset_deg / 0.01);
    if (H.has_leak)
        p0 = clip_u16(p0 + H.leak_kpa / 0.1);
    H.fw.in.angle[0] = angle;
    H.fw.in.pressure[0] = p0;
    H.fw.in.pressure[1] = H.pressure_raw[1];
    H.fw.in.angle_ok = (uint8_t)H.angle_ok;
    H.fw.in.pressure_ok = (uint8_t)H.pressure_ok;
    H.fw.in.fresh = 1;
}

static void tick(void)
{
    uint16_t valve[FW_MAX_M];
    double p;
    int j;
    H.tick_ms += H.fw.cfg.period_ms;
    H.tick_wall = mono();
    timers(H.tick_ms);
    step(H.tick_ms, NULL, 0);
    fw_valves_at(&H.fw, H.tick_ms, valve);
    for (j = 0; j < N_M; j++) {
        p = valve[j] * 0.1;
        H.pressure[j] += 0.7 * ((p > 0 ? p : 0) - H.pressure[j]);
    }
    H.angle += H.a * ((H.pressure[0] - H.pressure[1]) / 10.0 - H.angle);
    H.angle_raw = clip_i16(H.angle / 0.01);
    for (j = 0; j < N_M; j++)
        H.pressure_raw[j] = clip_u16(H.pressure[j] / 0.1);
    sample();
    step(H.tick_ms, NULL, 0);
}

/* Bytes from the host reach the core: the log sees every CRC-valid frame. */
static void handle_bytes(const uint8_t *data, size_t n)
{
    uint8_t frame[FW_MAX_FRAME];
    size_t i, len = 0;
    uint32_t now = device_now();
    timers(now);
    if (H.control)
        for (i = 0; i < n; i++)
            if (fw_rx_byte(&H.rx_log, data[i], frame, &len) == FW_RX_OK) {
                printf("RX %lu ", (unsigned long)now);
                put_hex(frame, len);
                printf("\n");
            }
    step(now, data, n);
}

static void read_master(void)
{
    uint8_t buf[CHUNK];
    ssize_t n = read(H.master, buf, sizeof buf);
    delayed_chunk *c;
    if (n <= 0)
        return;
    if (H.delay_s > 0) {
        if (H.q_n < DELAYED) {
            c = &H.q[(H.q_head + H.q_n) % DELAYED];
            c->due = mono() + H.delay_s;
            c->len = (size_t)n;
            memcpy(c->data, buf, (size_t)n);
            H.q_n++;
        }
        if (H.delay_once)
            H.delay_s = 0;
        return;
    }
    handle_bytes(buf, (size_t)n);
}

static int hexval(int c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

static void command(char *line)
{
    char *arg = strchr(line, ' ');
    uint32_t now = device_now();
    uint16_t valve[FW_MAX_M];
    const fw_state *f = &H.fw;
    if (arg)
        *arg++ = '\0';
    if (!strcmp(line, "now")) {
        printf("NOW %lu\n", (unsigned long)now);
        return;
    }
    if (!strcmp(line, "snap")) {
        fw_valves_at(f, now, valve);
        printf("SNAP %u %u %lu %u %u %lu %lu %lu %lu %lu %lu %lu %lu %lu %lu %lu %lu\n", f->armed, f->faults,
               (unsigned long)f->boot_id, valve[0], valve[1], (unsigned long)now,
               (unsigned long)f->slew_limited, (unsigned long)(f->tx_dropped + H.tx_write_dropped),
               (unsigned long)f->rx_counts[FW_RX_OK], (unsigned long)f->rx_counts[FW_RX_EMPTY],
               (unsigned long)f->rx_counts[FW_RX_COBS], (unsigned long)f->rx_counts[FW_RX_OVERSIZE],
               (unsigned long)f->rx_counts[FW_RX_UNDERSIZE], (unsigned long)f->rx_counts[FW_RX_CRC],
               (unsigned long)f->rx_counts[FW_RX_VERSION], (unsigned long)f->rx_counts[FW_RX_TYPE],
               (unsigned long)f->rx_counts[FW_RX_LENGTH]);
        return;
    }
    if (!strcmp(line, "inject") && arg) {
        unsigned long bits = strtoul(arg, NULL, 0);
        H.angle_ok = !(bits & FW_F_ANGLE_SENSOR);
        H.pressure_ok = !(bits & FW_F_PRESSURE_SENSOR);
        H.fw.in.angle_ok = (uint8_t)H.angle_ok;       /* the drivers' flags: ARM sees them at once, */
        H.fw.in.pressure_ok = (uint8_t)H.pressure_ok; /* the vent comes with the next tick's sample */
    } else if (!strcmp(line, "sensor") && arg) {
        char *val = strchr(arg, ' ');
        double v = val ? strtod(val + 1, NULL) : 0.0;
        if (val)
            *val = '\0';
        if (!strcmp(arg, "none")) {
            H.stuck = H.has_offset = H.stale = H.has_leak = 0;
        } else if (!strcmp(arg, "stuck")) {
            H.stuck = 1;
            H.stuck_raw = H.angle_raw;
        } else if (!strcmp(arg, "offset")) {
            H.has_offset = 1;
            H.offset_deg = v;
        } else if (!strcmp(arg, "stale")) {
            H.stale = 1;
        } else if (!strcmp(arg, "leak")) {
            H.has_leak = 1;
            H.leak_kpa = v;
        }
    } else if (!strcmp(line, "reboot")) {
        fw_reboot(&H.fw, next_boot_id(), now);
        step(now, NULL, 0);
    } else if (!strcmp(line, "vanish")) {
        if (H.master >= 0)
            close(H.master);
        H.master = -1;
    } else if (!strcmp(line, "reading") && arg) {
        H.reading = atoi(arg);
    } else if (!strcmp(line, "silent") && arg) {
        H.silent = atoi(arg);
    } else if (!strcmp(line, "delay") && arg) {
        char *once = strchr(arg, ' ');
        H.delay_s = strtod(arg, NULL) / 1000.0 / H.speed;
        H.delay_once = once ? atoi(once + 1) : 0;
    } else if (!strcmp(line, "raw") && arg) {
        uint8_t buf[CHUNK];
        size_t n = 0;
        while (arg[0] && arg[1] && n < sizeof buf && hexval(arg[0]) >= 0 && hexval(arg[1]) >= 0) {
            buf[n++] = (uint8_t)(hexval(arg[0]) * 16 + hexval(arg[1]));
            arg += 2;
        }
        write_raw(buf, n);
    } else if (!strcmp(line, "quit")) {
        stop_flag = 1;
    } else {
        printf("ERR %s\n", line);
        return;
    }
    printf("OK\n");
}

static void read_control(void)
{
    static char line[4 * CHUNK];
    static size_t len = 0;
    char buf[CHUNK];
    ssize_t n = read(STDIN_FILENO, buf, sizeof buf), i;
    if (n <= 0) {
        stop_flag = 1;             /* the bench went away */
        return;
    }
    for (i = 0; i < n; i++) {
        if (buf[i] == '\n') {
            line[len] = '\0';
            command(line);
            len = 0;
        } else if (len + 1 < sizeof line) {
            line[len++] = buf[i];
        }
    }
}

static int open_pty(void)
{
    struct termios t;
    const char *name;
    H.master = posix_openpt(O_RDWR | O_NOCTTY);
    if (H.master < 0 || grantpt(H.master) != 0 || unlockpt(H.master) != 0 || !(name = ptsname(H.master)))
        return -1;
    H.slave = open(name, O_RDWR | O_NOCTTY);
    if (H.slave < 0 || tcgetattr(H.slave, &t) != 0)
        return -1;
    t.c_iflag &= ~(tcflag_t)(IGNBRK | BRKINT | PARMRK | ISTRIP | INLCR | IGNCR | ICRNL | IXON);
    t.c_oflag &= ~(tcflag_t)OPOST;
    t.c_lflag &= ~(tcflag_t)(ECHO | ECHONL | ICANON | ISIG | IEXTEN);
    t.c_cflag &= ~(tcflag_t)(CSIZE | PARENB);
    t.c_cflag |= CS8;
    t.c_cc[VMIN] = 1;
    t.c_cc[VTIME] = 0;
    if (tcsetattr(H.slave, TCSANOW, &t) != 0)
        return -1;
    fcntl(H.master, F_SETFL, fcntl(H.master, F_GETFL) | O_NONBLOCK);
    printf("PTY %s\n", name);
    return 0;
}

static int usage(const char *why)
{
    fprintf(stderr, "fw_host: %s\nusage: fw_host [--speed X] [--seed N] [--watchdog-ms W] [--p-ceiling-kpa P] "
                    "[--fw-version V] [--proto-version V] [--control] [--duration S]\n", why);
    return 2;
}

int main(int argc, char **argv)
{
    fw_config cfg;
    double p_ceiling_kpa = 400.0, duration = -1.0, next_tick, now_w, timeout, t;
    unsigned long seed = (unsigned long)time(NULL) ^ (unsigned long)getpid();
    int i, nfds;
    uint32_t due;
    fd_set rd;
    struct timeval tv;

    memset(&cfg, 0, sizeof cfg);
    cfg.n = N_J;
    cfg.m = N_M;
    cfg.period_ms = 100;
    cfg.watchdog_ms = 300;
    cfg.fw_version = FW_FW_VERSION;
    cfg.proto_version = FW_PROTO_VERSION;
    H.speed = 1.0;
    for (i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--control")) {
            H.control = 1;
            continue;
        }
        if (!v)
            return usage("an option is missing its value");
        i++;
        if (!strcmp(a, "--speed"))
            H.speed = strtod(v, NULL);
        else if (!strcmp(a, "--seed"))
            seed = strtoul(v, NULL, 0);
        else if (!strcmp(a, "--watchdog-ms"))
            cfg.watchdog_ms = (uint16_t)strtoul(v, NULL, 0);
        else if (!strcmp(a, "--p-ceiling-kpa"))
            p_ceiling_kpa = strtod(v, NULL);
        else if (!strcmp(a, "--fw-version"))
            cfg.fw_version = (uint16_t)strtoul(v, NULL, 0);
        else if (!strcmp(a, "--proto-version"))
            cfg.proto_version = (uint8_t)strtoul(v, NULL, 0);
        else if (!strcmp(a, "--duration"))
            duration = strtod(v, NULL);
        else
            return usage("unknown option");
    }
    if (!(H.speed > 0) || !(p_ceiling_kpa >= 0 && p_ceiling_kpa <= 6553.5) || cfg.watchdog_ms == 0)
        return usage("--speed must be > 0, --p-ceiling-kpa in 0..6553.5, --watchdog-ms > 0");
    cfg.p_ceiling[0] = cfg.p_ceiling[1] = (uint16_t)floor(p_ceiling_kpa / 0.1 + 1e-9);
    H.rng = ((uint64_t)seed << 1) ^ 0x9E3779B97F4A7C15ull;
    if (fw_init(&H.fw, &cfg, next_boot_id()) != 0)
        return usage("bad configuration");
    setvbuf(stdout, NULL, _IOLBF, 0);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    signal(SIGPIPE, SIG_IGN);
    H.a = 0.1 / (0.3 + 0.1);
    H.angle_ok = H.pressure_ok = H.reading = 1;
    H.period_wall = cfg.period_ms / 1000.0 / H.speed;
    if (open_pty() != 0) {
        perror("fw_host: pty");
        return 1;
    }
    H.start_wall = H.tick_wall = mono();
    step(0, NULL, 0);              /* the boot HELLO; nobody may be listening yet */
    next_tick = H.tick_wall + H.period_wall;
    while (!stop_flag) {
        now_w = mono();
        if (duration >= 0 && now_w - H.start_wall >= duration)
            break;
        timeout = next_tick - now_w;
        if (fw_watchdog_due(&H.fw, &due) && (int32_t)(due - (H.tick_ms + cfg.period_ms)) <= 0) {
            t = wall_of(due) + 1e-4 - now_w;
            if (t < timeout)
                timeout = t;
            if ((int32_t)(device_now() - due) >= 0)
                timers(due);
        }
        if (H.q_n && H.q[H.q_head].due - now_w < timeout)
            timeout = H.q[H.q_head].due - now_w;
        if (timeout < 0)
            timeout = 0;
        FD_ZERO(&rd);
        nfds = 0;
        if (H.reading && H.master >= 0) {
            FD_SET(H.master, &rd);
            nfds = H.master + 1;
        }
        if (H.control) {
            FD_SET(STDIN_FILENO, &rd);
            if (nfds < STDIN_FILENO + 1)
                nfds = STDIN_FILENO + 1;
        }
        tv.tv_sec = (long)timeout;
        tv.tv_usec = (long)((timeout - (double)tv.tv_sec) * 1e6);
        if (select(nfds, &rd, NULL, NULL, &tv) < 0) {
            if (errno == EINTR)
                continue;
            break;
        }
        if (H.reading && H.master >= 0 && FD_ISSET(H.master, &rd))
            read_master();
        if (H.control && FD_ISSET(STDIN_FILENO, &rd))
            read_control();
        while (H.q_n && H.q[H.q_head].due <= mono()) {
            delayed_chunk *c = &H.q[H.q_head];
            H.q_head = (H.q_head + 1) % DELAYED;
            H.q_n--;
            handle_bytes(c->data, c->len);
        }
        if (mono() >= next_tick) {
            tick();
            next_tick += H.period_wall;
            if (mono() > next_tick + H.period_wall)   /* overran badly: skip, don't burst */
                next_tick = mono() + H.period_wall;
        }
    }
    if (H.master >= 0)
        close(H.master);
    if (H.slave >= 0)
        close(H.slave);
    return 0;
}
