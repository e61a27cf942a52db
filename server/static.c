/* static.c -- GET for files under the --web directory (the dashboard), and
 * nothing else: no ".." or hidden segments, and the resolved real path (after
 * every symlink) must lie inside the real path of the web directory. */
#include <fcntl.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

#include "server.h"

static const struct {
    const char *ext, *type;
} sd_types[] = {
    {".html", "text/html; charset=utf-8"},
    {".htm", "text/html; charset=utf-8"},
    {".js", "text/javascript; charset=utf-8"},
    {".mjs", "text/javascript; charset=utf-8"},
    {".css", "text/css; charset=utf-8"},
    {".json", "application/json"},
    {".map", "application/json"},
    {".svg", "image/svg+xml"},
    {".png", "image/png"},
    {".jpg", "image/jpeg"},
    {".jpeg", "image/jpeg"},
    {".gif", "image/gif"},
    {".ico", "image/x-icon"},
    {".txt", "text/plain; charset=utf-8"},
    {".md", "text/markdown; charset=utf-8"},
    {".wasm", "application/wasm"},
    {".woff", "font/woff"},
    {".woff2", "font/woff2"},
    {NULL, NULL},
};

static const char *sd_content_type(const char *path) {
    const char *dot = strrchr(path, '.');
    const char *slash = strrchr(path, '/');
    if (dot && (!slash || dot > slash))
        for (int i = 0; sd_types[i].ext; i++)
            if (strcasecmp(dot, sd_types[i].ext) == 0) return sd_types[i].type;
    return "application/octet-stream";
}

/* 1 if every segment of the URL path is a plain name (no "", ".", "..",
 * hidden files, backslashes or control characters). A trailing "/" is fine. */
static int sd_path_clean(const char *p) {
    if (p[0] != '/') return 0;
    for (const char *c = p; *c; c++)
        if ((unsigned char)*c < 0x20 || *c == '\\' || *c == 0x7f) return 0;
    const char *s = p + 1;
    while (*s) {
        const char *e = strchr(s, '/');
        size_t n = e ? (size_t)(e - s) : strlen(s);
        if (n == 0 || s[0] == '.') return 0;
        if (!e) break;
        s = e + 1;
    }
    return 1;
}

/* Is the real path inside the web directory? */
static int sd_inside(const char *real) {
    size_t n = strlen(sd_cfg.web_dir);
    return strncmp(real, sd_cfg.web_dir, n) == 0 && (real[n] == '/' || real[n] == 0);
}

void sd_static_serve(sd_req *r) {
    if (!sd_cfg.have_web) {
        sd_reply_error(r, "not_found", NULL, "%s: no web directory (start with --web DIR)", r->path);
        return;
    }
    if (!sd_path_clean(r->path)) {
        sd_reply_error(r, "not_found", NULL, "%s: not found", r->path);
        return;
    }
    char want[PATH_MAX + 64], real[PATH_MAX];
    size_t pl = strlen(r->path);
    int n = snprintf(want, sizeof want, "%s%s%s", sd_cfg.web_dir, r->path, r->path[pl - 1] == '/' ? "index.html" : "");
    if (n < 0 || (size_t)n >= sizeof want || !realpath(want, real) || !sd_inside(real)) {
        sd_reply_error(r, "not_found", NULL, "%s: not found", r->path);
        return;
    }
    struct stat st;
    if (stat(real, &st) == 0 && S_ISDIR(st.st_mode)) {
        /* A directory: its index.html, checked again. */
        n = snprintf(want, sizeof want, "%s/index.html", real);
        if (n < 0 || (size_t)n >= sizeof want || !realpath(want, real) || !sd_inside(real)) {
            sd_reply_error(r, "not_found", NULL, "%s: not found", r->path);
            return;
        }
    }
    int fd = open(real, O_RDONLY | O_CLOEXEC | O_NOFOLLOW);
    if (fd < 0 || fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
        if (fd >= 0) close(fd);
        sd_reply_error(r, "not_found", NULL, "%s: not found", r->path);
        return;
    }
    r->status = 200;
    r->reply_fd = fd;
    r->reply_fd_size = (size_t)st.st_size;
    r->ctype = sd_content_type(real);
}
