# Build the example controller as a shared library the ECU loads:
#   make -C examples/firmware        ->  examples/firmware/build/libgroundhook_skyhook.so
#   hil run --law firmware:examples/firmware/build/libgroundhook_skyhook.so --gain mode=0
# -ffp-contract=off: no fused multiply-add, so the C commands equal the Python laws' bit for bit.

CC ?= cc
CFLAGS ?= -O2 -std=c99 -Wall -Wextra
FIRMWARE_CFLAGS = -shared -fPIC -ffp-contract=off
BUILD = build

all: $(BUILD)/libgroundhook_skyhook.so

$(BUILD)/lib%.so: %.c hil_controller.h
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $(FIRMWARE_CFLAGS) -o $@ $< -lm

clean:
	rm -rf $(BUILD)

.PHONY: all clean
