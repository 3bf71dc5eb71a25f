# The controller firmware: its core, the node around it, and the host port (SIL).
#
#   make                 build/host/libfwcore.so (for ctypes) and build/host/libfwcore.a
#   make static          the object set and libfwcore.a only (a cross compiler has no .so):
#                        make static CC=arm-none-eabi-gcc BUILD=build/mps2-an500 TARGET_CFLAGS="-mcpu=cortex-m7"
#   make sil             build/host/hil-fw-sil: the whole node as a host program, an SLCAN device on TCP
#   make pil             build/mps2-an500/hil-fw-pil.elf: the node on QEMU's mps2-an500 (Cortex-M7)
#   make node-static     libfwnode.a: core + node (frames, E2E, receiver, node, SLCAN), no port: for a target
#   make check           the generated files are not stale (firmware.gen_params, firmware.gen_frames --check)
#   make clean
#
# firmware/build.py reads CFLAGS, SOURCES, NODE_SOURCES, HOST_SOURCES and the PIL_ lines from the lines below
# (tests/test_firmware_c.py, tests/test_firmware_sil.py and hil run --firmware sil build with
# it): keep each a single `NAME := ...` line.

AR ?= ar
PYTHON ?= python3
BUILD ?= build/host
TARGET_CFLAGS ?=

# -ffp-contract=off everywhere: a fused multiply-add would round once where firmware_model
# rounds twice, and the commands would no longer be bit-identical.
CFLAGS := -std=c99 -O2 -ffp-contract=off -Wall -Wextra -Werror -Wpedantic -Wshadow -Wstrict-prototypes -Wmissing-prototypes -Wcast-qual
SOURCES := core/fw_model.c core/fw_sign.c core/fw_rbf.c core/fw_anneftcs.c core/fw_ismc.c core/fw_run.c core/fw_layout.c core/fw_scenarios.c
HEADERS := core/fw_core.h generated/params.h
# The node: portable C (no OS call, no heap), over the frame layer cantools generated from the DBC.
NODE_SOURCES := node/fw_e2e.c node/fw_frames.c node/fw_rx.c node/fw_node.c node/fw_node_params.c node/fw_slcan.c node/fw_device.c node/fw_report.c generated/hil.c
NODE_HEADERS := node/fw_e2e.h node/fw_frames.h node/fw_rx.h node/fw_node.h node/fw_slcan.h node/fw_device.h node/fw_report.h generated/hil.h generated/hil_signals.h generated/node_params.h
# The host port: a TCP socket, the monotonic clock, signals.
HOST_SOURCES := port/host/main.c
# The mps2-an500 port (PIL): the same node on QEMU's Cortex-M7 (double-precision FPU), built
# with the arm-none-eabi toolchain: startup code, vector table, linker script, UART0 under
# interrupt, WFI when idle, exit through semihosting.
PIL_CC := arm-none-eabi-gcc
PIL_CFLAGS := -mcpu=cortex-m7 -mfpu=fpv5-d16 -mfloat-abi=hard -mthumb
PIL_LDFLAGS := -T port/mps2-an500/mps2-an500.ld --specs=nosys.specs -nostartfiles
PIL_SOURCES := port/mps2-an500/startup.c port/mps2-an500/main.c
PIL_HEADERS := port/mps2-an500/board.h port/mps2-an500/mps2-an500.ld

OBJS := $(SOURCES:core/%.c=$(BUILD)/obj/%.o)
PIC_OBJS := $(SOURCES:core/%.c=$(BUILD)/pic/%.o)

# make's built-in CC is cc; the host build is gcc's unless CC is given on the command line.
ifeq ($(origin CC),default)
CC := gcc
endif

NODE_OBJS := $(NODE_SOURCES:%.c=$(BUILD)/nodeobj/%.o)
SIL := $(BUILD)/hil-fw-sil
PIL := build/mps2-an500/hil-fw-pil.elf

.PHONY: all static shared sil pil node-static check clean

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

sil: $(SIL)

# One compiler run, as firmware/build.py's build_sil makes it.
$(SIL): $(SOURCES) $(NODE_SOURCES) $(HOST_SOURCES) $(HEADERS) $(NODE_HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(TARGET_CFLAGS) -o $@ $(SOURCES) $(NODE_SOURCES) $(HOST_SOURCES) -lm

pil: $(PIL)

# One compiler run, as firmware/build.py's build_pil makes it; then its flash and RAM.
$(PIL): $(SOURCES) $(NODE_SOURCES) $(PIL_SOURCES) $(HEADERS) $(NODE_HEADERS) $(PIL_HEADERS)
	@mkdir -p $(dir $@)
	$(PIL_CC) $(CFLAGS) $(PIL_CFLAGS) $(PIL_LDFLAGS) -o $@ $(SOURCES) $(NODE_SOURCES) $(PIL_SOURCES) -lm
	arm-none-eabi-size $@

node-static: $(BUILD)/libfwnode.a

$(BUILD)/nodeobj/%.o: %.c $(HEADERS) $(NODE_HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(TARGET_CFLAGS) -c $< -o $@

$(BUILD)/libfwnode.a: $(OBJS) $(NODE_OBJS)
	$(AR) rcs $@ $^

check:
	cd .. && $(PYTHON) -m firmware.gen_params --check && $(PYTHON) -m firmware.gen_frames --check

clean:
	rm -rf build
