/* fuzz_setarg.c -- the command line's --set "path=value" (value as JSON, else
 * a bare string; st_scene_set_arg), one assignment per input line, on a
 * small paper-base scene; the scene then built and stepped (fuzz.h). A
 * refused assignment leaves the scene as it was. */
#include "fuzz.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    if (size > 4096) return 0;
    char *text = malloc(size + 1);
    if (!text) return 0;
    memcpy(text, data, size);
    text[size] = 0;
    json_t *scene = st_scene_preset("paper-base");
    json_object_del(scene, "phases");
    json_object_set_new(scene, "hours", json_real(2));
    json_object_set_new(scene, "domain", json_pack("{s:i, s:i, s:i}", "width", 4, "depth", 4, "height", 10));
    json_object_set_new(scene, "cells", json_pack("{s:{s:i, s:i, s:f, s:s}}", "grid", "nx", 3, "ny", 3, "z", 0.0, "type", "prolif"));
    for (char *line = text, *next; line; line = next) {
        next = strchr(line, '\n');
        if (next) *next++ = 0;
        json_t *before = json_deep_copy(scene);
        st_error e = {0};
        if (st_scene_set_arg(scene, line, &e) != ST_OK) {
            fuzz_refused(&e);
            FUZZ_CHECK(json_equal(before, scene), "a refused --set '%s' (%s) changed the scene", line, e.message);
        }
        json_decref(before);
    }
    fuzz_build(scene);
    json_decref(scene);
    free(text);
    return 0;
}
