/* bench_perf.c -- `stratum bench perf [--json] [--quick] [--threads N]
 * [--case NAME]... [--from-snapshot FILE]`: the performance benchmark of
 * docs/performance.md. --case runs only the named cases (fill, base10,
 * base40, base100, base40_tN, base100_tN); --from-snapshot takes the filled
 * tissue from a snapshot of the fill (`stratum run paper-fill --snapshot-out
 * F`) instead of running the fill, which is then not a case; --hours H runs
 * every base for H simulated hours.
 *
 * Cases, each on one thread:
 *   fill     paper-fill for its 21 simulated days (--quick: 100 h);
 *   base10   the filled 10 x 10 CD tissue run on for 60 h (--quick: 2 h; 60 h, about 1.5 s,
 *            so that it is timed over as long a span as the large bases: a
 *            0.3 s span on this shared VM read anywhere from 4.9 to 6.6 M
 *            cell-steps/s);
 *   base40   the filled tissue tiled 4 x 4 into a 40 x 40 CD base, 2 h (0.5 h);
 *   base100  tiled 10 x 10 into a 100 x 100 CD base, 0.5 h (0.1 h).
 * Tiling copies every cell (position, type, age, G1, attachment and anchor)
 * into each tile with new unique ids; dividing pairs stay pairs within their
 * tile; the tiles' cell cycles are put out of phase (st_snapshot_tile), so a
 * base has events in every step, as a real large tissue does. The bases
 * continue under the fill's parameters (pinned) but without the statistics'
 * samples (the fill keeps them: one every 6 h, 2.8 % of its time), so
 * every size times the step loop alone, after 12 untimed warm-up
 * steps (the neighbour list's first build, which has no history of the
 * cells' movement, and its rebuild 10 steps later that has), with the cells
 * in the locality sort's bin order, as after a base's first 256 steps.
 * For each case: cells, pair interactions per step (at the end), steps, wall
 * seconds (and CPU seconds: the machine may be shared), wall seconds per
 * simulated day, cell-steps per wall and per CPU second, and memory:
 * peak RSS (getrusage, which includes building the tiled tissue from JSON),
 * RSS while stepping (after the JSON is freed), and st_sim_memory, each per
 * cell. The bases run in a child process each, so that their RSS is theirs.
 * Thread scaling: base40 and base100 again with parallel.threads = 2 (or
 * --threads N): the threaded kernel, whose cells are the same for any thread
 * count >= 2 (not the bits of threads = 1); wall seconds and the speed-up.
 * Those runs are separate child processes, minutes apart on a machine whose
 * speed drifts; so when base100 and base100_tN both run, the two are also
 * timed in this process taking turns, 8 rounds of 24 steps
 * ("thread_scaling_interleaved": the ratio of the totals, the rounds'
 * median and extremes).
 * Flatness (when base10 and base100 both run): the two again in this
 * process, taking turns in 12 rounds of ~0.5 s (2 short ones with --quick),
 * so that both see the same speed of a shared machine; "flatness" in the
 * JSON: both rates, the ratio of the totals and the rounds' median and
 * extremes.
 * Creation ("creation"): st_sim_new of paper-base with a pair law this
 * process has not fitted (the table's long-double fit), then the median of
 * 21 more with that law (the table from the process's cache). */
#include <malloc.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include "cli.h"

typedef struct {
    char name[24];
    double base;                /* CD */
    int threads;                /* parallel.threads */
    int cells;
    long pairs, steps, builds, repairs; /* list rebuilds and repairs in the timed span */
    double hours, wall, cpu, per_day, cell_steps_per_s, cell_steps_per_cpu_s;
    double peak_rss, run_rss, sim_mem; /* bytes */
} result;

static double rss_now(void) {
    FILE *f = fopen("/proc/self/statm", "r");
    long pages = 0, res = 0;
    if (f) {
        if (fscanf(f, "%ld %ld", &pages, &res) != 2) res = 0;
        fclose(f);
    }
    return (double)res * (double)sysconf(_SC_PAGESIZE);
}

static double cpu_now(void) {
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    return ru.ru_utime.tv_sec + 1e-6 * ru.ru_utime.tv_usec + ru.ru_stime.tv_sec + 1e-6 * ru.ru_stime.tv_usec;
}

static double rss_peak(void) {
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    return ru.ru_maxrss * 1024.0;
}

/* Run s for `hours`, filling r. */
static int timed_run(st_sim *s, double hours, result *r) {
    st_error e = {0};
    long st0 = st_sim_steps(s), b0, r0;
    st_sim_nlist_counts(s, &b0, &r0);
    double t0 = cli_now(), c0 = cpu_now(), cs = 0, tend = st_sim_time(s) + hours;
    while (st_sim_time(s) < tend - 1e-9 && !st_sim_finished(s)) {
        cs += st_sim_ncells(s);
        if (st_sim_step(s, 1, NULL, &e)) return cli_fail("bench perf", &e);
    }
    r->wall = cli_now() - t0;
    r->cpu = cpu_now() - c0;
    r->steps = st_sim_steps(s) - st0;
    st_sim_nlist_counts(s, &r->builds, &r->repairs);
    r->builds -= b0;
    r->repairs -= r0;
    r->hours = r->steps * st_sim_dt(s);
    r->cells = st_sim_ncells(s);
    r->pairs = st_sim_npairs(s);
    r->per_day = r->hours > 0 ? r->wall * 24.0 / r->hours : 0;
    r->cell_steps_per_s = r->wall > 0 ? cs / r->wall : 0;
    r->cell_steps_per_cpu_s = r->cpu > 0 ? cs / r->cpu : 0;
    r->sim_mem = (double)st_sim_memory(s);
    r->run_rss = rss_now();
    r->peak_rss = rss_peak();
    return 0;
}

/* The snapshot of a filled 10 x 10 tissue, tiled k x k, ending `hours` later. */
static json_t *tile(json_t *snap, int k, double hours, int threads) {
    json_t *out = st_snapshot_tile(snap, k, 1, NULL); /* cycles out of phase, as in a real large tissue */
    if (!out) return NULL;
    json_t *scene = json_object_get(out, "scene");
    json_t *par = json_object_get(scene, "parallel");
    if (par) json_object_set_new(par, "threads", json_integer(threads));
    else json_object_set_new(scene, "parallel", json_pack("{s:i}", "threads", threads));
    double t = json_number_value(json_object_get(out, "t"));
    json_object_set_new(scene, "hours", json_real(t + hours + 1));
    json_object_del(scene, "phases");
    /* The step loop alone: no statistics samples (every 6 h by default; a
     * sample costs O(n), the same per cell at any size, but a short run of a
     * large base reaches none while a small base's long one takes several). */
    json_t *st = json_object_get(scene, "stats");
    if (!json_is_object(st)) json_object_set_new(scene, "stats", st = json_object());
    json_object_set_new(st, "interval", json_real(1e6));
    return out;
}

#define WARM_STEPS 12 /* untimed: the first list (every cell skin/2) and its rebuild after 10 steps */

/* A tiled base ready to time: sorted, warmed up (NULL on failure). */
static st_sim *base_sim(json_t *snap, int k, double hours, int threads) {
    json_t *t = tile(snap, k, hours, threads);
    st_error e = {0};
    st_sim *s = t ? st_sim_from_snapshot(t, NULL, &e) : NULL;
    json_decref(t);
    if (!s || st_sim_sort_cells(s) || st_sim_step(s, WARM_STEPS, NULL, &e)) {
        cli_fail("bench perf: tiled base", &e);
        st_sim_free(s);
        return NULL;
    }
    return s;
}

#define CREATE_REPEATS 21

static void round_stats(double *r, int n, double *med, double *lo, double *hi);

static double now_ms(void) { return 1e3 * cli_now(); }

/* The cost of creating a simulation (st_sim_new of paper-base, 100 cells):
 * first with a pair law no simulation of this process has (an adhesion
 * gamma of its own: the long-double table fit), then the median of
 * CREATE_REPEATS more with the same law (the table from the cache). */
static int creation(double *fit_ms, double *cached_ms) {
    json_t *scene = st_scene_preset("paper-base");
    st_error e = {0};
    double t[CREATE_REPEATS];
    json_t *g = json_real(7.0 + 1e-6 * (double)(getpid() % 1000 + 1)); /* a law not fitted before */
    int bad = !scene || st_scene_override(scene, "forces.adhesion.gamma", g, &e);
    json_decref(g);
    for (int q = 0; q <= CREATE_REPEATS && !bad; q++) {
        double t0 = now_ms();
        st_sim *s = st_sim_new(scene, 1, &e);
        double dt = now_ms() - t0;
        bad = !s;
        st_sim_free(s);
        if (q == 0) *fit_ms = dt;
        else t[q - 1] = dt;
    }
    json_decref(scene);
    if (bad) return cli_fail("bench perf: creation", &e);
    double lo, hi;
    round_stats(t, CREATE_REPEATS, cached_ms, &lo, &hi);
    return 0;
}

static int cmp_dbl(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Two sims in one process taking turns: a for na steps, then b for nb, for
 * `rounds` rounds (at most 64), so that both see the same speed of a shared
 * machine (whose speed flips between modes within seconds, which separate
 * runs turn into tens of percent of spurious ratio). Per round: the wall
 * seconds ta, tb and the cell-steps ca, cb. Frees both; -1 on failure. */
static int take_turns(st_sim *a, int na, st_sim *b, int nb, int rounds, double *ta, double *tb, double *ca, double *cb,
                      const char *what) {
    st_error e = {0};
    int q = 0;
    for (; q < rounds; q++) {
        ca[q] = (double)st_sim_ncells(a) * na;
        cb[q] = (double)st_sim_ncells(b) * nb;
        double t0 = cli_now();
        if (st_sim_step(a, na, NULL, &e)) break;
        double t1 = cli_now();
        if (st_sim_step(b, nb, NULL, &e)) break;
        ta[q] = t1 - t0;
        tb[q] = cli_now() - t1;
    }
    st_sim_free(a);
    st_sim_free(b);
    return q < rounds ? cli_fail(what, &e) : 0;
}

/* Median and extremes of n values (sorts them). */
static void round_stats(double *r, int n, double *med, double *lo, double *hi) {
    qsort(r, (size_t)n, sizeof r[0], cmp_dbl);
    *med = n % 2 ? r[n / 2] : 0.5 * (r[n / 2 - 1] + r[n / 2]);
    *lo = r[0];
    *hi = r[n - 1];
}

static double sum(const double *x, int n) {
    double s = 0;
    for (int q = 0; q < n; q++) s += x[q];
    return s;
}

/* Flatness, interleaved: base10 and base100 taking turns in rounds of about
 * half a second each. Each round's ratio is base100's cost per cell-step over
 * base10's. */
typedef struct {
    int rounds;
    double cs10, cs100;                   /* cell-steps per second, over all rounds */
    double ratio, rmed, rmin, rmax;       /* of the totals; the rounds' median, extremes */
    double rbest;                         /* best round of base100 over best round of base10 (cost per cell-step) */
} flat_t;

static int flatness(json_t *snap, int quick, flat_t *f) {
    const int rounds = quick ? 2 : 12, n10 = quick ? 300 : 2400, n100 = quick ? 4 : 24;
    double hours = (rounds * (double)n10 + 8) / 120.0 + 1;
    st_sim *a = base_sim(snap, 1, hours, 1), *b = a ? base_sim(snap, 10, hours, 1) : NULL;
    if (!a || !b) {
        st_sim_free(a);
        return -1;
    }
    double ta[64], tb[64], ca[64], cb[64], r[64];
    if (take_turns(a, n10, b, n100, rounds, ta, tb, ca, cb, "bench perf: flatness")) return -1;
    double ba = INFINITY, bb = INFINITY;
    for (int q = 0; q < rounds; q++) {
        r[q] = (tb[q] / cb[q]) / (ta[q] / ca[q]);
        ba = fmin(ba, ta[q] / ca[q]);
        bb = fmin(bb, tb[q] / cb[q]);
    }
    f->rbest = bb / ba;
    f->rounds = rounds;
    f->cs10 = sum(ca, rounds) / sum(ta, rounds);
    f->cs100 = sum(cb, rounds) / sum(tb, rounds);
    f->ratio = f->cs10 / f->cs100;
    round_stats(r, rounds, &f->rmed, &f->rmin, &f->rmax);
    return 0;
}

/* Thread scaling, interleaved: base100 on one thread and on `threads`, taking
 * turns in rounds of 24 steps (the separate child runs of the cases can be
 * minutes apart). Each round's ratio is the one-thread time over the threaded
 * one. */
typedef struct {
    int rounds, threads, cells;
    double speedup, rmed, rmin, rmax;
} scal_t;

static int scaling(json_t *snap, int quick, int threads, scal_t *f) {
    const int rounds = quick ? 2 : 8, n = quick ? 4 : 24;
    double hours = (rounds * (double)n + 8) / 120.0 + 1;
    st_sim *a = base_sim(snap, 10, hours, 1), *b = a ? base_sim(snap, 10, hours, threads) : NULL;
    if (!a || !b) {
        st_sim_free(a);
        return -1;
    }
    double ta[64], tb[64], ca[64], cb[64], r[64];
    f->threads = threads;
    f->cells = st_sim_ncells(a);
    if (take_turns(a, n, b, n, rounds, ta, tb, ca, cb, "bench perf: thread scaling")) return -1;
    for (int q = 0; q < rounds; q++) r[q] = ta[q] / tb[q];
    f->rounds = rounds;
    f->speedup = sum(ta, rounds) / sum(tb, rounds);
    round_stats(r, rounds, &f->rmed, &f->rmin, &f->rmax);
    return 0;
}

/* One tiled base in a child process; the result comes back through a pipe. */
static int run_base(json_t *snap, int k, double hours, int threads, result *r) {
    int fd[2];
    if (pipe(fd)) return -1;
    fflush(NULL);
    pid_t pid = fork();
    if (pid < 0) return -1;
    if (pid == 0) {
        close(fd[0]);
        result x;
        memset(&x, 0, sizeof x);
        json_t *t = tile(snap, k, hours, threads);
        st_error e = {0};
        st_sim *s = st_sim_from_snapshot(t, NULL, &e);
        json_decref(t);
        json_decref(snap);
        malloc_trim(0);
        int rc = 1;
        /* The tiles come in tile order; a long run of the base is in bin
         * order (the locality sort, every 256 steps): start from that. */
        if (s && st_sim_sort_cells(s)) {
            fprintf(stderr, "stratum: bench perf: out of memory sorting the base\n");
            _exit(1);
        }
        /* Warm-up: the first steps build the neighbour list from scratch. */
        if (s && st_sim_step(s, WARM_STEPS, NULL, &e)) {
            cli_fail("bench perf: tiled base", &e);
            _exit(1);
        }
        if (s && timed_run(s, hours, &x) == 0) rc = 0;
        else if (!s) cli_fail("bench perf: tiled base", &e);
        if (write(fd[1], &x, sizeof x) != (ssize_t)sizeof x) rc = 1;
        _exit(rc);
    }
    close(fd[1]);
    ssize_t got = read(fd[0], r, sizeof *r);
    close(fd[0]);
    int status = 0;
    waitpid(pid, &status, 0);
    return got == (ssize_t)sizeof *r && WIFEXITED(status) && WEXITSTATUS(status) == 0 ? 0 : -1;
}

static void usage(FILE *f) {
    fputs("usage: stratum bench perf [--json] [--quick] [--threads N] [--case NAME]... [--from-snapshot FILE]\n"
          "                          [--hours H]\n"
          "The performance benchmark (docs/performance.md): the fill, then the filled tissue as a 10 x 10, 40 x 40\n"
          "and 100 x 100 CD base, on one thread and on N (--threads, 2; at most 64). --case runs only the named\n"
          "cases (fill, base10, base40, base100, base40_tN, base100_tN); --from-snapshot takes the filled tissue\n"
          "from a snapshot of the fill (stratum run paper-fill --snapshot-out F); --hours H in (0, 1e4] runs\n"
          "every base for H simulated hours; --quick, shorter spans; --json, the report as JSON.\n",
          f);
}

int cli_bench_perf(int argc, char **argv) {
    int json = 0, quick = 0, threads = 2, ncase = 0;
    double hours_set = 0; /* --hours: every base runs this long */
    const char *from = NULL, *want[8];
    for (int i = 0; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        int takes = !strcmp(a, "--from-snapshot") || !strcmp(a, "--hours") || !strcmp(a, "--case") || !strcmp(a, "--threads");
        if (takes && !v) {
            fprintf(stderr, "stratum: bench perf: %s needs a value\n", a);
            return 2;
        }
        if (!strcmp(a, "--json")) json = 1;
        else if (!strcmp(a, "--quick")) quick = 1;
        else if (!strcmp(a, "--from-snapshot")) from = argv[++i];
        else if (!strcmp(a, "--hours")) {
            if (cli_parse_num(a, argv[++i], 0, 1e4, 1, &hours_set)) return 2;
        } else if (!strcmp(a, "--case")) {
            if (ncase == 8) {
                fprintf(stderr, "stratum: bench perf: at most 8 --case\n");
                return 2;
            }
            want[ncase++] = argv[++i];
        } else if (!strcmp(a, "--threads")) {
            long long t;
            if (cli_parse_int(a, argv[++i], 1, 64, &t)) return 2;
            threads = (int)t;
        } else if (cli_is_help(a)) {
            usage(stdout);
            return 0;
        } else {
            if (cli_is_option(a)) fprintf(stderr, "stratum: bench perf: unknown option %s\n", a);
            else fprintf(stderr, "stratum: bench perf: unexpected argument %s\n", a);
            usage(stderr);
            return 2;
        }
    }
    enum { NRES = 6 };
    const int ks[5] = {1, 4, 10, 4, 10};
    const int th[5] = {1, 1, 1, threads, threads};
    double hrs[5] = {quick ? 2.0 : 60.0, quick ? 0.5 : 2.0, quick ? 0.1 : 0.5, quick ? 0.5 : 2.0, quick ? 0.1 : 0.5};
    for (int q = 0; q < 5 && hours_set > 0; q++) hrs[q] = hours_set;
    result res[NRES];
    int on[NRES];
    memset(res, 0, sizeof res);
    strcpy(res[0].name, "fill");
    res[0].base = 10;
    res[0].threads = 1;
    for (int q = 0; q < 5; q++) {
        result *r = &res[q + 1];
        if (th[q] > 1) snprintf(r->name, sizeof r->name, "base%d_t%d", 10 * ks[q], th[q]);
        else snprintf(r->name, sizeof r->name, "base%d", 10 * ks[q]);
        r->base = 10.0 * ks[q];
        r->threads = th[q];
    }
    for (int q = 0; q < NRES; q++) {
        on[q] = ncase == 0;
        for (int c = 0; c < ncase; c++) on[q] |= !strcmp(want[c], res[q].name);
    }
    for (int c = 0; c < ncase; c++) {
        int known = 0;
        for (int q = 0; q < NRES; q++) known |= !strcmp(want[c], res[q].name);
        if (!known) {
            fprintf(stderr, "stratum: bench perf: unknown case '%s' (fill, base10, base40, base100, %s, %s)\n", want[c],
                    res[4].name, res[5].name);
            return 2;
        }
    }
    if (from) on[0] = 0; /* the filled tissue comes from the snapshot */
    st_error e = {0};
    json_t *snap = NULL;
    if (from) {
        json_error_t je;
        if (!(snap = json_load_file(from, 0, &je))) {
            if (je.line > 0) fprintf(stderr, "stratum: bench perf: --from-snapshot %s: %s (line %d)\n", from, je.text, je.line);
            else fprintf(stderr, "stratum: bench perf: --from-snapshot %s: %s\n", from, je.text);
            return 1;
        }
        json_t *probe = st_snapshot_tile(snap, 1, 0, &e); /* a snapshot at all? */
        if (!probe) {
            json_decref(snap);
            return cli_fail("bench perf: --from-snapshot", &e);
        }
        json_decref(probe);
    } else {
        json_t *scene = st_scene_preset("paper-fill");
        st_sim *s = st_sim_new(scene, -1, &e);
        json_decref(scene);
        if (!s) return cli_fail("bench perf", &e);
        if (!json) fprintf(stderr, "bench perf: paper-fill, %s...\n", quick ? "100 h" : "504 h (21 days)");
        /* The fill: timed from a fresh simulation to the protocol's end (or 100 h). */
        double hours = quick ? 100 : st_sim_end_time(s) - st_sim_time(s);
        if (timed_run(s, hours, &res[0])) return 1;
        snap = st_sim_snapshot(s);
        st_sim_free(s);
    }
    for (int q = 0; q < 5; q++) {
        result *r = &res[q + 1];
        if (!on[q + 1]) continue;
        if (!json) fprintf(stderr, "bench perf: %s (%d x %d tiles, %d thread%s), %g h...\n", r->name, ks[q], ks[q], th[q],
                           th[q] > 1 ? "s" : "", hrs[q]);
        result keep = *r;
        if (run_base(snap, ks[q], hrs[q], th[q], r)) {
            fprintf(stderr, "stratum: bench perf: case %s failed\n", keep.name);
            json_decref(snap);
            return 1;
        }
        memcpy(r->name, keep.name, sizeof r->name);
        r->base = keep.base;
        r->threads = keep.threads;
    }
    flat_t flat = {0};
    int do_flat = on[1] && on[3];
    if (do_flat) {
        if (!json) fprintf(stderr, "bench perf: flatness, base10 and base100 interleaved...\n");
        if (flatness(snap, quick, &flat)) {
            json_decref(snap);
            return 1;
        }
    }
    scal_t sc = {0};
    int do_scal = on[3] && on[5] && threads > 1;
    if (do_scal) {
        if (!json) fprintf(stderr, "bench perf: thread scaling, base100 on 1 and %d threads interleaved...\n", threads);
        if (scaling(snap, quick, threads, &sc)) {
            json_decref(snap);
            return 1;
        }
    }
    json_decref(snap);
    double fit_ms = 0, cached_ms = 0;
    if (creation(&fit_ms, &cached_ms)) return 1;
    if (json) {
        json_t *cases = json_array();
        for (int q = 0; q < NRES; q++) {
            result *r = &res[q];
            if (!on[q]) continue;
            json_array_append_new(
                cases, json_pack("{s:s, s:i, s:f, s:i, s:I, s:I, s:I, s:I, s:f, s:f, s:f, s:f, s:f, s:f, s:f, s:f, s:f, s:f, s:f, s:f}", "case",
                                 r->name, "threads", r->threads, "base_cd", r->base, "cells", r->cells, "pairs_per_step", (json_int_t)r->pairs,
                                 "steps", (json_int_t)r->steps, "nlist_builds", (json_int_t)r->builds, "nlist_repairs", (json_int_t)r->repairs, "hours", r->hours, "wall_s", r->wall, "cpu_s", r->cpu,
                                 "cell_steps_per_cpu_s", r->cell_steps_per_cpu_s, "wall_s_per_day",
                                 r->per_day, "cell_steps_per_s", r->cell_steps_per_s, "peak_rss_bytes", r->peak_rss,
                                 "run_rss_bytes", r->run_rss, "sim_memory_bytes", r->sim_mem, "peak_rss_per_cell",
                                 r->cells ? r->peak_rss / r->cells : 0, "run_rss_per_cell", r->cells ? r->run_rss / r->cells : 0,
                                 "sim_memory_per_cell", r->cells ? r->sim_mem / r->cells : 0));
        }
        /* Thread scaling: base40 and base100, threads 1 and N (when both ran). */
        json_t *scal = json_array();
        for (int q = 0; q < 2; q++) {
            const result *a = &res[2 + q], *b = &res[4 + q];
            if (!on[2 + q] || !on[4 + q]) continue;
            json_array_append_new(scal, json_pack("{s:s, s:i, s:i, s:f, s:f, s:f}", "case", a->name, "cells", b->cells,
                                                  "threads", b->threads, "wall_s_1", a->wall, "wall_s_n", b->wall,
                                                  "speedup", b->wall > 0 ? a->wall / b->wall : 0));
        }
        json_t *o = json_pack("{s:s, s:b, s:i, s:o, s:o}", "benchmark", "perf", "quick", quick, "threads", threads, "cases",
                              cases, "thread_scaling", scal);
        if (do_scal)
            json_object_set_new(o, "thread_scaling_interleaved",
                                json_pack("{s:s, s:i, s:i, s:i, s:f, s:f, s:f, s:f}", "case", "base100", "cells", sc.cells,
                                          "threads", sc.threads, "rounds", sc.rounds, "speedup", sc.speedup,
                                          "speedup_median", sc.rmed, "speedup_min", sc.rmin, "speedup_max", sc.rmax));
        if (do_flat)
            json_object_set_new(o, "flatness",
                                json_pack("{s:i, s:f, s:f, s:f, s:f, s:f, s:f, s:f}", "rounds", flat.rounds,
                                          "base10_cell_steps_per_s", flat.cs10, "base100_cell_steps_per_s", flat.cs100,
                                          "ratio", flat.ratio, "ratio_median", flat.rmed, "ratio_min", flat.rmin,
                                          "ratio_max", flat.rmax, "ratio_of_best_rounds", flat.rbest));
        json_object_set_new(o, "creation", json_pack("{s:s, s:f, s:f}", "scene", "paper-base (100 cells), a law not fitted before",
                                                     "first_ms", fit_ms, "cached_law_ms", cached_ms));
        char *txt = json_dumps(o, JSON_INDENT(2) | JSON_REAL_PRECISION(6));
        printf("%s\n", txt);
        free(txt);
        json_decref(o);
    } else {
        printf("%-12s %3s %6s %8s %9s %7s %6s %6s %8s %7s %10s %11s %8s %10s %10s %10s\n", "case", "thr", "base", "cells", "pairs", "steps",
               "builds", "repair", "wall_s", "cpu_s", "s/sim-day", "Mcellstep/s", "/cpu-s", "peakB/cell", "rssB/cell", "simB/cell");
        for (int q = 0; q < NRES; q++) {
            result *r = &res[q];
            if (!on[q]) continue;
            printf("%-12s %3d %6.0f %8d %9ld %7ld %6ld %6ld %8.2f %7.2f %10.2f %11.3f %8.3f %10.0f %10.0f %10.0f\n", r->name, r->threads,
                   r->base, r->cells, r->pairs, r->steps, r->builds, r->repairs, r->wall, r->cpu, r->per_day, r->cell_steps_per_s / 1e6,
                   r->cell_steps_per_cpu_s / 1e6, r->cells ? r->peak_rss / r->cells : 0,
                   r->cells ? r->run_rss / r->cells : 0, r->cells ? r->sim_mem / r->cells : 0);
        }
        if ((on[2] && on[4]) || (on[3] && on[5]))
            printf("\nthread scaling (threads >= 2: the same cells for any count):\n%-8s %8s %10s %10s %8s\n", "case", "cells",
                   "wall_s 1", "wall_s N", "speed-up");
        for (int q = 0; q < 2; q++) {
            const result *a = &res[2 + q], *b = &res[4 + q];
            if (!on[2 + q] || !on[4 + q]) continue;
            char nn[24];
            snprintf(nn, sizeof nn, "%d", b->threads);
            printf("%-8s %8d %10.2f %8.2f@%s %8.2f\n", a->name, b->cells, a->wall, b->wall, nn,
                   b->wall > 0 ? a->wall / b->wall : 0);
        }
        if (do_scal)
            printf("\nthread scaling, base100 (%d cells) on 1 and %d threads interleaved in %d rounds: %.2fx (rounds: "
                   "median %.2fx, %.2f .. %.2f)\n",
                   sc.cells, sc.threads, sc.rounds, sc.speedup, sc.rmed, sc.rmin, sc.rmax);
        if (do_flat)
            printf("\nflatness, base10 and base100 interleaved in %d rounds: %.3f and %.3f M cell-steps/s, cost per "
                   "cell-step %.3fx (rounds: median %.3fx, %.3f .. %.3f; best round over best round %.3fx)\n",
                   flat.rounds, flat.cs10 / 1e6, flat.cs100 / 1e6, flat.ratio, flat.rmed, flat.rmin, flat.rmax, flat.rbest);
        printf("\ncreation of a simulation (paper-base, 100 cells): %.2f ms with a pair law not fitted before, %.3f ms "
               "with one fitted before (the process's table cache; median of %d)\n",
               fit_ms, cached_ms, CREATE_REPEATS);
    }
    return 0;
}
