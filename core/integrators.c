/* integrators.c -- the table of integrators, chosen by name in the scene.
 * Each integrator lives in its own file integrator_<name>.c and exports one
 * const st_integrator. Add a new one to the X-macro list below. */
#include <math.h>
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

/* Copy p into the evaluation buffer, wrap x and y into the box, evaluate F. */
void st_eval_at(st_sim *s, const double *p, double *buf, double *k) {
    memcpy(buf, p, sizeof(double) * 3 * (size_t)s->n);
    st_sim_wrap(s, buf);
    st_rhs(s, buf, k);
}

/* Largest per-cell norm |e_i| (CD) and its cell (who may be NULL);
 * INFINITY at the first non-finite one. */
double st_cell_max(int n, const double *e, int *who) {
    double m = 0;
    for (int i = 0; i < n; i++) {
        double c = e[3 * i] * e[3 * i] + e[3 * i + 1] * e[3 * i + 1] + e[3 * i + 2] * e[3 * i + 2];
        if (!(c <= m)) { /* also catches NaN */
            if (who) *who = i;
            if (!isfinite(c)) return INFINITY;
            m = c;
        }
    }
    return sqrt(m);
}

/* Largest per-cell displacement |b_i - a_i| (CD) and its cell; INFINITY at
 * the first non-finite one. */
double st_max_disp(int n, const double *a, const double *b, int *who) {
    double m = 0;
    for (int i = 0; i < n; i++) {
        double dx = b[3 * i] - a[3 * i], dy = b[3 * i + 1] - a[3 * i + 1], dz = b[3 * i + 2] - a[3 * i + 2];
        double d2 = dx * dx + dy * dy + dz * dz;
        if (!(d2 <= m)) { /* also catches NaN */
            *who = i;
            if (!isfinite(d2)) return INFINITY;
            m = d2;
        }
    }
    return sqrt(m);
}
