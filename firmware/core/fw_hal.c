#include "fw_hal.h"

uint32_t fw_service(fw_state *fw, const fw_hal *hal, uint8_t *tx, size_t tx_cap)
{
    uint8_t rx[64];
    size_t n_rx, n_tx;
    uint32_t now = hal->clock_ms(hal->ctx);
    fw->in.angle_ok = (uint8_t)(hal->read_angles(hal->ctx, fw->in.angle, fw->cfg.n) != 0);
    fw->in.pressure_ok = (uint8_t)(hal->read_pressures(hal->ctx, fw->in.pressure, fw->cfg.m) != 0);
    fw->in.fresh = 1;
    do {
        n_rx = hal->serial_read(hal->ctx, rx, sizeof rx);
        n_tx = fw_step(fw, now, rx, n_rx, tx, tx_cap);
        if (n_tx)
            hal->serial_write(hal->ctx, tx, n_tx);
        hal->set_valves(hal->ctx, fw->out.valve, fw->cfg.m);
    } while (n_rx == sizeof rx);
    return now;
}
