/* rosw.h -- diagnostics of the Rosenbrock-W integrator (integrator_ros2.c),
 * for the work-precision report and the tests. Core-private. */
#ifndef STRATUM_ROSW_H
#define STRATUM_ROSW_H

#include "internal.h"

/* Linear solves, CG iterations and Jacobian assemblies of ros2 in s so far,
 * and the stiff pairs of the last assembly (all 0 if s never ran ros2). */
void st_ros2_counters(const st_sim *s, long *solves, long *iters, long *assemblies, long *pairs);

#endif
