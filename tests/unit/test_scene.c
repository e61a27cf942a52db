/* test_scene.c -- scene parsing and validation: every bad scene is rejected
 * with the offending field's dotted path in st_error.field; overrides
 * (st_scene_set, st_scene_set_arg, st_sim_set); presets; the parameter table;
 * "units": "paper". */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "internal.h"

static json_t *sq(const char *text) {
    char *b = strdup(text);
    for (char *p = b; *p; p++)
        if (*p == '\'') *p = '"';
    json_error_t je;
    json_t *j = json_loads(b, JSON_DECODE_ANY, &je);
    if (!j) fprintf(stderr, "bad test JSON: %s (%.300s)\n", je.text, b);
    free(b);
    return j;
}

/* A small valid scene with every group and component named. */
static const char *BASE =
    "{'name': 'unit', 'seed': 4, 'domain': {'width': 6, 'depth': 6, 'height': 8},"
    " 'cells': {'grid': {'nx': 3, 'ny': 3, 'z': 0, 'type': 'prolif'}},"
    " 'forces': {'repulsion': {'k': 15}, 'adhesion': {'alpha': 0.02, 'gamma': 7},"
    "   'membrane_adhesion': {'alpha_prolif': 50, 'alpha_diff': 0, 'mode': 'anchor', 'detach': 1.5},"
    "   'rotational': {'k_phi': 1}},"
    " 'membrane': {'jiggle': 0.05}, 'slough': {'height': 8},"
    " 'cycle': {'m': 1, 'g1_base': 3, 'g1_spread': 4, 's': 5, 'g2': 4},"
    " 'division': {'mode': 'asymmetric', 'spring_length': 0.001}, 'pin_prolif': false,"
    " 'integrator': {'method': 'euler', 'dt': 0.008333333333333333}, 'stats': {'interval': 6},"
    " 'limits': {'max_cells': 5000, 'movement_threshold': 1.5}, 'hours': 10}";

/* Build BASE with one override (path = JSON value); expect rejection naming field. */
static void reject(const char *path, const char *value, const char *field) {
    json_t *sc = sq(BASE);
    if (path) {
        json_t *v = sq(value);
        st_error se = {0};
        if (st_scene_set(sc, path, v, &se)) fprintf(stderr, "set failed: %s\n", se.message);
        json_decref(v);
    }
    st_error e = {0};
    st_sim *s = st_sim_new(sc, -1, &e);
    CHECK(!s && e.code == ST_ERR_INVALID && !strcmp(e.field, field) && e.message[0],
          "%s = %s rejected naming '%s' (got '%s': %s)", path ? path : "(base)", value ? value : "", field, e.field, e.message);
    st_error e2 = {0};
    CHECK(st_scene_validate(sc, &e2) == ST_ERR_INVALID && !strcmp(e2.field, field), "st_scene_validate agrees for %s", field);
    st_sim_free(s);
    json_decref(sc);
}

/* A whole scene text; expect rejection naming field. */
static void reject_text(const char *what, const char *text, const char *field) {
    json_t *sc = sq(text);
    st_error e = {0};
    st_sim *s = sc ? st_sim_new(sc, -1, &e) : NULL;
    CHECK(sc && !s && e.code == ST_ERR_INVALID && !strcmp(e.field, field), "%s: rejected naming '%s' (got '%s': %s)", what, field,
          e.field, e.message);
    st_sim_free(s);
    json_decref(sc);
}

static st_sim *build(const char *text, st_error *e) {
    json_t *sc = sq(text);
    st_sim *s = st_sim_new(sc, -1, e);
    json_decref(sc);
    return s;
}

static void test_base_valid(void) {
    st_error e = {0};
    st_sim *s = build(BASE, &e);
    CHECK(s != NULL, "the base scene is valid (%s)", e.message);
    if (s) {
        json_t *c = st_sim_components_json(s);
        char *t = json_dumps(c, JSON_COMPACT);
        CHECK(strstr(t, "\"repulsion\"") && strstr(t, "\"rotational\"") && strstr(t, "\"membrane\"") && strstr(t, "\"cycle\""),
              "components listed: %s", t);
        free(t);
        json_decref(c);
        CHECK(s->n == 9 && fabs(st_sim_end_time(s) - 10) < 1e-12, "grid 3 x 3 and hours 10");
    }
    st_sim_free(s);
}

static void test_unknown_fields(void) {
    const char *paths[] = {"foo", "domain.foo", "forces.foo", "forces.repulsion.foo", "forces.adhesion.beta",
                           "forces.membrane_adhesion.x", "forces.rotational.k", "membrane.foo", "slough.foo", "cycle.foo",
                           "cycle.g3", "division.foo", "integrator.foo", "stats.foo", "limits.foo", "cells.foo",
                           "cells.grid.foo", "forces.repulsion.k_extra"};
    for (size_t i = 0; i < sizeof paths / sizeof paths[0]; i++) reject(paths[i], "1", paths[i]);
    /* Unknown component objects too. */
    reject("forces.gravity", "{'g': 9.8}", "forces.gravity");
    reject("extras", "{}", "extras");
}

static void test_ranges(void) {
    struct {
        const char *path, *value;
    } bad[] = {
        {"forces.repulsion.k", "1e300"},      {"forces.repulsion.k", "0"},         {"forces.repulsion.k", "-1"},
        {"forces.repulsion.log_floor", "0.9"}, {"forces.adhesion.alpha", "-0.1"},  {"forces.adhesion.gamma", "0"},
        {"forces.adhesion.gamma", "1e300"},   {"domain.width", "0"},               {"domain.width", "-10"},
        {"domain.width", "1e300"},            {"domain.depth", "-1"},              {"domain.height", "0"},
        {"integrator.dt", "0"},               {"integrator.dt", "11"},             {"integrator.dt", "-0.01"},
        {"integrator.dt", "1e300"},           {"membrane.jiggle", "2"},            {"membrane.jiggle", "-0.01"},
        {"cycle.m", "0"},                     {"cycle.m", "-1"},                   {"cycle.g1_spread", "-1"},
        {"cycle.s", "-5"},                    {"cycle.g2", "1e300"},               {"division.spring_length", "0"},
        {"division.spring_length", "1.5"},    {"stats.interval", "0"},             {"stats.interval", "-6"},
        {"limits.max_cells", "0"},            {"limits.max_cells", "-5"},          {"limits.max_cells", "1e300"},
        {"limits.max_cells", "9000000000000000000"},                               {"limits.movement_threshold", "0"},
        {"forces.membrane_adhesion.detach", "0"}, {"forces.membrane_adhesion.detach", "101"},
        {"forces.membrane_adhesion.alpha_prolif", "-50"},                          {"forces.rotational.k_phi", "-1"},
        {"forces.rotational.k_phi", "1e300"}, {"slough.height", "-1"},             {"slough.height", "1e300"},
        {"integrator.max_iter", "0"},         {"integrator.tol", "0"},
        {"limits.movement_threshold", "1.6"}, /* only the reference's 1.5 or tighter (NUMERICS.md) */
        {"integrator.dt", "1e-300"},          {"integrator.dt", "1e-7"}, /* 1e-6 h at least */
        {"domain.width", "1.9"},              {"domain.depth", "1e-300"}, /* below the adhesion's range rc = 2 */
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) reject(bad[i].path, bad[i].value, bad[i].path);
    /* Cross-field: the sampling interval below dt. */
    reject("stats.interval", "0.001", "stats.interval");
    /* Top-level specials. */
    reject("seed", "-1", "seed");
    reject("seed", "0", "seed");          /* GSL's mt19937 would run seed 4357 */
    reject("seed", "4294967296", "seed"); /* its low 32 bits: seed 0 */
    reject("seed", "1.5", "seed");
    reject("seed", "'one'", "seed");
    reject("hours", "-5", "hours");
    reject("hours", "0", "hours");
    reject("hours", "'10'", "hours");
    reject("name", "5", "name");
    /* Boundaries that are allowed. */
    const char *ok[][2] = {{"membrane.jiggle", "0"}, {"forces.adhesion.alpha", "0"}, {"cycle.g1_spread", "0"},
                           {"division.spring_length", "1"}, {"limits.max_cells", "5000.0"}, {"forces.rotational.k_phi", "0"},
                           {"forces.repulsion.k", "10000000"}};
    for (size_t i = 0; i < sizeof ok / sizeof ok[0]; i++) {
        json_t *sc = sq(BASE), *v = sq(ok[i][1]);
        st_scene_set(sc, ok[i][0], v, NULL);
        st_error e = {0};
        st_sim *s = st_sim_new(sc, -1, &e);
        CHECK(s != NULL, "%s = %s accepted (%s)", ok[i][0], ok[i][1], e.message);
        st_sim_free(s);
        json_decref(v);
        json_decref(sc);
    }
    /* Non-finite numbers cannot be written in JSON: the parser refuses them. */
    json_error_t je;
    json_t *nan = json_loads("{\"k\": NaN}", 0, &je), *inf = json_loads("{\"k\": 1e999}", 0, &je);
    CHECK(!nan && !inf, "NaN and 1e999 are not JSON (jansson refuses them)");
    CHECK(json_real(NAN) == NULL && json_real(INFINITY) == NULL, "json_real refuses NaN/inf, so no scene can hold them");
}

static void test_types(void) {
    reject("forces.repulsion.k", "'15'", "forces.repulsion.k");
    reject("forces.repulsion.k", "true", "forces.repulsion.k");
    reject("forces.repulsion.k", "null", "forces.repulsion.k");
    reject("forces.repulsion.k", "[15]", "forces.repulsion.k");
    reject("pin_prolif", "1", "pin_prolif");
    reject("pin_prolif", "'true'", "pin_prolif");
    reject("domain", "5", "domain");
    reject("forces", "[]", "forces");
    reject("forces.repulsion", "true", "forces.repulsion");
    reject("membrane", "0.05", "membrane");
    reject("integrator.max_iter", "2.5", "integrator.max_iter");
    reject("limits.max_cells", "'100'", "limits.max_cells");
    reject("stats.interval", "'6'", "stats.interval");
}

static void test_enums(void) {
    reject("forces.membrane_adhesion.mode", "'anchored'", "forces.membrane_adhesion.mode");
    reject("forces.membrane_adhesion.mode", "1", "forces.membrane_adhesion.mode");
    reject("forces.membrane_adhesion.mode", "'Anchor'", "forces.membrane_adhesion.mode");
    reject("forces.adhesion.form", "'Paper'", "forces.adhesion.form");
    reject("integrator.method", "'rk99'", "integrator.method");
    reject("integrator.method", "3", "integrator.method");
    reject("division.mode", "'symmetric'", "division.mode");
    reject("units", "'si'", "units");
    reject("units", "10", "units");
    /* Every documented value is accepted. */
    const char *ok[][2] = {{"forces.membrane_adhesion.mode", "'vertical'"}, {"forces.membrane_adhesion.mode", "'anchor'"},
                           {"forces.adhesion.form", "'paper'"}, {"forces.adhesion.form", "'reference'"},
                           {"units", "'model'"}, {"units", "'paper'"}, {"integrator.method", "'euler'"}};
    for (size_t i = 0; i < sizeof ok / sizeof ok[0]; i++) {
        json_t *sc = sq(BASE), *v = sq(ok[i][1]);
        st_scene_set(sc, ok[i][0], v, NULL);
        st_error e = {0};
        st_sim *s = st_sim_new(sc, -1, &e);
        CHECK(s != NULL, "%s = %s accepted (%s)", ok[i][0], ok[i][1], e.message);
        st_sim_free(s);
        json_decref(v);
        json_decref(sc);
    }
}

#define LIST_SCENE(cells) "{'cycle': {}, 'integrator': {'dt': 0.01}, 'cells': " cells "}"

static void test_cells(void) {
    reject_text("no cells", "{'integrator': {'dt': 0.01}}", "cells");
    reject_text("cells is an array", "{'cells': []}", "cells");
    reject_text("grid and list", "{'cells': {'grid': {}, 'list': []}}", "cells");
    reject_text("neither grid nor list", "{'cells': {}}", "cells");
    reject_text("list not an array", LIST_SCENE("{'list': {}}"), "cells.list");
    reject_text("list element not an object", LIST_SCENE("{'list': [5]}"), "cells.list[0]");
    reject_text("missing x", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0}, {'y': 1, 'z': 0}]}"), "cells.list[1].x");
    reject_text("missing z", LIST_SCENE("{'list': [{'x': 1, 'y': 1}]}"), "cells.list[0].z");
    reject_text("x as a string", LIST_SCENE("{'list': [{'x': '1', 'y': 1, 'z': 0}]}"), "cells.list[0].x");
    reject_text("huge x", LIST_SCENE("{'list': [{'x': 1e300, 'y': 1, 'z': 0}]}"), "cells.list[0].x");
    reject_text("negative age", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'age': -1}]}"), "cells.list[0].age");
    reject_text("negative g1", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'g1': -2}]}"), "cells.list[0].g1");
    reject_text("bad type", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'type': 'stem'}]}"), "cells.list[0].type");
    reject_text("type as a number", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0}, {'x': 2, 'y': 1, 'z': 0, 'type': 1}]}"),
                "cells.list[1].type");
    reject_text("attached as a number", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'attached': 1}]}"), "cells.list[0].attached");
    reject_text("unknown cell field", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'vx': 1}]}"), "cells.list[0].vx");
    reject_text("negative id", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': -1}]}"), "cells.list[0].id");
    reject_text("id as a string", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 'a'}]}"), "cells.list[0].id");
    reject_text("duplicate ids", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 4}, {'x': 2, 'y': 1, 'z': 0, 'id': 4}]}"),
                "cells.list[1].id");
    reject_text("non-mutual siblings",
                LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1, 'sibling': 2, 'age': 0.5},"
                           " {'x': 1, 'y': 1, 'z': 0.5, 'id': 2, 'type': 'diff', 'age': 0.5}]}"),
                "cells.list[0].sibling");
    reject_text("sibling pointing at a third cell",
                LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1, 'sibling': 2, 'age': 0.5},"
                           " {'x': 1, 'y': 1, 'z': 0.5, 'id': 2, 'type': 'diff', 'sibling': 3, 'age': 0.5},"
                           " {'x': 3, 'y': 1, 'z': 0.5, 'id': 3, 'type': 'diff', 'sibling': 2, 'age': 0.5}]}"),
                "cells.list[0].sibling");
    reject_text("sibling names no cell", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1, 'sibling': 9, 'age': 0.5}]}"),
                "cells.list[0].sibling");
    reject_text("sibling names itself", LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1, 'sibling': 1, 'age': 0.5}]}"),
                "cells.list[0].sibling");
    reject_text("siblings of unequal ages",
                LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1, 'sibling': 2, 'age': 0.5},"
                           " {'x': 1, 'y': 1, 'z': 0.5, 'id': 2, 'type': 'diff', 'sibling': 1, 'age': 0.4}]}"),
                "cells.list[0].sibling");
    reject_text("siblings older than M",
                LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1, 'sibling': 2, 'age': 1.5},"
                           " {'x': 1, 'y': 1, 'z': 0.5, 'id': 2, 'type': 'diff', 'sibling': 1, 'age': 1.5}]}"),
                "cells.list[0].sibling");
    reject_text("siblings of the same type",
                LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1, 'sibling': 2, 'age': 0.5},"
                           " {'x': 1, 'y': 1, 'z': 0.5, 'id': 2, 'sibling': 1, 'age': 0.5}]}"),
                "cells.list[0].sibling");
    reject_text("sibling as a string",
                LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1, 'sibling': '2', 'age': 0.5}]}"), "cells.list[0].sibling");
    reject_text("grid nx = 0", LIST_SCENE("{'grid': {'nx': 0}}"), "cells.grid.nx");
    reject_text("grid nx = 2.5", LIST_SCENE("{'grid': {'nx': 2.5}}"), "cells.grid.nx");
    reject_text("grid nx as a string", LIST_SCENE("{'grid': {'nx': '3'}}"), "cells.grid.nx");
    reject_text("grid bad type", LIST_SCENE("{'grid': {'type': 'x'}}"), "cells.grid.type");
    reject_text("grid not an object", LIST_SCENE("{'grid': 3}"), "cells.grid");
    reject_text("list over max_cells",
                "{'limits': {'max_cells': 1}, 'cells': {'list': [{'x': 1, 'y': 1, 'z': 0}, {'x': 2, 'y': 1, 'z': 0}]}}", "cells.list");
    /* The density guard (ST_NL_MAX_NEAR): 14 400 cells in a 6 x 6 x 0.15 CD slab are refused before any pair
     * is visited (the estimate: ~7 000 others per cell); the same cells without pair forces are not, nor 576
     * cells 0.5 x 0.5 x 0.8 CD apart (3.7 times the filled tissue's density; its estimate reads 252). */
#define DENSE_SCENE(forces, nz, dz)                                                                                    \
    "{'domain': {'width': 6, 'depth': 6}, " forces "'integrator': {'dt': 0.0001}, 'limits': {'max_cells': 20000}, "    \
    "'cells': {'grid': {'nx': " nz ", 'ny': " nz ", 'nz': 4, 'dz': " dz "}}}"
    reject_text("cells packed 100 times denser than a tissue",
                DENSE_SCENE("'forces': {'repulsion': {'k': 15}, 'adhesion': {'alpha': 0.02, 'gamma': 7}}, ", "60", "0.05"),
                "cells");
    reject_text("cells packed 100 times denser, repulsion alone", DENSE_SCENE("'forces': {'repulsion': {'k': 15}}, ", "60", "0.05"),
                "cells");
    {
        st_error ed = {0};
        st_sim *sd = build(DENSE_SCENE("", "60", "0.05"), &ed);
        CHECK(sd != NULL, "the same cells without pair forces are accepted (no list to build: %s)", ed.message);
        if (sd) { /* their snapshot, restored with overrides that name a pair force, is refused */
            json_t *snap = st_sim_snapshot(sd), *o = sq("{'forces.repulsion': {'k': 15}}");
            memset(&ed, 0, sizeof ed);
            st_sim *r = st_sim_from_snapshot(snap, o, &ed);
            CHECK(!r && ed.code == ST_ERR_INVALID && !strcmp(ed.field, "cells"),
                  "their snapshot restored with repulsion named is refused naming 'cells' (got '%s': %s)", ed.field,
                  ed.message);
            st_sim_free(r);
            json_decref(o);
            json_decref(snap);
        }
        st_sim_free(sd);
        memset(&ed, 0, sizeof ed);
        sd = build(DENSE_SCENE("'forces': {'repulsion': {'k': 15}, 'adhesion': {'alpha': 0.02, 'gamma': 7}}, ", "12", "0.8"), &ed);
        CHECK(sd != NULL && sd->n == 576, "576 cells 0.5 x 0.5 x 0.8 CD apart are accepted (%s)",
              ed.message);
        st_sim_free(sd);
        memset(&ed, 0, sizeof ed);
        sd = build("{'domain': {'width': 40, 'depth': 40}, 'forces': {'repulsion': {'k': 15}, 'adhesion': {'alpha': 0.02, "
                   "'gamma': 7}}, 'integrator': {'dt': 0.001}, 'cells': {'grid': {'nx': 40, 'ny': 40, 'nz': 3, 'dz': 0.8}}}",
                   &ed);
        CHECK(sd != NULL && sd->n == 4800, "4 800 cells 1 x 1 x 0.8 CD apart are accepted (%s)", ed.message);
        if (sd) { /* a snapshot of them all collapsed into a 0.1 CD cube is refused as its scene would be */
            json_t *snap = st_sim_snapshot(sd), *c = json_object_get(snap, "cells");
            for (const char *const *ax = (const char *const[]){"x", "y", "z", NULL}; *ax; ax++) {
                json_t *col = json_object_get(c, *ax);
                for (size_t k = 0; k < json_array_size(col); k++)
                    json_array_set_new(col, k, json_real(1.0 + 0.1 * (double)(k % 97) / 97.0));
            }
            memset(&ed, 0, sizeof ed);
            st_sim *r = st_sim_from_snapshot(snap, NULL, &ed);
            CHECK(!r && ed.code == ST_ERR_INVALID && !strcmp(ed.field, "cells") && strstr(ed.message, "densely"),
                  "a snapshot of 4 800 cells in a 0.1 CD cube is refused naming 'cells' (got '%s': %s)", ed.field, ed.message);
            st_sim_free(r);
            json_decref(snap);
        }
        st_sim_free(sd);
    }
#undef DENSE_SCENE
    { /* A clump among sparse cells: 9 000 cells in a 1 CD cube and 12 000 on a 150 x 80 CD base around it average
       * ~1 950 others in reach (within the first bound), but one cell has ~9 000 (past the second). */
        json_t *list = json_array();
        for (int k = 0; k < 9000; k++)
            json_array_append_new(list, json_pack("{s:f, s:f, s:f}", "x", 75.0 + (k % 21) / 21.0, "y",
                                                  40.0 + (k / 21 % 21) / 21.0, "z", (k / 441) / 21.0));
        for (int k = 0; k < 12000; k++)
            json_array_append_new(list, json_pack("{s:f, s:f, s:f}", "x", 0.5 + k % 150, "y", 0.5 + (k / 150) % 80, "z", 0.0));
        json_t *sc = json_pack("{s:{s:f, s:f}, s:{s:{s:f}, s:{s:f, s:f}}, s:{s:f}, s:{s:i}, s:{s:o}}", "domain", "width",
                               150.0, "depth", 80.0, "forces", "repulsion", "k", 15.0, "adhesion", "alpha", 0.02, "gamma",
                               7.0, "integrator", "dt", 1e-4, "limits", "max_cells", 30000, "cells", "list", list);
        st_error ed = {0};
        st_sim *sd = st_sim_new(sc, -1, &ed);
        CHECK(!sd && ed.code == ST_ERR_INVALID && !strcmp(ed.field, "cells") && strstr(ed.message, "within reach of one"),
              "9 000 cells clumped in a 1 CD cube among 12 000 sparse ones are refused naming 'cells' (got '%s': %s)",
              ed.field, ed.message);
        st_sim_free(sd);
        json_decref(sc);
    }
    /* Valid lists: a well-formed pair; ids given for some cells only. */
    st_error e = {0};
    st_sim *s = build(LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1, 'sibling': 2, 'age': 0.5},"
                                 " {'x': 1, 'y': 1, 'z': 0.5, 'id': 2, 'type': 'diff', 'sibling': 1, 'age': 0.5}]}"),
                      &e);
    CHECK(s && s->sib[0] == 1 && s->sib[1] == 0, "a mutual pair of equal ages below M links (%s)", e.message);
    st_sim_free(s);
    memset(&e, 0, sizeof e);
    s = build(LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0, 'id': 1}, {'x': 2, 'y': 1, 'z': 0}, {'x': 3, 'y': 1, 'z': 0}]}"), &e);
    CHECK(s != NULL, "ids given for some cells only: the others get fresh unique ids (got: '%s' %s)", e.field, e.message);
    if (s) CHECK(s->id[0] == 1 && s->id[1] != 1 && s->id[2] != 1 && s->id[1] != s->id[2], "ids unique");
    st_sim_free(s);
    memset(&e, 0, sizeof e);
    s = build(LIST_SCENE("{'list': [{'x': 1, 'y': 1, 'z': 0}, {'x': 2, 'y': 1, 'z': 0, 'id': 1}]}"), &e);
    CHECK(s != NULL, "an explicit id equal to an earlier cell's implicit index is accepted (got: '%s' %s)", e.field, e.message);
    st_sim_free(s);
    /* Positions outside the box are wrapped, the next id follows the largest. */
    memset(&e, 0, sizeof e);
    s = build(LIST_SCENE("{'list': [{'x': -1, 'y': 12.5, 'z': 0, 'id': 40}]}"), &e);
    CHECK(s && s->pos[0] == 9 && s->pos[1] == 2.5, "list positions are wrapped into the box (%g, %g)", s ? s->pos[0] : 0,
          s ? s->pos[1] : 0);
    CHECK(s && s->next_id == 41, "the next id follows the largest given id");
    st_sim_free(s);
}

static void test_phases(void) {
    const char *P = "{'cells': {'grid': {'nx': 2, 'ny': 2}}, 'integrator': {'dt': 0.01}, 'forces': {'repulsion': {'k': 15}}, ";
    char buf[2048];
    struct {
        const char *what, *phases, *field;
    } cases[] = {
        {"empty phases", "'phases': []", "phases"},
        {"hours beside phases (it would be ignored)", "'hours': 5, 'phases': [{'hours': 1}]", "hours"},
        {"phases as a number", "'phases': 5", "phases"},
        {"phases as an object", "'phases': {}", "phases"},
        {"phase not an object", "'phases': [5]", "phases[0]"},
        {"first of two phases without hours", "'phases': [{'name': 'a'}, {'name': 'b', 'hours': 1}]", "phases[0].hours"},
        {"negative hours", "'phases': [{'hours': -1}]", "phases[0].hours"},
        {"zero hours", "'phases': [{'hours': 1}, {'hours': 0}]", "phases[1].hours"},
        {"hours as a string", "'phases': [{'hours': '5'}]", "phases[0].hours"},
        {"unknown phase field", "'phases': [{'hours': 1}, {'hours': 1, 'foo': 2}]", "phases[1].foo"},
        {"name not a string", "'phases': [{'hours': 1, 'name': 5}]", "phases[0].name"},
        {"set not an object", "'phases': [{'hours': 1, 'set': 5}]", "phases[0].set"},
        {"set changes cells", "'phases': [{'hours': 1, 'set': {'cells': {}}}]", "phases[0].set.cells"},
        {"set changes the seed", "'phases': [{'hours': 1, 'set': {'seed': 2}}]", "phases[0].set.seed"},
        {"set changes a cells field", "'phases': [{'hours': 1}, {'hours': 1, 'set': {'cells.grid.nx': 3}}]",
         "phases[1].set.cells.grid.nx"},
        {"set changes the base", "'phases': [{'hours': 1}, {'hours': 1, 'set': {'domain.width': 20}}]",
         "phases[1].set"},
        {"set changes the base (object)", "'phases': [{'hours': 1}, {'hours': 1, 'set': {'domain': {'depth': 20}}}]",
         "phases[1].set"},
        {"set out of range", "'phases': [{'hours': 1}, {'hours': 1, 'set': {'forces.repulsion.k': -1}}]",
         "phases[1].set.forces.repulsion.k"},
        {"set unknown path", "'phases': [{'hours': 1}, {'hours': 1, 'set': {'forces.repulsion.kk': 1}}]",
         "phases[1].set.forces.repulsion.kk"},
        {"set bad enum", "'phases': [{'hours': 1, 'set': {'integrator.method': 'nope'}}]", "phases[0].set.integrator.method"},
        {"set wrong type", "'phases': [{'hours': 1, 'set': {'pin_prolif': 1}}]", "phases[0].set.pin_prolif"},
        {"set object with an unknown key", "'phases': [{'hours': 1}, {'hours': 1, 'set': {'forces.repulsion': {'kk': 1}}}]",
         "phases[1].set.forces.repulsion.kk"},
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        snprintf(buf, sizeof buf, "%s%s}", P, cases[i].phases);
        reject_text(cases[i].what, buf, cases[i].field);
    }
    /* A valid protocol: parameters change at the start of each phase, cumulatively. */
    snprintf(buf, sizeof buf,
             "%s'phases': [{'name': 'a', 'hours': 0.05, 'set': {'forces.repulsion.k': 30}},"
             " {'name': 'b', 'hours': 0.05, 'set': {'pin_prolif': true}}, {'name': 'c'}]}",
             P);
    st_error e = {0};
    st_sim *s = build(buf, &e);
    CHECK(s != NULL, "three-phase protocol builds (%s)", e.message);
    if (s) {
        CHECK(s->nphases == 3 && s->phases[0].p.k == 30 && s->phases[1].p.k == 30 && s->phases[1].p.pin_prolif &&
                  s->phases[2].p.pin_prolif && !s->phases[0].p.pin_prolif,
              "phase sets are cumulative");
        CHECK(fabs(s->phases[0].t_end - 0.05) < 1e-12 && fabs(s->phases[1].t_end - 0.1) < 1e-12 && isinf(s->phases[2].t_end),
              "phase ends 0.05, 0.1, open");
        st_sim_step(s, 5, NULL, &e);
        CHECK(st_sim_phase(s) == 1 && !strcmp(st_sim_phase_name(s), "b"), "phase b from t = 0.05 (%s at t %.4f)", st_sim_phase_name(s),
              st_sim_time(s));
        CHECK(isinf(st_sim_end_time(s)) && !st_sim_finished(s), "open-ended last phase: never finished");
    }
    st_sim_free(s);
}

static void test_overrides(void) {
    json_t *sc = sq(BASE);
    st_error e = {0};
    CHECK(st_scene_set_arg(sc, "forces.repulsion.k=20", &e) == ST_OK, "set_arg k=20");
    CHECK(st_scene_set_arg(sc, "forces.membrane_adhesion.mode=vertical", &e) == ST_OK, "set_arg bare string");
    CHECK(st_scene_set_arg(sc, "pin_prolif=true", &e) == ST_OK, "set_arg boolean");
    CHECK(st_scene_set_arg(sc, "forces.rotational={\"k_phi\": 5}", &e) == ST_OK, "set_arg object");
    CHECK(st_scene_set_arg(sc, "domain.width=8", &e) == ST_OK, "set_arg width");
    json_t *fz = json_object_get(json_object_get(json_object_get(sc, "forces"), "membrane_adhesion"), "mode");
    CHECK(json_is_string(fz) && !strcmp(json_string_value(fz), "vertical"), "bare value stored as a JSON string");
    st_sim *s = st_sim_new(sc, -1, &e);
    CHECK(s && s->P->k == 20 && s->P->membrane_mode == ST_MEMBRANE_VERTICAL && s->P->pin_prolif && s->P->k_phi == 5 &&
              s->P->width == 8,
          "overrides reach the parameters (%s)", e.message);
    st_sim_free(s);
    json_decref(sc);

    /* A refused override leaves the scene as it was (a fuzzer's find: a value that is not UTF-8 text was
     * refused after forces.rotational had been created on the way to it). */
    {
        json_t *a = sq(BASE), *b = json_deep_copy(a);
        memset(&e, 0, sizeof e);
        CHECK(st_scene_set_arg(a, "forces.rotational.k_phi=6\x0e\xc2", &e) == ST_ERR_INVALID &&
                  !strcmp(e.field, "forces.rotational.k_phi") && strstr(e.message, "UTF-8") && json_equal(a, b),
              "a value that is neither JSON nor UTF-8 is refused naming the path, the scene unchanged (%s)", e.message);
        memset(&e, 0, sizeof e);
        CHECK(st_scene_set(a, "forces.rotational.k_phi", NULL, &e) == ST_ERR_INVALID && json_equal(a, b),
              "st_scene_set without a value is refused, the scene unchanged (%s)", e.message);
        memset(&e, 0, sizeof e);
        CHECK(st_scene_set(a, "forces.rotational\xc2.k_phi", json_integer(1), &e) == ST_ERR_INVALID && json_equal(a, b),
              "a path that is not UTF-8 is refused, the scene unchanged (%s)", e.message);
        memset(&e, 0, sizeof e);
        CHECK(st_scene_set(a, "forces.repulsion.k.x", json_integer(1), &e) == ST_ERR_INVALID && json_equal(a, b),
              "a path crossing a number is refused, the scene unchanged (%s)", e.message);
        /* ... in place: a pointer into a part it did not touch stays good (a review's find: a version that
         * replaced the scene's contents by a changed copy left it dangling). */
        /* A refusal after the phases' part would have changed them: nothing changes either. */
        json_t *ph = json_loads("{\"forces\": 5, \"phases\": [{\"hours\": 1, \"set\": {\"forces.repulsion.k\": 3}}]}", 0, NULL);
        json_t *ph0 = json_deep_copy(ph);
        memset(&e, 0, sizeof e);
        CHECK(ph && st_scene_set_arg(ph, "forces.repulsion.k=4", &e) == ST_ERR_INVALID && json_equal(ph, ph0),
              "an override refused at the scene leaves the phases' settings as they were (%s)", e.message);
        json_decref(ph);
        json_decref(ph0);
        json_t *rep = json_object_get(json_object_get(a, "forces"), "repulsion");
        memset(&e, 0, sizeof e);
        CHECK(rep && st_scene_set_arg(a, "forces.adhesion.alpha=0.05", &e) == ST_OK &&
                  json_object_get(json_object_get(a, "forces"), "repulsion") == rep,
              "an override leaves the objects it does not change in place (%s)", e.message);
        json_decref(a);
        json_decref(b);
    }
    sc = sq(BASE);
    memset(&e, 0, sizeof e);
    CHECK(st_scene_set_arg(sc, "noequals", &e) == ST_ERR_INVALID && !strcmp(e.field, "set"), "'noequals' refused (field '%s')", e.field);
    memset(&e, 0, sizeof e);
    CHECK(st_scene_set_arg(sc, "=5", &e) == ST_ERR_INVALID && !strcmp(e.field, "set"), "'=5' refused (field '%s')", e.field);
    memset(&e, 0, sizeof e);
    json_t *one = json_integer(1);
    CHECK(st_scene_set(sc, "domain.width.x", one, &e) == ST_ERR_INVALID && !strcmp(e.field, "domain.width.x"),
          "path through a number refused (field '%s')", e.field);
    memset(&e, 0, sizeof e);
    CHECK(st_scene_set(sc, "", one, &e) == ST_ERR_INVALID && !strcmp(e.field, "set"), "empty path refused");
    {
        /* An empty inner segment: refused by st_scene_set, or at the latest by st_sim_new. */
        json_t *c2 = json_deep_copy(sc);
        memset(&e, 0, sizeof e);
        st_status r1 = st_scene_set(c2, "forces..k", one, &e);
        st_sim *s2 = r1 == ST_OK ? st_sim_new(c2, -1, &e) : NULL;
        CHECK(r1 == ST_ERR_INVALID || (!s2 && e.code == ST_ERR_INVALID && !strncmp(e.field, "forces.", 7)),
              "path with an empty segment refused (field '%s')", e.field);
        st_sim_free(s2);
        json_decref(c2);
    }
    json_decref(one);
    /* Invalid values are caught when the scene is built, naming the field. */
    memset(&e, 0, sizeof e);
    st_scene_set_arg(sc, "forces.repulsion.k=-3", &e);
    s = st_sim_new(sc, -1, &e);
    CHECK(!s && !strcmp(e.field, "forces.repulsion.k"), "override k=-3 rejected at build (field '%s')", e.field);
    json_decref(sc);
    sc = sq(BASE);
    memset(&e, 0, sizeof e);
    st_scene_set_arg(sc, "forces.repulsion.k=abc", &e);
    s = st_sim_new(sc, -1, &e);
    CHECK(!s && !strcmp(e.field, "forces.repulsion.k"), "override k=abc (string) rejected at build (field '%s')", e.field);
    json_decref(sc);
    /* Creating a component through a path. */
    sc = sq("{'cells': {'grid': {'nx': 2, 'ny': 2}}}");
    json_t *v = json_real(3.5);
    st_scene_set(sc, "forces.rotational.k_phi", v, NULL);
    json_decref(v);
    memset(&e, 0, sizeof e);
    s = st_sim_new(sc, -1, &e);
    CHECK(s && s->P->has_rotational && s->P->k_phi == 3.5 && !s->P->has_repulsion, "set creates the intermediate objects");
    st_sim_free(s);
    json_decref(sc);

    /* st_sim_set on a live simulation: validated as a whole, nothing changes on error. */
    s = build(BASE, &e);
    json_t *ov = sq("{'forces.repulsion.k': 30, 'forces.adhesion.alpha': -1}");
    memset(&e, 0, sizeof e);
    CHECK(st_sim_set(s, ov, &e) == ST_ERR_INVALID && !strcmp(e.field, "forces.adhesion.alpha") && s->P->k == 15,
          "st_sim_set with one bad value: refused naming it ('%s'), k unchanged", e.field);
    json_decref(ov);
    ov = sq("{'cells.grid.nx': 4}");
    memset(&e, 0, sizeof e);
    CHECK(st_sim_set(s, ov, &e) == ST_ERR_INVALID && !strcmp(e.field, "cells.grid.nx"), "st_sim_set cannot change cells ('%s')", e.field);
    json_decref(ov);
    ov = sq("{'domain.width': 7}");
    memset(&e, 0, sizeof e);
    CHECK(st_sim_set(s, ov, &e) == ST_ERR_INVALID && !strcmp(e.field, "domain"), "st_sim_set cannot change the domain ('%s')", e.field);
    json_decref(ov);
    ov = sq("{'limits.max_cells': 2}");
    memset(&e, 0, sizeof e);
    CHECK(st_sim_set(s, ov, &e) == ST_ERR_INVALID && !strcmp(e.field, "limits.max_cells"),
          "st_sim_set cannot lower max_cells below the cells there are ('%s')", e.field);
    json_decref(ov);
    ov = sq("{'forces.repulsion.k': 30, 'integrator.dt': 0.004}");
    memset(&e, 0, sizeof e);
    CHECK(st_sim_set(s, ov, &e) == ST_OK && s->P->k == 30 && s->P->dt == 0.004 && st_sim_dt(s) == 0.004, "st_sim_set applies valid overrides");
    json_decref(ov);
    st_sim_free(s);
}

/* A user's override wins over a phase's own setting of the field (the
 * presets' fill pins the proliferative cells in its set); 'hours' of a
 * scene with phases is refused rather than ignored. */
static void test_override_beats_phases(void) {
    const char *PB = "{'cells': {'grid': {'nx': 2, 'ny': 2}}, 'integrator': {'dt': 0.01}, 'forces': {'repulsion': {'k': 15}},"
                     " 'phases': [{'name': 'fill', 'hours': 1, 'set': {'pin_prolif': true, 'forces.repulsion': {'k': 20}}},"
                     " {'name': 'rest', 'hours': 1, 'set': {'pin_prolif': false, 'forces.repulsion.k': 25}}]}";
    json_t *sc = sq(PB);
    st_error e = {0};
    CHECK(st_scene_set_arg(sc, "pin_prolif=false", &e) == ST_OK && st_scene_set_arg(sc, "forces.repulsion.k=30", &e) == ST_OK,
          "overrides of fields the phases set are taken (%s)", e.message);
    st_sim *s = st_sim_new(sc, -1, &e);
    CHECK(s && !s->phases[0].p.pin_prolif && !s->phases[1].p.pin_prolif && s->phases[0].p.k == 30 &&
              s->phases[1].p.k == 30,
          "the override holds in every phase (%s)", e.message);
    st_sim_free(s);
    json_decref(sc);
    sc = sq(PB);
    memset(&e, 0, sizeof e);
    CHECK(st_scene_set_arg(sc, "hours=5", &e) == ST_ERR_INVALID && !strcmp(e.field, "hours"),
          "'hours' of a scene with phases refused, not ignored (field '%s')", e.field);
    memset(&e, 0, sizeof e);
    CHECK(st_scene_set_arg(sc, "forces.nope.k=1", &e) == ST_ERR_INVALID && !strcmp(e.field, "forces.nope.k"),
          "an unknown override path is named whole (field '%s')", e.field);
    json_decref(sc);
    /* Live: st_sim_set of a field the current phase set. */
    s = build(PB, &e);
    json_t *ov = sq("{'pin_prolif': false}");
    CHECK(s && st_sim_set(s, ov, &e) == ST_OK && !s->P->pin_prolif && !s->phases[0].p.pin_prolif,
          "st_sim_set of a phase's field takes effect now (%s)", e.message);
    json_decref(ov);
    st_sim_free(s);
}

static void test_presets(void) {
    const char *const *names = st_scene_preset_names();
    const char *need[] = {"paper-fill", "paper-base", "paper-rotational", "paper-restrained", "relax"};
    for (int k = 0; k < 5; k++) {
        int found = 0;
        for (int i = 0; names[i]; i++) found |= !strcmp(names[i], need[k]);
        CHECK(found, "preset %s is listed", need[k]);
    }
    int n = 0;
    for (int i = 0; names[i]; i++, n++) {
        json_t *sc = st_scene_preset(names[i]);
        st_error e = {0};
        st_sim *s = sc ? st_sim_new(sc, -1, &e) : NULL;
        CHECK(s != NULL, "preset %s builds (%s)", names[i], e.message);
        if (s) {
            long done = 0;
            st_status rc = st_sim_step(s, 10, &done, &e);
            /* The stiff cases of NUMERICS.md are meant to be unstable with euler:
             * then the guard must say so and keep a finite state. */
            int fin = 1;
            for (int k = 0; k < 3 * s->n; k++) fin &= isfinite(s->pos[k]);
            CHECK(fin && ((rc == ST_OK && done == 10) || (rc == ST_ERR_UNSTABLE && !strcmp(e.field, "integrator.dt"))),
                  "preset %s steps or reports unstable with a finite state (%s: %s)", names[i], st_status_name(rc), e.message);
            json_t *nm = json_object_get(sc, "name");
            CHECK(json_is_string(nm) && !strcmp(json_string_value(nm), names[i]), "preset %s carries its own name", names[i]);
        }
        st_sim_free(s);
        json_decref(sc);
    }
    CHECK(n >= 5, "%d presets", n);
    CHECK(st_scene_preset("nope") == NULL && st_scene_preset(NULL) == NULL, "unknown preset -> NULL");
    st_error e = {0};
    json_t *arg = json_string("nope");
    CHECK(st_scene_resolve(arg, &e) == NULL && !strcmp(e.field, "scene"), "resolve of an unknown name names 'scene'");
    json_decref(arg);
    memset(&e, 0, sizeof e);
    arg = json_integer(3);
    CHECK(st_scene_resolve(arg, &e) == NULL && !strcmp(e.field, "scene"), "resolve of a number names 'scene'");
    json_decref(arg);

    /* Contents of the paper presets. */
    json_t *sc = st_scene_preset("paper-fill");
    st_sim *s = st_sim_new(sc, -1, &e);
    CHECK(s && s->n == 100 && s->P->pin_prolif && fabs(st_sim_end_time(s) - 504) < 1e-9 && s->P->k == 15 && s->P->alpha == 0.02 &&
              s->P->gamma == 7 && s->P->alpha_prolif == 50 && s->P->alpha_diff == 0 && s->P->membrane_mode == ST_MEMBRANE_ANCHOR &&
              s->P->detach == 1.5 && s->P->spring_length == 1e-3 && fabs(s->P->dt - 1.0 / 120) < 1e-18 && !s->P->has_rotational &&
              s->P->slough_height == 10 && s->P->width == 10 && s->P->depth == 10,
          "paper-fill: 100 cells, pinned, 504 h, MODEL.md parameters");
    int grid_ok = 1;
    for (int i = 0; s && i < s->n; i++) {
        double fx = s->pos[3 * i] - floor(s->pos[3 * i]), fy = s->pos[3 * i + 1] - floor(s->pos[3 * i + 1]);
        grid_ok &= s->pos[3 * i + 2] == 0 && s->type[i] == 0 && fabs(fx - 0.5) < 1e-12 && fabs(fy - 0.5) < 1e-12;
    }
    CHECK(grid_ok, "paper-fill: prolif cells on the unit grid at z = 0");
    st_sim_free(s);
    json_decref(sc);
    sc = st_scene_preset("paper-base");
    s = st_sim_new(sc, -1, &e);
    CHECK(s && s->nphases == 2 && s->phases[0].p.pin_prolif && !s->phases[1].p.pin_prolif && fabs(s->phases[0].t_end - 504) < 1e-9 &&
              !s->phases[1].p.has_rotational,
          "paper-base: fill 504 h pinned, then release unpinned, no rotation");
    st_sim_free(s);
    json_decref(sc);
    sc = st_scene_preset("paper-rotational");
    s = st_sim_new(sc, -1, &e);
    CHECK(s && s->nphases == 2 && s->phases[1].p.has_rotational && s->phases[1].p.k_phi == 1 && !s->phases[1].p.pin_prolif,
          "paper-rotational: release with k_phi = 1");
    st_sim_free(s);
    json_decref(sc);
    sc = st_scene_preset("paper-restrained");
    s = st_sim_new(sc, -1, &e);
    CHECK(s && s->nphases == 2 && s->phases[1].p.pin_prolif, "paper-restrained: pinned after the fill");
    st_sim_free(s);
    json_decref(sc);
    sc = st_scene_preset("relax");
    s = st_sim_new(sc, -1, &e);
    CHECK(s && !s->P->has_cycle && !s->P->has_membrane && !s->P->has_slough && s->P->has_repulsion, "relax: mechanics only");
    if (s) {
        json_t *c = st_sim_components_json(s);
        char *t = json_dumps(c, JSON_COMPACT);
        CHECK(!strstr(t, "cycle") && !strstr(t, "membrane") && !strstr(t, "slough") && strstr(t, "repulsion"),
              "relax lists only the components it built: %s", t);
        free(t);
        json_decref(c);
    }
    st_sim_free(s);
    json_decref(sc);
}

static json_t *param_row(json_t *tab, const char *path) {
    size_t i;
    json_t *r;
    json_array_foreach(tab, i, r) if (!strcmp(json_string_value(json_object_get(r, "path")), path)) return r;
    return NULL;
}

static void test_params_table(void) {
    json_t *tab = st_scene_params_json();
    CHECK(json_is_array(tab) && json_array_size(tab) > 30, "parameter table has %zu rows", json_array_size(tab));
    struct {
        const char *path;
        double def;
    } nums[] = {{"forces.repulsion.k", 15},
                {"forces.adhesion.alpha", 0.02},
                {"forces.adhesion.gamma", 7},
                {"forces.membrane_adhesion.alpha_prolif", 50},
                {"forces.membrane_adhesion.alpha_diff", 0},
                {"forces.membrane_adhesion.detach", 1.5},
                {"forces.rotational.k_phi", 1},
                {"membrane.jiggle", 0.05},
                {"cycle.m", 1},
                {"cycle.g1_base", 3},
                {"cycle.g1_spread", 4},
                {"cycle.s", 5},
                {"cycle.g2", 4},
                {"division.spring_length", 1e-3},
                {"integrator.dt", 1.0 / 120},
                {"stats.interval", 6},
                {"domain.width", 10},
                {"domain.depth", 10},
                {"domain.height", 10},
                {"limits.movement_threshold", 1.5}};
    for (size_t i = 0; i < sizeof nums / sizeof nums[0]; i++) {
        json_t *r = param_row(tab, nums[i].path);
        json_t *d = r ? json_object_get(r, "default") : NULL;
        CHECK(d && fabs(json_number_value(d) - nums[i].def) <= 1e-15 * (1 + nums[i].def), "params: %s default %g (%g)", nums[i].path,
              nums[i].def, d ? json_number_value(d) : NAN);
    }
    json_t *r = param_row(tab, "forces.membrane_adhesion.mode");
    CHECK(r && !strcmp(json_string_value(json_object_get(r, "default")), "anchor"), "params: membrane mode default anchor");
    r = param_row(tab, "forces.adhesion.form");
    CHECK(r && !strcmp(json_string_value(json_object_get(r, "default")), "reference"), "params: adhesion form default reference");
    r = param_row(tab, "pin_prolif");
    CHECK(r && json_is_false(json_object_get(r, "default")), "params: pin_prolif default false");
    r = param_row(tab, "integrator.method");
    CHECK(r && !strcmp(json_string_value(json_object_get(r, "default")), "euler"), "params: integrator default euler");
    r = param_row(tab, "forces.repulsion.k");
    CHECK(r && json_number_value(json_object_get(r, "paper_units_scale")) == 10, "params: k scales with paper units");
    r = param_row(tab, "forces.adhesion.gamma");
    CHECK(r && !json_object_get(r, "paper_units_scale"), "params: gamma does not scale");
    /* Every row is documented; every number row with a default is accepted at its default. */
    size_t i;
    int docs = 1, accepted = 1, tried = 0;
    json_array_foreach(tab, i, r) {
        const char *doc = json_string_value(json_object_get(r, "doc"));
        docs &= doc && strlen(doc) > 5 && json_is_string(json_object_get(r, "type"));
        const char *type = json_string_value(json_object_get(r, "type"));
        json_t *d = json_object_get(r, "default");
        if (!d || strcmp(type, "number")) continue;
        json_t *sc = sq(BASE);
        st_scene_set(sc, json_string_value(json_object_get(r, "path")), d, NULL);
        st_error e = {0};
        st_sim *s = st_sim_new(sc, -1, &e);
        tried++;
        if (!s) {
            accepted = 0;
            fprintf(stderr, "default of %s refused: %s\n", json_string_value(json_object_get(r, "path")), e.message);
        }
        st_sim_free(s);
        json_decref(sc);
    }
    CHECK(docs, "every parameter row has a type and a doc");
    CHECK(accepted && tried > 20, "every numeric default is within its own range (%d tried)", tried);
    /* Defaults in the table are the ones a scene gets when it omits the field. */
    json_t *sc = sq("{'cells': {'grid': {'nx': 1, 'ny': 1}}, 'forces': {'repulsion': {}, 'adhesion': {}, 'membrane_adhesion': {},"
                    " 'rotational': {}}, 'cycle': {}, 'membrane': {}, 'slough': {}}");
    st_error e = {0};
    st_sim *s = st_sim_new(sc, -1, &e);
    CHECK(s && s->P->k == 15 && s->P->alpha == 0.02 && s->P->gamma == 7 && s->P->alpha_prolif == 50 && s->P->k_phi == 1 &&
              s->P->jiggle == 0.05 && s->P->m == 1 && s->P->g1_base == 3 && s->P->g1_spread == 4 && s->P->s == 5 && s->P->g2 == 4 &&
              s->P->spring_length == 1e-3 && s->P->slough_height == 10 && s->P->dt == 1.0 / 120,
          "empty components take the documented defaults");
    st_sim_free(s);
    json_decref(sc);
    json_decref(tab);
}

static void test_units(void) {
    st_error e = {0};
    st_sim *s = build("{'units': 'paper', 'cells': {'grid': {'nx': 1, 'ny': 1}}, 'forces': {'repulsion': {'k': 150},"
                      " 'adhesion': {'alpha': 0.2, 'gamma': 7}, 'membrane_adhesion': {'alpha_prolif': 500, 'alpha_diff': 30, 'detach': 1.5},"
                      " 'rotational': {'k_phi': 50}}, 'integrator': {'dt': 0.01}, 'division': {'spring_length': 0.01}}",
                      &e);
    CHECK(s != NULL, "paper-units scene builds (%s)", e.message);
    if (s) {
        CHECK_NEAR(s->P->k, 15, 1e-12, "paper units: k 150 -> 15");
        CHECK_NEAR(s->P->alpha, 0.02, 1e-15, "paper units: alpha 0.2 -> 0.02");
        CHECK_NEAR(s->P->alpha_prolif, 50, 1e-12, "paper units: alpha* 500 -> 50");
        CHECK_NEAR(s->P->alpha_diff, 3, 1e-12, "paper units: alpha*_diff 30 -> 3");
        CHECK_NEAR(s->P->k_phi, 5, 1e-12, "paper units: k_phi 50 -> 5");
        CHECK(s->P->gamma == 7 && s->P->detach == 1.5 && s->P->dt == 0.01 && s->P->spring_length == 0.01,
              "paper units: non-force fields unchanged");
    }
    st_sim_free(s);
    /* Defaults are model units whatever the scene's units. */
    s = build("{'units': 'paper', 'cells': {'grid': {'nx': 1, 'ny': 1}}, 'forces': {'repulsion': {}}}", &e);
    CHECK(s && s->P->k == 15, "paper units: an omitted k keeps the model default 15");
    st_sim_free(s);
    s = build("{'units': 'model', 'cells': {'grid': {'nx': 1, 'ny': 1}}, 'forces': {'repulsion': {'k': 150}}}", &e);
    CHECK(s && s->P->k == 150, "model units: k 150 stays 150");
    st_sim_free(s);
    /* Overrides of a paper-units scene are paper units too (one convention per scene). */
    json_t *sc = sq("{'units': 'paper', 'cells': {'grid': {'nx': 1, 'ny': 1}}, 'forces': {'repulsion': {'k': 150}}}");
    st_scene_set_arg(sc, "forces.repulsion.k=300", &e);
    s = st_sim_new(sc, -1, &e);
    CHECK(s && fabs(s->P->k - 30) < 1e-12, "paper units: override k=300 -> 30");
    st_sim_free(s);
    json_decref(sc);
}

/* A host's bound on the cells (st_sim_new_capped, st_sim_from_snapshot_capped: stratumd --max-cells). */
static const char *CAP_G = "{'domain': {'width': 30, 'depth': 30}, 'integrator': {'dt': 0.01}, 'cycle': {}, "
                           "'forces': {'repulsion': {'k': 15}}, 'cells': {'grid': {'nx': %d, 'ny': %d}}%s}";

static json_t *cap_scene(int nx, const char *extra) {
    char buf[1024];
    snprintf(buf, sizeof buf, CAP_G, nx, nx, extra);
    return sq(buf);
}

/* The nx x nx grid scene with extra, created under cap 500: refused naming field. */
static void cap_refuses(int nx, const char *extra, const char *field, const char *what) {
    json_t *sc = cap_scene(nx, extra);
    st_error e = {0};
    st_sim *s = st_sim_new_capped(sc, -1, 500, &e);
    CHECK(!s && e.code == ST_ERR_INVALID && !strcmp(e.field, field), "cap 500: %s, refused naming %s (got '%s': %s)", what,
          field, e.field, e.message);
    st_sim_free(s);
    json_decref(sc);
}

/* A snapshot of the nx x nx grid scene with extra (uncapped). */
static json_t *cap_snapshot(int nx, const char *extra) {
    json_t *sc = cap_scene(nx, extra);
    st_error e = {0};
    st_sim *s = st_sim_new(sc, -1, &e);
    json_t *snap = s ? st_sim_snapshot(s) : NULL;
    st_sim_free(s);
    json_decref(sc);
    return snap;
}

static void test_cells_cap(void) {
    st_error e = {0};
    /* The default (100 000) becomes the bound; the same scene uncapped keeps it. */
    json_t *sc = cap_scene(20, ", 'phases': [{'hours': 1}, {'hours': 1, 'set': {'pin_prolif': true}}]");
    st_sim *s = st_sim_new_capped(sc, -1, 500, &e);
    CHECK(s && s->phases[0].p.max_cells == 500 && s->phases[1].p.max_cells == 500,
          "cap 500: the default limits.max_cells of both phases lowered to it (%s)", e.message);
    if (s) { /* a live set above the bound is refused and changes nothing; within it, taken */
        json_t *o = sq("{'limits.max_cells': 501}");
        memset(&e, 0, sizeof e);
        CHECK(st_sim_set(s, o, &e) == ST_ERR_INVALID && !strcmp(e.field, "limits.max_cells") &&
                  strstr(e.message, "--max-cells") && s->P->max_cells == 500,
              "cap 500: a live limits.max_cells = 501 is refused naming it, nothing changed (got '%s': %s)", e.field,
              e.message);
        json_decref(o);
        o = sq("{'limits.max_cells': 450}");
        memset(&e, 0, sizeof e);
        CHECK(st_sim_set(s, o, &e) == ST_OK && s->P->max_cells == 450, "cap 500: a live limits.max_cells = 450 is taken");
        json_decref(o);
    }
    st_sim_free(s);
    memset(&e, 0, sizeof e);
    s = st_sim_new(sc, -1, &e);
    CHECK(s && s->P->max_cells == 100000, "uncapped: the default limits.max_cells stays 100 000");
    st_sim_free(s);
    json_decref(sc);
    /* Named above the bound, at the top level or in a phase's set (named as the phase wrote it); more cells than
     * the bound, refused before they are made (the grid names itself). */
    cap_refuses(20, ", 'limits': {'max_cells': 501}", "limits.max_cells", "limits.max_cells = 501");
    cap_refuses(20, ", 'limits': {'max_cells': 400}, 'phases': [{'hours': 1}, {'hours': 1, 'set': {'limits.max_cells': 900}}]",
                "phases[1].set.limits.max_cells", "a phase's limits.max_cells = 900");
    cap_refuses(20, ", 'limits.max_cells': 501", "limits.max_cells", "limits.max_cells = 501 as a dotted key");
    cap_refuses(30, "", "cells.grid", "a grid of 900 cells");
    { /* the work-precision report of a posted scene runs it under the bound too */
        json_t *g = cap_scene(30, ""), *opts = sq("{'quick': true, 'hours': 0.01}");
        memset(&e, 0, sizeof e);
        json_t *rep = st_bench_numerics_capped(g, opts, 500, &e);
        CHECK(!rep && e.code == ST_ERR_INVALID && !strcmp(e.field, "cells.grid"),
              "cap 500: bench numerics of a scene of 900 cells refused naming cells.grid (got '%s': %s)", e.field,
              e.message);
        json_decref(rep);
        json_decref(opts);
        json_decref(g);
    }
    /* A phase whose set replaces "limits" without max_cells gets the default again: lowered, not refused. */
    sc = cap_scene(20, ", 'limits': {'max_cells': 400}, 'phases': [{'hours': 1}, {'hours': 1, 'set': {'limits': "
                       "{'movement_threshold': 1}}}]");
    memset(&e, 0, sizeof e);
    s = st_sim_new_capped(sc, -1, 500, &e);
    CHECK(s && s->phases[0].p.max_cells == 400 && s->phases[1].p.max_cells == 500,
          "cap 500: a phase's set replacing limits without max_cells: its default lowered to the bound (%s)", e.message);
    st_sim_free(s);
    json_decref(sc);
    /* Snapshots: one of 900 cells is refused naming cells; one whose scene names 5 000 is refused naming the
     * field, and restored with an override within the bound. */
    json_t *snap = cap_snapshot(30, "");
    memset(&e, 0, sizeof e);
    s = snap ? st_sim_from_snapshot_capped(snap, NULL, 500, &e) : NULL;
    CHECK(snap && !s && e.code == ST_ERR_INVALID && !strcmp(e.field, "cells"),
          "cap 500: a snapshot of 900 cells is refused naming cells (got '%s': %s)", e.field, e.message);
    st_sim_free(s);
    json_decref(snap);
    snap = cap_snapshot(10, ", 'limits': {'max_cells': 5000}");
    memset(&e, 0, sizeof e);
    s = snap ? st_sim_from_snapshot_capped(snap, NULL, 500, &e) : NULL;
    CHECK(snap && !s && e.code == ST_ERR_INVALID && !strcmp(e.field, "limits.max_cells"),
          "cap 500: a snapshot whose scene names limits.max_cells = 5000 is refused naming it (got '%s': %s)", e.field,
          e.message);
    st_sim_free(s);
    json_t *o = sq("{'limits.max_cells': 500}");
    memset(&e, 0, sizeof e);
    s = snap ? st_sim_from_snapshot_capped(snap, o, 500, &e) : NULL;
    CHECK(s && s->n == 100 && s->P->max_cells == 500,
          "cap 500: the same snapshot restored with limits.max_cells = 500 (%s)", e.message);
    st_sim_free(s);
    json_decref(o);
    json_decref(snap);
}

int main(void) {
    test_base_valid();
    test_unknown_fields();
    test_ranges();
    test_types();
    test_enums();
    test_cells();
    test_phases();
    test_overrides();
    test_override_beats_phases();
    test_presets();
    test_params_table();
    test_units();
    test_cells_cap();
    return CHECK_DONE();
}
