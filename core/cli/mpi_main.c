/* mpi_main.c -- `stratum-mpi`: `stratum sweep` distributed over MPI ranks.
 *
 *   mpirun -np N [--hostfile FILE] stratum-mpi sweep SCENE --seeds N [options of stratum sweep]
 *
 * The sweep is core/cli/sweep.c compiled with -DST_MPI: every rank parses the
 * same arguments and validates the same parameter sets, then runs its share
 * of the fills (fill i, seed-major, on rank i % N) and all their forks on its
 * own --threads; rank 0 gathers every run's series (JSON text, 17 digits) and
 * prints the report of `stratum sweep`, which does not depend on N. See
 * docs/analysis.md, "Across machines with MPI".
 *
 * Output: rank 0 alone writes stdout and --out. The other ranks' stdout goes
 * to /dev/null and their stderr is held until the start: an error in the
 * arguments or the scene, the same on every rank, is printed once (by rank 0);
 * one that only some rank met (a scene file missing on its machine) is printed
 * by that rank, and nothing runs. Only this thread calls MPI; the worker
 * threads of the sweep only simulate.
 */
#include <mpi.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "cli.h"
#include "mpi_cli.h"

enum { TAG_LEN = 101, TAG_TEXT = 102 };
#define CHUNK (1 << 28) /* Bytes per message of a long text. */

static int g_rank, g_size;
static int g_agreed;      /* The start agreement is done. */
static int g_err = -1;    /* The real stderr while a non-root rank holds it. */
static FILE *g_hold;      /* What was written to stderr meanwhile. */

int cli_mpi_rank(void) { return g_rank; }
int cli_mpi_size(void) { return g_size; }

static void hold_stderr(void) {
    fflush(stderr);
    if (!(g_hold = tmpfile()) || (g_err = dup(2)) < 0 || dup2(fileno(g_hold), 2) < 0) {
        if (g_err >= 0) close(g_err);
        g_err = -1;
    }
}

/* Give stderr back; replay what was held, each line marked with the rank. */
static void release_stderr(int replay) {
    if (g_err < 0) return;
    fflush(stderr);
    dup2(g_err, 2);
    close(g_err);
    g_err = -1;
    if (replay && g_hold) {
        char line[4096];
        int bol = 1;
        rewind(g_hold);
        while (fgets(line, sizeof line, g_hold)) {
            if (bol) fprintf(stderr, "stratum-mpi: rank %d: ", g_rank);
            fputs(line, stderr);
            bol = line[strlen(line) - 1] == '\n';
        }
    }
    if (g_hold) fclose(g_hold);
    g_hold = NULL;
}

/* The collective behind cli_mpi_start: ok = 1 from the sweep at its start, 0
 * from main or exit when the sweep returned before it. */
static int agree(int ok) {
    int *all = malloc(sizeof(int) * (size_t)g_size), bad = 0, first = -1;
    if (!all) MPI_Abort(MPI_COMM_WORLD, 1);
    MPI_Allgather(&ok, 1, MPI_INT, all, 1, MPI_INT, MPI_COMM_WORLD);
    g_agreed = 1;
    for (int i = 0; i < g_size; i++)
        if (!all[i]) bad++, first = first < 0 ? i : first;
    release_stderr(!ok && all[0]); /* Rank 0 printed the same failure already. */
    if (ok && bad && g_rank == 0)
        fprintf(stderr, "stratum-mpi: %d rank(s) failed before the sweep started (first: rank %d; its messages "
                        "carry its rank); nothing was run\n", bad, first);
    free(all);
    return bad == 0;
}

int cli_mpi_start(void) { return agree(1); }

int cli_mpi_send_text(const char *text) {
    unsigned long long n = strlen(text);
    if (MPI_Send(&n, 1, MPI_UNSIGNED_LONG_LONG, 0, TAG_LEN, MPI_COMM_WORLD)) return -1;
    for (unsigned long long off = 0; off < n; off += CHUNK) {
        int len = n - off < CHUNK ? (int)(n - off) : CHUNK;
        if (MPI_Send(text + off, len, MPI_CHAR, 0, TAG_TEXT, MPI_COMM_WORLD)) return -1;
    }
    return 0;
}

char *cli_mpi_recv_text(int src) {
    unsigned long long n = 0;
    if (MPI_Recv(&n, 1, MPI_UNSIGNED_LONG_LONG, src, TAG_LEN, MPI_COMM_WORLD, MPI_STATUS_IGNORE)) return NULL;
    char *buf = malloc(n + 1);
    if (!buf) MPI_Abort(MPI_COMM_WORLD, 1); /* The sender would wait for ever. */
    for (unsigned long long off = 0; off < n; off += CHUNK) {
        int len = n - off < CHUNK ? (int)(n - off) : CHUNK;
        if (MPI_Recv(buf + off, len, MPI_CHAR, src, TAG_TEXT, MPI_COMM_WORLD, MPI_STATUS_IGNORE)) {
            free(buf);
            return NULL;
        }
    }
    buf[n] = 0;
    return buf;
}

/* exit() inside the sweep (an option without its value) happens on every rank
 * alike, before the start: keep the collective and finalise. */
static void at_exit(void) {
    int done = 0;
    MPI_Finalized(&done);
    if (done) return;
    if (!g_agreed) agree(0);
    MPI_Finalize();
}

static void usage(FILE *f) {
    fputs("usage: mpirun -np N [--hostfile FILE] stratum-mpi sweep SCENE --seeds N [options of `stratum sweep`]\n"
          "Runs the sweep of `stratum sweep` with its fills and their forks spread over the MPI ranks\n"
          "(--threads worker threads on each); rank 0 prints the same report and writes the same --out\n"
          "document as `stratum sweep` with the same arguments (docs/analysis.md).\n",
          f);
}

int main(int argc, char **argv) {
    int provided = 0;
    MPI_Init_thread(&argc, &argv, MPI_THREAD_FUNNELED, &provided);
    MPI_Comm_rank(MPI_COMM_WORLD, &g_rank);
    MPI_Comm_size(MPI_COMM_WORLD, &g_size);
    atexit(at_exit);
    if (g_rank) {
        if (!freopen("/dev/null", "w", stdout)) fclose(stdout);
        hold_stderr();
    }
    if (provided < MPI_THREAD_FUNNELED && g_rank == 0)
        fprintf(stderr, "stratum-mpi: note: the MPI library gives thread level %d (< FUNNELED); only the main "
                        "thread calls MPI, so this should still work\n", provided);
    int code;
    if (argc >= 2 && !strcmp(argv[1], "sweep")) code = cli_sweep(argc - 2, argv + 2);
    else if (argc >= 2 && (!strcmp(argv[1], "--help") || !strcmp(argv[1], "-h"))) {
        usage(stdout);
        code = 0;
    } else {
        if (argc >= 2) fprintf(stderr, "stratum-mpi: only `sweep` runs over MPI; use `stratum %s`\n", argv[1]);
        usage(stderr);
        code = 2;
    }
    if (!g_agreed) agree(0);
    fflush(stdout);
    MPI_Finalize();
    return code;
}
