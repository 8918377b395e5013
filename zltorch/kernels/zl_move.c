/* Fused move kernel of the Zanutto-Lew network (zltorch.kernels).
 *
 * One call runs the whole move (params.move_steps time steps of Eqs. 1-9 plus the move timeline
 * of zltorch/network_move.py) for B agents with per-agent parameters.  Compiled on first use by
 * zltorch/kernels/__init__.py, loaded with ctypes, called on the tensors' memory.
 *
 * Exported: zl_move_f32(const zl_args *), zl_move_f64(const zl_args *), zl_abi_version().
 *
 * Compile flags (set by the loader): -O3 -march=native -ffp-contract=off ... and NO -ffast-math:
 * the arithmetic is IEEE, operation for operation as in zl_step (no fused multiply-add, which
 * torch does not use for these element-wise ops either); only the choice likelihood below is
 * compiled with fused multiply-adds (its pragma says why).  Subnormal numbers are flushed to zero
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

#define ZL_ABI_VERSION 3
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

/* Rows of the packed (ZP_COUNT, B) parameter table: generated from zltorch.params.PARAMS. */
#include "zl_params.h"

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

/* The choice likelihood with forward-mode sensitivities (zltorch.kernels.fit): float64 groups of
 * one machine vector, helpers of their own (zl_vec.h).  Groups of two machine vectors (more
 * independent work per step) compiled for over 7 minutes with GCC 12: not worth it. */
#define ZT double
#define ZI int64_t
#define ZSUF f64f
#define ZL_IS_DOUBLE 1
#define ZL_VEC_BYTES ZL_VBYTES
/* Fused multiply-add here only: the likelihood agrees with torch to a tolerance (1e-12 on log p,
 * 1e-8 relative on gradients), not operation for operation as the move kernel must */
#pragma GCC push_options
#pragma GCC optimize("fp-contract=fast")
#include "zl_vec.h"
#include "zl_fit_body.h"
#include "zl_vec_end.h"
#pragma GCC pop_options
#undef ZT
#undef ZI
#undef ZSUF
#undef ZL_IS_DOUBLE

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
const char *zl_param_names(void) { return ZL_PARAM_NAMES; }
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
    int64_t trial_reset;       /* trace_reset == "trial": zl_loop_run clears the traces of the
                                * agents whose trial ended (ZLState.reset_traces(where)) */
    const float *turn_us;      /* (B,) extension E1: the US of a turn that does not collide, or
                                * NULL (the paper) */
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

/* Offsets into a group's move words (zl_loop_words): noise, then pick, u, random_response. */
static inline int64_t zl_loop_pick_off(const zl_loop_group *lg)
{
    const int64_t N = lg->A.S * lg->A.B * lg->A.n_r;
    return N + (lg->gaussian && N % 16 ? 16 : 0);
}

/* The move's raw words of one group, from the stream (in the batch's group order). */
static void zl_loop_draw(zl_mt *rng, zl_loop_group *lg)
{
    const zl_args *A = &lg->A;
    zl_mt_fill_u32(rng, lg->words, zl_loop_words(A->S, A->B, A->n_r, (int)lg->gaussian));
}

/* Noise values [16 k0, 16 k1) of the move (k: blocks of 16; the last range ends at the partial
 * block, whose torch redraw (the last 16 values from 16 further words) comes after the last full
 * block, as in zl_words_randn_f32); torch.randn or torch.rand * 2 - 1 of the words.  Ranges are
 * independent, so any split gives the numbers of one pass. */
static void zl_loop_noise(zl_loop_group *lg, int64_t k0, int64_t k1)
{
    const zl_args *A = &lg->A;
    const int64_t N = A->S * A->B * A->n_r, nblk = (N + 15) / 16;
    const int64_t i0 = 16 * k0, i1 = k1 >= nblk ? N : 16 * k1;
    const uint32_t *w = lg->words;
    float *noise = (float *)A->noise;
    if (!lg->gaussian) {
        for (int64_t i = i0; i < i1; i++) noise[i] = zl_u32_f32(w[i]) * 2.0f - 1.0f;
        return;
    }
    for (int64_t i = i0; i < i1; i++) noise[i] = zl_u32_f32(w[i]);
    for (int64_t i = i0; i + 16 <= i1; i += 16) zl_normal_fill_16(noise + i);
    if (i1 == N && N % 16 != 0) {
        float *e = noise + N - 16;
        for (int i = 0; i < 16; i++) e[i] = zl_u32_f32(w[N + i]);
        zl_normal_fill_16(e);
    }
}

/* Agents [b0, b1) of one group (local rows): their picks, random-move flags and random
 * responses from the words; the CS intensities from the sensor codes and the US each response
 * would bring (from the outcomes). */
static void zl_loop_prep(zl_loop_group *lg, int64_t b0, int64_t b1, const uint8_t *sensors,
                         const uint8_t *outcomes, const int64_t *trial)
{
    zl_args *A = &lg->A;
    const int64_t B = A->B, n_r = A->n_r, n_cs = A->n_cs, S = A->S, r0 = lg->row0;
    const uint32_t *w = lg->words + zl_loop_pick_off(lg);
    int64_t *pick = (int64_t *)A->pick;
    const uint32_t nr = (uint32_t)n_r;
    for (int64_t t = 0; t < S; t++)
        for (int64_t b = b0; b < b1; b++) pick[t * B + b] = (int64_t)(w[t * B + b] % nr);
    w += S * B;
    uint8_t *rm = (uint8_t *)A->random_move;
    for (int64_t b = b0; b < b1; b++) {
        const double u = zl_u32_f64(w[2 * b], w[2 * b + 1]);
        const double p = trial[r0 + b] < lg->rr_trials ? lg->rrp[b] : 0.0;
        rm[b] = u < p;
    }
    w += 2 * B;
    int64_t *rr = (int64_t *)A->random_response;
    for (int64_t b = b0; b < b1; b++) rr[b] = (int64_t)(w[b] % nr);
    float *cs = (float *)A->cs, *usif = (float *)A->us_if;
    for (int64_t b = b0; b < b1; b++) {
        const uint8_t *sb = sensors + (r0 + b) * 5;
        int64_t code = (int64_t)(sb[0] != 0) + 2 * (int64_t)(sb[1] != 0)
                       + 4 * (int64_t)(sb[2] != 0) + 8 * (int64_t)(sb[3] != 0)
                       + 16 * (int64_t)(sb[4] != 0);
        if (lg->row_off) code += lg->row_off[b];
        const float *row = lg->table + code * n_cs;
        for (int64_t k = 0; k < n_cs; k++) cs[b * n_cs + k] = row[k] * lg->scale[b * n_cs + k];
        const uint8_t *ob = outcomes + (r0 + b) * 3;
        for (int64_t j = 0; j < 3; j++) usif[b * 3 + j] = lg->us[b] * (float)(ob[j] != 0);
        if (lg->turn_us)   /* ZLController.act: where(safe turn, turn_us, us_if) */
            for (int64_t j = 1; j < 3; j++)
                if (!ob[j]) usif[b * 3 + j] = lg->turn_us[b];
    }
}

static int zl_loop_group_ok(const zl_loop_group *lg)
{
    const zl_args *A = &lg->A;
    return A->n_r == 3 && A->B >= 1 && A->S * A->B * A->n_r >= 16 && A->n_cs >= 1
           && A->n_cs <= ZL_MAX_CS;
}

int zl_loop_act(zl_mt *rng, int64_t n_groups, zl_loop_group *G, const uint8_t *sensors,
                const uint8_t *outcomes, const int64_t *trial, const uint8_t *active,
                int64_t *actions)
{
    for (int64_t g = 0; g < n_groups; g++) {
        zl_loop_group *lg = &G[g];
        zl_args *A = &lg->A;
        if (!zl_loop_group_ok(lg)) return 1;
        /* draw_move_random: noise, pick, u (float64) < p, random_response; the move's words
         * in bulk, then transformed as torch transforms them */
        zl_loop_draw(rng, lg);
        zl_loop_noise(lg, 0, (A->S * A->B * A->n_r + 15) / 16);
        zl_loop_prep(lg, 0, A->B, sensors, outcomes, trial);
        A->active = active ? active + lg->row0 : NULL;
        if (zl_dispatch(A, zl_range_f32, zl_group_width_f32()) != 0) return 1;
        for (int64_t b = 0; b < A->B; b++) actions[lg->row0 + b] = A->out_response[b];
    }
    return 0;
}

/* ------------------------------------------------------------------------------------------
 * The rest of the experiment's move (zltorch.experiment._loop_moves_compiled), for the raycast
 * arena's C kernel (float32): outcomes before the move; after the responses, the arena step
 * (wasted moves undone), the move counters, the coverage cells, the trial ends (their records
 * written into the Records tensors at (agent, trial)), the route poses, and the restarts of the
 * ended agents.  Row for row what simulate's torch ops do.
 * ------------------------------------------------------------------------------------------ */
typedef int64_t (*zl_arena_outcomes_fn)(const void *, int64_t, const int64_t *, const float *,
                                        const float *, const float *, uint8_t *);
typedef int64_t (*zl_arena_step_fn)(const void *, int64_t, const int64_t *, const float *,
                                    const float *,
                                    const float *, const float *, const int64_t *,
                                    const int64_t *, const int64_t *, const uint8_t *, float *,
                                    float *, float *, float *, int64_t *, int64_t *, uint8_t *,
                                    uint8_t *);

/* Must match _CTX_FIELDS in zltorch/kernels/loop.py (8-byte fields). */
typedef struct {
    int64_t Bc, T, M, route_last, cover_side, pass_outcomes;
    double cell, start_x, start_y, start_th;   /* the start pose (float32 values) */
    const void *geom;
    zl_arena_outcomes_fn arena_outcomes;
    zl_arena_step_fn arena_step;
    float *x, *y, *th, *dist;                  /* the arena state (B,), updated in place */
    int64_t *nfwd, *nmov;
    float *nx, *ny, *nth, *ndist;              /* scratch: the step's new state */
    int64_t *nnfwd, *nnmov, *step_actions;
    uint8_t *wasted;
    uint8_t *sensors, *sensors2, *start_sensors, *outcomes, *collided;   /* (B,5) (B,5) (B,5) (B,3) (B,) */
    int64_t *actions, *trial, *k, *gid;
    uint8_t *active, *active_prev, *end;
    uint8_t *visited, *start_visited;          /* (B, cover_side^2) */
    uint8_t *rec_success;                      /* (n_all, T) records */
    int64_t *rec_moves, *rec_forward, *rec_cells;
    double *rec_distance;
    const uint8_t *is_route;                   /* (B,) or NULL */
    int64_t *route_gid, *route_trial;          /* (B,) */
    double *route_pose;                        /* (B, 3) */
    const int64_t *layout;                     /* (B,) each agent's layout, or NULL: one layout */
    const double *starts;                      /* (n_layouts, 3) their start poses (float32 values) */
    int64_t n_active, n_ends, n_route, bad;    /* outputs of the last move */
    int64_t ends_total;                        /* output of zl_loop_run: ends over its moves */
    int64_t nthreads;                          /* threads of zl_loop_run (results do not depend on it) */
} zl_loop_ctx;

int zl_loop_ctx_size(void) { return (int)sizeof(zl_loop_ctx); }

static inline double zl_div_floor(double a, double b) /* c10::div_floor_floating */
{
    if (b == 0) return a / b;
    const double mod = fmod(a, b);
    double div = (a - mod) / b;
    if ((mod != 0) && (b < 0) != (mod < 0)) div -= 1.0;
    double fl;
    if (div != 0) {
        fl = floor(div);
        if (div - fl > 0.5) fl += 1.0;
    } else {
        fl = copysign(0.0, a / b);
    }
    return fl;
}

static inline int64_t zl_cover_coord(float v, double cell, int64_t side)
{
    int64_t c = (int64_t)zl_div_floor((double)v, cell);
    return c < 0 ? 0 : (c > side - 1 ? side - 1 : c);
}

int zl_loop_outcomes(zl_loop_ctx *C)
{
    return (int)C->arena_outcomes(C->geom, C->Bc, C->layout, C->x, C->y, C->th, C->outcomes);
}

/* The rest of the move for agents [lo, hi): wasted moves, the arena step (its range), the
 * counters, coverage cells, trial ends (records) and restarts; the agents' trial ends and
 * active ones are added to *n_ends and *n_active.  Route poses: zl_loop_routes, after.  Returns
 * -1, or the row of the first action not in {0, 1, 2} (then nothing of the range is written).
 * Rows are independent, so any split of [0, Bc) gives the numbers of one pass. */
static int64_t zl_loop_step_rows(zl_loop_ctx *C, int64_t lo, int64_t hi)
{
    const int64_t bad = C->arena_step(
        C->geom, hi - lo, C->layout ? C->layout + lo : NULL, C->x + lo, C->y + lo, C->th + lo,
        C->dist + lo, C->nfwd + lo, C->nmov + lo, C->step_actions + lo,
        C->pass_outcomes ? C->outcomes + 3 * lo : NULL, C->nx + lo, C->ny + lo, C->nth + lo,
        C->ndist + lo, C->nnfwd + lo, C->nnmov + lo, C->collided + lo, C->sensors2 + 5 * lo);
    return bad >= 0 ? lo + bad : -1;
}

/* skip_idle (the parallel loop): rows whose move is undone anyway (a wasted move) or whose agent
 * has finished its trials (nothing of it is recorded any more, and compaction drops it) are not
 * stepped; they keep their pose, as a wasted move does.  No record, route or active agent's
 * state changes (tests/test_loop_threads.py); the serial loop steps every row, as it always
 * did. */
static int64_t zl_loop_post_range(zl_loop_ctx *C, int64_t lo, int64_t hi, int64_t *n_ends,
                                  int64_t *n_active, int skip_idle)
{
    const int64_t T = C->T, M = C->M, side = C->cover_side, C2 = side * side;
    int any_wasted = 0;
    for (int64_t b = lo; b < hi; b++) {
        const int w = C->actions[b] < 0 || (skip_idle && !C->active[b]);
        C->wasted[b] = (uint8_t)w;
        any_wasted |= w;
        C->step_actions[b] = C->actions[b] < 0 ? 0 : C->actions[b];
    }
    for (int64_t b = lo; b < hi;) {      /* skip_idle: the runs of rows that move; else all */
        if (skip_idle && C->wasted[b]) {
            b++;
            continue;
        }
        int64_t e = skip_idle ? b : hi;
        while (e < hi && !C->wasted[e]) e++;
        const int64_t bad = zl_loop_step_rows(C, b, e);
        if (bad >= 0) return bad;
        b = e;
    }
    if (any_wasted) {
        for (int64_t b = lo; b < hi; b++) {
            if (!C->wasted[b]) continue;
            C->nx[b] = C->x[b], C->ny[b] = C->y[b], C->nth[b] = C->th[b];
            C->ndist[b] = C->dist[b], C->nnfwd[b] = C->nfwd[b], C->nnmov[b] = C->nmov[b];
            C->collided[b] = 0;
            memcpy(C->sensors2 + 5 * b, C->sensors + 5 * b, 5);
        }
    }
    int64_t ends = 0, act_n = 0;
    for (int64_t b = lo; b < hi; b++) {
        const int act = C->active[b] != 0;
        C->active_prev[b] = (uint8_t)act;
        C->k[b] += act;
        uint8_t *vis = C->visited + b * C2;
        vis[zl_cover_coord(C->nx[b], C->cell, side) * side
            + zl_cover_coord(C->ny[b], C->cell, side)] = 1;
        const int col = C->collided[b] != 0;
        const int end = (col || C->k[b] >= M) && act;
        C->end[b] = (uint8_t)end;
        if (end) {
            const int64_t at = C->gid[b] * T + C->trial[b];
            int64_t cells = 0;
            for (int64_t q = 0; q < C2; q++) cells += vis[q] != 0;
            C->rec_success[at] = !col;
            C->rec_moves[at] = C->k[b];
            C->rec_forward[at] = C->nnfwd[b];
            C->rec_distance[at] = (double)C->ndist[b];
            C->rec_cells[at] = cells;
            ends++;
            C->trial[b] += 1;
            C->k[b] = 0;
            if (C->layout) {
                const double *st = C->starts + 3 * C->layout[b];
                C->x[b] = (float)st[0], C->y[b] = (float)st[1], C->th[b] = (float)st[2];
            } else {
                C->x[b] = (float)C->start_x, C->y[b] = (float)C->start_y;
                C->th[b] = (float)C->start_th;
            }
            C->dist[b] = 0.0f, C->nfwd[b] = 0, C->nmov[b] = 0;
            memcpy(C->sensors + 5 * b, C->start_sensors + 5 * b, 5);
            memcpy(vis, C->start_visited + b * C2, (size_t)C2);
        } else {
            C->x[b] = C->nx[b], C->y[b] = C->ny[b], C->th[b] = C->nth[b];
            C->dist[b] = C->ndist[b], C->nfwd[b] = C->nnfwd[b], C->nmov[b] = C->nnmov[b];
            memcpy(C->sensors + 5 * b, C->sensors2 + 5 * b, 5);
        }
        C->active[b] = C->trial[b] < T;
        act_n += C->active[b];
    }
    *n_ends += ends;
    *n_active += act_n;
    return -1;
}

/* The route poses of the move (after every row's zl_loop_post_range), in row order: rows
 * recorded whose agent was active in one of the last route_last trials (the trial before its
 * end's increment). */
static int64_t zl_loop_routes(zl_loop_ctx *C)
{
    int64_t n_route = 0;
    if (!C->is_route) return 0;
    for (int64_t b = 0; b < C->Bc; b++) {
        const int64_t tr = C->trial[b] - C->end[b];
        if (!C->is_route[b] || !C->active_prev[b] || tr < C->T - C->route_last) continue;
        C->route_gid[n_route] = C->gid[b];
        C->route_trial[n_route] = tr;
        C->route_pose[3 * n_route] = (double)C->nx[b];
        C->route_pose[3 * n_route + 1] = (double)C->ny[b];
        C->route_pose[3 * n_route + 2] = (double)C->nth[b];
        n_route++;
    }
    return n_route;
}

int zl_loop_post(zl_loop_ctx *C)
{
    int64_t n_ends = 0, n_active = 0;
    C->bad = zl_loop_post_range(C, 0, C->Bc, &n_ends, &n_active, 0);
    if (C->bad >= 0) return 1;
    C->n_ends = n_ends;
    C->n_route = zl_loop_routes(C);
    C->n_active = n_active;
    return 0;
}

/* ------------------------------------------------------------------------------------------
 * A Q-learning group in the loop (QController.act / learn and qlearning.act_unchecked /
 * update_unchecked, float32 table), for the parameter forms whose torch arithmetic is
 * reproduced here (loop.py, QLoopGroup.supports): lr_power 1, per-agent numbers as float64
 * tensors or Python floats.
 * ------------------------------------------------------------------------------------------ */
typedef struct {
    int64_t row0, B, n_states;
    int64_t eps_mode;            /* 0: greedy, no draws; 1: u < (float)eps; 2: (double)u < eps */
    int64_t lr_tensor;           /* 1: lr / n (per-agent tensor), 0: (1 / n) * lr (a number) */
    float *q;                    /* (B, n_states, 3), in place */
    int64_t *n;                  /* (B, n_states, 3), in place */
    const int64_t *obs_table;    /* (64,) (raw code + row_off) -> state */
    const int64_t *row_off;      /* (B,) or NULL */
    const double *eps;           /* (B,) epsilon */
    const double *eps_trials;    /* (B,) or NULL (no schedule) */
    const float *lr, *gamma, *neg_punishment;   /* (B,) float32 */
    int64_t *obs, *act;          /* (B,) scratch: this move's observation and action */
    uint32_t *words;             /* (4 B,) scratch */
    const float *turn_pun;       /* (B,) extension E1: r = -this after a turn that does not
                                  * collide, or NULL (the paper) */
} zl_q_group;

int zl_q_group_size(void) { return (int)sizeof(zl_q_group); }

static inline int64_t zl_q_obs(const zl_q_group *Q, const uint8_t *sb, int64_t b)
{
    int64_t code = (int64_t)(sb[0] != 0) + 2 * (int64_t)(sb[1] != 0) + 4 * (int64_t)(sb[2] != 0)
                   + 8 * (int64_t)(sb[3] != 0) + 16 * (int64_t)(sb[4] != 0);
    if (Q->row_off) code += Q->row_off[b];
    return Q->obs_table[code];
}

/* The move's raw words of one Q group: the tie-break keys, then epsilon's u and action. */
static void zl_q_draw(zl_mt *rng, zl_q_group *Q)
{
    zl_mt_fill_u32(rng, Q->words, 3 * Q->B + (Q->eps_mode ? 2 * Q->B : 0));
}

/* The actions of agents [b0, b1) of one Q group (local rows) from its drawn words. */
static void zl_q_act_range(zl_q_group *Q, int64_t b0, int64_t b1, const uint8_t *sensors,
                           const int64_t *trial, int64_t *actions)
{
    const int64_t B = Q->B, r0 = Q->row0, S = Q->n_states;
    const uint32_t *w = Q->words;
    for (int64_t b = b0; b < b1; b++) {
        const int64_t o = zl_q_obs(Q, sensors + (r0 + b) * 5, b);
        Q->obs[b] = o;
        const float *qs = Q->q + (b * S + o) * 3;
        /* q_s == q_s.max(): NaN anywhere makes the max NaN and every comparison false */
        float mx = qs[0];
        int nan = qs[0] != qs[0];
        for (int j = 1; j < 3; j++) {
            nan |= qs[j] != qs[j];
            if (qs[j] > mx) mx = qs[j];
        }
        /* argmax (first maximum) of where(is_max, keys, -1) */
        int best = 0;
        float bv = 0.0f;
        for (int j = 0; j < 3; j++) {
            const float v = (!nan && qs[j] == mx) ? zl_u32_f32(w[3 * b + j]) : -1.0f;
            if (j == 0 || v > bv) {
                bv = v;
                best = j;
            }
        }
        Q->act[b] = best;
    }
    if (Q->eps_mode) {
        const uint32_t *wu = w + 3 * B, *wr = w + 4 * B;
        for (int64_t b = b0; b < b1; b++) {
            double e = Q->eps[b];
            if (Q->eps_trials) e = (double)trial[r0 + b] < Q->eps_trials[b] ? e : 0.0;
            const float u = zl_u32_f32(wu[b]);
            const int explore = Q->eps_mode == 1 ? u < (float)e : (double)u < e;
            if (explore) Q->act[b] = (int64_t)(wr[b] % 3u);
        }
    }
    for (int64_t b = b0; b < b1; b++) actions[r0 + b] = Q->act[b];
}

static void zl_q_act(zl_mt *rng, zl_q_group *Q, const uint8_t *sensors, const int64_t *trial,
                     int64_t *actions)
{
    zl_q_draw(rng, Q);
    zl_q_act_range(Q, 0, Q->B, sensors, trial, actions);
}

/* The update of agents [b0, b1) of one Q group (local rows); rows are independent. */
static void zl_q_learn_range(zl_q_group *Q, int64_t b0, int64_t b1, const uint8_t *sensors2,
                             const uint8_t *collided, const uint8_t *active)
{
    const int64_t r0 = Q->row0, S = Q->n_states;
    for (int64_t b = b0; b < b1; b++) {
        const int64_t o = Q->obs[b], a = Q->act[b];
        const int m = active[r0 + b] != 0, term = collided[r0 + b] != 0;
        const int64_t o2 = zl_q_obs(Q, sensors2 + (r0 + b) * 5, b);
        int64_t *np = Q->n + (b * S + o) * 3 + a;
        const int64_t n_new = *np + m;
        const float n_f = (float)(n_new < 1 ? 1 : n_new);
        const float eta_raw = Q->lr_tensor ? Q->lr[b] / n_f : (1.0f / n_f) * Q->lr[b];
        const float eta = m ? eta_raw : 0.0f;
        float *qp = Q->q + (b * S + o) * 3 + a;
        const float q_sa = *qp;
        const float *qn = Q->q + (b * S + o2) * 3;
        float q_next = qn[0];
        int nan = qn[0] != qn[0];
        for (int j = 1; j < 3; j++) {
            nan |= qn[j] != qn[j];
            if (qn[j] > q_next) q_next = qn[j];
        }
        if (nan) q_next = NAN;
        const float not_term = term ? 0.0f : 1.0f;
        float reward = Q->neg_punishment[b] * (term ? 1.0f : 0.0f);
        if (Q->turn_pun)   /* qlearning.collision_reward with actions */
            reward = reward + (-Q->turn_pun[b]) * ((a > 0 && !term) ? 1.0f : 0.0f);
        const float target = reward + Q->gamma[b] * not_term * q_next;
        *qp = q_sa + eta * (target - q_sa);
        *np = n_new;
    }
}

static void zl_q_learn(zl_q_group *Q, const uint8_t *sensors2, const uint8_t *collided,
                       const uint8_t *active)
{
    zl_q_learn_range(Q, 0, Q->B, sensors2, collided, active);
}

/* A whole move: the items in the batch's order (kind 0: a ZL group, 1: a Q group), the rest of
 * the move, then the Q groups' updates. items: n_items (kind, pointer) pairs. */
int zl_loop_move(zl_mt *rng, int64_t n_items, const int64_t *items, zl_loop_ctx *C)
{
    if (zl_loop_outcomes(C) != 0) return 1;
    const int all = C->n_active == C->Bc;
    for (int64_t i = 0; i < n_items; i++) {
        void *p = (void *)(intptr_t)items[2 * i + 1];
        if (items[2 * i] == 0) {
            if (zl_loop_act(rng, 1, (zl_loop_group *)p, C->sensors, C->outcomes, C->trial,
                            all ? NULL : C->active, C->actions) != 0)
                return 1;
        } else {
            zl_q_act(rng, (zl_q_group *)p, C->sensors, C->trial, C->actions);
        }
    }
    if (zl_loop_post(C) != 0) return 1;
    for (int64_t i = 0; i < n_items; i++)
        if (items[2 * i] == 1)
            zl_q_learn((zl_q_group *)(intptr_t)items[2 * i + 1], C->sensors2, C->collided,
                       C->active_prev);
    return 0;
}

/* ZLState.reset_traces(where = end) in place for one group (float32): traces times keep = 0
 * where the trial ended (times 1, i.e. unchanged, elsewhere), no response executing. */
static void zl_loop_trial_reset_range(zl_loop_group *lg, const uint8_t *end, int64_t b0,
                                      int64_t b1)
{
    zl_args *A = &lg->A;
    const int64_t n_cs = A->n_cs, n_r = A->n_r, r0 = lg->row0;
    float *tcs = (float *)A->out_t_cs, *tus = (float *)A->out_t_us, *tr = (float *)A->out_t_r;
    for (int64_t b = b0; b < b1; b++) {
        if (!end[r0 + b]) continue;
        for (int64_t q = 0; q < n_cs; q++) tcs[b * n_cs + q] *= 0.0f;
        tus[b] *= 0.0f;
        for (int64_t q = 0; q < n_r; q++) tr[b * n_r + q] *= 0.0f;
        A->out_r_active[b] = -1;
        A->out_r_left[b] = 0;
    }
}

/* Moves until: no agent is active, at most compact_at are (the caller compacts), a move wrote
 * route poses (the caller copies them), or max_moves moves.  Returns the moves made (-1: an
 * error, see C->bad). items as in zl_loop_move. */
static int64_t zl_loop_run_serial(zl_mt *rng, int64_t n_items, const int64_t *items,
                                  zl_loop_ctx *C, int64_t compact_at, int64_t max_moves)
{
    int64_t done = 0;
    C->ends_total = 0;
    while (done < max_moves && C->n_active > 0) {
        if (zl_loop_move(rng, n_items, items, C) != 0) return -1;
        done++;
        C->ends_total += C->n_ends;
        if (C->n_ends)
            for (int64_t i = 0; i < n_items; i++)
                if (items[2 * i] == 0) {
                    zl_loop_group *lg = (zl_loop_group *)(intptr_t)items[2 * i + 1];
                    if (lg->trial_reset) zl_loop_trial_reset_range(lg, C->end, 0, lg->A.B);
                }
        if (C->n_route > 0 || C->n_active <= compact_at) break;
    }
    return done;
}

/* The same moves on C->nthreads threads (zl_loop_par.h); the numbers do not depend on it. */
#include "zl_loop_par.h"

int64_t zl_loop_run(zl_mt *rng, int64_t n_items, const int64_t *items, zl_loop_ctx *C,
                    int64_t compact_at, int64_t max_moves)
{
    if (C->nthreads > 1 && C->Bc > 1)
        return zl_loop_run_par(rng, n_items, items, C, compact_at, max_moves);
    return zl_loop_run_serial(rng, n_items, items, C, compact_at, max_moves);
}
