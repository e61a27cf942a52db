/* neighbours.c -- the Verlet neighbour list behind st_rhs (see forces.c and
 * docs/performance.md).
 *
 * Every cell i has an allowance h_i fixed at the build: skin/2, or
 * ST_NL_HFAST for the cells of a dividing pair (they move fast while their
 * rest length grows). The list holds, for every cell i, the cells j > i
 * whose minimum-image distance at the build was below rc + h_i + h_j, in
 * ascending order of j (CSR layout: row i is nbr[start[i] .. start[i + 1])).
 * It stays valid while every cell is within h_i of its position at the build:
 * then every pair closer than rc now is in the list (triangle inequality on
 * the torus). The cells are checked to be the same cells in the same slots
 * (ids compared one by one), so sloughing, division, sorting and restores are
 * all noticed without hooks; sloughing and division are then repaired by
 * re-indexing (st_nlist_update) rather than a rebuild.
 *
 * Determinism: the list only decides which candidate pairs are examined. The
 * force kernel skips candidates beyond the cut-off and accumulates the rest
 * in (i ascending, j ascending) order, so the forces are a function of the
 * positions and the array order alone, never of when or how the list was
 * built: a snapshot restored mid-run builds its list at its first step and
 * goes on bit-identically. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"
#include "simd.h"


/* The next capacity for `need` items: 1.5x, 1.25x from 65536 up (the list
 * and the per-cell arrays are most of a large tissue's memory). */
static long next_cap(long cap, long need, long min) {
    if (cap == 0 && need > min) return need + need / 16; /* the first build: about what it needs */
    if (cap < min) cap = min;
    while (cap < need) cap += cap >= 65536 ? cap / 4 : cap / 2;
    return cap;
}

void st_nlist_free(st_nlist *nl) {
    free(nl->ref);
    free(nl->ref_id);
    free(nl->start);
    free(nl->nbr);
    free(nl->bin_start);
    free(nl->bin_cells);
    free(nl->cell_bin);
    free(nl->kbuf);
    free(nl->bpos);
    free(nl->map);
    free(nl->ref2);
    free(nl->start2);
    free(nl->flag);
    free(nl->nbr2);
    free(nl->xbuf);
    free(nl->xrow);
    free(nl->xstart);
    free(nl->h);
    free(nl->h2);
    free(nl->fe); /* parallel: the threaded kernel's buffers */
    free(nl->wbuf);
    memset(nl, 0, sizeof *nl);
    nl->n = -1;
}

size_t st_nlist_memory(const st_nlist *nl) {
    return (size_t)nl->cap * (3 * 8 + 8 + 4 + 4 + 4 + 3 * 8) + (size_t)nl->ecap * 4 + (size_t)nl->bins_cap * 4 +
           (size_t)nl->kcap * ST_NL_KCOLS * 8 +
           (size_t)nl->rcap * (4 + 3 * 8 + 4 + 1) + (size_t)nl->ecap2 * 4 + (size_t)nl->xcap * 4 +
           (size_t)nl->xrcap * 4 + (size_t)nl->cap * (8 + 4) + (size_t)nl->rcap * 8 +
           (size_t)nl->fecap * 8 + (size_t)nl->wcap * 8; /* parallel */
}

/* Valid for these positions? O(n), no allocation. A pair (i, j) missing
 * from the list was at least rc + h_i + h_j apart at the build and is now
 * closer by at most m_i + m_j (m: movement since the build); so the list
 * holds every pair within rc while the two largest excesses m_k - h_k sum
 * below 0 (not merely while every cell is within its own allowance). */
int st_nlist_valid(const st_sim *s, const double *pos) {
    const st_nlist *nl = &s->nl;
    if (nl->n != s->n || nl->rc != s->rc || nl->skin <= 0 || nl->w != s->P->width || nl->d != s->P->depth) return 0;
    double w = nl->w, d = nl->d, hw = 0.5 * w, hd = 0.5 * d;
    const double *ref = nl->ref, *h = nl->h;
    const long long *rid = nl->ref_id, *id = s->id;
    int n = s->n, bad = 0;
    double e1 = -INFINITY, e2 = -INFINITY; /* the two largest excesses */
    for (int i = 0; i < n; i++) {
        double dx = pos[3 * i] - ref[3 * i], dy = pos[3 * i + 1] - ref[3 * i + 1], dz = pos[3 * i + 2] - ref[3 * i + 2];
        dx = dx > hw ? dx - w : (dx < -hw ? dx + w : dx);
        dy = dy > hd ? dy - d : (dy < -hd ? dy + d : dy);
        double e = sqrt(dx * dx + dy * dy + dz * dz) - h[i];
        /* e != e: a NaN position forces a rebuild, whose binning clamps it,
         * and the guard rejects the step anyway. */
        bad |= (e != e) | (id[i] != rid[i]);
        if (e > e2) {
            e2 = e > e1 ? e1 : e;
            e1 = e > e1 ? e : e1;
        }
    }
    return !bad && e1 + e2 < 0;
}

/* Distinct bins within `reach` bins of (bx, by, bz), the own bin included
 * (periodic x, y), in ascending order of bin index. */
static int around(const st_nlist *nl, int bx, int by, int bz, int reach, int *out) {
    int m = 0;
    for (int dz = -reach; dz <= reach; dz++) {
        int z = bz + dz;
        if (z < 0 || z >= nl->nbz) continue;
        for (int dy = -reach; dy <= reach; dy++) {
            int y = ((by + dy) % nl->nby + nl->nby) % nl->nby;
            for (int dx = -reach; dx <= reach; dx++) {
                int x = ((bx + dx) % nl->nbx + nl->nbx) % nl->nbx;
                int b = (z * nl->nby + y) * nl->nbx + x, dup = 0;
                for (int k = 0; k < m; k++) dup |= out[k] == b;
                if (dup) continue;
                int q = m++;
                while (q > 0 && out[q - 1] > b) {
                    out[q] = out[q - 1];
                    q--;
                }
                out[q] = b;
            }
        }
    }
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

/* Sort row [b0, b1) of a and drop repeats; returns the new end. */
static long sort_row(int *a, long b0, long b1) {
    for (long q = b0 + 1; q < b1; q++) {
        int v = a[q];
        long r = q;
        while (r > b0 && a[r - 1] > v) {
            a[r] = a[r - 1];
            r--;
        }
        a[r] = v;
    }
    long w = b0;
    for (long q = b0; q < b1; q++)
        if (w == b0 || a[w - 1] != a[q]) a[w++] = a[q];
    return w;
}

static int kernel_scratch(st_nlist *nl, int n) {
    long mb = 0;
    for (int i0 = 0; i0 < n; i0 += ST_NL_BLOCK) {
        int i1 = i0 + ST_NL_BLOCK < n ? i0 + ST_NL_BLOCK : n;
        long e = nl->start[i1] - nl->start[i0];
        if (e > mb) mb = e;
    }
    if (mb + 8 > nl->kcap) {
        long cap = nl->kcap ? nl->kcap : 256;
        while (cap < mb + 8) cap *= 2;
        if (st_grow((void **)&nl->kbuf, ST_NL_KCOLS * sizeof(double), cap)) return -1;
        nl->kcap = cap;
    }
    return 0;
}

/* The bin geometry shared by the list and the locality sort (sort.c): bins at
 * least rl wide, x and y periodic, z planes at multiples of rl. */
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
    int nbx = (int)(p->width / rl), nby = (int)(p->depth / rl);
    if (nbx < 1) nbx = 1;
    if (nby < 1) nby = 1;
    int nbz = (int)((zmax - zmin) / rl) + 1;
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
    double ibx = nbx / p->width, iby = nby / p->depth, ibz = 1.0 / rl;
    for (int i = 0; i < n; i++) {
        double fx = pos[3 * i] * ibx, fy = pos[3 * i + 1] * iby, fz = (pos[3 * i + 2] - zmin) * ibz;
        int bx = fx > 0 ? (fx < nbx ? (int)fx : nbx - 1) : 0;
        int by = fy > 0 ? (fy < nby ? (int)fy : nby - 1) : 0;
        int bz = fz > 0 ? (fz < nbz ? (int)fz : nbz - 1) : 0;
        int b = (bz * nby + by) * nbx + bx;
        cb[i] = b;
        bs[b + 1]++;
    }
    for (long b = 0; b < nb; b++) bs[b + 1] += bs[b];
    for (int i = 0; i < n; i++) bc[bs[cb[i]]++] = i; /* stable: ascending index within a bin */
    for (long b = nb; b > 0; b--) bs[b] = bs[b - 1];
    bs[0] = 0;
    return 0;
}

int st_nlist_reserve(st_nlist *nl, int n) {
    if (n + 1 <= nl->cap) return 0;
    int cap = (int)next_cap(nl->cap, n + 1, 64);
    if (st_grow((void **)&nl->ref, 3 * sizeof(double), cap) || st_grow((void **)&nl->ref_id, sizeof(long long), cap) ||
        st_grow((void **)&nl->start, sizeof(int), cap + 1) || st_grow((void **)&nl->bin_cells, sizeof(int), cap) ||
        st_grow((void **)&nl->cell_bin, sizeof(int), cap) || st_grow((void **)&nl->bpos, 3 * sizeof(double), cap) ||
        st_grow((void **)&nl->h, sizeof(double), cap) || st_grow((void **)&nl->xstart, sizeof(int), cap + 1))
        return -1;
    nl->cap = cap;
    return 0;
}

/* The cells bc[lo .. e1) (bin order; positions bx, by, bz) within rl of
 * (xi, yi, zi), appended to out in that order; returns how many. geo: w, d,
 * w/2, d/2, rl^2. May write 8 entries beyond the count (the caller keeps room). */
typedef long (*scan_fn)(const double *, const double *, const double *, const int *, int, int, double, double, double,
                        const double *, int *);

static long scan_scalar(const double *restrict bx, const double *restrict by, const double *restrict bz,
                        const int *restrict bc, int lo, int e1, double xi, double yi, double zi,
                        const double *restrict geo, int *restrict out) {
    const double w = geo[0], d = geo[1], hw = geo[2], hd = geo[3], rl2 = geo[4];
    long len = 0;
    for (int jj = lo; jj < e1; jj++) {
        double dx = bx[jj] - xi, dy = by[jj] - yi, dz = bz[jj] - zi;
        dx = dx > hw ? dx - w : (dx < -hw ? dx + w : dx);
        dy = dy > hd ? dy - d : (dy < -hd ? dy + d : dy);
        out[len] = bc[jj]; /* branch-free append */
        len += dx * dx + dy * dy + dz * dz < rl2;
    }
    return len;
}

#if ST_HAVE_AVX512
/* scan_scalar 8 cells at a time (the same operations lane by lane, so the
 * same rows). */
ST_AVX512 static long scan_avx512(const double *restrict bx, const double *restrict by, const double *restrict bz,
                                  const int *restrict bc, int lo, int e1, double xi, double yi, double zi,
                                  const double *restrict geo, int *restrict out) {
    const st_box8 box = st_box8_set(geo[0], geo[1]);
    const __m512d rl2 = _mm512_set1_pd(geo[4]), vx = _mm512_set1_pd(xi), vy = _mm512_set1_pd(yi),
                  vz = _mm512_set1_pd(zi);
    long len = 0;
    for (int jj = lo; jj < e1; jj += 8) {
        __mmask8 live = st_live8(e1 - jj);
        __m512d dx, dy, dz, d2 = st_sep8(live, bx + jj, by + jj, bz + jj, vx, vy, vz, &box, &dx, &dy, &dz);
        __mmask8 in = live & _mm512_cmp_pd_mask(d2, rl2, _CMP_LT_OQ);
        __m256i j = _mm256_maskz_loadu_epi32(live, bc + jj);
        _mm256_storeu_si256((__m256i *)(out + len), _mm256_maskz_compress_epi32(in, j));
        len += __builtin_popcount(in);
    }
    return len;
}
#endif

static scan_fn scan_pick(void) {
#if ST_HAVE_AVX512
    if (st_avx512_usable()) return scan_avx512;
#endif
    return scan_scalar;
}

static scan_fn scan;

void st_nlist_use_scalar(int on) { scan = on ? scan_scalar : scan_pick(); }

/* Rebuild at pos. Returns 0, or -1 when out of memory (the list is then
 * invalid and the caller falls back to the plain cell list). Allocates only
 * when the population or the number of pairs outgrows the arrays. Fastest
 * when the cells are in bin order (sort.c): rows then come out sorted. */
int st_nlist_build(st_sim *s, const double *pos, double skin) {
    st_nlist *nl = &s->nl;
    const st_params *p = s->P;
    int n = s->n, old_n = nl->n;
    nl->n = -1;
    double rc = s->rc, rl = rc + skin, rl2 = rl * rl, w = p->width, d = p->depth, hw = 0.5 * w, hd = 0.5 * d;
    double hfast = ST_NL_HFAST > 0.5 * skin ? ST_NL_HFAST : 0.5 * skin;
    if (st_nlist_reserve(nl, n) || st_nlist_bins(nl, p, pos, n, rl)) return -1;
    const int nbx = nl->nbx, nby = nl->nby;
    const int *bs = nl->bin_start, *bc = nl->bin_cells;
    double *h = nl->h;
    /* Allowances: hfast for the cells of a dividing pair and for cells that
     * used more than half of their allowance since the last build (they are
     * moving fast: an extrusion, a release), skin/2 for the others. */
    for (int i = 0; i < n; i++) {
        int fast = s->sib[i] >= 0;
        if (!fast && i < old_n && nl->ref_id[i] == s->id[i]) {
            double dx = pos[3 * i] - nl->ref[3 * i], dy = pos[3 * i + 1] - nl->ref[3 * i + 1],
                   dz = pos[3 * i + 2] - nl->ref[3 * i + 2], q = 0.5 * h[i];
            dx = dx > hw ? dx - w : (dx < -hw ? dx + w : dx);
            dy = dy > hd ? dy - d : (dy < -hd ? dy + d : dy);
            fast = dx * dx + dy * dy + dz * dz > q * q;
        }
        h[i] = fast ? hfast : 0.5 * skin;
    }
    /* Positions in bin order: the inner loops read them contiguously. */
    double *bpx = nl->bpos, *bpy = bpx + nl->cap, *bpz = bpy + nl->cap;
    for (int jj = 0; jj < n; jj++) {
        const double *q = pos + 3 * bc[jj];
        bpx[jj] = q[0];
        bpy[jj] = q[1];
        bpz[jj] = q[2];
    }
    const double geo[5] = {w, d, hw, hd, rl2};
    if (!scan) scan = scan_pick(); /* the same function every time: a benign race */

    /* Pairs with a fast cell beyond rl: searched two bins out (rc + 2 hfast
     * <= 2 rl), bucketed by their lower index. */
    long nx = 0;
    int around_b[125], m = 0, last_b = -1;
    for (int f = 0; f < n; f++) {
        if (h[f] == 0.5 * skin) continue;
        int b = nl->cell_bin[f];
        int mm = around(nl, b % nbx, (b / nbx) % nby, b / (nbx * nby), 2, around_b);
        double xf = pos[3 * f], yf = pos[3 * f + 1], zf = pos[3 * f + 2];
        for (int k = 0; k < mm; k++)
            for (int jj = bs[around_b[k]]; jj < bs[around_b[k] + 1]; jj++) {
                int j = bc[jj];
                if (j == f) continue;
                double dx = bpx[jj] - xf, dy = bpy[jj] - yf, dz = bpz[jj] - zf;
                dx = dx > hw ? dx - w : (dx < -hw ? dx + w : dx);
                dy = dy > hd ? dy - d : (dy < -hd ? dy + d : dy);
                double r = rc + h[f] + h[j], d2 = dx * dx + dy * dy + dz * dz;
                if (d2 < r * r && !(d2 < rl2) && add_extra(nl, &nx, f, j)) return -1;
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

    /* Rows: j > i within rl, then the extra pairs; sorted, repeats dropped. */
    long len = 0;
    int *start = nl->start;
    for (int i = 0; i < n; i++) {
        start[i] = (int)len;
        int b = nl->cell_bin[i];
        if (b != last_b) { /* consecutive cells mostly share a bin (sort.c) */
            m = around(nl, b % nbx, (b / nbx) % nby, b / (nbx * nby), 1, around_b);
            last_b = b;
        }
        double xi = pos[3 * i], yi = pos[3 * i + 1], zi = pos[3 * i + 2];
        for (int k = 0; k < m; k++) {
            int e0 = bs[around_b[k]], e1 = bs[around_b[k] + 1];
            if (e0 == e1 || bc[e1 - 1] <= i) continue;
            /* bin_cells is ascending within a bin: skip to the first j > i. */
            int lo = e0, hi = e1;
            while (lo < hi) {
                int mid = (lo + hi) >> 1;
                if (bc[mid] <= i) lo = mid + 1;
                else hi = mid;
            }
            if (len + (e1 - lo) + 8 > nl->ecap) { /* + 8: scan may write 8 beyond */
                long cap = next_cap(nl->ecap, nl->ecap + 1, 4096);
                cap = next_cap(cap, len + (e1 - lo) + 8, 4096);
                if (st_grow((void **)&nl->nbr, sizeof(int), cap)) return -1;
                nl->ecap = cap;
            }
            len += scan(bpx, bpy, bpz, bc, lo, e1, xi, yi, zi, geo, nl->nbr + len);
        }
        int ne = xs[i + 1] - xs[i];
        if (len + ne > nl->ecap) {
            long cap = next_cap(nl->ecap, nl->ecap + 1, 4096);
            cap = next_cap(cap, len + ne, 4096);
            if (st_grow((void **)&nl->nbr, sizeof(int), cap)) return -1;
            nl->ecap = cap;
        }
        for (int q = xs[i]; q < xs[i + 1]; q++) nl->nbr[len++] = xrow[q];
        len = sort_row(nl->nbr, start[i], len);
    }
    start[n] = (int)len;
    nl->len = len;
    if (kernel_scratch(nl, n)) return -1;
    memcpy(nl->ref, pos, 3 * sizeof(double) * (size_t)n);
    memcpy(nl->ref_id, s->id, sizeof(long long) * (size_t)n);
    nl->rc = s->rc;
    nl->skin = skin;
    nl->w = w;
    nl->d = d;
    nl->n = n;
    nl->builds++;
    nl->version++; /* parallel: the threaded kernel's chunk spans are stale */
    return 0;
}

/* ----- repair after events ----------------------------------------------------
 *
 * Sloughing (swap-remove) and division (append) change a few array slots
 * every few steps; rebuilding the whole list for them would cost more than
 * the force evaluations in between, and in a 100 x 100 CD tissue there are
 * events in every step. Instead the list is re-indexed: surviving pairs are
 * mapped to the cells' new slots, pairs with removed cells dropped, and a cell
 * born since the build gets the allowance ST_NL_HFAST around its current
 * position and every cell within rc + h_b + h_c of it (a brute-force pass,
 * O(n) per newborn). The result again satisfies the list's invariant, so the
 * forces are the same bits as after a fresh build. Falls back to a rebuild
 * (returns 0) when many slots changed (the locality sort) or a cell moved
 * beyond its allowance. */

#define REPAIR_MAX 4096 /* changed slots beyond which a rebuild is cheaper */

static int repair_reserve(st_nlist *nl, long entries) {
    if (nl->cap > nl->rcap) {
        if (st_grow((void **)&nl->map, sizeof(int), nl->cap) || st_grow((void **)&nl->ref2, 3 * sizeof(double), nl->cap) ||
            st_grow((void **)&nl->start2, sizeof(int), nl->cap + 1) || st_grow((void **)&nl->h2, sizeof(double), nl->cap))
            return -1;
        nl->rcap = nl->cap;
    }
    if (entries > nl->ecap2) {
        long cap = next_cap(nl->ecap2, entries, 4096);
        if (st_grow((void **)&nl->nbr2, sizeof(int), cap)) return -1;
        nl->ecap2 = cap;
    }
    return 0;
}

/* Valid for pos, possibly after re-indexing: 1; a rebuild is needed: 0. */
int st_nlist_update(st_sim *s, const double *pos) {
    st_nlist *nl = &s->nl;
    const int n = s->n, no = nl->n;
    if (no < 0 || nl->rc != s->rc || nl->skin <= 0 || nl->w != s->P->width || nl->d != s->P->depth) return 0;
    if (no == n && st_nlist_valid(s, pos)) return 1;
    if (nl->no_repair) return 0;
    const long long *id = s->id, *rid = nl->ref_id;
    /* Changed slots: new slots whose id is not the old one, and old ones. */
    static const int LIM = REPAIR_MAX;
    int cn[REPAIR_MAX], co[REPAIR_MAX], ncn = 0, nco = 0;
    int mn = n < no ? n : no;
    for (int a = 0; a < mn; a++)
        if (id[a] != rid[a]) {
            if (ncn >= LIM) return 0;
            cn[ncn++] = a;
            co[nco++] = a;
        }
    for (int a = mn; a < n; a++) {
        if (ncn >= LIM) return 0;
        cn[ncn++] = a;
    }
    for (int a = mn; a < no; a++) {
        if (nco >= LIM) return 0;
        co[nco++] = a;
    }
    if (ncn == 0 && nco == 0) return 0; /* same cells: a cell moved too far */
    if (ncn > n / 4 + 8) return 0;      /* e.g. after the locality sort */
    if (st_nlist_reserve(nl, n) || repair_reserve(nl, 0)) return 0;
    int *map = nl->map;
    for (int a = 0; a < no; a++) map[a] = a < n ? a : -1;
    for (int q = 0; q < nco; q++) map[co[q]] = -1;
    /* Match changed old slots to changed new slots by id (few of each). */
    int born[REPAIR_MAX], nborn = 0;
    for (int p = 0; p < ncn; p++) {
        int b = cn[p], found = -1;
        for (int q = 0; q < nco && found < 0; q++)
            if (rid[co[q]] == id[b]) found = co[q];
        if (found >= 0) map[found] = b;
        else born[nborn++] = b;
    }
    /* New reference positions and allowances; newborns start here. */
    double *ref2 = nl->ref2, *h2 = nl->h2, hfast = ST_NL_HFAST > 0.5 * nl->skin ? ST_NL_HFAST : 0.5 * nl->skin;
    for (int a = 0; a < no; a++)
        if (map[a] >= 0) {
            memcpy(ref2 + 3 * map[a], nl->ref + 3 * a, 3 * sizeof(double));
            h2[map[a]] = nl->h[a];
        }
    for (int k = 0; k < nborn; k++) {
        memcpy(ref2 + 3 * born[k], pos + 3 * born[k], 3 * sizeof(double));
        h2[born[k]] = hfast;
    }
    double w = nl->w, d = nl->d, hw = 0.5 * w, hd = 0.5 * d, rc = nl->rc;
    {
        int bad = 0;
        for (int i = 0; i < n; i++) {
            double dx = pos[3 * i] - ref2[3 * i], dy = pos[3 * i + 1] - ref2[3 * i + 1], dz = pos[3 * i + 2] - ref2[3 * i + 2];
            dx = dx > hw ? dx - w : (dx < -hw ? dx + w : dx);
            dy = dy > hd ? dy - d : (dy < -hd ? dy + d : dy);
            bad |= !(dx * dx + dy * dy + dz * dz < h2[i] * h2[i]);
        }
        if (bad) return 0;
    }
    /* Newborns' pairs, against every cell (other newborns too): by brute
     * force for a few, else through a cell list of ref2 with bins at least
     * rc + hfast + max h wide (many newborns in a large tissue). Either way
     * the same pairs; their order does not matter (rows are sorted below). */
    long nx = 0;
    int use_bins = (long)nborn * n > 32L * 4096;
    double hmax = 0;
    if (use_bins) {
        for (int c = 0; c < n; c++) hmax = h2[c] > hmax ? h2[c] : hmax;
        use_bins = st_nlist_bins(nl, s->P, ref2, n, rc + hfast + hmax) == 0;
    }
    for (int k = 0; k < nborn; k++) {
        int b = born[k], around_b[27], m = 1;
        const double *rb = ref2 + 3 * b;
        if (use_bins) {
            int bb = nl->cell_bin[b];
            m = around(nl, bb % nl->nbx, (bb / nl->nbx) % nl->nby, bb / (nl->nbx * nl->nby), 1, around_b);
        }
        for (int q = 0; q < m; q++) {
            int c0 = use_bins ? nl->bin_start[around_b[q]] : 0, c1 = use_bins ? nl->bin_start[around_b[q] + 1] : n;
            for (int cc = c0; cc < c1; cc++) {
                int c = use_bins ? nl->bin_cells[cc] : cc;
                if (c == b) continue;
                double dx = ref2[3 * c] - rb[0], dy = ref2[3 * c + 1] - rb[1], dz = ref2[3 * c + 2] - rb[2];
                dx = dx > hw ? dx - w : (dx < -hw ? dx + w : dx);
                dy = dy > hd ? dy - d : (dy < -hd ? dy + d : dy);
                double r = rc + h2[b] + h2[c];
                if (dx * dx + dy * dy + dz * dz < r * r && add_extra(nl, &nx, b, c)) return 0;
            }
        }
    }
    /* Count the new rows. */
    int *cnt = nl->start2;
    memset(cnt, 0, sizeof(int) * (size_t)(n + 1));
    const int *st = nl->start, *nb = nl->nbr;
    for (int a = 0; a < no; a++) {
        int a2 = map[a];
        if (a2 < 0) continue;
        for (int k = st[a]; k < st[a + 1]; k++) {
            int j2 = map[nb[k]];
            if (j2 >= 0) cnt[a2 < j2 ? a2 : j2]++;
        }
    }
    const int *extra = nl->xbuf;
    for (long e = 0; e < nx; e++) cnt[extra[2 * e]]++;
    long tot = 0;
    for (int r = 0; r < n; r++) {
        int c = cnt[r];
        cnt[r] = (int)tot;
        tot += c;
    }
    cnt[n] = (int)tot;
    if (repair_reserve(nl, tot + 8)) return 0;
    /* Fill through a cursor per row (cell_bin is free between builds). */
    int *dst = nl->nbr2, *cur = nl->cell_bin;
    for (int r = 0; r < n; r++) cur[r] = cnt[r];
    for (int a = 0; a < no; a++) {
        int a2 = map[a];
        if (a2 < 0) continue;
        for (int k = st[a]; k < st[a + 1]; k++) {
            int j2 = map[nb[k]];
            if (j2 < 0) continue;
            if (a2 < j2) dst[cur[a2]++] = j2;
            else dst[cur[j2]++] = a2;
        }
    }
    for (long e = 0; e < nx; e++) dst[cur[extra[2 * e]]++] = extra[2 * e + 1];
    /* Sort rows, drop repeats (a newborn pair is found from both ends). */
    long wr = 0;
    for (int r = 0; r < n; r++) {
        long b0 = cnt[r], b1 = cnt[r + 1];
        long e = sort_row(dst, b0, b1);
        cnt[r] = (int)wr;
        if (wr != b0) memmove(dst + wr, dst + b0, sizeof(int) * (size_t)(e - b0));
        wr += e - b0;
    }
    cnt[n] = (int)wr;
    /* Swap in. */
    int *t1 = nl->nbr;
    nl->nbr = nl->nbr2;
    nl->nbr2 = t1;
    long t2 = nl->ecap;
    nl->ecap = nl->ecap2;
    nl->ecap2 = t2;
    int *t3 = nl->start;
    nl->start = nl->start2;
    nl->start2 = t3;
    double *t4 = nl->ref;
    nl->ref = nl->ref2;
    nl->ref2 = t4;
    double *t5 = nl->h;
    nl->h = nl->h2;
    nl->h2 = t5;
    /* The swapped-out buffers are sized by rcap, the swapped-in by cap: keep
     * them equal. */
    if (nl->rcap != nl->cap) {
        nl->n = -1;
        return 0;
    }
    memcpy(nl->ref_id, s->id, sizeof(long long) * (size_t)n);
    nl->len = wr;
    nl->n = n;
    nl->repairs++;
    nl->repairs_binned += use_bins;
    nl->version++; /* parallel: the threaded kernel's chunk spans are stale */
    if (kernel_scratch(nl, n)) {
        nl->n = -1;
        return 0;
    }
    return 1;
}
