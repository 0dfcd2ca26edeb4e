# Simulation bench for the pipebot Mega 2560 firmware (simavr; Debian: simavr libsimavr-dev).
#   make            build pipebot-simbench
#   ./build/pipebot-simbench ../mega2560/build/pipebot-mega2560.elf
OUT ?= build
CFLAGS ?= -O2 -g -Wall -Wextra -Werror
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null)
SIMAVR_LIBS := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)

all: $(OUT)/pipebot-simbench

$(OUT)/pipebot-simbench: bench.c Makefile
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS) -I/usr/include $(SIMAVR_CFLAGS) bench.c -o $@ $(SIMAVR_LIBS) -lm

clean:
	rm -rf $(OUT)

.PHONY: all clean
