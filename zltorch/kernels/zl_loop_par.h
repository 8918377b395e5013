/* zl_loop_run on several threads (included by zl_move.c, after the serial loop).
 *
 * The move of the serial loop (zl_loop_move) split into phases; inside a phase the work is
 * units of rows, taken by the threads from a shared counter; a barrier ends each phase:
 *
 *   A  thread 0 draws the move's words of every group from the stream, in the groups' order (the
 *      only serial work: one stream), while the others start on the outcomes (arena_outcomes
 *      of row ranges); then thread 0 joins them;
 *   B  from the words: the noise (blocks of 16 values), picks, random moves and responses, the
 *      CS intensities and us_if of each ZL group (row ranges); the Q groups' actions;
 *   C  the ZL network (chunks of ZW agents of each group: zl_range), responses into actions;
 *   D  the rest of the move for row ranges (zl_loop_post_range: the arena step, records,
 *      restarts), the Q updates and the trial-start trace resets of those rows;
 *   E  thread 0: the route poses (row order), the counters, whether to stop.
 *
 * Every row's numbers come from the same operations on the same inputs as in the serial loop,
 * and the stream is drawn in the same order, so the results are those of the serial loop bit
 * for bit, for any number of threads (tests/test_loop_threads.py).  The network's chunks run
 * with the kernel's floating-point mode (zl_run_job: FTZ / DAZ), the rest without, as serially.
 */

#define ZL_PAR_ROWS 64   /* rows per unit of the row phases (A, B, D) */
#define ZL_PAR_BLOCKS 256 /* blocks of 16 noise values per unit of phase B */
#define ZL_PAR_CHUNKS 4  /* ZW-agent chunks per unit of the network phase (C) */
#define ZL_PAR_MAX_THREADS 16

typedef struct {
    int64_t item, kind, lo, hi;  /* kind: 0 noise blocks, 1 ZL rows, 2 Q rows, 3 ZL chunks */
} zl_unit;

typedef struct {
    zl_mt *rng;
    int64_t n_items;
    const int64_t *items;
    zl_loop_ctx *C;
    int64_t compact_at, max_moves, nt;
    zl_unit *prep, *net;           /* the units of phases B and C (row units: arithmetic) */
    int64_t n_prep, n_net, n_rows;
    int64_t next[4];               /* the work counters of phases A-D (atomic) */
    int64_t ends, active, bad;     /* phase D's sums and first bad row (atomic) */
    int64_t done, stop, failed;
    pthread_barrier_t bar;
} zl_par;

typedef struct {
    zl_par *P;
    int64_t tid;
} zl_par_worker;

static inline int64_t zl_par_take(int64_t *counter)
{
    return __atomic_fetch_add(counter, 1, __ATOMIC_RELAXED);
}

static inline void *zl_item_ptr(const zl_par *P, int64_t i)
{
    return (void *)(intptr_t)P->items[2 * i + 1];
}

/* The units of phases B and C (fixed for the call: the groups' sizes do not change in it). */
static int zl_par_plan(zl_par *P)
{
    int64_t n_prep = 0, n_net = 0;
    const int64_t zw = zl_group_width_f32();
    for (int pass = 0; pass < 2; pass++) {
        n_prep = n_net = 0;
        for (int64_t i = 0; i < P->n_items; i++) {
            if (P->items[2 * i] == 0) {
                zl_loop_group *lg = (zl_loop_group *)zl_item_ptr(P, i);
                if (!zl_loop_group_ok(lg)) return 1;
                const int64_t B = lg->A.B, nblk = (lg->A.S * B * lg->A.n_r + 15) / 16;
                const int64_t nch = (B + zw - 1) / zw;
                for (int64_t k = 0; k < nblk; k += ZL_PAR_BLOCKS, n_prep++)
                    if (pass) P->prep[n_prep] = (zl_unit){i, 0, k, k + ZL_PAR_BLOCKS < nblk
                                                                     ? k + ZL_PAR_BLOCKS : nblk};
                for (int64_t b = 0; b < B; b += ZL_PAR_ROWS, n_prep++)
                    if (pass) P->prep[n_prep] = (zl_unit){i, 1, b, b + ZL_PAR_ROWS < B
                                                                     ? b + ZL_PAR_ROWS : B};
                for (int64_t c = 0; c < nch; c += ZL_PAR_CHUNKS, n_net++)
                    if (pass) P->net[n_net] = (zl_unit){i, 3, c, c + ZL_PAR_CHUNKS < nch
                                                                    ? c + ZL_PAR_CHUNKS : nch};
            } else {
                const int64_t B = ((zl_q_group *)zl_item_ptr(P, i))->B;
                for (int64_t b = 0; b < B; b += ZL_PAR_ROWS, n_prep++)
                    if (pass) P->prep[n_prep] = (zl_unit){i, 2, b, b + ZL_PAR_ROWS < B
                                                                     ? b + ZL_PAR_ROWS : B};
            }
        }
        if (!pass) {
            P->prep = (zl_unit *)malloc(sizeof(zl_unit) * (size_t)(n_prep + 1));
            P->net = (zl_unit *)malloc(sizeof(zl_unit) * (size_t)(n_net + 1));
            if (!P->prep || !P->net) return 1;
        }
    }
    P->n_prep = n_prep;
    P->n_net = n_net;
    P->n_rows = (P->C->Bc + ZL_PAR_ROWS - 1) / ZL_PAR_ROWS;
    return 0;
}

static void zl_par_prep(zl_par *P, const zl_unit *u)
{
    zl_loop_ctx *C = P->C;
    if (u->kind == 0) {
        zl_loop_noise((zl_loop_group *)zl_item_ptr(P, u->item), u->lo, u->hi);
    } else if (u->kind == 1) {
        zl_loop_prep((zl_loop_group *)zl_item_ptr(P, u->item), u->lo, u->hi, C->sensors,
                     C->outcomes, C->trial);
    } else {
        zl_q_act_range((zl_q_group *)zl_item_ptr(P, u->item), u->lo, u->hi, C->sensors,
                       C->trial, C->actions);
    }
}

/* whether some agent of rows [b0, b1) of a group is active (A->active NULL: all are) */
static int zl_any_active(const zl_args *A, int64_t b0, int64_t b1)
{
    if (!A->active) return 1;
    for (int64_t b = b0; b < b1; b++)
        if (A->active[b]) return 1;
    return 0;
}

/* The network for chunks [lo, hi) of a group; a chunk whose agents have all finished their
 * trials is not run (its state would not be stored; its agents' actions become -1, no move). */
static void zl_par_net(zl_par *P, const zl_unit *u)
{
    zl_loop_group *lg = (zl_loop_group *)zl_item_ptr(P, u->item);
    const zl_args *A = &lg->A;
    const int64_t zw = zl_group_width_f32();
    for (int64_t c = u->lo; c < u->hi;) {
        const int64_t b0 = c * zw, b1 = (c + 1) * zw < A->B ? (c + 1) * zw : A->B;
        if (!zl_any_active(A, b0, b1)) {
            for (int64_t b = b0; b < b1; b++) P->C->actions[lg->row0 + b] = -1;
            c++;
            continue;
        }
        int64_t e = c + 1;
        while (e < u->hi && zl_any_active(A, e * zw, (e + 1) * zw < A->B ? (e + 1) * zw : A->B))
            e++;
        const zl_job job = {A, zl_range_f32, c, e};
        zl_run_job(&job);
        const int64_t be = e * zw < A->B ? e * zw : A->B;
        for (int64_t b = b0; b < be; b++) P->C->actions[lg->row0 + b] = A->out_response[b];
        c = e;
    }
}

/* Phase D for rows [lo, hi): the rest of the move, then the Q updates and trace resets there. */
static void zl_par_post(zl_par *P, int64_t lo, int64_t hi)
{
    zl_loop_ctx *C = P->C;
    int64_t ends = 0, act = 0;
    const int64_t bad = zl_loop_post_range(C, lo, hi, &ends, &act, 1);
    if (bad >= 0) {
        int64_t cur = __atomic_load_n(&P->bad, __ATOMIC_RELAXED);
        while ((cur < 0 || bad < cur)
               && !__atomic_compare_exchange_n(&P->bad, &cur, bad, 0, __ATOMIC_RELAXED,
                                               __ATOMIC_RELAXED)) {
        }
        return;
    }
    __atomic_fetch_add(&P->ends, ends, __ATOMIC_RELAXED);
    __atomic_fetch_add(&P->active, act, __ATOMIC_RELAXED);
    for (int64_t i = 0; i < P->n_items; i++) {
        const int is_q = P->items[2 * i] == 1;
        const int64_t r0 = is_q ? ((zl_q_group *)zl_item_ptr(P, i))->row0
                                : ((zl_loop_group *)zl_item_ptr(P, i))->row0;
        const int64_t B = is_q ? ((zl_q_group *)zl_item_ptr(P, i))->B
                               : ((zl_loop_group *)zl_item_ptr(P, i))->A.B;
        const int64_t b0 = (lo > r0 ? lo : r0) - r0, b1 = (hi < r0 + B ? hi : r0 + B) - r0;
        if (b0 >= b1) continue;
        if (is_q) {
            zl_q_learn_range((zl_q_group *)zl_item_ptr(P, i), b0, b1, C->sensors2, C->collided,
                             C->active_prev);
        } else {
            zl_loop_group *lg = (zl_loop_group *)zl_item_ptr(P, i);
            if (lg->trial_reset) zl_loop_trial_reset_range(lg, C->end, b0, b1);
        }
    }
}

/* Phase A for rows [lo, hi): the outcomes of the active agents' moves (those of agents that
 * finished their trials are never used for a record: 0). */
static void zl_par_outcomes(zl_par *P, int64_t lo, int64_t hi)
{
    zl_loop_ctx *C = P->C;
    const int all = C->n_active == C->Bc;
    for (int64_t b = lo; b < hi;) {
        if (!all && !C->active[b]) {
            memset(C->outcomes + 3 * b, 0, 3);
            b++;
            continue;
        }
        int64_t e = b + 1;
        while (e < hi && (all || C->active[e])) e++;
        C->arena_outcomes(C->geom, e - b, C->layout ? C->layout + b : NULL, C->x + b, C->y + b,
                          C->th + b, C->outcomes + 3 * b);
        b = e;
    }
}

static inline int64_t zl_row_hi(const zl_par *P, int64_t u)
{
    const int64_t hi = (u + 1) * ZL_PAR_ROWS;
    return hi < P->C->Bc ? hi : P->C->Bc;
}

/* Thread 0 between moves: phase E, and the counters of the next move. */
static void zl_par_between(zl_par *P)
{
    zl_loop_ctx *C = P->C;
    if (P->bad >= 0) {
        C->bad = P->bad;
        P->failed = 1;
        P->stop = 1;
        return;
    }
    C->n_ends = P->ends;
    C->n_active = P->active;
    C->n_route = zl_loop_routes(C);
    P->done++;
    C->ends_total += C->n_ends;
    P->stop = C->n_route > 0 || C->n_active <= P->compact_at || P->done >= P->max_moves
              || C->n_active <= 0;
}

/* Thread 0 at the start of a move: the counters, the groups' active masks, the draws. */
static void zl_par_start_move(zl_par *P)
{
    zl_loop_ctx *C = P->C;
    const int all = C->n_active == C->Bc;
    P->ends = P->active = 0;
    for (int64_t i = 0; i < P->n_items; i++) {
        if (P->items[2 * i] == 0) {
            zl_loop_group *lg = (zl_loop_group *)zl_item_ptr(P, i);
            lg->A.active = all ? NULL : C->active + lg->row0;
            zl_loop_draw(P->rng, lg);
        } else {
            zl_q_draw(P->rng, (zl_q_group *)zl_item_ptr(P, i));
        }
    }
}

static void zl_par_body(zl_par *P, int64_t tid)
{
    zl_loop_ctx *C = P->C;
    for (;;) {
        pthread_barrier_wait(&P->bar);          /* the stop flag and the counters are set */
        if (P->stop) break;
        if (tid == 0) zl_par_start_move(P);
        for (int64_t u; (u = zl_par_take(&P->next[0])) < P->n_rows;)
            zl_par_outcomes(P, u * ZL_PAR_ROWS, zl_row_hi(P, u));
        pthread_barrier_wait(&P->bar);
        for (int64_t u; (u = zl_par_take(&P->next[1])) < P->n_prep;) zl_par_prep(P, &P->prep[u]);
        pthread_barrier_wait(&P->bar);
        for (int64_t u; (u = zl_par_take(&P->next[2])) < P->n_net;) zl_par_net(P, &P->net[u]);
        pthread_barrier_wait(&P->bar);
        for (int64_t u; (u = zl_par_take(&P->next[3])) < P->n_rows;)
            zl_par_post(P, u * ZL_PAR_ROWS, zl_row_hi(P, u));
        pthread_barrier_wait(&P->bar);
        if (tid == 0) {
            zl_par_between(P);
            for (int q = 0; q < 4; q++) P->next[q] = 0;
        }
    }
}

static pthread_mutex_t zl_par_gate = PTHREAD_MUTEX_INITIALIZER;

static void *zl_par_thread(void *arg)
{
    const zl_par_worker *w = (const zl_par_worker *)arg;
    /* the gate opens once every thread that could start is counted in the barrier */
    pthread_mutex_lock(&zl_par_gate);
    pthread_mutex_unlock(&zl_par_gate);
    zl_par_body(w->P, w->tid);
    return NULL;
}

/* zl_loop_run_serial's contract, on up to C->nthreads threads (as many as start). */
static int64_t zl_loop_run_par(zl_mt *rng, int64_t n_items, const int64_t *items, zl_loop_ctx *C,
                               int64_t compact_at, int64_t max_moves)
{
    zl_par P;
    memset(&P, 0, sizeof P);
    P.rng = rng, P.n_items = n_items, P.items = items, P.C = C;
    P.compact_at = compact_at, P.max_moves = max_moves;
    P.bad = -1;
    C->ends_total = 0;
    if (zl_par_plan(&P) != 0) {
        free(P.prep);
        free(P.net);
        return -1;
    }
    P.stop = !(max_moves > 0 && C->n_active > 0);
    const int64_t want = C->nthreads > ZL_PAR_MAX_THREADS ? ZL_PAR_MAX_THREADS : C->nthreads;
    pthread_t th[ZL_PAR_MAX_THREADS];
    zl_par_worker wk[ZL_PAR_MAX_THREADS];
    pthread_mutex_lock(&zl_par_gate);
    P.nt = 1;
    for (int64_t t = 1; t < want; t++) {
        wk[t] = (zl_par_worker){&P, t};
        if (pthread_create(&th[t], NULL, zl_par_thread, &wk[t]) != 0) break;
        P.nt++;
    }
    pthread_barrier_init(&P.bar, NULL, (unsigned)P.nt);
    pthread_mutex_unlock(&zl_par_gate);
    zl_par_body(&P, 0);
    for (int64_t t = 1; t < P.nt; t++) pthread_join(th[t], NULL);
    pthread_barrier_destroy(&P.bar);
    free(P.prep);
    free(P.net);
    return P.failed ? -1 : P.done;
}
