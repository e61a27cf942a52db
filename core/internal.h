/* internal.h -- private structures of the core. Nothing outside core/ (and
 * the unit tests) includes this; clients see only include/stratum/sim.h. */
#ifndef STRATUM_INTERNAL_H
#define STRATUM_INTERNAL_H

#include <math.h>
#include <stdint.h>
#include <gsl/gsl_rng.h>
#include <gsl/gsl_histogram.h>
#include "stratum/sim.h"

/* ===== Parameters (one set per protocol phase) ========================= */

enum { ST_MEMBRANE_ANCHOR = 0, ST_MEMBRANE_VERTICAL = 1 };
enum { ST_ADHESION_REFERENCE = 0, ST_ADHESION_PAPER = 1 };
enum { ST_DIVISION_ASYMMETRIC = 0 };
enum { ST_UNITS_MODEL = 0, ST_UNITS_PAPER = 1 };

typedef struct st_params {
    double width;            /* Base width (x, periodic), CD. Default: 10. */
    double depth;            /* Base depth (y, periodic), CD. Default: 10. */
    double height;           /* Nominal height, CD (slough.height default). Default: 10. */
    int units;               /* Force units of the scene's values. Default: model. */

    int has_repulsion;       /* Component forces.repulsion. */
    double k;                /* Repulsion spring constant, mfu. Default: 15. */
    double log_floor;        /* Floor of 1 + s/l_f before the log. Default: 1e-6. */

    int has_adhesion;        /* Component forces.adhesion. */
    double alpha;            /* Adhesion strength, mfu. Default: 0.02. */
    double gamma;            /* Adhesion shape. Default: 7. */
    int adhesion_form;       /* reference (b = 2s/l) or paper (b = s). Default: reference. */

    int has_membrane_adhesion; /* Component forces.membrane_adhesion. */
    double alpha_prolif;     /* alpha* for proliferative cells, mfu. Default: 50. */
    double alpha_diff;       /* alpha* for differentiated cells, mfu. Default: 0. */
    int membrane_mode;       /* anchor or vertical. Default: anchor. */
    double detach;           /* Detachment distance, CD. Default: 1.5. */

    int has_rotational;      /* Component forces.rotational. */
    double k_phi;            /* Torsional strength, mfu. Default: 1. */

    int has_membrane;        /* Component membrane (the absorbing plane z = 0). */
    double jiggle;           /* Upper bound of the re-placement height, CD. Default: 0.05. */

    int has_slough;          /* Component slough. */
    double slough_height;    /* Cells above this z are removed, CD. Default: domain.height. */

    int has_cycle;           /* Component cycle (ageing leads to division). */
    double m, g1_base, g1_spread, s, g2; /* Phase lengths, h. Defaults: 1, 3, 4, 5, 4. */

    int has_division;        /* Component division (parameters of division). */
    int division_mode;       /* asymmetric. */
    double spring_length;    /* l_d, CD. Default: 1e-3. */

    int pin_prolif;          /* Restore proliferative z after each step. Default: false. */

    int integrator;          /* Index into st_integrators. Default: euler. */
    double dt;               /* Event step, h. Default: 1/120. */
    double tol;              /* Adaptive: position tolerance, CD. Default: 1e-4. */
    double dt_min;           /* Adaptive/implicit: smallest sub-step, h. Default: 1e-9. */
    double newton_tol;       /* Implicit: Newton tolerance, CD. Default: 1e-10. */
    int max_iter;            /* Implicit: Newton iterations per step. Default: 20. */

    double stats_interval;   /* Sampling interval, h. Default: 6. */
    int max_cells;           /* Division beyond this stops the job. Default: 100000. */
    int max_cells_given;     /* 1: the scene (or the phase's set) named limits.max_cells; 0: the default */
    double movement_threshold; /* Largest allowed displacement per step, CD. Default: 1.5. */

    /* parallel (threads.c): threads of the pair-force kernel. Default: 1. */
    int threads;
} st_params;

typedef struct st_phase {
    char name[48];
    double t_end;            /* Absolute end time of the phase, h (INFINITY for none). */
    st_params p;
} st_phase;

/* ===== Integrators ======================================================= */

/* An integrator advances the mechanics over one event step dt: from s->pos it
 * writes the proposed positions into s->pnew and the velocities at the start
 * of the step into s->vel. It must not commit. It returns ST_OK or
 * ST_ERR_UNSTABLE (with err set) when it cannot produce an acceptable step. */
#define ST_DT_MIN 1e-6 /* the smallest integrator.dt, h (params.c's range) */

typedef struct st_integrator {
    const char *name;
    const char *doc;
    st_status (*step)(st_sim *s, double dt, st_error *err);
    int substeps; /* 1: it sub-steps, and keeps every sub-step within limits.movement_threshold itself (rejecting and
                   * shrinking), so the guard asks the event step only for finite positions (adaptive, implicit) */
} st_integrator;

extern const st_integrator *const st_integrators[]; /* NULL-terminated. */
int st_integrator_find(const char *name);           /* Index or -1. */
int st_adaptive_begin(st_sim *s); /* F at pos, pnew = pos; 0 if there are no cells (integrators.c) */
void *st_integ_ws(st_sim *s, size_t size, void (*free_fn)(void *)); /* the integrator's work space */
void st_eval_at(st_sim *s, const double *p, double *buf, double *k); /* buf = p wrapped, k = F(buf) */
double st_cell_max(int n, const double *e, int *who);                /* max_i |e_i|; INFINITY if not finite */
double st_max_disp(int n, const double *a, const double *b, int *who); /* max_i |b_i - a_i| */

/* integrator_rkc.c (numerics): spectral radius of the force Jacobian at pos by
 * nonlinear power iteration with finite-difference products of st_rhs
 * (iters evaluations; f0 = F(pos); v start vector, last iterate on return;
 * x, f1 scratch; 3n each). An estimate from below. st_rho_start fills v with
 * the fixed start vector derived from the cell ids. */
double st_rho_power(st_sim *s, const double *pos, const double *f0, int iters, double *v, double *x, double *f1);
void st_rho_start(const st_sim *s, double *v);
#define ST_RHO_LANCZOS_MAX 64
double st_rho_lanczos(st_sim *s, const double *pos, const double *f0, int k, double *v, double *x, double *f1,
                      double *u);

/* ===== Statistics ======================================================== */

typedef struct st_sample {
    double t;
    double cells, prolif, diff, attached, attached_prolif;
    double deaths, death_rate;
    double vx, vy, vz, speed;
    double basal_density;
    double stability_margin;
    double pairs;
    double clamps, zero_dist;
    double rejected;
    double stability_margin_est; /* dt x power-iteration estimate of rho(J); last, so old snapshots stay readable */
} st_sample;

#define ST_NSAMPLE_FIELDS 20 /* doubles in st_sample, t included */
extern const char *const st_sample_names[ST_NSAMPLE_FIELDS];

/* ===== Verlet neighbour list (neighbours.c; used by forces.c) ============== */

#define ST_NL_BLOCK 32     /* rows per block of the force kernel */
#define ST_NL_KCOLS 7      /* doubles per candidate slot in the kernel scratch (forces.c: the packed list of
                              r_j - r_i and j, 4 columns; the law's rows, variables and slow lanes, 3 columns);
                              one per thread when threaded */
#define ST_SER_BLOCK 16    /* rows per block of the serial force kernel */
#ifndef ST_NL_SKIN
#define ST_NL_SKIN 0.3     /* default skin, CD (docs/performance.md) */
#endif
#define ST_NL_HFAST 0.5    /* allowance of the cells of a dividing pair, CD */
#ifndef ST_NL_HSLOW
#define ST_NL_HSLOW 0.08   /* allowance of the cells that moved less than ST_NL_SLOW since the last build, CD */
#endif
#ifndef ST_NL_SLOW
#define ST_NL_SLOW 0.03    /* (0.08 and 0.03: 10% fewer candidates, 25% more builds on the filled tissue; docs/performance.md) */
#endif
#ifndef ST_NL_LIFE
#define ST_NL_LIFE 10      /* steps over which a build judges a cell's movement (slow, fast) since its reference */
#endif
#define ST_NL_SLACK 4      /* free entries per row after a build, on average: the rows of a block of ST_SER_BLOCK
                              lie back to back and share them at the block's end (the repair inserts there) */
#define ST_NL_TAIL (ST_SER_BLOCK * ST_NL_SLACK) /* the free room after a block's last row */
#define ST_NL_BORROW 32    /* rows a repair may shift to reach the free room after them */
#define ST_NL_RR 2048      /* cells a repair gives fresh references at once, beyond which a rebuild (neighbours.c, RR) */
#define ST_NL_PB_EXTRA 4096 /* cells born since the build that the build's cell list takes, beyond which a repair bins afresh */
#define ST_SCAN_CHUNK 256  /* per-step scans: the exact pass runs only over chunks whose vectorised check finds work */
#define ST_PAR_CHUNKS 16   /* parallel: fixed row chunks of the threaded kernel (never the thread count) */

typedef struct st_nlist {
    int n;                   /* cells at the last build; -1 when invalid */
    int cap;                 /* capacity of ref, ref_id, start, bins per cell */
    double rc, skin, w, d;   /* cut-off, skin and domain of the last build */
    double *ref;             /* 3n: positions at the build */
    long long *ref_id;       /* n: ids at the build (slough, division, sort invalidate) */
    int *start;              /* n: row i is nbr[start[i] .. stop[i]), room up to lim[i] */
    int *stop, *lim;         /* n each */
    int *nbr;                /* neighbours j > i within rc + skin, ascending per row */
    long len, ecap;          /* entries used (rows, their free room, and rows left behind by repairs), capacity */
    long garbage;            /* entries of rows the repair moved away from (reclaimed by the next build) */
    int nbx, nby, nbz, bins_cap;
    int *bin_start, *bin_cells, *cell_bin; /* the build's cell list */
    double bibx, biby, bibz, bzmin; /* its geometry: bin = floor(x bibx), ..., floor((z - bzmin) bibz), clamped */
    /* The build's cell list kept for the repairs' searches (pb_ok): its
     * entries are the slots at the build ("handles"); hslot[handle] = the
     * cell's slot now (-1: gone), shandle[slot] = its handle; cells born
     * since the build are handles nb_build .. nh - 1, listed in xh. */
    int pb_ok, nh, hcap, nxh;
    int *hslot, *shandle, *xh; /* hcap, cap, ST_NL_PB_EXTRA */
    double pb_rl;            /* its bin size (rc + skin) */
    int nhb;                 /* handles at the build (cells then); newborns' handles follow */
    double *bref;            /* 3 cap: the references at the build, by handle (where the cell sits in that cell list) */
    long rerefs;             /* cells given a fresh reference instead of a rebuild (diagnostics) */
    int *rstep;              /* cap: the step at which each cell took its reference */
    int bp_cap;              /* cap at the last build: bpos holds its positions in bin order (single precision), cap-strided */
    float bp_big;            /* the largest |coordinate| then (their rounding) */
    double *rtmp;            /* repair scratch (neighbours.c: step 3 and RR's old references) */
    int *sbuf;               /* repair scratch: a search's candidates (scap) */
    long scap;
    int hn;                  /* slots whose ref, ref_id and rstep are a history for the next build's allowances */
    int rerefd;              /* cells have had fresh references since the build */
    int cold;                /* the build had no history (a new, restored or tiled tissue): every cell skin/2 */
    long bstep;              /* the step of the build */
    int no_reref;            /* tests: rebuild when the validity test fails instead of re-referencing */
    double *bpos;            /* 3 cap doubles: the last build's positions and allowances in bin order (single precision,
                              * bp_cap-strided), which the repair's searches read */
    double *kbuf;            /* kernel scratch: ST_NL_KCOLS x kcap doubles */
    long kcap;
    long builds;             /* rebuilds so far (diagnostics) */
    long repairs;            /* repairs after events (diagnostics) */
    long repairs_binned;     /* of which searched through a fresh cell list (diagnostics) */
    long repairs_pb;         /* of which through the build's cell list (diagnostics) */
    int no_repair;           /* tests: rebuild after every event instead */
    int bins_force;          /* tests: the repair searches through a cell list even where brute force is cheaper */
    /* Repair scratch (st_nlist_update): */
    int *map;                /* cap: old slot -> new slot */
    int *xbuf;               /* pairs (lo, hi): the build's extra pairs, the repair's changed pairs */
    long xcap;
    double *h;               /* per-cell allowance at the build (cap) */
    int *xstart, *xrow;      /* build scratch: pairs of fast cells, by lower index */
    long xrcap;
    double skin_set;         /* skin to use; 0 = ST_NL_SKIN, < 0 = no list (plain cell list) */
    /* ---- parallel: the threaded kernel (forces.c, threads.c) ---- */
    long version;            /* ++ at every build and repair (the list's contents changed) */
    long pversion;           /* version the chunk spans below were made for; 0 = none */
    int pn;                  /* cells they were made for */
    int pjmax[ST_PAR_CHUNKS]; /* chunk c's rows reach cells r0_c .. pjmax[c] */
    long poff[ST_PAR_CHUNKS + 1]; /* chunk c's partial forces: fe[3 poff[c] .. 3 poff[c+1]) */
    double *fe;              /* fecap doubles: the chunks' partial forces */
    long fecap;
    double *wbuf;            /* per-thread kernel scratch: ST_NL_KCOLS x kcap doubles per thread */
    long wcap;               /* doubles in wbuf */
    int par_force;           /* tests: the threaded kernel and build (on the caller alone) even with threads = 1 */
    long cest[ST_PAR_CHUNKS]; /* the threaded build: each chunk's entries at the last one (its region's size) */
    long par_builds;         /* builds that ran threaded (diagnostics) */
} st_nlist;

/* ===== Step checkpoint (sim.c) ============================================= */

/* What a step's events changed, so that a failed step can be undone
 * completely: the cell count, the RNG and the counters as they were before
 * the step's first event, and a journal of the slots the events overwrote,
 * each as it was before (a slot may appear more than once; the journal is
 * replayed backwards). Taken only in steps that have an event; O(changed
 * slots), not O(cells). */
typedef struct {
    int slot, sib;
    uint8_t type, attached;
    long long id;
    double pos[3], vel[3], anchor[2], age, g1;
} st_ck_rec;

typedef struct st_checkpoint {
    int taken;               /* 1 once this step's events started changing cells */
    int n;                   /* cells before the events */
    st_ck_rec *rec;          /* the journal */
    int nrec, reccap;
    long long next_id;
    long deaths_interval, deaths_total, births_total;
    gsl_rng *rng;
} st_checkpoint;

/* ===== The kernel's pair law as a table (law_table.c) =================== */

#define ST_LAW_DEG 7         /* degree of every piece: rows of 8 coefficients */
#define ST_LAW_DLO 0.7       /* closer pairs take the formula (forces.c), from the piece boundary below */
#define ST_LAW_MAXQ 8        /* pieces as narrow as 2^-8 in v = d^2 - 1 at most */
#define ST_LAW_MAXROWS 1024  /* pieces of both branches at most */

/* g(d)/d of the pairs of rest length 1 with dlo <= d < rc: v P(v)
 * (repulsion, d < 1) or v^2 H(v) (adhesion), v = d^2 - 1, P and H
 * polynomials of degree ST_LAW_DEG on equal pieces of width w = 2^-q
 * (monomials in t in [-1, 1]), nr of them from vlo to 0, na from 0 to
 * rc^2 - 1 (a piece boundary at v = 0, exactly); deg = -1: the formulas (no
 * table fits). Set from the phase's parameters by st_law_table_set;
 * depends only on k, the log floor, alpha, gamma, the form, the components
 * and rc (not snapshotted: rebuilt). */
typedef struct {
    double alpha, gamma, rc2, k, lfloor;
    int paper, rep, adh, ready, deg;
    int nr, na;              /* pieces of each branch */
    double w, iw;            /* the pieces' width 2^-q and 2^q */
    double vlo, d2lo;        /* -nr w (the largest multiple of w below ST_LAW_DLO^2 - 1), 1 + vlo */
    /* co[row][m]: t^m; rows 0 .. nr - 1 the repulsion's pieces, nr .. nr + na - 1 the adhesion's */
    double co[ST_LAW_MAXROWS][ST_LAW_DEG + 1] __attribute__((aligned(64)));
} st_law_table;

void st_law_table_set(st_law_table *t, const st_params *p, double rc);
/* Tests: the worst error of branch 0 (repulsion) or 1 (adhesion) over 10^5
 * points (absolute over the branch's max |g/d|; *rel, relative where |g/d| >
 * 1e-6 of it), and the law in long double. */
double st_law_table_error(const st_law_table *t, int branch, double *rel);
double st_law_exact(const st_law_table *t, double d2);
/* Tests: the kernel's law over m pairs of rest length 1 (X, Y, Z: r_j - r_i
 * in, the force on i out; d < dlo by the formula) by path 0 (portable C) or
 * 1 (AVX2); -1 where this CPU or build lacks the path. */
int st_kernel_law_path(const st_law_table *t, long m, double *X, double *Y, double *Z, int path);

/* g(d)/d at d2lo <= d^2 < rc^2 with the table (deg >= 0), with the
 * operations of the kernel's vector version (forces.c), so the same bits. */
static inline double st_law_eval(const st_law_table *t, double d2) {
    double v = d2 - 1.0, s = (v - t->vlo) * t->iw, fl = floor(s), lim = t->nr + t->na - 1;
    fl = fl > 0.0 ? fl : 0.0;
    fl = fl < lim ? fl : lim;
    const double *c = t->co[(int)fl];
    double x = fma(2.0, s - fl, -1.0), x2 = x * x, x4 = x2 * x2; /* Estrin's scheme */
    double p01 = fma(c[1], x, c[0]), p23 = fma(c[3], x, c[2]), p45 = fma(c[5], x, c[4]), p67 = fma(c[7], x, c[6]);
    double h = fma(fma(p67, x2, p45), x4, fma(p23, x2, p01));
    return v * (v < 0 ? 1.0 : v) * h;
}

/* ===== The simulation ==================================================== */

struct st_sim {
    json_t *scene;           /* Effective scene (owned). */
    long long seed;
    int cells_cap;           /* the host's bound on limits.max_cells (st_sim_new_capped), 0: none */
    int nphases, phase;
    st_phase *phases;
    const st_params *P;      /* == &phases[phase].p */

    /* Time: t = t_dt0 + k_dt * dt, exact multiples of dt since the last change
     * of dt (no drift from repeated addition). */
    double t;
    long steps;
    double t_dt0;            /* time at which the current dt took effect */
    long k_dt;               /* steps taken since */

    /* Cells: contiguous arrays, capacity cap. */
    int n, cap;
    double *pos;             /* 3n: x, y, z */
    double *pnew;            /* 3n scratch: proposed positions */
    double *vel;             /* 3n: velocities (F/eta) at the start of the last step */
    double *work;            /* 3n x ST_WORK_VECTORS scratch for integrators */
    double *age, *g1;
    double *anchor;          /* 2n: attachment point x, y */
    uint8_t *type;           /* 0 prolif, 1 diff */
    uint8_t *attached;
    int *sib;                /* index of the dividing-pair sibling, or -1 */
    int *released;           /* scratch: daughters released this step (cap) */
    int *mlist;              /* scratch: the cells forward Euler's proposal put at the membrane (cap) */
    int nmlist;
    int proposed_final;      /* this step's proposal is wrapped, projected and pinned already (st_euler_propose) */
    int nreleased;
    int moved_known, moved_bad; /* the guard's common-case test, done by the integrator's last pass (this step) */
    /* perf: the commit wrapped every position into the box; the kernel's test
     * of it (st_pos_inside) is skipped while s->pos is those positions */
    const double *inside_pos;
    long inside_steps;
    double inside_w, inside_d;
    int scan_chunk;          /* tests: cells per chunk of the per-step scans (0: ST_SCAN_CHUNK) */
    long long *id;
    long long next_id;

    /* Cell list. */
    int nbx, nby, nbz, nbins, bins_cap;
    double bwx, bwy, bwz, zmin, rc;
    int *bin_start;          /* nbins + 1 */
    int *bin_cells;          /* cap */
    int *cell_bin;           /* cap */

    /* Verlet neighbour list of the pair forces (performance only: the forces do
     * not depend on when it was built; see neighbours.c). Not snapshotted. */
    st_nlist nl;

    /* The kernel's pair law for the current phase (law_table.c). */
    st_law_table law;

    /* Random numbers. */
    gsl_rng *rng;

    /* Undo record of the current step's events. */
    st_checkpoint ck;

    /* parallel: worker pool of the threaded kernel (threads.c), created at the
     * first evaluation with parallel.threads > 1; freed by st_sim_free. */
    struct st_pool *pool;

    /* Counters. */
    long npairs;             /* pairs within the cut-off, last evaluation */
    long nevals;             /* force evaluations */
    long clamps, zero_dist;  /* log-floor clamps and d = 0 events (total) */
    long rejected;           /* rejected sub-steps (adaptive/implicit), total */
    long accepted;           /* accepted sub-steps, total */
    long deaths_total, deaths_interval, births_total;
    double integ_h;          /* adaptive integrators' current step, h (0 = unset) */
    /* numerics: private scratch of an integrator (never saved; rebuilt on demand),
     * freed by integ_ws_free at st_sim_free. */
    void *integ_ws;
    void (*integ_ws_free)(void *ws);

    /* Statistics. */
    double next_sample;
    int nsamples, samples_cap;
    st_sample *samples;
    int nheights, heights_cap;
    double *height_t, *height_z; /* daughters' height at the end of M */
    gsl_histogram *height_hist;  /* [0, 2] CD, 40 bins */
    double height_under, height_over;
};

#define ST_WORK_VECTORS 8

/* ===== Internal functions ================================================ */

/* params.c */
void st_params_defaults(st_params *p);
/* Parse a scene object (without "phases") into p; error names the field with
 * the prefix (may be ""). */
st_status st_params_parse(json_t *scene, st_params *p, const char *prefix, st_error *err);
/* Build the phases of a scene: *phases (malloc'ed) and *n. */
st_status st_phases_build(json_t *scene, st_phase **phases, int *n, st_error *err);
/* sim.c: the host's bound (cap > 0) on the phases' limits.max_cells: one the scene names above it is refused,
 * the default above it lowered to it. */
st_status st_phases_cap_cells(const json_t *scene, st_phase *ph, int n, int cap, st_error *err);
/* The words a cell-count error adds where limits.max_cells is the host's bound ("" elsewhere). */
const char *st_host_bound(const st_sim *s);

/* cells.c */
st_status st_cells_reserve(st_sim *s, int cap);
long st_next_cap(long cap, long need, long min);
int st_grow(void **p, size_t elem, long cap);
st_status st_cells_init(st_sim *s, json_t *cells, st_error *err);
void st_cells_remove(st_sim *s, int i);
double st_cycle_length(const st_params *p, double g1);

/* neighbours.c */
/* Tests: the scalar packing, list scan, validity pass and pair-law table
 * instead of the AVX-512 or AVX2 ones (on = 1), or the best for this CPU
 * (on = 0; what STRATUM_NO_AVX512 and STRATUM_NO_AVX2 unset give). All give
 * the same bits. Not thread-safe: call before stepping. */
void st_kernel_use_scalar(int on);
/* Tests: the list's validity pass over pos by path 0 (scalar), 1 (AVX2) or 2
 * (AVX-512): the two largest excesses into e[0] >= e[1] and *bad; with skip =
 * 1 (the repair's pass) the slots holding another cell than at the build
 * are left out and listed, with skip 0 or 1 those within 0.02 CD of their
 * allowance (the first cap of each into slots and nears, the counts into
 * count[0], count[1]). -1 where this CPU or build lacks the path. */
int st_nlist_excess_path(const st_sim *s, const double *pos, int skip, int path, double e[2], int *bad, int *slots,
                         int *nears, int cap, int count[2]);
/* forces.c: the force kernel's exp and log (tests: their accuracy against libm). */
double st_kernel_exp(double x);
double st_kernel_log(double x);
void st_nlist_use_scalar(int on);
int st_nlist_build(st_sim *s, const double *pos, double skin);
int st_nlist_valid(const st_sim *s, const double *pos);
int st_nlist_update(st_sim *s, const double *pos);
void st_nlist_free(st_nlist *nl);
int st_nlist_reserve(st_nlist *nl, int n);
int st_nlist_bins(st_nlist *nl, const st_params *p, const double *pos, int n, double rl);
/* Bins at least r wide over a w x d base (periodic) and a z span: floor(w / r) x floor(d / r) x (floor(span / r)
 * + 1), but never more than 8 n + 65 536 of them: a base of few cells gets wider columns, cells spread far in z
 * wider planes (*wz; else r). Bins wider than r give the same pairs. (Two cells 10^6 CD apart in z took 8 GB of
 * empty bins and 30 s.) */
void st_bin_shape(double w, double d, double span, double r, int n, int *nbx, int *nby, int *nbz, double *wz);
/* The density guard (docs/scenes.md): the other cells within a cell's 27
 * bins of the list's width rc + skin, halved, averaged over the cells (the
 * bins are those of the last st_nlist_bins); *densest: the cell count of the
 * fullest bin; *most: the most other cells in one cell's 27 bins. The filled
 * tissue (10 x 10 or 100 x 100 CD) reads 186-215, its most 483-550. */
double st_nlist_near_estimate(const st_nlist *nl, int n, int *densest, long *most);
#define ST_NL_MAX_NEAR 2048  /* beyond it (or ST_NL_MAX_CLUMP) a scene's cells are refused and a build takes the */
#define ST_NL_MAX_CLUMP 8192 /* plain cell list: on average, and for any one cell (a clump among sparse cells) */
st_status st_cells_density_check(st_sim *s, st_error *err);

/* sort.c: re-order the cells by bin (locality); every per-cell array and the
 * sibling links follow. Called by st_sim_step_one at fixed step counts. */
#define ST_SORT_EVERY 256  /* steps between sorts */
#define ST_SORT_MIN 256    /* cells below which the order is never changed */
int st_cells_sort(st_sim *s);
size_t st_nlist_memory(const st_nlist *nl);

/* forces.c */
/* Velocities vel = F(pos)/eta for all cells at positions pos (3n). Uses the
 * cells' types, ages, pairs and attachments as they are. */
void st_rhs(st_sim *s, const double *pos, double *vel);
/* The serial pair kernel over rows r0 .. r1 - 1 alone, added into f (no
 * dividing pairs); the list valid at pos; returns the pairs in range.
 * inside: every position is inside the box (!st_any_outside), so the rows
 * far from the faces go without the minimum image, as in the step. For
 * bench/cache_probe.c. */
long st_pairs_rows(st_sim *s, const double *pos, double *f, int r0, int r1, int inside);
/* Gershgorin bound of the force Jacobian at pos (1/h). */
double st_lambda_max(st_sim *s, const double *pos);
/* The adhesion law f(b) of MODEL.md. */
double st_adhesion_f(double b, double gamma);
double st_adhesion_df(double b, double gamma); /* f'(b) */
/* The scalar pair law at distance d with rest length l: the force on i is
 * g * u (u from i to j; g < 0 pushes i away), dg = dg/dd. Zero beyond the
 * cut-off or for components the phase does not name. */
void st_pair_law(const st_params *p, double d, double l, double *g, double *dg);
/* Rest length of the pair (i, j): 1, or the growing length of a dividing pair. */
double st_pair_rest_length(const st_sim *s, int i, int j);
/* Call fn for every unordered pair (i, j) closer than the cut-off at pos;
 * dx = r_j - r_i (minimum image). Returns the number of pairs. Slower than
 * st_rhs (a call per pair); for Jacobians, diagnostics and tests. */
typedef void (*st_pair_fn)(void *ctx, int i, int j, const double dx[3], double d2);
long st_pairs_foreach(st_sim *s, const double *pos, st_pair_fn fn, void *ctx);
/* The pairs closer than 1 CD through the force kernel's packing (fast; see
 * forces.c), in a fixed order; -1 when the Verlet list is not valid at pos. */
long st_close_pairs(st_sim *s, const double *pos, st_pair_fn fn, void *ctx);

/* ===== parallel: threads.c ============================================== */
/* A persistent pool of worker threads. st_pool_run runs fn(ctx, c, t) for every
 * chunk c in [0, nchunks) on `threads` threads (the caller is one of them; t in
 * [0, threads) says which thread, for per-thread scratch),
 * chunks handed out in any order; it returns when all are done. The caller
 * must make the result independent of which thread ran which chunk. The pool
 * is created on first use (and re-created when the count changes); if threads
 * cannot be started it runs every chunk in the caller. No allocation after
 * creation. */
typedef void (*st_pool_fn)(void *ctx, int chunk, int thread);
void st_pool_run(st_sim *s, int threads, int nchunks, st_pool_fn fn, void *ctx);
void st_pool_free(struct st_pool *pool);
#define ST_PAR_MIN 2048    /* cells below which the serial kernel is used whatever the thread count */

/* presets.c (numerics): the packed tissue of core/fixture_tissue.c as a cells object {"list": [...]}. */
json_t *st_fixture_tissue_cells(void);

/* The vector v from a cell at r (index i) to its attachment point (x, y with
 * the minimum image, z = 0); returns |v|. */
static inline double st_anchor_vector(const st_sim *s, const double *r, int i, double v[3]) {
    double w = s->P->width, d = s->P->depth;
    v[0] = s->anchor[2 * i] - r[0];
    v[1] = s->anchor[2 * i + 1] - r[1];
    v[2] = -r[2];
    if (v[0] > 0.5 * w) v[0] -= w;
    else if (v[0] < -0.5 * w) v[0] += w;
    if (v[1] > 0.5 * d) v[1] -= d;
    else if (v[1] < -0.5 * d) v[1] += d;
    return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
}

/* The guard's common case: no coordinate moved by more than this (below
 * movement_threshold / sqrt 3 by more than the rounding), so no cell by more
 * than the threshold. */
/* The pair forces' cut-off, CD: 2 with adhesion (d < 2 l), 1 with repulsion alone. */
static inline double st_pair_cutoff(const st_params *p) { return p->has_adhesion ? 2.0 : 1.0; }
static inline double st_guard_c(const st_params *p) { return p->movement_threshold * 0.5773; }

/* The chunk of the per-step scans (sim.c, forces.c): the exact pass of an
 * event or a force runs only over the chunks whose vectorised check finds
 * work there, in the cells' order. */
static inline int st_scan_chunk(const st_sim *s) { return s->scan_chunk > 0 ? s->scan_chunk : ST_SCAN_CHUNK; }

/* sim.c */
int st_next_daughter(const st_sim *s, int i0); /* the first daughter of a dividing pair (sib >= 0, type 1) from slot i0 on, or n */
int st_euler_propose(st_sim *s, double dt); /* forward Euler's pass with the commit's per-cell work; the guard's test */
int st_pos_inside(const st_sim *s, const double *pos, double w, double d); /* every x in [0, w), y in [0, d)? */
int st_any_set(const uint8_t *a, int n);                          /* any of the n bytes set? (vectorised) */
int st_list_set(const uint8_t *a, const uint8_t *type, int t0, int t1, int n, int *idx); /* the set ones, by type */
int st_any_outside(const double *pos, int n, double w, double d); /* any x outside [0, w) or y outside [0, d)? */
st_status st_sim_configure_(st_sim *s, json_t *scene, long long seed, st_error *err);
void st_sim_derive(st_sim *s); /* rc and the adhesion table from s->P */
st_status st_sim_step_one(st_sim *s, st_error *err);
void st_sim_wrap(st_sim *s, double *pos);
/* A zeroed st_sim, aligned as its type asks (the pair-law table's rows: 64 bytes); free() frees it. */
st_sim *st_sim_calloc(void);

/* stats.c */
st_status st_stats_init(st_sim *s);
st_status st_stats_sample(st_sim *s);
st_status st_stats_record_height(st_sim *s, double z);
void st_stats_compute(st_sim *s, st_sample *out);
void st_stats_free(st_sim *s);

#endif
