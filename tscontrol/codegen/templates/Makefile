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

clean:
	rm -f *.o libtscontrol.a libtscontrol.so example

.PHONY: all run clean
