/* integrators.c -- the table of integrators, chosen by name in the scene.
 * Each integrator lives in its own file integrator_<name>.c and exports one
 * const st_integrator. Add a new one to the X-macro list below. */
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
