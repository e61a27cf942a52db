/* test_beta.c -- the steady-state estimate beta (core/beta.c): recovery of a
 * known beta and lambda from synthetic survival data, the 6 % rule, regain
 * cancellation, bootstrap reproducibility. */
#include <gsl/gsl_errno.h>
#include <gsl/gsl_randist.h>
#include <gsl/gsl_rng.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "stratum/analysis.h"

/* nseeds seeds of n0 cells each: a cell survives for good with probability
 * beta, else it is lost at an Exp(lambda) time; sampled every dt h up to T.
 * flicker: per sample and seed, the chance that one cell detaches for one
 * sample and comes back (noise the regain rule must cancel). */
static void synth(st_beta_series *s, int nseeds, int n0, double beta, double lambda, double T, double dt,
                  double flicker, unsigned long seed) {
    int nt = (int)(T / dt + 0.5) + 1;
    st_beta_series_alloc(s, nseeds, nt, NULL);
    for (int k = 0; k < nt; k++) s->t[k] = k * dt;
    gsl_rng *r = gsl_rng_alloc(gsl_rng_mt19937);
    gsl_rng_set(r, seed);
    for (int j = 0; j < nseeds; j++) {
        double *p = s->p + (size_t)j * nt;
        for (int k = 0; k < nt; k++) p[k] = n0;
        for (int c = 0; c < n0; c++) {
            if (gsl_rng_uniform(r) < beta) continue;
            double tl = gsl_ran_exponential(r, 1 / lambda);
            for (int k = 0; k < nt; k++)
                if (s->t[k] >= tl) p[k] -= 1;
        }
        for (int k = 1; k + 1 < nt; k++)
            if (gsl_rng_uniform(r) < flicker && p[k] > 0) p[k] -= 1;
    }
    gsl_rng_free(r);
}

static void test_events(void) {
    long loss[8], surv;
    /* Two losses, a regain cancels the LATEST (sample 2), not the first. */
    double a[] = {10, 9, 8, 9};
    long n = st_beta_events(a, 4, loss, &surv);
    CHECK(n == 1 && loss[1] == 1 && loss[2] == 0 && surv == 9, "regain cancels the latest earlier loss (n=%ld, loss[1]=%ld, loss[2]=%ld, survivors=%ld)", n, loss[1], loss[2], surv);
    /* A longer hand-built series: everything cancels, then one final loss. */
    double b[] = {10, 8, 9, 7, 7, 10, 9};
    n = st_beta_events(b, 7, loss, &surv);
    CHECK(n == 1 && loss[1] == 0 && loss[3] == 0 && loss[6] == 1 && surv == 9,
          "regains cancel back to the first losses; one net loss at the end (n=%ld, survivors=%ld)", n, surv);
    /* A billion cells lost at once (a fuzzer's find: the stack held one entry per cell, 8 GB): runs. */
    double g[] = {1e9, 6, 7, 6};
    n = st_beta_events(g, 4, loss, &surv);
    CHECK(n == 999999994 && loss[1] == 999999993 && loss[3] == 1 && surv == 6,
          "a regain cancels one of a billion losses at once (n=%ld, loss[1]=%ld, survivors=%ld)", n, loss[1], surv);
    /* A gain above the start is a surplus the next loss consumes. */
    double c[] = {5, 6, 5, 4};
    n = st_beta_events(c, 4, loss, &surv);
    CHECK(n == 1 && loss[2] == 0 && loss[3] == 1 && surv == 4, "surplus gain is consumed before a loss counts (n=%ld, survivors=%ld)", n, surv);
}

static void test_recovery(void) {
    const double beta = 0.6, lambda = 0.01;
    const int ns = 25, n0 = 100;
    st_beta_series s;
    /* Hourly samples: the density at the sample time is then close to exact. */
    synth(&s, ns, n0, beta, lambda, 1008, 1, 0.02, 12345);
    st_beta_options o;
    st_beta_options_init(&o);
    st_beta_report r;
    st_error e = {0};
    CHECK(st_beta_estimate(&s, &o, &r, &e) == ST_OK, "estimate runs (%s)", e.message);
    const st_beta_surv *S = &r.survival;
    const st_beta_ls *L = &r.least_squares;
    /* The binomial SE of the cured fraction over ns*n0 cells; the bootstrap
     * SE must be of that size (0.5x..2x) and beta within 3 of them. */
    double se_bin = sqrt(beta * (1 - beta) / (ns * n0));
    printf("# survival: beta %.4f se %.4f [%.4f, %.4f], lambda %.5f se %.5f; binomial se %.4f\n", S->beta,
           S->beta_boot.se, S->beta_boot.lo, S->beta_boot.hi, S->lambda, S->lambda_boot.se, se_bin);
    printf("# least squares: rule %s beta %.3f (%.4f) se %.3f lambda %.5f se %.5f rms %.3f\n",
           st_beta_rule_name(L->rule), L->beta, L->beta_fraction, L->beta_boot.se, L->lambda, L->lambda_boot.se,
           L->fit.rms);
    CHECK(S->converged && !strcmp(S->status, "success"), "survival MLE converged (%s, %d iterations)", S->status, S->iterations);
    CHECK(S->beta_boot.n == o.bootstrap && S->boot_failed == 0, "all %d bootstrap resamples fitted (%d failed)", o.bootstrap, S->boot_failed);
    CHECK(S->beta_boot.se > 0.5 * se_bin && S->beta_boot.se < 2 * se_bin, "survival bootstrap se %.4f is of the binomial size %.4f", S->beta_boot.se, se_bin);
    CHECK(S->beta_boot.lo <= beta && beta <= S->beta_boot.hi, "true beta %.2f inside the 95%% interval [%.4f, %.4f]", beta, S->beta_boot.lo, S->beta_boot.hi);
    CHECK_NEAR(S->beta, beta, 3 * S->beta_boot.se, "survival beta within 3 bootstrap se");
    CHECK_NEAR(S->lambda, lambda, 3 * S->lambda_boot.se, "survival lambda within 3 bootstrap se");
    CHECK(S->lambda_boot.lo <= lambda && lambda <= S->lambda_boot.hi, "true lambda inside [%.5f, %.5f]", S->lambda_boot.lo, S->lambda_boot.hi);
    CHECK(L->rule == ST_BETA_LEAST_SQUARES && L->fit.converged, "least squares rule and converged fit (%s)", st_beta_rule_name(L->rule));
    CHECK_NEAR(L->beta_fraction, beta, 3 * L->fraction_boot.se, "least-squares beta fraction within 3 bootstrap se");
    CHECK_NEAR(L->beta, beta * n0, 3 * L->beta_boot.se, "least-squares beta count within 3 bootstrap se");
    CHECK_NEAR(L->lambda, lambda, 3 * L->lambda_boot.se, "least-squares lambda within 3 bootstrap se");
    CHECK(L->beta_boot.lo <= beta * n0 && beta * n0 <= L->beta_boot.hi, "true beta count inside [%.2f, %.2f]", L->beta_boot.lo, L->beta_boot.hi);
    json_t *j = st_beta_report_json(&r);
    CHECK(j && !strcmp(json_string_value(json_object_get(json_object_get(j, "survival"), "rule")), "survival"),
          "report JSON names the rule");
    char nb[4][ST_BETA_NOTE_LEN];
    CHECK(st_beta_notes(&r, nb) == 0 && json_array_size(json_object_get(j, "notes")) == 0,
          "a sound estimate has no notes");
    json_decref(j);
    st_beta_series_free(&s);

    /* The paper's 6-hourly sampling with the interval-censored likelihood. */
    synth(&s, ns, n0, beta, lambda, 1008, 6, 0.0, 777);
    o.interval_censored = 1;
    o.bootstrap = 100;
    CHECK(st_beta_estimate(&s, &o, &r, &e) == ST_OK, "interval-censored estimate runs");
    CHECK_NEAR(r.survival.beta, beta, 3 * r.survival.beta_boot.se, "6-hourly, interval likelihood: beta within 3 se");
    CHECK_NEAR(r.survival.lambda, lambda, 3 * r.survival.lambda_boot.se, "6-hourly, interval likelihood: lambda within 3 se");
    st_beta_series_free(&s);
}

static void test_mean_final(void) {
    st_beta_series s;
    /* 3 % mean loss: below the 6 % threshold. */
    synth(&s, 10, 100, 0.97, 0.05, 504, 6, 0.0, 99);
    st_beta_report r;
    st_error e = {0};
    st_beta_options o;
    st_beta_options_init(&o);
    o.bootstrap = 50;
    CHECK(st_beta_estimate(&s, &o, &r, &e) == ST_OK, "estimate runs");
    CHECK(r.mean_loss < 0.06, "mean loss %.3f below 6%%", r.mean_loss);
    CHECK(r.least_squares.rule == ST_BETA_MEAN_FINAL, "rule switches to mean_final (%s)", st_beta_rule_name(r.least_squares.rule));
    CHECK_NEAR(r.least_squares.beta, r.mT, 1e-12, "mean_final beta is the mean final count");
    CHECK(isnan(r.least_squares.lambda), "mean_final reports no lambda");
    {
        char nb[4][ST_BETA_NOTE_LEN];
        json_t *j = st_beta_report_json(&r);
        json_t *nj = json_object_get(j, "notes");
        CHECK(st_beta_notes(&r, nb) == 1 && strstr(nb[0], "not used") && json_array_size(nj) == 1 &&
                  !strcmp(json_string_value(json_array_get(nj, 0)), nb[0]),
              "mean_final: one note, that the fit is not used (%s)", nb[0]);
        json_decref(j);
    }
    /* Just above the threshold the fit decides. */
    o.no_transient_loss = 0.01;
    CHECK(st_beta_estimate(&s, &o, &r, &e) == ST_OK && r.least_squares.rule == ST_BETA_LEAST_SQUARES,
          "threshold 1%%: rule is least_squares");
    st_beta_series_free(&s);
    /* No loss at all: survival beta = 1. */
    st_beta_series_alloc(&s, 2, 5, NULL);
    for (int k = 0; k < 5; k++) s.t[k] = k, s.p[k] = s.p[5 + k] = 50;
    o.bootstrap = 10;
    CHECK(st_beta_estimate(&s, &o, &r, &e) == ST_OK && r.survival.beta == 1 && !strcmp(r.survival.status, "no_losses"),
          "no losses: survival beta = 1 (%s)", r.survival.status);
    st_beta_series_free(&s);
}

/* A mean that decays towards -20 (m = 100 e^{-t/100} - 20 over 50 h, both
 * seeds alike): the fit's beta is -20 and the report says what that means. */
static void test_negative_beta(void) {
    st_beta_series s;
    const int nt = 26;
    st_beta_series_alloc(&s, 2, nt, NULL);
    for (int k = 0; k < nt; k++) {
        s.t[k] = 2.0 * k;
        s.p[k] = s.p[nt + k] = 100 * exp(-s.t[k] / 100) - 20;
    }
    st_beta_options o;
    st_beta_options_init(&o);
    o.bootstrap = 10;
    st_beta_report r;
    st_error e = {0};
    CHECK(st_beta_estimate(&s, &o, &r, &e) == ST_OK, "estimate runs (%s)", e.message);
    CHECK(r.least_squares.rule == ST_BETA_LEAST_SQUARES, "rule least_squares (%s)",
          st_beta_rule_name(r.least_squares.rule));
    CHECK_NEAR(r.least_squares.beta, -20, 1e-4, "the fit recovers the asymptote -20");
    char nb[4][ST_BETA_NOTE_LEN];
    int m = st_beta_notes(&r, nb);
    CHECK(m >= 1 && strstr(nb[0], "below 0"), "a note says the beta is below 0 (%d notes: %s)", m, m ? nb[0] : "");
    st_beta_series_free(&s);
}

static void test_bootstrap_reproducible(void) {
    st_beta_series s;
    synth(&s, 8, 100, 0.5, 0.02, 400, 6, 0.05, 4242);
    st_beta_options o;
    st_beta_options_init(&o);
    st_beta_report a, b, c;
    st_beta_estimate(&s, &o, &a, NULL);
    st_beta_estimate(&s, &o, &b, NULL);
    CHECK(memcmp(&a.survival.beta_boot, &b.survival.beta_boot, sizeof a.survival.beta_boot) == 0 &&
              memcmp(&a.least_squares.beta_boot, &b.least_squares.beta_boot, sizeof a.least_squares.beta_boot) == 0 &&
              memcmp(&a.least_squares.lambda_boot, &b.least_squares.lambda_boot, sizeof a.least_squares.lambda_boot) == 0,
          "same rng seed: identical bootstrap (se %.6g, ci [%.6g, %.6g])", a.survival.beta_boot.se, a.survival.beta_boot.lo,
          a.survival.beta_boot.hi);
    o.rng_seed = 2;
    st_beta_estimate(&s, &o, &c, NULL);
    CHECK(c.survival.beta_boot.se != a.survival.beta_boot.se, "another rng seed: another bootstrap");
    CHECK(c.survival.beta == a.survival.beta, "the point estimate does not depend on the rng seed");
    st_error e = {0};
    json_t *doc = json_pack("{s:[f,f,f], s:[[i,i,i]]}", "t", 0.0, 1.0, 2.0, "series", 3, 2, 1);
    st_beta_series q;
    CHECK(st_analysis_series_from_json(doc, -INFINITY, &q, &e) == ST_OK && q.nt == 3 && q.nseeds == 1,
          "series from JSON");
    CHECK(st_beta_estimate(&q, &o, &a, &e) == ST_ERR_INVALID, "fewer than 4 samples is rejected: %s", e.message);
    st_beta_series_free(&q);
    json_decref(doc);
    /* Counts are counts (a fuzzer's find: 1e300 went through lround into a signed overflow). */
    static const char *bad[] = {"[10, 9, 1e300, 7]", "[10, 9, -1, 7]"};
    for (int k = 0; k < 2; k++) {
        char txt[160];
        snprintf(txt, sizeof txt, "{\"t\": [0, 1, 2, 3], \"series\": [[10, 9, 8, 7], %s]}", bad[k]);
        doc = json_loads(txt, 0, NULL);
        memset(&e, 0, sizeof e);
        CHECK(doc && st_analysis_series_from_json(doc, -INFINITY, &q, &e) == ST_ERR_INVALID && !strcmp(e.field, "series") &&
                  strstr(e.message, "series[1][2]"),
              "a count of %s refused naming series[1][2] (%s)", k ? "-1" : "1e300", e.message);
        json_decref(doc);
    }
    st_beta_series_alloc(&q, 1, 4, NULL);
    for (int k = 0; k < 4; k++) q.t[k] = k, q.p[k] = 10 - k;
    q.p[3] = NAN;
    memset(&e, 0, sizeof e);
    CHECK(st_beta_estimate(&q, &o, &a, &e) == ST_ERR_INVALID && !strcmp(e.field, "series"),
          "st_beta_estimate refuses a NaN count (%s)", e.message);
    st_beta_series_free(&q);
    st_beta_series_free(&s);
}

int main(void) {
    gsl_set_error_handler_off();
    test_events();
    test_recovery();
    test_mean_final();
    test_negative_beta();
    test_bootstrap_reproducible();
    return CHECK_DONE();
}
