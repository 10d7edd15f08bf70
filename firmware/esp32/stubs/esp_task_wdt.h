/* Syntax-check stub (ESP-IDF esp_task_wdt.h; the IDF 5 struct form for core 3.x, the IDF 4.4 form
 * for core 2.x): declarations only. */
#ifndef STUB_ESP_TASK_WDT_H
#define STUB_ESP_TASK_WDT_H
#include <stdbool.h>
#include <stdint.h>
#include "Arduino.h"
#ifdef __cplusplus
extern "C" {
#endif
typedef int esp_err_t;
#define ESP_OK 0
#define ESP_ERR_INVALID_STATE 0x103
typedef void *TaskHandle_t;
#if STUB_ARDUINO_MAJOR >= 3
typedef struct {
    uint32_t timeout_ms;
    uint32_t idle_core_mask;
    bool trigger_panic;
} esp_task_wdt_config_t;
esp_err_t esp_task_wdt_init(const esp_task_wdt_config_t *config);
esp_err_t esp_task_wdt_reconfigure(const esp_task_wdt_config_t *config);
#else
esp_err_t esp_task_wdt_init(uint32_t timeout_s, bool panic);
#endif
esp_err_t esp_task_wdt_add(TaskHandle_t task_handle);
esp_err_t esp_task_wdt_reset(void);
#ifdef __cplusplus
}
#endif
#endif
