/* Fused move kernel of the Zanutto-Lew network (zltorch.kernels).
 *
 * One call runs the whole move (params.move_steps time steps of Eqs. 1-9 plus the move timeline
 * of zltorch/move.py) for B agents with per-agent parameters.  Compiled on first use by
 * zltorch/kernels/__init__.py, loaded with ctypes, called on the tensors' memory.
 *
 * Exported: zl_move_f32(const zl_args *), zl_move_f64(const zl_args *), zl_abi_version().
 *
 * Compile flags (set by the loader): -O3 -march=native -ffp-contract=off ... and NO -ffast-math:
 * the arithmetic is IEEE, operation for operation as in zl_step (no fused multiply-add, which
 * torch does not use for these element-wise ops either).  Subnormal numbers are flushed to zero
 * (MXCSR FTZ + DAZ on x86 with SSE) for the duration of the call when args->ftz is set, and the
 * caller's MXCSR is restored on exit; on other architectures subnormal results are kept.
 */

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <pthread.h>
#if defined(__SSE__)
#include <xmmintrin.h>
#endif

#define ZL_ABI_VERSION 2
/* bytes per vector: one group of agents = 16 floats / 8 doubles with AVX-512, else 8 / 4
 * (GCC vector extensions lower wider vectors to what the target has) */
#if defined(__AVX512F__)
#define ZL_VBYTES 64
#else
#define ZL_VBYTES 32
#endif
#define ZL_MAX_CS 16
#define ZL_MAX_R 8
#define ZL_PREFETCH 2 /* steps ahead */
#define ZL_PRAGMA(x) _Pragma(#x)
#if defined(__GNUC__) && !defined(__clang__)
#define ZL_UNROLL ZL_PRAGMA(GCC unroll 16)
#else
#define ZL_UNROLL
#endif

/* Order of the rows of the packed (ZP_COUNT, B) parameter table (see PARAM_ORDER in
 * __init__.py, which must list the same names in the same order). */
enum {
    ZP_BETA, ZP_EPSILON, ZP_XI, ZP_NU, ZP_SIGMA, ZP_MU, ZP_KAPPA, ZP_ETA_I, ZP_ETA_D, ZP_PSI,
    ZP_OMEGA, ZP_LAMBDA_POS, ZP_LAMBDA_NEG, ZP_V_US, ZP_VX_MAX, ZP_W_MAX, ZP_PHI,
    ZP_EXPLORE_NOISE, ZP_COUNT
};

/* Must match _Args in __init__.py field for field. */
typedef struct {
    int64_t B, n_cs, n_r, S, cs_steps, resp_steps, us_steps, explore_step;
    int64_t trace_reset_move, no_resp_random, clip, aversive, ftz, nthreads;
    const void *params;            /* (ZP_COUNT, B) ZT */
    const void *in_t_cs, *in_t_us, *in_t_r, *in_vx, *in_w;   /* ZT, agent-major, contiguous */
    const int64_t *in_r_active, *in_r_left;
    const void *cs, *us_if, *noise;                /* (B,n_cs), (B,n_r), (S,B,n_r) ZT */
    const int64_t *pick;                           /* (S, B) */
    const uint8_t *random_move;                    /* (B,) bool */
    const int64_t *random_response;                /* (B,) */
    void *out_t_cs, *out_t_us, *out_t_r, *out_vx, *out_w;
    int64_t *out_r_active, *out_r_left, *out_response, *out_response_step;
    uint8_t *out_us;
    const uint8_t *active;  /* (B,) bool or NULL: store the new state only where set (the
                             * outputs may then be the inputs: the experiment loop's in-place
                             * state); response, response_step and us are stored for all */
} zl_args;

#define ZT float
#define ZI int32_t
#define ZSUF f32
#define ZL_IS_DOUBLE 0
#include "zl_move_body.h"
#undef ZT
#undef ZI
#undef ZSUF
#undef ZL_IS_DOUBLE

#define ZT double
#define ZI int64_t
#define ZSUF f64
#define ZL_IS_DOUBLE 1
#include "zl_move_body.h"
#undef ZT
#undef ZI
#undef ZSUF
#undef ZL_IS_DOUBLE

#include "zl_rng.h"

typedef void (*zl_range_fn)(const zl_args *, int64_t, int64_t);

typedef struct {
    const zl_args *A;
    zl_range_fn fn;
    int64_t c0, c1;
} zl_job;

static void zl_run_job(const zl_job *j)
{
#if defined(__SSE__)
    const unsigned int saved = _mm_getcsr();
    if (j->A->ftz) _mm_setcsr(saved | 0x8040u); /* FTZ (bit 15) | DAZ (bit 6) */
#endif
    j->fn(j->A, j->c0, j->c1);
#if defined(__SSE__)
    _mm_setcsr(saved);
#endif
}

static void *zl_thread_main(void *arg)
{
    zl_run_job((const zl_job *)arg);
    return NULL;
}

/* Chunks are independent, so the result does not depend on the number of threads. */
static int zl_dispatch(const zl_args *A, zl_range_fn fn, int64_t width)
{
    if (A->n_cs < 1 || A->n_cs > ZL_MAX_CS || A->n_r < 1 || A->n_r > ZL_MAX_R) return 1;
    const int64_t nchunks = (A->B + width - 1) / width;
    int64_t nt = A->nthreads < 1 ? 1 : A->nthreads;
    if (nt > 16) nt = 16;
    if (nt > nchunks) nt = nchunks;
    if (nt <= 1) {
        zl_job j = {A, fn, 0, nchunks};
        zl_run_job(&j);
        return 0;
    }
    zl_job jobs[16];
    pthread_t th[16];
    int started[16] = {0};
    for (int64_t i = 0; i < nt; i++) {
        jobs[i].A = A;
        jobs[i].fn = fn;
        jobs[i].c0 = nchunks * i / nt;
        jobs[i].c1 = nchunks * (i + 1) / nt;
    }
    for (int64_t i = 1; i < nt; i++)
        started[i] = pthread_create(&th[i], NULL, zl_thread_main, &jobs[i]) == 0;
    zl_run_job(&jobs[0]);
    for (int64_t i = 1; i < nt; i++) {
        if (started[i])
            pthread_join(th[i], NULL);
        else
            zl_run_job(&jobs[i]); /* could not start a thread: do its share here */
    }
    return 0;
}

int zl_move_f32(const zl_args *A) { return zl_dispatch(A, zl_range_f32, zl_group_width_f32()); }
int zl_move_f64(const zl_args *A) { return zl_dispatch(A, zl_range_f64, zl_group_width_f64()); }
int zl_group_width(int is_double) { return (int)(is_double ? zl_group_width_f64() : zl_group_width_f32()); }
int zl_abi_version(void) { return ZL_ABI_VERSION; }
int zl_param_count(void) { return ZP_COUNT; }
int zl_args_size(void) { return (int)sizeof(zl_args); }

/* ------------------------------------------------------------------------------------------
 * The experiment loop's ZL move (zltorch/kernels/loop.py, used by zltorch.experiment.simulate):
 * for each ZL group in turn, exactly what ZLController.act does with torch ops, in one call:
 * the move's random numbers (draw_move_random's draws, in its order, from the MT19937 stream),
 * the CS intensities from the sensor codes, us_if from the outcomes, the random-response
 * probability of the trial, the fused move (float32) with the state updated in place where the
 * agent is active, and the responses written into the batch's actions.
 * ------------------------------------------------------------------------------------------ */
typedef struct {
    zl_args A;                 /* in == out state pointers; cs, us_if, noise, pick, random_move,
                                * random_response: this group's scratch, written here */
    int64_t row0, gaussian, rr_trials;
    const float *table;        /* (64, n_cs) CS patterns: free-path rows 0-31, raw rows 32-63 */
    const int64_t *row_off;    /* (B,) 0 / 32, or NULL (all 0) */
    const float *scale;        /* (B, n_cs) */
    const float *us;           /* (B,) us_intensity */
    const double *rrp;         /* (B,) random_response_prob */
    uint32_t *words;           /* scratch: the move's raw MT19937 words (zl_loop_words) */
} zl_loop_group;

/* raw words one group's move draws: noise (+16 if the randn size is not a multiple of 16, or
 * the uniform noise), pick, u (2 each), random_response */
static int64_t zl_loop_words(int64_t S, int64_t B, int64_t n_r, int gaussian)
{
    const int64_t N = S * B * n_r;
    return N + (gaussian && N % 16 ? 16 : 0) + S * B + 2 * B + B;
}
int64_t zl_loop_words_export(int64_t S, int64_t B, int64_t n_r, int64_t gaussian)
{
    return zl_loop_words(S, B, n_r, (int)gaussian);
}

int zl_loop_group_size(void) { return (int)sizeof(zl_loop_group); }

int zl_loop_act(zl_mt *rng, int64_t n_groups, zl_loop_group *G, const uint8_t *sensors,
                const uint8_t *outcomes, const int64_t *trial, const uint8_t *active,
                int64_t *actions)
{
    for (int64_t g = 0; g < n_groups; g++) {
        zl_loop_group *lg = &G[g];
        zl_args *A = &lg->A;
        const int64_t B = A->B, n_r = A->n_r, n_cs = A->n_cs, S = A->S, r0 = lg->row0;
        if (n_r != 3 || B < 1 || S * B * n_r < 16) return 1;
        /* draw_move_random: noise, pick, u (float64) < p, random_response; the move's words
         * in bulk, then transformed as torch transforms them */
        const int64_t N = S * B * n_r;
        uint32_t *w = lg->words;
        zl_mt_fill_u32(rng, w, zl_loop_words(S, B, n_r, (int)lg->gaussian));
        float *noise = (float *)A->noise;
        if (lg->gaussian) {
            w += zl_words_randn_f32(w, noise, N);
        } else {
            for (int64_t i = 0; i < N; i++) noise[i] = zl_u32_f32(w[i]) * 2.0f - 1.0f;
            w += N;
        }
        int64_t *pick = (int64_t *)A->pick;
        const uint32_t nr = (uint32_t)n_r;
        for (int64_t i = 0; i < S * B; i++) pick[i] = (int64_t)(w[i] % nr);
        w += S * B;
        uint8_t *rm = (uint8_t *)A->random_move;
        for (int64_t b = 0; b < B; b++) {
            const double u = zl_u32_f64(w[2 * b], w[2 * b + 1]);
            const double p = trial[r0 + b] < lg->rr_trials ? lg->rrp[b] : 0.0;
            rm[b] = u < p;
        }
        w += 2 * B;
        int64_t *rr = (int64_t *)A->random_response;
        for (int64_t b = 0; b < B; b++) rr[b] = (int64_t)(w[b] % nr);
        /* CS intensities and the US each response would bring */
        float *cs = (float *)A->cs, *usif = (float *)A->us_if;
        for (int64_t b = 0; b < B; b++) {
            const uint8_t *sb = sensors + (r0 + b) * 5;
            int64_t code = (int64_t)(sb[0] != 0) + 2 * (int64_t)(sb[1] != 0)
                           + 4 * (int64_t)(sb[2] != 0) + 8 * (int64_t)(sb[3] != 0)
                           + 16 * (int64_t)(sb[4] != 0);
            if (lg->row_off) code += lg->row_off[b];
            const float *row = lg->table + code * n_cs;
            for (int64_t k = 0; k < n_cs; k++) cs[b * n_cs + k] = row[k] * lg->scale[b * n_cs + k];
            const uint8_t *ob = outcomes + (r0 + b) * 3;
            for (int64_t j = 0; j < 3; j++) usif[b * 3 + j] = lg->us[b] * (float)(ob[j] != 0);
        }
        A->active = active ? active + r0 : NULL;
        if (zl_dispatch(A, zl_range_f32, zl_group_width_f32()) != 0) return 1;
        for (int64_t b = 0; b < B; b++) actions[r0 + b] = A->out_response[b];
    }
    return 0;
}
