/* The rig's firmware for an ESP32 (Arduino core 3.x): the portable core of firmware/core on the
 * board's HAL. Everything the protocol decides lives in the core; this file only moves bytes, reads
 * the sensors and drives the valves. Pins and sensor constants: rig_pins.h. Build and flash:
 * firmware/README.md. */
#include <Arduino.h>
#include <Wire.h>
#include <esp_random.h>
#include <esp_task_wdt.h>

#include "fw_hal.h"
#include "rig_pins.h"

/* Arduino core 3.x (ESP-IDF 5) attaches PWM by pin and configures the task watchdog by a struct;
 * core 2.x (ESP-IDF 4.4) by channel and by seconds. */
#if ESP_ARDUINO_VERSION_MAJOR >= 3
static void pwm_attach(int j)
{
    ledcAttach(RIG_REGULATOR_PIN[j], RIG_PWM_HZ, RIG_PWM_BITS);
}

static void pwm_write(int j, uint32_t duty)
{
    ledcWrite(RIG_REGULATOR_PIN[j], duty);
}

static void task_watchdog_start(void)
{
    esp_task_wdt_config_t wdt = {};
    wdt.timeout_ms = RIG_TASK_WDT_MS;
    wdt.idle_core_mask = 0;
    wdt.trigger_panic = true;                                  /* a stalled loop resets the chip */
    if (esp_task_wdt_init(&wdt) == ESP_ERR_INVALID_STATE)      /* the core started it already */
        esp_task_wdt_reconfigure(&wdt);
    esp_task_wdt_add(nullptr);
}
#else
static void pwm_attach(int j)
{
    ledcSetup((uint8_t)j, RIG_PWM_HZ, RIG_PWM_BITS);
    ledcAttachPin(RIG_REGULATOR_PIN[j], (uint8_t)j);
}

static void pwm_write(int j, uint32_t duty)
{
    ledcWrite((uint8_t)j, duty);
}

static void task_watchdog_start(void)
{
    esp_task_wdt_init(1, true);                                /* whole seconds only on IDF 4.4 */
    esp_task_wdt_add(nullptr);
}
#endif

static fw_state fw;
static uint8_t tx_buf[16 * FW_MAX_WIRE];
static fw_hal hal;

static uint32_t board_clock_ms(void *)
{
    return (uint32_t)millis();
}

static size_t board_serial_read(void *, uint8_t *buf, size_t cap)
{
    size_t n = 0;
    while (n < cap && Serial.available() > 0) {
        int c = Serial.read();
        if (c < 0)
            break;
        buf[n++] = (uint8_t)c;
    }
    return n;
}

static size_t board_serial_write(void *, const uint8_t *buf, size_t len)
{
    /* never block the loop: a host that stops reading loses TELEM, the valves keep their rules */
    if ((size_t)Serial.availableForWrite() < len)
        return 0;
    return Serial.write(buf, len);
}

static int as5600_read(uint8_t reg, uint8_t *out, uint8_t n)
{
    Wire.beginTransmission(AS5600_ADDR);
    Wire.write(reg);
    if (Wire.endTransmission(false) != 0)
        return 0;
    if (Wire.requestFrom((uint8_t)AS5600_ADDR, n) != n)
        return 0;
    for (uint8_t i = 0; i < n; i++)
        out[i] = (uint8_t)Wire.read();
    return 1;
}

static int board_read_angles(void *, int16_t *angle, uint8_t n)
{
    uint8_t status = 0, raw[2];
    if (n != 1 || !as5600_read(AS5600_REG_STATUS, &status, 1) || !(status & 0x20) || (status & 0x18))
        return 0;                                   /* no magnet, or too weak / strong: invalid */
    if (!as5600_read(AS5600_REG_RAW_ANGLE, raw, 2))
        return 0;
    int32_t counts = (int32_t)(((raw[0] & 0x0F) << 8) | raw[1]) - RIG_ANGLE_ZERO_COUNTS;
    if (counts > 2048)
        counts -= 4096;
    if (counts < -2048)
        counts += 4096;
    angle[0] = (int16_t)(RIG_ANGLE_SIGN * counts * 36000 / 4096);   /* 0.01 deg */
    return 1;
}

static int board_read_pressures(void *, uint16_t *p, uint8_t m)
{
    int ok = 1;
    for (uint8_t j = 0; j < m; j++) {
        uint32_t mv = analogReadMilliVolts(RIG_PRESSURE_PIN[j]);
        if (mv < RIG_PRESSURE_MV_MIN || mv > RIG_PRESSURE_MV_MAX)
            ok = 0;
        double kpa = ((double)mv - RIG_PRESSURE_MV_AT_ZERO) / RIG_PRESSURE_MV_PER_KPA;
        double raw = kpa > 0 ? kpa * 10.0 : 0.0;
        p[j] = (uint16_t)(raw > 65535.0 ? 65535.0 : raw);
    }
    return ok;
}

static void board_set_valves(void *, const uint16_t *setpoint, uint8_t m)
{
    const uint32_t full = (1u << RIG_PWM_BITS) - 1u;
    for (int j = 0; j < m; j++) {
        if (setpoint[j] == 0) {
            pwm_write(j, 0);
            digitalWrite(RIG_EXHAUST_PIN[j], !RIG_EXHAUST_HOLD);    /* exhaust open: vented */
            continue;
        }
        uint32_t duty = (uint32_t)setpoint[j] * full / RIG_REGULATOR_FULL_SCALE_RAW;
        pwm_write(j, duty > full ? full : duty);
        digitalWrite(RIG_EXHAUST_PIN[j], RIG_EXHAUST_HOLD);
    }
}

void setup()
{
    for (int j = 0; j < RIG_N_MUSCLES; j++) {                 /* vented before anything else */
        pinMode(RIG_EXHAUST_PIN[j], OUTPUT);
        digitalWrite(RIG_EXHAUST_PIN[j], !RIG_EXHAUST_HOLD);
        pwm_attach(j);
        pwm_write(j, 0);
    }
    analogReadResolution(12);
    Wire.begin(RIG_I2C_SDA, RIG_I2C_SCL);
    Wire.setClock(RIG_I2C_HZ);
    Serial.begin(RIG_BAUD);

    fw_config cfg = {};
    cfg.n = RIG_N_JOINTS;
    cfg.m = RIG_N_MUSCLES;
    cfg.period_ms = RIG_PERIOD_MS;
    cfg.watchdog_ms = RIG_WATCHDOG_MS;
    cfg.fw_version = FW_FW_VERSION;
    cfg.proto_version = FW_PROTO_VERSION;
    for (int j = 0; j < RIG_N_MUSCLES; j++)
        cfg.p_ceiling[j] = RIG_P_CEILING_RAW;
    fw_init(&fw, &cfg, esp_random());

    hal.ctx = nullptr;
    hal.clock_ms = board_clock_ms;
    hal.serial_read = board_serial_read;
    hal.serial_write = board_serial_write;
    hal.read_angles = board_read_angles;
    hal.read_pressures = board_read_pressures;
    hal.set_valves = board_set_valves;
    task_watchdog_start();
}

void loop()
{
    fw_service(&fw, &hal, tx_buf, sizeof tx_buf);
    esp_task_wdt_reset();
}
