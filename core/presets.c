/* presets.c -- named scenes. Each preset is a parent preset plus overrides
 * ({"path": value}, applied with st_scene_set), so variations stay one line.
 * docs/scenes.md documents each one. */
#include <stdio.h>
#include <string.h>

#include "internal.h"

/* The paper's 21-day fill: 10 x 10 CD, 100 pinned proliferative cells. */
static const char *const PAPER_FILL =
    "{\"name\": \"paper-fill\","
    " \"description\": \"The paper's fill: 100 pinned proliferative cells on a 10 x 10 CD base, 21 days.\","
    " \"seed\": 1,"
    " \"domain\": {\"width\": 10, \"depth\": 10, \"height\": 10},"
    " \"cells\": {\"grid\": {\"nx\": 10, \"ny\": 10, \"z\": 0, \"type\": \"prolif\"}},"
    " \"forces\": {\"repulsion\": {\"k\": 15}, \"adhesion\": {\"alpha\": 0.02, \"gamma\": 7},"
    "   \"membrane_adhesion\": {\"alpha_prolif\": 50, \"alpha_diff\": 0, \"mode\": \"anchor\", \"detach\": 1.5}},"
    " \"membrane\": {\"jiggle\": 0.05},"
    " \"slough\": {\"height\": 10},"
    " \"cycle\": {\"m\": 1, \"g1_base\": 3, \"g1_spread\": 4, \"s\": 5, \"g2\": 4},"
    " \"division\": {\"mode\": \"asymmetric\", \"spring_length\": 0.001},"
    " \"pin_prolif\": true,"
    " \"integrator\": {\"method\": \"euler\", \"dt\": 0.008333333333333333},"
    " \"stats\": {\"interval\": 6},"
    " \"limits\": {\"max_cells\": 20000, \"movement_threshold\": 1.5},"
    " \"hours\": 504}";

static const char *const RELAX =
    "{\"name\": \"relax\","
    " \"description\": \"Mechanics only (no cycle, membrane or sloughing): 300 jittered cells relax for 2 h.\","
    " \"seed\": 1,"
    " \"domain\": {\"width\": 10, \"depth\": 10, \"height\": 10},"
    " \"cells\": {\"grid\": {\"nx\": 10, \"ny\": 10, \"nz\": 3, \"z\": 0.5, \"dz\": 0.8, \"type\": \"diff\", \"jitter\": 0.2}},"
    " \"forces\": {\"repulsion\": {\"k\": 15}, \"adhesion\": {\"alpha\": 0.02, \"gamma\": 7}},"
    " \"integrator\": {\"method\": \"euler\", \"dt\": 0.008333333333333333},"
    " \"stats\": {\"interval\": 0.25},"
    " \"hours\": 2}";

/* ----- numerics: roots of the stiff and extreme cases ----------------------- */

extern const int st_fixture_tissue_n;
extern const char st_fixture_tissue[];

/* The packed tissue of the 21-day fill (core/fixture_tissue.c) as cells.list. */
json_t *st_fixture_tissue_cells(void) {
    json_t *list = json_array();
    const char *q = st_fixture_tissue;
    for (int k = 0; k < st_fixture_tissue_n; k++) {
        double x, y, z, age, g1;
        int type, att, used = 0;
        if (sscanf(q, "%lf %lf %lf %d %d %lf %lf%n", &x, &y, &z, &type, &att, &age, &g1, &used) != 7) break;
        q += used;
        json_t *c = json_pack("{s:I, s:s, s:f, s:f, s:f, s:f, s:b}", "id", (json_int_t)k, "type", type ? "diff" : "prolif",
                              "x", x, "y", y, "z", z, "age", age, "attached", att);
        if (!type) json_object_set_new(c, "g1", json_real(g1));
        json_array_append_new(list, c);
    }
    return json_pack("{s:o}", "list", list);
}

static void st_scene_del_(json_t *scene, const char *path) {
    char buf[256];
    snprintf(buf, sizeof buf, "%s", path);
    json_t *obj = scene;
    char *tok = buf, *dot;
    while ((dot = strchr(tok, '.')) && obj) {
        *dot = 0;
        obj = json_object_get(obj, tok);
        tok = dot + 1;
    }
    if (json_is_object(obj)) json_object_del(obj, tok);
}

static json_t *numerics_root(const char *name) {
    if (!strcmp(name, "dense-packing")) {
        json_t *s = json_loads(PAPER_FILL, 0, NULL);
        json_object_set_new(s, "name", json_string("dense-packing"));
        json_object_set_new(s, "description",
                            json_string("The packed tissue after the 21-day fill (1352 cells), released, reference "
                                        "parameters and dt, 12 h: stable with euler."));
        json_object_set_new(s, "cells", st_fixture_tissue_cells());
        json_object_set_new(s, "pin_prolif", json_false());
        json_object_set_new(s, "hours", json_real(12));
        return s;
    }
    if (!strcmp(name, "overlap"))
        return json_loads(
            "{\"name\": \"overlap\", \"description\": \"Two cells at d = 1e-9 and two at identical positions: finite forces, "
            "log-floor clamps and d = 0 events counted (bs23; euler at dt = 1/120 would move them 1.7 CD, over the threshold).\","
            " \"seed\": 1, \"domain\": {\"width\": 10, \"depth\": 10, \"height\": 10},"
            " \"cells\": {\"list\": [{\"x\": 2, \"y\": 2, \"z\": 2, \"type\": \"diff\"},"
            "   {\"x\": 2, \"y\": 2, \"z\": 2.000000001, \"type\": \"diff\"},"
            "   {\"x\": 7, \"y\": 7, \"z\": 3, \"type\": \"diff\"}, {\"x\": 7, \"y\": 7, \"z\": 3, \"type\": \"diff\"}]},"
            " \"forces\": {\"repulsion\": {\"k\": 15}, \"adhesion\": {\"alpha\": 0.02, \"gamma\": 7}},"
            " \"integrator\": {\"method\": \"bs23\", \"dt\": 0.008333333333333333},"
            " \"stats\": {\"interval\": 0.25}, \"hours\": 1}",
            0, NULL);
    if (!strcmp(name, "boundary-cells"))
        return json_loads(
            "{\"name\": \"boundary-cells\", \"description\": \"A cell exactly at z = 0, one far below (z = -5), one above H "
            "(z = 10.5) and one inside: attached; projected with the jiggle; sloughed and counted.\","
            " \"seed\": 1, \"domain\": {\"width\": 10, \"depth\": 10, \"height\": 10},"
            " \"cells\": {\"list\": [{\"x\": 1, \"y\": 1, \"z\": 0, \"type\": \"prolif\"},"
            "   {\"x\": 4, \"y\": 4, \"z\": -5, \"type\": \"prolif\"},"
            "   {\"x\": 7, \"y\": 7, \"z\": 10.5, \"type\": \"diff\"}, {\"x\": 5, \"y\": 8, \"z\": 3, \"type\": \"diff\"}]},"
            " \"forces\": {\"repulsion\": {\"k\": 15}, \"adhesion\": {\"alpha\": 0.02, \"gamma\": 7},"
            "   \"membrane_adhesion\": {\"alpha_prolif\": 50, \"alpha_diff\": 0, \"mode\": \"anchor\", \"detach\": 1.5}},"
            " \"membrane\": {\"jiggle\": 0.05}, \"slough\": {\"height\": 10},"
            " \"integrator\": {\"method\": \"euler\", \"dt\": 0.008333333333333333},"
            " \"stats\": {\"interval\": 0.25}, \"hours\": 1}",
            0, NULL);
    return NULL;
}

typedef struct {
    const char *name, *parent, *set;
} preset;

static const preset PRESETS[] = {
    {"paper-fill", NULL, NULL},
    {"paper-base", "paper-fill",
     "{\"name\": \"paper-base\", \"description\": \"Fill 21 days pinned, then release (no rotational force) for 42 days.\","
     " \"phases\": [{\"name\": \"fill\", \"hours\": 504, \"set\": {\"pin_prolif\": true}},"
     "  {\"name\": \"release\", \"hours\": 1008, \"set\": {\"pin_prolif\": false}}]}"},
    {"paper-rotational", "paper-base",
     "{\"name\": \"paper-rotational\", \"description\": \"paper-base with the rotational division force, k_phi = 1.\","
     " \"forces.rotational\": {\"k_phi\": 1}}"},
    {"paper-restrained", "paper-fill",
     "{\"name\": \"paper-restrained\", \"description\": \"Fill, then keep the pin for 42 days (homeostatic reference).\","
     " \"phases\": [{\"name\": \"fill\", \"hours\": 504}, {\"name\": \"restrained\", \"hours\": 1008}]}"},
    {"relax", NULL, NULL},
    /* numerics: the stiff and extreme cases of NUMERICS.md (docs/numerics.md). */
    {"dense-packing", NULL, NULL},
    {"stiff-k150", "dense-packing",
     "{\"name\": \"stiff-k150\", \"description\": \"dense-packing with k = 150 (10x): euler at dt = 1/120 is unstable; use bs23 or sdirk2.\","
     " \"forces.repulsion.k\": 150, \"hours\": 1}"},
    {"stiff-k1500", "dense-packing",
     "{\"name\": \"stiff-k1500\", \"description\": \"dense-packing with k = 1500 (100x): euler at dt = 1/120 is unstable; use sdirk2.\","
     " \"forces.repulsion.k\": 1500, \"hours\": 1}"},
    {"strong-membrane", "dense-packing",
     "{\"name\": \"strong-membrane\", \"description\": \"dense-packing with alpha*_prolif = 150 (3x the base value).\","
     " \"forces.membrane_adhesion.alpha_prolif\": 150}"},
    {"rotation-kphi10", "dense-packing",
     "{\"name\": \"rotation-kphi10\", \"description\": \"dense-packing with the rotational force k_phi = 10 and l_d = 1e-3.\","
     " \"forces.rotational\": {\"k_phi\": 10}, \"division.spring_length\": 0.001}"},
    {"rotation-kphi20", "rotation-kphi10",
     "{\"name\": \"rotation-kphi20\", \"description\": \"dense-packing with the rotational force k_phi = 20 and l_d = 1e-3.\","
     " \"forces.rotational.k_phi\": 20}"},
    {"overlap", NULL, NULL},
    {"boundary-cells", NULL, NULL},
    {"runaway", "paper-fill",
     "{\"name\": \"runaway\", \"description\": \"The fill without sloughing and limits.max_cells = 400: stops with a max_cells error, state intact.\","
     " \"slough\": null, \"limits.max_cells\": 400, \"hours\": 200}"},
    {"mechanics", "dense-packing",
     "{\"name\": \"mechanics\", \"description\": \"The events-off benchmark: the packed tissue with cell cycle, sloughing and membrane off, 2 h (bench numerics runs it 12 h).\","
     " \"cycle\": null, \"division\": null, \"slough\": null, \"membrane\": null, \"hours\": 2, \"stats.interval\": 0.25}"},
    {"mechanics-membrane", "mechanics",
     "{\"name\": \"mechanics-membrane\", \"description\": \"mechanics with the membrane projection on (jiggle 0, deterministic), 2 h.\","
     " \"membrane\": {\"jiggle\": 0}}"},
};
#define NPRESETS ((int)(sizeof PRESETS / sizeof PRESETS[0]))

static const char *const NAMES[] = {"paper-fill", "paper-base", "paper-rotational", "paper-restrained", "relax",
                                      /* numerics */
                                      "dense-packing", "stiff-k150", "stiff-k1500", "strong-membrane",
                                      "rotation-kphi10", "rotation-kphi20", "overlap", "boundary-cells", "runaway",
                                      "mechanics", "mechanics-membrane", NULL};

const char *const *st_scene_preset_names(void) { return NAMES; }

json_t *st_scene_preset(const char *name) {
    if (!name) return NULL;
    for (int i = 0; i < NPRESETS; i++) {
        const preset *p = &PRESETS[i];
        if (strcmp(p->name, name)) continue;
        json_t *scene;
        if (!p->parent) {
            scene = numerics_root(name);
            if (!scene) scene = json_loads(strcmp(name, "relax") == 0 ? RELAX : PAPER_FILL, 0, NULL);
        } else {
            scene = st_scene_preset(p->parent);
        }
        if (!scene || !p->set) return scene;
        json_t *set = json_loads(p->set, 0, NULL);
        const char *k;
        json_t *v;
        json_object_foreach(set, k, v) {
            if (!strcmp(k, "phases")) {
                json_object_set(scene, k, v);
                json_object_del(scene, "hours");
            } else if (json_is_null(v)) { /* numerics: null removes a component */
                st_scene_del_(scene, k);
            } else {
                st_scene_set(scene, k, v, NULL);
            }
        }
        json_decref(set);
        return scene;
    }
    return NULL;
}

json_t *st_scene_resolve(json_t *arg, st_error *err) {
    if (json_is_string(arg)) {
        json_t *s = st_scene_preset(json_string_value(arg));
        if (!s) st_error_set(err, ST_ERR_INVALID, "scene", "unknown preset '%s' (see GET /scenes)", json_string_value(arg));
        return s;
    }
    if (json_is_object(arg)) return json_deep_copy(arg);
    st_error_set(err, ST_ERR_INVALID, "scene", "'scene' must be a preset name or a scene object");
    return NULL;
}

st_status st_scene_validate(json_t *scene, st_error *err) {
    st_sim *s = st_sim_new(scene, -1, err);
    if (!s) return err ? err->code : ST_ERR_INVALID;
    st_sim_free(s);
    return ST_OK;
}
