/* beta.c -- the steady-state estimate beta (MODEL.md, "Steady-state estimate
 * beta"): least squares of the mean series and maximum likelihood of the
 * survival form, with bootstrap over seeds. See include/stratum/analysis.h. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <gsl/gsl_blas.h>
#include <gsl/gsl_errno.h>
#include <gsl/gsl_matrix.h>
#include <gsl/gsl_multifit_nlinear.h>
#include <gsl/gsl_multimin.h>
#include <gsl/gsl_rng.h>
#include <gsl/gsl_sort.h>
#include <gsl/gsl_statistics_double.h>
#include <gsl/gsl_vector.h>

#include "stratum/analysis.h"

/* ----- series -------------------------------------------------------------- */

st_status st_beta_series_alloc(st_beta_series *s, int nseeds, int nt, st_error *err) {
    memset(s, 0, sizeof *s);
    if (nseeds < 0 || nt < 0) return st_error_set(err, ST_ERR_INVALID, "series", "negative series size");
    s->t = calloc((size_t)nt + 1, sizeof *s->t);
    s->p = calloc((size_t)nseeds * (size_t)nt + 1, sizeof *s->p);
    if (!s->t || !s->p) {
        st_beta_series_free(s);
        return st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
    }
    s->nseeds = nseeds;
    s->nt = nt;
    return ST_OK;
}

void st_beta_series_free(st_beta_series *s) {
    if (!s) return;
    free(s->t);
    free(s->p);
    s->t = s->p = NULL;
    s->nseeds = s->nt = 0;
}

#define ST_BETA_MAX_COUNT 1e9 /* (the messages say 1e9) */

st_status st_analysis_series_from_json(json_t *doc, double t0, st_beta_series *out, st_error *err) {
    memset(out, 0, sizeof *out);
    json_t *t = json_object_get(doc, "t"), *series = json_object_get(doc, "series");
    if (!json_is_array(t)) return st_error_set(err, ST_ERR_INVALID, "t", "'t' must be an array of times (h)");
    if (!json_is_array(series) || json_array_size(series) == 0)
        return st_error_set(err, ST_ERR_INVALID, "series", "'series' must be a non-empty array of per-seed arrays");
    size_t nt_all = json_array_size(t), first = 0;
    while (first < nt_all && json_number_value(json_array_get(t, first)) < t0 - 1e-9) first++;
    size_t nt = nt_all - first;
    size_t i;
    json_t *row;
    json_array_foreach(series, i, row) {
        if (!json_is_array(row))
            return st_error_set(err, ST_ERR_INVALID, "series", "series[%zu] must be an array of counts", i);
        if (json_array_size(row) != nt_all) /* not cut to the shortest: a mismatched file is named */
            return st_error_set(err, ST_ERR_INVALID, "series",
                                "series[%zu] has %zu values for the %zu times of 't': every seed's row must have one "
                                "value per time",
                                i, json_array_size(row), nt_all);
    }
    if (st_beta_series_alloc(out, (int)json_array_size(series), (int)nt, err)) return err ? err->code : ST_ERR_NOMEM;
    for (size_t k = 0; k < nt; k++) {
        json_t *v = json_array_get(t, first + k);
        if (!json_is_number(v) || !isfinite(json_number_value(v))) {
            st_beta_series_free(out);
            return st_error_set(err, ST_ERR_INVALID, "t", "t[%zu] is not a finite number", first + k);
        }
        out->t[k] = json_number_value(v);
    }
    json_array_foreach(series, i, row) {
        for (size_t k = 0; k < nt; k++) {
            json_t *v = json_array_get(row, first + k);
            const double c = json_number_value(v);
            if (!json_is_number(v) || !(c >= 0 && c <= ST_BETA_MAX_COUNT)) { /* (a count: lround and sums stay exact) */
                st_beta_series_free(out);
                return st_error_set(err, ST_ERR_INVALID, "series",
                                    "series[%zu][%zu] is not a count of cells (a number in [0, 1e9])", i, first + k);
            }
            out->p[i * nt + k] = json_number_value(v);
        }
    }
    return ST_OK;
}

long st_beta_events(const double *p, int nt, long *losses, long *survivors) {
    /* A stack of losses, as runs (sample index, cells lost there; at most one run a sample, so its
     * memory is O(nt) whatever the counts): a regain takes back the latest losses first. */
    long initial = nt > 0 ? lround(p[0]) : 0, surplus = 0, total = 0;
    int top = 0;
    struct run {
        int k;
        long n;
    } *stack = nt > 0 ? malloc(sizeof *stack * (size_t)nt) : NULL;
    for (int k = 0; k < nt; k++) losses[k] = 0;
    for (int k = 1; k < nt; k++) {
        long d = lround(p[k]) - lround(p[k - 1]);
        if (d < 0) {
            long n = -d, use = n < surplus ? n : surplus;
            surplus -= use;
            n -= use;
            losses[k] += n;
            if (n > 0 && stack) stack[top++] = (struct run){k, n}; /* (out of memory: no cancellation) */
        } else if (d > 0) {
            while (d > 0 && top > 0) {
                struct run *r = &stack[top - 1];
                long take = d < r->n ? d : r->n;
                losses[r->k] -= take;
                r->n -= take;
                d -= take;
                if (r->n == 0) top--;
            }
            surplus += d;
        }
    }
    for (int k = 1; k < nt; k++) total += losses[k];
    free(stack);
    if (survivors) *survivors = initial - total;
    return total;
}

const char *st_beta_rule_name(st_beta_rule r) {
    switch (r) {
    case ST_BETA_LEAST_SQUARES: return "least_squares";
    case ST_BETA_MEAN_FINAL: return "mean_final";
    case ST_BETA_SURVIVAL: return "survival";
    }
    return "unknown";
}

void st_beta_options_init(st_beta_options *o) {
    o->bootstrap = 200;
    o->rng_seed = 1;
    o->level = 0.95;
    o->no_transient_loss = 0.06;
    o->interval_censored = 0;
}

/* ----- least squares -------------------------------------------------------- */

typedef struct {
    const double *t, *y;
    size_t n;
} ls_data;

/* Parameters x = (omega, log lambda, beta). */
static int ls_f(const gsl_vector *x, void *data, gsl_vector *f) {
    const ls_data *d = data;
    double om = gsl_vector_get(x, 0), lam = exp(gsl_vector_get(x, 1)), be = gsl_vector_get(x, 2);
    for (size_t i = 0; i < d->n; i++) gsl_vector_set(f, i, om * exp(-lam * d->t[i]) + be - d->y[i]);
    return GSL_SUCCESS;
}

static int ls_df(const gsl_vector *x, void *data, gsl_matrix *J) {
    const ls_data *d = data;
    double om = gsl_vector_get(x, 0), lam = exp(gsl_vector_get(x, 1));
    for (size_t i = 0; i < d->n; i++) {
        double e = exp(-lam * d->t[i]);
        gsl_matrix_set(J, i, 0, e);
        gsl_matrix_set(J, i, 1, -om * d->t[i] * lam * e);
        gsl_matrix_set(J, i, 2, 1.0);
    }
    return GSL_SUCCESS;
}

/* Fit m(t) (t from 0) by trust-region least squares. */
static void ls_fit(const double *t, const double *m, int nt, st_beta_lsfit *out) {
    memset(out, 0, sizeof *out);
    out->omega = out->lambda = out->beta = NAN;
    out->omega_se = out->lambda_se = out->beta_se = out->chisq = out->rms = NAN;
    out->dof = nt - 3;
    out->status = GSL_FAILURE;
    double m0 = m[0], mT = m[nt - 1], T = t[nt - 1];
    /* Initial guess: beta at the last value, omega the drop, lambda from the
     * time the mean first falls half way. */
    double half = 0.5 * (m0 + mT), th = 0;
    for (int k = 1; k < nt; k++)
        if ((m0 >= mT && m[k] <= half) || (m0 < mT && m[k] >= half)) {
            th = t[k];
            break;
        }
    double lam0 = th > 0 ? log(2.0) / th : 3.0 / (T > 0 ? T : 1);
    double x0[3] = {m0 - mT, log(lam0), mT};
    ls_data d = {t, m, (size_t)nt};
    gsl_multifit_nlinear_fdf fdf = {.f = ls_f, .df = ls_df, .fvv = NULL, .n = (size_t)nt, .p = 3, .params = &d};
    gsl_multifit_nlinear_parameters par = gsl_multifit_nlinear_default_parameters();
    gsl_multifit_nlinear_workspace *w = gsl_multifit_nlinear_alloc(gsl_multifit_nlinear_trust, &par, (size_t)nt, 3);
    gsl_matrix *cov = gsl_matrix_alloc(3, 3);
    if (!w || !cov) {
        if (w) gsl_multifit_nlinear_free(w);
        if (cov) gsl_matrix_free(cov);
        return;
    }
    gsl_vector_view xv = gsl_vector_view_array(x0, 3);
    int info = 0, status = gsl_multifit_nlinear_init(&xv.vector, &fdf, w);
    if (status == GSL_SUCCESS) status = gsl_multifit_nlinear_driver(500, 1e-10, 1e-10, 0.0, NULL, NULL, &info, w);
    const gsl_vector *x = gsl_multifit_nlinear_position(w);
    const gsl_vector *f = gsl_multifit_nlinear_residual(w);
    double chisq;
    gsl_blas_ddot(f, f, &chisq);
    gsl_multifit_nlinear_covar(gsl_multifit_nlinear_jac(w), 0.0, cov);
    double s2 = out->dof > 0 ? chisq / out->dof : NAN;
    out->omega = gsl_vector_get(x, 0);
    out->lambda = exp(gsl_vector_get(x, 1));
    out->beta = gsl_vector_get(x, 2);
    out->omega_se = sqrt(s2 * gsl_matrix_get(cov, 0, 0));
    out->lambda_se = out->lambda * sqrt(s2 * gsl_matrix_get(cov, 1, 1));
    out->beta_se = sqrt(s2 * gsl_matrix_get(cov, 2, 2));
    out->chisq = chisq;
    out->rms = sqrt(chisq / nt);
    out->iterations = (int)gsl_multifit_nlinear_niter(w);
    out->status = status;
    out->info = info;
    out->converged = status == GSL_SUCCESS && isfinite(out->beta) && isfinite(out->lambda) && isfinite(out->omega);
    gsl_multifit_nlinear_free(w);
    gsl_matrix_free(cov);
}

/* The least-squares estimator on a mean series: the fit, then the rule. */
static void ls_estimate(const double *t, const double *m, int nt, double thresh, st_beta_ls *out) {
    ls_fit(t, m, nt, &out->fit);
    double loss = 1 - m[nt - 1] / m[0];
    if (loss < thresh) {
        out->rule = ST_BETA_MEAN_FINAL;
        out->beta = m[nt - 1];
        out->lambda = out->omega = NAN;
    } else {
        out->rule = ST_BETA_LEAST_SQUARES;
        out->beta = out->fit.converged ? out->fit.beta : NAN;
        out->lambda = out->fit.converged ? out->fit.lambda : NAN;
        out->omega = out->fit.converged ? out->fit.omega : NAN;
    }
    out->beta_fraction = out->beta / m[0];
}

/* ----- survival ------------------------------------------------------------- */

/* Pooled sufficient statistics: D[k] losses first seen at sample k, N survivors. */
typedef struct {
    const double *t;
    const double *D;
    double N;
    int nt;
    int interval;
} sv_data;

static double logistic(double u) { return u >= 0 ? 1 / (1 + exp(-u)) : exp(u) / (1 + exp(u)); }

static double sv_negloglik(const gsl_vector *x, void *params) {
    const sv_data *d = params;
    double b = logistic(gsl_vector_get(x, 0)), lam = exp(gsl_vector_get(x, 1));
    if (!(b > 0) || !(b < 1) || !(lam > 0) || !isfinite(lam)) return GSL_POSINF;
    double ll = 0, l1b = log1p(-b), T = d->t[d->nt - 1];
    for (int k = 1; k < d->nt; k++) {
        if (d->D[k] == 0) continue;
        if (d->interval) {
            /* log((1-b) (e^{-lam t_{k-1}} - e^{-lam t_k})) */
            double a = -lam * d->t[k - 1], c = -lam * (d->t[k] - d->t[k - 1]);
            ll += d->D[k] * (l1b + a + log(-expm1(c)));
        } else {
            ll += d->D[k] * (l1b + log(lam) - lam * d->t[k]);
        }
    }
    if (d->N > 0) ll += d->N * log(b + (1 - b) * exp(-lam * T));
    return isfinite(ll) ? -ll : GSL_POSINF;
}

static void sv_fit(const double *t, const double *D, double N, int nt, int interval, st_beta_surv *out) {
    double L = 0, sumt = 0;
    for (int k = 1; k < nt; k++) {
        L += D[k];
        sumt += D[k] * t[k];
    }
    out->losses = lround(L);
    out->survivors = lround(N);
    out->cells = lround(L + N);
    out->iterations = 0;
    out->loglik = NAN;
    out->lambda = NAN;
    if (L + N <= 0) {
        out->beta = NAN;
        out->converged = 0;
        out->status = "no_cells";
        return;
    }
    if (L == 0) { /* The MLE is beta = 1; lambda is not identified. */
        out->beta = 1;
        out->loglik = 0;
        out->converged = 1;
        out->status = "no_losses";
        return;
    }
    if (N == 0) { /* The MLE is beta = 0, lambda the exponential rate. */
        out->beta = 0;
        out->lambda = sumt > 0 ? L / sumt : NAN;
        out->converged = 1;
        out->status = "all_lost";
        if (!interval && sumt > 0) out->loglik = L * log(out->lambda) - out->lambda * sumt;
        return;
    }
    sv_data d = {t, D, N, nt, interval};
    double f = N / (L + N), b0 = f < 0.02 ? 0.02 : f > 0.98 ? 0.98 : f;
    double lam0 = sumt > 0 ? L / sumt : 1 / (t[nt - 1] > 0 ? t[nt - 1] : 1);
    gsl_vector *x = gsl_vector_alloc(2), *ss = gsl_vector_alloc(2);
    gsl_multimin_fminimizer *m = gsl_multimin_fminimizer_alloc(gsl_multimin_fminimizer_nmsimplex2, 2);
    gsl_multimin_function fn = {.f = sv_negloglik, .n = 2, .params = &d};
    int converged = 0, iter = 0;
    if (x && ss && m) {
        gsl_vector_set(x, 0, log(b0 / (1 - b0)));
        gsl_vector_set(x, 1, log(lam0));
        /* Two passes: the second restarts the simplex at the first optimum. */
        for (int pass = 0; pass < 2; pass++) {
            gsl_vector_set_all(ss, pass ? 0.05 : 0.5);
            gsl_multimin_fminimizer_set(m, &fn, x, ss);
            converged = 0;
            for (int it = 0; it < 2000; it++) {
                iter++;
                int st = gsl_multimin_fminimizer_iterate(m);
                double size = gsl_multimin_fminimizer_size(m);
                /* Size in (logit beta, log lambda): 1e-6 moves beta by < 3e-7,
                 * far below any bootstrap error, and stays above the rounding
                 * floor of the log-likelihood (~1e-8 here). A simplex that can
                 * no longer contract is converged if it is small. */
                if (gsl_multimin_test_size(size, st ? 1e-5 : 1e-6) == GSL_SUCCESS) {
                    converged = 1;
                    break;
                }
                if (st) break;
                if (gsl_vector_get(gsl_multimin_fminimizer_x(m), 0) < -25) break; /* Heading for beta = 0. */
            }
            gsl_vector_memcpy(x, gsl_multimin_fminimizer_x(m));
            if (gsl_vector_get(x, 0) < -25) break;
        }
        out->beta = logistic(gsl_vector_get(x, 0));
        out->lambda = exp(gsl_vector_get(x, 1));
        out->loglik = -gsl_multimin_fminimizer_minimum(m);
    } else {
        out->beta = NAN;
    }
    out->iterations = iter;
    out->converged = converged && isfinite(out->beta) && isfinite(out->lambda);
    out->status = out->converged ? "success" : "max_iter";
    if (isfinite(out->beta) && out->beta < 1e-6) {
        /* The maximum is on the boundary beta = 0: the losses show no plateau
         * yet (typically a window short against 1/lambda). lambda is then the
         * censored exponential rate (density form) or the simplex's lambda. */
        double T = t[nt - 1];
        out->beta = 0;
        if (!interval && sumt + N * T > 0) {
            out->lambda = L / (sumt + N * T);
            out->loglik = L * log(out->lambda) - out->lambda * (sumt + N * T);
        }
        out->converged = isfinite(out->lambda);
        out->status = "beta_at_zero";
    }
    if (m) gsl_multimin_fminimizer_free(m);
    if (x) gsl_vector_free(x);
    if (ss) gsl_vector_free(ss);
}

/* ----- the estimate with bootstrap ----------------------------------------- */

static void boot_summary(double *v, int n, double level, st_beta_boot *b) {
    b->n = n;
    b->se = b->lo = b->hi = NAN;
    if (n < 1) return;
    gsl_sort(v, 1, (size_t)n);
    b->lo = gsl_stats_quantile_from_sorted_data(v, 1, (size_t)n, (1 - level) / 2);
    b->hi = gsl_stats_quantile_from_sorted_data(v, 1, (size_t)n, (1 + level) / 2);
    if (n >= 2) b->se = gsl_stats_sd(v, 1, (size_t)n);
}

/* Mean series and pooled events of the seeds idx[0..n-1]. */
static void aggregate(const st_beta_series *d, const int *idx, int n, const long *losses, const long *surv,
                      double *m, double *D, double *N, double *n0) {
    int nt = d->nt;
    for (int k = 0; k < nt; k++) m[k] = D[k] = 0;
    *N = 0;
    *n0 = 0;
    for (int j = 0; j < n; j++) {
        int s = idx[j];
        const double *p = d->p + (size_t)s * nt;
        for (int k = 0; k < nt; k++) {
            m[k] += p[k];
            D[k] += (double)losses[(size_t)s * nt + k];
        }
        *N += (double)surv[s];
        *n0 += lround(p[0]);
    }
    for (int k = 0; k < nt; k++) m[k] /= n;
    *n0 /= n;
}

st_status st_beta_estimate(const st_beta_series *d, const st_beta_options *o, st_beta_report *r, st_error *err) {
    st_beta_options def;
    if (!o) {
        st_beta_options_init(&def);
        o = &def;
    }
    memset(r, 0, sizeof *r);
    r->options = *o;
    if (!d || d->nseeds < 1) return st_error_set(err, ST_ERR_INVALID, "series", "no seeds to fit");
    if (d->nt < 4) return st_error_set(err, ST_ERR_INVALID, "t", "need at least 4 samples to fit beta, got %d", d->nt);
    for (int k = 1; k < d->nt; k++)
        if (!(d->t[k] > d->t[k - 1]))
            return st_error_set(err, ST_ERR_INVALID, "t", "times must increase (t[%d] = %g, t[%d] = %g)", k - 1,
                                d->t[k - 1], k, d->t[k]);
    if (!isfinite(d->t[0]) || !isfinite(d->t[d->nt - 1]))
        return st_error_set(err, ST_ERR_INVALID, "t", "times must be finite numbers");
    for (long q = 0; q < (long)d->nseeds * d->nt; q++)
        if (!(d->p[q] >= 0 && d->p[q] <= ST_BETA_MAX_COUNT))
            return st_error_set(err, ST_ERR_INVALID, "series", "series[%ld][%ld] is not a count of cells (a number in [0, 1e9])",
                                q / d->nt, q % d->nt);
    if (!(o->level > 0 && o->level < 1)) return st_error_set(err, ST_ERR_INVALID, "level", "level must be in (0, 1)");
    if (o->bootstrap < 0) return st_error_set(err, ST_ERR_INVALID, "bootstrap", "bootstrap must be >= 0");
    int ns = d->nseeds, nt = d->nt, B = o->bootstrap;
    double *tau = malloc(sizeof(double) * nt), *m = malloc(sizeof(double) * nt), *D = malloc(sizeof(double) * nt);
    long *losses = malloc(sizeof(long) * (size_t)ns * nt), *surv = malloc(sizeof(long) * ns);
    int *idx = malloc(sizeof(int) * ns);
    double *bv = malloc(sizeof(double) * (size_t)(B > 0 ? B : 1) * 6);
    st_status rc = ST_OK;
    if (!tau || !m || !D || !losses || !surv || !idx || !bv) {
        rc = st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
        goto done;
    }
    for (int k = 0; k < nt; k++) tau[k] = d->t[k] - d->t[0];
    for (int s = 0; s < ns; s++) {
        st_beta_events(d->p + (size_t)s * nt, nt, losses + (size_t)s * nt, &surv[s]);
        idx[s] = s;
    }
    double N, n0;
    aggregate(d, idx, ns, losses, surv, m, D, &N, &n0);
    if (!(m[0] > 0)) {
        rc = st_error_set(err, ST_ERR_INVALID, "series", "the mean count at the first time is %g; nothing to lose", m[0]);
        goto done;
    }
    r->nseeds = ns;
    r->nt = nt;
    r->t_span = tau[nt - 1];
    r->m0 = m[0];
    r->mT = m[nt - 1];
    r->mean_loss = 1 - m[nt - 1] / m[0];
    ls_estimate(tau, m, nt, o->no_transient_loss, &r->least_squares);
    sv_fit(tau, D, N, nt, o->interval_censored, &r->survival);
    r->survival.beta_count = r->survival.beta * n0;

    /* Bootstrap: the same resampled seed sets for both analyses. */
    double *lb = bv, *lf = bv + B, *ll = bv + 2 * B, *sb = bv + 3 * B, *sc = bv + 4 * B, *sl = bv + 5 * B;
    int nlb = 0, nll = 0, nsb = 0, nsl = 0;
    st_beta_ls *L = &r->least_squares;
    st_beta_surv *S = &r->survival;
    if (B > 0) {
        gsl_rng *rng = gsl_rng_alloc(gsl_rng_mt19937);
        if (!rng) {
            rc = st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
            goto done;
        }
        gsl_rng_set(rng, o->rng_seed);
        for (int b = 0; b < B; b++) {
            for (int j = 0; j < ns; j++) idx[j] = (int)gsl_rng_uniform_int(rng, (unsigned long)ns);
            aggregate(d, idx, ns, losses, surv, m, D, &N, &n0);
            if (m[0] > 0) {
                st_beta_ls bl;
                ls_estimate(tau, m, nt, o->no_transient_loss, &bl);
                if (isfinite(bl.beta)) { /* counted by its rule only when it gave a beta: the counts sum to B */
                    if (bl.rule == ST_BETA_MEAN_FINAL) L->boot_mean_final++;
                    else L->boot_least_squares++;
                    lb[nlb] = bl.beta;
                    lf[nlb++] = bl.beta_fraction;
                } else L->boot_failed++;
                if (bl.rule == ST_BETA_LEAST_SQUARES && isfinite(bl.lambda)) ll[nll++] = bl.lambda;
            } else L->boot_failed++;
            st_beta_surv bs;
            memset(&bs, 0, sizeof bs);
            sv_fit(tau, D, N, nt, o->interval_censored, &bs);
            if (bs.converged && isfinite(bs.beta)) {
                sb[nsb] = bs.beta;
                sc[nsb++] = bs.beta * n0;
                if (isfinite(bs.lambda)) sl[nsl++] = bs.lambda;
            } else S->boot_failed++;
        }
        gsl_rng_free(rng);
    }
    boot_summary(lb, nlb, o->level, &L->beta_boot);
    memcpy(lb, lf, sizeof(double) * nlb); /* lf sorted separately. */
    boot_summary(lb, nlb, o->level, &L->fraction_boot);
    boot_summary(ll, nll, o->level, &L->lambda_boot);
    boot_summary(sb, nsb, o->level, &S->beta_boot);
    boot_summary(sc, nsb, o->level, &S->count_boot);
    boot_summary(sl, nsl, o->level, &S->lambda_boot);
done:
    free(tau);
    free(m);
    free(D);
    free(losses);
    free(surv);
    free(idx);
    free(bv);
    return rc;
}

/* ----- JSON ----------------------------------------------------------------- */

static json_t *num(double x) { return isfinite(x) ? json_real(x) : json_null(); }

static json_t *boot_json(const st_beta_boot *b) {
    json_t *ci = json_array();
    json_array_append_new(ci, num(b->lo));
    json_array_append_new(ci, num(b->hi));
    return json_pack("{s:o, s:o, s:i}", "se", num(b->se), "ci", ci, "n", b->n);
}

int st_beta_notes(const st_beta_report *r, char notes[][ST_BETA_NOTE_LEN]) {
    const st_beta_ls *L = &r->least_squares;
    int k = 0;
    if (L->rule == ST_BETA_LEAST_SQUARES && L->beta < 0)
        snprintf(notes[k++], ST_BETA_NOTE_LEN,
                 "least-squares beta is below 0: the mean has not levelled off in the window (run longer after the "
                 "release, or read the survival estimate)");
    if (L->rule == ST_BETA_MEAN_FINAL)
        snprintf(notes[k++], ST_BETA_NOTE_LEN,
                 "the mean lost less than the threshold, so beta is m(T) and the fit is not used (its status is GSL's)");
    const int used = L->boot_least_squares + L->boot_mean_final, all = used + L->boot_failed;
    if (all > 0 && 2 * used < all)
        snprintf(notes[k++], ST_BETA_NOTE_LEN,
                 "the least-squares interval comes from %d of %d resamples (the rest failed): do not rely on it", used,
                 all);
    return k;
}

json_t *st_beta_report_json(const st_beta_report *r) {
    const st_beta_ls *L = &r->least_squares;
    const st_beta_surv *S = &r->survival;
    const st_beta_lsfit *F = &L->fit;
    json_t *fit = json_pack("{s:o, s:o, s:o, s:o, s:o, s:o, s:o, s:o, s:i, s:i, s:s, s:i, s:b}", "omega", num(F->omega),
                            "lambda", num(F->lambda), "beta", num(F->beta), "omega_se", num(F->omega_se), "lambda_se",
                            num(F->lambda_se), "beta_se", num(F->beta_se), "chisq", num(F->chisq), "rms_residual",
                            num(F->rms), "dof", F->dof, "iterations", F->iterations, "status", gsl_strerror(F->status),
                            "info", F->info, "converged", F->converged);
    json_t *ls = json_pack("{s:s, s:o, s:o, s:o, s:o, s:o, s:o, s:o, s:o, s:{s:i, s:i, s:i}}", "rule",
                           st_beta_rule_name(L->rule), "beta", num(L->beta), "beta_fraction", num(L->beta_fraction),
                           "lambda", num(L->lambda), "omega", num(L->omega), "fit", fit, "beta_boot",
                           boot_json(&L->beta_boot), "beta_fraction_boot", boot_json(&L->fraction_boot), "lambda_boot",
                           boot_json(&L->lambda_boot), "bootstrap_rules", "least_squares", L->boot_least_squares,
                           "mean_final", L->boot_mean_final, "failed", L->boot_failed);
    json_t *sv = json_pack("{s:s, s:o, s:o, s:o, s:o, s:I, s:I, s:I, s:i, s:b, s:s, s:o, s:o, s:o, s:i}", "rule",
                           "survival", "beta", num(S->beta), "beta_count", num(S->beta_count), "lambda", num(S->lambda),
                           "loglik", num(S->loglik), "cells", (json_int_t)S->cells, "losses", (json_int_t)S->losses,
                           "survivors", (json_int_t)S->survivors, "iterations", S->iterations, "converged",
                           S->converged, "status", S->status ? S->status : "not_run", "beta_boot",
                           boot_json(&S->beta_boot), "beta_count_boot", boot_json(&S->count_boot), "lambda_boot",
                           boot_json(&S->lambda_boot), "bootstrap_failed", S->boot_failed);
    json_t *opt = json_pack("{s:i, s:I, s:f, s:f, s:s}", "bootstrap", r->options.bootstrap, "rng_seed",
                            (json_int_t)r->options.rng_seed, "level", r->options.level, "no_transient_loss",
                            r->options.no_transient_loss, "survival_likelihood",
                            r->options.interval_censored ? "interval" : "density");
    char nb[4][ST_BETA_NOTE_LEN];
    json_t *notes = json_array();
    for (int k = 0, m = st_beta_notes(r, nb); k < m; k++) json_array_append_new(notes, json_string(nb[k]));
    return json_pack("{s:i, s:i, s:o, s:o, s:o, s:o, s:o, s:o, s:o, s:o}", "nseeds", r->nseeds, "nt", r->nt, "t_span",
                     num(r->t_span), "m0", num(r->m0), "mT", num(r->mT), "mean_loss", num(r->mean_loss), "options", opt,
                     "least_squares", ls, "survival", sv, "notes", notes);
}
