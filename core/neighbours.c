/* neighbours.c -- the Verlet neighbour list behind st_rhs (see forces.c and
 * docs/performance.md).
 *
 * The list holds, for every cell i, the cells j > i whose minimum-image
 * distance was below rc + skin when it was built, in ascending order of j
 * (CSR layout: row i is nbr[start[i] .. start[i + 1])). It stays valid while
 * no cell has moved more than skin/2 from its position at the build (then
 * every pair closer than rc now is in the list, by the triangle inequality on
 * the torus) and the cells are the same cells in the same array slots (ids
 * compared one by one, so sloughing, division, re-sorting and restores all
 * invalidate it without any hook).
 *
 * Determinism: the list only decides which candidate pairs are examined. The
 * force kernel skips candidates beyond the cut-off and accumulates the rest
 * in (i ascending, j ascending) order, so the forces are a function of the
 * positions and the array order alone, never of when the list was built:
 * a snapshot restored mid-run rebuilds its list at its first step and goes
 * on bit-identically. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

static int grow_(void **p, size_t elem, long cap) {
    void *q = realloc(*p, elem * (size_t)cap);
    if (!q) return -1;
    *p = q;
    return 0;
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
    memset(nl, 0, sizeof *nl);
    nl->n = -1;
}

size_t st_nlist_memory(const st_nlist *nl) {
    return (size_t)nl->cap * (3 * 8 + 8 + 4 + 4 + 4 + 3 * 8) + (size_t)nl->ecap * 4 + (size_t)nl->bins_cap * 4 +
           (size_t)nl->kcap * ST_NL_KCOLS * 8;
}

/* Valid for these positions? O(n), no allocation. */
int st_nlist_valid(const st_sim *s, const double *pos) {
    const st_nlist *nl = &s->nl;
    if (nl->n != s->n || nl->rc != s->rc || nl->skin <= 0 || nl->w != s->P->width || nl->d != s->P->depth) return 0;
    double w = nl->w, d = nl->d, hw = 0.5 * w, hd = 0.5 * d;
    double lim2 = 0.25 * nl->skin * nl->skin;
    const double *ref = nl->ref;
    const long long *rid = nl->ref_id, *id = s->id;
    int n = s->n, bad = 0;
    for (int i = 0; i < n; i++) {
        double dx = pos[3 * i] - ref[3 * i], dy = pos[3 * i + 1] - ref[3 * i + 1], dz = pos[3 * i + 2] - ref[3 * i + 2];
        dx = dx > hw ? dx - w : (dx < -hw ? dx + w : dx);
        dy = dy > hd ? dy - d : (dy < -hd ? dy + d : dy);
        double d2 = dx * dx + dy * dy + dz * dz;
        /* !(d2 < lim2) also catches NaN positions: they force a rebuild, whose
         * binning clamps them, and the guard rejects the step anyway. */
        bad |= !(d2 < lim2) | (id[i] != rid[i]);
    }
    return !bad;
}

/* Distinct bins around (bx, by, bz), the own bin included (periodic x, y),
 * in ascending order of bin index. */
static int around(const st_nlist *nl, int bx, int by, int bz, int *out) {
    int m = 0;
    for (int dz = -1; dz <= 1; dz++) {
        int z = bz + dz;
        if (z < 0 || z >= nl->nbz) continue;
        for (int dy = -1; dy <= 1; dy++) {
            int y = (by + dy + nl->nby) % nl->nby;
            for (int dx = -1; dx <= 1; dx++) {
                int x = (bx + dx + nl->nbx) % nl->nbx;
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
        if (grow_((void **)&nl->bin_start, sizeof(int), cap)) return -1;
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
    int cap = nl->cap ? nl->cap : 64;
    while (cap < n + 1) cap *= 2;
    if (grow_((void **)&nl->ref, 3 * sizeof(double), cap) || grow_((void **)&nl->ref_id, sizeof(long long), cap) ||
        grow_((void **)&nl->start, sizeof(int), cap + 1) || grow_((void **)&nl->bin_cells, sizeof(int), cap) ||
        grow_((void **)&nl->cell_bin, sizeof(int), cap) || grow_((void **)&nl->bpos, 3 * sizeof(double), cap))
        return -1;
    nl->cap = cap;
    return 0;
}

/* Rebuild at pos. Returns 0, or -1 when out of memory (the list is then
 * invalid and the caller falls back to the plain cell list). Allocates only
 * when the population or the number of pairs outgrows the arrays. Fastest
 * when the cells are in bin order (sort.c): rows then come out sorted. */
int st_nlist_build(st_sim *s, const double *pos, double skin) {
    st_nlist *nl = &s->nl;
    const st_params *p = s->P;
    int n = s->n;
    nl->n = -1;
    double rl = s->rc + skin, rl2 = rl * rl, w = p->width, d = p->depth, hw = 0.5 * w, hd = 0.5 * d;
    if (st_nlist_reserve(nl, n) || st_nlist_bins(nl, p, pos, n, rl)) return -1;
    const int nbx = nl->nbx, nby = nl->nby, nbz = nl->nbz;
    const int *bs = nl->bin_start, *bc = nl->bin_cells;
    /* Positions in bin order: the inner loop reads them contiguously. */
    double *bp = nl->bpos;
    for (int jj = 0; jj < n; jj++) memcpy(bp + 3 * jj, pos + 3 * bc[jj], 3 * sizeof(double));
    /* Row lengths are unknown before the search: cells in bin order, rows
     * appended in cell order through a per-cell scratch start. */
    long len = 0;
    int around_b[27], m = 0, last_b = -1;
    int *start = nl->start;
    /* First pass in bin order writes rows into place by cell index: the
     * rows of cells are contiguous in index order, so visit cells by index. */
    for (int i = 0; i < n; i++) {
        start[i] = (int)len;
        int b = nl->cell_bin[i];
        if (b != last_b) { /* consecutive cells mostly share a bin (sort.c) */
            m = around(nl, b % nbx, (b / nbx) % nby, b / (nbx * nby), around_b);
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
            if (len + (e1 - lo) > nl->ecap) {
                long cap = nl->ecap ? 2 * nl->ecap : 4096;
                while (cap < len + (e1 - lo)) cap *= 2;
                if (grow_((void **)&nl->nbr, sizeof(int), cap)) return -1;
                nl->ecap = cap;
            }
            int *row = nl->nbr;
            for (int jj = lo; jj < e1; jj++) {
                int j = bc[jj];
                double dx = bp[3 * jj] - xi, dy = bp[3 * jj + 1] - yi, dz = bp[3 * jj + 2] - zi;
                dx = dx > hw ? dx - w : (dx < -hw ? dx + w : dx);
                dy = dy > hd ? dy - d : (dy < -hd ? dy + d : dy);
                row[len] = j; /* branch-free append */
                len += dx * dx + dy * dy + dz * dz < rl2;
            }
        }
        /* Sort the row (insertion: nearly sorted when cells are in bin order). */
        int *row = nl->nbr;
        for (long q = start[i] + 1; q < len; q++) {
            int v = row[q];
            long r = q;
            while (r > start[i] && row[r - 1] > v) {
                row[r] = row[r - 1];
                r--;
            }
            row[r] = v;
        }
    }
    start[n] = (int)len;
    nl->len = len;
    (void)nbz;

    /* Scratch of the kernel: the largest block of ST_NL_BLOCK rows. */
    long mb = 0;
    for (int i0 = 0; i0 < n; i0 += ST_NL_BLOCK) {
        int i1 = i0 + ST_NL_BLOCK < n ? i0 + ST_NL_BLOCK : n;
        long e = nl->start[i1] - nl->start[i0];
        if (e > mb) mb = e;
    }
    if (mb + 8 > nl->kcap) {
        long cap = nl->kcap ? nl->kcap : 256;
        while (cap < mb + 8) cap *= 2;
        if (grow_((void **)&nl->kbuf, ST_NL_KCOLS * sizeof(double), cap)) return -1;
        nl->kcap = cap;
    }

    memcpy(nl->ref, pos, 3 * sizeof(double) * (size_t)n);
    memcpy(nl->ref_id, s->id, sizeof(long long) * (size_t)n);
    nl->rc = s->rc;
    nl->skin = skin;
    nl->w = w;
    nl->d = d;
    nl->n = n;
    nl->builds++;
    return 0;
}
