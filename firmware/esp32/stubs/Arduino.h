/* Syntax-check stub: only the declarations the sketch uses, with the Arduino-ESP32 core's names and
 * signatures, so `make -C firmware esp32-syntax` (gcc -fsyntax-only) catches a sketch that rots.
 * Not an implementation; never linked. STUB_ARDUINO_MAJOR picks the core's major version (2 or 3). */
#ifndef STUB_ARDUINO_H
#define STUB_ARDUINO_H
#include <stddef.h>
#include <stdint.h>

#ifndef STUB_ARDUINO_MAJOR
#define STUB_ARDUINO_MAJOR 3
#endif
#define ESP_ARDUINO_VERSION_MAJOR STUB_ARDUINO_MAJOR

#define HIGH 0x1
#define LOW 0x0
#define OUTPUT 0x03

unsigned long millis(void);
void delay(uint32_t ms);
void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t val);
void analogReadResolution(uint8_t bits);
uint32_t analogReadMilliVolts(uint8_t pin);
#if STUB_ARDUINO_MAJOR >= 3
bool ledcAttach(uint8_t pin, uint32_t freq, uint8_t resolution);
bool ledcWrite(uint8_t pin, uint32_t duty);
#else
uint32_t ledcSetup(uint8_t channel, uint32_t freq, uint8_t resolution_bits);
void ledcAttachPin(uint8_t pin, uint8_t channel);
void ledcWrite(uint8_t channel, uint32_t duty);
#endif

class HardwareSerial {
public:
    void begin(unsigned long baud);
    int available(void);
    int availableForWrite(void);
    int read(void);
    size_t write(const uint8_t *buffer, size_t size);
};
extern HardwareSerial Serial;
#endif
