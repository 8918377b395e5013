/* The delta-rule models' (rw, rw2) log-likelihood and its gradient in the natural parameters,
 * every trial of B agents in one call: the likelihood of the hierarchical NUTS potential
 * (zltorch.fit.models.delta_fused wraps it in a torch.autograd.Function).
 *
 * Forward-mode sensitivities through the trial loop, as zltorch/fit/models/closed_form.py
 * (the numpy pass with the Hessian, which this kernel does not compute). For agent b with rates
 * r (R of them) and inverse temperature beta, on a trial with cue c, response a, outcome o and
 * rate index k, q = Q(c, .), dq = dQ(c, .)/dr:
 *
 *   (RW1)  log p_a = beta q_a - log sum_j exp(beta q_j)
 *          d log p_a / d beta = q_a - E_p[q],   d log p_a / d r = beta (dq_a - E_p[dq])
 *   (RW2)  Q(c, a) <- Q(c, a) + r_k (o - Q(c, a))
 *          dQ(c, a)/dr_i <- (1 - r_k) dQ(c, a)/dr_i + [i = k] (o - Q(c, a))   (the old Q)
 *
 * A trial with valid = 0 (padding) neither counts nor updates; weight (0 or 1, or any real) is
 * what the trial's log p counts for (held-out or K-fold trials: 0, yet they update).
 */
#include <math.h>
#include <stdint.h>

#define DF_ABI_VERSION 1
#define DF_MAX_CUES 8
#define DF_MAX_RESP 4
#define DF_MAX_RATES 4

int64_t df_abi_version(void) { return DF_ABI_VERSION; }
int64_t df_max_cues(void) { return DF_MAX_CUES; }
int64_t df_max_resp(void) { return DF_MAX_RESP; }
int64_t df_max_rates(void) { return DF_MAX_RATES; }

/* rates (B, R), beta (B,), agent_subject (B,) -> the subject s of agent b; per subject (S, T):
 * cues, responses, rate_index (int64), outcomes, valid (double); weight (B, T) double.
 * Outputs: ll (B,), grad (B, R + 1) (rates..., beta), trial_logp (B, T) or NULL.
 * Returns 0, or a negative code for sizes beyond the fixed tables. */
int64_t delta_fit_f64(int64_t B, int64_t T, int64_t n_cues, int64_t n_resp, int64_t R,
                      const double *rates, const double *beta, const int64_t *agent_subject,
                      const int64_t *cues, const int64_t *responses, const int64_t *rate_index,
                      const double *outcomes, const double *valid, const double *weight,
                      double *ll, double *grad, double *trial_logp)
{
    if (n_cues < 1 || n_cues > DF_MAX_CUES) return -1;
    if (n_resp < 1 || n_resp > DF_MAX_RESP) return -2;
    if (R < 1 || R > DF_MAX_RATES) return -3;
    for (int64_t b = 0; b < B; b++) {
        double Q[DF_MAX_CUES][DF_MAX_RESP] = {{0}};
        double dQ[DF_MAX_CUES][DF_MAX_RESP][DF_MAX_RATES] = {{{0}}};
        double L = 0.0, gb = 0.0, gr[DF_MAX_RATES] = {0};
        const double bt = beta[b];
        const double *rb = rates + b * R;
        const int64_t s = agent_subject[b];
        for (int64_t t = 0; t < T; t++) {
            const int64_t i = s * T + t;
            const double w = weight[b * T + t];
            if (valid[i] == 0.0) {
                if (trial_logp) trial_logp[b * T + t] = 0.0;
                continue;
            }
            const int64_t c = cues[i], a = responses[i], k = rate_index[i];
            const double *q = Q[c];
            double zmax = bt * q[0];
            for (int64_t j = 1; j < n_resp; j++) zmax = fmax(zmax, bt * q[j]);
            double e[DF_MAX_RESP], tot = 0.0;
            for (int64_t j = 0; j < n_resp; j++) { e[j] = exp(bt * q[j] - zmax); tot += e[j]; }
            const double logp = bt * q[a] - zmax - log(tot);                  /* RW1 */
            double eq = 0.0;
            for (int64_t j = 0; j < n_resp; j++) eq += e[j] / tot * q[j];
            if (trial_logp) trial_logp[b * T + t] = logp;
            if (w != 0.0) {
                L += w * logp;
                gb += w * (q[a] - eq);
                for (int64_t r = 0; r < R; r++) {
                    double edq = 0.0;
                    for (int64_t j = 0; j < n_resp; j++) edq += e[j] / tot * dQ[c][j][r];
                    gr[r] += w * bt * (dQ[c][a][r] - edq);
                }
            }
            const double alpha = rb[k], pe = outcomes[i] - Q[c][a];          /* RW2 */
            for (int64_t r = 0; r < R; r++)
                dQ[c][a][r] = (1.0 - alpha) * dQ[c][a][r] + (r == k ? pe : 0.0);
            Q[c][a] += alpha * pe;
        }
        ll[b] = L;
        for (int64_t r = 0; r < R; r++) grad[b * (R + 1) + r] = gr[r];
        grad[b * (R + 1) + R] = gb;
    }
    return 0;
}
