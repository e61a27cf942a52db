/* test_stats.c -- the statistics of MODEL.md on hand-built configurations:
 * counts, basal density, mean velocity per direction and mean speed (against
 * velocities computed here from the closed forms), deaths and the death rate,
 * and sampling at the scene's interval. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "internal.h"
#include "scene_text.h"


static st_sim *mk(const char *text) { return mk_or_exit(text); }

static double fnum(json_t *o, const char *k) { return json_number_value(json_object_get(o, k)); }

static double f_model(double b, double gamma) {
    double c = sqrt(1.0 / (2.0 * gamma));
    return (b + c) * exp(-gamma * (b + c) * (b + c)) - c * exp(-gamma * (b * b + c * c));
}

/* The hand-built configuration: W = 8, D = 5, 7 cells. */
static const char *HAND =
    "{'domain': {'width': 8, 'depth': 5, 'height': 10},"
    " 'forces': {'repulsion': {'k': 15}, 'membrane_adhesion': {'alpha_prolif': 50, 'alpha_diff': 10, 'mode': 'anchor'}},"
    " 'integrator': {'method': 'euler', 'dt': 0.01}, 'stats': {'interval': 0.05},"
    " 'cells': {'list': ["
    "  {'x': 1, 'y': 1, 'z': 0.3, 'type': 'prolif', 'age': 0, 'attached': true, 'anchor_x': 1.4, 'anchor_y': 0.8},"
    "  {'x': 4, 'y': 1, 'z': 0.5, 'type': 'prolif', 'age': 0, 'attached': true},"
    "  {'x': 6, 'y': 1, 'z': 0.5, 'type': 'prolif', 'age': 0, 'attached': false},"
    "  {'x': 1, 'y': 3, 'z': 0.2, 'type': 'diff', 'age': 0, 'attached': true, 'anchor_x': 0.9, 'anchor_y': 3.1},"
    "  {'x': 4, 'y': 3, 'z': 2.0, 'type': 'diff', 'age': 0},"
    "  {'x': 4.6, 'y': 3, 'z': 2.0, 'type': 'diff', 'age': 0},"
    "  {'x': 6.5, 'y': 3.5, 'z': 0.0, 'type': 'prolif', 'age': 0, 'attached': true}]}}";

/* Velocities of HAND by hand (eta = 1). */
static void hand_velocities(double v[7][3]) {
    memset(v, 0, sizeof(double) * 21);
    struct {
        int i;
        double r[3], a[2], alpha;
    } m[] = {{0, {1, 1, 0.3}, {1.4, 0.8}, 50}, {1, {4, 1, 0.5}, {4, 1}, 50}, {3, {1, 3, 0.2}, {0.9, 3.1}, 10}};
    for (int k = 0; k < 3; k++) {
        double w[3] = {m[k].a[0] - m[k].r[0], m[k].a[1] - m[k].r[1], -m[k].r[2]};
        double da = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
        double g = -m[k].alpha * f_model(2 * da, 7) / da;
        for (int c = 0; c < 3; c++) v[m[k].i][c] = g * w[c];
    }
    double g = 15 * log(0.6); /* cells 4 and 5, d = 0.6 along +x */
    v[4][0] = g;
    v[5][0] = -g;
}

static void test_hand(void) {
    st_sim *s = mk(HAND);
    json_t *l = st_sim_stats_latest(s);
    CHECK(fnum(l, "cells") == 7 && fnum(l, "prolif") == 4 && fnum(l, "diff") == 3, "counts: 7 cells, 4 prolif, 3 diff");
    CHECK(fnum(l, "attached") == 4 && fnum(l, "attached_prolif") == 3, "attached 4, attached_prolif 3 (%g, %g)", fnum(l, "attached"),
          fnum(l, "attached_prolif"));
    CHECK_NEAR(fnum(l, "basal_density"), 3 * 100.0 / (8 * 5), 1e-12, "basal density = attached_prolif * 100 / (W D)");
    double v[7][3];
    hand_velocities(v);
    double mv[3] = {0, 0, 0}, sp = 0;
    for (int i = 0; i < 7; i++) {
        for (int c = 0; c < 3; c++) mv[c] += v[i][c] / 7;
        sp += sqrt(v[i][0] * v[i][0] + v[i][1] * v[i][1] + v[i][2] * v[i][2]) / 7;
    }
    CHECK(fabs(mv[0]) > 1e-3 && fabs(mv[1]) > 1e-3 && mv[2] < -1e-3, "hand configuration has non-trivial mean velocities");
    CHECK_NEAR(fnum(l, "vx"), mv[0], 1e-12, "mean vx at t = 0 (hand computation)");
    CHECK_NEAR(fnum(l, "vy"), mv[1], 1e-12, "mean vy at t = 0");
    CHECK_NEAR(fnum(l, "vz"), mv[2], 1e-12, "mean vz at t = 0");
    CHECK_NEAR(fnum(l, "speed"), sp, 1e-12, "mean speed at t = 0 (mean |v|, not |mean v|)");
    CHECK(fnum(l, "speed") > sqrt(mv[0] * mv[0] + mv[1] * mv[1] + mv[2] * mv[2]) + 1, "speed differs from |mean velocity|");
    CHECK(fnum(l, "deaths") == 0 && fnum(l, "death_rate") == 0, "no deaths at t = 0");
    CHECK(fabs(fnum(l, "t")) == 0, "t = 0");
    json_decref(l);

    /* After one Euler step the statistics report the velocities of the step
     * (displacement / dt), and the counts as they are. */
    double p0[21];
    memcpy(p0, s->pos, sizeof p0);
    st_error e = {0};
    st_sim_step(s, 1, NULL, &e);
    l = st_sim_stats_latest(s);
    double dm[3] = {0, 0, 0};
    for (int i = 0; i < 7; i++)
        for (int c = 0; c < 3; c++) {
            double d = s->pos[3 * i + c] - p0[3 * i + c];
            if (c == 0 && d > 4) d -= 8;
            if (c == 0 && d < -4) d += 8;
            if (c == 1 && d > 2.5) d -= 5;
            if (c == 1 && d < -2.5) d += 5;
            dm[c] += d / 0.01 / 7;
        }
    CHECK_NEAR(fnum(l, "vx"), dm[0], 1e-9, "mean vx after a step = mean displacement / dt");
    CHECK_NEAR(fnum(l, "vy"), dm[1], 1e-9, "mean vy after a step = mean displacement / dt");
    CHECK_NEAR(fnum(l, "vz"), dm[2], 1e-9, "mean vz after a step = mean displacement / dt");
    json_decref(l);
    st_sim_free(s);
}

static void test_counts_after_events(void) {
    /* Attachment by projection counts; differentiated attached cells count in
     * attached but not attached_prolif. */
    st_sim *s = mk("{'domain': {'width': 5, 'depth': 4, 'height': 10}, 'membrane': {}, 'integrator': {'dt': 0.01},"
                   " 'cells': {'list': [{'x': 1, 'y': 1, 'z': -0.1, 'type': 'prolif', 'age': 0},"
                   " {'x': 2, 'y': 1, 'z': -0.1, 'type': 'diff', 'age': 0}, {'x': 3, 'y': 1, 'z': 0, 'type': 'prolif', 'age': 0},"
                   " {'x': 4, 'y': 1, 'z': 2, 'type': 'prolif', 'age': 0}]}}");
    json_t *l = st_sim_stats_latest(s);
    CHECK(fnum(l, "attached") == 0, "nothing attached before the first step");
    json_decref(l);
    st_error e = {0};
    st_sim_step(s, 1, NULL, &e);
    l = st_sim_stats_latest(s);
    CHECK(fnum(l, "attached") == 3 && fnum(l, "attached_prolif") == 2 && fnum(l, "prolif") == 3 && fnum(l, "diff") == 1,
          "after projection: attached 3, attached_prolif 2");
    CHECK_NEAR(fnum(l, "basal_density"), 2 * 100.0 / 20, 1e-12, "basal density on a 5 x 4 base");
    json_decref(l);
    st_sim_free(s);

    /* paper-fill: after one step all 100 prolif cells are attached (headline 100, density 100). */
    json_t *pf = st_scene_preset("paper-fill");
    s = st_sim_new(pf, -1, &e);
    json_decref(pf);
    st_sim_step(s, 1, NULL, &e);
    l = st_sim_stats_latest(s);
    CHECK(fnum(l, "attached_prolif") == 100 && fnum(l, "basal_density") == 100, "paper-fill after one step: 100 attached prolif, density 100");
    json_decref(l);
    st_sim_free(s);
}

static void test_deaths_and_sampling(void) {
    st_sim *s = mk("{'domain': {'width': 10, 'depth': 10, 'height': 10}, 'slough': {'height': 10},"
                   " 'integrator': {'dt': 0.01}, 'stats': {'interval': 0.1}, 'cells': {'list': ["
                   " {'x': 1, 'y': 1, 'z': 11, 'age': 0}, {'x': 2, 'y': 1, 'z': 11, 'age': 0}, {'x': 3, 'y': 1, 'z': 12, 'age': 0},"
                   " {'x': 1, 'y': 2, 'z': 1, 'age': 0}, {'x': 2, 'y': 2, 'z': 1, 'age': 0}, {'x': 3, 'y': 2, 'z': 1, 'age': 0},"
                   " {'x': 4, 'y': 2, 'z': 1, 'age': 0}, {'x': 5, 'y': 2, 'z': 1, 'age': 0}]}}");
    st_error e = {0};
    st_sim_step(s, 4, NULL, &e);
    json_t *l = st_sim_stats_latest(s);
    /* Mid-interval: 3 deaths so far, over 5 cells and 0.04 h. */
    CHECK(fnum(l, "deaths") == 3 && fnum(l, "deaths_total") == 3, "latest mid-interval: 3 deaths");
    CHECK_NEAR(fnum(l, "death_rate"), 3.0 / 5 / 0.04, 1e-6, "latest death rate = deaths / cells / elapsed part of the interval");
    json_decref(l);
    st_sim_step(s, 21, NULL, &e); /* t = 0.25 */
    json_t *st = st_sim_stats_json(s, -1);
    json_t *ser = json_object_get(st, "series");
    json_t *t = json_object_get(ser, "t"), *d = json_object_get(ser, "deaths"), *r = json_object_get(ser, "death_rate"),
           *c = json_object_get(ser, "cells");
    CHECK(json_array_size(t) == 3, "samples at t = 0, 0.1, 0.2 (%zu)", json_array_size(t));
    int tok = 1;
    for (size_t k = 0; k < json_array_size(t); k++) tok &= fabs(json_number_value(json_array_get(t, k)) - 0.1 * k) < 1e-9;
    CHECK(tok, "sample times are the multiples of the interval");
    CHECK(json_integer_value(json_array_get(d, 1)) == 3 && json_integer_value(json_array_get(d, 2)) == 0,
          "deaths per interval: 3 then 0");
    CHECK_NEAR(json_number_value(json_array_get(r, 1)), 3.0 / 5 / 0.1, 1e-6, "death rate = 3 / 5 cells / 0.1 h = 6 per h");
    CHECK(json_integer_value(json_array_get(c, 0)) == 8 && json_integer_value(json_array_get(c, 1)) == 5, "cells series 8, 5");
    /* All series have the same length. */
    const char *k;
    json_t *col;
    int same = 1;
    json_object_foreach(ser, k, col) same &= json_array_size(col) == 3;
    CHECK(same, "every series column has one value per sample");
    json_decref(st);
    st = st_sim_stats_json(s, 0.05);
    CHECK(json_array_size(json_object_get(json_object_get(st, "series"), "t")) == 2, "since = 0.05 returns the samples after it");
    json_decref(st);
    st_sim_free(s);

    /* The default interval (6 h) at dt = 1/120: samples at 0, 6, 12. */
    s = mk("{'integrator': {'dt': 0.008333333333333333}, 'cells': {'list': [{'x': 1, 'y': 1, 'z': 1, 'age': 0}]}}");
    st_sim_run_until(s, 12.5, &e);
    st = st_sim_stats_json(s, -1);
    t = json_object_get(json_object_get(st, "series"), "t");
    CHECK(json_array_size(t) == 3 && fabs(json_number_value(json_array_get(t, 1)) - 6) < 1e-9 &&
              fabs(json_number_value(json_array_get(t, 2)) - 12) < 1e-9,
          "default interval 6 h: samples at 0, 6, 12 (%zu samples)", json_array_size(t));
    json_decref(st);
    st_sim_free(s);
}

static st_sim *preset_run(const char *name, const char *set_path, double v, double hours) {
    json_t *sc = st_scene_preset(name);
    if (set_path) {
        json_t *j = json_real(v);
        st_scene_set(sc, set_path, j, NULL);
        json_decref(j);
    }
    st_error e = {0};
    st_sim *s = st_sim_new(sc, -1, &e);
    json_decref(sc);
    if (s) st_sim_run_until(s, hours, &e);
    return s;
}

/* `latest` at a sample's time is that sample's interval (deaths, their
 * rate), as the series row says, not the empty interval after it. */
static void test_latest_on_a_sample(void) {
    st_sim *s = preset_run("dense-packing", NULL, 0, 6);
    json_t *all = st_sim_stats_json(s, -INFINITY), *l = json_object_get(all, "latest");
    json_t *d = json_object_get(json_object_get(all, "series"), "deaths"),
           *r = json_object_get(json_object_get(all, "series"), "death_rate");
    double last_d = json_number_value(json_array_get(d, json_array_size(d) - 1)),
           last_r = json_number_value(json_array_get(r, json_array_size(r) - 1));
    CHECK(fabs(fnum(l, "t") - 6) < 1e-9 && last_d > 0 && fnum(l, "deaths") == last_d && fnum(l, "death_rate") == last_r,
          "latest at t = 6 h (a sample): deaths %g and rate %g as the series' %g and %g", fnum(l, "deaths"),
          fnum(l, "death_rate"), last_d, last_r);
    json_decref(all);
    st_sim_free(s);
}

/* Forward Euler beyond dt lambda_max = 2 in the bulk (k = 50 on the dense
 * packing: the estimate 2.3-2.7 at every sample) is flagged in `latest`; the
 * reference k = 15 (0.8) and a single sample above 2 (a division's stiff
 * spring) are not; nor is an implicit method at k = 50. */
static void test_chatter_warning(void) {
    struct {
        const char *what, *path;
        double v;
        int want;
    } C[] = {{"k = 50, euler", "forces.repulsion.k", 50, 1}, {"k = 15, euler", NULL, 0, 0}};
    for (size_t c = 0; c < sizeof C / sizeof C[0]; c++) {
        st_sim *s = preset_run("dense-packing", C[c].path, C[c].v, 12);
        json_t *l = st_sim_stats_latest(s);
        json_t *w = json_object_get(l, "warning");
        CHECK(C[c].want ? json_is_string(w) && strstr(json_string_value(w), "stability limit") : json_is_null(w),
              "%s: %s", C[c].what, C[c].want ? "warned" : "no warning");
        json_decref(l);
        st_sim_free(s);
    }
    { /* a smaller dt set later: the samples at the old dt no longer count */
        st_sim *s = preset_run("dense-packing", "forces.repulsion.k", 50, 12);
        json_t *ov = json_pack("{s:f}", "integrator.dt", 0.002);
        st_error e = {0};
        st_status rc = st_sim_set(s, ov, &e);
        json_decref(ov);
        if (rc == ST_OK) rc = st_sim_run_until(s, 24, &e);
        json_t *l = st_sim_stats_latest(s);
        CHECK(rc == ST_OK && json_is_null(json_object_get(l, "warning")),
              "k = 50, euler, then dt = 0.002 h for 12 h more: the old warning is gone (%s)", e.message);
        json_decref(l);
        st_sim_free(s);
    }
    json_t *sc = st_scene_preset("dense-packing");
    json_t *k = json_real(50), *m = json_string("ros2");
    st_scene_set(sc, "forces.repulsion.k", k, NULL);
    st_scene_set(sc, "integrator.method", m, NULL);
    json_decref(k);
    json_decref(m);
    st_error e = {0};
    st_sim *s = st_sim_new(sc, -1, &e);
    json_decref(sc);
    st_sim_run_until(s, 12, &e);
    json_t *l = st_sim_stats_latest(s);
    CHECK(json_is_null(json_object_get(l, "warning")), "k = 50, ros2: no warning");
    json_decref(l);
    st_sim_free(s);
    s = preset_run("paper-fill", NULL, 0, 120); /* one sample at 2.97 (t = 66 h), the rest below 0.8 */
    l = st_sim_stats_latest(s);
    CHECK(json_is_null(json_object_get(l, "warning")), "paper-fill 120 h: a lone division spike is not flagged");
    json_decref(l);
    st_sim_free(s);
}

int main(void) {
    test_hand();
    test_counts_after_events();
    test_deaths_and_sampling();
    test_latest_on_a_sample();
    test_chatter_warning();
    return CHECK_DONE();
}
