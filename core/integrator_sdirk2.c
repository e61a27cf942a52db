/* integrator_sdirk2.c -- implicit, L-stable, 2-stage SDIRK of order 2 with an
 * embedded first-order error estimate, for stiff scenes.
 *
 * Method. Alexander's SDIRK2 (gamma = 1 - 1/sqrt 2, stiffly accurate):
 *     Z1 = y + h g f(Z1)
 *     Z2 = y + h (1 - g) k1 + h g f(Z2),   k1 = (Z1 - y) / (h g)
 *     y_new = Z2.
 * Each stage is solved by a (simplified) Newton iteration with the analytic,
 * sparse force Jacobian J assembled once per sub-step at its start:
 *     (I - h g J) delta = y_base + h g f(Z) - Z.
 * J holds one symmetric 3x3 block per interacting pair, exactly
 *     dF_i/dr_j = g'(d) u u^T + (g(d)/d) (I - u u^T)
 * from st_pair_law (the clamped log floor is flat: block g/d (I - uu^T)),
 * the diagonal blocks -sum_j dF_i/dr_j, the analytic membrane-adhesion block
 * of each attached cell (anchor or vertical mode), and, for the rotational
 * force, a per-pair block dF_D/dr_D obtained by central finite differences of
 * the torsion formula (dF_D/dr_P = -dF_D/dr_D since it depends on r_D - r_P
 * only); that block makes J non-symmetric, so the linear systems are solved by
 * restarted GMRES(30) with a 3x3 block-Jacobi right preconditioner, written
 * here on flat arrays (deterministic, no allocation after the first use).
 * Newton stops when the update is below integrator.newton_tol (CD), or when
 * its estimated remaining error theta/(1-theta) |delta| is below 3% of
 * integrator.tol; at most integrator.max_iter iterations, else the sub-step is
 * rejected and halved.
 *
 * Error control. e = h g (k2 - k1) (the difference to the embedded first-order
 * solution y + h k1), filtered by one more solve with (I - h g J) so stiff
 * components do not inflate it (Hairer & Wanner, IV.8); the error is the
 * largest per-cell norm (CD), accepted when <= integrator.tol; the next h is
 * h * clamp(0.9 (tol/err)^(1/2), 0.2, 4). Non-finite iterates or a cell
 * moving more than limits.movement_threshold in a sub-step reject it too.
 * Below integrator.dt_min the job stops with ST_ERR_UNSTABLE.
 *
 * Events. Like bs23: only the mechanics inside one event step dt; sub-steps
 * never cross its end, and may be the whole event step when the error allows
 * (for a stiff scene the event step is then one implicit step). Slough,
 * division, release, detachment, membrane projection and pinning stay at the
 * event boundaries in sim.c. The sub-step is carried in s->integ_h.
 *
 * Work space: a private block (Jacobian, GMRES basis) owned by the sim
 * through s->integ_ws, grown only when the cell or pair count outgrows it. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

#define GM_M 30        /* GMRES restart length */
#define GM_MAXIT 300   /* total GMRES iterations per solve */
#define NVEC 10        /* Newton vectors */

typedef struct {
    int cap;           /* cells */
    long pcap, np;     /* pairs */
    int *pi, *pj;
    double *pb;        /* 6 per pair: symmetric block xx xy xz yy yz zz */
    double *db;        /* 9 per cell: diagonal blocks (full) */
    double *pinv;      /* 9 per cell: inverse of I - hg D_i */
    int nr, rcap;      /* rotational pairs */
    int *rd, *rp;
    double *rb;        /* 9 per rotational pair: dF_D/dr_D */
    double *v;         /* NVEC + GM_M + 3 vectors of 3 cap */
    double hg;         /* hg of pinv */
} ws_t;

static void ws_free(void *p) {
    ws_t *w = p;
    if (!w) return;
    free(w->pi);
    free(w->pj);
    free(w->pb);
    free(w->db);
    free(w->pinv);
    free(w->rd);
    free(w->rp);
    free(w->rb);
    free(w->v);
    free(w);
}

static ws_t *ws_get(st_sim *s) {
    ws_t *w = st_integ_ws(s, sizeof *w, ws_free);
    if (!w) return NULL;
    if (w->cap < s->n || !w->v) {
        int cap = s->cap > s->n ? s->cap : s->n;
        if (cap < 64) cap = 64;
        double *a = realloc(w->db, sizeof(double) * 9 * (size_t)cap), *b = a ? realloc(w->pinv, sizeof(double) * 9 * (size_t)cap) : NULL;
        if (a) w->db = a;
        if (!b) return NULL;
        w->pinv = b;
        double *v = realloc(w->v, sizeof(double) * 3 * (size_t)cap * (NVEC + GM_M + 3));
        if (!v) return NULL;
        w->v = v;
        w->cap = cap;
        w->hg = -1;
    }
    return w;
}

/* ----- Jacobian ------------------------------------------------------------ */

typedef struct {
    st_sim *s;
    ws_t *w;
    int fail;
} jctx;

static void add_pair(void *ctx, int i, int j, const double dx[3], double d2) {
    jctx *c = ctx;
    ws_t *w = c->w;
    if (c->fail) return;
    double d = sqrt(d2), g, dg;
    st_pair_law(c->s->P, d, st_pair_rest_length(c->s, i, j), &g, &dg);
    if (g == 0 && dg == 0) return;
    if (w->np == w->pcap) {
        long cap = w->pcap ? 2 * w->pcap : 4096;
        int *a = realloc(w->pi, sizeof(int) * (size_t)cap), *b = a ? realloc(w->pj, sizeof(int) * (size_t)cap) : NULL;
        if (a) w->pi = a;
        if (b) w->pj = b;
        double *q = b ? realloc(w->pb, sizeof(double) * 6 * (size_t)cap) : NULL;
        if (!q) {
            c->fail = 1;
            return;
        }
        w->pb = q;
        w->pcap = cap;
    }
    double u[3], a, b;
    if (d > 0) {
        u[0] = dx[0] / d;
        u[1] = dx[1] / d;
        u[2] = dx[2] / d;
        a = dg;
        b = g / d;
    } else {
        u[0] = u[1] = 0;
        u[2] = j > i ? 1 : -1;
        a = dg;
        b = 0; /* direction fixed by convention: no rotation term */
    }
    double *B = w->pb + 6 * w->np;
    /* B = b I + (a - b) u u^T */
    double c2 = a - b;
    B[0] = b + c2 * u[0] * u[0];
    B[1] = c2 * u[0] * u[1];
    B[2] = c2 * u[0] * u[2];
    B[3] = b + c2 * u[1] * u[1];
    B[4] = c2 * u[1] * u[2];
    B[5] = b + c2 * u[2] * u[2];
    const int sym[9] = {0, 1, 2, 1, 3, 4, 2, 4, 5};
    for (int k = 0; k < 9; k++) {
        w->db[9 * i + k] -= B[sym[k]];
        w->db[9 * j + k] -= B[sym[k]];
    }
    w->pi[w->np] = i;
    w->pj[w->np] = j;
    w->np++;
}

/* The torsion force on the daughter for v = r_D - r_P (MODEL.md). */
static void torsion(double kphi, const double v[3], double f[3]) {
    f[0] = f[1] = f[2] = 0;
    double v2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    if (!(v2 > 0)) return;
    double cz = v[2] / sqrt(v2);
    if (cz > 1) cz = 1;
    if (cz < -1) cz = -1;
    double phi = acos(cz);
    double nx = -v[0] * v[2], ny = -v[1] * v[2], nz = v2 - v[2] * v[2];
    double nn = sqrt(nx * nx + ny * ny + nz * nz);
    if (!(nn > 0)) return;
    double g = kphi * phi / nn;
    f[0] = g * nx;
    f[1] = g * ny;
    f[2] = g * nz;
}

static st_status jacobian(st_sim *s, ws_t *w, const double *pos) {
    const st_params *p = s->P;
    int n = s->n;
    memset(w->db, 0, sizeof(double) * 9 * (size_t)n);
    w->np = 0;
    w->nr = 0;
    if (p->has_repulsion || p->has_adhesion) {
        jctx c = {s, w, 0};
        if (st_pairs_foreach(s, pos, add_pair, &c) < 0 || c.fail) return ST_ERR_NOMEM;
    }
    if (p->has_membrane_adhesion) {
        for (int i = 0; i < n; i++) {
            if (!s->attached[i]) continue;
            double a = s->type[i] ? p->alpha_diff : p->alpha_prolif;
            if (a == 0) continue;
            const double *r = pos + 3 * i;
            double *D = w->db + 9 * i;
            if (p->membrane_mode == ST_MEMBRANE_ANCHOR) {
                double wv[3], da = st_anchor_vector(s, r, i, wv);
                if (da <= 0 || da >= p->detach) continue;
                /* F = hh(da) w/da, hh = -a f(2 da); dF/dr = -(hh' ww^T + hh/da (I - ww^T)) */
                double hh = -a * st_adhesion_f(2.0 * da, p->gamma), hd = -2.0 * a * st_adhesion_df(2.0 * da, p->gamma);
                double u[3] = {wv[0] / da, wv[1] / da, wv[2] / da}, b = hh / da;
                for (int x = 0; x < 3; x++)
                    for (int y = 0; y < 3; y++) D[3 * x + y] -= (x == y ? b : 0) + (hd - b) * u[x] * u[y];
            } else {
                double z = r[2];
                if (z <= 0 || z >= p->detach) continue;
                D[8] += 2.0 * a * st_adhesion_df(2.0 * z, p->gamma);
            }
        }
    }
    if (p->has_rotational) {
        for (int i = 0; i < n; i++) {
            int j = s->sib[i];
            if (j < 0 || s->type[i] != 1) continue;
            if (w->nr == w->rcap) {
                int cap = w->rcap ? 2 * w->rcap : 64;
                int *a = realloc(w->rd, sizeof(int) * (size_t)cap), *b = a ? realloc(w->rp, sizeof(int) * (size_t)cap) : NULL;
                if (a) w->rd = a;
                if (b) w->rp = b;
                double *q = b ? realloc(w->rb, sizeof(double) * 9 * (size_t)cap) : NULL;
                if (!q) return ST_ERR_NOMEM;
                w->rb = q;
                w->rcap = cap;
            }
            double v[3] = {pos[3 * i] - pos[3 * j], pos[3 * i + 1] - pos[3 * j + 1], pos[3 * i + 2] - pos[3 * j + 2]};
            if (v[0] > 0.5 * p->width) v[0] -= p->width;
            else if (v[0] < -0.5 * p->width) v[0] += p->width;
            if (v[1] > 0.5 * p->depth) v[1] -= p->depth;
            else if (v[1] < -0.5 * p->depth) v[1] += p->depth;
            double vn = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
            double eps = 1e-6 * (vn > 0 ? vn : 1e-6);
            double *R = w->rb + 9 * w->nr;
            for (int c = 0; c < 3; c++) {
                double vp[3] = {v[0], v[1], v[2]}, vm[3] = {v[0], v[1], v[2]}, fp[3], fm[3];
                vp[c] += eps;
                vm[c] -= eps;
                torsion(p->k_phi, vp, fp);
                torsion(p->k_phi, vm, fm);
                for (int x = 0; x < 3; x++) R[3 * x + c] = (fp[x] - fm[x]) / (2 * eps);
            }
            for (int k = 0; k < 9; k++) w->db[9 * i + k] += R[k];
            w->rd[w->nr] = i;
            w->rp[w->nr] = j;
            w->nr++;
        }
    }
    return ST_OK;
}

/* out = (I - hg J) x */
static void amul(const st_sim *s, const ws_t *w, double hg, const double *x, double *out) {
    int n = s->n;
    for (int i = 0; i < n; i++) {
        const double *D = w->db + 9 * i, *xi = x + 3 * i;
        for (int a = 0; a < 3; a++) out[3 * i + a] = D[3 * a] * xi[0] + D[3 * a + 1] * xi[1] + D[3 * a + 2] * xi[2];
    }
    for (long k = 0; k < w->np; k++) {
        int i = w->pi[k], j = w->pj[k];
        const double *B = w->pb + 6 * k, *xi = x + 3 * i, *xj = x + 3 * j;
        double *oi = out + 3 * i, *oj = out + 3 * j;
        oi[0] += B[0] * xj[0] + B[1] * xj[1] + B[2] * xj[2];
        oi[1] += B[1] * xj[0] + B[3] * xj[1] + B[4] * xj[2];
        oi[2] += B[2] * xj[0] + B[4] * xj[1] + B[5] * xj[2];
        oj[0] += B[0] * xi[0] + B[1] * xi[1] + B[2] * xi[2];
        oj[1] += B[1] * xi[0] + B[3] * xi[1] + B[4] * xi[2];
        oj[2] += B[2] * xi[0] + B[4] * xi[1] + B[5] * xi[2];
    }
    for (int k = 0; k < w->nr; k++) {
        const double *R = w->rb + 9 * k, *xp = x + 3 * w->rp[k];
        double *od = out + 3 * w->rd[k];
        for (int a = 0; a < 3; a++) od[a] -= R[3 * a] * xp[0] + R[3 * a + 1] * xp[1] + R[3 * a + 2] * xp[2];
    }
    size_t n3 = 3 * (size_t)n;
    for (size_t q = 0; q < n3; q++) out[q] = x[q] - hg * out[q];
}

static void precond_build(const st_sim *s, ws_t *w, double hg) {
    for (int i = 0; i < s->n; i++) {
        const double *D = w->db + 9 * i;
        double m[9];
        for (int k = 0; k < 9; k++) m[k] = (k % 4 == 0 ? 1.0 : 0.0) - hg * D[k];
        double c0 = m[4] * m[8] - m[5] * m[7], c1 = m[5] * m[6] - m[3] * m[8], c2 = m[3] * m[7] - m[4] * m[6];
        double det = m[0] * c0 + m[1] * c1 + m[2] * c2;
        double *P = w->pinv + 9 * i;
        if (!(fabs(det) > 1e-12) || !isfinite(det)) {
            for (int k = 0; k < 9; k++) P[k] = k % 4 == 0 ? 1.0 : 0.0;
            continue;
        }
        double id = 1.0 / det;
        P[0] = c0 * id;
        P[3] = c1 * id;
        P[6] = c2 * id;
        P[1] = (m[2] * m[7] - m[1] * m[8]) * id;
        P[4] = (m[0] * m[8] - m[2] * m[6]) * id;
        P[7] = (m[1] * m[6] - m[0] * m[7]) * id;
        P[2] = (m[1] * m[5] - m[2] * m[4]) * id;
        P[5] = (m[2] * m[3] - m[0] * m[5]) * id;
        P[8] = (m[0] * m[4] - m[1] * m[3]) * id;
    }
    w->hg = hg;
}

static void pmul(const st_sim *s, const ws_t *w, const double *x, double *out) {
    for (int i = 0; i < s->n; i++) {
        const double *P = w->pinv + 9 * i, *xi = x + 3 * i;
        for (int a = 0; a < 3; a++) out[3 * i + a] = P[3 * a] * xi[0] + P[3 * a + 1] * xi[1] + P[3 * a + 2] * xi[2];
    }
}

static double dot(size_t n, const double *a, const double *b) {
    double r = 0;
    for (size_t q = 0; q < n; q++) r += a[q] * b[q];
    return r;
}

/* Solve (I - hg J) x = b by right-preconditioned GMRES(GM_M), x0 = 0, until
 * |r|_2 <= rtol |b|_2. Returns the number of iterations, -1 if not converged. */
static int gmres(const st_sim *s, ws_t *w, double hg, const double *b, double *x, double rtol) {
    size_t n3 = 3 * (size_t)s->n, cap3 = 3 * (size_t)w->cap;
    double *V = w->v + NVEC * cap3, *z = V + (GM_M + 1) * cap3, *u = z + cap3;
    double H[GM_M + 1][GM_M], g[GM_M + 1], cs[GM_M], sn[GM_M], yv[GM_M];
    memset(x, 0, sizeof(double) * n3);
    double bn = sqrt(dot(n3, b, b));
    if (bn == 0) return 0;
    double tolabs = rtol * bn, beta = bn;
    memcpy(V, b, sizeof(double) * n3);
    int it = 0;
    for (;;) {
        for (size_t q = 0; q < n3; q++) V[q] /= beta;
        memset(g, 0, sizeof g);
        g[0] = beta;
        int k = 0;
        double res = beta;
        for (int j = 0; j < GM_M && it < GM_MAXIT; j++) {
            double *vj = V + j * cap3, *vn = V + (j + 1) * cap3;
            pmul(s, w, vj, z);
            amul(s, w, hg, z, vn);
            for (int i = 0; i <= j; i++) {
                double *vi = V + i * cap3;
                double hij = dot(n3, vn, vi);
                H[i][j] = hij;
                for (size_t q = 0; q < n3; q++) vn[q] -= hij * vi[q];
            }
            double hn = sqrt(dot(n3, vn, vn));
            H[j + 1][j] = hn;
            if (hn > 0)
                for (size_t q = 0; q < n3; q++) vn[q] /= hn;
            for (int i = 0; i < j; i++) {
                double t = cs[i] * H[i][j] + sn[i] * H[i + 1][j];
                H[i + 1][j] = -sn[i] * H[i][j] + cs[i] * H[i + 1][j];
                H[i][j] = t;
            }
            double den = hypot(H[j][j], H[j + 1][j]);
            cs[j] = den > 0 ? H[j][j] / den : 1;
            sn[j] = den > 0 ? H[j + 1][j] / den : 0;
            H[j][j] = den;
            H[j + 1][j] = 0;
            g[j + 1] = -sn[j] * g[j];
            g[j] = cs[j] * g[j];
            res = fabs(g[j + 1]);
            k = j + 1;
            it++;
            if (!isfinite(res)) return -1;
            if (res <= tolabs || hn == 0) break;
        }
        for (int i = k - 1; i >= 0; i--) {
            double t = g[i];
            for (int l = i + 1; l < k; l++) t -= H[i][l] * yv[l];
            yv[i] = H[i][i] != 0 ? t / H[i][i] : 0;
        }
        memset(u, 0, sizeof(double) * n3);
        for (int i = 0; i < k; i++) {
            const double *vi = V + i * cap3;
            for (size_t q = 0; q < n3; q++) u[q] += yv[i] * vi[q];
        }
        pmul(s, w, u, z);
        for (size_t q = 0; q < n3; q++) x[q] += z[q];
        if (res <= tolabs) return it;
        if (it >= GM_MAXIT) return -1;
        /* restart: r = b - A x */
        amul(s, w, hg, x, z);
        for (size_t q = 0; q < n3; q++) V[q] = b[q] - z[q];
        beta = sqrt(dot(n3, V, V));
        if (beta <= tolabs) return it;
    }
}

/* ----- the step ------------------------------------------------------------ */

/* Solve Z = base + hg f(Z) from the guess in Z. 0 on convergence, 1 if
 * Newton failed to converge, 2 if it diverged / left the admissible region. */
static int newton(st_sim *s, ws_t *w, double hg, const double *base, const double *y, double *Z, int *who, int *stale) {
    const st_params *p = s->P;
    size_t n3 = 3 * (size_t)s->n, cap3 = 3 * (size_t)w->cap;
    double *F = w->v + 0 * cap3, *r = w->v + 1 * cap3, *del = w->v + 2 * cap3, *ev = w->v + 3 * cap3;
    double prev = 0, target = 0.03 * p->tol;
    int refreshed = 0;
    for (int it = 0; it < p->max_iter; it++) {
        for (size_t q = 0; q < n3; q++) del[q] = Z[q] - y[q];
        if (!(st_cell_max(s->n, del, who) <= p->movement_threshold)) return 2;
        st_eval_at(s, Z, ev, F);
        for (size_t q = 0; q < n3; q++) r[q] = base[q] + hg * F[q] - Z[q];
        if (gmres(s, w, hg, r, del, 1e-3) < 0) return 2;
        double dn = st_cell_max(s->n, del, who);
        if (!isfinite(dn)) return 2;
        for (size_t q = 0; q < n3; q++) Z[q] += del[q];
        if (dn <= p->newton_tol) return 0;
        if (it > 0) {
            double th = dn / prev;
            if (th >= 2.0 && refreshed) return 2;
            if (th < 1.0 && th / (1.0 - th) * dn <= target) return 0;
            if (th > 0.3 && !refreshed) {
                /* Slow: the pairs moved across the kink or the cut-off since J was
                 * built. Rebuild J (and the preconditioner) at the current iterate. */
                memcpy(ev, Z, sizeof(double) * n3);
                st_sim_wrap(s, ev);
                if (jacobian(s, w, ev)) return 2;
                precond_build(s, w, hg);
                refreshed = 1;
                *stale = 1;
            }
        } else if (dn <= 0.1 * target) {
            return 0;
        }
        prev = dn;
    }
    return 1;
}

static st_status sdirk2_step(st_sim *s, double dt, st_error *err) {
    const st_params *p = s->P;
    int n = s->n;
    size_t n3 = 3 * (size_t)n;
    const double gm = 1.0 - sqrt(0.5);
    double *y = s->pnew;
    double tol = p->tol, thr = p->movement_threshold;

    if (!st_adaptive_begin(s)) return ST_OK;
    ws_t *w = ws_get(s);
    if (!w) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory in sdirk2 at t = %g h", s->t);
    size_t cap3 = 3 * (size_t)w->cap;
    double *Z1 = w->v + 4 * cap3, *Z2 = w->v + 5 * cap3, *base = w->v + 6 * cap3, *k1 = w->v + 7 * cap3,
           *e = w->v + 8 * cap3, *ef = w->v + 9 * cap3, *ev = w->v + 3 * cap3;

    double h = s->integ_h > 0 ? s->integ_h : dt;
    if (h > dt) h = dt;
    double t = 0;
    int who = 0, need_jac = 1;
    while (t < dt) {
        double rem = dt - t, hs = h;
        int last = 0;
        if (hs >= rem * (1 - 1e-12)) {
            hs = rem;
            last = 1;
        }
        double hg = hs * gm;
        if (need_jac) {
            memcpy(ev, y, sizeof(double) * n3);
            st_sim_wrap(s, ev);
            if (jacobian(s, w, ev)) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory in sdirk2 at t = %g h", s->t);
            need_jac = 0;
            w->hg = -1;
        }
        if (w->hg != hg) precond_build(s, w, hg);
        double est = INFINITY, disp = 0;
        int fail, stale = 0;
        /* Stage 1 from Z = y. */
        memcpy(Z1, y, sizeof(double) * n3);
        fail = newton(s, w, hg, y, y, Z1, &who, &stale);
        if (!fail) {
            for (size_t q = 0; q < n3; q++) {
                k1[q] = (Z1[q] - y[q]) / hg;
                base[q] = y[q] + hs * (1.0 - gm) * k1[q];
            }
            /* Stage 2 from Z = Z1. */
            memcpy(Z2, Z1, sizeof(double) * n3);
            fail = newton(s, w, hg, base, y, Z2, &who, &stale);
        }
        if (!fail) {
            /* e = hg (k2 - k1), k2 = (Z2 - base)/hg */
            for (size_t q = 0; q < n3; q++) e[q] = (Z2[q] - base[q]) - hg * k1[q];
            if (gmres(s, w, hg, e, ef, 1e-3) < 0) memcpy(ef, e, sizeof(double) * n3);
            est = st_cell_max(n, ef, &who);
            for (size_t q = 0; q < n3; q++) e[q] = Z2[q] - y[q];
            disp = st_cell_max(n, e, &who);
            if (!(disp <= thr)) est = INFINITY;
        }
        if (est <= tol) {
            memcpy(y, Z2, sizeof(double) * n3);
            t = last ? dt : t + hs;
            s->accepted++;
            double fac = est > 0 ? 0.9 * sqrt(tol / est) : 4.0;
            fac = fmin(4.0, fmax(0.2, fac));
            double hn = hs * fac;
            h = last ? fmax(h, hn) : hn;
            if (h > dt) h = dt;
            /* J is kept for the next sub-step of this event step; Newton refreshes it
             * when it converges slowly. (Never across event steps: the snapshot
             * does not hold it.) */
            (void)stale;
        } else {
            s->rejected++;
            double fac = isfinite(est) ? fmax(0.2, 0.9 * sqrt(tol / est)) : (fail == 1 ? 0.5 : 0.25);
            h = hs * fac;
            if (fail == 2 || stale) need_jac = 1; /* far from the linearisation */
            if (h < p->dt_min) {
                s->integ_h = 0;
                return st_error_set(err, ST_ERR_UNSTABLE, "integrator.dt_min",
                                    "unstable at t = %.6g h (step %ld): sdirk2 needs a sub-step below integrator.dt_min = %g h "
                                    "(%s at cell %lld); loosen integrator.tol (now %g CD), raise integrator.max_iter "
                                    "or lower integrator.dt_min",
                                    s->t + t, s->steps, p->dt_min,
                                    fail == 1 ? "Newton did not converge" : fail == 2 ? "Newton diverged" : "error above tol",
                                    s->id[who], tol);
            }
        }
    }
    s->integ_h = h;
    return ST_OK;
}

const st_integrator st_integrator_sdirk2 = {
    .name = "sdirk2",
    .doc = "Implicit L-stable SDIRK2 with Newton + sparse analytic Jacobian + GMRES; error per cell <= integrator.tol.",
    .step = sdirk2_step,
    .substeps = 1,
};

/* Test hook (tests/unit/test_numerics.c): out = J v at s->pos, *secs = assembly time. */
#include <time.h>
void st_sdirk2_jv_test(st_sim *s, const double *v, double *out, double *secs) {
    ws_t *w = ws_get(s);
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    jacobian(s, w, s->pos);
    clock_gettime(CLOCK_MONOTONIC, &b);
    *secs = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
    /* (I - J) v = v - J v with hg = 1 */
    amul(s, w, 1.0, v, out);
    for (int q = 0; q < 3 * s->n; q++) out[q] = v[q] - out[q];
}
