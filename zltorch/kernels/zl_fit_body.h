/* Choice likelihood of the ZL network with forward-mode sensitivities (zltorch.kernels.fit).
 *
 * Included once by zl_move.c, on its own inclusion of zl_vec.h, whose vector helpers it uses
 * (ZV, ZLF(zld), ZLF(zldb), ZLF(zsel), ...; its exp is zf_exp, its select zf_sel on AVX-512).
 * One call runs every trial of a choice data set for B agents (subjects x starts x parameter
 * sets): each trial is one teacher-forced move of Table 2 (zltorch.fit.models.zl.likelihood: the
 * subject's choice is executed, no exploration noise, the relaxed Eq. 9 of
 * zltorch.network.Relaxation with the mean-field pick), scored by one of two choice rules
 * (``rule``):
 *
 * 0, softmax (the stand-in): at the step t* where the response is triggered (first Y_j > mu in
 *    the CS window, else forced at the last CS step),
 *        log P(c) = log[(1 - lapse) softmax_c(Y(t*) / temperature) + lapse / n_r];
 * 1, ZL's own rule (Eq. 8 with Gaussian noise of sd s, two responses): Y(t) is deterministic
 *    until a response fires, so P(c) = sum_t S_t q_c(t) + S_L+1 / n_r (the response forced at the
 *    last CS step L when nothing crossed), with q_c(t) = P(Y_c + s e_c > mu and > Y_o + s e_o)
 *    (a bivariate normal orthant, Drezner-Wesolowsky with 12-point Gauss-Legendre) and S_t the
 *    probability that nothing fired before t; the move then fires at the most probable step
 *    given c (argmax_t of the terms), which sets the state that follows.  Pass 1 runs the window
 *    with nothing fired, pass 2 the move.
 *
 * Forward mode: every state variable carries its K tangents d(state)/d(theta_k), theta_k the
 * kernel parameter row tan_rows[k] (or, row ZF_ROW_W0, a parameter of the initial weights W(0)
 * only, whose tangent starts as ``w_seed``), through the same loop (no tape: memory does not
 * grow with the trials).  The per-trial score d(log P_t)/d(theta_k), and d/d(temperature), d/d(lapse), are
 * written beside log P_t.  The derivatives are those of the continuous parts, as torch autograd
 * gives them for zltorch.network.zl_step: the trigger step t* and the clips of VX and W are
 * piecewise constant in the parameters (a clipped value's derivative is that of its bound).
 * ``margin`` reports, per trial, how close the discrete choice of the firing step came to flipping:
 * softmax rule, the smallest |max_j Y_j - mu| over the steps where a response could have been
 * triggered; ZL rule, the log-odds of the chosen firing step against the next best.  A margin
 * within rounding means two implementations may legitimately disagree on the step.
 *
 * With ``simulate`` set, the choice is not read but drawn from the rule with the uniform u[b, t]
 * (softmax: inverse CDF over the responses at t*; ZL rule: over the (step, response) events in
 * order, so the firing step is drawn too), the US is us_if[b, t, choice], and the drawn choices
 * are written into ``choice``.
 *
 * ``go_nogo`` (ZL rule, one response neuron): not firing in the CS window is the other choice
 * (choice -1, probability S_L+1; no forced response), whose US (us_if column n_r) starts when a
 * response at the last CS step would have had it.  ``trial_aversive`` gives Eq. 9's US mode per
 * trial (the go/no-go extension of docs/model.md: win cues appetitive, avoid cues aversive).
 *
 * Computed in float64 (the Python side converts float32 inputs); agents are vectorised in the
 * lanes of ZV as in the move kernel.
 */

#define ZF_MAX_K 16

#if defined(__AVX__)
#include <immintrin.h>
#endif

/* Must match _FitArgs in zltorch/kernels/fit.py (8-byte fields). */
typedef struct {
    int64_t B, T, n_cs, n_r, S, cs_steps, resp_steps, us_steps;
    int64_t trace_reset_move, clip, aversive, K, simulate, has_lapse, rule, go_nogo, ftz, nthreads;
    double omega_temperature;       /* 0: the exact step of Eq. 9's coefficient at Omega */
    const int64_t *tan_rows;        /* (K,) kernel rows (ZP_*) that carry tangents */
    const double *params;           /* (ZP_COUNT, B) */
    const double *rule_param;       /* (B,) softmax temperature, or the ZL rule's noise sd s */
    const double *lapse;            /* (B,) or NULL */
    const double *in_t_cs, *in_t_us, *in_t_r, *in_vx, *in_w;  /* agent-major initial state */
    const int64_t *in_r_active, *in_r_left;
    const double *cs;               /* (B, T, n_cs) CS intensities of each trial */
    const double *us_if;            /* (B, T, n_r + go_nogo) US intensity if response j is
                                     * executed (go_nogo: column n_r, if none is) */
    int64_t *choice;                /* (B, T) 0-based; read (fit) or written (simulate) */
    const uint8_t *mask;            /* (B, T) real trials; others leave the state unchanged */
    const double *u;                /* (B, T) uniforms (simulate) or NULL */
    const int64_t *fire_step;       /* (B, T) observed firing steps (ZL rule; -1 unknown) or NULL */
    const uint8_t *trial_aversive;  /* (B, T) Eq. 9's US mode per trial, or NULL: ``aversive`` */
    double *logp;                   /* (B, T) out, 0 where not mask */
    double *score;                  /* (B, T, K + 2) out or NULL: d logp / d(theta_k), rule, lapse */
    int64_t *response_step;         /* (B, T) out: t* (-1 where not mask) */
    double *margin;                 /* (B, T) out or NULL */
    double *y_star;                 /* (B, T, n_r) out or NULL: Y(t*) */
    double *out_t_cs, *out_t_us, *out_t_r, *out_vx, *out_w;   /* final state or NULL */
    int64_t *out_r_active, *out_r_left;
    /* ZL rule with fire_step (response times, zltorch.fit.zl_time): the terms log(S_t q_c(t))
     * of the steps before and after the observed one, (B, T, 2), -inf outside the window and
     * where the step is unknown, before the lapse; and their scores (B, T, 2, K + 2) in the
     * columns of ``score`` (lapse column 0).  Either NULL: not computed. */
    double *nbr_logp;
    double *nbr_score;
    /* (K, n_r, 2 + n_cs) or NULL (zero): the tangents of the initial weights, d W(0) /
     * d(theta_k).  A tangent whose row is ZF_ROW_W0 is a parameter of W(0) only (the initial
     * weights fitted: zltorch.fit.models.zl.fused), and its seed here is its only source. */
    const double *w_seed;
} zf_args;

/* tan_rows[k] of a tangent of the initial weights only (no row of the parameter table) */
#define ZF_ROW_W0 (-1)

typedef ZV ZFV;
typedef ZM ZFM;
#define ZFW ZW
#if defined(__AVX512DQ__) && ZL_VEC_BYTES == 64
/* m ? a : b as one masked blend: the generic ZLF(zsel) compiles to bitwise operations on the
 * mask vector, and this was 9 % faster on the B = 200 pass (docs/performance.md) */
static inline __attribute__((always_inline)) ZV zf_sel(ZM m, ZV a, ZV b)
{
    return (ZV)_mm512_mask_blend_pd(_mm512_movepi64_mask((__m512i)m), (__m512d)b, (__m512d)a);
}
#define FSEL zf_sel
#else
#define FSEL ZLF(zsel)
#endif
#define FSELI ZLF(zseli)
#define FEXP zf_exp
#define FLD ZLF(zld)

static inline __attribute__((always_inline)) ZFV zf_abs(ZFV a) { return FSEL(a < 0, -a, a); }
static inline __attribute__((always_inline)) int zf_all(ZFM m)
{
    int64_t t[ZFW];
    memcpy(t, &m, sizeof m);
    int64_t a = -1;
    for (int l = 0; l < ZFW; l++) a &= t[l];
    return a != 0;
}
static inline __attribute__((always_inline)) int zf_any(ZFM m)
{
    int64_t t[ZFW];
    memcpy(t, &m, sizeof m);
    int64_t a = 0;
    for (int l = 0; l < ZFW; l++) a |= t[l];
    return a != 0;
}

/* min(max(x, lo), hi) lane by lane, NaN kept: one instruction each way where the target has
 * them (MINPD/MAXPD return their second operand when one is NaN), two selects otherwise */
static inline __attribute__((always_inline)) ZFV zf_clamp(ZFV x, double lo, double hi)
{
#if defined(__AVX512F__) && ZL_VEC_BYTES == 64
    return (ZFV)_mm512_max_pd(_mm512_set1_pd(lo), _mm512_min_pd(_mm512_set1_pd(hi), (__m512d)x));
#elif defined(__AVX__) && ZL_VEC_BYTES == 32
    return (ZFV)_mm256_max_pd(_mm256_set1_pd(lo), _mm256_min_pd(_mm256_set1_pd(hi), (__m256d)x));
#else
    const ZFV xh = FSEL(x > hi, (ZFV){0} + hi, x);
    return FSEL(xh < lo, (ZFV){0} + lo, xh);
#endif
}

/* exp(x) without a divide, for the likelihood's step: x = n ln2 + r (Cody-Waite, |r| <=
 * ln2 / 2), e^r by its Taylor polynomial to degree 13 evaluated in Estrin's scheme (depth 5 of
 * fused multiply-adds instead of 13 in Horner's; truncation < 5e-18 relative), 2^n from the
 * exponent bits.  The Pade form of zexp (zl_vec.h, shared with the move kernel) spends a vector
 * divide per call; a profile of the B = 200 pass put 27 % of its time in the six exps a step.
 * x is first clamped to [-708, 709], so exp saturates at 3.3e-308 and 8.2e307 rather than
 * reaching 0 and inf: no term of the likelihood can tell (each exp is a logistic's e^-z, a
 * softmax term or a probability beside 1), and the fix-ups of the extremes cost a third of the
 * function.  NaN stays NaN (through the clamp and r). */
static inline __attribute__((always_inline)) ZFV zf_exp(ZFV x)
{
    typedef uint64_t ZU __attribute__((vector_size(sizeof(ZFV))));
    const ZFV xc = zf_clamp(x, -708.0, 709.0);
    const double magic = 6755399441055744.0; /* 1.5 * 2^52: round to nearest */
    const ZFV t = xc * 1.4426950408889634073599 + magic;
    const ZFV n = t - magic;
    const ZFV scale = (ZFV)(((ZU)t + (uint64_t)1023) << 52); /* 2^n */
    ZFV r = xc - n * 6.93145751953125E-1;
    r = r - n * 1.42860682030941723212E-6;
    const ZFV r2 = r * r, r4 = r2 * r2, r8 = r4 * r4;
    /* c_i = 1 / i!, paired: (c0 + c1 r) + r^2 (c2 + c3 r) + ... */
    const ZFV p01 = 1.0 + r, p23 = 0.5 + r * (1.0 / 6.0);
    const ZFV p45 = (1.0 / 24.0) + r * (1.0 / 120.0), p67 = (1.0 / 720.0) + r * (1.0 / 5040.0);
    const ZFV p89 = (1.0 / 40320.0) + r * (1.0 / 362880.0);
    const ZFV p1011 = (1.0 / 3628800.0) + r * (1.0 / 39916800.0);
    const ZFV p1213 = (1.0 / 479001600.0) + r * (1.0 / 6227020800.0);
    const ZFV q03 = p01 + r2 * p23, q47 = p45 + r2 * p67, q811 = p89 + r2 * p1011;
    const ZFV s07 = q03 + r4 * q47, s813 = q811 + r4 * p1213;
    return (s07 + r8 * s813) * scale;
}

/* f(x) lane by lane with a libm function (log, log1p, the normal CDF): called a few times per
 * trial or step, not in the tangent loops */
static inline __attribute__((always_inline)) ZFV zf_map(ZFV x, double (*f)(double))
{
    double t[ZFW];
    memcpy(t, &x, sizeof x);
    for (int l = 0; l < ZFW; l++) t[l] = f(t[l]);
    memcpy(&x, t, sizeof x);
    return x;
}
static double zf_Phi1(double x) { return 0.5 * erfc(-x * M_SQRT1_2); }
#define zf_log(x) zf_map((x), log)
#define zf_log1p(x) zf_map((x), log1p)
#define zf_Phi(x) zf_map((x), zf_Phi1)

/* The parameters of one group, the unit seeds of the tangents. */
typedef struct {
    ZFV beta, eps, xi, nu, sigma, mu, kappa, eta_i, eta_d, psi, omega, lp, ln, vus, vmax, wmax, phi;
    ZFV one_m_eps, one_m_beta, lam_b, lam_a;
    ZFV s_lb, s_la; /* d lam_b / d lambda_pos, d lam_a / d lambda_neg: +-1 */
    double otemp;
    /* u_X[k] = 1 where tangent k is the kernel row X (scalars, the same for every lane) */
    double u_beta[ZF_MAX_K], u_eps[ZF_MAX_K], u_xi[ZF_MAX_K], u_nu[ZF_MAX_K], u_sigma[ZF_MAX_K];
    double u_mu[ZF_MAX_K], u_kappa[ZF_MAX_K], u_etai[ZF_MAX_K], u_etad[ZF_MAX_K];
    double u_psi[ZF_MAX_K], u_omega[ZF_MAX_K], u_lp[ZF_MAX_K], u_ln[ZF_MAX_K], u_vus[ZF_MAX_K];
    double u_vmax[ZF_MAX_K], u_wmax[ZF_MAX_K], u_phi[ZF_MAX_K];
    int clip, resp_steps;
} zf_par;

/* The state of a group and its tangents. */
typedef struct {
    ZFV tcs[ZL_MAX_CS], tr[ZL_MAX_R], vx[ZL_MAX_CS + ZL_MAX_R], w[ZL_MAX_R][ZL_MAX_CS + 2], tus;
    ZFV dtcs[ZL_MAX_CS][ZF_MAX_K], dtr[ZL_MAX_R][ZF_MAX_K], dvx[ZL_MAX_CS + ZL_MAX_R][ZF_MAX_K];
    ZFV dw[ZL_MAX_R][ZL_MAX_CS + 2][ZF_MAX_K], dtus[ZF_MAX_K];
    ZFM ra, rl;
} zf_state;

/* What the first half of a step leaves for the decision and the second half. */
typedef struct {
    ZFV tcs1[ZL_MAX_CS], tr1[ZL_MAX_R], tus1;
    ZFV dtcs1[ZL_MAX_CS][ZF_MAX_K], dtr1[ZL_MAX_R][ZF_MAX_K], dtus1[ZF_MAX_K];
    ZFV p, dp[ZF_MAX_K];
    ZFV qv[ZL_MAX_CS + 2], dq[ZL_MAX_CS + 2][ZF_MAX_K];
    ZFV y[ZL_MAX_R], dy[ZL_MAX_R][ZF_MAX_K];
    ZFM executing;
} zf_step;

/* st = m ? st : old, lane by lane (padding trials keep the state before the trial) */
static inline __attribute__((always_inline)) void zf_keep(zf_state *st, const zf_state *old,
                                                          ZFM m, const int NCS, const int NR,
                                                          const int K, const int CT)
{
    const int NQ = 2 + NCS, NV = NCS + NR, KC = CT ? K : 0;
    for (int i = 0; i < NCS; i++) {
        st->tcs[i] = FSEL(m, st->tcs[i], old->tcs[i]);
        for (int k = 0; k < KC; k++) st->dtcs[i][k] = FSEL(m, st->dtcs[i][k], old->dtcs[i][k]);
    }
    st->tus = FSEL(m, st->tus, old->tus);
    for (int k = 0; k < KC; k++) st->dtus[k] = FSEL(m, st->dtus[k], old->dtus[k]);
    for (int j = 0; j < NR; j++) {
        st->tr[j] = FSEL(m, st->tr[j], old->tr[j]);
        for (int k = 0; k < KC; k++) st->dtr[j][k] = FSEL(m, st->dtr[j][k], old->dtr[j][k]);
    }
    for (int s = 0; s < NV; s++) {
        st->vx[s] = FSEL(m, st->vx[s], old->vx[s]);
        for (int k = 0; k < KC; k++) st->dvx[s][k] = FSEL(m, st->dvx[s][k], old->dvx[s][k]);
    }
    for (int j = 0; j < NR; j++)
        for (int q = 0; q < NQ; q++) {
            st->w[j][q] = FSEL(m, st->w[j][q], old->w[j][q]);
            for (int k = 0; k < K; k++)
                st->dw[j][q][k] = FSEL(m, st->dw[j][q][k], old->dw[j][q][k]);
        }
    st->ra = FSELI(m, st->ra, old->ra);
    st->rl = FSELI(m, st->rl, old->rl);
}

/* dst = src for the parts in use (NCS CSs, NR responses, K tangents; those of Eqs. 1-7 only if
 * CT) */
static inline __attribute__((always_inline)) void zf_copy(zf_state *dst, const zf_state *src,
                                                          const int NCS, const int NR,
                                                          const int K, const int CT)
{
    zf_keep(dst, src, (ZFM){0}, NCS, NR, K, CT);
}

/* move.py: reset_traces() at step 0 (traces times keep = 0, no response executing) */
static inline __attribute__((always_inline)) void zf_reset(zf_state *st, const int NCS,
                                                           const int NR, const int K,
                                                           const int CT)
{
    const ZFV zero = (ZFV){0};
    const int KC = CT ? K : 0;
    for (int i = 0; i < NCS; i++) {
        st->tcs[i] = st->tcs[i] * zero;
        for (int k = 0; k < KC; k++) st->dtcs[i][k] = zero;
    }
    st->tus = st->tus * zero;
    for (int k = 0; k < KC; k++) st->dtus[k] = zero;
    for (int j = 0; j < NR; j++) {
        st->tr[j] = st->tr[j] * zero;
        for (int k = 0; k < KC; k++) st->dtr[j][k] = zero;
    }
    st->ra = (ZFM){0} - 1;
    st->rl = (ZFM){0};
}

/* First half of a step of zl_step (Eqs. 1-8) with its tangents: the new traces, X, P, VX
 * (updated in st), Q and Y with W(n-1), no noise (Y's tangents: zf_dy).  c: the CSs shown
 * (0 outside the window). */
static inline __attribute__((always_inline)) void zf_step_a(const zf_par *P, zf_state *st,
                                                            const ZFV *c, ZFV us_t, zf_step *o,
                                                            const int NCS, const int NR,
                                                            const int K, const int CT)
{
    const int NQ = 2 + NCS, NV = NCS + NR, KC = CT ? K : 0;
    const ZFV zero = (ZFV){0}, one = zero + 1.0, two = zero + 2.0;
    const ZFM izero = (ZFM){0};
    const ZFM executing = st->rl > 0;
    const ZFM raj = FSELI(st->ra < 0, izero, st->ra);
    const ZFM us_on = us_t > zero;
    o->executing = executing;

    /* Eqs. 1-2: stimulus traces, and their tangents */
    o->tus1 = FSEL(us_on, st->tus * P->one_m_eps + P->eps * us_t, st->tus * P->one_m_beta);
    /* the explicit partial of a parameter is added only to its own tangent (a seed u_X[k] is 0
     * or 1, the same in every lane: skipping the zeros saves much of the tangent work) */
    const ZFV keep_us = FSEL(us_on, P->one_m_eps, P->one_m_beta); /* d tus1 / d tus */
    for (int k = 0; k < KC; k++) {
        ZFV d = st->dtus[k] * keep_us;
        if (P->u_eps[k] != 0.0) d = d + FSEL(us_on, us_t - st->tus, zero);
        if (P->u_beta[k] != 0.0) d = d - FSEL(us_on, zero, st->tus);
        o->dtus1[k] = d;
    }
    for (int i = 0; i < NCS; i++) {
        const ZFM on = c[i] > zero;
        o->tcs1[i] = FSEL(on, st->tcs[i] * P->one_m_eps + P->eps * c[i],
                          st->tcs[i] * P->one_m_beta);
        const ZFV keep_cs = FSEL(on, P->one_m_eps, P->one_m_beta);
        for (int k = 0; k < KC; k++) {
            ZFV d = st->dtcs[i][k] * keep_cs;
            if (P->u_eps[k] != 0.0) d = d + FSEL(on, c[i] - st->tcs[i], zero);
            if (P->u_beta[k] != 0.0) d = d - FSEL(on, zero, st->tcs[i]);
            o->dtcs1[i][k] = d;
        }
    }
    /* Eq. 3 */
    for (int j = 0; j < NR; j++) {
        const ZFV rex = FSEL(executing & (raj == j), one, zero);
        o->tr1[j] = st->tr[j] * P->one_m_beta + P->eps * (one - st->tr[j]) * rex;
        const ZFV keep_r = P->one_m_beta - P->eps * rex; /* d tr1 / d tr */
        for (int k = 0; k < KC; k++) {
            ZFV d = st->dtr[j][k] * keep_r;
            if (P->u_beta[k] != 0.0) d = d - st->tr[j];
            if (P->u_eps[k] != 0.0) d = d + (one - st->tr[j]) * rex;
            o->dtr1[j][k] = d;
        }
    }

    /* Eq. 7 and Eq. 4: x = v_us T_US + sum V_s T_s; dV = 2 g (1 - g) d(kappa VX) */
    ZFV acc = zero, dx[ZF_MAX_K];
    for (int k = 0; k < KC; k++)
        dx[k] = P->u_vus[k] != 0.0 ? P->vus * o->dtus1[k] + o->tus1 : P->vus * o->dtus1[k];
    for (int s = 0; s < NV; s++) {
        const ZFV e = FEXP(-P->kappa * st->vx[s]);
        const ZFV v = two / (one + e) - one;
        const ZFV g = (v + one) * 0.5; /* 1 / (1 + e) to an ulp: for the tangent only, no divide */
        const ZFV dvdz = two * g * (one - g);
        const ZFV ts = s < NCS ? o->tcs1[s] : o->tr1[s - NCS];
        acc = acc + v * ts;
        const ZFV a = dvdz * ts * P->kappa; /* d(v ts) / d VX */
        for (int k = 0; k < KC; k++) {
            const ZFV dts = s < NCS ? o->dtcs1[s][k] : o->dtr1[s - NCS][k];
            ZFV d = dx[k] + a * st->dvx[s][k] + v * dts;
            if (P->u_kappa[k] != 0.0) d = d + dvdz * ts * st->vx[s];
            dx[k] = d;
        }
    }
    const ZFV x = P->vus * o->tus1 + acc;
    /* Eq. 5: p = xi g, g = 1 / (1 + exp(-nu (x - sigma))) */
    const ZFV xs = x - P->sigma;
    const ZFV en = FEXP(-P->nu * xs);
    const ZFV g = one / (one + en);
    const ZFV p = P->xi * g;
    const ZFV dpdx = P->xi * P->nu * g * (one - g);
    o->p = p;
    for (int k = 0; k < KC; k++) {
        ZFV d = dpdx * dx[k];
        if (P->u_xi[k] != 0.0) d = d + g;
        if (P->u_sigma[k] != 0.0) d = d - dpdx;
        if (P->u_nu[k] != 0.0) d = d + P->xi * g * (one - g) * xs;
        o->dp[k] = d;
    }
    /* Eq. 6, VX clipped to +-vx_max (a clipped VX follows its bound) */
    const ZFV eta = FSEL(us_on, P->eta_i, P->eta_d);
    const ZFV dus = us_t - x;
    const ZFV eta_dus = eta * dus;
    for (int s = 0; s < NV; s++) {
        const ZFV ts = s < NCS ? o->tcs1[s] : o->tr1[s - NCS];
        const ZFV eta_ts = eta * ts;
        ZFV v = st->vx[s] + eta_ts * dus;
        const ZFM hi = v > P->vmax;
        v = FSEL(hi, P->vmax, v);
        const ZFM lo = v < -P->vmax;
        st->vx[s] = FSEL(lo, -P->vmax, v);
        for (int k = 0; k < KC; k++) {
            const ZFV dts = s < NCS ? o->dtcs1[s][k] : o->dtr1[s - NCS][k];
            ZFV d = st->dvx[s][k] + eta_dus * dts - eta_ts * dx[k];
            if (P->u_etai[k] != 0.0 || P->u_etad[k] != 0.0)
                d = d + FSEL(us_on, zero + P->u_etai[k], zero + P->u_etad[k]) * ts * dus;
            d = FSEL(hi, zero + P->u_vmax[k], d);
            st->dvx[s][k] = FSEL(lo, zero - P->u_vmax[k], d);
        }
    }

    /* Eq. 8 with W(n-1), Q = [P, T_US, T_CS...], no noise */
    o->qv[0] = p;
    o->qv[1] = o->tus1;
    for (int k = 0; k < KC; k++) {
        o->dq[0][k] = o->dp[k];
        o->dq[1][k] = o->dtus1[k];
    }
    for (int i = 0; i < NCS; i++) {
        o->qv[2 + i] = o->tcs1[i];
        for (int k = 0; k < KC; k++) o->dq[2 + i][k] = o->dtcs1[i][k];
    }
    for (int j = 0; j < NR; j++) {
        ZFV a = zero;
        for (int q = 0; q < NQ; q++) a = a + st->w[j][q] * o->qv[q];
        o->y[j] = a + zero;
    }
}

/* The tangents of Y (Eq. 8) for a step whose first half is in o, before its second half
 * (st->w is still W(n-1)).  Only the choice rule needs them: at the decision step (softmax)
 * or at every step of the CS window (ZL's rule), so they are not computed at every step. */
static inline __attribute__((always_inline)) void zf_dy(const zf_state *st, zf_step *o,
                                                        const int NCS, const int NR, const int K,
                                                        const int CT)
{
    const int NQ = 2 + NCS;
    for (int j = 0; j < NR; j++)
        for (int k = 0; k < K; k++) {
            ZFV d = (ZFV){0};
            for (int q = 0; q < NQ; q++) {
                d = d + st->dw[j][q][k] * o->qv[q];
                if (CT) d = d + st->w[j][q] * o->dq[q][k];
            }
            o->dy[j][k] = d;
        }
}

/* Second half of a step: the response timing (§3.3; trig: a response of ``choice`` starts
 * now), the relaxed Eq. 9 (sigmoid switch at Omega or the step, mean-field pick: every neuron
 * moves 1/n_r of the way to its updated weights), and the new traces become the state. */
static inline __attribute__((always_inline)) void zf_step_b(const zf_par *P, zf_state *st,
                                                            const zf_step *o, ZFM trig,
                                                            ZFM choice, const int NCS,
                                                            const int NR, const int K,
                                                            const int CT)
{
    const int NQ = 2 + NCS, KC = CT ? K : 0;
    const ZFV zero = (ZFV){0}, one = zero + 1.0;
    const ZFM izero = (ZFM){0}, iminus1 = izero - 1;
    ZFM rl1 = FSELI(o->executing, st->rl - 1, st->rl);
    rl1 = FSELI(trig, izero + P->resp_steps, rl1);
    st->ra = FSELI(trig, choice, FSELI(rl1 > 0, st->ra, iminus1));
    st->rl = rl1;

    ZFV coef, dcoef[ZF_MAX_K];
    if (P->otemp > 0) {
        const ZFV above = one / (one + FEXP((P->omega - o->p) * (1.0 / P->otemp)));
        coef = P->lam_b * (one - above) + P->lam_a * above;
        const ZFV dab = above * (one - above) * (1.0 / P->otemp);
        for (int k = 0; k < K; k++)
        {
            ZFV d = CT ? (P->lam_a - P->lam_b) * dab * o->dp[k] : zero;
            if (P->u_omega[k] != 0.0) d = d - (P->lam_a - P->lam_b) * dab;
            if (P->u_lp[k] != 0.0) d = d + (one - above) * P->s_lb;
            if (P->u_ln[k] != 0.0) d = d + above * P->s_la;
            dcoef[k] = d;
        }
    } else {
        const ZFM below = o->p < P->omega;
        coef = FSEL(below, P->lam_b, P->lam_a);
        for (int k = 0; k < K; k++)
            dcoef[k] = FSEL(below, P->s_lb * P->u_lp[k], P->s_la * P->u_ln[k]);
    }
    const ZFV gain = P->phi * coef;
    /* The mean-field step w <- w + (wu - w) / n_r, differentiated:
     *     dw <- (1 - 1/n_r) dw + d(wu) / n_r,  d(wu) = psi dw + dgt q + gt dq (+ w if psi is
     * tangent k), or +-d(w_max) where wu clipped.  So the unclipped tangent is
     *     a dw + (dgt / n_r) q + (gt / n_r) dq + (w / n_r) [psi],  a = 1 - (1 - psi) / n_r,
     * one multiply and fused multiply-adds; the clipped one (1 - 1/n_r) dw +- d(w_max) / n_r. */
    const double inv_nr = 1.0 / (double)NR, keep_nr = 1.0 - inv_nr;
    const ZFV a_nr = keep_nr + P->psi * inv_nr;
    const ZFV gain_nr = gain * inv_nr;
    for (int j = 0; j < NR; j++) {
        const ZFV gt = gain * o->tr1[j], gt_nr = gain_nr * o->tr1[j];
        ZFV dgt_nr[ZF_MAX_K];
        for (int k = 0; k < K; k++) {
            ZFV d = P->phi * dcoef[k] * o->tr1[j];
            if (P->u_phi[k] != 0.0) d = d + coef * o->tr1[j];
            if (CT) d = d + gain * o->dtr1[j][k];
            dgt_nr[k] = d * inv_nr;
        }
        for (int q = 0; q < NQ; q++) {
            ZFV wu = P->psi * st->w[j][q] + gt * o->qv[q];
            ZFM hi = izero, lo = izero;
            if (P->clip) {
                hi = wu > P->wmax;
                wu = FSEL(hi, P->wmax, wu);
                lo = wu < -P->wmax;
                wu = FSEL(lo, -P->wmax, wu);
            }
            const ZFM clipped = hi | lo;
            const ZFV w_nr = st->w[j][q] * inv_nr;
            for (int k = 0; k < K; k++) {
                const ZFV dw = st->dw[j][q][k];
                ZFV d = a_nr * dw + dgt_nr[k] * o->qv[q];
                if (CT) d = d + gt_nr * o->dq[q][k];
                if (P->u_psi[k] != 0.0) d = d + w_nr;
                if (P->clip) {
                    ZFV dc = dw * keep_nr;
                    if (P->u_wmax[k] != 0.0) dc = dc + FSEL(lo, zero - inv_nr, zero + inv_nr);
                    d = FSEL(clipped, dc, d);
                }
                st->dw[j][q][k] = d;
            }
            st->w[j][q] = st->w[j][q] + (wu - st->w[j][q]) / (double)NR;
        }
    }

    st->tus = o->tus1;
    for (int k = 0; k < KC; k++) st->dtus[k] = o->dtus1[k];
    for (int i = 0; i < NCS; i++) {
        st->tcs[i] = o->tcs1[i];
        for (int k = 0; k < KC; k++) st->dtcs[i][k] = o->dtcs1[i][k];
    }
    for (int j = 0; j < NR; j++) {
        st->tr[j] = o->tr1[j];
        for (int k = 0; k < KC; k++) st->dtr[j][k] = o->dtr1[j][k];
    }
}

/* ---- the ZL rule's per-step probabilities (two responses) -------------------------------- */

/* log Phi(x) from Px = Phi(x), by its asymptote -x^2/2 - log(-x) - log sqrt(2 pi) where Phi(x)
 * underflows (x < about -37) */
static inline __attribute__((always_inline)) ZFV zf_logPhi(ZFV x, ZFV Px)
{
    const ZFM fine = Px > 1e-300;
    const ZFV lP = zf_log(FSEL(fine, Px, (ZFV){0} + 1.0));
    if (zf_all(fine)) return lP;
    return FSEL(fine, lP, -0.5 * x * x - zf_log(zf_abs(x)) - 0.91893853320467274178);
}

/* phi(x) / Phi(x) from Px = Phi(x) and phx = phi(x), its asymptote -x where Phi(x) underflows */
static inline __attribute__((always_inline)) ZFV zf_mills(ZFV x, ZFV Px, ZFV phx)
{
    const ZFM fine = Px > 1e-300;
    return FSEL(fine, phx / FSEL(fine, Px, (ZFV){0} + 1.0), -x);
}

/* standard normal density phi(x) (the CDF is zf_Phi above) */
static inline __attribute__((always_inline)) ZFV zf_phi(ZFV x)
{
    return FEXP(-0.5 * x * x) * 0.39894228040143267794;
}

/* 12-point Gauss-Legendre on theta in [0, asin(1/sqrt 2)] = [0, pi/4] (Drezner-Wesolowsky /
 * Genz form of the bivariate normal at correlation 1/sqrt 2): sin, 1/(2 cos^2), weight / 2 pi.
 * Filled once (zf_bvn_init). */
static double zf_bvn_s[12], zf_bvn_c[12], zf_bvn_w[12];
static pthread_once_t zf_bvn_once = PTHREAD_ONCE_INIT;
static void zf_bvn_init(void)
{
    static const double x[6] = {0.1252334085114689, 0.3678314989981802, 0.5873179542866175,
                                0.7699026741943047, 0.9041172563704749, 0.9815606342467192};
    static const double wt[6] = {0.2491470458134028, 0.2334925365383548, 0.2031674267230659,
                                 0.1600783285433462, 0.1069393259953184, 0.0471753363865118};
    const double half = M_PI / 8.0; /* (pi/4) / 2 */
    for (int i = 0; i < 12; i++) {
        const double xi = i < 6 ? -x[5 - i] : x[i - 6];
        const double wi = i < 6 ? wt[5 - i] : wt[i - 6];
        const double th = half * (xi + 1.0);
        const double c = cos(th);
        zf_bvn_s[i] = sin(th);
        zf_bvn_c[i] = 1.0 / (2.0 * c * c);
        zf_bvn_w[i] = wi * half / (2.0 * M_PI);
    }
}

/* L(h, k) = P(X1 > h, X2 > k), corr(X1, X2) = 1/sqrt 2, and dL/dh, dL/dk:
 * L = Phi(-h) Phi(-k) + sum_i w_i exp(-(h^2 + k^2 - 2 h k s_i) / (2 c_i^2)) */
static inline __attribute__((always_inline)) ZFV zf_bvn(ZFV h, ZFV k, ZFV Phm, ZFV Pkm, ZFV phh,
                                                        ZFV phk, ZFV *dh, ZFV *dk)
{
    ZFV L = Phm * Pkm, Lh = -phh * Pkm, Lk = -Phm * phk;
    const ZFV hh = h * h + k * k, hk = h * k;
    for (int i = 0; i < 12; i++) {
        const ZFV e = FEXP(-(hh - 2.0 * zf_bvn_s[i] * hk) * zf_bvn_c[i]) * zf_bvn_w[i];
        L = L + e;
        Lh = Lh - e * (2.0 * zf_bvn_c[i]) * (h - zf_bvn_s[i] * k);
        Lk = Lk - e * (2.0 * zf_bvn_c[i]) * (k - zf_bvn_s[i] * h);
    }
    *dh = Lh;
    *dk = Lk;
    return L;
}

/* One step of the ZL rule for two responses: Y_j + s eps_j fires the largest above mu.
 * a_j = (mu - Y_j)/s; survival factor Phi(a_0) Phi(a_1) (nothing fires); q_j = P(j fires) =
 * L(a_j, (Y_o - Y_j)/(s sqrt 2)).  Returns log q_c, log survival, and their tangents (K
 * parameters, then s) in dlq[K+1], dls[K+1]; q[j] the two probabilities (simulation). */
static inline __attribute__((always_inline)) void zf_zl_terms(
    const zf_par *P, const zf_step *o, ZFV s, ZFM c, const int K, int both, ZFV *lq, ZFV *dlq,
    ZFV *ls, ZFV *dls, ZFV *q)
{
    const ZFV zero = (ZFV){0}, one = zero + 1.0;
    ZFV a[2], da[2][ZF_MAX_K + 1], Pa[2], pa[2];
    ZFV mills[2]; /* phi(a) / Phi(a), its asymptote -a where Phi(a) underflows */
    for (int j = 0; j < 2; j++) {
        a[j] = (P->mu - o->y[j]) / s;
        for (int k = 0; k < K; k++) da[j][k] = (P->u_mu[k] - o->dy[j][k]) / s;
        da[j][K] = -a[j] / s;
        Pa[j] = zf_Phi(a[j]);
        pa[j] = zf_phi(a[j]);
        mills[j] = zf_mills(a[j], Pa[j], pa[j]);
    }
    /* log of the probability that nothing fires: one log of the product, except in lanes where
     * it underflows (a < about -26): there log Phi(a), by its asymptote where Phi(a) itself
     * underflows */
    const ZFV prod = Pa[0] * Pa[1];
    const ZFM fine = prod > 1e-300;
    *ls = zf_log(FSEL(fine, prod, one));
    if (!zf_all(fine)) {
        *ls = FSEL(fine, *ls, zf_logPhi(a[0], Pa[0]) + zf_logPhi(a[1], Pa[1]));
    }
    for (int k = 0; k <= K; k++) dls[k] = mills[0] * da[0][k] + mills[1] * da[1][k];
    /* q_j = L(a_j, (Y_o - Y_j) / (s sqrt 2)): for both responses when simulating, else only for
     * the observed choice (lane by lane: j = c) */
    const ZFM all1 = (ZFM){0} - 1, none = (ZFM){0};
    ZFV Lc = zero, dLc[ZF_MAX_K + 1];
    for (int k = 0; k <= K; k++) dLc[k] = zero;
    for (int j = 0; j < (both ? 2 : 1); j++) {
        /* the response scored in each lane: j (simulation), or the observed choice c (fit) */
        const ZFM is1 = both ? (j == 1 ? all1 : none) : (c == 1);
        const ZFM mine = both ? (c == j) : all1; /* lanes whose log q_c this gives */
        const ZFV aj = FSEL(is1, a[1], a[0]), pj = FSEL(is1, pa[1], pa[0]);
        const ZFV yj = FSEL(is1, o->y[1], o->y[0]), yo = FSEL(is1, o->y[0], o->y[1]);
        const ZFV kk = (yo - yj) / s * M_SQRT1_2;
        ZFV Lh, Lk;
        /* Phi(-a) computed as such (not 1 - Phi(a)) for accuracy in the tail */
        const ZFV L = zf_bvn(aj, kk, zf_Phi(-aj), zf_Phi(-kk), pj, zf_phi(kk), &Lh, &Lk);
        if (both) q[j] = L;
        Lc = FSEL(mine, L, Lc);
        for (int k = 0; k <= K; k++) {
            const ZFV dkk = k < K ? (FSEL(is1, o->dy[0][k], o->dy[1][k])
                                     - FSEL(is1, o->dy[1][k], o->dy[0][k])) / s * M_SQRT1_2
                                  : -kk / s;
            const ZFV d = Lh * FSEL(is1, da[1][k], da[0][k]) + Lk * dkk;
            dLc[k] = FSEL(mine, d, dLc[k]);
        }
    }
    const ZFV Lc_pos = FSEL(Lc > 1e-300, Lc, zero + 1e-300);
    *lq = FSEL(Lc > 1e-300, zf_log(Lc_pos), zero - INFINITY);
    for (int k = 0; k <= K; k++) dlq[k] = FSEL(Lc > 1e-300, dLc[k] / Lc_pos, zero);
}

/* One step of the ZL rule for one response neuron (go/no-go): it fires if Y + s eps > mu, so
 * with a = (mu - Y)/s: log q = log Phi(-a) (fires), log survival = log Phi(a), and their
 * tangents (K parameters, then s); q[0] the probability of firing (simulation). */
static inline __attribute__((always_inline)) void zf_zl_terms1(
    const zf_par *P, const zf_step *o, ZFV s, const int K, ZFV *lq, ZFV *dlq, ZFV *ls, ZFV *dls,
    ZFV *q)
{
    const ZFV a = (P->mu - o->y[0]) / s;
    ZFV da[ZF_MAX_K + 1];
    for (int k = 0; k < K; k++) da[k] = (P->u_mu[k] - o->dy[0][k]) / s;
    da[K] = -a / s;
    /* Phi(-a) computed as such (not 1 - Phi(a)) for accuracy in the tail; phi is even */
    const ZFV Pa = zf_Phi(a), Pna = zf_Phi(-a), pa = zf_phi(a);
    *ls = zf_logPhi(a, Pa);
    *lq = zf_logPhi(-a, Pna);
    const ZFV m_pos = zf_mills(a, Pa, pa), m_neg = zf_mills(-a, Pna, pa);
    for (int k = 0; k <= K; k++) {
        dls[k] = m_pos * da[k];
        dlq[k] = -m_neg * da[k];
    }
    q[0] = Pna;
    q[1] = (ZFV){0};
}

/* The lapse mixture of either rule: log P = log[(1 - lapse) p + lapse / n_r] from log p and p,
 * with wgt = d log P / d log p and dlap = d log P / d lapse. */
static inline __attribute__((always_inline)) void zf_lapse(ZFV logp, ZFV p, ZFV lapse, int NR,
                                                           ZFV *logP, ZFV *wgt, ZFV *dlap)
{
    const ZFV one = (ZFV){0} + 1.0;
    const ZFV Pm = (one - lapse) * p + lapse / (double)NR;
    const ZFV a1 = zf_log1p(-lapse) + logp, a2 = zf_log(lapse) - log((double)NR);
    const ZFV hi = FSEL(a1 > a2, a1, a2), lo = FSEL(a1 > a2, a2, a1);
    *logP = hi + zf_log1p(FEXP(lo - hi));
    *wgt = (one - lapse) * p / Pm;
    *dlap = (one / (double)NR - p) / Pm;
}

#define ZF_MAX_CS_STEPS 128

/* The lapse of ZL's rule in a simulation (the likelihood's mixture (1 - lapse) P_rule(c) +
 * lapse / n_u, n_u = NR + GNG choices): where the uniform u0 < lapse the choice is
 * floor(n_u u0 / lapse), uniform over the choices (go/no-go: 0 the go, 1 the no-go, choice -1),
 * and it fires where the likelihood's teacher-forced move fires it, at the most probable step
 * given the choice, argmax_t S_t q_c(t) (two responses: the forced S_L+1 / n_r added at the
 * last step L; a no-go fires nowhere, step -1).  qall: the rule's q_j(t) of pass 1. */
static inline __attribute__((always_inline)) void zf_lapse_draw(ZFV (*qall)[2], int cs_steps,
                                                                ZFV u0, ZFV lapse, int NR,
                                                                int GNG, ZFM *choice,
                                                                ZFM *fire_at)
{
    const ZFV zero = (ZFV){0}, one = zero + 1.0;
    const ZFM izero = (ZFM){0}, iminus1 = izero - 1;
    const ZFM lapsed = u0 < lapse;
    if (!zf_any(lapsed)) return;
    const int NU = NR + GNG;
    const ZFV ul = u0 / FSEL(lapse > zero, lapse, one) * (double)NU;
    ZFM idx = izero;
    for (int j = 1; j < NU; j++) idx = idx + FSELI(ul >= zero + (double)j, izero + 1, izero);
    const ZFM lc = GNG ? FSELI(idx == 0, izero, iminus1) : idx;
    ZFV surv = one, bestv = zero - one;
    ZFM bstep = izero;
    for (int t = 0; t < cs_steps; t++) {
        const ZFV qc = FSEL(lc == 1, qall[t][1], qall[t][0]);
        ZFV v = surv * qc;
        surv = surv * (one - qall[t][0] - qall[t][1]);
        if (!GNG && t == cs_steps - 1) v = v + surv * (1.0 / (double)NR);
        const ZFM better = v > bestv;
        bstep = FSELI(better, izero + t, bstep);
        bestv = FSEL(better, v, bestv);
    }
    *choice = FSELI(lapsed, lc, *choice);
    *fire_at = FSELI(lapsed, FSELI(lc < 0, iminus1, bstep), *fire_at);
}

/* lam_below, lam_above of Eq. 9 (zl_step) in US mode av (-1: aversive, 0: appetitive, lane by
 * lane) and the signs of their derivatives by lambda_pos and lambda_neg */
static inline __attribute__((always_inline)) void zf_us_mode(zf_par *P, ZFM av)
{
    const ZFV one = (ZFV){0} + 1.0;
    P->lam_b = FSEL(av, P->lp, -P->lp);
    P->lam_a = FSEL(av, -P->ln, P->ln);
    P->s_lb = FSEL(av, one, -one);
    P->s_la = FSEL(av, -one, one);
}

/* One group of nb <= ZFW agents through all T trials.  NCS, NR, K: compile-time constants in
 * the specialised wrappers, run-time values in the generic one.  CT: whether Eqs. 1-7 (the
 * traces, VX, P) carry tangents; they do not when every tangent is a parameter of Eq. 8's
 * threshold or Eq. 9 only (zf_critic_free), and their tangents are then zero throughout. */
static inline __attribute__((always_inline)) void zf_group(const zf_args *A, int64_t b0, int nb,
                                                           const int NCS, const int NR,
                                                           const int K, const int CT)
{
    const int64_t B = A->B, T = A->T;
    const int S = (int)A->S, cs_steps = (int)A->cs_steps, resp_steps = (int)A->resp_steps;
    const int us_steps = (int)A->us_steps, zl_rule = A->rule == 1;
    const int NQ = 2 + NCS, NV = NCS + NR;
    const int KS = K + 2; /* score columns: K tangents, the rule's parameter, lapse */
    const ZFV zero = (ZFV){0};
    const ZFV one = zero + 1.0;
    const ZFM izero = (ZFM){0}, iminus1 = izero - 1;

    zf_par P;
#define PAR(i) FLD(A->params + (int64_t)(i) * B + b0, 1, nb)
    P.beta = PAR(ZP_BETA); P.eps = PAR(ZP_EPSILON); P.xi = PAR(ZP_XI); P.nu = PAR(ZP_NU);
    P.sigma = PAR(ZP_SIGMA); P.mu = PAR(ZP_MU); P.kappa = PAR(ZP_KAPPA);
    P.eta_i = PAR(ZP_ETA_I); P.eta_d = PAR(ZP_ETA_D); P.psi = PAR(ZP_PSI);
    P.omega = PAR(ZP_OMEGA); P.lp = PAR(ZP_LAMBDA_POS); P.ln = PAR(ZP_LAMBDA_NEG);
    P.vus = PAR(ZP_V_US); P.vmax = PAR(ZP_VX_MAX); P.wmax = PAR(ZP_W_MAX);
    P.phi = PAR(ZP_PHI);
#undef PAR
    P.one_m_eps = one - P.eps;
    P.one_m_beta = one - P.beta;
    /* Eq. 9's US mode: set again per trial below where it is given per trial */
    zf_us_mode(&P, A->aversive ? iminus1 : izero);
    P.otemp = A->omega_temperature;
    P.clip = (int)A->clip;
    P.resp_steps = resp_steps;
    for (int k = 0; k < K; k++) {
        const int64_t r = A->tan_rows[k];
        P.u_beta[k] = r == ZP_BETA; P.u_eps[k] = r == ZP_EPSILON; P.u_xi[k] = r == ZP_XI;
        P.u_nu[k] = r == ZP_NU; P.u_sigma[k] = r == ZP_SIGMA; P.u_mu[k] = r == ZP_MU;
        P.u_kappa[k] = r == ZP_KAPPA; P.u_etai[k] = r == ZP_ETA_I; P.u_etad[k] = r == ZP_ETA_D;
        P.u_psi[k] = r == ZP_PSI; P.u_omega[k] = r == ZP_OMEGA; P.u_lp[k] = r == ZP_LAMBDA_POS;
        P.u_ln[k] = r == ZP_LAMBDA_NEG; P.u_vus[k] = r == ZP_V_US; P.u_vmax[k] = r == ZP_VX_MAX;
        P.u_wmax[k] = r == ZP_W_MAX; P.u_phi[k] = r == ZP_PHI;
    }
    const ZFV rpar = FLD(A->rule_param + b0, 1, nb); /* temperature, or the noise sd s */
    const ZFV lapse = A->has_lapse ? FLD(A->lapse + b0, 1, nb) : zero;
    const double log_nr = log((double)NR);
    const int GNG = (int)A->go_nogo; /* one response neuron; not firing is the other choice */
    const int NU = NR + GNG; /* the choices: the columns of us_if, what the lapse spreads over */

    zf_state st, old = {0}, pre = {0}; /* zeroed: zf_copy selects over every lane */
    for (int i = 0; i < NCS; i++) {
        st.tcs[i] = FLD(A->in_t_cs + b0 * NCS + i, NCS, nb);
        for (int k = 0; k < K; k++) st.dtcs[i][k] = zero;
    }
    st.tus = FLD(A->in_t_us + b0, 1, nb);
    for (int k = 0; k < K; k++) st.dtus[k] = zero;
    for (int j = 0; j < NR; j++) {
        st.tr[j] = FLD(A->in_t_r + b0 * NR + j, NR, nb);
        for (int k = 0; k < K; k++) st.dtr[j][k] = zero;
    }
    for (int s = 0; s < NV; s++) {
        st.vx[s] = FLD(A->in_vx + b0 * NV + s, NV, nb);
        for (int k = 0; k < K; k++) st.dvx[s][k] = zero;
    }
    for (int j = 0; j < NR; j++)
        for (int q = 0; q < NQ; q++) {
            st.w[j][q] = FLD(A->in_w + (b0 * NR + j) * NQ + q, NR * NQ, nb);
            for (int k = 0; k < K; k++) /* the same seed in every lane */
                st.dw[j][q][k] = zero + (A->w_seed ? A->w_seed[(k * NR + j) * NQ + q] : 0.0);
        }
    st.ra = ZLF(zldi)(A->in_r_active + b0, 1, nb);
    st.rl = ZLF(zldi)(A->in_r_left + b0, 1, nb);

    for (int64_t tt = 0; tt < T; tt++) {
        const ZFM m = ZLF(zldb)(A->mask + b0 * T + tt, T, nb);
        if (!zf_any(m)) {
            for (int l = 0; l < nb; l++) {
                const int64_t bt = (b0 + l) * T + tt;
                A->logp[bt] = 0.0;
                A->response_step[bt] = -1;
                if (A->margin) A->margin[bt] = INFINITY;
                if (A->score)
                    for (int k = 0; k < KS; k++) A->score[bt * KS + k] = 0.0;
                if (A->y_star)
                    for (int j = 0; j < NR; j++) A->y_star[bt * NR + j] = 0.0;
            }
            continue;
        }
        ZFV csv[ZL_MAX_CS], usif[ZL_MAX_R + 1], nocs[ZL_MAX_CS];
        for (int i = 0; i < NCS; i++) {
            csv[i] = FLD(A->cs + (b0 * T + tt) * NCS + i, T * NCS, nb);
            nocs[i] = zero;
        }
        for (int j = 0; j < NU; j++)
            usif[j] = FLD(A->us_if + (b0 * T + tt) * NU + j, T * NU, nb);
        if (A->trial_aversive) /* this trial's US mode, lane by lane */
            zf_us_mode(&P, ZLF(zldb)(A->trial_aversive + b0 * T + tt, T, nb));
        ZFM chosen = izero, tobs = iminus1;
        ZFV uu = zero;
        if (A->fire_step) tobs = ZLF(zldi)(A->fire_step + b0 * T + tt, T, nb);
        if (A->simulate)
            uu = FLD(A->u + b0 * T + tt, T, nb);
        else
            chosen = ZLF(zldi)(A->choice + b0 * T + tt, T, nb);

        const int all_valid = zf_all(m);
        if (!all_valid) zf_copy(&old, &st, NCS, NR, K, CT);
        if (A->trace_reset_move) zf_reset(&st, NCS, NR, K, CT);

        ZFV lpt = zero, marg = zero + INFINITY;
        ZFV sc[ZF_MAX_K + 2], ystar[ZL_MAX_R];
        for (int k = 0; k < KS; k++) sc[k] = zero;
        for (int j = 0; j < NR; j++) ystar[j] = zero;
        ZFM fire_at = iminus1; /* ZL rule: the step the response is executed from */
        /* the neighbouring steps' terms of an observed firing step (nbr_logp) */
        ZFV nlw[2] = {zero - INFINITY, zero - INFINITY}, ndlw[2][ZF_MAX_K + 1];
        for (int k = 0; k <= K; k++) ndlw[0][k] = ndlw[1][k] = zero;
        ZFM choice = chosen;

        if (zl_rule) {
            /* Pass 1, the CS window with nothing fired: w_t = S_t q_c(t) (S_t: nothing fired
             * before t), plus at the last CS step the forced random response S_L+1 / n_r.
             * P(c) = sum_t w_t; the move then fires at the most probable step given c. */
            zf_copy(&pre, &st, NCS, NR, K, CT);
            ZFV lw[ZF_MAX_CS_STEPS], dlw[ZF_MAX_CS_STEPS][ZF_MAX_K + 1];
            ZFV qall[ZF_MAX_CS_STEPS][2];
            ZFV lsurv = zero, dlsurv[ZF_MAX_K + 1];
            for (int k = 0; k <= K; k++) dlsurv[k] = zero;
            for (int t = 0; t < cs_steps; t++) {
                zf_step o;
                zf_step_a(&P, &pre, csv, zero, &o, NCS, NR, K, CT);
                ZFV lq, dlq[ZF_MAX_K + 1], ls, dls[ZF_MAX_K + 1], q2[2];
                zf_dy(&pre, &o, NCS, NR, K, CT);
                if (NR == 1) /* go/no-go, the only one-neuron case (zl_fit_f64 checks) */
                    zf_zl_terms1(&P, &o, rpar, K, &lq, dlq, &ls, dls, q2);
                else
                    zf_zl_terms(&P, &o, rpar, chosen, K, (int)A->simulate, &lq, dlq, &ls, dls,
                                q2);
                lw[t] = lsurv + lq;
                for (int k = 0; k <= K; k++) dlw[t][k] = dlsurv[k] + dlq[k];
                qall[t][0] = q2[0];
                qall[t][1] = q2[1];
                lsurv = lsurv + ls;
                for (int k = 0; k <= K; k++) dlsurv[k] = dlsurv[k] + dls[k];
                zf_step_b(&P, &pre, &o, izero, izero, NCS, NR, K, CT);
            }
            /* the forced response at the last CS step: log(S_L+1 / n_r), merged into step L
             * (go/no-go: none; not firing is the no-go, of probability S_L+1) */
            if (!GNG) {
                const int L = cs_steps - 1;
                const ZFV lf = lsurv - log_nr;
                const ZFV mx = FSEL(lf > lw[L], lf, lw[L]), mn = FSEL(lf > lw[L], lw[L], lf);
                const ZFV e = FSEL(mn > zero - INFINITY, FEXP(mn - mx), zero);
                const ZFV wf = FSEL(lf > lw[L], one, e) / (one + e); /* share of the forced part */
                for (int k = 0; k <= K; k++) dlw[L][k] = wf * dlsurv[k] + (one - wf) * dlw[L][k];
                lw[L] = mx + zf_log1p(e);
            }
            if (A->simulate) {
                /* draw (step, response) in order from the uniform: at each step j fires with
                 * S_t q_j(t); past the window the forced response is uniform.  With a lapse,
                 * uniforms below it are the lapse's (zf_lapse_draw), the others rescaled to
                 * [0, 1) for the rule */
                const ZFV uu0 = uu;
                if (A->has_lapse)
                    uu = FSEL(uu < lapse, zero, (uu - lapse) / (one - lapse));
                ZFV cum = zero, surv = one;
                ZFM done = izero, fstep = izero + (cs_steps - 1), fch = izero;
                for (int t = 0; t < cs_steps; t++) {
                    for (int j = 0; j < NR; j++) {
                        cum = cum + surv * qall[t][j];
                        const ZFM hit = ~done & (uu < cum);
                        fstep = FSELI(hit, izero + t, fstep);
                        fch = FSELI(hit, izero + j, fch);
                        done = done | hit;
                    }
                    surv = surv * (one - qall[t][0] - qall[t][1]);
                }
                if (GNG) { /* nothing fired: no-go (-1), never fires */
                    fch = FSELI(done, fch, iminus1);
                    fstep = FSELI(done, fstep, iminus1);
                } else { /* the forced response: uniform over the remaining mass */
                    const ZFV rest = (uu - cum) / FSEL(surv > 0, surv, one);
                    const ZFM forced_ch = FSELI(rest * (double)NR >= one, izero + 1, izero);
                    fch = FSELI(done, fch, forced_ch);
                }
                choice = fch;
                fire_at = fstep;
                if (A->has_lapse) zf_lapse_draw(qall, cs_steps, uu0, lapse, NR, GNG, &choice,
                                                &fire_at);
                /* the likelihood of the drawn choice is not needed when simulating */
            } else {
                /* log P(c) = logsumexp_t lw_t; d log P = sum_t softmax(lw)_t d lw_t; the firing
                 * step: argmax_t lw_t (ties: the first) */
                ZFV mx = zero - INFINITY, second = zero - INFINITY;
                ZFM best = izero;
                for (int t = 0; t < cs_steps; t++) {
                    const ZFM better = lw[t] > mx;
                    second = FSEL(better, mx, FSEL(lw[t] > second, lw[t], second));
                    best = FSELI(better, izero + t, best);
                    mx = FSEL(better, lw[t], mx);
                }
                ZFV se = zero;
                for (int t = 0; t < cs_steps; t++) se = se + FEXP(lw[t] - mx);
                ZFV logpc = mx + zf_log(se);
                ZFV dl[ZF_MAX_K + 1];
                for (int k = 0; k <= K; k++) dl[k] = zero;
                for (int t = 0; t < cs_steps; t++) {
                    const ZFV wt = FEXP(lw[t] - mx) / se;
                    for (int k = 0; k <= K; k++) dl[k] = dl[k] + wt * dlw[t][k];
                }
                /* an observed firing step (a response time): the joint probability of the
                 * step and the choice, and the move fires there */
                const ZFM known = tobs >= 0;
                if (zf_any(known)) {
                    for (int t = 0; t < cs_steps; t++) {
                        const ZFM at = known & (tobs == t);
                        logpc = FSEL(at, lw[t], logpc);
                        for (int k = 0; k <= K; k++) dl[k] = FSEL(at, dlw[t][k], dl[k]);
                        if (A->nbr_logp) {
                            if (t > 0) {
                                nlw[0] = FSEL(at, lw[t - 1], nlw[0]);
                                for (int k = 0; k <= K; k++)
                                    ndlw[0][k] = FSEL(at, dlw[t - 1][k], ndlw[0][k]);
                            }
                            if (t + 1 < cs_steps) {
                                nlw[1] = FSEL(at, lw[t + 1], nlw[1]);
                                for (int k = 0; k <= K; k++)
                                    ndlw[1][k] = FSEL(at, dlw[t + 1][k], ndlw[1][k]);
                            }
                        }
                    }
                    best = FSELI(known, tobs, best);
                    second = FSEL(known, zero - INFINITY, second);
                }
                if (GNG) { /* a no-go (choice -1): nothing fired in the window, S_L+1 */
                    const ZFM nogo = chosen < 0;
                    logpc = FSEL(nogo, lsurv, logpc);
                    for (int k = 0; k <= K; k++) dl[k] = FSEL(nogo, dlsurv[k], dl[k]);
                    best = FSELI(nogo, iminus1, best);
                    mx = FSEL(nogo, zero + INFINITY, mx); /* no firing step to flip: margin inf */
                }
                ZFV logP = logpc, wgt = one, dlap = zero;
                if (A->has_lapse) zf_lapse(logpc, FEXP(logpc), lapse, NU, &logP, &wgt, &dlap);
                lpt = logP;
                for (int k = 0; k < K; k++) sc[k] = wgt * dl[k];
                sc[K] = wgt * dl[K];
                sc[K + 1] = dlap;
                fire_at = best;
                marg = mx - second; /* log-odds of the firing step against the next best */
            }
        }

        ZFM responded = izero, rstep = iminus1, us_start = izero + S;
        ZFV usv = zero;
        for (int t = 0; t < S; t++) {
            const int in_cs = t < cs_steps;
            const ZFM in_us = (us_start <= t) & (us_start + us_steps > t);
            const ZFV us_t = FSEL(in_us, usv, zero);
            zf_step o;
            zf_step_a(&P, &st, in_cs ? csv : nocs, us_t, &o, NCS, NR, K, CT);
            const ZFM freeb = ~o.executing & (in_cs ? ~responded : izero);
            ZFM trig;
            if (zl_rule) {
                trig = freeb & (fire_at == t);
            } else {
                /* §3.3: the first Y_j > mu, else forced at the last CS step */
                ZFM crossed = izero;
                ZFV ymax = zero - INFINITY;
                for (int j = 0; j < NR; j++) {
                    crossed |= o.y[j] > P.mu;
                    ymax = FSEL(o.y[j] > ymax, o.y[j], ymax);
                }
                const ZFM force = (t == cs_steps - 1) ? ~responded : izero;
                trig = (crossed | force) & freeb;
                const ZFV gap = zf_abs(ymax - P.mu);
                marg = FSEL(freeb & (gap < marg), gap, marg);
            }
            if (zf_any(trig)) {
                if (!zl_rule) {
                    /* softmax rule at t*: z = Y / temperature; log softmax; lapse mixture */
                    zf_dy(&st, &o, NCS, NR, K, CT);
                    ZFV z[ZL_MAX_R], zmax = zero - INFINITY;
                    for (int j = 0; j < NR; j++) {
                        z[j] = o.y[j] / rpar;
                        zmax = FSEL(z[j] > zmax, z[j], zmax);
                    }
                    ZFV se = zero, pi[ZL_MAX_R];
                    for (int j = 0; j < NR; j++) {
                        pi[j] = FEXP(z[j] - zmax);
                        se = se + pi[j];
                    }
                    for (int j = 0; j < NR; j++) pi[j] = pi[j] / se;
                    ZFM c = chosen;
                    if (A->simulate) { /* inverse CDF of the rule's probabilities */
                        ZFV cum = zero;
                        ZFM cnt = izero;
                        for (int j = 0; j < NR; j++) {
                            cum = cum + ((one - lapse) * pi[j] + lapse / (double)NR);
                            cnt = cnt + FSELI(uu > cum, izero + 1, izero);
                        }
                        c = FSELI(cnt > NR - 1, izero + (NR - 1), cnt);
                    }
                    ZFV zc = zero, pic = zero;
                    for (int j = 0; j < NR; j++) {
                        zc = FSEL(c == j, z[j], zc);
                        pic = FSEL(c == j, pi[j], pic);
                    }
                    const ZFV logpi = zc - zmax - zf_log(se);
                    ZFV logP = logpi, wgt = one, dlap = zero;
                    if (A->has_lapse) zf_lapse(logpi, pic, lapse, NR, &logP, &wgt, &dlap);
                    /* d log pi_c = sum_j (delta_cj - pi_j) dz_j, dz_j = dY_j/temp - Y_j dtemp/temp^2 */
                    ZFV dtemp = zero, dk[ZF_MAX_K];
                    for (int k = 0; k < K; k++) dk[k] = zero;
                    for (int j = 0; j < NR; j++) {
                        const ZFV coefj = FSEL(c == j, one, zero) - pi[j];
                        dtemp = dtemp - coefj * z[j] / rpar;
                        for (int k = 0; k < K; k++) dk[k] = dk[k] + coefj * o.dy[j][k] / rpar;
                    }
                    lpt = FSEL(trig, logP, lpt);
                    for (int k = 0; k < K; k++) sc[k] = FSEL(trig, wgt * dk[k], sc[k]);
                    sc[K] = FSEL(trig, wgt * dtemp, sc[K]);
                    sc[K + 1] = FSEL(trig, dlap, sc[K + 1]);
                    for (int j = 0; j < NR; j++) ystar[j] = FSEL(trig, o.y[j], ystar[j]);
                    choice = FSELI(trig, c, choice);
                } else {
                    for (int j = 0; j < NR; j++) ystar[j] = FSEL(trig, o.y[j], ystar[j]);
                }
                rstep = FSELI(trig, izero + t, rstep);
                ZFV uv = usif[0];
                for (int j = 1; j < NR; j++) uv = FSEL(choice == j, usif[j], uv);
                usv = FSEL(trig, uv, usv);
                us_start = FSELI(trig, izero + (t + 1 + resp_steps), us_start);
                responded = responded | trig;
            }
            if (GNG && t == cs_steps - 1) { /* a no-go's outcome comes when a response made at
                                             * the last CS step would have had it */
                usv = FSEL(responded, usv, usif[NR]);
                us_start = FSELI(responded, us_start, izero + (t + 1 + resp_steps));
            }
            zf_step_b(&P, &st, &o, trig, choice, NCS, NR, K, CT);
        }

        if (!all_valid) zf_keep(&st, &old, m, NCS, NR, K, CT);

        /* outputs of the trial */
        {
            double tl[ZFW], tmg[ZFW], tsc[ZF_MAX_K + 2][ZFW], tys[ZL_MAX_R][ZFW];
            int64_t trs[ZFW], tch[ZFW], tm[ZFW];
            memcpy(tl, &lpt, sizeof lpt);
            memcpy(tmg, &marg, sizeof marg);
            memcpy(trs, &rstep, sizeof rstep);
            memcpy(tch, &choice, sizeof choice);
            memcpy(tm, &m, sizeof m);
            for (int k = 0; k < KS; k++) memcpy(tsc[k], &sc[k], sizeof sc[k]);
            for (int j = 0; j < NR; j++) memcpy(tys[j], &ystar[j], sizeof ystar[j]);
            for (int l = 0; l < nb; l++) {
                const int64_t bt = (b0 + l) * T + tt;
                const int ok = tm[l] != 0;
                A->logp[bt] = ok ? tl[l] : 0.0;
                A->response_step[bt] = ok ? trs[l] : -1;
                if (A->margin) A->margin[bt] = ok ? tmg[l] : INFINITY;
                if (A->score)
                    for (int k = 0; k < KS; k++) A->score[bt * KS + k] = ok ? tsc[k][l] : 0.0;
                if (A->y_star)
                    for (int j = 0; j < NR; j++) A->y_star[bt * NR + j] = ok ? tys[j][l] : 0.0;
                if (A->simulate && ok) A->choice[bt] = tch[l];
            }
            if (A->nbr_logp) {
                double tn[2][ZFW], tnd[2][ZF_MAX_K + 1][ZFW];
                for (int e = 0; e < 2; e++) {
                    memcpy(tn[e], &nlw[e], sizeof nlw[e]);
                    for (int k = 0; k <= K; k++) memcpy(tnd[e][k], &ndlw[e][k], sizeof ndlw[e][k]);
                }
                for (int l = 0; l < nb; l++) {
                    const int64_t bt = (b0 + l) * T + tt;
                    const int ok = tm[l] != 0;
                    for (int e = 0; e < 2; e++) {
                        A->nbr_logp[bt * 2 + e] = ok ? tn[e][l] : -INFINITY;
                        if (A->nbr_score) {
                            double *dst = A->nbr_score + (bt * 2 + e) * KS;
                            for (int k = 0; k <= K; k++) dst[k] = ok ? tnd[e][k][l] : 0.0;
                            dst[K + 1] = 0.0;
                        }
                    }
                }
            }
        }
    }

    if (A->out_w) { /* the final state */
        for (int i = 0; i < NCS; i++) ZLF(zst)(A->out_t_cs + b0 * NCS + i, NCS, nb, st.tcs[i], NULL);
        ZLF(zst)(A->out_t_us + b0, 1, nb, st.tus, NULL);
        for (int j = 0; j < NR; j++) ZLF(zst)(A->out_t_r + b0 * NR + j, NR, nb, st.tr[j], NULL);
        for (int s = 0; s < NV; s++) ZLF(zst)(A->out_vx + b0 * NV + s, NV, nb, st.vx[s], NULL);
        for (int j = 0; j < NR; j++)
            for (int q = 0; q < NQ; q++)
                ZLF(zst)(A->out_w + (b0 * NR + j) * NQ + q, NR * NQ, nb, st.w[j][q], NULL);
        ZLF(zsti)(A->out_r_active + b0, nb, st.ra, NULL);
        ZLF(zsti)(A->out_r_left + b0, nb, st.rl, NULL);
    }
}

/* Whether no tangent is a parameter of Eqs. 1-7: the traces, VX and P then do not depend on
 * the tangents' parameters (the response timing that drives them is piecewise constant), and
 * their tangents are identically zero.  Rows not named here count as Eqs. 1-7's.  W(0)
 * (ZF_ROW_W0) enters Eq. 8 only: Eqs. 1-7 read no weight W. */
static int zf_critic_free(const zf_args *A)
{
    for (int64_t k = 0; k < A->K; k++) {
        const int64_t r = A->tan_rows[k];
        if (r != ZP_MU && r != ZP_PSI && r != ZP_OMEGA && r != ZP_LAMBDA_POS &&
            r != ZP_LAMBDA_NEG && r != ZP_PHI && r != ZP_W_MAX && r != ZF_ROW_W0)
            return 0;
    }
    return 1;
}

static void zf_group_gen(const zf_args *A, int64_t b0, int nb)
{
    zf_group(A, b0, nb, (int)A->n_cs, (int)A->n_r, (int)A->K, !zf_critic_free(A));
}
/* the hBayesDM bandit shape (task CS + CX, two arms) with no tangents (simulation, evidence
 * sampling) and 3 or 4 tangents: all of Eqs. 8-9 (the default fits: lambda_pos, lambda_neg,
 * psi, and mu for ZL's rule) or some of Eqs. 1-7; other shapes and counts run the generic
 * group (each specialisation costs compile time on first use) */
#define ZF_SPEC(K_, CT_)                                                        \
    static void zf_group_2_2_##K_##_##CT_(const zf_args *A, int64_t b0, int nb) \
    {                                                                           \
        zf_group(A, b0, nb, 2, 2, K_, CT_);                                     \
    }
ZF_SPEC(0, 0)
ZF_SPEC(3, 0)
ZF_SPEC(4, 0)
ZF_SPEC(3, 1)
ZF_SPEC(4, 1)
#undef ZF_SPEC

typedef void (*zf_group_fn)(const zf_args *, int64_t, int);

static zf_group_fn zf_pick(const zf_args *A)
{
    if (A->n_cs == 2 && A->n_r == 2) {
        const int free = zf_critic_free(A);
        if (A->K == 0) return zf_group_2_2_0_0;
        if (A->K == 3) return free ? zf_group_2_2_3_0 : zf_group_2_2_3_1;
        if (A->K == 4) return free ? zf_group_2_2_4_0 : zf_group_2_2_4_1;
    }
    return zf_group_gen;
}

typedef struct {
    const zf_args *A;
    int64_t c0, c1;
} zf_job;

static void *zf_run(void *arg)
{
    const zf_job *j = (const zf_job *)arg;
#if defined(__SSE__)
    const unsigned int saved = _mm_getcsr();
    if (j->A->ftz) _mm_setcsr(saved | 0x8040u);
#endif
    const zf_group_fn fn = zf_pick(j->A);
    for (int64_t c = j->c0; c < j->c1; c++) {
        const int64_t b0 = c * ZFW, left = j->A->B - b0;
        fn(j->A, b0, left < ZFW ? (int)left : ZFW);
    }
#if defined(__SSE__)
    _mm_setcsr(saved);
#endif
    return NULL;
}

int zl_fit_f64(const zf_args *A)
{
    if (A->n_cs < 1 || A->n_cs > ZL_MAX_CS || A->n_r < 1 || A->n_r > ZL_MAX_R) return 1;
    if (A->K < 0 || A->K > ZF_MAX_K || A->cs_steps < 1 || A->cs_steps > A->S) return 2;
    for (int64_t k = 0; k < A->K; k++)
        if (A->tan_rows[k] < ZF_ROW_W0 || A->tan_rows[k] >= ZP_COUNT) return 3;
    if (A->simulate && !A->u) return 4;
    if (A->rule != 0 && A->rule != 1) return 5;
    if (A->rule == 1 && (A->n_r != (A->go_nogo ? 1 : 2) || A->cs_steps > ZF_MAX_CS_STEPS))
        return 6;
    if (A->go_nogo && A->rule != 1) return 8;
    if (A->fire_step)
        for (int64_t i = 0; i < A->B * A->T; i++)
            if (A->fire_step[i] >= A->cs_steps) return 7;
    pthread_once(&zf_bvn_once, zf_bvn_init);
    const int64_t nchunks = (A->B + ZFW - 1) / ZFW;
    int64_t nt = A->nthreads < 1 ? 1 : (A->nthreads > 16 ? 16 : A->nthreads);
    if (nt > nchunks) nt = nchunks;
    zf_job jobs[16];
    pthread_t th[16];
    int started[16] = {0};
    for (int64_t i = 0; i < nt; i++) {
        jobs[i].A = A;
        jobs[i].c0 = nchunks * i / nt;
        jobs[i].c1 = nchunks * (i + 1) / nt;
    }
    for (int64_t i = 1; i < nt; i++)
        started[i] = pthread_create(&th[i], NULL, zf_run, &jobs[i]) == 0;
    if (nt >= 1) zf_run(&jobs[0]);
    for (int64_t i = 1; i < nt; i++) {
        if (started[i])
            pthread_join(th[i], NULL);
        else
            zf_run(&jobs[i]);
    }
    return 0;
}
int zl_fit_args_size(void) { return (int)sizeof(zf_args); }
int zl_fit_max_k(void) { return ZF_MAX_K; }

#undef FSEL
#undef FSELI
#undef FEXP
#undef FLD
#undef ZFW
#undef zf_log
#undef zf_log1p
#undef zf_Phi
