/* presets.c -- named scenes. Each preset is a parent preset plus overrides
 * ({"path": value}, applied with st_scene_set), so variations stay one line.
 * docs/scenes.md documents each one. */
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
};
#define NPRESETS ((int)(sizeof PRESETS / sizeof PRESETS[0]))

static const char *const NAMES[] = {"paper-fill", "paper-base", "paper-rotational", "paper-restrained", "relax", NULL};

const char *const *st_scene_preset_names(void) { return NAMES; }

json_t *st_scene_preset(const char *name) {
    if (!name) return NULL;
    for (int i = 0; i < NPRESETS; i++) {
        const preset *p = &PRESETS[i];
        if (strcmp(p->name, name)) continue;
        json_t *scene;
        if (!p->parent) {
            scene = json_loads(strcmp(name, "relax") == 0 ? RELAX : PAPER_FILL, 0, NULL);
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
