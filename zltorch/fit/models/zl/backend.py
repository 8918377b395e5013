"""The two paths of the ZL choice likelihood: the choice between the compiled kernel and the torch
reference, and the torch reference's move of one trial (teacher forcing, the softmax rule on
Y(t*)); used by zltorch.fit.models.zl.likelihood (the likelihood, the fit, the simulation).
"""

from __future__ import annotations

import warnings
from typing import Optional

import torch

from zltorch.network import Relaxation
from zltorch.network_move import MoveRandom, run_move
from zltorch.params import ZLParams

from ...data.choices import ChoiceData
from .fused import fused_unsupported
from .rule import lapse_mix
from .spec import TaskMapping

__all__ = ["BACKENDS", "choose_backend", "choice_logprobs", "torch_trial_move"]


def _teacher_rand(params: ZLParams, B: int, n_r: int, choice: torch.Tensor, dtype) -> MoveRandom:
    return MoveRandom(noise=torch.zeros(params.move_steps, B, n_r, dtype=dtype),
                      pick=torch.zeros(params.move_steps, B, dtype=torch.long),
                      random_move=torch.ones(B, dtype=torch.bool), random_response=choice)


def choice_logprobs(y_star: torch.Tensor, temperature: torch.Tensor,
                     lapse: Optional[torch.Tensor]) -> torch.Tensor:
    logp = torch.log_softmax(y_star / temperature[:, None], dim=1)
    return lapse_mix(logp, None if lapse is None else lapse[:, None], y_star.shape[1])


def torch_trial_move(params, state, cs, us_scalar, choice, mapping, relax, n_r):
    """One teacher-forced move on the torch path: (MoveResult, Y at the decision step (B, n_r))."""
    B = state.batch_size
    dt = state.t_us.dtype
    rand = _teacher_rand(params, B, n_r, choice, dt)
    us_if = us_scalar[:, None].expand(B, n_r)
    res = run_move(params, state, cs, us_if, aversive=mapping.aversive, rand=rand,
                   backend="torch", record=True, relax=relax)
    t_star = res.response_step
    if bool((t_star < 0).any()):  # only possible with no_response="wasted"
        raise ValueError("a move passed with no response (no_response='wasted'); the choice "
                         "likelihood needs no_response='random'")
    y_star = res.y[t_star, torch.arange(B)]  # (B, n_r)
    return res, y_star


BACKENDS = ("auto", "fused", "torch")
_warned: set = set()


def choose_backend(backend: str, params: ZLParams, data: ChoiceData, mapping: TaskMapping,
                   relax: Optional[Relaxation], tensors, rule: str = "softmax") -> str:
    """"fused" where the kernel can compute this likelihood, else "torch" ("auto": with one
    warning naming the reason, unless the kernel is simply not built; "fused": a ValueError)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: {backend!r}; expected one of {BACKENDS}")
    if backend == "torch":
        return "torch"
    why = fused_unsupported(params, data, mapping, relax, tensors, rule)
    if why is None:
        return "fused"
    if backend == "fused":
        raise ValueError(f"the fused likelihood cannot run: {why}; use backend='torch'")
    if why not in _warned and "not available" not in why:
        _warned.add(why)
        warnings.warn(f"zltorch: the choice likelihood runs on the torch path ({why}); "
                      f"same numbers, about 100-1000x slower", RuntimeWarning, stacklevel=3)
    return "torch"
