/* fuzz.h -- what the libFuzzer targets of tests/fuzz/ share (tests/fuzz/run.sh
 * builds them with clang, AddressSanitizer and UBSan; scripts/fuzz.sh runs
 * campaigns). Each target feeds its input to the core as JSON and checks the
 * core's promises, aborting where one is broken:
 *   - a refusal names what is wrong (a code and a message);
 *   - a refused change changes nothing;
 *   - a simulation that exists steps without a non-finite position, and its
 *     snapshot restores to a simulation whose snapshot is the same document.
 * Scenes with a large base or many initial cells are not built, and a
 * tissue over FUZZ_MAX_CELLS is built but not stepped (the cost grows with
 * the cells and the base; the fuzzer is after the parsers). */
#ifndef ST_FUZZ_H
#define ST_FUZZ_H
#include <jansson.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "stratum/sim.h"

#define FUZZ_MAX_CELLS 600         /* a tissue beyond this is built, then freed unstepped */
#define FUZZ_MAX_CELLS_ADAPTIVE 60 /* the same for the integrators that sub-step */
#define FUZZ_STEPS 3

#define FUZZ_CHECK(cond, ...)                                                                      \
    do {                                                                                           \
        if (!(cond)) {                                                                             \
            fprintf(stderr, "fuzz: %s:%d: broken promise: %s: ", __FILE__, __LINE__, #cond);       \
            fprintf(stderr, __VA_ARGS__);                                                          \
            fputc('\n', stderr);                                                                   \
            abort();                                                                               \
        }                                                                                          \
    } while (0)

/* The input as a JSON value (NULL when it is not JSON). */
static inline json_t *fuzz_json(const uint8_t *data, size_t size) {
    json_error_t je;
    return json_loadb((const char *)data, size, JSON_DECODE_ANY | JSON_REJECT_DUPLICATES, &je);
}

/* A refusal names what is wrong. */
static inline void fuzz_refused(const st_error *e) {
    FUZZ_CHECK(e->code != ST_OK && e->message[0], "code %d, message '%s'", (int)e->code, e->message);
}

/* Every cell's position finite. */
static inline void fuzz_finite(const st_sim *s) {
    json_t *d = st_sim_cells_json(s);
    json_t *cells = json_object_get(d, "cells"), *c;
    size_t i;
    json_array_foreach(cells, i, c) {
        const char *k[3] = {"x", "y", "z"};
        for (int q = 0; q < 3; q++) {
            json_t *v = json_object_get(c, k[q]);
            FUZZ_CHECK(json_is_number(v) && isfinite(json_number_value(v)), "cell %zu's %s is not a finite number", i,
                       k[q]);
        }
    }
    json_decref(d);
}

/* Its snapshot restores to a simulation with the same snapshot. */
static inline void fuzz_roundtrip(const st_sim *s) {
    json_t *a = st_sim_snapshot(s);
    FUZZ_CHECK(a != NULL, "no snapshot");
    st_error e = {0};
    st_sim *t = st_sim_from_snapshot(a, NULL, &e);
    FUZZ_CHECK(t != NULL, "its own snapshot is refused: %s [%s]", e.message, e.field);
    json_t *b = st_sim_snapshot(t);
    FUZZ_CHECK(b && json_equal(a, b), "the restored snapshot differs");
    json_decref(b);
    json_decref(a);
    st_sim_free(t);
}

/* A few steps (an unstable step is an answer, not a failure), then the
 * checks. */
static inline void fuzz_exercise(st_sim *s) {
    if (st_sim_ncells(s) > FUZZ_MAX_CELLS) return;
    /* An adaptive or implicit method may sub-step a stiff tissue thousands of times per event step (0.4 s
     * for 3 steps of 189 stiff cells under bs23, a minute under the sanitizers): those step only small
     * tissues. */
    json_t *sc = st_sim_scene_json(s);
    const char *method = json_string_value(json_object_get(json_object_get(sc, "integrator"), "method"));
    const int slow = method && strcmp(method, "euler") != 0;
    json_decref(sc);
    if (slow && st_sim_ncells(s) > FUZZ_MAX_CELLS_ADAPTIVE) {
        fuzz_roundtrip(s);
        return;
    }
    st_error e = {0};
    long done = 0;
    if (st_sim_step(s, FUZZ_STEPS, &done, &e) != ST_OK) fuzz_refused(&e);
    fuzz_finite(s);
    json_decref(st_sim_stats_json(s, -INFINITY));
    fuzz_roundtrip(s);
}

/* A number member of an object, or dflt. */
static inline double fuzz_num(const json_t *o, const char *k, double dflt) {
    json_t *v = json_object_get(o, k);
    return json_is_number(v) ? json_number_value(v) : dflt;
}

/* Small enough to build: a base of at most 2 500 CD^2 and at most 2 000
 * initial cells (a valid scene may ask for 5e7 cells on a 10^4 x 10^4 base:
 * out of the fuzzer's memory and time, not a defect). */
static inline int fuzz_small_enough(const json_t *scene) {
    const json_t *dom = json_object_get(scene, "domain"), *cells = json_object_get(scene, "cells");
    const json_t *grid = json_object_get(cells, "grid"), *list = json_object_get(cells, "list");
    const double area = fuzz_num(dom, "width", 10) * fuzz_num(dom, "depth", 10);
    const double n = fuzz_num(grid, "nx", 1) * fuzz_num(grid, "ny", 1) * fuzz_num(grid, "nz", 1);
    return !(area > 2500) && !(n > 2000) && json_array_size(list) <= 2000;
}

/* A scene built (or refused, naming why), exercised and freed; skipped when
 * too large (fuzz_small_enough). */
static inline void fuzz_build(json_t *scene) {
    if (!fuzz_small_enough(scene)) return;
    st_error e = {0};
    st_sim *s = st_sim_new(scene, -1, &e);
    if (!s) fuzz_refused(&e);
    else {
        fuzz_exercise(s);
        st_sim_free(s);
    }
}
#endif
