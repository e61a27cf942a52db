/* check.h -- a tiny TAP-style assertion kit for the unit tests. */
#ifndef STRATUM_CHECK_H
#define STRATUM_CHECK_H
#include <math.h>
#include <stdio.h>
static int check_failed_ = 0, check_passed_ = 0;
#define CHECK(cond, ...) do { if (cond) { check_passed_++; printf("ok - "); } \
    else { check_failed_++; printf("not ok - %s:%d: ", __FILE__, __LINE__); } \
    printf(__VA_ARGS__); printf("\n"); } while (0)
/* |a-b| <= tol, reported with both values. */
#define CHECK_NEAR(a, b, tol, what) do { double a_ = (a), b_ = (b); \
    CHECK(fabs(a_ - b_) <= (tol), "%s: %.17g vs %.17g (tol %g)", what, a_, b_, (double)(tol)); } while (0)
#define CHECK_DONE() (fprintf(stderr, "%d passed, %d failed\n", check_passed_, check_failed_), check_failed_ ? 1 : 0)
#endif
