# Stratum -- see README.md.  `make` builds, `make test` tests, `make run` serves.
CC      ?= cc
OPT     ?= -O3 -march=x86-64-v2
CFLAGS  ?= $(OPT) -g -std=c11 -D_GNU_SOURCE -Wall -Wextra -Wno-unused-parameter -pthread
PKGS    := gsl jansson
CPPFLAGS += -Iinclude -Icore
LDLIBS_CORE = $(shell pkg-config --libs $(PKGS) 2>/dev/null || echo -lgsl -lgslcblas -ljansson) -lm -pthread
LDLIBS_SRV  = $(shell pkg-config --libs libmicrohttpd 2>/dev/null || echo -lmicrohttpd)
B := build

CORE_SRC   := $(sort $(wildcard core/*.c))
CORE_OBJ   := $(CORE_SRC:%.c=$(B)/%.o)
CLI_SRC    := $(filter-out core/cli/mpi_main.c,$(sort $(wildcard core/cli/*.c)))
CLI_OBJ    := $(CLI_SRC:%.c=$(B)/%.o)
SRV_SRC    := $(sort $(wildcard server/*.c))
SRV_OBJ    := $(SRV_SRC:%.c=$(B)/%.o)
UNIT_SRC   := $(sort $(wildcard tests/unit/*.c))
UNIT_BIN   := $(UNIT_SRC:tests/unit/%.c=$(B)/tests/%)

.PHONY: all deps help test test-unit test-api test-web run bench check clean fuzz
all: deps $(B)/stratum $(if $(SRV_SRC),$(B)/stratumd) $(B)/bench/cache_probe

deps:
	@scripts/deps.sh build

$(B)/%.o: %.c $(wildcard include/stratum/*.h core/*.h core/cli/*.h server/*.h)
	@mkdir -p $(dir $@)
	$(CC) $(CPPFLAGS) $(CFLAGS) -c -o $@ $<

$(B)/libstratum.a: $(CORE_OBJ)
	@rm -f $@; ar rcs $@ $^

$(B)/stratum: $(CLI_OBJ) $(B)/libstratum.a
	$(CC) $(CFLAGS) -o $@ $^ $(LDLIBS_CORE)

$(B)/stratumd: $(SRV_OBJ) $(B)/libstratum.a
	$(CC) $(CFLAGS) -o $@ $^ $(LDLIBS_SRV) $(LDLIBS_CORE)

$(B)/bench/cache_probe: bench/cache_probe.c $(wildcard include/stratum/*.h core/*.h) $(B)/libstratum.a
	@mkdir -p $(dir $@)
	$(CC) $(CPPFLAGS) $(CFLAGS) -o $@ $< $(B)/libstratum.a $(LDLIBS_CORE)

$(B)/tests/%: tests/unit/%.c $(wildcard tests/unit/*.h) $(B)/libstratum.a
	@mkdir -p $(dir $@)
	$(CC) $(CPPFLAGS) $(CFLAGS) -Itests/unit -o $@ $< $(B)/libstratum.a $(LDLIBS_CORE)

test: 
	@scripts/deps.sh test
	@$(MAKE) --no-print-directory all $(UNIT_BIN)
	@scripts/test.sh

run:
	@scripts/deps.sh run
	@$(MAKE) --no-print-directory all
	@scripts/run.sh

fuzz:
	@scripts/deps.sh test
	@scripts/fuzz.sh run $(or $(FUZZ_SECONDS),60)

bench:
	@scripts/deps.sh bench
	@$(MAKE) --no-print-directory all
	@scripts/bench.sh

# Exported symbols of the core must carry the st_ prefix.
check: $(B)/libstratum.a
	@bad=$$(nm -g --defined-only $(B)/libstratum.a | awk 'NF==3 && $$2 ~ /[TDRB]/ {print $$3}' | grep -v '^st_' || true); \
	if [ -n "$$bad" ]; then echo "check: exported symbols without st_ prefix:"; echo "$$bad"; exit 1; fi; echo "check: symbols ok"

clean:
	rm -rf $(B)

help:
	@echo "make          build build/stratum, build/stratumd, build/bench/cache_probe"
	@echo "              and build/stratum-mpi (where mpicc exists); installs the build packages"
	@echo "make run      build, then start the daemon on 127.0.0.1:8750 with a demo job (scripts/run.sh)"
	@echo "make test     build, then run every suite: unit, API, CLI, MPI, dashboard, fuzz corpora (scripts/test.sh)"
	@echo "make fuzz     a libFuzzer campaign of FUZZ_SECONDS (60) per target, ASan + UBSan (scripts/fuzz.sh)"
	@echo "make bench    build, then the benchmarks under bench/ that take no arguments (scripts/bench.sh)"
	@echo "make check    the core's exported symbols all carry the st_ prefix"
	@echo "make clean    remove build/ (not web/vendor or node_modules)"

# Performance (docs/performance.md): the force kernel, the list's passes, the
# step's per-cell scans and guard, and forward Euler's pass (which makes the
# guard's test) are vectorised by the compiler. These flags change no
# result bit: -fno-math-errno and -fno-trapping-math only let it if-convert
# and vectorise sqrt, division, compares and selects (errno and FP exception
# flags are never read); -ffp-contract=off keeps a*b+c two roundings on every
# -march, so an x86-64-v2 and a v3 build give the same forces. KERNEL_ARCH
# picks the vector width.
KERNEL_ARCH  ?=
KERNEL_FLAGS ?= -fno-math-errno -fno-trapping-math -ffp-contract=off $(KERNEL_ARCH)
KERNEL_OBJ   := $(B)/core/forces.o $(B)/core/neighbours.o $(B)/core/sim.o $(B)/core/integrator_euler.o
$(KERNEL_OBJ): $(B)/core/%.o: core/%.c $(wildcard include/stratum/*.h core/*.h)
	@mkdir -p $(dir $@)
	$(CC) $(CPPFLAGS) $(CFLAGS) $(KERNEL_FLAGS) -c -o $@ $<

# Across machines (docs/analysis.md, "Across machines with MPI"): build/stratum-mpi,
# built by `all` only where mpicc exists. The CLI is compiled again with mpicc
# into $(B)/mpi/: sweep.c with its ST_MPI hooks, stratum.c for its helpers (its
# main renamed out of the way), and mpi_main.c as the main.
MPICC    ?= mpicc
HAVE_MPI := $(shell command -v $(MPICC) >/dev/null 2>&1 && echo yes)
MPI_OBJ  := $(CLI_SRC:%.c=$(B)/mpi/%.o) $(B)/mpi/core/cli/mpi_main.o
all: $(if $(HAVE_MPI),$(B)/stratum-mpi)

$(B)/mpi/%.o: %.c $(wildcard include/stratum/*.h core/*.h core/cli/*.h)
	@mkdir -p $(dir $@)
	$(MPICC) $(CPPFLAGS) -DST_MPI $(CFLAGS) -c -o $@ $<

$(B)/mpi/core/cli/stratum.o: CPPFLAGS += -Dmain=cli_serial_main

$(B)/stratum-mpi: $(MPI_OBJ) $(B)/libstratum.a
	$(MPICC) $(CFLAGS) -o $@ $^ $(LDLIBS_CORE)
