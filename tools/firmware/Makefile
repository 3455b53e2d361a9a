# tools/firmware/Makefile
#   make host     native decoder/encoder tool (gcc) used by tests/test_haptics.py
#   make stm32    firmware image for the STM32F103C8 (needs arm-none-eabi-gcc); flash haptics.bin at 0x08000000
#                 e.g. st-flash write haptics.bin 0x08000000
CC      ?= gcc
ARM_CC  ?= arm-none-eabi-gcc
ARM_OBJCOPY ?= arm-none-eabi-objcopy
CFLAGS  ?= -std=c99 -Wall -Wextra -O2
ARM_FLAGS = -mcpu=cortex-m3 -mthumb -std=c99 -Wall -Wextra -Os -ffreestanding -nostdlib \
            -ffunction-sections -fdata-sections -Wl,--gc-sections -T stm32f103c8.ld

host: host_decode
host_decode: host_decode.c haptics_parser.c haptics_protocol.h
	$(CC) $(CFLAGS) -o $@ host_decode.c haptics_parser.c

stm32: haptics.bin
haptics.elf: stm32f103_haptics.c haptics_parser.c startup_stm32f103.c haptics_protocol.h stm32f103c8.ld
	$(ARM_CC) $(ARM_FLAGS) -o $@ stm32f103_haptics.c haptics_parser.c startup_stm32f103.c
haptics.bin: haptics.elf
	$(ARM_OBJCOPY) -O binary $< $@

clean:
	rm -f host_decode haptics.elf haptics.bin
.PHONY: host stm32 clean
