/* integrator_bs23.c -- adaptive Bogacki-Shampine 3(2) with an embedded error
 * estimate, written directly on the flat position arrays.
 *
 * Method. Third-order Runge-Kutta (Bogacki & Shampine 1989) with FSAL: the
 * last stage of an accepted sub-step is the first of the next, so a sub-step
 * costs three force evaluations (plus one at the start of each event step).
 * The embedded second-order solution gives the local error estimate.
 *
 * Error control. The error of a sub-step is the largest per-cell Euclidean
 * norm of the difference between the 3rd and the 2nd order solutions (CD);
 * a sub-step is accepted when it is <= integrator.tol. The next sub-step is
 * h * clamp(0.9 (tol/err)^(1/3), 0.2, 5). A sub-step is also rejected (and
 * shrunk) when a stage or the result is not finite or moves any cell more than
 * limits.movement_threshold; no force is ever evaluated at a non-finite
 * position. A rejection that would need a sub-step below integrator.dt_min
 * stops the job with ST_ERR_UNSTABLE (time, step, cell and a suggestion).
 *
 * Events. The integrator only advances the mechanics across one event step dt
 * of the scene: it sub-steps inside [t, t + dt] and never crosses its end (the
 * last sub-step is cut to land on it). Slough, division, release of dividing
 * pairs, detachment, the membrane projection and pinning happen in sim.c at the
 * event boundaries exactly as for euler; the FSAL stage is recomputed after
 * them. Ages, rest lengths and attachments are frozen within the event step,
 * as for euler. The proposed sub-step length is carried between event steps
 * in s->integ_h (saved by snapshots), so a resumed job continues identically.
 *
 * Work space: s->work vectors 1..6 (vector 0 is left to st_lambda_max). */
#include <math.h>
#include <string.h>

#include "internal.h"

static st_status bs23_step(st_sim *s, double dt, st_error *err) {
    const st_params *p = s->P;
    int n = s->n;
    size_t n3 = 3 * (size_t)n, cap3 = 3 * (size_t)s->cap;
    double *ev = s->work + 1 * cap3, *kb = s->work + 2 * cap3, *k2 = s->work + 3 * cap3, *k3 = s->work + 4 * cap3,
           *k4 = s->work + 5 * cap3, *y1 = s->work + 6 * cap3;
    double *y = s->pnew;
    double tol = p->tol, thr = p->movement_threshold;

    if (!st_adaptive_begin(s)) return ST_OK;
    double *k1 = kb;
    memcpy(k1, s->vel, sizeof(double) * n3);

    double h = s->integ_h;
    if (!(h > 0)) { /* first step: a displacement of about tol^(1/3)... capped by the threshold */
        double vmax = 0;
        for (size_t q = 0; q < n3; q++) vmax = fmax(vmax, fabs(k1[q]));
        h = vmax > 0 ? fmin(dt, 0.1 * thr / vmax) : dt;
    }
    double t = 0;
    int who = 0;
    while (t < dt) {
        double rem = dt - t, hs = h;
        int last = 0;
        if (hs >= rem * (1 - 1e-12)) {
            hs = rem;
            last = 1;
        }
        double e = 0, disp = 0;
        /* Stage 2: y + h/2 k1. */
        for (size_t q = 0; q < n3; q++) y1[q] = y[q] + 0.5 * hs * k1[q];
        disp = st_max_disp(n, y, y1, &who);
        if (disp <= thr) {
            st_eval_at(s, y1, ev, k2);
            for (size_t q = 0; q < n3; q++) y1[q] = y[q] + 0.75 * hs * k2[q];
            disp = st_max_disp(n, y, y1, &who);
        }
        if (disp <= thr) {
            st_eval_at(s, y1, ev, k3);
            for (size_t q = 0; q < n3; q++)
                y1[q] = y[q] + hs * (2.0 / 9.0 * k1[q] + 1.0 / 3.0 * k2[q] + 4.0 / 9.0 * k3[q]);
            disp = st_max_disp(n, y, y1, &who);
        }
        if (disp <= thr) {
            st_eval_at(s, y1, ev, k4);
            /* err = h (-5/72 k1 + 1/12 k2 + 1/9 k3 - 1/8 k4), per cell. */
            for (int i = 0; i < n && e <= INFINITY; i++) {
                double c2 = 0;
                for (int d = 0; d < 3; d++) {
                    size_t q = 3 * (size_t)i + d;
                    double x = hs * (-5.0 / 72.0 * k1[q] + 1.0 / 12.0 * k2[q] + 1.0 / 9.0 * k3[q] - 0.125 * k4[q]);
                    c2 += x * x;
                }
                if (!(c2 <= e)) {
                    if (!isfinite(c2)) {
                        e = INFINITY;
                        who = i;
                        break;
                    }
                    e = c2;
                }
            }
            e = sqrt(e);
        } else {
            e = INFINITY;
        }
        if (e <= tol) {
            double *tmp = y;
            t = last ? dt : t + hs;
            memcpy(y, y1, sizeof(double) * n3);
            (void)tmp;
            tmp = k1; /* FSAL: k4 is f at the new y */
            k1 = k4;
            k4 = tmp;
            s->accepted++;
            double fac = e > 0 ? 0.9 * cbrt(tol / e) : 5.0;
            fac = fmin(5.0, fmax(0.2, fac));
            double hn = hs * fac;
            h = last ? fmax(h, hn) : hn;
            if (h > dt) h = dt;
        } else {
            s->rejected++;
            double fac;
            if (isfinite(e)) fac = fmax(0.2, 0.9 * cbrt(tol / e));
            else fac = isfinite(disp) && disp > 0 ? fmin(0.5, fmax(0.05, 0.5 * thr / disp)) : 0.1;
            h = hs * fac;
            if (h < p->dt_min) {
                s->integ_h = 0;
                if (isfinite(e))
                    return st_error_set(err, ST_ERR_UNSTABLE, "integrator.tol",
                                        "unstable at t = %.6g h (step %ld): bs23 needs a sub-step below integrator.dt_min "
                                        "= %g h to keep the error %.3g CD of cell %lld under integrator.tol = %g; "
                                        "loosen integrator.tol, lower integrator.dt_min or use sdirk2",
                                        s->t + t, s->steps, p->dt_min, e, s->id[who], tol);
                return st_error_set(err, ST_ERR_UNSTABLE, "integrator.dt_min",
                                    "unstable at t = %.6g h (step %ld): bs23 cannot keep cell %lld finite or within "
                                    "limits.movement_threshold = %g CD above integrator.dt_min = %g h; "
                                    "use sdirk2 or lower integrator.dt_min",
                                    s->t + t, s->steps, s->id[who], thr, p->dt_min);
            }
        }
    }
    s->integ_h = h;
    return ST_OK;
}

const st_integrator st_integrator_bs23 = {
    .name = "bs23",
    .doc = "Adaptive Bogacki-Shampine 3(2), error per cell <= integrator.tol (CD); sub-steps inside each event step.",
    .step = bs23_step,
    .substeps = 1,
};
