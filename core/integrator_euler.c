/* integrator_euler.c -- forward Euler with the event step dt (the reference).
 * One force evaluation per step: pnew = pos + dt * F(pos) / eta. */
#include <math.h>

#include "internal.h"
#include "simd.h"

/* y = x + dt v; returns whether a coordinate moved by more than c (or is
 * not finite): the guard's common-case test (sim.c any_moved) in the same
 * pass, on the same values. */
ST_CLONES static int euler_pass(const double *restrict x, const double *restrict v, double *restrict y, long m, double dt,
                                double c) {
    int bad = 0;
    for (long k = 0; k < m; k++) {
        y[k] = x[k] + dt * v[k];
        bad |= !(fabs(y[k] - x[k]) <= c);
    }
    return bad;
}

static st_status euler_step(st_sim *s, double dt, st_error *err) {
    st_rhs(s, s->pos, s->vel);
    s->moved_bad = euler_pass(s->pos, s->vel, s->pnew, 3 * (long)s->n, dt, st_guard_c(s->P));
    s->moved_known = 1;
    s->accepted++;
    return ST_OK;
}

const st_integrator st_integrator_euler = {
    .name = "euler",
    .doc = "Forward Euler at the event step dt (reference implementation); one force evaluation per step.",
    .step = euler_step,
};
