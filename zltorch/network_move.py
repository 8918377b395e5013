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

This module owns the choice of backend and the fallback: :func:`run_move` is the one public,
checked entry point; :func:`run_move_unchecked` the internal one without input checks (for a caller
that made ``cs``, ``us_if`` and the draws itself with the right shapes: the experiment's ZL
controller, once per move).  The kernel (``zltorch.kernels``) only takes and returns arrays; the
packing of the parameters (rows ``zltorch.params.KERNEL_PARAMS``) and the ZLState are made here.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Optional

import torch

from . import kernels
from .network import (
    Relaxation,
    StepRandom,
    ZLState,
    check_finite,
    draw_step_random,
    zl_step,
)
from .params import KERNEL_PARAMS, ZLParams

kernels.require_param_rows(KERNEL_PARAMS)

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
    n_cs, n_r = state.n_cs, state.n_responses
    # The batch is the inputs' when cs and us_if agree on it, so that a state of another batch
    # is named as such (state.check), not reported as a cs of the wrong shape.
    same = cs.dim() == 2 and us_if.dim() == 2 and cs.shape[0] == us_if.shape[0]
    B = cs.shape[0] if same else state.batch_size
    S = params.move_steps
    if cs.shape != (B, n_cs):
        raise ValueError(f"cs has shape {tuple(cs.shape)}; expected ({B}, {n_cs})")
    if us_if.shape != (B, n_r):
        raise ValueError(f"us_if has shape {tuple(us_if.shape)}; expected ({B}, {n_r}): the US "
                         f"intensity that each response would bring")
    state.check(B, n_cs, n_r)
    check_finite("cs", cs, "CS intensities")
    check_finite("us_if", us_if, "US intensities")
    if rand.noise.shape != (S, B, n_r):
        raise ValueError(f"rand.noise has shape {tuple(rand.noise.shape)}; expected "
                         f"({S}, {B}, {n_r})")
    if rand.pick.shape != (S, B):
        raise ValueError(f"rand.pick has shape {tuple(rand.pick.shape)}; expected ({S}, {B})")
    if rand.random_move.shape != (B,) or rand.random_response.shape != (B,):
        raise ValueError(f"rand.random_move / rand.random_response must have shape ({B},)")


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
        backend: "torch" (reference loop, differentiable), "fused" (compiled kernel; the torch
            loop where the kernel is unavailable; a ValueError where gradients are needed, which
            the kernel cannot give), or "auto" (fused where it is available and nothing needs
            gradients, recordings or a Relaxation, else torch).
        record: keep P and Y of every step (torch backend only).
        relax: a :class:`~zltorch.network.Relaxation` for gradient-based fitting (torch backend).

    Returns: :class:`MoveResult`.  The fused kernel returns a NEW state (the input's tensors are
    not touched) in the state's dtype; ``p`` and ``y`` are None.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: {backend!r}; expected one of {BACKENDS}")
    B, n_r = state.batch_size, state.n_responses
    if rand is None:
        rand = draw_move_random(params, B, n_r, random_prob, generator, state.t_us.dtype)
    _check_inputs(params, state, cs, us_if, rand)
    return run_move_unchecked(params, state, cs, us_if, rand, aversive, backend, record=record,
                     relax=relax)


def run_move_unchecked(params: ZLParams, state: ZLState, cs: torch.Tensor, us_if: torch.Tensor,
              rand: MoveRandom, aversive: bool, backend: str, params_grad: Optional[bool] = None,
              record: bool = False, relax: Optional[Relaxation] = None) -> MoveResult:
    """:func:`run_move` without its input checks, for a caller that built ``cs``, ``us_if`` and
    ``rand`` itself with the right shapes (the experiment's ZL controller, once per move): the
    same choice of path (``params_grad = params.needs_grad()`` may be passed, computed once)."""
    if backend == "fused" and _needs_grad(state, params, params_grad):
        raise ValueError(
            "run_move(backend='fused'): parameters or state require grad, and the fused kernel "
            "gives no gradients; use backend='torch' (or 'auto'), or run under torch.no_grad()")
    if use_fused(backend, state, params, record, relax, params_grad):
        return _fused_move(params, state, cs, us_if, rand, aversive)
    return torch_move(params, state, cs, us_if, rand, aversive=aversive, record=record,
                       relax=relax)


def params_need_grad(params: ZLParams) -> bool:
    """Whether any per-agent parameter tensor of ``params`` requires grad."""
    return params.needs_grad()


def _needs_grad(state: ZLState, params: ZLParams, params_grad: Optional[bool] = None) -> bool:
    return torch.is_grad_enabled() and (
        state.w.requires_grad or state.vx.requires_grad
        or (params.needs_grad() if params_grad is None else params_grad))


def use_fused(backend: str, state: ZLState, params: ZLParams, record: bool = False,
               relax: Optional[Relaxation] = None, params_grad: Optional[bool] = None) -> bool:
    """The choice of path: "fused" always (the kernel falls back to torch where it cannot run),
    "torch" never, "auto" unless gradients, recordings or a Relaxation need the torch loop.
    ``params_grad`` may pass ``params.needs_grad()`` computed once (the experiment's
    controllers do: the parameters do not change during a run)."""
    if backend == "torch":
        return False
    if backend == "fused":
        return True
    return (kernels.fused_available() and not _needs_grad(state, params, params_grad)
            and not record and relax is None)


def torch_move(params: ZLParams, state: ZLState, cs: torch.Tensor, us_if: torch.Tensor,
                rand: MoveRandom, aversive: bool = True, record: bool = False,
                relax: Optional[Relaxation] = None,
                fire_at: Optional[torch.Tensor] = None,
                us_no_response: Optional[torch.Tensor] = None) -> MoveResult:
    """The reference move: a Python loop over the 60 steps of :func:`zl_step`, batched over
    agents, differentiable through its continuous parts.  ``fire_at`` (B,) long: the response
    is triggered exactly at that step of the CS window and at no other (the likelihood of ZL's
    own choice rule, zltorch.fit.models.zl.rule, sets the firing step itself; -1: never).
    ``us_no_response`` (B,): the US of an agent that has not responded by the last CS step
    (go/no-go: a no-go's outcome), from when a response at that step would have had its US."""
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
        if fire_at is not None:
            force = fire_at == t
            can = can & force
        elif t == params.cs_steps - 1 and params.no_response == "random":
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
        if us_no_response is not None and t == params.cs_steps - 1:
            us_value = torch.where(responded, us_value, us_no_response.to(dt))
            us_start = torch.where(responded, us_start,
                                   torch.full_like(us_start, t + 1 + params.response_steps))
        if record:
            ps.append(out.p)
            ys.append(out.y)
    us = (us_value > 0) & responded
    return MoveResult(response=response, response_step=response_step, us=us, state=state,
                      p=torch.stack(ps) if record else None, y=torch.stack(ys) if record else None)



# ------------------------------------------------------------------------------------------------
# The fused kernel's side: packed parameters (cached per ZLParams object), the call, the state
# ------------------------------------------------------------------------------------------------
_param_cache: dict = {}
_PARAM_CACHE_MAX = 16


def _tensor_versions(params: ZLParams) -> tuple:
    return tuple((v, v._version) for name in KERNEL_PARAMS
                 if isinstance(v := getattr(params, name), torch.Tensor))


def packed_params(params: ZLParams, B: int, dtype: torch.dtype) -> torch.Tensor:
    """(len(KERNEL_PARAMS), B) contiguous table of the per-agent parameters, from
    ``params.as_tensors(B, dtype)``; cached while the (frozen) ZLParams object lives and its
    tensors are not modified in place (their version counters are checked)."""
    key = (id(params), B, dtype)
    hit = _param_cache.get(key)
    if hit is not None:
        ref, tvers, table = hit
        if ref() is params and all(t._version == v for t, v in tvers):
            return table
    if B != 1 and params.batch_size() is None:
        # Scalar parameters: every column is the same, so a new batch size (the experiment
        # drops finished agents every few hundred moves) only widens the one-agent table.
        table = packed_params(params, 1, dtype).expand(-1, B).contiguous()
    else:
        tp = params.as_tensors(B, dtype)
        table = torch.stack([getattr(tp, name).detach().to(dtype)
                             for name in KERNEL_PARAMS]).contiguous()
    if len(_param_cache) >= _PARAM_CACHE_MAX:
        dead = [k for k, (r, _, _) in _param_cache.items() if r() is None]
        for k in dead or list(_param_cache)[:1]:
            _param_cache.pop(k, None)
    _param_cache[key] = (weakref.ref(params), _tensor_versions(params), table)
    return table


def kernel_int_args(params: ZLParams, B: int, n_cs: int, n_r: int, aversive: bool) -> tuple:
    """The integer fields of the kernel's arguments, in order."""
    return kernels.int_args(B, n_cs, n_r, params.move_steps, params.cs_steps,
                            params.response_steps, params.us_steps, params.explore_noise_step,
                            params.trace_reset == "move", params.no_response == "random",
                            params.w_bound == "clip", bool(aversive))


def _fused_ok(state: ZLState) -> bool:
    """Whether the kernel can run this state (else the pure-torch fallback)."""
    t = state.t_us
    return (kernels.fused_available() and t.dtype in (torch.float32, torch.float64)
            and state.t_cs.shape[1] <= kernels.MAX_CS and state.t_r.shape[1] <= kernels.MAX_R
            and t.device.type == "cpu")


def _c(t: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    if t.dtype != dtype:
        t = t.to(dtype)
    if not t.is_contiguous():
        t = t.contiguous()
    return t


def _fused_move(params: ZLParams, state: ZLState, cs: torch.Tensor, us_if: torch.Tensor,
                rand: MoveRandom, aversive: bool = True) -> MoveResult:
    """One move for B agents in one call of the compiled kernel, exactly the semantics of
    :func:`torch_move` (``record=False``); no gradients flow.  No shape checks (dtypes and
    layouts are converted where they differ).  The pure-torch path where the kernel is
    unavailable, for other dtypes or devices, or beyond MAX_CS CSs / MAX_R responses."""
    if not _fused_ok(state):
        return torch_move(params, state, cs, us_if, rand, aversive=aversive)
    dt = state.t_us.dtype
    B, n_cs, n_r = state.batch_size, state.n_cs, state.n_responses
    long, f = torch.long, dt
    empty = torch.empty
    t_cs, t_us, t_r = empty((B, n_cs), dtype=f), empty(B, dtype=f), empty((B, n_r), dtype=f)
    vx, w = empty((B, n_cs + n_r), dtype=f), empty((B, n_r, 2 + n_cs), dtype=f)
    r_active, r_left = empty(B, dtype=long), empty(B, dtype=long)
    response, response_step = empty(B, dtype=long), empty(B, dtype=long)
    us = empty(B, dtype=torch.bool)
    # converted inputs (copies only where dtype or layout differ), held until the call returns
    ins = (packed_params(params, B, dt), _c(state.t_cs, f), _c(state.t_us, f),
           _c(state.t_r, f), _c(state.vx, f), _c(state.w, f), _c(state.r_active, long),
           _c(state.r_left, long), _c(cs, f), _c(us_if, f), _c(rand.noise, f),
           _c(rand.pick, long), _c(rand.random_move, torch.bool),
           _c(rand.random_response, long))
    outs = (t_cs, t_us, t_r, vx, w, r_active, r_left, response, response_step, us)
    kernels.move(kernel_int_args(params, B, n_cs, n_r, aversive), ins, outs, dt == torch.float64)
    new = ZLState(t_cs=t_cs, t_us=t_us, t_r=t_r, vx=vx, w=w, r_active=r_active, r_left=r_left)
    return MoveResult(response=response, response_step=response_step, us=us, state=new,
                      p=None, y=None)
