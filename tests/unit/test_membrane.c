/* test_membrane.c -- the basal membrane (projection with the jiggle,
 * attachment, anchors), detachment in both adhesion modes, pinning of
 * proliferative heights and sloughing at the top (MODEL.md). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "internal.h"
#include "scene_text.h"


static st_sim *mk(const char *text) { return mk_or_exit(text); }

/* A scene with the given top-level members and cells. */
static st_sim *sc(const char *members, const char *cells) {
    size_t cap = strlen(members) + strlen(cells) + 512;
    char *b = malloc(cap);
    snprintf(b, cap,
             "{'domain': {'width': 10, 'depth': 10, 'height': 10}, 'integrator': {'method': 'euler', 'dt': 0.01},"
             " 'stats': {'interval': 1}, %s, 'cells': {'list': [%s]}}",
             members, cells);
    st_sim *s = mk(b);
    free(b);
    return s;
}

static st_status step(st_sim *s, long n) {
    st_error e = {0};
    st_status rc = st_sim_step(s, n, NULL, &e);
    if (rc) fprintf(stderr, "step: %s\n", e.message);
    return rc;
}

static json_t *latest(st_sim *s) { return st_sim_stats_latest(s); }
static long long ival(json_t *o, const char *k) { return (long long)json_integer_value(json_object_get(o, k)); }

/* ----- projection ------------------------------------------------------------ */

static void test_projection(void) {
    /* No forces: positions change only through the membrane. */
    st_sim *s = sc("'membrane': {'jiggle': 0.05}",
                   "{'x': 2.5, 'y': 3.5, 'z': -0.3, 'type': 'prolif', 'age': 1},"
                   "{'x': 4.25, 'y': 6.75, 'z': 0, 'type': 'diff', 'age': 1},"
                   "{'x': 7, 'y': 1, 'z': 0.2, 'type': 'prolif', 'age': 1},"
                   "{'x': 8, 'y': 8, 'z': -5, 'type': 'diff', 'age': 1}");
    CHECK(!s->attached[0] && !s->attached[1] && !s->attached[3], "list cells start unattached (default)");
    step(s, 1);
    CHECK(s->pos[2] >= 0 && s->pos[2] < 0.05, "z = -0.3 -> z in [0, 0.05): %.6f", s->pos[2]);
    CHECK(s->pos[0] == 2.5 && s->pos[1] == 3.5, "projection keeps x, y");
    CHECK(s->attached[0], "projected cell becomes attached");
    CHECK(s->anchor[0] == 2.5 && s->anchor[1] == 3.5, "anchor at (x, y) of the projected cell");
    CHECK(s->attached[1] && s->pos[5] == 0 && s->anchor[2] == 4.25 && s->anchor[3] == 6.75,
          "exactly z = 0: attached, no jiggle (z stays 0), anchor (x, y)");
    CHECK(!s->attached[2] && s->pos[8] == 0.2, "z = 0.2 > 0: untouched, not attached");
    CHECK(s->pos[11] >= 0 && s->pos[11] < 0.05 && s->attached[3], "far below (z = -5): projected and attached (z %.4f)", s->pos[11]);
    json_t *l = latest(s);
    CHECK(ival(l, "attached") == 3 && ival(l, "attached_prolif") == 1, "statistics count the attachments (%lld, %lld)",
          ival(l, "attached"), ival(l, "attached_prolif"));
    json_decref(l);
    st_sim_free(s);

    /* The jiggle's distribution: 2000 cells below the membrane. */
    int n = 2000;
    char *cells = malloc(200 * (size_t)n);
    size_t off = 0;
    for (int i = 0; i < n; i++)
        off += (size_t)sprintf(cells + off, "%s{'x': %g, 'y': %g, 'z': -0.01, 'type': 'diff', 'age': 0}", i ? ", " : "",
                               (i % 50) * 0.2, (i / 50) * 0.25);
    s = sc("'membrane': {'jiggle': 0.05}", cells);
    step(s, 1);
    double mn = 1, mx = -1, sum = 0;
    int att = 0;
    for (int i = 0; i < n; i++) {
        double z = s->pos[3 * i + 2];
        mn = fmin(mn, z);
        mx = fmax(mx, z);
        sum += z;
        att += s->attached[i];
    }
    CHECK(mn >= 0 && mx < 0.05, "jiggle within [0, 0.05): %.6f .. %.6f", mn, mx);
    CHECK(mn < 0.001 && mx > 0.049, "jiggle spread over [0, 0.05) (2000 draws)");
    /* U(0, 0.05): mean 0.025, se 0.05/sqrt(12*2000) = 3.2e-4 */
    CHECK_NEAR(sum / n, 0.025, 0.0016, "mean jiggle = 0.025 (5 se)");
    CHECK(att == n, "all 2000 attached");
    st_sim_free(s);

    /* jiggle = 0.2 widens the range; jiggle = 0 puts cells at z = 0. */
    s = sc("'membrane': {'jiggle': 0.2}", cells);
    step(s, 1);
    mx = 0;
    mn = 1;
    for (int i = 0; i < n; i++) mx = fmax(mx, s->pos[3 * i + 2]), mn = fmin(mn, s->pos[3 * i + 2]);
    CHECK(mx > 0.19 && mx < 0.2 && mn >= 0, "jiggle 0.2: z in [0, 0.2) (max %.4f)", mx);
    st_sim_free(s);
    s = sc("'membrane': {'jiggle': 0}", cells);
    step(s, 1);
    mx = 0;
    for (int i = 0; i < n; i++) mx = fmax(mx, fabs(s->pos[3 * i + 2]));
    CHECK(mx == 0, "jiggle 0: projected to z = 0 exactly");
    st_sim_free(s);
    free(cells);

    /* Without the membrane component nothing is projected. */
    s = sc("'slough': {'height': 10}", "{'x': 1, 'y': 1, 'z': -0.5, 'age': 0}");
    step(s, 1);
    CHECK(s->pos[2] == -0.5 && !s->attached[0], "no membrane component: z < 0 stays, no attachment");
    st_sim_free(s);

    /* A new contact moves the attachment point: an attached cell that is
     * projected again gets the anchor of its new (x, y). */
    s = sc("'membrane': {}, 'forces': {'repulsion': {'k': 15}}",
           "{'x': 5, 'y': 5, 'z': 0.01, 'type': 'prolif', 'age': 0, 'attached': true, 'anchor_x': 4, 'anchor_y': 4},"
           "{'x': 5.3, 'y': 5, 'z': 0.3, 'type': 'diff', 'age': 0}");
    /* Repulsion pushes cell 0 down-left below z = 0. */
    step(s, 1);
    CHECK(s->attached[0] && s->anchor[0] == s->pos[0] && s->anchor[1] == s->pos[1] && s->pos[0] < 5,
          "re-contact moves the anchor to the new (x, y) = (%.4f, %.4f)", s->anchor[0], s->anchor[1]);
    st_sim_free(s);
}

/* ----- detachment ---------------------------------------------------------------- */

static void test_detach(void) {
    const char *cells =
        "{'x': 5, 'y': 5, 'z': 1.6, 'type': 'prolif', 'age': 0, 'attached': true},"                  /* z > 1.5 */
        "{'x': 2, 'y': 2, 'z': 1.0, 'type': 'prolif', 'age': 0, 'attached': true, 'anchor_x': 3.2, 'anchor_y': 2},"
        /* d_a = sqrt(1.44 + 1) = 1.562 > 1.5 but z < 1.5 */
        "{'x': 8, 'y': 8, 'z': 1.4, 'type': 'prolif', 'age': 0, 'attached': true},"                  /* d_a = z = 1.4 */
        "{'x': 0.1, 'y': 8, 'z': 0.5, 'type': 'prolif', 'age': 0, 'attached': true, 'anchor_x': 9.0, 'anchor_y': 8}";
    /* last: anchor across x = W, periodic d_a = sqrt(1.21 + 0.25) = 1.208 (stays); without the
     * minimum image it would be 8.9 (detach). */
    st_sim *s = sc("'membrane': {}, 'forces': {'membrane_adhesion': {'mode': 'anchor', 'detach': 1.5}}", cells);
    step(s, 1);
    CHECK(!s->attached[0], "anchor mode: d_a = 1.6 >= 1.5 detaches");
    CHECK(!s->attached[1], "anchor mode: d_a = 1.56 (z = 1.0) detaches");
    CHECK(s->attached[2], "anchor mode: d_a = 1.4 stays attached");
    CHECK(s->attached[3], "anchor mode: periodic d_a = 1.21 across x = W stays attached");
    st_sim_free(s);

    s = sc("'membrane': {}, 'forces': {'membrane_adhesion': {'mode': 'vertical', 'detach': 1.5}}", cells);
    step(s, 1);
    CHECK(!s->attached[0], "vertical mode: z = 1.6 >= 1.5 detaches");
    CHECK(s->attached[1], "vertical mode: z = 1.0 stays attached whatever the anchor");
    CHECK(s->attached[2], "vertical mode: z = 1.4 stays attached");
    st_sim_free(s);

    /* Exactly at 1.5: detach (>=). A different detach distance. */
    s = sc("'membrane': {}, 'forces': {'membrane_adhesion': {'mode': 'vertical', 'detach': 1.5}}",
           "{'x': 5, 'y': 5, 'z': 1.5, 'type': 'prolif', 'age': 0, 'attached': true}");
    step(s, 1);
    CHECK(!s->attached[0], "vertical mode: z = 1.5 exactly detaches (z >= 1.5)");
    st_sim_free(s);
    s = sc("'membrane': {}, 'forces': {'membrane_adhesion': {'mode': 'anchor', 'detach': 0.8}}",
           "{'x': 5, 'y': 5, 'z': 0.9, 'type': 'prolif', 'age': 0, 'attached': true},"
           "{'x': 2, 'y': 5, 'z': 0.7, 'type': 'prolif', 'age': 0, 'attached': true}");
    step(s, 1);
    CHECK(!s->attached[0] && s->attached[1], "detach 0.8: z = 0.9 detaches, 0.7 stays");
    st_sim_free(s);

    /* A detached cell feels no membrane force any more: its z does not move. */
    s = sc("'membrane': {}, 'forces': {'membrane_adhesion': {'mode': 'vertical', 'alpha_prolif': 50}}",
           "{'x': 5, 'y': 5, 'z': 1.6, 'type': 'prolif', 'age': 0, 'attached': true},"
           "{'x': 2, 'y': 5, 'z': 0.4, 'type': 'prolif', 'age': 0, 'attached': true}");
    step(s, 1);
    double fexp = 50 * ((0.8 + sqrt(1.0 / 14)) * exp(-7 * pow(0.8 + sqrt(1.0 / 14), 2)) -
                        sqrt(1.0 / 14) * exp(-7 * (0.64 + 1.0 / 14)));
    CHECK(s->pos[2] == 1.6, "detached cell does not move (no force)");
    CHECK_NEAR((s->pos[5] - 0.4) / 0.01, fexp, 1e-9, "attached cell at z = 0.4 moves down by dt alpha* f(0.8)");
    st_sim_free(s);
}

/* ----- pinning -------------------------------------------------------------------- */

static void test_pin(void) {
    const char *cells = "{'x': 5, 'y': 5, 'z': 0.5, 'type': 'prolif', 'age': 0},"
                        "{'x': 5.3, 'y': 5, 'z': 0.9, 'type': 'diff', 'age': 0},"
                        "{'x': 2, 'y': 2, 'z': 0, 'type': 'prolif', 'age': 0},"
                        "{'x': 2.2, 'y': 2, 'z': 0.4, 'type': 'prolif', 'age': 0}";
    st_sim *s = sc("'membrane': {}, 'forces': {'repulsion': {'k': 15}}, 'pin_prolif': true", cells);
    double x0 = s->pos[0], dz1 = s->pos[5];
    for (int k = 0; k < 20; k++) step(s, 1);
    CHECK(s->pos[2] == 0.5, "pinned proliferative z stays exactly 0.5 (%.17g)", s->pos[2]);
    CHECK(s->pos[0] != x0, "pinned cell still moves in x (%.6f)", s->pos[0]);
    CHECK(s->pos[5] != dz1, "differentiated cell's z is not pinned (%.6f)", s->pos[5]);
    CHECK(s->pos[8] == 0 && s->attached[2], "pinned cell at z = 0 pushed down stays at z = 0 and attached");
    CHECK(s->pos[11] == 0.4, "pinned cell at z = 0.4 keeps z under repulsion from below");
    st_sim_free(s);
    s = sc("'membrane': {}, 'forces': {'repulsion': {'k': 15}}, 'pin_prolif': false", cells);
    step(s, 1);
    CHECK(s->pos[2] != 0.5 && s->pos[11] != 0.4, "without the pin proliferative z moves (%.6f)", s->pos[2]);
    st_sim_free(s);
}

/* ----- sloughing -------------------------------------------------------------------- */

static void test_slough(void) {
    st_sim *s = sc("'slough': {'height': 10}, 'stats': {'interval': 0.1}",
                   "{'x': 1, 'y': 1, 'z': 10.5, 'type': 'diff', 'age': 0, 'id': 1},"
                   "{'x': 2, 'y': 1, 'z': 10, 'type': 'diff', 'age': 0, 'id': 2},"
                   "{'x': 3, 'y': 1, 'z': 12, 'type': 'diff', 'age': 0, 'id': 3},"
                   "{'x': 4, 'y': 1, 'z': 5, 'type': 'prolif', 'age': 0, 'id': 4},"
                   "{'x': 5, 'y': 1, 'z': 10.000001, 'type': 'prolif', 'age': 0, 'id': 5}");
    CHECK(st_sim_ncells(s) == 5, "cells above H exist until the first step");
    step(s, 1);
    CHECK(st_sim_ncells(s) == 2, "three cells above H = 10 sloughed at the start of the step (%d left)", st_sim_ncells(s));
    json_t *d = st_sim_cells_json(s);
    int has2 = 0, has4 = 0;
    json_t *c;
    size_t i;
    json_array_foreach(json_object_get(d, "cells"), i, c) {
        has2 |= json_integer_value(json_object_get(c, "id")) == 2;
        has4 |= json_integer_value(json_object_get(c, "id")) == 4;
    }
    CHECK(has2 && has4, "z = H exactly is not sloughed (z > H); z = 5 stays");
    json_decref(d);
    json_t *l = latest(s);
    CHECK(ival(l, "deaths_total") == 3, "deaths_total = 3 (%lld)", ival(l, "deaths_total"));
    json_decref(l);
    /* Sampled every 0.1 h (10 steps): the sample at t = 0.1 holds the 3 deaths. */
    step(s, 9);
    json_t *st = st_sim_stats_json(s, -1);
    json_t *ser = json_object_get(st, "series");
    json_t *deaths = json_object_get(ser, "deaths"), *ts = json_object_get(ser, "t"), *rate = json_object_get(ser, "death_rate");
    CHECK(json_array_size(ts) == 2, "samples at t = 0 and 0.1 (%zu)", json_array_size(ts));
    CHECK(json_integer_value(json_array_get(deaths, 1)) == 3, "deaths in the interval = 3");
    CHECK_NEAR(json_number_value(json_array_get(rate, 1)), 3.0 / 2 / 0.1, 1e-6, "death rate = deaths / cells / interval");
    json_decref(st);
    step(s, 10);
    st = st_sim_stats_json(s, -1);
    deaths = json_object_get(json_object_get(st, "series"), "deaths");
    CHECK(json_array_size(deaths) == 3 && json_integer_value(json_array_get(deaths, 2)) == 0,
          "the next interval counts no deaths");
    json_decref(st);
    st_sim_free(s);

    /* A custom slough height, and the default (domain.height). */
    s = sc("'slough': {'height': 4}", "{'x': 1, 'y': 1, 'z': 4.5, 'age': 0}, {'x': 2, 'y': 1, 'z': 3.5, 'age': 0}");
    step(s, 1);
    CHECK(st_sim_ncells(s) == 1, "slough.height 4: z = 4.5 removed, 3.5 kept");
    st_sim_free(s);
    s = mk("{'domain': {'width': 10, 'depth': 10, 'height': 6}, 'slough': {}, 'integrator': {'dt': 0.01},"
           " 'cells': {'list': [{'x': 1, 'y': 1, 'z': 6.5, 'age': 0}, {'x': 2, 'y': 1, 'z': 5.5, 'age': 0}]}}");
    step(s, 1);
    CHECK(st_sim_ncells(s) == 1, "slough without height uses domain.height = 6");
    st_sim_free(s);
    /* No slough component: nothing removed. */
    s = sc("'membrane': {}", "{'x': 1, 'y': 1, 'z': 50, 'age': 0}");
    step(s, 1);
    CHECK(st_sim_ncells(s) == 1, "no slough component: a cell at z = 50 stays");
    st_sim_free(s);

    /* A cell pushed above H during a step is removed at the start of the next one. */
    s = sc("'slough': {'height': 10}, 'forces': {'repulsion': {'k': 15}}",
           "{'x': 1, 'y': 1, 'z': 9.999, 'age': 0, 'type': 'diff'}, {'x': 1, 'y': 1, 'z': 9.5, 'age': 0, 'type': 'diff'}");
    step(s, 1);
    CHECK(st_sim_ncells(s) == 2 && s->pos[2] > 10, "pushed above H during the step: still there after it (z %.5f)", s->pos[2]);
    double zt = fmax(s->pos[2], s->pos[5]);
    step(s, 1);
    CHECK(zt > 10 && st_sim_ncells(s) == 1, "removed at the start of the next step (z was %.5f)", zt);
    st_sim_free(s);

    /* Sloughing a cell of a dividing pair unlinks its sibling. */
    s = sc("'slough': {'height': 10}",
           "{'x': 1, 'y': 1, 'z': 9.9, 'age': 0.2, 'type': 'prolif', 'id': 1, 'sibling': 2},"
           "{'x': 1, 'y': 1, 'z': 10.2, 'age': 0.2, 'type': 'diff', 'id': 2, 'sibling': 1},"
           "{'x': 3, 'y': 1, 'z': 1, 'age': 0.2, 'type': 'diff', 'id': 3}");
    step(s, 1);
    CHECK(st_sim_ncells(s) == 2 && s->sib[0] == -1 && s->sib[1] == -1, "sloughed daughter unlinks its parent");
    st_sim_free(s);
}

int main(void) {
    test_projection();
    test_detach();
    test_pin();
    test_slough();
    return CHECK_DONE();
}
