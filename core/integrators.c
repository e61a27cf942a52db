/* integrators.c -- the table of integrators, chosen by name in the scene.
 * Each integrator lives in its own file integrator_<name>.c and exports one
 * const st_integrator. Add a new one to the X-macro list below. */
#include <stdlib.h>
#include <string.h>

#include "internal.h"

#define ST_INTEGRATOR_LIST(X) X(euler) X(bs23) X(sdirk2) X(rkc) X(ros2)

#define DECLARE(n) extern const st_integrator st_integrator_##n;
ST_INTEGRATOR_LIST(DECLARE)
#undef DECLARE

#define ENTRY(n) &st_integrator_##n,
const st_integrator *const st_integrators[] = {ST_INTEGRATOR_LIST(ENTRY) NULL};
#undef ENTRY

int st_integrator_find(const char *name) {
    for (int i = 0; st_integrators[i]; i++)
        if (strcmp(st_integrators[i]->name, name) == 0) return i;
    return -1;
}

json_t *st_integrators_json(void) {
    json_t *a = json_array();
    for (int i = 0; st_integrators[i]; i++)
        json_array_append_new(a, json_pack("{s:s, s:s}", "name", st_integrators[i]->name, "doc", st_integrators[i]->doc));
    return a;
}

/* The start of every adaptive event step: F at the current positions into
 * s->vel and the proposal s->pnew = s->pos. Returns 0 when there are no cells
 * (the step is then accepted as it is), 1 otherwise. */
int st_adaptive_begin(st_sim *s) {
    st_rhs(s, s->pos, s->vel);
    memcpy(s->pnew, s->pos, sizeof(double) * 3 * (size_t)s->n);
    if (s->n == 0) {
        s->accepted++;
        return 0;
    }
    return 1;
}

/* The integrator's private work space, owned by the sim through
 * s->integ_ws: the one of this integrator (identified by its free function)
 * if the sim holds it, else the old one is freed and `size` zeroed bytes are
 * allocated (NULL when out of memory). */
void *st_integ_ws(st_sim *s, size_t size, void (*free_fn)(void *)) {
    if (s->integ_ws && s->integ_ws_free == free_fn) return s->integ_ws;
    if (s->integ_ws_free) s->integ_ws_free(s->integ_ws);
    s->integ_ws = calloc(1, size);
    s->integ_ws_free = s->integ_ws ? free_fn : NULL;
    return s->integ_ws;
}
