/* Choice likelihood of the ZL network with forward-mode sensitivities (zltorch.kernels.fit).
 *
 * Included once by zl_move.c, after the float64 move body, whose vector helpers it uses
 * (zv_f64, zexp_f64, zsel_f64, zld_f64, ...).  One call runs every trial of a choice data set
 * for B agents (subjects x starts x parameter sets): each trial is one teacher-forced move of
 * Table 2 (zltorch.fit.likelihood: the subject's choice is executed, no exploration noise, the
 * relaxed Eq. 9 of zltorch.network.Relaxation with the mean-field pick), and the choice rule is
 * scored at the step t* where the response is triggered (first Y_j > mu in the CS window, else
 * forced at the last CS step):
 *
 *     log P(choice = c) = log[(1 - lapse) softmax_c(Y(t*) / temperature) + lapse / n_r]
 *
 * Forward mode: every state variable carries its K tangents d(state)/d(theta_k), theta_k the
 * kernel parameter row tan_rows[k], through the same loop (no tape: memory does not grow with
 * the trials).  The per-trial score d(log P_t)/d(theta_k), and d/d(temperature), d/d(lapse), are
 * written beside log P_t.  The derivatives are those of the continuous parts, as torch autograd
 * gives them for zltorch.network.zl_step: the trigger step t* and the clips of VX and W are
 * piecewise constant in the parameters (a clipped value's derivative is that of its bound).
 * ``margin`` reports, per trial, how close the trigger test came to flipping (the smallest
 * |max_j Y_j - mu| over the steps where a response could have been triggered): a margin within
 * rounding means the two implementations may legitimately disagree on t*.
 *
 * With ``simulate`` set, the choice is not read but drawn at t* from the same rule with the
 * uniform u[b, t] (inverse CDF over the responses in order), the US is us_if[b, t, choice], and
 * the drawn choices are written into ``choice``.
 *
 * Computed in float64 (the Python side converts float32 inputs); agents are vectorised in the
 * lanes of zv_f64 as in the move kernel.
 */

#define ZF_MAX_K 16

/* Must match _FitArgs in zltorch/kernels/fit.py (8-byte fields). */
typedef struct {
    int64_t B, T, n_cs, n_r, S, cs_steps, resp_steps, us_steps;
    int64_t trace_reset_move, clip, aversive, K, simulate, has_lapse, ftz, nthreads;
    double omega_temperature;       /* 0: the exact step of Eq. 9's coefficient at Omega */
    const int64_t *tan_rows;        /* (K,) kernel rows (ZP_*) that carry tangents */
    const double *params;           /* (ZP_COUNT, B) */
    const double *temperature;      /* (B,) */
    const double *lapse;            /* (B,) or NULL */
    const double *in_t_cs, *in_t_us, *in_t_r, *in_vx, *in_w;  /* agent-major initial state */
    const int64_t *in_r_active, *in_r_left;
    const double *cs;               /* (B, T, n_cs) CS intensities of each trial */
    const double *us_if;            /* (B, T, n_r) US intensity if response j is executed */
    int64_t *choice;                /* (B, T) 0-based; read (fit) or written (simulate) */
    const uint8_t *mask;            /* (B, T) real trials; others leave the state unchanged */
    const double *u;                /* (B, T) uniforms (simulate) or NULL */
    double *logp;                   /* (B, T) out, 0 where not mask */
    double *score;                  /* (B, T, K + 2) out or NULL: d logp / d(theta_k), temp, lapse */
    int64_t *response_step;         /* (B, T) out: t* (-1 where not mask) */
    double *margin;                 /* (B, T) out or NULL */
    double *y_star;                 /* (B, T, n_r) out or NULL: Y(t*) */
    double *out_t_cs, *out_t_us, *out_t_r, *out_vx, *out_w;   /* final state or NULL */
    int64_t *out_r_active, *out_r_left;
} zf_args;

typedef zv_f64 ZFV;
typedef zm_f64 ZFM;
#define ZFW ((int)(ZL_VBYTES / sizeof(double)))
#define FSEL zsel_f64
#define FSELI zseli_f64
#define FEXP zexp_f64
#define FLD zld_f64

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

/* log(x) lane by lane (libm; called once per trial, not per step) */
static inline ZFV zf_log(ZFV x)
{
    double t[ZFW];
    memcpy(t, &x, sizeof x);
    for (int l = 0; l < ZFW; l++) t[l] = log(t[l]);
    memcpy(&x, t, sizeof x);
    return x;
}
static inline ZFV zf_log1p(ZFV x)
{
    double t[ZFW];
    memcpy(t, &x, sizeof x);
    for (int l = 0; l < ZFW; l++) t[l] = log1p(t[l]);
    memcpy(&x, t, sizeof x);
    return x;
}

/* One group of nb <= ZFW agents through all T trials.  NCS, NR, K: compile-time constants in
 * the specialised wrappers, run-time values in the generic one. */
static inline __attribute__((always_inline)) void zf_group(const zf_args *A, int64_t b0, int nb,
                                                           const int NCS, const int NR,
                                                           const int K)
{
    const int64_t B = A->B, T = A->T;
    const int S = (int)A->S, cs_steps = (int)A->cs_steps, resp_steps = (int)A->resp_steps;
    const int us_steps = (int)A->us_steps, clip = (int)A->clip, aversive = (int)A->aversive;
    const int NQ = 2 + NCS, NV = NCS + NR;
    const int KS = K + 2; /* score columns: K tangents, temperature, lapse */
    const double otemp = A->omega_temperature;
#define PAR(i) FLD(A->params + (int64_t)(i) * B + b0, 1, nb)
    const ZFV beta = PAR(ZP_BETA), eps = PAR(ZP_EPSILON), xi = PAR(ZP_XI), nu = PAR(ZP_NU);
    const ZFV sigma = PAR(ZP_SIGMA), mu = PAR(ZP_MU), kappa = PAR(ZP_KAPPA);
    const ZFV eta_i = PAR(ZP_ETA_I), eta_d = PAR(ZP_ETA_D), psi = PAR(ZP_PSI);
    const ZFV omega = PAR(ZP_OMEGA), lp = PAR(ZP_LAMBDA_POS), ln = PAR(ZP_LAMBDA_NEG);
    const ZFV vus = PAR(ZP_V_US), vmax = PAR(ZP_VX_MAX), wmax = PAR(ZP_W_MAX);
    const ZFV phi = PAR(ZP_PHI);
#undef PAR
    const ZFV temp = FLD(A->temperature + b0, 1, nb);
    const ZFV lapse = A->has_lapse ? FLD(A->lapse + b0, 1, nb) : (ZFV){0};
    const ZFV zero = (ZFV){0};
    const ZFV one = zero + 1.0, two = zero + 2.0;
    const ZFV one_m_eps = one - eps, one_m_beta = one - beta;
    const ZFV nkappa = -kappa, nnu = -nu, nvmax = -vmax, nwmax = -wmax;
    const ZFM izero = (ZFM){0}, iminus1 = izero - 1;
    /* lam_below, lam_above of Eq. 9 (zl_step) and their derivatives' signs */
    const ZFV lam_b = aversive ? lp : -lp, lam_a = aversive ? -ln : ln;
    const double s_lb = aversive ? 1.0 : -1.0, s_la = aversive ? -1.0 : 1.0;

    /* which parameter each tangent is: u_X[k] = 1 where tangent k is row X (scalars) */
    double u_beta[ZF_MAX_K], u_eps[ZF_MAX_K], u_xi[ZF_MAX_K], u_nu[ZF_MAX_K], u_sigma[ZF_MAX_K];
    double u_kappa[ZF_MAX_K], u_etai[ZF_MAX_K], u_etad[ZF_MAX_K], u_psi[ZF_MAX_K];
    double u_omega[ZF_MAX_K], u_lp[ZF_MAX_K], u_ln[ZF_MAX_K], u_vus[ZF_MAX_K];
    double u_vmax[ZF_MAX_K], u_wmax[ZF_MAX_K], u_phi[ZF_MAX_K];
    for (int k = 0; k < K; k++) {
        const int64_t r = A->tan_rows[k];
        u_beta[k] = r == ZP_BETA; u_eps[k] = r == ZP_EPSILON; u_xi[k] = r == ZP_XI;
        u_nu[k] = r == ZP_NU; u_sigma[k] = r == ZP_SIGMA; u_kappa[k] = r == ZP_KAPPA;
        u_etai[k] = r == ZP_ETA_I; u_etad[k] = r == ZP_ETA_D; u_psi[k] = r == ZP_PSI;
        u_omega[k] = r == ZP_OMEGA; u_lp[k] = r == ZP_LAMBDA_POS; u_ln[k] = r == ZP_LAMBDA_NEG;
        u_vus[k] = r == ZP_V_US; u_vmax[k] = r == ZP_VX_MAX; u_wmax[k] = r == ZP_W_MAX;
        u_phi[k] = r == ZP_PHI;
    }

    /* state and tangents (lanes = agents) */
    ZFV tcs[ZL_MAX_CS], tr[ZL_MAX_R], vx[ZL_MAX_CS + ZL_MAX_R], w[ZL_MAX_R][ZL_MAX_CS + 2], tus;
    ZFV dtcs[ZL_MAX_CS][ZF_MAX_K], dtr[ZL_MAX_R][ZF_MAX_K], dvx[ZL_MAX_CS + ZL_MAX_R][ZF_MAX_K];
    ZFV dw[ZL_MAX_R][ZL_MAX_CS + 2][ZF_MAX_K], dtus[ZF_MAX_K];
    ZFM ra, rl;
    for (int i = 0; i < NCS; i++) {
        tcs[i] = FLD(A->in_t_cs + b0 * NCS + i, NCS, nb);
        for (int k = 0; k < K; k++) dtcs[i][k] = zero;
    }
    tus = FLD(A->in_t_us + b0, 1, nb);
    for (int k = 0; k < K; k++) dtus[k] = zero;
    for (int j = 0; j < NR; j++) {
        tr[j] = FLD(A->in_t_r + b0 * NR + j, NR, nb);
        for (int k = 0; k < K; k++) dtr[j][k] = zero;
    }
    for (int s = 0; s < NV; s++) {
        vx[s] = FLD(A->in_vx + b0 * NV + s, NV, nb);
        for (int k = 0; k < K; k++) dvx[s][k] = zero;
    }
    for (int j = 0; j < NR; j++)
        for (int q = 0; q < NQ; q++) {
            w[j][q] = FLD(A->in_w + (b0 * NR + j) * NQ + q, NR * NQ, nb);
            for (int k = 0; k < K; k++) dw[j][q][k] = zero;
        }
    ra = zldi_f64(A->in_r_active + b0, 1, nb);
    rl = zldi_f64(A->in_r_left + b0, 1, nb);

    for (int64_t tt = 0; tt < T; tt++) {
        /* per-trial inputs of the nb agents (stride T * n between agents) */
        ZFM m;
        {
            int64_t tmp[ZFW];
            for (int l = 0; l < ZFW; l++) tmp[l] = A->mask[(b0 + (l < nb ? l : 0)) * T + tt] ? -1 : 0;
            memcpy(&m, tmp, sizeof m);
        }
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
        ZFV csv[ZL_MAX_CS], usif[ZL_MAX_R];
        for (int i = 0; i < NCS; i++) csv[i] = FLD(A->cs + (b0 * T + tt) * NCS + i, T * NCS, nb);
        for (int j = 0; j < NR; j++) usif[j] = FLD(A->us_if + (b0 * T + tt) * NR + j, T * NR, nb);
        ZFM chosen = izero;
        ZFV uu = zero;
        if (A->simulate)
            uu = FLD(A->u + b0 * T + tt, T, nb);
        else
            chosen = zldi_f64(A->choice + b0 * T + tt, T, nb);

        /* the state before the trial, kept for the agents whose trial is padding (saved only
         * where some lane of the group is padding: the usual case is a full group) */
        const int all_valid = zf_all(m);
        ZFV s_tcs[ZL_MAX_CS], s_tr[ZL_MAX_R], s_vx[ZL_MAX_CS + ZL_MAX_R], s_w[ZL_MAX_R][ZL_MAX_CS + 2];
        ZFV s_dtcs[ZL_MAX_CS][ZF_MAX_K], s_dtr[ZL_MAX_R][ZF_MAX_K];
        ZFV s_dvx[ZL_MAX_CS + ZL_MAX_R][ZF_MAX_K], s_dw[ZL_MAX_R][ZL_MAX_CS + 2][ZF_MAX_K];
        ZFV s_tus = tus, s_dtus[ZF_MAX_K];
        const ZFM s_ra = ra, s_rl = rl;
        if (!all_valid) {
            for (int i = 0; i < NCS; i++) {
                s_tcs[i] = tcs[i];
                for (int k = 0; k < K; k++) s_dtcs[i][k] = dtcs[i][k];
            }
            for (int k = 0; k < K; k++) s_dtus[k] = dtus[k];
            for (int j = 0; j < NR; j++) {
                s_tr[j] = tr[j];
                for (int k = 0; k < K; k++) s_dtr[j][k] = dtr[j][k];
            }
            for (int s = 0; s < NV; s++) {
                s_vx[s] = vx[s];
                for (int k = 0; k < K; k++) s_dvx[s][k] = dvx[s][k];
            }
            for (int j = 0; j < NR; j++)
                for (int q = 0; q < NQ; q++) {
                    s_w[j][q] = w[j][q];
                    for (int k = 0; k < K; k++) s_dw[j][q][k] = dw[j][q][k];
                }
        }

        if (A->trace_reset_move) { /* move.py: reset_traces() at step 0 (keep = 0) */
            for (int i = 0; i < NCS; i++) {
                tcs[i] = tcs[i] * zero;
                for (int k = 0; k < K; k++) dtcs[i][k] = zero;
            }
            tus = tus * zero;
            for (int k = 0; k < K; k++) dtus[k] = zero;
            for (int j = 0; j < NR; j++) {
                tr[j] = tr[j] * zero;
                for (int k = 0; k < K; k++) dtr[j][k] = zero;
            }
            ra = iminus1;
            rl = izero;
        }

        ZFM responded = izero, rstep = iminus1, us_start = izero + S, choice = izero;
        ZFV usv = zero, lpt = zero, marg = zero + INFINITY;
        ZFV sc[ZF_MAX_K + 2], ystar[ZL_MAX_R];
        for (int k = 0; k < KS; k++) sc[k] = zero;
        for (int j = 0; j < NR; j++) ystar[j] = zero;

        for (int t = 0; t < S; t++) {
            const int in_cs = t < cs_steps;
            const ZFM in_us = (us_start <= t) & (us_start + us_steps > t);
            const ZFV us_t = FSEL(in_us, usv, zero);
            const ZFM executing = rl > 0;
            const ZFM raj = FSELI(ra < 0, izero, ra);
            const ZFM us_on = us_t > zero;

            /* Eqs. 1-2: stimulus traces, and their tangents */
            const ZFV tus1 = FSEL(us_on, tus * one_m_eps + eps * us_t, tus * one_m_beta);
            ZFV dtus1[ZF_MAX_K];
            for (int k = 0; k < K; k++)
                dtus1[k] = FSEL(us_on, dtus[k] * one_m_eps + (us_t - tus) * u_eps[k],
                                dtus[k] * one_m_beta - tus * u_beta[k]);
            ZFV tcs1[ZL_MAX_CS], tr1[ZL_MAX_R], rex[ZL_MAX_R];
            ZFV dtcs1[ZL_MAX_CS][ZF_MAX_K], dtr1[ZL_MAX_R][ZF_MAX_K];
            for (int i = 0; i < NCS; i++) {
                const ZFV c = in_cs ? csv[i] : zero;
                const ZFM on = c > zero;
                tcs1[i] = FSEL(on, tcs[i] * one_m_eps + eps * c, tcs[i] * one_m_beta);
                for (int k = 0; k < K; k++)
                    dtcs1[i][k] = FSEL(on, dtcs[i][k] * one_m_eps + (c - tcs[i]) * u_eps[k],
                                       dtcs[i][k] * one_m_beta - tcs[i] * u_beta[k]);
            }
            /* Eq. 3 */
            for (int j = 0; j < NR; j++) {
                rex[j] = FSEL(executing & (raj == j), one, zero);
                tr1[j] = tr[j] * one_m_beta + eps * (one - tr[j]) * rex[j];
                for (int k = 0; k < K; k++)
                    dtr1[j][k] = dtr[j][k] * one_m_beta - tr[j] * u_beta[k]
                                 + ((one - tr[j]) * u_eps[k] - eps * dtr[j][k]) * rex[j];
            }

            /* Eq. 7 and Eq. 4: x = v_us T_US + sum V_s T_s; dv = 2 s (1 - s) d(kappa VX) */
            ZFV acc = zero, dx[ZF_MAX_K];
            for (int k = 0; k < K; k++) dx[k] = vus * dtus1[k] + tus1 * u_vus[k];
            for (int s = 0; s < NV; s++) {
                const ZFV e = FEXP(nkappa * vx[s]);
                const ZFV v = two / (one + e) - one;
                const ZFV sg = one / (one + e);
                const ZFV dvdz = two * sg * (one - sg);
                const ZFV ts = s < NCS ? tcs1[s] : tr1[s - NCS];
                acc = acc + v * ts;
                for (int k = 0; k < K; k++) {
                    const ZFV dts = s < NCS ? dtcs1[s][k] : dtr1[s - NCS][k];
                    const ZFV dv = dvdz * (kappa * dvx[s][k] + vx[s] * u_kappa[k]);
                    dx[k] = dx[k] + dv * ts + v * dts;
                }
            }
            const ZFV x = vus * tus1 + acc;
            /* Eq. 5: p = xi g, g = 1 / (1 + exp(-nu (x - sigma))) */
            const ZFV xs = x - sigma;
            const ZFV en = FEXP(nnu * xs);
            const ZFV p = xi / (one + en);
            const ZFV g = one / (one + en);
            const ZFV dpdx = xi * nu * g * (one - g);
            ZFV dp[ZF_MAX_K];
            for (int k = 0; k < K; k++)
                dp[k] = g * u_xi[k] + dpdx * (dx[k] - u_sigma[k]) + xi * g * (one - g) * xs * u_nu[k];
            /* Eq. 6, VX clipped to +-vx_max (a clipped VX follows its bound) */
            const ZFV eta = FSEL(us_on, eta_i, eta_d);
            const ZFV dus = us_t - x;
            for (int s = 0; s < NV; s++) {
                const ZFV ts = s < NCS ? tcs1[s] : tr1[s - NCS];
                ZFV v = vx[s] + eta * ts * dus;
                const ZFM hi = v > vmax, lo = FSEL(hi, vmax, v) < nvmax;
                v = FSEL(hi, vmax, v);
                vx[s] = FSEL(v < nvmax, nvmax, v);
                for (int k = 0; k < K; k++) {
                    const ZFV dts = s < NCS ? dtcs1[s][k] : dtr1[s - NCS][k];
                    const ZFV deta = FSEL(us_on, zero + u_etai[k], zero + u_etad[k]);
                    ZFV d = dvx[s][k] + (deta * ts + eta * dts) * dus - eta * ts * dx[k];
                    d = FSEL(hi, zero + u_vmax[k], d);
                    dvx[s][k] = FSEL(lo, zero - u_vmax[k], d);
                }
            }

            /* Eq. 8 with W(n-1), Q = [P, T_US, T_CS...], no noise (teacher forcing) */
            ZFV qv[ZL_MAX_CS + 2], dq[ZL_MAX_CS + 2][ZF_MAX_K];
            qv[0] = p;
            qv[1] = tus1;
            for (int k = 0; k < K; k++) {
                dq[0][k] = dp[k];
                dq[1][k] = dtus1[k];
            }
            for (int i = 0; i < NCS; i++) {
                qv[2 + i] = tcs1[i];
                for (int k = 0; k < K; k++) dq[2 + i][k] = dtcs1[i][k];
            }
            ZFV y[ZL_MAX_R], dy[ZL_MAX_R][ZF_MAX_K];
            ZFM crossed = izero;
            ZFV ymax = zero - INFINITY;
            for (int j = 0; j < NR; j++) {
                ZFV a = zero;
                for (int q = 0; q < NQ; q++) a = a + w[j][q] * qv[q];
                y[j] = a + zero;
                crossed |= y[j] > mu;
                ymax = FSEL(y[j] > ymax, y[j], ymax);
                for (int k = 0; k < K; k++) {
                    ZFV d = zero;
                    for (int q = 0; q < NQ; q++) d = d + dw[j][q][k] * qv[q] + w[j][q] * dq[q][k];
                    dy[j][k] = d;
                }
            }

            /* §3.3: the trigger; the subject's response (or, simulating, the drawn one) */
            const ZFM freeb = ~executing & (in_cs ? ~responded : izero);
            const ZFM force = (t == cs_steps - 1) ? ~responded : izero;
            const ZFM trig = (crossed | force) & freeb;
            {
                const ZFV gap = zf_abs(ymax - mu);
                marg = FSEL(freeb & (gap < marg), gap, marg);
            }
            if (zf_any(trig)) {
                /* choice rule at t*: z = Y / temperature; log softmax; lapse mixture */
                ZFV z[ZL_MAX_R], zmax = zero - INFINITY;
                for (int j = 0; j < NR; j++) {
                    z[j] = y[j] / temp;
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
                    const ZFV lap_n = lapse / (double)NR;
                    ZFV cum = zero;
                    ZFM cnt = izero;
                    for (int j = 0; j < NR; j++) {
                        cum = cum + ((one - lapse) * pi[j] + lap_n);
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
                ZFV logP = logpi, wgt = one; /* wgt = d logP / d log pi_c */
                ZFV dlap = zero;
                if (A->has_lapse) {
                    const ZFV P = (one - lapse) * pic + lapse / (double)NR;
                    const ZFV a1 = zf_log1p(-lapse) + logpi, a2 = zf_log(lapse) - log((double)NR);
                    const ZFV mx = FSEL(a1 > a2, a1, a2), mn = FSEL(a1 > a2, a2, a1);
                    logP = mx + zf_log1p(FEXP(mn - mx));
                    wgt = (one - lapse) * pic / P;
                    dlap = (one / (double)NR - pic) / P;
                }
                /* d log pi_c = sum_j (delta_cj - pi_j) dz_j, dz_j = dY_j / temp - Y_j dtemp / temp^2 */
                ZFV dtemp = zero;
                ZFV dk[ZF_MAX_K];
                for (int k = 0; k < K; k++) dk[k] = zero;
                for (int j = 0; j < NR; j++) {
                    const ZFV coefj = FSEL(c == j, one, zero) - pi[j];
                    dtemp = dtemp - coefj * z[j] / temp;
                    for (int k = 0; k < K; k++) dk[k] = dk[k] + coefj * dy[j][k] / temp;
                }
                lpt = FSEL(trig, logP, lpt);
                for (int k = 0; k < K; k++) sc[k] = FSEL(trig, wgt * dk[k], sc[k]);
                sc[K] = FSEL(trig, wgt * dtemp, sc[K]);
                sc[K + 1] = FSEL(trig, dlap, sc[K + 1]);
                for (int j = 0; j < NR; j++) ystar[j] = FSEL(trig, y[j], ystar[j]);
                choice = FSELI(trig, c, choice);
                rstep = FSELI(trig, izero + t, rstep);
                ZFV uv = usif[0];
                for (int j = 1; j < NR; j++) uv = FSEL(c == j, usif[j], uv);
                usv = FSEL(trig, uv, usv);
                us_start = FSELI(trig, izero + (t + 1 + resp_steps), us_start);
                responded = responded | trig;
            }
            ZFM rl1 = FSELI(executing, rl - 1, rl);
            rl1 = FSELI(trig, izero + resp_steps, rl1);
            ra = FSELI(trig, choice, FSELI(rl1 > 0, ra, iminus1));
            rl = rl1;

            /* Eq. 9, relaxed: coefficient through sigmoid((P - Omega) / T) (or the step),
             * mean-field pick: every neuron moves 1/n_r of the way to its updated weights */
            ZFV coef, dcoef[ZF_MAX_K];
            if (otemp > 0) {
                const ZFV above = one / (one + FEXP(-((p - omega) / otemp)));
                coef = lam_b * (one - above) + lam_a * above;
                const ZFV dab = above * (one - above) / otemp;
                for (int k = 0; k < K; k++)
                    dcoef[k] = (one - above) * (s_lb * u_lp[k]) + above * (s_la * u_ln[k])
                               + (lam_a - lam_b) * dab * (dp[k] - u_omega[k]);
            } else {
                const ZFM below = p < omega;
                coef = FSEL(below, lam_b, lam_a);
                for (int k = 0; k < K; k++)
                    dcoef[k] = FSEL(below, zero + s_lb * u_lp[k], zero + s_la * u_ln[k]);
            }
            const ZFV gain = phi * coef;
            for (int j = 0; j < NR; j++) {
                const ZFV gt = gain * tr1[j];
                ZFV dgt[ZF_MAX_K];
                for (int k = 0; k < K; k++)
                    dgt[k] = (coef * u_phi[k] + phi * dcoef[k]) * tr1[j] + gain * dtr1[j][k];
                for (int q = 0; q < NQ; q++) {
                    ZFV wu = psi * w[j][q] + gt * qv[q];
                    ZFM hi = izero, lo = izero;
                    if (clip) {
                        hi = wu > wmax;
                        wu = FSEL(hi, wmax, wu);
                        lo = wu < nwmax;
                        wu = FSEL(lo, nwmax, wu);
                    }
                    for (int k = 0; k < K; k++) {
                        ZFV d = w[j][q] * u_psi[k] + psi * dw[j][q][k] + dgt[k] * qv[q]
                                + gt * dq[q][k];
                        if (clip) {
                            d = FSEL(hi, zero + u_wmax[k], d);
                            d = FSEL(lo, zero - u_wmax[k], d);
                        }
                        dw[j][q][k] = dw[j][q][k] + (d - dw[j][q][k]) / (double)NR;
                    }
                    w[j][q] = w[j][q] + (wu - w[j][q]) / (double)NR;
                }
            }

            tus = tus1;
            for (int k = 0; k < K; k++) dtus[k] = dtus1[k];
            for (int i = 0; i < NCS; i++) {
                tcs[i] = tcs1[i];
                for (int k = 0; k < K; k++) dtcs[i][k] = dtcs1[i][k];
            }
            for (int j = 0; j < NR; j++) {
                tr[j] = tr1[j];
                for (int k = 0; k < K; k++) dtr[j][k] = dtr1[j][k];
            }
        }

        /* padding trials: the state before the trial */
        if (!all_valid) {
            for (int i = 0; i < NCS; i++) {
                tcs[i] = FSEL(m, tcs[i], s_tcs[i]);
                for (int k = 0; k < K; k++) dtcs[i][k] = FSEL(m, dtcs[i][k], s_dtcs[i][k]);
            }
            tus = FSEL(m, tus, s_tus);
            for (int k = 0; k < K; k++) dtus[k] = FSEL(m, dtus[k], s_dtus[k]);
            for (int j = 0; j < NR; j++) {
                tr[j] = FSEL(m, tr[j], s_tr[j]);
                for (int k = 0; k < K; k++) dtr[j][k] = FSEL(m, dtr[j][k], s_dtr[j][k]);
            }
            for (int s = 0; s < NV; s++) {
                vx[s] = FSEL(m, vx[s], s_vx[s]);
                for (int k = 0; k < K; k++) dvx[s][k] = FSEL(m, dvx[s][k], s_dvx[s][k]);
            }
            for (int j = 0; j < NR; j++)
                for (int q = 0; q < NQ; q++) {
                    w[j][q] = FSEL(m, w[j][q], s_w[j][q]);
                    for (int k = 0; k < K; k++) dw[j][q][k] = FSEL(m, dw[j][q][k], s_dw[j][q][k]);
                }
        }
        ra = FSELI(m, ra, s_ra);
        rl = FSELI(m, rl, s_rl);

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
        }
    }

    if (A->out_w) { /* the final state */
        for (int i = 0; i < NCS; i++) zst_f64(A->out_t_cs + b0 * NCS + i, NCS, nb, tcs[i], NULL);
        zst_f64(A->out_t_us + b0, 1, nb, tus, NULL);
        for (int j = 0; j < NR; j++) zst_f64(A->out_t_r + b0 * NR + j, NR, nb, tr[j], NULL);
        for (int s = 0; s < NV; s++) zst_f64(A->out_vx + b0 * NV + s, NV, nb, vx[s], NULL);
        for (int j = 0; j < NR; j++)
            for (int q = 0; q < NQ; q++)
                zst_f64(A->out_w + (b0 * NR + j) * NQ + q, NR * NQ, nb, w[j][q], NULL);
        zsti_f64(A->out_r_active + b0, nb, ra, NULL);
        zsti_f64(A->out_r_left + b0, nb, rl, NULL);
    }
}

static void zf_group_gen(const zf_args *A, int64_t b0, int nb)
{
    zf_group(A, b0, nb, (int)A->n_cs, (int)A->n_r, (int)A->K);
}
/* the hBayesDM bandit shape (task CS + CX, two arms) with the usual numbers of fitted parameters */
#define ZF_SPEC(K_)                                                        \
    static void zf_group_2_2_##K_(const zf_args *A, int64_t b0, int nb)   \
    {                                                                      \
        zf_group(A, b0, nb, 2, 2, K_);                                     \
    }
ZF_SPEC(0)
ZF_SPEC(1)
ZF_SPEC(2)
ZF_SPEC(3)
ZF_SPEC(4)
ZF_SPEC(5)
ZF_SPEC(6)
#undef ZF_SPEC

typedef void (*zf_group_fn)(const zf_args *, int64_t, int);

static zf_group_fn zf_pick(const zf_args *A)
{
    static const zf_group_fn two_two[] = {zf_group_2_2_0, zf_group_2_2_1, zf_group_2_2_2,
                                          zf_group_2_2_3, zf_group_2_2_4, zf_group_2_2_5,
                                          zf_group_2_2_6};
    if (A->n_cs == 2 && A->n_r == 2 && A->K >= 0 && A->K <= 6) return two_two[A->K];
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
        if (A->tan_rows[k] < 0 || A->tan_rows[k] >= ZP_COUNT) return 3;
    if (A->simulate && !A->u) return 4;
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
