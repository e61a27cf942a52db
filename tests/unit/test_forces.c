/* test_forces.c -- every force law of MODEL.md against its closed form.
 *
 * Scenes are built from small JSON documents (cells listed by hand, only the
 * components under test); forces are read white-box through st_rhs
 * (velocities = forces, eta = 1) and black-box through one Euler step
 * (displacement = dt * F). The closed forms below are written from MODEL.md,
 * independently of core/forces.c. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "internal.h"
#include "scene_text.h"

/* ----- helpers --------------------------------------------------------------- */


static st_sim *mk(const char *text) { return mk_or_null(text); }

/* A scene: forces (JSON members of "forces"), cells (list members), extras. */
static st_sim *scene(const char *forces, const char *cells, const char *extra) {
    char buf[8192];
    snprintf(buf, sizeof buf,
             "{'domain': {'width': 10, 'depth': 10, 'height': 10}, 'forces': {%s}, 'cells': {'list': [%s]},"
             " 'integrator': {'method': 'euler', 'dt': 0.001}, 'stats': {'interval': 1}%s%s}",
             forces, cells, extra && *extra ? ", " : "", extra ? extra : "");
    return mk(buf);
}

static double F[3 * 4096];

/* Forces at the current positions. */
static void forces(st_sim *s) { st_rhs(s, s->pos, F); }

/* MODEL.md's adhesion law, written out. */
static double f_model(double b, double gamma) {
    double c = sqrt(1.0 / (2.0 * gamma));
    return (b + c) * exp(-gamma * (b + c) * (b + c)) - c * exp(-gamma * (b * b + c * c));
}

/* Scalar pair force on i along u (i -> j): repulsion for d < l, adhesion for
 * l < d with s <= 1 (and d < 2), else 0. rep/adh select the components. */
static double g_model(double d, double l, int rep, double k, int adh, double alpha, double gamma, int paper) {
    double s = d - l;
    if (s < 0) return rep ? k * 1.0 * log(1.0 + s / 1.0) : 0.0;
    if (s > 1.0 || d >= 2.0) return 0.0;
    if (!adh) return 0.0;
    double b = paper ? s : 2.0 * s / l;
    return -alpha * f_model(b, gamma);
}

/* Two cells at r0 and r0 + d*u (u normalised), forces checked against g*u. */
static void check_pair(const char *what, const char *forces_json, const char *extra, double d, const double u0[3],
                       double gexp) {
    double un = sqrt(u0[0] * u0[0] + u0[1] * u0[1] + u0[2] * u0[2]);
    double u[3] = {u0[0] / un, u0[1] / un, u0[2] / un};
    double r0[3] = {4.3, 5.1, 3.0};
    char cells[512];
    snprintf(cells, sizeof cells,
             "{'x': %.17g, 'y': %.17g, 'z': %.17g, 'type': 'diff', 'age': 0}, "
             "{'x': %.17g, 'y': %.17g, 'z': %.17g, 'type': 'diff', 'age': 0}",
             r0[0], r0[1], r0[2], r0[0] + d * u[0], r0[1] + d * u[1], r0[2] + d * u[2]);
    st_sim *s = scene(forces_json, cells, extra);
    if (!s) {
        CHECK(0, "%s: scene builds", what);
        return;
    }
    forces(s);
    /* The separation as stored (after the JSON round trip) defines d. */
    double err = 0;
    for (int a = 0; a < 3; a++) {
        err = fmax(err, fabs(F[a] - gexp * u[a]));
        err = fmax(err, fabs(F[3 + a] + gexp * u[a]));
    }
    CHECK(err <= 1e-9 * (1.0 + fabs(gexp)), "%s at d = %.6g: F_i = g u with g = %.12g (max dev %.3g)", what, d, gexp,
          err);
    st_sim_free(s);
}

/* ----- repulsion and adhesion at several distances ---------------------------- */

static void test_pair_laws(void) {
    const double u[3] = {0.6, -0.3, 0.74};
    const char *both = "'repulsion': {'k': 15}, 'adhesion': {'alpha': 0.02, 'gamma': 7}";
    const double ds[] = {0.05, 0.3, 0.5, 0.8, 0.95, 0.999, 1.001, 1.05, 1.1, 1.2, 1.3, 1.5, 1.8, 1.95};
    for (size_t i = 0; i < sizeof ds / sizeof ds[0]; i++) {
        double g = g_model(ds[i], 1.0, 1, 15, 1, 0.02, 7, 0);
        check_pair("repulsion+adhesion (reference form)", both, NULL, ds[i], u, g);
    }
    /* Signs: repulsion pushes i away from j, adhesion pulls it toward j. */
    CHECK(g_model(0.5, 1, 1, 15, 1, 0.02, 7, 0) < 0 && g_model(1.2, 1, 1, 15, 1, 0.02, 7, 0) > 0,
          "closed forms: repulsive below l, attractive above");
    /* Independent values of the repulsion: k log(1 + s). */
    check_pair("repulsion k=15, d=0.5 (15 ln 0.5)", "'repulsion': {'k': 15}", NULL, 0.5, u, 15 * log(0.5));
    check_pair("repulsion k=150, d=0.8", "'repulsion': {'k': 150}", NULL, 0.8, u, 150 * log(0.8));
    /* Each component alone: repulsion gives nothing above l, adhesion nothing below. */
    check_pair("repulsion alone above l", "'repulsion': {'k': 15}", NULL, 1.3, u, 0.0);
    check_pair("adhesion alone below l", "'adhesion': {'alpha': 0.02, 'gamma': 7}", NULL, 0.7, u, 0.0);
    /* Adhesion with a larger alpha and smaller gamma (sizeable everywhere). */
    const double da[] = {1.02, 1.1, 1.25, 1.4, 1.6, 1.75, 1.9, 1.99};
    for (size_t i = 0; i < sizeof da / sizeof da[0]; i++)
        check_pair("adhesion alpha=3 gamma=0.5", "'adhesion': {'alpha': 3, 'gamma': 0.5}", NULL, da[i], u,
                   g_model(da[i], 1.0, 0, 0, 1, 3, 0.5, 0));
    /* An independent value of f: gamma = 0.5 -> c = 1; b = 2s = 0.4 at d = 1.2. */
    {
        double b = 0.4, fb = (b + 1) * exp(-0.5 * (b + 1) * (b + 1)) - exp(-0.5 * (b * b + 1));
        check_pair("adhesion f(0.4) with c = 1 (hand value)", "'adhesion': {'alpha': 3, 'gamma': 0.5}", NULL, 1.2, u,
                   -3 * fb);
        CHECK_NEAR(st_adhesion_f(0.4, 0.5), fb, 1e-15, "st_adhesion_f(0.4, gamma 0.5) matches MODEL.md's f");
        CHECK(fb < 0, "f(b) < 0 for b > 0 (attractive): f(0.4) = %g", fb);
    }
    CHECK(st_adhesion_f(0.0, 7) == 0.0 || fabs(st_adhesion_f(0.0, 7)) < 1e-17, "f(0) = 0 (%g)", st_adhesion_f(0, 7));
    for (double b = 0.05; b < 4; b += 0.37) CHECK_NEAR(st_adhesion_f(b, 7), f_model(b, 7), 1e-15, "st_adhesion_f = f");
    /* The paper form b = s. */
    const double dp[] = {1.05, 1.2, 1.5, 1.9};
    for (size_t i = 0; i < sizeof dp / sizeof dp[0]; i++)
        check_pair("adhesion paper form (b = s)", "'adhesion': {'alpha': 0.02, 'gamma': 7, 'form': 'paper'}", NULL,
                   dp[i], u, g_model(dp[i], 1.0, 0, 0, 1, 0.02, 7, 1));
    {
        /* The two forms differ (factor 2): at d = 1.2, reference b = 0.4, paper b = 0.2. */
        double gr = g_model(1.2, 1, 0, 0, 1, 0.02, 7, 0), gp = g_model(1.2, 1, 0, 0, 1, 0.02, 7, 1);
        CHECK(fabs(gr - gp) > 1e-4 * fabs(gp), "reference and paper forms differ at d = 1.2 (%g vs %g)", gr, gp);
    }
}

/* ----- continuity at d = l and the rupture edge -------------------------------- */

static void test_edges(void) {
    const double u[3] = {0, 0, 1};
    const char *both = "'repulsion': {'k': 15}, 'adhesion': {'alpha': 0.02, 'gamma': 7}";
    /* Continuity at d = l = 1: both sides -> 0. */
    double eps[] = {1e-4, 1e-7, 1e-10};
    for (int i = 0; i < 3; i++) {
        check_pair("just below l = 1", both, NULL, 1 - eps[i], u, g_model(1 - eps[i], 1, 1, 15, 1, 0.02, 7, 0));
        check_pair("just above l = 1", both, NULL, 1 + eps[i], u, g_model(1 + eps[i], 1, 1, 15, 1, 0.02, 7, 0));
    }
    {
        st_sim *s = scene(both, "{'x': 5, 'y': 5, 'z': 2, 'age': 0}, {'x': 5, 'y': 5, 'z': 3, 'age': 0}", NULL);
        forces(s);
        CHECK(fabs(F[2]) < 1e-15 && fabs(F[5]) < 1e-15, "d = l exactly: zero force (f(0) = 0, log 1 = 0): %g", F[2]);
        st_sim_free(s);
    }
    /* Rupture at s = 1 for l = 1 (d = 2): on just below, exactly zero above.
     * A small gamma makes the force sizeable at the edge. */
    const char *wide = "'adhesion': {'alpha': 1, 'gamma': 0.1}";
    {
        double d = 2 - 1e-6, g = g_model(d, 1, 0, 0, 1, 1, 0.1, 0);
        CHECK(fabs(g) > 1e-3, "closed form is sizeable just inside rupture (%g)", g);
        check_pair("rupture edge s = 1 - 1e-6 (force on)", wide, NULL, d, u, g);
    }
    {
        st_sim *s = scene(wide, "{'x': 5, 'y': 5, 'z': 2, 'age': 0}, {'x': 5, 'y': 5, 'z': 4.000001, 'age': 0}", NULL);
        forces(s);
        CHECK(F[0] == 0 && F[1] == 0 && F[2] == 0 && F[5] == 0, "s = 1 + 1e-6: exactly zero force (%g)", F[2]);
        st_sim_free(s);
    }
    /* A dividing pair at age 0.5: l = l_d + (1 - l_d)/2 = 0.5005; rupture at
     * s > 1, i.e. d > 1.5005, well before the 2 CD cut-off. */
    double ld = 0.001, age = 0.5, l = ld + (1 - ld) * age / 1.0;
    const double dd[] = {0.2, 0.45, 0.5, 0.6, 1.0, 1.3, 1.5};
    for (size_t i = 0; i < sizeof dd / sizeof dd[0]; i++) {
        double d = dd[i];
        char cells[512];
        snprintf(cells, sizeof cells,
                 "{'x': 5, 'y': 5, 'z': 2, 'type': 'prolif', 'age': 0.5, 'id': 1, 'sibling': 2},"
                 "{'x': 5, 'y': 5, 'z': %.17g, 'type': 'diff', 'age': 0.5, 'id': 2, 'sibling': 1}",
                 2 + d);
        st_sim *s = scene("'repulsion': {'k': 15}, 'adhesion': {'alpha': 1, 'gamma': 0.1}", cells,
                          "'division': {'spring_length': 0.001}");
        if (!s) {
            CHECK(0, "dividing pair scene builds");
            continue;
        }
        forces(s);
        double dz = s->pos[5] - s->pos[2];
        double g = g_model(dz, l, 1, 15, 1, 1, 0.1, 0);
        CHECK(fabs(F[2] - g) <= 1e-9 * (1 + fabs(g)) && fabs(F[5] + g) <= 1e-9 * (1 + fabs(g)),
              "dividing pair, age 0.5 (l = %.4f), d = %.3f: F_z = %.12g vs closed form %.12g", l, d, F[2], g);
        CHECK_NEAR(st_pair_rest_length(s, 0, 1), l, 1e-15, "st_pair_rest_length = l_d + (1 - l_d) age / M");
        st_sim_free(s);
    }
    {
        /* Just beyond that rupture (s = 1 + 1e-6 while d < 2): zero. */
        char cells[512];
        snprintf(cells, sizeof cells,
                 "{'x': 5, 'y': 5, 'z': 2, 'type': 'prolif', 'age': 0.5, 'id': 1, 'sibling': 2},"
                 "{'x': 5, 'y': 5, 'z': %.17g, 'type': 'diff', 'age': 0.5, 'id': 2, 'sibling': 1}",
                 2 + l + 1 + 1e-6);
        st_sim *s = scene("'repulsion': {'k': 15}, 'adhesion': {'alpha': 1, 'gamma': 0.1}", cells, NULL);
        forces(s);
        CHECK(F[2] == 0 && F[5] == 0, "dividing pair beyond s = 1 (d = %.4f < 2): exactly zero (%g)", l + 1 + 1e-6, F[2]);
        snprintf(cells, sizeof cells,
                 "{'x': 5, 'y': 5, 'z': 2, 'type': 'prolif', 'age': 0.5, 'id': 1, 'sibling': 2},"
                 "{'x': 5, 'y': 5, 'z': %.17g, 'type': 'diff', 'age': 0.5, 'id': 2, 'sibling': 1}",
                 2 + l + 1 - 1e-6);
        st_sim_free(s);
        s = scene("'repulsion': {'k': 15}, 'adhesion': {'alpha': 1, 'gamma': 0.1}", cells, NULL);
        forces(s);
        CHECK(F[2] > 1e-4, "dividing pair just inside s = 1: attractive (%g)", F[2]);
        st_sim_free(s);
    }
}

/* ----- the growing rest length over ages; release -------------------------- */

static void test_rest_length(void) {
    const double ages[] = {0.0, 0.1, 0.25, 0.6, 0.9, 0.99};
    const double lds[] = {1e-3, 1e-2, 1e-1};
    for (int a = 0; a < 6; a++)
        for (int k = 0; k < 3; k++) {
            double ld = lds[k], age = ages[a], M = 2.0; /* M = 2 h: the age / M scaling shows */
            double l = ld + (1 - ld) * age / M;
            double d = 0.6 * l; /* repulsive: d < l */
            char cells[512], extra[256];
            snprintf(cells, sizeof cells,
                     "{'x': 1, 'y': 2, 'z': 2, 'type': 'prolif', 'age': %.17g, 'g1': 3, 'id': 1, 'sibling': 2},"
                     "{'x': 1, 'y': 2, 'z': %.17g, 'type': 'diff', 'age': %.17g, 'id': 2, 'sibling': 1}",
                     age, 2 + d, age);
            snprintf(extra, sizeof extra, "'division': {'spring_length': %.17g}, 'cycle': {'m': 2}", ld);
            st_sim *s = scene("'repulsion': {'k': 15}", cells, extra);
            if (!s) {
                CHECK(0, "pair scene builds");
                continue;
            }
            forces(s);
            double dz = s->pos[5] - s->pos[2];
            double g = 15 * log(1 + dz - l);
            CHECK(fabs(F[2] - g) <= 1e-9 * (1 + fabs(g)),
                  "l(age = %.2f, l_d = %g, M = 2) = %.5f: F_z(d = %.5f) = %.10g vs %.10g", age, ld, l, dz, F[2], g);
            st_sim_free(s);
        }
    /* Black box: a pair that is released in this step (age + dt >= M) feels
     * l = 1 during the step; one step earlier it feels l(age). */
    {
        double dt = 0.01, M = 1.0, ld = 1e-3;
        double age = M - dt; /* age + dt >= M: released before the mechanics */
        st_sim *s = scene("'repulsion': {'k': 15}",
                          "{'x': 1, 'y': 2, 'z': 2, 'type': 'prolif', 'age': 0.99, 'g1': 3, 'id': 1, 'sibling': 2},"
                          "{'x': 1, 'y': 2, 'z': 2.5, 'type': 'diff', 'age': 0.99, 'id': 2, 'sibling': 1}",
                          "'integrator': {'method': 'euler', 'dt': 0.01}");
        double z0 = s->pos[2];
        st_error err = {0};
        st_sim_step(s, 1, NULL, &err);
        double g1 = 15 * log(0.5); /* l = 1 */
        CHECK_NEAR((s->pos[2] - z0) / dt, g1, 1e-9, "pair released in the step of age + dt >= M feels l = 1");
        CHECK(s->sib[0] == -1 && s->sib[1] == -1, "released pair has no links");
        st_sim_free(s);
        s = scene("'repulsion': {'k': 15}",
                  "{'x': 1, 'y': 2, 'z': 2, 'type': 'prolif', 'age': 0.98, 'g1': 3, 'id': 1, 'sibling': 2},"
                  "{'x': 1, 'y': 2, 'z': 2.5, 'type': 'diff', 'age': 0.98, 'id': 2, 'sibling': 1}",
                  "'integrator': {'method': 'euler', 'dt': 0.01}");
        z0 = s->pos[2];
        st_sim_step(s, 1, NULL, &err);
        double l = ld + (1 - ld) * 0.98 / M;
        CHECK_NEAR((s->pos[2] - z0) / dt, 15 * log(1 + 0.5 - l), 1e-9,
                   "pair one step before release feels l(age) (euler displacement / dt)");
        CHECK(s->sib[0] == 1 && s->sib[1] == 0, "pair still linked one step before release");
        (void)age;
        st_sim_free(s);
    }
}

/* ----- periodic wrap ---------------------------------------------------------- */

static void test_periodic(void) {
    const char *both = "'repulsion': {'k': 15}, 'adhesion': {'alpha': 1, 'gamma': 0.5}";
    struct {
        const char *what;
        double a[3], b[3];
        double W, D;
    } cases[] = {
        {"across x = 0 / x = W (repulsive)", {0.2, 5, 3}, {9.7, 5, 3}, 10, 10},
        {"across x = W / x = 0 (adhesive)", {9.6, 5, 3}, {0.9, 5.1, 3.2}, 10, 10},
        {"across y = 0 / y = D", {5, 0.1, 3}, {5.2, 9.5, 3.1}, 10, 10},
        {"across the corner (x and y)", {0.1, 0.1, 3}, {9.8, 9.9, 3.2}, 10, 10},
        {"corner, adhesive range", {9.9, 9.95, 3}, {0.8, 0.6, 3.3}, 10, 10},
        {"narrow box W = 3 (one bin), across x", {0.2, 1, 3}, {2.7, 1.2, 3}, 3, 3},
        {"W = 4.5 (two bins), across x, adhesive", {0.3, 2, 3}, {3.3, 2, 3.1}, 4.5, 4.5},
        {"non-square base 10 x 6, across y", {3, 5.8, 3}, {3.1, 0.3, 3}, 10, 6},
    };
    for (size_t c = 0; c < sizeof cases / sizeof cases[0]; c++) {
        char buf[4096];
        snprintf(buf, sizeof buf,
                 "{'domain': {'width': %g, 'depth': %g, 'height': 10}, 'forces': {%s},"
                 " 'cells': {'list': [{'x': %.17g, 'y': %.17g, 'z': %.17g, 'age': 0},"
                 " {'x': %.17g, 'y': %.17g, 'z': %.17g, 'age': 0}]}, 'integrator': {'method': 'euler', 'dt': 0.001}}",
                 cases[c].W, cases[c].D, both, cases[c].a[0], cases[c].a[1], cases[c].a[2], cases[c].b[0], cases[c].b[1],
                 cases[c].b[2]);
        st_sim *s = mk(buf);
        if (!s) {
            CHECK(0, "%s: scene builds", cases[c].what);
            continue;
        }
        /* Minimum image by hand. */
        double dx[3];
        for (int k = 0; k < 3; k++) dx[k] = cases[c].b[k] - cases[c].a[k];
        double L[2] = {cases[c].W, cases[c].D};
        for (int k = 0; k < 2; k++) {
            if (dx[k] > L[k] / 2) dx[k] -= L[k];
            if (dx[k] < -L[k] / 2) dx[k] += L[k];
        }
        double d = sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]);
        double g = g_model(d, 1, 1, 15, 1, 1, 0.5, 0);
        forces(s);
        double err = 0;
        for (int k = 0; k < 3; k++) {
            err = fmax(err, fabs(F[k] - g * dx[k] / d));
            err = fmax(err, fabs(F[3 + k] + g * dx[k] / d));
        }
        CHECK(fabs(g) > 1e-3 && err <= 1e-9 * (1 + fabs(g)), "periodic %s: d = %.4f, g = %.6g, deviation %.3g",
              cases[c].what, d, g, err);
        /* Black box: one Euler step moves cell 0 by dt * F (unwrapped difference). */
        double x0[3] = {s->pos[0], s->pos[1], s->pos[2]};
        double dt = 0.001;
        st_error e = {0};
        st_sim_step(s, 1, NULL, &e);
        double mv = 0;
        for (int k = 0; k < 3; k++) {
            double m = s->pos[k] - x0[k];
            if (k < 2 && m > L[k] / 2) m -= L[k];
            if (k < 2 && m < -L[k] / 2) m += L[k];
            mv = fmax(mv, fabs(m / dt - g * dx[k] / d));
        }
        CHECK(mv <= 1e-9 * (1 + fabs(g)) + 1e-10 / dt, "periodic %s: Euler displacement = dt F (dev %.3g)", cases[c].what,
              mv);
        CHECK(s->pos[0] >= 0 && s->pos[0] < L[0] && s->pos[1] >= 0 && s->pos[1] < L[1],
              "periodic %s: position wrapped into the box", cases[c].what);
        st_sim_free(s);
    }
}

/* ----- many cells: the cell list equals the all-pairs sum; Newton 3 ------------- */

static void test_many(void) {
    /* 300 cells in a 10 x 10 x 3 box with a few dividing pairs, against an
     * O(n^2) sum of the closed forms with the minimum image. */
    int n = 300;
    unsigned long x = 12345;
#define RND() ((x = x * 6364136223846793005UL + 1442695040888963407UL), (double)(x >> 11) / 9007199254740992.0)
    char *buf = malloc(200000);
    size_t off = 0;
    off += (size_t)sprintf(buf + off,
                           "{'domain': {'width': 10, 'depth': 10, 'height': 10}, 'forces': {'repulsion': {'k': 15},"
                           " 'adhesion': {'alpha': 0.5, 'gamma': 2}}, 'integrator': {'method': 'euler', 'dt': 0.001},"
                           " 'cells': {'list': [");
    for (int i = 0; i < n; i++) {
        double px = 10 * RND(), py = 10 * RND(), pz = 3 * RND();
        if (i < 10) {
            /* pairs (0,1), (2,3), ...: prolif + diff at age 0.4 */
            int even = i % 2 == 0;
            off += (size_t)sprintf(buf + off,
                                   "%s{'x': %.17g, 'y': %.17g, 'z': %.17g, 'type': '%s', 'age': 0.4, 'id': %d, 'sibling': %d}",
                                   i ? ", " : "", px, py, pz, even ? "prolif" : "diff", i, even ? i + 1 : i - 1);
        } else {
            off += (size_t)sprintf(buf + off, ", {'x': %.17g, 'y': %.17g, 'z': %.17g, 'type': 'diff', 'age': 0.4, 'id': %d}",
                                   px, py, pz, i);
        }
    }
    sprintf(buf + off, "]}}");
#undef RND
    st_sim *s = mk(buf);
    free(buf);
    if (!s) {
        CHECK(0, "many-cell scene builds");
        return;
    }
    forces(s);
    double *ref = calloc(3 * (size_t)n, sizeof(double));
    double l_pair = 1e-3 + (1 - 1e-3) * 0.4;
    long pairs = 0;
    for (int i = 0; i < n; i++)
        for (int j = i + 1; j < n; j++) {
            double dx[3];
            for (int k = 0; k < 3; k++) dx[k] = s->pos[3 * j + k] - s->pos[3 * i + k];
            for (int k = 0; k < 2; k++) {
                if (dx[k] > 5) dx[k] -= 10;
                if (dx[k] < -5) dx[k] += 10;
            }
            double d = sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]);
            if (d < 2) pairs++;
            int sib = i < 10 && j == (i ^ 1);
            double g = g_model(d, sib ? l_pair : 1.0, 1, 15, 1, 0.5, 2, 0);
            if (d < 1e-300) continue;
            for (int k = 0; k < 3; k++) {
                ref[3 * i + k] += g * dx[k] / d;
                ref[3 * j + k] -= g * dx[k] / d;
            }
        }
    double worst = 0, scale = 0, sum[3] = {0, 0, 0};
    for (int k = 0; k < 3 * n; k++) {
        worst = fmax(worst, fabs(F[k] - ref[k]));
        scale = fmax(scale, fabs(ref[k]));
        sum[k % 3] += F[k];
    }
    CHECK(worst <= 1e-9 * (1 + scale), "300 cells: cell-list forces = all-pairs closed form (max dev %.3g, max |F| %.3g)",
          worst, scale);
    CHECK(st_sim_npairs(s) == pairs, "pairs within the 2 CD cut-off: %ld vs %ld by hand", st_sim_npairs(s), pairs);
    double ns = sqrt(sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2]);
    CHECK(ns <= 1e-10 * (1 + scale) * n, "Newton's third law: |sum of pair forces| = %.3g", ns);
    free(ref);
    st_sim_free(s);
}

/* ----- the log guard: d -> 0 ------------------------------------------------------ */

static void test_overlap_guard(void) {
    st_sim *s = scene("'repulsion': {'k': 15}", "{'x': 5, 'y': 5, 'z': 2, 'age': 0}, {'x': 5, 'y': 5, 'z': 2, 'age': 0}", NULL);
    forces(s);
    int fin = 1;
    for (int k = 0; k < 6; k++) fin &= isfinite(F[k]);
    CHECK(fin && F[2] != 0 && F[2] == -F[5], "identical positions: finite, opposite, non-zero forces (%g, %g)", F[2], F[5]);
    CHECK(s->zero_dist >= 1, "d = 0 counted (%ld)", s->zero_dist);
    CHECK(s->clamps >= 1, "log floor clamp counted at d = 0 (%ld)", s->clamps);
    CHECK_NEAR(fabs(F[2]), 15 * fabs(log(1e-6)), 1e-9, "clamped force = k |log(floor)|");
    st_sim_free(s);
}

/* ----- membrane adhesion --------------------------------------------------------- */

static void test_membrane_adhesion(void) {
    /* Anchor mode: pull toward the attachment point a = (ax, ay, 0). */
    struct {
        double r[3], a[2];
    } cs[] = {
        {{5, 5, 0.3}, {5.4, 5}},      /* d_a = 0.5 */
        {{5, 5, 0.02}, {5, 5}},       /* straight down, tiny */
        {{5, 5, 1.0}, {4.5, 5.6}},    /* d_a = sqrt(0.25+0.36+1) = 1.269 */
        {{9.9, 5, 0.2}, {0.2, 5.1}},  /* anchor across x = W */
        {{3, 0.05, 0.4}, {3.1, 9.8}}, /* anchor across y = 0 */
    };
    for (size_t c = 0; c < sizeof cs / sizeof cs[0]; c++) {
        char cells[512];
        snprintf(cells, sizeof cells,
                 "{'x': %.17g, 'y': %.17g, 'z': %.17g, 'type': 'prolif', 'age': 0, 'attached': true, 'anchor_x': %.17g,"
                 " 'anchor_y': %.17g}",
                 cs[c].r[0], cs[c].r[1], cs[c].r[2], cs[c].a[0], cs[c].a[1]);
        st_sim *s = scene("'membrane_adhesion': {'alpha_prolif': 50, 'alpha_diff': 0, 'mode': 'anchor', 'detach': 1.5}",
                          cells, "'membrane': {}");
        double v[3] = {cs[c].a[0] - cs[c].r[0], cs[c].a[1] - cs[c].r[1], -cs[c].r[2]};
        for (int k = 0; k < 2; k++) {
            if (v[k] > 5) v[k] -= 10;
            if (v[k] < -5) v[k] += 10;
        }
        double da = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        double mag = -50 * f_model(2 * da, 7); /* > 0: toward a */
        forces(s);
        double err = 0;
        for (int k = 0; k < 3; k++) err = fmax(err, fabs(F[k] - mag * v[k] / da));
        CHECK(mag > 0 && err <= 1e-9 * (1 + mag), "anchor mode, d_a = %.4f: F = -alpha* f(2 d_a) (a - r)/d_a = %.6g toward a (dev %.3g)",
              da, mag, err);
        st_sim_free(s);
    }
    /* Anchor mode: d_a >= detach -> no force; unattached -> no force; diff uses alpha_diff. */
    {
        st_sim *s = scene("'membrane_adhesion': {'alpha_prolif': 50, 'alpha_diff': 20, 'mode': 'anchor', 'detach': 1.5}",
                          "{'x': 5, 'y': 5, 'z': 0.9, 'type': 'prolif', 'age': 0, 'attached': true, 'anchor_x': 6.3, 'anchor_y': 5},"
                          "{'x': 2, 'y': 2, 'z': 0.3, 'type': 'prolif', 'age': 0, 'attached': false},"
                          "{'x': 7, 'y': 7, 'z': 0.3, 'type': 'diff', 'age': 0, 'attached': true}",
                          "'membrane': {}");
        forces(s);
        CHECK(F[0] == 0 && F[1] == 0 && F[2] == 0, "anchor mode, d_a = 1.58 > 1.5: no force (%g %g %g)", F[0], F[1], F[2]);
        CHECK(F[3] == 0 && F[4] == 0 && F[5] == 0, "unattached cell: no membrane force");
        CHECK_NEAR(F[8], 20 * f_model(0.6, 7), 1e-12, "differentiated attached cell uses alpha_diff (straight down)");
        st_sim_free(s);
    }
    /* Vertical mode: F = alpha* f(2z) e_z (down) for 0 < z < detach, independent of x, y. */
    const double zs[] = {0.01, 0.1, 0.3, 0.6, 1.0, 1.4, 1.49};
    for (size_t c = 0; c < sizeof zs / sizeof zs[0]; c++) {
        char cells[512];
        snprintf(cells, sizeof cells,
                 "{'x': 5, 'y': 5, 'z': %.17g, 'type': 'prolif', 'age': 0, 'attached': true, 'anchor_x': 7, 'anchor_y': 2}",
                 zs[c]);
        st_sim *s = scene("'membrane_adhesion': {'alpha_prolif': 50, 'mode': 'vertical'}", cells, "'membrane': {}");
        forces(s);
        double fz = 50 * f_model(2 * zs[c], 7);
        CHECK(F[0] == 0 && F[1] == 0 && fabs(F[2] - fz) <= 1e-12 * (1 + fabs(fz)) && fz < 0,
              "vertical mode, z = %.2f: F_z = alpha* f(2z) = %.6g (down), no horizontal part", zs[c], fz);
        st_sim_free(s);
    }
    {
        st_sim *s = scene("'membrane_adhesion': {'alpha_prolif': 50, 'mode': 'vertical'}",
                          "{'x': 5, 'y': 5, 'z': 1.5, 'type': 'prolif', 'age': 0, 'attached': true},"
                          "{'x': 2, 'y': 5, 'z': 1.7, 'type': 'prolif', 'age': 0, 'attached': true},"
                          "{'x': 8, 'y': 5, 'z': -0.2, 'type': 'prolif', 'age': 0, 'attached': true}",
                          "'membrane': {}");
        forces(s);
        CHECK(F[2] == 0 && F[5] == 0 && F[8] == 0, "vertical mode: no force at z = 1.5, 1.7 or z < 0 (%g %g %g)", F[2], F[5],
              F[8]);
        st_sim_free(s);
    }
    /* Paper units scale alpha*: 500 -> 50. */
    {
        st_sim *s = scene("'membrane_adhesion': {'alpha_prolif': 500, 'mode': 'vertical'}",
                          "{'x': 5, 'y': 5, 'z': 0.4, 'type': 'prolif', 'age': 0, 'attached': true}",
                          "'membrane': {}, 'units': 'paper'");
        forces(s);
        CHECK_NEAR(F[2], 50 * f_model(0.8, 7), 1e-12, "units paper: alpha_prolif 500 acts as 50");
        st_sim_free(s);
    }
}

/* ----- the rotational force ------------------------------------------------------ */

static void rot_case(const char *what, const double v[3], double kphi, double scale) {
    char cells[512], forces_json[128];
    double P[3] = {5, 5, 2};
    snprintf(cells, sizeof cells,
             "{'x': %.17g, 'y': %.17g, 'z': %.17g, 'type': 'prolif', 'age': 0.3, 'g1': 3, 'id': 10, 'sibling': 11},"
             "{'x': %.17g, 'y': %.17g, 'z': %.17g, 'type': 'diff', 'age': 0.3, 'id': 11, 'sibling': 10}",
             P[0], P[1], P[2], P[0] + scale * v[0], P[1] + scale * v[1], P[2] + scale * v[2]);
    snprintf(forces_json, sizeof forces_json, "'rotational': {'k_phi': %.17g}", kphi);
    st_sim *s = scene(forces_json, cells, NULL);
    if (!s) {
        CHECK(0, "rotation scene builds");
        return;
    }
    forces(s);
    double w[3];
    for (int k = 0; k < 3; k++) w[k] = s->pos[3 + k] - s->pos[k];
    for (int k = 0; k < 2; k++) {
        if (w[k] > 5) w[k] -= 10;
        if (w[k] < -5) w[k] += 10;
    }
    double wn = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    double phi = acos(fmax(-1, fmin(1, w[2] / wn)));
    /* Expected direction: the unit tangent at v toward +e_z, e_z - (e_z.v^) v^. */
    double t[3] = {-w[2] * w[0] / (wn * wn), -w[2] * w[1] / (wn * wn), 1 - w[2] * w[2] / (wn * wn)};
    double tn = sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
    double fd[3] = {F[3], F[4], F[5]};
    double fn = sqrt(fd[0] * fd[0] + fd[1] * fd[1] + fd[2] * fd[2]);
    double dot_v = (fd[0] * w[0] + fd[1] * w[1] + fd[2] * w[2]) / (fn * wn + 1e-300);
    double err = 0;
    for (int k = 0; k < 3; k++) err = fmax(err, fabs(fd[k] - kphi * phi * t[k] / tn));
    CHECK_NEAR(fn, kphi * phi, 1e-9 * (1 + kphi * phi), what);
    CHECK(fabs(dot_v) < 1e-9 && fd[2] > 0 && err < 1e-9 * (1 + kphi * phi),
          "%s: F_D perpendicular to v (cos %.2g), pointing up toward the vertical (dev %.2g)", what, dot_v, err);
    CHECK(F[0] == 0 && F[1] == 0 && F[2] == 0, "%s: no rotational force on the parent", what);
    st_sim_free(s);
}

static void test_rotational(void) {
    double v1[3] = {0.3, 0.1, 0.2};
    rot_case("rotation, v = (0.3, 0.1, 0.2), k_phi 1: |F| = k_phi phi", v1, 1, 1);
    rot_case("rotation, same direction, |v| x 1e-3 (independent of |v|)", v1, 1, 1e-3);
    rot_case("rotation, k_phi = 10", v1, 10, 0.01);
    double v2[3] = {-0.2, 0.4, -0.1}; /* below P: phi > pi/2 */
    rot_case("rotation, daughter below P (phi > 90 deg)", v2, 5, 0.5);
    double v3[3] = {0.5, 0, 0}; /* horizontal: phi = pi/2, force straight up */
    rot_case("rotation, horizontal v (phi = pi/2)", v3, 1, 1);
    double v4[3] = {-0.4, -0.1, 0.05}; /* across x = 0 from P at 5 -> fine, but test the wrap below */
    rot_case("rotation, v = (-0.4, -0.1, 0.05)", v4, 2, 1);
    {
        /* Wrap: P at x = 9.95, D at x = 0.15 -> v_x = +0.2. */
        st_sim *s = scene("'rotational': {'k_phi': 1}",
                          "{'x': 9.95, 'y': 5, 'z': 2, 'type': 'prolif', 'age': 0.3, 'g1': 3, 'id': 1, 'sibling': 2},"
                          "{'x': 0.15, 'y': 5, 'z': 2.1, 'type': 'diff', 'age': 0.3, 'id': 2, 'sibling': 1}",
                          NULL);
        forces(s);
        double phi = acos(0.1 / sqrt(0.05));
        CHECK(F[3] < 0 && F[5] > 0, "rotation across x = W: horizontal part points back toward P's vertical (%g, %g)", F[3],
              F[5]);
        CHECK_NEAR(sqrt(F[3] * F[3] + F[4] * F[4] + F[5] * F[5]), phi, 1e-6, "rotation across x = W: |F| = k_phi phi");
        st_sim_free(s);
    }
    {
        /* Exactly above: phi = 0, no force. Unlinked cells: no force. */
        st_sim *s = scene("'rotational': {'k_phi': 1}",
                          "{'x': 5, 'y': 5, 'z': 2, 'type': 'prolif', 'age': 0.3, 'g1': 3, 'id': 1, 'sibling': 2},"
                          "{'x': 5, 'y': 5, 'z': 2.001, 'type': 'diff', 'age': 0.3, 'id': 2, 'sibling': 1},"
                          "{'x': 7, 'y': 5, 'z': 2, 'type': 'prolif', 'age': 0.3, 'id': 3},"
                          "{'x': 7.3, 'y': 5, 'z': 2.1, 'type': 'diff', 'age': 0.3, 'id': 4}",
                          NULL);
        if (!s) { CHECK(0, "rotation scene with four cells builds"); return; }
        forces(s);
        int zero = 1;
        for (int k = 0; k < 12; k++) zero &= F[k] == 0 && isfinite(F[k]);
        CHECK(zero, "rotation: no force with D exactly above P, nor on unlinked cells");
        st_sim_free(s);
    }
    {
        /* Paper units: k_phi 10 uN -> 1 mfu. */
        st_sim *s = scene("'rotational': {'k_phi': 10}",
                          "{'x': 5, 'y': 5, 'z': 2, 'type': 'prolif', 'age': 0.3, 'g1': 3, 'id': 1, 'sibling': 2},"
                          "{'x': 5.5, 'y': 5, 'z': 2, 'type': 'diff', 'age': 0.3, 'id': 2, 'sibling': 1}",
                          "'units': 'paper'");
        forces(s);
        CHECK_NEAR(F[5], M_PI / 2, 1e-12, "units paper: k_phi 10 acts as 1 (horizontal v: F_z = pi/2)");
        st_sim_free(s);
    }
    {
        /* Black box: during M the daughter turns toward the vertical; after
         * release (age + dt >= M) the force is gone. */
        st_sim *s = scene("'rotational': {'k_phi': 1}",
                          "{'x': 5, 'y': 5, 'z': 2, 'type': 'prolif', 'age': 0.5, 'g1': 3, 'id': 1, 'sibling': 2},"
                          "{'x': 5.5, 'y': 5, 'z': 2, 'type': 'diff', 'age': 0.5, 'id': 2, 'sibling': 1}",
                          "'integrator': {'method': 'euler', 'dt': 0.01}");
        st_error e = {0};
        st_sim_step(s, 1, NULL, &e);
        CHECK_NEAR(s->pos[5] - 2, 0.01 * M_PI / 2, 1e-12, "rotation black box: daughter moves dt k_phi phi up");
        CHECK(s->pos[2] == 2 && s->pos[0] == 5, "rotation black box: parent does not move");
        st_sim_step(s, 60, NULL, &e);
        double z = s->pos[5];
        CHECK(s->sib[1] == -1, "rotation black box: pair released after M");
        st_sim_step(s, 5, NULL, &e);
        CHECK(s->pos[5] == z, "rotation black box: no force after release (z stays %.6f)", z);
        st_sim_free(s);
    }
}


/* ----- an evolving tissue: st_rhs = the closed forms, step after step ------------- */

/* All forces of MODEL.md at s->pos by brute force (O(n^2) pairs, minimum image). */
static void brute_forces(const st_sim *s, double *out) {
    const st_params *p = s->P;
    int n = s->n;
    double W = p->width, D = p->depth;
    memset(out, 0, sizeof(double) * 3 * (size_t)n);
    for (int i = 0; i < n; i++)
        for (int j = i + 1; j < n; j++) {
            double dx[3];
            for (int k = 0; k < 3; k++) dx[k] = s->pos[3 * j + k] - s->pos[3 * i + k];
            if (dx[0] > W / 2) dx[0] -= W;
            if (dx[0] < -W / 2) dx[0] += W;
            if (dx[1] > D / 2) dx[1] -= D;
            if (dx[1] < -D / 2) dx[1] += D;
            double d = sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]);
            if (!(d > 0) || d >= 2) continue;
            double l = 1.0;
            if (s->sib[i] == j) l = p->spring_length + (1 - p->spring_length) * s->age[i] / p->m;
            double g = g_model(d, l, p->has_repulsion, p->k, p->has_adhesion, p->alpha, p->gamma, p->adhesion_form == ST_ADHESION_PAPER);
            for (int k = 0; k < 3; k++) {
                out[3 * i + k] += g * dx[k] / d;
                out[3 * j + k] -= g * dx[k] / d;
            }
        }
    if (p->has_membrane_adhesion)
        for (int i = 0; i < n; i++) {
            if (!s->attached[i]) continue;
            double a = s->type[i] ? p->alpha_diff : p->alpha_prolif;
            const double *r = s->pos + 3 * i;
            if (p->membrane_mode == ST_MEMBRANE_ANCHOR) {
                double v[3] = {s->anchor[2 * i] - r[0], s->anchor[2 * i + 1] - r[1], -r[2]};
                if (v[0] > W / 2) v[0] -= W;
                if (v[0] < -W / 2) v[0] += W;
                if (v[1] > D / 2) v[1] -= D;
                if (v[1] < -D / 2) v[1] += D;
                double da = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
                if (!(da > 0) || da >= p->detach) continue;
                for (int k = 0; k < 3; k++) out[3 * i + k] += -a * f_model(2 * da, p->gamma) * v[k] / da;
            } else if (r[2] > 0 && r[2] < p->detach) {
                out[3 * i + 2] += a * f_model(2 * r[2], p->gamma);
            }
        }
    if (p->has_rotational)
        for (int i = 0; i < n; i++) {
            int j = s->sib[i];
            if (j < 0 || s->type[i] != 1) continue;
            double v[3];
            for (int k = 0; k < 3; k++) v[k] = s->pos[3 * i + k] - s->pos[3 * j + k];
            if (v[0] > W / 2) v[0] -= W;
            if (v[0] < -W / 2) v[0] += W;
            if (v[1] > D / 2) v[1] -= D;
            if (v[1] < -D / 2) v[1] += D;
            double v2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
            if (!(v2 > 0)) continue;
            double phi = acos(fmax(-1, fmin(1, v[2] / sqrt(v2))));
            double nv[3] = {-v[0] * v[2], -v[1] * v[2], v2 - v[2] * v[2]};
            double nn = sqrt(nv[0] * nv[0] + nv[1] * nv[1] + nv[2] * nv[2]);
            if (!(nn > 0)) continue;
            for (int k = 0; k < 3; k++) out[3 * i + k] += p->k_phi * phi * nv[k] / nn;
        }
}

static void evolving(const char *what, const char *preset_name, const char *set_args[], long warm, long chunks, long chunk) {
    json_t *sc = st_scene_preset(preset_name);
    for (int k = 0; set_args && set_args[k]; k++) st_scene_set_arg(sc, set_args[k], NULL);
    st_error e = {0};
    st_sim *s = st_sim_new(sc, 11, &e);
    json_decref(sc);
    if (!s) {
        CHECK(0, "%s: builds (%s)", what, e.message);
        return;
    }
    int bad = 0, checks = 0, pairs_seen = 0;
    double worst = 0;
    st_sim_step(s, warm, NULL, &e);
    for (long c = 0; c < chunks; c++) {
        if (st_sim_step(s, chunk, NULL, &e)) break;
        double *ref = malloc(sizeof(double) * 3 * (size_t)s->n), *got = malloc(sizeof(double) * 3 * (size_t)s->n);
        brute_forces(s, ref);
        st_rhs(s, s->pos, got);
        double scale = 0, dev = 0;
        for (int k = 0; k < 3 * s->n; k++) {
            scale = fmax(scale, fabs(ref[k]));
            dev = fmax(dev, fabs(got[k] - ref[k]));
        }
        for (int i = 0; i < s->n; i++) pairs_seen += s->sib[i] >= 0;
        worst = fmax(worst, dev / (1 + scale));
        bad += !(dev <= 1e-9 * (1 + scale));
        checks++;
        free(ref);
        free(got);
    }
    CHECK(checks == chunks && bad == 0 && pairs_seen > 0,
          "%s: st_rhs = brute-force closed forms at %d points of the run (%d cells at the end, worst rel. dev %.2g, %d pair links seen)",
          what, checks, s->n, worst, pairs_seen);
    st_sim_free(s);
}

static void test_evolving(void) {
    const char *rot[] = {"forces.rotational={\"k_phi\": 5}", NULL};
    evolving("paper-fill + rotation, 1 step apart after 10 h", "paper-fill", rot, 1200, 60, 1);
    evolving("paper-fill + rotation, every 100 steps", "paper-fill", rot, 0, 20, 100);
    const char *vert[] = {"forces.membrane_adhesion.mode=\"vertical\"", "pin_prolif=false", "forces.adhesion.form=\"paper\"", NULL};
    evolving("unpinned, vertical membrane mode, paper adhesion form", "paper-fill", vert, 0, 15, 100);
}

int main(void) {
    test_pair_laws();
    test_edges();
    test_rest_length();
    test_periodic();
    test_many();
    test_overlap_guard();
    test_membrane_adhesion();
    test_rotational();
    test_evolving();
    return CHECK_DONE();
}
