"""Damped Gauss-Newton (BHHH) fitting of ZL on the per-trial scores of the compiled kernel.

One kernel pass returns every trial's log-probability and its score s_t = d log p_t / dθ
(forward-mode tangents, :func:`zltorch.fit.models.zl.fused.fused_scores`). The outer product of
the scores, H = Σ_t s_t s_tᵀ (Berndt, Hall, Hall & Hausman 1974), estimates the information
matrix of a subject's likelihood from that same pass, so a Levenberg-Marquardt step
θ ← θ + (H + shift·I)⁻¹ Σ_t s_t costs one pass, where Adam needs one pass for a much smaller
step. :func:`zltorch.fit.inference.newton.newton_minimize` runs the steps: each (mask, start,
subject) accepts or rejects its own step, adapts its own damping and leaves the batch when it has
converged, so late iterations only run the agents still moving.

Why not the exact Hessian: central differences of the fused gradient cost 2k more passes per
iteration (k = 4: nine passes for one step), and the ZL likelihood is only piecewise smooth (the
decision step and the clips jump), so the curvature of one point says little beyond its piece;
BHHH is positive semi-definite everywhere and LM's damping takes care of the rest.
"""

from __future__ import annotations

from typing import Optional

import torch

from ...data.choices import ChoiceData
from .fused import fused_scores
from .spec import CHOICE_RULES, ZLChoiceSpec, theta_to_values

__all__ = ["score_fgh"]


def score_fgh(data: ChoiceData, spec: ZLChoiceSpec, agent_subject: torch.Tensor,
              agent_mask: torch.Tensor, firing_steps: Optional[torch.Tensor] = None):
    """``fgh(theta (n, k), rows (n,)) -> (f, g, H)`` for ``newton_minimize``: the negative
    log-likelihood f (n,) of agents ``rows`` (agent b plays subject ``agent_subject[b]`` on the
    trials of ``agent_mask[b]``), its gradient g (n, k) in θ and the BHHH matrix H (n, k, k),
    all from one kernel pass, for the model ``spec``."""
    names, choice_rule = spec.names, spec.choice_rule
    # the network's parameters carry kernel tangents; the rule's parameter and the lapse are the
    # score's columns K and K + 1
    net = tuple(n for n in names if n not in CHOICE_RULES.values() and n != "lapse")
    K = len(net)
    cols = [K if n in CHOICE_RULES.values() else K + 1 if n == "lapse" else net.index(n)
            for n in names]

    def fgh(theta: torch.Tensor, rows: torch.Tensor):
        th = theta.detach().to(torch.float64).requires_grad_(True)
        values = theta_to_values(th, names)
        # every value is a function of its own θ only: one backward gives the diagonal Jacobian
        (dv,) = torch.autograd.grad(sum(v.sum() for v in values.values()), th)
        params, rule_param, lapse = spec.network({n: v.detach() for n, v in values.items()})
        res = fused_scores(params, rule_param, data, agent_subject[rows], lapse=lapse,
                           mapping=spec.mapping, relax=spec.relax, names=net, rule=choice_rule,
                           firing_steps=firing_steps)
        mask = agent_mask[rows].to(torch.float64)
        score = res.score[:, :, cols] * dv[:, None, :] * mask[:, :, None]     # (n, T, k)
        f = -(res.logp * mask).sum(dim=1)
        g = -score.sum(dim=1)
        H = torch.einsum("ntk,ntl->nkl", score, score)
        return f, g, H

    return fgh
