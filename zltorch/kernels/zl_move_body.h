/* Body of the fused ZL move kernel, included twice by zl_move.c: once with ZT = float / ZI =
 * int32_t (suffix f32) and once with ZT = double / ZI = int64_t (suffix f64).  See zl_move.c for
 * the argument layout, and zltorch/network_move.py (run_move_torch) with zltorch/network.py (zl_step) for
 * the reference semantics that this file reproduces operation by operation (same order of the
 * floating-point operations, no fused multiply-add).
 *
 * Vectorisation is explicit (GCC vector extensions): a "group" of ZW agents lives in one vector
 * per state variable (structure of arrays, agents in the lanes); its state stays in registers
 * (or L1) for the whole move: the time loop runs inside, over the 60 steps.  Groups are
 * independent, so any split of the groups over threads gives the same numbers.
 */

#define ZL_VEC_BYTES ZL_VBYTES
#include "zl_vec.h"

/* One group of nb <= ZW agents (global indices b0 .. b0+nb-1) through the whole move.
 * NCS, NR are compile-time constants in the specialised wrapper (inner loops unroll and the
 * state stays in registers) and run-time values (<= ZL_MAX_CS, ZL_MAX_R) in the generic one. */
static inline __attribute__((always_inline)) void ZLF(zl_group)(const zl_args *A, int64_t b0,
                                                                  int nb, const int NCS,
                                                                  const int NR)
{
    const int64_t B = A->B;
    const int S = (int)A->S, cs_steps = (int)A->cs_steps, resp_steps = (int)A->resp_steps;
    const int us_steps = (int)A->us_steps, explore_step = (int)A->explore_step;
    const int clip = (int)A->clip, aversive = (int)A->aversive;
    const int no_resp_random = (int)A->no_resp_random;
    const int NQ = 2 + NCS, NV = NCS + NR;
    const ZT *PP = (const ZT *)A->params;
#define PAR(i) LD(PP + (int64_t)(i) * B + b0, 1, nb)
    const ZV beta = PAR(ZP_BETA), eps = PAR(ZP_EPSILON), xi = PAR(ZP_XI), nu = PAR(ZP_NU);
    const ZV sigma = PAR(ZP_SIGMA), mu = PAR(ZP_MU), kappa = PAR(ZP_KAPPA);
    const ZV eta_i = PAR(ZP_ETA_I), eta_d = PAR(ZP_ETA_D), psi = PAR(ZP_PSI);
    const ZV omega = PAR(ZP_OMEGA), lp = PAR(ZP_LAMBDA_POS), ln = PAR(ZP_LAMBDA_NEG);
    const ZV vus = PAR(ZP_V_US), vmax = PAR(ZP_VX_MAX), wmax = PAR(ZP_W_MAX);
    const ZV phi = PAR(ZP_PHI), explore = PAR(ZP_EXPLORE_NOISE);
#undef PAR
    const ZV zero = (ZV){0};
    const ZV one = zero + (ZT)1, two = zero + (ZT)2;
    const ZV one_m_eps = one - eps, one_m_beta = one - beta;
    const ZV nkappa = -kappa, nnu = -nu, nvmax = -vmax, nwmax = -wmax;
    const ZM izero = (ZM){0}, iminus1 = izero - 1;

    ZV tcs[ZL_MAX_CS], tr[ZL_MAX_R], vx[ZL_MAX_CS + ZL_MAX_R], w[ZL_MAX_R][ZL_MAX_CS + 2];
    ZV csv[ZL_MAX_CS], usif[ZL_MAX_R];
    ZV tus;
    ZM ra, rl;

    const int64_t g0 = b0;
    /* ---- load (agent-major tensors -> lanes); trace reset at step 0 (move.py) ---- */
    {
        const ZT *in_tcs = (const ZT *)A->in_t_cs, *in_tr = (const ZT *)A->in_t_r;
        const ZT *in_vx = (const ZT *)A->in_vx, *in_w = (const ZT *)A->in_w;
        const ZT *g_cs = (const ZT *)A->cs, *g_usif = (const ZT *)A->us_if;
        /* reset_traces() multiplies the traces by keep = 0 (NaN / inf give NaN, as in torch) */
        const ZV keep = A->trace_reset_move ? zero : one;
        ZL_UNROLL
        for (int k = 0; k < NCS; k++) {
            tcs[k] = LD(in_tcs + g0 * NCS + k, NCS, nb) * keep;
            csv[k] = LD(g_cs + g0 * NCS + k, NCS, nb);
        }
        tus = LD((const ZT *)A->in_t_us + g0, 1, nb) * keep;
        ZL_UNROLL
        for (int j = 0; j < NR; j++) {
            tr[j] = LD(in_tr + g0 * NR + j, NR, nb) * keep;
            usif[j] = LD(g_usif + g0 * NR + j, NR, nb);
        }
        ZL_UNROLL
        for (int s = 0; s < NV; s++) vx[s] = LD(in_vx + g0 * NV + s, NV, nb);
        ZL_UNROLL
        for (int j = 0; j < NR; j++) {
            ZL_UNROLL
            for (int q = 0; q < NQ; q++) w[j][q] = LD(in_w + (g0 * NR + j) * NQ + q, NR * NQ, nb);
        }
        if (A->trace_reset_move) {
            ra = iminus1;
            rl = izero;
        } else {
            ra = LDI(A->in_r_active + g0, 1, nb);
            rl = LDI(A->in_r_left + g0, 1, nb);
        }
    }
    const ZM rresp = LDI(A->random_response + g0, 1, nb);
    const ZM ovr_forced = rresp;
    const ZM ovr_move = SELI(ZLF(zldb)(A->random_move + g0, 1, nb), rresp, iminus1);
    ZM responded = izero, response = iminus1, response_step = iminus1;
    ZM us_start = izero + S;
    ZV usv = zero;

    const ZT *g_noise = (const ZT *)A->noise;
    const int64_t *g_pick = A->pick;

    for (int t = 0; t < S; t++) {
        const int in_cs = t < cs_steps;
        const int explore_on = t >= explore_step;
        const int force_step = (t == cs_steps - 1) && no_resp_random;
        ZV nz[ZL_MAX_R];
        ZL_UNROLL
        for (int j = 0; j < NR; j++) nz[j] = LD(g_noise + ((int64_t)t * B + g0) * NR + j, NR, nb);
        const ZM pk = LDI(g_pick + (int64_t)t * B + g0, 1, nb);
        if (t + ZL_PREFETCH < S) { /* the per-step inputs are far apart in memory at large B */
            const char *np = (const char *)(g_noise + ((int64_t)(t + ZL_PREFETCH) * B + g0) * NR);
            const char *pp = (const char *)(g_pick + (int64_t)(t + ZL_PREFETCH) * B + g0);
            for (int o = 0; o < (int)(ZW * NR * sizeof(ZT)); o += 64) __builtin_prefetch(np + o);
            for (int o = 0; o < (int)(ZW * sizeof(int64_t)); o += 64) __builtin_prefetch(pp + o);
        }

        /* US of this step: us_if[response] in steps us_start .. us_start+us_steps-1 */
        const ZM in_us = (us_start <= t) & (us_start + us_steps > t);
        const ZV us_t = SEL(in_us, usv, zero);
        const ZM executing = rl > 0;
        const ZM raj = SELI(ra < 0, izero, ra);

        /* Eqs. 1-2: stimulus traces */
        const ZM us_on = us_t > zero;
        const ZV tus1 = SEL(us_on, tus * one_m_eps + eps * us_t, tus * one_m_beta);
        ZV tcs1[ZL_MAX_CS], tr1[ZL_MAX_R];
        ZL_UNROLL
        for (int k = 0; k < NCS; k++) {
            const ZV c = in_cs ? csv[k] : zero;
            tcs1[k] = SEL(c > zero, tcs[k] * one_m_eps + eps * c, tcs[k] * one_m_beta);
        }
        /* Eq. 3: response traces */
        ZL_UNROLL
        for (int j = 0; j < NR; j++) {
            const ZV rex = SEL(executing & (raj == j), one, zero);
            tr1[j] = tr[j] * one_m_beta + eps * (one - tr[j]) * rex;
        }

        /* Eq. 7 (V from VX of step n-1) and Eq. 4 */
        ZV acc = zero;
        ZL_UNROLL
        for (int k = 0; k < NCS; k++) {
            const ZV v = two / (one + ZLF(zexp)(nkappa * vx[k])) - one;
            acc = acc + v * tcs1[k];
        }
        ZL_UNROLL
        for (int j = 0; j < NR; j++) {
            const ZV v = two / (one + ZLF(zexp)(nkappa * vx[NCS + j])) - one;
            acc = acc + v * tr1[j];
        }
        const ZV x = vus * tus1 + acc;
        /* Eq. 5 */
        const ZV p = xi / (one + ZLF(zexp)(nnu * (x - sigma)));
        /* Eq. 6; VX bounded to +-vx_max (NaN propagates, as with torch.minimum / maximum) */
        const ZV eta = SEL(us_on, eta_i, eta_d);
        const ZV dus = us_t - x;
        ZL_UNROLL
        for (int k = 0; k < NCS; k++) {
            ZV v = vx[k] + eta * tcs1[k] * dus;
            v = SEL(v > vmax, vmax, v);
            vx[k] = SEL(v < nvmax, nvmax, v);
        }
        ZL_UNROLL
        for (int j = 0; j < NR; j++) {
            ZV v = vx[NCS + j] + eta * tr1[j] * dus;
            v = SEL(v > vmax, vmax, v);
            vx[NCS + j] = SEL(v < nvmax, nvmax, v);
        }

        /* Eq. 8 with W(n-1); Q = [P, T_US, T_CS...] */
        ZV q[ZL_MAX_CS + 2];
        q[0] = p;
        q[1] = tus1;
        ZL_UNROLL
        for (int k = 0; k < NCS; k++) q[2 + k] = tcs1[k];
        const ZV nl = explore_on ? SEL(responded, zero, explore) : zero;
        ZV y[ZL_MAX_R];
        ZM crossed = izero;
        ZL_UNROLL
        for (int j = 0; j < NR; j++) {
            ZV a = zero;
            ZL_UNROLL
            for (int k = 0; k < NQ; k++) a = a + w[j][k] * q[k];
            y[j] = a + nl * nz[j];
            crossed |= y[j] > mu;
        }

        /* §3.3 / §4.3: one response at a time, the largest Y_j (torch.argmax: first maximum,
         * NaN counts as the maximum); override and forced random response */
        const ZM can = in_cs ? ~responded : izero;
        const ZM freeb = ~executing & can;
        const ZM force = force_step ? ~responded : izero;
        const ZM trig = (crossed | force) & freeb;
        ZM choice = izero;
        ZV best = y[0];
        ZL_UNROLL
        for (int j = 1; j < NR; j++) {
            const ZM better = (y[j] > best) | ((y[j] != y[j]) & (best == best));
            choice = SELI(better, izero + j, choice);
            best = SEL(better, y[j], best);
        }
        const ZM ovr = SELI(force, ovr_forced, ovr_move);
        choice = SELI(ovr >= 0, ovr, choice);
        const ZM resp = SELI(trig, choice, iminus1);
        ZM rl1 = SELI(executing, rl - 1, rl);
        rl1 = SELI(trig, izero + resp_steps, rl1);
        ra = SELI(trig, choice, SELI(rl1 > 0, ra, iminus1));
        rl = rl1;

        /* Eq. 9: only the picked neuron; W_j = Psi W_j + phi Omega(P) Q T_Rj (new T_R) */
        const ZM below = p < omega;
        const ZV coef = aversive ? SEL(below, lp, -ln) : SEL(below, -lp, ln);
        ZM pkm[ZL_MAX_R];
        ZL_UNROLL
        for (int j = 0; j < NR; j++) pkm[j] = pk == j;
        ZV trp = tr1[0];
        ZL_UNROLL
        for (int j = 1; j < NR; j++) trp = SEL(pkm[j], tr1[j], trp);
        const ZV c9 = phi * coef * trp;
        ZL_UNROLL
        for (int k = 0; k < NQ; k++) {
            ZV wp = w[0][k];
            ZL_UNROLL
            for (int j = 1; j < NR; j++) wp = SEL(pkm[j], w[j][k], wp);
            ZV nw = psi * wp + c9 * q[k];
            if (clip) {
                nw = SEL(nw > wmax, wmax, nw);
                nw = SEL(nw < nwmax, nwmax, nw);
            }
            /* state.w + onehot * (new_row - state.w), as in zl_step */
            ZL_UNROLL
            for (int j = 0; j < NR; j++) w[j][k] = w[j][k] + SEL(pkm[j], one, zero) * (nw - w[j][k]);
        }

        tus = tus1;
        ZL_UNROLL
        for (int k = 0; k < NCS; k++) tcs[k] = tcs1[k];
        ZL_UNROLL
        for (int j = 0; j < NR; j++) tr[j] = tr1[j];

        /* move bookkeeping (run_move_torch) */
        const ZM isnew = resp >= 0;
        ZV uv = usif[0];
        ZL_UNROLL
        for (int j = 1; j < NR; j++) uv = SEL(resp == j, usif[j], uv);
        response = SELI(isnew, resp, response);
        response_step = SELI(isnew, izero + t, response_step);
        usv = SEL(isnew, uv, usv);
        us_start = SELI(isnew, izero + (t + 1 + resp_steps), us_start);
        responded = responded | isnew;
    }

    /* ---- store (lanes -> agent-major outputs); the state only where A->active (if set) ---- */
    {
        ZT *o_tcs = (ZT *)A->out_t_cs, *o_tr = (ZT *)A->out_t_r, *o_vx = (ZT *)A->out_vx;
        ZT *o_w = (ZT *)A->out_w;
        const uint8_t *act = A->active ? A->active + g0 : NULL;
        ZL_UNROLL
        for (int k = 0; k < NCS; k++) ST(o_tcs + g0 * NCS + k, NCS, nb, tcs[k], act);
        ST((ZT *)A->out_t_us + g0, 1, nb, tus, act);
        ZL_UNROLL
        for (int j = 0; j < NR; j++) ST(o_tr + g0 * NR + j, NR, nb, tr[j], act);
        ZL_UNROLL
        for (int s = 0; s < NV; s++) ST(o_vx + g0 * NV + s, NV, nb, vx[s], act);
        ZL_UNROLL
        for (int j = 0; j < NR; j++) {
            ZL_UNROLL
            for (int q = 0; q < NQ; q++) ST(o_w + (g0 * NR + j) * NQ + q, NR * NQ, nb, w[j][q], act);
        }
        ZLF(zsti)(A->out_r_active + g0, nb, ra, act);
        ZLF(zsti)(A->out_r_left + g0, nb, rl, act);
        ZLF(zsti)(A->out_response + g0, nb, response, NULL);
        ZLF(zsti)(A->out_response_step + g0, nb, response_step, NULL);
        const ZM usd = (usv > zero) & responded;
        ZI tmp[ZW];
        memcpy(tmp, &usd, sizeof usd);
        for (int l = 0; l < nb; l++) A->out_us[g0 + l] = tmp[l] != 0;
    }
}

static void ZLF(zl_group_4_3)(const zl_args *A, int64_t b0, int nb)
{
    ZLF(zl_group)(A, b0, nb, 4, 3);
}

static void ZLF(zl_group_6_3)(const zl_args *A, int64_t b0, int nb)
{
    ZLF(zl_group)(A, b0, nb, 6, 3);   /* zl and zl_raw agents in one batch (n_cs = 6) */
}

static void ZLF(zl_group_gen)(const zl_args *A, int64_t b0, int nb)
{
    ZLF(zl_group)(A, b0, nb, (int)A->n_cs, (int)A->n_r);
}

/* groups c0 .. c1-1 */
static void ZLF(zl_range)(const zl_args *A, int64_t c0, int64_t c1)
{
    const int spec = A->n_r != 3 ? 0 : A->n_cs == 4 ? 4 : A->n_cs == 6 ? 6 : 0;
    for (int64_t c = c0; c < c1; c++) {
        const int64_t b0 = c * ZW;
        const int64_t left = A->B - b0;
        const int nb = left < ZW ? (int)left : ZW;
        if (spec == 4)
            ZLF(zl_group_4_3)(A, b0, nb);
        else if (spec == 6)
            ZLF(zl_group_6_3)(A, b0, nb);
        else
            ZLF(zl_group_gen)(A, b0, nb);
    }
}

static int64_t ZLF(zl_group_width)(void) { return ZW; }

#include "zl_vec_end.h"
