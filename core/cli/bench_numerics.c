/* bench_numerics.c -- `stratum bench numerics`: the work-precision report. */
#include <stdio.h>

#include "cli.h"

int cli_bench_numerics(int argc, char **argv) {
    fprintf(stderr, "stratum: bench numerics is not built yet\n");
    return 1;
}
