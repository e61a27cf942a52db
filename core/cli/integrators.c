/* integrators.c -- `stratum integrators`: the methods a scene can name. */
#include <stdio.h>

#include "cli.h"

int cli_integrators(void) {
    json_t *a = st_integrators_json();
    size_t i;
    json_t *v;
    json_array_foreach(a, i, v) printf("%-10s %s\n", json_string_value(json_object_get(v, "name")),
                                       json_string_value(json_object_get(v, "doc")));
    json_decref(a);
    return 0;
}
