/* neighbours.c -- the Verlet neighbour list behind st_rhs (see forces.c and
 * docs/performance.md).
 *
 * Every cell i has an allowance h_i fixed at the build: skin/2, or
 * ST_NL_HFAST for the cells of a dividing pair (they move fast while their
 * rest length grows) and for cells that moved fast since the previous build,
 * or ST_NL_HSLOW (< skin/2) for cells that barely moved since then (most of
 * a packed tissue: their pairs need less room, so the kernel examines fewer
 * candidates). The list holds, for every cell i, the cells j > i
 * whose minimum-image distance at the build was below rc + h_i + h_j, in
 * ascending order of j (row i is nbr[start[i] .. stop[i]), with free room up
 * to lim[i] for the repair; rows lie in order after a build).
 * It stays valid while every cell is within h_i of its position at the build:
 * then every pair closer than rc now is in the list (triangle inequality on
 * the torus). The cells are checked to be the same cells in the same slots
 * (ids compared one by one), so sloughing, division, sorting and restores are
 * all noticed without hooks; sloughing and division are then repaired by
 * editing the rows that change (st_nlist_update) rather than a rebuild, and
 * so are the few cells that reach their allowance first (RR: they take fresh
 * references; a rebuild only when many do).
 *
 * Determinism: the list only decides which candidate pairs are examined. The
 * force kernel skips candidates beyond the cut-off and accumulates the rest
 * in (i ascending, j ascending) order, so the forces are a function of the
 * positions and the array order alone, never of when or how the list was
 * built: a snapshot restored mid-run builds its list at its first step and
 * goes on bit-identically. */
#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"
#include "simd.h"



/* Bin numbering, z slowest: bin = (z ny + y) nx + x. The cells' order is
 * the bins' (sort.c), so this is their order in memory. (z fastest, columns
 * contiguous, measured three times on 100 x 100: no gain.) */
static inline int bin_index(const st_nlist *nl, int bx, int by, int bz) { return (bz * nl->nby + by) * nl->nbx + bx; }
static inline void bin_coords(const st_nlist *nl, int b, int *bx, int *by, int *bz) {
    *bx = b % nl->nbx;
    *by = (b / nl->nbx) % nl->nby;
    *bz = b / (nl->nbx * nl->nby);
}

#define REPAIR_MAX 4096 /* the repair: changed slots beyond which a rebuild is cheaper */

void st_nlist_free(st_nlist *nl) {
    free(nl->ref);
    free(nl->bref);
    free(nl->rstep);
    free(nl->rtmp);
    free(nl->sbuf);
    free(nl->ref_id);
    free(nl->start);
    free(nl->nbr);
    free(nl->bin_start);
    free(nl->bin_cells);
    free(nl->cell_bin);
    free(nl->kbuf);
    free(nl->bpos);
    free(nl->stop);
    free(nl->lim);
    free(nl->map);
    free(nl->xbuf);
    free(nl->xrow);
    free(nl->xstart);
    free(nl->h);
    free(nl->hslot);
    free(nl->shandle);
    free(nl->xh);
    free(nl->fe); /* parallel: the threaded kernel's buffers */
    free(nl->wbuf);
    memset(nl, 0, sizeof *nl);
    nl->n = -1;
}

size_t st_nlist_memory(const st_nlist *nl) {
    /* per cell: ref, ref_id, start, stop, lim, bin_cells, cell_bin, bpos, h, xstart, map, shandle, bref, rstep */
    return (size_t)nl->cap * (3 * 8 + 8 + 4 + 4 + 4 + 4 + 4 + 3 * 8 + 8 + 4 + 4 + 4 + 3 * 8 + 4) + (size_t)nl->ecap * 4 +
           (nl->rtmp ? (size_t)(5 * REPAIR_MAX + 4 * ST_NL_RR) * 8 : 0) + (size_t)nl->scap * 4 + /* the repair's scratch */
           (size_t)nl->hcap * 4 + (nl->xh ? (size_t)ST_NL_PB_EXTRA * 4 : 0) +
           (size_t)nl->bins_cap * 4 + (size_t)nl->kcap * ST_NL_KCOLS * 8 + (size_t)nl->xcap * 4 + (size_t)nl->xrcap * 4 +
           (size_t)nl->fecap * 8 + (size_t)nl->wcap * 8; /* parallel */
}

/* Valid for these positions? O(n), no allocation. A pair (i, j) missing
 * from the list was at least rc + h_i + h_j apart at the build and is now
 * closer by at most m_i + m_j (m: movement since the build); so the list
 * holds every pair within rc while the two largest excesses m_k - h_k sum
 * below 0 (not merely while every cell is within its own allowance). */
/* Keep the two largest values seen: e1 >= e2. */
static inline void top2(double e, double *e1, double *e2) {
    if (e > *e2) {
        *e2 = e > *e1 ? *e1 : e;
        *e1 = e > *e1 ? e : *e1;
    }
}

#define REPAIR_TAU 0.02 /* RR (the repair): the cells whose excess is above -REPAIR_TAU, CD */

/* The slots whose cell is not the one at the build, as the repair's pass
 * finds them (ascending): the first cap in slot[], all counted in n; and
 * (near) those within REPAIR_TAU of their allowance. */
typedef struct {
    int *slot;
    int n, cap;
} chg_t;

static inline void chg_add(chg_t *ch, int i) {
    if (ch->n < ch->cap) ch->slot[ch->n] = i;
    ch->n++;
}

/* chg_add for the lanes set in m of a vector pass's cells i, i + 1, .. (in
 * order, as the scalar pass adds them). */
static inline void chg_add_lanes(chg_t *ch, int i, unsigned m) {
    for (int k = 0; m; k++, m >>= 1)
        if (m & 1) chg_add(ch, i + k);
}

/* A vector pass's per-lane two largest (l1[k] >= l2[k]) merged into *e1 >=
 * *e2. */
static inline void top2_lanes(const double *l1, const double *l2, int lanes, double *e1, double *e2) {
    for (int k = 0; k < lanes; k++) top2(l1[k], e1, e2), top2(l2[k], e1, e2);
}

/* The validity test's pass over cells [i0, n): the two largest excesses
 * into *e1 >= *e2 (merged with what they hold); *bad when a position is NaN
 * or (skip = 0) a slot holds another cell than at the build. skip = 1 (the
 * repair): such slots are left out instead (excess -inf), and collected in
 * *ch. */
static void excess_top2(const double *pos, const double *ref, const double *h, const long long *id,
                        const long long *rid, int i0, int n, double w, double d, int skip, double *e1, double *e2,
                        int *bad, chg_t *ch, chg_t *near) {
    const double iw = 1.0 / w, id_ = 1.0 / d;
    int b = 0;
    for (int i = i0; i < n; i++) {
        double dx = pos[3 * i] - ref[3 * i], dy = pos[3 * i + 1] - ref[3 * i + 1], dz = pos[3 * i + 2] - ref[3 * i + 2];
        dx = st_min_image(dx, w, iw);
        dy = st_min_image(dy, d, id_);
        double e = sqrt(dx * dx + dy * dy + dz * dz) - h[i];
        int other = id[i] != rid[i];
        /* e != e: a NaN position forces a rebuild, whose binning clamps it,
         * and the guard rejects the step anyway. */
        b |= (e != e) | (other & !skip);
        top2(skip && other ? -INFINITY : e, e1, e2);
        if (skip && other) chg_add(ch, i);
        else if (near && e > -REPAIR_TAU) chg_add(near, i);
    }
    *bad |= b;
}

#if ST_HAVE_AVX512
/* excess_top2, 8 cells at a time (their 24 coordinates deinterleaved by
 * permutes; each lane keeps its own two largest, merged at the end), the
 * tail by excess_top2: the same excesses, so the same two largest. */
ST_AVX512 static void excess_top2_avx512(const double *pos, const double *ref, const double *h, const long long *id,
                                         const long long *rid, int n, double w, double d, int skip, double *e1,
                                         double *e2, int *bad, chg_t *ch, chg_t *near) {
    const st_box8 box = st_box8_set(w, d);
    const __m512i ix1 = _mm512_setr_epi64(0, 3, 6, 9, 12, 15, 0, 0), ix2 = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 10, 13),
                  iy1 = _mm512_setr_epi64(1, 4, 7, 10, 13, 0, 0, 0), iy2 = _mm512_setr_epi64(0, 1, 2, 3, 4, 8, 11, 14),
                  iz1 = _mm512_setr_epi64(2, 5, 8, 11, 14, 0, 0, 0), iz2 = _mm512_setr_epi64(0, 1, 2, 3, 4, 9, 12, 15);
    __m512d m1 = _mm512_set1_pd(-INFINITY), m2 = m1;
    __mmask8 b = 0;
    int i = 0;
    for (; i + 8 <= n; i += 8) {
        const double *p = pos + 3 * i, *r = ref + 3 * i;
        __m512d a0 = _mm512_sub_pd(_mm512_loadu_pd(p), _mm512_loadu_pd(r)),
                a1 = _mm512_sub_pd(_mm512_loadu_pd(p + 8), _mm512_loadu_pd(r + 8)),
                a2 = _mm512_sub_pd(_mm512_loadu_pd(p + 16), _mm512_loadu_pd(r + 16));
        __m512d dx = _mm512_permutex2var_pd(_mm512_permutex2var_pd(a0, ix1, a1), ix2, a2),
                dy = _mm512_permutex2var_pd(_mm512_permutex2var_pd(a0, iy1, a1), iy2, a2),
                dz = _mm512_permutex2var_pd(_mm512_permutex2var_pd(a0, iz1, a1), iz2, a2);
        dx = st_min_image8(dx, box.w, box.iw);
        dy = st_min_image8(dy, box.d, box.id);
        __m512d d2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)), _mm512_mul_pd(dz, dz));
        __m512d e = _mm512_sub_pd(_mm512_sqrt_pd(d2), _mm512_loadu_pd(h + i));
        __mmask8 other = _mm512_cmpneq_epi64_mask(_mm512_loadu_si512(id + i), _mm512_loadu_si512(rid + i));
        b |= _mm512_cmp_pd_mask(e, e, _CMP_UNORD_Q) | (skip ? 0 : other);
        if (skip && other) { /* (rare: events) */
            e = _mm512_mask_mov_pd(e, other, _mm512_set1_pd(-INFINITY));
            chg_add_lanes(ch, i, other);
        }
        __mmask8 nr = near ? _mm512_cmp_pd_mask(e, _mm512_set1_pd(-REPAIR_TAU), _CMP_GT_OQ) : 0;
        if (nr) chg_add_lanes(near, i, nr); /* (rare: only when the list nears its end) */
        m2 = _mm512_max_pd(m2, _mm512_min_pd(m1, e)); /* (NaN lanes: bad anyway) */
        m1 = _mm512_max_pd(m1, e);
    }
    double l1[8], l2[8];
    _mm512_storeu_pd(l1, m1);
    _mm512_storeu_pd(l2, m2);
    top2_lanes(l1, l2, 8, e1, e2);
    excess_top2(pos, ref, h, id, rid, i, n, w, d, skip, e1, e2, bad, ch, near);
    *bad |= b != 0;
}
#endif

#if ST_HAVE_AVX2
/* excess_top2 with AVX2, 4 cells at a time (as the AVX-512 one), the tail
 * by excess_top2: the same excesses, so the same two largest. */
ST_AVX2 static void excess_top2_avx2(const double *pos, const double *ref, const double *h, const long long *id,
                                     const long long *rid, int n, double w, double d, int skip, double *e1, double *e2,
                                     int *bad, chg_t *ch, chg_t *near) {
    const __m256d W = _mm256_set1_pd(w), D = _mm256_set1_pd(d), iw = _mm256_set1_pd(1.0 / w),
                  id_ = _mm256_set1_pd(1.0 / d), tau = _mm256_set1_pd(-REPAIR_TAU), ninf = _mm256_set1_pd(-INFINITY);
    __m256d m1 = ninf, m2 = ninf;
    int b = 0, i = 0;
    for (; i + 4 <= n; i += 4) {
        __m256d px, py, pz, rx, ry, rz;
        st_load_rj4(pos, i, i + 1, i + 2, i + 3, &px, &py, &pz);
        st_load_rj4(ref, i, i + 1, i + 2, i + 3, &rx, &ry, &rz);
        __m256d dx = st_min_image4(_mm256_sub_pd(px, rx), W, iw), dy = st_min_image4(_mm256_sub_pd(py, ry), D, id_),
                dz = _mm256_sub_pd(pz, rz);
        __m256d d2 = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)), _mm256_mul_pd(dz, dz));
        __m256d e = _mm256_sub_pd(_mm256_sqrt_pd(d2), _mm256_loadu_pd(h + i));
        __m256i same = _mm256_cmpeq_epi64(_mm256_loadu_si256((const __m256i *)(id + i)),
                                          _mm256_loadu_si256((const __m256i *)(rid + i)));
        const int other = ~_mm256_movemask_pd(_mm256_castsi256_pd(same)) & 15;
        b |= _mm256_movemask_pd(_mm256_cmp_pd(e, e, _CMP_UNORD_Q)) | (skip ? 0 : other);
        if (skip && other) { /* (rare: events) */
            e = _mm256_blendv_pd(e, ninf, _mm256_castsi256_pd(_mm256_xor_si256(same, _mm256_set1_epi64x(-1))));
            chg_add_lanes(ch, i, other);
        }
        const int nr = near ? _mm256_movemask_pd(_mm256_cmp_pd(e, tau, _CMP_GT_OQ)) : 0;
        if (nr) chg_add_lanes(near, i, nr); /* (rare: only when the list nears its end) */
        m2 = _mm256_max_pd(m2, _mm256_min_pd(m1, e)); /* (NaN lanes: bad anyway) */
        m1 = _mm256_max_pd(m1, e);
    }
    double l1[4], l2[4];
    _mm256_storeu_pd(l1, m1);
    _mm256_storeu_pd(l2, m2);
    top2_lanes(l1, l2, 4, e1, e2);
    excess_top2(pos, ref, h, id, rid, i, n, w, d, skip, e1, e2, bad, ch, near);
    *bad |= b != 0;
}
#endif

/* The validity pass's path: 2 AVX-512, 1 AVX2, 0 the scalar one; -1 = not
 * yet picked (st_nlist_use_scalar sets it). */
static int excess_vec = -1;

/* excess_top2 over cells [0, n) by path (as excess_vec; one this CPU runs). */
static void excess_path(const st_nlist *nl, const double *pos, const long long *id, int n, int skip, double *e1,
                        double *e2, int *bad, chg_t *ch, chg_t *near, int path) {
#if ST_HAVE_AVX512
    if (path == 2) {
        excess_top2_avx512(pos, nl->ref, nl->h, id, nl->ref_id, n, nl->w, nl->d, skip, e1, e2, bad, ch, near);
        return;
    }
#endif
#if ST_HAVE_AVX2
    if (path == 1) {
        excess_top2_avx2(pos, nl->ref, nl->h, id, nl->ref_id, n, nl->w, nl->d, skip, e1, e2, bad, ch, near);
        return;
    }
#endif
    excess_top2(pos, nl->ref, nl->h, id, nl->ref_id, 0, n, nl->w, nl->d, skip, e1, e2, bad, ch, near);
}

/* The two largest excesses of cells [0, n) into *e1 >= *e2, vectorised
 * where the CPU can (the same values either way); see excess_top2 (ch: only
 * with skip = 1). */
static void excess_pass(const st_nlist *nl, const double *pos, const long long *id, int n, int skip, double *e1,
                        double *e2, int *bad, chg_t *ch, chg_t *near) {
    if (excess_vec < 0) excess_vec = st_vec_level(); /* the same value every time: a benign race */
    excess_path(nl, pos, id, n, skip, e1, e2, bad, ch, near, excess_vec);
}

int st_nlist_excess_path(const st_sim *s, const double *pos, int skip, int path, double e[2], int *bad, int *slots,
                         int *nears, int cap, int count[2]) {
    int ok = path == 0;
#if ST_HAVE_AVX2
    ok |= path == 1 && st_avx2_usable();
#endif
#if ST_HAVE_AVX512
    ok |= path == 2 && st_avx512_usable();
#endif
    if (!ok) return -1;
    const st_nlist *nl = &s->nl;
    chg_t ch = {slots, 0, cap}, near = {nears, 0, cap};
    e[0] = e[1] = -INFINITY;
    *bad = 0;
    excess_path(nl, pos, s->id, s->n, skip, &e[0], &e[1], bad, &ch, &near, path);
    count[0] = ch.n;
    count[1] = near.n;
    return 0;
}

int st_nlist_valid(const st_sim *s, const double *pos) {
    const st_nlist *nl = &s->nl;
    if (nl->n != s->n || nl->rc != s->rc || nl->skin <= 0 || nl->w != s->P->width || nl->d != s->P->depth) return 0;
    int bad = 0;
    double e1 = -INFINITY, e2 = -INFINITY; /* the two largest excesses, one vectorised pass */
    excess_pass(nl, pos, s->id, s->n, 0, &e1, &e2, &bad, NULL, NULL);
    return !bad && e1 + e2 < 0;
}

/* The distinct bin coordinates c - reach .. c + reach on an axis of nb bins
 * (periodic, or clipped to [0, nb)), ascending; returns how many. */
static int axis_bins(int c, int nb, int reach, int periodic, int *v) {
    int m = 0;
    for (int k = -reach; k <= reach; k++) {
        int u = c + k;
        if (periodic) u = (u % nb + nb) % nb;
        else if (u < 0 || u >= nb) continue;
        int dup = 0;
        for (int q = 0; q < m; q++) dup |= v[q] == u;
        if (dup) continue;
        int q = m++;
        for (; q > 0 && v[q - 1] > u; q--) v[q] = v[q - 1];
        v[q] = u;
    }
    return m;
}

/* Distinct bins within `reach` bins of (bx, by, bz), the own bin included
 * (periodic x, y), in ascending order of bin index (z, then y, then x
 * ascending gives it). */
static int around(const st_nlist *nl, int bx, int by, int bz, int reach, int *out) {
    int xs[5], ys[5], zs[5]; /* reach <= 2 */
    int mx = axis_bins(bx, nl->nbx, reach, 1, xs), my = axis_bins(by, nl->nby, reach, 1, ys),
        mz = axis_bins(bz, nl->nbz, reach, 0, zs), m = 0;
    for (int c = 0; c < mz; c++) /* z, then y, then x: ascending bin index */
        for (int b = 0; b < my; b++)
            for (int a = 0; a < mx; a++) out[m++] = bin_index(nl, xs[a], ys[b], zs[c]);
    return m;
}

/* Append pair (u, v) to the extra-pair buffer (lo, hi), growing it. */
static int add_extra(st_nlist *nl, long *nx, int u, int v) {
    if (2 * (*nx + 1) > nl->xcap) {
        long cap = nl->xcap ? 2 * nl->xcap : 1024;
        if (st_grow((void **)&nl->xbuf, sizeof(int), cap)) return -1;
        nl->xcap = cap;
    }
    nl->xbuf[2 * *nx] = u < v ? u : v;
    nl->xbuf[2 * *nx + 1] = u < v ? v : u;
    (*nx)++;
    return 0;
}

static int cmp_int(const void *x, const void *y) {
    int a = *(const int *)x, b = *(const int *)y;
    return (a > b) - (a < b);
}

/* Sort row [b0, b1) of a and drop repeats; returns the new end. An insertion
 * sort, for the rows that come (nearly) sorted; one that has moved entries
 * more than 8 places each on average (the long rows of a dense tissue not yet
 * in bin order: 40 % of a 20 000-cell creation, quadratic) is finished by
 * qsort. The same row either way. */
static long sort_row(int *a, long b0, long b1) {
    long q0 = b0 + 1;
    while (q0 < b1 && a[q0 - 1] < a[q0]) q0++; /* mostly the whole row (sort.c) */
    if (q0 >= b1) return b1;
    long budget = 8 * (b1 - b0) + 64;
    for (long q = q0; q < b1; q++) {
        int v = a[q];
        long r = q;
        while (r > b0 && a[r - 1] > v) {
            a[r] = a[r - 1];
            r--;
        }
        a[r] = v;
        budget -= q - r;
        if (budget < 0) {
            qsort(a + b0, (size_t)(b1 - b0), sizeof(int), cmp_int);
            break;
        }
    }
    long w = b0;
    for (long q = b0; q < b1; q++)
        if (w == b0 || a[w - 1] != a[q]) a[w++] = a[q];
    return w;
}

/* The entries of rows i0 .. min(i0 + ST_NL_BLOCK, n) - 1. */
static long block_entries(const st_nlist *nl, int i0, int n) {
    int i1 = i0 + ST_NL_BLOCK < n ? i0 + ST_NL_BLOCK : n;
    long e = 0;
    for (int i = i0; i < i1; i++) e += nl->stop[i] - nl->start[i];
    return e;
}

/* The kernel's scratch holds the largest block of rows (mb entries). */
static int kernel_scratch_fit(st_nlist *nl, long mb) {
    if (mb + 8 > nl->kcap) {
        long cap = nl->kcap ? nl->kcap : 256;
        while (cap < mb + 8) cap *= 2;
        if (st_grow((void **)&nl->kbuf, ST_NL_KCOLS * sizeof(double), cap)) return -1;
        nl->kcap = cap;
    }
    return 0;
}

static int kernel_scratch(st_nlist *nl, int n) {
    long mb = 0;
    for (int i0 = 0; i0 < n; i0 += ST_NL_BLOCK) {
        long e = block_entries(nl, i0, n);
        if (e > mb) mb = e;
    }
    return kernel_scratch_fit(nl, mb);
}

void st_bin_shape(double w, double d, double span, double r, int n, int *nbx, int *nby, int *nbz, double *wz) {
    const double most = 8.0 * n + 65536;
    double bx = floor(w / r), by = floor(d / r), bz = floor(span / r) + 1;
    bx = bx > 1 ? bx : 1;
    by = by > 1 ? by : 1;
    if (bx * by > most) { /* a wide base of few cells: wider columns */
        const double f = sqrt(bx * by / most);
        bx = floor(bx / f) > 1 ? floor(bx / f) : 1;
        by = floor(by / f) > 1 ? floor(by / f) : 1;
    }
    const double zcap = floor(most / (bx * by)) > 1 ? floor(most / (bx * by)) : 1;
    *wz = r;
    if (bz > zcap) { /* cells spread far in z: wider planes (span / zcap >= r here) */
        bz = zcap;
        *wz = span / bz > r ? span / bz : r;
    }
    *nbx = (int)bx;
    *nby = (int)by;
    *nbz = (int)bz;
}

/* The bin geometry shared by the list and the locality sort (sort.c): bins at
 * least rl wide, x and y periodic, z planes at multiples of rl (wider, and
 * columns too, where there would be more than 8 bins a cell: st_bin_shape). */
int st_nlist_bins(st_nlist *nl, const st_params *p, const double *pos, int n, double rl) {
    double zmin = 0, zmax = 0;
    if (n) zmin = zmax = pos[2];
    for (int i = 1; i < n; i++) {
        double z = pos[3 * i + 2];
        zmin = z < zmin ? z : zmin;
        zmax = z > zmax ? z : zmax;
    }
    if (!isfinite(zmin) || !isfinite(zmax) || zmax - zmin > rl * (1 << 20)) zmin = zmax = 0;
    zmin = rl * floor(zmin / rl);
    int nbx, nby, nbz;
    double wz;
    st_bin_shape(p->width, p->depth, zmax - zmin, rl, n, &nbx, &nby, &nbz, &wz);
    long nb = (long)nbx * nby * nbz;
    if (nb + 1 > nl->bins_cap) {
        long cap = nl->bins_cap ? nl->bins_cap : 64;
        while (cap < nb + 1) cap *= 2;
        if (st_grow((void **)&nl->bin_start, sizeof(int), cap)) return -1;
        nl->bins_cap = (int)cap;
    }
    if (n > nl->cap) return -1;
    nl->nbx = nbx;
    nl->nby = nby;
    nl->nbz = nbz;
    int *bs = nl->bin_start, *bc = nl->bin_cells, *cb = nl->cell_bin;
    memset(bs, 0, sizeof(int) * (size_t)(nb + 1));
    double ibx = nbx / p->width, iby = nby / p->depth, ibz = 1.0 / wz;
    nl->pb_ok = 0; /* the build's cell list, if it was, is gone */
    nl->bibx = ibx;
    nl->biby = iby;
    nl->bibz = ibz;
    nl->bzmin = zmin;
    for (int i = 0; i < n; i++) {
        double fx = pos[3 * i] * ibx, fy = pos[3 * i + 1] * iby, fz = (pos[3 * i + 2] - zmin) * ibz;
        int bx = fx > 0 ? (fx < nbx ? (int)fx : nbx - 1) : 0;
        int by = fy > 0 ? (fy < nby ? (int)fy : nby - 1) : 0;
        int bz = fz > 0 ? (fz < nbz ? (int)fz : nbz - 1) : 0;
        int b = bin_index(nl, bx, by, bz);
        cb[i] = b;
        bs[b + 1]++;
    }
    for (long b = 0; b < nb; b++) bs[b + 1] += bs[b];
    for (int i = 0; i < n; i++) bc[bs[cb[i]]++] = i; /* stable: ascending index within a bin */
    for (long b = nb; b > 0; b--) bs[b] = bs[b - 1];
    bs[0] = 0;
    return 0;
}

double st_nlist_near_estimate(const st_nlist *nl, int n, int *densest, long *most) {
    const int *bs = nl->bin_start;
    int nb[27], top = 0;
    long mx = 0;
    double e = 0;
    for (int bz = 0; bz < nl->nbz; bz++)
        for (int by = 0; by < nl->nby; by++)
            for (int bx = 0; bx < nl->nbx; bx++) {
                int b = bin_index(nl, bx, by, bz), c = bs[b + 1] - bs[b];
                if (!c) continue;
                top = c > top ? c : top;
                int m = around(nl, bx, by, bz, 1, nb);
                long near = 0;
                for (int q = 0; q < m; q++) near += bs[nb[q] + 1] - bs[nb[q]];
                e += (double)c * (double)(near - 1);
                mx = near - 1 > mx ? near - 1 : mx;
            }
    if (densest) *densest = top;
    if (most) *most = mx;
    return n > 0 ? 0.5 * e / n : 0;
}

/* Past either bound of the density guard? */
static int past_bounds(double e, long most) { return e > ST_NL_MAX_NEAR || most > ST_NL_MAX_CLUMP; }

/* The build's guard: the estimate only where the fullest bin allows it to
 * pass a bound (no cell has more than 27 bins' worth of others). */
static int too_dense(const st_nlist *nl, int n) {
    const int *bs = nl->bin_start;
    long nb = (long)nl->nbx * nl->nby * nl->nbz, most = 0;
    int top = 0;
    for (long b = 0; b < nb; b++) top = bs[b + 1] - bs[b] > top ? bs[b + 1] - bs[b] : top;
    if (!past_bounds(0.5 * (27.0 * top - 1), 27L * top - 1)) return 0;
    double e = st_nlist_near_estimate(nl, n, NULL, &most);
    return past_bounds(e, most);
}

/* A scene's (or a snapshot's) cells packed so densely that the list would
 * hold thousands of candidates per cell (cells of 1 CD repel: a tissue
 * never gets there) are refused before any pair is visited: such a list
 * takes gigabytes and minutes (100 000 cells in a 10 x 10 x 1 CD slab:
 * 3.2 GB and 2 minutes to its first step). */
st_status st_cells_density_check(st_sim *s, st_error *err) {
    const st_params *p = s->P;
    if (!(p->has_repulsion || p->has_adhesion) || s->n < 2) return ST_OK;
    double rl = s->rc + (s->nl.skin_set > 0 ? s->nl.skin_set : ST_NL_SKIN);
    if (st_nlist_reserve(&s->nl, s->n) || st_nlist_bins(&s->nl, p, s->pos, s->n, rl))
        return st_error_set(err, ST_ERR_NOMEM, "cells", "out of memory");
    int top = 0;
    long most = 0;
    double e = st_nlist_near_estimate(&s->nl, s->n, &top, &most);
    if (!past_bounds(e, most)) return ST_OK;
    double vol = (p->width / s->nl.nbx) * (p->depth / s->nl.nby) / s->nl.bibz;
    return st_error_set(err, ST_ERR_INVALID, "cells",
                        "the cells are packed far too densely for cells 1 CD across: on average %.0f other cells "
                        "within reach of each (at most %d; a tissue of touching cells has ~200), up to %ld within "
                        "reach of one (at most %d), up to %d cells in one %.3g CD^3 bin",
                        e, ST_NL_MAX_NEAR, most, ST_NL_MAX_CLUMP, top, vol);
}

int st_nlist_reserve(st_nlist *nl, int n) {
    if (n + 1 <= nl->cap) return 0;
    int cap = (int)st_next_cap(nl->cap, n + 1, 64);
    if (st_grow((void **)&nl->ref, 3 * sizeof(double), cap) || st_grow((void **)&nl->ref_id, sizeof(long long), cap) ||
        st_grow((void **)&nl->start, sizeof(int), cap + 1) || st_grow((void **)&nl->stop, sizeof(int), cap) ||
        st_grow((void **)&nl->lim, sizeof(int), cap) || st_grow((void **)&nl->map, sizeof(int), cap) ||
        st_grow((void **)&nl->bin_cells, sizeof(int), cap) ||
        st_grow((void **)&nl->cell_bin, sizeof(int), cap) || st_grow((void **)&nl->bpos, 3 * sizeof(double), cap) ||
        st_grow((void **)&nl->h, sizeof(double), cap) || st_grow((void **)&nl->xstart, sizeof(int), cap + 1) ||
        st_grow((void **)&nl->shandle, sizeof(int), cap) || st_grow((void **)&nl->bref, 3 * sizeof(double), cap) ||
        st_grow((void **)&nl->rstep, sizeof(int), cap))
        return -1;
    nl->cap = cap;
    return 0;
}

/* The cells j = bc[lo .. e1) above `above` (bin order; positions bx, by, bz
 * and allowances bh, in single precision) within rc + min(h_i + h_j, skin)
 * of (xi, yi, zi), and at least sqrt(geo[7]) from it, appended to out in
 * that order; returns how many. geo: w, d, 1/w, 1/d, rc + margin, the cap on
 * h_i + h_j (skin), h_i, that bound; the margin covers the rounding to single
 * precision (a few extra candidates, never a missing one; the kernel
 * decides in double). May write 16 entries beyond the count (the caller
 * keeps room). */
typedef long (*scan_fn)(const float *, const float *, const float *, const float *, const int *, int, int, int,
                        float, float, float, const float *, int *);

static long scan_scalar(const float *restrict bx, const float *restrict by, const float *restrict bz,
                        const float *restrict bh, const int *restrict bc, int lo, int e1, int above, float xi, float yi,
                        float zi, const float *restrict geo, int *restrict out) {
    const float w = geo[0], d = geo[1], iw = geo[2], id = geo[3], rcm = geo[4], skin = geo[5], hi = geo[6], lo2 = geo[7];
    long len = 0;
    for (int jj = lo; jj < e1; jj++) {
        float dx = bx[jj] - xi, dy = by[jj] - yi, dz = bz[jj] - zi;
        dx = dx - __builtin_rintf(dx * iw) * w;
        dy = dy - __builtin_rintf(dy * id) * d;
        float hh = hi + bh[jj], r = rcm + (hh < skin ? hh : skin), d2 = dx * dx + dy * dy + dz * dz;
        out[len] = bc[jj]; /* branch-free append */
        len += (d2 < r * r) & (d2 >= lo2) & (bc[jj] > above);
    }
    return len;
}

#if ST_HAVE_AVX512
/* scan_scalar 16 cells at a time (the same operations lane by lane, so the
 * same rows). */
ST_AVX512 static long scan_avx512(const float *restrict bx, const float *restrict by, const float *restrict bz,
                                  const float *restrict bh, const int *restrict bc, int lo, int e1, int above, float xi,
                                  float yi, float zi, const float *restrict geo, int *restrict out) {
    const __m512 w = _mm512_set1_ps(geo[0]), d = _mm512_set1_ps(geo[1]), iw = _mm512_set1_ps(geo[2]),
                 id = _mm512_set1_ps(geo[3]), rcm = _mm512_set1_ps(geo[4]), skin = _mm512_set1_ps(geo[5]),
                 hi = _mm512_set1_ps(geo[6]), lo2 = _mm512_set1_ps(geo[7]), vx = _mm512_set1_ps(xi),
                 vy = _mm512_set1_ps(yi), vz = _mm512_set1_ps(zi);
    const __m512i ab = _mm512_set1_epi32(above);
    long len = 0;
    for (int jj = lo; jj < e1; jj += 16) {
        __mmask16 live = e1 - jj >= 16 ? 0xffff : (__mmask16)((1u << (e1 - jj)) - 1);
        __m512 dx = _mm512_sub_ps(_mm512_maskz_loadu_ps(live, bx + jj), vx),
               dy = _mm512_sub_ps(_mm512_maskz_loadu_ps(live, by + jj), vy),
               dz = _mm512_sub_ps(_mm512_maskz_loadu_ps(live, bz + jj), vz);
        dx = _mm512_sub_ps(dx, _mm512_mul_ps(_mm512_roundscale_ps(_mm512_mul_ps(dx, iw), ST_RNDN), w));
        dy = _mm512_sub_ps(dy, _mm512_mul_ps(_mm512_roundscale_ps(_mm512_mul_ps(dy, id), ST_RNDN), d));
        __m512 d2 = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)), _mm512_mul_ps(dz, dz));
        __m512 hh = _mm512_add_ps(hi, _mm512_maskz_loadu_ps(live, bh + jj));
        __m512 r = _mm512_add_ps(rcm, _mm512_mask_blend_ps(_mm512_cmp_ps_mask(hh, skin, _CMP_LT_OQ), skin, hh));
        __m512i j = _mm512_maskz_loadu_epi32(live, bc + jj);
        __mmask16 in = live & _mm512_cmp_ps_mask(d2, _mm512_mul_ps(r, r), _CMP_LT_OQ) &
                       _mm512_cmp_ps_mask(d2, lo2, _CMP_GE_OQ) & _mm512_cmpgt_epi32_mask(j, ab);
        _mm512_storeu_si512((void *)(out + len), _mm512_maskz_compress_epi32(in, j));
        len += __builtin_popcount(in);
    }
    return len;
}
#endif

#if ST_HAVE_AVX2
/* scan_scalar 8 cells at a time with AVX2 (the same operations lane by
 * lane, so the same rows); the tail by masked loads. */
ST_AVX2 static long scan_avx2(const float *restrict bx, const float *restrict by, const float *restrict bz,
                              const float *restrict bh, const int *restrict bc, int lo, int e1, int above, float xi,
                              float yi, float zi, const float *restrict geo, int *restrict out) {
    const __m256 w = _mm256_set1_ps(geo[0]), d = _mm256_set1_ps(geo[1]), iw = _mm256_set1_ps(geo[2]),
                 id = _mm256_set1_ps(geo[3]), rcm = _mm256_set1_ps(geo[4]), skin = _mm256_set1_ps(geo[5]),
                 hi = _mm256_set1_ps(geo[6]), lo2 = _mm256_set1_ps(geo[7]), vx = _mm256_set1_ps(xi),
                 vy = _mm256_set1_ps(yi), vz = _mm256_set1_ps(zi);
    const __m256i ab = _mm256_set1_epi32(above);
    long len = 0;
    for (int jj = lo; jj < e1; jj += 8) {
        const int left = e1 - jj;
        __m256i live = _mm256_set1_epi32(-1);
        if (left < 8)
            live = _mm256_cmpgt_epi32(_mm256_set1_epi32(left), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
        __m256 dx = _mm256_sub_ps(_mm256_maskload_ps(bx + jj, live), vx),
               dy = _mm256_sub_ps(_mm256_maskload_ps(by + jj, live), vy),
               dz = _mm256_sub_ps(_mm256_maskload_ps(bz + jj, live), vz);
        dx = _mm256_sub_ps(dx, _mm256_mul_ps(_mm256_round_ps(_mm256_mul_ps(dx, iw), ST_RNDN), w));
        dy = _mm256_sub_ps(dy, _mm256_mul_ps(_mm256_round_ps(_mm256_mul_ps(dy, id), ST_RNDN), d));
        __m256 d2 = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)), _mm256_mul_ps(dz, dz));
        __m256 hh = _mm256_add_ps(hi, _mm256_maskload_ps(bh + jj, live));
        __m256 r = _mm256_add_ps(rcm, _mm256_blendv_ps(skin, hh, _mm256_cmp_ps(hh, skin, _CMP_LT_OQ)));
        __m256i j = _mm256_maskload_epi32(bc + jj, live);
        __m256 in = _mm256_and_ps(_mm256_and_ps(_mm256_cmp_ps(d2, _mm256_mul_ps(r, r), _CMP_LT_OQ),
                                                _mm256_cmp_ps(d2, lo2, _CMP_GE_OQ)),
                                  _mm256_castsi256_ps(_mm256_and_si256(live, _mm256_cmpgt_epi32(j, ab))));
        const int m = _mm256_movemask_ps(in), m0 = m & 15, m1 = m >> 4;
        _mm_storeu_si128((__m128i *)(out + len),
                         _mm_shuffle_epi8(_mm256_castsi256_si128(j), _mm_load_si128((const __m128i *)st_lut_ep4[m0])));
        len += __builtin_popcount(m0);
        _mm_storeu_si128((__m128i *)(out + len), _mm_shuffle_epi8(_mm256_extracti128_si256(j, 1),
                                                                   _mm_load_si128((const __m128i *)st_lut_ep4[m1])));
        len += __builtin_popcount(m1);
    }
    return len;
}
#endif

static scan_fn scan_pick(void) {
#if ST_HAVE_AVX512
    if (st_avx512_usable()) return scan_avx512;
#endif
#if ST_HAVE_AVX2
    if (st_avx2_usable()) return scan_avx2;
#endif
    return scan_scalar;
}

static scan_fn scan;

void st_nlist_use_scalar(int on) {
    scan = on ? scan_scalar : scan_pick();
    excess_vec = on ? 0 : st_vec_level();
}

/* The first of bc[e0 .. e1) above i (bin_cells is ascending within a bin). */
static inline int first_after(const int *bc, int e0, int e1, int i) {
    int lo = e0, hi = bc[e0] > i ? e0 : e1;
    while (lo < hi) {
        int mid = (lo + hi) >> 1;
        if (bc[mid] <= i) lo = mid + 1;
        else hi = mid;
    }
    return lo;
}

/* Room for `need` entries in a buffer of list entries (*buf, capacity
 * *cap), and the 16 a scan may write beyond, and a row's slack. -1: out of
 * memory. */
static int grow_buf(int **buf, long *cap, long need) {
    if (need > (long)INT_MAX - 65536) return -1; /* the rows' start and stop are ints: the plain cell list instead */
    long c = st_next_cap(*cap, *cap + 1, 4096);
    c = st_next_cap(c, need + 16 + ST_NL_TAIL, 4096);
    if (st_grow((void **)buf, sizeof(int), c)) return -1;
    *cap = c;
    return 0;
}

static int grow_entries(st_nlist *nl, long need) { return grow_buf(&nl->nbr, &nl->ecap, need); }

/* What the rows' scan of a build reads (st_nlist_build sets it up). */
typedef struct {
    st_nlist *nl;
    const double *pos;
    const float *bpx, *bpy, *bpz, *bph;
    float geo[8];
    const int *xs, *xrow;
    /* parallel: the chunks' regions of nbr and where their rows ended */
    int nch, n;
    long base[ST_PAR_CHUNKS + 1], end[ST_PAR_CHUNKS];
} rows_job;

/* The last row of a block of ST_SER_BLOCK rows (of n): the block's free
 * room follows it. */
static inline int block_tail(int i, int n) { return (i + 1) % ST_SER_BLOCK == 0 || i == n - 1; }

/* Rows i0 .. i1 - 1 of a build: for every i the j > i within rl (the scan),
 * then its extra pairs; sorted, repeats dropped; the rows of a block of
 * ST_SER_BLOCK back to back, ST_NL_TAIL free entries after its last.
 * Written into *buf from entry len, start/stop/lim its offsets.
 * With grow, *buf grows past its capacity *cap (-1 when out of memory);
 * without, *cap is the end of the caller's region and -2 says the rows did
 * not fit. Reads only the job and the build's cell list, writes only its own
 * rows' start/stop/lim and entries: chunks of rows in separate regions can
 * run side by side. */
static long build_rows(const rows_job *jb, int i0, int i1, int **buf, long *cap, long len, int grow) {
    st_nlist *nl = jb->nl;
    const int *bs = nl->bin_start, *bc = nl->bin_cells, *xs = jb->xs, *xrow = jb->xrow;
    const double *pos = jb->pos;
    int *start = nl->start;
    float geo[8];
    memcpy(geo, jb->geo, sizeof geo);
    int around_b[125], m = 0, last_b = -1;
    for (int i = i0; i < i1; i++) {
        start[i] = (int)len;
        int b = nl->cell_bin[i];
        if (b != last_b) { /* consecutive cells mostly share a bin (sort.c) */
            int cx, cy, cz;
            bin_coords(nl, b, &cx, &cy, &cz);
            m = around(nl, cx, cy, cz, 1, around_b);
            last_b = b;
        }
        double xi = pos[3 * i], yi = pos[3 * i + 1], zi = pos[3 * i + 2];
        geo[6] = (float)nl->h[i];
        /* Runs of consecutive bins (neighbours in x: around lists them
         * ascending) are one range of bin_cells, scanned at once for the j
         * above i; the scan starts at the first such j of the run's first
         * bin that has one (bin_cells is ascending within a bin). A bin's
         * cells come ascending, so the row comes out sorted (and sort_row
         * has nothing to do) if each bin's first scanned cell is above the
         * previous bin's last (true when the cells are in bin order,
         * sort.c; read off bin_cells, not off the scan's output). */
        int sorted = 1, last = -1;
        for (int k = 0; k < m;) {
            int k1 = k + 1;
            while (k1 < m && around_b[k1] == around_b[k1 - 1] + 1) k1++;
            int lo = -1;
            for (; k < k1; k++) {
                int e0 = bs[around_b[k]], e1 = bs[around_b[k] + 1];
                if (e0 == e1) continue;
                if (lo < 0) {
                    if (bc[e1 - 1] <= i) continue; /* (in bin order: every bin before i's) */
                    lo = first_after(bc, e0, e1, i);
                    e0 = lo;
                }
                sorted &= last < bc[e0];
                last = bc[e1 - 1];
            }
            if (lo < 0) continue;
            int e1 = bs[around_b[k1 - 1] + 1];
            if (len + (e1 - lo) + 16 + ST_NL_TAIL > *cap && (!grow || grow_buf(buf, cap, len + (e1 - lo))))
                return grow ? -1 : -2;
            len += scan(jb->bpx, jb->bpy, jb->bpz, jb->bph, bc, lo, e1, i, (float)xi, (float)yi, (float)zi, geo, *buf + len);
        }
        int ne = xs[i + 1] - xs[i];
        if (len + ne + 16 + ST_NL_TAIL > *cap && (!grow || grow_buf(buf, cap, len + ne))) return grow ? -1 : -2;
        for (int q = xs[i]; q < xs[i + 1]; q++) (*buf)[len++] = xrow[q];
        if (!sorted || ne) len = sort_row(*buf, start[i], len);
        nl->stop[i] = (int)len;
        if (block_tail(i, jb->n)) { /* room for the repair, shared by the block's rows (row_merge) */
            for (int q = 0; q < ST_NL_TAIL; q++) (*buf)[len++] = i; /* (a cell: test_perf_equiv's list_not_cells) */
        }
        nl->lim[i] = (int)len;
    }
    return len;
}

/* parallel: the first row of chunk c of nch over n rows (c = nch: n). */
static inline int chunk_row(int n, int c, int nch) { return (int)((long)n * c / nch); }

/* parallel: chunk c's rows into its region of nbr. */
static void rows_chunk(void *ctx, int c, int thread) {
    rows_job *jb = ctx;
    st_nlist *nl = jb->nl;
    int i0 = chunk_row(jb->n, c, jb->nch), i1 = chunk_row(jb->n, c + 1, jb->nch);
    int *buf = nl->nbr;
    long lim = jb->base[c + 1];
    jb->end[c] = build_rows(jb, i0, i1, &buf, &lim, jb->base[c], 0);
}

/* Rebuild at pos. Returns 0, or -1 when out of memory (the list is then
 * invalid and the caller falls back to the plain cell list). Allocates only
 * when the population or the number of pairs outgrows the arrays. Fastest
 * when the cells are in bin order (sort.c): rows then come out sorted. */
int st_nlist_build(st_sim *s, const double *pos, double skin) {
    st_nlist *nl = &s->nl;
    const st_params *p = s->P;
    int n = s->n, old_n = nl->hn; /* the slots whose references are history (the locality sort keeps them) */
    nl->n = -1;
    double rc = s->rc, rl = rc + skin, w = p->width, d = p->depth;
    double hfast = ST_NL_HFAST > 0.5 * skin ? ST_NL_HFAST : 0.5 * skin;
    double hslow = ST_NL_HSLOW < 0.5 * skin ? ST_NL_HSLOW : 0.5 * skin;
    if (st_nlist_reserve(nl, n) || st_nlist_bins(nl, p, pos, n, rl)) return -1;
    if (too_dense(nl, n)) return -1; /* the plain cell list (st_rhs) */
    const int *bs = nl->bin_start, *bc = nl->bin_cells;
    double *h = nl->h;
    /* Allowances: hfast for the cells of a dividing pair and for cells that
     * moved more than half the usual allowance (skin/4) per ST_NL_LIFE steps
     * since they took their references (they are moving fast: an extrusion,
     * a release), hslow for those that moved less than ST_NL_SLOW per
     * ST_NL_LIFE steps, skin/2 for the others. (As rates: a list that the
     * repairs keep alive longer does not make its cells look faster.) Only
     * the fast ones reach beyond rl (= rc + skin): the scan below takes
     * rc + min(h_i + h_j, skin). */
    int hist = 0;
    for (int i = 0; i < n; i++) {
        int fast = s->sib[i] >= 0, slow = 0, has = i < old_n && nl->ref_id[i] == s->id[i];
        hist += has;
        if (!fast && has) {
            double dx = pos[3 * i] - nl->ref[3 * i], dy = pos[3 * i + 1] - nl->ref[3 * i + 1],
                   dz = pos[3 * i + 2] - nl->ref[3 * i + 2], q = 0.25 * skin;
            dx = st_min_image(dx, w, 1.0 / w);
            dy = st_min_image(dy, d, 1.0 / d);
            double m2 = dx * dx + dy * dy + dz * dz;
            /* as a rate: scaled to ST_NL_LIFE steps since the cell took its reference */
            long T = s->steps - nl->rstep[i];
            if (T > 0) m2 *= ((double)ST_NL_LIFE / T) * ((double)ST_NL_LIFE / T);
            fast = m2 > q * q;
            slow = m2 < ST_NL_SLOW * ST_NL_SLOW;
        }
        h[i] = fast ? hfast : (slow ? hslow : 0.5 * skin);
    }
    /* Positions in bin order: the inner loops read them contiguously. */
    float *bpx = (float *)nl->bpos, *bpy = bpx + nl->cap, *bpz = bpy + nl->cap, *bph = bpz + nl->cap; /* (3 cap doubles: room) */
    double big = w > d ? w : d;
    for (int jj = 0; jj < n; jj++) {
        const double *q = pos + 3 * bc[jj];
        bpx[jj] = (float)q[0];
        bpy[jj] = (float)q[1];
        bpz[jj] = (float)q[2];
        bph[jj] = (float)h[bc[jj]];
        big = fabs(q[2]) > big ? fabs(q[2]) : big; /* (a non-finite z only widens the margin; the guard rejects such a step) */
    }
    /* The margin: the single-precision rounding of the positions, of w and d,
     * and of the scan's arithmetic, each below 1e-6 |coordinates| with room
     * to spare, plus 1e-4 CD. */
    float geo[8] = {(float)w, (float)d, (float)(1.0 / w), (float)(1.0 / d), (float)(rc + 1e-4 + 1e-5 * big), (float)skin, 0, 0};
    nl->bp_cap = nl->cap;
    nl->bp_big = (float)big;
    if (!scan) scan = scan_pick(); /* the same function every time: a benign race */

    /* Pairs with a fast cell beyond rl: searched two bins out (rc + 2 hfast
     * <= 2 rl) by the scan, at least just below rl away (a pair found here
     * and by the rows' scan is dropped as a repeat), into nbr as scratch (the
     * rows are written after), then bucketed by their lower index. */
    long nx = 0;
    int around_b[125];
    {
        float gf[8] = {geo[0], geo[1], geo[2], geo[3], geo[4], (float)(2 * hfast), 0,
                       (float)((rl - 1e-4) * (rl - 1e-4))};
        for (int f = 0; f < n; f++) {
            if (h[f] <= 0.5 * skin) continue; /* only a fast cell reaches beyond rl */
            int b = nl->cell_bin[f];
            int cx, cy, cz;
            bin_coords(nl, b, &cx, &cy, &cz);
            int mm = around(nl, cx, cy, cz, 2, around_b);
            gf[6] = (float)h[f];
            for (int k = 0; k < mm; k++) {
                int e0 = bs[around_b[k]], e1 = bs[around_b[k] + 1];
                if (e1 - e0 + 16 + ST_NL_SLACK > nl->ecap && grow_entries(nl, e1 - e0)) return -1;
                long c = scan(bpx, bpy, bpz, bph, bc, e0, e1, -1, (float)pos[3 * f], (float)pos[3 * f + 1],
                              (float)pos[3 * f + 2], gf, nl->nbr);
                for (long q = 0; q < c; q++)
                    if (add_extra(nl, &nx, f, nl->nbr[q])) return -1;
            }
        }
    }
    int *xs = nl->xstart;
    memset(xs, 0, sizeof(int) * (size_t)(n + 1));
    for (long e = 0; e < nx; e++) xs[nl->xbuf[2 * e] + 1]++;
    for (int i = 0; i < n; i++) xs[i + 1] += xs[i];
    /* The extra rows, by lower index (counting sort; start is the cursor,
     * rewritten below). */
    if (nx + 1 > nl->xrcap) {
        long cap = nl->xrcap ? nl->xrcap : 1024;
        while (cap < nx + 1) cap *= 2;
        if (st_grow((void **)&nl->xrow, sizeof(int), cap)) return -1;
        nl->xrcap = cap;
    }
    int *xrow = nl->xrow;
    for (int i = 0; i <= n; i++) nl->start[i] = xs[i];
    for (long e = 0; e < nx; e++) xrow[nl->start[nl->xbuf[2 * e]]++] = nl->xbuf[2 * e + 1];

    /* Rows: j > i within rl, then the extra pairs; sorted, repeats dropped.
     * parallel: with threads, fixed chunks of rows side by side, each into
     * its own region of nbr, sized from the chunk's length at the previous
     * build (the first one is serial) with 1/8 and 1 024 entries of room;
     * the room a chunk leaves unused is not counted as the repairs' garbage.
     * A chunk that does not fit its region sends the build to the serial
     * scan. The rows are those of the serial scan, entry for entry; only
     * where they sit differs (no result depends on that). */
    rows_job jb = {nl, pos, bpx, bpy, bpz, bph, {0}, xs, xrow, ST_PAR_CHUNKS, n, {0}, {0}};
    memcpy(jb.geo, geo, sizeof geo);
    long len = -2;
    int threaded = (p->threads > 1 || nl->par_force) && n >= ST_PAR_MIN;
    if (threaded && nl->cest[0] > 0) {
        for (int c = 0; c < jb.nch; c++) {
            long rows = chunk_row(n, c + 1, jb.nch) - chunk_row(n, c, jb.nch);
            long est = nl->cest[c];
            if (est < rows * (8 + ST_NL_SLACK) + ST_NL_TAIL) est = rows * (8 + ST_NL_SLACK) + ST_NL_TAIL;
            jb.base[c + 1] = jb.base[c] + est + est / 8 + 1024;
        }
        if (jb.base[jb.nch] + 16 > nl->ecap && grow_entries(nl, jb.base[jb.nch])) return -1;
        st_pool_run(s, p->threads > 1 ? p->threads : 1, jb.nch, rows_chunk, &jb);
        int fit = 1;
        for (int c = 0; c < jb.nch; c++) {
            if (jb.end[c] < 0) { /* did not fit: half as much again next time */
                fit = 0;
                nl->cest[c] = 3 * (jb.base[c + 1] - jb.base[c]) / 2;
                continue;
            }
            nl->cest[c] = jb.end[c] - jb.base[c];
        }
        if (fit) {
            len = jb.end[jb.nch - 1];
            nl->par_builds++;
            for (int c = 0; c + 1 < jb.nch; c++) /* the unused room: cells, like all of nbr[0 .. len) */
                for (long q = jb.end[c]; q < jb.base[c + 1]; q++) nl->nbr[q] = 0;
        }
    }
    if (len == -2) {
        if ((len = build_rows(&jb, 0, n, &nl->nbr, &nl->ecap, 0, 1)) < 0) return -1;
        if (threaded && nl->cest[0] <= 0) /* the first: the chunks' lengths for the next */
            for (int c = 0; c < jb.nch; c++) {
                int i0 = chunk_row(n, c, jb.nch), i1 = chunk_row(n, c + 1, jb.nch);
                nl->cest[c] = (i1 < n ? nl->start[i1] : len) - nl->start[i0];
            }
    }
    nl->len = len;
    nl->garbage = 0;
    if (kernel_scratch(nl, n)) return -1;
    if (n > 0) {
        memcpy(nl->ref, pos, 3 * sizeof(double) * (size_t)n);
        memcpy(nl->ref_id, s->id, sizeof(long long) * (size_t)n);
    }
    for (int i = 0; i < n; i++) nl->rstep[i] = (int)s->steps;
    nl->rc = s->rc;
    nl->skin = skin;
    nl->w = w;
    nl->d = d;
    nl->n = nl->hn = n;
    nl->builds++;
    nl->cold = 2 * hist < n;
    nl->bstep = s->steps;
    nl->version++; /* parallel: the threaded kernel's chunk spans are stale */
    /* The cell list of this build (of the references) stays for the
     * repairs: every slot its own handle. */
    nl->pb_ok = 0;
    nl->rerefd = 0;
    if (n + ST_NL_PB_EXTRA > nl->hcap) {
        long hc = st_next_cap(nl->hcap, n + ST_NL_PB_EXTRA, 64);
        if (st_grow((void **)&nl->hslot, sizeof(int), hc)) return 0;
        nl->hcap = (int)hc;
    }
    if (!nl->xh && st_grow((void **)&nl->xh, sizeof(int), ST_NL_PB_EXTRA)) return 0;
    for (int i = 0; i < n; i++) nl->hslot[i] = nl->shandle[i] = i;
    if (n > 0) memcpy(nl->bref, pos, 3 * sizeof(double) * (size_t)n);
    nl->nhb = n;
    nl->nh = n;
    nl->nxh = 0;
    nl->pb_rl = rl;
    nl->pb_ok = 1;
    return 0;
}

/* ----- repair after events ----------------------------------------------------
 *
 * Sloughing (swap-remove) and division (append) change a few array slots
 * every few steps, and in a 100 x 100 CD tissue in every step; rebuilding the
 * whole list for them, or even re-indexing all of it, would cost as much as
 * the force evaluations in between. The repair edits only the rows that
 * change, in place: every row may have free room at its end (a build lays
 * the rows of a block of ST_SER_BLOCK back to back with ST_NL_TAIL free
 * entries after the last, so that the kernel copies a block's candidates as
 * one run); a row that outgrows its room takes it from the rows after it
 * (they move up into the block's free room), or else moves to the end of
 * the array (the old room is garbage until the next build). Free room holds
 * cells (the kernel may read it), never garbage.
 *  1. The changed slots: old slots whose cell left or moved, new slots whose
 *     cell arrived or was born (ids compared in the validity test's pass,
 *     O(n)). Every cell, old or newborn, must be within its allowance of its
 *     reference position, else a rebuild.
 *  2. Out: every pair of a changed old cell c. Its row is emptied; the rows
 *     a < c holding c are found among the cells a whose reference positions
 *     are within rc + 2 max h of c's, plus the build's margin (a pair is
 *     only ever listed that close; a cell list of the references when there
 *     are many), and c is deleted
 *     from them. The pairs go to a buffer, mapped to the new slots (pairs
 *     with a cell that left are dropped).
 *  3. The moved cells take their reference positions and allowances along;
 *     a newborn gets ST_NL_HFAST around where it is, and every cell within
 *     rc + h_b + h_c of it joins the buffer (brute force, or a cell list).
 *  4. In: the buffer sorted by (row, entry), merged into the rows (repeats
 *     dropped).
 * And RR (below): when the validity test fails, the cells near their
 * allowance take fresh references, each with a search like a newborn's.
 * The result satisfies the list's invariant (every pair within rc + h_i +
 * h_j at the references, rows ascending; extra pairs allowed), so the forces
 * are the same bits as after a fresh build. Falls back to a rebuild
 * (returns 0) when many slots changed (the locality sort), a cell moved
 * beyond its allowance and RR cannot take it, or the garbage outgrew half
 * the live entries. O(n) to find the changes and check the allowances, plus
 * O(row) per changed pair. */

#define REPAIR_GONE 512 /* cells that left, beyond which a rebuild */
#define REPAIR_DRIFT 0.5 /* RR: how far a reference may move from the build's, CD */

/* Delete v from row r (ascending) if it is there: 1 if it was. */
/* The first entry of a[lo .. hi) (ascending) that is not below v. */
static inline int lower_bound(const int *a, int lo, int hi, int v) {
    while (lo < hi) {
        int mid = (lo + hi) >> 1;
        if (a[mid] < v) lo = mid + 1;
        else hi = mid;
    }
    return lo;
}

static int row_delete(st_nlist *nl, int r, int v) {
    int *a = nl->nbr, e = nl->stop[r], lo = lower_bound(a, nl->start[r], e, v);
    if (lo == e || a[lo] != v) return 0;
    memmove(a + lo, a + lo + 1, sizeof(int) * (size_t)(e - lo - 1));
    a[e - 1] = r; /* free room holds the row's own index (a cell) */
    nl->stop[r] = e - 1;
    return 1;
}

/* Merge the m entries v (any order) into row r (of nrows), repeats
 * dropped. When they do not fit its room, the rows after it that lie back
 * to back (each starting where the room of the one before ends: a block of
 * a build) move up into the room of the first of them that has enough,
 * within ST_NL_BORROW rows; else the row moves to the end of the array.
 * -1: out of memory. */
static int row_merge(st_nlist *nl, int r, int *v, int m, int nrows) {
    { /* the entries already in the row (ascending) left out: they need no room */
        const int *a = nl->nbr, b0 = nl->start[r], b1 = nl->stop[r];
        int k = 0;
        for (int q = 0; q < m; q++) {
            int lo = lower_bound(a, b0, b1, v[q]);
            if (lo == b1 || a[lo] != v[q]) v[k++] = v[q];
        }
        if (!(m = k)) return 0;
    }
    int c = nl->stop[r] - nl->start[r], *start = nl->start, *stop = nl->stop, *lim = nl->lim;
    if (c + m > lim[r] - start[r]) {
        const int need = stop[r] + m - lim[r];
        int t = r + 1;
        for (; t < nrows && t - r <= ST_NL_BORROW && start[t] == lim[t - 1]; t++)
            if (lim[t] - stop[t] >= need) break;
        if (t < nrows && t - r <= ST_NL_BORROW && start[t] == lim[t - 1]) { /* rows r + 1 .. t move up by need */
            int *a = nl->nbr;
            memmove(a + start[r + 1] + need, a + start[r + 1], sizeof(int) * (size_t)(stop[t] - start[r + 1]));
            for (int q = r + 1; q <= t; q++) {
                start[q] += need;
                stop[q] += need;
                lim[q] += q < t ? need : 0;
            }
            lim[r] += need;
        } else {
            long cap = c + m + ST_NL_SLACK, at = nl->len;
            if (at + cap + 8 > nl->ecap) {
                long nc = st_next_cap(nl->ecap, at + cap + 8, 4096);
                if (st_grow((void **)&nl->nbr, sizeof(int), nc)) return -1;
                nl->ecap = nc;
            }
            int *a = nl->nbr;
            memcpy(a + at, a + start[r], sizeof(int) * (size_t)c);
            for (long q = at + c; q < at + cap; q++) a[q] = r; /* free room: the row's own index */
            for (int q = start[r]; q < lim[r]; q++) a[q] = 0; /* garbage: a cell, as free room */
            nl->garbage += lim[r] - start[r];
            start[r] = (int)at;
            stop[r] = (int)at + c;
            lim[r] = (int)(at + cap);
            nl->len = at + cap;
        }
    }
    int *a = nl->nbr;
    long e = stop[r];
    for (int q = 0; q < m; q++) a[e++] = v[q];
    stop[r] = (int)sort_row(a, start[r], e); /* (repeats dropped leave cells in the free room) */
    return 0;
}

static int cmp_pair(const void *x, const void *y) {
    const int *p = x, *q = y;
    if (p[0] != q[0]) return p[0] < q[0] ? -1 : 1;
    return (p[1] > q[1]) - (p[1] < q[1]);
}

/* Runs the statements for every cell a in the 27 bins around bin b (bins
 * made by st_nlist_bins), or for every cell a < n without bins. */
#define FOR_NEAR(nl, use_bins, b, n, ...)                                                                   \
    do {                                                                                                    \
        int around_b_[27], m_ = 1;                                                                          \
        if (use_bins) {                                                                                     \
            int bb_ = (b);                                                                                  \
            int cx_, cy_, cz_;                                                                              \
            bin_coords((nl), bb_, &cx_, &cy_, &cz_);                                                        \
            m_ = around((nl), cx_, cy_, cz_, 1, around_b_);                                                 \
        }                                                                                                   \
        for (int q_ = 0; q_ < m_; q_++) {                                                                   \
            int e0_ = (use_bins) ? (nl)->bin_start[around_b_[q_]] : 0;                                      \
            int e1_ = (use_bins) ? (nl)->bin_start[around_b_[q_] + 1] : (n);                                \
            for (int ee_ = e0_; ee_ < e1_; ee_++) {                                                         \
                int a = (use_bins) ? (nl)->bin_cells[ee_] : ee_;                                            \
                __VA_ARGS__                                                                                 \
            }                                                                                               \
        }                                                                                                   \
    } while (0)

/* The bin of position r in the last st_nlist_bins (its formula). */
static int bin_at(const st_nlist *nl, const double *r) {
    double fx = r[0] * nl->bibx, fy = r[1] * nl->biby, fz = (r[2] - nl->bzmin) * nl->bibz;
    int bx = fx > 0 ? (fx < nl->nbx ? (int)fx : nl->nbx - 1) : 0;
    int by = fy > 0 ? (fy < nl->nby ? (int)fy : nl->nby - 1) : 0;
    int bz = fz > 0 ? (fz < nl->nbz ? (int)fz : nl->nbz - 1) : 0;
    return bin_index(nl, bx, by, bz);
}

/* Runs the statements for every cell a (its slot now) in the build's cell
 * list within `reach` bins of position r, and for every cell born since. */
#define FOR_NEAR_PB(nl, r, reach, ...)                                                                      \
    do {                                                                                                    \
        int nbs_[125], b_ = bin_at((nl), (r));                                                              \
        int cx_, cy_, cz_;                                                                                  \
        bin_coords((nl), b_, &cx_, &cy_, &cz_);                                                             \
        int m_ = around((nl), cx_, cy_, cz_, (reach), nbs_);                                                \
        for (int q_ = 0; q_ < m_; q_++)                                                                     \
            for (int ee_ = (nl)->bin_start[nbs_[q_]]; ee_ < (nl)->bin_start[nbs_[q_] + 1]; ee_++) {         \
                int a = (nl)->hslot[(nl)->bin_cells[ee_]];                                                  \
                if (a >= 0) { __VA_ARGS__ }                                                                 \
            }                                                                                               \
        for (int ee_ = 0; ee_ < (nl)->nxh; ee_++) {                                                         \
            int a = (nl)->hslot[(nl)->xh[ee_]];                                                             \
            if (a >= 0) { __VA_ARGS__ }                                                                     \
        }                                                                                                   \
    } while (0)

/* RR (re-referencing). When the validity test fails, the few cells near
 * their allowance (excess above -REPAIR_TAU) take their positions now as
 * references, with at least skin/2 as allowance, and a search of their own
 * like a newborn's; every other cell's excess is then at most -REPAIR_TAU,
 * so the list is valid again without a rebuild. The list's invariant holds
 * for the new references (every pair within rc + h_i + h_j listed); the
 * cells' old pairs stay in the rows as extra candidates (the kernel decides
 * by distance), so the forces are the same bits. A rebuild instead when
 * more than ST_NL_RR cells qualify, when one is a newborn, when a
 * reference would move more than REPAIR_DRIFT from where the cell sits in
 * the build's cell list (whose searches then miss nothing), or without
 * that cell list. Over a 100 x 100 CD tissue one list lives ~3x as many
 * steps (docs/performance.md, tenth pass). */

/* The new allowance of a re-referenced cell k. */
static double rr_allowance(const st_nlist *nl, int k) {
    double hm = 0.5 * nl->skin;
    return nl->h[k] > hm ? nl->h[k] : hm;
}

/* How far beyond rc + h_i + h_j a build may list a pair (its scan's
 * margin for the single-precision rounding, doubled): the repairs search
 * that much farther for the rows that hold a cell. */
static double list_margin(const st_nlist *nl) { return 1e-4 + 2e-5 * nl->bp_big; }

/* RR's cells: the m slots rr (ascending) that the validity pass found
 * within REPAIR_TAU of their allowance; how many (all of them), or -1 when
 * a rebuild is needed instead. */
static int near_allowance(const st_sim *s, const double *pos, const int *rr, int m) {
    const st_nlist *nl = &s->nl;
    const double R = nl->rc + 2 * (ST_NL_HFAST > 0.5 * nl->skin ? ST_NL_HFAST : 0.5 * nl->skin);
    if (nl->no_reref || !nl->pb_ok || (int)ceil((R + 3 * REPAIR_DRIFT + list_margin(nl)) / nl->pb_rl) > 2) return -1;
    const double w = nl->w, d = nl->d, iw = 1.0 / w, id_ = 1.0 / d;
    for (int q = 0; q < m; q++) {
        int k = rr[q], hk = nl->shandle[k];
        if (hk >= nl->nhb) return -1; /* a newborn (not in the build's cell list) */
        const double *b = nl->bref + 3 * hk;
        double dx = st_min_image(pos[3 * k] - b[0], w, iw), dy = st_min_image(pos[3 * k + 1] - b[1], d, id_),
               dz = pos[3 * k + 2] - b[2];
        if (!(dx * dx + dy * dy + dz * dz <= REPAIR_DRIFT * REPAIR_DRIFT)) return -1;
    }
    return m;
}

/* The pairs (b, a) of a newborn or RR's cell b (its slot now) with every
 * cell a within rc + h_b + h_a of b's reference, into the pair buffer,
 * through the build's cell list: the cells' positions then (single
 * precision, bin order, as the build's scan reads them) within that bound
 * plus REPAIR_DRIFT (how far a reference may have moved since) and a
 * margin for the rounding, by the build's vectorised scan; then exactly, at
 * the references. The cells born since the build: exactly, one by one.
 * hmax: the largest allowance. -1: out of memory. */
static int search_new(st_nlist *nl, int b, int reach, double hmax, long *nx, const double *rold, double hold, int now) {
    const double *ref = nl->ref, *h = nl->h, *rb = ref + 3 * b;
    const double w = nl->w, d = nl->d, iw = 1.0 / w, id_ = 1.0 / d, rc = nl->rc;
    const float *bpx = (const float *)nl->bpos, *bpy = bpx + nl->bp_cap, *bpz = bpy + nl->bp_cap, *bph = bpz + nl->bp_cap;
    const double big = nl->bp_big > fabs(rb[2]) ? nl->bp_big : fabs(rb[2]);
    const float geo[8] = {(float)w, (float)d, (float)iw, (float)id_,
                          (float)(rc + h[b] + hmax + REPAIR_DRIFT + 1e-4 + 1e-5 * big), 0, 0, 0};
    int nbs[125], cx, cy, cz;
    bin_coords(nl, bin_at(nl, rb), &cx, &cy, &cz);
    const int m = around(nl, cx, cy, cz, reach, nbs);
    if (!scan) scan = scan_pick();
#define NEW_PAIR(a)                                                                                  \
    do {                                                                                             \
        double dx = st_min_image(ref[3 * (a)] - rb[0], w, iw), dy = st_min_image(ref[3 * (a) + 1] - rb[1], d, id_), \
               dz = ref[3 * (a) + 2] - rb[2], r = rc + h[b] + h[a];                                  \
        const double d2 = dx * dx + dy * dy + dz * dz;                                               \
        if (!rold) {                                                                                 \
            if (d2 < r * r && add_extra(nl, nx, b, (a))) return -1;                                  \
        } else { /* RR: the pair at the old reference (listed if a kept its own reference) */       \
            dx = st_min_image(ref[3 * (a)] - rold[0], w, iw), dy = st_min_image(ref[3 * (a) + 1] - rold[1], d, id_); \
            dz = ref[3 * (a) + 2] - rold[2];                                                         \
            const double o2 = dx * dx + dy * dy + dz * dz, ro = rc + hold + h[a];                     \
            const int kept = nl->rstep[a] != now;                                                    \
            if (d2 < r * r) {                                                                        \
                if (!(kept && o2 < (ro - 1e-9) * (ro - 1e-9)) && add_extra(nl, nx, b, (a))) return -1; \
            } else if (o2 < (ro + REPAIR_TAU) * (ro + REPAIR_TAU)) /* not needed any more */        \
                row_delete(nl, b < (a) ? b : (a), b < (a) ? (a) : b);                                \
        }                                                                                            \
    } while (0)
    for (int k = 0; k < m;) {
        int k1 = k + 1; /* a run of consecutive bins: one range of bin_cells */
        while (k1 < m && nbs[k1] == nbs[k1 - 1] + 1) k1++;
        const int lo = nl->bin_start[nbs[k]], e1 = nl->bin_start[nbs[k1 - 1] + 1];
        k = k1;
        if (lo == e1) continue;
        if (e1 - lo + 16 > nl->scap) {
            long c = st_next_cap(nl->scap, e1 - lo + 16, 1024);
            if (st_grow((void **)&nl->sbuf, sizeof(int), c)) return -1;
            nl->scap = c;
        }
        long c = scan(bpx, bpy, bpz, bph, nl->bin_cells, lo, e1, -1, (float)rb[0], (float)rb[1], (float)rb[2], geo,
                      nl->sbuf);
        for (long q = 0; q < c; q++) {
            int a = nl->hslot[nl->sbuf[q]];
            if (a >= 0 && a != b) NEW_PAIR(a);
        }
    }
    for (int e = 0; e < nl->nxh; e++) {
        int a = nl->hslot[nl->xh[e]];
        if (a >= 0 && a != b) NEW_PAIR(a);
    }
#undef NEW_PAIR
    return 0;
}

/* Valid for pos, possibly after the repair: 1; a rebuild is needed: 0. */
int st_nlist_update(st_sim *s, const double *pos) {
    st_nlist *nl = &s->nl;
    const int n = s->n, no = nl->n;
    if (no < 0 || nl->rc != s->rc || nl->skin <= 0 || nl->w != s->P->width || nl->d != s->P->depth) return 0;
    /* A list built without history gave every cell skin/2 (~15 % more
     * candidates than the allowances of moving and resting cells): rebuilt
     * once its cells have moved for ST_NL_LIFE steps, which the build then
     * judges them by. */
    if (nl->cold && s->steps - nl->bstep >= ST_NL_LIFE) return 0;
    const long long *id = s->id;
    static const int LIM = REPAIR_MAX;
    int cn[REPAIR_MAX], co[REPAIR_MAX], src[REPAIR_MAX], ncn = 0, nco = 0;
    int mn = n < no ? n : no;
    /* One pass over the cells in their old slots: the two largest excesses
     * (movement since the reference minus allowance; the list stays valid
     * while they sum below 0, as in st_nlist_valid) and (1.) the slots whose
     * cell changed, left out of the excesses. */
    int bad = 0;
    double e1 = -INFINITY, e2 = -INFINITY;
    chg_t ch = {cn, 0, LIM};
    int rr[ST_NL_RR], nrr = 0;
    chg_t near = {rr, 0, ST_NL_RR};
    excess_pass(nl, pos, id, mn, 1, &e1, &e2, &bad, &ch, &near);
    if (no == n && ch.n == 0 && (bad || e1 + e2 < 0)) return !bad; /* the same cells: st_nlist_valid */
    if (bad || ch.n > LIM) return 0;
    if (nl->no_repair || nl->garbage > (nl->len - nl->garbage) / 2) return 0;
    if (st_nlist_reserve(nl, n > no ? n : no)) return 0; /* before taking pointers into the arrays */
    if (!nl->rtmp && st_grow((void **)&nl->rtmp, sizeof(double), 5 * REPAIR_MAX + 4 * ST_NL_RR)) return 0; /* step 3, RR */
    /* 0. The test failed: the cells near their allowance get fresh
     * references instead of a rebuild (below: RR). */
    if (!(e1 + e2 < 0)) {
        if (near.n > near.cap || (nrr = near_allowance(s, pos, rr, near.n)) < 0) return 0;
        e1 = e2 = -REPAIR_TAU; /* every other unchanged cell's excess is at most that */
    }
    long long *rid = nl->ref_id;
    /* 1. Changed slots: new slots whose id is not the old one, and old ones. */
    ncn = nco = ch.n;
    memcpy(co, cn, sizeof(int) * (size_t)ch.n);
    for (int a = mn; a < n; a++) {
        if (ncn >= LIM) return 0;
        cn[ncn++] = a;
    }
    for (int a = mn; a < no; a++) {
        if (nco >= LIM) return 0;
        co[nco++] = a;
    }
    if (ncn == 0 && nco == 0 && nrr == 0) return 0; /* same cells: a cell moved too far */
    if (ncn + nrr > n / 4 + 8 || ncn + nrr > LIM) return 0; /* e.g. after the locality sort */
    int *map = nl->map; /* old slot -> new slot, -1: gone */
    for (int a = 0; a < no; a++) map[a] = a < n ? a : -1;
    for (int q = 0; q < nco; q++) map[co[q]] = -1;
    /* Match changed old slots to changed new slots by id (few of each). */
    for (int p = 0; p < ncn; p++) {
        int b = cn[p], found = -1;
        for (int q = 0; q < nco && found < 0; q++)
            if (rid[co[q]] == id[b]) found = co[q];
        src[p] = found;
        if (found >= 0) map[found] = b;
    }
    for (int q = 0; q < nrr; q++) { /* RR: in their own slots, a new reference each (src -2) */
        cn[ncn] = rr[q];
        src[ncn++] = -2;
    }
    double *ref = nl->ref, *h = nl->h, hfast = ST_NL_HFAST > 0.5 * nl->skin ? ST_NL_HFAST : 0.5 * nl->skin;
    const double w = nl->w, d = nl->d, iw = 1.0 / w, id_ = 1.0 / d, rc = nl->rc;
#define MIN_IMAGE(dx, dy)                  \
    do {                                   \
        dx = st_min_image(dx, w, iw);      \
        dy = st_min_image(dy, d, id_);     \
    } while (0)
    /* The changed cells' excesses join the others' (a newborn starts at its
     * reference: excess -hfast). */
    {
#define EXCESS(dx, dy, dz, hh)                                      \
    do {                                                            \
        MIN_IMAGE(dx, dy);                                          \
        double e_ = sqrt(dx * dx + dy * dy + dz * dz) - (hh);       \
        bad |= !(e_ == e_);                                         \
        top2(e_, &e1, &e2);                                         \
    } while (0)
        for (int p = 0; p < ncn; p++) {
            int b = cn[p], o = src[p];
            double dx = 0, dy = 0, dz = 0, hh = o == -2 ? rr_allowance(nl, b) : hfast;
            if (o >= 0) {
                dx = pos[3 * b] - ref[3 * o], dy = pos[3 * b + 1] - ref[3 * o + 1], dz = pos[3 * b + 2] - ref[3 * o + 2];
                hh = h[o];
            }
            EXCESS(dx, dy, dz, hh);
        }
#undef EXCESS
        if (bad || !(e1 + e2 < 0)) return 0;
    }
    /* From here on the list is being edited: any failure leaves it invalid. */
    nl->n = -1;
    /* 2a. Out: the rows of the changed old cells, emptied into the buffer
     * (old slots); the references of the cells that left, kept for 2b. */
    long nx = 0;
    double gone[3 * REPAIR_GONE];
    int ngone = 0;
    for (int q = 0; q < nco; q++) {
        int c = co[q];
        for (int k = nl->start[c]; k < nl->stop[c]; k++)
            if (add_extra(nl, &nx, c, nl->nbr[k])) return 0;
        for (int k = nl->start[c]; k < nl->lim[c]; k++) nl->nbr[k] = c < n ? c : 0; /* free room: cells (row_delete) */
        nl->stop[c] = nl->start[c];
        if (map[c] < 0) {
            if (ngone == REPAIR_GONE) return 0;
            memcpy(gone + 3 * ngone++, ref + 3 * c, 3 * sizeof(double));
        }
    }
    /* RR: the old references and allowances (for search_new's clean-up). */
    double *rold = nl->rtmp + 5 * REPAIR_MAX; /* past step 3's scratch (4 ncn doubles and ncn ints) */
    for (int q = 0; q < nrr; q++) {
        int k = rr[q];
        memcpy(rold + 4 * q, ref + 3 * k, 3 * sizeof(double));
        rold[4 * q + 3] = h[k];
    }
    /* 3. Moved cells keep their references and allowances; newborns start
     * here. (Through scratch: a cell may move into a slot another left.) */
    {
        double *tmp = nl->rtmp; /* repair scratch (bpos keeps the build's positions) */
        for (int p = 0; p < ncn; p++) {
            int o = src[p];
            tmp[3 * p] = o >= 0 ? ref[3 * o] : pos[3 * cn[p]];
            tmp[3 * p + 1] = o >= 0 ? ref[3 * o + 1] : pos[3 * cn[p] + 1];
            tmp[3 * p + 2] = o >= 0 ? ref[3 * o + 2] : pos[3 * cn[p] + 2];
        }
        double *th = tmp + 3 * ncn;
        for (int p = 0; p < ncn; p++) th[p] = src[p] >= 0 ? h[src[p]] : (src[p] == -2 ? rr_allowance(nl, cn[p]) : hfast);
        int *ts = (int *)(th + ncn);
        for (int p = 0; p < ncn; p++) ts[p] = src[p] >= 0 ? nl->rstep[src[p]] : (int)s->steps;
        for (int p = 0; p < ncn; p++) {
            int b = cn[p];
            nl->rstep[b] = ts[p];
            memcpy(ref + 3 * b, tmp + 3 * p, 3 * sizeof(double));
            h[b] = th[p];
            rid[b] = id[b];
        }
    }
    /* Rows of the new slots beyond the old ones start empty, with no room. */
    for (int b = no; b < n; b++) nl->start[b] = nl->stop[b] = nl->lim[b] = (int)nl->len;
    int nborn = 0;
    for (int p = 0; p < ncn; p++) nborn += src[p] == -1;
    nl->rerefs += nrr;
    nl->rerefd |= nrr > 0;
    /* The build's cell list follows the cells to their new slots: a moved
     * cell's handle goes along, one that left is -1, a newborn takes a new
     * handle (born since the build: searched by brute force). */
    int pb = nl->pb_ok && nl->nxh + nborn <= ST_NL_PB_EXTRA && nl->nh + nborn <= nl->hcap;
    nl->pb_ok = 0;
    if (pb) {
        int *th = nl->xstart; /* build scratch (cap + 1 ints) */
        for (int p = 0; p < ncn; p++) th[p] = src[p] >= 0 ? nl->shandle[src[p]] : (src[p] == -2 ? nl->shandle[cn[p]] : -1);
        for (int q = 0; q < nco; q++) nl->hslot[nl->shandle[co[q]]] = map[co[q]];
        for (int p = 0; p < ncn; p++) {
            int hh = th[p];
            if (hh < 0) {
                hh = nl->nh++;
                nl->xh[nl->nxh++] = hh;
            }
            nl->hslot[hh] = cn[p];
            nl->shandle[cn[p]] = hh;
        }
    }
    /* Every allowance is hslow, skin/2 or hfast (build and repair), so
     * R = rc + 2 hfast bounds every search radius (a larger R only adds
     * candidates). An unchanged slot keeps its reference, a moved cell took
     * its own along (old slot c: ref[map[c]]). Where brute force would cost
     * more, the searches go through the build's cell list (reach: bins of
     * rc + skin), or else a cell list of the new references. */
    const double R = rc + 2 * hfast;
    const int mo = n < no ? n : no;
    const double eps = list_margin(nl); /* a listed pair may lie up to eps beyond R */
    const int reach = pb ? (int)ceil(((nl->rerefd ? R + 3 * REPAIR_DRIFT : R) + eps) / nl->pb_rl) : 0;
    int use_bins = nl->bins_force || (long)(nco + nborn + nrr) * n > 32L * 4096, use_pb = use_bins && pb && reach <= 2;
    /* RR: a listed pair (a, c) was within R + eps of the references then;
     * each of them has since moved its reference by at most 2 REPAIR_DRIFT
     * (both stay within REPAIR_DRIFT of where they were at the build), so
     * rows holding c are searched within R + 4 REPAIR_DRIFT + eps, which the
     * build's cell list covers (near_allowance checks its reach) but a fresh
     * one of width R + eps does not. */
    const double RO = (nl->rerefd ? R + 4 * REPAIR_DRIFT : R) + eps;
    if (nl->rerefd && use_bins && !use_pb) return 0;
    if (use_bins && !use_pb) {
        if (st_nlist_bins(nl, s->P, ref, n, RO)) return 0;
        pb = 0;
    }
    nl->repairs_binned += use_bins && !use_pb;
    nl->repairs_pb += use_pb;
    /* 2b. The rows a < c of unchanged slots holding a changed old cell c: c
     * deleted there, the pair to the buffer (old slots). */
    for (int q = 0, g = 0; q < nco; q++) {
        int c = co[q];
        const double *rc3 = map[c] >= 0 ? ref + 3 * map[c] : gone + 3 * g++;
#define OUT_PAIR                                                                                                    \
    if (a < c && a < mo && map[a] == a) {                                                                           \
        double dx = ref[3 * a] - rc3[0], dy = ref[3 * a + 1] - rc3[1], dz = ref[3 * a + 2] - rc3[2];                \
        MIN_IMAGE(dx, dy);                                                                                          \
        if (dx * dx + dy * dy + dz * dz < RO * RO && row_delete(nl, a, c) && add_extra(nl, &nx, a, c)) return 0;   \
    }
        if (use_pb) FOR_NEAR_PB(nl, rc3, reach, OUT_PAIR);
        else FOR_NEAR(nl, use_bins, bin_at(nl, rc3), mo, OUT_PAIR);
#undef OUT_PAIR
    }
    {   /* mapped to the new slots; pairs with a cell that left dropped */
        long w2 = 0;
        for (long e = 0; e < nx; e++) {
            int u = map[nl->xbuf[2 * e]], v = map[nl->xbuf[2 * e + 1]];
            if (u < 0 || v < 0) continue;
            nl->xbuf[2 * w2] = u < v ? u : v;
            nl->xbuf[2 * w2 + 1] = u < v ? v : u;
            w2++;
        }
        nx = w2;
    }
    /* Newborns' pairs, against every cell (other newborns too; new slots);
     * and RR's, around their new references (their old pairs stay: extra
     * candidates, repeats dropped by the merge). */
    if (nborn + nrr)
        for (int p = 0; p < ncn; p++) {
            if (src[p] >= 0) continue;
            int b = cn[p];
            const double *rb = ref + 3 * b;
#define BORN_PAIR                                                                                  \
    if (a != b) {                                                                                  \
        double dx = ref[3 * a] - rb[0], dy = ref[3 * a + 1] - rb[1], dz = ref[3 * a + 2] - rb[2];  \
        MIN_IMAGE(dx, dy);                                                                         \
        double r = rc + h[b] + h[a];                                                               \
        if (dx * dx + dy * dy + dz * dz < r * r && add_extra(nl, &nx, b, a)) return 0;             \
    }
            if (pb && reach <= 2) { /* (vectorised: cheaper than brute force even on small tissues) */
                const int rq = p - (ncn - nrr); /* RR's are the last nrr of cn */
                if (search_new(nl, b, reach, hfast, &nx, src[p] == -2 ? rold + 4 * rq : NULL, src[p] == -2 ? rold[4 * rq + 3] : 0,
                               (int)s->steps))
                    return 0;
            } else
                FOR_NEAR(nl, use_bins, nl->cell_bin[b], n, BORN_PAIR);
#undef BORN_PAIR
        }
#undef MIN_IMAGE
    /* 4. In: by row, merged. */
    if (nx > 0) qsort(nl->xbuf, (size_t)nx, 2 * sizeof(int), cmp_pair); /* (xbuf is NULL until the first pair) */
    int *vb = nl->map; /* free here (cap ints): the entries of one row */
    for (long e = 0; e < nx;) {
        int r = nl->xbuf[2 * e], m = 0;
        for (; e < nx && nl->xbuf[2 * e] == r; e++)
            if (m == 0 || vb[m - 1] != nl->xbuf[2 * e + 1]) vb[m++] = nl->xbuf[2 * e + 1];
        if (row_merge(nl, r, vb, m, n > no ? n : no)) return 0;
    }
    nl->n = nl->hn = n;
    nl->repairs++;
    nl->version++; /* parallel: the threaded kernel's chunk spans are stale */
    /* The kernel's scratch: only the blocks whose rows grew (those merged
     * into, ascending in xbuf) can have outgrown it. */
    for (long e = 0, last = -1; e < nx; e++) {
        long b = nl->xbuf[2 * e] / ST_NL_BLOCK;
        if (b == last) continue;
        last = b;
        if (kernel_scratch_fit(nl, block_entries(nl, (int)b * ST_NL_BLOCK, n))) {
            nl->n = -1;
            return 0;
        }
    }
    nl->pb_ok = pb; /* the build's cell list, in the new slots */
    return 1;
}
