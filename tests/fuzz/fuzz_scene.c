/* fuzz_scene.c -- a scene (a preset name or an object) as JSON: resolved,
 * built, stepped, snapshot and restored (fuzz.h). */
#include "fuzz.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    json_t *doc = fuzz_json(data, size);
    if (!doc) return 0;
    st_error e = {0};
    json_t *scene = st_scene_resolve(doc, &e);
    if (!scene) fuzz_refused(&e);
    else {
        fuzz_build(scene);
        json_decref(scene);
    }
    json_decref(doc);
    return 0;
}
