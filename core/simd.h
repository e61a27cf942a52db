/* simd.h -- the AVX-512 and AVX2 pieces shared by the force kernel's
 * packing (forces.c), the neighbour-list scan and its validity pass
 * (neighbours.c). Each has a scalar twin doing lane by lane the same IEEE
 * operations, so every path gives the same bits; ST_HAVE_AVX512 and
 * ST_HAVE_AVX2 are 0 where the compiler cannot target them. */
#ifndef ST_SIMD_H
#define ST_SIMD_H

#include <stdlib.h>

/* One clone of a plain C loop per instruction set (x86-64-v4, v3 and the
 * baseline), picked at load time: the compiler vectorises each at its width.
 * For loops whose lanes are independent IEEE operations (the same bits on
 * every clone) or whose result is a decision. gcc only: clang 14 leaves a
 * clone's resolver unexported to other files, so its build (the fuzzers:
 * tests/fuzz) compiles these loops once, for the baseline; the hand-written
 * paths below it compiles as gcc does. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(ST_NO_CLONES)
#define ST_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define ST_CLONES
#endif

/* The minimum image of a difference on a period w (iw = 1 / w): dx - w k,
 * k = dx / w rounded to the nearest integer (ties to even), as two roundings
 * (w k is exact for the |k| <= 2 that occur). The scalar twin of the lanes
 * of st_min_image4 and st_min_image8; branch-free, no masks. */
static inline double st_min_image(double dx, double w, double iw) { return dx - __builtin_rint(dx * iw) * w; }

#if defined(__x86_64__) && defined(__GNUC__) && !defined(ST_NO_CLONES)
#include <immintrin.h>
/* Round to nearest (ties to even), no exception: the rounding immediate
 * (a constant expression, as clang requires). */
#define ST_RNDN (_MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC)
#define ST_HAVE_AVX512 1
#define ST_AVX512 __attribute__((target("avx512f,avx512vl")))

/* This CPU runs the AVX-512 paths (unless STRATUM_NO_AVX512 is set). */
static inline int st_avx512_usable(void) {
    return !getenv("STRATUM_NO_AVX512") && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl");
}

/* The AVX2 paths (target("avx2,fma")): the packing, the pair-law table,
 * the list scan, the validity pass (unless STRATUM_NO_AVX2 is set). */
#define ST_HAVE_AVX2 1
#define ST_AVX2 __attribute__((target("avx2,fma")))
static inline int st_avx2_usable(void) {
    return !getenv("STRATUM_NO_AVX2") && __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}

/* The widest vector paths this CPU runs: 2 AVX-512, 1 AVX2, 0 neither. */
static inline int st_vec_level(void) { return st_avx512_usable() ? 2 : st_avx2_usable(); }

/* AVX2 has no compress: the int32 lanes of a 4-bit mask moved to the front
 * by one pshufb with these bytes (the rest zero). */
static const unsigned char st_lut_ep4[16][16] __attribute__((aligned(16), unused)) = {
    {128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128},
    {0, 1, 2, 3, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128},
    {4, 5, 6, 7, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128},
    {0, 1, 2, 3, 4, 5, 6, 7, 128, 128, 128, 128, 128, 128, 128, 128},
    {8, 9, 10, 11, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128},
    {0, 1, 2, 3, 8, 9, 10, 11, 128, 128, 128, 128, 128, 128, 128, 128},
    {4, 5, 6, 7, 8, 9, 10, 11, 128, 128, 128, 128, 128, 128, 128, 128},
    {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 128, 128, 128, 128},
    {12, 13, 14, 15, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128, 128},
    {0, 1, 2, 3, 12, 13, 14, 15, 128, 128, 128, 128, 128, 128, 128, 128},
    {4, 5, 6, 7, 12, 13, 14, 15, 128, 128, 128, 128, 128, 128, 128, 128},
    {0, 1, 2, 3, 4, 5, 6, 7, 12, 13, 14, 15, 128, 128, 128, 128},
    {8, 9, 10, 11, 12, 13, 14, 15, 128, 128, 128, 128, 128, 128, 128, 128},
    {0, 1, 2, 3, 8, 9, 10, 11, 12, 13, 14, 15, 128, 128, 128, 128},
    {4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 128, 128, 128, 128},
    {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15}};

/* st_min_image lane by lane (round to nearest, ties to even, as rint). */
ST_AVX2 static inline __m256d st_min_image4(__m256d dx, __m256d w, __m256d iw) {
    return _mm256_sub_pd(dx, _mm256_mul_pd(_mm256_round_pd(_mm256_mul_pd(dx, iw), _MM_FROUND_TO_NEAREST_INT |
                                                                                   _MM_FROUND_NO_EXC), w));
}

/* r_j of cells j0 .. j3 as three columns: (x, y) by 16-byte loads and
 * unpacks, z by 8-byte loads (nothing read beyond a cell). */
ST_AVX2 static inline void st_load_rj4(const double *restrict pos, long j0, long j1, long j2, long j3, __m256d *x,
                                       __m256d *y, __m256d *z) {
    const double *p0 = pos + 3 * j0, *p1 = pos + 3 * j1, *p2 = pos + 3 * j2, *p3 = pos + 3 * j3;
    __m256d a = _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(p0)), _mm_loadu_pd(p2), 1);
    __m256d b = _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(p1)), _mm_loadu_pd(p3), 1);
    *x = _mm256_unpacklo_pd(a, b);
    *y = _mm256_unpackhi_pd(a, b);
    __m128d z01 = _mm_loadh_pd(_mm_load_sd(p0 + 2), p1 + 2), z23 = _mm_loadh_pd(_mm_load_sd(p2 + 2), p3 + 2);
    *z = _mm256_insertf128_pd(_mm256_castpd128_pd256(z01), z23, 1);
}

/* The periodic box, broadcast: w, d and their inverses. */
typedef struct {
    __m512d w, d, iw, id;
} st_box8;

ST_AVX512 static inline st_box8 st_box8_set(double w, double d) {
    st_box8 b = {_mm512_set1_pd(w), _mm512_set1_pd(d), _mm512_set1_pd(1.0 / w), _mm512_set1_pd(1.0 / d)};
    return b;
}

/* st_min_image lane by lane. */
ST_AVX512 static inline __m512d st_min_image8(__m512d dx, __m512d w, __m512d iw) {
    return _mm512_sub_pd(dx, _mm512_mul_pd(_mm512_roundscale_pd(_mm512_mul_pd(dx, iw), _MM_FROUND_TO_NEAREST_INT |
                                                                                        _MM_FROUND_NO_EXC), w));
}

#else
#define ST_HAVE_AVX512 0
#define ST_HAVE_AVX2 0
static inline int st_vec_level(void) { return 0; }
#endif

#endif
