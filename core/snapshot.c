/* snapshot.c -- the cell dump, and snapshots that continue bit-identically.
 *
 * Doubles are written by jansson with 17 significant digits and read back by
 * strtod, so every value round-trips exactly. The snapshot keeps the cells in
 * array order (force sums depend on it), the RNG state, counters and all
 * accumulated statistics. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

#define SNAP_FORMAT "stratum-snapshot"
#define SNAP_VERSION 1

static json_t *jreal(double x) { return isfinite(x) ? json_real(x) : json_null(); }
static double jget(json_t *v) { return json_is_number(v) ? json_number_value(v) : NAN; }

json_t *st_sim_cells_json(const st_sim *s) {
    json_t *cells = json_array();
    for (int i = 0; i < s->n; i++) {
        const double *r = s->pos + 3 * i;
        json_t *c = json_pack("{s:I, s:s, s:o, s:o, s:o, s:o, s:b}", "id", (json_int_t)s->id[i], "type",
                              s->type[i] ? "diff" : "prolif", "x", jreal(r[0]), "y", jreal(r[1]), "z", jreal(r[2]),
                              "age", jreal(s->age[i]), "attached", s->attached[i]);
        if (s->type[i] == 0) json_object_set_new(c, "g1", jreal(s->g1[i]));
        if (s->sib[i] >= 0) json_object_set_new(c, "sibling", json_integer(s->id[s->sib[i]]));
        json_array_append_new(cells, c);
    }
    return json_pack("{s:o, s:o}", "t", jreal(s->t), "cells", cells);
}

static json_t *darray(const double *a, int n, int stride) {
    json_t *j = json_array();
    for (int i = 0; i < n; i++) json_array_append_new(j, jreal(a[(size_t)i * stride]));
    return j;
}

static const char HEX[] = "0123456789abcdef";

json_t *st_sim_snapshot(const st_sim *s) {
    int n = s->n;
    json_t *c = json_object();
    json_t *id = json_array(), *type = json_array(), *att = json_array(), *sib = json_array();
    for (int i = 0; i < n; i++) {
        json_array_append_new(id, json_integer(s->id[i]));
        json_array_append_new(type, json_integer(s->type[i]));
        json_array_append_new(att, json_integer(s->attached[i]));
        json_array_append_new(sib, json_integer(s->sib[i]));
    }
    json_object_set_new(c, "id", id);
    json_object_set_new(c, "type", type);
    json_object_set_new(c, "x", darray(s->pos, n, 3));
    json_object_set_new(c, "y", darray(s->pos + 1, n, 3));
    json_object_set_new(c, "z", darray(s->pos + 2, n, 3));
    json_object_set_new(c, "vx", darray(s->vel, n, 3));
    json_object_set_new(c, "vy", darray(s->vel + 1, n, 3));
    json_object_set_new(c, "vz", darray(s->vel + 2, n, 3));
    json_object_set_new(c, "age", darray(s->age, n, 1));
    json_object_set_new(c, "g1", darray(s->g1, n, 1));
    json_object_set_new(c, "attached", att);
    json_object_set_new(c, "anchor_x", darray(s->anchor, n, 2));
    json_object_set_new(c, "anchor_y", darray(s->anchor + 1, n, 2));
    json_object_set_new(c, "sibling_index", sib);

    size_t rs = gsl_rng_size(s->rng);
    const unsigned char *st = gsl_rng_state(s->rng);
    char *hex = malloc(2 * rs + 1);
    if (!hex) {
        json_decref(c);
        return NULL;
    }
    for (size_t k = 0; k < rs; k++) {
        hex[2 * k] = HEX[st[k] >> 4];
        hex[2 * k + 1] = HEX[st[k] & 15];
    }
    hex[2 * rs] = 0;

    json_t *samples = json_array();
    for (int i = 0; i < s->nsamples; i++) json_array_append_new(samples, darray(&s->samples[i].t, ST_NSAMPLE_FIELDS - 1, 1));
    json_t *hist = json_array();
    for (size_t b = 0; b < s->height_hist->n; b++) json_array_append_new(hist, json_real(s->height_hist->bin[b]));
    json_t *stats = json_pack("{s:o, s:o, s:o, s:o, s:f, s:f, s:f}", "samples", samples, "height_t",
                              darray(s->height_t, s->nheights, 1), "height_z", darray(s->height_z, s->nheights, 1),
                              "height_hist", hist, "height_under", s->height_under, "height_over", s->height_over,
                              "next_sample", s->next_sample);
    json_t *counters = json_pack("{s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I}", "npairs", (json_int_t)s->npairs,
                                 "nevals", (json_int_t)s->nevals, "clamps", (json_int_t)s->clamps, "zero_dist",
                                 (json_int_t)s->zero_dist, "rejected", (json_int_t)s->rejected, "accepted",
                                 (json_int_t)s->accepted, "deaths_total", (json_int_t)s->deaths_total,
                                 "deaths_interval", (json_int_t)s->deaths_interval, "births_total",
                                 (json_int_t)s->births_total);
    json_t *snap = json_pack("{s:s, s:i, s:s, s:O, s:I, s:f, s:I, s:f, s:I, s:i, s:I, s:f, s:{s:s, s:s}, s:o, s:o, s:o}",
                             "format", SNAP_FORMAT, "version", SNAP_VERSION, "stratum", ST_VERSION, "scene",
                             s->scene, "seed", (json_int_t)s->seed, "t", s->t, "steps", (json_int_t)s->steps,
                             "t_dt0", s->t_dt0, "k_dt", (json_int_t)s->k_dt,
                             "phase", s->phase, "next_id", (json_int_t)s->next_id, "integ_h", s->integ_h, "rng",
                             "type", gsl_rng_name(s->rng), "state", hex, "counters", counters, "stats", stats,
                             "cells", c);
    free(hex);
    return snap;
}

/* ----- restore ------------------------------------------------------------- */

static int cmp_ll(const void *a, const void *b) {
    long long x = *(const long long *)a, y = *(const long long *)b;
    return (x > y) - (x < y);
}

static st_status bad(st_error *err, const char *field, const char *what) {
    return st_error_set(err, ST_ERR_INVALID, field, "snapshot: '%s' %s", field, what);
}

/* GSL's mt19937 state (its mt.c: unsigned long mt[624]; int mti): words of
 * 32 bits and an index 0 .. 624. Other words make gsl_rng_uniform return
 * values beyond [0, 1), another index reads beyond the state (a fuzzer's
 * find). Where the layout differs (another ABI), only the length was checked. */
typedef struct {
    unsigned long mt[624];
    int mti;
} mt_layout;

static int mt_state_ok(const unsigned char *st, size_t rs) {
    if (rs != sizeof(mt_layout)) return 1;
    mt_layout m;
    memcpy(&m, st, sizeof m);
    for (int k = 0; k < 624; k++)
        if (m.mt[k] > 0xffffffffUL) return 0;
    return m.mti >= 0 && m.mti <= 624;
}

/* A whole number >= 0 that a double holds exactly. */
static int whole(double x) { return x >= 0 && x <= 9007199254740992.0 && x == floor(x); }

/* A sample row of the stats: the fields of st_sample from t on, as the
 * snapshot writes them (an older snapshot's rows lack the last,
 * stability_margin_est: NaN, not recorded). Counts are whole numbers >= 0,
 * t is >= 0, after the previous row's and not after the snapshot's t; the
 * other fields are numbers or null (not finite when written). */
static st_status sample_row(json_t *row, double *v, double tprev, double tnow, int i, st_error *err) {
    enum { N = ST_NSAMPLE_FIELDS - 1 };
    char f[48];
    snprintf(f, sizeof f, "stats.samples[%d]", i);
    const size_t m = json_array_size(row);
    if (!json_is_array(row) || m < N - 1 || m > N) return bad(err, f, "must be an array of 19 numbers (18 in older snapshots)");
    for (int k = 0; k < N; k++) {
        json_t *x = json_array_get(row, (size_t)k);
        const int count = (k >= 1 && k <= 6) || (k >= 14 && k <= 17);
        if (x && !json_is_number(x) && !(json_is_null(x) && k > 0 && !count))
            return bad(err, f, "holds a value that is not a number");
        v[k] = jget(x);
        if (count && !whole(v[k]))
            return bad(err, f, "holds a count that is not a whole number >= 0");
    }
    if (!(v[0] >= 0) || !(v[0] > tprev) || !(v[0] <= tnow + 1e-9 * (1 + fabs(tnow))))
        return bad(err, f, "has a time t that is not >= 0, after the previous sample's and not after the snapshot's");
    return ST_OK;
}

static st_status read_darray(json_t *o, const char *key, double *dst, int n, int stride, int finite, st_error *err) {
    json_t *a = json_object_get(o, key);
    char f[64];
    snprintf(f, sizeof f, "cells.%s", key);
    if (!json_is_array(a) || (int)json_array_size(a) != n) return bad(err, f, "must be an array with one value per cell");
    for (int i = 0; i < n; i++) {
        double x = jget(json_array_get(a, (size_t)i));
        if (finite && !isfinite(x)) return bad(err, f, "holds a value that is not a finite number");
        dst[(size_t)i * stride] = isfinite(x) ? x : 0;
    }
    return ST_OK;
}

st_sim *st_sim_from_snapshot(json_t *snap, json_t *overrides, st_error *err) {
    return st_sim_from_snapshot_capped(snap, overrides, 0, err);
}

st_sim *st_sim_from_snapshot_capped(json_t *snap, json_t *overrides, int max_cells, st_error *err) {
    if (!json_is_object(snap)) {
        st_error_set(err, ST_ERR_INVALID, "snapshot", "the snapshot must be a JSON object");
        return NULL;
    }
    json_t *fmt = json_object_get(snap, "format");
    if (!json_is_string(fmt) || strcmp(json_string_value(fmt), SNAP_FORMAT)) {
        st_error_set(err, ST_ERR_INVALID, "snapshot.format", "not a Stratum snapshot (format must be \"%s\")", SNAP_FORMAT);
        return NULL;
    }
    if (json_integer_value(json_object_get(snap, "version")) != SNAP_VERSION) {
        st_error_set(err, ST_ERR_INVALID, "snapshot.version", "unsupported snapshot version (this build reads %d)", SNAP_VERSION);
        return NULL;
    }
    json_t *scene = json_object_get(snap, "scene");
    json_t *sd0 = json_object_get(scene, "seed"), *scene_own = NULL;
    if (json_is_object(scene) && json_is_integer(sd0) && json_integer_value(sd0) == 0) {
        /* an older build's seed 0, which GSL's mt19937 ran as 4357: the same run */
        scene = scene_own = json_deep_copy(scene);
        if (scene_own) json_object_set_new(scene_own, "seed", json_integer(4357));
    }
    st_sim *s = st_sim_calloc();
    if (!s) {
        json_decref(scene_own);
        st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
        return NULL;
    }
    s->rng = gsl_rng_alloc(gsl_rng_mt19937);
    json_t *cells = json_object_get(snap, "cells");
    json_t *ids = json_object_get(cells, "id");
    int n = json_is_array(ids) ? (int)json_array_size(ids) : -1;
    if (!s->rng) {
        st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
        goto fail;
    }
    {
        st_error e = {0};
        st_status crc = st_sim_configure_(s, scene, -1, &e); /* (it keeps a copy of the scene) */
        json_decref(scene_own);
        scene_own = NULL;
        if (crc) {
            char f[200];
            snprintf(f, sizeof f, "snapshot.scene%s%s", e.field[0] ? "." : "", e.field);
            st_error_set(err, e.code, f, "snapshot scene: %s", e.message);
            goto fail;
        }
    }
    int phase = (int)json_integer_value(json_object_get(snap, "phase"));
    if (!json_is_integer(json_object_get(snap, "phase")) || phase < 0 || phase >= s->nphases) {
        bad(err, "phase", "is out of range");
        goto fail;
    }
    s->phase = phase;
    s->P = &s->phases[phase].p;
    st_sim_derive(s);
    if (n < 0) {
        bad(err, "cells.id", "must be an array");
        goto fail;
    }
    if (st_cells_reserve(s, n + 64) || st_stats_init(s)) {
        st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
        goto fail;
    }
    s->n = n;
    if (read_darray(cells, "x", s->pos, n, 3, 1, err) || read_darray(cells, "y", s->pos + 1, n, 3, 1, err) ||
        read_darray(cells, "z", s->pos + 2, n, 3, 1, err) || read_darray(cells, "vx", s->vel, n, 3, 0, err) ||
        read_darray(cells, "vy", s->vel + 1, n, 3, 0, err) || read_darray(cells, "vz", s->vel + 2, n, 3, 0, err) ||
        read_darray(cells, "age", s->age, n, 1, 1, err) || read_darray(cells, "g1", s->g1, n, 1, 1, err) ||
        read_darray(cells, "anchor_x", s->anchor, n, 2, 1, err) || read_darray(cells, "anchor_y", s->anchor + 1, n, 2, 1, err))
        goto fail;
    for (int i = 0; i < n; i++) { /* the ranges a scene's cells.list allows */
        const double *r = s->pos + 3 * i;
        if (!(fabs(r[0]) <= 1e6 && fabs(r[1]) <= 1e6 && fabs(r[2]) <= 1e6)) {
            bad(err, fabs(r[0]) > 1e6 ? "cells.x" : fabs(r[1]) > 1e6 ? "cells.y" : "cells.z",
                "holds a position beyond +-1e6 CD");
            goto fail;
        }
        if (!(s->age[i] >= 0 && s->age[i] <= 1e9) || !(s->g1[i] >= 0 && s->g1[i] <= 1e9)) {
            bad(err, !(s->age[i] >= 0 && s->age[i] <= 1e9) ? "cells.age" : "cells.g1", "holds a value outside [0, 1e9] h");
            goto fail;
        }
    }
    json_t *type = json_object_get(cells, "type"), *att = json_object_get(cells, "attached"),
           *sib = json_object_get(cells, "sibling_index");
    if (json_array_size(type) != (size_t)n || json_array_size(att) != (size_t)n || json_array_size(sib) != (size_t)n) {
        bad(err, "cells", "has columns of different lengths");
        goto fail;
    }
    /* Every column checked, not coerced: a tampered value is named, not run. */
    for (int i = 0; i < n; i++) {
        json_t *vi = json_array_get(ids, (size_t)i), *vt = json_array_get(type, (size_t)i),
               *va = json_array_get(att, (size_t)i), *vs = json_array_get(sib, (size_t)i);
        if (!json_is_integer(vi) || json_integer_value(vi) < 0) {
            bad(err, "cells.id", "holds a value that is not a non-negative integer");
            goto fail;
        }
        if (!json_is_integer(vt) || (json_integer_value(vt) != 0 && json_integer_value(vt) != 1)) {
            bad(err, "cells.type", "holds a value that is not 0 (proliferative) or 1 (differentiated)");
            goto fail;
        }
        if (!(json_is_boolean(va) || (json_is_integer(va) && (json_integer_value(va) == 0 || json_integer_value(va) == 1)))) {
            bad(err, "cells.attached", "holds a value that is not 0 or 1");
            goto fail;
        }
        json_int_t j = json_integer_value(vs);
        if (!json_is_integer(vs) || j < -1 || j >= n || j == i) {
            bad(err, "cells.sibling_index", "holds a value that is not -1 or another cell's index");
            goto fail;
        }
        s->id[i] = json_integer_value(vi);
        s->type[i] = json_integer_value(vt) ? 1 : 0;
        s->attached[i] = json_is_boolean(va) ? json_is_true(va) : json_integer_value(va) ? 1 : 0;
        s->sib[i] = (int)j;
    }
    if (n > 1) { /* unique ids: a sorted copy */
        long long *idc = malloc(sizeof(long long) * (size_t)n);
        if (!idc) {
            st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
            goto fail;
        }
        memcpy(idc, s->id, sizeof(long long) * (size_t)n);
        qsort(idc, (size_t)n, sizeof *idc, cmp_ll);
        int dup = 0;
        for (int i = 1; i < n && !dup; i++) dup = idc[i] == idc[i - 1];
        free(idc);
        if (dup) {
            bad(err, "cells.id", "holds the same id twice");
            goto fail;
        }
    }
    for (int i = 0; i < n; i++)
        if (s->sib[i] >= 0 && s->sib[s->sib[i]] != i) {
            bad(err, "cells.sibling_index", "links are not mutual");
            goto fail;
        }
    s->t = jget(json_object_get(snap, "t"));
    s->steps = (long)json_integer_value(json_object_get(snap, "steps"));
    s->t_dt0 = jget(json_object_get(snap, "t_dt0"));
    s->k_dt = (long)json_integer_value(json_object_get(snap, "k_dt"));
    if (!isfinite(s->t_dt0)) { /* older snapshot: restart the exact clock here */
        s->t_dt0 = jget(json_object_get(snap, "t"));
        s->k_dt = 0;
    } else if (!json_is_integer(json_object_get(snap, "k_dt")) || s->k_dt < 0) {
        bad(err, "k_dt", "must be a non-negative integer (the steps since t_dt0)");
        goto fail;
    } else {
        double tc = s->t_dt0 + (double)s->k_dt * s->P->dt, t = jget(json_object_get(snap, "t"));
        if (!(fabs(tc - t) <= 1e-9 * (1 + fabs(t)))) {
            st_error_set(err, ST_ERR_INVALID, "t",
                         "snapshot: 't' = %.17g disagrees with t_dt0 + k_dt dt = %.17g (the exact clock)", t, tc);
            goto fail;
        }
    }
    s->next_id = json_integer_value(json_object_get(snap, "next_id"));
    s->integ_h = jget(json_object_get(snap, "integ_h"));
    if (!isfinite(s->t) || s->t < 0) {
        bad(err, "t", "must be a non-negative number");
        goto fail;
    }
    if (!json_is_integer(json_object_get(snap, "steps")) || s->steps < 0) {
        bad(err, "steps", "must be a non-negative integer");
        goto fail;
    }
    {
        long long maxid = -1;
        for (int i = 0; i < n; i++)
            if (s->id[i] > maxid) maxid = s->id[i];
        if (!json_is_integer(json_object_get(snap, "next_id")) || s->next_id <= maxid) {
            bad(err, "next_id", "must be an integer above every cell's id");
            goto fail;
        }
    }
    {
        const char *rt = json_string_value(json_object_get(json_object_get(snap, "rng"), "type"));
        if (!rt || strcmp(rt, gsl_rng_name(s->rng))) {
            st_error_set(err, ST_ERR_INVALID, "rng.type", "snapshot: 'rng.type' must be \"%s\"", gsl_rng_name(s->rng));
            goto fail;
        }
    }
    if (!isfinite(s->integ_h)) s->integ_h = 0;
    json_t *rng = json_object_get(snap, "rng");
    const char *hex = json_string_value(json_object_get(rng, "state"));
    size_t rs = gsl_rng_size(s->rng);
    if (!hex || strlen(hex) != 2 * rs) {
        bad(err, "rng.state", "is missing or has the wrong length");
        goto fail;
    }
    unsigned char *st = gsl_rng_state(s->rng);
    for (size_t k = 0; k < rs; k++) {
        const char *a = strchr(HEX, hex[2 * k]), *b = strchr(HEX, hex[2 * k + 1]);
        if (!a || !b || !hex[2 * k] || !hex[2 * k + 1]) {
            bad(err, "rng.state", "is not lower-case hex");
            goto fail;
        }
        st[k] = (unsigned char)(((a - HEX) << 4) | (b - HEX));
    }
    if (!mt_state_ok(st, rs)) {
        bad(err, "rng.state", "is not a state of mt19937 (32-bit words and an index 0..624)");
        goto fail;
    }
    json_t *cn = json_object_get(snap, "counters");
    {
        const char *ck;
        json_t *cv;
        if (!json_is_object(cn)) {
            bad(err, "counters", "must be an object");
            goto fail;
        }
        json_object_foreach(cn, ck, cv) if (!json_is_integer(cv) || json_integer_value(cv) < 0) {
            char f[96];
            snprintf(f, sizeof f, "counters.%s", ck);
            bad(err, f, "must be a non-negative integer");
            goto fail;
        }
    }
    s->npairs = (long)json_integer_value(json_object_get(cn, "npairs"));
    s->nevals = (long)json_integer_value(json_object_get(cn, "nevals"));
    s->clamps = (long)json_integer_value(json_object_get(cn, "clamps"));
    s->zero_dist = (long)json_integer_value(json_object_get(cn, "zero_dist"));
    s->rejected = (long)json_integer_value(json_object_get(cn, "rejected"));
    s->accepted = (long)json_integer_value(json_object_get(cn, "accepted"));
    s->deaths_total = (long)json_integer_value(json_object_get(cn, "deaths_total"));
    s->deaths_interval = (long)json_integer_value(json_object_get(cn, "deaths_interval"));
    s->births_total = (long)json_integer_value(json_object_get(cn, "births_total"));
    json_t *stats = json_object_get(snap, "stats");
    json_t *samples = json_object_get(stats, "samples");
    if (!json_is_object(stats) || !json_is_array(samples)) {
        bad(err, "stats", "must be an object with the samples (an array)");
        goto fail;
    }
    size_t ns = json_array_size(samples);
    s->samples = calloc(ns + 256, sizeof *s->samples);
    if (!s->samples) {
        st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
        goto fail;
    }
    s->samples_cap = (int)ns + 256;
    for (size_t i = 0; i < ns; i++) {
        json_t *row = json_array_get(samples, i);
        double *v = &s->samples[i].t;
        if (sample_row(row, v, i ? s->samples[i - 1].t : -INFINITY, s->t, (int)i, err))
            goto fail;
    }
    s->nsamples = (int)ns;
    json_t *ht = json_object_get(stats, "height_t"), *hz = json_object_get(stats, "height_z");
    if ((ht || hz) && (!json_is_array(ht) || !json_is_array(hz) || json_array_size(ht) != json_array_size(hz))) {
        bad(err, "stats.height_z", "must be an array with one value per entry of stats.height_t");
        goto fail;
    }
    for (size_t i = 0; i < json_array_size(hz); i++) {
        const double tz = jget(json_array_get(ht, i)), z = jget(json_array_get(hz, i));
        if (!isfinite(z) || !(tz >= 0 && tz <= s->t + 1e-9 * (1 + fabs(s->t)))) {
            bad(err, isfinite(z) ? "stats.height_t" : "stats.height_z",
                "holds a value that is not a finite number (a height, or a time >= 0 not after the snapshot's)");
            goto fail;
        }
        if (s->nheights == s->heights_cap) {
            int cap = s->heights_cap ? 2 * s->heights_cap : 256;
            double *a = realloc(s->height_t, sizeof(double) * (size_t)cap);
            if (a) s->height_t = a;
            double *b = a ? realloc(s->height_z, sizeof(double) * (size_t)cap) : NULL;
            if (b) s->height_z = b;
            if (!a || !b) {
                st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
                goto fail;
            }
            s->heights_cap = cap;
        }
        s->height_t[s->nheights] = tz;
        s->height_z[s->nheights] = z;
        s->nheights++;
    }
    /* The histogram of those heights: one count per bin, and those under and over its range; every
     * height is counted once. */
    json_t *hist = json_object_get(stats, "height_hist");
    double total = 0;
    if (!json_is_array(hist) || json_array_size(hist) != s->height_hist->n) {
        bad(err, "stats.height_hist", "must be an array of 40 counts");
        goto fail;
    }
    for (size_t b = 0; b < s->height_hist->n; b++) {
        const double c = jget(json_array_get(hist, b));
        if (!whole(c)) {
            bad(err, "stats.height_hist", "holds a count that is not a whole number >= 0");
            goto fail;
        }
        s->height_hist->bin[b] = c;
        total += c;
    }
    s->height_under = jget(json_object_get(stats, "height_under"));
    s->height_over = jget(json_object_get(stats, "height_over"));
    if (!whole(s->height_under) || !whole(s->height_over)) {
        bad(err, whole(s->height_under) ? "stats.height_over" : "stats.height_under", "must be a whole number >= 0");
        goto fail;
    }
    if (total + s->height_under + s->height_over != (double)s->nheights) {
        bad(err, "stats.height_hist", "counts do not add up with height_under and height_over to the heights listed");
        goto fail;
    }
    s->next_sample = jget(json_object_get(stats, "next_sample"));
    if (!isfinite(s->next_sample)) s->next_sample = s->t;
    if (overrides && st_sim_set(s, overrides, err)) goto fail;
    if (max_cells > 0) { /* after the overrides, which may bring limits.max_cells within the bound */
        s->cells_cap = max_cells;
        if (st_phases_cap_cells(s->scene, s->phases, s->nphases, max_cells, err)) goto fail;
        if (s->n > max_cells) {
            st_error_set(err, ST_ERR_INVALID, "cells",
                         "the snapshot holds %d cells, over this host's bound of %d cells per simulation "
                         "(stratumd --max-cells)",
                         s->n, max_cells);
            goto fail;
        }
    }
    if (st_cells_density_check(s, err)) goto fail; /* (after the overrides, which may name the pair forces) */
    return s;
fail:
    json_decref(scene_own); /* (NULL once configured) */
    st_sim_free(s);
    return NULL;
}

/* ----- tiling ------------------------------------------------------------- */

/* Tile t's proliferative cells past M, not in a dividing pair, moved along
 * their cycle by frac(t phi) of its post-M part (st_snapshot_tile). */
static void dephase_tiles(json_t *snap, int k) {
    json_t *c = json_object_get(snap, "cells"), *cyc = json_object_get(json_object_get(snap, "scene"), "cycle");
    json_t *age = json_object_get(c, "age"), *g1 = json_object_get(c, "g1"), *type = json_object_get(c, "type"),
           *sib = json_object_get(c, "sibling_index");
    double m = json_number_value(json_object_get(cyc, "m")), sp = json_number_value(json_object_get(cyc, "s")),
           g2 = json_number_value(json_object_get(cyc, "g2"));
    size_t n = json_array_size(age), per = n / ((size_t)k * k);
    if (!per || json_array_size(g1) != n || json_array_size(type) != n) return;
    for (size_t i = 0; i < n; i++) {
        double a = json_number_value(json_array_get(age, i)), post = json_number_value(json_array_get(g1, i)) + sp + g2;
        if (json_integer_value(json_array_get(type, i)) != 0 || a < m || !(post > 0) ||
            (sib && json_integer_value(json_array_get(sib, i)) >= 0))
            continue;
        double f = fmod(0.6180339887498949 * (double)(i / per), 1.0);
        json_array_set_new(age, i, json_real(m + fmod(a - m + f * post, post)));
    }
}

json_t *st_snapshot_tile(json_t *snap, int k, int dephase, st_error *err) {
    json_t *c0 = json_object_get(snap, "cells"), *ids = json_object_get(c0, "id");
    json_t *dom = json_object_get(json_object_get(snap, "scene"), "domain");
    if (!json_is_object(snap) || !json_is_array(ids) || !json_is_object(dom)) {
        st_error_set(err, ST_ERR_INVALID, "snapshot", "not a Stratum snapshot (cells.id and scene.domain are needed)");
        return NULL;
    }
    if (k < 1 || k > 1000) {
        st_error_set(err, ST_ERR_INVALID, "k", "the tiling factor must be in [1, 1000], got %d", k);
        return NULL;
    }
    json_t *out = json_deep_copy(snap);
    json_t *c = json_object_get(out, "cells");
    json_t *scene = json_object_get(out, "scene");
    dom = json_object_get(scene, "domain");
    double w = json_number_value(json_object_get(dom, "width")), d = json_number_value(json_object_get(dom, "depth"));
    json_object_set_new(dom, "width", json_real(w * k));
    json_object_set_new(dom, "depth", json_real(d * k));
    json_t *lim = json_object_get(scene, "limits");
    if (lim) json_object_set_new(lim, "max_cells", json_integer(10000000));
    size_t n = json_array_size(ids);
    long long maxid = 0;
    for (size_t i = 0; i < n; i++) {
        long long id = json_integer_value(json_array_get(ids, i));
        if (id > maxid) maxid = id;
    }
    const char *key;
    json_t *src;
    json_object_foreach(c0, key, src) {
        if (!json_is_array(src) || json_array_size(src) != n) continue;
        int isx = !strcmp(key, "x") || !strcmp(key, "anchor_x"), isy = !strcmp(key, "y") || !strcmp(key, "anchor_y");
        int isid = !strcmp(key, "id"), issib = !strcmp(key, "sibling_index");
        json_t *dst = json_array();
        for (int ty = 0; ty < k; ty++)
            for (int tx = 0; tx < k; tx++) {
                long tile_no = (long)ty * k + tx;
                for (size_t i = 0; i < n; i++) {
                    json_t *v = json_array_get(src, i);
                    if (isx) json_array_append_new(dst, json_real(json_number_value(v) + tx * w));
                    else if (isy) json_array_append_new(dst, json_real(json_number_value(v) + ty * d));
                    else if (isid) json_array_append_new(dst, json_integer(json_integer_value(v) + tile_no * (maxid + 1)));
                    else if (issib) {
                        json_int_t j = json_integer_value(v);
                        json_array_append_new(dst, json_integer(j >= 0 ? j + tile_no * (json_int_t)n : -1));
                    } else
                        json_array_append_new(dst, json_copy(v));
                }
            }
        json_object_set_new(c, key, dst);
    }
    json_object_set_new(out, "next_id", json_integer((long long)k * k * (maxid + 1)));
    if (dephase && k > 1) dephase_tiles(out, k);
    return out;
}
