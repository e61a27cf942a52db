/* integrator_euler.c -- forward Euler with the event step dt (the reference).
 * One force evaluation per step: pnew = pos + dt * F(pos) / eta. */
#include <math.h>

#include "internal.h"
#include "simd.h"

static st_status euler_step(st_sim *s, double dt, st_error *err) {
    st_rhs(s, s->pos, s->vel);
    s->moved_bad = st_euler_propose(s, dt);
    if (s->moved_bad < 0) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory at t = %g h", s->t);
    s->moved_known = 1;
    s->accepted++;
    return ST_OK;
}

const st_integrator st_integrator_euler = {
    .name = "euler",
    .doc = "Forward Euler at the event step dt (reference implementation); one force evaluation per step.",
    .step = euler_step,
};
