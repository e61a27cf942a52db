/* errors.c -- the one error-reply function and the table of stable error
 * codes. Handlers never format an error body by hand: they name a code from
 * the table (which fixes the HTTP status), the offending field and a message. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "server.h"

const sd_error_code sd_error_codes[] = {
    {"bad_json", 400, "The body is not a JSON object (the message gives line and column)."},
    {"bad_field", 400, "A body field or query argument is missing, unknown, of the wrong type or out of range; `field` names it."},
    {"invalid_scene", 400, "The core rejected a scene, override or snapshot; `field` is the scene path (e.g. forces.repulsion.k)."},
    {"unknown_scene", 404, "No preset of that name (GET /scenes/{name}); an unknown name in a POST /jobs body is a 400 invalid_scene with field \"scene\"."},
    {"unknown_snapshot", 404, "No snapshot with that id (GET /snapshots/{sid}); in a POST /jobs body it is a 400 bad_field with field \"from_snapshot\"."},
    {"unknown_job", 404, "No job with that id."},
    {"unknown_bench", 404, "No numerics benchmark with that id."},
    {"not_found", 404, "No route or static file at that path."},
    {"method_not_allowed", 405, "The path exists but not with this method; the Allow header lists the methods."},
    {"wrong_state", 409, "The job's state does not allow this (e.g. step while running, set while running)."},
    {"too_large", 413, "The request body exceeds --max-body."},
    {"unauthorized", 401, "Missing or wrong `Authorization: Bearer TOKEN` (the daemon runs with --token)."},
    {"too_many_jobs", 429, "--max-jobs jobs exist already; delete one first."},
    {"too_many_snapshots", 429, "The stored snapshots are at --max-snapshots or --max-snapshot-bytes; delete some first."},
    {"shutting_down", 503, "The daemon is stopping."},
    {"too_many_connections", 503, "--max-connections connections are open already; the connection is closed after this reply."},
    {"no_memory", 503, "The daemon ran out of memory for this request."},
    {"internal", 500, "A bug; the message says where."},
    {NULL, 0, NULL},
};

static const sd_error_code *sd_error_find(const char *code) {
    for (const sd_error_code *e = sd_error_codes; e->code; e++)
        if (strcmp(e->code, code) == 0) return e;
    return NULL;
}

void sd_reply_text(sd_req *r, int status, const char *text, size_t len) {
    free(r->reply);
    r->reply = malloc(len + 1);
    if (!r->reply) {
        r->status = 503;
        r->reply_len = 0;
        return;
    }
    memcpy(r->reply, text, len);
    r->reply[len] = 0;
    r->reply_len = len;
    r->status = status;
    r->ctype = "application/json";
}

void sd_reply_json(sd_req *r, int status, json_t *v) {
    char *s = v ? json_dumps(v, JSON_COMPACT | JSON_ENCODE_ANY) : NULL;
    json_decref(v);
    if (!s) {
        sd_reply_error(r, "no_memory", NULL, "cannot serialise the reply");
        return;
    }
    free(r->reply);
    r->reply = s;
    r->reply_len = strlen(s);
    r->status = status;
    r->ctype = "application/json";
}

/* Drop a UTF-8 sequence cut short at the end of s (after a truncating printf). */
static void sd_utf8_trim(char *s) {
    size_t n = strlen(s), k = n;
    while (k > 0 && n - k < 4 && ((unsigned char)s[k - 1] & 0xC0) == 0x80) k--;
    if (k == 0) return;
    unsigned char lead = (unsigned char)s[k - 1];
    size_t want = lead >= 0xF0 ? 4 : lead >= 0xE0 ? 3 : lead >= 0xC0 ? 2 : 1;
    if (k - 1 + want > n) s[k - 1] = 0;
}

void sd_reply_error(sd_req *r, const char *code, const char *field, const char *fmt, ...) {
    const sd_error_code *e = sd_error_find(code);
    if (!e) e = sd_error_find("internal");
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    int n = vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (n >= (int)sizeof msg) sd_utf8_trim(msg);
    json_t *err = json_pack("{s:s, s:s}", "code", e->code, "message", msg);
    if (!err) err = json_pack("{s:s, s:s}", "code", e->code, "message", e->doc);
    if (err && field && *field) json_object_set_new(err, "field", json_string(field));
    json_t *body = err ? json_pack("{s:o}", "error", err) : NULL;
    char *s = body ? json_dumps(body, JSON_COMPACT) : NULL;
    json_decref(body);
    free(r->reply);
    r->reply = s;
    r->reply_len = s ? strlen(s) : 0;
    r->status = e->status;
    r->ctype = "application/json";
    if (e->status == 401) r->www_auth = 1;
}

void sd_reply_core_error(sd_req *r, const st_error *err) {
    const char *msg = err->message[0] ? err->message : st_status_name(err->code);
    switch (err->code) {
    case ST_ERR_INVALID:
        sd_reply_error(r, "invalid_scene", err->field, "%s", msg);
        break;
    case ST_ERR_NOMEM:
        sd_reply_error(r, "no_memory", err->field, "%s", msg);
        break;
    default:
        sd_reply_error(r, "internal", err->field, "core error %s: %s", st_status_name(err->code), msg);
        break;
    }
}
