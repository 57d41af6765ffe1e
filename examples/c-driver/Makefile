# Builds the C example driver against the library cargo built:
#
#     cargo build --release -p flexlink-driver-c
#     make -C examples/c-driver
#     examples/c-driver/fake_arm --prefix bench --lockstep
#
# LIBDIR: where cargo put libflexlink_driver_c.a (target/release);
# OUT: where the binary goes. The static library needs the C runtime
# libraries Rust's std uses (`cargo rustc -p flexlink-driver-c --release
# --lib --crate-type staticlib -- --print native-static-libs` lists them).
# For the shared library instead: LDLIBS = -L$(LIBDIR) -lflexlink_driver_c
# and LD_LIBRARY_PATH=$(LIBDIR) at run time.
ROOT   ?= ../..
LIBDIR ?= $(ROOT)/target/release
OUT    ?= .
CC     ?= cc
CFLAGS ?= -O2 -std=c11 -Wall -Wextra -Werror
HEADER  = $(ROOT)/crates/driver-c/include/flexlink_driver.h
LIB     = $(LIBDIR)/libflexlink_driver_c.a
LDLIBS ?= $(LIB) -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc

$(OUT)/fake_arm: fake_arm.c $(HEADER) $(LIB)
	$(CC) $(CFLAGS) -I$(ROOT)/crates/driver-c/include -o $@ fake_arm.c $(LDLIBS)

clean:
	rm -f $(OUT)/fake_arm

.PHONY: clean
