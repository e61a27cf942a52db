/* http.c -- libmicrohttpd glue: the listening socket, one thread per
 * connection (so a handler may block, e.g. "wait": true), body accumulation
 * under --max-body, connection limits and timeouts, and turning an sd_req
 * reply into an MHD response. Nothing here knows a route. */
#include <arpa/inet.h>
#include <errno.h>
#include <microhttpd.h>
#include <netdb.h>
#include <netinet/in.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "server.h"

static struct MHD_Daemon *sd_daemon;
static int sd_port;

/* ----- connections: the over-limit 503 and the header deadline ------------------
 *
 * MHD accepts up to --max-connections + SD_CONN_SPARE connections; those
 * beyond --max-connections get a 503 with the JSON error body instead of a
 * reset (beyond the spare ones, MHD refuses them). A connection that has
 * not sent a complete request head within --header-timeout seconds of
 * opening (or of its last request, on a kept-alive connection) is shut
 * down by the watchdog: a client that trickles header lines (slowloris)
 * cannot hold the slots, which the idle --timeout alone would let it do. */

#define SD_CONN_SPARE 16

typedef struct sd_conn {
    struct sd_conn *prev, *next;
    MHD_socket fd;
    struct sockaddr_storage peer; /* checked before the shutdown: the fd is this connection's */
    socklen_t plen;
    double since;                 /* sd_now() when it began to wait for a request head */
    int in_request;               /* between the head's arrival and the request's completion */
    int over;                     /* opened beyond --max-connections: its requests get the 503 */
} sd_conn;

static pthread_mutex_t sd_conn_mu = PTHREAD_MUTEX_INITIALIZER;
static sd_conn *sd_conns;
static int sd_nconns;
static pthread_t sd_watch_thread;
static volatile int sd_watch_stop, sd_watch_on;

static void sd_notify_conn(void *cls, struct MHD_Connection *c, void **socket_context,
                           enum MHD_ConnectionNotificationCode toe) {
    (void)cls;
    if (toe == MHD_CONNECTION_NOTIFY_STARTED) {
        sd_conn *k = calloc(1, sizeof *k);
        if (!k) return;
        const union MHD_ConnectionInfo *ci = MHD_get_connection_info(c, MHD_CONNECTION_INFO_CONNECTION_FD);
        k->fd = ci ? ci->connect_fd : MHD_INVALID_SOCKET;
        k->plen = sizeof k->peer;
        if (k->fd == MHD_INVALID_SOCKET || getpeername(k->fd, (struct sockaddr *)&k->peer, &k->plen) != 0) k->plen = 0;
        k->since = sd_now();
        pthread_mutex_lock(&sd_conn_mu);
        k->next = sd_conns;
        if (sd_conns) sd_conns->prev = k;
        sd_conns = k;
        sd_nconns++;
        k->over = sd_nconns > sd_cfg.max_conns; /* decided once: the newcomer, not an older kept-alive one */
        pthread_mutex_unlock(&sd_conn_mu);
        *socket_context = k;
    } else if (toe == MHD_CONNECTION_NOTIFY_CLOSED && *socket_context) {
        sd_conn *k = *socket_context;
        pthread_mutex_lock(&sd_conn_mu);
        if (k->prev) k->prev->next = k->next;
        else sd_conns = k->next;
        if (k->next) k->next->prev = k->prev;
        sd_nconns--;
        pthread_mutex_unlock(&sd_conn_mu);
        free(k);
        *socket_context = NULL;
    }
}

static sd_conn *sd_conn_of(struct MHD_Connection *c) {
    const union MHD_ConnectionInfo *ci = MHD_get_connection_info(c, MHD_CONNECTION_INFO_SOCKET_CONTEXT);
    return ci ? (sd_conn *)ci->socket_context : NULL;
}

/* Once a second: shut down the connections whose request head is overdue.
 * Under the lock, so the entry (and its fd, which MHD closes only after
 * NOTIFY_CLOSED has taken the entry out) is still that connection's; the
 * peer address is compared as well. MHD's thread then sees the socket
 * fail and closes it. */
static void *sd_watch(void *arg) {
    (void)arg;
    while (!sd_watch_stop) {
        sleep(1);
        double now = sd_now();
        pthread_mutex_lock(&sd_conn_mu);
        for (sd_conn *k = sd_conns; k; k = k->next) {
            if (k->in_request || now - k->since < sd_cfg.header_timeout_s || k->fd == MHD_INVALID_SOCKET) continue;
            struct sockaddr_storage p;
            socklen_t pl = sizeof p;
            if (k->plen && getpeername(k->fd, (struct sockaddr *)&p, &pl) == 0 && pl == k->plen &&
                memcmp(&p, &k->peer, pl) == 0) {
                if (sd_cfg.verbose) fprintf(stderr, "stratumd: no request head in %d s: connection closed\n",
                                            sd_cfg.header_timeout_s);
                shutdown(k->fd, SHUT_RDWR);
            }
            k->fd = MHD_INVALID_SOCKET; /* once */
        }
        pthread_mutex_unlock(&sd_conn_mu);
    }
    return NULL;
}

/* Per-request state kept by MHD between the calls of the access handler. */
typedef struct sd_upload {
    char *buf;
    size_t len, cap;
    int too_large;
    int replied;   /* A response was queued before the body was read. */
    int over;      /* Beyond --max-connections: a 503, and the connection closed. */
} sd_upload;

const char *sd_req_query(sd_req *r, const char *name) {
    return MHD_lookup_connection_value((struct MHD_Connection *)r->conn, MHD_GET_ARGUMENT_KIND, name);
}

const char *sd_req_header(sd_req *r, const char *name) {
    return MHD_lookup_connection_value((struct MHD_Connection *)r->conn, MHD_HEADER_KIND, name);
}

/* Append upload data, keeping at most --max-body bytes; beyond that the rest
 * is read and dropped so the client still gets its 413 cleanly. */
static void sd_upload_add(sd_upload *u, const char *data, size_t n) {
    if (u->too_large) return;
    if (u->len + n > sd_cfg.max_body) {
        u->too_large = 1;
        free(u->buf);
        u->buf = NULL;
        u->len = u->cap = 0;
        return;
    }
    if (u->len + n + 1 > u->cap) {
        size_t cap = u->cap ? u->cap : 4096;
        while (cap < u->len + n + 1) cap *= 2;
        char *nb = realloc(u->buf, cap);
        if (!nb) {
            u->too_large = 1;   /* Cannot hold it: treat as too large. */
            free(u->buf);
            u->buf = NULL;
            u->len = u->cap = 0;
            return;
        }
        u->buf = nb;
        u->cap = cap;
    }
    memcpy(u->buf + u->len, data, n);
    u->len += n;
    u->buf[u->len] = 0;
}

static enum MHD_Result sd_queue(struct MHD_Connection *c, sd_req *r, int close_after) {
    struct MHD_Response *resp;
    if (r->reply_fd >= 0) {
        resp = MHD_create_response_from_fd(r->reply_fd_size, r->reply_fd);
        if (!resp) close(r->reply_fd);
        r->reply_fd = -1;
    } else if (r->reply && r->reply_len) {
        resp = MHD_create_response_from_buffer(r->reply_len, r->reply, MHD_RESPMEM_MUST_FREE);
        if (resp) r->reply = NULL;
    } else {
        resp = MHD_create_response_from_buffer(0, (void *)"", MHD_RESPMEM_PERSISTENT);
    }
    if (!resp) return MHD_NO;
    if (r->ctype && r->status != 204) MHD_add_response_header(resp, MHD_HTTP_HEADER_CONTENT_TYPE, r->ctype);
    MHD_add_response_header(resp, "X-Content-Type-Options", "nosniff");
    if (close_after) MHD_add_response_header(resp, MHD_HTTP_HEADER_CONNECTION, "close");
    if (r->route) MHD_add_response_header(resp, MHD_HTTP_HEADER_CACHE_CONTROL, "no-store");
    if (r->allow[0]) MHD_add_response_header(resp, MHD_HTTP_HEADER_ALLOW, r->allow);
    if (r->www_auth) MHD_add_response_header(resp, MHD_HTTP_HEADER_WWW_AUTHENTICATE, "Bearer realm=\"stratumd\"");
    if (sd_cfg.cors) {
        MHD_add_response_header(resp, "Access-Control-Allow-Origin", sd_cfg.cors);
        MHD_add_response_header(resp, "Vary", "Origin");
        if (strcmp(r->method, "OPTIONS") == 0) {
            MHD_add_response_header(resp, "Access-Control-Allow-Methods", r->allow[0] ? r->allow : "GET");
            MHD_add_response_header(resp, "Access-Control-Allow-Headers", "Authorization, Content-Type");
            MHD_add_response_header(resp, "Access-Control-Max-Age", "600");
        }
    }
    enum MHD_Result ret = MHD_queue_response(c, (unsigned)r->status, resp);
    MHD_destroy_response(resp);
    return ret;
}

static enum MHD_Result sd_handle(struct MHD_Connection *c, const char *url, const char *method, sd_upload *u) {
    double t0 = sd_now();
    sd_req r;
    memset(&r, 0, sizeof r);
    r.method = method;
    r.path = url;
    r.conn = c;
    r.body_data = u->buf;
    r.body_len = u->len;
    r.body_too_large = u->too_large;
    r.reply_fd = -1;
    r.status = 500;
    if (u->over)
        sd_reply_error(&r, "too_many_connections", NULL, "%d connections are open already (--max-connections); try again",
                       sd_cfg.max_conns);
    else
        sd_dispatch(&r);
    if (sd_cfg.verbose)
        fprintf(stderr, "stratumd: %s %s -> %d (%zu bytes, %.1f ms)\n", method, url, r.status,
                r.reply_fd >= 0 ? r.reply_fd_size : r.reply_len, 1e3 * (sd_now() - t0));
    enum MHD_Result ret = sd_queue(c, &r, u->over);
    free(r.reply);
    if (r.reply_fd >= 0) close(r.reply_fd);
    json_decref(r.body);
    return ret;
}

static enum MHD_Result sd_access(void *cls, struct MHD_Connection *c, const char *url, const char *method,
                                 const char *version, const char *upload_data, size_t *upload_size,
                                 void **con_cls) {
    sd_upload *u = *con_cls;
    if (!u) {
        u = calloc(1, sizeof *u);
        if (!u) return MHD_NO;
        *con_cls = u;
        sd_conn *k = sd_conn_of(c);
        int over = 0;
        pthread_mutex_lock(&sd_conn_mu);
        if (k) k->in_request = 1;
        over = k ? k->over : sd_nconns > sd_cfg.max_conns;
        pthread_mutex_unlock(&sd_conn_mu);
        if (over) { /* one of the spare connections: told so, then closed */
            u->replied = 1;
            u->over = 1;
            return sd_handle(c, url, method, u);
        }
        /* A declared body far beyond the limit, or one the client waits to
         * send (Expect: 100-continue), is refused before it is read. */
        const char *cl = MHD_lookup_connection_value(c, MHD_HEADER_KIND, MHD_HTTP_HEADER_CONTENT_LENGTH);
        const char *ex = MHD_lookup_connection_value(c, MHD_HEADER_KIND, MHD_HTTP_HEADER_EXPECT);
        if (cl) {
            unsigned long long n = strtoull(cl, NULL, 10);
            if (n > sd_cfg.max_body && (ex || n > 4 * (unsigned long long)sd_cfg.max_body + (1u << 20))) {
                u->too_large = 1;
                u->replied = 1;
                return sd_handle(c, url, method, u);
            }
        }
        return MHD_YES;
    }
    if (*upload_size) {
        sd_upload_add(u, upload_data, *upload_size);
        *upload_size = 0;
        return MHD_YES;
    }
    if (u->replied) return MHD_YES;
    u->replied = 1;
    return sd_handle(c, url, method, u);
}

static int sd_hexval(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* Decode %HH in paths and query arguments, in place. A decoded NUL would cut
 * the C string short ("/index.html%00.js" -> "/index.html"), so it becomes
 * 0x01 instead: a control character that no route and no file name matches. */
static size_t sd_unescape(void *cls, struct MHD_Connection *c, char *s) {
    char *w = s;
    for (const char *r = s; *r; r++) {
        int hi, lo;
        if (r[0] == '%' && (hi = sd_hexval(r[1])) >= 0 && (lo = sd_hexval(r[2])) >= 0) {
            int v = hi * 16 + lo;
            *w++ = (char)(v ? v : 1);
            r += 2;
        } else {
            *w++ = *r;
        }
    }
    *w = 0;
    return (size_t)(w - s);
}

static void sd_completed(void *cls, struct MHD_Connection *c, void **con_cls, enum MHD_RequestTerminationCode toe) {
    sd_conn *k = sd_conn_of(c);
    if (k) { /* a kept-alive connection waits for its next request head from now */
        pthread_mutex_lock(&sd_conn_mu);
        k->in_request = 0;
        k->since = sd_now();
        pthread_mutex_unlock(&sd_conn_mu);
    }
    sd_upload *u = *con_cls;
    if (u) {
        free(u->buf);
        free(u);
        *con_cls = NULL;
    }
}

/* Open, bind and listen ourselves, so bind errors are reported clearly. */
static int sd_listen(int *ipv6) {
    struct addrinfo hints, *res = NULL;
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    hints.ai_flags = AI_PASSIVE;
    char port[16];
    snprintf(port, sizeof port, "%d", sd_cfg.port);
    int rc = getaddrinfo(sd_cfg.bind, port, &hints, &res);
    if (rc != 0) {
        fprintf(stderr, "stratumd: --bind %s: %s\n", sd_cfg.bind, gai_strerror(rc));
        return -1;
    }
    int fd = socket(res->ai_family, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0) {
        fprintf(stderr, "stratumd: socket: %s\n", strerror(errno));
        freeaddrinfo(res);
        return -1;
    }
    int one = 1;
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (bind(fd, res->ai_addr, res->ai_addrlen) != 0 || listen(fd, 128) != 0) {
        fprintf(stderr, "stratumd: cannot listen on %s port %d: %s\n", sd_cfg.bind, sd_cfg.port, strerror(errno));
        close(fd);
        freeaddrinfo(res);
        return -1;
    }
    *ipv6 = res->ai_family == AF_INET6;
    freeaddrinfo(res);
    struct sockaddr_storage ss;
    socklen_t sl = sizeof ss;
    if (getsockname(fd, (struct sockaddr *)&ss, &sl) == 0)
        sd_port = ntohs(ss.ss_family == AF_INET6 ? ((struct sockaddr_in6 *)&ss)->sin6_port
                                                 : ((struct sockaddr_in *)&ss)->sin_port);
    return fd;
}

int sd_http_start(void) {
    int ipv6 = 0;
    int fd = sd_listen(&ipv6);
    if (fd < 0) return -1;
    unsigned flags = MHD_USE_THREAD_PER_CONNECTION | MHD_USE_INTERNAL_POLLING_THREAD | MHD_USE_AUTO |
                     MHD_USE_ERROR_LOG | (ipv6 ? MHD_USE_IPv6 : 0);
    sd_daemon = MHD_start_daemon(flags, 0, NULL, NULL, sd_access, NULL,
                                 MHD_OPTION_LISTEN_SOCKET, (MHD_socket)fd,
                                 MHD_OPTION_CONNECTION_LIMIT, (unsigned)(sd_cfg.max_conns + SD_CONN_SPARE),
                                 MHD_OPTION_NOTIFY_CONNECTION, sd_notify_conn, NULL,
                                 MHD_OPTION_CONNECTION_TIMEOUT, (unsigned)sd_cfg.timeout_s,
                                 MHD_OPTION_NOTIFY_COMPLETED, sd_completed, NULL,
                                 MHD_OPTION_UNESCAPE_CALLBACK, sd_unescape, NULL,
                                 MHD_OPTION_END);
    if (!sd_daemon) {
        fprintf(stderr, "stratumd: cannot start the HTTP server on %s:%d\n", sd_cfg.bind, sd_port);
        close(fd);
        return -1;
    }
    if (sd_cfg.header_timeout_s > 0 && pthread_create(&sd_watch_thread, NULL, sd_watch, NULL) == 0) sd_watch_on = 1;
    return 0;
}

void sd_http_stop(void) {
    if (sd_watch_on) {
        sd_watch_stop = 1;
        pthread_join(sd_watch_thread, NULL);
        sd_watch_on = 0;
    }
    if (sd_daemon) MHD_stop_daemon(sd_daemon);
    sd_daemon = NULL;
}

int sd_http_port(void) { return sd_port; }
