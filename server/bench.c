/* bench.c -- POST /bench/numerics: the work-precision report of
 * docs/numerics.md, run for a posted scene (or the default cases) in a thread
 * of its own, polled with GET /bench/numerics/{id}. The core's
 * st_bench_numerics does the work; this file only owns the threads. */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "server.h"

#define SD_MAX_BENCH 64   /* reports kept */
#define SD_BENCH_RUNNING_MAX 1

typedef struct sd_bench {
    char id[16];
    int state;            /* 0 running, 1 done, 2 failed */
    double created, wall_s;
    json_t *scene, *options, *report;
    char message[512];
    char field[160];
} sd_bench;

static pthread_mutex_t bench_mu = PTHREAD_MUTEX_INITIALIZER;
static sd_bench *benches[SD_MAX_BENCH];
static int nbench, next_bench = 1, running;

static const char *const STATE[] = {"running", "done", "failed"};

static json_t *bench_json(const sd_bench *b) {
    json_t *o = json_pack("{s:s, s:s, s:f, s:f}", "id", b->id, "state", STATE[b->state], "created", b->created,
                          "wall_s", b->wall_s);
    if (b->options) json_object_set(o, "options", b->options);
    if (b->message[0]) json_object_set_new(o, "message", json_string(b->message));
    if (b->field[0]) json_object_set_new(o, "field", json_string(b->field));
    if (b->report) json_object_set(o, "report", b->report);
    return o;
}

static void *bench_main(void *arg) {
    sd_bench *b = arg;
    st_error err = {0};
    double t0 = sd_now();
    json_t *rep = st_bench_numerics_capped(b->scene, b->options, sd_cfg.max_cells, &err);
    pthread_mutex_lock(&bench_mu);
    b->wall_s = sd_now() - t0;
    if (rep) {
        b->report = rep;
        b->state = 1;
    } else {
        b->state = 2;
        snprintf(b->message, sizeof b->message, "%s", err.message[0] ? err.message : "the benchmark failed");
        snprintf(b->field, sizeof b->field, "%s", err.field);
    }
    running--;
    pthread_mutex_unlock(&bench_mu);
    return NULL;
}

void sd_h_bench_create(sd_req *r) {
    json_t *scene = json_object_get(r->body, "scene");
    json_t *opts = json_object();
    const char *keys[] = {"quick", "hours", "seeds", "bias_hours", "bias", "case", "repeats"};
    for (size_t k = 0; k < sizeof keys / sizeof *keys; k++) {
        json_t *v = json_object_get(r->body, keys[k]);
        if (v) json_object_set(opts, keys[k], v);
    }
    st_error oerr = {0};
    if (st_bench_numerics_check(opts, &oerr)) { /* the core's ranges, before any thread starts */
        const char *f = strncmp(oerr.field, "options.", 8) ? oerr.field : oerr.field + 8;
        json_decref(opts);
        sd_reply_error(r, "bad_field", f, "%s", oerr.message);
        return;
    }
    json_t *resolved = NULL;
    if (scene) {
        st_error err = {0};
        resolved = st_scene_resolve(scene, &err);
        st_sim *v = resolved ? st_sim_new_capped(resolved, -1, sd_cfg.max_cells, &err) : NULL; /* (validated) */
        st_sim_free(v);
        if (!v) {
            json_decref(resolved);
            json_decref(opts);
            sd_reply_core_error(r, &err);
            return;
        }
    }
    pthread_mutex_lock(&bench_mu);
    if (running >= SD_BENCH_RUNNING_MAX) {
        pthread_mutex_unlock(&bench_mu);
        json_decref(resolved);
        json_decref(opts);
        sd_reply_error(r, "too_many_jobs", NULL, "a numerics benchmark is already running; poll GET /bench/numerics");
        return;
    }
    if (nbench == SD_MAX_BENCH) { /* forget the oldest finished report */
        int k = 0;
        while (k < nbench && benches[k]->state == 0) k++;
        if (k == nbench) {
            pthread_mutex_unlock(&bench_mu);
            json_decref(resolved);
            json_decref(opts);
            sd_reply_error(r, "too_many_jobs", NULL, "too many benchmark reports are kept");
            return;
        }
        json_decref(benches[k]->scene);
        json_decref(benches[k]->options);
        json_decref(benches[k]->report);
        free(benches[k]);
        memmove(benches + k, benches + k + 1, sizeof *benches * (size_t)(nbench - k - 1));
        nbench--;
    }
    sd_bench *b = calloc(1, sizeof *b);
    if (!b) {
        pthread_mutex_unlock(&bench_mu);
        json_decref(resolved);
        json_decref(opts);
        sd_reply_error(r, "no_memory", NULL, "out of memory");
        return;
    }
    snprintf(b->id, sizeof b->id, "b%d", next_bench++);
    b->created = sd_wall_now(); /* Unix time, as a job's */
    b->scene = resolved;
    b->options = opts;
    pthread_t th;
    pthread_attr_t at;
    pthread_attr_init(&at);
    pthread_attr_setdetachstate(&at, PTHREAD_CREATE_DETACHED);
    if (pthread_create(&th, &at, bench_main, b)) {
        pthread_attr_destroy(&at);
        pthread_mutex_unlock(&bench_mu);
        json_decref(resolved);
        json_decref(opts);
        free(b);
        sd_reply_error(r, "no_memory", NULL, "cannot start a thread");
        return;
    }
    pthread_attr_destroy(&at);
    benches[nbench++] = b;
    running++;
    json_t *o = bench_json(b);
    pthread_mutex_unlock(&bench_mu);
    sd_reply_json(r, 202, o);
}

void sd_h_bench_list(sd_req *r) {
    json_t *a = json_array();
    pthread_mutex_lock(&bench_mu);
    for (int k = 0; k < nbench; k++)
        json_array_append_new(a, json_pack("{s:s, s:s, s:f}", "id", benches[k]->id, "state", STATE[benches[k]->state],
                                           "wall_s", benches[k]->wall_s));
    pthread_mutex_unlock(&bench_mu);
    sd_reply_json(r, 200, json_pack("{s:o}", "benchmarks", a));
}

void sd_h_bench_get(sd_req *r) {
    json_t *o = NULL;
    pthread_mutex_lock(&bench_mu);
    for (int k = 0; k < nbench; k++)
        if (!strcmp(benches[k]->id, r->params[0])) o = bench_json(benches[k]);
    pthread_mutex_unlock(&bench_mu);
    if (!o) {
        sd_reply_error(r, "unknown_bench", NULL, "no benchmark \"%s\" (see GET /bench/numerics)", r->params[0]);
        return;
    }
    sd_reply_json(r, 200, o);
}
