/* cache_probe: what the small tissue's lower cost per cell is made of.
 *
 * One process; the pair kernel alone (st_pairs_rows: pack, laws, scatter),
 * positions fixed, on a 10 x 10 CD base (one tile of a filled tissue, ~1 360
 * cells) and a 100 x 100 CD one (10 x 10 tiles out of phase, ~136 000), in
 * rounds. Every figure is in ns per row (cell) and per pair in range:
 *   base10            its rows back to back, 200 times: its data (~0.3 MB)
 *                     stay in the caches;
 *   L2 cold           each evaluation after writing 2 MiB elsewhere (its
 *                     data pushed out of L1 and L2, not out of L3);
 *   TLB cold          each after touching one line in each of 8 192 pages
 *                     (the page translations gone, 0.5 MiB of data);
 *   cold              each after writing 64 MiB elsewhere (data and
 *                     translations gone from every cache: all from DRAM);
 *   cold, X warm      the same, then X read once before the evaluation: the
 *                     list (entries, row starts and ends), the positions, or
 *                     the forces; what X costs when it comes from DRAM;
 *   window            the rows of base100's cells in 0 <= x, y < 10 (as many
 *                     cells as base10, in runs of consecutive rows), 200 times:
 *                     data that fit the caches, neighbours anywhere in the big
 *                     arrays (more pairs per row than base10: a subset of a
 *                     half list, so compare per pair);
 *   rows              1 360 consecutive rows of base100, 200 times;
 *   rows x4, x16      4 or 16 different runs of 1 360 consecutive rows of
 *                     base100, in turn, 200 / 4 or 200 / 16 times: data from
 *                     L2 and L3 (0.6 or 2.5 MB of list, ~1.3 or ~5 MB in
 *                     all) but more distinct rows than the branch predictor
 *                     holds. Against "L2 cold" (base10's data from L3, its
 *                     rows the same every time): what base10 gains from its
 *                     row lengths repeating step after step (the loop exits
 *                     predicted);
 *   base100           all its rows.
 * docs/performance.md, *Seventh* and *Eighth pass*, has readings and what
 * they mean.
 *
 *   build/bench/cache_probe SNAPSHOT [ROUNDS]
 * SNAPSHOT: a filled 10 x 10 tissue (stratum run paper-fill --snapshot-out F). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <jansson.h>
#include "stratum/sim.h"
#include "internal.h"

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

static st_sim *base(json_t *snap, int k) {
    json_t *o = st_snapshot_tile(snap, k, 1, NULL);
    if (!o) return NULL;
    json_t *sc = json_object_get(o, "scene");
    json_object_set_new(sc, "hours", json_real(json_number_value(json_object_get(o, "t")) + 10));
    json_object_del(sc, "phases");
    st_error e = {0};
    st_sim *s = st_sim_from_snapshot(o, NULL, &e);
    json_decref(o);
    if (s && (st_sim_sort_cells(s) || st_sim_step(s, 4, NULL, &e))) {
        st_sim_free(s);
        return NULL;
    }
    return s;
}

#define JUNK ((long)64 << 20)
static unsigned char *junk;
static volatile long sink;

static void flush(long bytes, long stride) { /* a write every stride bytes */
    long acc = 0;
    for (long k = 0; k < bytes; k += stride) acc += ++junk[k];
    sink = acc;
}

static void touch(const void *p, long bytes) {
    const volatile unsigned char *c = p;
    long acc = 0;
    for (long k = 0; k < bytes; k += 64) acc += c[k];
    sink = acc;
}

static int cmp_dbl(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double median(double *v, int n) {
    qsort(v, (size_t)n, sizeof v[0], cmp_dbl);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

enum { REPS = 200, COLD = 50, MAXRUN = 4096 };
enum { WARM, L2COLD, TLBCOLD, COLD0, COLD_LIST, COLD_POS, COLD_F, WINDOW, ROWS, ROWS4, ROWS16, BIG, NF };
static const char *name[NF] = {"base10",         "L2 cold",          "TLB cold", "cold", "cold, list warm",
                               "cold, pos warm", "cold, forces warm", "window",   "rows", "rows x4",
                               "rows x16",       "base100"};

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: cache_probe SNAPSHOT [ROUNDS]\n");
        return 2;
    }
    int rounds = argc > 2 ? atoi(argv[2]) : 9;
    if (rounds < 1 || rounds > 64) rounds = 9;
    json_error_t je;
    json_t *snap = json_load_file(argv[1], 0, &je);
    if (!snap) {
        fprintf(stderr, "cache_probe: %s: %s\n", argv[1], je.text);
        return 1;
    }
    st_sim *a = base(snap, 1), *b = a ? base(snap, 10) : NULL;
    json_decref(snap);
    junk = calloc((size_t)JUNK, 1);
    double *fa = a ? calloc(3 * (size_t)a->n, sizeof(double)) : NULL;
    double *fb = b ? calloc(3 * (size_t)b->n, sizeof(double)) : NULL;
    if (!a || !b || !junk || !fa || !fb) {
        fprintf(stderr, "cache_probe: cannot build the bases from %s\n", argv[1]);
        return 1;
    }
    st_rhs(a, a->pos, fa); /* the lists, valid at these positions from now on */
    st_rhs(b, b->pos, fb);
    /* Inside the box: the far rows go without the minimum image, as in the step. */
    const int ina = !st_any_outside(a->pos, a->n, a->P->width, a->P->depth),
              inb = !st_any_outside(b->pos, b->n, b->P->width, b->P->depth);
    static int run[MAXRUN][2];
    int nrun = 0, nwin = 0;
    for (int i = 0; i < b->n && nrun < MAXRUN; i++) {
        if (!(b->pos[3 * i] < 10.0 && b->pos[3 * i + 1] < 10.0)) continue;
        nwin++;
        if (nrun && run[nrun - 1][1] == i) run[nrun - 1][1] = i + 1;
        else run[nrun][0] = i, run[nrun][1] = i + 1, nrun++;
    }
    const int c0 = b->n / 2, c1 = c0 + a->n;
    long pairs[NF] = {0}, rowsn[NF] = {0};
    static double t[NF][64];
    const st_nlist *nl = &a->nl;
    for (int q = 0; q < rounds; q++) {
        double t0 = now();
        for (int k = 0; k < REPS; k++) pairs[WARM] = st_pairs_rows(a, a->pos, fa, 0, a->n, ina);
        t[WARM][q] = (now() - t0) / REPS;
        for (int m = L2COLD; m <= COLD_F; m++) {
            double tc = 0;
            for (int k = 0; k < COLD; k++) {
                if (m == L2COLD) flush((long)2 << 20, 64);
                else if (m == TLBCOLD) flush((long)8192 * (4096 + 64), 4096 + 64); /* a line in each of 8192 pages */
                else flush(JUNK, 64);
                if (m == COLD_LIST) {
                    touch(nl->nbr, 4 * nl->len);
                    touch(nl->start, 4L * a->n);
                    touch(nl->stop, 4L * a->n);
                } else if (m == COLD_POS)
                    touch(a->pos, 24L * a->n);
                else if (m == COLD_F)
                    touch(fa, 24L * a->n);
                t0 = now();
                pairs[m] = st_pairs_rows(a, a->pos, fa, 0, a->n, ina);
                tc += now() - t0;
            }
            t[m][q] = tc / COLD;
        }
        t0 = now();
        for (int k = 0; k < REPS; k++) {
            pairs[WINDOW] = 0;
            for (int r = 0; r < nrun; r++) pairs[WINDOW] += st_pairs_rows(b, b->pos, fb, run[r][0], run[r][1], inb);
        }
        t[WINDOW][q] = (now() - t0) / REPS;
        t0 = now();
        for (int k = 0; k < REPS; k++) pairs[ROWS] = st_pairs_rows(b, b->pos, fb, c0, c1, inb);
        t[ROWS][q] = (now() - t0) / REPS;
        for (int m = ROWS4; m <= ROWS16; m++) {
            const int kr = m == ROWS4 ? 4 : 16;
            t0 = now();
            for (int k = 0; k < REPS / kr; k++) {
                pairs[m] = 0;
                for (int r = 0; r < kr; r++) {
                    const int s0 = b->n / 8 + r * (c1 - c0);
                    pairs[m] += st_pairs_rows(b, b->pos, fb, s0, s0 + (c1 - c0), inb);
                }
            }
            t[m][q] = (now() - t0) / (REPS / kr);
        }
        t0 = now();
        for (int k = 0; k < 2; k++) pairs[BIG] = st_pairs_rows(b, b->pos, fb, 0, b->n, inb);
        t[BIG][q] = (now() - t0) / 2;
    }
    for (int f = 0; f < NF; f++)
        rowsn[f] = f == WINDOW   ? nwin
                   : f == ROWS   ? c1 - c0
                   : f == ROWS4  ? 4 * (c1 - c0)
                   : f == ROWS16 ? 16 * (c1 - c0)
                   : f == BIG    ? b->n
                                 : a->n;
    printf("cache_probe: the pair kernel, medians of %d rounds (base10 %d cells, base100 %d; the window %d cells in %d "
           "runs)\n",
           rounds, a->n, b->n, nwin, nrun);
    printf("  %-18s %9s %9s %11s %9s\n", "", "ns/row", "ns/pair", "pairs/row", "x base10");
    double p0 = 0;
    for (int f = 0; f < NF; f++) {
        double m = median(t[f], rounds), pr = (double)pairs[f] / rowsn[f], pp = m / pairs[f] * 1e9;
        if (f == WARM) p0 = pp;
        printf("  %-18s %9.1f %9.3f %11.2f %8.3fx\n", name[f], m / rowsn[f] * 1e9, pp, pr, pp / p0);
    }
    printf("  (x base10: per pair; pairs: window %ld, rows %ld, base10 %ld)\n", pairs[WINDOW], pairs[ROWS], pairs[WARM]);
    free(fa);
    free(fb);
    free(junk);
    st_sim_free(a);
    st_sim_free(b);
    return 0;
}
