/* torch's CPU random stream, reproduced draw for draw (included by zl_move.c).
 *
 * torch.Generator (CPU) is an MT19937 engine (ATen/core/MT19937RNGEngine.h); its state is copied
 * in from generator.get_state() and back with set_state() (zltorch/kernels/loop.py), so that a
 * run that draws here leaves the generator exactly where the same torch calls would have.  The
 * transformations are those of ATen (core/TransformationHelper.h, native/cpu/DistributionTemplates.h
 * of torch 2.x):
 *
 *   torch.randint(0, n, ...)           random() % n                        (n < 2^28)
 *   torch.rand(..., float32)           (random() & (2^24-1)) * 2^-24
 *   torch.rand(..., float64)           (random64() & (2^53-1)) * 2^-53,  random64 = hi << 32 | lo
 *   torch.randn(N >= 16, float32)      N uniforms, Box-Muller on each block of 16 (8 pairs,
 *                                      scalar libm logf / cosf / sinf), and if N % 16 != 0 the last
 *                                      16 values redrawn from 16 new uniforms and transformed again.
 *
 * The randn transform is torch's NormalFill16<float> of its AVX2 / AVX512 CPU kernels (the
 * vendored avx_mathfun.h, zlib licence); whether the whole stream matches the torch at hand is
 * checked at first use against torch itself (loop.py, rng_exact()), and the loop keeps the
 * torch draws where it does not.
 */

#define ZL_MT_N 624
#define ZL_MT_M 397

typedef struct {
    uint32_t state[ZL_MT_N];
    int64_t left, next;
} zl_mt;

static inline uint32_t zl_mt_twist(uint32_t u, uint32_t v)
{
    return (((u & 0x80000000u) | (v & 0x7fffffffu)) >> 1) ^ ((v & 1u) ? 0x9908b0dfu : 0u);
}

static void zl_mt_next_state(zl_mt *m)
{
    uint32_t *p = m->state;
    m->left = ZL_MT_N;
    m->next = 0;
    for (int j = ZL_MT_N - ZL_MT_M + 1; --j; p++) *p = p[ZL_MT_M] ^ zl_mt_twist(p[0], p[1]);
    for (int j = ZL_MT_M; --j; p++) *p = p[ZL_MT_M - ZL_MT_N] ^ zl_mt_twist(p[0], p[1]);
    *p = p[ZL_MT_M - ZL_MT_N] ^ zl_mt_twist(p[0], m->state[0]);
}

static inline uint32_t zl_mt_u32(zl_mt *m)
{
    if (--(m->left) == 0) zl_mt_next_state(m);
    uint32_t y = m->state[m->next++];
    y ^= (y >> 11);
    y ^= (y << 7) & 0x9d2c5680u;
    y ^= (y << 15) & 0xefc60000u;
    y ^= (y >> 18);
    return y;
}

static inline uint32_t zl_mt_temper(uint32_t y)
{
    y ^= (y >> 11);
    y ^= (y << 7) & 0x9d2c5680u;
    y ^= (y << 15) & 0xefc60000u;
    y ^= (y >> 18);
    return y;
}

/* n consecutive zl_mt_u32() values, in bulk (the tempering loop vectorises) */
static void zl_mt_fill_u32(zl_mt *m, uint32_t *out, int64_t n)
{
    while (n > 0) {
        int64_t avail = m->left - 1;       /* words before the next regeneration */
        if (avail <= 0) {
            *out++ = zl_mt_u32(m);         /* regenerates: left = 624, next = 1 */
            n--;
            continue;
        }
        const int64_t k = avail < n ? avail : n;
        const uint32_t *st = m->state + m->next;
        for (int64_t i = 0; i < k; i++) out[i] = zl_mt_temper(st[i]);
        m->next += k;
        m->left -= k;
        out += k;
        n -= k;
    }
}

static inline float zl_u32_f32(uint32_t x)
{
    return (float)(x & ((1u << 24) - 1)) * (1.0f / 16777216.0f);
}

static inline double zl_u32_f64(uint32_t hi, uint32_t lo)
{
    const uint64_t v = ((uint64_t)hi << 32) | (uint64_t)lo;
    return (double)(v & ((1ull << 53) - 1)) * (1.0 / 9007199254740992.0);
}

static inline float zl_mt_f32(zl_mt *m)
{
    return (float)(zl_mt_u32(m) & ((1u << 24) - 1)) * (1.0f / 16777216.0f);
}

static inline double zl_mt_f64(zl_mt *m)
{
    const uint64_t hi = zl_mt_u32(m);
    const uint64_t lo = zl_mt_u32(m);
    const uint64_t v = (hi << 32) | lo;
    return (double)(v & ((1ull << 53) - 1)) * (1.0 / 9007199254740992.0);
}

#if defined(__AVX2__) && defined(__FMA__) && defined(__GNUC__)
/* torch's NormalFill16<float> for AVX2 / AVX512 builds: avx_mathfun.h's log256_ps and
 * sincos256_ps, compiled as torch's GCC build compiles them, i.e. with mul + add contracted into
 * FMA where GCC sees fit (-ffp-contract=fast, GCC's default; this library is otherwise built
 * with -ffp-contract=off). */
#define ZL_RNG_EXACT_CAPABLE 1
#pragma GCC push_options
#pragma GCC optimize("fp-contract=fast")
#if defined(__clang__)
#pragma clang fp contract(fast)
#endif
#include "avx_mathfun.h"
static void zl_normal_fill_16(float *data)
{
    const __m256 one_ = _mm256_set1_ps(1.0f), minus_two_ = _mm256_set1_ps(-2.0f);
    const __m256 two_pi_ = _mm256_set1_ps((float)(2.0f * 3.14159265358979323846));
    const __m256 mean_ = _mm256_set1_ps(0.0f), std_ = _mm256_set1_ps(1.0f);
    const __m256 u1 = _mm256_sub_ps(one_, _mm256_loadu_ps(data));
    const __m256 u2 = _mm256_loadu_ps(data + 8);
    const __m256 radius = _mm256_sqrt_ps(_mm256_mul_ps(minus_two_, log256_ps(u1)));
    const __m256 theta = _mm256_mul_ps(two_pi_, u2);
    __m256 sintheta, costheta;
    sincos256_ps(theta, &sintheta, &costheta);
    const __m256 n1 = _mm256_mul_ps(radius, costheta);
    const __m256 n2 = _mm256_mul_ps(radius, sintheta);
    _mm256_storeu_ps(data, _mm256_fmadd_ps(n1, std_, mean_));
    _mm256_storeu_ps(data + 8, _mm256_fmadd_ps(n2, std_, mean_));
}
#pragma GCC pop_options
#else
/* torch's scalar NormalFill16<float> (builds without the AVX2 specialisation) */
#define ZL_RNG_EXACT_CAPABLE 0
static void zl_normal_fill_16(float *d)
{
    for (int j = 0; j < 8; j++) {
        const float u1 = 1.0f - d[j];
        const float u2 = d[j + 8];
        const float radius = sqrtf(-2.0f * logf(u1));
        const float theta = (float)(2.0 * 3.14159265358979323846 * (double)u2);
        d[j] = fmaf(radius * cosf(theta), 1.0f, 0.0f);
        d[j + 8] = fmaf(radius * sinf(theta), 1.0f, 0.0f);
    }
}
#endif

/* torch.randn(n) for n >= 16 (float32, mean 0, sd 1) */
static void zl_mt_randn_f32(zl_mt *m, float *d, int64_t n)
{
    for (int64_t i = 0; i < n; i++) d[i] = zl_mt_f32(m);
    for (int64_t i = 0; i < n - 15; i += 16) zl_normal_fill_16(d + i);
    if (n % 16 != 0) {
        float *e = d + n - 16;
        for (int i = 0; i < 16; i++) e[i] = zl_mt_f32(m);
        zl_normal_fill_16(e);
    }
}

/* torch.randn(n >= 16) from its words w: n + (n % 16 ? 16 : 0) of them; returns the count used */
static int64_t zl_words_randn_f32(const uint32_t *w, float *d, int64_t n)
{
    for (int64_t i = 0; i < n; i++) d[i] = zl_u32_f32(w[i]);
    for (int64_t i = 0; i < n - 15; i += 16) zl_normal_fill_16(d + i);
    if (n % 16 != 0) {
        float *e = d + n - 16;
        for (int i = 0; i < 16; i++) e[i] = zl_u32_f32(w[n + i]);
        zl_normal_fill_16(e);
        return n + 16;
    }
    return n;
}

/* torch.rand(n) * 2 - 1 (float32) */
static void zl_mt_uniform_pm1_f32(zl_mt *m, float *d, int64_t n)
{
    for (int64_t i = 0; i < n; i++) d[i] = zl_mt_f32(m) * 2.0f - 1.0f;
}

static void zl_mt_randint(zl_mt *m, int64_t *d, int64_t n, uint32_t range)
{
    for (int64_t i = 0; i < n; i++) d[i] = (int64_t)(zl_mt_u32(m) % range);
}

/* exported for the Python side (tests, the Q controller's draws) */
void zl_rng_rand_f32(zl_mt *m, float *d, int64_t n)
{
    for (int64_t i = 0; i < n; i++) d[i] = zl_mt_f32(m);
}
void zl_rng_rand_f64(zl_mt *m, double *d, int64_t n)
{
    for (int64_t i = 0; i < n; i++) d[i] = zl_mt_f64(m);
}
void zl_rng_randn_f32(zl_mt *m, float *d, int64_t n)
{
    if (n >= 16) zl_mt_randn_f32(m, d, n);
}
void zl_rng_randint(zl_mt *m, int64_t *d, int64_t n, int64_t range)
{
    zl_mt_randint(m, d, n, (uint32_t)range);
}
int zl_rng_state_size(void) { return (int)sizeof(zl_mt); }
