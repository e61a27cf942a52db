/* fuzz_beta.c -- the input of `stratum beta`: {"t": [...], "series": [[...],
 * ...]} (or one set of a sweep's report) as JSON, from the first byte's t0
 * cut: read (or refused, naming why), estimated both ways with a small
 * bootstrap, and the report serialised; its numbers are finite or null. */
#include "fuzz.h"
#include "stratum/analysis.h"

static void finite_or_null(json_t *v) {
    const char *k;
    json_t *x;
    size_t i;
    if (json_is_object(v)) json_object_foreach(v, k, x) finite_or_null(x);
    else if (json_is_array(v)) json_array_foreach(v, i, x) finite_or_null(x);
    else if (json_is_real(v)) FUZZ_CHECK(isfinite(json_real_value(v)), "a report number is not finite");
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    if (size < 1) return 0;
    const double t0 = data[0] < 128 ? -INFINITY : (double)(data[0] - 128); /* sometimes a cut */
    json_t *doc = fuzz_json(data + 1, size - 1);
    if (!doc) return 0;
    st_beta_series ser;
    st_error e = {0};
    if (st_analysis_series_from_json(doc, t0, &ser, &e) != ST_OK) fuzz_refused(&e);
    else {
        if (ser.nseeds * (long)ser.nt <= 20000) {
            st_beta_options o;
            st_beta_options_init(&o);
            o.bootstrap = 8;
            st_beta_report r;
            memset(&e, 0, sizeof e);
            if (st_beta_estimate(&ser, &o, &r, &e) != ST_OK) fuzz_refused(&e);
            else {
                json_t *j = st_beta_report_json(&r);
                FUZZ_CHECK(j != NULL, "no report");
                finite_or_null(j);
                char *txt = json_dumps(j, 0);
                FUZZ_CHECK(txt != NULL, "the report does not serialise");
                free(txt);
                json_decref(j);
            }
        }
        st_beta_series_free(&ser);
    }
    json_decref(doc);
    return 0;
}
