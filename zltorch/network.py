"""The Zanutto-Lew network: one time step of Eqs. 1-9 for B agents (Gutnisky & Zanutto 2004, §3).

The maths is the pure function :func:`zl_step`; :class:`zltorch.module.ZLNetwork` is a thin
``nn.Module`` shell (above :mod:`zltorch.network_move`) that holds the parameters and the US mode
and passes an explicit :class:`ZLState` in and out.
Everything an agent learns (the prediction weights VX and the response weights W) lives in the
state, one row per agent, because it changes online inside every move.

One step n, in the order computed (docs/model.md, "One time step", says why this order):

* Eq. 1-2, stimulus traces (CSs and the US)::

      T_S(n) = T_S(n-1)(1 - ε) + ε S(n)    if S(n) > 0
      T_S(n) = T_S(n-1)(1 - β)             if S(n) = 0

* Eq. 3, response traces, R_j(n) = 1 while response j is being executed::

      T_Rj(n) = T_Rj(n-1)(1 - β) + ε (1 - T_Rj(n-1)) R_j(n)

* Eq. 7, bounded prediction weights: ``V_S = 2 / (1 + exp(-κ VX_S(n-1))) - 1``
* Eq. 4, prediction neuron: ``X(n) = V_US T_US(n) + Σ_i V_CSi T_CSi(n) + Σ_j V_Rj T_Rj(n)``
* Eq. 5, ``P(n) = ξ / (1 + exp(-ν (X(n) - σ)))``
* Eq. 6, real-time Rescorla-Wagner (V_US stays fixed), VX clipped to ±vx_max::

      VX_S(n) = VX_S(n-1) + η(US) T_S(n) (US(n) - X(n)),   η = η_i if US(n) > 0 else η_d

* Eq. 8, response neurons, with W(n-1)::

      Y_j(n) = W_jP P(n) + W_jUS T_US(n) + Σ_i W_jCSi T_CSi(n) + noise(n)
      R_j(n) = 0 if Y_j < 0;  Y_j if 0 <= Y_j <= μ;  1 if Y_j > μ

  A response is executed when Y_j > μ, one at a time (the largest Y_j), and lasts
  ``response_steps`` steps starting at the next step.
* Eq. 9, asynchronous Hebbian / anti-Hebbian update of ONE response neuron j picked at random::

      W_jq(n) = Ψ W_jq(n-1) + φ Ω(P) Q(n) T_Rj(n),   Q ∈ {P, T_US, T_CSi}

  with the learning coefficient Ω(P) = +λ_pos if P < Ω else -λ_neg for an aversive US, and the
  signs reversed (-λ_pos below Ω, +λ_neg above) for an appetitive one.

Shapes: B agents, ``n_cs`` CSs (the context CX is one of them), ``n_r`` responses.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Optional

import torch

from .params import TensorParams, ZLParams


def check_finite(name: str, x: torch.Tensor, what: str) -> None:
    """ValueError naming the first NaN or infinite entry of ``x`` (an input, never a silent
    'no stimulus': NaN compares false with every threshold)."""
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        index = tuple(int(i) for i in bad.nonzero()[0])
        raise ValueError(f"{name}[{', '.join(map(str, index))}] is {float(x[index])}; expected "
                         f"finite {what}")


@dataclass
class ZLState:
    """What changes in B agents. Every field has the agent dimension first.

    t_cs     (B, n_cs)          CS traces, Eqs. 1-2
    t_us     (B,)               US trace, Eqs. 1-2
    t_r      (B, n_r)           response traces, Eq. 3
    vx       (B, n_cs + n_r)    associative strengths of the prediction neuron (CSs, then Rs), Eq. 6
    w        (B, n_r, 2 + n_cs) response weights; columns: prediction P, US, CSs (Eq. 8-9)
    r_active (B,) long          response being executed (-1: none)
    r_left   (B,) long          steps of that execution still to come
    """

    t_cs: torch.Tensor
    t_us: torch.Tensor
    t_r: torch.Tensor
    vx: torch.Tensor
    w: torch.Tensor
    r_active: torch.Tensor
    r_left: torch.Tensor

    @property
    def batch_size(self) -> int:
        return self.t_us.shape[0]

    @property
    def n_cs(self) -> int:
        return self.t_cs.shape[1]

    @property
    def n_responses(self) -> int:
        return self.t_r.shape[1]

    def check(self, batch: int, n_cs: int, n_r: int) -> None:
        """Raise ValueError naming the first field whose shape is not that of ``batch`` agents
        with ``n_cs`` CSs and ``n_r`` responses."""
        expected = {"t_cs": (batch, n_cs), "t_us": (batch,), "t_r": (batch, n_r),
                    "vx": (batch, n_cs + n_r), "w": (batch, n_r, 2 + n_cs),
                    "r_active": (batch,), "r_left": (batch,)}
        for name, shape in expected.items():
            got = getattr(self, name)
            if not isinstance(got, torch.Tensor):
                raise ValueError(f"state.{name} is a {type(got).__name__}; expected a tensor of "
                                 f"shape {shape}")
            if got.dim() >= 1 and got.shape[0] != batch:
                raise ValueError(f"state.{name} holds {got.shape[0]} agents (shape "
                                 f"{tuple(got.shape)}); expected {batch}, the batch size of cs")
            if tuple(got.shape) != shape:
                raise ValueError(f"state.{name} has shape {tuple(got.shape)}; expected {shape} "
                                 f"({batch} agents, n_cs={n_cs}, n_responses={n_r})")

    def clone(self) -> "ZLState":
        return ZLState(**{f.name: getattr(self, f.name).clone() for f in fields(self)})

    def detach(self) -> "ZLState":
        return ZLState(**{f.name: getattr(self, f.name).detach() for f in fields(self)})

    def select(self, index) -> "ZLState":
        """The state of a subset of agents."""
        return ZLState(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def reset_traces(self, where: Optional[torch.Tensor] = None) -> "ZLState":
        """Short-term memory cleared (traces 0, no response executing) where ``where`` (B,) is
        True, or for every agent; the learned weights VX and W are kept."""
        if where is None:
            where = torch.ones(self.batch_size, dtype=torch.bool, device=self.t_us.device)
        keep = (~where).to(self.t_us.dtype)
        return replace(
            self,
            t_cs=self.t_cs * keep[:, None],
            t_us=self.t_us * keep,
            t_r=self.t_r * keep[:, None],
            r_active=torch.where(where, torch.full_like(self.r_active, -1), self.r_active),
            r_left=torch.where(where, torch.zeros_like(self.r_left), self.r_left),
        )

    def merge(self, other: "ZLState", where: torch.Tensor) -> "ZLState":
        """This state, with the agents where ``where`` (B,) is True taken from ``other``."""
        out = {}
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            m = where.reshape((-1,) + (1,) * (a.dim() - 1))
            out[f.name] = torch.where(m, b, a)
        return ZLState(**out)


@dataclass
class ZLOutput:
    """What one step shows. p, x (B,); y, r (B, n_r); response (B,) long."""

    p: torch.Tensor          # Eq. 5, prediction
    x: torch.Tensor          # Eq. 4, prediction neuron's summed input
    y: torch.Tensor          # Eq. 8, response neuron activations (noise included)
    r: torch.Tensor          # Eq. 8, clamped response outputs R_j
    response: torch.Tensor   # response whose execution was triggered at this step, -1 where none


@dataclass
class StepRandom:
    """The random numbers of one step, drawn in advance so that two implementations can be fed
    the same ones. ``noise`` (B, n_r): standard draws (N(0,1), or U(-1,1) for uniform noise),
    scaled by the noise level inside the step; ``pick`` (B,) long: the response neuron whose weights
    Eq. 9 updates."""

    noise: torch.Tensor
    pick: torch.Tensor


@dataclass(frozen=True)
class Relaxation:
    """A differentiable relaxation of the step, for gradient-based fitting (docs/fitting.md).

    omega_temperature: Eq. 9's coefficient switches from +λ_pos to -λ_neg (aversive) through
        sigmoid((P - Ω) / omega_temperature) instead of a step at Ω (0: the exact step).
    mean_field_pick: Eq. 9's asynchronous update of one random neuron is replaced by its
        expectation over the pick: every neuron moves 1/n_r of the way to its updated weights.
    """

    omega_temperature: float = 0.0
    mean_field_pick: bool = False

    def __post_init__(self):
        if not (self.omega_temperature >= 0.0) or self.omega_temperature == float("inf"):
            raise ValueError(f"Relaxation.omega_temperature: {self.omega_temperature!r}; expected "
                             f"a finite value >= 0")


def draw_step_random(batch: int, n_r: int, noise_dist: str, generator: Optional[torch.Generator],
                     dtype: torch.dtype = torch.float32, steps: Optional[int] = None) -> StepRandom:
    """Draw the random numbers of one step (or of ``steps`` steps, time-major (S, B, ...))."""
    lead = () if steps is None else (steps,)
    if noise_dist == "gaussian":
        noise = torch.randn(lead + (batch, n_r), generator=generator, dtype=dtype)
    else:
        noise = torch.rand(lead + (batch, n_r), generator=generator, dtype=dtype) * 2 - 1
    pick = torch.randint(0, n_r, lead + (batch,), generator=generator)
    return StepRandom(noise=noise, pick=pick)


def initial_state(batch: int, n_cs: int, n_r: int, params: ZLParams = ZLParams(),
                  generator: Optional[torch.Generator] = None,
                  dtype: torch.dtype = torch.float32) -> ZLState:
    """Naive agents: traces 0, VX 0, W = w_init (+ w_init_sd jitter drawn from ``generator``)."""
    tp = params.as_tensors(batch, dtype)
    w = tp.w_init[:, None, None].expand(batch, n_r, 2 + n_cs).clone()
    if bool((tp.w_init_sd > 0).any()):
        w = w + tp.w_init_sd[:, None, None] * torch.randn(batch, n_r, 2 + n_cs,
                                                          generator=generator, dtype=dtype)
    return ZLState(
        t_cs=torch.zeros(batch, n_cs, dtype=dtype),
        t_us=torch.zeros(batch, dtype=dtype),
        t_r=torch.zeros(batch, n_r, dtype=dtype),
        vx=torch.zeros(batch, n_cs + n_r, dtype=dtype),
        w=w,
        r_active=torch.full((batch,), -1, dtype=torch.long),
        r_left=torch.zeros(batch, dtype=torch.long),
    )


def _stimulus_trace(trace: torch.Tensor, s: torch.Tensor, eps: torch.Tensor,
                    beta: torch.Tensor) -> torch.Tensor:
    # Eqs. 1-2: rise towards S while S(n) > 0, decay while S(n) = 0.
    return torch.where(s > 0, trace * (1 - eps) + eps * s, trace * (1 - beta))


def zl_step(tp: TensorParams, aversive: bool | torch.Tensor, cs: torch.Tensor, us: torch.Tensor,
            state: ZLState, rand: StepRandom, noise_level: torch.Tensor | float = 0.0,
            can_respond: Optional[torch.Tensor] = None, override: Optional[torch.Tensor] = None,
            force: Optional[torch.Tensor] = None,
            relax: Optional[Relaxation] = None) -> tuple[ZLOutput, ZLState]:
    """One time step of Eqs. 1-9 for B agents (see the module docstring for the equations).

    Args:
        tp: the parameters: the per-agent numbers as (B,) tensors and the fixed options
            (``ZLParams.as_tensors``; ``tp.options.w_bound``, ``tp.options.response_steps``).
        aversive: the US mode (sign of Eq. 9's coefficient), or (B,) bool per agent (the
            go/no-go extension, docs/model.md).
        cs: (B, n_cs) CS intensities S(n).  us: (B,) US intensity US(n).
        state: the state after step n-1.
        rand: this step's random numbers (:func:`draw_step_random`).
        noise_level: scalar or (B,): amplitude of Eq. 8's noise.
        can_respond: (B,) bool, whether a new response may be triggered (default: wherever no
            response is executing).  A response is never triggered while one is executing.
        override: (B,) long, where >= 0 the response executed instead of the network's choice
            whenever one is triggered (§4.3 random responses).
        force: (B,) bool, trigger a response now even if no Y_j crossed μ (the executed response is
            ``override`` where >= 0, else the largest Y_j).
        relax: an optional :class:`Relaxation` of Eq. 9 for gradient-based fitting (None: exact).

    Returns: (ZLOutput, new ZLState).  Example shapes for B=8, n_cs=4, n_r=3: ``out.y`` (8, 3),
    ``state.w`` (8, 3, 6).
    """
    dt = state.t_us.dtype
    B, n_r = state.t_r.shape
    if cs.dim() == 2 and cs.shape[0] != state.t_cs.shape[0]:
        raise ValueError(f"the state holds {state.t_cs.shape[0]} agents (state.t_cs has shape "
                         f"{tuple(state.t_cs.shape)}); cs holds {cs.shape[0]}")
    if cs.shape != state.t_cs.shape:
        raise ValueError(f"cs has shape {tuple(cs.shape)}; expected {tuple(state.t_cs.shape)} "
                         f"(B agents x n_cs stimuli)")
    if us.shape != (B,):
        raise ValueError(f"us has shape {tuple(us.shape)}; expected ({B},)")
    cs = cs.to(dt)
    us = us.to(dt)

    # R_j(n) of Eq. 3: 1 while response j is being executed (triggered at an earlier step).
    executing = state.r_left > 0                                              # (B,)
    r_exec = (torch.nn.functional.one_hot(state.r_active.clamp(min=0), n_r).to(dt)
              * executing[:, None].to(dt))                                    # (B, n_r)

    # Eqs. 1-2: CS and US traces.
    t_cs = _stimulus_trace(state.t_cs, cs, tp.epsilon[:, None], tp.beta[:, None])
    t_us = _stimulus_trace(state.t_us, us, tp.epsilon, tp.beta)
    # Eq. 3: response traces.
    t_r = (state.t_r * (1 - tp.beta[:, None])
           + tp.epsilon[:, None] * (1 - state.t_r) * r_exec)

    # Eq. 7: bounded prediction weights from the associative strengths of step n-1.
    v = 2.0 / (1.0 + torch.exp(-tp.kappa[:, None] * state.vx)) - 1.0         # (B, n_cs + n_r)
    t_s = torch.cat([t_cs, t_r], dim=1)                                       # (B, n_cs + n_r)
    # Eq. 4: prediction neuron input.
    x = tp.v_us * t_us + (v * t_s).sum(dim=1)                                 # (B,)
    # Eq. 5: prediction.
    p = tp.xi / (1.0 + torch.exp(-tp.nu * (x - tp.sigma)))
    # Eq. 6: real-time Rescorla-Wagner, rate by US presence; VX bounded to ±vx_max (§3.2).
    eta = torch.where(us > 0, tp.eta_i, tp.eta_d)
    vx = state.vx + eta[:, None] * t_s * (us - x)[:, None]
    vx = torch.maximum(torch.minimum(vx, tp.vx_max[:, None]), -tp.vx_max[:, None])

    # Eq. 8: response neurons with W(n-1); Q(n) = [P, T_US, T_CS...] is also Eq. 9's input.
    q_in = torch.cat([p[:, None], t_us[:, None], t_cs], dim=1)                # (B, 2 + n_cs)
    noise_level = torch.as_tensor(noise_level, dtype=dt)
    y = (state.w * q_in[:, None, :]).sum(dim=2) + noise_level.reshape(-1, 1) * rand.noise.to(dt)
    r = torch.where(y > tp.mu[:, None], torch.ones_like(y), y.clamp(min=0.0))

    # §3.3: one response at a time, the largest Y_j above μ; it runs for response_steps steps.
    free = ~executing
    if can_respond is not None:
        free = free & can_respond
    crossed = (y > tp.mu[:, None]).any(dim=1)
    trigger = crossed if force is None else (crossed | force)
    trigger = trigger & free
    choice = y.argmax(dim=1)
    if override is not None:
        choice = torch.where(override >= 0, override, choice)
    response = torch.where(trigger, choice, torch.full_like(choice, -1))
    r_left = torch.where(executing, state.r_left - 1, state.r_left)
    r_left = torch.where(trigger, torch.full_like(r_left, tp.options.response_steps), r_left)
    r_active = torch.where(trigger, choice, torch.where(r_left > 0, state.r_active,
                                                        torch.full_like(choice, -1)))

    # Eq. 9: the randomly picked neuron j only: W_j = Ψ W_j + φ Ω(P) Q T_Rj.
    if isinstance(aversive, torch.Tensor):   # the US mode per agent (go/no-go: per cue)
        lam_below = torch.where(aversive, tp.lambda_pos, -tp.lambda_pos)
        lam_above = torch.where(aversive, -tp.lambda_neg, tp.lambda_neg)
    else:
        lam_below, lam_above = ((tp.lambda_pos, -tp.lambda_neg) if aversive
                                else (-tp.lambda_pos, tp.lambda_neg))
    if relax is not None and relax.omega_temperature > 0:
        above = torch.sigmoid((p - tp.omega) / relax.omega_temperature)
        coef = lam_below * (1 - above) + lam_above * above
    else:
        coef = torch.where(p < tp.omega, lam_below, lam_above)
    gain = tp.phi * coef                                                      # (B,)
    if relax is not None and relax.mean_field_pick:
        # Expectation over the pick: each neuron is the updated one with probability 1/n_r.
        w_upd = (tp.psi[:, None, None] * state.w
                 + (gain[:, None] * t_r)[:, :, None] * q_in[:, None, :])     # (B, n_r, 2 + n_cs)
        if tp.options.w_bound == "clip":
            w_upd = torch.maximum(torch.minimum(w_upd, tp.w_max[:, None, None]),
                                  -tp.w_max[:, None, None])
        w = state.w + (w_upd - state.w) / n_r
    else:
        pick = rand.pick
        t_r_pick = t_r.gather(1, pick[:, None]).squeeze(1)                    # (B,)
        w_pick = state.w.gather(1, pick[:, None, None].expand(B, 1, state.w.shape[2])).squeeze(1)
        w_new_row = tp.psi[:, None] * w_pick + (gain * t_r_pick)[:, None] * q_in
        if tp.options.w_bound == "clip":
            w_new_row = torch.maximum(torch.minimum(w_new_row, tp.w_max[:, None]),
                                      -tp.w_max[:, None])
        onehot = torch.nn.functional.one_hot(pick, n_r).to(dt)[:, :, None]    # (B, n_r, 1)
        w = state.w + onehot * (w_new_row[:, None, :] - state.w)

    out = ZLOutput(p=p, x=x, y=y, r=r, response=response)
    new = ZLState(t_cs=t_cs, t_us=t_us, t_r=t_r, vx=vx, w=w, r_active=r_active, r_left=r_left)
    return out, new
