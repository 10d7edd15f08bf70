/* The board behind the core: a table of function pointers, and one service call that reads the
 * clock, the serial port and the sensors, runs fw_step, and drives the valves. A board (ESP32,
 * the host build) fills the table; the core itself never calls hardware. */
#ifndef FW_HAL_H
#define FW_HAL_H

#include "fw_core.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    void *ctx;
    uint32_t (*clock_ms)(void *ctx);                                   /* ms since boot */
    size_t (*serial_read)(void *ctx, uint8_t *buf, size_t cap);        /* non-blocking: 0 if nothing */
    size_t (*serial_write)(void *ctx, const uint8_t *buf, size_t len); /* non-blocking: may drop */
    /* read every angle (0.01 deg); return 0 if the sensor reads invalid */
    int (*read_angles)(void *ctx, int16_t *angle, uint8_t n);
    /* read every pressure (0.1 kPa gauge); return 0 if a sensor reads invalid */
    int (*read_pressures)(void *ctx, uint16_t *pressure, uint8_t m);
    /* hold each muscle at its set-point (0.1 kPa); 0 means exhaust */
    void (*set_valves)(void *ctx, const uint16_t *setpoint, uint8_t m);
} fw_hal;

/* One pass of a board's main loop: sample the sensors, step the core at the board's clock with
 * whatever the serial port holds, write the replies, set the valves. Returns the device ms. Call
 * it at least once per ms; a TELEM goes out on the first pass at or after its due time. */
uint32_t fw_service(fw_state *fw, const fw_hal *hal, uint8_t *tx, size_t tx_cap);

#ifdef __cplusplus
}
#endif

#endif
