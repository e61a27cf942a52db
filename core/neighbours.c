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
#include <stdint.h>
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
    free(nl->map);
    free(nl->ref2);
    free(nl->start2);
    free(nl->flag);
    free(nl->nbr2);
    free(nl->xbuf);
    memset(nl, 0, sizeof *nl);
    nl->n = -1;
}

size_t st_nlist_memory(const st_nlist *nl) {
    return (size_t)nl->cap * (3 * 8 + 8 + 4 + 4 + 4 + 3 * 8) + (size_t)nl->ecap * 4 + (size_t)nl->bins_cap * 4 +
           (size_t)nl->kcap * ST_NL_KCOLS * 8 +
           (size_t)nl->rcap * (4 + 3 * 8 + 4 + 1) + (size_t)nl->ecap2 * 4 + (size_t)nl->xcap * 4;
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

/* ----- repair after events ----------------------------------------------------
 *
 * Sloughing (swap-remove) and division (append) change a few array slots
 * every few steps; rebuilding the whole list for them would cost more than
 * the force evaluations in between, and at 100 x 100 CD there are events in
 * every step. Instead the list is re-indexed: surviving pairs are mapped to
 * the cells' new slots, pairs with removed cells dropped, and a daughter born
 * since the build inherits its parent's reference position and candidates
 * (the parent, the parent's neighbours, and daughters of those). The result
 * is again a superset of every pair within rc + skin at the reference
 * positions, rows ascending: what the kernel needs, and the forces are the
 * same bits as after a fresh build. Falls back to a rebuild (returns 0) when
 * many slots changed, a new cell has no surviving parent, or a cell moved
 * more than skin/2. */

#define REPAIR_MAX 4096 /* changed slots beyond which a rebuild is cheaper */

static int repair_reserve(st_nlist *nl, long entries) {
    if (nl->cap > nl->rcap) {
        if (grow_((void **)&nl->map, sizeof(int), nl->cap) || grow_((void **)&nl->ref2, 3 * sizeof(double), nl->cap) ||
            grow_((void **)&nl->start2, sizeof(int), nl->cap + 1) || grow_((void **)&nl->flag, 1, nl->cap))
            return -1;
        nl->rcap = nl->cap;
    }
    if (entries > nl->ecap2) {
        long cap = nl->ecap2 ? nl->ecap2 : 4096;
        while (cap < entries) cap *= 2;
        if (grow_((void **)&nl->nbr2, sizeof(int), cap)) return -1;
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
    int cn[REPAIR_MAX], co[REPAIR_MAX], ncn = 0, nco = 0;
    int mn = n < no ? n : no;
    for (int a = 0; a < mn; a++)
        if (id[a] != rid[a]) {
            if (ncn >= REPAIR_MAX) return 0;
            cn[ncn++] = a;
            co[nco++] = a;
        }
    for (int a = mn; a < n; a++) {
        if (ncn >= REPAIR_MAX) return 0;
        cn[ncn++] = a;
    }
    for (int a = mn; a < no; a++) {
        if (nco >= REPAIR_MAX) return 0;
        co[nco++] = a;
    }
    if (ncn > n / 4 + 8) return 0; /* e.g. after the locality sort */
    if (nl->cap < n + 1 && st_nlist_reserve(nl, n)) return 0;
    if (repair_reserve(nl, 0)) return 0;
    int *map = nl->map;
    for (int a = 0; a < no; a++) map[a] = a < n ? a : -1;
    /* Match changed old slots to changed new slots by id (few of each). */
    int born[REPAIR_MAX], bpar[REPAIR_MAX], nborn = 0; /* new slot, parent's old slot */
    for (int q = 0; q < nco; q++) map[co[q]] = -1;
    for (int p = 0; p < ncn; p++) {
        int b = cn[p], found = -1;
        for (int q = 0; q < nco && found < 0; q++)
            if (rid[co[q]] == id[b]) found = co[q];
        if (found >= 0) map[found] = b;
        else born[nborn++] = b;
    }
    /* A born cell's parent: its sibling, which must be a surviving old cell. */
    for (int k = 0; k < nborn; k++) {
        int pn = s->sib[born[k]], pa = -1;
        if (pn < 0 || pn >= n) return 0;
        if (pn < no && map[pn] == pn) pa = pn;
        else
            for (int q = 0; q < nco && pa < 0; q++)
                if (map[co[q]] == pn) pa = co[q];
        if (pa < 0) return 0;
        bpar[k] = pa;
    }
    /* New reference positions and the displacement check. */
    double *ref2 = nl->ref2;
    for (int a = 0; a < no; a++)
        if (map[a] >= 0) memcpy(ref2 + 3 * map[a], nl->ref + 3 * a, 3 * sizeof(double));
    for (int k = 0; k < nborn; k++) memcpy(ref2 + 3 * born[k], nl->ref + 3 * bpar[k], 3 * sizeof(double));
    {
        double w = nl->w, d = nl->d, hw = 0.5 * w, hd = 0.5 * d, lim2 = 0.25 * nl->skin * nl->skin;
        int bad = 0;
        for (int i = 0; i < n; i++) {
            double dx = pos[3 * i] - ref2[3 * i], dy = pos[3 * i + 1] - ref2[3 * i + 1], dz = pos[3 * i + 2] - ref2[3 * i + 2];
            dx = dx > hw ? dx - w : (dx < -hw ? dx + w : dx);
            dy = dy > hd ? dy - d : (dy < -hd ? dy + d : dy);
            bad |= !(dx * dx + dy * dy + dz * dz < lim2);
        }
        if (bad) return 0;
    }
    /* Parents' neighbourhoods (old slots), collected in one pass. */
    uint8_t *flag = nl->flag;
    memset(flag, 0, (size_t)no);
    for (int k = 0; k < nborn; k++) flag[bpar[k]] = 1;
    /* Count the new rows. */
    int *cnt = nl->start2;
    memset(cnt, 0, sizeof(int) * (size_t)(n + 1));
    const int *st = nl->start, *nb = nl->nbr;
    long npn = 0;
    for (int a = 0; a < no; a++) {
        int a2 = map[a];
        for (int k = st[a]; k < st[a + 1]; k++) {
            int j = nb[k], j2 = map[j];
            if (a2 >= 0 && j2 >= 0) cnt[a2 < j2 ? a2 : j2]++;
            npn += flag[a] | flag[j];
        }
    }
    /* Born cells' candidates (new slots, lo < hi): the parent, the parent's
     * surviving neighbours, and born cells whose parents are neighbours. */
    long need = 2 * (npn + nborn + (long)nborn * nborn) + 16;
    if (need > nl->xcap) {
        long cap = nl->xcap ? nl->xcap : 1024;
        while (cap < need) cap *= 2;
        if (grow_((void **)&nl->xbuf, sizeof(int), cap)) return 0;
        nl->xcap = cap;
    }
    int *extra = nl->xbuf;
    long nextra = 0;
#define ADD_PAIR(u_, v_)                                                                                               \
    do {                                                                                                               \
        int u = (u_), v = (v_);                                                                                        \
        extra[2 * nextra] = u < v ? u : v;                                                                             \
        extra[2 * nextra + 1] = u < v ? v : u;                                                                         \
        nextra++;                                                                                                      \
    } while (0)
    for (int k = 0; k < nborn; k++) ADD_PAIR(born[k], map[bpar[k]]);
    if (npn)
        for (int a = 0; a < no; a++)
            for (int k = st[a]; k < st[a + 1]; k++) {
                int j = nb[k];
                if (!(flag[a] | flag[j])) continue;
                for (int q = 0; q < nborn; q++) {
                    int other = bpar[q] == a ? j : (bpar[q] == j ? a : -1);
                    if (other >= 0 && map[other] >= 0) ADD_PAIR(born[q], map[other]);
                }
            }
    for (int q = 0; q < nborn; q++)
        for (int r = q + 1; r < nborn; r++) {
            int pq = bpar[q], pr = bpar[r], near = pq == pr;
            int lo = pq < pr ? pq : pr, hi = pq < pr ? pr : pq;
            for (int k = st[lo]; k < st[lo + 1] && !near; k++) near = nb[k] == hi;
            if (near) ADD_PAIR(born[q], born[r]);
        }
#undef ADD_PAIR
    for (long e = 0; e < nextra; e++) cnt[extra[2 * e]]++;
    /* Prefix sums into start2 (cnt aliases start2: shift). */
    long tot = 0;
    for (int r = 0; r < n; r++) {
        int c = cnt[r];
        cnt[r] = (int)tot;
        tot += c;
    }
    cnt[n] = (int)tot;
    if (repair_reserve(nl, tot + 8)) return 0;
    /* Fill, through a cursor per row (cell_bin is free between builds). */
    int *dst = nl->nbr2, *cur = nl->cell_bin; /* cell_bin is free between builds */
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
    for (long e = 0; e < nextra; e++) {
        int lo = extra[2 * e], hi = extra[2 * e + 1];
        dst[cur[lo]++] = hi;
    }
    /* Sort rows and drop duplicates (a born cell's candidate can come twice). */
    long w = 0;
    for (int r = 0; r < n; r++) {
        int b0 = cnt[r], b1 = cnt[r + 1];
        for (int q = b0 + 1; q < b1; q++) {
            int v = dst[q], t = q;
            while (t > b0 && dst[t - 1] > v) {
                dst[t] = dst[t - 1];
                t--;
            }
            dst[t] = v;
        }
        long w0 = w;
        for (int q = b0; q < b1; q++)
            if (w == w0 || dst[w - 1] != dst[q]) dst[w++] = dst[q];
        cnt[r] = (int)w0;
    }
    cnt[n] = (int)w;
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
    memcpy(nl->ref_id, s->id, sizeof(long long) * (size_t)n);
    nl->len = w;
    nl->n = n;
    nl->repairs++;
    /* Kernel scratch for the largest block. */
    long mb = 0;
    for (int i0 = 0; i0 < n; i0 += ST_NL_BLOCK) {
        int i1 = i0 + ST_NL_BLOCK < n ? i0 + ST_NL_BLOCK : n;
        long e = nl->start[i1] - nl->start[i0];
        if (e > mb) mb = e;
    }
    if (mb + 8 > nl->kcap) {
        long cap = nl->kcap ? nl->kcap : 256;
        while (cap < mb + 8) cap *= 2;
        if (grow_((void **)&nl->kbuf, ST_NL_KCOLS * sizeof(double), cap)) {
            nl->n = -1;
            return 0;
        }
        nl->kcap = cap;
    }
    return 1;
}
