/* integrator_rkc.c -- stabilised explicit Runge-Kutta-Chebyshev method RKC2
 * (Sommeijer, Shampine & Verwer 1997; van der Houwen & Sommeijer 1980), order
 * 2, damped (epsilon = 2/13), with its embedded error estimate and step-size
 * control, for the mildly stiff, overdamped mechanics (a gradient flow: the
 * Jacobian's spectrum is real and negative).
 *
 * Method. An s-stage step of length h is the three-term recurrence
 *     Y0 = y,  Y1 = y + mu~1 h F(y),
 *     Yj = (1 - mu_j - nu_j) y + mu_j Y(j-1) + nu_j Y(j-2)
 *          + mu~j h F(Y(j-1)) + gamma~j h F(y),      j = 2..s,
 *     y_new = Ys,
 * with w0 = 1 + eps/s^2, w1 = T_s'(w0)/T_s''(w0), b_j = T_j''(w0)/T_j'(w0)^2
 * (b0 = b1 = b2), mu_j = 2 b_j w0/b(j-1), nu_j = -b_j/b(j-2),
 * mu~j = 2 b_j w1/b(j-1), gamma~j = -(1 - b(j-1) T(j-1)(w0)) mu~j and
 * mu~1 = b1 w1 (T = Chebyshev polynomials, by their recurrences; no tables).
 * Its stability region covers the real interval [-beta(s), 0] with
 * beta(s) ~ 0.653 s^2, so the stage count follows the spectral radius rho of
 * the Jacobian: s = 1 + floor(sqrt(1 + 1.54 h rho)) (>= 2, <= RKC_SMAX). A step
 * costs s force evaluations (the last, at y_new, is reused as the first of the
 * next sub-step inside the event step).
 *
 * Spectral radius. rho is estimated by a nonlinear power iteration with
 * finite-difference Jacobian-vector products of st_rhs (st_rho_power below),
 * RKC_POWER_IT iterations at the start of every event step from a fixed start
 * vector derived from the cell ids (deterministic, independent of the cell
 * order), times a safety factor RKC_SAFETY (the power estimate approaches rho
 * from below: ~81% after 4 iterations on the packed tissue; the damping and the
 * rounding up of s add a further margin); after a sub-step rejected by the
 * guard (a non-finite stage or a runaway cell: the signs of an underestimated
 * rho) it is refined from the current iterate. Inside an event step the estimate and its eigenvector iterate are
 * carried in work vectors; nothing of it survives the event step, so the only
 * carried state is the sub-step length s->integ_h (snapshotted): a restored
 * job recomputes the same estimate and continues bit-identically. The power
 * iterations are real force evaluations and are counted in s->nevals.
 * (The Gershgorin bound st_lambda_max is an upper bound but ~3x loose on the
 * packed tissue and costs ~7 force evaluations of wall time; see
 * docs/numerics.md.)
 *
 * Error control. est = 0.8 (y - y_new) + 0.4 h (F(y) + F(y_new)) estimates
 * the local error; its largest per-cell Euclidean norm (CD) must be <=
 * integrator.tol, as for bs23. The next step is h * max(0.1, min(10, fac))
 * with fac = 0.8 err^(-1/3) on the first sub-step of an event step and after a
 * rejection, and Watts' predictive fac = 0.8 (h/h_old) err_old^(1/3)/err^(2/3)
 * otherwise (err = error/tol; err_old from the previous sub-step of the same
 * event step only). Stability guard: a sub-step whose stage or result is not
 * finite or moves a cell more than limits.movement_threshold is rejected and
 * shrunk before any force is evaluated there; below integrator.dt_min the job
 * stops with ST_ERR_UNSTABLE naming time, step and cell.
 *
 * Events. Like bs23: rkc only advances the mechanics inside one event step dt
 * of the scene. It sub-steps in [t, t + dt] and never crosses its end (the
 * last sub-step is cut to land on it; with a long event step it may take the
 * whole event step at once). Slough, division, release of dividing pairs,
 * detachment, the membrane projection and pinning happen in sim.c at the event
 * boundaries exactly as for euler; ages, rest lengths and attachments are
 * frozen within the event step. After them the first stage and rho are
 * recomputed.
 *
 * Work space: s->work vectors 1..7 (vector 0 is left to st_lambda_max); no
 * allocation. */
#include <gsl/gsl_eigen.h>
#include <math.h>
#include <string.h>

#include "internal.h"

#define RKC_SMAX 250      /* most stages per sub-step */
#define RKC_POWER_IT 4    /* power iterations at the start of an event step (~80% of rho) */
#define RKC_POWER_REFINE 8 /* more after a sub-step rejected by the guard */
#define RKC_SAFETY 1.3    /* rho = RKC_SAFETY * power estimate */

/* A deterministic number in [-1, 1) from a cell id and a component. */
static double id_hash(long long id, int c) {
    unsigned long long x = (unsigned long long)id * 3u + (unsigned)c + 0x9E3779B97F4A7C15ULL;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
    x ^= x >> 31;
    return 2.0 * ((double)(x >> 11) * (1.0 / 9007199254740992.0)) - 1.0;
}

void st_rho_start(const st_sim *s, double *v) {
    for (int i = 0; i < s->n; i++)
        for (int c = 0; c < 3; c++) v[3 * i + c] = id_hash(s->id[i], c);
}

/* jv = (F(pos + delta v) - f0) / delta, the finite-difference Jacobian-vector
 * product (x: scratch for the perturbed positions). */
static void fd_jv(st_sim *s, const double *pos, const double *f0, const double *v, double delta, double *x,
                  double *jv) {
    size_t n3 = 3 * (size_t)s->n;
    for (size_t q = 0; q < n3; q++) x[q] = pos[q] + delta * v[q];
    st_sim_wrap(s, x);
    st_rhs(s, x, jv);
    for (size_t q = 0; q < n3; q++) jv[q] = (jv[q] - f0[q]) / delta;
}

/* Nonlinear power iteration for the spectral radius of the force Jacobian J at
 * pos, with J v ~ (F(pos + delta v) - F(pos)) / delta. f0 = F(pos) (given),
 * v the start vector (any scale; holds the last iterate, unit 2-norm, on
 * return), x and f1 scratch (3n each). Returns |J v| of the last iteration,
 * an estimate of rho(J) from below (1/h; 0 when J v vanishes), after iters
 * calls of st_rhs. Never changes pos, f0 or the cells. */
double st_rho_power(st_sim *s, const double *pos, const double *f0, int iters, double *v, double *x, double *f1) {
    size_t n3 = 3 * (size_t)s->n;
    if (!n3 || iters < 1) return 0;
    double nv = 0;
    for (size_t q = 0; q < n3; q++) nv += v[q] * v[q];
    if (!(nv > 0) || !isfinite(nv)) { /* degenerate start: the fixed one */
        st_rho_start(s, v);
        nv = 0;
        for (size_t q = 0; q < n3; q++) nv += v[q] * v[q];
    }
    nv = sqrt(nv);
    for (size_t q = 0; q < n3; q++) v[q] /= nv;
    /* Perturbation of ~1e-6 CD per component (RMS): well above round-off in F,
     * well below the curvature of the force law. */
    double delta = 1e-6 * sqrt((double)n3), rho = 0;
    for (int k = 0; k < iters; k++) {
        fd_jv(s, pos, f0, v, delta, x, f1);
        double r = 0;
        for (size_t q = 0; q < n3; q++) {
            v[q] = f1[q];
            r += f1[q] * f1[q];
        }
        r = sqrt(r);
        if (!(r > 0) || !isfinite(r)) { /* J v = 0 (no forces) or not finite */
            st_rho_start(s, v);
            return isfinite(r) ? rho : r;
        }
        rho = r;
        for (size_t q = 0; q < n3; q++) v[q] /= r;
    }
    return rho;
}

/* Lanczos for the spectral radius of a symmetric force Jacobian J at pos:
 * k products J v ~ (F(pos + delta v) - F(pos)) / delta (as st_rho_power), the
 * tridiagonal T_k, and the larger magnitude of its extreme eigenvalues
 * (gsl_eigen_symm on the k x k matrix), which approach rho(J) from below much faster
 * than a power iteration's (the stats' stability_margin_est). v: the start
 * vector (any scale), x, f1, u: scratch (3n each). Returns 0 for no forces. */
double st_rho_lanczos(st_sim *s, const double *pos, const double *f0, int k, double *v, double *x, double *f1,
                      double *u) {
    size_t n3 = 3 * (size_t)s->n;
    double a[ST_RHO_LANCZOS_MAX], b[ST_RHO_LANCZOS_MAX];
    if (!n3 || k < 1) return 0;
    if (k > ST_RHO_LANCZOS_MAX) k = ST_RHO_LANCZOS_MAX;
    double nv = 0;
    for (size_t q = 0; q < n3; q++) nv += v[q] * v[q];
    if (!(nv > 0) || !isfinite(nv)) return 0;
    nv = sqrt(nv);
    for (size_t q = 0; q < n3; q++) v[q] /= nv, u[q] = 0; /* u: the previous Lanczos vector */
    const double delta = 1e-6 * sqrt((double)n3);
    int m = 0;
    double beta = 0;
    for (int j = 0; j < k; j++) {
        fd_jv(s, pos, f0, v, delta, x, f1); /* J v */
        double al = 0;
        for (size_t q = 0; q < n3; q++) al += f1[q] * v[q];
        if (!isfinite(al)) break;
        a[m++] = al;
        double nb = 0;
        for (size_t q = 0; q < n3; q++) {
            double w = f1[q] - al * v[q] - beta * u[q];
            f1[q] = w;
            nb += w * w;
        }
        nb = sqrt(nb);
        if (!(nb > 1e-12 * fabs(al)) || !isfinite(nb)) break; /* an invariant subspace: T is exact */
        b[m - 1] = beta = nb;
        for (size_t q = 0; q < n3; q++) {
            u[q] = v[q];
            v[q] = f1[q] / nb;
        }
    }
    if (!m) return 0;
    double T[ST_RHO_LANCZOS_MAX * ST_RHO_LANCZOS_MAX] = {0}, ev[ST_RHO_LANCZOS_MAX];
    for (int j = 0; j < m; j++) {
        T[j * m + j] = a[j];
        if (j + 1 < m) T[j * m + j + 1] = T[(j + 1) * m + j] = b[j];
    }
    gsl_matrix_view A = gsl_matrix_view_array(T, (size_t)m, (size_t)m);
    gsl_vector_view E = gsl_vector_view_array(ev, (size_t)m);
    gsl_eigen_symm_workspace *ws = gsl_eigen_symm_alloc((size_t)m); /* a few hundred bytes, once per sample */
    if (!ws) return 0;
    int rc = gsl_eigen_symm(&A.matrix, &E.vector, ws);
    gsl_eigen_symm_free(ws);
    double rho = 0;
    for (int j = 0; rc == GSL_SUCCESS && j < m; j++) rho = fabs(ev[j]) > rho ? fabs(ev[j]) : rho;
    return rho;
}

/* Stages for a sub-step h at spectral radius rho. */
static int rkc_stages(double h, double rho) {
    double m = 1.0 + sqrt(1.0 + 1.54 * h * rho);
    if (!(m < RKC_SMAX)) return RKC_SMAX;
    int s = (int)m;
    return s < 2 ? 2 : s;
}

/* Longest sub-step that RKC_SMAX stages keep stable at rho. */
static double rkc_hmax(double rho) {
    double sm = RKC_SMAX - 1.0;
    return rho > 0 ? (sm * sm - 1.0) / (1.54 * rho) : INFINITY;
}

/* One s-stage RKC2 sub-step from y (f = F(y)) of length h into yj. Stage
 * vectors a, b; fj scratch; ev the evaluation buffer. Returns the largest
 * displacement of a stage from y (INFINITY if not finite; stops at the first
 * stage over thr, before evaluating forces there). */
static double rkc_substep(st_sim *s, int m, double h, const double *y, const double *f, double *yj, double *a,
                          double *b, double *fj, double *ev, double thr, int *who) {
    int n = s->n;
    size_t n3 = 3 * (size_t)n;
    double w0 = 1.0 + 2.0 / (13.0 * (double)m * m);
    double t1 = w0 * w0 - 1.0, t2 = sqrt(t1), arg = m * log(w0 + t2);
    double w1 = sinh(arg) * t1 / (cosh(arg) * m * t2 - w0 * sinh(arg));
    double bjm1 = 1.0 / (4.0 * w0 * w0), bjm2 = bjm1;
    double mus = w1 * bjm1;
    /* Y(j-2) is y for j = 2, then a buffer that Y(j) overwrites in place
     * (element-wise, each element read before it is written). */
    double *yjm1 = b, *wjm2 = a;
    const double *pjm2 = y;
    for (size_t q = 0; q < n3; q++) yjm1[q] = y[q] + h * mus * f[q];
    double disp = st_max_disp(n, y, yjm1, who);
    if (!(disp <= thr)) return disp;
    double zjm1 = w0, zjm2 = 1, dzjm1 = 1, dzjm2 = 0, d2zjm1 = 0, d2zjm2 = 0;
    for (int j = 2; j <= m; j++) {
        double zj = 2 * w0 * zjm1 - zjm2, dzj = 2 * w0 * dzjm1 - dzjm2 + 2 * zjm1,
               d2zj = 2 * w0 * d2zjm1 - d2zjm2 + 4 * dzjm1;
        double bj = d2zj / (dzj * dzj), ajm1 = 1 - zjm1 * bjm1;
        double mu = 2 * w0 * bj / bjm1, nu = -bj / bjm2;
        mus = mu * w1 / w0;
        st_eval_at(s, yjm1, ev, fj);
        double *out = j == m ? yj : wjm2;
        double c0 = 1 - mu - nu, hm = h * mus, hg = -h * mus * ajm1;
        for (size_t q = 0; q < n3; q++)
            out[q] = c0 * y[q] + mu * yjm1[q] + nu * pjm2[q] + hm * fj[q] + hg * f[q];
        disp = fmax(disp, st_max_disp(n, y, out, who));
        if (!(disp <= thr)) return disp;
        if (j < m) { /* shift: (j-2, j-1) <- (j-1, j) */
            wjm2 = yjm1;
            pjm2 = yjm1;
            yjm1 = out;
            bjm2 = bjm1;
            bjm1 = bj;
            zjm2 = zjm1;
            zjm1 = zj;
            dzjm2 = dzjm1;
            dzjm1 = dzj;
            d2zjm2 = d2zjm1;
            d2zjm1 = d2zj;
        }
    }
    return disp;
}

static st_status rkc_step(st_sim *s, double dt, st_error *err) {
    const st_params *p = s->P;
    int n = s->n;
    size_t n3 = 3 * (size_t)n, cap3 = 3 * (size_t)s->cap;
    double *fn = s->work + 1 * cap3, *fj = s->work + 2 * cap3, *ya = s->work + 3 * cap3, *yb = s->work + 4 * cap3,
           *yj = s->work + 5 * cap3, *ev = s->work + 6 * cap3, *pv = s->work + 7 * cap3;
    double *y = s->pnew;
    double tol = p->tol, thr = p->movement_threshold;

    if (!st_adaptive_begin(s)) return ST_OK;
    memcpy(fn, s->vel, sizeof(double) * n3);

    /* Spectral radius at the start of the event step (fixed start vector). */
    st_rho_start(s, pv);
    double rho = RKC_SAFETY * st_rho_power(s, y, fn, RKC_POWER_IT, pv, ev, fj);
    int rho_fresh = 1; /* rho was estimated at the current y */
    if (!isfinite(rho)) rho = 0;

    double h = s->integ_h;
    if (!(h > 0)) { /* first step: a displacement of a tenth of the threshold */
        double vmax = 0;
        for (size_t q = 0; q < n3; q++) vmax = fmax(vmax, fabs(fn[q]));
        h = vmax > 0 ? fmin(dt, 0.1 * thr / vmax) : dt;
    }
    double t = 0, err_old = 0, h_old = 0;
    int who = 0, first = 1;
    while (t < dt) {
        double rem = dt - t, hs = fmin(h, rkc_hmax(rho));
        int last = 0;
        if (hs >= rem * (1 - 1e-12)) {
            hs = rem;
            last = 1;
        }
        int m = rkc_stages(hs, rho);
        double disp = rkc_substep(s, m, hs, y, fn, yj, ya, yb, fj, ev, thr, &who);
        double e = INFINITY;
        if (disp <= thr) {
            st_eval_at(s, yj, ev, fj); /* F(y_new): the error estimate, and the next sub-step's first stage */
            double e2 = 0;
            for (int i = 0; i < n; i++) {
                double c2 = 0;
                for (int d = 0; d < 3; d++) {
                    size_t q = 3 * (size_t)i + d;
                    double x = 0.8 * (y[q] - yj[q]) + 0.4 * hs * (fn[q] + fj[q]);
                    c2 += x * x;
                }
                if (!(c2 <= e2)) {
                    if (!isfinite(c2)) {
                        e2 = INFINITY;
                        who = i;
                        break;
                    }
                    e2 = c2;
                    who = i;
                }
            }
            e = sqrt(e2);
        }
        if (e <= tol) {
            t = last ? dt : t + hs;
            memcpy(y, yj, sizeof(double) * n3);
            memcpy(fn, fj, sizeof(double) * n3);
            s->accepted++;
            double r = e / tol, fac;
            if (first || !(err_old > 0)) fac = r > 0 ? 0.8 / cbrt(r) : 10.0;
            else fac = r > 0 ? 0.8 * (hs / h_old) * cbrt(err_old) / cbrt(r * r) : 10.0;
            fac = fmin(10.0, fmax(0.1, fac));
            err_old = r > 1e-10 ? r : 1e-10;
            h_old = hs;
            first = 0;
            rho_fresh = 0;
            double hn = hs * fac;
            h = last ? fmax(h, hn) : hn;
            if (h > dt) h = dt;
        } else {
            s->rejected++;
            double fac;
            if (isfinite(e)) fac = fmax(0.1, 0.8 / cbrt(e / tol));
            else fac = isfinite(disp) && disp > 0 ? fmin(0.5, fmax(0.05, 0.5 * thr / disp)) : 0.1;
            h = hs * fac;
            first = 1;
            /* A non-finite stage or a runaway cell may come from an underestimated rho:
             * refine it at y (an error-test rejection is usually a kink: no refinement). */
            if (!isfinite(e) && !rho_fresh) {
                double r2 = RKC_SAFETY * st_rho_power(s, y, fn, RKC_POWER_REFINE, pv, ev, fj);
                if (isfinite(r2) && r2 > rho) rho = r2;
                rho_fresh = 1;
            }
            if (h < p->dt_min) {
                s->integ_h = 0;
                if (isfinite(e))
                    return st_error_set(err, ST_ERR_UNSTABLE, "integrator.tol",
                                        "unstable at t = %.6g h (step %ld): rkc needs a sub-step below integrator.dt_min "
                                        "= %g h to keep the error %.3g CD of cell %lld under integrator.tol = %g; "
                                        "loosen integrator.tol, lower integrator.dt_min or use sdirk2",
                                        s->t + t, s->steps, p->dt_min, e, s->id[who], tol);
                return st_error_set(err, ST_ERR_UNSTABLE, "integrator.dt_min",
                                    "unstable at t = %.6g h (step %ld): rkc cannot keep cell %lld finite or within "
                                    "limits.movement_threshold = %g CD above integrator.dt_min = %g h "
                                    "(spectral radius estimate %.3g /h); use sdirk2 or lower integrator.dt_min",
                                    s->t + t, s->steps, s->id[who], thr, p->dt_min, rho);
            }
        }
    }
    s->integ_h = h;
    return ST_OK;
}

const st_integrator st_integrator_rkc = {
    .name = "rkc",
    .doc = "Runge-Kutta-Chebyshev RKC2 (stabilised explicit, order 2, damped), stages from a power-iteration "
           "spectral radius; error per cell <= integrator.tol (CD); sub-steps inside each event step.",
    .step = rkc_step,
    .substeps = 1,
};
