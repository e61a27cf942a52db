/* server.h -- private interfaces of stratumd, the Stratum daemon.
 *
 * Layers, in the order a request meets them:
 *   http.c      libmicrohttpd glue: sockets, body accumulation, limits.
 *   routes.c    THE route table; matching, auth, body/query schema, dispatch.
 *   handlers_*  translate a validated request into job/core calls.
 *   jobs.c      one thread per job; the only code that touches an st_sim.
 *   snapshots.c the snapshot store (memory, and --state-dir on disk).
 *   errors.c    the one error-reply function and the table of error codes.
 *   static.c    files under --web, nothing else.
 *   openapi.c   GET /openapi.json, generated from the route and error tables.
 * Every symbol shared between files carries the sd_ prefix. */
#ifndef STRATUM_SERVER_H
#define STRATUM_SERVER_H

#include <jansson.h>
#include <stddef.h>

#include "stratum/sim.h"

/* ===== Configuration (main.c) ========================================== */

typedef struct sd_config {
    char bind[64];            /* Listen address. Default: 127.0.0.1. */
    int port;                 /* Listen port (0 = any free port). Default: 8750. */
    const char *state_dir;    /* Snapshots are written here as SID.json. Default: none. */
    const char *token;        /* Bearer token required on every API route but GET /health. */
    int max_jobs;             /* Jobs alive at once. Default: 32. */
    int max_cells;            /* Cells per job at most (its limits.max_cells; st_sim_new_capped). Default: 1 000 000. */
    int max_snaps;            /* Snapshots stored at once (POST /jobs/{id}/snapshot). Default: 256. */
    size_t max_snap_bytes;    /* Their total size, bytes. Default: 4 GiB. */
    char web_dir[4096];       /* Static files (the dashboard), realpath. Default: ./web. */
    int have_web;             /* 1 when web_dir exists. */
    size_t max_body;          /* Largest request body, bytes. Default: 16 MiB. */
    int max_conns;            /* Concurrent connections. Default: 128. */
    int timeout_s;            /* Idle connection timeout, s. Default: 60. */
    int header_timeout_s;     /* A request head must arrive within this, s (0: no limit). Default: 20. */
    const char *cors;         /* Access-Control-Allow-Origin value, or NULL (none). */
    int verbose;              /* Log one line per request to stderr. */
} sd_config;

extern sd_config sd_cfg;      /* Filled once by main() before any thread starts. */
extern double sd_started;     /* sd_now() at start. */

/* ===== Requests and replies (routes.c, errors.c) ====================== */

#define SD_MAX_PARAMS 2
#define SD_PARAM_LEN 128

typedef struct sd_route sd_route;

typedef struct sd_req {
    /* In: filled by http.c. */
    const char *method;
    const char *path;           /* Decoded path, no query string. */
    void *conn;                 /* struct MHD_Connection *, for sd_req_query/header only. */
    const char *body_data;      /* Raw body (NUL-terminated), or NULL. */
    size_t body_len;
    int body_too_large;         /* The body exceeded --max-body. */
    /* Filled by dispatch. */
    const sd_route *route;
    char params[SD_MAX_PARAMS][SD_PARAM_LEN]; /* {id}, {name}, {sid}: in pattern order. */
    json_t *body;               /* Validated JSON object (borrowed by handlers), or NULL. */
    /* Out: exactly one reply per request. */
    int status;
    char *reply;                /* malloc'ed reply body. */
    size_t reply_len;
    const char *ctype;          /* Content-Type of reply. */
    int reply_fd;               /* Static files: an open fd of reply_fd_size bytes, or -1. */
    size_t reply_fd_size;
    char allow[64];             /* Allow header value (405, OPTIONS), or "". */
    int www_auth;               /* Add WWW-Authenticate (401). */
} sd_req;

/* A query-string argument, or NULL. */
const char *sd_req_query(sd_req *r, const char *name);
/* A request header, or NULL. */
const char *sd_req_header(sd_req *r, const char *name);

/* Reply with a JSON value (stolen) and a status. */
void sd_reply_json(sd_req *r, int status, json_t *v);
/* Reply with an already serialised JSON text (copied). */
void sd_reply_text(sd_req *r, int status, const char *json_text, size_t len);
/* THE error reply: {"error": {"code", "message", "field"?}}; the HTTP status
 * comes from the code's row in the error table. field may be NULL or "". */
void sd_reply_error(sd_req *r, const char *code, const char *field, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));
/* Map a core error to a reply (invalid -> 400 invalid_scene with the field, ...). */
void sd_reply_core_error(sd_req *r, const st_error *err);

typedef struct sd_error_code {
    const char *code;
    int status;
    const char *doc;
} sd_error_code;
extern const sd_error_code sd_error_codes[]; /* Terminated by code == NULL. */

/* ===== The route table (routes.c) ====================================== */

enum {                          /* Field types, a bit set. */
    SD_T_STRING = 1, SD_T_OBJECT = 2, SD_T_NUMBER = 4, SD_T_INTEGER = 8, SD_T_BOOL = 16
};
enum {                          /* Field flags. */
    SD_F_REQUIRED = 1,          /* Must be present. */
    SD_F_POSITIVE = 2,          /* Number > 0. */
    SD_F_NONNEG = 4             /* Number >= 0. */
};
enum {                          /* Route flags. */
    SD_R_PUBLIC = 1,            /* No token needed. */
    SD_R_BODY = 2               /* Takes a JSON object body (may be empty). */
};

typedef struct sd_field {
    const char *name;
    unsigned types, flags;
    const char *doc;
} sd_field;

typedef void (*sd_handler)(sd_req *r);

struct sd_route {
    const char *method;
    const char *pattern;        /* "/jobs/{id}/step": {x} matches one segment. */
    sd_handler handler;
    unsigned flags;
    const sd_field *body;       /* Body fields, {NULL} terminated; unknown ones are rejected. */
    const sd_field *query;      /* Query arguments, {NULL} terminated; others are ignored. */
    int ok_status;              /* Status of success (for the API docs). */
    const char *errors;         /* Space-separated error codes it may return (docs). */
    const char *summary;
    const char *reply_doc;      /* What the reply holds (docs). */
};

extern const sd_route sd_routes[]; /* Terminated by method == NULL. */

/* Handlers (handlers_*.c), named after their routes. */
void sd_h_health(sd_req *r);
void sd_h_openapi(sd_req *r);
void sd_h_params(sd_req *r);
void sd_h_scenes(sd_req *r);
void sd_h_scene(sd_req *r);
void sd_h_jobs_create(sd_req *r);
void sd_h_jobs_list(sd_req *r);
void sd_h_job_get(sd_req *r);
void sd_h_job_delete(sd_req *r);
void sd_h_job_step(sd_req *r);
void sd_h_job_run(sd_req *r);
void sd_h_job_pause(sd_req *r);
void sd_h_job_resume(sd_req *r);
void sd_h_job_set(sd_req *r);
void sd_h_job_snapshot(sd_req *r);
void sd_h_job_stats(sd_req *r);
void sd_h_job_cells(sd_req *r);
void sd_h_snapshots_list(sd_req *r);
void sd_h_snapshot_get(sd_req *r);
void sd_h_snapshot_delete(sd_req *r);
void sd_h_bench_create(sd_req *r);
void sd_h_bench_list(sd_req *r);
void sd_h_bench_get(sd_req *r);

/* Route one complete request: fills the reply of r. */
void sd_dispatch(sd_req *r);

/* ===== HTTP (http.c) =================================================== */

int sd_http_start(void);        /* 0 or -1 (printed). */
void sd_http_stop(void);
int sd_http_port(void);         /* The bound port. */

/* ===== Static files (static.c) ========================================= */

/* Serve GET path from the web dir: a file, or 404 not_found. */
void sd_static_serve(sd_req *r);

/* ===== Jobs (jobs.c) =================================================== */

typedef struct sd_job sd_job;

int sd_jobs_init(void);
/* Pause every running job at its next step boundary and release waiters. */
void sd_jobs_pause_all(void);
/* Call fn on every job (oldest first), each held by a reference. */
void sd_jobs_foreach(void (*fn)(sd_job *j, void *ctx), void *ctx);
/* Stop all job threads and free everything (after the HTTP server stopped). */
void sd_jobs_free_all(void);
int sd_jobs_count(void);
int sd_jobs_running(void);

/* Create a job owning sim (taken even on failure). label may be NULL.
 * Returns the job with one reference held, or NULL with *code set
 * ("too_many_jobs", "shutting_down", "internal"). */
sd_job *sd_job_create(st_sim *sim, const char *label, const char *origin, const char **code);
/* Look up by id: a new reference or NULL. */
sd_job *sd_job_get(const char *id);
void sd_job_release(sd_job *j);
const char *sd_job_id(const sd_job *j);
/* Summary as shown by GET /jobs/{id}. */
json_t *sd_job_json(sd_job *j);
/* All jobs' summaries, oldest first. */
json_t *sd_jobs_json(void);

typedef enum { SD_GO_STEPS, SD_GO_HOURS, SD_GO_UNTIL, SD_GO_END, SD_GO_RESUME } sd_go_kind;
/* Start stepping in the job's thread. Returns NULL on success or an error
 * code ("wrong_state", "bad_field") with a message in msg (and the field in
 * *field). When wait, blocks until the job stops running. */
/* The state checks of sd_job_go on their own (a finished protocol, until_hours not ahead), for a job
 * not yet created (what names it in the message): NULL, or the error code with msg and *field. */
const char *sd_go_check(const char *what, int finished, double t, double dt, sd_go_kind kind, double amount, char *msg,
                        size_t cap, const char **field);
const char *sd_job_go(sd_job *j, sd_go_kind kind, double amount, int wait,
                      char *msg, size_t msgcap, const char **field);
/* Pause a running job at the next step boundary; returns once it stopped.
 * NULL or "wrong_state". */
const char *sd_job_pause(sd_job *j, char *msg, size_t msgcap);
/* Remove the job from the table, stop its thread at its next step boundary
 * and free it (the caller's reference is consumed). 1 if this call removed
 * it, 0 if it was already gone. */
int sd_job_delete(sd_job *j);

/* Run fn(sim, ctx) in the job's thread at its next step boundary (right away
 * when it is idle) and wait for it. need_idle: refuse (return 1) when the job
 * is running. Returns 0 when fn ran, 1 when refused, -1 when the job is gone. */
int sd_job_call(sd_job *j, void (*fn)(sd_job *j, st_sim *sim, void *ctx), void *ctx, int need_idle);
/* Refresh the job's published figures from its sim (only inside a call). */
void sd_job_publish_now(sd_job *j, st_sim *sim);
/* The latest published GET /stats document (malloc'ed text), or NULL. */
char *sd_job_stats_text(sd_job *j, size_t *len);

/* ===== Snapshots (snapshots.c) ========================================= */

int sd_snapshots_init(void);    /* Loads SID.json files from --state-dir. */
void sd_snapshots_free(void);
/* Store a snapshot document (stolen); fills sid. 0 or -1 (out of memory). */
/* 0; -1 out of memory; -2 over --max-snapshots or --max-snapshot-bytes (not checked with force: the
 * shutdown's saves). */
int sd_snapshot_add(json_t *doc, const char *job_id, double t, long steps, char *sid, size_t sidcap, int force);
/* The stored document: new reference, or NULL. */
json_t *sd_snapshot_get(const char *sid);
/* The stored text (malloc'ed), or NULL. */
char *sd_snapshot_text(const char *sid, size_t *len);
json_t *sd_snapshots_json(void);
/* Forget a snapshot (and its file in --state-dir). 1 if it existed. */
int sd_snapshot_delete(const char *sid);

/* ===== API description (openapi.c) ===================================== */

json_t *sd_openapi_json(void);

/* ===== Utilities ======================================================== */

double sd_now(void);            /* Monotonic seconds. */
double sd_wall_now(void);       /* Unix time, seconds. */

#endif
