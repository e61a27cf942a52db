/* integrator_ros2.c -- linearly implicit Rosenbrock-W method ROS2 of order 2
 * with a W-matrix of the stiff contacts only, for the mechanics between events.
 *
 * Method. ROS2 (Verwer, Spee, Blom & Hundsdorfer 1999, SIAM J. Sci. Comput.
 * 20; Hundsdorfer & Verwer 2003, IV.5):
 *     W k1 = F(y)
 *     W k2 = F(y + h k1) - 2 k1,        W = I - gamma h J
 *     y_new = y + (3/2) h k1 + (1/2) h k2.
 * It is of order 2 for ANY matrix J (a W-method), and L-stable with the exact
 * Jacobian for both roots gamma = 1 +- 1/sqrt 2 of its order condition. We
 * take gamma = 1 - 1/sqrt 2 (the paper's choice is the other root, for which
 * the stability function is non-negative): on the events-off benchmark it has
 * 5-7x less error at the same steps (docs/numerics.md), and the pole of
 * (1 - gamma z)^-1 moves from z = 0.59 to 3.4, away from the mildly unstable
 * (positive) eigenvalues of compressed contacts. No Newton iteration: two
 * force evaluations and two linear solves per sub-step.
 *
 * J. Only the stiff part of the force Jacobian: for every repulsive pair
 * (d < l at the start of the sub-step, rest length l of st_pair_rest_length;
 * the clamped log floor is flat and left out) the exact pair block
 * dF_i/dr_j = g'(d) u u^T + (g/d)(I - u u^T) from st_pair_law, stored as
 * w = sqrt(g') u and g/d; the diagonal blocks are minus the row sums. Added
 * to the diagonal: the positive semi-definite part of each attached cell's
 * membrane-adhesion block (-dF_i/dr_i of the anchor or vertical law with its
 * negative eigen-directions dropped). Adhesion pairs (f'(0) = 0 at d = l, not
 * stiff) and the rotational force are left out: a W-method keeps its order
 * with any J. (The true J of a scene with the rotational force is not
 * symmetric; the torsion is simply not in J, so W stays symmetric.) The
 * stiff pairs are read off the Verlet list s->nl, which st_rhs has just made
 * valid at y (rows i, neighbours j > i, ascending), or, without a valid list,
 * collected with st_pairs_foreach and sorted by (i, j): either way the list,
 * its order and its bits depend only on the positions and the array order.
 * J is assembled at the start of every sub-step (~4,500 of the ~29,000 pairs
 * of the packed tissue). Pairs that cross the kink d = l inside a sub-step
 * are the method's main error source (they are stiff for part of the step
 * only); J cannot be right for them.
 *
 * Linear solver. W x = b by conjugate gradients with the 3x3 block-Jacobi
 * preconditioner, matrix-free over the compact stiff-pair list, from x = 0.
 * W is symmetric and, in practice, positive definite (I + gamma h times a
 * sum of PSD radial terms and small tangential ones). CG stops when h times
 * the largest per-cell norm of the preconditioned residual is below
 * max(integrator.newton_tol, 1e-2 integrator.tol) CD (the displacement the
 * inexact solve leaves), after at most 10 integrator.max_iter iterations. On
 * breakdown (p^T W p <= 0, or not finite) or non-convergence the sub-step is
 * rejected and halved.
 *
 * Error control. e = y_new - (y + h k1) = (h/2)(k1 + k2), the difference to
 * the embedded first-order solution; its largest per-cell norm (CD) must be
 * <= integrator.tol, as for the other adaptive methods. The next sub-step is
 * h * clamp(0.9 (tol/err)^0.35 (err_old/tol)^0.2, 0.2, 4) (a PI controller,
 * Gustafsson; err_old of the previous accepted sub-step of the same event
 * step; 0.9 (tol/err)^(1/2) on the first; it halves the rejections of the
 * plain rule). A remainder of the event step below 1.1 h is taken in one
 * sub-step, one below 2 h in two equal ones (no slivers). A stage point or
 * result that is not finite or moves a cell more than
 * limits.movement_threshold rejects the sub-step (before any force is
 * evaluated there); a sub-step below integrator.dt_min stops the job with
 * ST_ERR_UNSTABLE (time, step, cell).
 *
 * Events. Like bs23, sdirk2 and rkc: ros2 only advances the mechanics inside
 * one event step dt; it sub-steps in [t, t + dt] and never crosses its end
 * (a long event step may be one sub-step). Slough, division, release of
 * dividing pairs, detachment, the membrane projection and pinning happen in
 * sim.c at the event boundaries. Ages, rest lengths and attachments are
 * frozen within the event step. The only state carried between event steps
 * is the proposed sub-step s->integ_h (snapshotted); J and the controller's
 * memory are rebuilt, so a restored job continues bit-identically.
 *
 * Work space: a private block (stiff pairs, preconditioner, stage and CG
 * vectors) owned by the sim through s->integ_ws, grown only when the cell or
 * pair count outgrows it. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"
#include "rosw.h"

#define NV 10          /* vectors of 3 cap doubles */

typedef struct {
    int cap;           /* cells */
    long pcap, np;     /* stiff pairs */
    int *pi, *pj;
    double *pb;        /* 5 per pair: u (unit, i to j), a = g' - g/d, t = g/d; the pair's block of -J is a u u^T + t I */
    double *db;        /* 6 per cell: diagonal block of L (xx xy xz yy yz zz) */
    double *pinv;      /* 6 per cell: inverse of I + gh D_i (symmetric) */
    double *mb;        /* 6 per cell: membrane-adhesion block of L (PSD part) */
    int nm;            /* cells with a membrane block */
    double gh;         /* gamma h of pinv; < 0 = stale */
    double *v;         /* NV vectors */
    long solves, iters, assemblies; /* diagnostics (st_ros2_counters) */
} ws_t;

static void ws_free(void *p) {
    ws_t *w = p;
    if (!w) return;
    free(w->pi);
    free(w->pj);
    free(w->pb);
    free(w->db);
    free(w->pinv);
    free(w->mb);
    free(w->v);
    free(w);
}

static ws_t *ws_get(st_sim *s) {
    ws_t *w = st_integ_ws(s, sizeof *w, ws_free);
    if (!w) return NULL;
    if (w->cap < s->n || !w->v) {
        int cap = s->cap > s->n ? s->cap : s->n;
        if (cap < 64) cap = 64;
        double *a = realloc(w->db, sizeof(double) * 6 * (size_t)cap);
        if (!a) return NULL;
        w->db = a;
        a = realloc(w->pinv, sizeof(double) * 6 * (size_t)cap);
        if (!a) return NULL;
        w->pinv = a;
        a = realloc(w->mb, sizeof(double) * 6 * (size_t)cap);
        if (!a) return NULL;
        w->mb = a;
        a = realloc(w->v, sizeof(double) * 3 * (size_t)cap * NV);
        if (!a) return NULL;
        w->v = a;
        w->cap = cap;
        w->gh = -1;
    }
    return w;
}

/* ----- the stiff part of the Jacobian ------------------------------------- */

static int pairs_reserve(ws_t *w, long need) {
    if (need <= w->pcap) return 0;
    long cap = w->pcap ? w->pcap : 4096;
    while (cap < need) cap *= 2;
    int *a = realloc(w->pi, sizeof(int) * (size_t)cap);
    if (!a) return -1;
    w->pi = a;
    a = realloc(w->pj, sizeof(int) * (size_t)cap);
    if (!a) return -1;
    w->pj = a;
    double *q = realloc(w->pb, sizeof(double) * 5 * (size_t)cap);
    if (!q) return -1;
    w->pb = q;
    w->pcap = cap;
    return 0;
}

/* Add pair (i, j), i < j, at separation dx = r_j - r_i (minimum image),
 * d2 = |dx|^2 < 1, if it is repulsive and not clamped. */
static int add_pair(st_sim *s, ws_t *w, int i, int j, const double dx[3], double d2) {
    double l = s->sib[i] == j ? st_pair_rest_length(s, i, j) : 1.0;
    if (!(d2 < l * l)) return 0;
    double d = sqrt(d2), g, dg;
    if (!(d > 0)) return 0; /* direction by convention only: nothing stiff to linearise */
    st_pair_law(s->P, d, l, &g, &dg);
    if (!(dg > 0)) return 0; /* the clamped floor is flat */
    if (w->np == w->pcap && pairs_reserve(w, w->np + 1)) return -1;
    double id = 1.0 / d, *B = w->pb + 5 * w->np;
    B[0] = dx[0] * id;
    B[1] = dx[1] * id;
    B[2] = dx[2] * id;
    B[4] = g * id;
    B[3] = dg - B[4];
    w->pi[w->np] = i;
    w->pj[w->np] = j;
    w->np++;
    return 0;
}

/* st_close_pairs' visitor: the stiff pairs from the kernel's packing. */
typedef struct {
    st_sim *s;
    ws_t *w;
    int fail;
} close_t;

static void close_pair(void *ctx, int i, int j, const double dx[3], double d2) {
    close_t *c = ctx;
    if (!c->fail && add_pair(c->s, c->w, i, j, dx, d2)) c->fail = 1;
}

static inline double sep(const double *pos, int i, int j, double W, double D, double dx[3]) {
    const double *ri = pos + 3 * i, *rj = pos + 3 * j;
    dx[0] = rj[0] - ri[0];
    dx[1] = rj[1] - ri[1];
    dx[2] = rj[2] - ri[2];
    if (dx[0] > 0.5 * W) dx[0] -= W;
    else if (dx[0] < -0.5 * W) dx[0] += W;
    if (dx[1] > 0.5 * D) dx[1] -= D;
    else if (dx[1] < -0.5 * D) dx[1] += D;
    return dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2];
}

typedef struct {
    ws_t *w;
    long n, cap;
    long long *key; /* i * 2^31 + j, i < j */
    int fail;
} collect_t;

static void collect(void *ctx, int i, int j, const double dx[3], double d2) {
    collect_t *c = ctx;
    if (c->fail || !(d2 < 1.0)) return;
    if (c->n == c->cap) {
        long cap = c->cap ? 2 * c->cap : 4096;
        long long *k = realloc(c->key, sizeof(long long) * (size_t)cap);
        if (!k) {
            c->fail = 1;
            return;
        }
        c->key = k;
        c->cap = cap;
    }
    int a = i < j ? i : j, b = i < j ? j : i;
    c->key[c->n++] = ((long long)a << 31) | b;
}

static int cmp_ll(const void *a, const void *b) {
    long long x = *(const long long *)a, y = *(const long long *)b;
    return (x > y) - (x < y);
}

/* Assemble the stiff pairs and the diagonal blocks of L = -J at pos (wrapped,
 * the position of the last st_rhs). 0, or -1 without memory. */
static int assemble(st_sim *s, ws_t *w, const double *pos) {
    const st_params *p = s->P;
    int n = s->n;
    w->np = 0;
    w->gh = -1;
    w->assemblies++;
    memset(w->db, 0, sizeof(double) * 6 * (size_t)n);
    w->nm = 0;
    if (p->has_membrane_adhesion) {
        memset(w->mb, 0, sizeof(double) * 6 * (size_t)n);
        for (int i = 0; i < n; i++) {
            if (!s->attached[i]) continue;
            double a = s->type[i] ? p->alpha_diff : p->alpha_prolif;
            if (a == 0) continue;
            const double *r = pos + 3 * i;
            double *M = w->mb + 6 * i;
            if (p->membrane_mode == ST_MEMBRANE_ANCHOR) {
                double v[3], da = st_anchor_vector(s, r, i, v);
                if (da <= 0 || da >= p->detach) continue;
                double hh = -a * st_adhesion_f(2.0 * da, p->gamma), hd = -2.0 * a * st_adhesion_df(2.0 * da, p->gamma);
                double u[3] = {v[0] / da, v[1] / da, v[2] / da}, rad = fmax(hd, 0), tan = fmax(hh / da, 0);
                double c = rad - tan;
                M[0] = tan + c * u[0] * u[0];
                M[1] = c * u[0] * u[1];
                M[2] = c * u[0] * u[2];
                M[3] = tan + c * u[1] * u[1];
                M[4] = c * u[1] * u[2];
                M[5] = tan + c * u[2] * u[2];
            } else {
                double z = r[2];
                if (z <= 0 || z >= p->detach) continue;
                M[5] = fmax(-2.0 * a * st_adhesion_df(2.0 * z, p->gamma), 0);
            }
            w->nm++;
        }
        for (int k = 0; k < 6 * n; k++) w->db[k] = w->mb[k];
    }
    if (!p->has_repulsion) return 0;
    close_t cl = {s, w, 0};
    long nc = st_close_pairs(s, pos, close_pair, &cl);
    if (cl.fail) return -1;
    if (nc < 0) { /* no valid list: the cell list, sorted by (i, j) */
        collect_t c = {w, 0, 0, NULL, 0};
        if (st_pairs_foreach(s, pos, collect, &c) < 0 || c.fail) {
            free(c.key);
            return -1;
        }
        qsort(c.key, (size_t)c.n, sizeof(long long), cmp_ll);
        double W = p->width, D = p->depth, dx[3];
        for (long q = 0; q < c.n; q++) {
            int i = (int)(c.key[q] >> 31), j = (int)(c.key[q] & 0x7fffffff);
            double d2 = sep(pos, i, j, W, D, dx);
            if (d2 < 1.0 && add_pair(s, w, i, j, dx, d2)) {
                free(c.key);
                return -1;
            }
        }
        free(c.key);
    }
    for (long q = 0; q < w->np; q++) { /* block a u u^T + t I on both diagonals */
        const double *B = w->pb + 5 * q;
        double a = B[3], t = B[4];
        double b[6] = {t + a * B[0] * B[0], a * B[0] * B[1], a * B[0] * B[2], t + a * B[1] * B[1], a * B[1] * B[2],
                       t + a * B[2] * B[2]};
        double *Di = w->db + 6 * w->pi[q], *Dj = w->db + 6 * w->pj[q];
        for (int k = 0; k < 6; k++) {
            Di[k] += b[k];
            Dj[k] += b[k];
        }
    }
    return 0;
}

/* pinv_i = (I + gh D_i)^-1 (symmetric positive definite). */
static void precond_build(const st_sim *s, ws_t *w, double gh) {
    for (int i = 0; i < s->n; i++) {
        const double *D = w->db + 6 * i;
        double a = 1 + gh * D[0], b = gh * D[1], c = gh * D[2], d = 1 + gh * D[3], e = gh * D[4], f = 1 + gh * D[5];
        double c00 = d * f - e * e, c01 = c * e - b * f, c02 = b * e - c * d;
        double det = a * c00 + b * c01 + c * c02;
        double *P = w->pinv + 6 * i;
        if (!(det > 1e-300) || !isfinite(det)) {
            P[0] = P[3] = P[5] = 1;
            P[1] = P[2] = P[4] = 0;
            continue;
        }
        double id = 1.0 / det;
        P[0] = c00 * id;
        P[1] = c01 * id;
        P[2] = c02 * id;
        P[3] = (a * f - c * c) * id;
        P[4] = (b * c - a * e) * id;
        P[5] = (a * d - b * b) * id;
    }
    w->gh = gh;
}

/* out = (I + gh L) x; returns x^T out. The pairs come in runs of one i (the
 * list is by rows): row i's terms are summed in registers and added to
 * out_i once, so consecutive pairs do not wait on each other's stores. */
static double wmul(const st_sim *s, const ws_t *w, double gh, const double *x, double *out) {
    int n = s->n;
    memset(out, 0, sizeof(double) * 3 * (size_t)n);
    const int *pi = w->pi, *pj = w->pj;
    const double *pb = w->pb;
    for (long q = 0, np = w->np; q < np;) { /* block of L: a u u^T + t I, a = g' - g/d, t = g/d */
        int i = pi[q];
        double x0 = x[3 * i], x1 = x[3 * i + 1], x2 = x[3 * i + 2], s0 = 0, s1 = 0, s2 = 0;
        for (; q < np && pi[q] == i; q++) {
            const double *B = pb + 5 * q, *xj = x + 3 * pj[q];
            double e0 = x0 - xj[0], e1 = x1 - xj[1], e2 = x2 - xj[2];
            double ue = B[3] * (B[0] * e0 + B[1] * e1 + B[2] * e2), t = B[4];
            double c0 = ue * B[0] + t * e0, c1 = ue * B[1] + t * e1, c2 = ue * B[2] + t * e2;
            double *oj = out + 3 * pj[q];
            s0 += c0;
            s1 += c1;
            s2 += c2;
            oj[0] -= c0;
            oj[1] -= c1;
            oj[2] -= c2;
        }
        out[3 * i] += s0;
        out[3 * i + 1] += s1;
        out[3 * i + 2] += s2;
    }
    double xo = 0;
    for (int i = 0; i < n; i++) {
        const double *xi = x + 3 * i;
        double *o = out + 3 * i, o0 = o[0], o1 = o[1], o2 = o[2];
        if (w->nm) {
            const double *M = w->mb + 6 * i;
            o0 += M[0] * xi[0] + M[1] * xi[1] + M[2] * xi[2];
            o1 += M[1] * xi[0] + M[3] * xi[1] + M[4] * xi[2];
            o2 += M[2] * xi[0] + M[4] * xi[1] + M[5] * xi[2];
        }
        o[0] = xi[0] + gh * o0;
        o[1] = xi[1] + gh * o1;
        o[2] = xi[2] + gh * o2;
        xo += xi[0] * o[0] + xi[1] * o[1] + xi[2] * o[2];
    }
    return xo;
}

/* z = P r for the block-Jacobi preconditioner; *rz = r^T z; returns the
 * largest per-cell |z_i| (INFINITY if not finite). */
static double pmul(int n, const ws_t *w, const double *r, double *z, double *rz) {
    double m = 0, d = 0;
    for (int i = 0; i < n; i++) {
        const double *P = w->pinv + 6 * i, *ri = r + 3 * i;
        double *o = z + 3 * i;
        o[0] = P[0] * ri[0] + P[1] * ri[1] + P[2] * ri[2];
        o[1] = P[1] * ri[0] + P[3] * ri[1] + P[4] * ri[2];
        o[2] = P[2] * ri[0] + P[4] * ri[1] + P[5] * ri[2];
        d += ri[0] * o[0] + ri[1] * o[1] + ri[2] * o[2];
        double c = o[0] * o[0] + o[1] * o[1] + o[2] * o[2];
        if (!(c <= m)) m = isfinite(c) ? c : INFINITY; /* a NaN too; nothing is above INFINITY */
    }
    *rz = d;
    return isfinite(m) ? sqrt(m) : INFINITY;
}

/* Solve (I + gh L) x = b by block-Jacobi preconditioned CG from x = P b
 * (the preconditioner's own solution) until scale * max_cell |P r| <= atol.
 * Not from x = 0: where every cell is slow, scale * |P b| is already below
 * atol and x = 0 would pass the test, so the stages would be zero and the
 * cells would never move (an error that grows with the number of
 * sub-steps). Returns the iterations, or -1 (breakdown, not finite, or not
 * converged within maxit). */
static int pcg(const st_sim *s, ws_t *w, double gh, const double *b, double *x, double scale, double atol, int maxit) {
    int n = s->n;
    size_t n3 = 3 * (size_t)n, cap3 = 3 * (size_t)w->cap;
    double *r = w->v + 6 * cap3, *z = w->v + 7 * cap3, *pv = w->v + 8 * cap3, *q = w->v + 9 * cap3;
    w->solves++;
    memset(x, 0, sizeof(double) * n3);
    memcpy(r, b, sizeof(double) * n3);
    if (w->np == 0 && w->nm == 0) { /* W = I */
        memcpy(x, b, sizeof(double) * n3);
        return 0;
    }
    double rz;
    if (!isfinite(pmul(n, w, r, z, &rz))) return -1;
    memcpy(x, z, sizeof(double) * n3); /* x = P b */
    wmul(s, w, gh, x, q);
    for (size_t k = 0; k < n3; k++) r[k] = b[k] - q[k];
    const double zm0 = scale * pmul(n, w, r, z, &rz);
    if (!isfinite(zm0)) return -1;
    if (zm0 <= atol) return 0;
    memcpy(pv, z, sizeof(double) * n3);
    for (int it = 1; it <= maxit; it++) {
        double pq = wmul(s, w, gh, pv, q);
        if (!(pq > 0) || !isfinite(pq)) return -1;
        double al = rz / pq;
        for (size_t k = 0; k < n3; k++) {
            x[k] += al * pv[k];
            r[k] -= al * q[k];
        }
        double rz2, zm = scale * pmul(n, w, r, z, &rz2);
        w->iters++;
        if (!isfinite(zm)) return -1;
        if (zm <= atol) return it;
        double be = rz2 / rz;
        rz = rz2;
        for (size_t k = 0; k < n3; k++) pv[k] = z[k] + be * pv[k];
    }
    return -1;
}

/* ----- the step ------------------------------------------------------------ */

static st_status ros2_step(st_sim *s, double dt, st_error *err) {
    const st_params *p = s->P;
    int n = s->n;
    size_t n3 = 3 * (size_t)n;
    const double gm = 1.0 - sqrt(0.5);
    double *y = s->pnew;
    double tol = p->tol, thr = p->movement_threshold;

    if (!st_adaptive_begin(s)) return ST_OK;
    ws_t *w = ws_get(s);
    if (!w) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory in ros2 at t = %g h", s->t);
    size_t cap3 = 3 * (size_t)w->cap;
    double *f0 = w->v + 0 * cap3, *k1 = w->v + 1 * cap3, *k2 = w->v + 2 * cap3, *y1 = w->v + 3 * cap3,
           *ev = w->v + 4 * cap3, *b = w->v + 5 * cap3;
    memcpy(f0, s->vel, sizeof(double) * n3);
    /* J at y = s->pos: the list of st_rhs is valid there (pos is wrapped). */
    if (assemble(s, w, s->pos)) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory in ros2 at t = %g h", s->t);
    double atol = fmax(p->newton_tol, 1e-2 * tol);
    int maxit = 10 * p->max_iter;

    double h = s->integ_h;
    if (!(h > 0)) { /* first step: a displacement of a tenth of the threshold */
        double vmax = 0;
        for (size_t q = 0; q < n3; q++) vmax = fmax(vmax, fabs(f0[q]));
        h = vmax > 0 ? fmin(dt, 0.1 * thr / vmax) : dt;
    }
    if (h > dt) h = dt;
    double t = 0, eold = 0;
    int who = 0;
    while (t < dt) {
        double rem = dt - t, hs = h;
        int last = 0;
        if (hs >= rem * (1 - 1e-12) || hs >= rem / 1.1) {
            hs = rem;
            last = 1;
        } else if (2 * hs > rem) {
            hs = 0.5 * rem; /* two equal sub-steps rather than one and a sliver */
        }
        double gh = gm * hs;
        if (w->gh != gh) precond_build(s, w, gh);
        double est = INFINITY, disp = 0;
        int fail = 0; /* 1: linear solve failed, 2: guard */
        if (pcg(s, w, gh, f0, k1, hs, atol, maxit) < 0) fail = 1;
        if (!fail) {
            for (size_t q = 0; q < n3; q++) y1[q] = y[q] + hs * k1[q];
            disp = st_cell_max(n, k1, &who) * hs;
            if (!(disp <= thr)) fail = 2;
        }
        if (!fail) {
            st_eval_at(s, y1, ev, b);
            for (size_t q = 0; q < n3; q++) b[q] -= 2.0 * k1[q];
            if (pcg(s, w, gh, b, k2, hs, atol, maxit) < 0) fail = 1;
        }
        if (!fail) {
            for (size_t q = 0; q < n3; q++) {
                y1[q] = y[q] + hs * (1.5 * k1[q] + 0.5 * k2[q]);
                b[q] = 0.5 * hs * (k1[q] + k2[q]);
            }
            est = st_cell_max(n, b, &who);
            for (size_t q = 0; q < n3; q++) b[q] = y1[q] - y[q];
            disp = st_cell_max(n, b, &who);
            if (!(disp <= thr)) {
                est = INFINITY;
                fail = 2;
            }
        }
        if (est <= tol) {
            memcpy(y, y1, sizeof(double) * n3);
            t = last ? dt : t + hs;
            s->accepted++;
            double fac = est > 0 ? 0.9 * sqrt(tol / est) : 4.0;
            if (est > 0 && eold > 0) fac = 0.9 * pow(tol / est, 0.35) * pow(eold / tol, 0.2);
            eold = est > 1e-10 * tol ? est : 1e-10 * tol;
            fac = fmin(4.0, fmax(0.2, fac));
            double hn = hs * fac;
            h = last ? fmax(h, hn) : hn;
            if (h > dt) h = dt;
            if (t < dt) { /* F and J at the new y for the next sub-step */
                st_eval_at(s, y, ev, f0);
                if (assemble(s, w, ev)) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory in ros2 at t = %g h", s->t);
            }
        } else {
            s->rejected++;
            double fac = isfinite(est) ? fmax(0.2, 0.9 * sqrt(tol / est)) : fail == 2 && disp > 0 && isfinite(disp)
                                                                             ? fmin(0.5, fmax(0.05, 0.5 * thr / disp))
                                                                             : 0.5;
            h = fmin(h, hs) * fac;
            if (h < p->dt_min) {
                s->integ_h = 0;
                return st_error_set(err, ST_ERR_UNSTABLE, "integrator.dt_min",
                                    "unstable at t = %.6g h (step %ld): ros2 needs a sub-step below integrator.dt_min = %g h "
                                    "(%s at cell %lld); loosen integrator.tol (now %g CD), raise integrator.max_iter "
                                    "or lower integrator.dt_min",
                                    s->t + t, s->steps, p->dt_min,
                                    fail == 1 ? "the linear solve did not converge"
                                    : fail == 2 ? "a non-finite or runaway stage" : "error above tol",
                                    s->id[who], tol);
            }
        }
    }
    s->integ_h = h;
    return ST_OK;
}

const st_integrator st_integrator_ros2 = {
    .name = "ros2",
    .doc = "Rosenbrock-W ROS2 (order 2, linearly implicit): W = I - gamma h J over the stiff (repulsive) contacts, "
           "block-Jacobi CG; 2 evaluations per sub-step, error per cell <= integrator.tol (CD).",
    .step = ros2_step,
    .substeps = 1,
};

void st_ros2_counters(const st_sim *s, long *solves, long *iters, long *assemblies, long *pairs) {
    const ws_t *w = s->integ_ws_free == ws_free ? s->integ_ws : NULL;
    *solves = w ? w->solves : 0;
    *iters = w ? w->iters : 0;
    *assemblies = w ? w->assemblies : 0;
    *pairs = w ? w->np : 0;
}
