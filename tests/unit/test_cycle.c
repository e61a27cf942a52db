/* test_cycle.c -- the cell cycle and asymmetric division of MODEL.md:
 * timing, placement, the daughter, the parent's new G1, the dividing pair and
 * its release after M, the height at the end of M, initial ages, and
 * limits.max_cells. Scenes name no forces unless a test needs them, so cells
 * stay where the events put them. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "internal.h"
#include "scene_text.h"


static st_sim *mk(const char *text) { return mk_or_null(text); }

/* Cycle-only scene with dt, the given cells and extra members. */
static st_sim *cyc(double dt, const char *cells, const char *extra) {
    size_t cap = strlen(cells) + (extra ? strlen(extra) : 0) + 1024;
    char *buf = malloc(cap);
    snprintf(buf, cap,
             "{'domain': {'width': 10, 'depth': 10, 'height': 10}, 'cycle': {'m': 1, 'g1_base': 3, 'g1_spread': 4,"
             " 's': 5, 'g2': 4}, 'division': {'spring_length': 0.001}, 'integrator': {'method': 'euler', 'dt': %.17g},"
             " 'stats': {'interval': 1}, 'cells': {'list': [%s]}%s%s}",
             dt, cells, extra && *extra ? ", " : "", extra ? extra : "");
    st_sim *s = mk(buf);
    free(buf);
    if (!s) {
        fprintf(stderr, "cannot continue without the scene\n");
        exit(2);
    }
    return s;
}

static int step(st_sim *s, long n) {
    st_error e = {0};
    long done = 0;
    st_status rc = st_sim_step(s, n, &done, &e);
    if (rc) fprintf(stderr, "step failed: %s\n", e.message);
    return rc;
}

/* The cell of the dump with this id, or NULL. */
static json_t *dump_cell(json_t *dump, long long id) {
    json_t *c;
    size_t i;
    json_array_foreach(json_object_get(dump, "cells"), i, c) if (json_integer_value(json_object_get(c, "id")) == id) return c;
    return NULL;
}
static double num(json_t *o, const char *k) { return json_number_value(json_object_get(o, k)); }

/* ----- timing ------------------------------------------------------------------ */

static void test_timing(void) {
    double dt = 1.0 / 120.0;
    /* g1 = 3: cycle length 13. */
    {
        st_sim *s = cyc(dt, "{'x': 5, 'y': 5, 'z': 0.5, 'type': 'prolif', 'age': 12.995833333333334, 'g1': 3}", NULL);
        /* age = 13 - dt/2: the first step does not divide, the second does. */
        step(s, 1);
        CHECK(st_sim_ncells(s) == 1, "age 13 - dt/2 < 13: no division in the first step (%d cells)", st_sim_ncells(s));
        step(s, 1);
        CHECK(st_sim_ncells(s) == 2, "division at the start of the step in which age >= 13 (%d cells)", st_sim_ncells(s));
        st_sim_free(s);
    }
    {
        st_sim *s = cyc(dt, "{'x': 5, 'y': 5, 'z': 0.5, 'type': 'prolif', 'age': 13, 'g1': 3}", NULL);
        step(s, 1);
        CHECK(st_sim_ncells(s) == 2, "age exactly 13 = M+G1+S+G2: divides in the first step");
        st_sim_free(s);
    }
    {
        /* g1 = 6.5 -> 16.5; a cell at age 16 divides after 60 steps (age reaches 16.5). */
        st_sim *s = cyc(0.01, "{'x': 5, 'y': 5, 'z': 0.5, 'type': 'prolif', 'age': 16.0, 'g1': 6.5}", NULL);
        int first = -1;
        for (int k = 0; k < 80 && first < 0; k++) {
            step(s, 1);
            if (st_sim_ncells(s) == 2) first = k;
        }
        /* Start of step k has age 16 + k*0.01 (up to rounding): k = 50 is the first with age >= 16.5. */
        CHECK(first == 50 || first == 51, "g1 = 6.5: divides in step %d (expected 50, +1 for accumulated rounding)", first);
        st_sim_free(s);
    }
    {
        /* Timing over many cells with random ages and G1: each divides in the
         * step whose start age is the first >= its cycle length. */
        int n = 200;
        char *buf = malloc(64 * 1024);
        size_t off = 0;
        unsigned long x = 99;
        double ages[200], g1s[200];
        for (int i = 0; i < n; i++) {
            x = x * 6364136223846793005UL + 1442695040888963407UL;
            double u = (double)(x >> 11) / 9007199254740992.0;
            x = x * 6364136223846793005UL + 1442695040888963407UL;
            double v = (double)(x >> 11) / 9007199254740992.0;
            g1s[i] = 3 + 4 * v;
            ages[i] = (13 + 4 * v) - 2.0 * u; /* 0..2 h before division */
            off += (size_t)sprintf(buf + off, "%s{'x': %.17g, 'y': %.17g, 'z': 0.5, 'type': 'prolif', 'age': %.17g, 'g1': %.17g, 'id': %d}",
                                   i ? ", " : "", (i % 20) * 0.5, (i / 20) * 0.5, ages[i], g1s[i], i);
        }
        st_sim *s = cyc(0.01, buf, NULL);
        free(buf);
        int bad = 0, checked = 0;
        int divided[200] = {0};
        for (int k = 0; k < 210; k++) {
            step(s, 1);
            /* After step k (0-based), cell i has divided iff its age at the start
             * of some step <= k reached 13 + g1 - 1, i.e. ages[i] + k*dt >= L. */
            for (int i = 0; i < n; i++) {
                if (divided[i]) continue;
                /* Find the cell by id: the array order changes when cells are sorted by bin. */
                int c = -1;
                for (int q = 0; q < s->n; q++)
                    if (s->id[q] == (long long)i) { /* the list gave cell i the id i */
                        c = q;
                        break;
                    }
                int now = c >= 0 && s->age[c] < ages[i] + (k + 1) * 0.01 - 1e-6; /* age was reset */
                if (now) {
                    divided[i] = 1;
                    double L = 10 + g1s[i]; /* M + G1 + S + G2 */
                    double start_age = ages[i] + k * 0.01;
                    double prev_age = ages[i] + (k - 1) * 0.01;
                    checked++;
                    if (!(start_age >= L - 1e-9 && (k == 0 || prev_age < L + 1e-9))) bad++;
                }
            }
        }
        CHECK(checked == n, "all %d cells divided within 2.1 h (%d)", n, checked);
        CHECK(bad == 0, "each divided at the first step whose start age >= M+G1+S+G2 (%d off)", bad);
        CHECK(st_sim_ncells(s) == 2 * n, "one daughter per division (%d cells)", st_sim_ncells(s));
        st_sim_free(s);
    }
}

/* ----- placement, daughter and parent ------------------------------------------ */

static void test_placement(void) {
    double dt = 0.01;
    st_sim *s = cyc(dt,
                    "{'x': 3.25, 'y': 4.5, 'z': 0.2, 'type': 'prolif', 'age': 20, 'g1': 3, 'id': 7},"
                    "{'x': 6.5, 'y': 1.75, 'z': -0.3, 'type': 'prolif', 'age': 20, 'g1': 3, 'id': 8, 'attached': true},"
                    "{'x': 8, 'y': 8, 'z': 0, 'type': 'diff', 'age': 100, 'id': 9}",
                    NULL);
    step(s, 1);
    CHECK(st_sim_ncells(s) == 5, "two parents ready, one differentiated: 5 cells after one step (%d)", st_sim_ncells(s));
    json_t *d = st_sim_cells_json(s);
    json_t *p7 = dump_cell(d, 7), *p8 = dump_cell(d, 8);
    /* Daughters get new ids; find them through the sibling links. */
    json_t *d7 = p7 ? dump_cell(d, json_integer_value(json_object_get(p7, "sibling"))) : NULL;
    json_t *d8 = p8 ? dump_cell(d, json_integer_value(json_object_get(p8, "sibling"))) : NULL;
    CHECK(d7 && d8, "both parents are linked to a daughter in the dump ('sibling')");
    if (d7 && d8) {
        CHECK(json_integer_value(json_object_get(d7, "sibling")) == 7 && json_integer_value(json_object_get(d8, "sibling")) == 8,
              "the links are mutual");
        CHECK(num(d7, "x") == 3.25 && num(d7, "y") == 4.5 && num(d7, "z") == 0.2 + 0.001,
              "daughter at r_parent + l_d e_z: (%.17g, %.17g, %.17g)", num(d7, "x"), num(d7, "y"), num(d7, "z"));
        CHECK(num(d8, "x") == 6.5 && num(d8, "y") == 1.75 && num(d8, "z") == 0.001,
              "parent below z = 0: daughter at (x, y, 0) + l_d e_z: z = %.17g", num(d8, "z"));
        CHECK(!strcmp(json_string_value(json_object_get(d7, "type")), "diff") &&
                  !strcmp(json_string_value(json_object_get(d8, "type")), "diff"),
              "daughters are differentiated");
        CHECK_NEAR(num(d7, "age"), dt, 1e-15, "daughter born at age 0 (age dt after the step)");
        CHECK(json_object_get(d7, "attached") == json_false() || !json_is_true(json_object_get(d7, "attached")),
              "the daughter of a cell above the membrane is not attached");
        CHECK(num(p7, "z") == 0.2 && num(p7, "x") == 3.25, "the parent stays where it is");
        CHECK(!strcmp(json_string_value(json_object_get(p7, "type")), "prolif"), "the parent stays proliferative");
        CHECK_NEAR(num(p7, "age"), dt, 1e-15, "the parent restarts at age 0 (age dt after the step)");
        double g = num(p7, "g1");
        CHECK(g >= 3 && g < 7 && g != 3.0, "the parent draws a new G1 in [3, 7): %.6f", g);
        CHECK(json_is_true(json_object_get(p8, "attached")), "an attached parent stays attached");
    }
    CHECK(dump_cell(d, 9) && json_object_get(dump_cell(d, 9), "sibling") == NULL, "a differentiated cell of age 100 never divides");
    json_decref(d);
    step(s, 2000);
    CHECK(st_sim_ncells(s) >= 5, "cells alive after 20 h");
    d = st_sim_cells_json(s);
    json_t *c9 = dump_cell(d, 9);
    CHECK(c9 && json_object_get(c9, "sibling") == NULL && num(c9, "age") > 119, "the differentiated cell still has no pair at age %.1f",
          c9 ? num(c9, "age") : -1);
    /* Only prolif cells divide: number of diff = number of divisions. */
    int ndiff = 0;
    json_t *c;
    size_t i;
    json_array_foreach(json_object_get(d, "cells"), i, c) ndiff += !strcmp(json_string_value(json_object_get(c, "type")), "diff");
    json_t *st = st_sim_stats_latest(s);
    CHECK(ndiff == 1 + json_integer_value(json_object_get(st, "births_total")) && st_sim_ncells(s) == 2 + ndiff,
          "births: every daughter is differentiated, prolif count stays 2 (%d diff, %lld births)", ndiff,
          (long long)json_integer_value(json_object_get(st, "births_total")));
    json_decref(st);
    json_decref(d);
    st_sim_free(s);
}

/* ----- new G1 draws ------------------------------------------------------------- */

static void test_g1_draws(void) {
    /* 400 cells ready to divide: the parents' new G1 are U(3, 7). */
    int n = 400;
    char *buf = malloc(64 * 1024);
    size_t off = 0;
    for (int i = 0; i < n; i++)
        off += (size_t)sprintf(buf + off, "%s{'x': %g, 'y': %g, 'z': 0.5, 'type': 'prolif', 'age': 17, 'g1': 7}", i ? ", " : "",
                               (i % 20) * 0.5, (i / 20) * 0.5);
    st_sim *s = cyc(0.01, buf, NULL);
    free(buf);
    step(s, 1);
    double mn = 1e9, mx = -1e9, sum = 0;
    for (int i = 0; i < n; i++) {
        double g = s->g1[i];
        mn = fmin(mn, g);
        mx = fmax(mx, g);
        sum += g;
    }
    CHECK(mn >= 3 && mx < 7, "new G1 within [3, 7): min %.4f max %.4f", mn, mx);
    CHECK(mn < 3.1 && mx > 6.9, "new G1 spread over [3, 7) (400 draws): min %.4f max %.4f", mn, mx);
    /* mean 5, sd 4/sqrt(12) = 1.155, standard error 0.058 */
    CHECK_NEAR(sum / n, 5.0, 0.3, "mean new G1 = g1_base + g1_spread / 2");
    st_sim_free(s);
    /* A custom cycle: g1_base 2, g1_spread 1 -> G1 in [2, 3). */
    s = mk("{'cycle': {'m': 1, 'g1_base': 2, 'g1_spread': 1, 's': 5, 'g2': 4}, 'integrator': {'dt': 0.01},"
           " 'cells': {'list': [{'x': 1, 'y': 1, 'z': 0, 'age': 50, 'g1': 2}, {'x': 3, 'y': 1, 'z': 0, 'age': 50, 'g1': 2}]}}");
    step(s, 1);
    CHECK(s->g1[0] >= 2 && s->g1[0] < 3 && s->g1[1] >= 2 && s->g1[1] < 3, "custom cycle: new G1 in [2, 3): %.4f %.4f",
          s->g1[0], s->g1[1]);
    st_sim_free(s);
}

/* ----- the dividing pair and its release --------------------------------------------- */

static void test_pair_release(void) {
    double dt = 1.0 / 120.0;
    st_sim *s = cyc(dt, "{'x': 5, 'y': 5, 'z': 0.5, 'type': 'prolif', 'age': 13, 'g1': 3, 'id': 0}", NULL);
    step(s, 1); /* divides now: pair at age 0 at the start of this step */
    int linked_steps = 1, released_at = -1;
    for (int k = 1; k < 200 && released_at < 0; k++) {
        json_t *snap = st_sim_snapshot(s);
        json_t *sib = json_object_get(json_object_get(snap, "cells"), "sibling_index");
        int linked = json_integer_value(json_array_get(sib, 0)) == 1 && json_integer_value(json_array_get(sib, 1)) == 0;
        json_decref(snap);
        if (!linked) {
            released_at = k;
            break;
        }
        linked_steps++;
        step(s, 1);
    }
    /* Start age of step k is k dt; release in the step with k dt + dt >= 1,
     * i.e. k = 119: after 119 steps still linked, after 120 released. */
    CHECK(released_at == 120, "pair linked for the steps with age + dt < M, released after 120 steps of 1/120 h (%d)",
          released_at);
    json_t *snap = st_sim_snapshot(s);
    json_t *sib = json_object_get(json_object_get(snap, "cells"), "sibling_index");
    CHECK(json_integer_value(json_array_get(sib, 0)) == -1 && json_integer_value(json_array_get(sib, 1)) == -1,
          "snapshot sibling_index = -1 after release");
    json_decref(snap);
    /* The height at the end of M: the daughter sits at 0.5 + l_d (no forces). */
    json_t *st = st_sim_stats_json(s, -1);
    json_t *h = json_object_get(st, "height_at_m_end");
    json_t *recent = json_object_get(h, "recent");
    CHECK(json_array_size(recent) == 1 && json_integer_value(json_object_get(h, "total")) == 1,
          "one height recorded at the end of M (%zu)", json_array_size(recent));
    CHECK_NEAR(json_number_value(json_array_get(recent, 0)), 0.501, 1e-15, "recorded height = the daughter's z");
    json_t *counts = json_object_get(h, "counts");
    CHECK(json_integer_value(json_array_get(counts, 10)) == 1, "histogram: 0.501 falls in bin 10 = [0.50, 0.55)");
    long tot = 0;
    for (size_t b = 0; b < json_array_size(counts); b++) tot += (long)json_integer_value(json_array_get(counts, b));
    CHECK(tot == 1 && json_array_size(counts) == 40, "histogram: 40 bins of 0.05 on [0, 2], one count in all");
    CHECK_NEAR(json_number_value(json_object_get(h, "bin_width")), 0.05, 1e-15, "bin width 0.05 CD");
    /* The time of the record: the releasing step starts at t = 120 dt. */
    double tr = json_number_value(json_array_get(json_object_get(h, "recent_t"), 0));
    CHECK(fabs(tr - 119 * dt - dt) < 1e-9 || fabs(tr - 119 * dt) < 1e-9, "height recorded at t = %.6f (the releasing step)", tr);
    json_decref(st);
    json_t *ls = st_sim_stats_latest(s);
    CHECK(json_integer_value(json_object_get(ls, "daughters_m_end")) == 1, "latest.daughters_m_end = 1");
    json_decref(ls);
    st_sim_free(s);

    /* Heights with forces: the recorded value is the daughter's z at release. */
    s = mk("{'forces': {'repulsion': {'k': 15}, 'adhesion': {'alpha': 0.02, 'gamma': 7}, 'rotational': {'k_phi': 5}},"
           " 'cycle': {}, 'integrator': {'dt': 0.008333333333333333}, 'stats': {'interval': 6},"
           " 'cells': {'list': [{'x': 5, 'y': 5, 'z': 0.5, 'age': 13, 'g1': 3, 'id': 0},"
           "  {'x': 5.3, 'y': 5, 'z': 0.5, 'age': 3, 'g1': 3, 'id': 1, 'type': 'diff'}]}}");
    double zb = 0, za = 0;
    for (int k = 0; k < 130; k++) {
        int linked = s->sib[0] >= 0;
        double zd = linked ? s->pos[3 * s->sib[0] + 2] : 0;
        int di = linked ? s->sib[0] : -1;
        step(s, 1);
        if (linked && s->sib[0] < 0) {
            zb = zd;
            za = s->pos[3 * di + 2];
            break;
        }
    }
    st = st_sim_stats_json(s, -1);
    h = json_object_get(st, "height_at_m_end");
    double rec = json_number_value(json_array_get(json_object_get(h, "recent"), 0));
    CHECK(zb != za && (rec == zb || rec == za), "height at M end with forces: %.6f (z before the step %.6f, after %.6f)", rec, zb,
          za);
    json_decref(st);
    st_sim_free(s);
}

/* ----- initial ages --------------------------------------------------------------- */

static void test_initial_ages(void) {
    st_sim *s = mk("{'cycle': {}, 'cells': {'grid': {'nx': 60, 'ny': 50, 'z': 0}}, 'seed': 3}");
    int n = st_sim_ncells(s);
    double amn = 1e9, amx = -1, asum = 0, gmn = 1e9, gmx = -1, gsum = 0;
    int low = 0;
    for (int i = 0; i < n; i++) {
        amn = fmin(amn, s->age[i]);
        amx = fmax(amx, s->age[i]);
        asum += s->age[i];
        low += s->age[i] < 6.5;
        gmn = fmin(gmn, s->g1[i]);
        gmx = fmax(gmx, s->g1[i]);
        gsum += s->g1[i];
    }
    CHECK(n == 3000, "grid 60 x 50: 3000 cells");
    CHECK(amn >= 0 && amx < 13, "initial ages in [0, 13): %.4f .. %.4f", amn, amx);
    CHECK(amn < 0.05 && amx > 12.95, "initial ages spread over [0, 13): %.4f .. %.4f", amn, amx);
    /* U(0,13): mean 6.5, sd 3.753, se 0.0685 -> 5 se = 0.34 */
    CHECK_NEAR(asum / n, 6.5, 0.34, "mean initial age = 13/2");
    CHECK(abs(low - n / 2) < 5 * 27, "half the ages below 6.5 (%d of %d; 5 sd = 137)", low, n);
    CHECK(gmn >= 3 && gmx < 7, "initial G1 in [3, 7): %.4f .. %.4f", gmn, gmx);
    CHECK(gmn < 3.02 && gmx > 6.98, "initial G1 spread over [3, 7)");
    CHECK_NEAR(gsum / n, 5.0, 0.11, "mean initial G1 = 5 (5 se)");
    /* Ages are not tied to G1 (each cell has its own): correlation small. */
    double ma = asum / n, mg = gsum / n, sag = 0, saa = 0, sgg = 0;
    for (int i = 0; i < n; i++) {
        sag += (s->age[i] - ma) * (s->g1[i] - mg);
        saa += (s->age[i] - ma) * (s->age[i] - ma);
        sgg += (s->g1[i] - mg) * (s->g1[i] - mg);
    }
    double r = sag / sqrt(saa * sgg);
    CHECK(fabs(r) < 0.1, "initial ages and G1 uncorrelated (r = %.4f)", r);
    st_sim_free(s);
    /* List cells without age or g1 draw them too. */
    s = mk("{'cycle': {}, 'cells': {'list': [{'x': 1, 'y': 1, 'z': 0}, {'x': 2, 'y': 1, 'z': 0, 'age': 4},"
           " {'x': 3, 'y': 1, 'z': 0, 'g1': 6}]}}");
    CHECK(s->age[0] >= 0 && s->age[0] < 13 && s->g1[0] >= 3 && s->g1[0] < 7, "list cell without age/g1: drawn (%.3f, %.3f)",
          s->age[0], s->g1[0]);
    CHECK(s->age[1] == 4 && s->g1[1] >= 3 && s->g1[1] < 7, "list cell with age only: age kept, g1 drawn");
    CHECK(s->g1[2] == 6 && s->age[2] >= 0 && s->age[2] < 13, "list cell with g1 only: g1 kept, age drawn");
    st_sim_free(s);
}

/* ----- max_cells ----------------------------------------------------------------- */

static int dumps_equal(json_t *a, json_t *b) {
    char *x = json_dumps(a, JSON_SORT_KEYS | JSON_REAL_PRECISION(17)), *y = json_dumps(b, JSON_SORT_KEYS | JSON_REAL_PRECISION(17));
    int eq = x && y && !strcmp(x, y);
    free(x);
    free(y);
    return eq;
}

static void test_max_cells(void) {
    st_sim *s = cyc(0.01,
                    "{'x': 1, 'y': 1, 'z': 0.5, 'type': 'prolif', 'age': 12.995, 'g1': 3},"
                    "{'x': 3, 'y': 1, 'z': 0.5, 'type': 'prolif', 'age': 12.995, 'g1': 3}",
                    "'limits': {'max_cells': 3}");
    step(s, 1); /* ages 13.005 now */
    json_t *before = st_sim_cells_json(s);
    json_t *snap_before = st_sim_snapshot(s);
    double t0 = st_sim_time(s);
    long steps0 = st_sim_steps(s);
    st_error e = {0};
    long done = -1;
    st_status rc = st_sim_step(s, 10, &done, &e);
    CHECK(rc == ST_ERR_MAX_CELLS && e.code == ST_ERR_MAX_CELLS, "two divisions past max_cells = 3: ST_ERR_MAX_CELLS (%s)",
          st_status_name(rc));
    CHECK(!strcmp(e.field, "limits.max_cells"), "error names limits.max_cells ('%s')", e.field);
    CHECK(done == 0 && st_sim_time(s) == t0 && st_sim_steps(s) == steps0, "no step completed (done %ld)", done);
    json_t *after = st_sim_cells_json(s);
    CHECK(dumps_equal(before, after) && st_sim_ncells(s) == 2, "state intact after max_cells (cells unchanged)");
    json_t *snap_after = st_sim_snapshot(s);
    CHECK(dumps_equal(snap_before, snap_after), "state intact after max_cells (whole snapshot, RNG included, unchanged)");
    json_decref(before);
    json_decref(after);
    json_decref(snap_before);
    json_decref(snap_after);
    /* Raising the limit lets the run continue. */
    json_t *ov = sq("{'limits.max_cells': 4}");
    st_error e2 = {0};
    CHECK(st_sim_set(s, ov, &e2) == ST_OK, "st_sim_set raises max_cells (%s)", e2.message);
    json_decref(ov);
    CHECK(step(s, 1) == ST_OK && st_sim_ncells(s) == 4, "after raising the limit the divisions happen (%d)", st_sim_ncells(s));
    st_sim_free(s);

    /* Exactly at the limit is allowed: 2 cells + 1 division = max 3. */
    s = cyc(0.01,
            "{'x': 1, 'y': 1, 'z': 0.5, 'type': 'prolif', 'age': 13, 'g1': 3},"
            "{'x': 3, 'y': 1, 'z': 0.5, 'type': 'prolif', 'age': 1, 'g1': 3}",
            "'limits': {'max_cells': 3}");
    CHECK(step(s, 1) == ST_OK && st_sim_ncells(s) == 3, "a division reaching max_cells exactly is allowed");
    st_sim_free(s);

    /* With sloughing in the same step: "state intact" must hold too. */
    s = cyc(0.01,
            "{'x': 1, 'y': 1, 'z': 0.5, 'type': 'prolif', 'age': 13, 'g1': 3},"
            "{'x': 3, 'y': 1, 'z': 0.5, 'type': 'prolif', 'age': 13, 'g1': 3},"
            "{'x': 5, 'y': 1, 'z': 11, 'type': 'diff', 'age': 1}",
            "'limits': {'max_cells': 3}, 'slough': {'height': 10}");
    before = st_sim_snapshot(s);
    memset(&e, 0, sizeof e);
    rc = st_sim_step(s, 1, NULL, &e);
    after = st_sim_snapshot(s);
    CHECK(rc == ST_ERR_MAX_CELLS, "slough + two divisions past max_cells: ST_ERR_MAX_CELLS");
    CHECK(st_sim_ncells(s) == 3 && dumps_equal(before, after),
          "max_cells with a slough in the same step: state intact (cells %d, expected 3 with the high cell still there)",
          st_sim_ncells(s));
    json_decref(before);
    json_decref(after);
    st_sim_free(s);

    /* Runaway proliferation from a grid stops at the limit, state finite. */
    s = mk("{'forces': {'repulsion': {'k': 15}}, 'cycle': {}, 'membrane': {}, 'integrator': {'dt': 0.008333333333333333},"
           " 'cells': {'grid': {'nx': 4, 'ny': 4, 'z': 0}}, 'limits': {'max_cells': 100}, 'seed': 5}");
    memset(&e, 0, sizeof e);
    rc = ST_OK;
    for (int k = 0; k < 200 && rc == ST_OK; k++) rc = st_sim_step(s, 60, NULL, &e);
    int fin = 1;
    for (int i = 0; i < 3 * s->n; i++) fin &= isfinite(s->pos[i]);
    CHECK(rc == ST_ERR_MAX_CELLS && st_sim_ncells(s) <= 100 && fin, "runaway growth stops with max_cells at %d cells (%s)",
          st_sim_ncells(s), e.message);
    st_sim_free(s);
}

/* A failed step is undone completely, also when its events (sloughing,
 * division, release, detachment) ran before its mechanics failed: the
 * snapshot (cells, ids, links, ages, RNG, counters; not the velocities, which
 * every integrator recomputes, nor the force evaluations spent) equals the one
 * before the attempt, and the
 * run then goes on as if the attempt never happened. The failure is forced by
 * a movement threshold no step can meet. (Not at the locality sort's steps:
 * the sort comes before the events and is kept, an equivalent state.) */
static json_t *snap_novel(const st_sim *s) {
    json_t *j = st_sim_snapshot(s), *c = json_object_get(j, "cells");
    json_object_del(c, "vx");
    json_object_del(c, "vy");
    json_object_del(c, "vz");
    json_object_del(json_object_get(j, "counters"), "nevals"); /* the work the failed attempt did stays counted */
    return j;
}

static void test_undo_events(void) {
    json_t *sc = st_scene_preset("paper-base");
    st_error e = {0};
    st_sim *s = st_sim_new(sc, -1, &e), *t = st_sim_new(sc, -1, &e);
    json_decref(sc);
    CHECK(s && t, "paper-base built twice");
    if (!s || !t) return;
    st_sim_step(s, 24000, NULL, &e); /* 200 h: a full tissue, sloughing and divisions in many steps */
    st_sim_step(t, 24000, NULL, &e);
    json_t *tight = json_pack("{s:f}", "limits.movement_threshold", 1e-12),
           *loose = json_pack("{s:f}", "limits.movement_threshold", 1.5);
    int same = 1, failed = 1, with_events = 0, both = 0, k;
    /* 800 attempts, and on until 3 of them had both events (a trajectory
     * changed at round-off has them at other steps), at most 4000. */
    for (k = 0; k < 4000 && (k < 800 || both < 3 || with_events < 20); k++) {
        if (s->steps % ST_SORT_EVERY == 0) { /* the locality sort runs before a step's events and stays */
            st_sim_step(s, 1, NULL, &e);
            st_sim_step(t, 1, NULL, &e);
            continue;
        }
        json_t *before = snap_novel(s);
        long births = s->births_total, deaths = s->deaths_total;
        int n = s->n;
        st_status rc = st_sim_set(s, tight, &e);
        if (!rc) rc = st_sim_step(s, 1, NULL, &e);
        failed &= rc == ST_ERR_UNSTABLE;
        st_sim_set(s, loose, &e);
        json_t *after = snap_novel(s);
        same &= json_equal(before, after);
        json_decref(before);
        json_decref(after);
        st_sim_step(s, 1, NULL, &e);
        st_sim_step(t, 1, NULL, &e);
        with_events += s->births_total != births || s->deaths_total != deaths || s->n != n;
        both += s->births_total != births && s->deaths_total != deaths; /* a daughter may take a sloughed slot */
    }
    CHECK(failed, "every forced attempt failed (unstable)");
    CHECK(same, "each failed attempt left the state as it was");
    CHECK(with_events >= 20 && both >= 3, "%d of the %d steps had divisions or sloughing, %d both (the journal was "
          "exercised)", with_events, k, both);
    CHECK(s->n == t->n && !memcmp(s->pos, t->pos, sizeof(double) * 3 * (size_t)s->n) &&
              !memcmp(s->id, t->id, sizeof(long long) * (size_t)s->n),
          "the run with forced failures over %d steps equals the run without them, bit for bit (%d cells)", k, s->n);
    json_decref(tight);
    json_decref(loose);
    st_sim_free(s);
    st_sim_free(t);
}

int main(void) {
    test_timing();
    test_placement();
    test_g1_draws();
    test_pair_release();
    test_initial_ages();
    test_max_cells();
    test_undo_events();
    return CHECK_DONE();
}
