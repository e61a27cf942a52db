/* test_perf_equiv.c -- the optimised pair forces (Verlet list, vectorised
 * kernel, fast exp/log, locality sort) against a plain O(n^2) reference
 * written here from MODEL.md, on dense tissues; and the properties the
 * determinism rests on: forces independent of when the neighbour list was
 * built, of its skin, and of stale builds at trial positions. */
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "internal.h"
#include "simd.h"

/* ----- the reference: every unordered pair, libm, MODEL.md as written ----- */

static double ref_f(double b, double gamma) {
    double c = sqrt(1.0 / (2.0 * gamma));
    return (b + c) * exp(-gamma * (b + c) * (b + c)) - c * exp(-gamma * (b * b + c * c));
}

/* F (3n) and M (n): M_i = sum_j |F_ij|, the scale of round-off for cell i. */
static void ref_pairs(const st_sim *s, const double *pos, double *F, double *M) {
    const st_params *p = s->P;
    int n = s->n;
    memset(F, 0, sizeof(double) * 3 * (size_t)n);
    memset(M, 0, sizeof(double) * (size_t)n);
    double rc = p->has_adhesion ? 2.0 : 1.0;
    for (int i = 0; i < n; i++)
        for (int j = i + 1; j < n; j++) {
            double d[3];
            for (int a = 0; a < 3; a++) d[a] = pos[3 * j + a] - pos[3 * i + a];
            double L[2] = {p->width, p->depth};
            for (int a = 0; a < 2; a++) {
                if (d[a] > 0.5 * L[a]) d[a] -= L[a];
                else if (d[a] < -0.5 * L[a]) d[a] += L[a];
            }
            double dd = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            if (!(dd < rc)) continue;
            double l = 1.0;
            if (s->sib[i] == j) l = p->spring_length + (1.0 - p->spring_length) * s->age[i] / p->m;
            double sep = dd - l, g = 0;
            if (sep < 0 && p->has_repulsion) {
                double arg = 1.0 + sep;
                if (arg < p->log_floor) arg = p->log_floor;
                g = p->k * log(arg);
            } else if (sep >= 0 && sep <= 1 && p->has_adhesion) {
                double b = p->adhesion_form == ST_ADHESION_PAPER ? sep : 2.0 * sep / l;
                g = -p->alpha * ref_f(b, p->gamma);
            }
            double u[3] = {0, 0, 1}; /* d = 0: j pushed up (j > i) */
            if (dd > 0)
                for (int a = 0; a < 3; a++) u[a] = d[a] / dd;
            for (int a = 0; a < 3; a++) {
                F[3 * i + a] += g * u[a];
                F[3 * j + a] -= g * u[a];
            }
            M[i] += fabs(g);
            M[j] += fabs(g);
        }
}

/* Pair forces only (membrane and rotation off) through st_rhs. */
static void opt_pairs(st_sim *s, const double *pos, double *F) {
    st_params *p = &s->phases[s->phase].p;
    int mad = p->has_membrane_adhesion, rot = p->has_rotational;
    p->has_membrane_adhesion = p->has_rotational = 0;
    st_rhs(s, pos, F);
    p->has_membrane_adhesion = mad;
    p->has_rotational = rot;
}

/* max_i |F_i - R_i| / M_i (cells with M_i = 0 must match exactly). */
static double rel_err(const st_sim *s, const double *F, const double *R, const double *M) {
    double worst = 0;
    for (int i = 0; i < s->n; i++) {
        double e = 0;
        for (int a = 0; a < 3; a++) e = fmax(e, fabs(F[3 * i + a] - R[3 * i + a]));
        double r = M[i] > 0 ? e / M[i] : (e > 0 ? INFINITY : 0);
        if (r > worst) worst = r;
    }
    return worst;
}

static int same_bits(const double *a, const double *b, int n3) { return memcmp(a, b, sizeof(double) * (size_t)n3) == 0; }

static void force_rebuild(st_sim *s) { s->nl.n = -1; }

/* ----- scenes ---------------------------------------------------------------- */

static double urand(unsigned long long *st) {
    *st = *st * 6364136223846793005ULL + 1442695040888963407ULL;
    return (double)(*st >> 11) / 9007199254740992.0;
}

/* A dense random packing: n cells in a w x w x h box (periodic x, y), a few
 * dividing pairs, a near-coincident pair and an exactly coincident one. */
/* The adhesion law of dense_packing's scenes (check_law_table varies it). */
static double dp_alpha = 0.02, dp_gamma = 7.0;
static const char *dp_form = "reference";

static st_sim *dense_packing(int n, double w, double h, unsigned long long seed) {
    json_t *list = json_array();
    unsigned long long st = seed;
    for (int i = 0; i < n; i++) {
        double x = w * urand(&st), y = w * urand(&st), z = h * urand(&st);
        json_t *c = json_pack("{s:f, s:f, s:f, s:s, s:f, s:f, s:I}", "x", x, "y", y, "z", z, "type",
                              i % 3 ? "diff" : "prolif", "age", 0.5 + 0.4 * urand(&st), "g1", 4.0, "id", (json_int_t)i);
        json_array_append_new(list, c);
    }
    /* Dividing pairs: (0, 1), (3, 4), ... cell 3k prolif, 3k+1 diff, equal ages,
     * the daughter l_d-ish above its parent. */
    for (int k = 0; k + 1 < n && k < 30; k += 3) {
        json_t *a = json_array_get(list, (size_t)k), *b = json_array_get(list, (size_t)k + 1);
        json_object_set_new(a, "sibling", json_integer(k + 1));
        json_object_set_new(b, "sibling", json_integer(k));
        json_object_set(b, "age", json_object_get(a, "age"));
        json_object_set(b, "x", json_object_get(a, "x"));
        json_object_set(b, "y", json_object_get(a, "y"));
        json_object_set_new(b, "z", json_real(json_real_value(json_object_get(a, "z")) + 0.01 * (k + 1)));
    }
    /* Cells 40/41: 1e-9 apart; 42/43: identical positions. */
    if (n > 44) {
        json_t *a = json_array_get(list, 40), *b = json_array_get(list, 41);
        json_object_set(b, "x", json_object_get(a, "x"));
        json_object_set(b, "y", json_object_get(a, "y"));
        json_object_set_new(b, "z", json_real(json_real_value(json_object_get(a, "z")) + 1e-9));
        a = json_array_get(list, 42), b = json_array_get(list, 43);
        json_object_set(b, "x", json_object_get(a, "x"));
        json_object_set(b, "y", json_object_get(a, "y"));
        json_object_set(b, "z", json_object_get(a, "z"));
    }
    json_t *scene = json_pack("{s:s, s:i, s:{s:f, s:f, s:f}, s:{s:o}, s:{s:{s:f}, s:{s:f, s:f, s:s}}, s:{s:f}, s:{s:i}}",
                              "name", "perf-equiv", "seed", 3, "domain", "width", w, "depth", w, "height", 40.0, "cells",
                              "list", list, "forces", "repulsion", "k", 15.0, "adhesion", "alpha", dp_alpha, "gamma",
                              dp_gamma, "form", dp_form, "cycle", "m", 1.0, "limits", "max_cells", 100000);
    st_error e = {0};
    st_sim *s = st_sim_new(scene, -1, &e);
    if (!s) fprintf(stderr, "dense_packing: %s (%s)\n", e.message, e.field);
    json_decref(scene);
    return s;
}

/* ----- checks ------------------------------------------------------------------ */

static void check_equivalence(st_sim *s, const char *what) {
    int n = s->n;
    double *F = malloc(sizeof(double) * 3 * (size_t)n), *R = malloc(sizeof(double) * 3 * (size_t)n),
           *M = malloc(sizeof(double) * (size_t)n), *G = malloc(sizeof(double) * 3 * (size_t)n),
           *pos = malloc(sizeof(double) * 3 * (size_t)n);
    memcpy(pos, s->pos, sizeof(double) * 3 * (size_t)n);

    /* 1. Optimised against the reference. */
    force_rebuild(s);
    opt_pairs(s, pos, F);
    ref_pairs(s, pos, R, M);
    long np = s->npairs;
    double err = rel_err(s, F, R, M);
    CHECK(err <= 1e-12, "%s: %d cells, %ld pairs: max |F - F_ref| / sum|F_ij| = %.3g <= 1e-12", what, n, np, err);
    CHECK(np > 5 * n, "%s: a dense tissue (%ld pairs for %d cells)", what, np, n);

    /* 2. The plain cell list (no neighbour list) agrees too. */
    s->nl.skin_set = -1;
    opt_pairs(s, pos, G);
    s->nl.skin_set = 0;
    CHECK(rel_err(s, G, R, M) <= 1e-12, "%s: the plain cell-list path agrees with the reference", what);
    CHECK(s->npairs == np, "%s: both paths count the same pairs (%ld, %ld)", what, s->npairs, np);

    /* 3. Bit-identical whatever the skin and whenever the list was built. */
    double skins[] = {0.01, 0.1, 0.7, 1.5};
    int same = 1;
    for (int k = 0; k < 4; k++) {
        s->nl.skin_set = skins[k];
        force_rebuild(s);
        opt_pairs(s, pos, G);
        same &= same_bits(F, G, 3 * n);
    }
    s->nl.skin_set = 0;
    CHECK(same, "%s: forces bit-identical for skins 0.01, 0.1, 0.7, 1.5 CD", what);

    /* 3b. The scalar packing and list scan (what runs without AVX2) give the
     * same bits, and build the same list, as the ones this CPU picks. */
    st_kernel_use_scalar(1);
    force_rebuild(s);
    opt_pairs(s, pos, G);
    /* The rows (entries start .. stop; the free room after them is not compared). */
    long len_s = 0;
    int *rows_s = malloc(sizeof(int) * (size_t)(s->nl.len + 1)), *cnt_s = malloc(sizeof(int) * (size_t)(n + 1));
    for (int i = 0; i < n; i++) {
        cnt_s[i] = s->nl.stop[i] - s->nl.start[i];
        memcpy(rows_s + len_s, s->nl.nbr + s->nl.start[i], sizeof(int) * (size_t)cnt_s[i]);
        len_s += cnt_s[i];
    }
    st_kernel_use_scalar(0);
    force_rebuild(s);
    opt_pairs(s, pos, R); /* R is recomputed below */
    CHECK(same_bits(G, R, 3 * n) && same_bits(F, R, 3 * n), "%s: scalar and vector packing: the same forces, bit for bit", what);
    int same_list = 1;
    for (long i = 0, at = 0; i < n; at += cnt_s[i], i++)
        same_list &= s->nl.stop[i] - s->nl.start[i] == cnt_s[i] &&
                     !memcmp(rows_s + at, s->nl.nbr + s->nl.start[i], sizeof(int) * (size_t)cnt_s[i]);
    CHECK(same_list, "%s: scalar and vector list scan: the same list (%ld entries)", what, len_s);
    free(rows_s);
    free(cnt_s);

    /* 3c. The kernel over a range of rows (st_pairs_rows, bench/cache_probe.c):
     * two ranges split at a block boundary give the bits and the pairs of the
     * whole, which are the list's pairs but the dividing ones. */
    {
        force_rebuild(s);
        opt_pairs(s, pos, G); /* the list, valid at pos */
        long all = s->npairs;
        int ndiv = 0, k = (n / 2) / ST_SER_BLOCK * ST_SER_BLOCK;
        for (int i = 0; i < n; i++) ndiv += s->sib[i] > i;
        memset(G, 0, sizeof(double) * 3 * (size_t)n);
        memset(R, 0, sizeof(double) * 3 * (size_t)n);
        const int in = !st_any_outside(pos, n, s->P->width, s->P->depth);
        long whole = st_pairs_rows(s, pos, G, 0, n, in);
        long parts = st_pairs_rows(s, pos, R, 0, k, in) + st_pairs_rows(s, pos, R, k, n, in);
        CHECK(same_bits(G, R, 3 * n) && whole == parts && whole <= all && whole >= all - ndiv && whole > 5 * n,
              "%s: the kernel over rows 0..%d and %d..%d: the bits and the %ld pairs of all rows (%ld with %d "
              "dividing)",
              what, k, k, n, whole, all, ndiv);
    }
    ref_pairs(s, pos, R, M); /* R again the reference, for what follows */

    /* 4. A list built at other (trial) positions, still valid or not. */
    double *trial = malloc(sizeof(double) * 3 * (size_t)n);
    unsigned long long st = 99;
    for (int i = 0; i < 3 * n; i++) trial[i] = pos[i] + 0.05 * (urand(&st) - 0.5); /* within skin/2 */
    force_rebuild(s);
    opt_pairs(s, trial, G); /* builds at trial */
    long builds = s->nl.builds;
    opt_pairs(s, pos, G);   /* reuses it at pos */
    CHECK(s->nl.builds == builds && same_bits(F, G, 3 * n),
          "%s: a list built at trial positions, reused at pos: no rebuild, same bits", what);
    for (int i = 0; i < 3 * n; i++) trial[i] = pos[i] + 0.8 * (urand(&st) - 0.5); /* beyond skin/2 */
    opt_pairs(s, trial, G);
    builds = s->nl.builds;
    opt_pairs(s, pos, G);
    CHECK(s->nl.builds == builds + 1 && same_bits(F, G, 3 * n),
          "%s: positions beyond skin/2 of the build trigger a rebuild; same bits", what);
    /* 4b. Positions outside the box (a third of the cells one period off in
     * x or y, as an integrator's trial positions may be): the minimum image
     * is taken wherever it is needed (the packing leaves it out only for
     * rows far from the faces, and only while every cell is inside). The
     * near-coincident cells of dense_packing (slots below 44) stay: there
     * the period's round-off turns the pair's direction. */
    {
        const double W = s->P->width, D = s->P->depth;
        for (int i = 0; i < n; i++) {
            memcpy(trial + 3 * i, pos + 3 * i, 3 * sizeof(double));
            if (i >= 44 && i % 3 == 0) trial[3 * i] += i % 2 ? W : -W;
            if (i >= 44 && i % 3 == 1) trial[3 * i + 1] += i % 2 ? D : -D;
        }
        opt_pairs(s, trial, G);
        long np1 = s->npairs;
        opt_pairs(s, pos, F); /* (the list back at pos: F as before) */
        CHECK(rel_err(s, G, F, M) <= 1e-12 && np1 == np,
              "%s: a third of the cells a period outside the box: the same forces to round-off (%.2g), the same %ld "
              "pairs",
              what, rel_err(s, G, F, M), np1);
    }

    /* 5. The locality sort permutes cells without changing any force (beyond
     * the summation order) and keeps the dividing pairs. */
    long long *id0 = malloc(sizeof(long long) * (size_t)n);
    memcpy(id0, s->id, sizeof(long long) * (size_t)n);
    int pairs0 = 0;
    for (int i = 0; i < n; i++) pairs0 += s->sib[i] > i;
    st_cells_sort(s);
    int ok = 1, pairs1 = 0;
    for (int i = 0; i < n; i++) {
        if (s->sib[i] >= 0) ok &= s->sib[s->sib[i]] == i && s->age[s->sib[i]] == s->age[i];
        pairs1 += s->sib[i] > i;
    }
    CHECK(ok && pairs0 == pairs1, "%s: sort keeps %d dividing pairs, links mutual", what, pairs0);
    opt_pairs(s, s->pos, G);
    /* Map back by id and compare with the reference of the unsorted order. */
    double worst = 0;
    for (int k = 0; k < n; k++) {
        int i = -1;
        for (int q = 0; q < n; q++)
            if (id0[q] == s->id[k]) i = q;
        double e = 0;
        for (int a = 0; a < 3; a++) e = fmax(e, fabs(G[3 * k + a] - R[3 * i + a]));
        if (M[i] > 0 && e / M[i] > worst) worst = e / M[i];
    }
    CHECK(worst <= 1e-12, "%s: after the locality sort, forces agree with the reference (%.3g)", what, worst);
    free(id0);
    free(trial);
    free(F);
    free(R);
    free(M);
    free(G);
    free(pos);
}

/* ----- parallel: the threaded kernel ---------------------------------------- */

static json_t *tile_snapshot(json_t *snap, int k);

/* A tiled 40 x 40 CD tissue divides in 16 tiles at once: the repair finds
 * the many newborns' pairs through a cell list instead of by brute force;
 * the run is the same, bit for bit, as rebuilding the list after every event. */
static void check_repair_tiled(json_t *snap150, int dephase) {
    json_t *tiled = st_snapshot_tile(snap150, 4, dephase, NULL);
    st_sim *r[4] = {NULL, NULL, NULL, NULL};
    st_error e = {0};
    /* r[0]: repairs, through the build's cell list where it pays; r[1]: a
     * rebuild after every event; r[2]: repairs that bin afresh every time;
     * r[3]: repairs through the build's cell list every time (the cells
     * born since the build accumulate between builds). */
    for (int k = 0; k < 4; k++) {
        if (!(r[k] = st_sim_from_snapshot(tiled, NULL, &e))) break;
        r[k]->nl.no_repair = k == 1;
        r[k]->nl.bins_force = k >= 2;
        if (k != 2) st_sim_step(r[k], 150, NULL, &e);
        else
            for (int q = 0; q < 150; q++) {
                r[k]->nl.pb_ok = 0;
                st_sim_step(r[k], 1, NULL, &e);
            }
    }
    if (r[0] && r[1] && r[2] && r[3]) {
        const char *what = dephase ? "tiled 4 x 4, cycles out of phase" : "tiled 4 x 4, tiles in phase";
        CHECK(r[0]->n == r[1]->n && same_bits(r[0]->pos, r[1]->pos, 3 * r[0]->n) &&
                  memcmp(r[0]->id, r[1]->id, sizeof(long long) * (size_t)r[0]->n) == 0,
              "%s: repaired list (%ld repairs, %ld through the build's cell list, %ld with a fresh one, %ld builds) and "
              "rebuilt list: identical %d cells after 150 steps",
              what, r[0]->nl.repairs, r[0]->nl.repairs_pb, r[0]->nl.repairs_binned, r[0]->nl.builds, r[0]->n);
        CHECK(r[2]->n == r[1]->n && same_bits(r[2]->pos, r[1]->pos, 3 * r[2]->n) &&
                  memcmp(r[2]->id, r[1]->id, sizeof(long long) * (size_t)r[2]->n) == 0,
              "%s: repairs with a fresh cell list every time (%ld of %ld): identical cells too", what,
              r[2]->nl.repairs_binned, r[2]->nl.repairs);
        CHECK(r[3]->n == r[1]->n && same_bits(r[3]->pos, r[1]->pos, 3 * r[3]->n) &&
                  memcmp(r[3]->id, r[1]->id, sizeof(long long) * (size_t)r[3]->n) == 0 &&
                  r[3]->nl.repairs_pb == r[3]->nl.repairs && r[3]->nl.repairs > 0,
              "%s: repairs through the build's cell list every time (%ld of %ld): identical cells too", what,
              r[3]->nl.repairs_pb, r[3]->nl.repairs);
        if (!dephase) /* 16 newborns at once: through a cell list */
            CHECK(r[0]->nl.repairs_pb > 0 && r[2]->nl.repairs_binned > 0,
                  "%s: both searches were exercised (the build's list %ld times, a fresh one %ld)", what,
                  r[0]->nl.repairs_pb, r[2]->nl.repairs_binned);
        /* In phase, the 16 tiles divide in the same steps (~1 in 10); out of
         * phase, in most steps. */
        if (dephase)
            CHECK(r[0]->nl.repairs + r[0]->nl.builds > 75, "%s: events in most of 150 steps (%ld repairs + %ld builds)", what,
                  r[0]->nl.repairs, r[0]->nl.builds);
        else
            CHECK(r[0]->nl.repairs + r[0]->nl.builds < 75, "%s: events in few of 150 steps (%ld repairs + %ld builds)", what,
                  r[0]->nl.repairs, r[0]->nl.builds);
    } else
        CHECK(0, "tiled 4 x 4 restore: %s", e.message);
    for (int k = 0; k < 4; k++) st_sim_free(r[k]);
    json_decref(tiled);
}

/* The snapshot of a tissue tiled k x k, as `stratum bench perf` builds it. */
static json_t *tile_snapshot(json_t *snap, int k) { return st_snapshot_tile(snap, k, 0, NULL); }

static st_sim *restore_threads(json_t *snap, int threads) {
    json_t *ov = threads > 0 ? json_pack("{s:i}", "parallel.threads", threads) : NULL;
    st_error e = {0};
    st_sim *s = st_sim_from_snapshot(snap, ov, &e);
    if (!s) printf("# restore: %s\n", e.message);
    json_decref(ov);
    return s;
}

static int same_cells(const st_sim *a, const st_sim *b) {
    return a && b && a->n == b->n && same_bits(a->pos, b->pos, 3 * a->n) &&
           memcmp(a->id, b->id, sizeof(long long) * (size_t)a->n) == 0 && same_bits(a->age, b->age, a->n) &&
           memcmp(a->type, b->type, (size_t)a->n) == 0 && same_bits(a->vel, b->vel, 3 * a->n);
}

/* The threaded kernel on 1 (the caller alone), 2, 3, 4 and 8 threads gives
 * the same cells, bit for bit, after 200 steps of a tiled tissue with events;
 * a snapshot taken with threads = 2 keeps the count and continues
 * bit-identically. The serial kernel (threads = 1) sums in another order:
 * the same cells within round-off at first (checked on one evaluation). */
static void check_threads(json_t *snap150) {
    json_t *tiled = tile_snapshot(snap150, 4);
    const long STEPS = 200;
    st_error e = {0};
    st_sim *ref = restore_threads(tiled, 1);
    CHECK(ref != NULL && ref->n >= ST_PAR_MIN, "tiled 40 x 40 tissue: %d cells (threaded kernel from %d)",
          ref ? ref->n : 0, ST_PAR_MIN);
    if (!ref) {
        json_decref(tiled);
        return;
    }
    /* One evaluation: serial and threaded kernels agree to round-off. */
    {
        st_sim *a = restore_threads(tiled, 1), *b = restore_threads(tiled, 2);
        int n = a->n;
        double *fa = malloc(sizeof(double) * 3 * (size_t)n), *fb = malloc(sizeof(double) * 3 * (size_t)n);
        double *F = malloc(sizeof(double) * 3 * (size_t)n), *M = malloc(sizeof(double) * (size_t)n);
        opt_pairs(a, a->pos, fa);
        opt_pairs(b, b->pos, fb);
        ref_pairs(a, a->pos, F, M);
        CHECK(rel_err(a, fb, F, M) < 1e-12 && b->npairs == a->npairs,
              "threaded kernel (2 threads) against the reference: %.1e; %ld pairs (serial: %ld)", rel_err(a, fb, F, M),
              b->npairs, a->npairs);
        printf("# threaded vs serial kernel, one evaluation: %s (largest relative difference %.1e)\n",
               same_bits(fa, fb, 3 * n) ? "identical" : "round-off", rel_err(a, fb, fa, M));
        free(fa);
        free(fb);
        free(F);
        free(M);
        st_sim_free(a);
        st_sim_free(b);
    }
    /* The threaded build (fixed row chunks side by side, each into its own
     * region of the list) gives the serial build's rows entry for entry, each
     * with its free room: at the same positions after 30 steps (cells of
     * dividing pairs, hence the extra pairs of fast cells); and again after
     * a build whose regions were too small (the serial scan). */
    {
        st_sim *a = restore_threads(tiled, 1), *b = restore_threads(tiled, 1);
        int ok = a && b && st_sim_step(a, 30, NULL, &e) == ST_OK && st_sim_step(b, 30, NULL, &e) == ST_OK &&
                 same_cells(a, b);
        int fast = 0;
        for (int i = 0; ok && i < a->n; i++) fast += a->sib[i] >= 0;
        b->nl.par_force = 1;
        /* the first threaded build is serial (it sizes the chunks' regions) */
        ok = ok && st_nlist_build(a, a->pos, ST_NL_SKIN) == 0 && st_nlist_build(b, b->pos, ST_NL_SKIN) == 0 &&
             b->nl.par_builds == 0 && b->nl.cest[0] > 0;
        for (int round = 0; round < 2; round++) {
            long pb = b->nl.par_builds;
            if (round == 1) b->nl.cest[3] = 1; /* chunk 3's region far too small: the serial scan */
            ok = ok && st_nlist_build(a, a->pos, ST_NL_SKIN) == 0 && st_nlist_build(b, b->pos, ST_NL_SKIN) == 0;
            int same = ok && a->nl.n == b->nl.n, rows = 0;
            for (int i = 0; same && i < a->n; i++) {
                int len = a->nl.stop[i] - a->nl.start[i];
                const int room = (i + 1) % ST_SER_BLOCK == 0 || i == b->n - 1 ? ST_NL_TAIL : 0; /* a block's tail */
                same = b->nl.stop[i] - b->nl.start[i] == len && b->nl.lim[i] - b->nl.stop[i] == room &&
                       memcmp(a->nl.nbr + a->nl.start[i], b->nl.nbr + b->nl.start[i], sizeof(int) * (size_t)len) == 0;
                rows += same;
            }
            CHECK(ok && same && fast > 0 && b->nl.par_builds == pb + (round == 0) && a->nl.par_builds == 0,
                  "%s: the serial build's rows, %d of %d, %ld entries (%d cells in dividing pairs)",
                  round ? "a chunk that does not fit: the serial scan" : "threaded list build", rows, a ? a->n : 0,
                  a ? a->nl.len : 0, fast);
        }
        st_sim_free(a);
        st_sim_free(b);
    }
    long b0 = ref->births_total, d0 = ref->deaths_total;
    ref->nl.par_force = 1; /* the threaded kernel, on this thread alone */
    CHECK(st_sim_step(ref, STEPS, NULL, &e) == ST_OK && ref->pool == NULL && ref->nl.pversion > 1 &&
              ref->nl.par_builds > 0,
          "threaded kernel and build on 1 thread: %ld steps, no pool (list version %ld, %ld threaded builds)", STEPS,
          ref->nl.pversion, ref->nl.par_builds);
    CHECK(ref->births_total > b0 && ref->deaths_total >= d0 && ref->nl.repairs + ref->nl.builds > 1,
          "events in the run (%ld births, %ld deaths, %ld repairs, %ld builds)", ref->births_total - b0,
          ref->deaths_total - d0, ref->nl.repairs, ref->nl.builds);
    const int T[4] = {2, 3, 4, 8};
    for (int q = 0; q < 4; q++) {
        st_sim *s = restore_threads(tiled, T[q]);
        int ok = s && st_sim_step(s, STEPS, NULL, &e) == ST_OK;
        CHECK(ok && s->pool != NULL && s->nl.pversion > 1 && s->nl.par_builds > 0,
              "threads = %d: %ld steps on the pool (list version %ld, %ld threaded builds)", T[q], STEPS,
              s ? s->nl.pversion : 0, s ? s->nl.par_builds : 0);
        CHECK(same_cells(ref, s), "threads = %d: the same cells as 1 thread, bit for bit (%d cells, %ld pairs)", T[q],
              s ? s->n : 0, s ? s->npairs : 0);
        st_sim_free(s);
    }
    /* threads = 2 for half the steps, snapshot, restore (the snapshot's count),
     * the rest: the same cells. */
    st_sim *a = restore_threads(tiled, 2);
    if (a && st_sim_step(a, STEPS / 2, NULL, &e) == ST_OK) {
        json_t *mid = st_sim_snapshot(a);
        json_t *sc = json_object_get(json_object_get(mid, "scene"), "parallel");
        CHECK(sc && json_integer_value(json_object_get(sc, "threads")) == 2, "the snapshot's scene holds parallel.threads = 2");
        st_sim *b = restore_threads(mid, 0);
        CHECK(b && b->P->threads == 2, "restored without overrides: threads = %d", b ? b->P->threads : 0);
        CHECK(b && st_sim_step(b, STEPS - STEPS / 2, NULL, &e) == ST_OK && same_cells(ref, b),
              "threads = 2: restored at step %ld and continued: the same cells as in one go", STEPS / 2);
        st_sim_free(b);
        json_decref(mid);
    } else {
        CHECK(0, "threads = 2 run for the snapshot");
    }
    st_sim_free(a);
    st_sim_free(ref);
    json_decref(tiled);
}

/* The kernel's exp and log against libm's over the ranges the laws use
 * (exp: the adhesion's -gamma b^2, down to the -708 floor; log: the repulsion's
 * 1 + s, and every scale), from a fixed pseudo-random sequence. */
static void check_exp_log(void) {
    double we = 0, wl = 0, xe = 0, xl = 0;
    unsigned long long st = 88172645463325252ULL;
    for (long k = 0; k < 2000000; k++) {
        st ^= st << 13;
        st ^= st >> 7;
        st ^= st << 17;
        double u = (double)(st >> 11) * 0x1p-53;
        double x = k % 2 ? -708 + 1417 * u : -60 * u;
        double e = fabs(st_kernel_exp(x) - exp(x)) / exp(x);
        if (e > we) we = e, xe = x;
        double y = k % 2 ? exp(-700 + 1400 * u) : 1e-3 + 3 * u;
        double l = fabs(st_kernel_log(y) - log(y)) / fmax(fabs(log(y)), 1e-300);
        if (l > wl) wl = l, xl = y;
    }
    CHECK(we <= 6e-16, "kernel exp within 3 ulp of libm on [-708, 709] (worst %.2e relative, at %.17g)", we, xe);
    CHECK(wl <= 3e-16, "kernel log within 1.5 ulp of libm on [1e-304, 1e304] (worst %.2e relative, at %.17g)", wl, xl);
    CHECK(st_kernel_exp(0) == 1 && st_kernel_log(1) == 0, "kernel exp(0) = 1 and log(1) = 0 exactly");
    CHECK(st_kernel_exp(-709) == 0 && st_kernel_exp(-1e300) == 0, "kernel exp: 0 below -708");
    CHECK(isnan(st_kernel_exp(NAN)), "kernel exp: NaN in, NaN out (log is only called for 0 < x: NaN separations drop out in the packing)");
}

/* A fresh build holds every pair (i < j) within rc + h_i + h_j of each other
 * (minimum image, in double), whatever the allowances (slow, usual, fast):
 * brute force over all pairs. The build's scan is in single precision with a
 * margin; this is what the margin must guarantee. */
static void check_list_complete(st_sim *s, int fresh, const char *what) {
    if (fresh) s->nl.n = -1; /* no history: every allowance skin/2 (or fast) */
    CHECK(st_nlist_build(s, s->pos, ST_NL_SKIN) == 0, "%s: list built", what);
    const st_nlist *nl = &s->nl;
    const double w = s->P->width, d = s->P->depth;
    long missing = 0, need = 0, unsorted = 0;
    int slow = 0, fast = 0;
    for (int i = 0; i < s->n; i++) {
        for (int q = nl->start[i] + 1; q < nl->stop[i]; q++) unsorted += !(nl->nbr[q - 1] < nl->nbr[q]);
        slow += nl->h[i] < 0.5 * ST_NL_SKIN;
        fast += nl->h[i] > 0.5 * ST_NL_SKIN;
        for (int j = i + 1; j < s->n; j++) {
            double dx = s->pos[3 * j] - s->pos[3 * i], dy = s->pos[3 * j + 1] - s->pos[3 * i + 1],
                   dz = s->pos[3 * j + 2] - s->pos[3 * i + 2];
            dx -= w * rint(dx / w);
            dy -= d * rint(dy / d);
            double r = s->rc + nl->h[i] + nl->h[j];
            if (dx * dx + dy * dy + dz * dz >= r * r) continue;
            need++;
            int lo = nl->start[i], hi = nl->stop[i];
            while (lo < hi) {
                int mid = (lo + hi) / 2;
                if (nl->nbr[mid] < j) lo = mid + 1;
                else hi = mid;
            }
            missing += !(lo < nl->stop[i] && nl->nbr[lo] == j);
        }
    }
    CHECK(missing == 0 && need > 0, "%s: the list holds all %ld pairs within rc + h_i + h_j (%ld missing; %d slow, "
          "%d fast allowances)", what, need, missing, slow, fast);
    CHECK(unsorted == 0, "%s: every row strictly ascending (%ld entries out of order or repeated)", what, unsorted);
}

/* Pairs just inside the list's radius (rc + skin less 1e-7 CD, fresh list),
 * at coordinates whose single-precision rounding is large (~1e-6 CD near
 * 40): the scan's margin must keep them all. */
static void check_list_margin(void) {
    json_t *list = json_array();
    unsigned long long st = 99;
    const double r = 2.0 + ST_NL_SKIN - 1e-7;
    int id = 0;
    for (int a = 0; a < 8; a++)
        for (int b = 0; b < 8; b++) {
            double x = 2.5 + 5 * a + 0.1 * urand(&st), y = 2.5 + 5 * b + 0.1 * urand(&st), z = 3 + urand(&st);
            double u = 2 * urand(&st) - 1, ph = 6.283185307179586 * urand(&st), q = sqrt(1 - u * u);
            json_array_append_new(list, json_pack("{s:f, s:f, s:f, s:s, s:I}", "x", x, "y", y, "z", z, "type", "diff",
                                                  "id", (json_int_t)id++));
            json_array_append_new(list, json_pack("{s:f, s:f, s:f, s:s, s:I}", "x", x + r * q * cos(ph), "y",
                                                  y + r * q * sin(ph), "z", z + r * u, "type", "diff", "id",
                                                  (json_int_t)id++));
        }
    json_t *scene = json_pack("{s:s, s:i, s:{s:f, s:f, s:f}, s:{s:o}, s:{s:{s:f}, s:{s:f, s:f}}}", "name", "margin",
                              "seed", 3, "domain", "width", 40.0, "depth", 40.0, "height", 40.0, "cells", "list", list,
                              "forces", "repulsion", "k", 15.0, "adhesion", "alpha", 0.02, "gamma", 7.0);
    st_error e = {0};
    st_sim *s = st_sim_new(scene, -1, &e);
    json_decref(scene);
    CHECK(s != NULL, "margin scene built (%s)", s ? "" : e.message);
    if (s) check_list_complete(s, 1, "64 pairs 1e-7 CD inside rc + skin");
    st_sim_free(s);
}

/* The kernel's minimum image (simd.h): the nearest image, ties kept. */
static void check_min_image(void) {
    const double w = 10, iw = 1 / w;
    CHECK(st_min_image(4.9, w, iw) == 4.9 && st_min_image(-4.9, w, iw) == -4.9, "min image: |dx| < w/2 unchanged");
    CHECK(st_min_image(5.0, w, iw) == 5.0 && st_min_image(-5.0, w, iw) == -5.0, "min image: |dx| = w/2 kept (ties to even)");
    CHECK(fabs(st_min_image(5.1, w, iw) + 4.9) < 1e-15 && fabs(st_min_image(-7.0, w, iw) - 3.0) < 1e-15,
          "min image: beyond w/2, one period off");
    CHECK(fabs(st_min_image(16.0, w, iw) + 4.0) < 1e-15 && fabs(st_min_image(-23.0, w, iw) + 3.0) < 1e-15,
          "min image: two periods out, the nearest image (%g, %g)", st_min_image(16.0, w, iw), st_min_image(-23.0, w, iw));
}

/* The kernel's pair law is a fitted table (core/law_table.c), one for both
 * branches: within 1e-15 of each branch's max |g/d| and 1e-14 relative of
 * the law in long double, tighter than the formulas in double (which lose
 * digits near d = 1), for the shapes a scene may take; a law the table
 * cannot fit keeps the formulas; either way the kernel agrees with the
 * brute-force reference. */
/* The process-wide cache of fitted tables (law_table.c): a table taken from it
 * is the bits of a fresh fit (one made after the entry was evicted by four
 * other laws), and a sim's table follows its parameters. */
static void check_law_cache(void) {
    st_params p;
    memset(&p, 0, sizeof p);
    p.has_repulsion = p.has_adhesion = 1;
    p.k = 15, p.alpha = 0.02, p.gamma = 7, p.log_floor = 1e-9, p.adhesion_form = ST_ADHESION_REFERENCE;
    static st_law_table a, b, c, o;
    memset(&a, 0, sizeof a), memset(&b, 0, sizeof b), memset(&c, 0, sizeof c);
    st_law_table_set(&a, &p, 2.0); /* fitted (or cached by an earlier sim of these parameters) */
    st_law_table_set(&b, &p, 2.0); /* cached */
    static const double others[] = {3, 4, 5, 6, 8};
    for (int q = 0; q < 5; q++) { /* five other laws evict it (the cache holds four) */
        st_params r = p;
        r.gamma = others[q];
        memset(&o, 0, sizeof o);
        st_law_table_set(&o, &r, 2.0);
    }
    st_law_table_set(&c, &p, 2.0); /* fitted afresh */
    CHECK(a.deg == ST_LAW_DEG && !memcmp(&a, &b, sizeof a) && !memcmp(&a, &c, sizeof a),
          "law table cache: the cached table is the bits of a fresh fit (%d + %d pieces)", a.nr, a.na);
    st_params r = p;
    r.alpha = 0.03;
    st_law_table_set(&c, &r, 2.0);
    CHECK(c.alpha == 0.03 && memcmp(&a.co, &c.co, sizeof a.co), "law table cache: another alpha, another table");
}

static void check_law_table(void) {
    const double gammas[] = {0.5, 2.0, 7.0, 15.0};
    const char *forms[] = {"reference", "paper"};
    for (int f = 0; f < 2; f++)
        for (int g = 0; g < 4; g++) {
            dp_gamma = gammas[g];
            dp_form = forms[f];
            st_sim *s = dense_packing(300, 6.0, 8.0, 99 + g);
            if (!s) continue;
            const st_law_table *t = &s->law;
            const double kk = s->P->k;
            double rel = 0, err = st_law_table_error(t, 1, &rel), ferr = 0, frel = 0, gmax = 0;
            double rrel = 0, rerr = st_law_table_error(t, 0, &rrel), rferr = 0, rfrel = 0, rgmax = 0;
            /* The formulas in double (the test's reference laws), on the same grids. */
            for (int pass = 0; pass < 2; pass++)
                for (int i = 0; i < 100000; i++) {
                    double d2 = 1.0 + 3.0 * (i + 0.5) / 100000, d = sqrt(d2), sep = d - 1;
                    double b = f ? sep : 2 * sep, ex = st_law_exact(t, d2), fo = -dp_alpha * ref_f(b, dp_gamma) / d;
                    double r2 = t->d2lo + (1.0 - t->d2lo) * (i + 0.5) / 100000, rd = sqrt(r2);
                    double rex = st_law_exact(t, r2), rfo = kk * log(1.0 + (rd - 1.0)) / rd;
                    if (pass == 0) {
                        gmax = fmax(gmax, fabs(ex));
                        rgmax = fmax(rgmax, fabs(rex));
                    } else {
                        ferr = fmax(ferr, fabs(fo - ex) / gmax);
                        if (fabs(ex) > 1e-6 * gmax) frel = fmax(frel, fabs(fo - ex) / fabs(ex));
                        rferr = fmax(rferr, fabs(rfo - rex) / rgmax);
                        if (fabs(rex) > 1e-6 * rgmax) rfrel = fmax(rfrel, fabs(rfo - rex) / fabs(rex));
                    }
                }
            CHECK(t->deg == ST_LAW_DEG && err <= 1e-15 && rel <= 1e-14 && err < ferr && rel < frel,
                  "law table, adhesion, gamma %g, %s form: %d pieces, error %.2e of max |g/d|, %.2e relative (the "
                  "formula in double: %.2e, %.2e)",
                  dp_gamma, dp_form, t->na, err, rel, ferr, frel);
            CHECK(t->deg == ST_LAW_DEG && rerr <= 1e-15 && rrel <= 1e-14 && rrel < rfrel,
                  "law table, repulsion (gamma %g, %s form): %d pieces, error %.2e of max |g/d|, %.2e relative (the "
                  "formula in double: %.2e, %.2e)",
                  dp_gamma, dp_form, t->nr, rerr, rrel, rferr, rfrel);
            { /* every path of the table law: the same bits (4099 pairs: the vector tails too; d from 0 to rc, the
               * formula's lanes below ST_LAW_DLO among them) */
                long m = 4099;
                double *V[2][3];
                int have[2];
                unsigned long long st = 4242 + g;
                for (int q = 0; q < 2; q++)
                    for (int c = 0; c < 3; c++) V[q][c] = malloc(sizeof(double) * (size_t)m);
                for (long i = 0; i < m; i++) {
                    double d = 0.6 + 1.3999999 * urand(&st), a = 6.283185307179586 * urand(&st), c = 2 * urand(&st) - 1;
                    double r[3] = {d * sqrt(1 - c * c) * cos(a), d * sqrt(1 - c * c) * sin(a), d * c};
                    if (i < 34) r[0] = sqrt(1.0 + i * (3.0 / 32) / 2.5), r[1] = r[2] = 0; /* near the pieces' ends */
                    if (i >= 34 && i < 50) r[0] = sqrt(t->d2lo + (i - 34) * (1.0 - t->d2lo) / 16), r[1] = r[2] = 0;
                    if (i == 50 || i == 4097) r[0] = r[1] = r[2] = 0; /* d = 0 */
                    for (int q = 0; q < 2; q++)
                        for (int k = 0; k < 3; k++) V[q][k][i] = r[k];
                }
                for (int q = 0; q < 2; q++) have[q] = st_kernel_law_path(t, m, V[q][0], V[q][1], V[q][2], q) == 0;
                int same = have[0] && have[1];
                for (int k = 0; k < 3 && same; k++) same &= !memcmp(V[0][k], V[1][k], sizeof(double) * (size_t)m);
                CHECK(same || (have[0] && !st_avx2_usable()),
                      "law table, gamma %g, %s form: the C and AVX2 laws give the same bits (AVX2 on this CPU: %d)",
                      dp_gamma, dp_form, have[1]);
                for (int q = 0; q < 2; q++)
                    for (int c = 0; c < 3; c++) free(V[q][c]);
            }
            if (g == 1 || g == 3) {
                char what[64];
                snprintf(what, sizeof what, "table law, gamma %g, %s form", dp_gamma, dp_form);
                check_equivalence(s, what);
            }
            st_sim_free(s);
        }
    { /* a live change of the law refits the table (st_sim_set -> the phase's derived state) */
        dp_gamma = 7.0;
        dp_form = "reference";
        st_sim *s = dense_packing(300, 6.0, 8.0, 11);
        if (s) {
            int na7 = s->law.na;
            double c7 = s->law.co[s->law.nr][0];
            st_error e = {0};
            json_t *ov = json_pack("{s:f}", "forces.adhesion.gamma", 2.0);
            st_status rc = st_sim_set(s, ov, &e);
            json_decref(ov);
            CHECK(rc == ST_OK && s->law.gamma == 2.0 && s->law.deg == ST_LAW_DEG && s->law.co[s->law.nr][0] != c7,
                  "st_sim_set of forces.adhesion.gamma 7 -> 2 refits the table (%d -> %d adhesion pieces)", na7,
                  s->law.na);
            check_equivalence(s, "table law refitted by st_sim_set (gamma 2)");
            st_sim_free(s);
        }
    }
    dp_gamma = 300.0; /* too narrow for degree 7 on pieces of 2^-8: the formulas */
    dp_form = "reference";
    st_sim *s = dense_packing(300, 6.0, 8.0, 7);
    if (s) {
        CHECK(s->law.deg == -1, "adhesion gamma 300: no table fits, the kernel keeps the formulas (degree %d)",
              s->law.deg);
        check_equivalence(s, "formula law, gamma 300");
        st_sim_free(s);
    }
    dp_gamma = 7.0;
    dp_alpha = 0.0;
    s = dense_packing(300, 6.0, 8.0, 8);
    if (s) {
        int zeros = 1;
        for (int r = s->law.nr; r < s->law.nr + s->law.na; r++)
            for (int m = 0; m <= ST_LAW_DEG; m++) zeros &= s->law.co[r][m] == 0;
        CHECK(s->law.deg == ST_LAW_DEG && s->law.na > 0 && zeros,
              "adhesion alpha 0: the adhesion's pieces all zeros (%d pieces, degree %d)", s->law.na, s->law.deg);
        check_equivalence(s, "table law, alpha 0");
        st_sim_free(s);
    }
    dp_alpha = 0.02;
}

/* The list as the last force evaluation used it (at s->pnew: forward
 * Euler's positions then): every entry a cell above its row, and every pair
 * closer than rc listed. O(n^2). Adds to *need, *missing, *stray. */
static void list_at_last_rhs(const st_sim *s, long *need, long *missing, long *stray) {
    const st_nlist *nl = &s->nl;
    const double w = s->P->width, d = s->P->depth, *p = s->pnew, rc2 = s->rc * s->rc;
    for (int i = 0; i < s->n; i++) {
        for (int q = nl->start[i]; q < nl->stop[i]; q++) *stray += !(nl->nbr[q] > i && nl->nbr[q] < s->n);
        for (int j = i + 1; j < s->n; j++) {
            double dx = p[3 * j] - p[3 * i], dy = p[3 * j + 1] - p[3 * i + 1], dz = p[3 * j + 2] - p[3 * i + 2];
            dx -= w * rint(dx / w);
            dy -= d * rint(dy / d);
            if (dx * dx + dy * dy + dz * dz >= rc2) continue;
            (*need)++;
            int lo = nl->start[i], hi = nl->stop[i];
            while (lo < hi) {
                int mid = (lo + hi) / 2;
                if (nl->nbr[mid] < j) lo = mid + 1;
                else hi = mid;
            }
            *missing += !(lo < nl->stop[i] && nl->nbr[lo] == j);
        }
    }
}

/* Entries of the whole list array, free room and garbage included, that
 * are not a cell. No kernel reads beyond a row's end since the AVX-512
 * packing (which copied a block's rows as one run, free room included) was
 * removed; the list keeps every entry a cell index anyway, so that a reader
 * of free room (a masked tail, a run copy) stays within a positions array
 * of exactly n cells. 0 while the list is not valid for these cells. */
static long list_not_cells(const st_sim *s) {
    const st_nlist *nl = &s->nl;
    long bad = 0;
    if (nl->n != s->n) return 0;
    for (long q = 0; q < nl->len; q++) bad += !(nl->nbr[q] >= 0 && nl->nbr[q] < s->n);
    return bad;
}

/* Candidates per cell of the list now. */
static double cands_per_cell(const st_sim *s) {
    long c = 0;
    for (int i = 0; i < s->n; i++) c += s->nl.stop[i] - s->nl.start[i];
    return s->n ? (double)c / s->n : 0;
}

/* A list built without history (a restored, tiled tissue: every cell at
 * skin/2) is rebuilt ST_NL_LIFE steps later from the cells' movement: most
 * of them then get the slow allowance and the rows shrink. */
static void check_cold_list(json_t *snap150) {
    json_t *tiled = st_snapshot_tile(snap150, 4, 1, NULL);
    st_error e = {0};
    st_sim *s = st_sim_from_snapshot(tiled, NULL, &e);
    int ok = s && st_sim_step(s, 1, NULL, &e) == ST_OK;
    long b0 = ok ? s->nl.builds : 0;
    double c0 = ok ? cands_per_cell(s) : 0, c1 = 0;
    int cold0 = ok && s->nl.cold, early = 0;
    for (int q = 1; ok && q < ST_NL_LIFE; q++) {
        ok = st_sim_step(s, 1, NULL, &e) == ST_OK;
        early += ok && s->nl.builds > b0;
    }
    ok = ok && st_sim_step(s, 2, NULL, &e) == ST_OK;
    if (ok) c1 = cands_per_cell(s);
    CHECK(ok && cold0 && !early && s->nl.builds > b0 && !s->nl.cold && c1 < 0.95 * c0,
          "a list built without history (tiled 40 x 40 CD) is rebuilt after %d steps from the cells' movement: %.2f -> "
          "%.2f candidates per cell (%ld builds; %s)",
          ST_NL_LIFE, c0, c1, ok ? s->nl.builds - b0 : 0, e.message);
    st_sim_free(s);
    json_decref(tiled);
}

/* The list array stays all cells while the tissue shrinks: a tiled 40 x 40
 * CD tissue whose sloughing height comes down step by step, so that tens of
 * cells leave in every step (the slots at the end die, their rows with
 * them), repaired rather than rebuilt; serial and threaded builds. */
static void check_list_shrinking(json_t *snap150) {
    json_t *tiled = st_snapshot_tile(snap150, 4, 1, NULL);
    st_sim *r[2] = {NULL, NULL};
    st_error e = {0};
    for (int k = 0; k < 2; k++) {
        if (!(r[k] = st_sim_from_snapshot(tiled, NULL, &e))) break;
        r[k]->nl.par_force = k == 1;
    }
    if (r[0] && r[1]) {
        int ok = st_sim_step(r[0], 20, NULL, &e) == ST_OK && st_sim_step(r[1], 20, NULL, &e) == ST_OK, n0 = r[0]->n,
            shrank = 0;
        double top = 0;
        for (int i = 0; i < r[0]->n; i++) top = r[0]->pos[3 * i + 2] > top ? r[0]->pos[3 * i + 2] : top;
        long notcell = 0, lists = 0, rep0 = r[0]->nl.repairs;
        for (int q = 0; q < 60 && ok; q++) {
            json_t *set = json_pack("{s:f}", "slough.height", top - 0.03 * (q + 1));
            for (int k = 0; k < 2 && ok; k++) {
                int n = r[k]->n;
                ok = st_sim_set(r[k], set, &e) == ST_OK && st_sim_step(r[k], 1, NULL, &e) == ST_OK;
                shrank += k == 0 && r[k]->n < n;
                notcell += list_not_cells(r[k]);
                lists += r[k]->nl.n == r[k]->n;
            }
            json_decref(set);
        }
        CHECK(ok && shrank > 30 && r[0]->n < n0 - 300 && r[0]->nl.repairs > rep0 + 30 && lists > 100 && notcell == 0,
              "a shrinking tissue (%d -> %d cells, smaller after %d of 60 steps, %ld repairs): every entry of the "
              "list array a cell after each step, serial and threaded builds (%ld lists checked, %ld not cells; %s)",
              n0, r[0]->n, shrank, r[0]->nl.repairs - rep0, lists, notcell, e.message);
    } else
        CHECK(0, "shrinking tissue: restore (%s)", e.message);
    st_sim_free(r[0]);
    st_sim_free(r[1]);
    json_decref(tiled);
}

/* RR: when the validity test fails, the cells near their allowance take
 * fresh references (and searches of their own) instead of a rebuild. On a
 * tiled 40 x 40 CD tissue with events in most steps: the same cells, bit for
 * bit, as rebuilding every time; far fewer builds; and at the steps that
 * re-referenced, a list that holds every pair within rc where it was used
 * and no entry outside the cells. */
static void check_reref(json_t *snap150) {
    json_t *tiled = st_snapshot_tile(snap150, 4, 1, NULL);
    st_sim *r[3] = {NULL, NULL, NULL};
    st_error e = {0};
    for (int k = 0; k < 3; k++) {
        if (!(r[k] = st_sim_from_snapshot(tiled, NULL, &e))) break;
        r[k]->nl.no_reref = k == 1;
        r[k]->nl.par_force = k == 2; /* the threaded build's chunk regions (on this thread) */
    }
    if (r[0] && r[1] && r[2]) {
        long need = 0, missing = 0, stray = 0, b0 = r[0]->nl.builds, b1 = r[1]->nl.builds, notcell = 0, lists = 0;
        int checks = 0, ok = 1;
        for (int q = 0; q < 240 && ok; q++) {
            long rr = r[0]->nl.rerefs;
            ok = st_sim_step(r[0], 1, NULL, &e) == ST_OK && st_sim_step(r[1], 1, NULL, &e) == ST_OK &&
                 st_sim_step(r[2], 1, NULL, &e) == ST_OK;
            for (int k = 0; k < 3; k += 2) {
                notcell += list_not_cells(r[k]);
                lists += r[k]->nl.n == r[k]->n;
            }
            if (ok && r[0]->nl.rerefs > rr && r[0]->nl.n == r[0]->n && (q % 7 == 0 || checks == 0) && checks < 4) {
                list_at_last_rhs(r[0], &need, &missing, &stray);
                checks++;
            }
        }
        CHECK(ok, "re-referencing: 240 steps (%s)", e.message);
        CHECK(same_cells(r[0], r[1]) && r[0]->nl.rerefs > 0 && 2 * (r[0]->nl.builds - b0) < r[1]->nl.builds - b1,
              "tiled 4 x 4, %d cells: re-referenced list (%ld cells re-referenced, %ld builds) and rebuilt list (%ld "
              "builds): identical cells after 240 steps",
              r[0]->n, r[0]->nl.rerefs, r[0]->nl.builds - b0, r[1]->nl.builds - b1);
        CHECK(checks > 0 && need > 0 && missing == 0 && stray == 0,
              "re-referenced list, at %d steps that re-referenced: all %ld pairs within rc listed (%ld missing), no "
              "entry outside the cells (%ld)",
              checks, need, missing, stray);
        CHECK(lists > 400 && notcell == 0 && r[2]->nl.par_builds > 0,
              "serial and threaded builds, after each of 240 steps (%ld lists checked, %ld threaded builds): every "
              "entry of the list array a cell, free room and garbage included (%ld not)",
              lists, r[2]->nl.par_builds, notcell);
    } else
        CHECK(0, "re-referencing: restore (%s)", e.message);
    st_sim_free(r[0]);
    st_sim_free(r[1]);
    st_sim_free(r[2]);
    json_decref(tiled);
}

/* The per-step scans run their exact passes only over the chunks of
 * st_scan_chunk cells whose vectorised check finds work there. On a tiled
 * 40 x 40 CD tissue (about 70 chunks of 256), with the rotational force, in
 * both membrane modes, where cells slough or divide in most steps, the run is
 * the same, bit for bit, with chunks of 256 cells, of 1 and of the whole
 * tissue (the whole-array scans the chunks replace). */
static void check_scan_chunks(json_t *snap150) {
    json_t *tiled = st_snapshot_tile(snap150, 4, 1, NULL);
    const int chunk[3] = {0, 1, 1 << 30};
    const char *mode[2] = {"anchor", "vertical"};
    for (int m = 0; m < 2; m++) {
        st_sim *r[3] = {NULL, NULL, NULL};
        long ev0 = 0;
        for (int k = 0; k < 3; k++) {
            json_t *ov = json_pack("{s:{s:f}, s:s}", "forces.rotational", "k_phi", 1.0, "forces.membrane_adhesion.mode", mode[m]);
            st_error e = {0};
            r[k] = st_sim_from_snapshot(tiled, ov, &e);
            json_decref(ov);
            if (!r[k]) {
                CHECK(0, "scan chunks: restore (%s)", e.message);
                break;
            }
            r[k]->scan_chunk = chunk[k];
            ev0 = r[k]->births_total + r[k]->deaths_total;
            CHECK(st_sim_step(r[k], 150, NULL, &e) == ST_OK, "scan chunks, %s membrane: 150 steps with chunks of %d (%s)",
                  mode[m], chunk[k], e.message);
        }
        if (r[0] && r[1] && r[2]) {
            long ev = r[0]->births_total + r[0]->deaths_total - ev0;
            CHECK(same_cells(r[0], r[1]) && same_cells(r[0], r[2]) && ev > 75 && r[0]->n > 15000,
                  "%s membrane, rotational force, %d cells: the same cells with chunks of 256, 1 and all, bit for bit "
                  "(%ld births and deaths in 150 steps)",
                  mode[m], r[0]->n, ev);
        }
        for (int k = 0; k < 3; k++) st_sim_free(r[k]);
    }
    json_decref(tiled);
}

/* The list's validity pass, vector paths against the scalar one
 * (st_nlist_excess_path): trial positions around the build's, a tenth of the
 * cells moved by about their allowance (so some are near it or beyond),
 * some slots given another cell (the repair's pass), one trial with a NaN:
 * the same two largest excesses, bit for bit, the same verdict and the same
 * slots, in order. */
static void check_excess_paths(st_sim *s, const char *what) {
    const int n = s->n, cap = 4096;
    CHECK(st_nlist_build(s, s->pos, ST_NL_SKIN) == 0, "%s: list built for the validity pass", what);
    double *trial = malloc(sizeof(double) * 3 * (size_t)n);
    int *sl[2], *nr[2];
    for (int p = 0; p < 2; p++) sl[p] = malloc(sizeof(int) * cap), nr[p] = malloc(sizeof(int) * cap);
    unsigned long long st = 4242;
    int paths = 0, mismatch = 0, trials = 0, nan_bad = 1;
    long slots = 0, nears = 0, invalid = 0;
    for (int path = 1; path <= 2; path++) {
        double e[2];
        int bad, c[2];
        if (st_nlist_excess_path(s, s->pos, 0, path, e, &bad, sl[0], nr[0], cap, c)) continue;
        paths++;
        for (int k = 0; k < 60; k++) {
            for (int i = 0; i < n; i++) {
                double hmax = s->nl.h[i], a = urand(&st) < 0.1 ? hmax * (0.8 + 0.3 * urand(&st)) : 0.2 * hmax * urand(&st);
                double ux = urand(&st) - 0.5, uy = urand(&st) - 0.5, uz = urand(&st) - 0.5;
                double u = sqrt(ux * ux + uy * uy + uz * uz) + 1e-300;
                trial[3 * i] = s->pos[3 * i] + a * ux / u;
                trial[3 * i + 1] = s->pos[3 * i + 1] + a * uy / u;
                trial[3 * i + 2] = s->pos[3 * i + 2] + a * uz / u;
            }
            if (k == 7) trial[3 * (n / 2) + 1] = NAN;
            const int skip = k % 2;
            long long saved[3];
            const int at[3] = {3, n / 3, n - 2};
            if (skip)
                for (int q = 0; q < 3; q++) saved[q] = s->id[at[q]], s->id[at[q]] = -1000 - q;
            double e0[2], e1[2];
            int b0, b1, c0[2], c1[2];
            st_nlist_excess_path(s, trial, skip, 0, e0, &b0, sl[0], nr[0], cap, c0);
            st_nlist_excess_path(s, trial, skip, path, e1, &b1, sl[1], nr[1], cap, c1);
            if (skip)
                for (int q = 0; q < 3; q++) s->id[at[q]] = saved[q];
            trials++;
            int same = b0 == b1 && c0[0] == c1[0] && c0[1] == c1[1] &&
                       !memcmp(sl[0], sl[1], sizeof(int) * (size_t)(c0[0] < cap ? c0[0] : cap)) &&
                       !memcmp(nr[0], nr[1], sizeof(int) * (size_t)(c0[1] < cap ? c0[1] : cap));
            if (k == 7) nan_bad &= b0 && b1;
            else same &= !memcmp(e0, e1, sizeof e0); /* (e is unspecified when bad) */
            mismatch += !same;
            slots += c0[0];
            nears += c0[1];
            invalid += !b0 && e0[0] + e0[1] >= 0;
        }
    }
    if (paths)
        CHECK(mismatch == 0 && nan_bad && slots > 0 && nears > 0 && invalid > 0,
              "%s: the validity pass, %d vector path(s) against the scalar one over %d trials: the same two largest "
              "excesses, verdicts and slots (%d differ; %ld changed slots, %ld near their allowance, %ld lists "
              "invalid; a NaN: bad on both)",
              what, paths, trials, mismatch, slots, nears, invalid);
    else
        printf("# %s: no vector validity pass on this CPU\n", what);
    free(trial);
    for (int p = 0; p < 2; p++) free(sl[p]), free(nr[p]);
}

/* The build's density guard: 5 000 cells moved into a 1.5 CD cube (a list of ~2 500 candidates per cell, over
 * ST_NL_MAX_NEAR) get no list; st_rhs takes the plain cell list, whose forces are the reference's. */
static void check_dense_fallback(void) {
    st_sim *s = dense_packing(5000, 10.0, 12.0, 99);
    CHECK(s != NULL, "5 000 cells in 10 x 10 x 12 CD built");
    if (!s) return;
    unsigned long long st = 7;
    for (int i = 0; i < 3 * s->n; i++) s->pos[i] = 4.0 + 1.5 * urand(&st);
    int n = s->n;
    double *F = malloc(sizeof(double) * 3 * (size_t)n), *R = malloc(sizeof(double) * 3 * (size_t)n),
           *M = malloc(sizeof(double) * (size_t)n);
    force_rebuild(s);
    opt_pairs(s, s->pos, F);
    CHECK(s->nl.n != s->n, "5 000 cells in a 1.5 CD cube: no list is built (the plain cell list instead)");
    ref_pairs(s, s->pos, R, M);
    double err = rel_err(s, F, R, M);
    CHECK(err <= 1e-12 && s->npairs > 1000L * n, "5 000 cells in a 1.5 CD cube: %ld pairs, the reference's forces (%.3g)",
          s->npairs, err);
    free(F);
    free(R);
    free(M);
    st_sim_free(s);
}

/* A base of 5 000 x 5 000 CD holding 30 clusters of 8 cells, spread from z = 0 to 9e5 CD, some across the
 * periodic faces: far fewer bins than the 1e10 the list's width would give (st_bin_shape), and the forces of
 * both the list and the plain cell list are the reference's. */
static void check_sparse_bins(void) {
    json_t *list = json_array();
    unsigned long long st = 31;
    const double W = 5000.0;
    for (int c = 0; c < 30; c++) {
        double cx = c % 3 == 0 ? 0.3 : W * urand(&st), cy = c % 5 == 0 ? W - 0.3 : W * urand(&st),
               cz = c < 10 ? 3.0 * c : 9e5 * urand(&st);
        for (int k = 0; k < 8; k++) {
            double x = fmod(cx + 1.6 * urand(&st) - 0.8 + W, W), y = fmod(cy + 1.6 * urand(&st) - 0.8 + W, W);
            json_array_append_new(list, json_pack("{s:f, s:f, s:f, s:s}", "x", x, "y", y, "z", cz + 1.6 * urand(&st),
                                                  "type", "diff"));
        }
    }
    json_t *scene = json_pack("{s:{s:f, s:f}, s:{s:o}, s:{s:{s:f}, s:{s:f, s:f}}, s:{s:f}}", "domain", "width", W, "depth",
                              W, "cells", "list", list, "forces", "repulsion", "k", 15.0, "adhesion", "alpha", 0.02, "gamma",
                              7.0, "integrator", "dt", 1e-4);
    st_error e = {0};
    st_sim *s = st_sim_new(scene, -1, &e);
    json_decref(scene);
    CHECK(s != NULL, "240 cells over 5 000 x 5 000 x 9e5 CD built (%s)", e.message);
    if (!s) return;
    int n = s->n;
    double *F = malloc(sizeof(double) * 3 * (size_t)n), *G = malloc(sizeof(double) * 3 * (size_t)n),
           *R = malloc(sizeof(double) * 3 * (size_t)n), *M = malloc(sizeof(double) * (size_t)n);
    force_rebuild(s);
    opt_pairs(s, s->pos, F);
    long np = s->npairs, nb = (long)s->nl.nbx * s->nl.nby * s->nl.nbz;
    s->nl.skin_set = -1;
    opt_pairs(s, s->pos, G);
    s->nl.skin_set = 0;
    long nbp = (long)s->nbx * s->nby * s->nbz;
    ref_pairs(s, s->pos, R, M);
    CHECK(nb <= 8L * n + 65536 && nbp <= 8L * n + 65536, "sparse: the list's %ld bins and the cell list's %ld, at most 8 "
          "per cell and 65 536", nb, nbp);
    CHECK(np > 200 && s->npairs == np && rel_err(s, F, R, M) <= 1e-12 && rel_err(s, G, R, M) <= 1e-12,
          "sparse: the list's and the plain cell list's forces are the reference's (%ld and %ld pairs; %.3g, %.3g)", np,
          s->npairs, rel_err(s, F, R, M), rel_err(s, G, R, M));
    free(F);
    free(G);
    free(R);
    free(M);
    st_sim_free(s);
}

int main(void) {
    check_exp_log();
    check_sparse_bins();
    check_dense_fallback();
    check_law_cache();
    check_law_table();
    check_min_image();
    check_list_margin();
    /* A hand-built dense random packing, overlaps included. */
    st_sim *s = dense_packing(1500, 10.0, 12.0, 12345);
    CHECK(s != NULL, "dense packing built");
    if (s) {
        check_equivalence(s, "dense random packing");
        check_list_complete(s, 0, "dense random packing");
        check_list_complete(s, 1, "dense random packing, fresh");
        CHECK(s->clamps > 0 || s->zero_dist > 0, "dense packing: the near-coincident cells hit the guards (clamps %ld, d=0 %ld)",
              s->clamps, s->zero_dist);
        st_sim_free(s);
    }
    /* Far denser, in random order (~16 cells per CD^3, rows of ~150 cells
     * in no order: the list's sort goes past its insertion sort's budget). */
    s = dense_packing(3500, 6.0, 6.0, 4242);
    CHECK(s != NULL, "very dense packing built");
    if (s) {
        check_equivalence(s, "very dense random packing");
        check_list_complete(s, 1, "very dense random packing, fresh");
        st_sim_free(s);
    }
    /* A small periodic box (nbx = 1..2: every bin its own neighbour). */
    s = dense_packing(200, 4.0, 6.0, 777);
    if (s) {
        check_equivalence(s, "small periodic box (w = 4)");
        st_sim_free(s);
    }

    /* The fill, 150 h: a real tissue, sorted by bin, and its cell count. */
    json_t *scene = st_scene_preset("paper-fill");
    st_error e = {0};
    s = st_sim_new(scene, -1, &e);
    json_decref(scene);
    CHECK(s != NULL, "paper-fill built");
    if (s) {
        int n100 = 0;
        for (int h = 0; h < 150; h++) {
            if (st_sim_run_until(s, h + 1.0, &e)) break;
            if (h + 1 == 100) n100 = s->n;
        }
        CHECK(st_sim_time(s) > 149.9, "paper-fill ran 150 h (t = %g)", st_sim_time(s));
        /* An independent implementation: ~760 cells at 100 h, ~1000 at 150 h. */
        CHECK(n100 > 650 && n100 < 870, "paper-fill: %d cells at 100 h (expected 650..870)", n100);
        CHECK(s->n > 850 && s->n < 1250, "paper-fill: %d cells at 150 h (expected 850..1250)", s->n);
        int att = 0;
        for (int i = 0; i < s->n; i++) att += s->type[i] == 0 && s->attached[i];
        CHECK(att == 100, "paper-fill: all 100 proliferative cells attached (%d)", att);
        CHECK(s->nl.builds > 0 && s->nl.builds < s->steps / 4, "paper-fill: %ld list builds in %ld steps",
              s->nl.builds, s->steps);
        check_equivalence(s, "paper-fill at 150 h");
        check_list_complete(s, 0, "paper-fill at 150 h (allowances from the run's history)");
        check_excess_paths(s, "paper-fill at 150 h");
        json_t *snap150 = st_sim_snapshot(s);
        st_sim_free(s);
        check_threads(snap150);
        check_repair_tiled(snap150, 0);
        check_repair_tiled(snap150, 1);
        check_scan_chunks(snap150);
        check_reref(snap150);
        check_list_shrinking(snap150);
        check_cold_list(snap150);
        json_decref(snap150);
    }
    /* Re-indexing after sloughing and division gives the same run, bit for
     * bit, as rebuilding the list after every event. */
    {
        st_sim *r[2];
        for (int k = 0; k < 2; k++) {
            json_t *sc = st_scene_preset("paper-base");
            r[k] = st_sim_new(sc, -1, &e);
            json_decref(sc);
            if (!r[k]) break;
            r[k]->nl.no_repair = k;
            st_sim_run_until(r[k], 60.0, &e);
        }
        if (r[0] && r[1]) {
            CHECK(r[0]->n == r[1]->n && same_bits(r[0]->pos, r[1]->pos, 3 * r[0]->n),
                  "repaired list (%ld repairs, %ld builds) and rebuilt list (%ld builds): identical cells after 60 h",
                  r[0]->nl.repairs, r[0]->nl.builds, r[1]->nl.builds);
            CHECK(r[0]->nl.repairs > 0 && r[1]->nl.repairs == 0, "the repair path was exercised");
        }
        st_sim_free(r[0]);
        st_sim_free(r[1]);
    }
    return CHECK_DONE();
}
