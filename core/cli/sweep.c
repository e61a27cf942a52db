/* sweep.c -- `stratum sweep` and `stratum beta`: seeds in parallel and the
 * steady-state estimate beta of MODEL.md (core/beta.c, stratum/analysis.h).
 *
 *   stratum sweep SCENE --seeds N [--first-seed S] [--threads T] [--set path=value]...
 *                 [--vary path=v1,v2,...]... [--vary-fill path=v1,v2,...]...
 *                 [--fill-snapshot-dir DIR] [--bootstrap B] [--boot-seed S]
 *                 [--interval] [--json] [--out FILE] [--progress | --quiet]
 *   stratum beta FILE... [--t0 T] [--bootstrap B] [--boot-seed S] [--interval] [--json]
 *
 * The design is the paper's: each seed fills once (the scene's first phase),
 * then every --vary parameter set is forked from that filled state with
 * st_sim_from_snapshot(snapshot, overrides) and run to the protocol's end.
 * --vary-fill parameters (e.g. division.spring_length, "part of the fill")
 * change the fill itself: one fill per seed and value. Each simulation is
 * independent and deterministic, so the results do not depend on --threads.
 *
 * Compiled a second time with -DST_MPI (build/stratum-mpi, core/cli/mpi_main.c)
 * the same sweep runs on MPI ranks: each rank runs the fills i (seed-major
 * index) with i % nranks == rank and all their forks on its own threads, and
 * rank 0 gathers every run's series as JSON text before the one report. The
 * hooks are the #ifdef ST_MPI blocks; without ST_MPI nothing changes.
 */
#include <errno.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <gsl/gsl_errno.h>

#include "cli.h"
#include "stratum/analysis.h"
#ifdef ST_MPI
#include "mpi_cli.h"
#endif

enum { MAX_SEEDS = 1000000, MAX_THREADS = 4096 }; /* --seeds, --threads */

/* ----- reporting (shared by sweep and beta) --------------------------------- */

static void fmt_num(char *b, size_t n, const char *f, double x) {
    if (isfinite(x)) snprintf(b, n, f, x);
    else snprintf(b, n, "-");
}

static void print_report(FILE *f, const char *label, const st_beta_report *r, int nfailed) {
    const st_beta_ls *L = &r->least_squares;
    const st_beta_surv *S = &r->survival;
    char a[32], b[32], c[32], d[32], e[32], g[32], h[32], i[32];
    fprintf(f, "%s\n", label);
    fprintf(f, "  %d seed%s%s, %d samples over %.6g h after release; mean m(0) = %.2f, m(T) = %.2f, loss %.1f%%\n",
            r->nseeds, r->nseeds == 1 ? "" : "s", nfailed ? " (failed seeds excluded)" : "", r->nt, r->t_span, r->m0, r->mT, 100 * r->mean_loss);
    fmt_num(a, sizeof a, "%.2f", L->beta);
    fmt_num(b, sizeof b, "%.2f", L->beta_boot.se);
    fmt_num(c, sizeof c, "%.2f", L->beta_boot.lo);
    fmt_num(d, sizeof d, "%.2f", L->beta_boot.hi);
    fmt_num(e, sizeof e, "%.3f", L->beta_fraction);
    fmt_num(g, sizeof g, "%.3g", L->lambda);
    fmt_num(h, sizeof h, "%.2g", L->lambda_boot.se);
    fprintf(f, "  least squares  rule %-13s beta = %s +- %s cells [%s, %s] = %s of m(0); lambda = %s +- %s /h\n",
            st_beta_rule_name(L->rule), a, b, c, d, e, g, h);
    fmt_num(a, sizeof a, "%.3g", L->fit.rms);
    fprintf(f, "                 fit: %s after %d iterations, rms residual %s cells; bootstrap rules %d least_squares, %d mean_final, %d failed\n",
            gsl_strerror(L->fit.status), L->fit.iterations, a, L->boot_least_squares, L->boot_mean_final, L->boot_failed);
    fmt_num(a, sizeof a, "%.3f", S->beta);
    fmt_num(b, sizeof b, "%.3f", S->beta_boot.se);
    fmt_num(c, sizeof c, "%.3f", S->beta_boot.lo);
    fmt_num(d, sizeof d, "%.3f", S->beta_boot.hi);
    fmt_num(e, sizeof e, "%.1f", S->beta_count);
    fmt_num(g, sizeof g, "%.3g", S->lambda);
    fmt_num(h, sizeof h, "%.2g", S->lambda_boot.se);
    fmt_num(i, sizeof i, "%.1f", S->loglik);
    fprintf(f, "  survival       rule %-13s beta = %s +- %s [%s, %s] (%s cells); lambda = %s +- %s /h\n", "survival", a, b,
            c, d, e, g, h);
    fprintf(f, "                 MLE: %s after %d iterations, log L %s; %ld cells, %ld lost, %ld survive; %d bootstrap failed\n",
            S->status, S->iterations, i, S->cells, S->losses, S->survivors, S->boot_failed);
    char nb[4][ST_BETA_NOTE_LEN];
    for (int k = 0, m = st_beta_notes(r, nb); k < m; k++) fprintf(f, "  note: %s\n", nb[k]);
}

/* The options shared by sweep and beta: 1 when a is one (taken), 0 when not,
 * -1 after a message naming it (a bad or missing value). */
static int parse_beta_opt(const char *a, int argc, char **argv, int *i, st_beta_options *o) {
    int boot = !strcmp(a, "--bootstrap"), seed = !strcmp(a, "--boot-seed");
    if ((boot || seed) && *i + 1 >= argc) {
        fprintf(stderr, "stratum: %s needs a value\n", a);
        return -1;
    }
    if (boot) {
        long long v;
        if (cli_parse_int(a, argv[++*i], 0, 1000000, &v)) return -1;
        o->bootstrap = (int)v;
        return 1;
    }
    if (seed) {
        unsigned long long v;
        if (cli_parse_uint(a, argv[++*i], ULONG_MAX, &v)) return -1;
        o->rng_seed = (unsigned long)v;
        return 1;
    }
    if (!strcmp(a, "--interval")) {
        o->interval_censored = 1;
        return 1;
    }
    return 0;
}

/* ----- sweep state ---------------------------------------------------------- */

typedef struct {
    double *t, *p; /* Samples at t >= t_release, t relative to the release. */
    int n;
    st_status status;
    char message[700];
    double wall;
} run_result;

typedef struct {
    /* Inputs (read-only while the workers run). */
    char *scene_str;         /* The base scene (after --set), serialised. */
    char **fill_str;         /* F fill-override objects, serialised. */
    char **over_str;         /* R fork-override objects, serialised. */
    int F, R, nseeds;
    long long first_seed;
    double t_rel, t_end;
    int direct;              /* R == 1 with no overrides: run straight through. */
    const char *snap_dir;
    /* Work. */
    pthread_mutex_t mu;
    pthread_cond_t cv;
    int next_fill, fills_running, fills_done, runs_done, runs_total, stop;
    char **snap;             /* [seed * F + f]: the filled state, serialised. */
    int *next_r, *left;      /* Per fill: next fork to hand out, forks still running or queued. */
    int *ready;              /* Fill indices with forks to hand out, in completion order. */
    int nready;
    run_result *res;         /* [(f * R + r) * nseeds + seed]. */
    double hours_done, hours_total;
    int reused;              /* Fill snapshots taken from snap_dir. */
    char note[1024];         /* First non-fatal note (e.g. a snapshot that could not be written). */
#ifdef ST_MPI
    int rank, nranks;        /* This rank runs the fills i with i % nranks == rank. */
#endif
} sweep;

static void add_hours(sweep *w, double h) {
    pthread_mutex_lock(&w->mu);
    w->hours_done += h;
    pthread_mutex_unlock(&w->mu);
}

/* Advance to t_target in chunks, counting progress. */
static st_status advance(sweep *w, st_sim *s, double t_target, st_error *err) {
    st_status rc = ST_OK;
    while (!st_sim_finished(s) && st_sim_time(s) < t_target - 1e-9) {
        double t0 = st_sim_time(s), left = (t_target - t0) / st_sim_dt(s);
        long chunk = left < 240 ? (long)ceil(left - 1e-9) : 240, done = 0;
        if (chunk < 1) chunk = 1;
        rc = st_sim_step(s, chunk, &done, err);
        add_hours(w, st_sim_time(s) - t0);
        if (rc || done == 0) break;
    }
    return rc;
}

static int attached_prolif_now(const st_sim *s) {
    json_t *l = st_sim_stats_latest(s);
    int v = (int)json_integer_value(json_object_get(l, "attached_prolif"));
    json_decref(l);
    return v;
}

/* Run sim to the end and collect the attached proliferative series after the
 * release (p_rel is the count at the fork, used if no sample falls on it). */
static void finish_run(sweep *w, st_sim *s, int p_rel, run_result *out, double wall0) {
    st_error err = {0};
    out->status = advance(w, s, w->t_end, &err);
    if (out->status) snprintf(out->message, sizeof out->message, "%s at t = %.6g h: %s", st_status_name(out->status),
                              st_sim_time(s), err.message);
    json_t *st = st_sim_stats_json(s, -INFINITY);
    json_t *series = json_object_get(st, "series");
    json_t *ts = json_object_get(series, "t"), *ap = json_object_get(series, "attached_prolif");
    size_t n = json_array_size(ts);
    out->t = malloc(sizeof(double) * (n + 1));
    out->p = malloc(sizeof(double) * (n + 1));
    out->n = 0;
    if (out->t && out->p) {
        for (size_t k = 0; k < n; k++) {
            double t = json_number_value(json_array_get(ts, k));
            if (t < w->t_rel - 1e-6) continue;
            if (out->n == 0 && t > w->t_rel + 1e-6) {
                out->t[0] = 0;
                out->p[0] = p_rel;
                out->n = 1;
            }
            out->t[out->n] = round((t - w->t_rel) * 1e9) / 1e9; /* Drop the summed-dt rounding. */
            out->p[out->n++] = json_number_value(json_array_get(ap, k));
        }
    }
    json_decref(st);
    out->wall = cli_now() - wall0;
}

static void snap_path(const sweep *w, int seed_i, int f, char *buf, size_t n) {
    long long seed = w->first_seed + seed_i;
    if (w->F > 1) snprintf(buf, n, "%s/fill-f%d-seed%lld.json", w->snap_dir, f, seed);
    else snprintf(buf, n, "%s/fill-seed%lld.json", w->snap_dir, seed);
}

static void set_note(sweep *w, const char *fmt, const char *a, const char *b) {
    pthread_mutex_lock(&w->mu);
    if (!w->note[0]) snprintf(w->note, sizeof w->note, fmt, a, b);
    pthread_mutex_unlock(&w->mu);
}

/* A --vary-fill value: for the whole protocol (on the base scene) and over
 * the fill's own setting of it (the first phase's set), while the later
 * phases keep theirs: `--vary-fill pin_prolif=false` fills unpinned, and the
 * release still removes the pin of `pin_prolif=true`. The path is checked
 * as a user's override is (st_scene_override, on a copy). */
static st_status fill_override(json_t *scene, const char *k, json_t *v, st_error *err) {
    json_t *chk = json_deep_copy(scene);
    st_status rc = chk ? st_scene_override(chk, k, v, err) : ST_ERR_NOMEM;
    json_decref(chk);
    if (rc) return rc;
    json_t *set = json_object_get(json_array_get(json_object_get(scene, "phases"), 0), "set");
    if (json_is_object(set)) {
        const size_t kl = strlen(k);
        const char *q;
        json_t *qv;
        void *tmp;
        json_object_foreach_safe(set, tmp, q, qv) /* the fill's own setting of k, or of fields under it */
            if (!strcmp(q, k) || (strlen(q) > kl && !strncmp(q, k, kl) && q[kl] == '.')) json_object_del(set, q);
    }
    return st_scene_set(scene, k, v, err);
}

/* A fill task: build seed's sim (or reuse its snapshot), run to the release,
 * then either run on (direct) or publish the snapshot for the forks. */
static void do_fill(sweep *w, int seed_i, int f) {
    double wall0 = cli_now();
    long long seed = w->first_seed + seed_i;
    st_error err = {0};
    json_t *scene = json_loads(w->scene_str, 0, NULL), *fo = json_loads(w->fill_str[f], 0, NULL);
    const char *k;
    json_t *v;
    st_status orc = ST_OK; /* the fill's values beat the fill phase's own settings (fill_override) */
    json_object_foreach(fo, k, v) if (orc == ST_OK) orc = fill_override(scene, k, v, &err);
    json_decref(fo);
    st_sim *s = orc == ST_OK ? st_sim_new(scene, seed, &err) : NULL;
    json_decref(scene);
    st_status rc = s ? ST_OK : (err.code ? err.code : ST_ERR_INTERNAL);
    char path[4096] = "";
    int reused = 0;
    if (s && w->snap_dir) {
        snap_path(w, seed_i, f, path, sizeof path);
        json_t *old = json_load_file(path, 0, NULL);
        if (old) {
            /* Reuse only a snapshot of this very scene and seed at the release. */
            json_t *want = st_sim_scene_json(s);
            double t = json_number_value(json_object_get(old, "t"));
            if (json_equal(json_object_get(old, "scene"), want) && fabs(t - w->t_rel) < 1e-6) {
                st_error e2 = {0};
                st_sim *r = st_sim_from_snapshot(old, NULL, &e2);
                if (r) {
                    st_sim_free(s);
                    s = r;
                    reused = 1;
                    add_hours(w, w->t_rel);
                }
            } else {
                set_note(w, "note: %s%s does not match this scene and seed; filled again and overwritten", path, "");
            }
            json_decref(want);
            json_decref(old);
        }
    }
    if (s && !reused) rc = advance(w, s, w->t_rel, &err);
    int p_rel = s ? attached_prolif_now(s) : 0;
    char *snap = NULL;
    if (s && rc == ST_OK && (!w->direct || (w->snap_dir && !reused))) {
        json_t *j = st_sim_snapshot(s);
        if (w->snap_dir && !reused && j && cli_write_json(path, j)) set_note(w, "note: cannot write %s%s", path, "");
        if (!w->direct && j) snap = json_dumps(j, JSON_COMPACT | JSON_REAL_PRECISION(17));
        json_decref(j);
    }
    run_result *res0 = &w->res[(size_t)f * w->R * w->nseeds + seed_i];
    if (rc == ST_OK && w->direct) {
        finish_run(w, s, p_rel, res0, wall0);
    } else if (rc || !snap) {
        /* The fill failed: every fork of it fails with the same message. */
        for (int r = 0; r < w->R; r++) {
            run_result *o = &w->res[((size_t)f * w->R + r) * w->nseeds + seed_i];
            o->status = rc ? rc : ST_ERR_NOMEM;
            snprintf(o->message, sizeof o->message, "fill (seed %lld) %s at t = %.6g h: %s", seed,
                     st_status_name(o->status), s ? st_sim_time(s) : 0.0, rc ? err.message : "out of memory");
        }
    }
    st_sim_free(s);
    pthread_mutex_lock(&w->mu);
    w->fills_running--;
    w->fills_done++;
    w->reused += reused;
    int fi = seed_i * w->F + f;
    if (w->direct || rc || !snap) {
        w->runs_done += w->direct ? 1 : w->R;
        if (!w->direct) w->hours_done += w->R * (w->t_end - w->t_rel);
        else if (rc) w->hours_done += w->t_end - w->t_rel;
        free(snap);
    } else {
        w->snap[fi] = snap;
        w->next_r[fi] = 0;
        w->left[fi] = w->R;
        w->ready[w->nready++] = fi;
    }
    pthread_cond_broadcast(&w->cv);
    pthread_mutex_unlock(&w->mu);
}

/* A fork: restore the filled state with the set's overrides, run to the end. */
static void do_fork(sweep *w, int fi, int r, const char *snap_str) {
    double wall0 = cli_now();
    int seed_i = fi / w->F, f = fi % w->F;
    run_result *o = &w->res[((size_t)f * w->R + r) * w->nseeds + seed_i];
    st_error err = {0};
    json_t *snap = json_loads(snap_str, 0, NULL), *ov = json_loads(w->over_str[r], 0, NULL);
    st_sim *s = snap ? st_sim_from_snapshot(snap, json_object_size(ov) ? ov : NULL, &err) : NULL;
    json_decref(snap);
    json_decref(ov);
    if (!s) {
        o->status = err.code ? err.code : ST_ERR_NOMEM;
        snprintf(o->message, sizeof o->message, "fork: %s", err.message);
        add_hours(w, w->t_end - w->t_rel);
        return;
    }
    finish_run(w, s, attached_prolif_now(s), o, wall0);
    st_sim_free(s);
}

static void *worker(void *arg) {
    sweep *w = arg;
    pthread_mutex_lock(&w->mu);
    for (;;) {
        if (w->stop) break;
        if (w->nready > 0) { /* Forks first: they free the snapshots. */
            int fi = w->ready[0], r = w->next_r[fi]++;
            if (w->next_r[fi] == w->R) {
                memmove(w->ready, w->ready + 1, sizeof(int) * (size_t)(w->nready - 1));
                w->nready--;
            }
            char *snap = w->snap[fi];
            pthread_mutex_unlock(&w->mu);
            do_fork(w, fi, r, snap);
            pthread_mutex_lock(&w->mu);
            w->runs_done++;
            if (--w->left[fi] == 0) {
                free(w->snap[fi]);
                w->snap[fi] = NULL;
            }
            pthread_cond_broadcast(&w->cv);
            continue;
        }
        if (w->next_fill < w->nseeds * w->F) {
            int task = w->next_fill++;
#ifdef ST_MPI
            if (task % w->nranks != w->rank) continue; /* Another rank's fill. */
#endif
            w->fills_running++;
            pthread_mutex_unlock(&w->mu);
            /* Fill order: seed-major, so early seeds finish all their sets first. */
            do_fill(w, task / w->F, task % w->F);
            pthread_mutex_lock(&w->mu);
            continue;
        }
        if (w->fills_running > 0) {
            pthread_cond_wait(&w->cv, &w->mu);
            continue;
        }
        break;
    }
    pthread_cond_broadcast(&w->cv);
    pthread_mutex_unlock(&w->mu);
    return NULL;
}

/* ----- parameter sets ------------------------------------------------------- */

typedef struct {
    char path[256];
    json_t *values; /* array */
} vary_t;

/* path=v1,v2,... into v; -1 (with the reason in why) for no path, no value
 * or an empty one ("50,,0": not silently two values). */
static int parse_vary(const char *arg, vary_t *v, const char **why) {
    const char *eq = strchr(arg, '=');
    *why = "wants path=v1,v2,...";
    if (!eq || eq == arg || (size_t)(eq - arg) >= sizeof v->path || !eq[1]) return -1;
    snprintf(v->path, sizeof v->path, "%.*s", (int)(eq - arg), arg);
    v->values = json_array();
    for (const char *p = eq + 1;;) {
        const char *c = strchr(p, ',');
        size_t len = c ? (size_t)(c - p) : strlen(p);
        if (!len) {
            *why = "has an empty value in its list";
            json_decref(v->values);
            v->values = NULL;
            return -1;
        }
        char *tok = strndup(p, len);
        json_t *x = tok ? json_loads(tok, JSON_DECODE_ANY, NULL) : NULL;
        if (!x && tok) x = json_string(tok);
        free(tok);
        if (!x || json_array_append_new(v->values, x)) {
            *why = "has a value that is neither JSON nor UTF-8 text";
            json_decref(v->values);
            v->values = NULL;
            return -1;
        }
        if (!c) break;
        p = c + 1;
    }
    return 0;
}

/* The Cartesian product of the vary lists as an array of {"path": value}. */
static json_t *product(const vary_t *v, int n) {
    json_t *out = json_array();
    json_array_append_new(out, json_object());
    for (int i = 0; i < n; i++) {
        json_t *next = json_array();
        size_t a, b;
        json_t *o, *x;
        json_array_foreach(out, a, o) json_array_foreach(v[i].values, b, x) {
            json_t *c = json_deep_copy(o);
            json_object_set(c, v[i].path, x);
            json_array_append_new(next, c);
        }
        json_decref(out);
        out = next;
    }
    return out;
}

static void label_of(json_t *fill, json_t *over, char *buf, size_t n) {
    size_t len = 0;
    buf[0] = 0;
    json_t *parts[2] = {fill, over};
    for (int p = 0; p < 2; p++) {
        const char *k;
        json_t *v;
        json_object_foreach(parts[p], k, v) {
            char *vs = json_dumps(v, JSON_ENCODE_ANY | JSON_COMPACT);
            len += snprintf(buf + len, len < n ? n - len : 0, "%s%s=%s", len ? " " : "", k, vs ? vs : "?");
            free(vs);
        }
    }
    if (!buf[0]) snprintf(buf, n, "(base scene)");
}

#ifdef ST_MPI
/* ----- MPI: this rank's share of the fills, and the gather to rank 0 --------- */

/* Count this rank's fills and their runs: the wait, the thread cap and the
 * progress use them (w->runs_total is the global count again after the gather). */
static void mpi_share(sweep *w, int *nfill) {
    w->rank = cli_mpi_rank();
    w->nranks = cli_mpi_size();
    int mine = (*nfill - w->rank + w->nranks - 1) / w->nranks;
    *nfill = mine;
    w->runs_total = mine * w->R;
    w->hours_total = mine * w->t_rel + (double)w->runs_total * (w->t_end - w->t_rel);
}

static json_t *mpi_str(const char *s) {
    json_t *j = json_string(s);
    return j ? j : json_string("(not UTF-8)");
}

/* This rank's runs (those of its fills), its reused fills and its note, as JSON
 * text; the doubles are written with 17 digits, so they read back bit for bit. */
static char *mpi_results_text(const sweep *w) {
    json_t *runs = json_array();
    for (int fi = w->rank; fi < w->nseeds * w->F; fi += w->nranks)
        for (int r = 0; r < w->R; r++) {
            size_t i = ((size_t)(fi % w->F) * w->R + r) * w->nseeds + fi / w->F;
            const run_result *o = &w->res[i];
            json_t *t = json_array(), *p = json_array();
            for (int k = 0; k < o->n; k++) {
                json_array_append_new(t, json_real(o->t[k]));
                json_array_append_new(p, json_real(o->p[k]));
            }
            json_array_append_new(runs, json_pack("{s:I, s:i, s:o, s:f, s:o, s:o}", "i", (json_int_t)i, "status",
                                                  (int)o->status, "message", mpi_str(o->message), "wall", o->wall,
                                                  "t", t, "p", p));
        }
    json_t *doc = json_pack("{s:i, s:o, s:o}", "reused", w->reused, "note", mpi_str(w->note), "runs", runs);
    char *text = json_dumps(doc, JSON_COMPACT | JSON_REAL_PRECISION(17));
    json_decref(doc);
    return text;
}

/* Rank 0: take another rank's runs into w->res. */
static int mpi_absorb(sweep *w, const char *text) {
    json_t *doc = text ? json_loads(text, 0, NULL) : NULL;
    if (!doc) return -1;
    size_t k, total = (size_t)w->F * w->R * w->nseeds;
    json_t *o;
    w->reused += (int)json_integer_value(json_object_get(doc, "reused"));
    const char *note = json_string_value(json_object_get(doc, "note"));
    if (!w->note[0] && note) snprintf(w->note, sizeof w->note, "%s", note);
    json_array_foreach(json_object_get(doc, "runs"), k, o) {
        json_int_t i = json_integer_value(json_object_get(o, "i"));
        if (i < 0 || (size_t)i >= total) continue;
        run_result *res = &w->res[i];
        json_t *t = json_object_get(o, "t"), *p = json_object_get(o, "p");
        size_t n = json_array_size(t);
        res->status = (st_status)json_integer_value(json_object_get(o, "status"));
        snprintf(res->message, sizeof res->message, "%s", json_string_value(json_object_get(o, "message")) ?: "");
        res->wall = json_number_value(json_object_get(o, "wall"));
        res->t = malloc(sizeof(double) * (n + 1));
        res->p = malloc(sizeof(double) * (n + 1));
        res->n = 0;
        if (!res->t || !res->p || json_array_size(p) != n) continue;
        for (size_t j = 0; j < n; j++) {
            res->t[j] = json_number_value(json_array_get(t, j));
            res->p[j] = json_number_value(json_array_get(p, j));
        }
        res->n = (int)n;
    }
    json_decref(doc);
    return 0;
}

/* Every rank's runs to rank 0 (collective). Returns 1 on the ranks that only
 * send: they are done, rank 0 reports. */
static int mpi_gather(sweep *w) {
    if (w->rank) {
        char *text = mpi_results_text(w);
        cli_mpi_send_text(text ? text : "");
        free(text);
        return 1;
    }
    for (int src = 1; src < w->nranks; src++) {
        char *text = cli_mpi_recv_text(src);
        if (mpi_absorb(w, text))
            fprintf(stderr, "stratum: rank %d sent no readable results; its runs count as failed\n", src);
        free(text);
    }
    w->runs_total = w->F * w->R * w->nseeds;
    return 0;
}
#endif

static void usage_sweep(FILE *f) {
    fputs("usage: stratum sweep SCENE --seeds N [--first-seed S] [--threads T] [--set path=value]...\n"
          "                    [--vary path=v1,v2,...]... [--vary-fill path=v1,v2,...]...\n"
          "                    [--fill-snapshot-dir DIR] [--bootstrap B] [--boot-seed S] [--interval]\n"
          "                    [--json] [--out FILE] [--progress | --quiet]\n"
          "Runs N seeds of SCENE (seeds S..S+N-1, default S = 1), each filled once (the scene's first\n"
          "phase) and forked into every --vary parameter set at the release; fits beta to the attached\n"
          "proliferative cells after the release (docs/analysis.md). --vary-fill changes the fill itself.\n"
          "--fill-snapshot-dir writes each seed's filled state there and reuses a matching one.\n",
          f);
}

int cli_sweep(int argc, char **argv) {
    gsl_set_error_handler_off();
    const char *scene_arg = NULL, *out_path = NULL, *snap_dir = NULL;
    long nseeds = -1, threads = 0;
    long long first = 1;
    int json_out = 0, show = isatty(2);
    st_beta_options bo;
    st_beta_options_init(&bo);
    json_t *sets = json_array();
    vary_t vary[16], vfill[16];
    int nv = 0, nvf = 0;
    for (int i = 0; i < argc; i++) {
        const char *a = argv[i];
        int pr = parse_beta_opt(a, argc, argv, &i, &bo);
        if (pr < 0) {
            json_decref(sets);
            return 2;
        }
        if (pr) continue;
#define NEXT() (i + 1 < argc ? argv[++i] : (fprintf(stderr, "stratum: %s needs a value\n", a), exit(2), ""))
        long long n;
        if (!strcmp(a, "--seeds") || !strcmp(a, "--threads")) {
            if (cli_parse_int(a, NEXT(), 1, a[2] == 's' ? MAX_SEEDS : MAX_THREADS, &n)) {
                json_decref(sets);
                return 2;
            }
            if (a[2] == 's') nseeds = (long)n;
            else threads = (long)n;
        } else if (!strcmp(a, "--first-seed")) {
            if (cli_parse_int(a, NEXT(), 0, LLONG_MAX, &first)) {
                json_decref(sets);
                return 2;
            }
        } else if (!strcmp(a, "--set")) {
            if (cli_push_text(sets, a, NEXT())) {
                json_decref(sets);
                return 2;
            }
        }
        else if (!strcmp(a, "--vary") || !strcmp(a, "--vary-fill")) {
            int fill = !strcmp(a, "--vary-fill");
            vary_t *v = fill ? &vfill[nvf] : &vary[nv];
            const char *arg = NEXT(), *why = "";
            if ((fill ? nvf : nv) >= 16 || parse_vary(arg, v, &why)) {
                if ((fill ? nvf : nv) >= 16) why = "is given more than 16 times";
                fprintf(stderr, "stratum: %s %s: %s (path=v1,v2,..., at most 16 of them)\n", a, arg, why);
                json_decref(sets);
                return 2;
            }
            for (int q = 0; q < nv + nvf; q++) { /* one list per path: a second would replace the first */
                const vary_t *o = q < nv ? &vary[q] : &vfill[q - nv];
                if (!strcmp(o->path, v->path)) {
                    fprintf(stderr, "stratum: %s %s: %s has a list already; give all its values in one\n", a, arg,
                            v->path);
                    json_decref(v->values);
                    json_decref(sets);
                    return 2;
                }
            }
            if (fill) nvf++;
            else nv++;
        } else if (!strcmp(a, "--fill-snapshot-dir")) snap_dir = NEXT();
        else if (!strcmp(a, "--json")) json_out = 1;
        else if (!strcmp(a, "--out")) out_path = NEXT();
        else if (!strcmp(a, "--progress")) show = 1;
        else if (!strcmp(a, "--quiet")) show = 0;
        else if (cli_is_help(a)) {
            usage_sweep(stdout);
            json_decref(sets);
            return 0;
        } else if (cli_is_option(a)) {
            fprintf(stderr, "stratum: sweep: unknown option %s\n", a);
            usage_sweep(stderr);
            json_decref(sets);
            return 2;
        } else if (!scene_arg) scene_arg = a;
        else {
            fprintf(stderr, "stratum: unexpected argument %s\n", a);
            json_decref(sets);
            return 2;
        }
#undef NEXT
    }
    if (!scene_arg || nseeds < 1) {
        usage_sweep(stderr);
        json_decref(sets);
        return 2;
    }
    if (first > LLONG_MAX - (nseeds - 1)) {
        fprintf(stderr, "stratum: --first-seed %lld with --seeds %ld runs past the largest seed (%lld)\n", first,
                nseeds, LLONG_MAX);
        json_decref(sets);
        return 2;
    }
    /* Every output path before any work: a bad one must not cost a sweep. */
    if ((out_path && cli_check_output("--out", out_path)) ||
        (snap_dir && cli_check_output_dir("--fill-snapshot-dir", snap_dir))) {
        json_decref(sets);
        return 2;
    }
    for (int i = 0; i < nv; i++)
        if (!strcmp(vary[i].path, "division.spring_length"))
            fprintf(stderr, "stratum: note: l_d is part of the fill (MODEL.md); --vary changes it only after the "
                            "release; use --vary-fill division.spring_length=... for the paper's design\n");
    if (threads < 1) {
        threads = sysconf(_SC_NPROCESSORS_ONLN);
        if (threads < 1) threads = 1;
    }

    /* The base scene, validated; the release time and the protocol's end. */
    st_error err = {0};
    json_t *scene = cli_load_scene(scene_arg, &err);
    if (!scene) {
        json_decref(sets);
        return cli_fail("scene", &err);
    }
    size_t si;
    json_t *sv;
    json_array_foreach(sets, si, sv) if (st_scene_set_arg(scene, json_string_value(sv), &err)) {
        json_decref(sets);
        json_decref(scene);
        return cli_fail("--set", &err);
    }
    json_t *sets_given = sets; /* for the report (its "set"); not freed on the error returns below (exit) */
    json_t *fills = product(vfill, nvf), *overs = product(vary, nv);
    sweep w;
    memset(&w, 0, sizeof w);
    w.F = (int)json_array_size(fills);
    w.R = (int)json_array_size(overs);
    w.nseeds = (int)nseeds;
    w.first_seed = first;
    w.snap_dir = snap_dir;
    w.direct = w.R == 1 && json_object_size(json_array_get(overs, 0)) == 0;
    /* The seeds' range is the engine's (the scene's "seed"): try the first and the last. */
    st_sim *probe = nseeds > 1 ? st_sim_new(scene, first + nseeds - 1, &err) : NULL;
    if (nseeds > 1 && !probe) {
        if (strcmp(err.field, "seed")) return cli_fail("scene", &err);
        fprintf(stderr, "stratum: --first-seed %lld with --seeds %ld: the last seed, %lld: %s\n", first, nseeds,
                first + nseeds - 1, err.message);
        return 2;
    }
    st_sim_free(probe);
    probe = st_sim_new(scene, first, &err);
    if (!probe) return cli_fail(strcmp(err.field, "seed") ? "scene" : "--first-seed", &err);
    json_t *eff = st_sim_scene_json(probe);
    json_t *phases = json_object_get(eff, "phases");
    w.t_rel = json_array_size(phases) >= 2 ? json_number_value(json_object_get(json_array_get(phases, 0), "hours")) : 0;
    w.t_end = st_sim_end_time(probe);
    json_decref(eff);
    st_sim_free(probe);
    if (!isfinite(w.t_end)) {
        fprintf(stderr, "stratum: the scene has no protocol end; give it phases or hours (--set hours=H)\n");
        return 2;
    }
    /* Validate every parameter set before any long run. */
    for (int f = 0; f < w.F; f++) {
        json_t *sc = json_deep_copy(scene);
        const char *k;
        json_t *v;
        json_object_foreach(json_array_get(fills, f), k, v) if (!err.code) fill_override(sc, k, v, &err);
        st_sim *p = err.code ? NULL : st_sim_new(sc, first, &err);
        json_decref(sc);
        const char *bad = p ? NULL : "--vary-fill";
        for (int r = 0; r < w.R && !w.direct && !bad; r++) {
            json_t *snap = st_sim_snapshot(p);
            st_sim *q = st_sim_from_snapshot(snap, json_array_get(overs, r), &err);
            json_decref(snap);
            if (!q) bad = "--vary";
            st_sim_free(q);
        }
        st_sim_free(p);
        if (bad) {
            json_decref(scene);
            json_decref(fills);
            json_decref(overs);
            for (int i = 0; i < nv; i++) json_decref(vary[i].values);
            for (int i = 0; i < nvf; i++) json_decref(vfill[i].values);
            return cli_fail(bad, &err);
        }
    }
    if (snap_dir && mkdir(snap_dir, 0777) && errno != EEXIST) {
        fprintf(stderr, "stratum: cannot create %s: %s\n", snap_dir, strerror(errno));
        return 1;
    }
#ifdef ST_MPI
    /* Every rank got here (same arguments, same validation); else none runs. */
    if (!cli_mpi_start()) return 1;
#endif
    w.scene_str = json_dumps(scene, JSON_COMPACT | JSON_REAL_PRECISION(17));
    w.fill_str = calloc((size_t)w.F, sizeof(char *));
    w.over_str = calloc((size_t)w.R, sizeof(char *));
    for (int f = 0; f < w.F; f++) w.fill_str[f] = json_dumps(json_array_get(fills, f), JSON_COMPACT | JSON_REAL_PRECISION(17));
    for (int r = 0; r < w.R; r++) w.over_str[r] = json_dumps(json_array_get(overs, r), JSON_COMPACT | JSON_REAL_PRECISION(17));
    int nfill = w.nseeds * w.F;
    w.snap = calloc((size_t)nfill, sizeof(char *));
    w.next_r = calloc((size_t)nfill, sizeof(int));
    w.left = calloc((size_t)nfill, sizeof(int));
    w.ready = calloc((size_t)nfill, sizeof(int));
    w.res = calloc((size_t)w.F * w.R * w.nseeds, sizeof(run_result));
    w.runs_total = w.F * w.R * w.nseeds;
    w.hours_total = nfill * w.t_rel + (double)w.runs_total * (w.t_end - w.t_rel);
#ifdef ST_MPI
    mpi_share(&w, &nfill);
    if (w.rank) show = 0; /* Rank 0 shows its own share's progress. */
    if (show) fprintf(stderr, "sweep: %d MPI ranks; the progress below is rank 0's share: %d fill(s), %d run(s)\n", w.nranks, nfill,
                      w.runs_total);
#endif
    pthread_mutex_init(&w.mu, NULL);
    pthread_cond_init(&w.cv, NULL);
    int tmax = w.direct ? nfill : w.runs_total;
    if (threads > tmax) threads = tmax;
    if (show)
        fprintf(stderr, "sweep: %s, %d seeds from %lld, %d fill set(s) x %d fork set(s), release at t = %g h, end %g h, %ld threads\n",
                scene_arg, w.nseeds, first, w.F, w.R, w.t_rel, w.t_end, threads);

    double wall0 = cli_now();
    pthread_t *th = calloc((size_t)threads, sizeof *th);
    for (long i = 0; i < threads; i++) pthread_create(&th[i], NULL, worker, &w);
    /* Progress: the main thread watches. */
    int tty = isatty(2);
    pthread_mutex_lock(&w.mu);
    while (w.runs_done < w.runs_total) {
        struct timespec ts;
        clock_gettime(CLOCK_REALTIME, &ts);
        ts.tv_nsec += (tty ? 500 : 0) * 1000000L;
        ts.tv_sec += tty ? 0 : 10;
        if (ts.tv_nsec >= 1000000000L) ts.tv_sec++, ts.tv_nsec -= 1000000000L;
        pthread_cond_timedwait(&w.cv, &w.mu, &ts);
        if (show) {
            double el = cli_now() - wall0, frac = w.hours_total > 0 ? w.hours_done / w.hours_total : 0;
            fprintf(stderr, "%ssweep: fills %d/%d, runs %d/%d, %.1f%% of %.0f sim-h, %.0f s elapsed, ~%.0f s left%s",
                    tty ? "\r" : "", w.fills_done, nfill, w.runs_done, w.runs_total, 100 * frac, w.hours_total, el,
                    frac > 0 ? el * (1 - frac) / frac : 0, tty ? "   " : "\n");
        }
    }
    pthread_mutex_unlock(&w.mu);
    for (long i = 0; i < threads; i++) pthread_join(th[i], NULL);
    free(th);
#ifdef ST_MPI
    if (mpi_gather(&w)) return 0; /* Not rank 0: its runs are sent, rank 0 reports. */
#endif
    double wall = cli_now() - wall0;
    if (show && tty) fputc('\n', stderr);
    if (w.note[0]) fprintf(stderr, "stratum: %s\n", w.note);

    /* Analysis per parameter set. */
    json_t *doc = json_object(), *jsets = json_array(), *jseeds = json_array();
    for (int s = 0; s < w.nseeds; s++) json_array_append_new(jseeds, json_integer(first + s));
    json_object_set_new(doc, "stratum", json_string(ST_VERSION));
    json_object_set_new(doc, "command", json_string("sweep"));
    json_object_set_new(doc, "scene", json_string(scene_arg));
    json_object_set_new(doc, "set", sets_given); /* the --set overrides the base scene ran with, as given */
    json_object_set_new(doc, "seeds", jseeds);
    json_object_set_new(doc, "t_release", json_real(w.t_rel));
    json_object_set_new(doc, "t_end", json_real(w.t_end));
    json_object_set_new(doc, "threads", json_integer(threads));
    json_object_set_new(doc, "wall_s", json_real(wall));
    json_object_set_new(doc, "fills_reused", json_integer(w.reused));
    json_object_set_new(doc, "series_field", json_string("attached_prolif"));
    int code = 0, nfailed_all = 0;
    if (!json_out) {
        printf("stratum sweep %s: %d seeds (%lld..%lld), release at t = %g h, end %g h; %d parameter set(s); %ld threads, %.1f s wall\n",
               scene_arg, w.nseeds, first, first + w.nseeds - 1, w.t_rel, w.t_end, w.F * w.R, threads, wall);
        size_t gi;
        json_t *gv;
        json_array_foreach(sets_given, gi, gv) printf("  --set %s\n", json_string_value(gv));
        putchar('\n');
    }
    for (int f = 0; f < w.F; f++)
        for (int r = 0; r < w.R; r++) {
            int set = f * w.R + r;
            json_t *fo = json_array_get(fills, f), *ov = json_array_get(overs, r);
            char label[1024];
            label_of(fo, ov, label, sizeof label);
            json_t *js = json_pack("{s:i, s:s, s:O, s:O}", "index", set, "label", label, "fill_set", fo, "set", ov);
            /* Seeds that ran to the end, on the common (shortest) grid. */
            int nt = -1, nok = 0;
            json_t *failed = json_array(), *okseeds = json_array();
            for (int s = 0; s < w.nseeds; s++) {
                run_result *o = &w.res[(size_t)set * w.nseeds + s];
                if (o->status || o->n == 0) {
                    json_array_append_new(failed, json_pack("{s:I, s:s, s:s}", "seed", (json_int_t)(first + s), "status",
                                                            st_status_name(o->status ? o->status : ST_ERR_INTERNAL),
                                                            "message", o->message[0] ? o->message : "no samples"));
                    continue;
                }
                if (nt < 0 || o->n < nt) nt = o->n;
                nok++;
                json_array_append_new(okseeds, json_integer(first + s));
            }
            nfailed_all += w.nseeds - nok;
            json_object_set_new(js, "seeds", okseeds);
            json_object_set_new(js, "failed", failed);
            st_beta_series ser;
            memset(&ser, 0, sizeof ser);
            json_t *jt = json_array(), *jp = json_array();
            if (nok > 0 && st_beta_series_alloc(&ser, nok, nt, &err) == ST_OK) {
                int j = 0;
                for (int s = 0; s < w.nseeds; s++) {
                    run_result *o = &w.res[(size_t)set * w.nseeds + s];
                    if (o->status || o->n == 0) continue;
                    json_t *row = json_array();
                    for (int k = 0; k < nt; k++) {
                        if (j == 0) {
                            ser.t[k] = o->t[k];
                            json_array_append_new(jt, json_real(o->t[k]));
                        }
                        ser.p[(size_t)j * nt + k] = o->p[k];
                        json_array_append_new(row, json_integer((json_int_t)lround(o->p[k])));
                    }
                    json_array_append_new(jp, row);
                    j++;
                }
            }
            st_beta_report rep;
            st_error be = {0};
            int ok = nok > 0 && st_beta_estimate(&ser, &bo, &rep, &be) == ST_OK;
            if (ok) json_object_set_new(js, "beta", st_beta_report_json(&rep));
            else {
                json_object_set_new(js, "beta", json_null());
                json_object_set_new(js, "error", json_string(nok ? be.message : "every seed failed"));
                code = 1;
            }
            if (!json_out) {
                char hdr[1200];
                snprintf(hdr, sizeof hdr, "[%d] %s", set, label);
                if (ok) print_report(stdout, hdr, &rep, w.nseeds - nok);
                else printf("%s\n  no estimate: %s\n", hdr, nok ? be.message : "every seed failed");
                size_t fi;
                json_t *fv;
                json_array_foreach(failed, fi, fv) printf("  seed %lld failed: %s\n",
                                                          (long long)json_integer_value(json_object_get(fv, "seed")),
                                                          json_string_value(json_object_get(fv, "message")));
                printf("\n");
            }
            json_object_set_new(js, "t", jt);
            json_object_set_new(js, "series", jp);
            st_beta_series_free(&ser);
            json_array_append_new(jsets, js);
        }
    json_object_set_new(doc, "failed_runs", json_integer(nfailed_all));
    json_object_set_new(doc, "sets", jsets);
    if (out_path) {
        json_t *full = json_deep_copy(doc);
        json_object_set(full, "base_scene", scene);
        if (cli_write_json(out_path, full)) code = 1;
        json_decref(full);
    }
    if (json_out) {
        size_t i;
        json_t *js;
        json_array_foreach(jsets, i, js) {
            json_object_del(js, "t");
            json_object_del(js, "series");
        }
        char *s = json_dumps(doc, JSON_INDENT(2) | JSON_REAL_PRECISION(17));
        puts(s);
        free(s);
    }
    if (nfailed_all && !code) fprintf(stderr, "stratum: %d run(s) failed; their seeds are excluded (see \"failed\")\n", nfailed_all);
    json_decref(doc);
    json_decref(scene);
    json_decref(fills);
    json_decref(overs);
    for (int i = 0; i < nv; i++) json_decref(vary[i].values);
    for (int i = 0; i < nvf; i++) json_decref(vfill[i].values);
    for (int i = 0; i < w.runs_total; i++) {
        free(w.res[i].t);
        free(w.res[i].p);
    }
    for (int f = 0; f < w.F; f++) free(w.fill_str[f]);
    for (int r = 0; r < w.R; r++) free(w.over_str[r]);
    free(w.fill_str);
    free(w.over_str);
    free(w.scene_str);
    free(w.snap);
    free(w.next_r);
    free(w.left);
    free(w.ready);
    free(w.res);
    pthread_mutex_destroy(&w.mu);
    pthread_cond_destroy(&w.cv);
    return code;
}

/* ----- beta ----------------------------------------------------------------- */

int cli_beta(int argc, char **argv) {
    gsl_set_error_handler_off();
    st_beta_options bo;
    st_beta_options_init(&bo);
    int json_out = 0, nfiles = 0, code = 0;
    double t0 = -INFINITY;
    const char *files[256];
    for (int i = 0; i < argc; i++) {
        const char *a = argv[i];
        int pr = parse_beta_opt(a, argc, argv, &i, &bo);
        if (pr < 0) return 2;
        if (pr) continue;
        if (!strcmp(a, "--json")) json_out = 1;
        else if (!strcmp(a, "--t0")) {
            if (i + 1 >= argc) {
                fprintf(stderr, "stratum: --t0 needs a value\n");
                return 2;
            }
            if (cli_parse_num(a, argv[++i], -DBL_MAX, DBL_MAX, 0, &t0)) return 2;
        } else if (cli_is_help(a) || cli_is_option(a)) {
            FILE *f = cli_is_help(a) ? stdout : stderr;
            if (f == stderr) fprintf(stderr, "stratum: beta: unknown option %s\n", a);
            fputs("usage: stratum beta FILE... [--t0 T] [--bootstrap B] [--boot-seed S] [--interval] [--json]\n"
                  "FILE is the --out JSON of `stratum sweep` (every parameter set is fitted) or\n"
                  "{\"t\": [...], \"series\": [[...per seed...], ...]} with t in hours after the release;\n"
                  "--t0 drops samples before T (t is then taken relative to the first kept sample).\n",
                  f);
            return f == stdout ? 0 : 2;
        } else if (nfiles < 256) files[nfiles++] = a;
        else {
            fprintf(stderr, "stratum: beta: at most 256 FILEs, got more (%s)\n", a);
            return 2;
        }
    }
    if (!nfiles) {
        fprintf(stderr, "stratum: beta needs at least one FILE (see stratum beta --help)\n");
        return 2;
    }
    json_t *all = json_array();
    for (int fi = 0; fi < nfiles; fi++) {
        json_error_t je;
        json_t *doc = json_load_file(files[fi], 0, &je);
        if (!doc) {
            fprintf(stderr, "stratum: %s: line %d: %s\n", files[fi], je.line, je.text);
            code = 2;
            continue;
        }
        json_t *sets = json_object_get(doc, "sets");
        int nsets = json_is_array(sets) ? (int)json_array_size(sets) : 1;
        for (int k = 0; k < nsets; k++) {
            json_t *src = json_is_array(sets) ? json_array_get(sets, (size_t)k) : doc;
            const char *lab = json_string_value(json_object_get(src, "label"));
            char label[1200];
            if (json_is_array(sets)) snprintf(label, sizeof label, "%s [%d] %s", files[fi], k, lab ? lab : "");
            else snprintf(label, sizeof label, "%s", files[fi]);
            st_beta_series ser;
            st_beta_report rep;
            st_error e = {0};
            json_t *out = json_pack("{s:s, s:i}", "file", files[fi], "index", k);
            if (lab) json_object_set_new(out, "label", json_string(lab));
            /* What the series came from, as the sweep's report said it: the scene, and the set's seeds and
             * overrides (a plain {t, series} document has none of them). */
            if (json_is_array(sets)) {
                json_t *sc = json_object_get(doc, "scene"), *ss = json_object_get(doc, "set");
                if (json_is_string(sc)) json_object_set(out, "scene", sc);
                if (ss) json_object_set(out, "sweep_set", ss); /* the sweep's --set, for every set */
                static const char *keep[] = {"seeds", "set", "fill_set"};
                for (size_t q = 0; q < sizeof keep / sizeof keep[0]; q++) {
                    json_t *v = json_object_get(src, keep[q]);
                    if (v) json_object_set(out, keep[q], v);
                }
            }
            if (st_analysis_series_from_json(src, t0, &ser, &e) || st_beta_estimate(&ser, &bo, &rep, &e)) {
                if (!e.field[0]) fprintf(stderr, "stratum: %s: %s\n", label, e.message);
                else if (t0 > -INFINITY && !strcmp(e.field, "t")) /* the samples --t0 kept */
                    fprintf(stderr, "stratum: %s: %s [field: t, from --t0 %g]\n", label, e.message, t0);
                else fprintf(stderr, "stratum: %s: %s [field: %s]\n", label, e.message, e.field);
                json_object_set_new(out, "error", json_string(e.message));
                code = code ? code : 1;
            } else {
                json_object_set_new(out, "beta", st_beta_report_json(&rep));
                if (!json_out) {
                    print_report(stdout, label, &rep, 0);
                    putchar('\n');
                }
            }
            st_beta_series_free(&ser);
            json_array_append_new(all, out);
        }
        json_decref(doc);
    }
    if (json_out) {
        json_t *d = json_pack("{s:s, s:o}", "stratum", ST_VERSION, "results", all);
        char *s = json_dumps(d, JSON_INDENT(2) | JSON_REAL_PRECISION(17));
        puts(s);
        free(s);
        json_decref(d);
    } else json_decref(all);
    return code;
}
