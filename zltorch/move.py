"""One move of Table 2 for B agents, with the exploration of §4.3 (Gutnisky & Zanutto 2004).

"The operant model computes the whole cycle of sensor information, action taken, and reinforcement
obtained in 60 time steps. Sensor information is presented during the first 25 time steps, the
response has a duration of 5 time steps, and the reinforcement is presented for 10 time steps."

Timeline of one move (docs/model.md, readings R17-R20):

* step 0: if ``trace_reset == "move"``, every trace is cleared (the weights are kept);
* steps 0 .. cs_steps-1: the CSs are shown; a response may be triggered (Y_j > μ);
* from ``explore_noise_step`` on, while nothing has been executed, the noise level is
  ``explore_noise`` (§4.3 rule 1), else 0;
* a response triggered at step s is executed in steps s+1 .. s+response_steps;
* its outcome, the US intensity ``us_if[b, j]`` for the executed response j (0: no US), is given in
  steps s+response_steps+1 .. s+response_steps+us_steps ("right after the response ends");
* with probability ``random_prob`` (per agent, per move; §4.3 rule 2) the executed response is a
  uniformly random one instead of the network's choice, at the time the network triggers one;
* if nothing was triggered by the last CS step, a random response is forced there
  (``no_response = "random"``) or the move passes with no response (``"wasted"``, response -1).

All random numbers of a move are drawn up front (:class:`MoveRandom`), so that the pure-torch loop
and the fused kernel (``zltorch.kernels``) can be fed the same ones and compared exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from .network import Relaxation, StepRandom, ZLState, draw_step_random, zl_step
from .params import ZLParams

BACKENDS = ("auto", "torch", "fused")


@dataclass
class MoveRandom:
    """The random numbers of one move for B agents.

    noise (S, B, n_r) standard draws for Eq. 8; pick (S, B) the neuron Eq. 9 updates;
    random_move (B,) bool: this move's response is replaced by a random one; random_response (B,)
    long: the random response (also the one forced at the end of the CS window)."""

    noise: torch.Tensor
    pick: torch.Tensor
    random_move: torch.Tensor
    random_response: torch.Tensor


@dataclass
class MoveResult:
    """response (B,) long: executed response (-1: none, only with no_response="wasted");
    response_step (B,) long: step at which it was triggered (-1: none);
    us (B,) bool: whether a US was delivered; state: the ZLState after the move;
    p, y: (S, B) and (S, B, n_r) recordings when ``record=True``, else None."""

    response: torch.Tensor
    response_step: torch.Tensor
    us: torch.Tensor
    state: ZLState
    p: Optional[torch.Tensor] = None
    y: Optional[torch.Tensor] = None


def draw_move_random(params: ZLParams, batch: int, n_r: int, random_prob=0.0,
                     generator: Optional[torch.Generator] = None,
                     dtype: torch.dtype = torch.float32) -> MoveRandom:
    """Draw every random number of one move (see :class:`MoveRandom`)."""
    sr = draw_step_random(batch, n_r, params.noise_dist, generator, dtype, steps=params.move_steps)
    prob = torch.as_tensor(random_prob, dtype=torch.float64).expand(batch)
    u = torch.rand(batch, generator=generator, dtype=torch.float64)
    random_response = torch.randint(0, n_r, (batch,), generator=generator)
    return MoveRandom(noise=sr.noise, pick=sr.pick, random_move=u < prob,
                      random_response=random_response)


def _check_inputs(params: ZLParams, state: ZLState, cs: torch.Tensor, us_if: torch.Tensor,
                  rand: MoveRandom) -> None:
    B, n_cs, n_r = state.batch_size, state.n_cs, state.n_responses
    if cs.shape != (B, n_cs):
        raise ValueError(f"cs has shape {tuple(cs.shape)}; expected ({B}, {n_cs})")
    if us_if.shape != (B, n_r):
        raise ValueError(f"us_if has shape {tuple(us_if.shape)}; expected ({B}, {n_r}): the US "
                         f"intensity that each response would bring")
    if rand.noise.shape != (params.move_steps, B, n_r):
        raise ValueError(f"rand.noise has shape {tuple(rand.noise.shape)}; expected "
                         f"({params.move_steps}, {B}, {n_r})")


def run_move_torch(params: ZLParams, state: ZLState, cs: torch.Tensor, us_if: torch.Tensor,
                   rand: MoveRandom, aversive: bool = True, record: bool = False,
                   relax: Optional[Relaxation] = None) -> MoveResult:
    """The reference move: a Python loop over the 60 steps of :func:`zl_step`, batched over
    agents, differentiable through its continuous parts."""
    B = state.batch_size
    dt = state.t_us.dtype
    tp = params.as_tensors(B, dt)
    if params.trace_reset == "move":
        state = state.reset_traces()
    cs = cs.to(dt)
    us_if = us_if.to(dt)
    zeros_cs = torch.zeros_like(cs)
    no_us = torch.zeros(B, dtype=dt)
    responded = torch.zeros(B, dtype=torch.bool)
    response = torch.full((B,), -1, dtype=torch.long)
    response_step = torch.full((B,), -1, dtype=torch.long)
    us_value = torch.zeros(B, dtype=dt)
    us_start = torch.full((B,), params.move_steps, dtype=torch.long)  # never, until a response
    explore = tp.explore_noise
    override = torch.where(rand.random_move, rand.random_response,
                           torch.full_like(rand.random_response, -1))
    forced_override = rand.random_response
    ps, ys = [], []
    for t in range(params.move_steps):
        in_cs = t < params.cs_steps
        cs_t = cs if in_cs else zeros_cs
        in_us = (t >= us_start) & (t < us_start + params.us_steps)
        us_t = torch.where(in_us, us_value, no_us)
        noise_level = (torch.where(responded, torch.zeros_like(explore), explore)
                       if t >= params.explore_noise_step else 0.0)
        can = ~responded if in_cs else torch.zeros(B, dtype=torch.bool)
        force = None
        ovr = override
        if t == params.cs_steps - 1 and params.no_response == "random":
            force = ~responded
            ovr = torch.where(force, forced_override, override)
        out, state = zl_step(tp, aversive, cs_t, us_t, state,
                             StepRandom(noise=rand.noise[t], pick=rand.pick[t]),
                             noise_level, can, ovr, force, relax)
        new = out.response >= 0
        if bool(new.any()):
            response = torch.where(new, out.response, response)
            response_step = torch.where(new, torch.full_like(response_step, t), response_step)
            us_value = torch.where(new, us_if.gather(1, out.response.clamp(min=0)[:, None])[:, 0],
                                   us_value)
            us_start = torch.where(new, torch.full_like(us_start, t + 1 + params.response_steps),
                                   us_start)
            responded = responded | new
        if record:
            ps.append(out.p)
            ys.append(out.y)
    us = (us_value > 0) & responded
    return MoveResult(response=response, response_step=response_step, us=us, state=state,
                      p=torch.stack(ps) if record else None, y=torch.stack(ys) if record else None)


def run_move(params: ZLParams, state: ZLState, cs: torch.Tensor, us_if: torch.Tensor, *,
             aversive: bool = True, random_prob=0.0, generator: Optional[torch.Generator] = None,
             rand: Optional[MoveRandom] = None, backend: str = "auto",
             record: bool = False, relax: Optional[Relaxation] = None) -> MoveResult:
    """Run one move of Table 2 for B agents (see the module docstring for the timeline).

    Args:
        params: ZLParams (per-agent tensors allowed).
        state: the agents' ZLState before the move.
        cs: (B, n_cs) CS intensities shown in steps 0 .. cs_steps-1 (e.g. free-path CSs and CX).
        us_if: (B, n_r) US intensity delivered if response j is executed (0 where no US).
        aversive: US mode; random_prob: scalar or (B,) probability of a random response (§4.3).
        generator: source of the move's random numbers, unless ``rand`` gives them.
        backend: "torch" (reference loop), "fused" (compiled kernel), or "auto" (fused where it is
            available and nothing needs gradients or recordings, else torch).
        record: keep P and Y of every step (torch backend only).
        relax: a :class:`~zltorch.network.Relaxation` for gradient-based fitting (torch backend).

    Returns: :class:`MoveResult`.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: {backend!r}; expected one of {BACKENDS}")
    B, n_r = state.batch_size, state.n_responses
    if rand is None:
        rand = draw_move_random(params, B, n_r, random_prob, generator, state.t_us.dtype)
    _check_inputs(params, state, cs, us_if, rand)
    if _use_fused(backend, state, params, record, relax):
        from .kernels import run_move_fused
        return run_move_fused(params, state, cs, us_if, rand, aversive=aversive)
    return run_move_torch(params, state, cs, us_if, rand, aversive=aversive, record=record,
                          relax=relax)


def params_need_grad(params: ZLParams) -> bool:
    """Whether any per-agent parameter tensor of ``params`` requires grad."""
    return any(isinstance(v, torch.Tensor) and v.requires_grad for v in params.numeric().values())


def _use_fused(backend: str, state: ZLState, params: ZLParams, record: bool = False,
               relax: Optional[Relaxation] = None, params_grad: Optional[bool] = None) -> bool:
    """run_move's choice of path: "fused" always, "torch" never, "auto" unless gradients,
    recordings or a Relaxation need the torch loop.  ``params_grad`` may pass
    ``params_need_grad(params)`` computed once (the experiment's controllers do: the parameters
    do not change during a run, and the check is a loop over every field)."""
    if backend == "torch":
        return False
    if backend == "fused":
        return True
    from .kernels import fused_available
    needs_grad = torch.is_grad_enabled() and (
        state.w.requires_grad or state.vx.requires_grad
        or (params_need_grad(params) if params_grad is None else params_grad))
    return fused_available() and not needs_grad and not record and relax is None


def run_move_prepared(params: ZLParams, state: ZLState, cs: torch.Tensor, us_if: torch.Tensor,
                      rand: MoveRandom, aversive: bool, backend: str,
                      params_grad: bool) -> MoveResult:
    """:func:`run_move` for a caller that built ``cs``, ``us_if`` and ``rand`` itself with the
    right shapes (the experiment's ZL controller, once per move): no input checks, the same
    choice of path (with ``params_grad = params_need_grad(params)`` computed once), no
    recording.  Same results as ``run_move(..., rand=rand, backend=backend)``."""
    if _use_fused(backend, state, params, params_grad=params_grad):
        from .kernels import run_move_fused_unchecked
        return run_move_fused_unchecked(params, state, cs, us_if, rand, aversive)
    return run_move_torch(params, state, cs, us_if, rand, aversive=aversive)
