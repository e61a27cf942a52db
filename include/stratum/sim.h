/* stratum/sim.h -- the public interface of the Stratum core engine.
 *
 * The core owns the physics: scenes, cells, forces, integrators, events,
 * statistics and snapshots. It never exits, never prints, never touches the
 * network and keeps no global mutable state, so any number of simulations can
 * run in one process at once (one thread each). Everything crosses this
 * interface as JSON (jansson) or plain numbers; the simulation struct is
 * opaque.
 *
 * Ownership: functions returning json_t* return a NEW reference the caller
 * must json_decref(). Functions taking a json_t* borrow it unless they say
 * otherwise.
 */
#ifndef STRATUM_SIM_H
#define STRATUM_SIM_H

#include <jansson.h>
#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#define ST_VERSION "0.1.0"

/* ===== Errors ========================================================== */

typedef enum st_status {
    ST_OK = 0,          /* Success. */
    ST_ERR_INVALID,     /* Bad scene, override or argument; err.field names it. */
    ST_ERR_UNSTABLE,    /* The guard rejected a step; the last good state is kept. */
    ST_ERR_MAX_CELLS,   /* A division would exceed limits.max_cells; state intact. */
    ST_ERR_NOMEM,       /* Out of memory; state intact. */
    ST_ERR_INTERNAL     /* A bug. */
} st_status;

/* The first error wins: functions fill *err only when it is non-NULL and
 * err->code is still ST_OK. */
typedef struct st_error {
    st_status code;     /* ST_OK when nothing went wrong. */
    char field[160];    /* Dotted path of the offending field ("forces.repulsion.k"), or "". */
    char message[512];  /* One human sentence with context (time, step, cell, value). */
} st_error;

/* Stable lower-case name of a status ("ok", "invalid", "unstable", ...). */
const char *st_status_name(st_status s);
/* Set *err (if non-NULL and still ok) and return code. printf-style message. */
st_status st_error_set(st_error *err, st_status code, const char *field, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));

/* ===== Scenes ========================================================== */

/* NULL-terminated list of preset names. */
const char *const *st_scene_preset_names(void);
/* The full JSON of a preset (new reference), or NULL if unknown. */
json_t *st_scene_preset(const char *name);
/* Resolve a scene argument: a preset name (json string) or an object (copied).
 * Returns a new reference or NULL with err set (field "scene"). */
json_t *st_scene_resolve(json_t *scene_or_name, st_error *err);
/* Set the dotted path (e.g. "forces.membrane_adhesion.alpha_prolif") in the
 * scene object to value (borrowed, copied), creating intermediate objects.
 * Does not validate the value; st_sim_new does. */
st_status st_scene_set(json_t *scene, const char *path, json_t *value, st_error *err);
/* st_scene_set for a user's override: a path no parameter has is refused
 * first, naming the whole path (e.g. "forces.nope.k", not "forces.nope"). */
st_status st_scene_override(json_t *scene, const char *path, json_t *value, st_error *err);
/* Parse "path=value" (value as JSON, else as a bare string) and apply it. */
st_status st_scene_set_arg(json_t *scene, const char *assignment, st_error *err);
/* Validate a scene without building cells: ST_OK or the first error. */
st_status st_scene_validate(json_t *scene, st_error *err);
/* The parameter descriptor table as JSON (path, type, default, range, doc):
 * used by `stratum params` and the API docs. */
json_t *st_scene_params_json(void);

/* The integrators by name: [{"name", "doc"}, ...]. */
json_t *st_integrators_json(void);

/* ===== Life cycle ====================================================== */

typedef struct st_sim st_sim;

/* Build a simulation from a scene object (validated; on error NULL and *err
 * names the field). seed < 0 keeps the scene's seed. */
st_sim *st_sim_new(json_t *scene, long long seed, st_error *err);
/* Rebuild a simulation from a snapshot document; continuing it is bit-identical
 * to never having stopped. overrides (may be NULL) is an object of
 * {"path": value} applied to the snapshot's scene parameters (the fork case);
 * the cells, time, RNG and statistics are kept. */
st_sim *st_sim_from_snapshot(json_t *snapshot, json_t *overrides, st_error *err);
/* The same, for a host that bounds every simulation's cells (stratumd
 * --max-cells; max_cells <= 0: no bound beyond limits.max_cells' range).
 * A scene or a later st_sim_set that names limits.max_cells above it is
 * refused naming that field, before anything is allocated for the cells;
 * where the scene leaves it to its default (100 000) it becomes the bound. A
 * snapshot holding more cells than the bound is refused naming "cells". */
st_sim *st_sim_new_capped(json_t *scene, long long seed, int max_cells, st_error *err);
st_sim *st_sim_from_snapshot_capped(json_t *snapshot, json_t *overrides, int max_cells, st_error *err);
/* Free everything. NULL is fine. */
void st_sim_free(st_sim *sim);

/* ===== Time stepping =================================================== */

/* Advance by up to nsteps event steps (each of the scene's dt). Stops early
 * (returning ST_OK) at the end of the protocol. On an error the state is the
 * last good state, exactly as before the failing step (its events undone),
 * and *err says why.
 * *done (may be NULL) receives the number of steps completed. */
st_status st_sim_step(st_sim *sim, long nsteps, long *done, st_error *err);
/* Advance until simulated time >= t_end (hours) or the protocol ends. */
st_status st_sim_run_until(st_sim *sim, double t_end, st_error *err);

/* Change parameters of a live simulation (e.g. a smaller dt after an unstable
 * step): {"path": value, ...}. Validated as a whole; on error nothing changes. */
st_status st_sim_set(st_sim *sim, json_t *overrides, st_error *err);

/* ===== Accessors ======================================================= */

double st_sim_time(const st_sim *sim);          /* Simulated time (h). */
long st_sim_steps(const st_sim *sim);           /* Event steps taken. */
int st_sim_ncells(const st_sim *sim);           /* Cells alive now. */
double st_sim_dt(const st_sim *sim);            /* Event step (h). */
double st_sim_end_time(const st_sim *sim);      /* End of the protocol (h); INFINITY if none. */
int st_sim_finished(const st_sim *sim);         /* 1 once t >= end of protocol. */
int st_sim_phase(const st_sim *sim);            /* Index of the current phase. */
const char *st_sim_phase_name(const st_sim *sim);
long long st_sim_seed(const st_sim *sim);
/* Number of pair interactions (d < cut-off) in the last force evaluation. */
long st_sim_npairs(const st_sim *sim);
/* Neighbour-list diagnostics: full rebuilds, and repairs after events (rows
 * edited in place), so far (either may be NULL). */
void st_sim_nlist_counts(const st_sim *sim, long *builds, long *repairs);
/* Re-order the cells by cell-list bin now, as the periodic locality sort does
 * every 256 steps (for a tissue built out of order, e.g. tiled). The array
 * order is part of the state: what follows differs at round-off from not
 * sorting. Returns 0, or -1 when out of memory (the order is then unchanged). */
int st_sim_sort_cells(st_sim *sim);
/* Bytes of heap memory held by the simulation. */
size_t st_sim_memory(const st_sim *sim);

/* The effective scene (after overrides, seed applied), new reference. */
json_t *st_sim_scene_json(const st_sim *sim);
/* The components this scene built, e.g. ["repulsion","adhesion",...]. */
json_t *st_sim_components_json(const st_sim *sim);

/* ===== Output ========================================================== */

/* Statistics now (the fields of `latest`), computed from the current state. */
json_t *st_sim_stats_latest(const st_sim *sim);
/* {"latest": {...}, "series": {"t": [...], ...}, "height_at_m_end": {...}}
 * with samples at t > since (use -INFINITY or a negative value for all). */
json_t *st_sim_stats_json(const st_sim *sim, double since);
/* Cell dump: {"t": .., "cells": [{"id","type","x","y","z","age","attached"}, ...]}. */
json_t *st_sim_cells_json(const st_sim *sim);
/* Snapshot document: everything needed to continue bit-identically. */
json_t *st_sim_snapshot(const st_sim *sim);
/* A snapshot of the same tissue repeated k x k times over a base k times as
 * wide and deep (new unique ids, dividing pairs kept within their tile,
 * limits.max_cells raised): a filled tissue at scale without growing it.
 * dephase != 0: the tiles' cell cycles are put out of phase (tile t's
 * proliferative cells past M and not in a dividing pair move along their
 * own cycle by frac(0.618 t) of its post-M part, wrapping within it), so the
 * base has divisions in every step like a real large tissue, not all tiles in
 * the same steps. New reference, or NULL with *err set. */
json_t *st_snapshot_tile(json_t *snapshot, int k, int dephase, st_error *err);

/* ===== Numerics: the work-precision report ============================ */

/* Run the work-precision report of NUMERICS.md (docs/numerics.md): every
 * integrator over a range of dt / tolerances against a tight reference, on the
 * events-off and the membrane cases (or, when scene_or_null is a preset name
 * or scene object, on that scene alone), plus the dt bias of the headline
 * statistic. options (may be NULL): {"quick": bool, "hours": (0, 48] (12 for
 * events-off, 2 for the membrane case and a scene; 2 with quick), "case":
 * "events-off" | "membrane" | "both", "repeats": 1..16, "seeds": 2..100,
 * "bias_hours": (0, 48], "bias": bool}. Takes seconds to minutes (quick: ~1
 * min); returns a new JSON report or NULL with *err set (err->field names the
 * option as "options.<key>"). */
json_t *st_bench_numerics(json_t *scene_or_null, json_t *options, st_error *err);
/* The same with a host's bound on a posted scene's cells (st_sim_new_capped; the
 * built-in cases are fixed presets and run as they are). */
json_t *st_bench_numerics_capped(json_t *scene_or_null, json_t *options, int max_cells, st_error *err);
/* The same options checked without running anything: ST_OK or *err set. */
st_status st_bench_numerics_check(const json_t *options, st_error *err);

#ifdef __cplusplus
}
#endif
#endif /* STRATUM_SIM_H */
