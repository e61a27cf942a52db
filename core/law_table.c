/* law_table.c -- the pair law of the force kernel (repulsion and adhesion,
 * rest length 1) as one piecewise polynomial table in v = d^2 - 1, fitted
 * when a scene's parameters are set.
 *
 * The kernel's pairs need g(d)/d (the force over the distance, so that the
 * force is (g/d) (r_j - r_i)):
 *   repulsion, d < 1:        g/d = k ln(d)/d                 (MODEL.md, l = 1)
 *   adhesion, 1 <= d < rc:   g/d = -alpha f(b)/d, b = kappa (d - 1) (kappa = 2,
 *                            the reference form; 1, the paper's),
 *                            f(b) = (b + c) e^{-gamma (b+c)^2} - c e^{-gamma (b^2+c^2)}.
 * As written that is a square root, a division and a log or two exps per
 * pair, and both lose digits near d = 1 (ln(d) of a d near 1; f ~ b^2, the
 * difference of two numbers ~c). Instead, with v = d^2 - 1:
 *   repulsion:  g/d = v P(v),   P(v) = k log1p(v) / (2 v sqrt(1 + v)),  v in [vlo, 0)
 *   adhesion:   g/d = v^2 H(v), H analytic (f(0) = f'(0) = 0),         v in [0, rc^2 - 1)
 * P and H are fitted on equal pieces of width w = 2^-q (nr of them from
 * vlo = -nr w, the piece boundary at or below ST_LAW_DLO^2 - 1, to 0; na
 * from 0 to rc^2 - 1: both branches meet at a piece boundary, exactly) by
 * Chebyshev interpolation of degree ST_LAW_DEG (7) at 8 nodes, computed in
 * long double (H through q(x) = (1 + x) e^{-x} - 1 summed as a series for
 * small x, so there is no cancellation), and stored as monomials in t in
 * [-1, 1], one row of 8 coefficients (64 bytes, one cache line) per piece:
 * the repulsion's pieces first, then the adhesion's. The kernel evaluates
 *   s = (v - vlo) 2^q (exact but for the subtraction), k = clamp(floor(s)),
 *   t = 2 (s - k) - 1, Estrin's scheme with fma(),
 *   g/d = v h or v^2 h
 * (st_law_eval): no square root, division, log or exp, and one linear map
 * for both branches. The pairs closer than dlo = sqrt(1 + vlo) (just
 * below 0.7 CD, and above every scene's log floor, at most 0.5) take the
 * formula (forces.c, law_slow): ~1e-4 of the pairs of the filled tissue.
 *
 * q is the smallest (from 2, up to ST_LAW_MAXQ) for which each branch,
 * evaluated exactly as the kernel does, is within 1e-15 of its max |g/d|
 * of the long-double law everywhere, and within 0.7e-14 relative wherever
 * |g/d| > 1e-6 of its maximum, on 4096 points plus every piece's ends (the
 * tests check 1e-14 on 10^5 points); both are tighter than the
 * double-precision formulas it replaces (tests/unit/test_perf_equiv.c).
 * For the reference parameters: q = 6, nr = 33, na = 192
 * (docs/performance.md, fourteenth pass). A scene whose law does not fit
 * (very large gamma, e.g. 300) keeps the formulas: deg = -1. A branch the
 * scene does not name is pieces of zeros.
 *
 * (Not GSL's gsl_cheb_*: they fit and evaluate in double, and the laws in
 * double lose digits near d = 1; the nodes' values and the coefficients here
 * are long double, rounded once.) */
#include <math.h>
#include <pthread.h>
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

/* log1p(v)/v, the series for small v. */
static ld log1p_over(ld v) {
    if (fabsl(v) < 1e-3L) {
        ld s = 0, p = 1;
        for (int m = 1; m < 12; m++, p *= -v) s += p / m;
        return s;
    }
    return log1pl(v) / v;
}

/* The fitted functions: P(v) (branch 0) and H(v) (branch 1). */
static ld fitted(const st_law_table *t, int branch, ld v) {
    ld d = sqrtl(1 + v);
    if (branch == 0) return (ld)t->k * log1p_over(v) / (2 * d);
    ld kappa = t->paper ? 1.0L : 2.0L;
    ld b = kappa * (d - 1), c = sqrtl(1.0L / (2.0L * (ld)t->gamma));
    ld bu = kappa / (d + 1); /* b/v */
    ld x = b / c;
    return -(ld)t->alpha * c * expl(-(ld)t->gamma * c * c) * expl(-(ld)t->gamma * b * b) * q_over_x2(x) * (bu / c) *
           (bu / c) / d;
}

/* g/d at v in long double. */
static ld g_exact(const st_law_table *t, ld v) {
    if (v < 0) return t->rep ? v * fitted(t, 0, v) : 0;
    return t->adh ? v * v * fitted(t, 1, v) : 0;
}

/* Fit one branch's np pieces of width w from lo into rows row0 .. */
static void fit(st_law_table *t, int branch, int row0, int np, ld lo, ld w) {
    enum { N = ST_LAW_DEG + 1 };
    ld cs[N][N], xs[N]; /* cos(pi j (i + 1/2) / N), the nodes */
    for (int i = 0; i < N; i++) {
        xs[i] = cosl(PI_L * (i + 0.5L) / N);
        for (int j = 0; j < N; j++) cs[j][i] = cosl(PI_L * j * (i + 0.5L) / N);
    }
    for (int k = 0; k < np; k++) {
        ld f[N], ch[N], mono[N];
        for (int i = 0; i < N; i++) f[i] = fitted(t, branch, lo + ((ld)k + (xs[i] + 1) / 2) * w);
        for (int j = 0; j < N; j++) {
            ld a = 0;
            for (int i = 0; i < N; i++) a += f[i] * cs[j][i];
            ch[j] = a * 2 / N;
        }
        ch[0] /= 2;
        /* Chebyshev to monomials: T_0 = 1, T_1 = x, T_n = 2x T_{n-1} - T_{n-2}. */
        ld T0[N] = {1}, T1[N] = {0, 1}, T2[N];
        memset(mono, 0, sizeof mono);
        mono[0] += ch[0];
        mono[1] += ch[1];
        for (int n = 2; n < N; n++) {
            for (int m = 0; m <= n; m++) T2[m] = (m ? 2 * T1[m - 1] : 0) - (m <= n - 2 ? T0[m] : 0);
            for (int m = n + 1; m < N; m++) T2[m] = 0;
            for (int m = 0; m <= n; m++) mono[m] += ch[n] * T2[m];
            memcpy(T0, T1, sizeof T0);
            memcpy(T1, T2, sizeof T1);
        }
        for (int m = 0; m < N; m++) t->co[row0 + k][m] = (double)mono[m];
    }
}

#define NCHECK 4096

/* The branch's check points d^2 (just inside its interval, as the kernel
 * sees them) and the worst errors there: *abs over the branch's max |g/d|,
 * *rel where |g/d| > 1e-6 of it. M points, plus every piece's ends. */
static void branch_error(const st_law_table *t, int branch, int M, double *abs_, double *rel_) {
    double lo = branch ? 1.0 : t->d2lo, hi = branch ? t->rc2 : 1.0;
    int np = branch ? t->na : t->nr;
    double w = t->w;
    ld gmax = 0, emax = 0, rmax = 0;
    for (int pass = 0; pass < 2; pass++)
        for (int i = 0; i < M + 2 * np; i++) {
            double d2 = i < M ? lo + (hi - lo) * (i + 0.5) / M
                              : ((i - M) % 2 ? nextafter(lo + ((i - M) / 2 + 1) * w, 0) : lo + ((i - M) / 2) * w);
            if (!(d2 < hi)) d2 = nextafter(hi, 0);
            if (d2 < lo) d2 = lo;
            ld g = g_exact(t, (ld)d2 - 1);
            if (pass == 0) {
                if (fabsl(g) > gmax) gmax = fabsl(g);
                continue;
            }
            ld e = fabsl((ld)st_law_eval(t, d2) - g);
            if (gmax > 0 && e / gmax > emax) emax = e / gmax;
            if (fabsl(g) > 1e-6L * gmax && e / fabsl(g) > rmax) rmax = e / fabsl(g);
            if (gmax == 0 && e > emax) emax = e; /* a branch of zeros: exactly zero */
        }
    *abs_ = (double)emax;
    if (rel_) *rel_ = (double)rmax;
}

/* The parameters a table depends on are those of t (ready) already. */
static int same_law(const st_law_table *t, const st_params *p, double rc2, int paper, int rep, int adh) {
    return t->ready && t->alpha == p->alpha && t->gamma == p->gamma && t->paper == paper && t->rc2 == rc2 &&
           t->k == p->k && t->lfloor == p->log_floor && t->rep == rep && t->adh == adh;
}

/* The fit costs ~7 ms (long double, 4096 points checked per try of q),
 * which every new or restored simulation used to pay: a sweep's forks, a
 * job created over HTTP. A process-wide cache of the last few tables, keyed
 * by their parameters, under a lock (jobs are created in threads); the fit
 * is a function of those parameters alone, so a cached table is the same
 * bits as a fresh one. */
#define LAW_CACHE 4
static st_law_table law_cache[LAW_CACHE];
static unsigned law_cache_next;
static pthread_mutex_t law_cache_mu = PTHREAD_MUTEX_INITIALIZER;

static void law_fit(st_law_table *t, const st_params *p, double rc2, int paper, int rep, int adh);

void st_law_table_set(st_law_table *t, const st_params *p, double rc) {
    double rc2 = rc * rc;
    int paper = p->adhesion_form == ST_ADHESION_PAPER, rep = p->has_repulsion, adh = p->has_adhesion;
    if (same_law(t, p, rc2, paper, rep, adh)) return;
    pthread_mutex_lock(&law_cache_mu);
    for (int c = 0; c < LAW_CACHE; c++)
        if (same_law(&law_cache[c], p, rc2, paper, rep, adh)) {
            memcpy(t, &law_cache[c], sizeof *t);
            pthread_mutex_unlock(&law_cache_mu);
            return;
        }
    pthread_mutex_unlock(&law_cache_mu);
    law_fit(t, p, rc2, paper, rep, adh); /* outside the lock: two threads may fit the same table, alike */
    pthread_mutex_lock(&law_cache_mu);
    memcpy(&law_cache[law_cache_next++ % LAW_CACHE], t, sizeof *t);
    pthread_mutex_unlock(&law_cache_mu);
}

static void law_fit(st_law_table *t, const st_params *p, double rc2, int paper, int rep, int adh) {
    memset(t, 0, sizeof *t);
    t->alpha = p->alpha;
    t->gamma = p->gamma;
    t->k = p->k;
    t->lfloor = p->log_floor;
    t->paper = paper;
    t->rep = rep;
    t->adh = adh;
    t->rc2 = rc2;
    t->ready = 1;
    t->deg = -1;
    t->vlo = ST_LAW_DLO * ST_LAW_DLO - 1.0;
    t->d2lo = 1.0 + t->vlo;
    if ((!rep && !adh) || !(rc2 >= 1) || (adh && !(rc2 > 1)) || !isfinite(p->k)) return;
    if (adh && (!isfinite(p->alpha) || !(p->gamma > 0) || !isfinite(p->gamma))) return;
    const double span = adh ? rc2 - 1 : 0, vlo0 = ST_LAW_DLO * ST_LAW_DLO - 1.0;
    const int on[2] = {rep && p->k != 0, adh && p->alpha != 0};
    /* The widest pieces (2^-q) on which both branches fit. */
    for (int q = 2; q <= ST_LAW_MAXQ; q++) {
        double w = ldexp(1.0, -q);
        int nr = (int)ceil(-vlo0 / w), na = (int)ceil(span / w);
        if (nr + na > ST_LAW_MAXROWS) break;
        t->w = w;
        t->iw = ldexp(1.0, q);
        t->nr = nr;
        t->na = na;
        t->vlo = -nr * w;
        t->d2lo = 1.0 + t->vlo;
        if (!(t->d2lo > p->log_floor * p->log_floor)) break; /* the floor is for the formula */
        int ok = 1;
        for (int branch = 0; branch < 2 && ok; branch++) {
            int row0 = branch ? nr : 0, np = branch ? na : nr;
            if (!np) continue;
            if (!on[branch]) {
                memset(t->co[row0], 0, sizeof t->co[0] * (size_t)np);
                continue;
            }
            fit(t, branch, row0, np, branch ? 0 : (ld)t->vlo, (ld)w);
            double ea, er;
            branch_error(t, branch, NCHECK, &ea, &er);
            ok = ea <= 1e-15 && er <= 0.7e-14; /* a margin: the tests check 10^5 points */
        }
        if (ok) {
            t->deg = ST_LAW_DEG;
            return;
        }
    }
    t->deg = -1; /* no width fits: the formulas */
}

double st_law_table_error(const st_law_table *t, int branch, double *rel) {
    double e = 0;
    branch_error(t, branch, 100000, &e, rel);
    return e;
}

double st_law_exact(const st_law_table *t, double d2) { return (double)g_exact(t, (ld)d2 - 1); }
