/* params.c -- the parameter descriptor table and everything it drives: scene
 * parsing, validation, defaults, `set` overrides and the parameter docs.
 *
 * A scene is JSON. Every leaf a scene may hold is one row below; objects are
 * either groups (always present) or components (built only when named). Any
 * key that is not in the table is rejected with its dotted path. */
#include <math.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

typedef enum { PT_GROUP, PT_COMP, PT_DBL, PT_INT, PT_BOOL, PT_ENUM, PT_INTEGRATOR } ptype;

typedef struct {
    const char *path;    /* dotted path */
    ptype type;
    ptrdiff_t off;       /* offset in st_params (flag for PT_COMP), -1 for groups */
    double def, lo, hi;  /* default and closed/open range */
    int lo_open, hi_open;
    const char *enums;   /* "a|b|c" for PT_ENUM */
    int force_unit;      /* scaled by 1/10 when units = paper */
    const char *doc;
} pdesc;

#define O(f) offsetof(st_params, f)
#define INF HUGE_VAL
static const pdesc P[] = {
    {"domain", PT_GROUP, -1, 0, 0, 0, 0, 0, NULL, 0, "The periodic base and the open height."},
    {"domain.width", PT_DBL, O(width), 10, 0, 1e4, 1, 0, NULL, 0, "Base width (x, periodic), CD."},
    {"domain.depth", PT_DBL, O(depth), 10, 0, 1e4, 1, 0, NULL, 0, "Base depth (y, periodic), CD."},
    {"domain.height", PT_DBL, O(height), 10, 0, 1e4, 1, 0, NULL, 0, "Nominal tissue height, CD; the default of slough.height."},
    {"forces", PT_GROUP, -1, 0, 0, 0, 0, 0, NULL, 0, "Force laws; each is built only when named."},
    {"forces.repulsion", PT_COMP, O(has_repulsion), 0, 0, 0, 0, 0, NULL, 0, "Log-spring repulsion for d < l."},
    {"forces.repulsion.k", PT_DBL, O(k), 15, 0, 1e7, 1, 0, NULL, 1, "Spring constant, mfu (paper: 150 uN)."},
    {"forces.repulsion.log_floor", PT_DBL, O(log_floor), 1e-6, 0, 0.5, 1, 0, NULL, 0, "Floor of 1 + s/l_f before the log (counted when hit)."},
    {"forces.adhesion", PT_COMP, O(has_adhesion), 0, 0, 0, 0, 0, NULL, 0, "Cell-cell adhesion for l < d < l + 1."},
    {"forces.adhesion.alpha", PT_DBL, O(alpha), 0.02, 0, 1e7, 0, 0, NULL, 1, "Adhesion strength, mfu (paper: 0.2 uN)."},
    {"forces.adhesion.gamma", PT_DBL, O(gamma), 7, 0, 1e4, 1, 0, NULL, 0, "Adhesion shape parameter."},
    {"forces.adhesion.form", PT_ENUM, O(adhesion_form), 0, 0, 0, 0, 0, "reference|paper", 0, "reference: b = 2s/l (the reference implementation); paper: b = s."},
    {"forces.membrane_adhesion", PT_COMP, O(has_membrane_adhesion), 0, 0, 0, 0, 0, NULL, 0, "Adhesion of attached cells to the basal membrane."},
    {"forces.membrane_adhesion.alpha_prolif", PT_DBL, O(alpha_prolif), 50, 0, 1e7, 0, 0, NULL, 1, "alpha* of proliferative cells, mfu (paper: 500 uN)."},
    {"forces.membrane_adhesion.alpha_diff", PT_DBL, O(alpha_diff), 0, 0, 1e7, 0, 0, NULL, 1, "alpha* of differentiated cells, mfu."},
    {"forces.membrane_adhesion.mode", PT_ENUM, O(membrane_mode), 0, 0, 0, 0, 0, "anchor|vertical", 0, "anchor: pull to the attachment point (reference); vertical: pull down (paper text)."},
    {"forces.membrane_adhesion.detach", PT_DBL, O(detach), 1.5, 0, 100, 1, 0, NULL, 0, "Detachment distance, CD."},
    {"forces.rotational", PT_COMP, O(has_rotational), 0, 0, 0, 0, 0, NULL, 0, "Torsional force on the daughter of a dividing pair during M."},
    {"forces.rotational.k_phi", PT_DBL, O(k_phi), 1, 0, 1e7, 0, 0, NULL, 1, "Torsional strength, mfu (paper: 10 uN)."},
    {"membrane", PT_COMP, O(has_membrane), 0, 0, 0, 0, 0, NULL, 0, "The absorbing basal membrane at z = 0."},
    {"membrane.jiggle", PT_DBL, O(jiggle), 0.05, 0, 1, 0, 0, NULL, 0, "A cell below z = 0 is put back at z ~ U(0, jiggle), CD."},
    {"slough", PT_COMP, O(has_slough), 0, 0, 0, 0, 0, NULL, 0, "Removal of cells above a height."},
    {"slough.height", PT_DBL, O(slough_height), NAN, 0, 1e4, 1, 0, NULL, 0, "Cells with z above this are sloughed, CD. Default: domain.height."},
    {"cycle", PT_COMP, O(has_cycle), 0, 0, 0, 0, 0, NULL, 0, "Stochastic cell cycle of proliferative cells (M first)."},
    {"cycle.m", PT_DBL, O(m), 1, 0, 1e4, 1, 0, NULL, 0, "M phase, h."},
    {"cycle.g1_base", PT_DBL, O(g1_base), 3, 0, 1e4, 0, 0, NULL, 0, "G1 = g1_base + g1_spread * U(0,1), h."},
    {"cycle.g1_spread", PT_DBL, O(g1_spread), 4, 0, 1e4, 0, 0, NULL, 0, "Spread of G1, h."},
    {"cycle.s", PT_DBL, O(s), 5, 0, 1e4, 0, 0, NULL, 0, "S phase, h."},
    {"cycle.g2", PT_DBL, O(g2), 4, 0, 1e4, 0, 0, NULL, 0, "G2 phase, h."},
    {"division", PT_COMP, O(has_division), 0, 0, 0, 0, 0, NULL, 0, "How a cell divides (defaults apply when cycle is named alone)."},
    {"division.mode", PT_ENUM, O(division_mode), 0, 0, 0, 0, 0, "asymmetric", 0, "asymmetric: the parent stays, a differentiated daughter is placed above."},
    {"division.spring_length", PT_DBL, O(spring_length), 1e-3, 0, 1, 1, 0, NULL, 0, "l_d: initial separation and rest length of a dividing pair, CD."},
    {"pin_prolif", PT_BOOL, O(pin_prolif), 0, 0, 0, 0, 0, NULL, 0, "Restore proliferative cells' z after each step (the fill)."},
    {"integrator", PT_GROUP, -1, 0, 0, 0, 0, 0, NULL, 0, "Time stepping of the mechanics."},
    {"integrator.method", PT_INTEGRATOR, O(integrator), 0, 0, 0, 0, 0, NULL, 0, "Integrator by name (see `stratum integrators`)."},
    {"integrator.dt", PT_DBL, O(dt), 1.0 / 120.0, ST_DT_MIN, 10, 0, 0, NULL, 0, "Event step, h (events happen at its boundaries)."},
    {"integrator.tol", PT_DBL, O(tol), 1e-4, 0, 1, 1, 0, NULL, 0, "Adaptive methods: error tolerance on positions, CD."},
    {"integrator.dt_min", PT_DBL, O(dt_min), 1e-9, 0, 1, 1, 0, NULL, 0, "Adaptive/implicit methods: smallest sub-step, h."},
    {"integrator.newton_tol", PT_DBL, O(newton_tol), 1e-10, 0, 1, 1, 0, NULL, 0, "Implicit methods: Newton tolerance on positions, CD."},
    {"integrator.max_iter", PT_INT, O(max_iter), 20, 1, 1000, 0, 0, NULL, 0, "Implicit methods: Newton iterations per step."},
    {"stats", PT_GROUP, -1, 0, 0, 0, 0, 0, NULL, 0, "Statistics sampling."},
    {"stats.interval", PT_DBL, O(stats_interval), 6, 0, 1e6, 1, 0, NULL, 0, "Sampling interval, h."},
    {"limits", PT_GROUP, -1, 0, 0, 0, 0, 0, NULL, 0, "Guards."},
    {"limits.max_cells", PT_INT, O(max_cells), 100000, 1, 50000000, 0, 0, NULL, 0, "A division beyond this many cells stops the job."},
    {"limits.movement_threshold", PT_DBL, O(movement_threshold), 1.5, 0, 1.5, 1, 0, NULL, 0, "Largest displacement of a cell in one step, CD (the reference's 1.5 or tighter)."},
    {"parallel", PT_GROUP, -1, 0, 0, 0, 0, 0, NULL, 0, "Threads inside one job (off by default: one job, one thread)."},
    {"parallel.threads", PT_INT, O(threads), 1, 1, 64, 0, 0, NULL, 0, "Threads of the pair-force kernel (from 2048 cells); the same cells, bit for bit, for any count >= 2 (1: the serial kernel, round-off apart)."},
};
#undef O
#define NP ((int)(sizeof P / sizeof P[0]))

/* Top-level keys handled outside the table. */
static const char *const SPECIAL[] = {"name", "description", "seed", "cells", "phases", "hours", "units", NULL};

/* ----- errors ------------------------------------------------------------ */

static const char *const status_names[] = {"ok", "invalid", "unstable", "max_cells", "nomem", "internal"};

const char *st_status_name(st_status s) {
    return (s >= 0 && s <= ST_ERR_INTERNAL) ? status_names[s] : "unknown";
}

st_status st_error_set(st_error *err, st_status code, const char *field, const char *fmt, ...) {
    if (err && err->code == ST_OK) {
        err->code = code;
        snprintf(err->field, sizeof err->field, "%s", field ? field : "");
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(err->message, sizeof err->message, fmt, ap);
        va_end(ap);
    }
    return code;
}

/* ----- defaults ------------------------------------------------------------ */

void st_params_defaults(st_params *p) {
    memset(p, 0, sizeof *p);
    for (int i = 0; i < NP; i++) {
        char *b = (char *)p + P[i].off;
        switch (P[i].type) {
        case PT_DBL: *(double *)b = P[i].def; break;
        case PT_INT: case PT_BOOL: case PT_ENUM: case PT_INTEGRATOR: *(int *)b = (int)P[i].def; break;
        default: break;
        }
    }
}

static const pdesc *find(const char *path) {
    for (int i = 0; i < NP; i++)
        if (strcmp(P[i].path, path) == 0) return &P[i];
    return NULL;
}

static int enum_index(const char *list, const char *v) {
    int idx = 0;
    size_t len = strlen(v);
    for (const char *a = list; *a;) {
        const char *bar = strchr(a, '|');
        size_t n = bar ? (size_t)(bar - a) : strlen(a);
        if (n == len && strncmp(a, v, n) == 0) return idx;
        if (!bar) break;
        a = bar + 1;
        idx++;
    }
    return -1;
}

static void join(char *out, size_t cap, const char *prefix, const char *key) {
    if (prefix && *prefix) snprintf(out, cap, "%s.%s", prefix, key);
    else snprintf(out, cap, "%s", key);
}

/* Parse one object at table path `path` (""=root) of the scene, reporting
 * fields as `shown` (with the caller's prefix). */
static st_status parse_obj(json_t *obj, const char *path, const char *shown, st_params *p, int units,
                           st_error *err) {
    const char *key;
    json_t *v;
    json_object_foreach(obj, key, v) {
        char full[160], fshown[192];
        join(full, sizeof full, path, key);
        join(fshown, sizeof fshown, shown, key);
        if (!*path) {
            int special = 0;
            for (int i = 0; SPECIAL[i]; i++)
                if (strcmp(SPECIAL[i], key) == 0) special = 1;
            if (special) continue;
        }
        const pdesc *d = find(full);
        if (!d) return st_error_set(err, ST_ERR_INVALID, fshown, "unknown field '%s'", fshown);
        char *b = (char *)p + d->off;
        switch (d->type) {
        case PT_GROUP:
        case PT_COMP:
            if (!json_is_object(v))
                return st_error_set(err, ST_ERR_INVALID, fshown, "'%s' must be an object", fshown);
            if (d->type == PT_COMP) *(int *)b = 1;
            if (parse_obj(v, full, fshown, p, units, err)) return err ? err->code : ST_ERR_INVALID;
            break;
        case PT_DBL: {
            if (!json_is_number(v))
                return st_error_set(err, ST_ERR_INVALID, fshown, "'%s' must be a number", fshown);
            double x = json_number_value(v);
            if (!isfinite(x))
                return st_error_set(err, ST_ERR_INVALID, fshown, "'%s' must be finite", fshown);
            if (d->force_unit && units == ST_UNITS_PAPER) x *= 0.1;
            if ((d->lo_open ? x <= d->lo : x < d->lo) || (d->hi_open ? x >= d->hi : x > d->hi))
                return st_error_set(err, ST_ERR_INVALID, fshown, "'%s' = %g is out of range %s%g, %g%s", fshown,
                                    x, d->lo_open ? "(" : "[", d->lo, d->hi, d->hi_open ? ")" : "]");
            *(double *)b = x;
            break;
        }
        case PT_INT: {
            double x;
            if (json_is_integer(v)) x = (double)json_integer_value(v);
            else if (json_is_real(v) && json_real_value(v) == floor(json_real_value(v))) x = json_real_value(v);
            else return st_error_set(err, ST_ERR_INVALID, fshown, "'%s' must be an integer", fshown);
            if (x < d->lo || x > d->hi)
                return st_error_set(err, ST_ERR_INVALID, fshown, "'%s' = %g is out of range [%g, %g]", fshown, x,
                                    d->lo, d->hi);
            *(int *)b = (int)x;
            if (d->off == offsetof(st_params, max_cells)) p->max_cells_given = 1; /* (a host's bound refuses it, lowers the default) */
            break;
        }
        case PT_BOOL:
            if (!json_is_boolean(v))
                return st_error_set(err, ST_ERR_INVALID, fshown, "'%s' must be true or false", fshown);
            *(int *)b = json_is_true(v);
            break;
        case PT_ENUM: {
            int idx = json_is_string(v) ? enum_index(d->enums, json_string_value(v)) : -1;
            if (idx < 0)
                return st_error_set(err, ST_ERR_INVALID, fshown, "'%s' must be one of %s", fshown, d->enums);
            *(int *)b = idx;
            break;
        }
        case PT_INTEGRATOR: {
            int idx = json_is_string(v) ? st_integrator_find(json_string_value(v)) : -1;
            if (idx < 0) {
                char names[256] = "";
                for (int i = 0; st_integrators[i]; i++) {
                    if (i) strncat(names, "|", sizeof names - strlen(names) - 1);
                    strncat(names, st_integrators[i]->name, sizeof names - strlen(names) - 1);
                }
                return st_error_set(err, ST_ERR_INVALID, fshown, "'%s' must be one of %s", fshown, names);
            }
            *(int *)b = idx;
            break;
        }
        }
    }
    return ST_OK;
}

st_status st_params_parse(json_t *scene, st_params *p, const char *prefix, st_error *err) {
    char f[192];
    st_params_defaults(p);
    if (!json_is_object(scene))
        return st_error_set(err, ST_ERR_INVALID, prefix && *prefix ? prefix : "scene", "the scene must be a JSON object");
    json_t *u = json_object_get(scene, "units");
    if (u) {
        int idx = json_is_string(u) ? enum_index("model|paper", json_string_value(u)) : -1;
        join(f, sizeof f, prefix, "units");
        if (idx < 0) return st_error_set(err, ST_ERR_INVALID, f, "'%s' must be \"model\" or \"paper\"", f);
        p->units = idx;
    }
    json_t *v;
    if ((v = json_object_get(scene, "name")) && !json_is_string(v)) {
        join(f, sizeof f, prefix, "name");
        return st_error_set(err, ST_ERR_INVALID, f, "'%s' must be a string", f);
    }
    if ((v = json_object_get(scene, "seed")) &&
        (!json_is_integer(v) || json_integer_value(v) < 1 || json_integer_value(v) > 4294967295LL)) {
        /* GSL's mt19937 takes the seed's low 32 bits and maps 0 to 4357: outside 1 .. 2^32 - 1 two seeds
         * would give the same run. */
        join(f, sizeof f, prefix, "seed");
        return st_error_set(err, ST_ERR_INVALID, f,
                            "'%s' must be an integer from 1 to 4294967295 (the generator takes 32 bits; 0 would be "
                            "4357)",
                            f);
    }
    if ((v = json_object_get(scene, "hours")) &&
        (!json_is_number(v) || !(json_number_value(v) > 0) || !isfinite(json_number_value(v)))) {
        join(f, sizeof f, prefix, "hours");
        return st_error_set(err, ST_ERR_INVALID, f, "'%s' must be a positive number", f);
    }
    if (parse_obj(scene, "", prefix ? prefix : "", p, p->units, err)) return err ? err->code : ST_ERR_INVALID;
    if (isnan(p->slough_height)) p->slough_height = p->height;
    /* Cross-field rules. */
    if (p->has_cycle && p->m + p->g1_base + p->s + p->g2 <= 0) {
        join(f, sizeof f, prefix, "cycle");
        return st_error_set(err, ST_ERR_INVALID, f, "'%s': the cycle length must be positive", f);
    }
    {
        const double rc = st_pair_cutoff(p);
        if ((p->has_repulsion || p->has_adhesion) && (p->width < rc || p->depth < rc)) {
            join(f, sizeof f, prefix, p->width < rc ? "domain.width" : "domain.depth");
            return st_error_set(err, ST_ERR_INVALID, f,
                                "'%s' = %g is below the pair forces' range %g CD: a cell would meet its own periodic "
                                "images",
                                f, p->width < rc ? p->width : p->depth, rc);
        }
    }
    if (p->stats_interval < p->dt) {
        join(f, sizeof f, prefix, "stats.interval");
        return st_error_set(err, ST_ERR_INVALID, f, "'%s' = %g must be at least integrator.dt = %g", f,
                            p->stats_interval, p->dt);
    }
    return ST_OK;
}

/* ----- phases ---------------------------------------------------------------- */

st_status st_phases_build(json_t *scene, st_phase **out, int *nout, st_error *err) {
    json_t *phases = json_object_get(scene, "phases");
    json_t *base = json_deep_copy(scene);
    if (!base) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
    json_object_del(base, "phases");
    int n = phases ? (int)json_array_size(phases) : 1;
    if (phases && (!json_is_array(phases) || n == 0)) {
        json_decref(base);
        return st_error_set(err, ST_ERR_INVALID, "phases", "'phases' must be a non-empty array");
    }
    if (phases && json_object_get(scene, "hours")) { /* it would be ignored: the phases' hours are the protocol */
        json_decref(base);
        return st_error_set(err, ST_ERR_INVALID, "hours",
                            "'hours' and 'phases' together: the protocol's length is its phases' hours (give "
                            "each phase its 'hours', or drop 'phases')");
    }
    st_phase *ph = calloc((size_t)n, sizeof *ph);
    if (!ph) {
        json_decref(base);
        return st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
    }
    double t = 0;
    st_status rc = ST_OK;
    for (int i = 0; i < n && rc == ST_OK; i++) {
        char pre[64];
        if (!phases) {
            snprintf(ph[i].name, sizeof ph[i].name, "run");
            json_t *h = json_object_get(scene, "hours");
            ph[i].t_end = h ? json_number_value(h) : INFINITY;
            rc = st_params_parse(base, &ph[i].p, "", err);
            break;
        }
        json_t *e = json_array_get(phases, (size_t)i);
        snprintf(pre, sizeof pre, "phases[%d]", i);
        if (!json_is_object(e)) {
            rc = st_error_set(err, ST_ERR_INVALID, pre, "'%s' must be an object", pre);
            break;
        }
        const char *k;
        json_t *v;
        json_object_foreach(e, k, v) {
            if (strcmp(k, "name") && strcmp(k, "hours") && strcmp(k, "set")) {
                char f[128];
                snprintf(f, sizeof f, "%s.%s", pre, k);
                rc = st_error_set(err, ST_ERR_INVALID, f, "unknown field '%s' (a phase has name, hours, set)", f);
                break;
            }
        }
        if (rc) break;
        json_t *nm = json_object_get(e, "name"), *hr = json_object_get(e, "hours"), *set = json_object_get(e, "set");
        if (nm && !json_is_string(nm)) {
            char f[96];
            snprintf(f, sizeof f, "%s.name", pre);
            rc = st_error_set(err, ST_ERR_INVALID, f, "'%s' must be a string", f);
            break;
        }
        snprintf(ph[i].name, sizeof ph[i].name, "%s", nm ? json_string_value(nm) : "phase");
        if (hr && (!json_is_number(hr) || !(json_number_value(hr) > 0) || !isfinite(json_number_value(hr)))) {
            char f[96];
            snprintf(f, sizeof f, "%s.hours", pre);
            rc = st_error_set(err, ST_ERR_INVALID, f, "'%s' must be a positive number", f);
            break;
        }
        if (!hr && i != n - 1) {
            char f[96];
            snprintf(f, sizeof f, "%s.hours", pre);
            rc = st_error_set(err, ST_ERR_INVALID, f, "'%s' is required (only the last phase may be open-ended)", f);
            break;
        }
        t += hr ? json_number_value(hr) : INFINITY;
        ph[i].t_end = t;
        if (set) {
            if (!json_is_object(set)) {
                char f[96];
                snprintf(f, sizeof f, "%s.set", pre);
                rc = st_error_set(err, ST_ERR_INVALID, f, "'%s' must be an object of {\"path\": value}", f);
                break;
            }
            json_object_foreach(set, k, v) {
                char f[224];
                snprintf(f, sizeof f, "%s.set.%s", pre, k);
                st_error e2 = {0};
                if (strcmp(k, "cells") == 0 || strncmp(k, "cells.", 6) == 0 || strncmp(k, "phases", 6) == 0 ||
                    strcmp(k, "seed") == 0 || strcmp(k, "hours") == 0) {
                    rc = st_error_set(err, ST_ERR_INVALID, f, "'%s': a phase cannot change %s", f, k);
                    break;
                }
                if (st_scene_override(base, k, v, &e2)) {
                    rc = st_error_set(err, ST_ERR_INVALID, f, "'%s': %s", f, e2.message);
                    break;
                }
            }
            if (rc) break;
        }
        st_error e3 = {0};
        if (st_params_parse(base, &ph[i].p, "", &e3)) {
            /* Name the field as the user wrote it; a phase's override is the likely culprit. */
            char f[256];
            snprintf(f, sizeof f, "%s", e3.field);
            /* Name the field as the phase wrote it when one of its overrides
             * is the field or an object containing it. */
            const char *sk;
            json_t *sv;
            if (set) json_object_foreach(set, sk, sv) {
                size_t kl = strlen(sk);
                if (!strncmp(e3.field, sk, kl) && (e3.field[kl] == 0 || e3.field[kl] == '.')) {
                    snprintf(f, sizeof f, "%s.set.%s", pre, e3.field);
                    break;
                }
            }
            rc = st_error_set(err, e3.code, f, "%s", e3.message);
            break;
        }
        if (i > 0 && (ph[i].p.width != ph[0].p.width || ph[i].p.depth != ph[0].p.depth)) {
            /* the cells' periodic images would no longer match the box (by the built values, so a
             * phase's "domain.width" and its "domain": {...} are caught alike) */
            snprintf(pre, sizeof pre, "phases[%d].set", i);
            rc = st_error_set(err, ST_ERR_INVALID, pre,
                              "'%s': a phase cannot change the periodic base (domain.width, domain.depth)", pre);
            break;
        }
    }
    json_decref(base);
    if (rc) {
        free(ph);
        return rc;
    }
    *out = ph;
    *nout = n;
    return ST_OK;
}

/* ----- set overrides ------------------------------------------------------- */

static st_status scene_set(json_t *scene, const char *path, json_t *value, st_error *err, int apply);

/* The override's checks (apply 0: nothing changes) or its change (apply 1). */
static st_status override_in(json_t *scene, const char *path, json_t *value, st_error *err, int apply) {
    if (path && *path) { /* a path the table does not know is named whole, not by its first unknown segment */
        char top[64];
        size_t k = strcspn(path, ".");
        snprintf(top, sizeof top, "%.*s", (int)(k < sizeof top ? k : sizeof top - 1), path);
        int special = 0;
        for (int i = 0; SPECIAL[i]; i++) special |= strcmp(SPECIAL[i], top) == 0;
        if (!special && !find(path)) return st_error_set(err, ST_ERR_INVALID, path, "unknown field '%s'", path);
    }
    json_t *phases = json_is_object(scene) ? json_object_get(scene, "phases") : NULL;
    if (path && json_is_array(phases) && json_array_size(phases)) {
        if (!strcmp(path, "hours"))
            return st_error_set(err, ST_ERR_INVALID, path,
                                "'hours' is the length of a scene without phases; this one's protocol is its phases' "
                                "hours (run less with --hours or --steps, or give the phases)");
        /* The user's override wins in every phase: a phase's own setting of
         * the same field (or of fields under it) goes, and a phase's object
         * that holds it gets it too. */
        const size_t pl = strlen(path);
        for (size_t q = 0; q < json_array_size(phases); q++) {
            json_t *set = json_object_get(json_array_get(phases, q), "set");
            if (!json_is_object(set)) continue;
            const char *k;
            json_t *v;
            void *tmp;
            json_object_foreach_safe(set, tmp, k, v) {
                const size_t kl = strlen(k);
                if (!strcmp(k, path) || (kl > pl && !strncmp(k, path, pl) && k[pl] == '.')) {
                    if (apply) json_object_del(set, k);
                } else if (pl > kl && !strncmp(path, k, kl) && path[kl] == '.' && json_is_object(v) &&
                           scene_set(v, path + kl + 1, value, err, apply))
                    return err ? err->code : ST_ERR_INVALID;
            }
        }
    }
    return scene_set(scene, path, value, err, apply);
}

/* All or nothing, in place: every check first (nothing changes), then the
 * change, which can then fail only for want of memory. Untouched parts of the
 * scene stay the same objects (a caller's pointers into them stay good). */
st_status st_scene_override(json_t *scene, const char *path, json_t *value, st_error *err) {
    if (!json_is_object(scene)) return st_error_set(err, ST_ERR_INVALID, "scene", "the scene must be an object");
    st_status rc = override_in(scene, path, value, err, 0);
    return rc ? rc : override_in(scene, path, value, err, 1);
}

static st_status scene_set(json_t *scene, const char *path, json_t *value, st_error *err, int apply) {
    if (!json_is_object(scene)) return st_error_set(err, ST_ERR_INVALID, "scene", "the scene must be an object");
    if (!path || !*path) return st_error_set(err, ST_ERR_INVALID, "set", "an override needs a field path");
    char buf[256];
    if (strlen(path) >= sizeof buf) return st_error_set(err, ST_ERR_INVALID, "set", "path too long");
    json_t *utf8 = json_string(path); /* NULL: not UTF-8 (jansson's keys must be) */
    if (!utf8) return st_error_set(err, ST_ERR_INVALID, "set", "the path of an override is not UTF-8 text");
    json_decref(utf8);
    if (!value) return st_error_set(err, ST_ERR_INVALID, path, "'%s' has no value", path);
    /* Two passes over the path: the first only checks it (so that a refusal leaves the scene as it
     * was), the second (apply) creates the missing objects on the way and sets the value. */
    for (int pass = 0; pass < 1 + (apply != 0); pass++) {
        strcpy(buf, path);
        json_t *obj = scene;
        char *tok = buf;
        for (;;) {
            char *dot = strchr(tok, '.');
            if (!*tok || *tok == '.') return st_error_set(err, ST_ERR_INVALID, path, "bad path '%s' (empty segment)", path);
            if (!dot) break;
            *dot = 0;
            json_t *next = obj ? json_object_get(obj, tok) : NULL;
            if (next && !json_is_object(next))
                return st_error_set(err, ST_ERR_INVALID, path, "'%s' crosses a field that is not an object", path);
            if (!next && pass == 1) {
                next = json_object();
                if (!next || json_object_set_new(obj, tok, next)) return st_error_set(err, ST_ERR_NOMEM, path, "out of memory");
            }
            obj = next; /* pass 0: NULL below a missing object (nothing there to cross) */
            tok = dot + 1;
        }
        if (pass == 1 && json_object_set_new(obj, tok, json_deep_copy(value)))
            return st_error_set(err, ST_ERR_NOMEM, path, "out of memory setting '%s'", path);
    }
    return ST_OK;
}

st_status st_scene_set(json_t *scene, const char *path, json_t *value, st_error *err) {
    return scene_set(scene, path, value, err, 1);
}

st_status st_scene_set_arg(json_t *scene, const char *a, st_error *err) {
    const char *eq = strchr(a, '=');
    if (!eq || eq == a) return st_error_set(err, ST_ERR_INVALID, "set", "an override is path=value, got '%s'", a);
    char path[256];
    size_t n = (size_t)(eq - a);
    if (n >= sizeof path) return st_error_set(err, ST_ERR_INVALID, "set", "path too long");
    memcpy(path, a, n);
    path[n] = 0;
    json_error_t je;
    json_t *v = json_loads(eq + 1, JSON_DECODE_ANY, &je);
    if (!v) v = json_string(eq + 1);
    if (!v) return st_error_set(err, ST_ERR_INVALID, path, "the value of '%s' is neither JSON nor UTF-8 text", path);
    st_status rc = st_scene_override(scene, path, v, err);
    json_decref(v);
    return rc;
}

/* ----- docs ---------------------------------------------------------------- */

json_t *st_scene_params_json(void) {
    static const char *const tn[] = {"group", "component", "number", "integer", "boolean", "enum", "integrator"};
    json_t *a = json_array();
    for (int i = 0; i < NP; i++) {
        const pdesc *d = &P[i];
        json_t *o = json_pack("{s:s, s:s, s:s}", "path", d->path, "type", tn[d->type], "doc", d->doc);
        if (d->type == PT_DBL || d->type == PT_INT) {
            if (!isnan(d->def)) json_object_set_new(o, "default", json_real(d->def));
            json_object_set_new(o, "min", json_real(d->lo));
            json_object_set_new(o, "max", json_real(d->hi));
            json_object_set_new(o, "min_exclusive", json_boolean(d->lo_open));
            json_object_set_new(o, "max_exclusive", json_boolean(d->hi_open));
            if (d->force_unit) json_object_set_new(o, "paper_units_scale", json_real(10));
        } else if (d->type == PT_BOOL) {
            json_object_set_new(o, "default", json_boolean(d->def != 0));
        } else if (d->type == PT_ENUM) {
            json_object_set_new(o, "values", json_string(d->enums));
            char first[64];
            snprintf(first, sizeof first, "%.*s", (int)strcspn(d->enums, "|"), d->enums);
            json_object_set_new(o, "default", json_string(first));
        } else if (d->type == PT_INTEGRATOR) {
            json_object_set_new(o, "default", json_string(st_integrators[0]->name));
        }
        json_array_append_new(a, o);
    }
    return a;
}
