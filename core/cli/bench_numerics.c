/* bench_numerics.c -- `stratum bench numerics [--json] [--csv FILE] [--quick]
 * [--scene SCENE] [--hours H] [--case C] [--seeds N] [--repeats R] [--no-bias]`: the
 * work-precision report (core/numbench.c) as a table on stdout, JSON, and CSV.
 * Wall times are medians over R repeats (3; 1 with --quick). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"

static double num(json_t *o, const char *k) {
    json_t *v = json_object_get(o, k);
    return json_is_number(v) ? json_number_value(v) : NAN;
}

static void usage(FILE *f) {
    fputs("usage: stratum bench numerics [--json] [--csv FILE] [--quick] [--scene SCENE] [--hours H]\n"
          "                              [--case events-off|membrane|both] [--seeds N] [--repeats R] [--no-bias]\n"
          "The work-precision report (docs/numerics.md): error against run time per integrator, and the dt bias\n"
          "of the headline statistic. --hours H in (0, 48] sets every case's span; --seeds N in [2, 100] the\n"
          "bias's seeds; --repeats R in [1, 16] the timed runs per row (wall = their median); --scene a preset or\n"
          "JSON file instead of the built-in cases; --csv FILE the rows as CSV; --no-bias skips the bias.\n",
          f);
}

int cli_bench_numerics(int argc, char **argv) {
    int as_json = 0, quick = 0, bias = 1;
    const char *csv = NULL, *scene_arg = NULL;
    json_t *opt = json_object();
    for (int i = 0; i < argc; i++) {
        const char *a = argv[i];
        int takes = !strcmp(a, "--csv") || !strcmp(a, "--scene") || !strcmp(a, "--hours") || !strcmp(a, "--case") ||
                    !strcmp(a, "--seeds") || !strcmp(a, "--repeats");
        const char *v = takes && i + 1 < argc ? argv[++i] : NULL;
        double x;
        long long n;
        int bad = 0;
        if (takes && !v) {
            fprintf(stderr, "stratum: bench numerics: %s needs a value\n", a);
            bad = 1;
        } else if (!strcmp(a, "--json")) as_json = 1;
        else if (!strcmp(a, "--quick")) quick = 1;
        else if (!strcmp(a, "--no-bias")) bias = 0;
        else if (!strcmp(a, "--csv")) csv = v;
        else if (!strcmp(a, "--scene")) scene_arg = v;
        else if (!strcmp(a, "--hours")) {
            if (!(bad = cli_parse_num(a, v, 0, 48, 1, &x))) json_object_set_new(opt, "hours", json_real(x));
        } else if (!strcmp(a, "--case")) {
            if (strcmp(v, "events-off") && strcmp(v, "membrane") && strcmp(v, "both")) {
                fprintf(stderr, "stratum: --case must be events-off, membrane or both, got '%s'\n", v);
                bad = 1;
            } else json_object_set_new(opt, "case", json_string(v));
        } else if (!strcmp(a, "--seeds")) {
            if (!(bad = cli_parse_int(a, v, 2, 100, &n))) json_object_set_new(opt, "seeds", json_integer(n));
        } else if (!strcmp(a, "--repeats")) {
            if (!(bad = cli_parse_int(a, v, 1, 16, &n))) json_object_set_new(opt, "repeats", json_integer(n));
        } else if (cli_is_help(a)) {
            usage(stdout);
            json_decref(opt);
            return 0;
        } else {
            if (cli_is_option(a)) fprintf(stderr, "stratum: bench numerics: unknown option %s\n", a);
            else fprintf(stderr, "stratum: bench numerics: unexpected argument %s\n", a);
            usage(stderr);
            bad = 1;
        }
        if (bad) {
            json_decref(opt);
            return 2;
        }
    }
    /* The CSV is written after minutes of runs: check where it goes first. */
    if (csv && cli_check_output("--csv", csv)) {
        json_decref(opt);
        return 2;
    }
    json_object_set_new(opt, "quick", json_boolean(quick));
    json_object_set_new(opt, "bias", json_boolean(bias));
    st_error err = {0};
    json_t *scene = NULL;
    if (scene_arg && !(scene = cli_load_scene(scene_arg, &err))) return cli_fail("scene", &err);
    fprintf(stderr, "stratum: bench numerics%s: running (a few minutes)...\n", quick ? " --quick" : "");
    json_t *r = st_bench_numerics(scene, opt, &err);
    json_decref(scene);
    json_decref(opt);
    if (!r) return cli_fail("bench numerics", &err);
    FILE *cf = csv ? fopen(csv, "w") : NULL;
    if (csv && !cf) {
        perror(csv);
        json_decref(r);
        return 1;
    }
    if (cf) fprintf(cf, "case,method,dt,tol,wall_s,evals,accepted,rejected,rms,max,order,status,wall_min_s,wall_max_s,hours\n");
    size_t i, k;
    json_t *c, *row;
    json_array_foreach(json_object_get(r, "cases"), i, c) {
        const char *cn = json_string_value(json_object_get(c, "name"));
        json_t *ref = json_object_get(c, "reference");
        if (!as_json) {
            printf("\n== case %s: %g h, event step %.6g h; reference %s tol %g (%lld evaluations, %.2f s); "
                   "wall = median of %lld runs\n",
                   cn, num(c, "hours"), num(c, "event_dt"), json_string_value(json_object_get(ref, "method")),
                   num(ref, "tol"), (long long)json_integer_value(json_object_get(ref, "evals")), num(ref, "wall_s"),
                   (long long)json_integer_value(json_object_get(c, "repeats")));
            printf("%-7s %10s %8s %8s %7s %7s %6s %10s %10s %6s %s\n", "method", "dt(h)", "tol", "wall(s)", "evals",
                   "accept", "reject", "rms(CD)", "max(CD)", "order", "status");
        }
        json_array_foreach(json_object_get(c, "runs"), k, row) {
            const char *m = json_string_value(json_object_get(row, "method"));
            const char *st = json_string_value(json_object_get(row, "status"));
            long long ev = json_integer_value(json_object_get(row, "evals")),
                      ac = json_integer_value(json_object_get(row, "accepted")),
                      rj = json_integer_value(json_object_get(row, "rejected"));
            if (!as_json) {
                printf("%-7s %10.6g %8.3g %8.3f %7lld %7lld %6lld %10.3e %10.3e %6.2f %s", m, num(row, "dt"),
                       num(row, "tol"), num(row, "wall_s"), ev, ac, rj, num(row, "rms"), num(row, "max"),
                       num(row, "order"), st);
                json_t *cg = json_object_get(row, "cg_iters");
                if (cg) /* ros2: its linear solves */
                    printf("  (%lld solves, %lld CG iterations)",
                           (long long)json_integer_value(json_object_get(row, "lin_solves")),
                           (long long)json_integer_value(cg));
                printf("\n");
            }
            if (cf)
                fprintf(cf, "%s,%s,%.10g,%.3g,%.6g,%lld,%lld,%lld,%.6e,%.6e,%.4g,%s,%.6g,%.6g,%g\n", cn, m, num(row, "dt"),
                        num(row, "tol"), num(row, "wall_s"), ev, ac, rj, num(row, "rms"), num(row, "max"),
                        num(row, "order"), st, num(row, "wall_min_s"), num(row, "wall_max_s"), num(c, "hours"));
        }
        json_t *at = json_object_get(c, "at_rms_1e-4");
        if (!as_json) {
            printf("at RMS 1e-4 CD (log-log interpolation between bracketing rows):");
            const char *mk;
            json_t *mc;
            json_object_foreach(json_object_get(at, "cost"), mk, mc) {
                if (!isfinite(num(mc, "wall_s"))) {
                    printf(" %s: no two rows bracket 1e-4;", mk);
                    continue;
                }
                printf(" %s %.3f s / %.0f evals", mk, num(mc, "wall_s"), num(mc, "evals"));
                if (isfinite(num(mc, "x_euler_wall")))
                    printf(" (%.1fx / %.1fx euler)", num(mc, "x_euler_wall"), num(mc, "x_euler_evals"));
                printf(";");
            }
            const char *best = json_string_value(json_object_get(at, "best"));
            if (best && isfinite(num(at, "speedup_wall")))
                printf("\nat RMS 1e-4 CD: best %s, %.1fx faster than euler in wall time (%.1fx in force evaluations)\n", best,
                       num(at, "speedup_wall"), num(at, "speedup_evals"));
            else if (best)
                printf("\nat RMS 1e-4 CD: only %s brackets it; euler's rows do not, so no ratio to euler\n", best);
            else
                printf("\nat RMS 1e-4 CD: no method's rows bracket it\n");
        }
    }
    json_t *b = json_object_get(r, "dt_bias");
    if (b && !as_json) {
        printf("\n== dt bias of the headline statistic: %s; %lld seeds\n",
               json_string_value(json_object_get(b, "protocol")), (long long)json_integer_value(json_object_get(b, "seeds")));
        printf("%10s %10s %8s %8s %8s %8s\n", "dt(h)", "mean", "ci95", "sd", "unstable", "wall(s)");
        json_array_foreach(json_object_get(b, "rows"), k, row)
            printf("  1/%-6.0f %10.3f %8.3f %8.3f %8lld %8.2f\n", 1 / num(row, "dt"), num(row, "mean"), num(row, "ci95"),
                   num(row, "sd"), (long long)json_integer_value(json_object_get(row, "unstable")), num(row, "wall_s"));
    }
    if (as_json) {
        char *s = json_dumps(r, JSON_INDENT(2) | JSON_REAL_PRECISION(10));
        puts(s);
        free(s);
    }
    if (cf) fclose(cf);
    json_decref(r);
    return 0;
}
