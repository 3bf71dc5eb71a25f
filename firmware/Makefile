# The controller firmware's core, for the host and for later targets.
#
#   make                 build/host/libfwcore.so (for ctypes) and build/host/libfwcore.a
#   make static          the object set and libfwcore.a only (a cross compiler has no .so):
#                        make static CC=arm-none-eabi-gcc BUILD=build/mps2-an500 TARGET_CFLAGS="-mcpu=cortex-m7"
#   make check           the generated header is not stale (python -m firmware.gen_params --check)
#   make clean
#
# firmware/build.py reads CFLAGS and SOURCES from the lines below (tests/test_firmware_c.py
# builds with it): keep each a single `NAME := ...` line.

AR ?= ar
PYTHON ?= python3
BUILD ?= build/host
TARGET_CFLAGS ?=

# -ffp-contract=off everywhere: a fused multiply-add would round once where firmware_model
# rounds twice, and the commands would no longer be bit-identical.
CFLAGS := -std=c99 -O2 -ffp-contract=off -Wall -Wextra -Werror -Wpedantic -Wshadow -Wstrict-prototypes -Wmissing-prototypes -Wcast-qual
SOURCES := core/fw_model.c core/fw_sign.c core/fw_rbf.c core/fw_anneftcs.c core/fw_ismc.c core/fw_run.c core/fw_layout.c core/fw_scenarios.c
HEADERS := core/fw_core.h generated/params.h

OBJS := $(SOURCES:core/%.c=$(BUILD)/obj/%.o)
PIC_OBJS := $(SOURCES:core/%.c=$(BUILD)/pic/%.o)

# make's built-in CC is cc; the host build is gcc's unless CC is given on the command line.
ifeq ($(origin CC),default)
CC := gcc
endif

.PHONY: all static shared check clean

all: shared static

shared: $(BUILD)/libfwcore.so
static: $(BUILD)/libfwcore.a

$(BUILD)/obj/%.o: core/%.c $(HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(TARGET_CFLAGS) -c $< -o $@

$(BUILD)/pic/%.o: core/%.c $(HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(TARGET_CFLAGS) -fPIC -c $< -o $@

$(BUILD)/libfwcore.a: $(OBJS)
	$(AR) rcs $@ $^

$(BUILD)/libfwcore.so: $(PIC_OBJS)
	$(CC) -shared -o $@ $^ -lm

check:
	cd .. && $(PYTHON) -m firmware.gen_params --check

clean:
	rm -rf build
