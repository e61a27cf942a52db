/* sweep.c -- `stratum sweep` and `stratum beta`: seeds in parallel and the
 * steady-state estimate beta of MODEL.md. */
#include <stdio.h>

#include "cli.h"

int cli_sweep(int argc, char **argv) {
    fprintf(stderr, "stratum: sweep is not built yet\n");
    return 1;
}

int cli_beta(int argc, char **argv) {
    fprintf(stderr, "stratum: beta is not built yet\n");
    return 1;
}
