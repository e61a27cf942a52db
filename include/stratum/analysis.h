/* stratum/analysis.h -- the steady-state estimate beta of MODEL.md.
 *
 * Input: for several seeds of one parameter set, the number of attached
 * proliferative cells p_s(t_k) on a common time grid after the release
 * (t_0 is the release; times are used as t_k - t_0). Output: beta by the two
 * analyses of MODEL.md, with bootstrap uncertainty over seeds:
 *
 *   least squares (the paper's text): fit the mean over seeds
 *       m(t) = omega exp(-lambda t) + beta
 *   with GSL's trust-region nonlinear least squares; if the mean loss at the
 *   last time, 1 - m(T)/m(0), is below 6 %, beta is the mean final count
 *   m(T) instead ("the fit has no transient to find").
 *
 *   survival (the reference analysis): each net loss of an attached
 *   proliferative cell is an event at the sample time it is first seen (a
 *   regain cancels the latest earlier loss), survivors are censored at T, and
 *       S(t) = (1 - beta) exp(-lambda t) + beta
 *   is fitted by maximum likelihood (a loss contributes -dS/dt at its time, a
 *   survivor S(T)); beta in (0,1) through a logit, lambda > 0 through a log,
 *   maximised with the Nelder-Mead simplex (gsl_multimin nmsimplex2).
 *
 * Pure computation: no I/O, no global state, thread-safe. GSL's default
 * error handler aborts; programs should call gsl_set_error_handler_off()
 * once at start (the `stratum` command does). Status codes of the fits are
 * reported, never raised.
 */
#ifndef STRATUM_ANALYSIS_H
#define STRATUM_ANALYSIS_H

#include <jansson.h>

#include "stratum/sim.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ===== Series ========================================================== */

/* Per-seed series on a common grid; owns its arrays. */
typedef struct st_beta_series {
    int nseeds;   /* Number of seeds (rows). */
    int nt;       /* Number of samples per seed (columns). */
    double *t;    /* nt times, increasing (h). */
    double *p;    /* nseeds x nt counts, row-major: p[s * nt + k]. */
} st_beta_series;

/* Allocate a zeroed series of nseeds x nt; ST_OK or ST_ERR_NOMEM/INVALID. */
st_status st_beta_series_alloc(st_beta_series *s, int nseeds, int nt, st_error *err);
/* Free the arrays (the struct itself is the caller's). NULL is fine. */
void st_beta_series_free(st_beta_series *s);
/* Read {"t": [...], "series": [[...per seed...], ...]} (the per-set form of
 * `stratum sweep --out` and the simple form of `stratum beta`). Samples with
 * t < t0 are dropped (t0 = -INFINITY keeps all). A seed whose row is not as
 * long as t is refused, naming it (not cut to the shortest). */
st_status st_analysis_series_from_json(json_t *doc, double t0, st_beta_series *out, st_error *err);

/* Net losses of one seed's series p[0..nt-1] (rounded to integers):
 * losses[k] (k = 1..nt-1; losses[0] = 0) is the number of cells first seen
 * lost at sample k after regains cancel the latest earlier losses; a gain
 * with no loss to cancel is a surplus that later losses consume first.
 * *survivors = p[0] minus the uncancelled losses. Returns the number of loss
 * events. */
long st_beta_events(const double *p, int nt, long *losses, long *survivors);

/* ===== Estimate ======================================================== */

typedef enum st_beta_rule {
    ST_BETA_LEAST_SQUARES = 0, /* beta from the exponential fit of the mean. */
    ST_BETA_MEAN_FINAL,        /* Mean loss below the threshold: beta = m(T). */
    ST_BETA_SURVIVAL           /* Maximum likelihood of the survival form. */
} st_beta_rule;

/* Stable names: "least_squares", "mean_final", "survival". */
const char *st_beta_rule_name(st_beta_rule r);

typedef struct st_beta_options {
    int bootstrap;            /* Bootstrap resamples over seeds. Default: 200 (0: none). */
    unsigned long rng_seed;   /* Seed of the bootstrap RNG (mt19937). Default: 1. */
    double level;             /* Percentile interval level. Default: 0.95. */
    double no_transient_loss; /* Mean-loss threshold of the mean_final rule. Default: 0.06. */
    int interval_censored;    /* Survival: a loss lies in (t_{k-1}, t_k] (likelihood
                                 S(t_{k-1}) - S(t_k)) instead of the density at t_k.
                                 Default: 0 (the reference analysis). */
} st_beta_options;

/* Fill *o with the defaults above. */
void st_beta_options_init(st_beta_options *o);

/* Bootstrap summary of one quantity. */
typedef struct st_beta_boot {
    double se;    /* Standard deviation over the resamples; NAN if n < 2. */
    double lo;    /* Lower percentile ((1-level)/2). */
    double hi;    /* Upper percentile ((1+level)/2). */
    int n;        /* Resamples that gave a value. */
} st_beta_boot;

/* One nonlinear least-squares fit of m(t) = omega exp(-lambda t) + beta. */
typedef struct st_beta_lsfit {
    double omega, lambda, beta;          /* Fitted parameters (counts, 1/h, counts). */
    double omega_se, lambda_se, beta_se; /* Asymptotic, from J^T J scaled by chisq/dof. */
    double chisq;                        /* Sum of squared residuals (counts^2). */
    double rms;                          /* sqrt(chisq / nt). */
    int dof;                             /* nt - 3. */
    int iterations;                      /* Trust-region iterations. */
    int status;                          /* GSL status of the driver (0: success). */
    int info;                            /* Which test stopped it (1 xtol, 2 gtol, 3 ftol). */
    int converged;                       /* status == 0 and the parameters are finite. */
} st_beta_lsfit;

typedef struct st_beta_ls {
    st_beta_rule rule;            /* least_squares or mean_final. */
    double beta;                  /* Counts. */
    double beta_fraction;         /* beta / m(0). */
    double lambda;                /* 1/h; NAN under mean_final. */
    double omega;                 /* Counts; NAN under mean_final. */
    st_beta_lsfit fit;            /* The fit (run under both rules). */
    st_beta_boot beta_boot, fraction_boot, lambda_boot; /* lambda: LS-rule resamples only. */
    int boot_least_squares;       /* Resamples whose rule was least_squares. */
    int boot_mean_final;          /* ... mean_final. */
    int boot_failed;              /* Resamples where the fit did not converge (dropped). */
} st_beta_ls;

typedef struct st_beta_surv {
    double beta;                  /* Fraction of the initial cells (0..1). */
    double beta_count;            /* beta x mean initial count. */
    double lambda;                /* 1/h; NAN when nothing was lost. */
    double loglik;                /* Maximised log-likelihood. */
    long cells, losses, survivors;/* Pooled over seeds. */
    int iterations;               /* Simplex iterations. */
    int converged;                /* The simplex met its size test. */
    const char *status;           /* "success"; "no_losses" (beta = 1), "all_lost" (beta = 0),
                                     "beta_at_zero" (the maximum is on the boundary: no plateau
                                     seen yet); "max_iter" (not converged). */
    st_beta_boot beta_boot, count_boot, lambda_boot;
    int boot_failed;
} st_beta_surv;

typedef struct st_beta_report {
    int nseeds, nt;
    double t_span;                /* t[nt-1] - t[0] (h). */
    double m0, mT;                /* Mean count at the first and last sample. */
    double mean_loss;             /* 1 - mT/m0. */
    st_beta_options options;      /* As used. */
    st_beta_ls least_squares;
    st_beta_surv survival;
} st_beta_report;

/* Estimate beta both ways with bootstrap over seeds. o may be NULL (the
 * defaults). Deterministic for the same data and options. ST_ERR_INVALID
 * for fewer than 4 samples, no seeds, a grid that is not finite and
 * increasing, a count outside [0, 1e9] or m(0) <= 0. */
st_status st_beta_estimate(const st_beta_series *d, const st_beta_options *o, st_beta_report *r,
                           st_error *err);

/* The report's caveats, one sentence each (at most 4, ST_BETA_NOTE_LEN
 * bytes each, NUL-terminated): a negative least-squares beta, a fit that
 * the rule did not use, an interval from fewer than half of the
 * resamples. Returns how many. The text and JSON reports both carry them. */
#define ST_BETA_NOTE_LEN 200
int st_beta_notes(const st_beta_report *r, char notes[][ST_BETA_NOTE_LEN]);

/* The report as JSON (new reference); NANs are written as null; the notes
 * (st_beta_notes) under "notes". */
json_t *st_beta_report_json(const st_beta_report *r);

#ifdef __cplusplus
}
#endif
#endif /* STRATUM_ANALYSIS_H */
