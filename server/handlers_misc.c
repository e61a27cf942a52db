/* handlers_misc.c -- health, API description, scenes, parameters, snapshots. */
#include <stdlib.h>
#include <string.h>

#include "server.h"

void sd_h_health(sd_req *r) {
    sd_reply_json(r, 200, json_pack("{s:s, s:s, s:i, s:i, s:f}", "status", "ok", "version", ST_VERSION, "jobs",
                                    sd_jobs_count(), "running", sd_jobs_running(), "uptime_s",
                                    sd_now() - sd_started));
}

void sd_h_openapi(sd_req *r) { sd_reply_json(r, 200, sd_openapi_json()); }

void sd_h_params(sd_req *r) {
    json_t *p = st_scene_params_json();
    if (!p) {
        sd_reply_error(r, "no_memory", NULL, "the core returned no parameter table");
        return;
    }
    /* This daemon's bound (--max-cells) on limits.max_cells, as the range a job gets here. */
    size_t i;
    json_t *d;
    json_array_foreach(p, i, d) {
        const char *path = json_string_value(json_object_get(d, "path"));
        if (!path || strcmp(path, "limits.max_cells")) continue;
        if (json_number_value(json_object_get(d, "max")) > sd_cfg.max_cells)
            json_object_set_new(d, "max", json_real(sd_cfg.max_cells));
        if (json_number_value(json_object_get(d, "default")) > sd_cfg.max_cells)
            json_object_set_new(d, "default", json_real(sd_cfg.max_cells));
    }
    sd_reply_json(r, 200, json_is_object(p) ? p : json_pack("{s:o}", "params", p));
}

void sd_h_scenes(sd_req *r) {
    json_t *a = json_array();
    const char *const *names = st_scene_preset_names();
    for (int i = 0; names && names[i]; i++) {
        json_t *scene = st_scene_preset(names[i]);
        json_t *d = json_object_get(scene, "description");
        json_array_append_new(a, json_pack("{s:s, s:s}", "name", names[i], "description",
                                           json_is_string(d) ? json_string_value(d) : ""));
        json_decref(scene);
    }
    sd_reply_json(r, 200, json_pack("{s:o}", "scenes", a));
}

void sd_h_scene(sd_req *r) {
    json_t *scene = st_scene_preset(r->params[0]);
    if (!scene) {
        sd_reply_error(r, "unknown_scene", NULL, "no preset \"%s\" (see GET /scenes)", r->params[0]);
        return;
    }
    sd_reply_json(r, 200, scene);
}

void sd_h_snapshots_list(sd_req *r) { sd_reply_json(r, 200, json_pack("{s:o}", "snapshots", sd_snapshots_json())); }

void sd_h_snapshot_get(sd_req *r) {
    size_t len;
    char *text = sd_snapshot_text(r->params[0], &len);
    if (!text) {
        sd_reply_error(r, "unknown_snapshot", NULL, "no snapshot \"%s\" (see GET /snapshots)", r->params[0]);
        return;
    }
    free(r->reply);
    r->reply = text;
    r->reply_len = len;
    r->status = 200;
    r->ctype = "application/json";
}

void sd_h_snapshot_delete(sd_req *r) {
    if (!sd_snapshot_delete(r->params[0])) {
        sd_reply_error(r, "unknown_snapshot", NULL, "no snapshot \"%s\"", r->params[0]);
        return;
    }
    sd_reply_json(r, 200, json_pack("{s:s, s:b}", "snapshot", r->params[0], "deleted", 1));
}
