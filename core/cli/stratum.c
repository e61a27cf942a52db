/* stratum.c -- the command line: the same engine as the daemon, no server.
 *
 *   stratum run SCENE [--hours H | --steps N] [--seed S] [--set path=value]...
 *               [--dump-cells FILE] [--stats FILE] [--snapshot-out FILE] [--progress] [--quiet]
 *   stratum run - --from-snapshot FILE [the options above but --seed]
 *   stratum scenes | scene NAME | params | integrators
 *   stratum bench perf [--json] | bench numerics [--json]
 *
 * Every option value is checked in full (args.c) and every output path before
 * the run; a usage error exits 2 naming the option, a failed run 1.
 */
#include <errno.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <gsl/gsl_errno.h>

#include "cli.h"

double cli_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

int cli_fail(const char *what, const st_error *e) {
    if (e && e->field[0]) fprintf(stderr, "stratum: %s: %s [field: %s]\n", what, e->message, e->field);
    else fprintf(stderr, "stratum: %s: %s\n", what, e ? e->message : "failed");
    return e && e->code == ST_ERR_INVALID ? 2 : 1;
}

json_t *cli_load_scene(const char *arg, st_error *err) {
    json_t *s = st_scene_preset(arg);
    if (s) return s;
    FILE *f = strcmp(arg, "-") ? fopen(arg, "r") : stdin;
    if (!f) {
        st_error_set(err, ST_ERR_INVALID, "scene", "'%s' is neither a preset (see `stratum scenes`) nor a readable file: %s",
                     arg, strerror(errno));
        return NULL;
    }
    json_error_t je;
    s = json_loadf(f, 0, &je);
    if (f != stdin) fclose(f);
    if (!s) st_error_set(err, ST_ERR_INVALID, "scene", "%s: line %d column %d: %s", arg, je.line, je.column, je.text);
    return s;
}

int cli_write_json(const char *path, json_t *j) {
    if (json_dump_file(j, path, JSON_COMPACT | JSON_REAL_PRECISION(17))) {
        fprintf(stderr, "stratum: cannot write %s: %s\n", path, strerror(errno));
        return -1;
    }
    return 0;
}

static void usage(FILE *f) {
    fputs("usage: stratum run SCENE [--hours H | --steps N] [--seed S] [--set path=value]...\n"
          "                  [--dump-cells FILE] [--stats FILE] [--snapshot-out FILE] [--progress] [--quiet]\n"
          "       stratum run - --from-snapshot FILE [...]  continue a snapshot (see stratum run --help)\n"
          "       stratum scenes              list the preset scenes\n"
          "       stratum scene NAME          print a preset's full JSON\n"
          "       stratum params              the scene parameters (path, type, default, range, doc)\n"
          "       stratum integrators         the integrators by name\n"
          "       stratum sweep SCENE --seeds N [...]  run seeds in parallel, fit beta\n"
          "       stratum beta FILE...        fit beta to saved series (see docs/analysis.md)\n"
          "       stratum bench perf [--json] the performance benchmark\n"
          "       stratum bench numerics [--json] the work-precision report\n"
          "Every command takes --help.\n"
          "SCENE is a preset name or a JSON file ('-' for stdin). Without --hours or --steps\n"
          "the scene's protocol runs to its end. The final statistics go to stdout as JSON.\n",
          f);
}

static void progress(const st_sim *s, double t0, double t_target, double w0, int tty, long cellsteps) {
    double wall = cli_now() - w0, t = st_sim_time(s);
    double frac = t_target > t0 && isfinite(t_target) ? (t - t0) / (t_target - t0) : 0;
    double eta = frac > 0 ? wall * (1 - frac) / frac : 0;
    json_t *l = st_sim_stats_latest(s);
    fprintf(stderr, "%st = %8.2f h (%5.1f%%)  cells %6d  attached prolif %4d  %6.2f M cell-steps/s  left %5.0f s%s",
            tty ? "\r" : "", t, 100 * frac, st_sim_ncells(s),
            (int)json_integer_value(json_object_get(l, "attached_prolif")), wall > 0 ? cellsteps / wall / 1e6 : 0, eta,
            tty ? "  " : "\n");
    json_decref(l);
}

/* Run to t_target or for nsteps (when >= 0), with an optional progress line. */
st_status cli_advance(st_sim *s, double t_target, long nsteps, int show, st_error *err, double *wall_out,
                      long *cellsteps_out) {
    int tty = isatty(2);
    double w0 = cli_now(), last = w0, t0 = st_sim_time(s);
    long cellsteps = 0, k = 0;
    st_status rc = ST_OK;
    while (!st_sim_finished(s) && (nsteps >= 0 ? k < nsteps : st_sim_time(s) < t_target - 1e-9)) {
        int n = st_sim_ncells(s);
        /* Step in chunks to keep the clock checks out of the hot loop. */
        long chunk = 64, done = 0;
        if (nsteps >= 0 && nsteps - k < chunk) chunk = nsteps - k;
        if (nsteps < 0) {
            double left = (t_target - st_sim_time(s)) / st_sim_dt(s);
            if (left < chunk) chunk = (long)ceil(left - 1e-9);
            if (chunk < 1) chunk = 1;
        }
        rc = st_sim_step(s, chunk, &done, err);
        k += done;
        cellsteps += (long)n * done;
        if (rc) break;
        if (show) {
            double now = cli_now();
            if (now - last > (tty ? 0.25 : 2.0)) {
                progress(s, t0, nsteps >= 0 ? t0 + nsteps * st_sim_dt(s) : t_target, w0, tty, cellsteps);
                last = now;
            }
        }
    }
    if (show) {
        progress(s, t0, nsteps >= 0 ? t0 + nsteps * st_sim_dt(s) : t_target, w0, tty, cellsteps);
        if (tty) fputc('\n', stderr);
    }
    if (wall_out) *wall_out = cli_now() - w0;
    if (cellsteps_out) *cellsteps_out = cellsteps;
    return rc;
}

static void usage_run(FILE *f) {
    fputs("usage: stratum run SCENE [--hours H | --steps N] [--seed S] [--set path=value]...\n"
          "                  [--dump-cells FILE] [--stats FILE] [--snapshot-out FILE] [--progress] [--quiet]\n"
          "       stratum run - --from-snapshot FILE [--hours H | --steps N] [--set path=value]... [...]\n"
          "SCENE is a preset name or a JSON file ('-' for stdin); with --from-snapshot it must be '-'\n"
          "(the scene is the snapshot's). Without --hours or --steps the scene's protocol runs to its\n"
          "end; --hours is rounded up to whole steps of the scene's dt. The final statistics go to\n"
          "stdout as JSON; --dump-cells, --stats and --snapshot-out write the cells, the statistics'\n"
          "series and a restorable snapshot (their directories are checked before the run).\n",
          f);
}

static int cmd_run(int argc, char **argv) {
    const char *scene_arg = NULL, *dump = NULL, *stats = NULL, *snap_out = NULL, *from = NULL;
    double hours = NAN;
    long long steps = -1, seed = -1;
    int show = isatty(2), quiet = 0;
    json_t *sets = json_array();
    for (int i = 0; i < argc; i++) {
        const char *a = argv[i];
#define NEXT() (i + 1 < argc ? argv[++i] : (fprintf(stderr, "stratum: %s needs a value\n", a), exit(2), ""))
        int bad = 0;
        if (!strcmp(a, "--hours")) bad = cli_parse_num(a, NEXT(), 0, DBL_MAX, 0, &hours);
        else if (!strcmp(a, "--steps")) bad = cli_parse_int(a, NEXT(), 0, LONG_MAX, &steps);
        else if (!strcmp(a, "--seed")) bad = cli_parse_int(a, NEXT(), 0, LLONG_MAX, &seed);
        else if (!strcmp(a, "--set")) bad = cli_push_text(sets, a, NEXT());
        else if (!strcmp(a, "--dump-cells")) dump = NEXT();
        else if (!strcmp(a, "--stats")) stats = NEXT();
        else if (!strcmp(a, "--snapshot-out")) snap_out = NEXT();
        else if (!strcmp(a, "--from-snapshot")) from = NEXT();
        else if (!strcmp(a, "--progress")) show = 1;
        else if (!strcmp(a, "--quiet")) quiet = 1;
        else if (cli_is_help(a)) {
            usage_run(stdout);
            json_decref(sets);
            return 0;
        } else if (cli_is_option(a)) {
            fprintf(stderr, "stratum: run: unknown option %s\n", a);
            usage_run(stderr);
            bad = 1;
        } else if (!scene_arg) scene_arg = a;
        else {
            fprintf(stderr, "stratum: run: unexpected argument %s (the scene is %s)\n", a, scene_arg);
            bad = 1;
        }
        if (bad) {
            json_decref(sets);
            return 2;
        }
#undef NEXT
    }
    if (!isnan(hours) && steps >= 0) {
        fprintf(stderr, "stratum: give --hours or --steps, not both\n");
        json_decref(sets);
        return 2;
    }
    if (from && scene_arg && strcmp(scene_arg, "-")) { /* SCENE '-' or none */
        fprintf(stderr, "stratum: run: with --from-snapshot the scene comes from the snapshot: give '-' as SCENE, "
                        "not '%s' (stratum run - --from-snapshot %s)\n", scene_arg, from);
        json_decref(sets);
        return 2;
    }
    /* Every output path before any work: a bad one must not cost a run. */
    if ((dump && cli_check_output("--dump-cells", dump)) || (stats && cli_check_output("--stats", stats)) ||
        (snap_out && cli_check_output("--snapshot-out", snap_out))) {
        json_decref(sets);
        return 2;
    }
    if (quiet) show = 0;
    st_error err = {0};
    st_sim *s = NULL;
    if (from) {
        json_error_t je;
        json_t *snap = json_load_file(from, 0, &je);
        if (!snap) {
            fprintf(stderr, "stratum: %s: line %d: %s\n", from, je.line, je.text);
            json_decref(sets);
            return 2;
        }
        json_t *ov = json_object();
        size_t i;
        json_t *v;
        json_array_foreach(sets, i, v) {
            json_t *tmp = json_object();
            if (st_scene_set_arg(tmp, json_string_value(v), &err)) {
                json_decref(tmp);
                json_decref(ov);
                json_decref(snap);
                json_decref(sets);
                return cli_fail("--set", &err);
            }
            /* Flatten back to {"path": value}. */
            const char *eq = strchr(json_string_value(v), '=');
            char path[256];
            snprintf(path, sizeof path, "%.*s", (int)(eq - json_string_value(v)), json_string_value(v));
            json_error_t e2;
            json_t *val = json_loads(eq + 1, JSON_DECODE_ANY, &e2);
            json_object_set_new(ov, path, val ? val : json_string(eq + 1));
            json_decref(tmp);
        }
        s = st_sim_from_snapshot(snap, json_object_size(ov) ? ov : NULL, &err);
        json_decref(ov);
        json_decref(snap);
        if (!s) {
            json_decref(sets);
            return cli_fail(from, &err);
        }
        if (seed >= 0) fprintf(stderr, "stratum: note: --seed is ignored with --from-snapshot (the RNG state is restored)\n");
    } else {
        if (!scene_arg) {
            usage_run(stderr);
            json_decref(sets);
            return 2;
        }
        json_t *scene = cli_load_scene(scene_arg, &err);
        if (!scene) {
            json_decref(sets);
            return cli_fail("scene", &err);
        }
        size_t i;
        json_t *v;
        json_array_foreach(sets, i, v) if (st_scene_set_arg(scene, json_string_value(v), &err)) {
            json_decref(scene);
            json_decref(sets);
            return cli_fail("--set", &err);
        }
        s = st_sim_new(scene, seed, &err);
        json_decref(scene);
        /* The seed's range is the engine's: name --seed when it is the one refused. */
        if (!s) return cli_fail(seed >= 0 && !strcmp(err.field, "seed") ? "--seed" : "scene", &err);
    }
    json_decref(sets);
    double target = isnan(hours) ? st_sim_end_time(s) : st_sim_time(s) + hours;
    if (isnan(hours) && steps < 0 && !isfinite(target)) {
        fprintf(stderr, "stratum: the scene has no protocol end; give --hours or --steps\n");
        st_sim_free(s);
        return 2;
    }
    if (!isnan(hours) && target > st_sim_end_time(s) + 1e-9)
        fprintf(stderr, "stratum: note: the protocol ends at t = %g h, before the requested %g h\n", st_sim_end_time(s), target);
    else if (!isnan(hours) && !quiet) {
        /* cli_advance steps whole steps of dt until t reaches the target: say so when it overshoots. */
        double dt = st_sim_dt(s), n = ceil(hours / dt - 1e-9);
        if (n * dt - hours > 1e-9 * fmax(1, hours))
            fprintf(stderr, "stratum: note: --hours %g is not a whole number of steps of dt = %g h; the run is rounded "
                            "up to %.0f steps (t = %.6g h)\n", hours, dt, n, st_sim_time(s) + n * dt);
    }
    double wall = 0;
    long cellsteps = 0;
    st_status rc = cli_advance(s, target, (long)steps, show, &err, &wall, &cellsteps);
    int code = 0;
    if (rc) code = cli_fail(rc == ST_ERR_UNSTABLE ? "unstable" : st_status_name(rc), &err);
    /* Outputs are written even after a failure: they hold the last good state. */
    if (dump) {
        json_t *c = st_sim_cells_json(s);
        if (cli_write_json(dump, c)) code = code ? code : 1;
        json_decref(c);
    }
    if (stats) {
        json_t *j = st_sim_stats_json(s, -INFINITY);
        if (cli_write_json(stats, j)) code = code ? code : 1;
        json_decref(j);
    }
    if (snap_out) {
        json_t *j = st_sim_snapshot(s);
        if (!j || cli_write_json(snap_out, j)) code = code ? code : 1;
        json_decref(j);
    }
    json_t *l = st_sim_stats_latest(s);
    json_object_set_new(l, "wall_s", json_real(wall));
    json_object_set_new(l, "cell_steps_per_s", json_real(wall > 0 ? cellsteps / wall : 0));
    json_object_set_new(l, "components", st_sim_components_json(s));
    json_object_set_new(l, "status", json_string(st_status_name(rc)));
    if (rc) json_object_set_new(l, "message", json_string(err.message));
    char *out = json_dumps(l, JSON_REAL_PRECISION(17));
    puts(out);
    free(out);
    json_decref(l);
    st_sim_free(s);
    return code;
}

/* The arguments of a command that takes at most npos operands and no options:
 * --help prints its usage line to stdout. Returns -1 when they are fine, else
 * the exit code. */
static int plain_args(const char *cmd, const char *line, int npos, int argc, char **argv) {
    for (int i = 0; i < argc; i++)
        if (cli_is_help(argv[i])) {
            printf("usage: stratum %s\n", line);
            return 0;
        }
    for (int i = 0; i < argc; i++) {
        if (cli_is_option(argv[i])) fprintf(stderr, "stratum: %s: unknown option %s\n", cmd, argv[i]);
        else if (i >= npos) fprintf(stderr, "stratum: %s: unexpected argument %s\n", cmd, argv[i]);
        else continue;
        fprintf(stderr, "usage: stratum %s\n", line);
        return 2;
    }
    return -1;
}

static void usage_bench(FILE *f) {
    fputs("usage: stratum bench perf [--json] [--quick] [--threads N] [--case NAME]... [--from-snapshot FILE]\n"
          "                          [--hours H]\n"
          "       stratum bench numerics [--json] [--csv FILE] [--quick] [--scene SCENE] [--hours H] [--case C]\n"
          "                              [--seeds N] [--repeats R] [--no-bias]\n"
          "`stratum bench perf --help` and `stratum bench numerics --help` describe each.\n",
          f);
}

int main(int argc, char **argv) {
    gsl_set_error_handler_off(); /* GSL reports failures (out of memory) by status; its default handler aborts */
    if (argc < 2 || cli_is_help(argv[1]) || !strcmp(argv[1], "help")) {
        usage(argc < 2 ? stderr : stdout);
        return argc < 2 ? 2 : 0;
    }
    const char *cmd = argv[1];
    int rc;
    if (!strcmp(cmd, "--version")) {
        puts(ST_VERSION);
        return 0;
    }
    if (!strcmp(cmd, "run")) return cmd_run(argc - 2, argv + 2);
    if (!strcmp(cmd, "scenes")) {
        rc = plain_args(cmd, "scenes    (the preset scenes, one a line)", 0, argc - 2, argv + 2);
        if (rc >= 0) return rc;
        for (const char *const *n = st_scene_preset_names(); *n; n++) puts(*n);
        return 0;
    }
    if (!strcmp(cmd, "scene")) {
        rc = plain_args(cmd, "scene NAME    (a preset's full JSON; see `stratum scenes`)", 1, argc - 2, argv + 2);
        if (rc >= 0) return rc;
        if (argc < 3) {
            fprintf(stderr, "stratum: scene needs a NAME (see `stratum scenes`)\n");
            return 2;
        }
        json_t *s = st_scene_preset(argv[2]);
        if (!s) {
            fprintf(stderr, "stratum: unknown preset '%s' (see `stratum scenes`)\n", argv[2]);
            return 2;
        }
        char *out = json_dumps(s, JSON_INDENT(2) | JSON_REAL_PRECISION(17));
        puts(out);
        free(out);
        json_decref(s);
        return 0;
    }
    if (!strcmp(cmd, "params")) {
        rc = plain_args(cmd, "params    (every scene parameter: path, type, default, range, doc; JSON)", 0, argc - 2,
                        argv + 2);
        if (rc >= 0) return rc;
        json_t *p = st_scene_params_json();
        char *out = json_dumps(p, JSON_INDENT(2));
        puts(out);
        free(out);
        json_decref(p);
        return 0;
    }
    if (!strcmp(cmd, "integrators")) {
        rc = plain_args(cmd, "integrators    (the integrators a scene can name)", 0, argc - 2, argv + 2);
        if (rc >= 0) return rc;
        return cli_integrators();
    }
    if (!strcmp(cmd, "sweep")) return cli_sweep(argc - 2, argv + 2);
    if (!strcmp(cmd, "beta")) return cli_beta(argc - 2, argv + 2);
    if (!strcmp(cmd, "bench")) {
        if (argc >= 3 && !strcmp(argv[2], "perf")) return cli_bench_perf(argc - 3, argv + 3);
        if (argc >= 3 && !strcmp(argv[2], "numerics")) return cli_bench_numerics(argc - 3, argv + 3);
        if (argc >= 3 && cli_is_help(argv[2])) {
            usage_bench(stdout);
            return 0;
        }
        if (argc >= 3) fprintf(stderr, "stratum: bench: unknown benchmark '%s'\n", argv[2]);
        usage_bench(stderr);
        return 2;
    }
    fprintf(stderr, "stratum: unknown command '%s'\n", cmd);
    usage(stderr);
    return 2;
}
