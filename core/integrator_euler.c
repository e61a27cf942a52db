/* integrator_euler.c -- forward Euler with the event step dt (the reference).
 * One force evaluation per step: pnew = pos + dt * F(pos) / eta. */
#include "internal.h"

static st_status euler_step(st_sim *s, double dt, st_error *err) {
    st_rhs(s, s->pos, s->vel);
    const double *x = s->pos, *v = s->vel;
    double *y = s->pnew;
    int n3 = 3 * s->n;
    for (int k = 0; k < n3; k++) y[k] = x[k] + dt * v[k];
    s->accepted++;
    return ST_OK;
}

const st_integrator st_integrator_euler = {
    .name = "euler",
    .doc = "Forward Euler at the event step dt (reference implementation); one force evaluation per step.",
    .step = euler_step,
};
