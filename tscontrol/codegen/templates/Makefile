@BANNER@

CC = cc
CFLAGS = @CFLAGS@
LDLIBS = -lm
AR = ar

LIB_SRC = @CASADI_NAME@.c @WRAPPER_NAME@.c
LIB_OBJ = $(LIB_SRC:.c=.o)

all: example libtscontrol.a

@CASADI_NAME@.o: @CASADI_NAME@.c @CASADI_NAME@.h
@WRAPPER_NAME@.o: @WRAPPER_NAME@.c @WRAPPER_NAME@.h @CASADI_NAME@.h
main.o: main.c @WRAPPER_NAME@.h

libtscontrol.a: $(LIB_OBJ)
	$(AR) rcs $@ $(LIB_OBJ)

# Shared library (for loading from Python with ctypes or casadi.external).
libtscontrol.so: $(LIB_SRC) @CASADI_NAME@.h @WRAPPER_NAME@.h
	$(CC) $(CFLAGS) -fPIC -shared -o $@ $(LIB_SRC) $(LDLIBS)

example: main.o libtscontrol.a
	$(CC) $(CFLAGS) -o $@ main.o libtscontrol.a $(LDLIBS)

run: example
	./example

# Bare-metal build of the library for a Cortex-M4F (meant for the float variant: the FPU is
# single precision), same strict flags; fails if the library needs a heap, stdio, file or
# process symbol from outside (nm: undefined in the objects and defined in none of them).
ARM_CC = arm-none-eabi-gcc
ARM_AR = arm-none-eabi-ar
ARM_NM = arm-none-eabi-nm
ARM_FLAGS = -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -mthumb
ARM_OBJ = $(LIB_SRC:.c=.arm.o)
FORBIDDEN = @FORBIDDEN@

%.arm.o: %.c @CASADI_NAME@.h @WRAPPER_NAME@.h
	$(ARM_CC) $(CFLAGS) $(ARM_FLAGS) -c -o $@ $<

libtscontrol-arm.a: $(ARM_OBJ)
	$(ARM_AR) rcs $@ $(ARM_OBJ)

arm: libtscontrol-arm.a
	@$(ARM_NM) $(ARM_OBJ) | awk '$$1 == "U" {u[$$2] = 1} NF == 3 {d[$$3] = 1} \
	  END {for (s in u) if (!(s in d)) print s}' | sort > arm-undefined.txt
	@bad=""; for s in $(FORBIDDEN); do grep -qx "$$s" arm-undefined.txt && bad="$$bad $$s"; done; \
	if [ -n "$$bad" ]; then echo "arm: forbidden symbols referenced:$$bad"; exit 1; fi
	@echo "arm: libtscontrol-arm.a ($(ARM_FLAGS)); no heap, stdio or file symbols; undefined:" \
	  `tr '\n' ' ' < arm-undefined.txt`

clean:
	rm -f *.o libtscontrol.a libtscontrol.so example libtscontrol-arm.a arm-undefined.txt

.PHONY: all run arm clean
