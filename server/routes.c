/* routes.c -- THE route table and the dispatcher.
 *
 * Each route is described once: method, path pattern, handler, flags, body
 * and query schema, and what it returns (for GET /openapi.json). Everything
 * that can be checked without the job -- unknown path (404), wrong method
 * (405), token (401), body size (413), JSON syntax (400 bad_json), unknown,
 * missing or mistyped fields (400 bad_field) -- is rejected here, before any
 * handler runs. Handlers then only translate the request into core calls. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "server.h"

/* ----- schemas ------------------------------------------------------------ */

static const sd_field F_NONE[] = {{NULL, 0, 0, NULL}};

static const sd_field F_JOB_CREATE[] = {
    {"scene", SD_T_STRING | SD_T_OBJECT, 0,
     "A preset name (GET /scenes) or a scene object. Required unless from_snapshot is given."},
    {"seed", SD_T_INTEGER, SD_F_NONNEG, "Seed of the random numbers; default: the scene's."},
    {"set", SD_T_OBJECT, 0, "Overrides {\"dotted.path\": value} applied to the scene (or the snapshot's scene)."},
    {"from_snapshot", SD_T_STRING | SD_T_OBJECT, 0,
     "A snapshot id (GET /snapshots) or a snapshot document: the job continues from it (forking)."},
    {"start", SD_T_BOOL, 0, "Start running right away (to the end of the protocol, or until_hours). Default: false."},
    {"until_hours", SD_T_NUMBER, SD_F_NONNEG, "With start: run until this simulated time, h."},
    {"label", SD_T_STRING, 0, "A free label shown in job listings."},
    {NULL, 0, 0, NULL},
};

static const sd_field F_STEP[] = {
    {"steps", SD_T_INTEGER, SD_F_POSITIVE, "Number of event steps (one of steps or hours)."},
    {"hours", SD_T_NUMBER, SD_F_POSITIVE, "Simulated hours to advance (one of steps or hours)."},
    {"wait", SD_T_BOOL, 0, "Block until the steps are done and return the job. Default: false."},
    {NULL, 0, 0, NULL},
};

static const sd_field F_RUN[] = {
    {"until_hours", SD_T_NUMBER, SD_F_NONNEG, "Run until this simulated time, h. Default: the end of the protocol."},
    {"wait", SD_T_BOOL, 0, "Block until the job stops running. Default: false."},
    {NULL, 0, 0, NULL},
};

static const sd_field F_RESUME[] = {
    {"wait", SD_T_BOOL, 0, "Block until the job stops running. Default: false."},
    {NULL, 0, 0, NULL},
};

static const sd_field F_SET[] = {
    {"set", SD_T_OBJECT, SD_F_REQUIRED, "Overrides {\"dotted.path\": value}, validated as a whole by the core."},
    {NULL, 0, 0, NULL},
};

static const sd_field F_BENCH[] = {
    {"scene", SD_T_STRING | SD_T_OBJECT, 0,
     "A preset name or scene object to benchmark as the only case; default: the events-off and membrane cases."},
    {"quick", SD_T_BOOL, 0, "Fewer settings (about a minute). Default: false."},
    {"hours", SD_T_NUMBER, SD_F_POSITIVE, "Simulated span of the mechanics cases, h, at most 48. Default: 12 for events-off, 2 for the membrane case and a posted scene; 2 with quick."},
    {"seeds", SD_T_INTEGER, SD_F_POSITIVE, "Seeds of the dt-bias study. Default: 8."},
    {"bias_hours", SD_T_NUMBER, SD_F_POSITIVE, "Protocol length of the dt-bias study, h. Default: 12."},
    {"bias", SD_T_BOOL, 0, "Run the dt-bias study of the headline statistic. Default: true."},
    {"case", SD_T_STRING, 0, "Without a scene: \"events-off\", \"membrane\" or \"both\" (default)."},
    {"repeats", SD_T_INTEGER, SD_F_POSITIVE, "Timed repeats of every row, 1..16 (the median is reported). Default: 3, 1 with quick."},
    {NULL, 0, 0, NULL},
};

static const sd_field Q_STATS[] = {
    {"since", SD_T_NUMBER, 0, "Only series samples with t > since (h)."},
    {NULL, 0, 0, NULL},
};

/* ----- the table ------------------------------------------------------------ */

#define JOB_ERR "unknown_job unauthorized"

const sd_route sd_routes[] = {
    {"GET", "/health", sd_h_health, SD_R_PUBLIC, NULL, NULL, 200, "",
     "Liveness; needs no token.", "{\"status\": \"ok\", \"version\", \"jobs\", \"running\", \"uptime_s\"}"},
    {"GET", "/openapi.json", sd_h_openapi, 0, NULL, NULL, 200, "unauthorized",
     "This API, described (OpenAPI 3.0).", "The OpenAPI document."},
    {"GET", "/params", sd_h_params, 0, NULL, NULL, 200, "unauthorized",
     "Every scene parameter: path, type, default, range, doc.", "{\"params\": [...]} from the core's descriptor table."},
    {"GET", "/scenes", sd_h_scenes, 0, NULL, NULL, 200, "unauthorized",
     "The preset scenes.", "{\"scenes\": [{\"name\", \"description\"}, ...]}"},
    {"GET", "/scenes/{name}", sd_h_scene, 0, NULL, NULL, 200, "unknown_scene unauthorized",
     "One preset's full scene JSON.", "The scene object."},
    {"POST", "/jobs", sd_h_jobs_create, SD_R_BODY, F_JOB_CREATE, NULL, 201,
     "bad_json bad_field invalid_scene wrong_state too_large too_many_jobs shutting_down unauthorized",
     "Create a job from a preset, a scene object or a snapshot (fork), with overrides and a seed.",
     "The job, as GET /jobs/{id}."},
    {"GET", "/jobs", sd_h_jobs_list, 0, NULL, NULL, 200, "unauthorized",
     "All jobs.", "{\"jobs\": [job, ...]}"},
    {"GET", "/jobs/{id}", sd_h_job_get, 0, NULL, NULL, 200, JOB_ERR,
     "A job: state, time, steps, cells, wall time, message and progress.",
     "{\"id\", \"state\": paused|running|finished|unstable|failed, \"t\", \"steps\", \"cells\", \"wall_s\", "
     "\"message\", \"progress\": {\"target_t\", \"steps_per_s\", \"eta_s\", \"components\", \"phase\"}, ...}"},
    {"DELETE", "/jobs/{id}", sd_h_job_delete, 0, NULL, NULL, 200, JOB_ERR,
     "Stop the job at its next step boundary and free it.", "{\"id\", \"deleted\": true}"},
    {"POST", "/jobs/{id}/step", sd_h_job_step, SD_R_BODY, F_STEP, NULL, 200,
     "bad_json bad_field wrong_state too_large " JOB_ERR,
     "Advance by a number of steps or hours in the job's thread.", "The job (after the steps when wait)."},
    {"POST", "/jobs/{id}/run", sd_h_job_run, SD_R_BODY, F_RUN, NULL, 200,
     "bad_json bad_field wrong_state too_large " JOB_ERR,
     "Run until a time or the end of the protocol in the job's thread.", "The job."},
    {"POST", "/jobs/{id}/pause", sd_h_job_pause, SD_R_BODY, F_NONE, NULL, 200,
     "bad_json bad_field wrong_state " JOB_ERR,
     "Pause a running job at its next step boundary; returns once it has stopped.", "The job, paused."},
    {"POST", "/jobs/{id}/resume", sd_h_job_resume, SD_R_BODY, F_RESUME, NULL, 200,
     "bad_json bad_field wrong_state " JOB_ERR,
     "Resume a paused, unstable or failed job towards its last target (default: end of protocol).", "The job."},
    {"POST", "/jobs/{id}/set", sd_h_job_set, SD_R_BODY, F_SET, NULL, 200,
     "bad_json bad_field invalid_scene wrong_state too_large " JOB_ERR,
     "Change parameters of a job that is not running (e.g. a smaller dt after `unstable`).", "The job."},
    {"POST", "/jobs/{id}/snapshot", sd_h_job_snapshot, SD_R_BODY, F_NONE, NULL, 201,
     "bad_json bad_field no_memory too_many_snapshots " JOB_ERR,
     "Snapshot the job between two steps (a running job keeps running).",
     "{\"snapshot\": SID, \"t\", \"steps\", \"job\"}"},
    {"GET", "/jobs/{id}/stats", sd_h_job_stats, 0, NULL, Q_STATS, 200, "bad_field " JOB_ERR,
     "Statistics: the latest values and the sampled series (published by the job thread).",
     "{\"latest\": {...}, \"series\": {\"t\": [...], ...}, \"height_at_m_end\": {...}}"},
    {"GET", "/jobs/{id}/cells", sd_h_job_cells, 0, NULL, NULL, 200, JOB_ERR,
     "The cell dump, taken between two steps.", "{\"t\", \"cells\": [{\"id\", \"type\", \"x\", \"y\", \"z\", \"age\", \"attached\"}]}"},
    {"GET", "/snapshots", sd_h_snapshots_list, 0, NULL, NULL, 200, "unauthorized",
     "The stored snapshots.", "{\"snapshots\": [{\"snapshot\", \"job\", \"t\", \"steps\", \"bytes\", \"created\"}]}"},
    {"GET", "/snapshots/{sid}", sd_h_snapshot_get, 0, NULL, NULL, 200, "unknown_snapshot unauthorized",
     "A snapshot document: restorable with POST /jobs {\"from_snapshot\": ...}.", "The snapshot document."},
    {"DELETE", "/snapshots/{sid}", sd_h_snapshot_delete, 0, NULL, NULL, 200, "unknown_snapshot unauthorized",
     "Forget a snapshot (and its file in --state-dir).", "{\"snapshot\", \"deleted\": true}"},
    {"POST", "/bench/numerics", sd_h_bench_create, SD_R_BODY, F_BENCH, NULL, 202,
     "bad_json bad_field invalid_scene too_large too_many_jobs unauthorized",
     "Start the work-precision report (docs/numerics.md) in a thread; poll GET /bench/numerics/{id}.",
     "{\"id\", \"state\": \"running\", \"options\"}"},
    {"GET", "/bench/numerics", sd_h_bench_list, 0, NULL, NULL, 200, "unauthorized",
     "The numerics benchmarks started so far.", "{\"benchmarks\": [{\"id\", \"state\", \"wall_s\"}]}"},
    {"GET", "/bench/numerics/{id}", sd_h_bench_get, 0, NULL, NULL, 200, "unknown_bench unauthorized",
     "A numerics benchmark: state running|done|failed, and the report once done.",
     "{\"id\", \"state\", \"wall_s\", \"report\"?: {...}, \"message\"?}"},
    {NULL, NULL, NULL, 0, NULL, NULL, 0, NULL, NULL, NULL},
};

/* ----- matching ------------------------------------------------------------ */

/* Match path against pattern, capturing {x} segments into params. */
static int sd_match(const char *pattern, const char *path, char params[][SD_PARAM_LEN]) {
    int np = 0;
    const char *p = pattern, *s = path;
    while (*p && *s) {
        if (*p != '/' || *s != '/') return 0;
        p++, s++;
        const char *pe = strchr(p, '/'), *se = strchr(s, '/');
        size_t pl = pe ? (size_t)(pe - p) : strlen(p), sl = se ? (size_t)(se - s) : strlen(s);
        if (pl > 1 && p[0] == '{') {
            if (sl == 0 || sl >= SD_PARAM_LEN || np >= SD_MAX_PARAMS) return 0;
            memcpy(params[np], s, sl);
            params[np][sl] = 0;
            np++;
        } else if (pl != sl || memcmp(p, s, pl) != 0) {
            return 0;
        }
        p += pl, s += sl;
    }
    return *p == 0 && *s == 0;
}

static int sd_method_is(const char *route_method, const char *method) {
    if (strcmp(route_method, method) == 0) return 1;
    return strcmp(route_method, "GET") == 0 && strcmp(method, "HEAD") == 0;
}

/* ----- auth ---------------------------------------------------------------- */

/* Constant-time comparison of the presented token with --token. */
static int sd_token_ok(sd_req *r) {
    if (!sd_cfg.token) return 1;
    const char *h = sd_req_header(r, "Authorization");
    if (!h || strncasecmp(h, "Bearer ", 7) != 0) return 0;
    h += 7;
    while (*h == ' ') h++;
    size_t a = strlen(h), b = strlen(sd_cfg.token);
    unsigned diff = (unsigned)(a ^ b);
    for (size_t i = 0; i < a; i++) diff |= (unsigned char)h[i] ^ (unsigned char)sd_cfg.token[b ? i % b : 0];
    return diff == 0;
}

/* ----- schema checks ------------------------------------------------------- */

static const char *sd_type_name(unsigned t) {
    switch (t) {
    case SD_T_STRING: return "a string";
    case SD_T_OBJECT: return "an object";
    case SD_T_NUMBER: return "a number";
    case SD_T_INTEGER: return "an integer";
    case SD_T_BOOL: return "a boolean";
    case SD_T_STRING | SD_T_OBJECT: return "a string or an object";
    default: return "of another type";
    }
}

static int sd_type_ok(json_t *v, unsigned types) {
    if ((types & SD_T_STRING) && json_is_string(v)) return 1;
    if ((types & SD_T_OBJECT) && json_is_object(v)) return 1;
    if ((types & SD_T_NUMBER) && json_is_number(v)) return 1;
    if ((types & SD_T_INTEGER) && json_is_integer(v)) return 1;
    if ((types & SD_T_BOOL) && json_is_boolean(v)) return 1;
    return 0;
}

/* Check a number against the field's flags; 1 if fine. */
static int sd_range_ok(const sd_field *f, double x, const char **why) {
    if (!isfinite(x)) return *why = "must be finite", 0;
    if ((f->flags & SD_F_POSITIVE) && !(x > 0)) return *why = "must be > 0", 0;
    if ((f->flags & SD_F_NONNEG) && !(x >= 0)) return *why = "must be >= 0", 0;
    return 1;
}

/* Validate a body object against its schema; replies and returns 0 on error. */
static int sd_check_body(sd_req *r, json_t *obj, const sd_field *fields) {
    const char *key;
    json_t *v;
    json_object_foreach(obj, key, v) {
        const sd_field *f = fields;
        while (f->name && strcmp(f->name, key) != 0) f++;
        if (!f->name) {
            char list[256] = "";
            for (const sd_field *g = fields; g->name; g++) {
                if (list[0]) strncat(list, ", ", sizeof list - strlen(list) - 1);
                strncat(list, g->name, sizeof list - strlen(list) - 1);
            }
            sd_reply_error(r, "bad_field", key, "unknown field \"%s\" (this route takes: %s)", key,
                           list[0] ? list : "no fields");
            return 0;
        }
        if (!sd_type_ok(v, f->types)) {
            sd_reply_error(r, "bad_field", key, "field \"%s\" must be %s", key, sd_type_name(f->types));
            return 0;
        }
        const char *why = NULL;
        if (json_is_number(v) && !sd_range_ok(f, json_number_value(v), &why)) {
            sd_reply_error(r, "bad_field", key, "field \"%s\" %s", key, why);
            return 0;
        }
    }
    for (const sd_field *f = fields; f->name; f++)
        if ((f->flags & SD_F_REQUIRED) && !json_object_get(obj, f->name)) {
            sd_reply_error(r, "bad_field", f->name, "field \"%s\" is required", f->name);
            return 0;
        }
    return 1;
}

/* Validate query arguments that the route declares; others are ignored. */
static int sd_check_query(sd_req *r, const sd_field *fields) {
    for (const sd_field *f = fields; f && f->name; f++) {
        const char *v = sd_req_query(r, f->name);
        if (!v) {
            if (f->flags & SD_F_REQUIRED) {
                sd_reply_error(r, "bad_field", f->name, "query argument \"%s\" is required", f->name);
                return 0;
            }
            continue;
        }
        if (f->types & (SD_T_NUMBER | SD_T_INTEGER)) {
            char *end = NULL;
            double x = strtod(v, &end);
            const char *why = NULL;
            if (!*v || *end || ((f->types & SD_T_INTEGER) && x != floor(x))) {
                sd_reply_error(r, "bad_field", f->name, "query argument \"%s\" must be %s, not \"%.64s\"", f->name,
                               sd_type_name(f->types & (SD_T_NUMBER | SD_T_INTEGER)), v);
                return 0;
            }
            if (!sd_range_ok(f, x, &why)) {
                sd_reply_error(r, "bad_field", f->name, "query argument \"%s\" %s", f->name, why);
                return 0;
            }
        }
    }
    return 1;
}

/* The key of the member whose value ends near byte pos of a body that
 * failed to parse (a number out of range: "seed": 1e400), into out; 0 when
 * there is none (the value is not an object member). Best effort: the
 * member's own key, not its whole path. */
static int sd_key_before(const char *b, size_t len, size_t pos, char *out, size_t cap) {
    if (pos > len) pos = len;
    long k = (long)pos - 1;
    while (k >= 0 && b[k] != ':' && b[k] != ',' && b[k] != '{' && b[k] != '[') k--; /* back over the value */
    if (k < 0 || b[k] != ':') return 0;
    k--;
    while (k >= 0 && strchr(" \t\r\n", b[k])) k--;
    if (k < 1 || b[k] != '"') return 0;
    long e = k--;
    while (k >= 0 && !(b[k] == '"' && (k == 0 || b[k - 1] != '\\'))) k--;
    if (k < 0 || e - k - 1 <= 0 || (size_t)(e - k - 1) >= cap) return 0;
    memcpy(out, b + k + 1, (size_t)(e - k - 1));
    out[e - k - 1] = 0;
    return 1;
}

/* Parse the raw body into r->body (an object; empty body = {}). */
static int sd_parse_body(sd_req *r) {
    size_t i = 0;
    while (i < r->body_len && strchr(" \t\r\n", r->body_data[i])) i++;
    if (!r->body_data || i == r->body_len) {
        r->body = json_object();
        return 1;
    }
    json_error_t e;
    r->body = json_loadb(r->body_data, r->body_len, JSON_REJECT_DUPLICATES, &e);
    if (!r->body) {
        char key[128];
        if ((strstr(e.text, "overflow") || strstr(e.text, "too big")) &&
            sd_key_before(r->body_data, r->body_len, (size_t)e.position, key, sizeof key)) {
            sd_reply_error(r, "bad_field", key, "'%s' is out of range (line %d, column %d: %s)", key, e.line, e.column,
                           e.text);
            return 0;
        }
        sd_reply_error(r, "bad_json", NULL, "malformed JSON at line %d, column %d: %s", e.line, e.column, e.text);
        return 0;
    }
    if (!json_is_object(r->body)) {
        sd_reply_error(r, "bad_json", NULL, "the body must be a JSON object");
        return 0;
    }
    return 1;
}

/* ----- dispatch ------------------------------------------------------------ */

void sd_dispatch(sd_req *r) {
    const sd_route *hit = NULL;
    int path_known = 0;
    char allow[64] = "";
    for (const sd_route *rt = sd_routes; rt->method; rt++) {
        char params[SD_MAX_PARAMS][SD_PARAM_LEN];
        if (!sd_match(rt->pattern, r->path, params)) continue;
        path_known = 1;
        if (!strstr(allow, rt->method)) {
            if (allow[0]) strncat(allow, ", ", sizeof allow - strlen(allow) - 1);
            strncat(allow, rt->method, sizeof allow - strlen(allow) - 1);
            if (strcmp(rt->method, "GET") == 0) strncat(allow, ", HEAD", sizeof allow - strlen(allow) - 1);
        }
        if (!hit && sd_method_is(rt->method, r->method)) {
            hit = rt;
            memcpy(r->params, params, sizeof params);
        }
    }
    if (strcmp(r->method, "OPTIONS") == 0 && sd_cfg.cors) {
        /* CORS preflight: answered without a token, as browsers send none. */
        snprintf(r->allow, sizeof r->allow, "%s", path_known ? allow : "GET, HEAD");
        sd_reply_text(r, 204, "", 0);
        return;
    }
    if (!path_known) {
        if (strcmp(r->method, "GET") == 0 || strcmp(r->method, "HEAD") == 0) {
            if (r->body_too_large) {
                sd_reply_error(r, "too_large", NULL, "the body exceeds %zu bytes", sd_cfg.max_body);
                return;
            }
            sd_static_serve(r);
            return;
        }
        sd_reply_error(r, "not_found", NULL, "no route %s %s", r->method, r->path);
        return;
    }
    if (!hit) {
        snprintf(r->allow, sizeof r->allow, "%s", allow);
        sd_reply_error(r, "method_not_allowed", NULL, "%s is not allowed on %s (allowed: %s)", r->method, r->path,
                       allow);
        return;
    }
    r->route = hit;
    if (!(hit->flags & SD_R_PUBLIC) && !sd_token_ok(r)) {
        sd_reply_error(r, "unauthorized", NULL, "missing or wrong \"Authorization: Bearer TOKEN\" header");
        return;
    }
    if (r->body_too_large) {
        sd_reply_error(r, "too_large", NULL, "the body exceeds %zu bytes (--max-body)", sd_cfg.max_body);
        return;
    }
    if (hit->flags & SD_R_BODY) {
        if (!sd_parse_body(r)) return;
        if (!sd_check_body(r, r->body, hit->body)) return;
    }
    if (!sd_check_query(r, hit->query)) return;
    hit->handler(r);
    if (!r->reply && r->reply_fd < 0) sd_reply_error(r, "internal", NULL, "handler for %s gave no reply", hit->pattern);
}
