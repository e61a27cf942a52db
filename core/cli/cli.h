/* cli.h -- shared helpers of the `stratum` command line. */
#ifndef STRATUM_CLI_H
#define STRATUM_CLI_H
#include "stratum/sim.h"

double cli_now(void);                       /* Monotonic wall clock, s. */
int cli_fail(const char *what, const st_error *e); /* Print e to stderr; exit code. */
json_t *cli_load_scene(const char *arg, st_error *err); /* Preset name or JSON file. */
int cli_write_json(const char *path, json_t *j);
/* Advance to t_target (or nsteps >= 0 steps) with an optional progress line. */
st_status cli_advance(st_sim *s, double t_target, long nsteps, int show, st_error *err, double *wall,
                      long *cellsteps);
int cli_integrators(void);
int cli_bench_perf(int argc, char **argv);
int cli_bench_numerics(int argc, char **argv);
int cli_sweep(int argc, char **argv);
int cli_beta(int argc, char **argv);
#endif
