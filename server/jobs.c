/* jobs.c -- simulation jobs, one thread each.
 *
 * The job thread is the only thread that touches its st_sim once the job
 * exists (the core is not thread-safe per simulation). It takes one event step
 * at a time, so every command -- pause, a read of the cells, a snapshot, a
 * parameter change -- happens at a step boundary:
 *
 *   handler threads                      job thread
 *   ---------------                      ----------
 *   lock mu; set target/pause_req;       loop: lock mu; run queued calls;
 *   queue a call; signal wake;                 if running: unlock;
 *   wait on `changed`                          st_sim_step(sim, 1); lock;
 *                                              publish t/steps/cells; ...
 *
 * mu is never held during a step, so readers of the published figures
 * (GET /jobs/{id}, GET /jobs/{id}/stats) wait only for a few loads and a copy.
 * The statistics document is rebuilt by the job thread at most every ~100 ms
 * while running (less often if that would cost more than ~5% of the step
 * time) and whenever the job stops. */
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "server.h"

typedef enum { SD_PAUSED, SD_RUNNING, SD_FINISHED, SD_UNSTABLE, SD_FAILED } sd_state;
static const char *const sd_state_names[] = {"paused", "running", "finished", "unstable", "failed"};

typedef struct sd_call {
    void (*fn)(sd_job *j, st_sim *sim, void *ctx);
    void *ctx;
    int need_idle;
    int status;       /* 0 ran, 1 refused (running). */
    int done;
    struct sd_call *next;
} sd_call;

struct sd_job {
    char id[24];
    char label[128];
    char origin[160];
    char scene_name[96];
    double created;          /* Unix time. */
    int refs;                /* Under sd_reg_mu. */
    pthread_t thread;

    pthread_mutex_t mu;      /* Guards everything below; never held during a step. */
    pthread_cond_t wake;     /* The job thread waits here for work. */
    pthread_cond_t changed;  /* Handlers wait here for a state change or a call. */
    st_sim *sim;             /* Owned by the job thread while it runs. */

    /* Control. */
    sd_state state;
    int pause_req, quit, dead;
    long gen;                /* Incremented by every start (step/run/resume). */
    long target_steps;       /* Steps still to take, or -1. */
    double target_t;         /* Stop at this time, or NAN. */
    sd_call *calls, *calls_tail;
    char message[600];

    /* Published by the job thread. */
    double t, dt, end_t;
    long steps;
    int ncells, finished;
    long long seed;
    char phase[48];
    json_t *components;      /* Immutable once published. */
    double wall_s;           /* Time spent in st_sim_step, s. */
    double rate;             /* Steps/s of the current (or last) run. */
    double rate_t0;          /* Window of the rate (>= 0.5 s). */
    long rate_s0;
    double run_t0;           /* Start of the current run. */
    long run_s0;
    char *stats_text;
    size_t stats_len;
};

static pthread_mutex_t sd_reg_mu = PTHREAD_MUTEX_INITIALIZER;
static sd_job **sd_reg;      /* Jobs alive, oldest first; each holds one reference. */
static int sd_nreg, sd_capreg;
static long sd_next_id = 1;
static int sd_shutting;

double sd_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

double sd_wall_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Copy src into dst (cap bytes), cutting only at a UTF-8 character boundary. */
static void sd_copy_utf8(char *dst, size_t cap, const char *src) {
    size_t n = strlen(src);
    if (n >= cap) {
        n = cap - 1;
        while (n > 0 && ((unsigned char)src[n] & 0xC0) == 0x80) n--;
    }
    memcpy(dst, src, n);
    dst[n] = 0;
}

/* A number, or null when not finite (JSON has no infinities). */
static json_t *sd_num(double x) { return isfinite(x) ? json_real(x) : json_null(); }

/* Tolerance when comparing a simulated time with a target time: the core's
 * (st_sim_run_until), so "hours" over HTTP takes as many steps as the CLI. */
static double sd_time_eps(double target, double dt) { return 1e-9; }

/* ----- publication (job thread) ------------------------------------------------ */

/* Serialise the full statistics document. No lock held. */
static char *sd_stats_build(st_sim *sim, size_t *len) {
    json_t *s = st_sim_stats_json(sim, -INFINITY);
    char *text = s ? json_dumps(s, JSON_COMPACT) : NULL;
    json_decref(s);
    *len = text ? strlen(text) : 0;
    return text;
}

/* Copy the cheap figures of the sim into the job. mu held, job thread. */
static void sd_read_sim(sd_job *j) {
    j->t = st_sim_time(j->sim);
    j->steps = st_sim_steps(j->sim);
    j->ncells = st_sim_ncells(j->sim);
    j->finished = st_sim_finished(j->sim);
    const char *ph = st_sim_phase_name(j->sim);
    sd_copy_utf8(j->phase, sizeof j->phase, ph ? ph : "");
}

/* Swap in a new statistics text. mu held. */
static void sd_set_stats(sd_job *j, char *text, size_t len) {
    if (!text) return;
    free(j->stats_text);
    j->stats_text = text;
    j->stats_len = len;
}

void sd_job_publish_now(sd_job *j, st_sim *sim) {
    size_t len;
    char *text = sd_stats_build(sim, &len);
    json_t *comp = st_sim_components_json(sim);
    pthread_mutex_lock(&j->mu);
    sd_read_sim(j);
    j->dt = st_sim_dt(sim);
    j->end_t = st_sim_end_time(sim);
    sd_set_stats(j, text, len);
    if (comp) {
        json_decref(j->components);
        j->components = comp;
    }
    if (j->state == SD_FINISHED && !j->finished) j->state = SD_PAUSED;
    if (j->state == SD_PAUSED && j->finished) j->state = SD_FINISHED;
    pthread_cond_broadcast(&j->changed);
    pthread_mutex_unlock(&j->mu);
}

/* Has the running job reached its target? mu held. */
static int sd_target_reached(const sd_job *j) {
    if (j->target_steps >= 0 && j->target_steps == 0) return 1;
    if (!isnan(j->target_t) && j->t >= j->target_t - sd_time_eps(j->target_t, j->dt)) return 1;
    return 0;
}

/* Leave the running state. mu held on entry and exit; dropped while the final
 * statistics are built (the state stays `running` until they are published). */
static void sd_stop(sd_job *j, sd_state st, const char *msg) {
    pthread_mutex_unlock(&j->mu);
    size_t len;
    char *text = sd_stats_build(j->sim, &len);
    pthread_mutex_lock(&j->mu);
    sd_set_stats(j, text, len);
    double now = sd_now();
    if (j->rate_t0 == j->run_t0 && now > j->run_t0 && j->steps > j->run_s0)
        j->rate = (double)(j->steps - j->run_s0) / (now - j->run_t0); /* A run shorter than one window. */
    j->state = st;
    j->pause_req = 0;
    if (msg) sd_copy_utf8(j->message, sizeof j->message, msg);
    if (st == SD_FINISHED || st == SD_PAUSED) {
        if (sd_target_reached(j) || st == SD_FINISHED) j->target_steps = -1, j->target_t = NAN;
    }
    pthread_cond_broadcast(&j->changed);
}

static void *sd_job_main(void *arg) {
    sd_job *j = arg;
    /* CPU-bound: let HTTP threads that wake up preempt us, so the API answers
     * promptly even when every core runs a job (same CPU share otherwise). */
    struct sched_param sp = {.sched_priority = 0};
    pthread_setschedparam(pthread_self(), SCHED_BATCH, &sp);
    sd_job_publish_now(j, j->sim);
    double next_pub = 0, pub_cost = 0;
    pthread_mutex_lock(&j->mu);
    for (;;) {
        while (j->calls) {
            sd_call *c = j->calls;
            j->calls = c->next;
            if (!j->calls) j->calls_tail = NULL;
            if (c->need_idle && j->state == SD_RUNNING) {
                c->status = 1;
            } else {
                pthread_mutex_unlock(&j->mu);
                c->fn(j, j->sim, c->ctx);
                pthread_mutex_lock(&j->mu);
                c->status = 0;
            }
            c->done = 1;
            pthread_cond_broadcast(&j->changed);
        }
        if (j->quit) break;
        if (j->state != SD_RUNNING) {
            pthread_cond_wait(&j->wake, &j->mu);
            continue;
        }
        if (j->pause_req) {
            sd_stop(j, SD_PAUSED, NULL);
            continue;
        }
        if (j->finished) {
            sd_stop(j, SD_FINISHED, "end of protocol");
            continue;
        }
        if (sd_target_reached(j)) {
            sd_stop(j, SD_PAUSED, NULL);
            continue;
        }
        pthread_mutex_unlock(&j->mu);

        st_error err;
        memset(&err, 0, sizeof err);
        long done = 0;
        double t0 = sd_now();
        st_status rc = st_sim_step(j->sim, 1, &done, &err);
        double t1 = sd_now();
        char *text = NULL;
        size_t len = 0;
        if (rc == ST_OK && t1 >= next_pub) {
            text = sd_stats_build(j->sim, &len);
            double t2 = sd_now();
            pub_cost = t2 - t1;
            /* At most every 100 ms, and at most ~5% of the time. */
            next_pub = t2 + fmax(0.1, 20 * pub_cost);
        }

        pthread_mutex_lock(&j->mu);
        j->wall_s += t1 - t0;
        sd_read_sim(j);
        sd_set_stats(j, text, len);
        if (j->target_steps > 0) j->target_steps = done >= j->target_steps ? 0 : j->target_steps - done;
        if (t1 - j->rate_t0 >= 0.5) {
            if (t1 > j->rate_t0) j->rate = (double)(j->steps - j->rate_s0) / (t1 - j->rate_t0);
            j->rate_t0 = t1;
            j->rate_s0 = j->steps;
        }
        if (rc != ST_OK) {
            char msg[sizeof j->message];
            sd_copy_utf8(msg, sizeof msg, err.message[0] ? err.message : st_status_name(rc));
            sd_stop(j, rc == ST_ERR_UNSTABLE ? SD_UNSTABLE : SD_FAILED, msg);
        } else if (done == 0 && !j->finished) {
            sd_stop(j, SD_FAILED, "the core made no progress (st_sim_step did 0 steps before the end of protocol)");
        }
    }
    j->dead = 1;
    pthread_cond_broadcast(&j->changed);
    pthread_mutex_unlock(&j->mu);
    return NULL;
}

/* ----- life cycle ---------------------------------------------------------------- */

static void sd_job_destroy(sd_job *j) {
    st_sim_free(j->sim);
    json_decref(j->components);
    free(j->stats_text);
    pthread_mutex_destroy(&j->mu);
    pthread_cond_destroy(&j->wake);
    pthread_cond_destroy(&j->changed);
    free(j);
}

int sd_jobs_init(void) { return 0; }

sd_job *sd_job_create(st_sim *sim, const char *label, const char *origin, const char **code) {
    *code = "internal";
    sd_job *j = calloc(1, sizeof *j);
    if (!j) {
        st_sim_free(sim);
        *code = "no_memory";
        return NULL;
    }
    j->sim = sim;
    j->created = sd_wall_now();
    j->state = SD_PAUSED;
    j->target_steps = -1;
    j->target_t = NAN;
    j->refs = 2;             /* The registry's and the caller's. */
    sd_copy_utf8(j->label, sizeof j->label, label ? label : "");
    sd_copy_utf8(j->origin, sizeof j->origin, origin ? origin : "");
    json_t *scene = st_sim_scene_json(sim);
    const char *name = json_string_value(json_object_get(scene, "name"));
    sd_copy_utf8(j->scene_name, sizeof j->scene_name, name ? name : "");
    json_decref(scene);
    j->seed = st_sim_seed(sim);
    j->dt = st_sim_dt(sim);
    j->end_t = st_sim_end_time(sim);
    sd_read_sim(j);          /* No thread yet: the sim is still ours. */
    j->components = st_sim_components_json(sim);
    if (j->finished) j->state = SD_FINISHED;
    pthread_mutex_init(&j->mu, NULL);
    pthread_cond_init(&j->wake, NULL);
    pthread_cond_init(&j->changed, NULL);

    pthread_mutex_lock(&sd_reg_mu);
    if (sd_shutting) {
        *code = "shutting_down";
        goto fail;
    }
    if (sd_nreg >= sd_cfg.max_jobs) {
        *code = "too_many_jobs";
        goto fail;
    }
    if (sd_nreg == sd_capreg) {
        int cap = sd_capreg ? 2 * sd_capreg : 16;
        sd_job **nr = realloc(sd_reg, (size_t)cap * sizeof *nr);
        if (!nr) {
            *code = "no_memory";
            goto fail;
        }
        sd_reg = nr;
        sd_capreg = cap;
    }
    snprintf(j->id, sizeof j->id, "j%ld", sd_next_id);
    if (pthread_create(&j->thread, NULL, sd_job_main, j) != 0) {
        *code = "no_memory";
        goto fail;
    }
    char tname[16];
    snprintf(tname, sizeof tname, "job %.11s", j->id);
    pthread_setname_np(j->thread, tname); /* Shown by top -H; bench/http_stats.sh finds job threads by it. */
    sd_next_id++;
    sd_reg[sd_nreg++] = j;
    pthread_mutex_unlock(&sd_reg_mu);
    *code = NULL;
    return j;
fail:
    pthread_mutex_unlock(&sd_reg_mu);
    sd_job_destroy(j);
    return NULL;
}

sd_job *sd_job_get(const char *id) {
    sd_job *found = NULL;
    pthread_mutex_lock(&sd_reg_mu);
    for (int i = 0; i < sd_nreg; i++)
        if (strcmp(sd_reg[i]->id, id) == 0) {
            found = sd_reg[i];
            found->refs++;
            break;
        }
    pthread_mutex_unlock(&sd_reg_mu);
    return found;
}

void sd_job_release(sd_job *j) {
    if (!j) return;
    pthread_mutex_lock(&sd_reg_mu);
    int last = --j->refs == 0;
    pthread_mutex_unlock(&sd_reg_mu);
    if (last) sd_job_destroy(j);
}

const char *sd_job_id(const sd_job *j) { return j->id; }

/* Stop the thread (at its next step boundary) and wait for it. */
static void sd_job_join(sd_job *j) {
    pthread_mutex_lock(&j->mu);
    j->quit = 1;
    pthread_cond_signal(&j->wake);
    pthread_mutex_unlock(&j->mu);
    pthread_join(j->thread, NULL);
}

int sd_job_delete(sd_job *j) {
    int found = 0;
    pthread_mutex_lock(&sd_reg_mu);
    for (int i = 0; i < sd_nreg; i++)
        if (sd_reg[i] == j) {
            memmove(sd_reg + i, sd_reg + i + 1, (size_t)(sd_nreg - i - 1) * sizeof *sd_reg);
            sd_nreg--;
            found = 1;
            break;
        }
    pthread_mutex_unlock(&sd_reg_mu);
    if (found) {
        sd_job_join(j);
        sd_job_release(j);   /* The registry's reference. */
    }
    sd_job_release(j);       /* The caller's. */
    return found;
}

int sd_jobs_count(void) {
    pthread_mutex_lock(&sd_reg_mu);
    int n = sd_nreg;
    pthread_mutex_unlock(&sd_reg_mu);
    return n;
}

/* A snapshot of the registry with a reference on each job. */
static sd_job **sd_jobs_grab(int *n) {
    pthread_mutex_lock(&sd_reg_mu);
    sd_job **v = malloc((size_t)(sd_nreg ? sd_nreg : 1) * sizeof *v);
    *n = 0;
    if (v) {
        for (int i = 0; i < sd_nreg; i++) {
            v[i] = sd_reg[i];
            v[i]->refs++;
        }
        *n = sd_nreg;
    }
    pthread_mutex_unlock(&sd_reg_mu);
    return v;
}

int sd_jobs_running(void) {
    int n, running = 0;
    sd_job **v = sd_jobs_grab(&n);
    for (int i = 0; i < n; i++) {
        pthread_mutex_lock(&v[i]->mu);
        running += v[i]->state == SD_RUNNING;
        pthread_mutex_unlock(&v[i]->mu);
        sd_job_release(v[i]);
    }
    free(v);
    return running;
}

void sd_jobs_foreach(void (*fn)(sd_job *j, void *ctx), void *ctx) {
    int n;
    sd_job **v = sd_jobs_grab(&n);
    for (int i = 0; i < n; i++) {
        fn(v[i], ctx);
        sd_job_release(v[i]);
    }
    free(v);
}

void sd_jobs_pause_all(void) {
    pthread_mutex_lock(&sd_reg_mu);
    sd_shutting = 1;
    pthread_mutex_unlock(&sd_reg_mu);
    int n;
    sd_job **v = sd_jobs_grab(&n);
    for (int i = 0; i < n; i++) {
        char msg[128];
        sd_job_pause(v[i], msg, sizeof msg);
        sd_job_release(v[i]);
    }
    free(v);
}

void sd_jobs_free_all(void) {
    pthread_mutex_lock(&sd_reg_mu);
    sd_shutting = 1;
    sd_job **v = sd_reg;
    int n = sd_nreg;
    sd_reg = NULL;
    sd_nreg = sd_capreg = 0;
    pthread_mutex_unlock(&sd_reg_mu);
    for (int i = 0; i < n; i++) {
        sd_job_join(v[i]);
        sd_job_release(v[i]);
    }
    free(v);
}

/* ----- commands ------------------------------------------------------------------ */

const char *sd_go_check(const char *what, int finished, double t, double dt, sd_go_kind kind, double amount, char *msg,
                        size_t cap, const char **field) {
    if (finished) {
        snprintf(msg, cap, "%s has reached the end of its protocol (t = %g h)", what, t);
        return "wrong_state";
    }
    if (kind == SD_GO_UNTIL && !(amount > t + sd_time_eps(amount, dt))) {
        snprintf(msg, cap, "until_hours = %g is not after the job's time t = %.17g h", amount, t);
        *field = "until_hours";
        return "bad_field";
    }
    return NULL;
}

const char *sd_job_go(sd_job *j, sd_go_kind kind, double amount, int wait, char *msg, size_t cap,
                      const char **field) {
    *field = NULL;
    pthread_mutex_lock(&sd_reg_mu);
    int shutting = sd_shutting;
    pthread_mutex_unlock(&sd_reg_mu);
    pthread_mutex_lock(&j->mu);
    const char *code = NULL;
    if (shutting) {
        snprintf(msg, cap, "the daemon is stopping");
        code = "shutting_down";
    } else if (j->dead) {
        snprintf(msg, cap, "job %s is being deleted", j->id);
        code = "unknown_job";
    } else if (j->state == SD_RUNNING) {
        snprintf(msg, cap, "job %s is running; pause it first", j->id);
        code = "wrong_state";
    } else {
        char what[48];
        snprintf(what, sizeof what, "job %s", j->id);
        code = sd_go_check(what, j->finished, j->t, j->dt, kind, amount, msg, cap, field);
    }
    if (code) {
        pthread_mutex_unlock(&j->mu);
        return code;
    }
    switch (kind) {
    case SD_GO_STEPS: j->target_steps = (long)amount, j->target_t = NAN; break;
    case SD_GO_HOURS: j->target_steps = -1, j->target_t = j->t + amount; break;
    case SD_GO_UNTIL: j->target_steps = -1, j->target_t = amount; break;
    case SD_GO_END: j->target_steps = -1, j->target_t = NAN; break;
    case SD_GO_RESUME:
        if (sd_target_reached(j)) j->target_steps = -1, j->target_t = NAN;
        break;
    }
    j->state = SD_RUNNING;
    j->pause_req = 0;
    j->message[0] = 0;
    j->gen++;
    j->rate_t0 = j->run_t0 = sd_now();
    j->rate_s0 = j->run_s0 = j->steps;
    pthread_cond_signal(&j->wake);
    if (wait) {
        long gen = j->gen;
        while (j->state == SD_RUNNING && j->gen == gen && !j->dead) pthread_cond_wait(&j->changed, &j->mu);
        if (j->dead) { /* deleted by another request while this one waited */
            snprintf(msg, cap, "job %s was deleted while this request waited for it", j->id);
            code = "unknown_job";
        }
    }
    pthread_mutex_unlock(&j->mu);
    return code;
}

const char *sd_job_pause(sd_job *j, char *msg, size_t cap) {
    pthread_mutex_lock(&j->mu);
    if (j->state != SD_RUNNING) {
        snprintf(msg, cap, "job %s is %s, not running", j->id, sd_state_names[j->state]);
        pthread_mutex_unlock(&j->mu);
        return "wrong_state";
    }
    j->pause_req = 1;
    pthread_cond_signal(&j->wake);
    while (j->state == SD_RUNNING && !j->dead) pthread_cond_wait(&j->changed, &j->mu);
    pthread_mutex_unlock(&j->mu);
    return NULL;
}

int sd_job_call(sd_job *j, void (*fn)(sd_job *j, st_sim *sim, void *ctx), void *ctx, int need_idle) {
    sd_call c;
    memset(&c, 0, sizeof c);
    c.fn = fn;
    c.ctx = ctx;
    c.need_idle = need_idle;
    pthread_mutex_lock(&j->mu);
    if (j->dead || j->quit) {
        pthread_mutex_unlock(&j->mu);
        return -1;
    }
    if (j->calls_tail) j->calls_tail->next = &c;
    else j->calls = &c;
    j->calls_tail = &c;
    pthread_cond_signal(&j->wake);
    while (!c.done && !j->dead) pthread_cond_wait(&j->changed, &j->mu);
    int rc = c.done ? c.status : -1;
    pthread_mutex_unlock(&j->mu);
    return rc;
}

char *sd_job_stats_text(sd_job *j, size_t *len) {
    pthread_mutex_lock(&j->mu);
    char *s = NULL;
    if (j->stats_text) {
        s = malloc(j->stats_len + 1);
        if (s) {
            memcpy(s, j->stats_text, j->stats_len + 1);
            *len = j->stats_len;
        }
    }
    pthread_mutex_unlock(&j->mu);
    return s;
}

/* ----- views ----------------------------------------------------------------------- */

/* Summary of a job. mu held. */
static json_t *sd_job_json_locked(sd_job *j) {
    double target_t = NAN;
    long remaining = -1;
    if (j->target_steps >= 0) {
        target_t = j->t + (double)j->target_steps * j->dt;
        remaining = j->target_steps;
    } else if (!isnan(j->target_t)) {
        target_t = fmin(j->target_t, j->end_t);
    } else if (j->state == SD_RUNNING || j->state == SD_PAUSED) {
        target_t = j->end_t;
    }
    if (remaining < 0 && isfinite(target_t) && j->dt > 0) {
        double n = ceil((target_t - j->t) / j->dt - 1e-6);
        if (n < 1e15) remaining = n > 0 ? (long)n : 0; /* Beyond that: unknown (null). */
    } else if (remaining < 0 && isfinite(target_t))
        remaining = 0; /* no step size to count by: nothing left that steps */
    double rate = j->rate, now = sd_now();
    if (j->state == SD_RUNNING && j->rate_t0 == j->run_t0 && now - j->run_t0 > 0.02)
        rate = (double)(j->steps - j->run_s0) / (now - j->run_t0);
    double eta = (j->state == SD_RUNNING && rate > 0 && remaining >= 0) ? (double)remaining / rate : NAN;

    json_t *prog = json_object();
    json_object_set_new(prog, "target_t", sd_num(target_t));
    json_object_set_new(prog, "steps_left", remaining >= 0 ? json_integer(remaining) : json_null());
    json_object_set_new(prog, "steps_per_s", json_real(rate));
    json_object_set_new(prog, "eta_s", sd_num(eta));
    json_object_set_new(prog, "fraction",
                        isfinite(target_t) && target_t > 0 ? json_real(fmin(1.0, j->t / target_t)) : json_null());
    json_object_set_new(prog, "components", j->components ? json_deep_copy(j->components) : json_array());
    json_object_set_new(prog, "phase", json_string(j->phase));

    json_t *o = json_object();
    json_object_set_new(o, "id", json_string(j->id));
    json_object_set_new(o, "label", json_string(j->label));
    json_object_set_new(o, "state", json_string(sd_state_names[j->state]));
    json_object_set_new(o, "t", json_real(j->t));
    json_object_set_new(o, "steps", json_integer(j->steps));
    json_object_set_new(o, "cells", json_integer(j->ncells));
    json_object_set_new(o, "wall_s", json_real(j->wall_s));
    json_object_set_new(o, "message", json_string(j->message));
    json_object_set_new(o, "scene", json_string(j->scene_name));
    json_object_set_new(o, "origin", json_string(j->origin));
    json_object_set_new(o, "seed", json_integer(j->seed));
    json_object_set_new(o, "dt", json_real(j->dt));
    json_object_set_new(o, "end_t", sd_num(j->end_t));
    json_object_set_new(o, "phase", json_string(j->phase));
    json_object_set_new(o, "created", json_real(j->created));
    json_object_set_new(o, "progress", prog);
    return o;
}

json_t *sd_job_json(sd_job *j) {
    pthread_mutex_lock(&j->mu);
    json_t *o = sd_job_json_locked(j);
    pthread_mutex_unlock(&j->mu);
    return o;
}

json_t *sd_jobs_json(void) {
    int n;
    sd_job **v = sd_jobs_grab(&n);
    json_t *a = json_array();
    for (int i = 0; i < n; i++) {
        json_array_append_new(a, sd_job_json(v[i]));
        sd_job_release(v[i]);
    }
    free(v);
    return a;
}
