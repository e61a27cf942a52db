/* mpi_cli.h -- the MPI side of `stratum-mpi sweep` (core/cli/mpi_main.c), used
 * by core/cli/sweep.c when it is compiled with -DST_MPI. Every function is
 * called from the main thread of a rank only (MPI_THREAD_FUNNELED). */
#ifndef STRATUM_MPI_CLI_H
#define STRATUM_MPI_CLI_H

int cli_mpi_rank(void); /* This rank, 0..size-1. */
int cli_mpi_size(void); /* Number of ranks. */
/* Collective, once per run, just before any simulation: returns 1 when every
 * rank got there (its arguments, scene and parameter sets were valid), 0 when
 * some rank failed before (that rank's messages are printed). */
int cli_mpi_start(void);
/* Send NUL-terminated text to rank 0 / receive it from rank src on rank 0
 * (malloc'd; NULL on failure). */
int cli_mpi_send_text(const char *text);
char *cli_mpi_recv_text(int src);

#endif
