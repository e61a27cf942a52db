/* scene_text.h -- scenes written as C strings with ' for " (readable in tests). */
#ifndef STRATUM_SCENE_TEXT_H
#define STRATUM_SCENE_TEXT_H
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "stratum/sim.h"

/* JSON text with ' for ", parsed; NULL (reason on stderr) when malformed. */
__attribute__((unused)) static json_t *sq(const char *text) {
    char *b = strdup(text);
    for (char *p = b; *p; p++)
        if (*p == '\'') *p = '"';
    json_error_t je;
    json_t *j = json_loads(b, 0, &je);
    if (!j) fprintf(stderr, "bad test JSON: %s (%.200s)\n", je.text, b);
    free(b);
    return j;
}

/* A simulation from a scene text, or NULL with the core's reason on stderr. */
__attribute__((unused)) static st_sim *mk_or_null(const char *text) {
    json_t *j = sq(text);
    st_error err = {0};
    st_sim *s = j ? st_sim_new(j, -1, &err) : NULL;
    if (!s) fprintf(stderr, "scene rejected: %s (%s)\n", err.message, err.field);
    json_decref(j);
    return s;
}

/* The same, for scenes a test needs: exits 2 when the scene is rejected. */
__attribute__((unused)) static st_sim *mk_or_exit(const char *text) {
    st_sim *s = mk_or_null(text);
    if (!s) exit(2);
    return s;
}
#endif
