/* Accessors for tests that load the core as a shared library (tests/hw/c_device.py, by ctypes):
 * the state's layout stays private to C. Test bench only; the ESP32 build does not include it. */
#include "../core/fw_core.h"

size_t fwp_sizeof(void)
{
    return sizeof(fw_state);
}

int fwp_init(fw_state *fw, unsigned n, unsigned m, unsigned period_ms, unsigned watchdog_ms,
             unsigned fw_version, unsigned proto_version, const uint16_t *p_ceiling, uint32_t boot_id)
{
    fw_config cfg;
    unsigned j;
    cfg.n = (uint8_t)n;
    cfg.m = (uint8_t)m;
    cfg.period_ms = (uint16_t)period_ms;
    cfg.watchdog_ms = (uint16_t)watchdog_ms;
    cfg.fw_version = (uint16_t)fw_version;
    cfg.proto_version = (uint8_t)proto_version;
    for (j = 0; j < FW_MAX_M; j++)
        cfg.p_ceiling[j] = j < m ? p_ceiling[j] : 0;
    return fw_init(fw, &cfg, boot_id);
}

void fwp_sample(fw_state *fw, const int16_t *angle, const uint16_t *pressure, int angle_ok, int pressure_ok)
{
    unsigned i;
    for (i = 0; i < fw->cfg.n; i++)
        fw->in.angle[i] = angle[i];
    for (i = 0; i < fw->cfg.m; i++)
        fw->in.pressure[i] = pressure[i];
    fw->in.angle_ok = (uint8_t)(angle_ok != 0);
    fw->in.pressure_ok = (uint8_t)(pressure_ok != 0);
    fw->in.fresh = 1;
}

/* armed, faults, boot_id, last_cmd_seq, slew_limited, tx_dropped, conditions, then the rx counts. */
void fwp_info(const fw_state *fw, uint32_t *out)
{
    int k;
    out[0] = fw->armed;
    out[1] = fw->faults;
    out[2] = fw->boot_id;
    out[3] = fw->last_cmd_seq;
    out[4] = fw->slew_limited;
    out[5] = fw->tx_dropped;
    out[6] = fw->conditions;
    for (k = 0; k < FW_RX_KINDS; k++)
        out[7 + k] = fw->rx_counts[k];
}
