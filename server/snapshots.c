/* snapshots.c -- the snapshot store. Snapshots are kept in memory as their
 * JSON text (17 significant digits, so they read back exactly) and, with
 * --state-dir, written there as SID.json (write to a temporary file, then
 * rename). At start the SID.json files already in --state-dir are loaded, so
 * snapshots survive a restart of the daemon. */
#include <dirent.h>
#include <errno.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "server.h"

typedef struct sd_snap {
    char sid[32];
    char job[32];
    double t, created;
    long steps;
    char *text;
    size_t len;
} sd_snap;

static pthread_mutex_t sd_snap_mu = PTHREAD_MUTEX_INITIALIZER;
static sd_snap *sd_snaps;
static int sd_nsnaps, sd_capsnaps;
static long sd_next_sid = 1;
static int sd_snap_pending;          /* slots taken by snapshots being written (sd_snapshot_add) */
static size_t sd_snap_pending_bytes; /* and their bytes */

/* Append an entry (mu held); takes text. */
static int sd_snap_push(const char *sid, const char *job, double t, long steps, double created, char *text,
                        size_t len) {
    if (sd_nsnaps == sd_capsnaps) {
        int cap = sd_capsnaps ? 2 * sd_capsnaps : 16;
        sd_snap *ns = realloc(sd_snaps, (size_t)cap * sizeof *ns);
        if (!ns) return -1;
        sd_snaps = ns;
        sd_capsnaps = cap;
    }
    sd_snap *s = &sd_snaps[sd_nsnaps++];
    memset(s, 0, sizeof *s);
    snprintf(s->sid, sizeof s->sid, "%s", sid);
    snprintf(s->job, sizeof s->job, "%s", job ? job : "");
    s->t = t;
    s->steps = steps;
    s->created = created;
    s->text = text;
    s->len = len;
    return 0;
}

static sd_snap *sd_snap_find(const char *sid) {
    for (int i = 0; i < sd_nsnaps; i++)
        if (strcmp(sd_snaps[i].sid, sid) == 0) return &sd_snaps[i];
    return NULL;
}

static void sd_snap_path(char *out, size_t cap, const char *sid, const char *suffix) {
    snprintf(out, cap, "%s/%s.json%s", sd_cfg.state_dir, sid, suffix);
}

/* Write the text to --state-dir/SID.json; complains on stderr on failure. */
static void sd_snap_write(const char *sid, const char *text, size_t len) {
    if (!sd_cfg.state_dir) return;
    char tmp[4200], path[4200];
    sd_snap_path(tmp, sizeof tmp, sid, ".tmp");
    sd_snap_path(path, sizeof path, sid, "");
    FILE *f = fopen(tmp, "w");
    if (!f || fwrite(text, 1, len, f) != len || fputc('\n', f) == EOF || fclose(f) != 0 || rename(tmp, path) != 0) {
        fprintf(stderr, "stratumd: cannot write snapshot %s: %s\n", path, strerror(errno));
        if (f) unlink(tmp);
    }
}

/* The numbers a snapshot document tells about itself (best effort). */
static void sd_snap_meta(json_t *doc, double *t, long *steps) {
    json_t *v = json_object_get(doc, "t");
    *t = json_is_number(v) ? json_number_value(v) : 0;
    v = json_object_get(doc, "steps");
    *steps = json_is_integer(v) ? (long)json_integer_value(v) : 0;
}

int sd_snapshots_init(void) {
    if (!sd_cfg.state_dir) return 0;
    DIR *d = opendir(sd_cfg.state_dir);
    if (!d) {
        fprintf(stderr, "stratumd: --state-dir %s: %s\n", sd_cfg.state_dir, strerror(errno));
        return -1;
    }
    struct dirent *e;
    int loaded = 0;
    while ((e = readdir(d))) {
        long n;
        char rest[16];
        if (sscanf(e->d_name, "s%ld%15s", &n, rest) != 2 || strcmp(rest, ".json") != 0 || n <= 0) continue;
        char path[4200];
        snprintf(path, sizeof path, "%s/%s", sd_cfg.state_dir, e->d_name);
        json_error_t je;
        json_t *doc = json_load_file(path, JSON_REJECT_DUPLICATES, &je);
        if (!json_is_object(doc)) {
            fprintf(stderr, "stratumd: skipping %s: %s\n", path, doc ? "not a JSON object" : je.text);
            json_decref(doc);
            continue;
        }
        char *text = json_dumps(doc, JSON_COMPACT);
        double t;
        long steps;
        sd_snap_meta(doc, &t, &steps);
        json_decref(doc);
        char sid[32];
        snprintf(sid, sizeof sid, "s%ld", n);
        pthread_mutex_lock(&sd_snap_mu);
        if (text && !sd_snap_find(sid) && sd_snap_push(sid, "", t, steps, sd_wall_now(), text, strlen(text)) == 0)
            loaded++, text = NULL;
        if (n >= sd_next_sid) sd_next_sid = n + 1;
        pthread_mutex_unlock(&sd_snap_mu);
        free(text);
    }
    closedir(d);
    if (loaded) fprintf(stderr, "stratumd: loaded %d snapshot(s) from %s\n", loaded, sd_cfg.state_dir);
    return 0;
}

void sd_snapshots_free(void) {
    pthread_mutex_lock(&sd_snap_mu);
    for (int i = 0; i < sd_nsnaps; i++) free(sd_snaps[i].text);
    free(sd_snaps);
    sd_snaps = NULL;
    sd_nsnaps = sd_capsnaps = 0;
    pthread_mutex_unlock(&sd_snap_mu);
}

int sd_snapshot_add(json_t *doc, const char *job_id, double t, long steps, char *sid, size_t sidcap, int force) {
    char *text = json_dumps(doc, JSON_COMPACT);
    json_decref(doc);
    if (!text) return -1;
    size_t len = strlen(text);
    pthread_mutex_lock(&sd_snap_mu);
    if (!force) { /* the slot is taken now, so requests at once cannot all pass the limits */
        size_t total = len + sd_snap_pending_bytes;
        for (int i = 0; i < sd_nsnaps; i++) total += sd_snaps[i].len;
        if (sd_nsnaps + sd_snap_pending >= sd_cfg.max_snaps || total > sd_cfg.max_snap_bytes) {
            pthread_mutex_unlock(&sd_snap_mu);
            free(text);
            return -2;
        }
    }
    sd_snap_pending++;
    sd_snap_pending_bytes += len;
    long n = sd_next_sid++;
    pthread_mutex_unlock(&sd_snap_mu);
    snprintf(sid, sidcap, "s%ld", n);
    sd_snap_write(sid, text, len);  /* Before it is listed, so the file is there when the id is. */
    pthread_mutex_lock(&sd_snap_mu);
    sd_snap_pending--;
    sd_snap_pending_bytes -= len;
    int rc = sd_snap_push(sid, job_id, t, steps, sd_wall_now(), text, len);
    pthread_mutex_unlock(&sd_snap_mu);
    if (rc != 0) {
        free(text);
        if (sd_cfg.state_dir) {
            char path[4200];
            sd_snap_path(path, sizeof path, sid, "");
            unlink(path);
        }
        return -1;
    }
    return 0;
}

char *sd_snapshot_text(const char *sid, size_t *len) {
    char *out = NULL;
    pthread_mutex_lock(&sd_snap_mu);
    sd_snap *s = sd_snap_find(sid);
    if (s && (out = malloc(s->len + 1))) {
        memcpy(out, s->text, s->len + 1);
        *len = s->len;
    }
    pthread_mutex_unlock(&sd_snap_mu);
    return out;
}

json_t *sd_snapshot_get(const char *sid) {
    size_t len;
    char *text = sd_snapshot_text(sid, &len);
    if (!text) return NULL;
    json_t *doc = json_loadb(text, len, 0, NULL);
    free(text);
    return doc;
}

json_t *sd_snapshots_json(void) {
    json_t *a = json_array();
    pthread_mutex_lock(&sd_snap_mu);
    for (int i = 0; i < sd_nsnaps; i++) {
        sd_snap *s = &sd_snaps[i];
        json_array_append_new(a, json_pack("{s:s, s:s, s:f, s:I, s:I, s:f}", "snapshot", s->sid, "job", s->job, "t",
                                           s->t, "steps", (json_int_t)s->steps, "bytes", (json_int_t)s->len,
                                           "created", s->created));
    }
    pthread_mutex_unlock(&sd_snap_mu);
    return a;
}

int sd_snapshot_delete(const char *sid) {
    pthread_mutex_lock(&sd_snap_mu);
    sd_snap *s = sd_snap_find(sid);
    if (s) {
        free(s->text);
        int i = (int)(s - sd_snaps);
        memmove(sd_snaps + i, sd_snaps + i + 1, (size_t)(sd_nsnaps - i - 1) * sizeof *sd_snaps);
        sd_nsnaps--;
        if (sd_cfg.state_dir) {
            char path[4200];
            sd_snap_path(path, sizeof path, sid, "");
            unlink(path);
        }
    }
    pthread_mutex_unlock(&sd_snap_mu);
    return s != NULL;
}
