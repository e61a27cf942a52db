/* stats.c -- the statistics of MODEL.md, sampled every stats.interval. */
#include <math.h>
#include <stdlib.h>
#include <stdio.h>
#include <string.h>

#include "internal.h"

const char *const st_sample_names[ST_NSAMPLE_FIELDS] = {
    "t", "cells", "prolif", "diff", "attached", "attached_prolif", "deaths", "death_rate", "vx", "vy",
    "vz", "speed", "basal_density", "stability_margin", "pairs", "clamps", "zero_dist", "rejected",
    "stability_margin_est", NULL};

/* The number of named fields (the last slot is a sentinel). */
#define NFIELDS (ST_NSAMPLE_FIELDS - 1)

st_status st_stats_init(st_sim *s) {
    s->height_hist = gsl_histogram_alloc(40);
    if (!s->height_hist) return ST_ERR_NOMEM;
    gsl_histogram_set_ranges_uniform(s->height_hist, 0.0, 2.0);
    s->next_sample = 0;
    return ST_OK;
}

void st_stats_free(st_sim *s) {
    free(s->samples);
    free(s->height_t);
    free(s->height_z);
    if (s->height_hist) gsl_histogram_free(s->height_hist);
}

void st_stats_compute(st_sim *s, st_sample *o) {
    memset(o, 0, sizeof *o);
    o->t = s->t;
    o->cells = s->n;
    double vx = 0, vy = 0, vz = 0, sp = 0;
    for (int i = 0; i < s->n; i++) {
        if (s->type[i] == 0) o->prolif++;
        if (s->attached[i]) {
            o->attached++;
            if (s->type[i] == 0) o->attached_prolif++;
        }
        const double *v = s->vel + 3 * i;
        vx += v[0];
        vy += v[1];
        vz += v[2];
        sp += sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    }
    o->diff = o->cells - o->prolif;
    if (s->n) {
        o->vx = vx / s->n;
        o->vy = vy / s->n;
        o->vz = vz / s->n;
        o->speed = sp / s->n;
    }
    o->deaths = (double)s->deaths_interval;
    double prev = s->nsamples ? s->samples[s->nsamples - 1].t : 0;
    double span = s->t - prev;
    o->death_rate = (s->n && span > 0) ? o->deaths / s->n / span : 0;
    o->basal_density = o->attached_prolif * 100.0 / (s->P->width * s->P->depth);
    o->stability_margin = s->nsamples ? s->samples[s->nsamples - 1].stability_margin : 0;
    o->stability_margin_est = s->nsamples ? s->samples[s->nsamples - 1].stability_margin_est : 0;
    o->pairs = (double)s->npairs;
    o->clamps = (double)s->clamps;
    o->zero_dist = (double)s->zero_dist;
    o->rejected = (double)s->rejected;
}

/* numerics: dt x an estimate of the Jacobian's spectral radius from below,
 * by ST_RHO_LANCZOS finite-difference products with st_rhs from the fixed
 * start vector of the cell ids (st_rho_lanczos: the pair and membrane forces
 * have a symmetric Jacobian), or, with the rotational force (not symmetric),
 * ST_RHO_ITERS power iterations (st_rho_power); on work vectors 1..5.
 * Deterministic; the counters st_rhs touches are put back, so the state is as
 * before. On the packed tissue 10 Lanczos steps reach 97% of rho(J) (20 power
 * iterations: 95%) for half the force evaluations, while stability_margin
 * (Gershgorin) bounds it from above. */
#define ST_RHO_LANCZOS 10
#define ST_RHO_ITERS 20
static double margin_est(st_sim *s) {
    if (!s->n) return 0;
    size_t cap3 = 3 * (size_t)s->cap;
    double *f0 = s->work + cap3, *v = f0 + cap3, *x = v + cap3, *f1 = x + cap3, *u = f1 + cap3;
    long nevals = s->nevals, npairs = s->npairs, clamps = s->clamps, zero = s->zero_dist;
    st_rhs(s, s->pos, f0);
    st_rho_start(s, v);
    double rho = s->P->has_rotational ? st_rho_power(s, s->pos, f0, ST_RHO_ITERS, v, x, f1)
                                      : st_rho_lanczos(s, s->pos, f0, ST_RHO_LANCZOS, v, x, f1, u);
    s->nevals = nevals;
    s->npairs = npairs;
    s->clamps = clamps;
    s->zero_dist = zero;
    return s->P->dt * rho;
}

st_status st_stats_sample(st_sim *s) {
    if (s->nsamples == s->samples_cap) {
        int cap = s->samples_cap ? 2 * s->samples_cap : 256;
        st_sample *q = realloc(s->samples, sizeof *q * (size_t)cap);
        if (!q) return ST_ERR_NOMEM;
        s->samples = q;
        s->samples_cap = cap;
    }
    st_sample o;
    st_stats_compute(s, &o);
    o.stability_margin = s->P->dt * st_lambda_max(s, s->pos);
    o.stability_margin_est = margin_est(s);
    s->samples[s->nsamples++] = o;
    s->deaths_interval = 0;
    /* Next multiple of the interval after t. */
    double iv = s->P->stats_interval;
    s->next_sample = (floor(s->t / iv + 1e-9) + 1) * iv;
    return ST_OK;
}

st_status st_stats_record_height(st_sim *s, double z) {
    if (s->nheights == s->heights_cap) {
        int cap = s->heights_cap ? 2 * s->heights_cap : 256;
        double *a = realloc(s->height_t, sizeof(double) * (size_t)cap);
        if (!a) return ST_ERR_NOMEM;
        s->height_t = a;
        double *b = realloc(s->height_z, sizeof(double) * (size_t)cap);
        if (!b) return ST_ERR_NOMEM;
        s->height_z = b;
        s->heights_cap = cap;
    }
    s->height_t[s->nheights] = s->t;
    s->height_z[s->nheights] = z;
    s->nheights++;
    if (z < 0) s->height_under++;
    else if (z >= 2.0) s->height_over++;
    else gsl_histogram_increment(s->height_hist, z);
    return ST_OK;
}

static json_t *sample_json(const st_sample *o) {
    json_t *j = json_object();
    const double *v = &o->t;
    for (int k = 0; k < NFIELDS; k++) {
        double x = v[k];
        /* Counts as integers, the rest as reals. */
        if (!isfinite(x)) json_object_set_new(j, st_sample_names[k], json_null()); /* NaN: not in an old snapshot */
        else if ((k >= 1 && k <= 6) || (k >= 14 && k <= 17)) json_object_set_new(j, st_sample_names[k], json_integer((json_int_t)x));
        else json_object_set_new(j, st_sample_names[k], json_real(x));
    }
    return j;
}

/* Forward Euler beyond its stability limit (dt lambda_max < 2) in the bulk
 * of the tissue: the estimate (stability_margin_est) above 2 in two
 * successive samples. One sample above 2 is a dividing pair's stiff spring
 * just after a division, which the paper's scenes have now and then and
 * which passes; two in a row is the packed tissue itself, whose stiffest
 * modes then oscillate from step to step ("chatter", bounded by the
 * nonlinearity: the guard does not catch it), and the velocities, hence
 * the speed statistics, carry it. NULL when there is nothing to say. */
static const char *chatter_warning(const st_sim *s, char *buf, size_t cap) {
    if (strcmp(st_integrators[s->P->integrator]->name, "euler")) return NULL;
    int n = 0;
    double t0 = 0, mx = 0;
    for (int i = 1; i < s->nsamples; i++) {
        /* Taken at another dt (before a set or a phase changed it; the sample at the change itself
         * too, which comes before it in the step): not the current dt's. */
        if (s->t_dt0 > 0 && s->samples[i - 1].t <= s->t_dt0 + 1e-9) continue;
        double a = s->samples[i - 1].stability_margin_est, b = s->samples[i].stability_margin_est;
        if (a > 2 && b > 2) {
            if (!n++) t0 = s->samples[i - 1].t;
            mx = fmax(mx, fmax(a, b));
        }
    }
    if (!n) return NULL; /* (every sample counted was taken at the current dt: the suggestion scales it) */
    snprintf(buf, cap,
             "forward Euler beyond its stability limit: dt x lambda_max ~ %.3g > 2 (stability_margin_est) in %d pair(s) "
             "of successive samples from t = %g h; the stiffest modes oscillate from step to step, so the velocities "
             "and speeds are not to be trusted: use integrator.dt <= %.3g h or integrator.method ros2",
             mx, n, t0, 1.8 * s->P->dt / mx);
    return buf;
}

json_t *st_sim_stats_latest(const st_sim *s) {
    st_sample o;
    st_stats_compute((st_sim *)s, &o);
    if (s->nsamples && s->samples[s->nsamples - 1].t == s->t) { /* ends on a sample: its interval's deaths */
        o.deaths = s->samples[s->nsamples - 1].deaths;
        o.death_rate = s->samples[s->nsamples - 1].death_rate;
    }
    json_t *j = sample_json(&o);
    json_object_set_new(j, "steps", json_integer(s->steps));
    json_object_set_new(j, "phase", json_string(s->phases[s->phase].name));
    json_object_set_new(j, "deaths_total", json_integer(s->deaths_total));
    json_object_set_new(j, "births_total", json_integer(s->births_total));
    json_object_set_new(j, "force_evaluations", json_integer(s->nevals));
    json_object_set_new(j, "accepted", json_integer(s->accepted));
    json_object_set_new(j, "daughters_m_end", json_integer(s->nheights));
    char w[512];
    const char *wt = chatter_warning(s, w, sizeof w);
    json_object_set_new(j, "warning", wt ? json_string(wt) : json_null());
    return j;
}

json_t *st_sim_stats_json(const st_sim *s, double since) {
    json_t *series = json_object();
    json_t *cols[NFIELDS];
    for (int k = 0; k < NFIELDS; k++) {
        cols[k] = json_array();
        json_object_set_new(series, st_sample_names[k], cols[k]);
    }
    for (int i = 0; i < s->nsamples; i++) {
        const st_sample *o = &s->samples[i];
        if (!(o->t > since)) continue;
        json_t *row = sample_json(o);
        for (int k = 0; k < NFIELDS; k++) json_array_append(cols[k], json_object_get(row, st_sample_names[k]));
        json_decref(row);
    }
    json_t *h = json_object();
    json_t *edges = json_array(), *counts = json_array(), *list = json_array(), *lt = json_array();
    const gsl_histogram *g = s->height_hist;
    for (size_t b = 0; b <= g->n; b++) json_array_append_new(edges, json_real(g->range[b]));
    for (size_t b = 0; b < g->n; b++) json_array_append_new(counts, json_integer((json_int_t)g->bin[b]));
    for (int i = 0; i < s->nheights; i++)
        if (s->height_t[i] > since) {
            json_array_append_new(list, json_real(s->height_z[i]));
            json_array_append_new(lt, json_real(s->height_t[i]));
        }
    json_object_set_new(h, "bin_width", json_real(0.05));
    json_object_set_new(h, "edges", edges);
    json_object_set_new(h, "counts", counts);
    json_object_set_new(h, "under", json_integer((json_int_t)s->height_under));
    json_object_set_new(h, "over", json_integer((json_int_t)s->height_over));
    json_object_set_new(h, "total", json_integer(s->nheights));
    json_object_set_new(h, "recent", list);
    json_object_set_new(h, "recent_t", lt);
    json_t *out = json_object();
    json_object_set_new(out, "latest", st_sim_stats_latest(s));
    json_object_set_new(out, "series", series);
    json_object_set_new(out, "height_at_m_end", h);
    return out;
}
