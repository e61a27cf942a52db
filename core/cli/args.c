/* args.c -- the command line's checks of option values and output paths,
 * shared by every subcommand: a value is refused naming its option, before
 * any simulation runs. */
#include <ctype.h>
#include <errno.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "cli.h"

/* Why s is not a plain number: strto* skip leading blanks, take "" as 0 and
 * stop at the first stray character. */
static const char *syntax_problem(const char *s, const char *end) {
    if (!s[0]) return "empty";
    if (isspace((unsigned char)s[0]) || end == s || *end) return "not a number";
    return NULL;
}

static void int_range(char *b, size_t n, long long lo, long long hi) {
    if (lo == 0 && hi == LLONG_MAX) snprintf(b, n, "a non-negative integer");
    else if (lo == 1 && hi == LLONG_MAX) snprintf(b, n, "a positive integer");
    else snprintf(b, n, "an integer in [%lld, %lld]", lo, hi);
}

int cli_parse_int(const char *opt, const char *s, long long lo, long long hi, long long *out) {
    char *end = NULL, want[96];
    errno = 0;
    long long v = strtoll(s, &end, 10);
    const char *why = syntax_problem(s, end);
    if (!why && (errno == ERANGE || v < lo || v > hi)) why = "out of range";
    if (why) {
        int_range(want, sizeof want, lo, hi);
        fprintf(stderr, "stratum: %s must be %s, got '%s' (%s)\n", opt, want, s, why);
        return -1;
    }
    *out = v;
    return 0;
}

int cli_parse_uint(const char *opt, const char *s, unsigned long long hi, unsigned long long *out) {
    char *end = NULL;
    errno = 0;
    unsigned long long v = strtoull(s, &end, 10);
    const char *why = syntax_problem(s, end);
    if (!why && s[0] == '-') why = "negative"; /* strtoull wraps "-1" round to ULLONG_MAX. */
    if (!why && (errno == ERANGE || v > hi)) why = "out of range";
    if (why) {
        fprintf(stderr, "stratum: %s must be an integer in [0, %llu], got '%s' (%s)\n", opt, hi, s, why);
        return -1;
    }
    *out = v;
    return 0;
}

int cli_push_text(json_t *a, const char *opt, const char *s) {
    json_t *v = json_string(s);
    if (!v || json_array_append_new(a, v)) {
        fprintf(stderr, "stratum: %s '%s' is not UTF-8 text\n", opt, s);
        return -1;
    }
    return 0;
}

int cli_parse_num(const char *opt, const char *s, double lo, double hi, int lo_open, double *out) {
    char *end = NULL, want[96];
    errno = 0;
    double v = strtod(s, &end);
    const char *why = syntax_problem(s, end);
    /* Overflow gives inf; ERANGE on underflow ("1e-400") is a tiny number, not an error. */
    if (!why && (!isfinite(v) || v < lo || v > hi || (lo_open && v == lo))) why = "out of range";
    if (why) {
        if (lo == -DBL_MAX && hi == DBL_MAX) snprintf(want, sizeof want, "a finite number");
        else if (lo == 0 && hi == DBL_MAX)
            snprintf(want, sizeof want, "a %s number", lo_open ? "positive" : "non-negative");
        else snprintf(want, sizeof want, "a number in %c%g, %g]", lo_open ? '(' : '[', lo, hi);
        fprintf(stderr, "stratum: %s must be %s, got '%s' (%s)\n", opt, want, s, why);
        return -1;
    }
    *out = v;
    return 0;
}

/* The directory part of path ("." when it has none). */
static void dir_of(const char *path, char *b, size_t n) {
    const char *slash = strrchr(path, '/');
    if (!slash) snprintf(b, n, ".");
    else if (slash == path) snprintf(b, n, "/");
    else snprintf(b, n, "%.*s", (int)(slash - path), path);
}

/* 0 when dir (where path is to be made) exists and can be written into. */
static int dir_usable(const char *opt, const char *path, const char *dir) {
    struct stat st;
    if (stat(dir, &st) || !S_ISDIR(st.st_mode)) {
        fprintf(stderr, "stratum: %s %s: the directory %s does not exist\n", opt, path, dir);
        return -1;
    }
    if (access(dir, W_OK | X_OK)) {
        fprintf(stderr, "stratum: %s %s: the directory %s is not writable: %s\n", opt, path, dir, strerror(errno));
        return -1;
    }
    return 0;
}

int cli_check_output(const char *opt, const char *path) {
    struct stat st;
    char dir[4096];
    if (!path[0]) {
        fprintf(stderr, "stratum: %s needs a file name, got ''\n", opt);
        return -1;
    }
    if (stat(path, &st) == 0) {
        if (S_ISDIR(st.st_mode)) {
            fprintf(stderr, "stratum: %s %s: is a directory; give a file name\n", opt, path);
            return -1;
        }
        if (access(path, W_OK)) {
            fprintf(stderr, "stratum: %s %s: cannot be written: %s\n", opt, path, strerror(errno));
            return -1;
        }
        return 0;
    }
    if (errno != ENOENT) {
        fprintf(stderr, "stratum: %s %s: %s\n", opt, path, strerror(errno));
        return -1;
    }
    dir_of(path, dir, sizeof dir);
    return dir_usable(opt, path, dir);
}

int cli_check_output_dir(const char *opt, const char *path) {
    struct stat st;
    char dir[4096];
    if (!path[0]) {
        fprintf(stderr, "stratum: %s needs a directory name, got ''\n", opt);
        return -1;
    }
    if (stat(path, &st) == 0) {
        if (!S_ISDIR(st.st_mode)) {
            fprintf(stderr, "stratum: %s %s: exists and is not a directory\n", opt, path);
            return -1;
        }
        if (access(path, W_OK | X_OK)) {
            fprintf(stderr, "stratum: %s %s: the directory is not writable: %s\n", opt, path, strerror(errno));
            return -1;
        }
        return 0;
    }
    if (errno != ENOENT) {
        fprintf(stderr, "stratum: %s %s: %s\n", opt, path, strerror(errno));
        return -1;
    }
    /* It will be created (one level, as mkdir does): its parent must be there. */
    char trimmed[4096];
    snprintf(trimmed, sizeof trimmed, "%s", path);
    for (size_t n = strlen(trimmed); n > 1 && trimmed[n - 1] == '/'; n--) trimmed[n - 1] = 0;
    dir_of(trimmed, dir, sizeof dir);
    return dir_usable(opt, path, dir);
}

int cli_is_help(const char *a) { return !strcmp(a, "--help") || !strcmp(a, "-h"); }

int cli_is_option(const char *a) { return a[0] == '-' && a[1] != 0; }
