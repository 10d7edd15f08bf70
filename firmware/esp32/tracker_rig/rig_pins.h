/* Every pin and sensor constant of the ESP32 rig, in one place (firmware/README.md: the wiring table).
 * Defaults: an ESP32 DevKit (ESP32-WROOM-32), one MCP joint with an AS5600 magnetic encoder on I2C,
 * two muscles (flexor first), each with a proportional pressure regulator commanded by filtered PWM,
 * a normally-open exhaust valve, and a ratiometric pressure sensor read by ADC1. */
#ifndef RIG_PINS_H
#define RIG_PINS_H

/* ---- the rig, as announced in HELLO */
#define RIG_N_JOINTS 1
#define RIG_N_MUSCLES 2
#define RIG_PERIOD_MS 100                 /* TELEM period */
#define RIG_WATCHDOG_MS 300               /* the protocol's watchdog (docs/protocol.md 4.3) */
#define RIG_P_CEILING_RAW 4000            /* 400.0 kPa: the highest limit the hardware accepts */

/* ---- serial (USB CDC / UART0) */
#define RIG_BAUD 115200

/* ---- angle: AS5600 12-bit magnetic encoder */
#define RIG_I2C_SDA 21
#define RIG_I2C_SCL 22
#define RIG_I2C_HZ 400000
#define AS5600_ADDR 0x36
#define AS5600_REG_STATUS 0x0B            /* bit 0x20: magnet detected; 0x10 too weak; 0x08 too strong */
#define AS5600_REG_RAW_ANGLE 0x0C         /* 12 bits, high byte first */
#define RIG_ANGLE_ZERO_COUNTS 0           /* encoder counts at 0 deg (the finger straight) */
#define RIG_ANGLE_SIGN 1                  /* +1 or -1: flexion positive */

/* ---- pressures: ratiometric sensors (e.g. 0..700 kPa, 0.2..4.7 V at 5 V) through a 2:3 divider */
static const int RIG_PRESSURE_PIN[RIG_N_MUSCLES] = {34, 35};   /* ADC1 only: ADC2 is taken by the radio */
#define RIG_PRESSURE_MV_AT_ZERO 133.0     /* sensor output at 0 kPa gauge, after the divider */
#define RIG_PRESSURE_MV_PER_KPA 4.2857    /* slope after the divider */
#define RIG_PRESSURE_MV_MIN 60            /* below: wire broken or sensor unpowered -> invalid */
#define RIG_PRESSURE_MV_MAX 3100          /* above: shorted to 3.3 V or saturated -> invalid */

/* ---- valves: a proportional regulator per muscle (PWM -> RC filter -> 0..10 V command) and a
 * normally-open exhaust valve (powered = closed); an unpowered or resetting board therefore vents */
static const int RIG_REGULATOR_PIN[RIG_N_MUSCLES] = {25, 26};
static const int RIG_EXHAUST_PIN[RIG_N_MUSCLES] = {32, 33};
#define RIG_PWM_HZ 20000
#define RIG_PWM_BITS 12
#define RIG_REGULATOR_FULL_SCALE_RAW 5000 /* 500.0 kPa at 100 % duty */
#define RIG_EXHAUST_HOLD 1                /* level that closes the exhaust (holds pressure) */

/* ---- the chip's task watchdog: a second guard if the loop ever stalls (reset -> vented) */
#define RIG_TASK_WDT_MS 200

#endif
