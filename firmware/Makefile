# The firmware kit: host builds, the test vectors, and Cortex-M4F sizes.
#
#   make              host library, check programs and the example (build/)
#   make check        replay test_vectors/ through the float and double builds
#   make arm          Cortex-M4F objects and the linked example, with their sizes
#   make clean
#
# tests/firmware and benchmarks/bench_firmware.py do all of this from Python;
# this file is for working on the C alone.

CC       ?= cc
CFLAGS   ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2
ARM_CC   ?= arm-none-eabi-gcc
ARM_SIZE ?= arm-none-eabi-size
ARM_FLAGS = -std=c99 -Wall -Wextra -Werror -pedantic -Wdouble-promotion \
            -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os \
            -ffunction-sections -fdata-sections
ARM_LINK  = --specs=nosys.specs -Wl,--gc-sections

KIT  = ebike_link.c ebike_estimator.c ebike_improved.c ebike_wire.c
HDRS = ebike_real.h ebike_math.h ebike_link.h ebike_estimator.h ebike_improved.h ebike_wire.h
B    = build

.PHONY: all check arm clean

all: $(B)/libebike.a $(B)/check $(B)/check-double $(B)/example

$(B):
	mkdir -p $(B)

$(B)/%.o: %.c $(HDRS) | $(B)
	$(CC) $(CFLAGS) -c $< -o $@

$(B)/libebike.a: $(B)/ebike_link.o $(B)/ebike_estimator.o $(B)/ebike_improved.o $(B)/ebike_wire.o
	$(AR) rcs $@ $^

$(B)/check: test_vectors/check.c $(KIT) $(HDRS) | $(B)
	$(CC) $(CFLAGS) -I. test_vectors/check.c ebike_estimator.c ebike_improved.c ebike_wire.c -lm -o $@

$(B)/check-double: test_vectors/check.c $(KIT) $(HDRS) | $(B)
	$(CC) $(CFLAGS) -DEBIKE_USE_DOUBLE -I. test_vectors/check.c ebike_estimator.c \
	    ebike_improved.c ebike_wire.c -lm -o $@

$(B)/example: example/main.c example/board_stub.c example/board.h $(KIT) $(HDRS) | $(B)
	$(CC) $(CFLAGS) -I. example/main.c example/board_stub.c $(KIT) -lm -o $@

check: $(B)/check $(B)/check-double
	cd test_vectors && ../$(B)/check input.csv expected.csv
	cd test_vectors && ../$(B)/check-double input.csv expected.csv

arm: | $(B)
	for f in $(KIT); do \
	    $(ARM_CC) $(ARM_FLAGS) -c $$f -o $(B)/arm-$${f%.c}.o || exit 1; done
	$(ARM_CC) $(ARM_FLAGS) -DBOARD_STUB_NO_STDIO -I. example/main.c example/board_stub.c \
	    $(KIT) $(ARM_LINK) -lm -o $(B)/example-m4f.elf
	$(ARM_CC) $(ARM_FLAGS) -DBOARD_STUB_NO_STDIO -DEXAMPLE_BOTH -I. example/main.c \
	    example/board_stub.c $(KIT) $(ARM_LINK) -lm -o $(B)/example-both-m4f.elf
	$(ARM_SIZE) $(B)/arm-*.o $(B)/example-m4f.elf $(B)/example-both-m4f.elf

clean:
	rm -rf $(B)
