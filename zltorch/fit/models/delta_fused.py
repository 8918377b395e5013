"""The delta-rule models' (rw, rw2) summed log-likelihood on the compiled kernel
(``zltorch/kernels/delta_fit.c``), differentiable: a ``torch.autograd.Function`` whose backward
is the kernel's forward-mode gradient (Eqs. RW1-RW2 of the kernel's header), for C x S agents in
one call. The hierarchical NUTS and SVI potentials use it (zltorch.fit.inference.bayes); the
torch likelihood (:meth:`ChoiceModel.trial_logp`, and the loop-free Eq. B1 of
zltorch.fit.inference.bayes.loglik) is the reference it is tested against (tests/test_bayes.py).
"""

from __future__ import annotations

from typing import Mapping, Optional

import torch

from ...kernels.delta_kernel import (
    MAX_CUES,
    MAX_RATES,
    MAX_RESPONSES,
    delta_kernel_available,
    delta_pass,
)
from ..data.choices import ChoiceData
from .delta_rule import RW, RW2, ChoiceModel

__all__ = ["DeltaLikelihood", "fused_delta_available"]

#: the rates of each model in the kernel's order, and how a trial picks its rate
_RATES = {RW: ("alpha",), RW2: ("alpha_win", "alpha_loss")}


def fused_delta_available(model: ChoiceModel, data: ChoiceData) -> bool:
    """Whether :class:`DeltaLikelihood` serves this model and data (rw / rw2, the kernel built,
    the data within its tables)."""
    return (type(model) in _RATES and data.n_cues <= MAX_CUES
            and data.n_responses <= MAX_RESPONSES and len(_RATES[type(model)]) <= MAX_RATES
            and delta_kernel_available())


class _KernelLoglik(torch.autograd.Function):
    @staticmethod
    def forward(ctx, rates, beta, like):
        ll, grad = like.run(rates.detach(), beta.detach())
        ctx.save_for_backward(grad)
        return ll

    @staticmethod
    def backward(ctx, g):
        (grad,) = ctx.saved_tensors
        full = g[:, None] * grad
        return full[:, :-1], full[:, -1], None


class DeltaLikelihood:
    """The summed log-likelihood per agent of rw / rw2 for values {name: (C, S)} (C copies of the
    S subjects, agent c * S + s): ``like(values) -> (C, S)``, differentiable in the values.
    weight: what each trial counts for, (S, T) or (C, S, T) (default: every real trial once);
    padding never counts and never updates."""

    def __init__(self, model: ChoiceModel, data: ChoiceData,
                 weight: Optional[torch.Tensor] = None):
        if not fused_delta_available(model, data):
            raise ValueError(f"the delta-rule kernel does not serve model {model.name!r} on "
                             f"this data (rw / rw2, at most {MAX_CUES} cues and "
                             f"{MAX_RESPONSES} responses, a C compiler)")
        self.model, self.data = model, data
        self.rate_names = _RATES[type(model)]
        f64, i64 = torch.float64, torch.int64
        outc = data.outcomes.to(f64)
        rate_index = (torch.where(outc > 0, 0, 1) if type(model) is RW2
                      else torch.zeros_like(data.responses))
        self.per_subject = {
            "cues": data.cues.to(i64).contiguous(),
            "responses": data.responses.to(i64).clamp(min=0).contiguous(),
            "rate_index": rate_index.to(i64).contiguous(),
            "outcomes": outc.contiguous(),
            "valid": data.mask.to(f64).contiguous()}
        self.weight = data.mask.to(f64) if weight is None else weight.to(f64) * data.mask.to(f64)
        self._by_copies: dict = {}

    def _agents(self, C: int) -> dict:
        """The agents' subjects and trial weights of C copies (built once per C)."""
        if C not in self._by_copies:
            S, T = self.data.responses.shape
            self._by_copies[C] = {
                "agent_subject": torch.arange(S).repeat(C),
                "weight": self.weight.expand(C, S, T).reshape(C * S, T).contiguous()}
        return self._by_copies[C]

    def run(self, rates: torch.Tensor, beta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(ll (B,), gradient (B, R + 1) in (rates..., beta)) for rates (B, R), beta (B,)."""
        B, R = rates.shape
        S, T = self.data.responses.shape
        ll = torch.empty(B, dtype=torch.float64)
        grad = torch.empty(B, R + 1, dtype=torch.float64)
        delta_pass((B, T, self.data.n_cues, self.data.n_responses, R),
                   {"rates": rates.to(torch.float64).contiguous(),
                    "beta": beta.to(torch.float64).contiguous(),
                    "ll": ll, "grad": grad, **self.per_subject, **self._agents(B // S)})
        return ll, grad

    def summed_and_grad(self, values: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """(the log-likelihood summed over every agent, {name: (C, S) its gradient}), no graph."""
        beta = values["beta"]
        C, S = beta.shape
        rates = torch.stack([values[n].reshape(C * S) for n in self.rate_names], dim=1)
        ll, grad = self.run(rates.detach(), beta.detach().reshape(C * S))
        grads = {n: grad[:, i].reshape(C, S) for i, n in enumerate(self.rate_names)}
        grads["beta"] = grad[:, -1].reshape(C, S)
        return ll.sum(), grads

    def __call__(self, values: Mapping[str, torch.Tensor]) -> torch.Tensor:
        beta = values["beta"]
        C, S = beta.shape
        rates = torch.stack([values[n].reshape(C * S) for n in self.rate_names], dim=1)
        return _KernelLoglik.apply(rates, beta.reshape(C * S), self).reshape(C, S)
