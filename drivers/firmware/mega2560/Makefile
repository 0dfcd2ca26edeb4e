# pipebot MCU firmware for the Arduino Mega 2560 (ATmega2560, 16 MHz).
#   make                      build pipebot-mega2560.elf / .hex, print and check the size
#   make flash PORT=/dev/ttyACM0   upload through the Arduino bootloader (avrdude, wiring)
#   make BAUD=500000          another exact line rate (the host's link.baud must match)
#   make EXTRA_CFLAGS=-DUSE_WATCHDOG=0   without the hardware watchdog (old bootloaders that
#                             loop after a watchdog reset)
MCU = atmega2560
F_CPU = 16000000UL
BAUD ?= 1000000UL
PORT ?= /dev/ttyACM0
OUT ?= build
TARGET = $(OUT)/pipebot-mega2560

CC = avr-gcc
OBJCOPY = avr-objcopy
SIZE = avr-size
AVRDUDE = avrdude

# Budgets: 256 KiB flash minus the 8 KiB bootloader section; 8 KiB SRAM of which at least
# 2 KiB stay free for the stack (the deepest call chain plus nested interrupts).
FLASH_LIMIT = 253952
RAM_SIZE = 8192
RAM_MIN_FREE = 2048

CFLAGS = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DBAUD=$(BAUD) -Os -std=gnu11 -Wall -Wextra -Werror \
	-ffunction-sections -fdata-sections -fshort-enums $(EXTRA_CFLAGS)
LDFLAGS = -mmcu=$(MCU) -Wl,--gc-sections

SRC = main.c uart.c twi.c wire.c
OBJ = $(SRC:%.c=$(OUT)/%.o)

all: $(TARGET).hex size

$(OUT)/%.o: %.c pins.h protocol.h wire.h clock.h uart.h twi.h Makefile
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS) -c $< -o $@

$(TARGET).elf: $(OBJ)
	$(CC) $(LDFLAGS) $(OBJ) -o $@

$(TARGET).hex: $(TARGET).elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

# Prints flash and static RAM use and fails the build over budget.
size: $(TARGET).elf
	@$(SIZE) -A $< | awk -v fl=$(FLASH_LIMIT) -v ram=$(RAM_SIZE) -v minfree=$(RAM_MIN_FREE) ' \
		$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} $$1==".noinit"{n=$$2} \
		END { flash=t+d; sram=d+b+n; free=ram-sram; \
		  printf "firmware: flash %d of %d bytes (%.1f%%), static RAM %d of %d bytes, %d free for the stack\n", \
		    flash, fl, 100*flash/fl, sram, ram, free; \
		  if (flash > fl) { print "error: flash over budget"; exit 1 } \
		  if (free < minfree) { printf "error: less than %d bytes of RAM left for the stack\n", minfree; exit 1 } }'

flash: $(TARGET).hex
	$(AVRDUDE) -p $(MCU) -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

clean:
	rm -rf $(OUT)

.PHONY: all size flash clean
