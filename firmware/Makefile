# The reference firmware: `make -C firmware` builds the host build (the core behind a pty), the core
# as a shared library for the conformance tests, and runs the core's self-test and decoder fuzz under
# AddressSanitizer and UndefinedBehaviorSanitizer; `make -C firmware esp32-syntax` compiles the ESP32
# sketch against stub headers (gcc -fsyntax-only). Outputs go to firmware/build/ (git-ignored).
CC ?= gcc
WARN = -std=c99 -pedantic -Wall -Wextra -Werror
CFLAGS ?= -O2
SAN = -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
B = build
CORE = core/fw_codec.c core/fw_core.c core/fw_hal.c
HDRS = core/fw_codec.h core/fw_core.h core/fw_hal.h
FUZZ_ITERS ?= 20000

.PHONY: all check esp32-syntax esp32-sketch clean
all: $(B)/fw_host $(B)/libfwcore.so check esp32-syntax

$(B):
	mkdir -p $(B)

$(B)/fw_host: host/fw_host.c $(CORE) $(HDRS) | $(B)
	$(CC) $(WARN) $(CFLAGS) -o $@ host/fw_host.c $(CORE) -lm

$(B)/fw_host_san: host/fw_host.c $(CORE) $(HDRS) | $(B)
	$(CC) $(WARN) $(SAN) -o $@ host/fw_host.c $(CORE) -lm

$(B)/libfwcore.so: host/fw_probe.c $(CORE) $(HDRS) | $(B)
	$(CC) $(WARN) $(CFLAGS) -fPIC -shared -o $@ host/fw_probe.c $(CORE)

$(B)/fw_selftest_san: host/fw_selftest.c $(CORE) $(HDRS) | $(B)
	$(CC) $(WARN) $(SAN) -o $@ host/fw_selftest.c $(CORE)

check: $(B)/fw_selftest_san $(B)/fw_host_san
	./$(B)/fw_selftest_san $(FUZZ_ITERS)

# both Arduino-ESP32 cores the sketch supports (3.x: IDF 5; 2.x: IDF 4.4), and the core as the sketch sees it
esp32-syntax:
	$(CC) -std=gnu++17 -x c++ -fsyntax-only -Wall -Wextra -Werror -DSTUB_ARDUINO_MAJOR=3 -Iesp32/stubs -Icore esp32/tracker_rig/tracker_rig.ino
	$(CC) -std=gnu++17 -x c++ -fsyntax-only -Wall -Wextra -Werror -DSTUB_ARDUINO_MAJOR=2 -Iesp32/stubs -Icore esp32/tracker_rig/tracker_rig.ino
	$(CC) -std=gnu++17 -x c++ -fsyntax-only -Wall -Wextra -Werror -Icore core/fw_hal.h
	$(CC) $(WARN) -fsyntax-only -Icore $(CORE)

# a self-contained Arduino IDE sketch folder: the sketch, its pins and the core side by side
esp32-sketch: | $(B)
	rm -rf $(B)/tracker_rig && mkdir -p $(B)/tracker_rig
	cp esp32/tracker_rig/tracker_rig.ino esp32/tracker_rig/rig_pins.h core/*.c core/*.h $(B)/tracker_rig/

clean:
	rm -rf $(B)
