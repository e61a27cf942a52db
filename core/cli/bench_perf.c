/* bench_perf.c -- `stratum bench perf`: the performance benchmark. */
#include <stdio.h>

#include "cli.h"

int cli_bench_perf(int argc, char **argv) {
    fprintf(stderr, "stratum: bench perf is not built yet\n");
    return 1;
}
