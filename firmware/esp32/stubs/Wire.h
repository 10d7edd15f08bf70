/* Syntax-check stub of the Arduino-ESP32 Wire library: declarations only (see Arduino.h). */
#ifndef STUB_WIRE_H
#define STUB_WIRE_H
#include <stddef.h>
#include <stdint.h>

class TwoWire {
public:
    bool begin(int sda, int scl, uint32_t frequency = 0);
    bool setClock(uint32_t frequency);
    void beginTransmission(uint8_t address);
    uint8_t endTransmission(bool sendStop);
    uint8_t endTransmission(void);
    size_t requestFrom(uint8_t address, size_t len);
    size_t write(uint8_t data);
    int available(void);
    int read(void);
};
extern TwoWire Wire;
#endif
