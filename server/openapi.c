/* openapi.c -- GET /openapi.json, generated from the route table and the
 * error table, so the description cannot drift from what is dispatched. */
#include <stdio.h>
#include <string.h>

#include "server.h"

static json_t *sd_field_schema(const sd_field *f) {
    json_t *types = json_array();
    if (f->types & SD_T_STRING) json_array_append_new(types, json_pack("{s:s}", "type", "string"));
    if (f->types & SD_T_OBJECT) json_array_append_new(types, json_pack("{s:s}", "type", "object"));
    if (f->types & SD_T_NUMBER) json_array_append_new(types, json_pack("{s:s}", "type", "number"));
    if (f->types & SD_T_INTEGER) json_array_append_new(types, json_pack("{s:s}", "type", "integer"));
    if (f->types & SD_T_BOOL) json_array_append_new(types, json_pack("{s:s}", "type", "boolean"));
    json_t *s = json_array_size(types) == 1 ? json_deep_copy(json_array_get(types, 0))
                                            : json_pack("{s:O}", "oneOf", types);
    json_decref(types);
    if (f->flags & SD_F_POSITIVE) {
        json_object_set_new(s, "minimum", json_integer(0));
        json_object_set_new(s, "exclusiveMinimum", json_true());
    }
    if (f->flags & SD_F_NONNEG) json_object_set_new(s, "minimum", json_integer(0));
    json_object_set_new(s, "description", json_string(f->doc));
    return s;
}

static json_t *sd_error_ref(void) {
    return json_pack("{s:{s:{s:s}}}", "application/json", "schema", "$ref", "#/components/schemas/Error");
}

/* "{id}" parameters of a pattern, plus the route's query arguments. */
static json_t *sd_parameters(const sd_route *rt) {
    json_t *a = json_array();
    for (const char *p = strchr(rt->pattern, '{'); p; p = strchr(p + 1, '{')) {
        const char *e = strchr(p, '}');
        if (!e) break;
        char name[32];
        snprintf(name, sizeof name, "%.*s", (int)(e - p - 1), p + 1);
        json_array_append_new(a, json_pack("{s:s, s:s, s:b, s:{s:s}}", "name", name, "in", "path", "required", 1,
                                           "schema", "type", "string"));
    }
    for (const sd_field *f = rt->query; f && f->name; f++)
        json_array_append_new(a, json_pack("{s:s, s:s, s:b, s:o, s:s}", "name", f->name, "in", "query", "required",
                                           (f->flags & SD_F_REQUIRED) != 0, "schema", sd_field_schema(f),
                                           "description", f->doc));
    return a;
}

static json_t *sd_responses(const sd_route *rt) {
    json_t *resp = json_object();
    char st[8];
    snprintf(st, sizeof st, "%d", rt->ok_status);
    json_object_set_new(resp, st, json_pack("{s:s, s:{s:{s:{}}}}", "description", rt->reply_doc,
                                            "content", "application/json", "schema"));
    /* Group the route's error codes by status. */
    for (const sd_error_code *e = sd_error_codes; e->code; e++) {
        char pat[64];
        snprintf(pat, sizeof pat, " %s ", e->code);
        char list[512];
        snprintf(list, sizeof list, " %s ", rt->errors);
        if (!strstr(list, pat)) continue;
        snprintf(st, sizeof st, "%d", e->status);
        json_t *r = json_object_get(resp, st);
        char line[600];
        snprintf(line, sizeof line, "`%s`: %s", e->code, e->doc);
        if (!r) {
            json_object_set_new(resp, st, json_pack("{s:s, s:o}", "description", line, "content", sd_error_ref()));
        } else {
            char both[2048];
            snprintf(both, sizeof both, "%s\n%s", json_string_value(json_object_get(r, "description")), line);
            json_object_set_new(r, "description", json_string(both));
        }
    }
    return resp;
}

static json_t *sd_operation(const sd_route *rt) {
    json_t *op = json_object();
    json_object_set_new(op, "summary", json_string(rt->summary));
    char opid[128];
    snprintf(opid, sizeof opid, "%s %s", rt->method, rt->pattern);
    json_object_set_new(op, "operationId", json_string(opid));
    json_t *params = sd_parameters(rt);
    if (json_array_size(params)) json_object_set_new(op, "parameters", params);
    else json_decref(params);
    if (rt->flags & SD_R_BODY) {
        json_t *props = json_object(), *req = json_array();
        for (const sd_field *f = rt->body; f && f->name; f++) {
            json_object_set_new(props, f->name, sd_field_schema(f));
            if (f->flags & SD_F_REQUIRED) json_array_append_new(req, json_string(f->name));
        }
        json_t *schema = json_pack("{s:s, s:o, s:b}", "type", "object", "properties", props,
                                   "additionalProperties", 0);
        if (json_array_size(req)) json_object_set_new(schema, "required", req);
        else json_decref(req);
        json_object_set_new(op, "requestBody",
                            json_pack("{s:b, s:{s:{s:o}}}", "required", 0, "content", "application/json", "schema",
                                      schema));
    }
    json_object_set_new(op, "responses", sd_responses(rt));
    if (rt->flags & SD_R_PUBLIC) json_object_set_new(op, "security", json_array());
    return op;
}

json_t *sd_openapi_json(void) {
    json_t *paths = json_object();
    for (const sd_route *rt = sd_routes; rt->method; rt++) {
        json_t *item = json_object_get(paths, rt->pattern);
        if (!item) {
            item = json_object();
            json_object_set_new(paths, rt->pattern, item);
        }
        char m[16];
        snprintf(m, sizeof m, "%s", rt->method);
        for (char *c = m; *c; c++) *c = (char)(*c - 'A' + 'a');
        json_object_set_new(item, m, sd_operation(rt));
    }
    json_object_set_new(paths, "/{file}",
                        json_pack("{s:{s:s, s:s, s:[], s:{s:{s:s}, s:{s:s, s:o}}}}", "get", "summary",
                                  "Static files of the dashboard (--web dir); GET / serves index.html. No token needed.",
                                  "operationId", "GET static", "security", "responses", "200", "description",
                                  "The file.", "404", "description", "`not_found`: outside the web dir or missing.",
                                  "content", sd_error_ref()));

    json_t *codes = json_array();
    for (const sd_error_code *e = sd_error_codes; e->code; e++) json_array_append_new(codes, json_string(e->code));
    json_t *error_schema = json_pack(
        "{s:s, s:[s], s:{s:{s:s, s:[s,s], s:{s:{s:s, s:o}, s:{s:s}, s:{s:s, s:s}}}}}", "type", "object", "required",
        "error", "properties", "error", "type", "object", "required", "code", "message", "properties", "code", "type",
        "string", "enum", codes, "message", "type", "string", "field", "type", "string", "description",
        "The offending body field, query argument or scene path, when there is one.");

    char desc[2048];
    snprintf(desc, sizeof desc,
             "The Stratum daemon: simulation jobs of the 3D overlapping-spheres epidermis model, each in its own "
             "thread. Errors are {\"error\": {\"code\", \"message\", \"field\"?}} with the stable codes of the Error "
             "schema; 405 `method_not_allowed` (with an Allow header) may answer any path that exists under "
             "another method, and 404 `not_found` any other path. With --token every route but GET /health and the "
             "static files needs `Authorization: Bearer TOKEN` (else 401 `unauthorized`). Bodies over --max-body "
             "get 413 `too_large`. Job states: paused, running, finished, unstable, failed.");
    return json_pack("{s:s, s:{s:s, s:s, s:s}, s:[{s:s}], s:o, s:{s:{s:o}, s:{s:{s:s, s:s}}}, s:[{s:[]}]}",
                     "openapi", "3.0.3", "info", "title", "Stratum daemon API", "version", ST_VERSION, "description",
                     desc, "servers", "url", "/", "paths", paths, "components", "schemas", "Error", error_schema,
                     "securitySchemes", "bearer", "type", "http", "scheme", "bearer", "security", "bearer");
}
