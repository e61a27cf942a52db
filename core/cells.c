/* cells.c -- contiguous cell arrays: capacity, initial populations, removal. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

/* realloc to cap elements (the cell arrays and the neighbour list's). */
int st_grow(void **p, size_t elem, long cap) {
    void *q = realloc(*p, elem * (size_t)cap);
    if (!q) return -1;
    *p = q;
    return 0;
}

/* The next capacity for `need` items, from cap: at least min; the first
 * allocation about what is needed, then 1.5x, and 1.25x from 16384 up (the
 * per-cell arrays and the neighbour list are most of a large tissue's memory:
 * the budget is 1 KiB per cell, docs/performance.md). Shared by the cell
 * arrays and the neighbour list. */
long st_next_cap(long cap, long need, long min) {
    if (cap == 0 && need > min) return need + need / 16;
    if (cap < min) cap = min;
    while (cap < need) cap += cap >= 16384 ? cap / 4 : cap / 2;
    return cap;
}

/* Make room for cap cells. Called only when the population outgrows the
 * arrays (geometric growth), never on an ordinary step. */
st_status st_cells_reserve(st_sim *s, int cap) {
    if (cap <= s->cap) return ST_OK;
    if (cap < 64) cap = 64;
    if (st_grow((void **)&s->pos, 3 * sizeof(double), cap) || st_grow((void **)&s->pnew, 3 * sizeof(double), cap) ||
        st_grow((void **)&s->vel, 3 * sizeof(double), cap) ||
        st_grow((void **)&s->work, 3 * ST_WORK_VECTORS * sizeof(double), cap) ||
        st_grow((void **)&s->age, sizeof(double), cap) || st_grow((void **)&s->g1, sizeof(double), cap) ||
        st_grow((void **)&s->anchor, 2 * sizeof(double), cap) || st_grow((void **)&s->type, 1, cap) ||
        st_grow((void **)&s->attached, 1, cap) || st_grow((void **)&s->sib, sizeof(int), cap) ||
        st_grow((void **)&s->id, sizeof(long long), cap) || st_grow((void **)&s->bin_cells, sizeof(int), cap) ||
        st_grow((void **)&s->cell_bin, sizeof(int), cap) || st_grow((void **)&s->released, sizeof(int), cap) ||
        st_grow((void **)&s->mlist, sizeof(int), cap))
        return ST_ERR_NOMEM;
    s->inside_pos = NULL; /* (st_pos_inside: the block may move, and its address be reused) */
    /* Velocities of new cells read as zero until computed. */
    memset(s->vel + 3 * (size_t)s->cap, 0, 3 * sizeof(double) * (size_t)(cap - s->cap));
    s->cap = cap;
    return ST_OK;
}

double st_cycle_length(const st_params *p, double g1) { return p->m + g1 + p->s + p->g2; }

static double draw_g1(st_sim *s) { return s->P->g1_base + s->P->g1_spread * gsl_rng_uniform(s->rng); }
static double draw_age(st_sim *s) {
    const st_params *p = s->P;
    return gsl_rng_uniform(s->rng) * (p->m + p->g1_base + p->s + p->g2);
}

static int add_cell(st_sim *s, double x, double y, double z, int type) {
    if (s->n >= s->cap && st_cells_reserve(s, (int)st_next_cap(s->cap, s->n + 1, 64))) return -1;
    int i = s->n++;
    s->pos[3 * i] = x;
    s->pos[3 * i + 1] = y;
    s->pos[3 * i + 2] = z;
    s->type[i] = (uint8_t)type;
    s->attached[i] = 0;
    s->anchor[2 * i] = x;
    s->anchor[2 * i + 1] = y;
    s->sib[i] = -1;
    s->id[i] = s->next_id++;
    s->age[i] = 0;
    s->g1[i] = 0;
    return i;
}

static int parse_type(json_t *v, int *type) {
    if (!v) return 0;
    if (!json_is_string(v)) return -1;
    const char *t = json_string_value(v);
    if (!strcmp(t, "prolif") || !strcmp(t, "proliferative")) *type = 0;
    else if (!strcmp(t, "diff") || !strcmp(t, "differentiated")) *type = 1;
    else return -1;
    return 0;
}

static st_status num_field(json_t *o, const char *key, double *out, double lo, double hi, const char *path,
                           st_error *err, int required) {
    json_t *v = json_object_get(o, key);
    char f[160];
    snprintf(f, sizeof f, "%s.%s", path, key);
    if (!v) return required ? st_error_set(err, ST_ERR_INVALID, f, "'%s' is required", f) : ST_OK;
    if (!json_is_number(v) || !isfinite(json_number_value(v)))
        return st_error_set(err, ST_ERR_INVALID, f, "'%s' must be a finite number", f);
    double x = json_number_value(v);
    if (x < lo || x > hi) return st_error_set(err, ST_ERR_INVALID, f, "'%s' = %g is out of range [%g, %g]", f, x, lo, hi);
    *out = x;
    return ST_OK;
}

static st_status check_keys(json_t *o, const char *const *allowed, const char *path, st_error *err) {
    const char *k;
    json_t *v;
    json_object_foreach(o, k, v) {
        int ok = 0;
        for (int i = 0; allowed[i]; i++)
            if (!strcmp(allowed[i], k)) ok = 1;
        if (!ok) {
            char f[160];
            snprintf(f, sizeof f, "%s.%s", path, k);
            return st_error_set(err, ST_ERR_INVALID, f, "unknown field '%s'", f);
        }
    }
    return ST_OK;
}

/* A grid: nx x ny (x nz layers) cells spread evenly over the base. */
static st_status init_grid(st_sim *s, json_t *g, st_error *err) {
    static const char *const keys[] = {"nx", "ny", "nz", "z", "dz", "type", "jitter", NULL};
    if (!json_is_object(g)) return st_error_set(err, ST_ERR_INVALID, "cells.grid", "'cells.grid' must be an object");
    if (check_keys(g, keys, "cells.grid", err)) return err->code;
    double nx = 10, ny = 10, nz = 1, z0 = 0, dz = 1, jitter = 0;
    int type = 0;
    if (num_field(g, "nx", &nx, 1, 1e5, "cells.grid", err, 0) || num_field(g, "ny", &ny, 1, 1e5, "cells.grid", err, 0) ||
        num_field(g, "nz", &nz, 1, 1e4, "cells.grid", err, 0) || num_field(g, "z", &z0, -1e4, 1e4, "cells.grid", err, 0) ||
        num_field(g, "dz", &dz, 0, 1e4, "cells.grid", err, 0) ||
        num_field(g, "jitter", &jitter, 0, 10, "cells.grid", err, 0))
        return err->code;
    if (nx != floor(nx)) return st_error_set(err, ST_ERR_INVALID, "cells.grid.nx", "'cells.grid.nx' must be an integer");
    if (ny != floor(ny)) return st_error_set(err, ST_ERR_INVALID, "cells.grid.ny", "'cells.grid.ny' must be an integer");
    if (nz != floor(nz)) return st_error_set(err, ST_ERR_INVALID, "cells.grid.nz", "'cells.grid.nz' must be an integer");
    if (parse_type(json_object_get(g, "type"), &type))
        return st_error_set(err, ST_ERR_INVALID, "cells.grid.type", "'cells.grid.type' must be \"prolif\" or \"diff\"");
    double total = nx * ny * nz;
    if (total > s->P->max_cells)
        return st_error_set(err, ST_ERR_INVALID, "cells.grid", "the grid has %.0f cells, over limits.max_cells = %d%s",
                            total, s->P->max_cells, st_host_bound(s));
    if (st_cells_reserve(s, (int)total + 64)) return st_error_set(err, ST_ERR_NOMEM, "cells", "out of memory");
    double hx = s->P->width / nx, hy = s->P->depth / ny;
    for (int k = 0; k < (int)nz; k++)
        for (int j = 0; j < (int)ny; j++)
            for (int i = 0; i < (int)nx; i++) {
                double x = (i + 0.5) * hx, y = (j + 0.5) * hy, z = z0 + k * dz;
                if (jitter > 0) {
                    x += jitter * (2 * gsl_rng_uniform(s->rng) - 1);
                    y += jitter * (2 * gsl_rng_uniform(s->rng) - 1);
                    z += jitter * (2 * gsl_rng_uniform(s->rng) - 1);
                }
                int c = add_cell(s, x, y, z, type);
                /* A cell generated on the membrane starts attached there. */
                s->attached[c] = s->P->has_membrane && z == 0;
                s->age[c] = draw_age(s);
                s->g1[c] = draw_g1(s);
            }
    return ST_OK;
}

typedef struct { long long id; int idx; } idpair;
static int cmp_idpair(const void *a, const void *b) {
    long long x = ((const idpair *)a)->id, y = ((const idpair *)b)->id;
    return (x > y) - (x < y);
}

static st_status init_list(st_sim *s, json_t *list, st_error *err) {
    static const char *const keys[] = {"x", "y", "z", "type", "age", "g1", "attached", "anchor_x", "anchor_y", "id",
                                       "sibling", NULL};
    if (!json_is_array(list)) return st_error_set(err, ST_ERR_INVALID, "cells.list", "'cells.list' must be an array");
    size_t n = json_array_size(list);
    if (n > (size_t)s->P->max_cells)
        return st_error_set(err, ST_ERR_INVALID, "cells.list", "the list has %zu cells, over limits.max_cells = %d%s", n,
                            s->P->max_cells, st_host_bound(s));
    if (st_cells_reserve(s, (int)n + 64)) return st_error_set(err, ST_ERR_NOMEM, "cells", "out of memory");
    long long maxid = -1;
    json_t *c;
    size_t idx;
    /* Cells without an id are numbered after the largest explicit one. */
    json_array_foreach(list, idx, c) {
        json_t *v = json_object_get(c, "id");
        if (json_is_integer(v) && json_integer_value(v) > maxid) maxid = json_integer_value(v);
    }
    s->next_id = maxid + 1;
    json_array_foreach(list, idx, c) {
        char path[64];
        snprintf(path, sizeof path, "cells.list[%zu]", idx);
        if (!json_is_object(c)) return st_error_set(err, ST_ERR_INVALID, path, "'%s' must be an object", path);
        if (check_keys(c, keys, path, err)) return err->code;
        double x, y, z, age = NAN, g1 = NAN;
        if (num_field(c, "x", &x, -1e6, 1e6, path, err, 1) || num_field(c, "y", &y, -1e6, 1e6, path, err, 1) ||
            num_field(c, "z", &z, -1e6, 1e6, path, err, 1) || num_field(c, "age", &age, 0, 1e9, path, err, 0) ||
            num_field(c, "g1", &g1, 0, 1e9, path, err, 0))
            return err->code;
        int type = 0;
        if (parse_type(json_object_get(c, "type"), &type)) {
            char f[96];
            snprintf(f, sizeof f, "%s.type", path);
            return st_error_set(err, ST_ERR_INVALID, f, "'%s' must be \"prolif\" or \"diff\"", f);
        }
        int i = add_cell(s, x, y, z, type);
        json_t *v = json_object_get(c, "attached");
        if (v && !json_is_boolean(v)) {
            char f[96];
            snprintf(f, sizeof f, "%s.attached", path);
            return st_error_set(err, ST_ERR_INVALID, f, "'%s' must be true or false", f);
        }
        s->attached[i] = v && json_is_true(v);
        double ax = x, ay = y;
        if (num_field(c, "anchor_x", &ax, -1e6, 1e6, path, err, 0) || num_field(c, "anchor_y", &ay, -1e6, 1e6, path, err, 0))
            return err->code;
        s->anchor[2 * i] = ax;
        s->anchor[2 * i + 1] = ay;
        /* Draws in a fixed order: age, then G1, each only when absent. */
        s->age[i] = isnan(age) ? draw_age(s) : age;
        s->g1[i] = isnan(g1) ? draw_g1(s) : g1;
        if ((v = json_object_get(c, "id"))) {
            char f[96];
            snprintf(f, sizeof f, "%s.id", path);
            if (!json_is_integer(v) || json_integer_value(v) < 0)
                return st_error_set(err, ST_ERR_INVALID, f, "'%s' must be a non-negative integer", f);
            s->id[i] = json_integer_value(v);
        }
        if (s->id[i] > maxid) maxid = s->id[i];
    }
    /* Unique ids (sorted copy), then sibling links by id. */
    idpair *ix = malloc(sizeof *ix * (size_t)(s->n ? s->n : 1));
    if (!ix) return st_error_set(err, ST_ERR_NOMEM, "cells", "out of memory");
    for (int i = 0; i < s->n; i++) ix[i] = (idpair){s->id[i], i};
    qsort(ix, (size_t)s->n, sizeof *ix, cmp_idpair);
    for (int k = 1; k < s->n; k++)
        if (ix[k].id == ix[k - 1].id) {
            char f[64];
            int j = ix[k].idx > ix[k - 1].idx ? ix[k].idx : ix[k - 1].idx;
            snprintf(f, sizeof f, "cells.list[%d].id", j);
            free(ix);
            return st_error_set(err, ST_ERR_INVALID, f, "'%s' = %lld repeats an earlier id", f, s->id[j]);
        }
    st_status rc = ST_OK;
    json_array_foreach(list, idx, c) {
        json_t *v = json_object_get(c, "sibling");
        if (!v || json_is_null(v)) continue;
        char f[96];
        snprintf(f, sizeof f, "cells.list[%zu].sibling", idx);
        if (!json_is_integer(v)) { rc = st_error_set(err, ST_ERR_INVALID, f, "'%s' must be a cell id", f); break; }
        idpair key = {json_integer_value(v), 0}, *hit = bsearch(&key, ix, (size_t)s->n, sizeof *ix, cmp_idpair);
        int j = hit ? hit->idx : -1;
        if (j < 0 || j == (int)idx) { rc = st_error_set(err, ST_ERR_INVALID, f, "'%s' names no other cell", f); break; }
        json_t *back = json_object_get(json_array_get(list, (size_t)j), "sibling");
        if (!back || !json_is_integer(back) || json_integer_value(back) != s->id[idx]) {
            rc = st_error_set(err, ST_ERR_INVALID, f, "'%s': cells of a dividing pair must name each other", f);
            break;
        }
        if (s->age[idx] != s->age[j] || (s->P->has_cycle && s->age[idx] >= s->P->m)) {
            rc = st_error_set(err, ST_ERR_INVALID, f, "'%s': a dividing pair has equal ages below cycle.m", f);
            break;
        }
        if (s->type[idx] == s->type[j]) {
            rc = st_error_set(err, ST_ERR_INVALID, f, "'%s': a dividing pair is one prolif and one diff cell", f);
            break;
        }
        s->sib[idx] = j;
    }
    free(ix);
    if (rc) return rc;
    s->next_id = maxid + 1; /* over the final ids */
    return ST_OK;
}

st_status st_cells_init(st_sim *s, json_t *cells, st_error *err) {
    if (!cells) return st_error_set(err, ST_ERR_INVALID, "cells", "the scene needs 'cells' (grid or list)");
    if (!json_is_object(cells)) return st_error_set(err, ST_ERR_INVALID, "cells", "'cells' must be an object");
    static const char *const keys[] = {"grid", "list", NULL};
    if (check_keys(cells, keys, "cells", err)) return err->code;
    json_t *g = json_object_get(cells, "grid"), *l = json_object_get(cells, "list");
    if ((g != NULL) == (l != NULL))
        return st_error_set(err, ST_ERR_INVALID, "cells", "'cells' needs exactly one of 'grid' or 'list'");
    st_status rc = g ? init_grid(s, g, err) : init_list(s, l, err);
    if (rc) return rc;
    st_sim_wrap(s, s->pos);
    for (int i = 0; i < s->n; i++) {
        /* Anchors wrap with their cells. */
        double w = s->P->width, d = s->P->depth;
        s->anchor[2 * i] -= w * floor(s->anchor[2 * i] / w);
        s->anchor[2 * i + 1] -= d * floor(s->anchor[2 * i + 1] / d);
    }
    return ST_OK;
}

/* Remove cell i by moving the last cell into its slot; fixes sibling links. */
void st_cells_remove(st_sim *s, int i) {
    int last = s->n - 1;
    if (s->sib[i] >= 0) {
        s->sib[s->sib[i]] = -1;
        s->sib[i] = -1;
    }
    if (i != last) {
        memcpy(s->pos + 3 * i, s->pos + 3 * last, 3 * sizeof(double));
        memcpy(s->vel + 3 * i, s->vel + 3 * last, 3 * sizeof(double));
        memcpy(s->anchor + 2 * i, s->anchor + 2 * last, 2 * sizeof(double));
        s->age[i] = s->age[last];
        s->g1[i] = s->g1[last];
        s->type[i] = s->type[last];
        s->attached[i] = s->attached[last];
        s->id[i] = s->id[last];
        s->sib[i] = s->sib[last];
        if (s->sib[i] >= 0) s->sib[s->sib[i]] = i;
    }
    s->n--;
}
