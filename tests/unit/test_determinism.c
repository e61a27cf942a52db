/* test_determinism.c -- same seed, same bits; snapshot/restore continues
 * bit-identically (in memory, through JSON text, across a phase boundary);
 * simulations share no state; a 100 h pinned fill keeps its 100 basal cells. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "internal.h"

#define DUMPF (JSON_SORT_KEYS | JSON_REAL_PRECISION(17) | JSON_COMPACT)

static json_t *sq(const char *text) {
    char *b = strdup(text);
    for (char *p = b; *p; p++)
        if (*p == '\'') *p = '"';
    json_error_t je;
    json_t *j = json_loads(b, 0, &je);
    if (!j) fprintf(stderr, "bad test JSON: %s\n", je.text);
    free(b);
    return j;
}

static st_sim *preset(const char *name, long long seed, const char *overrides) {
    json_t *sc = st_scene_preset(name);
    if (overrides) {
        json_t *o = sq(overrides);
        const char *k;
        json_t *v;
        json_object_foreach(o, k, v) {
            if (!strcmp(k, "phases")) {
                json_object_set(sc, k, v);
                json_object_del(sc, "hours");
            } else {
                st_scene_set(sc, k, v, NULL);
            }
        }
        json_decref(o);
    }
    st_error e = {0};
    st_sim *s = st_sim_new(sc, seed, &e);
    json_decref(sc);
    if (!s) {
        fprintf(stderr, "scene rejected: %s (%s)\n", e.message, e.field);
        exit(2);
    }
    return s;
}

static char *dump_cells(const st_sim *s) {
    json_t *d = st_sim_cells_json(s);
    char *t = json_dumps(d, DUMPF);
    json_decref(d);
    return t;
}

static char *dump_stats(const st_sim *s) {
    json_t *d = st_sim_stats_json(s, -1);
    char *t = json_dumps(json_object_get(d, "series"), DUMPF);
    json_t *h = json_object_get(d, "height_at_m_end");
    char *u = json_dumps(h, DUMPF);
    json_decref(d);
    size_t n = strlen(t) + strlen(u) + 2;
    char *r = malloc(n);
    snprintf(r, n, "%s|%s", t, u);
    free(t);
    free(u);
    return r;
}

static int run(st_sim *s, long n) {
    st_error e = {0};
    st_status rc = st_sim_step(s, n, NULL, &e);
    if (rc) fprintf(stderr, "step: %s\n", e.message);
    return rc;
}

/* ----- same seed, different seeds ------------------------------------------------ */

static void test_seeds(void) {
    st_sim *a = preset("paper-fill", 1, NULL), *b = preset("paper-fill", 1, NULL), *c = preset("paper-fill", 2, NULL);
    char *a0 = dump_cells(a), *c0 = dump_cells(c);
    CHECK(strcmp(a0, c0) != 0, "different seeds: different initial ages already");
    free(a0);
    free(c0);
    run(a, 2000);
    run(b, 2000);
    run(c, 2000);
    char *da = dump_cells(a), *db = dump_cells(b), *dc = dump_cells(c);
    CHECK(st_sim_ncells(a) > 150, "paper-fill grew in 2000 steps (%d cells)", st_sim_ncells(a));
    CHECK(strcmp(da, db) == 0, "same seed twice: identical cell dumps after 2000 steps (%zu bytes)", strlen(da));
    CHECK(strcmp(da, dc) != 0, "seed 1 and seed 2 differ after 2000 steps");
    char *sa = dump_stats(a), *sb = dump_stats(b);
    CHECK(strcmp(sa, sb) == 0, "same seed twice: identical statistics series and height histogram");
    free(sa);
    free(sb);
    CHECK(st_sim_seed(a) == 1 && st_sim_seed(c) == 2, "st_sim_seed reports the seed used");
    free(da);
    free(db);
    free(dc);
    st_sim_free(a);
    st_sim_free(b);
    st_sim_free(c);
    /* The scene's own seed when seed < 0. */
    json_t *sc = st_scene_preset("paper-fill");
    json_object_set_new(sc, "seed", json_integer(2));
    st_error e = {0};
    a = st_sim_new(sc, -1, &e);
    c = preset("paper-fill", 2, NULL);
    json_decref(sc);
    run(a, 200);
    run(c, 200);
    da = dump_cells(a);
    dc = dump_cells(c);
    CHECK(strcmp(da, dc) == 0 && st_sim_seed(a) == 2, "seed -1 keeps the scene's seed (2) = explicit seed 2");
    free(da);
    free(dc);
    st_sim_free(a);
    st_sim_free(c);
}

/* ----- no shared state: interleaved simulations ------------------------------------ */

static void test_independent(void) {
    st_sim *a = preset("paper-fill", 7, NULL), *b = preset("paper-fill", 8, NULL), *ref = preset("paper-fill", 7, NULL);
    for (int k = 0; k < 40; k++) {
        run(a, 25);
        run(b, 25);
    }
    run(ref, 1000);
    char *da = dump_cells(a), *dr = dump_cells(ref);
    CHECK(strcmp(da, dr) == 0, "interleaving with another simulation changes nothing (no global state)");
    free(da);
    free(dr);
    st_sim_free(a);
    st_sim_free(b);
    st_sim_free(ref);
}

/* ----- snapshot / restore ------------------------------------------------------------ */

static st_sim *restore(json_t *snap, int through_text) {
    st_error e = {0};
    st_sim *r;
    if (through_text) {
        char *txt = json_dumps(snap, JSON_REAL_PRECISION(17));
        json_error_t je;
        json_t *back = json_loads(txt, 0, &je);
        free(txt);
        r = st_sim_from_snapshot(back, NULL, &e);
        json_decref(back);
    } else {
        r = st_sim_from_snapshot(snap, NULL, &e);
    }
    if (!r) fprintf(stderr, "restore failed: %s (%s)\n", e.message, e.field);
    return r;
}

static void snapshot_case(const char *what, const char *name, const char *overrides, long before, long after, int text) {
    st_sim *full = preset(name, 3, overrides), *part = preset(name, 3, overrides);
    run(full, before + after);
    run(part, before);
    json_t *snap = st_sim_snapshot(part);
    /* The snapshot itself restores to the same state: snapshot(restore(snap)) == snap. */
    st_sim *r = restore(snap, text);
    if (!r) {
        CHECK(0, "%s: restore", what);
        json_decref(snap);
        st_sim_free(full);
        st_sim_free(part);
        return;
    }
    json_t *snap2 = st_sim_snapshot(r);
    char *s1 = json_dumps(snap, DUMPF), *s2 = json_dumps(snap2, DUMPF);
    CHECK(strcmp(s1, s2) == 0, "%s: snapshot of the restored simulation = the snapshot", what);
    free(s1);
    free(s2);
    json_decref(snap2);
    CHECK(st_sim_time(r) == st_sim_time(part) && st_sim_steps(r) == st_sim_steps(part) && st_sim_phase(r) == st_sim_phase(part),
          "%s: time, steps and phase restored (t %.6f, phase %s)", what, st_sim_time(r), st_sim_phase_name(r));
    run(r, after);
    run(part, after);
    char *df = dump_cells(full), *dr = dump_cells(r), *dp = dump_cells(part);
    CHECK(strcmp(df, dr) == 0, "%s: restored run = never stopped (cell dump, %d cells)", what, st_sim_ncells(r));
    CHECK(strcmp(df, dp) == 0, "%s: taking a snapshot does not disturb the running simulation", what);
    char *sf = dump_stats(full), *sr = dump_stats(r);
    CHECK(strcmp(sf, sr) == 0, "%s: restored statistics series and heights = never stopped", what);
    json_t *lf = st_sim_stats_latest(full), *lr = st_sim_stats_latest(r);
    CHECK(json_equal(json_object_get(lf, "deaths_total"), json_object_get(lr, "deaths_total")) &&
              json_equal(json_object_get(lf, "births_total"), json_object_get(lr, "births_total")),
          "%s: death and birth totals continue", what);
    json_decref(lf);
    json_decref(lr);
    free(sf);
    free(sr);
    free(df);
    free(dr);
    free(dp);
    json_decref(snap);
    st_sim_free(r);
    st_sim_free(full);
    st_sim_free(part);
}

static void test_snapshots(void) {
    snapshot_case("paper-fill mid-run (in memory)", "paper-fill", NULL, 1000, 1000, 0);
    snapshot_case("paper-fill mid-run (JSON text, 17 digits)", "paper-fill", NULL, 1000, 1000, 1);
    snapshot_case("paper-fill at t = 0", "paper-fill", NULL, 0, 500, 1);
    const char *short_base =
        "{'phases': [{'name': 'fill', 'hours': 10, 'set': {'pin_prolif': true}},"
        " {'name': 'release', 'hours': 10, 'set': {'pin_prolif': false}}]}";
    snapshot_case("paper-base fill 10 h: snapshot at 5 h, run across the release", "paper-base", short_base, 600, 1800, 1);
    snapshot_case("paper-base: snapshot exactly at the phase boundary (10 h)", "paper-base", short_base, 1200, 600, 1);
    snapshot_case("paper-base: snapshot after the release (15 h)", "paper-base", short_base, 1800, 600, 0);
    snapshot_case("paper-rotational (rotation, release at 10 h)", "paper-rotational", short_base, 1000, 800, 1);
    {
        /* The release really switches the pin off: the phase is 'release' after
         * 10 h and proliferative cells leave z = 0 .. jiggle. */
        st_sim *s = preset("paper-base", 3, short_base);
        run(s, 1199);
        CHECK(st_sim_phase(s) == 0, "phase 0 before 10 h");
        run(s, 1);
        CHECK(st_sim_phase(s) == 1 && !strcmp(st_sim_phase_name(s), "release"), "phase 'release' from t = 10 h (t = %.9f)",
              st_sim_time(s));
        CHECK(st_sim_finished(s) == 0 && fabs(st_sim_end_time(s) - 20) < 1e-9, "protocol ends at 20 h");
        run(s, 100000);
        CHECK(st_sim_finished(s) && st_sim_steps(s) == 2400, "protocol stops at its end (%ld steps)", st_sim_steps(s));
        st_sim_free(s);
    }
    /* A corrupted snapshot is refused with a field. */
    {
        st_sim *s = preset("paper-fill", 3, NULL);
        run(s, 10);
        json_t *snap = st_sim_snapshot(s);
        json_t *c = json_object_get(snap, "cells");
        json_array_remove(json_object_get(c, "x"), 0);
        st_error e = {0};
        st_sim *r = st_sim_from_snapshot(snap, NULL, &e);
        CHECK(!r && e.code == ST_ERR_INVALID && !strcmp(e.field, "cells.x"), "snapshot with a short x column refused (field '%s')",
              e.field);
        st_sim_free(r);
        json_decref(snap);
        snap = st_sim_snapshot(s);
        json_object_set_new(snap, "format", json_string("other"));
        memset(&e, 0, sizeof e);
        r = st_sim_from_snapshot(snap, NULL, &e);
        CHECK(!r && !strcmp(e.field, "snapshot.format"), "foreign document refused (field '%s')", e.field);
        json_decref(snap);
        st_sim_free(s);
    }
    /* Tampered values are refused naming the field, not coerced. */
    {
        st_sim *s = preset("paper-fill", 3, NULL);
        run(s, 400); /* dividing pairs exist: sibling links to break */
        static const struct {
            const char *col; /* a cells column (cell 0 unless a pair's cell), or a top-level key */
            const char *json;
            const char *field;
        } T[] = {
            {"type", "\"foo\"", "cells.type"},       {"type", "7", "cells.type"},
            {"id", "-3", "cells.id"},                 {"id", "=1", "cells.id"}, /* =1: cell 1's id */
            {"attached", "2", "cells.attached"},      {"sibling_index", "1000000", "cells.sibling_index"},
            {"sibling_index", "-5", "cells.sibling_index"}, {"sibling_index", "=0", "cells.sibling_index"},
            {"sibling_index", "=p", "cells.sibling_index"}, /* one side of a pair's link: not mutual */
            {".steps", "-5", "steps"},                {".k_dt", "-1", "k_dt"},
            {".next_id", "0", "next_id"},             {".rng.type", "\"taus\"", "rng.type"},
            {"age", "-100", "cells.age"},             {"g1", "-50", "cells.g1"},
            {"x", "1e300", "cells.x"},                {".k_dt", "\"x\"", "k_dt"},
            {".t", "1.0", "t"}, /* the exact clock t_dt0 + k_dt dt says otherwise */
            {".counters", "5", "counters"},           {".stats", "null", "stats"},
            {".phase", "\"0\"", "phase"},
        };
        int pair = -1;
        for (int i = 0; i < s->n && pair < 0; i++)
            if (s->sib[i] > i) pair = i;
        CHECK(pair >= 0, "a dividing pair to tamper with");
        for (size_t k = 0; k < sizeof T / sizeof T[0]; k++) {
            json_t *snap = st_sim_snapshot(s), *c = json_object_get(snap, "cells");
            json_t *v = json_loads(T[k].json, JSON_DECODE_ANY, NULL);
            if (T[k].json[0] == '=') { /* another cell's value, or a self link */
                json_decref(v);
                v = T[k].json[1] == '1' ? json_copy(json_array_get(json_object_get(c, T[k].col), 1))
                    : T[k].json[1] == '0' ? json_integer(0) : json_integer(-1);
            }
            int at = T[k].json[0] == '=' && T[k].json[1] == 'p' ? pair : 0;
            if (T[k].col[0] == '.') {
                if (!strcmp(T[k].col, ".rng.type")) json_object_set_new(json_object_get(snap, "rng"), "type", v);
                else json_object_set_new(snap, T[k].col + 1, v);
            } else
                json_array_set_new(json_object_get(c, T[k].col), (size_t)at, v);
            st_error e = {0};
            st_sim *r = st_sim_from_snapshot(snap, NULL, &e);
            CHECK(!r && e.code == ST_ERR_INVALID && !strcmp(e.field, T[k].field),
                  "snapshot with %s[%d] = %s refused naming '%s' (got '%s': %s)", T[k].col, at, T[k].json, T[k].field,
                  e.field, e.message);
            st_sim_free(r);
            json_decref(snap);
        }
        json_t *snap = st_sim_snapshot(s);
        st_error e = {0};
        st_sim *r = st_sim_from_snapshot(snap, NULL, &e);
        CHECK(r != NULL, "the untouched snapshot restores (%s)", e.message);
        st_sim_free(r);
        /* The statistics' sample rows (a fuzzer's find: a short row made its counts NaN, which the stats
         * converted to integers, undefined behaviour): each tampered row refused naming it. */
        {
            json_t *rows = json_object_get(json_object_get(snap, "stats"), "samples");
            const size_t last = json_array_size(rows) - 1;
            CHECK(json_array_size(rows) >= 1, "a snapshot with samples to tamper with (%zu)", json_array_size(rows));
            static const struct {
                int k;            /* field index, -1: the whole row, -2: drop the last two fields */
                const char *json; /* its new value */
            } R[] = {{-1, "5"}, {-2, ""}, {1, "-1"}, {1, "2.5"}, {15, "null"}, {2, "\"x\""}, {0, "1e9"}, {0, "-1"}};
            for (size_t q = 0; q < sizeof R / sizeof R[0]; q++) {
                json_t *t = json_deep_copy(snap), *tr = json_object_get(json_object_get(t, "stats"), "samples");
                json_t *row = json_array_get(tr, last);
                if (R[q].k == -1) json_array_set_new(tr, last, json_integer(5));
                else if (R[q].k == -2) {
                    json_array_remove(row, json_array_size(row) - 1);
                    json_array_remove(row, json_array_size(row) - 1);
                } else
                    json_array_set_new(row, (size_t)R[q].k, json_loads(R[q].json, JSON_DECODE_ANY, NULL));
                char want[48];
                snprintf(want, sizeof want, "stats.samples[%zu]", last);
                memset(&e, 0, sizeof e);
                r = st_sim_from_snapshot(t, NULL, &e);
                CHECK(!r && e.code == ST_ERR_INVALID && !strcmp(e.field, want),
                      "a sample row with field %d = %s refused naming '%s' (got '%s': %s)", R[q].k, R[q].json, want,
                      e.field, e.message);
                st_sim_free(r);
                json_decref(t);
            }
            /* The heights at the end of M and their histogram: every height counted once, counts whole. */
            static const struct {
                const char *key, *json, *field;
            } H[] = {{"height_under", "-1", "stats.height_under"},  {"height_over", "0.5", "stats.height_over"},
                     {"height_hist", "[]", "stats.height_hist"},     {"height_hist", "=+1", "stats.height_hist"},
                     {"height_z", "[\"x\"]", "stats.height_z"},   {"height_t", "[1, 2, 3]", "stats.height_z"}};
            for (size_t q = 0; q < sizeof H / sizeof H[0]; q++) {
                json_t *t = json_deep_copy(snap), *st = json_object_get(t, "stats");
                if (!strcmp(H[q].json, "=+1")) { /* one more in the first bin than heights listed */
                    json_t *b = json_object_get(st, H[q].key);
                    json_array_set_new(b, 0, json_real(json_number_value(json_array_get(b, 0)) + 1));
                } else if (!strcmp(H[q].key, "height_z")) { /* one height, not a number, at t = 0 */
                    json_object_set_new(st, "height_z", json_loads(H[q].json, 0, NULL));
                    json_object_set_new(st, "height_t", json_pack("[f]", 0.0));
                } else
                    json_object_set_new(st, H[q].key, json_loads(H[q].json, JSON_DECODE_ANY, NULL));
                memset(&e, 0, sizeof e);
                r = st_sim_from_snapshot(t, NULL, &e);
                CHECK(!r && e.code == ST_ERR_INVALID && !strcmp(e.field, H[q].field),
                      "stats.%s = %s refused naming '%s' (got '%s': %s)", H[q].key, H[q].json, H[q].field, e.field,
                      e.message);
                st_sim_free(r);
                json_decref(t);
            }
            /* The RNG's state: mt19937's words are 32 bits and its index 0..624 (a fuzzer's find: a word
             * with high bits made gsl_rng_uniform return 3e9, and a cell's G1 1.2e10 h). */
            {
                const char *hex0 = json_string_value(json_object_get(json_object_get(snap, "rng"), "state"));
                const size_t len = strlen(hex0);
                for (int q = 0; q < 2; q++) {
                    char *h = strdup(hex0);
                    if (q == 0) memcpy(h + 8, "ff", 2); /* word 0's fifth byte (little-endian: its high half) */
                    else memcpy(h + len - 16, "e8030000", 8); /* mti = 1000 */
                    json_t *t = json_deep_copy(snap);
                    json_object_set_new(json_object_get(t, "rng"), "state", json_string(h));
                    memset(&e, 0, sizeof e);
                    r = st_sim_from_snapshot(t, NULL, &e);
                    CHECK(len == 2 * (624 * 8 + 8) && !r && e.code == ST_ERR_INVALID && !strcmp(e.field, "rng.state"),
                          "an mt19937 state with %s refused naming 'rng.state' (got '%s': %s)",
                          q ? "index 1000" : "a 64-bit word", e.field, e.message);
                    st_sim_free(r);
                    json_decref(t);
                    free(h);
                }
            }
            /* An older snapshot's row, without stability_margin_est, restores (NaN: not recorded). */
            json_t *t = json_deep_copy(snap), *tr = json_object_get(json_object_get(t, "stats"), "samples");
            json_array_remove(json_array_get(tr, last), json_array_size(json_array_get(tr, last)) - 1);
            memset(&e, 0, sizeof e);
            r = st_sim_from_snapshot(t, NULL, &e);
            json_t *js = r ? st_sim_stats_json(r, -INFINITY) : NULL;
            CHECK(r && js, "a row of an older snapshot (18 fields) restores (%s)", e.message);
            st_sim_free(r);
            json_decref(js);
            json_decref(t);
        }
        /* An older build's seed 0 (GSL's 4357) is taken as 4357, the same run. */
        json_t *sc0 = json_object_get(snap, "scene");
        json_object_set_new(sc0, "seed", json_integer(0));
        memset(&e, 0, sizeof e);
        r = st_sim_from_snapshot(snap, NULL, &e);
        CHECK(r != NULL && r->seed == 4357 &&
                  json_integer_value(json_object_get(json_object_get(snap, "scene"), "seed")) == 0,
              "a snapshot with seed 0 restores as 4357, the document untouched (%s)", e.message);
        st_sim_free(r);
        json_decref(snap);
        st_sim_free(s);
    }
}

/* ----- a 100 h pinned fill --------------------------------------------------------------- */

static void test_fill_100h(void) {
    st_sim *s = preset("paper-fill", 1, NULL);
    st_error e = {0};
    st_status rc = st_sim_run_until(s, 100, &e);
    json_t *l = st_sim_stats_latest(s);
    long long ap = json_integer_value(json_object_get(l, "attached_prolif"));
    long long pr = json_integer_value(json_object_get(l, "prolif"));
    long long n = json_integer_value(json_object_get(l, "cells"));
    CHECK(rc == ST_OK && fabs(st_sim_time(s) - 100) < 1e-6, "100 h fill runs (t = %.6f, %s)", st_sim_time(s), e.message);
    CHECK(ap == 100 && pr == 100, "100 h pinned fill keeps 100 attached proliferative cells (%lld of %lld prolif)", ap, pr);
    /* Growth is bounded: at most 100 divisions per 13 h and every daughter is differentiated. */
    long long births = json_integer_value(json_object_get(l, "births_total"));
    long long deaths = json_integer_value(json_object_get(l, "deaths_total"));
    CHECK(n == 100 + births - deaths && births > 100 * 100 / 17 - 100 && births <= 100 * (100 / 13 + 1),
          "cell balance: %lld cells = 100 + %lld births - %lld deaths; births within the cycle bounds", n, births, deaths);
    /* The pin: every proliferative cell still at its initial z = 0. */
    int pinned = 1;
    for (int i = 0; i < s->n; i++)
        if (s->type[i] == 0) pinned &= s->pos[3 * i + 2] == 0;
    CHECK(pinned, "all proliferative cells at z = 0 after 100 h");
    int fin = 1;
    for (int i = 0; i < 3 * s->n; i++) fin &= isfinite(s->pos[i]);
    CHECK(fin, "all positions finite");
    json_decref(l);
    st_sim_free(s);
}

int main(void) {
    test_seeds();
    test_independent();
    test_snapshots();
    test_fill_100h();
    return CHECK_DONE();
}
