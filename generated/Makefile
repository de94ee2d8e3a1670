# Plain Makefile: the static library, the example, and a float build.
#   make                 build/libtrace.a (double) and build/example
#   make PRECISION=float build/libtrace.a with -DTRACE_FLOAT (float everywhere)
#   make WEIGHTS=half    MLP weights stored as IEEE half patterns, 2 bytes each
#                        (-DTRACE_HALF_WEIGHTS; a set rounded by `python -m trace_ocp half` only;
#                        the same decisions)
#   make CC=arm-none-eabi-gcc CFLAGS="-Os -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard" \
#        PRECISION=float WEIGHTS=half lib    cross-compile for a Cortex-M4 (docs/onboard.md)
CC ?= cc
AR ?= ar
PRECISION ?= double
WEIGHTS ?= real
BUILD ?= build
CFLAGS ?= -O3
WARN = -std=c99 -Wall -Wextra -Werror -pedantic
ifeq ($(PRECISION),float)
DEFS = -DTRACE_FLOAT
WARN += -Wdouble-promotion
else
DEFS =
endif
ifeq ($(WEIGHTS),half)
DEFS += -DTRACE_HALF_WEIGHTS
endif
ALL_CFLAGS = $(WARN) -ffp-contract=off $(DEFS) -Iinclude -Isrc $(CFLAGS)
SRCS = src/trace_decide.c src/trace_detect.c src/trace_minsnap.c src/trace_models.c \
       src/trace_data.c src/trace_compat.c src/trace_loop.c
OBJS = $(SRCS:src/%.c=$(BUILD)/%.o)

all: lib example
lib: $(BUILD)/libtrace.a
example: $(BUILD)/example

$(BUILD)/%.o: src/%.c include/trace.h src/trace_internal.h
	@mkdir -p $(BUILD)
	$(CC) $(ALL_CFLAGS) -c $< -o $@

$(BUILD)/libtrace.a: $(OBJS)
	$(AR) rcs $@ $^

$(BUILD)/example: examples/main.c $(BUILD)/libtrace.a
	$(CC) $(ALL_CFLAGS) $< $(BUILD)/libtrace.a -lm $(LDFLAGS) -o $@

clean:
	rm -rf $(BUILD)

.PHONY: all lib example clean
