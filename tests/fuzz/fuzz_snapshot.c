/* fuzz_snapshot.c -- a snapshot document as JSON: restored (or refused,
 * naming why), stepped, snapshot and restored again (fuzz.h). */
#include "fuzz.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    json_t *doc = fuzz_json(data, size);
    if (!doc) return 0;
    st_error e = {0};
    st_sim *s = st_sim_from_snapshot(doc, NULL, &e);
    if (!s) fuzz_refused(&e);
    else {
        fuzz_roundtrip(s);
        fuzz_exercise(s);
        st_sim_free(s);
    }
    json_decref(doc);
    return 0;
}
