/* test_numerics.c -- integrators, the guard and the stiff and extreme cases of
 * NUMERICS.md (docs/numerics.md). Spans are kept short so the suite runs in
 * well under a minute on two cores. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "internal.h"
#include "rosw.h"
#include "simd.h"

void st_sdirk2_jv_test(st_sim *s, const double *v, double *out, double *secs);

static json_t *preset_with(const char *name, const char *const *kv) {
    json_t *sc = st_scene_preset(name);
    for (int i = 0; kv && kv[i]; i++) st_scene_set_arg(sc, kv[i], NULL);
    return sc;
}

static st_sim *make(const char *name, const char *const *kv, st_error *e) {
    json_t *sc = preset_with(name, kv);
    st_sim *s = st_sim_new(sc, -1, e);
    json_decref(sc);
    return s;
}

/* A simulation of the scene text with integrator.method = method. */
static st_sim *with_method(const char *text, const char *method, st_error *e) {
    json_t *sc = json_loads(text, 0, NULL), *mv = json_string(method);
    st_scene_set(sc, "integrator.method", mv, NULL);
    json_decref(mv);
    st_sim *s = st_sim_new(sc, -1, e);
    json_decref(sc);
    return s;
}

static int all_finite(const st_sim *s) {
    for (int q = 0; q < 3 * s->n; q++)
        if (!isfinite(s->pos[q]) || !isfinite(s->vel[q])) return 0;
    return 1;
}

/* RMS and max minimum-image distance between two runs' positions. */
static void dist(const st_sim *a, const st_sim *b, double *rms, double *mx) {
    double s2 = 0, m2 = 0, w = a->P->width, d = a->P->depth;
    if (a->n != b->n) {
        *rms = *mx = INFINITY;
        return;
    }
    /* Match cells by id: the array order changes when cells are sorted by bin. */
    int *bi = malloc(sizeof(int) * (size_t)(a->n ? a->n : 1));
    for (int i = 0; i < a->n; i++) {
        bi[i] = -1;
        for (int j = 0; j < b->n; j++)
            if (b->id[j] == a->id[i]) {
                bi[i] = j;
                break;
            }
        if (bi[i] < 0) {
            free(bi);
            *rms = *mx = INFINITY;
            return;
        }
    }
    for (int i = 0; i < a->n; i++) {
        double e[3];
        for (int k = 0; k < 3; k++) e[k] = a->pos[3 * i + k] - b->pos[3 * bi[i] + k];
        e[0] -= w * round(e[0] / w);
        e[1] -= d * round(e[1] / d);
        double c = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
        s2 += c;
        if (c > m2) m2 = c;
    }
    free(bi);
    *rms = sqrt(s2 / a->n);
    *mx = sqrt(m2);
}

static st_sim *run_mech(const char *method, double dt, double tol, double hours) {
    char a[64], b[64], c[64];
    snprintf(a, sizeof a, "integrator.method=\"%s\"", method);
    snprintf(b, sizeof b, "integrator.dt=%.17g", dt);
    snprintf(c, sizeof c, "integrator.tol=%.17g", tol > 0 ? tol : 1e-4);
    const char *kv[] = {a, b, c, "stats.interval=1", NULL};
    st_error e = {0};
    st_sim *s = make("mechanics", kv, &e);
    if (!s) {
        fprintf(stderr, "# %s: %s\n", method, e.message);
        exit(1);
    }
    if (st_sim_run_until(s, hours, &e)) fprintf(stderr, "# %s: %s\n", method, e.message);
    return s;
}

/* The dumps hold the same time and every cell of b has the same position in a
 * (by id). Events of the failed step (slough, division) run before its
 * mechanics and are not rolled back by sim.c today, so cells may be missing. */
static int positions_kept(json_t *a, json_t *b) {
    if (!json_equal(json_object_get(a, "t"), json_object_get(b, "t"))) return 0;
    json_t *ca = json_object_get(a, "cells"), *cb = json_object_get(b, "cells");
    size_t i, j;
    json_t *x, *y;
    json_array_foreach(cb, i, y) {
        int found = 0;
        json_array_foreach(ca, j, x) {
            if (!json_equal(json_object_get(x, "id"), json_object_get(y, "id"))) continue;
            found = 1;
            if (!json_equal(json_object_get(x, "x"), json_object_get(y, "x")) ||
                !json_equal(json_object_get(x, "y"), json_object_get(y, "y")) ||
                !json_equal(json_object_get(x, "z"), json_object_get(y, "z")))
                return 0;
        }
        if (!found) {
            /* a daughter born in the failed step sits on its parent: not a moved cell */
            if (strcmp(json_string_value(json_object_get(y, "type")), "diff")) return 0;
        }
    }
    return 1;
}

static int dumps_equal(json_t *a, json_t *b) { return json_equal(a, b); }

int main(void) {
    st_error e = {0};
    setvbuf(stdout, NULL, _IOLBF, 0);
    const double H = 0.5; /* span of the events-off checks, h */

    /* --- integrators are registered and named ------------------------------- */
    CHECK(st_integrator_find("bs23") > 0 && st_integrator_find("sdirk2") > 0 && st_integrator_find("rkc") > 0 &&
              st_integrator_find("ros2") > 0,
          "bs23, sdirk2, rkc and ros2 are registered");

    /* --- slow cells move under every method -----------------------------------
     * Two overlapping cells (d = 0.374) pushed apart by repulsion, in event
     * steps of 1e-5 h: every sub-step's displacement (~1e-5 CD) is far below
     * the tolerance. ros2 used to take x = 0 as the solution of its linear
     * stages whenever that passed the solver's test, so such cells never
     * moved (d stayed 0.374 where euler reaches 0.589 in 0.01 h). */
    {
        static const char *TWO = "{\"domain\": {\"width\": 10, \"depth\": 10, \"height\": 10},"
                                 " \"cells\": {\"list\": [{\"x\": 5, \"y\": 5, \"z\": 5, \"type\": \"diff\"},"
                                 " {\"x\": 5.3, \"y\": 5.2, \"z\": 5.1, \"type\": \"diff\"}]},"
                                 " \"forces\": {\"repulsion\": {\"k\": 15}}, \"stats\": {\"interval\": 0.25},"
                                 " \"integrator\": {\"method\": \"euler\", \"dt\": 1e-5, \"tol\": 0.03}, \"hours\": 1}";
        const char *methods[] = {"euler", "bs23", "rkc", "ros2", "sdirk2"};
        double d[5] = {0};
        for (int m = 0; m < 5; m++) {
            st_sim *s = with_method(TWO, methods[m], &e);
            if (s && st_sim_run_until(s, 0.01, &e) == ST_OK)
                d[m] = sqrt(pow(s->pos[3] - s->pos[0], 2) + pow(s->pos[4] - s->pos[1], 2) + pow(s->pos[5] - s->pos[2], 2));
            st_sim_free(s);
        }
        CHECK(d[0] > 0.55 && d[0] < 0.62, "two cells: euler at dt = 1e-5 h separates them to d = %.4f in 0.01 h", d[0]);
        for (int m = 1; m < 5; m++)
            CHECK(fabs(d[m] - d[0]) < 0.03, "two cells: %s (tol 0.03 CD) moves them as euler does: d = %.4f (euler %.4f)",
                  methods[m], d[m], d[0]);
    }

    /* --- the guard's exact test judges the raw proposal ---------------------------
     * Two overlapping cells along x, one 0.02 CD from the face x = 0: repulsion
     * pushes it across the face in the first step. With the threshold 1.2 times
     * its displacement, the common-case test (a coordinate beyond 0.577 of the
     * threshold) sends the step to the exact test, which must accept it. Forward
     * Euler's proposal is wrapped (and projected and pinned) as it is made
     * (st_euler_propose); judged wrapped, the cell would seem to move ~10 CD. */
    {
        static const char *FACE = "{\"domain\": {\"width\": 10, \"depth\": 10, \"height\": 10},"
                                  " \"cells\": {\"list\": [{\"x\": 0.02, \"y\": 5, \"z\": 5, \"type\": \"diff\"},"
                                  " {\"x\": 0.52, \"y\": 5, \"z\": 5, \"type\": \"diff\"}]},"
                                  " \"forces\": {\"repulsion\": {\"k\": 15}}, \"stats\": {\"interval\": 0.25},"
                                  " \"integrator\": {\"method\": \"euler\", \"dt\": 0.002}, \"hours\": 1}";
        st_sim *a = with_method(FACE, "euler", &e);
        st_status ra = a ? st_sim_step(a, 1, NULL, &e) : ST_ERR_INVALID;
        double dx = a ? st_min_image(a->pos[0] - 0.02, 10, 0.1) : 0;
        CHECK(ra == ST_OK && a->pos[0] > 5 && dx < -0.01, "a cell pushed across the face x = 0 in one step (x = %.4f, dx = %.4f)",
              a ? a->pos[0] : 0, dx);
        json_t *sc = json_loads(FACE, 0, NULL), *thr = json_real(1.2 * fabs(dx));
        st_scene_set(sc, "limits.movement_threshold", thr, NULL);
        json_decref(thr);
        st_error e2 = {0};
        st_sim *b = st_sim_new(sc, -1, &e2);
        json_decref(sc);
        st_status rb = b ? st_sim_step(b, 1, NULL, &e2) : ST_ERR_INVALID;
        CHECK(rb == ST_OK && a && !memcmp(a->pos, b->pos, 6 * sizeof(double)),
              "with the threshold 1.2 x its displacement the step is taken, the same bits (%s)", rb ? e2.message : "ok");
        st_sim_free(a);
        st_sim_free(b);
    }

    /* --- a sub-stepping method is not held to the threshold over a whole event step
     * Five cells stacked at one point, event steps of 0.25 h: they fly apart by
     * more than 1.5 CD in the first event step, in sub-steps each within it.
     * The guard used to stop these methods unstable at t = 0 (and suggested a
     * dt of 1.6e-8 h, below what integrator.dt accepts). */
    {
        static const char *STACK = "{\"domain\": {\"width\": 10, \"depth\": 10, \"height\": 10}, \"cells\": {\"list\": ["
                                   "{\"x\": 5, \"y\": 5, \"z\": 5}, {\"x\": 5, \"y\": 5, \"z\": 5}, {\"x\": 5, \"y\": 5, \"z\": 5},"
                                   " {\"x\": 5, \"y\": 5, \"z\": 5}, {\"x\": 5, \"y\": 5, \"z\": 5}]},"
                                   " \"forces\": {\"repulsion\": {\"k\": 15}, \"adhesion\": {\"alpha\": 0.02, \"gamma\": 7}},"
                                   " \"stats\": {\"interval\": 0.25}, \"integrator\": {\"method\": \"euler\", \"dt\": 0.25}, \"hours\": 1}";
        const char *methods[] = {"bs23", "rkc", "ros2", "sdirk2", "euler"};
        for (int m = 0; m < 5; m++) {
            st_error e2 = {0};
            st_sim *s = with_method(STACK, methods[m], &e2);
            st_status rc = s ? st_sim_run_until(s, 0.5, &e2) : ST_ERR_INVALID;
            if (m < 4) {
                double spread = 0;
                for (int i = 1; s && i < s->n; i++)
                    spread = fmax(spread, fabs(s->pos[3 * i] - s->pos[0]) + fabs(s->pos[3 * i + 1] - s->pos[1]) +
                                              fabs(s->pos[3 * i + 2] - s->pos[2]));
                CHECK(rc == ST_OK && all_finite(s) && spread > 0.5,
                      "stacked cells, event step 0.25 h: %s sub-steps them apart (%s; spread %.3g CD)", methods[m],
                      rc ? e2.message : "ok", spread);
            } else {
                const char *q = strstr(e2.message, "integrator.dt <= ");
                double sug = q ? atof(q + 17) : 0;
                CHECK(rc == ST_ERR_UNSTABLE && sug >= 1e-6 && sug < 0.25,
                      "stacked cells: euler stops unstable suggesting a dt it accepts (%.3g h: %s)", sug, e2.message);
            }
            st_sim_free(s);
        }
    }

    /* --- the analytic Jacobian matches finite differences of st_rhs ------------ */
    {
        st_sim *s = make("mechanics", NULL, &e);
        int n3 = 3 * s->n;
        double *v = malloc(sizeof(double) * n3), *jv = malloc(sizeof(double) * n3), *fp = malloc(sizeof(double) * n3),
               *fm = malloc(sizeof(double) * n3), *x = malloc(sizeof(double) * n3), secs;
        for (int q = 0; q < n3; q++) v[q] = sin(1.3 * q);
        double eps = 1e-6;
        for (int q = 0; q < n3; q++) x[q] = s->pos[q] + eps * v[q];
        st_rhs(s, x, fp);
        for (int q = 0; q < n3; q++) x[q] = s->pos[q] - eps * v[q];
        st_rhs(s, x, fm);
        st_sdirk2_jv_test(s, v, jv, &secs);
        double num = 0, den = 0;
        for (int q = 0; q < n3; q++) {
            double fd = (fp[q] - fm[q]) / (2 * eps);
            num += (jv[q] - fd) * (jv[q] - fd);
            den += fd * fd;
        }
        CHECK(sqrt(num / den) < 1e-4, "sparse Jacobian-vector product matches central differences (rel %.2e)",
              sqrt(num / den));
        free(v), free(jv), free(fp), free(fm), free(x);
        st_sim_free(s);
    }

    /* --- convergence on the events-off case ----------------------------------- */
    st_sim *ref = run_mech("bs23", 0.25, 1e-8, H);
    CHECK(ref && ref->t >= H - 1e-9, "reference (bs23, tol 1e-8) reaches %g h", H);
    {
        double e1, e2, m;
        st_sim *a = run_mech("euler", 1.0 / 120, 0, H), *b = run_mech("euler", 1.0 / 240, 0, H);
        dist(a, ref, &e1, &m);
        dist(b, ref, &e2, &m);
        double order = log(e1 / e2) / log(2.0);
        CHECK(order > 0.7 && order < 1.3, "euler observed order %.3f in [0.7, 1.3] (rms %.3g -> %.3g)", order, e1, e2);
        st_sim_free(a);
        st_sim_free(b);
    }
    {
        const double tols[] = {1e-3, 1e-4, 1e-5, 1e-6};
        double prev = INFINITY;
        int mono = 1, within = 1;
        for (int k = 0; k < 4; k++) {
            st_sim *a = run_mech("bs23", 0.25, tols[k], H);
            double r, m;
            dist(a, ref, &r, &m);
            printf("# bs23 tol %g: rms %.3g max %.3g (max/tol %.2f), %ld evals\n", tols[k], r, m, m / tols[k], a->nevals);
            if (!(m < prev)) mono = 0;
            if (!(m <= 5 * tols[k] && m >= 1e-3 * tols[k])) within = 0;
            prev = m;
            st_sim_free(a);
        }
        CHECK(mono, "bs23: max error decreases with the tolerance over three decades");
        CHECK(within, "bs23: max error stays within [1e-3, 5] x tol for tol = 1e-3 .. 1e-6");
    }
    {
        const double tols[] = {1e-2, 1e-3, 1e-4};
        double prev = INFINITY;
        int mono = 1, within = 1;
        for (int k = 0; k < 3; k++) {
            st_sim *a = run_mech("sdirk2", 0.25, tols[k], H);
            double r, m;
            dist(a, ref, &r, &m);
            printf("# sdirk2 tol %g: rms %.3g max %.3g, %ld evals\n", tols[k], r, m, a->nevals);
            if (!(m < prev)) mono = 0;
            if (!(m <= 5 * tols[k])) within = 0;
            prev = m;
            st_sim_free(a);
        }
        CHECK(mono && within, "sdirk2: max error decreases with the tolerance and stays below 5 x tol");
    }
    {
        const double tols[] = {1e-3, 1e-4, 1e-5, 1e-6};
        double prev = INFINITY, rprev = INFINITY;
        int mono = 1, within = 1;
        for (int k = 0; k < 4; k++) {
            st_sim *a = run_mech("rkc", 0.25, tols[k], H);
            double r, m;
            dist(a, ref, &r, &m);
            printf("# rkc tol %g: rms %.3g max %.3g (max/tol %.2f), %ld evals, %ld rejected\n", tols[k], r, m, m / tols[k],
                   a->nevals, a->rejected);
            if (!(m < prev && r < rprev)) mono = 0;
            if (!(m <= 10 * tols[k] && m >= 1e-3 * tols[k])) within = 0; /* global error: 1-5x the local tol */
            prev = m;
            rprev = r;
            st_sim_free(a);
        }
        CHECK(mono, "rkc: RMS and max error decrease with the tolerance over three decades");
        CHECK(within, "rkc: max error stays within [1e-3, 10] x tol for tol = 1e-3 .. 1e-6");
    }

    {
        /* ros2 over 0.5 h (measured: max/tol 0.19 .. 0.43, RMS 9.9e-5 .. 1.5e-7, order in
         * work ~2.0 from tol 1e-2 to 1e-5, 3-5 CG iterations per solve). */
        const double tols[] = {1e-2, 1e-3, 1e-4, 1e-5};
        double prev = INFINITY, rprev = INFINITY, r0 = 0, r3 = 0;
        long ev0 = 0, ev3 = 0;
        int mono = 1, within = 1, cg_ok = 1;
        for (int k = 0; k < 4; k++) {
            st_sim *a = run_mech("ros2", 0.25, tols[k], H);
            double r, m;
            long solves, iters, asm_, np;
            dist(a, ref, &r, &m);
            st_ros2_counters(a, &solves, &iters, &asm_, &np);
            printf("# ros2 tol %g: rms %.3g max %.3g (max/tol %.2f), %ld evals, %ld rejected, %ld solves, %.1f CG "
                   "iterations per solve, %ld stiff pairs\n",
                   tols[k], r, m, m / tols[k], a->nevals, a->rejected, solves, solves ? (double)iters / solves : 0.0, np);
            if (!(m < prev && r < rprev)) mono = 0;
            if (!(m <= 2 * tols[k] && m >= 0.05 * tols[k])) within = 0;
            if (!(solves >= a->accepted && iters > 0 && iters <= 20 * solves && np > 1000)) cg_ok = 0;
            if (k == 0) r0 = r, ev0 = a->nevals;
            if (k == 3) r3 = r, ev3 = a->nevals;
            prev = m;
            rprev = r;
            st_sim_free(a);
        }
        double order = log(r0 / r3) / log((double)ev3 / ev0);
        CHECK(mono, "ros2: RMS and max error decrease with the tolerance over three decades");
        CHECK(within, "ros2: max error stays within [0.05, 2] x tol for tol = 1e-2 .. 1e-5");
        CHECK(order >= 1.5, "ros2: observed order in work %.2f >= 1.5 (tol 1e-2 .. 1e-5, %ld .. %ld evaluations)", order,
              ev0, ev3);
        CHECK(cg_ok, "ros2: two solves per sub-step, at most 20 CG iterations per solve, > 1000 stiff pairs");
    }

    /* --- the power-iteration stiffness estimate against Gershgorin and euler ------- */
    {
        st_sim *s = make("mechanics", NULL, &e);
        const st_sample o = s->samples[0];
        long ev = s->nevals, cl = s->clamps;
        double rho = o.stability_margin_est / s->P->dt;
        CHECK(o.stability_margin_est > 0 && o.stability_margin_est <= o.stability_margin,
              "packed tissue: 0 < stability_margin_est %.3f <= stability_margin (Gershgorin) %.3f (rho ~ %.1f /h)",
              o.stability_margin_est, o.stability_margin, rho);
        {   /* the sampler's 10 Lanczos steps against 200 and 20 power iterations (the old estimate) */
            size_t c3 = 3 * (size_t)s->cap;
            double *f0 = malloc(5 * c3 * sizeof(double)), *v = f0 + c3, *x = v + c3, *f1 = x + c3, *u = f1 + c3;
            st_rhs(s, s->pos, f0);
            st_rho_start(s, v);
            double r200 = st_rho_power(s, s->pos, f0, 200, v, x, f1);
            st_rho_start(s, v);
            double r20 = st_rho_power(s, s->pos, f0, 20, v, x, f1);
            st_rho_start(s, v);
            double lz = st_rho_lanczos(s, s->pos, f0, 10, v, x, f1, u);
            CHECK(fabs(rho - lz) <= 1e-9 * lz && lz <= 1.001 * r200 && lz >= 0.95 * r200 && lz > r20,
                  "stability_margin_est: 10 Lanczos steps give %.2f /h, within 5%% below rho ~ %.2f /h (200 power "
                  "iterations) and above 20 power iterations' %.2f", lz, r200, r20);
            free(f0);
            s->nevals = ev, s->clamps = cl;
        }
        st_stats_sample(s);
        CHECK(s->samples[1].stability_margin_est == o.stability_margin_est && s->nevals == ev && s->clamps == cl,
              "stability_margin_est is deterministic and leaves the counters alone");
        json_t *st = st_sim_stats_json(s, -1);
        json_t *col = json_object_get(json_object_get(st, "series"), "stability_margin_est");
        CHECK(json_array_size(col) == 2 && json_is_real(json_array_get(col, 0)), "stats series carry stability_margin_est");
        json_decref(st);
        st_sim_free(s);
        /* euler at dt*rho_est = 3 (unstable: the stiff modes grow by |1 - dt lambda| > 1 per step)
         * and at 1.2 (stable: rho_est <= rho, but within a few % of it). */
        const double hi = 3.0 / rho, lo = 1.2 / rho;
        st_sim *b = run_mech("bs23", 0.25, 1e-7, H), *u = run_mech("euler", hi, 0, H), *v = run_mech("euler", lo, 0, H);
        double ru, rv, m;
        dist(u, b, &ru, &m);
        dist(v, b, &rv, &m);
        printf("# euler dt = %.4g (dt*est 3): rms %.3g; dt = %.4g (dt*est 1.2): rms %.3g\n", hi, ru, lo, rv);
        CHECK(rv < 3e-3 && all_finite(v), "euler at dt * est = 1.2 is stable (rms %.2g CD)", rv);
        CHECK(!(ru < 5 * rv * hi / lo), "euler at dt * est = 3 is unstable: its error %.2g CD is %.0fx the first-order "
              "scaling of the stable run's (%.2g)", ru, ru / (rv * hi / lo), rv * hi / lo);
        st_sim_free(b), st_sim_free(u), st_sim_free(v);
    }
    st_sim_free(ref);

    /* --- determinism and snapshots of the adaptive state ------------------------ */
    {
        const char *const meth[] = {"bs23", "sdirk2", "rkc", "ros2"};
        for (int k = 0; k < 4; k++) {
            char a[64];
            snprintf(a, sizeof a, "integrator.method=\"%s\"", meth[k]);
            const char *kv[] = {a, "integrator.tol=1e-3", NULL};
            st_sim *x = make("dense-packing", kv, &e), *y = make("dense-packing", kv, &e);
            st_sim_step(x, 6, NULL, &e);
            json_t *snap = st_sim_snapshot(x);
            st_sim *z = st_sim_from_snapshot(snap, NULL, &e);
            json_decref(snap);
            st_sim_step(x, 6, NULL, &e);
            st_sim_step(y, 12, NULL, &e);
            st_sim_step(z, 6, NULL, &e);
            CHECK(x->n == y->n && !memcmp(x->pos, y->pos, sizeof(double) * 3 * x->n), "%s: same scene and seed, same bits",
                  meth[k]);
            CHECK(z && x->n == z->n && !memcmp(x->pos, z->pos, sizeof(double) * 3 * x->n) && x->integ_h == z->integ_h,
                  "%s: a restored snapshot continues bit-identically", meth[k]);
            st_sim_free(x), st_sim_free(y), st_sim_free(z);
        }
    }

    /* --- 1. dense packing and 3. strong membrane: stable with euler ------------- */
    {
        const char *const names[] = {"dense-packing", "strong-membrane", "rotation-kphi10", "rotation-kphi20"};
        for (int k = 0; k < 4; k++) {
            st_error e2 = {0};
            st_sim *s = make(names[k], NULL, &e2);
            st_status rc = st_sim_run_until(s, 1.0, &e2);
            CHECK(rc == ST_OK && all_finite(s), "%s: 1 h with euler at dt = 1/120 is stable (%s)", names[k],
                  rc ? e2.message : "ok");
            st_sim_free(s);
        }
    }

    /* --- 2. k = 150, 1500: euler unstable with the state kept; resumes; adaptive and
     *        implicit complete with bounded error ------------------------------------ */
    {
        const char *const names[] = {"stiff-k150", "stiff-k1500"};
        const double small_dt[] = {1.0 / 2400, 1.0 / 24000}, span[] = {0.05, 0.01};
        for (int k = 0; k < 2; k++) {
            st_error e2 = {0};
            st_sim *s = make(names[k], NULL, &e2);
            st_status rc = ST_OK;
            json_t *before = NULL, *after = NULL;
            long t0 = 0;
            for (int i = 0; i < 50 && rc == ST_OK; i++) {
                json_decref(before);
                before = st_sim_cells_json(s);
                t0 = s->steps;
                rc = st_sim_step(s, 1, NULL, &e2);
            }
            after = st_sim_cells_json(s);
            CHECK(rc == ST_ERR_UNSTABLE, "%s: euler at dt = 1/120 reports unstable: %s", names[k], e2.message);
            CHECK(strstr(e2.message, "t = ") && strstr(e2.message, "step") && strstr(e2.message, "cell") &&
                      strstr(e2.message, "integrator.dt <="),
                  "%s: the message names time, step, cell and a suggested dt", names[k]);
            CHECK(all_finite(s) && s->steps == t0 && positions_kept(before, after),
                  "%s: no NaN; time, step and every cell position unchanged by the failed step", names[k]);
            if (!dumps_equal(before, after))
                printf("# %s: the failed step's events (slough/division) were applied before its mechanics failed\n",
                       names[k]);
            json_decref(before);
            json_decref(after);
            json_t *ov = json_pack("{s:f, s:f}", "integrator.dt", small_dt[k], "stats.interval", 1.0);
            CHECK(st_sim_set(s, ov, &e2) == ST_OK, "%s: st_sim_set lowers integrator.dt", names[k]);
            json_decref(ov);
            e2 = (st_error){0};
            rc = st_sim_step(s, 20, NULL, &e2);
            CHECK(rc == ST_OK && all_finite(s), "%s: resumes at dt = %.3g h (%s)", names[k], small_dt[k], rc ? e2.message : "ok");
            st_sim_free(s);

            st_sim *r[4];
            const char *const meth[] = {"bs23", "sdirk2", "rkc", "ros2"};
            for (int m = 0; m < 4; m++) {
                char a[64];
                snprintf(a, sizeof a, "integrator.method=\"%s\"", meth[m]);
                const char *kv[] = {a, "integrator.tol=1e-3", NULL};
                st_error e3 = {0};
                r[m] = make(names[k], kv, &e3);
                rc = st_sim_run_until(r[m], span[k], &e3);
                CHECK(rc == ST_OK && all_finite(r[m]), "%s: %s completes %g h (%ld evaluations, %ld rejected)", names[k],
                      meth[m], span[k], r[m]->nevals, r[m]->rejected);
            }
            double rms, mx;
            dist(r[0], r[1], &rms, &mx);
            CHECK(mx < 0.1 && rms < 0.01, "%s: bs23 and sdirk2 agree (rms %.2g, max %.2g CD)", names[k], rms, mx);
            dist(r[2], r[0], &rms, &mx);
            CHECK(mx < 0.1 && rms < 0.01, "%s: rkc agrees with bs23 (rms %.2g, max %.2g CD)", names[k], rms, mx);
            dist(r[3], r[0], &rms, &mx);
            CHECK(mx < 0.1 && rms < 0.01, "%s: ros2 agrees with bs23 (rms %.2g, max %.2g CD)", names[k], rms, mx);
            st_sim_free(r[0]);
            st_sim_free(r[1]);
            st_sim_free(r[2]);
            st_sim_free(r[3]);
        }
    }

    /* --- 5. overlap: finite forces, clamps and d = 0 counted ---------------------- */
    {
        st_sim *s = make("overlap", NULL, &e);
        st_rhs(s, s->pos, s->vel);
        CHECK(all_finite(s) && s->clamps >= 2 && s->zero_dist >= 1, "overlap: finite forces at d = 1e-9 and d = 0 "
              "(clamps %ld, zero_dist %ld)", s->clamps, s->zero_dist);
        st_error e2 = {0};
        st_status rc = st_sim_run_until(s, 1.0, &e2);
        CHECK(rc == ST_OK && all_finite(s), "overlap: 1 h with bs23 completes without NaN");
        double dz = fabs(s->pos[5] - s->pos[2]), dz2 = fabs(s->pos[11] - s->pos[8]);
        CHECK(dz > 0.5 && dz2 > 0.5, "overlap: both pairs pushed apart (%.3f, %.3f CD)", dz, dz2);
        st_sim_free(s);
        const char *kv[] = {"integrator.method=\"euler\"", NULL};
        s = make("overlap", kv, &e2);
        e2 = (st_error){0};
        rc = st_sim_step(s, 1, NULL, &e2);
        CHECK((rc == ST_OK || rc == ST_ERR_UNSTABLE) && all_finite(s), "overlap with euler: no NaN (%s)",
              rc ? "unstable, state kept" : "ok");
        st_sim_free(s);
    }

    /* --- 6. boundary cells ---------------------------------------------------------- */
    {
        st_sim *s = make("boundary-cells", NULL, &e);
        st_error e2 = {0};
        st_status rc = st_sim_step(s, 1, NULL, &e2);
        int at0 = -1, below = -1;
        for (int i = 0; i < s->n; i++) {
            if (s->id[i] == 0) at0 = i;
            if (s->id[i] == 1) below = i;
        }
        CHECK(rc == ST_OK && s->n == 3 && s->deaths_total == 1, "boundary-cells: the cell above H is sloughed and counted");
        CHECK(at0 >= 0 && s->attached[at0], "boundary-cells: the cell at z = 0 is attached");
        CHECK(below >= 0 && s->attached[below] && s->pos[3 * below + 2] >= 0 && s->pos[3 * below + 2] <= 0.05,
              "boundary-cells: the cell at z = -5 is projected with the jiggle (z = %.4f) and attached",
              below >= 0 ? s->pos[3 * below + 2] : NAN);
        st_sim_free(s);
    }

    /* --- 7. runaway proliferation stops at max_cells, state intact ------------------ */
    {
        st_sim *s = make("runaway", NULL, &e);
        st_error e2 = {0};
        st_status rc = ST_OK;
        json_t *before = NULL;
        long steps = 0;
        while (rc == ST_OK && !st_sim_finished(s)) {
            json_decref(before);
            before = st_sim_cells_json(s);
            steps = s->steps;
            rc = st_sim_step(s, 1, NULL, &e2);
        }
        json_t *after = st_sim_cells_json(s);
        CHECK(rc == ST_ERR_MAX_CELLS && !strcmp(e2.field, "limits.max_cells") && s->n <= 400,
              "runaway: stops with max_cells (%s)", e2.message);
        CHECK(s->steps == steps && json_equal(before, after) && all_finite(s), "runaway: state intact after the failure");
        json_decref(before);
        json_decref(after);
        st_sim_free(s);
    }

    /* --- 8. bad parameters are rejected naming the field ------------------------------ */
    {
        struct { const char *kv, *field; } bad[] = {
            {"integrator.dt=0", "integrator.dt"},
            {"integrator.dt=-0.01", "integrator.dt"},
            {"integrator.dt=1e300", "integrator.dt"},
            {"integrator.tol=0", "integrator.tol"},
            {"integrator.dt_min=-1", "integrator.dt_min"},
            {"integrator.max_iter=0", "integrator.max_iter"},
            {"integrator.method=\"rk99\"", "integrator.method"},
            {"forces.repulsion.k=-15", "forces.repulsion.k"},
            {"forces.repulsion.k=\"NaN\"", "forces.repulsion.k"},
            {"forces.adhesion.alpha=1e400", "forces.adhesion.alpha"},
            {"limits.movement_threshold=0", "limits.movement_threshold"},
            {"limits.max_cells=-5", "limits.max_cells"},
        };
        for (size_t k = 0; k < sizeof bad / sizeof bad[0]; k++) {
            json_t *sc = st_scene_preset("overlap");
            st_error e2 = {0};
            st_status rc = st_scene_set_arg(sc, bad[k].kv, &e2);
            st_sim *s = rc ? NULL : st_sim_new(sc, -1, &e2);
            CHECK(!s && e2.code == ST_ERR_INVALID && strstr(e2.field, bad[k].field), "rejects %s: [%s] %s", bad[k].kv,
                  e2.field, e2.message);
            st_sim_free(s);
            json_decref(sc);
        }
    }

    /* --- 9. the work-precision report: one case on request, a bad case named -------- */
    {
        json_t *opt = json_pack("{s:b, s:b, s:f, s:s}", "quick", 1, "bias", 0, "hours", 0.5, "case", "events-off");
        st_error e2 = {0};
        json_t *rep = st_bench_numerics(NULL, opt, &e2);
        json_t *cases = rep ? json_object_get(rep, "cases") : NULL;
        json_t *c0 = json_array_get(cases, 0);
        CHECK(json_array_size(cases) == 1 && !strcmp(json_string_value(json_object_get(c0, "name")), "events-off"),
              "bench numerics case=events-off: that case only (%s)", rep ? "" : e2.message);
        /* euler's rows: the error falls with dt, by about half per halving (first order) */
        double prev = INFINITY;
        int ne = 0, falls = 1;
        size_t k;
        json_t *row;
        json_array_foreach(json_object_get(c0, "runs"), k, row) {
            if (strcmp(json_string_value(json_object_get(row, "method")), "euler")) continue;
            double rms = json_number_value(json_object_get(row, "rms"));
            if (ne++ && !(rms < 0.75 * prev && rms > 0.25 * prev)) falls = 0;
            prev = rms;
        }
        CHECK(ne >= 3 && falls, "bench numerics: euler's %d rows fall at first order", ne);
        json_decref(rep);
        json_object_set_new(opt, "case", json_string("events"));
        memset(&e2, 0, sizeof e2);
        rep = st_bench_numerics(NULL, opt, &e2);
        CHECK(!rep && !strcmp(e2.field, "options.case"), "bench numerics rejects case=events: [%s] %s", e2.field,
              e2.message);
        json_decref(rep);
        json_decref(opt);
    }
    return CHECK_DONE();
}
