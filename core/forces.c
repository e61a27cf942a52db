/* forces.c -- the cell list and every force law of MODEL.md.
 *
 * Pair forces (repulsion, adhesion) are evaluated over a cell list whose bins
 * are at least the cut-off wide, each unordered pair once, in an order fixed
 * by the cells' array order and positions alone (so results are bit-identical
 * for identical states). Membrane adhesion and the rotational force loop only
 * over the cells they concern, and only when the scene names them. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"
#include "simd.h"

#define ALWAYS_INLINE static inline __attribute__((always_inline))
/* The kernel's three hot functions start on a cache line, so that where
 * their loops fall within lines does not move with unrelated code (on Zen 5
 * that moved the fill's time by 2-4 %: docs/performance.md, sixteenth pass). */
#define ST_HOT __attribute__((aligned(64)))

double st_adhesion_f(double b, double gamma) {
    double c = sqrt(1.0 / (2.0 * gamma));
    return (b + c) * exp(-gamma * (b + c) * (b + c)) - c * exp(-gamma * (b * b + c * c));
}

/* f'(b), for the stiffness bound and the Jacobians. */
double st_adhesion_df(double b, double gamma) {
    double c = sqrt(1.0 / (2.0 * gamma));
    double e1 = exp(-gamma * (b + c) * (b + c)), e2 = exp(-gamma * (b * b + c * c));
    return e1 * (1.0 - 2.0 * gamma * (b + c) * (b + c)) + 2.0 * gamma * b * c * e2;
}

/* ----- cell list ------------------------------------------------------------ */

/* Bin the cells at pos. Bins are rc wide (at least), x and y periodic. */
static int bins_build(st_sim *s, const double *pos) {
    const st_params *p = s->P;
    int n = s->n;
    double rc = s->rc;
    double zmin = 0, zmax = 0;
    if (n) zmin = zmax = pos[2];
    for (int i = 1; i < n; i++) {
        double z = pos[3 * i + 2];
        if (z < zmin) zmin = z;
        if (z > zmax) zmax = z;
    }
    double span = zmax - zmin, wz;
    if (!isfinite(span)) span = 0; /* (non-finite positions are the guard's; the bins stay finite) */
    int nbx, nby, nbz;
    st_bin_shape(p->width, p->depth, span, rc, n, &nbx, &nby, &nbz, &wz);
    s->nbx = nbx;
    s->nby = nby;
    s->nbz = nbz;
    s->bwx = p->width / nbx;
    s->bwy = p->depth / nby;
    s->bwz = wz;
    s->zmin = zmin;
    long nb = (long)nbx * nby * nbz;
    if (nb + 1 > s->bins_cap) {
        long cap = s->bins_cap ? s->bins_cap : 64;
        while (cap < nb + 1) cap *= 2;
        int *q = realloc(s->bin_start, sizeof(int) * (size_t)cap);
        if (!q) return -1;
        s->bin_start = q;
        s->bins_cap = (int)cap;
    }
    s->nbins = (int)nb;
    int *start = s->bin_start;
    memset(start, 0, sizeof(int) * (size_t)(nb + 1));
    double ibx = 1.0 / s->bwx, iby = 1.0 / s->bwy, ibz = 1.0 / wz;
    for (int i = 0; i < n; i++) {
        int bx = (int)(pos[3 * i] * ibx), by = (int)(pos[3 * i + 1] * iby), bz = (int)((pos[3 * i + 2] - zmin) * ibz);
        if (bx >= nbx) bx = nbx - 1;
        if (bx < 0) bx = 0;
        if (by >= nby) by = nby - 1;
        if (by < 0) by = 0;
        if (bz >= nbz) bz = nbz - 1;
        if (bz < 0) bz = 0;
        int b = (bz * nby + by) * nbx + bx;
        s->cell_bin[i] = b;
        start[b + 1]++;
    }
    for (long b = 0; b < nb; b++) start[b + 1] += start[b];
    /* Stable fill: cells of a bin in array order. Use bin_start shifted. */
    for (int i = 0; i < n; i++) {
        int b = s->cell_bin[i];
        s->bin_cells[start[b]++] = i;
    }
    for (long b = nb; b > 0; b--) start[b] = start[b - 1];
    start[0] = 0;
    return 0;
}

/* Distinct neighbour bins of b with index > b (periodic x, y; open z). */
static int neighbour_bins(const st_sim *s, int bx, int by, int bz, int *out) {
    int b0 = (bz * s->nby + by) * s->nbx + bx, m = 0;
    for (int dz = -1; dz <= 1; dz++) {
        int z = bz + dz;
        if (z < 0 || z >= s->nbz) continue;
        for (int dy = -1; dy <= 1; dy++) {
            int y = (by + dy + s->nby) % s->nby;
            for (int dx = -1; dx <= 1; dx++) {
                int x = (bx + dx + s->nbx) % s->nbx;
                int b = (z * s->nby + y) * s->nbx + x;
                if (b <= b0) continue;
                int dup = 0;
                for (int k = 0; k < m; k++)
                    if (out[k] == b) dup = 1;
                if (!dup) out[m++] = b;
            }
        }
    }
    return m;
}

/* ----- pair forces ---------------------------------------------------------- */

typedef struct {
    double w, d, iw, id, rc2;
    int rep, adh, paper;
    double k, lfloor, alpha, gamma, c, ec;   /* ec = exp(-gamma c^2) */
    double m, ld;
    const st_law_table *tab;                  /* the pair law as a table, or NULL: the formulas */
    long npairs, clamps, zero;
    double *lam;                              /* per-cell stiffness sums (mode 1) */
    st_pair_fn fn;                            /* visitor (mode 2) */
    void *fn_ctx;
} pctx;

ALWAYS_INLINE void pair(const st_sim *s, const double *pos, double *f, int i, int j, pctx *c, int mode) {
    double dx = pos[3 * j] - pos[3 * i], dy = pos[3 * j + 1] - pos[3 * i + 1], dz = pos[3 * j + 2] - pos[3 * i + 2];
    dx = st_min_image(dx, c->w, c->iw);
    dy = st_min_image(dy, c->d, c->id);
    double d2 = dx * dx + dy * dy + dz * dz;
    if (d2 >= c->rc2) return;
    c->npairs++;
    if (mode == 2) { /* st_pairs_foreach: hand the pair to the visitor */
        double dv[3] = {dx, dy, dz};
        if (c->fn) c->fn(c->fn_ctx, i, j, dv, d2);
        return;
    }
    double l = 1.0;
    if (s->sib[i] == j) l = c->ld + (1.0 - c->ld) * s->age[i] / c->m;
    double d = sqrt(d2), ux, uy, uz;
    if (d > 0) {
        double inv = 1.0 / d;
        ux = dx * inv;
        uy = dy * inv;
        uz = dz * inv;
    } else {
        /* Complete overlap: push j up and i down, deterministically. */
        ux = 0;
        uy = 0;
        uz = (j > i) ? 1.0 : -1.0;
        c->zero++;
    }
    double sep = d - l, g, dg = 0;
    if (sep < 0) {
        if (!c->rep) return;
        double arg = 1.0 + sep; /* l_f = 1 */
        if (arg < c->lfloor) {
            arg = c->lfloor;
            c->clamps++;
        }
        g = c->k * log(arg);
        if (mode) dg = c->k / arg;
    } else if (sep <= 1.0) {
        if (!c->adh) return;
        double b = c->paper ? sep : 2.0 * sep / l, bc = b + c->c;
        /* f(b) = (b + c) e^{-g (b+c)^2} - c e^{-g b^2} e^{-g c^2} */
        double e1 = exp(-c->gamma * bc * bc), e2 = exp(-c->gamma * b * b) * c->ec;
        g = -c->alpha * (bc * e1 - c->c * e2);
        if (mode) {
            double df = e1 * (1.0 - 2.0 * c->gamma * bc * bc) + 2.0 * c->gamma * b * c->c * e2;
            dg = -c->alpha * df * (c->paper ? 1.0 : 2.0 / l);
        }
    } else {
        return;
    }
    if (mode == 0) {
        double fx = g * ux, fy = g * uy, fz = g * uz;
        f[3 * i] += fx;
        f[3 * i + 1] += fy;
        f[3 * i + 2] += fz;
        f[3 * j] -= fx;
        f[3 * j + 1] -= fy;
        f[3 * j + 2] -= fz;
    } else {
        double b = fmax(fabs(dg), d > 0 ? fabs(g) / d : fabs(dg));
        c->lam[i] += b;
        c->lam[j] += b;
    }
}

ALWAYS_INLINE void pairs_loop(st_sim *s, const double *pos, double *f, pctx *c, int mode) {
    int nb[27];
    for (int bz = 0; bz < s->nbz; bz++)
        for (int by = 0; by < s->nby; by++)
            for (int bx = 0; bx < s->nbx; bx++) {
                int b = (bz * s->nby + by) * s->nbx + bx;
                int b0 = s->bin_start[b], b1 = s->bin_start[b + 1];
                if (b0 == b1) continue;
                int m = neighbour_bins(s, bx, by, bz, nb);
                for (int ii = b0; ii < b1; ii++) {
                    int i = s->bin_cells[ii];
                    for (int jj = ii + 1; jj < b1; jj++) pair(s, pos, f, i, s->bin_cells[jj], c, mode);
                    for (int k = 0; k < m; k++) {
                        int e0 = s->bin_start[nb[k]], e1 = s->bin_start[nb[k] + 1];
                        for (int jj = e0; jj < e1; jj++) pair(s, pos, f, i, s->bin_cells[jj], c, mode);
                    }
                }
            }
}

static void ctx_init(const st_sim *s, pctx *c) {
    const st_params *p = s->P;
    memset(c, 0, sizeof *c);
    c->w = p->width;
    c->d = p->depth;
    c->iw = 1.0 / p->width;
    c->id = 1.0 / p->depth;
    c->rc2 = s->rc * s->rc;
    c->rep = p->has_repulsion;
    c->adh = p->has_adhesion;
    c->paper = p->adhesion_form == ST_ADHESION_PAPER;
    c->k = p->k;
    c->lfloor = p->log_floor;
    c->alpha = p->alpha;
    c->gamma = p->gamma;
    c->c = sqrt(1.0 / (2.0 * p->gamma));
    c->ec = exp(-p->gamma * c->c * c->c);
    c->m = p->m;
    c->ld = p->spring_length;
    c->tab = s->law.ready && s->law.deg >= 0 ? &s->law : NULL;
}

/* ----- fast exp and log for the kernel ---------------------------------------
 *
 * Branch-free, table-free and written with plain integer and double
 * arithmetic and fma(), so the compiler vectorises the kernel loops around
 * them (no -ffast-math; fma() is one instruction in the x86-64-v3/v4 clones,
 * a libm call, as exact and slower, in the baseline one). Both are within
 * ~1 ulp of glibc's (tests/unit/test_perf_equiv.c checks 4e-16 relative over
 * their ranges); the results depend only on IEEE double arithmetic with a
 * correctly rounded fma, hence are the same for every build that compiles
 * this file with -ffp-contract=off. */

static inline double bits_to_d(uint64_t u) {
    double x;
    memcpy(&x, &u, sizeof x);
    return x;
}
static inline uint64_t d_to_bits(double x) {
    uint64_t u;
    memcpy(&u, &x, sizeof u);
    return u;
}

#define SHIFTER 0x1.8p52 /* adding it rounds to an integer held in the low bits */
#define LN2_HI 6.93147180369123816490e-01
#define LN2_LO 1.90821492927058770002e-10

/* exp(x); 0 below -708 (glibc gives subnormals down to -745: a difference
 * below 1e-307 absolute); NaN in, NaN out. */
static inline double fast_exp(double x) {
    double xc = x < -708.0 ? -708.0 : (x > 709.0 ? 709.0 : x);
    double t = fma(xc, 1.4426950408889634074, SHIFTER);
    double kf = t - SHIFTER;
    double r = fma(-kf, LN2_LO, fma(-kf, LN2_HI, xc)); /* |r| <= 0.3466 */
    /* 1 + r + r^2 q(r), q of degree 9 the Chebyshev fit of (e^r - 1 - r)/r^2
     * on |r| <= 0.3466 (mpmath chebyfit; relative error of the polynomial
     * 1.6e-17, the rounding of the evaluation dominates, as with the
     * degree-13 Taylor polynomial this replaces), by Estrin's scheme: a
     * short dependency chain, so the vectorised loop is not latency bound. */
    double r2 = r * r, r4 = r2 * r2, r8 = r4 * r4;
    double a0 = 1.0 + r, a1 = fma(r, 0.16666666666666669, 0.5000000000000001),
           a2 = fma(r, 0.008333333333330063, 0.041666666666624136),
           a3 = fma(r, 0.00019841269863050506, 0.001388888891720967),
           a4 = fma(r, 2.7557268464831627e-06, 2.4801521302241082e-05),
           a5 = fma(r, 2.510038319586702e-08, 2.7620085455018414e-07);
    double b0 = fma(r2, a1, a0), b1 = fma(r2, a3, a2), b2 = fma(r2, a5, a4);
    double p = fma(r8, b2, fma(r4, b1, b0));
    /* 2^k from the low bits of t: k = bits(t) - bits(SHIFTER). */
    uint64_t k = d_to_bits(t) - 0x4338000000000000ULL;
    double sc = bits_to_d((k + 1023) << 52);
    double res = p * sc;
    return x < -708.0 ? 0.0 : res;
}

/* log(x) for x > 0 (fdlibm's e_log.c, branch-free); subnormals scaled. */
static inline double fast_log(double x) {
    int sub = x < 0x1p-1022;
    double xs = sub ? x * 0x1p54 : x;
    uint64_t u = d_to_bits(xs);
    uint64_t e = (u >> 52) - 1023 - (sub ? 54 : 0); /* unbiased exponent, two's complement */
    double m = bits_to_d((u & 0x000fffffffffffffULL) | 0x3ff0000000000000ULL); /* [1, 2) */
    int big = m > 1.41421356237309504880;
    m = big ? 0.5 * m : m;
    e += big ? 1 : 0;
    double dk = bits_to_d(0x4338000000000000ULL + e) - SHIFTER; /* (double)e */
    double f = m - 1.0, hfsq = 0.5 * f * f, sd = f / (2.0 + f), z = sd * sd, w = z * z;
    double t1 = w * fma(w, fma(w, 1.531383769920937332e-01, 2.222219843214978396e-01), 3.999999999940941908e-01);
    double t2 = z * fma(w, fma(w, fma(w, 1.479819860511658591e-01, 1.818357216161805012e-01), 2.857142874366239149e-01),
                        6.666666666666735130e-01);
    double R = t2 + t1;
    return dk * LN2_HI - ((hfsq - fma(sd, hfsq + R, dk * LN2_LO)) - f);
}

double st_kernel_exp(double x) { return fast_exp(x); }
double st_kernel_log(double x) { return fast_log(x); }

/* ----- the pair kernel over the Verlet list: its parameters -------------- */

typedef struct {
    double w, d, cut2, k, lfloor, alpha, gamma, c, ec;
    int rep, adh, paper;
    const st_law_table *tab; /* NULL: the formulas */
    double fx0, fx1, fy0, fy1; /* rows whose cell lies in [fx0, fx1) x [fy0, fy1) need no minimum image (far_window) */
} lawp;

typedef struct { long npairs, clamps, zero; } lawc;

#define KERNEL_CLONES ST_CLONES /* simd.h */

/* ----- the kernel: the pairs in range packed, then one law -----------------
 *
 * Per block of ST_SER_BLOCK rows (parallel.threads = 1: all rows in order;
 * > 1: the blocks of each chunk, into the chunk's partials):
 *  A. pack (one pass; AVX2 and a table of permutes where the CPU has it,
 *     AVX-512 CPUs included, else a branch-free scalar loop, both building
 *     the same list): for every candidate j of row i, r_j - r_i
 *     (minimum image) and d^2; the pairs with d^2 < cut2 (rc^2, or 1 without
 *     adhesion) appended, in list order, to one packed list (r_j - r_i, j),
 *     with its length at every row end; candidates beyond the cut-off (and
 *     the masked dividing pair) drop out here;
 *  B. law (AVX2, or C, the same bits): the force (g/d) (r_j - r_i) of every
 *     packed pair, written over r_j - r_i: the table of law_table.c, one
 *     polynomial in d^2 for both branches (no square root, division, log or
 *     exp), the formula (law_slow) for the few closer than the table's
 *     dlo (~0.7 CD); the formulas for every pair where no table fits;
 *  C. scatter (scalar): the block's pairs row by row in list order, summed
 *     per row into a register and added to cell i at the row's end,
 *     subtracted from cell j as they come.
 * The order of every sum is fixed by the positions and the array order
 * alone, never by when the list was built (pairs beyond the cut-off never
 * reach C), so a restored run goes on bit-identically. Lanes are
 * independent IEEE operations (fma() only where written, one rounding on
 * every instruction set; -ffp-contract=off), so every path gives the same
 * bits. */

typedef struct {
    double *x, *y, *z; /* r_j - r_i (kcap each), then the force on i */
    int *j;            /* kcap */
    int *rb;           /* the list's length at each row end (ST_SER_BLOCK + 1) */
} plist;

/* The log spring, l = 1, by the formula: g/d at the distance dd (d = 0:
 * 1/d taken as 1, the force then along e_z); *cl: the log's argument was
 * floored. Branch-free (law_formula's clones vectorise it). */
static inline double rep_g(double dd, int z0, double kk, double lfloor, int *cl) {
    double inv = z0 ? 1.0 : 1.0 / dd;
    double arg = 1.0 + (dd - 1.0); /* 1 + s / l_f, l_f = 1 */
    *cl = arg < lfloor;
    arg = *cl ? lfloor : arg;
    return kk * fast_log(arg) * inv; /* g / d */
}

/* Repulsion, l = 1, by the formula (the pairs closer than the table's dlo):
 * r_j - r_i in, the force on i into *fx..; counts a clamp of the log's
 * argument and d = 0 (direction e_z, from i to j > i). Without repulsion:
 * no force (d = 0 still counted). */
static inline void law_slow(double x, double y, double z, double kk, double lfloor, int rep, double *fx, double *fy,
                            double *fz, lawc *C) {
    double d2 = x * x + y * y + z * z;
    int z0 = d2 == 0, cl;
    C->zero += z0;
    if (!rep) {
        *fx = *fy = *fz = 0.0;
        return;
    }
    double g = rep_g(sqrt(d2), z0, kk, lfloor, &cl);
    C->clamps += cl;
    *fx = z0 ? 0.0 : g * x;
    *fy = z0 ? 0.0 : g * y;
    *fz = z0 ? g : g * z;
}

/* One pair by the table (law_table.c), or the formula below the table's dlo. */
static inline void law_pair(double *X, double *Y, double *Z, const st_law_table *restrict t, lawc *C) {
    double x = *X, y = *Y, z = *Z, d2 = x * x + y * y + z * z;
    if (d2 < t->d2lo) {
        law_slow(x, y, z, t->k, t->lfloor, t->rep, X, Y, Z, C);
        return;
    }
    double g = st_law_eval(t, d2);
    *X = g * x;
    *Y = g * y;
    *Z = g * z;
}

/* B, portable: pair by pair. */
KERNEL_CLONES
static void law_table(long m, double *restrict X, double *restrict Y, double *restrict Z,
                      const st_law_table *restrict t, lawc *C) {
    for (long k = 0; k < m; k++) law_pair(X + k, Y + k, Z + k, t, C);
}

/* B where no table fits (very narrow adhesion): the formulas, branch-free
 * (so the clones vectorise it): a square root, a division, the log and the
 * two exps for every pair, the branch selected (d < 1: repulsion, with the
 * floor and the d = 0 convention of law_slow; else adhesion). */
KERNEL_CLONES
static void law_formula(long m, double *restrict X, double *restrict Y, double *restrict Z, const lawp *restrict P,
                        lawc *C) {
    const double alpha = P->alpha, gamma = P->gamma, cc = P->c, ec = P->ec, kk = P->k, lfloor = P->lfloor;
    const int paper = P->paper, rep = P->rep, adh = P->adh;
    long clamps = 0, zero = 0;
    for (long k = 0; k < m; k++) {
        double x = X[k], y = Y[k], z = Z[k], d2 = x * x + y * y + z * z;
        int z0 = d2 == 0, r = d2 < 1.0, cl;
        zero += z0;
        double dd = sqrt(d2), grep = rep_g(dd, z0, kk, lfloor, &cl);
        clamps += r & rep & cl;
        double sep = dd - 1.0, b = paper ? sep : 2.0 * sep, bc = b + cc;
        /* f(b) = (b + c) e^{-g (b+c)^2} - c e^{-g b^2} e^{-g c^2} */
        double e1 = fast_exp(-gamma * bc * bc), e2 = fast_exp(-gamma * b * b) * ec;
        double gadh = -alpha * (bc * e1 - cc * e2) * (1.0 / dd); /* g / d (used where d >= 1) */
        double g = r ? (rep ? grep : 0.0) : (adh ? gadh : 0.0);
        int zr = z0 & r;
        X[k] = zr ? 0.0 : g * x;
        Y[k] = zr ? 0.0 : g * y;
        Z[k] = zr ? g : g * z;
    }
    C->clamps += clamps;
    C->zero += zero;
}

#if ST_HAVE_AVX2
/* Four coefficients of four lanes' rows, transposed 4 x 4: c[q] holds
 * coefficient q of every lane. */
ST_AVX2 static inline void coef4(const double *r0, const double *r1, const double *r2, const double *r3, __m256d c[4]) {
    __m256d a = _mm256_load_pd(r0), b = _mm256_load_pd(r1), e = _mm256_load_pd(r2), d = _mm256_load_pd(r3);
    __m256d t0 = _mm256_unpacklo_pd(a, b), t1 = _mm256_unpackhi_pd(a, b), t2 = _mm256_unpacklo_pd(e, d),
            t3 = _mm256_unpackhi_pd(e, d);
    c[0] = _mm256_permute2f128_pd(t0, t2, 0x20);
    c[1] = _mm256_permute2f128_pd(t1, t3, 0x20);
    c[2] = _mm256_permute2f128_pd(t0, t2, 0x31);
    c[3] = _mm256_permute2f128_pd(t1, t3, 0x31);
}

/* The second pass's four pairs: h by st_law_eval's Estrin scheme from the
 * four lanes' rows (64 bytes each), g = h times v or v^2, the force over
 * r_j - r_i. */
ST_AVX2 static inline void law_row4(double *restrict X, double *restrict Y, double *restrict Z,
                                    const double *restrict TT, const double *restrict MU, const int *restrict IX,
                                    const double *restrict co) {
    const double *r0 = co + 8 * IX[0], *r1 = co + 8 * IX[1], *r2 = co + 8 * IX[2], *r3 = co + 8 * IX[3];
    __m256d c[8], x = _mm256_loadu_pd(TT);
    coef4(r0, r1, r2, r3, c);
    coef4(r0 + 4, r1 + 4, r2 + 4, r3 + 4, c + 4);
    __m256d x2 = _mm256_mul_pd(x, x), x4 = _mm256_mul_pd(x2, x2);
    __m256d p01 = _mm256_fmadd_pd(c[1], x, c[0]), p23 = _mm256_fmadd_pd(c[3], x, c[2]),
            p45 = _mm256_fmadd_pd(c[5], x, c[4]), p67 = _mm256_fmadd_pd(c[7], x, c[6]);
    __m256d h = _mm256_fmadd_pd(_mm256_fmadd_pd(p67, x2, p45), x4, _mm256_fmadd_pd(p23, x2, p01));
    __m256d g = _mm256_mul_pd(_mm256_loadu_pd(MU), h);
    _mm256_storeu_pd(X, _mm256_mul_pd(g, _mm256_loadu_pd(X)));
    _mm256_storeu_pd(Y, _mm256_mul_pd(g, _mm256_loadu_pd(Y)));
    _mm256_storeu_pd(Z, _mm256_mul_pd(g, _mm256_loadu_pd(Z)));
}

/* B with AVX2, four pairs at a time: st_law_eval lane by lane (the branch
 * by blends; the four lanes' rows, 64 bytes each, read four coefficients at
 * a time and transposed 4 x 4 into registers: AVX2 has no two-table permute,
 * and gathers are slow), so the same bits. In two passes over the block's
 * pairs: the first computes every lane's row, t and v or v^2 into the
 * scratch S (3 columns of K), the second reads the rows and sums the
 * polynomial, two groups at a time. As one pass the row's address waits on
 * the arithmetic before it and the loop is bound by that chain's latency
 * (the two passes: 0.69 of its time on Zen 3, the law alone; Estrin's
 * scheme instead of Horner's: 0.93 of that). The lanes closer than
 * the table's dlo (rare) take law_slow in the first pass, kept in S's last
 * column and written after the second; a block with more of them than fit
 * there (an extremely dense tissue) takes the portable law. The tail:
 * law_pair. */
ST_HOT ST_AVX2 static void law_table_avx2(long m, double *restrict X, double *restrict Y, double *restrict Z,
                                   const st_law_table *restrict t, lawc *C, double *restrict S, long K) {
    const __m256d one = _mm256_set1_pd(1.0), two = _mm256_set1_pd(2.0), zero = _mm256_setzero_pd(),
                  vlo = _mm256_set1_pd(t->vlo), iw = _mm256_set1_pd(t->iw), lim = _mm256_set1_pd(t->nr + t->na - 1),
                  d2lo = _mm256_set1_pd(t->d2lo);
    double *restrict TT = S, *restrict MU = S + K, *restrict SW = S + 2 * K + K / 2; /* SW: the slow lanes */
    int *restrict IX = (int *)(S + 2 * K);
    const long m4 = m & ~3L, sw_cap = (K / 2) / 4;
    long nsw = 0;
    lawc Cs = *C;
    for (long k = 0; k < m4; k += 4) {
        __m256d x = _mm256_loadu_pd(X + k), y = _mm256_loadu_pd(Y + k), z = _mm256_loadu_pd(Z + k);
        __m256d d2 = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(x, x), _mm256_mul_pd(y, y)), _mm256_mul_pd(z, z));
        __m256d v = _mm256_sub_pd(d2, one), sv = _mm256_mul_pd(_mm256_sub_pd(v, vlo), iw);
        __m256d fl = _mm256_min_pd(_mm256_max_pd(_mm256_floor_pd(sv), zero), lim);
        _mm256_storeu_pd(TT + k, _mm256_fmsub_pd(two, _mm256_sub_pd(sv, fl), one));
        _mm256_storeu_pd(MU + k, _mm256_mul_pd(v, _mm256_blendv_pd(v, one, _mm256_cmp_pd(v, zero, _CMP_LT_OQ))));
        _mm_storeu_si128((__m128i *)(IX + k), _mm256_cvttpd_epi32(fl));
        int slow = _mm256_movemask_pd(_mm256_cmp_pd(d2, d2lo, _CMP_LT_OQ));
        if (__builtin_expect(slow, 0))
            for (int l = 0; l < 4; l++)
                if (slow >> l & 1) {
                    if (nsw == sw_cap) { /* no room: the whole block by the portable law */
                        *C = Cs;
                        law_table(m, X, Y, Z, t, C);
                        return;
                    }
                    double *q = SW + 4 * nsw++;
                    q[0] = (double)(k + l);
                    law_slow(X[k + l], Y[k + l], Z[k + l], t->k, t->lfloor, t->rep, q + 1, q + 2, q + 3, C);
                }
    }
    const double *co = &t->co[0][0];
    long k = 0;
    for (; k + 8 <= m4; k += 8) {
        law_row4(X + k, Y + k, Z + k, TT + k, MU + k, IX + k, co);
        law_row4(X + k + 4, Y + k + 4, Z + k + 4, TT + k + 4, MU + k + 4, IX + k + 4, co);
    }
    if (k < m4) law_row4(X + k, Y + k, Z + k, TT + k, MU + k, IX + k, co);
    for (long q = 0; q < nsw; q++) {
        const double *w = SW + 4 * q;
        const long at = (long)w[0];
        X[at] = w[1];
        Y[at] = w[2];
        Z[at] = w[3];
    }
    for (k = m4; k < m; k++) law_pair(X + k, Y + k, Z + k, t, C);
}
#endif

/* The table law's path: 1 AVX2 (also where the CPU has AVX-512), 0 the
 * portable clones; -1 = not yet picked. */
static int law_vec = -1;

int st_kernel_law_path(const st_law_table *t, long m, double *X, double *Y, double *Z, int path) {
    lawc C = {0, 0, 0};
    if (t->deg < 0) return -1;
    if (path == 0) law_table(m, X, Y, Z, t, &C);
#if ST_HAVE_AVX2
    else if (path == 1 && st_avx2_usable()) {
        long K = (m + 7) & ~3L;
        double *S = aligned_alloc(32, sizeof(double) * 3 * (size_t)K);
        if (!S) return -1;
        law_table_avx2(m, X, Y, Z, t, &C, S, K);
        free(S);
    }
#endif
    else
        return -1;
    return 0;
}

/* B: S, 3 x K doubles of scratch (K >= m). */
static void law(long m, double *restrict X, double *restrict Y, double *restrict Z, const lawp *restrict P, lawc *C,
                double *S, long K) {
    if (!P->tab) {
        law_formula(m, X, Y, Z, P, C);
        return;
    }
    if (law_vec < 0) law_vec = st_vec_level() > 0; /* the same value every time: a benign race */
#if ST_HAVE_AVX2
    if (law_vec == 1) {
        law_table_avx2(m, X, Y, Z, P->tab, C, S, K);
        return;
    }
#endif
    law_table(m, X, Y, Z, P->tab, C);
}

/* A, scalar: rows i0 .. i1 - 1. Appends to the list at every candidate and
 * advances it by its flag (branch-free), so the list may be written one
 * lane beyond its end. */
static void pack_scalar(const double *restrict pos, const int *restrict start, const int *restrict stop,
                        const int *restrict nbr, const int *restrict sib, int i0, int i1, const lawp *restrict P,
                        plist *L) {
    const double w = P->w, d = P->d, iw = 1.0 / w, id = 1.0 / d, cut2 = P->cut2;
    long na = 0;
    L->rb[0] = 0;
    for (int i = i0; i < i1; i++) {
        const double xi = pos[3 * i], yi = pos[3 * i + 1], zi = pos[3 * i + 2];
        const int sj = sib[i] > i ? sib[i] : -1;
        for (long k = start[i]; k < stop[i]; k++) {
            const int j = nbr[k];
            const double *pj = pos + 3 * j;
            double dx = pj[0] - xi, dy = pj[1] - yi, dz = pj[2] - zi;
            dx = st_min_image(dx, w, iw);
            dy = st_min_image(dy, d, id);
            double d2 = dx * dx + dy * dy + dz * dz;
            int a = (j != sj) & (d2 < cut2);
            L->x[na] = dx, L->y[na] = dy, L->z[na] = dz, L->j[na] = j;
            na += a;
        }
        L->rb[i - i0 + 1] = (int)na;
    }
}

/* The list's columns, held in registers across the packing's loop (through
 * the plist the compiler reloads them after every store of j: a vector
 * integer store may alias anything; 0.91 of the fill's time on Zen 3). */
typedef struct {
    double *restrict x, *restrict y, *restrict z;
    int *restrict j;
} pcols;

#if ST_HAVE_AVX2
/* AVX2 has no compress: the double lanes of a 4-bit mask moved to the
 * front by one vpermps, as pairs of floats, from this table. */
static const int32_t pack_lut_pd[16][8] __attribute__((aligned(32))) = {
    {0, 1, 0, 1, 0, 1, 0, 1}, {0, 1, 0, 1, 0, 1, 0, 1}, {2, 3, 0, 1, 0, 1, 0, 1}, {0, 1, 2, 3, 0, 1, 0, 1},
    {4, 5, 0, 1, 0, 1, 0, 1}, {0, 1, 4, 5, 0, 1, 0, 1}, {2, 3, 4, 5, 0, 1, 0, 1}, {0, 1, 2, 3, 4, 5, 0, 1},
    {6, 7, 0, 1, 0, 1, 0, 1}, {0, 1, 6, 7, 0, 1, 0, 1}, {2, 3, 6, 7, 0, 1, 0, 1}, {0, 1, 2, 3, 6, 7, 0, 1},
    {4, 5, 6, 7, 0, 1, 0, 1}, {0, 1, 4, 5, 6, 7, 0, 1}, {2, 3, 4, 5, 6, 7, 0, 1}, {0, 1, 2, 3, 4, 5, 6, 7}};

ST_AVX2 static inline void put4(pcols L, long q, int mk, __m256d x, __m256d y, __m256d z, __m128i j) {
    const __m256i p = _mm256_load_si256((const __m256i *)pack_lut_pd[mk]);
    _mm256_storeu_pd(L.x + q, _mm256_castps_pd(_mm256_permutevar8x32_ps(_mm256_castpd_ps(x), p)));
    _mm256_storeu_pd(L.y + q, _mm256_castps_pd(_mm256_permutevar8x32_ps(_mm256_castpd_ps(y), p)));
    _mm256_storeu_pd(L.z + q, _mm256_castps_pd(_mm256_permutevar8x32_ps(_mm256_castpd_ps(z), p)));
    _mm_storeu_si128((__m128i *)(L.j + q), _mm_shuffle_epi8(j, _mm_load_si128((const __m128i *)st_lut_ep4[mk])));
}

/* Four candidates of row i: r_j (rx, ry, rz) and j, the lanes not in
 * `live` ignored; appended to L as pack_scalar does. gen = 0 (a row whose
 * cell far_window clears and that has no dividing partner after it) leaves
 * out the minimum image's four operations per axis (there it takes no
 * period off, and so gives dx - (+-0) = dx + 0) and the partner's test. */
__attribute__((always_inline)) ST_AVX2 static inline void pack4(int gen, int live, __m256d rx, __m256d ry,
                                                                __m256d rz, __m128i j, __m256d xi, __m256d yi,
                                                                __m256d zi, __m128i sj, __m256d w, __m256d iw,
                                                                __m256d d, __m256d id, __m256d cut2, pcols L,
                                                                long *na) {
    __m256d dx = _mm256_sub_pd(rx, xi), dy = _mm256_sub_pd(ry, yi), dz = _mm256_sub_pd(rz, zi);
    if (gen) {
        dx = st_min_image4(dx, w, iw);
        dy = st_min_image4(dy, d, id);
    } else { /* (-0 becomes +0, as in the minimum image) */
        dx = _mm256_add_pd(dx, _mm256_setzero_pd());
        dy = _mm256_add_pd(dy, _mm256_setzero_pd());
    }
    __m256d d2 = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)), _mm256_mul_pd(dz, dz));
    int ok = gen ? live & ~_mm_movemask_ps(_mm_castsi128_ps(_mm_cmpeq_epi32(j, sj))) : live;
    int ma = ok & _mm256_movemask_pd(_mm256_cmp_pd(d2, cut2, _CMP_LT_OQ));
    put4(L, *na, ma, dx, dy, dz, j);
    *na += __builtin_popcount(ma);
}

/* Row i of pack_avx2 (its e entries at row), appended at *pna; gen as in
 * pack4. */
__attribute__((always_inline)) ST_AVX2 static inline void pack_row(int gen, const double *restrict pos,
                                                                   const int *restrict row, long e, int i,
                                                                   const int *restrict sib, __m256d w, __m256d iw,
                                                                   __m256d d, __m256d id, __m256d cut2, pcols C,
                                                                   long *pna) {
    long na = *pna;
    const __m256d xi = _mm256_set1_pd(pos[3 * i]), yi = _mm256_set1_pd(pos[3 * i + 1]),
                  zi = _mm256_set1_pd(pos[3 * i + 2]);
    const __m128i sj = _mm_set1_epi32(sib[i] > i ? sib[i] : -1);
    __m256d x, y, z;
    long k = 0;
    for (; k + 4 <= e; k += 4) {
        __m128i j = _mm_loadu_si128((const __m128i *)(row + k));
        st_load_rj4(pos, row[k], row[k + 1], row[k + 2], row[k + 3], &x, &y, &z);
        pack4(gen, 15, x, y, z, j, xi, yi, zi, sj, w, iw, d, id, cut2, C, &na);
    }
    if (k < e && e >= 4) { /* the row's last four, those already packed masked off */
        const int left = (int)(e - k);
        k = e - 4;
        st_load_rj4(pos, row[k], row[k + 1], row[k + 2], row[k + 3], &x, &y, &z);
        pack4(gen, (0xF << (4 - left)) & 0xF, x, y, z, _mm_loadu_si128((const __m128i *)(row + k)), xi, yi, zi, sj, w,
              iw, d, id, cut2, C, &na);
    } else if (k < e) { /* a row of fewer than four */
        const int left = (int)(e - k);
        int q[4] = {row[k], left > 1 ? row[k + 1] : i, left > 2 ? row[k + 2] : i, i};
        st_load_rj4(pos, q[0], q[1], q[2], q[3], &x, &y, &z);
        pack4(gen, (1 << left) - 1, x, y, z, _mm_loadu_si128((const __m128i *)q), xi, yi, zi, sj, w, iw, d, id, cut2,
              C, &na);
    }
    *pna = na;
}

/* A with AVX2: 4 candidates of a row at a time, r_j loaded straight from
 * pos (st_load_rj4); the tail as the row's last four with the lanes already
 * packed masked off (a row of fewer than four: the dead lanes read cell i;
 * 0.98-0.99 of the kernel's time on the fill, against a tail of its own
 * everywhere); the same operations as pack_scalar lane by lane, so the same
 * list. Writes up to 4 lanes beyond the list's end. Also the packing on
 * AVX-512 CPUs (compresses made it slower on Zen 5: docs/performance.md,
 * fifteenth pass). The rows of cells at least the cut-off from the x and y
 * faces (far_window: most rows of a large tissue) and without a dividing
 * partner go without the minimum image and the partner's test (sixteenth
 * pass). */
ST_HOT ST_AVX2 static void pack_avx2(const double *restrict pos, const int *restrict start, const int *restrict stop,
                              const int *restrict nbr, const int *restrict sib, int i0, int i1, const lawp *restrict P,
                              plist *L) {
    const __m256d w = _mm256_set1_pd(P->w), d = _mm256_set1_pd(P->d), iw = _mm256_set1_pd(1.0 / P->w),
                  id = _mm256_set1_pd(1.0 / P->d), cut2 = _mm256_set1_pd(P->cut2);
    const pcols C = {L->x, L->y, L->z, L->j};
    int *restrict rb = L->rb;
    long na = 0;
    rb[0] = 0;
    for (int i = i0; i < i1; i++) {
        const double xs = pos[3 * i], ys = pos[3 * i + 1];
        if ((xs >= P->fx0) & (xs < P->fx1) & (ys >= P->fy0) & (ys < P->fy1) & (sib[i] <= i)) /* see pack4 */
            pack_row(0, pos, nbr + start[i], stop[i] - start[i], i, sib, w, iw, d, id, cut2, C, &na);
        else
            pack_row(1, pos, nbr + start[i], stop[i] - start[i], i, sib, w, iw, d, id, cut2, C, &na);
        rb[i - i0 + 1] = (int)na;
    }
}
#endif

typedef void (*pack_fn)(const double *, const int *, const int *, const int *, const int *, int, int, const lawp *,
                        plist *);

static pack_fn pack_pick(void) {
#if ST_HAVE_AVX2
    if (st_avx2_usable()) return pack_avx2;
#endif
    return pack_scalar;
}

static pack_fn pack;

void st_kernel_use_scalar(int on) {
    pack = on ? pack_scalar : pack_pick();
    law_vec = on ? 0 : st_vec_level() > 0;
    st_nlist_use_scalar(on);
}

/* C: the packed list of a block, into f (cell c at f + 3 (c - off): the
 * threaded kernel's partials start at their chunk's first row). */
static void scatter_packed(const plist *L, int i0, int rows, double *restrict f, int off) {
    const double *restrict X = L->x, *restrict Y = L->y, *restrict Z = L->z;
    const int *restrict J = L->j, *restrict rb = L->rb;
    for (int r = 0; r < rows; r++) {
        double ax = 0, ay = 0, az = 0;
        for (long q = rb[r]; q < rb[r + 1]; q++) {
            double fx = X[q], fy = Y[q], fz = Z[q];
            double *fj = f + 3 * (J[q] - off);
            ax += fx;
            ay += fy;
            az += fz;
            fj[0] -= fx;
            fj[1] -= fy;
            fj[2] -= fz;
        }
        double *fi = f + 3 * (i0 + r - off);
        fi[0] += ax;
        fi[1] += ay;
        fi[2] += az;
    }
}

static plist plist_at(double *buf, long K, int *rb) {
    plist L = {buf, buf + K, buf + 2 * K, (int *)(buf + 3 * K), rb};
    return L;
}

/* The kernel's blocks over rows r0 .. r1 - 1, into f (cell c at f + 3 (c -
 * off)), with the scratch W (ST_NL_KCOLS x K doubles); adds to the counts.
 * The serial kernel and every chunk of the threaded one. */
ST_HOT static void rows_blocks(const st_sim *s, const double *restrict pos, double *restrict f, int off, const lawp *P,
                        int r0, int r1, double *W, long K, lawc *C) {
    if (!pack) pack = pack_pick(); /* the same function every time: a benign race */
    const st_nlist *nl = &s->nl;
    int rb[ST_SER_BLOCK + 1];
    plist L = plist_at(W, K, rb);
    for (int i0 = r0; i0 < r1; i0 += ST_SER_BLOCK) {
        int i1 = i0 + ST_SER_BLOCK < r1 ? i0 + ST_SER_BLOCK : r1;
        pack(pos, nl->start, nl->stop, nl->nbr, s->sib, i0, i1, P, &L);
        long m = rb[i1 - i0];
        C->npairs += m;
        law(m, L.x, L.y, L.z, P, C, W + 4 * K, K);
        scatter_packed(&L, i0, i1 - i0, f, off);
    }
}

/* Any cell i0 + k of the m whose sibling comes after it (a dividing pair
 * starts there)? Vectorised: the dividing pairs are few. */
ST_CLONES static int any_pair_from(const int *restrict sib, int i0, int m) {
    int any = 0;
    for (int k = 0; k < m; k++) any |= sib[k] > i0 + k;
    return any;
}

static lawp lawp_of(const pctx *c, double cut2) {
    lawp P = {c->w, c->d, cut2, c->k, c->lfloor, c->alpha, c->gamma, c->c, c->ec, c->rep, c->adh, c->paper, c->tab,
              INFINITY, -INFINITY, INFINITY, -INFINITY};
    return P;
}

/* The window of the rows that need no minimum image, set when inside
 * (every position is inside the box: !st_any_outside). Then a cell at least
 * the cut-off (and a margin) from both x and both y faces has every cell
 * within the cut-off on its own side, so r_j - r_i takes no period off for
 * it, and for a pair beyond the cut-off neither form is within it. */
static void far_window(lawp *P, int inside) {
    const double c = sqrt(P->cut2) + 1e-9 * (1 + P->w + P->d);
    if (!inside || !(P->w > 2 * c && P->d > 2 * c)) return;
    P->fx0 = c, P->fx1 = P->w - c, P->fy0 = c, P->fy1 = P->d - c;
}

/* The cells i of the m from i0 whose sibling j comes after them (a dividing
 * pair starts at i), ascending, into idx; branch-free (see st_list_set). */
ST_CLONES static int list_pair_from(const int *restrict sib, int i0, int m, int *restrict idx) {
    int k = 0;
    for (int q = 0; q < m; q++) {
        idx[k] = q;
        k += sib[q] > i0 + q;
    }
    return k;
}

/* The dividing pairs, with their rest length, after the list's pairs, in
 * ascending i; pair() counts them. A daughter sits far from its parent in
 * memory (appended at the end until the next locality sort): the partners'
 * positions and forces are fetched for the whole chunk before its pairs. */
static void dividing_pairs(st_sim *s, const double *restrict pos, double *restrict f, pctx *c) {
    const int n = s->n, ch = st_scan_chunk(s);
    int idx[ST_SCAN_CHUNK];
    for (int c0 = 0; c0 < n; c0 += ch) {
        const int c1 = n - c0 < ch ? n : c0 + ch;
        if (!any_pair_from(s->sib + c0, c0, c1 - c0)) continue; /* the common case: no pair starts in this chunk */
        for (int b0 = c0; b0 < c1; b0 += ST_SCAN_CHUNK) { /* (a test's chunk may be larger) */
            const int k = list_pair_from(s->sib + b0, b0, c1 - b0 < ST_SCAN_CHUNK ? c1 - b0 : ST_SCAN_CHUNK, idx);
            for (int q = 0; q < k; q++) {
                const int j = s->sib[b0 + idx[q]];
                __builtin_prefetch(pos + 3 * j);
                __builtin_prefetch(f + 3 * j, 1);
            }
            for (int q = 0; q < k; q++) {
                const int i = b0 + idx[q];
                pair(s, pos, f, i, s->sib[i], c, 0);
            }
        }
    }
}

static void pairs_verlet(st_sim *s, const double *restrict pos, double *restrict f, pctx *c) {
    const int n = s->n;
    lawp P = lawp_of(c, c->adh ? c->rc2 : 1.0);
    far_window(&P, st_pos_inside(s, pos, c->w, c->d));
    lawc C = {0, 0, 0};
    rows_blocks(s, pos, f, 0, &P, 0, n, s->nl.kbuf, s->nl.kcap, &C);
    /* Dividing pairs, with their rest length, after everything else; pair()
     * counts them. */
    c->npairs = C.npairs;
    c->clamps = C.clamps;
    c->zero = C.zero;
    dividing_pairs(s, pos, f, c);
}

/* For bench/cache_probe.c: the serial kernel over rows r0 .. r1 - 1 alone,
 * added into f (dividing pairs left out); the Verlet list must be valid at
 * pos (st_rhs has just run there). Returns the pairs in range. */
long st_pairs_rows(st_sim *s, const double *pos, double *f, int r0, int r1, int inside) {
    pctx c;
    ctx_init(s, &c);
    lawp P = lawp_of(&c, c.adh ? c.rc2 : 1.0);
    far_window(&P, inside);
    lawc C = {0, 0, 0};
    rows_blocks(s, pos, f, 0, &P, r0, r1, s->nl.kbuf, s->nl.kcap, &C);
    return C.npairs;
}

/* The pairs closer than 1 CD, for the implicit integrators' Jacobians
 * (integrator_ros2.c): through the serial kernel's packing, block by block,
 * i ascending and j in list order, the dividing pair of a row (if closer
 * than 1 CD) after the row's others; dx = r_j - r_i (minimum image) and d2
 * exactly as st_rhs computes them. Needs the Verlet list valid at pos
 * (st_rhs has just run there): returns -1 if it is not, else the count. */
long st_close_pairs(st_sim *s, const double *pos, st_pair_fn fn, void *ctx) {
    if (!st_nlist_valid(s, pos)) return -1;
    if (!pack) pack = pack_pick();
    st_nlist *nl = &s->nl;
    const long K = nl->kcap;
    int rb[ST_SER_BLOCK + 1];
    plist R = plist_at(nl->kbuf, K, rb);
    pctx c;
    ctx_init(s, &c);
    lawp P = lawp_of(&c, 1.0);
    long count = 0;
    for (int i0 = 0; i0 < s->n; i0 += ST_SER_BLOCK) {
        int i1 = i0 + ST_SER_BLOCK < s->n ? i0 + ST_SER_BLOCK : s->n;
        pack(pos, nl->start, nl->stop, nl->nbr, s->sib, i0, i1, &P, &R); /* cut2 = 1 */
        for (int i = i0; i < i1; i++) {
            for (long q = R.rb[i - i0]; q < R.rb[i - i0 + 1]; q++) {
                double dx[3] = {R.x[q], R.y[q], R.z[q]};
                fn(ctx, i, R.j[q], dx, dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]);
                count++;
            }
            int j = s->sib[i];
            if (j > i) {
                double dx[3] = {pos[3 * j] - pos[3 * i], pos[3 * j + 1] - pos[3 * i + 1], pos[3 * j + 2] - pos[3 * i + 2]};
                dx[0] = st_min_image(dx[0], c.w, c.iw);
                dx[1] = st_min_image(dx[1], c.d, c.id);
                double d2 = dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2];
                if (d2 < 1.0) {
                    fn(ctx, i, j, dx, d2);
                    count++;
                }
            }
        }
    }
    return count;
}

/* ----- parallel: the threaded kernel (parallel.threads > 1) -------------------
 *
 * The rows are cut into ST_PAR_CHUNKS chunks of equal size (a multiple of
 * ST_NL_BLOCK; a function of n only, never of the thread count). Chunk c's
 * rows r0_c .. r1_c reach cells r0_c .. pjmax[c] (j > i), and the chunk runs
 * exactly the blocks of pairs_verlet, but into its own partial force array
 * over that span (zeroed first). Then every cell's force is the sum of the
 * partials of the chunks that reach it, in ascending chunk order, from +0.
 * Both jobs run on the pool (threads.c); a chunk writes only its own partials
 * and its own cells, and its counters are summed in chunk order, so the
 * forces are the same bits for any thread count and any schedule. They are
 * not the bits of pairs_verlet (another summation order: threads = 1 keeps
 * the serial kernel). Memory: the partials, 24 B per cell of span (about 4 to
 * 7 times n; docs/performance.md), allocated once, grown by 1.5x. */

typedef struct {
    st_sim *s;
    const double *pos;
    double *f;
    lawp P;
    int n, rows, nch;        /* cells, rows per chunk, chunks */
    lawc C[ST_PAR_CHUNKS];
    int nsib[ST_PAR_CHUNKS];
} parjob;

static void par_pass1(void *ctx, int ch, int self) {
    parjob *J = ctx;
    const st_sim *s = J->s;
    const st_nlist *nl = &s->nl;
    const long K = nl->kcap;
    double *restrict W = nl->wbuf + (size_t)self * ST_NL_KCOLS * K; /* this thread's kernel scratch */
    const int *restrict sib = s->sib;
    const double *restrict pos = J->pos;
    const int r0 = ch * J->rows, r1 = r0 + J->rows < J->n ? r0 + J->rows : J->n;
    double *restrict P = nl->fe + 3 * nl->poff[ch]; /* P[3 (j - r0) ..]: cell j */
    memset(P, 0, sizeof(double) * 3 * (size_t)(nl->poff[ch + 1] - nl->poff[ch]));
    int nsib = 0;
    lawc C = {0, 0, 0};
    for (int i = r0; i < r1; i++) nsib += sib[i] > i; /* added by pair() afterwards */
    rows_blocks(s, pos, P, r0, &J->P, r0, r1, W, K, &C); /* the serial kernel's blocks, into the partials */
    J->C[ch] = C;
    J->nsib[ch] = nsib;
}

static void par_pass2(void *ctx, int ch, int self) {
    parjob *J = ctx;
    const st_nlist *nl = &J->s->nl;
    double *restrict f = J->f;
    const int r0 = ch * J->rows, r1 = r0 + J->rows < J->n ? r0 + J->rows : J->n;
    for (int j = r0; j < r1; j++) {
        double ax = 0, ay = 0, az = 0;
        for (int b = 0; b <= ch; b++) {
            if (j > nl->pjmax[b]) continue;
            const double *q = nl->fe + 3 * (nl->poff[b] + (j - b * J->rows));
            ax += q[0];
            ay += q[1];
            az += q[2];
        }
        f[3 * j] = ax;
        f[3 * j + 1] = ay;
        f[3 * j + 2] = az;
    }
}

/* The chunks' spans and the buffers; -1 when out of memory. */
static int par_prepare(st_nlist *nl, int n, int rows, int nch, int threads) {
    if (nl->pversion != nl->version || nl->pversion == 0 || nl->pn != n) {
        long off = 0;
        for (int c = 0; c < nch; c++) {
            int r0 = c * rows, r1 = r0 + rows < n ? r0 + rows : n, jm = r1 - 1;
            for (int r = r0; r < r1; r++) /* rows ascending: the last entry is the largest */
                if (nl->stop[r] > nl->start[r] && nl->nbr[nl->stop[r] - 1] > jm) jm = nl->nbr[nl->stop[r] - 1];
            nl->pjmax[c] = jm;
            nl->poff[c] = off;
            off += jm - r0 + 1;
        }
        nl->poff[nch] = off;
        nl->pversion = nl->version;
        nl->pn = n;
    }
    long need = 3 * nl->poff[nch];
    if (need > nl->fecap) {
        long cap = nl->fecap ? nl->fecap : 3072;
        while (cap < need) cap += cap / 2;
        double *q = realloc(nl->fe, sizeof(double) * (size_t)cap);
        if (!q) return -1;
        nl->fe = q;
        nl->fecap = cap;
    }
    need = (long)threads * ST_NL_KCOLS * nl->kcap;
    if (need > nl->wcap) {
        double *q = realloc(nl->wbuf, sizeof(double) * (size_t)need);
        if (!q) return -1;
        nl->wbuf = q;
        nl->wcap = need;
    }
    return 0;
}

/* The pair forces on the pool; -1 (f untouched) when out of memory. */
static int pairs_threaded(st_sim *s, const double *pos, double *f, pctx *c, int threads) {
    st_nlist *nl = &s->nl;
    const int n = s->n;
    parjob job; /* on the caller's stack: the pool's jobs end before this returns */
    int rows = (n + ST_PAR_CHUNKS - 1) / ST_PAR_CHUNKS;
    job.rows = (rows + ST_NL_BLOCK - 1) / ST_NL_BLOCK * ST_NL_BLOCK;
    job.nch = (n + job.rows - 1) / job.rows;
    if (par_prepare(nl, n, job.rows, job.nch, threads)) return -1;
    job.s = s;
    job.pos = pos;
    job.f = f;
    job.P = lawp_of(c, c->adh ? c->rc2 : 1.0);
    far_window(&job.P, st_pos_inside(s, pos, c->w, c->d));
    job.n = n;
    st_pool_run(s, threads, job.nch, par_pass1, &job);
    st_pool_run(s, threads, job.nch, par_pass2, &job);
    long npairs = 0, clamps = 0, zero = 0;
    int nsib = 0;
    for (int ch = 0; ch < job.nch; ch++) {
        npairs += job.C[ch].npairs;
        clamps += job.C[ch].clamps;
        zero += job.C[ch].zero;
        nsib += job.nsib[ch];
    }
    c->npairs = npairs;
    c->clamps = clamps;
    c->zero = zero;
    if (nsib) dividing_pairs(s, pos, f, c);
    return 0;
}

/* ----- membrane adhesion and rotation ------------------------------------- */

static void membrane_forces(const st_sim *s, const double *pos, double *f) {
    const st_params *p = s->P;
    const int n = s->n, ch = st_scan_chunk(s);
    for (int c0 = 0; c0 < n; c0 += ch) {
        int c1 = n - c0 < ch ? n : c0 + ch;
        if (!st_any_set(s->attached + c0, c1 - c0)) continue; /* no attached cell in this chunk */
        for (int b0 = c0; b0 < c1; b0 += ST_SCAN_CHUNK) { /* (a test's chunk may be larger) */
            int idx[ST_SCAN_CHUNK], m = st_list_set(s->attached + b0, s->type + b0, p->alpha_prolif != 0, p->alpha_diff != 0,
                                                    c1 - b0 < ST_SCAN_CHUNK ? c1 - b0 : ST_SCAN_CHUNK, idx);
            for (int q = 0; q < m; q++) { /* the attached cells with an adhesion */
                const int i = b0 + idx[q];
                double a = s->type[i] ? p->alpha_diff : p->alpha_prolif;
                const double *r = pos + 3 * i;
                if (p->membrane_mode == ST_MEMBRANE_ANCHOR) {
                    double v[3], da = st_anchor_vector(s, r, i, v);
                    if (da <= 0 || da >= p->detach) continue;
                    double g = -a * st_adhesion_f(2.0 * da, p->gamma) / da;
                    f[3 * i] += g * v[0];
                    f[3 * i + 1] += g * v[1];
                    f[3 * i + 2] += g * v[2];
                } else {
                    double z = r[2];
                    if (z <= 0 || z >= p->detach) continue;
                    f[3 * i + 2] += a * st_adhesion_f(2.0 * z, p->gamma);
                }
            }
        }
    }
}

static void rotational_forces(const st_sim *s, const double *pos, double *f) {
    const st_params *p = s->P;
    double w = p->width, dp = p->depth;
    for (int i = st_next_daughter(s, 0); i < s->n; i = st_next_daughter(s, i + 1)) {
        int j = s->sib[i]; /* i is the daughter D, j the parent P */
        double vx = pos[3 * i] - pos[3 * j], vy = pos[3 * i + 1] - pos[3 * j + 1], vz = pos[3 * i + 2] - pos[3 * j + 2];
        vx = st_min_image(vx, w, 1.0 / w);
        vy = st_min_image(vy, dp, 1.0 / dp);
        double v2 = vx * vx + vy * vy + vz * vz;
        if (!(v2 > 0)) continue;
        double cz = vz / sqrt(v2);
        if (cz > 1) cz = 1;
        if (cz < -1) cz = -1;
        double phi = acos(cz);
        double nx = -vx * vz, ny = -vy * vz, nz = v2 - vz * vz;
        double nn = sqrt(nx * nx + ny * ny + nz * nz);
        if (!(nn > 0)) continue;
        double g = p->k_phi * phi / nn;
        f[3 * i] += g * nx;
        f[3 * i + 1] += g * ny;
        f[3 * i + 2] += g * nz;
    }
}

/* ----- the right-hand side -------------------------------------------------- */

void st_rhs(st_sim *s, const double *pos, double *vel) {
    const st_params *p = s->P;
    const size_t bytes = sizeof(double) * 3 * (size_t)s->n;
    s->nevals++;
    if (p->has_repulsion || p->has_adhesion) {
        pctx c;
        ctx_init(s, &c);
        double skin = s->nl.skin_set == 0 ? ST_NL_SKIN : s->nl.skin_set;
        if (skin > 0 && (st_nlist_update(s, pos) || st_nlist_build(s, pos, skin) == 0)) {
            /* parallel: the threaded kernel, the same bits for any thread count (see pairs_threaded); it
             * writes every cell's force (from +0), so vel needs no zeroing first */
            if (!((p->threads > 1 || s->nl.par_force) && s->n >= ST_PAR_MIN &&
                  pairs_threaded(s, pos, vel, &c, p->threads) == 0)) {
                memset(vel, 0, bytes);
                pairs_verlet(s, pos, vel, &c);
            }
        } else {
            memset(vel, 0, bytes);
            if (bins_build(s, pos) == 0) pairs_loop(s, pos, vel, &c, 0); /* the plain cell list (no list, or out of memory) */
        }
        s->npairs = c.npairs;
        s->clamps += c.clamps;
        s->zero_dist += c.zero;
    } else
        memset(vel, 0, bytes);
    if (p->has_membrane_adhesion) membrane_forces(s, pos, vel);
    if (p->has_rotational) rotational_forces(s, pos, vel);
    /* eta = 1: velocities equal forces. */
}

double st_lambda_max(st_sim *s, const double *pos) {
    const st_params *p = s->P;
    if (!s->n) return 0;
    double *lam = s->work; /* scratch: first n doubles */
    memset(lam, 0, sizeof(double) * (size_t)s->n);
    if (p->has_repulsion || p->has_adhesion) {
        pctx c;
        ctx_init(s, &c);
        c.lam = lam;
        long clamps = s->clamps;
        if (bins_build(s, pos) == 0) pairs_loop(s, pos, NULL, &c, 1);
        s->clamps = clamps;
    }
    if (p->has_membrane_adhesion) {
        for (int i = 0; i < s->n; i++) {
            if (!s->attached[i]) continue;
            double a = s->type[i] ? p->alpha_diff : p->alpha_prolif;
            const double *r = pos + 3 * i;
            double da = p->membrane_mode == ST_MEMBRANE_ANCHOR ? fabs(r[2]) : r[2];
            if (p->membrane_mode == ST_MEMBRANE_ANCHOR) {
                double v[3];
                da = st_anchor_vector(s, r, i, v);
            }
            if (da < 0 || da >= p->detach) continue;
            double dg = fabs(2.0 * a * st_adhesion_df(2.0 * da, p->gamma));
            double gd = da > 0 ? fabs(a * st_adhesion_f(2.0 * da, p->gamma) / da) : dg;
            lam[i] += 0.5 * fmax(dg, gd); /* doubled below like a pair's */
        }
    }
    double mx = 0;
    for (int i = 0; i < s->n; i++)
        if (2.0 * lam[i] > mx) mx = 2.0 * lam[i];
    return mx;
}

/* ----- pair access for Jacobians and tests ---------------------------------- */

void st_pair_law(const st_params *p, double d, double l, double *g, double *dg) {
    double sep = d - l;
    *g = 0;
    *dg = 0;
    if (sep < 0) {
        if (!p->has_repulsion) return;
        double arg = 1.0 + sep;
        if (arg < p->log_floor) {
            *g = p->k * log(p->log_floor);
            return; /* clamped: flat */
        }
        *g = p->k * log(arg);
        *dg = p->k / arg;
    } else if (sep <= 1.0 && d * d < 4.0) {
        if (!p->has_adhesion) return;
        int paper = p->adhesion_form == ST_ADHESION_PAPER;
        double b = paper ? sep : 2.0 * sep / l;
        *g = -p->alpha * st_adhesion_f(b, p->gamma);
        *dg = -p->alpha * st_adhesion_df(b, p->gamma) * (paper ? 1.0 : 2.0 / l);
    }
}

double st_pair_rest_length(const st_sim *s, int i, int j) {
    if (s->sib[i] != j) return 1.0;
    const st_params *p = s->P;
    return p->spring_length + (1.0 - p->spring_length) * s->age[i] / p->m;
}

long st_pairs_foreach(st_sim *s, const double *pos, st_pair_fn fn, void *ctx) {
    if (bins_build(s, pos)) return -1;
    pctx c;
    ctx_init(s, &c);
    c.fn = fn;
    c.fn_ctx = ctx;
    pairs_loop(s, pos, NULL, &c, 2);
    return c.npairs;
}
