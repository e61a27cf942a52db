/* sim.c -- the simulation life cycle and the event step.
 *
 * One event step of length dt, in this order (docs/model.md explains why):
 *   1. slough: cells with z > H are removed and counted as deaths;
 *   2. divide: proliferative cells whose age reached their cycle length;
 *   3. release dividing pairs whose age + dt reaches M (their daughter's
 *      height is recorded);
 *   4. detach cells from the membrane beyond the detachment distance;
 *   5. mechanics: the integrator proposes new positions into scratch; the
 *      guard checks them (finite, displacement below the threshold); only
 *      then are they committed and x, y wrapped;
 *   6. membrane projection with the jiggle (attaches cells);
 *   7. pinning of proliferative heights;
 *   8. ages and time advance; statistics are sampled; phases switch.
 * A failure anywhere leaves the state exactly as it was before the step: the
 * events' changes are undone from a checkpoint taken just before the first
 * event of the step (only steps with events pay for it). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"
#include "simd.h"

#define T_EPS 1e-9

static void set_phase(st_sim *s, int k) {
    if (s->P && s->P->dt != s->phases[k].p.dt) {
        s->t_dt0 = s->t;
        s->k_dt = 0;
    }
    s->phase = k;
    s->P = &s->phases[k].p;
    st_sim_derive(s);
}

/* What follows from the current phase's parameters: the pair cut-off and the
 * kernel's pair-law table (refitted only if its parameters changed). Every
 * change of s->P goes through here (set_phase, the snapshot restore). */
void st_sim_derive(st_sim *s) {
    s->rc = st_pair_cutoff(s->P);
    st_law_table_set(&s->law, s->P, s->rc);
}

/* The per-step passes' common cases, each one vectorised pass (ST_CLONES:
 * at the CPU's vector width); each returns whether the exact, scalar pass
 * has anything to do. */
ST_CLONES int st_any_outside(const double *restrict pos, int n, double w, double d) {
    int out = 0;
    for (int i = 0; i < n; i++) out |= (pos[3 * i] < 0) | (pos[3 * i] >= w) | (pos[3 * i + 1] < 0) | (pos[3 * i + 1] >= d);
    return out;
}

int st_pos_inside(const st_sim *s, const double *pos, double w, double d) {
    if (pos == s->inside_pos && s->steps == s->inside_steps && w == s->inside_w && d == s->inside_d) return 1;
    return !st_any_outside(pos, s->n, w, d);
}

ST_CLONES static int any_above(const double *restrict pos, int n, double h) {
    int any = 0;
    for (int i = 0; i < n; i++) any |= pos[3 * i + 2] > h;
    return any;
}

/* Any coordinate moved by more than c (or not finite)? */
ST_CLONES static int any_moved(const double *restrict a, const double *restrict b, long m, double c) {
    int bad = 0;
    for (long k = 0; k < m; k++) bad |= !(fabs(b[k] - a[k]) <= c);
    return bad;
}

/* How many of the n cells are proliferative and at the end of their cycle
 * (st_cycle_length's sum, in its order). */
ST_CLONES static int count_ready(const uint8_t *restrict type, const double *restrict age, const double *restrict g1,
                                 int n, double m, double sp, double g2) {
    int ready = 0;
    for (int i = 0; i < n; i++) ready += (type[i] == 0) & (age[i] >= m + g1[i] + sp + g2);
    return ready;
}

/* Where a common case fails somewhere (in a large tissue sloughing,
 * division, release and detachment happen in nearly every step), the exact
 * pass runs only over the chunks of st_scan_chunk(s) cells whose vectorised
 * check says it has work there, in the same order as over all cells. */

/* The first cell i >= i0 above h, or n (chunks of ch cells). */
static int next_above(const double *pos, int i0, int n, double h, int ch) {
    for (int c = i0; c < n; c += ch) {
        int m = n - c < ch ? n - c : ch;
        if (!any_above(pos + 3 * c, m, h)) continue;
        for (int i = c; i < c + m; i++)
            if (pos[3 * i + 2] > h) return i;
    }
    return n;
}

/* Any of the n bytes set? */
ST_CLONES int st_any_set(const uint8_t *restrict a, int n) {
    int any = 0;
    for (int i = 0; i < n; i++) any |= a[i];
    return any;
}

/* The positions among the n of the cells with a set byte in a (attached, say)
 * whose type's flag is set (t0 for type 0, t1 for the others), ascending,
 * into idx; returns how many (n <= ST_SCAN_CHUNK). Branch-free: the loop over
 * them that follows has one exit to predict, not a branch a cell (a large
 * tissue's pattern of them is not learnt; a small one's is). */
ST_CLONES int st_list_set(const uint8_t *restrict a, const uint8_t *restrict type, int t0, int t1, int n,
                          int *restrict idx) {
    int k = 0;
    for (int i = 0; i < n; i++) {
        idx[k] = i;
        const int ty = type[i] != 0; /* (t1 if ty else t0, as bits: a ?: here compiles to a branch) */
        k += (a[i] != 0) & ((t1 & ty) | (t0 & (ty ^ 1)));
    }
    return k;
}

/* Any daughter of a dividing pair (sib >= 0, type 1) among the n? */
ST_CLONES static int any_daughter(const int *restrict sib, const uint8_t *restrict type, int n) {
    int any = 0;
    for (int i = 0; i < n; i++) any |= (sib[i] >= 0) & (type[i] == 1);
    return any;
}

int st_next_daughter(const st_sim *s, int i0) {
    const int n = s->n, ch = st_scan_chunk(s);
    for (int c = i0; c < n; c += ch) {
        int m = n - c < ch ? n - c : ch;
        if (!any_daughter(s->sib + c, s->type + c, m)) continue;
        for (int i = c; i < c + m; i++)
            if (s->sib[i] >= 0 && s->type[i] == 1) return i;
    }
    return n;
}

/* Anchor mode: could an attached cell be at lim or beyond (st_anchor_vector's
 * image, and a margin over its rounding)? */
ST_CLONES static int any_detach(const uint8_t *restrict att, const double *restrict pos, const double *restrict anchor, int n,
                                double w, double d, double lim2) {
    int any = 0;
    for (int i = 0; i < n; i++) {
        double vx = anchor[2 * i] - pos[3 * i], vy = anchor[2 * i + 1] - pos[3 * i + 1], vz = -pos[3 * i + 2];
        vx = vx > 0.5 * w ? vx - w : (vx < -0.5 * w ? vx + w : vx);
        vy = vy > 0.5 * d ? vy - d : (vy < -0.5 * d ? vy + d : vy);
        any |= (att[i] != 0) & (vx * vx + vy * vy + vz * vz >= lim2);
    }
    return any;
}

/* One cell's x and y into [0, w) and [0, d). */
static inline void wrap_cell(double *r, double w, double d) {
    if (r[0] < 0 || r[0] >= w) {
        r[0] -= w * floor(r[0] / w);
        if (r[0] >= w) r[0] = 0; /* -tiny + w rounds to w */
    }
    if (r[1] < 0 || r[1] >= d) {
        r[1] -= d * floor(r[1] / d);
        if (r[1] >= d) r[1] = 0;
    }
}

void st_sim_wrap(st_sim *s, double *pos) {
    const double w = s->P->width, d = s->P->depth;
    const int n = s->n;
    if (!st_any_outside(pos, n, w, d)) return; /* the common case: nothing to wrap */
    for (int i = 0; i < n; i++) wrap_cell(pos + 3 * i, w, d);
}

static void ck_free(st_checkpoint *c);

st_sim *st_sim_calloc(void) {
    const size_t al = _Alignof(st_sim), size = (sizeof(st_sim) + al - 1) / al * al;
    st_sim *s = aligned_alloc(al, size);
    if (s) memset(s, 0, size);
    return s;
}

static st_sim *sim_alloc(void) {
    st_sim *s = st_sim_calloc();
    if (!s) return NULL;
    s->rng = gsl_rng_alloc(gsl_rng_mt19937);
    if (!s->rng) {
        free(s);
        return NULL;
    }
    return s;
}

void st_sim_free(st_sim *s) {
    if (!s) return;
    json_decref(s->scene);
    free(s->phases);
    free(s->pos);
    free(s->pnew);
    free(s->vel);
    free(s->work);
    free(s->age);
    free(s->g1);
    free(s->anchor);
    free(s->type);
    free(s->attached);
    free(s->sib);
    free(s->released);
    free(s->mlist);
    free(s->id);
    free(s->bin_start);
    free(s->bin_cells);
    free(s->cell_bin);
    st_nlist_free(&s->nl); /* perf: neighbour list (neighbours.c) */
    st_pool_free(s->pool); /* parallel: worker pool (threads.c) */
    if (s->rng) gsl_rng_free(s->rng);
    ck_free(&s->ck);
    if (s->integ_ws_free) s->integ_ws_free(s->integ_ws); /* numerics: integrator scratch */
    st_stats_free(s);
    free(s);
}

/* The field to name for phase q's limits.max_cells, into f: the last phase
 * up to q whose set names it, else the scene's top level. */
static void max_cells_field(const json_t *scene, int q, char *f, size_t fcap) {
    const json_t *phases = json_object_get(scene, "phases");
    for (int k = q < (int)json_array_size(phases) ? q : (int)json_array_size(phases) - 1; k >= 0; k--) {
        const json_t *set = json_object_get(json_array_get(phases, (size_t)k), "set");
        if (json_object_get(set, "limits.max_cells") || json_object_get(json_object_get(set, "limits"), "max_cells")) {
            snprintf(f, fcap, "phases[%d].set.limits.max_cells", k);
            return;
        }
    }
    snprintf(f, fcap, "limits.max_cells");
}

const char *st_host_bound(const st_sim *s) {
    return s->cells_cap > 0 && s->P->max_cells == s->cells_cap ? " (this host's bound: stratumd --max-cells)" : "";
}

st_status st_phases_cap_cells(const json_t *scene, st_phase *ph, int n, int cap, st_error *err) {
    if (cap <= 0) return ST_OK;
    for (int q = 0; q < n; q++) {
        if (ph[q].p.max_cells <= cap) continue;
        if (!ph[q].p.max_cells_given) { /* the default: lowered to the bound */
            ph[q].p.max_cells = cap;
            continue;
        }
        char f[96];
        max_cells_field(scene, q, f, sizeof f);
        return st_error_set(err, ST_ERR_INVALID, f,
                            "'%s' = %d is over this host's bound of %d cells per simulation (stratumd --max-cells)", f,
                            ph[q].p.max_cells, cap);
    }
    return ST_OK;
}

/* Scene + seed -> s->scene, s->phases. */
st_status st_sim_configure_(st_sim *s, json_t *scene, long long seed, st_error *err) {
    if (!json_is_object(scene)) return st_error_set(err, ST_ERR_INVALID, "scene", "the scene must be a JSON object");
    json_t *sc = json_deep_copy(scene);
    if (!sc) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
    if (seed >= 0) json_object_set_new(sc, "seed", json_integer(seed));
    st_phase *ph = NULL;
    int n = 0;
    st_status rc = st_phases_build(sc, &ph, &n, err);
    if (!rc) rc = st_phases_cap_cells(sc, ph, n, s->cells_cap, err);
    if (rc) {
        free(ph);
        json_decref(sc);
        return rc;
    }
    json_t *sd = json_object_get(sc, "seed");
    json_decref(s->scene);
    free(s->phases);
    s->scene = sc;
    s->phases = ph;
    s->nphases = n;
    s->seed = sd ? json_integer_value(sd) : 1;
    return ST_OK;
}

st_sim *st_sim_new(json_t *scene, long long seed, st_error *err) { return st_sim_new_capped(scene, seed, 0, err); }

st_sim *st_sim_new_capped(json_t *scene, long long seed, int max_cells, st_error *err) {
    st_sim *s = sim_alloc();
    if (!s) {
        st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
        return NULL;
    }
    s->cells_cap = max_cells > 0 ? max_cells : 0;
    if (st_sim_configure_(s, scene, seed, err)) goto fail;
    set_phase(s, 0);
    gsl_rng_set(s->rng, (unsigned long)s->seed);
    if (st_cells_init(s, json_object_get(s->scene, "cells"), err) || st_cells_density_check(s, err)) goto fail;
    if (st_stats_init(s)) {
        st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
        goto fail;
    }
    st_rhs(s, s->pos, s->vel);
    s->nevals = 0;
    if (st_stats_sample(s)) {
        st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
        goto fail;
    }
    return s;
fail:
    st_sim_free(s);
    return NULL;
}

/* ----- checkpoint: undo a failed step ------------------------------------------- */

static void ck_free(st_checkpoint *c) {
    free(c->rec);
    if (c->rng) gsl_rng_free(c->rng);
    memset(c, 0, sizeof *c);
}

/* Start this step's journal before its first event changes a cell; a no-op
 * once taken. */
static int ck_take(st_sim *s) {
    st_checkpoint *c = &s->ck;
    if (c->taken) return 0;
    if (!c->rng && !(c->rng = gsl_rng_alloc(gsl_rng_mt19937))) return -1;
    gsl_rng_memcpy(c->rng, s->rng);
    c->n = s->n;
    c->nrec = 0;
    c->next_id = s->next_id;
    c->deaths_interval = s->deaths_interval;
    c->deaths_total = s->deaths_total;
    c->births_total = s->births_total;
    c->taken = 1;
    return 0;
}

/* Slot i is about to change: journal it (slots the step appended need
 * nothing: the count is put back). After ck_take. -1: out of memory. */
static int ck_slot(st_sim *s, int i) {
    st_checkpoint *c = &s->ck;
    if (i < 0 || i >= c->n) return 0;
    if (c->nrec == c->reccap) {
        int cap = c->reccap ? 2 * c->reccap : 64;
        if (st_grow((void **)&c->rec, sizeof *c->rec, cap)) return -1;
        c->reccap = cap;
    }
    st_ck_rec *r = c->rec + c->nrec++;
    r->slot = i;
    r->sib = s->sib[i];
    r->type = s->type[i];
    r->attached = s->attached[i];
    r->id = s->id[i];
    memcpy(r->pos, s->pos + 3 * i, sizeof r->pos);
    memcpy(r->vel, s->vel + 3 * i, sizeof r->vel);
    memcpy(r->anchor, s->anchor + 2 * i, sizeof r->anchor);
    r->age = s->age[i];
    r->g1 = s->g1[i];
    return 0;
}

/* Put the cells back as they were before this step's events (the
 * velocities of the slots the events did not touch are those the failed
 * step's integrator evaluated, as in a failed step without events; every
 * integrator recomputes them before using them). */
static void ck_restore(st_sim *s) {
    st_checkpoint *c = &s->ck;
    if (!c->taken) return;
    for (int k = c->nrec - 1; k >= 0; k--) {
        const st_ck_rec *r = c->rec + k;
        int i = r->slot;
        s->sib[i] = r->sib;
        s->type[i] = r->type;
        s->attached[i] = r->attached;
        s->id[i] = r->id;
        memcpy(s->pos + 3 * i, r->pos, sizeof r->pos);
        memcpy(s->vel + 3 * i, r->vel, sizeof r->vel);
        memcpy(s->anchor + 2 * i, r->anchor, sizeof r->anchor);
        s->age[i] = r->age;
        s->g1[i] = r->g1;
    }
    s->n = c->n;
    gsl_rng_memcpy(s->rng, c->rng);
    s->next_id = c->next_id;
    s->deaths_interval = c->deaths_interval;
    s->deaths_total = c->deaths_total;
    s->births_total = c->births_total;
    c->nrec = 0;
    c->taken = 0;
}

/* ----- events ------------------------------------------------------------------ */

static int slough(st_sim *s) {
    const double h = s->P->slough_height;
    /* Slot i, once emptied, takes the last cell, which is tested in turn. */
    const int ch = st_scan_chunk(s);
    for (int i = next_above(s->pos, 0, s->n, h, ch); i < s->n; i = next_above(s->pos, i, s->n, h, ch)) {
        int last = s->n - 1; /* st_cells_remove: slot i, its partner's link, last's partner's link */
        if (ck_take(s) || ck_slot(s, i) || ck_slot(s, s->sib[i]) || (last != i && ck_slot(s, s->sib[last])))
            return -1;
        st_cells_remove(s, i);
        s->deaths_interval++;
        s->deaths_total++;
    }
    return 0;
}

/* Before anything of the step is applied: would its divisions, after its
 * sloughing, take the population past limits.max_cells? */
static st_status check_max_cells(st_sim *s, st_error *err) {
    const st_params *p = s->P;
    /* At most n cells stay and at most n divide: nothing to count below
     * half the limit. */
    if (2L * s->n <= p->max_cells) return ST_OK;
    double h = p->has_slough ? p->slough_height : INFINITY;
    long after = 0, ready = 0;
    for (int i = 0; i < s->n; i++) {
        if (s->pos[3 * i + 2] > h) continue;
        after++;
        if (s->type[i] == 0 && s->age[i] >= st_cycle_length(p, s->g1[i])) ready++;
    }
    if (!ready || after + ready <= p->max_cells) return ST_OK;
    return st_error_set(err, ST_ERR_MAX_CELLS, "limits.max_cells",
                        "at t = %.6g h (step %ld), %ld divisions would take %ld cells past limits.max_cells = %d%s; "
                        "the state is kept as it was before this step",
                        s->t, s->steps, ready, after, p->max_cells, st_host_bound(s));
}

static st_status divide(st_sim *s, st_error *err) {
    const st_params *p = s->P;
    int n0 = s->n;
    /* How many are ready in each chunk, in s->released (free until
     * release_pairs): one pass that reads the cells and writes a count per
     * chunk; each cell's own test again only in the chunks with some. */
    int *cnt = s->released, ready = 0;
    const int ch = st_scan_chunk(s);
    for (int c0 = 0, c = 0; c0 < n0; c0 += ch, c++)
        ready += cnt[c] = count_ready(s->type + c0, s->age + c0, s->g1 + c0, n0 - c0 < ch ? n0 - c0 : ch, p->m, p->s, p->g2);
    if (!ready) return ST_OK;
    if (ck_take(s)) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory at t = %g h", s->t);
    if (n0 + ready > s->cap) {
        if (st_cells_reserve(s, (int)st_next_cap(s->cap, n0 + ready, 64))) return st_error_set(err, ST_ERR_NOMEM, "", "out of memory at t = %g h", s->t);
        cnt = s->released; /* moved, its contents kept */
    }
    double ld = p->spring_length;
    for (int c0 = 0, c = 0; c0 < n0; c0 += ch, c++) {
        int c1 = n0 - c0 < ch ? n0 : c0 + ch;
        if (!cnt[c]) continue; /* none ready in this chunk */
        for (int i = c0; i < c1; i++) {
            /* (the test of count_ready; a division changes only its own cell's age and g1 and appends) */
            if (!((s->type[i] == 0) & (s->age[i] >= p->m + s->g1[i] + p->s + p->g2))) continue;
            /* journal: the parent, its old partner, and the slot the daughter
             * takes (one that sloughing emptied in this step) */
            if (ck_slot(s, i) || ck_slot(s, s->sib[i]) || ck_slot(s, s->n))
                return st_error_set(err, ST_ERR_NOMEM, "", "out of memory at t = %g h", s->t);
            if (s->sib[i] >= 0) { /* an unfinished pair (only with M longer than a cycle) */
                s->sib[s->sib[i]] = -1;
                s->sib[i] = -1;
            }
            int j = s->n++;
            const double *r = s->pos + 3 * i;
            double *q = s->pos + 3 * j;
            q[0] = r[0];
            q[1] = r[1];
            q[2] = (r[2] < 0 ? 0.0 : r[2]) + ld;
            memset(s->vel + 3 * j, 0, 3 * sizeof(double));
            s->type[j] = 1;
            s->age[j] = 0;
            s->g1[j] = 0;
            s->attached[j] = 0;
            s->anchor[2 * j] = q[0];
            s->anchor[2 * j + 1] = q[1];
            s->id[j] = s->next_id++;
            s->sib[i] = j;
            s->sib[j] = i;
            s->age[i] = 0;
            s->g1[i] = p->g1_base + p->g1_spread * gsl_rng_uniform(s->rng);
            s->births_total++;
        }
    }
    return ST_OK;
}

/* Pairs whose M phase ends within this step are released now (l = 1 for the
 * step); their daughters' heights are recorded at the step's end, when the
 * age has crossed M. */
static int release_pairs(st_sim *s, double dt) {
    double m = s->P->m;
    s->nreleased = 0;
    for (int i = st_next_daughter(s, 0); i < s->n; i = st_next_daughter(s, i + 1)) {
        int j = s->sib[i];
        if (s->age[i] + dt >= m - T_EPS) {
            if (ck_take(s) || ck_slot(s, i) || ck_slot(s, j)) return -1;
            s->sib[i] = -1;
            s->sib[j] = -1;
            s->released[s->nreleased++] = i;
        }
    }
    return 0;
}

static int detach(st_sim *s) {
    const st_params *p = s->P;
    double lim = p->detach;
    const int n = s->n, ch = st_scan_chunk(s);
    for (int c0 = 0; c0 < n; c0 += ch) {
        int c1 = n - c0 < ch ? n : c0 + ch;
        if (!st_any_set(s->attached + c0, c1 - c0)) continue; /* no attached cell here: no position read */
        if (p->membrane_mode == ST_MEMBRANE_ANCHOR &&
            !any_detach(s->attached + c0, s->pos + 3 * c0, s->anchor + 2 * c0, c1 - c0, p->width, p->depth,
                        lim * lim * (1 - 1e-12)))
            continue; /* the common case: every attached cell of the chunk well within lim */
        for (int i = c0; i < c1; i++) {
            if (!s->attached[i]) continue;
            const double *r = s->pos + 3 * i;
            double da;
            if (p->membrane_mode == ST_MEMBRANE_ANCHOR) {
                double v[3];
                da = st_anchor_vector(s, r, i, v);
            } else {
                da = r[2];
            }
            if (da >= lim) {
                if (ck_take(s) || ck_slot(s, i)) return -1;
                s->attached[i] = 0;
            }
        }
    }
    return 0;
}

/* The cells of the n at or below the membrane (z <= 0), branch-free, as
 * st_list_set. */
ST_CLONES static int list_at_membrane(const double *restrict pos, int n, int *restrict idx) {
    int k = 0;
    for (int i = 0; i < n; i++) {
        idx[k] = i;
        k += pos[3 * i + 2] <= 0;
    }
    return k;
}

/* With pin, the proliferative cells (type 0) put back to their old heights
 * (a select, the same bits as a branch). */
ST_CLONES static void pin_z(double *restrict pos, const double *restrict old, const uint8_t *restrict type, int n) {
    for (int i = 0; i < n; i++) { /* as bits: a ?: on doubles compiles to a branch, unpredictable here */
        uint64_t a, b, m = -(uint64_t)(type[i] == 0);
        memcpy(&a, old + 3 * i + 2, 8);
        memcpy(&b, pos + 3 * i + 2, 8);
        b = (a & m) | (b & ~m);
        memcpy(pos + 3 * i + 2, &b, 8);
    }
}

ST_CLONES static void add_dt(double *restrict age, int n, double dt) {
    for (int i = 0; i < n; i++) age[i] += dt;
}

/* y = x + dt v; returns whether a coordinate moved by more than c (or is
 * not finite): the guard's common-case test (any_moved) in the same pass, on
 * the same values. */
ST_CLONES static int euler_pass(const double *restrict x, const double *restrict v, double *restrict y, long m, double dt,
                                double c) {
    int bad = 0;
    for (long k = 0; k < m; k++) {
        y[k] = x[k] + dt * v[k];
        bad |= !(fabs(y[k] - x[k]) <= c);
    }
    return bad;
}

/* The commit's work on the m cells c0 .. of the new positions y (old: their
 * positions before the step): the periodic wrap (st_sim_wrap), the membrane
 * projection (with the jiggle: the random draws in cell order), the pin of
 * proliferative cells to their old heights. Each touches only its own cell,
 * so taking them in turn over a chunk does what one pass per cell in that
 * order would. A branch per cell on whether it is at the membrane or
 * proliferative is not predicted on a large tissue (a small one's pattern is
 * learnt): the chunk's cells at the membrane are listed branch-free first,
 * and the pin is a select. Those cells become attached with their anchors
 * here, or (mlist) are listed for commit_apply. Returns how many it listed. */
static int commit_chunk(st_sim *s, double *y, const double *old, int c0, int m, int *mlist) {
    const st_params *p = s->P;
    const double w = p->width, d = p->depth;
    int idx[ST_SCAN_CHUNK], k = 0;
    if (st_any_outside(y, m, w, d))
        for (int i = 0; i < m; i++) wrap_cell(y + 3 * i, w, d);
    if (p->has_membrane) {
        k = list_at_membrane(y, m, idx);
        for (int q = 0; q < k; q++) {
            double *r = y + 3 * idx[q];
            const int i = c0 + idx[q];
            if (r[2] < 0) r[2] = p->jiggle * gsl_rng_uniform(s->rng);
            if (mlist) {
                mlist[q] = i;
            } else {
                s->attached[i] = 1;
                s->anchor[2 * i] = r[0];
                s->anchor[2 * i + 1] = r[1];
            }
        }
    }
    if (p->pin_prolif) pin_z(y, old, s->type + c0, m);
    return k;
}

/* The positions are wrapped (the membrane and the pin change only z):
 * st_pos_inside needs no pass over them until the next step or a change of
 * the box. */
static void inside_now(st_sim *s) {
    s->inside_pos = s->pos;
    s->inside_w = s->P->width;
    s->inside_d = s->P->depth;
}

/* After a step: commit_chunk over the cells, chunk by chunk, then the ages. */
static void commit_cells(st_sim *s, const double *old, double dt) {
    for (int c0 = 0; c0 < s->n; c0 += ST_SCAN_CHUNK) {
        const int m = s->n - c0 < ST_SCAN_CHUNK ? s->n - c0 : ST_SCAN_CHUNK;
        commit_chunk(s, s->pos + 3 * c0, old + 3 * c0, c0, m, NULL);
        add_dt(s->age + c0, m, dt);
    }
    inside_now(s);
}

/* Forward Euler's proposal pnew = pos + dt vel, with commit_chunk on each
 * chunk as it is made, while its cells are in L1: no pass reads the proposal
 * back, nor the old positions again (on a large tissue each was a stream
 * from DRAM). Beyond pnew it changes only the random state (the step's
 * journal takes it first, and puts it back if the guard refuses the step)
 * and s->mlist, the cells it put at the membrane, which commit_apply
 * attaches with their anchors, with the ages, once the guard has passed.
 * Returns the guard's common-case test on the raw proposal (the guard's
 * exact test recomputes that); -1: out of memory, nothing changed. */
int st_euler_propose(st_sim *s, double dt) {
    const int n = s->n;
    const double c = st_guard_c(s->P);
    if (s->P->has_membrane && ck_take(s)) return -1;
    int bad = 0, nm = 0;
    for (int c0 = 0; c0 < n; c0 += ST_SCAN_CHUNK) {
        const int m = n - c0 < ST_SCAN_CHUNK ? n - c0 : ST_SCAN_CHUNK;
        bad |= euler_pass(s->pos + 3 * c0, s->vel + 3 * c0, s->pnew + 3 * c0, 3L * m, dt, c);
        nm += commit_chunk(s, s->pnew + 3 * c0, s->pos + 3 * c0, c0, m, s->mlist + nm);
    }
    s->nmlist = nm;
    s->proposed_final = 1;
    return bad;
}

/* The rest of the commit after st_euler_propose (s->pos is its proposal). */
static void commit_apply(st_sim *s, double dt) {
    for (int q = 0; q < s->nmlist; q++) {
        const int i = s->mlist[q];
        s->attached[i] = 1;
        s->anchor[2 * i] = s->pos[3 * i];
        s->anchor[2 * i + 1] = s->pos[3 * i + 1];
    }
    add_dt(s->age, s->n, dt);
    inside_now(s);
}

/* The guard: every proposed position finite, no displacement over the limit. */
static st_status guard(st_sim *s, double dt, st_error *err) {
    /* An integrator that sub-steps keeps each sub-step within the threshold
     * itself (rejecting and shrinking): a fast cell may then move more over
     * the whole event step, and only a non-finite position is refused. */
    const int sub = st_integrators[s->P->integrator]->substeps;
    double lim2 = sub ? INFINITY : s->P->movement_threshold * s->P->movement_threshold, worst = 0;
    int wi = -1, bad = 1;
    /* The common case in one vectorised pass over the coordinates (forward
     * Euler's own pass makes it, moved_known): none moved by more than
     * lim / sqrt 3 (a non-finite proposal fails it too), so no cell by more
     * than lim. Else the exact test below. */
    if (!sub) {
        const double c = st_guard_c(s->P);
        bad = s->moved_known ? s->moved_bad : any_moved(s->pos, s->pnew, 3 * (long)s->n, c);
    }
    if (!bad) return ST_OK;
    for (int i = 0; i < s->n; i++) {
        const double *a = s->pos + 3 * i, *b = s->pnew + 3 * i;
        double raw[3];
        if (s->proposed_final) { /* st_euler_propose's raw proposal: euler_pass itself (the same clone, the same
                                  * operations, whatever the build's contraction of a * b + c) */
            euler_pass(a, s->vel + 3 * i, raw, 3, dt, 0);
            b = raw;
        }
        double dx = b[0] - a[0], dy = b[1] - a[1], dz = b[2] - a[2];
        double d2 = dx * dx + dy * dy + dz * dz;
        if (!(d2 <= lim2) || !isfinite(b[0]) || !isfinite(b[1]) || !isfinite(b[2])) {
            if (!isfinite(d2) || !isfinite(b[0] + b[1] + b[2])) {
                wi = i;
                worst = INFINITY;
                break;
            }
            if (d2 > worst) {
                worst = d2;
                wi = i;
            }
        }
    }
    if (wi < 0) return ST_OK;
    double lam = st_lambda_max(s, s->pos);
    double disp = sqrt(worst);
    const double sd = isfinite(disp) && disp > 0 ? dt * 0.5 * s->P->movement_threshold / disp : dt / 10;
    double sug = sd;
    /* numerics: forward Euler is stable for dt < 2/rho(J) and the Gershgorin bound lam >= rho(J)
     * (J is symmetric for the pair and membrane forces), so 1.9/lam is a safe suggestion; but a
     * clamped pair (d ~ 1e-9) puts |g|/d ~ 1e11 into the bound, and then the displacement's rule
     * alone is the suggestion. */
    if (lam > 0 && 1.9 / lam < sug) sug = 1.9 / lam;
    if (sug < ST_DT_MIN) sug = sd;
    char tip[160];
    if (sub)
        snprintf(tip, sizeof tip, "the integrator's sub-steps did not stop it: try a smaller integrator.tol");
    else if (sug >= ST_DT_MIN)
        snprintf(tip, sizeof tip, "try integrator.dt <= %.3g or an adaptive or implicit integrator", sug);
    else
        snprintf(tip, sizeof tip, "no integrator.dt (>= %g h) is small enough: use an adaptive or implicit integrator",
                 ST_DT_MIN);
    if (isfinite(disp))
        return st_error_set(err, ST_ERR_UNSTABLE, "integrator.dt",
                            "unstable at t = %.6g h (step %ld): cell %lld would move %.4g CD in one step "
                            "(limits.movement_threshold = %g); dt*lambda_max = %.3g; %s",
                            s->t, s->steps, s->id[wi], disp, s->P->movement_threshold, dt * lam, tip);
    return st_error_set(err, ST_ERR_UNSTABLE, "integrator.dt",
                        "unstable at t = %.6g h (step %ld): cell %lld got a non-finite position; "
                        "dt*lambda_max = %.3g; %s",
                        s->t, s->steps, s->id[wi], dt * lam, tip);
}

static int phase_end_reached(const st_sim *s) { return s->t >= s->phases[s->phase].t_end - T_EPS; }

st_status st_sim_step_one(st_sim *s, st_error *err) {
    const st_params *p = s->P;
    double dt = p->dt;
    st_status rc;
    if (st_sim_finished(s)) return ST_OK;
    if (p->has_cycle && (rc = check_max_cells(s, err))) return rc;
    /* perf (sort.c): cells re-ordered by bin at fixed step counts, for locality. */
    if (s->steps % ST_SORT_EVERY == 0 && s->n >= ST_SORT_MIN) st_cells_sort(s);
    s->ck.taken = 0;
    s->nreleased = 0;
    double integ_h = s->integ_h;
    long accepted = s->accepted, rejected = s->rejected, npairs = s->npairs, clamps = s->clamps, zero = s->zero_dist;
    if ((p->has_slough && slough(s)) || (p->has_cycle && divide(s, err)) || release_pairs(s, dt) ||
        (p->has_membrane && detach(s))) {
        ck_restore(s);
        return st_error_set(err, ST_ERR_NOMEM, "", "out of memory at t = %g h", s->t);
    }

    s->moved_known = 0;
    s->proposed_final = 0;
    rc = st_integrators[p->integrator]->step(s, dt, err);
    if (!rc) rc = guard(s, dt, err);
    if (rc) { /* undo the step's events: the state is exactly the one before the step, counters
               * included (the force evaluations it spent stay counted); the sub-steps the failed
               * event step rejected are told in the message instead */
        if (rc == ST_ERR_UNSTABLE && err && s->rejected > rejected) {
            size_t l = strlen(err->message);
            snprintf(err->message + l, sizeof err->message - l, " (%ld sub-step(s) rejected in this event step)",
                     s->rejected - rejected);
        }
        ck_restore(s);
        s->integ_h = integ_h;
        s->accepted = accepted;
        s->rejected = rejected;
        s->npairs = npairs;
        s->clamps = clamps;
        s->zero_dist = zero;
        s->nreleased = 0;
        return rc;
    }

    /* Commit: the old positions stay in pnew for the pin. */
    double *old = s->pos;
    s->pos = s->pnew;
    s->pnew = old;
    if (s->proposed_final)
        commit_apply(s, dt);
    else
        commit_cells(s, old, dt);
    s->inside_steps = s->steps + 1;
    for (int k = 0; k < s->nreleased; k++)
        if (st_stats_record_height(s, s->pos[3 * s->released[k] + 2]))
            return st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
    s->nreleased = 0;
    s->steps++;
    s->k_dt++;
    s->t = s->t_dt0 + (double)s->k_dt * dt;
    if (s->t >= s->next_sample - T_EPS && st_stats_sample(s))
        return st_error_set(err, ST_ERR_NOMEM, "", "out of memory");
    if (phase_end_reached(s) && s->phase + 1 < s->nphases) set_phase(s, s->phase + 1);
    return ST_OK;
}

st_status st_sim_step(st_sim *s, long nsteps, long *done, st_error *err) {
    long k = 0;
    st_status rc = ST_OK;
    for (; k < nsteps && !st_sim_finished(s); k++)
        if ((rc = st_sim_step_one(s, err))) break;
    if (done) *done = k;
    return rc;
}

st_status st_sim_run_until(st_sim *s, double t_end, st_error *err) {
    while (s->t < t_end - T_EPS && !st_sim_finished(s)) {
        st_status rc = st_sim_step_one(s, err);
        if (rc) return rc;
    }
    return ST_OK;
}

st_status st_sim_set(st_sim *s, json_t *overrides, st_error *err) {
    if (!json_is_object(overrides)) return st_error_set(err, ST_ERR_INVALID, "set", "'set' must be an object of {\"path\": value}");
    json_t *sc = json_deep_copy(s->scene);
    const char *k;
    json_t *v;
    json_object_foreach(overrides, k, v) {
        if (!strcmp(k, "cells") || !strncmp(k, "cells.", 6) || !strcmp(k, "seed")) {
            json_decref(sc);
            return st_error_set(err, ST_ERR_INVALID, k, "'%s' cannot change in a live simulation", k);
        }
        if (st_scene_override(sc, k, v, err)) {
            json_decref(sc);
            return err ? err->code : ST_ERR_INVALID;
        }
    }
    st_phase *ph = NULL;
    int n = 0;
    st_status rc = st_phases_build(sc, &ph, &n, err);
    if (!rc) rc = st_phases_cap_cells(sc, ph, n, s->cells_cap, err);
    if (rc) {
        free(ph);
        json_decref(sc);
        return rc;
    }
    if (ph[0].p.width != s->phases[0].p.width || ph[0].p.depth != s->phases[0].p.depth) {
        free(ph);
        json_decref(sc);
        return st_error_set(err, ST_ERR_INVALID, "domain", "the domain cannot change in a live simulation");
    }
    for (int q = 0; q < n; q++)
        if (ph[q].p.max_cells < s->n) {
            int mc = ph[q].p.max_cells;
            free(ph);
            json_decref(sc);
            return st_error_set(err, ST_ERR_INVALID, "limits.max_cells",
                                "'limits.max_cells' = %d is below the %d cells the simulation has now", mc, s->n);
        }
    int phase = s->phase;
    /* Re-locate the phase by time: phases ended before t stay ended. */
    while (phase >= n) phase--;
    double old_dt = s->P->dt;
    json_decref(s->scene);
    free(s->phases);
    s->scene = sc;
    s->phases = ph;
    s->nphases = n;
    s->P = NULL;
    set_phase(s, phase);
    if (s->P->dt != old_dt) {
        s->t_dt0 = s->t;
        s->k_dt = 0;
    }
    return ST_OK;
}

/* ----- accessors ------------------------------------------------------------- */

double st_sim_time(const st_sim *s) { return s->t; }
long st_sim_steps(const st_sim *s) { return s->steps; }
int st_sim_ncells(const st_sim *s) { return s->n; }
double st_sim_dt(const st_sim *s) { return s->P->dt; }
double st_sim_end_time(const st_sim *s) { return s->phases[s->nphases - 1].t_end; }
int st_sim_finished(const st_sim *s) { return s->t >= st_sim_end_time(s) - T_EPS; }
int st_sim_phase(const st_sim *s) { return s->phase; }
const char *st_sim_phase_name(const st_sim *s) { return s->phases[s->phase].name; }
long long st_sim_seed(const st_sim *s) { return s->seed; }
long st_sim_npairs(const st_sim *s) { return s->npairs; }

int st_sim_sort_cells(st_sim *s) { return st_cells_sort(s); }

void st_sim_nlist_counts(const st_sim *s, long *builds, long *repairs) {
    if (builds) *builds = s->nl.builds;
    if (repairs) *repairs = s->nl.repairs;
}

size_t st_sim_memory(const st_sim *s) {
    size_t per = 3 * 8 * 3 + 3 * 8 * ST_WORK_VECTORS + 8 * 2 + 8 * 2 + 2 + 4 + 8 + 4 + 4 + 4 + 4;
    return sizeof *s + (size_t)s->cap * per + (size_t)s->bins_cap * 4 + (size_t)s->samples_cap * sizeof(st_sample) +
           (size_t)s->heights_cap * 16 + (size_t)s->nphases * sizeof(st_phase) +
           st_nlist_memory(&s->nl); /* perf: neighbour list */
}

json_t *st_sim_scene_json(const st_sim *s) { return json_deep_copy(s->scene); }

json_t *st_sim_components_json(const st_sim *s) {
    json_t *a = json_array();
    int rep = 0, adh = 0, mad = 0, rot = 0, mem = 0, slo = 0, cyc = 0, pin = 0;
    for (int k = 0; k < s->nphases; k++) {
        const st_params *p = &s->phases[k].p;
        rep |= p->has_repulsion;
        adh |= p->has_adhesion;
        mad |= p->has_membrane_adhesion;
        rot |= p->has_rotational;
        mem |= p->has_membrane;
        slo |= p->has_slough;
        cyc |= p->has_cycle;
        pin |= p->pin_prolif;
    }
    if (rep) json_array_append_new(a, json_string("repulsion"));
    if (adh) json_array_append_new(a, json_string("adhesion"));
    if (mad) json_array_append_new(a, json_string("membrane_adhesion"));
    if (rot) json_array_append_new(a, json_string("rotational"));
    if (mem) json_array_append_new(a, json_string("membrane"));
    if (slo) json_array_append_new(a, json_string("slough"));
    if (cyc) json_array_append_new(a, json_string("cycle"));
    if (cyc) json_array_append_new(a, json_string("division"));
    if (pin) json_array_append_new(a, json_string("pin_prolif"));
    json_array_append_new(a, json_pack("s+", "integrator:", st_integrators[s->P->integrator]->name));
    return a;
}
