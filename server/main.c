/* main.c -- stratumd: arguments, start-up, and a clean stop on SIGINT/SIGTERM
 * (every job paused at a step boundary, connections closed, memory freed). */
#include <errno.h>
#include <getopt.h>
#include <limits.h>
#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include <gsl/gsl_errno.h>

#include "server.h"

sd_config sd_cfg;
double sd_started;

static void sd_usage(FILE *f) {
    fprintf(f,
            "usage: stratumd [options]\n"
            "Serves the Stratum simulation engine over HTTP/JSON: jobs run in their own threads.\n"
            "\n"
            "  --bind ADDR          listen address (default 127.0.0.1; loopback only unless told)\n"
            "  --port N             listen port (default 8750; 0 picks a free one and prints it)\n"
            "  --state-dir DIR      write snapshots there as SID.json and load them at start; on\n"
            "                       SIGINT/SIGTERM every job is saved there as a snapshot too\n"
            "  --token T            require \"Authorization: Bearer T\" on every route but GET /health\n"
            "                       and the static files (default: none)\n"
            "  --token-file FILE    the same, the token read from the first line of FILE (keeps it\n"
            "                       out of the process list)\n"
            "  --max-jobs N         jobs alive at once; more get 429 too_many_jobs (default 32)\n"
            "  --max-cells N        cells per job at most: a scene naming limits.max_cells above it is\n"
            "                       refused, its default (100000) is lowered to it (default 1000000,\n"
            "                       ~0.7 GB a job at 700 B per cell)\n"
            "  --max-snapshots N    snapshots stored at once; more get 429 too_many_snapshots (default 256)\n"
            "  --max-snapshot-bytes BYTES  their total size (default 4294967296)\n"
            "  --web DIR            dashboard files served at / (default ./web)\n"
            "  --max-body BYTES     largest request body; larger get 413 too_large (default 16777216)\n"
            "  --max-connections N  concurrent HTTP connections; up to 16 more get 503\n"
            "                       too_many_connections (default 128)\n"
            "  --timeout S          idle connection timeout, seconds (default 60)\n"
            "  --header-timeout S   a connection must send a complete request head within S seconds\n"
            "                       of opening or of its last request, or it is closed (default 20;\n"
            "                       0: no limit)\n"
            "  --cors ORIGIN        send Access-Control-Allow-Origin: ORIGIN (default: none; the\n"
            "                       dashboard is served from the same origin and needs none)\n"
            "  --demo SCENE         start one job of SCENE (seed 1) running at start-up\n"
            "  --verbose            log every request to stderr\n"
            "  --version            print the version and exit\n"
            "  --help               this text\n"
            "\n"
            "Stop with SIGINT or SIGTERM: running jobs pause at their next step boundary, then the\n"
            "daemon exits with status 0. GET /openapi.json describes the API.\n");
}

/* Parse a whole decimal number in [lo, hi]; exits with a message otherwise. */
static long long sd_arg_num(const char *opt, const char *v, long long lo, long long hi) {
    char *end = NULL;
    errno = 0;
    long long x = strtoll(v, &end, 10);
    if (errno || !*v || *end || x < lo || x > hi) {
        fprintf(stderr, "stratumd: %s: expected a whole number in [%lld, %lld], got \"%s\"\n", opt, lo, hi, v);
        exit(2);
    }
    return x;
}

/* The web directory: the given one, else ./web, else web/ next to build/. */
static void sd_find_web(const char *given) {
    char cand[PATH_MAX];
    if (given) {
        snprintf(cand, sizeof cand, "%s", given);
    } else {
        snprintf(cand, sizeof cand, "web");
        struct stat st;
        if (stat(cand, &st) != 0) {
            char exe[PATH_MAX];
            ssize_t n = readlink("/proc/self/exe", exe, sizeof exe - 1);
            if (n > 0) {
                exe[n] = 0;
                char *slash = strrchr(exe, '/');
                if (slash) *slash = 0;
                snprintf(cand, sizeof cand, "%.*s/../web", (int)(sizeof cand - 8), exe);
            }
        }
    }
    struct stat st;
    if (realpath(cand, sd_cfg.web_dir) && stat(sd_cfg.web_dir, &st) == 0 && S_ISDIR(st.st_mode)) {
        sd_cfg.have_web = 1;
    } else {
        if (given) fprintf(stderr, "stratumd: --web %s: not a directory; static files disabled\n", given);
        sd_cfg.web_dir[0] = 0;
    }
}

/* Start the --demo job; failure is reported but not fatal. */
static void sd_start_demo(const char *scene_name) {
    st_error err;
    memset(&err, 0, sizeof err);
    json_t *name = json_string(scene_name);
    json_t *scene = st_scene_resolve(name, &err);
    json_decref(name);
    json_t *mc = json_object_get(json_object_get(scene, "limits"), "max_cells");
    if (json_is_integer(mc) && json_integer_value(mc) > sd_cfg.max_cells) { /* a preset's 20 000 over a small --max-cells */
        json_t *cap = json_integer(sd_cfg.max_cells);
        st_scene_override(scene, "limits.max_cells", cap, &err);
        json_decref(cap);
    }
    st_sim *sim = scene ? st_sim_new_capped(scene, 1, sd_cfg.max_cells, &err) : NULL;
    json_decref(scene);
    if (!sim) {
        fprintf(stderr, "stratumd: --demo %s: %s\n", scene_name, err.message);
        return;
    }
    const char *code;
    char origin[160];
    snprintf(origin, sizeof origin, "scene %s", scene_name);
    sd_job *j = sd_job_create(sim, "demo", origin, &code);
    if (!j) {
        fprintf(stderr, "stratumd: --demo %s: %s\n", scene_name, code);
        return;
    }
    char msg[256];
    const char *field;
    if (sd_job_go(j, SD_GO_END, 0, 0, msg, sizeof msg, &field)) fprintf(stderr, "stratumd: --demo: %s\n", msg);
    else printf("stratumd: demo job %s (%s, seed 1) running\n", sd_job_id(j), scene_name);
    sd_job_release(j);
}

/* On shutdown with --state-dir, every job is saved as a snapshot there, so
 * no work is lost: POST /jobs {"from_snapshot": SID} continues it. */
typedef struct {
    json_t *doc;
    double t;
    long steps;
} sd_save;

static void sd_save_fn(sd_job *j, st_sim *sim, void *ctx) {
    sd_save *s = ctx;
    s->doc = st_sim_snapshot(sim);
    s->t = st_sim_time(sim);
    s->steps = st_sim_steps(sim);
}

static void sd_save_job(sd_job *j, void *ctx) {
    sd_save s = {NULL, 0, 0};
    char sid[32];
    if (sd_job_call(j, sd_save_fn, &s, 0) != 0 || !s.doc) {
        json_decref(s.doc);
        fprintf(stderr, "stratumd: job %s: could not snapshot it\n", sd_job_id(j));
        return;
    }
    if (sd_snapshot_add(s.doc, sd_job_id(j), s.t, s.steps, sid, sizeof sid, 1) == 0)
        fprintf(stderr, "stratumd: job %s saved as snapshot %s (t = %.6g h, %ld steps)\n", sd_job_id(j), sid, s.t,
                s.steps);
}

int main(int argc, char **argv) {
    gsl_set_error_handler_off(); /* a job's GSL failure (out of memory) is its error, not the daemon's abort */
    snprintf(sd_cfg.bind, sizeof sd_cfg.bind, "127.0.0.1");
    sd_cfg.port = 8750;
    sd_cfg.max_jobs = 32;
    sd_cfg.max_cells = 1000000;
    sd_cfg.max_snaps = 256;
    sd_cfg.max_snap_bytes = (size_t)4 << 30;
    sd_cfg.max_body = 16u << 20;
    sd_cfg.max_conns = 128;
    sd_cfg.timeout_s = 60;
    sd_cfg.header_timeout_s = 20;
    const char *web = NULL, *demo = NULL;
    static char token_buf[512];

    enum { O_BIND = 1, O_PORT, O_STATE, O_TOKEN, O_TOKENFILE, O_MAXJOBS, O_MAXCELLS, O_MAXSNAPS, O_MAXSNAPB, O_WEB, O_MAXBODY, O_MAXCONN, O_TIMEOUT, O_HDRTIMEOUT, O_CORS,
           O_DEMO, O_VERBOSE, O_VERSION, O_HELP };
    static const struct option opts[] = {
        {"bind", required_argument, NULL, O_BIND},
        {"port", required_argument, NULL, O_PORT},
        {"state-dir", required_argument, NULL, O_STATE},
        {"token", required_argument, NULL, O_TOKEN},
        {"token-file", required_argument, NULL, O_TOKENFILE},
        {"max-jobs", required_argument, NULL, O_MAXJOBS},
        {"max-cells", required_argument, NULL, O_MAXCELLS},
        {"max-snapshots", required_argument, NULL, O_MAXSNAPS},
        {"max-snapshot-bytes", required_argument, NULL, O_MAXSNAPB},
        {"web", required_argument, NULL, O_WEB},
        {"max-body", required_argument, NULL, O_MAXBODY},
        {"max-connections", required_argument, NULL, O_MAXCONN},
        {"timeout", required_argument, NULL, O_TIMEOUT},
        {"header-timeout", required_argument, NULL, O_HDRTIMEOUT},
        {"cors", required_argument, NULL, O_CORS},
        {"demo", required_argument, NULL, O_DEMO},
        {"verbose", no_argument, NULL, O_VERBOSE},
        {"version", no_argument, NULL, O_VERSION},
        {"help", no_argument, NULL, O_HELP},
        {NULL, 0, NULL, 0},
    };
    int c;
    while ((c = getopt_long(argc, argv, "hv", opts, NULL)) != -1) {
        switch (c) {
        case O_BIND:
            if (strlen(optarg) >= sizeof sd_cfg.bind) {
                fprintf(stderr, "stratumd: --bind: address too long\n");
                return 2;
            }
            snprintf(sd_cfg.bind, sizeof sd_cfg.bind, "%s", optarg);
            break;
        case O_PORT: sd_cfg.port = (int)sd_arg_num("--port", optarg, 0, 65535); break;
        case O_STATE: sd_cfg.state_dir = optarg; break;
        case O_TOKEN:
            if (!*optarg) { /* e.g. --token "$UNSET": refused rather than run without authentication */
                fprintf(stderr, "stratumd: --token: the token is empty\n");
                return 2;
            }
            sd_cfg.token = optarg;
            break;
        case O_TOKENFILE: {
            FILE *f = fopen(optarg, "r");
            if (!f || !fgets(token_buf, sizeof token_buf, f)) {
                fprintf(stderr, "stratumd: --token-file %s: %s\n", optarg, f ? "empty" : strerror(errno));
                if (f) fclose(f);
                return 2;
            }
            fclose(f);
            token_buf[strcspn(token_buf, "\r\n")] = 0;
            if (!token_buf[0]) {
                fprintf(stderr, "stratumd: --token-file %s: the first line is empty\n", optarg);
                return 2;
            }
            sd_cfg.token = token_buf;
            break;
        }
        case O_MAXJOBS: sd_cfg.max_jobs = (int)sd_arg_num("--max-jobs", optarg, 1, 100000); break;
        case O_MAXCELLS: sd_cfg.max_cells = (int)sd_arg_num("--max-cells", optarg, 1, 50000000); break;
        case O_MAXSNAPS: sd_cfg.max_snaps = (int)sd_arg_num("--max-snapshots", optarg, 1, 1000000); break;
        case O_MAXSNAPB:
            sd_cfg.max_snap_bytes = (size_t)sd_arg_num("--max-snapshot-bytes", optarg, 1024, 1ll << 50);
            break;
        case O_WEB: web = optarg; break;
        case O_MAXBODY: sd_cfg.max_body = (size_t)sd_arg_num("--max-body", optarg, 64, 1ll << 32); break;
        case O_MAXCONN: sd_cfg.max_conns = (int)sd_arg_num("--max-connections", optarg, 1, 10000); break;
        case O_TIMEOUT: sd_cfg.timeout_s = (int)sd_arg_num("--timeout", optarg, 1, 86400); break;
        case O_HDRTIMEOUT: sd_cfg.header_timeout_s = (int)sd_arg_num("--header-timeout", optarg, 0, 86400); break;
        case O_CORS: sd_cfg.cors = optarg; break;
        case O_DEMO: demo = optarg; break;
        case 'v':
        case O_VERBOSE: sd_cfg.verbose = 1; break;
        case O_VERSION: printf("stratumd %s\n", ST_VERSION); return 0;
        case 'h':
        case O_HELP: sd_usage(stdout); return 0;
        default: sd_usage(stderr); return 2;
        }
    }
    if (optind < argc) {
        fprintf(stderr, "stratumd: unexpected argument \"%s\"\n", argv[optind]);
        sd_usage(stderr);
        return 2;
    }
    sd_find_web(web);
    sd_started = sd_now();
    json_object_seed(0); /* Seed jansson's hash tables once, before any thread. */

    /* Signals are taken by sigwait() below; every thread inherits the mask. */
    sigset_t sigs;
    sigemptyset(&sigs);
    sigaddset(&sigs, SIGINT);
    sigaddset(&sigs, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &sigs, NULL);
    signal(SIGPIPE, SIG_IGN);

    if (sd_snapshots_init() != 0 || sd_jobs_init() != 0) return 1;
    if (sd_http_start() != 0) return 1;
    int port = sd_http_port();
    char host[80];
    if (strcmp(sd_cfg.bind, "0.0.0.0") == 0) snprintf(host, sizeof host, "127.0.0.1");
    else if (strcmp(sd_cfg.bind, "::") == 0) snprintf(host, sizeof host, "[::1]");
    else if (strchr(sd_cfg.bind, ':')) snprintf(host, sizeof host, "[%s]", sd_cfg.bind);
    else snprintf(host, sizeof host, "%s", sd_cfg.bind);
    printf("stratumd %s listening on http://%s:%d/ (web: %s; state-dir: %s; token: %s; max jobs: %d; max cells a job: %d)\n",
           ST_VERSION, host, port, sd_cfg.have_web ? sd_cfg.web_dir : "none", sd_cfg.state_dir ? sd_cfg.state_dir : "none",
           sd_cfg.token ? "required" : "none", sd_cfg.max_jobs, sd_cfg.max_cells);
    if (!sd_cfg.token && strcmp(sd_cfg.bind, "127.0.0.1") != 0 && strcmp(sd_cfg.bind, "::1") != 0 &&
        strcmp(sd_cfg.bind, "localhost") != 0)
        fprintf(stderr, "stratumd: warning: listening on %s without --token: anyone who can reach it can run jobs\n",
                sd_cfg.bind);
    if (demo) sd_start_demo(demo);
    printf("stratumd: dashboard: http://%s:%d/   try: curl -s %shttp://%s:%d/jobs\n", host, port,
           sd_cfg.token ? "-H \"Authorization: Bearer $STRATUM_TOKEN\" " : "", host, port);
    fflush(stdout);

    int sig = 0;
    while (sigwait(&sigs, &sig) != 0) {
    }
    fprintf(stderr, "stratumd: %s: pausing %d running job(s) and stopping\n", sig == SIGINT ? "SIGINT" : "SIGTERM",
            sd_jobs_running());
    sd_jobs_pause_all();
    if (sd_cfg.state_dir) sd_jobs_foreach(sd_save_job, NULL);
    sd_http_stop();
    sd_jobs_free_all();
    sd_snapshots_free();
    fprintf(stderr, "stratumd: stopped\n");
    return 0;
}
