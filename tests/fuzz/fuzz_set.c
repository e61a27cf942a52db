/* fuzz_set.c -- overrides {"path": value, ...} as JSON on a live simulation
 * (st_sim_set, as POST /jobs/{id}/set does): refused with nothing changed (the
 * snapshot document is the same), or taken and then stepped (fuzz.h). The
 * simulation is a small tissue with every component, a few steps in. */
#include "fuzz.h"

static st_sim *small_tissue(void) {
    json_t *scene = st_scene_preset("paper-rotational");
    st_error e = {0};
    json_object_del(scene, "phases"); /* 24 h, rotation on, unpinned */
    json_t *o = json_pack("{s:{s:i, s:i}, s:{s:{s:i, s:i, s:f, s:s}}, s:f}", "domain", "width", 4, "depth", 4, "cells",
                          "grid", "nx", 4, "ny", 4, "z", 0.0, "type", "prolif", "hours", 24.0);
    const char *k;
    json_t *v;
    json_object_foreach(o, k, v) if (st_scene_set(scene, k, v, &e)) abort();
    json_decref(o);
    st_sim *s = st_sim_new(scene, 7, &e);
    json_decref(scene);
    if (!s || st_sim_step(s, 30, NULL, &e)) {
        fprintf(stderr, "fuzz_set: the base tissue: %s [%s]\n", e.message, e.field);
        abort();
    }
    return s;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    json_t *doc = fuzz_json(data, size);
    if (!doc) return 0;
    st_sim *s = small_tissue();
    json_t *before = st_sim_snapshot(s);
    st_error e = {0};
    if (st_sim_set(s, doc, &e) != ST_OK) {
        fuzz_refused(&e);
        json_t *after = st_sim_snapshot(s);
        FUZZ_CHECK(json_equal(before, after), "a refused set (%s) changed the simulation", e.message);
        json_decref(after);
    } else
        fuzz_exercise(s);
    json_decref(before);
    st_sim_free(s);
    json_decref(doc);
    return 0;
}
