/* adhesion_table.c -- the cell-cell adhesion law of the force kernel as a
 * piecewise polynomial in d^2, fitted when a scene's parameters are set.
 *
 * The kernel's adhesive pairs (rest length 1, 1 <= d < rc) need
 * g(d)/d = -alpha f(b)/d, b = kappa (d - 1) (kappa = 2, the reference form;
 * 1, the paper's), f(b) = (b + c) e^{-gamma (b+c)^2} - c e^{-gamma (b^2+c^2)}.
 * Evaluated as written that is a square root, a division and two
 * exponentials per pair (the kernel's most expensive stage), and it loses
 * digits near d = 1, where f ~ b^2 is the difference of two numbers ~c.
 *
 * Instead, with u = d^2 - 1 in [0, rc^2 - 1):
 *     g(d)/d = u^2 H(u),
 * H analytic on the interval (f(0) = f'(0) = 0: f(b) = b^2 phi(b), and
 * b = kappa u/(d + 1)). H is fitted on ST_ADH_PIECES equal pieces of u by
 * Chebyshev interpolation of degree D at D + 1 nodes (computed in long
 * double, with q(x) = (1 + x) e^{-x} - 1 = f's bracket over c e^{-gamma c^2}
 * e^{-gamma b^2}, x = b/c, summed as a series for small x, so there is no
 * cancellation), and stored as monomials in t in [-1, 1] per piece. The
 * kernel evaluates s = u (pieces / (rc^2 - 1)), k = min(floor(s), pieces - 1),
 * t = 2 (s - k) - 1 and Horner's rule with fma(): no square root, division
 * or exponential (docs/performance.md, fifth pass).
 *
 * The degree is the smallest D in 6 .. ST_ADH_MAXDEG for which the table,
 * evaluated exactly as the kernel does, is within 1e-15 of max |g/d| of the
 * long-double law everywhere, and within 1e-14 relative wherever |g/d| >
 * 1e-6 of its maximum, on 4096 points of u plus every piece's ends; both are
 * tighter than the double-precision formula it replaces (4e-15 and ~2e-9 at
 * gamma = 7; tests/unit/test_perf_equiv.c). For gamma = 7, D = 13. A scene
 * whose law no degree fits (very large gamma, e.g. 60) keeps the formula:
 * deg = -1.
 *
 * (Not GSL's gsl_cheb_*: they fit and evaluate in double, and the law in
 * double loses digits near d = 1; the nodes' values and the coefficients
 * here are long double, rounded once.) */
#include <math.h>
#include <string.h>

#include "internal.h"

typedef long double ld;

#define PI_L 3.141592653589793238462643383279502884L

/* (1 + x) e^{-x} - 1, over x^2; the series for small x. */
static ld q_over_x2(ld x) {
    if (fabsl(x) < 0.5L) {
        /* sum_{m >= 2} (-1)^m (1 - m) x^m / m!, over x^2 */
        ld s = 0, term = 0.5L; /* x^(m-2)/m!, from m = 2 */
        for (int m = 2; m < 60; m++) {
            ld c = (m % 2 ? -1.0L : 1.0L) * (ld)(1 - m);
            s += c * term;
            term *= x / (m + 1);
        }
        return s;
    }
    return ((1 + x) * expl(-x) - 1) / (x * x);
}

/* H(u) = (g(d)/d) / u^2, d^2 = 1 + u. */
static ld h_exact(const st_adh_table *t, ld u) {
    ld d = sqrtl(1 + u), kappa = t->paper ? 1.0L : 2.0L;
    ld b = kappa * (d - 1), c = sqrtl(1.0L / (2.0L * (ld)t->gamma));
    ld bu = kappa / (d + 1); /* b/u */
    ld x = b / c;
    return -(ld)t->alpha * c * expl(-(ld)t->gamma * c * c) * expl(-(ld)t->gamma * b * b) * q_over_x2(x) * (bu / c) *
           (bu / c) / d;
}

static ld g_exact(const st_adh_table *t, ld u) { return u * u * h_exact(t, u); }

/* The fit of degree D into t->co and t->coT. */
static void fit(st_adh_table *t, int D, double w) {
    int N = D + 1;
    ld cs[ST_ADH_MAXDEG + 1][ST_ADH_MAXDEG + 1], xs[ST_ADH_MAXDEG + 1]; /* cos(pi j (i + 1/2) / N), the nodes */
    for (int i = 0; i < N; i++) {
        xs[i] = cosl(PI_L * (i + 0.5L) / N);
        for (int j = 0; j < N; j++) cs[j][i] = cosl(PI_L * j * (i + 0.5L) / N);
    }
    for (int k = 0; k < ST_ADH_PIECES; k++) {
        ld f[ST_ADH_MAXDEG + 1], ch[ST_ADH_MAXDEG + 1], mono[ST_ADH_MAXDEG + 1];
        for (int i = 0; i < N; i++) f[i] = h_exact(t, ((ld)k + (xs[i] + 1) / 2) * (ld)w);
        for (int j = 0; j < N; j++) {
            ld a = 0;
            for (int i = 0; i < N; i++) a += f[i] * cs[j][i];
            ch[j] = a * 2 / N;
        }
        ch[0] /= 2;
        /* Chebyshev to monomials: T_0 = 1, T_1 = x, T_n = 2x T_{n-1} - T_{n-2}. */
        ld T0[ST_ADH_MAXDEG + 1] = {1}, T1[ST_ADH_MAXDEG + 1] = {0, 1}, T2[ST_ADH_MAXDEG + 1];
        memset(mono, 0, sizeof mono);
        mono[0] += ch[0];
        if (N > 1) mono[1] += ch[1];
        for (int n = 2; n < N; n++) {
            for (int m = 0; m <= n; m++) T2[m] = (m ? 2 * T1[m - 1] : 0) - (m <= n - 2 ? T0[m] : 0);
            for (int m = 0; m <= n; m++) mono[m] += ch[n] * T2[m];
            memcpy(T0, T1, sizeof T0);
            memcpy(T1, T2, sizeof T1);
        }
        for (int m = 0; m <= ST_ADH_MAXDEG; m++) t->co[m][k] = m < N ? (double)mono[m] : 0.0;
        for (int m = 0; m < ST_ADH_MAXDEG + 4; m++) t->coT[k][m] = m < N ? (double)mono[m] : 0.0;
    }
}

#define NCHECK 4096

void st_adh_table_set(st_adh_table *t, const st_params *p, double rc) {
    double rc2 = rc * rc;
    int paper = p->adhesion_form == ST_ADHESION_PAPER;
    if (t->ready && t->alpha == p->alpha && t->gamma == p->gamma && t->paper == paper && t->rc2 == rc2) return;
    memset(t, 0, sizeof *t);
    t->alpha = p->alpha;
    t->gamma = p->gamma;
    t->paper = paper;
    t->rc2 = rc2;
    t->ready = 1;
    t->deg = -1;
    if (!p->has_adhesion || !(rc2 > 1) || !isfinite(p->alpha) || !(p->gamma > 0) || !isfinite(p->gamma)) return;
    double span = rc2 - 1, w = span / ST_ADH_PIECES;
    t->iw = ST_ADH_PIECES / span;
    if (p->alpha == 0) { /* no force: a table of zeros */
        t->deg = 0;
        return;
    }
    /* The law at the check points d^2 (u in [0, span)), in long double, at
     * the d^2 the kernel sees (u = d^2 - 1 exactly in long double). */
    double d2s[NCHECK + 2 * ST_ADH_PIECES];
    ld ge[NCHECK + 2 * ST_ADH_PIECES], gmax = 0;
    int m = 0;
    for (int i = 0; i < NCHECK; i++) d2s[m++] = 1.0 + span * (i + 0.5) / NCHECK;
    for (int k = 0; k < ST_ADH_PIECES; k++) { /* every piece's ends, just inside */
        d2s[m++] = 1.0 + k * w;
        d2s[m++] = nextafter(1.0 + (k + 1) * w, 0);
    }
    for (int i = 0; i < m; i++) {
        if (!(d2s[i] < rc2)) d2s[i] = nextafter(rc2, 0);
        ge[i] = g_exact(t, (ld)d2s[i] - 1);
        if (fabsl(ge[i]) > gmax) gmax = fabsl(ge[i]);
    }
    if (!(gmax > 0) || !isfinite((double)gmax)) return;
    for (int D = 6; D <= ST_ADH_MAXDEG; D++) {
        t->deg = D;
        fit(t, D, w);
        int ok = 1;
        for (int i = 0; i < m && ok; i++) {
            ld e = fabsl((ld)st_adh_eval(t, d2s[i]) - ge[i]);
            if (!(e <= 1e-15L * gmax) || (fabsl(ge[i]) > 1e-6L * gmax && !(e <= 1e-14L * fabsl(ge[i])))) ok = 0;
        }
        if (ok) return;
    }
    t->deg = -1;
}

double st_adh_table_error(const st_adh_table *t, double *rel) {
    /* The worst error of the table over a fine grid, against the long-double
     * law: absolute (over max |g/d|), and relative where |g/d| > 1e-6 max. */
    double emax = 0, rmax = 0;
    ld gmax = 0;
    const int M = 100000;
    double span = t->rc2 - 1;
    for (int i = 0; i < M; i++) {
        ld g = g_exact(t, (ld)(1.0 + span * (i + 0.5) / M) - 1);
        if (fabsl(g) > gmax) gmax = fabsl(g);
    }
    for (int i = 0; i < M; i++) {
        double d2 = 1.0 + span * (i + 0.5) / M;
        ld g = g_exact(t, (ld)d2 - 1), e = fabsl((ld)st_adh_eval(t, d2) - g);
        if (gmax > 0 && (double)(e / gmax) > emax) emax = (double)(e / gmax);
        if (fabsl(g) > 1e-6L * gmax && (double)(e / fabsl(g)) > rmax) rmax = (double)(e / fabsl(g));
    }
    if (rel) *rel = rmax;
    return emax;
}

double st_adh_exact(const st_adh_table *t, double d2) { return (double)g_exact(t, (ld)d2 - 1); }
