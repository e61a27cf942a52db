/* handlers_jobs.c -- the /jobs routes. Bodies arrive validated against the
 * route table's schema (types, required, ranges); these handlers only check
 * combinations of fields, then translate into job commands and core calls. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "server.h"

/* The job named by {id}, or a 404 reply and NULL. Release with sd_job_release. */
static sd_job *sd_job_or_reply(sd_req *r) {
    sd_job *j = sd_job_get(r->params[0]);
    if (!j) sd_reply_error(r, "unknown_job", NULL, "no job \"%s\"", r->params[0]);
    return j;
}

static int sd_body_bool(sd_req *r, const char *name) { return json_is_true(json_object_get(r->body, name)); }

/* ----- POST /jobs ----------------------------------------------------------------- */

static st_sim *sd_sim_from_scene(sd_req *r, json_t *scene_arg, json_t *set, json_t *seed_v, char *origin,
                                 size_t ocap) {
    st_error err;
    memset(&err, 0, sizeof err);
    json_t *scene = st_scene_resolve(scene_arg, &err);
    if (!scene) {
        if (!err.field[0]) snprintf(err.field, sizeof err.field, "scene");
        if (err.code == ST_OK) err.code = ST_ERR_INVALID;
        sd_reply_core_error(r, &err);
        return NULL;
    }
    const char *key;
    json_t *v;
    json_object_foreach(set, key, v) {
        if (st_scene_override(scene, key, v, &err) != ST_OK) {
            if (!err.field[0]) snprintf(err.field, sizeof err.field, "%s", key);
            json_decref(scene);
            sd_reply_core_error(r, &err);
            return NULL;
        }
    }
    long long seed = seed_v ? (long long)json_integer_value(seed_v) : -1;
    st_sim *sim = st_sim_new_capped(scene, seed, sd_cfg.max_cells, &err);
    const char *name = json_string_value(json_object_get(scene, "name"));
    snprintf(origin, ocap, "scene %s", json_is_string(scene_arg) ? json_string_value(scene_arg)
                                       : name                    ? name
                                                                 : "(inline)");
    json_decref(scene);
    if (!sim) {
        if (err.code == ST_OK) st_error_set(&err, ST_ERR_INTERNAL, "scene", "st_sim_new failed without a reason");
        sd_reply_core_error(r, &err);
    }
    return sim;
}

static st_sim *sd_sim_from_snapshot(sd_req *r, json_t *from, json_t *set, char *origin, size_t ocap) {
    json_t *doc;
    if (json_is_string(from)) {
        doc = sd_snapshot_get(json_string_value(from));
        if (!doc) {
            sd_reply_error(r, "bad_field", "from_snapshot", "no snapshot \"%s\" (see GET /snapshots)",
                           json_string_value(from));
            return NULL;
        }
        snprintf(origin, ocap, "snapshot %s", json_string_value(from));
    } else {
        doc = json_incref(from);
        snprintf(origin, ocap, "snapshot (inline)");
    }
    st_error err;
    memset(&err, 0, sizeof err);
    st_sim *sim = st_sim_from_snapshot_capped(doc, set, sd_cfg.max_cells, &err);
    json_decref(doc);
    if (!sim) {
        if (err.code == ST_OK) st_error_set(&err, ST_ERR_INVALID, "from_snapshot", "not a restorable snapshot");
        sd_reply_core_error(r, &err);
    }
    return sim;
}

void sd_h_jobs_create(sd_req *r) {
    json_t *scene = json_object_get(r->body, "scene");
    json_t *from = json_object_get(r->body, "from_snapshot");
    json_t *seed = json_object_get(r->body, "seed");
    json_t *set = json_object_get(r->body, "set");
    json_t *start_v = json_object_get(r->body, "start");
    json_t *until = json_object_get(r->body, "until_hours");
    const char *field = NULL, *why = NULL;
    if (scene && from)
        field = "from_snapshot", why = "give either scene or from_snapshot, not both";
    else if (!scene && !from)
        field = "scene", why = "field \"scene\" (a preset name or a scene object) or \"from_snapshot\" is required";
    else if (from && seed)
        field = "seed", why = "seed cannot be combined with from_snapshot: the snapshot carries its random state";
    else if (until && json_is_false(start_v))
        field = "until_hours", why = "until_hours needs \"start\": true";
    else if (json_string_length(json_object_get(r->body, "label")) > 120)
        field = "label", why = "label is longer than 120 bytes";
    if (why) {
        sd_reply_error(r, "bad_field", field, "%s", why);
        return;
    }
    int start = json_is_true(start_v) || until;

    char origin[160] = "";
    st_sim *sim = from ? sd_sim_from_snapshot(r, from, set, origin, sizeof origin)
                       : sd_sim_from_scene(r, scene, set, seed, origin, sizeof origin);
    if (!sim) return;
    if (start) { /* sd_job_go's checks before the job exists: a rejected request leaves none behind */
        char msg[256];
        const char *f = NULL, *ecode =
            sd_go_check(from ? "the snapshot" : "the scene", st_sim_finished(sim), st_sim_time(sim), st_sim_dt(sim),
                        until ? SD_GO_UNTIL : SD_GO_END, until ? json_number_value(until) : 0, msg, sizeof msg, &f);
        if (ecode) {
            st_sim_free(sim);
            sd_reply_error(r, ecode, f ? f : "start", "%s", msg);
            return;
        }
    }
    const char *code;
    sd_job *j = sd_job_create(sim, json_string_value(json_object_get(r->body, "label")), origin, &code);
    if (!j) {
        if (strcmp(code, "too_many_jobs") == 0)
            sd_reply_error(r, code, NULL, "%d jobs exist already (--max-jobs); delete one first", sd_cfg.max_jobs);
        else
            sd_reply_error(r, code, NULL, "cannot create the job");
        return;
    }
    if (start) {
        char msg[256];
        const char *ecode = sd_job_go(j, until ? SD_GO_UNTIL : SD_GO_END, until ? json_number_value(until) : 0, 0,
                                      msg, sizeof msg, &field);
        if (ecode) {
            sd_job_delete(j);
            sd_reply_error(r, ecode, field, "%s", msg);
            return;
        }
    }
    sd_reply_json(r, 201, sd_job_json(j));
    sd_job_release(j);
}

/* ----- reads -------------------------------------------------------------------- */

void sd_h_jobs_list(sd_req *r) { sd_reply_json(r, 200, json_pack("{s:o}", "jobs", sd_jobs_json())); }

void sd_h_job_get(sd_req *r) {
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    sd_reply_json(r, 200, sd_job_json(j));
    sd_job_release(j);
}

/* A read performed by the job thread between two steps. */
typedef struct {
    int what;           /* 0 cells, 1 stats since, 2 snapshot */
    double since;
    json_t *doc;
    double t;
    long steps;
} sd_read_ctx;

static void sd_read_fn(sd_job *j, st_sim *sim, void *arg) {
    sd_read_ctx *c = arg;
    switch (c->what) {
    case 0: c->doc = st_sim_cells_json(sim); break;
    case 1: c->doc = st_sim_stats_json(sim, c->since); break;
    default: c->doc = st_sim_snapshot(sim); break;
    }
    c->t = st_sim_time(sim);
    c->steps = st_sim_steps(sim);
}

/* Run a read in the job thread; replies with an error and returns 0 on failure. */
static int sd_job_read(sd_req *r, sd_job *j, sd_read_ctx *c) {
    if (sd_job_call(j, sd_read_fn, c, 0) != 0) {
        sd_reply_error(r, "unknown_job", NULL, "job \"%s\" was deleted", sd_job_id(j));
        return 0;
    }
    if (!c->doc) {
        sd_reply_error(r, "no_memory", NULL, "the core returned nothing");
        return 0;
    }
    return 1;
}

void sd_h_job_cells(sd_req *r) {
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    sd_read_ctx c = {.what = 0};
    if (sd_job_read(r, j, &c)) sd_reply_json(r, 200, c.doc);
    sd_job_release(j);
}

void sd_h_job_stats(sd_req *r) {
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    const char *since = sd_req_query(r, "since");
    size_t len = 0;
    char *text = since ? NULL : sd_job_stats_text(j, &len);
    if (text) {
        /* The document the job thread published: no wait for a step. */
        free(r->reply);
        r->reply = text;
        r->reply_len = len;
        r->status = 200;
        r->ctype = "application/json";
    } else {
        sd_read_ctx c = {.what = 1, .since = since ? strtod(since, NULL) : -INFINITY};
        if (sd_job_read(r, j, &c)) sd_reply_json(r, 200, c.doc);
    }
    sd_job_release(j);
}

/* ----- commands ------------------------------------------------------------------- */

static void sd_reply_go(sd_req *r, sd_job *j, sd_go_kind kind, double amount) {
    char msg[512];
    const char *field;
    const char *code = sd_job_go(j, kind, amount, sd_body_bool(r, "wait"), msg, sizeof msg, &field);
    if (code) sd_reply_error(r, code, field, "%s", msg);
    else sd_reply_json(r, 200, sd_job_json(j));
}

void sd_h_job_step(sd_req *r) {
    json_t *steps = json_object_get(r->body, "steps");
    json_t *hours = json_object_get(r->body, "hours");
    if (steps && hours) {
        sd_reply_error(r, "bad_field", "hours", "give either steps or hours, not both");
        return;
    }
    if (!steps && !hours) {
        sd_reply_error(r, "bad_field", "steps", "field \"steps\" or \"hours\" is required");
        return;
    }
    if (steps && json_integer_value(steps) > 1000000000000LL) {
        sd_reply_error(r, "bad_field", "steps", "steps must be at most 1e12");
        return;
    }
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    if (steps) sd_reply_go(r, j, SD_GO_STEPS, (double)json_integer_value(steps));
    else sd_reply_go(r, j, SD_GO_HOURS, json_number_value(hours));
    sd_job_release(j);
}

void sd_h_job_run(sd_req *r) {
    json_t *until = json_object_get(r->body, "until_hours");
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    sd_reply_go(r, j, until ? SD_GO_UNTIL : SD_GO_END, until ? json_number_value(until) : 0);
    sd_job_release(j);
}

void sd_h_job_resume(sd_req *r) {
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    sd_reply_go(r, j, SD_GO_RESUME, 0);
    sd_job_release(j);
}

void sd_h_job_pause(sd_req *r) {
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    char msg[256];
    const char *code = sd_job_pause(j, msg, sizeof msg);
    if (code) sd_reply_error(r, code, NULL, "%s", msg);
    else sd_reply_json(r, 200, sd_job_json(j));
    sd_job_release(j);
}

typedef struct {
    json_t *overrides;
    st_error err;
    st_status rc;
} sd_set_ctx;

static void sd_set_fn(sd_job *j, st_sim *sim, void *arg) {
    sd_set_ctx *c = arg;
    c->rc = st_sim_set(sim, c->overrides, &c->err);
    if (c->rc == ST_OK) sd_job_publish_now(j, sim);
}

void sd_h_job_set(sd_req *r) {
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    sd_set_ctx c;
    memset(&c, 0, sizeof c);
    c.overrides = json_object_get(r->body, "set");
    int rc = sd_job_call(j, sd_set_fn, &c, 1);
    if (rc < 0) sd_reply_error(r, "unknown_job", NULL, "job \"%s\" was deleted", sd_job_id(j));
    else if (rc > 0) sd_reply_error(r, "wrong_state", NULL, "job %s is running; pause it first", sd_job_id(j));
    else if (c.rc != ST_OK) sd_reply_core_error(r, &c.err);
    else sd_reply_json(r, 200, sd_job_json(j));
    sd_job_release(j);
}

void sd_h_job_snapshot(sd_req *r) {
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    sd_read_ctx c = {.what = 2};
    if (sd_job_read(r, j, &c)) {
        char sid[32];
        int rc = sd_snapshot_add(c.doc, sd_job_id(j), c.t, c.steps, sid, sizeof sid, 0);
        if (rc == -2)
            sd_reply_error(r, "too_many_snapshots", NULL,
                           "the stored snapshots are at --max-snapshots (%d) or --max-snapshot-bytes (%zu); delete "
                           "some first (DELETE /snapshots/{sid})",
                           sd_cfg.max_snaps, sd_cfg.max_snap_bytes);
        else if (rc != 0)
            sd_reply_error(r, "no_memory", NULL, "cannot store the snapshot");
        else
            sd_reply_json(r, 201, json_pack("{s:s, s:f, s:I, s:s}", "snapshot", sid, "t", c.t, "steps",
                                            (json_int_t)c.steps, "job", sd_job_id(j)));
    }
    sd_job_release(j);
}

void sd_h_job_delete(sd_req *r) {
    sd_job *j = sd_job_or_reply(r);
    if (!j) return;
    char id[32];
    snprintf(id, sizeof id, "%s", sd_job_id(j));
    if (sd_job_delete(j)) sd_reply_json(r, 200, json_pack("{s:s, s:b}", "id", id, "deleted", 1));
    else sd_reply_error(r, "unknown_job", NULL, "job \"%s\" was deleted already", id);
}
