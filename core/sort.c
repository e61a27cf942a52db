/* sort.c -- cells re-ordered by cell-list bin, for memory locality.
 *
 * Neighbours in space become neighbours in memory: the force kernel's
 * gathers hit cache lines already loaded, and the neighbour list comes out
 * (nearly) sorted, which makes its rebuild cheap. The order of the cells is
 * part of the state (force sums and random draws follow it), so the sort runs
 * at times fixed by the step count alone (every ST_SORT_EVERY steps, from
 * ST_SORT_MIN cells up; see st_sim_step_one): a snapshot stores the array
 * order and a restored run sorts at the same steps as one that never stopped.
 * Small scenes (hand-built tests) are never re-ordered. */
#include <string.h>

#include "internal.h"

/* Apply perm (new slot k holds old cell perm[k]) to an array of n elements of
 * size elem, through tmp (n * elem bytes). */
static void permute(void *a, size_t elem, int n, const int *perm, void *tmp) {
    char *src = a, *dst = tmp;
    for (int k = 0; k < n; k++) memcpy(dst + (size_t)k * elem, src + (size_t)perm[k] * elem, elem);
    memcpy(a, tmp, (size_t)n * elem);
}

int st_cells_sort(st_sim *s) {
    int n = s->n;
    st_nlist *nl = &s->nl;
    double rl = s->rc + (nl->skin_set > 0 ? nl->skin_set : ST_NL_SKIN);
    if (st_nlist_reserve(nl, n) || st_nlist_bins(nl, s->P, s->pos, n, rl)) return -1;
    const int *perm = nl->bin_cells; /* bin order, ascending index within a bin */
    int moved = 0;
    for (int k = 0; k < n && !moved; k++) moved = perm[k] != k;
    if (!moved) return 0;
    /* Scratch: pnew (3n doubles) is free between steps; cell_bin (n ints)
     * becomes the inverse permutation for the sibling links. */
    void *tmp = s->pnew;
    int *inv = nl->cell_bin;
    for (int k = 0; k < n; k++) inv[perm[k]] = k;
    permute(s->pos, 3 * sizeof(double), n, perm, tmp);
    permute(s->vel, 3 * sizeof(double), n, perm, tmp);
    permute(s->anchor, 2 * sizeof(double), n, perm, tmp);
    permute(s->age, sizeof(double), n, perm, tmp);
    permute(s->g1, sizeof(double), n, perm, tmp);
    permute(s->id, sizeof(long long), n, perm, tmp);
    permute(s->type, 1, n, perm, tmp);
    permute(s->attached, 1, n, perm, tmp);
    permute(s->sib, sizeof(int), n, perm, tmp);
    for (int k = 0; k < n; k++)
        if (s->sib[k] >= 0) s->sib[k] = inv[s->sib[k]];
    /* The list's references go along as the history its next build judges
     * the cells' movement by (neighbours.c); the list itself refers to the
     * old slots. */
    if (nl->hn == n) {
        permute(nl->ref, 3 * sizeof(double), n, perm, tmp);
        permute(nl->ref_id, sizeof(long long), n, perm, tmp);
        permute(nl->rstep, sizeof(int), n, perm, tmp);
    } else
        nl->hn = 0;
    nl->n = -1;
    return 0;
}
