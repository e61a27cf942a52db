/* numbench.c -- the work-precision report of NUMERICS.md, as a core function
 * so the command line (`stratum bench numerics`) and the daemon can share it.
 *
 * Cases (each from a preset, or the caller's scene as the only case):
 *   events-off  preset "mechanics": the packed tissue of the 21-day fill with
 *               cell cycle, sloughing and membrane off, `hours` (12; 2 with
 *               quick) h. There
 *               are no events, so bs23/sdirk2 get an event step of 0.25 h that
 *               only bounds their sub-steps; euler's step is its dt.
 *   membrane    preset "mechanics-membrane": the same with the membrane
 *               projection at every event step (jiggle 0, so the error is the
 *               integrator's, not the random re-placement's). The event step is
 *               1/120 h for bs23/sdirk2; euler at dt = 1/120/m projects every
 *               (shorter) step, as a user running euler at that dt would.
 * rkc (RKC2) and ros2 (Rosenbrock-W) get the same event steps as bs23/sdirk2;
 * ros2 rows also carry their linear solves and CG iterations.
 * Timing: every run is repeated `repeats` times (3; 1 with quick) and the
 * median wall time is reported with the min and max (the machine is shared;
 * the runs are deterministic, and a repeat that differs is flagged). The
 * repeats go round-robin over the rows (every row once, then every row again),
 * so that a machine whose speed drifts over minutes slows all methods alike
 * rather than the ones that happened to run during a slow spell. The
 * statistics sampler is off inside the timed span (stats.interval beyond its
 * end), so neither the Gershgorin bound nor the power-iteration estimate of a
 * sample is charged to a method.
 * The reference is bs23 at tol 1e-9 (1e-8 with quick). Errors are per-cell
 * minimum-image distances to the reference at the end (RMS and max, CD). The
 * observed order between consecutive rows of a method is the slope of
 * log(error) against log(1/force evaluations), which for euler is the order
 * in dt.
 *
 * dt bias: the headline statistic (attached proliferative cells) after a short
 * protocol: the packed tissue released without membrane adhesion
 * (alpha*_prolif = 0, cycle and sloughing on), `bias_hours` (12) h with euler,
 * over `seeds` (8) seeds; mean and 95% t-interval for each dt. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <gsl/gsl_cdf.h>

#include "internal.h"
#include "simd.h"
#include "rosw.h"

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

typedef struct {
    const char *method;
    double dt, tol;
    double wall, wall_min, wall_max, rms, max, order;
    long evals, accepted, rejected;
    long solves, cg_iters;   /* ros2: linear solves and CG iterations (first repeat) */
    double walls[16];        /* wall time of each repeat so far */
    int nw;
    st_status rc;
    char msg[512];
    int n;
    double *pos;             /* final positions, ordered by cell id (the array order changes with sorting) */
} run_t;

typedef struct { long long id; int idx; } id_idx;
static int cmp_id_idx(const void *a, const void *b) {
    long long x = ((const id_idx *)a)->id, y = ((const id_idx *)b)->id;
    return (x > y) - (x < y);
}

static void set_num(json_t *scene, const char *path, double v) {
    json_t *j = json_real(v);
    st_scene_set(scene, path, j, NULL);
    json_decref(j);
}

static void set_str(json_t *scene, const char *path, const char *v) {
    json_t *j = json_string(v);
    st_scene_set(scene, path, j, NULL);
    json_decref(j);
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Final positions of s ordered by cell id into pos (3n); -1 without memory. */
static int positions_by_id(const st_sim *s, double *pos) {
    id_idx *ord = malloc(sizeof *ord * (size_t)(s->n ? s->n : 1));
    if (!ord) return -1;
    for (int i = 0; i < s->n; i++) ord[i] = (id_idx){s->id[i], i};
    qsort(ord, (size_t)s->n, sizeof *ord, cmp_id_idx);
    for (int i = 0; i < s->n; i++) memcpy(pos + 3 * i, s->pos + 3 * ord[i].idx, 3 * sizeof(double));
    free(ord);
    return 0;
}

/* Repeat k of one configuration of the scene for hours h: the first keeps
 * the counters and the final positions (by id), every one its wall time. */
static st_status run_once(json_t *base, double hours, run_t *r, int k, int cap, st_error *err) {
    json_t *sc = json_deep_copy(base);
    set_str(sc, "integrator.method", r->method);
    set_num(sc, "integrator.dt", r->dt);
    if (r->tol > 0) set_num(sc, "integrator.tol", r->tol);
    set_num(sc, "stats.interval", 2 * hours + 1); /* no sampling inside the timed span */
    json_object_del(sc, "hours");
    st_error e = {0};
    st_sim *s = st_sim_new_capped(sc, -1, cap, &e);
    json_decref(sc);
    if (!s) return st_error_set(err, e.code, e.field, "bench numerics: %s", e.message);
    double w0 = now_s();
    st_status rc = st_sim_run_until(s, hours, &e);
    if (r->nw < 16) r->walls[r->nw++] = now_s() - w0;
    if (k == 0) {
        r->rc = rc;
        r->evals = s->nevals;
        r->accepted = s->accepted;
        r->rejected = s->rejected;
        long as, np;
        st_ros2_counters(s, &r->solves, &r->cg_iters, &as, &np);
        snprintf(r->msg, sizeof r->msg, "%s", r->rc ? e.message : "");
        r->n = s->n;
        r->pos = malloc(sizeof(double) * 3 * (size_t)(s->n ? s->n : 1));
        if (r->pos && positions_by_id(s, r->pos)) {
            free(r->pos);
            r->pos = NULL;
        }
    } else if (rc != r->rc || s->n != r->n || s->nevals != r->evals) {
        snprintf(r->msg, sizeof r->msg, "repeat %d of %s gave a different run", k, r->method);
        r->rc = ST_ERR_INVALID;
    }
    st_sim_free(s);
    return r->pos ? ST_OK : st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
}

/* The median, min and max of a row's repeats. */
static void wall_stats(run_t *r) {
    int k = r->nw > 0 ? r->nw : 1;
    if (r->nw == 0) r->walls[0] = 0;
    qsort(r->walls, (size_t)k, sizeof r->walls[0], cmp_double);
    r->wall = k % 2 ? r->walls[k / 2] : 0.5 * (r->walls[k / 2 - 1] + r->walls[k / 2]);
    r->wall_min = r->walls[0];
    r->wall_max = r->walls[k - 1];
}

static void errors(run_t *r, const run_t *ref, double w, double d) {
    r->rms = r->max = NAN;
    if (r->rc || r->n != ref->n || !r->pos) return;
    double s2 = 0, m2 = 0;
    for (int i = 0; i < r->n; i++) {
        double e[3];
        for (int k = 0; k < 3; k++) e[k] = r->pos[3 * i + k] - ref->pos[3 * i + k];
        e[0] = st_min_image(e[0], w, 1.0 / w);
        e[1] = st_min_image(e[1], d, 1.0 / d);
        double c = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
        s2 += c;
        if (c > m2) m2 = c;
    }
    r->rms = r->n ? sqrt(s2 / r->n) : 0;
    r->max = sqrt(m2);
}

static json_t *jnum(double x) { return isfinite(x) ? json_real(x) : json_null(); }

static json_t *run_json(const run_t *r) {
    json_t *o = json_pack("{s:s, s:o, s:o, s:o, s:o, s:o, s:I, s:I, s:I, s:o, s:o, s:o, s:s}", "method", r->method,
                          "dt", jnum(r->dt), "tol", r->tol > 0 ? json_real(r->tol) : json_null(), "wall_s", jnum(r->wall),
                          "wall_min_s", jnum(r->wall_min), "wall_max_s", jnum(r->wall_max),
                          "evals", (json_int_t)r->evals, "accepted", (json_int_t)r->accepted, "rejected",
                          (json_int_t)r->rejected, "rms", jnum(r->rms), "max", jnum(r->max), "order", jnum(r->order),
                          "status", st_status_name(r->rc));
    if (r->solves) {
        json_object_set_new(o, "lin_solves", json_integer(r->solves));
        json_object_set_new(o, "cg_iters", json_integer(r->cg_iters));
    }
    if (r->rc) json_object_set_new(o, "message", json_string(r->msg));
    return o;
}

/* Cost (wall s and evals) of a method at RMS error target, by log-log
 * interpolation between its rows bracketing the target, the cheapest
 * bracket of each chosen on its own (the evals from the rows' evals and
 * errors alone, so they do not follow the wall times' noise); NAN if none. */
static void cost_at(const run_t *r, int nr, const char *method, double target, double *wall, double *evals) {
    *wall = *evals = NAN;
    for (int a = 0; a < nr; a++) {
        if (strcmp(r[a].method, method) || !(r[a].rms > 0)) continue;
        for (int b = 0; b < nr; b++) {
            if (b == a || strcmp(r[b].method, method) || !(r[b].rms > 0)) continue;
            if (!(r[a].rms >= target && r[b].rms <= target && r[a].rms > r[b].rms)) continue;
            double f = log(target / r[a].rms) / log(r[b].rms / r[a].rms);
            double wv = exp(log(r[a].wall) + f * (log(r[b].wall) - log(r[a].wall)));
            double ev = exp(log((double)r[a].evals) + f * (log((double)r[b].evals) - log((double)r[a].evals)));
            if (!(wv >= *wall)) *wall = wv; /* the cheapest bracket, by each measure */
            if (!(ev >= *evals)) *evals = ev;
        }
    }
}

static st_status bench_case(const char *name, json_t *scene, double hours, double event_dt, int quick, int repeats,
                            int cap, json_t *out, st_error *err) {
    static const double euler_dt_off[] = {1.0 / 30, 1.0 / 60, 1.0 / 120, 1.0 / 240, 1.0 / 480, 1.0 / 960, 0};
    static const double euler_dt_mem[] = {1.0 / 120, 1.0 / 240, 1.0 / 480, 1.0 / 960, 0};
    static const double tol_bs[] = {1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 0};
    static const double tol_sd[] = {3e-2, 1e-2, 1e-3, 1e-4, 1e-5, 0};
    static const double tol_rkc[] = {1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6, 0};
    static const double tol_ros[] = {3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6, 0};
    const double *edt = event_dt > 1.0 / 120 + 1e-12 ? euler_dt_off : euler_dt_mem;
    run_t runs[48];
    int nr = 0;
    memset(runs, 0, sizeof runs);
    st_phase *ph = NULL;
    int nph = 0;
    if (st_phases_build(scene, &ph, &nph, err)) return err ? err->code : ST_ERR_INVALID;
    double ref_w = ph[0].p.width, ref_d = ph[0].p.depth;
    free(ph);
    for (int k = 0; edt[k]; k++) {
        if (quick && (edt[k] < 1.0 / 500 || edt[k] > 1.0 / 50)) continue;
        runs[nr++] = (run_t){.method = "euler", .dt = edt[k]};
    }
    run_t ref = {.method = "bs23", .dt = event_dt, .tol = quick ? 1e-8 : 1e-9};
    st_status rc = run_once(scene, hours, &ref, 0, cap, err);
    wall_stats(&ref);
    if (!rc && ref.rc) {
        rc = st_error_set(err, ST_ERR_UNSTABLE, "scene", "bench numerics: the reference run failed: %s", ref.msg);
        goto done;
    }
    /* Long spans: euler's error grows with the span, so its ladder may end
     * above 1e-4 CD and nothing would bracket the comparison. Halve its dt
     * (at most 4 times) until a row is below 1e-4; these rows' first repeat
     * runs here, the others in the round-robin. Not with quick, not for the
     * membrane case (its euler error is the projection's and levels off). */
    if (!rc && !quick && edt == euler_dt_off) {
        for (int extra = 0; extra <= 4 && nr > 0 && !rc; extra++) {
            run_t *last = &runs[nr - 1];
            if (last->nw == 0 && (rc = run_once(scene, hours, last, 0, cap, err))) break;
            errors(last, &ref, ref_w, ref_d);
            if (last->rc || !(last->rms > 1e-4) || extra == 4) break;
            runs[nr] = (run_t){.method = "euler", .dt = 0.5 * last->dt};
            nr++;
        }
    }
    for (int k = 0; tol_bs[k] && !rc; k++) {
        if (quick && tol_bs[k] < 1e-5) continue;
        runs[nr++] = (run_t){.method = "bs23", .dt = event_dt, .tol = tol_bs[k]};
    }
    for (int k = 0; tol_sd[k]; k++) {
        if (quick && tol_sd[k] < 1e-4) continue;
        runs[nr++] = (run_t){.method = "sdirk2", .dt = event_dt, .tol = tol_sd[k]};
    }
    for (int k = 0; tol_rkc[k]; k++) {
        if (quick && tol_rkc[k] < 1e-5) continue;
        runs[nr++] = (run_t){.method = "rkc", .dt = event_dt, .tol = tol_rkc[k]};
    }
    for (int k = 0; tol_ros[k]; k++) {
        if (quick && tol_ros[k] < 1e-5) continue;
        runs[nr++] = (run_t){.method = "ros2", .dt = event_dt, .tol = tol_ros[k]};
    }
    if (repeats < 1) repeats = 1;
    if (repeats > 16) repeats = 16;
    for (int k = 0; k < repeats && !rc; k++) /* round-robin: see the top of the file */
        for (int q = 0; q < nr && !rc; q++)
            if (runs[q].nw <= k) rc = run_once(scene, hours, &runs[q], k, cap, err);
    for (int q = 0; q < nr; q++) wall_stats(&runs[q]);
    if (rc) goto done;
    for (int k = 0; k < nr; k++) {
        errors(&runs[k], &ref, ref_w, ref_d);
        runs[k].order = NAN;
        /* Only where the evaluations changed by a fifth or more: where stability, not the tolerance,
         * sets an adaptive method's steps, its evaluations hardly change and the slope means nothing
         * (bs23 read 21 and 179 from 299, 335 and 341 evaluations). */
        if (k > 0 && !strcmp(runs[k].method, runs[k - 1].method) && runs[k].rms > 0 && runs[k - 1].rms > 0 &&
            fabs(log((double)runs[k].evals / runs[k - 1].evals)) >= log(1.2))
            runs[k].order = log(runs[k - 1].rms / runs[k].rms) / log((double)runs[k].evals / runs[k - 1].evals);
    }
    json_t *rows = json_array();
    for (int k = 0; k < nr; k++) json_array_append_new(rows, run_json(&runs[k]));
    double ew, ee, bw = INFINITY, be = NAN;
    const char *best = "euler";
    cost_at(runs, nr, "euler", 1e-4, &ew, &ee);
    static const char *const methods[] = {"euler", "bs23", "sdirk2", "rkc", "ros2", NULL};
    json_t *at = json_object();
    for (int m = 0; methods[m]; m++) {
        double w, e;
        cost_at(runs, nr, methods[m], 1e-4, &w, &e);
        /* x_euler: how many times cheaper than euler at the same error */
        json_object_set_new(at, methods[m], json_pack("{s:o, s:o, s:o, s:o}", "wall_s", jnum(w), "evals", jnum(e),
                                                      "x_euler_wall", jnum(ew / w), "x_euler_evals", jnum(ee / e)));
        if (w < bw) {
            bw = w;
            be = e;
            best = methods[m];
        }
    }
    json_t *c = json_pack("{s:s, s:f, s:f, s:i, s:{s:s, s:f, s:f, s:I, s:f}, s:o, s:{s:o, s:s, s:o, s:o}}", "name",
                          name, "hours", hours, "event_dt", event_dt, "repeats", repeats, "reference", "method", ref.method, "tol", ref.tol,
                          "dt", ref.dt, "evals", (json_int_t)ref.evals, "wall_s", ref.wall, "runs", rows, "at_rms_1e-4",
                          "cost", at, "best", best, "speedup_wall", jnum(ew / bw), "speedup_evals", jnum(ee / be));
    json_array_append_new(out, c);
done:
    free(ref.pos);
    for (int k = 0; k < nr; k++) free(runs[k].pos);
    return rc;
}

static st_status bench_bias(int seeds, double hours, json_t **out, st_error *err) {
    static const double dts[] = {1.0 / 30, 1.0 / 60, 1.0 / 120, 1.0 / 240};
    json_t *base = st_scene_preset("dense-packing");
    set_num(base, "forces.membrane_adhesion.alpha_prolif", 0);
    json_object_del(base, "hours");
    json_t *rows = json_array();
    for (int k = 0; k < 4; k++) {
        double sum = 0, sum2 = 0, wall = 0;
        int ok = 0, bad = 0;
        for (int sd = 1; sd <= seeds; sd++) {
            json_t *sc = json_deep_copy(base);
            set_num(sc, "integrator.dt", dts[k]);
            st_error e = {0};
            st_sim *s = st_sim_new(sc, sd, &e);
            json_decref(sc);
            if (!s) {
                json_decref(rows);
                json_decref(base);
                return st_error_set(err, e.code, e.field, "bench numerics (bias): %s", e.message);
            }
            double w0 = now_s();
            st_status rc = st_sim_run_until(s, hours, &e);
            wall += now_s() - w0;
            if (rc) {
                bad++;
            } else {
                int a = 0;
                for (int i = 0; i < s->n; i++) a += s->type[i] == 0 && s->attached[i];
                sum += a;
                sum2 += (double)a * a;
                ok++;
            }
            st_sim_free(s);
        }
        double mean = ok ? sum / ok : NAN, var = ok > 1 ? (sum2 - ok * mean * mean) / (ok - 1) : NAN;
        if (var < 0) var = 0;
        double ci = ok > 1 ? gsl_cdf_tdist_Pinv(0.975, ok - 1) * sqrt(var / ok) : NAN;
        json_array_append_new(rows, json_pack("{s:f, s:o, s:o, s:o, s:i, s:i, s:f}", "dt", dts[k], "mean", jnum(mean),
                                              "ci95", jnum(ci), "sd", jnum(sqrt(var)), "seeds", ok, "unstable", bad,
                                              "wall_s", wall));
    }
    json_decref(base);
    char proto[256];
    snprintf(proto, sizeof proto,
             "dense-packing released with alpha_prolif = 0 (cycle, sloughing, membrane on), euler, %g h; "
             "attached proliferative cells at the end",
             hours);
    *out = json_pack("{s:s, s:i, s:f, s:o}", "protocol", proto, "seeds", seeds, "hours", hours, "rows", rows);
    return ST_OK;
}

typedef struct {
    int quick, seeds, bias, repeats, want_off, want_mem;
    double hours, hours_off, bias_hours;
} bn_opts;

/* The options of st_bench_numerics, checked and with their defaults. */
static st_status parse_options(const json_t *options, bn_opts *o, st_error *err) {
    if (options && !json_is_object(options))
        return st_error_set(err, ST_ERR_INVALID, "options", "bench numerics: 'options' must be an object");
    json_t *v;
    int quick = options && json_is_true(json_object_get(options, "quick"));
    /* The events-off case runs 12 h by default (2 h with quick): the
     * comparison with euler depends on the span, and 2 h is where euler looks
     * best (docs/numerics.md, "Against the span"). The membrane case and a
     * posted scene run 2 h. `hours` sets them all. */
    *o = (bn_opts){.quick = quick, .seeds = quick ? 4 : 8, .bias = 1, .repeats = quick ? 1 : 3, .want_off = 1,
                   .want_mem = 1, .hours = 2, .hours_off = quick ? 2 : 12, .bias_hours = quick ? 3 : 12};
    if (options && (v = json_object_get(options, "hours"))) {
        if (!json_is_number(v) || !(json_number_value(v) > 0) || json_number_value(v) > 48)
            return st_error_set(err, ST_ERR_INVALID, "options.hours", "'hours' must be in (0, 48]");
        o->hours = o->hours_off = json_number_value(v);
    }
    if (options && (v = json_object_get(options, "seeds"))) {
        if (!json_is_integer(v) || json_integer_value(v) < 2 || json_integer_value(v) > 100)
            return st_error_set(err, ST_ERR_INVALID, "options.seeds", "'seeds' must be an integer in [2, 100]");
        o->seeds = (int)json_integer_value(v);
    }
    if (options && (v = json_object_get(options, "repeats"))) {
        if (!json_is_integer(v) || json_integer_value(v) < 1 || json_integer_value(v) > 16)
            return st_error_set(err, ST_ERR_INVALID, "options.repeats", "'repeats' must be an integer in [1, 16]");
        o->repeats = (int)json_integer_value(v);
    }
    if (options && (v = json_object_get(options, "bias_hours"))) {
        if (!json_is_number(v) || !(json_number_value(v) > 0) || json_number_value(v) > 48)
            return st_error_set(err, ST_ERR_INVALID, "options.bias_hours", "'bias_hours' must be in (0, 48]");
        o->bias_hours = json_number_value(v);
    }
    if (options && (v = json_object_get(options, "case"))) {
        const char *c = json_is_string(v) ? json_string_value(v) : "";
        o->want_off = !strcmp(c, "events-off") || !strcmp(c, "both");
        o->want_mem = !strcmp(c, "membrane") || !strcmp(c, "both");
        if (!o->want_off && !o->want_mem)
            return st_error_set(err, ST_ERR_INVALID, "options.case",
                                "'case' must be \"events-off\", \"membrane\" or \"both\"");
    }
    if (options && (v = json_object_get(options, "bias"))) o->bias = json_is_true(v);
    return ST_OK;
}

st_status st_bench_numerics_check(const json_t *options, st_error *err) {
    bn_opts o;
    return parse_options(options, &o, err);
}

json_t *st_bench_numerics(json_t *scene_or_null, json_t *options, st_error *err) {
    return st_bench_numerics_capped(scene_or_null, options, 0, err);
}

json_t *st_bench_numerics_capped(json_t *scene_or_null, json_t *options, int max_cells, st_error *err) {
    bn_opts o;
    if (parse_options(options, &o, err)) return NULL;
    int quick = o.quick, seeds = o.seeds, repeats = o.repeats, want_off = o.want_off, want_mem = o.want_mem;
    double hours = o.hours, hours_off = o.hours_off, bias_hours = o.bias_hours;
    int bias = scene_or_null ? options && json_is_true(json_object_get(options, "bias")) : o.bias;

    json_t *cases = json_array();
    st_status rc = ST_OK;
    if (scene_or_null) {
        json_t *sc = st_scene_resolve(scene_or_null, err);
        if (!sc) {
            json_decref(cases);
            return NULL;
        }
        st_phase *ph = NULL;
        int n = 0;
        rc = st_phases_build(sc, &ph, &n, err);
        double edt = rc ? 0 : ph[0].p.dt;
        free(ph);
        if (!rc) rc = bench_case("scene", sc, hours, edt, quick, repeats, max_cells, cases, err);
        json_decref(sc);
    } else {
        json_t *a = st_scene_preset("mechanics"), *b = st_scene_preset("mechanics-membrane");
        if (want_off) rc = bench_case("events-off", a, hours_off, 0.25, quick, repeats, 0, cases, err);
        if (!rc && want_mem) rc = bench_case("membrane", b, hours, 1.0 / 120, quick, repeats, 0, cases, err);
        json_decref(a);
        json_decref(b);
    }
    if (rc) {
        json_decref(cases);
        return NULL;
    }
    json_t *out = json_pack("{s:s, s:b, s:o}", "stratum", ST_VERSION, "quick", quick, "cases", cases);
    if (bias) {
        json_t *b = NULL;
        if (bench_bias(seeds, bias_hours, &b, err)) {
            json_decref(out);
            return NULL;
        }
        json_object_set_new(out, "dt_bias", b);
    }
    return out;
}
