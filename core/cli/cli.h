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
/* Option values (args.c). Each parses s, the value of option opt, in full: an
 * empty string, blanks, trailing characters, overflow or a value out of the
 * range print "stratum: OPT must be ..., got 'S' (why)" and return -1. */
int cli_parse_int(const char *opt, const char *s, long long lo, long long hi, long long *out);
int cli_parse_uint(const char *opt, const char *s, unsigned long long hi, unsigned long long *out);
/* A finite number in [lo, hi], or (lo, hi] when lo_open. */
int cli_parse_num(const char *opt, const char *s, double lo, double hi, int lo_open, double *out);
/* Output paths, checked before any simulation: a file whose directory exists
 * and is writable and which is not a directory itself; a directory that exists
 * (writable) or whose parent does. Print a message naming opt and return -1. */
int cli_check_output(const char *opt, const char *path);
int cli_check_output_dir(const char *opt, const char *path);
/* s, the value of option opt, appended to the array a as a JSON string; -1
 * after "stratum: OPT ... is not UTF-8 text" (JSON strings must be). */
int cli_push_text(json_t *a, const char *opt, const char *s);
int cli_is_help(const char *a);   /* --help or -h */
int cli_is_option(const char *a); /* -x or --x (not "-", which is stdin) */
int cli_integrators(void);
int cli_bench_perf(int argc, char **argv);
int cli_bench_numerics(int argc, char **argv);
int cli_sweep(int argc, char **argv);
int cli_beta(int argc, char **argv);
#endif
