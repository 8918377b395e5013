"""Parameters of the Zanutto-Lew (ZL) network: Tables 2 and 3 of Gutnisky & Zanutto (2004).

Gutnisky, D. A. & Zanutto, B. S. (2004). Learning obstacle avoidance with an operant behavior
model. *Artificial Life* 10(1), 65-81. Table 3 gives the network constants, Table 2 the timing of
one move, §4.3 the exploration schedule.

Every numeric field may be a Python number or a tensor of shape ``(B,)`` holding one value per
agent, so that one batched simulation runs many parameter sets side by side::

    >>> p = ZLParams(mu=torch.tensor([0.3, 0.35, 0.4]))   # three agents, three thresholds
    >>> p.batch_size()
    3

The fields after ``cx_intensity`` are *readings*: where the paper is silent or contradicts itself,
a named option with the reading chosen as its default (docs/model.md gives the paper's words beside
each).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Mapping, Union

import torch

Number = Union[float, int, torch.Tensor]

# Valid ranges: (low, high, low_inclusive, high_inclusive).  Used by validation and by the search
# space of the fitting code, so that both agree on what a legal value is.
_OPEN, _CLOSED = False, True
RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "beta": (0.0, 1.0, _OPEN, _OPEN),
    "epsilon": (0.0, 1.0, _OPEN, _CLOSED),
    "xi": (0.0, math.inf, _OPEN, _OPEN),
    "nu": (0.0, math.inf, _OPEN, _OPEN),
    "sigma": (-math.inf, math.inf, _OPEN, _OPEN),
    "mu": (0.0, math.inf, _OPEN, _OPEN),
    "kappa": (0.0, math.inf, _OPEN, _OPEN),
    "eta_i": (0.0, math.inf, _CLOSED, _OPEN),
    "eta_d": (0.0, math.inf, _CLOSED, _OPEN),
    "psi": (0.0, 1.0, _OPEN, _CLOSED),
    "omega": (0.0, math.inf, _OPEN, _OPEN),
    "lambda_pos": (0.0, math.inf, _CLOSED, _OPEN),
    "lambda_neg": (0.0, math.inf, _CLOSED, _OPEN),
    "v_us": (-1.0, 1.0, _CLOSED, _CLOSED),
    "us_intensity": (0.0, math.inf, _OPEN, _OPEN),
    "cs_intensity": (0.0, math.inf, _OPEN, _OPEN),
    "cx_intensity": (0.0, math.inf, _CLOSED, _OPEN),
    "vx_max": (0.0, math.inf, _OPEN, _OPEN),
    "w_max": (0.0, math.inf, _OPEN, _OPEN),
    "w_init": (-math.inf, math.inf, _OPEN, _OPEN),
    "w_init_sd": (0.0, math.inf, _CLOSED, _OPEN),
    "phi": (0.0, math.inf, _OPEN, _OPEN),
    "explore_noise": (0.0, math.inf, _CLOSED, _OPEN),
    "random_response_prob": (0.0, 1.0, _CLOSED, _CLOSED),
}

NUMERIC_FIELDS: tuple[str, ...] = tuple(RANGES)

_CHOICES: dict[str, tuple[str, ...]] = {
    "trace_reset": ("move", "trial", "never"),
    "w_bound": ("clip", "none"),
    "noise_dist": ("gaussian", "uniform"),
    "no_response": ("random", "wasted"),
}

_INT_FIELDS = ("move_steps", "cs_steps", "response_steps", "us_steps", "explore_noise_step",
               "random_response_trials")


def _describe_range(name: str) -> str:
    lo, hi, lo_in, hi_in = RANGES[name]
    return f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"


def _in_range(value: torch.Tensor | float, name: str) -> Any:
    lo, hi, lo_in, hi_in = RANGES[name]
    v = torch.as_tensor(value, dtype=torch.float64)
    ok_lo = (v >= lo) if lo_in else (v > lo)
    ok_hi = (v <= hi) if hi_in else (v < hi)
    return ok_lo & ok_hi


@dataclass(frozen=True)
class ZLParams:
    """Constants of the ZL network (Table 3), of one move (Table 2), of exploration (§4.3), and the
    options that the paper's silences need.  See the module docstring for per-agent tensors."""

    # --- Table 3 -----------------------------------------------------------------------------
    beta: Number = 0.005          #: Table 3 "β 0.005 short-term memory decay rate" (Eqs. 2-3)
    epsilon: Number = 0.25        #: Table 3 "ε 0.25 short-term memory rise rate" (Eqs. 1, 3)
    xi: Number = 1.2              #: Table 3 "ξ 1.2 prediction neuron maximum value" (Eq. 5)
    nu: Number = 10.0             #: Table 3 "ν 10 prediction neuron nonlinear output parameter" (Eq. 5 slope)
    sigma: Number = 0.4           #: Table 3 "σ 0.4 prediction neuron nonlinear output parameter" (Eq. 5 midpoint)
    mu: Number = 0.35             #: Table 3 "μ 0.35 response neuron threshold" (Eq. 8 clamp)
    kappa: Number = 0.2           #: Table 3 "κ 0.2 slope parameter of the clamping equation" (Eq. 7)
    eta_i: Number = 0.4           #: Table 3 "η_i 0.4 rise rate of P neuron synaptic weights" (Eq. 6, US > 0)
    eta_d: Number = 1.5           #: Table 3 "η_d 1.5 decay rate of P neuron synaptic weights" (Eq. 6, US = 0)
    psi: Number = 0.99977         #: Table 3 "Ψ 0.99977 decay rate of response neuron synaptic weights" (Eq. 9)
    omega: Number = 0.6           #: Table 3 "Ω 0.6 Hebbian learning threshold" on P (Eq. 9)
    lambda_pos: Number = 0.16     #: Table 3 "λ_pos 0.16 Hebbian constant when P is below the threshold" (Eq. 9)
    lambda_neg: Number = 2.0      #: Table 3 "λ_neg 2 Hebbian constant when P is above the threshold" (Eq. 9)
    v_us: Number = 0.2            #: Table 3 "V[US] 0.2 fixed weight of the US input of P" (Eq. 4)
    us_intensity: Number = 6.0    #: Table 3 "US intensity 6"
    cs_intensity: Number = 1.0    #: Table 3 "CS intensity 1"
    cx_intensity: Number = 0.15   #: Table 3 "CX intensity 0.15" (the context CS, always on)

    # --- Table 2: one move, in time steps ------------------------------------------------------
    move_steps: int = 60          #: Table 2 "Move 60"
    cs_steps: int = 25            #: Table 2 "CS 25": sensor CSs shown in steps 0..24
    response_steps: int = 5       #: Table 2 "Response 5": an executed response lasts 5 steps
    us_steps: int = 10            #: Table 2 "US 10": the US lasts 10 steps

    # --- §4.3 exploration ----------------------------------------------------------------------
    explore_noise: Number = 5.0        #: §4.3 "the noise level is raised from 0 to 5"
    explore_noise_step: int = 15       #: §4.3 "if in the first 15 time steps no action is executed"
    random_response_prob: Number = 0.4 #: §4.3 "between trials 0 and 30 ... probability 0.4"
    random_response_trials: int = 30   #: §4.3 random responses in trials 0..29, then probability 0

    # --- readings of the paper's silences (docs/model.md, "Readings") --------------------------
    trace_reset: str = "move"     #: reading R20: traces reset at each "move" (default), each "trial", or "never"
    vx_max: Number = 10.0         #: §3.2 "VX values are bounded between 10 and -10"
    w_bound: str = "clip"         #: reading R11: response weights W "clip"ped to ±w_max, or "none"
    w_max: Number = 1.0           #: reading R11: bound of |W| (same range as V, Eq. 7)
    w_init: Number = 0.0          #: reading R12: initial response weights (VX starts at 0)
    w_init_sd: Number = 0.0       #: reading R12: sd of Gaussian jitter on the initial W (0: every agent alike)
    phi: Number = 1.0             #: reading R10: φ of Eq. 9, which the paper never gives a value
    noise_dist: str = "gaussian"  #: reading R7: noise(n) of Eq. 8, "gaussian" (sd = level) or "uniform" (±level)
    no_response: str = "random"   #: reading R18: no response by the end of the CS window: "random" or "wasted"

    def __post_init__(self) -> None:
        sizes: set[int] = set()
        for name in NUMERIC_FIELDS:
            value = getattr(self, name)
            if isinstance(value, torch.Tensor):
                if value.dim() == 0:
                    pass
                elif value.dim() == 1:
                    sizes.add(value.shape[0])
                else:
                    raise ValueError(
                        f"ZLParams.{name}: a tensor of shape {tuple(value.shape)}; expected a number "
                        f"or a tensor of shape (B,), one value per agent")
                if not torch.is_floating_point(value):
                    raise ValueError(f"ZLParams.{name}: tensor of dtype {value.dtype}; expected a "
                                     f"floating-point tensor")
                bad = ~torch.isfinite(value.detach()) | ~_in_range(value.detach(), name)
                if bad.any():
                    idx = int(torch.nonzero(bad.reshape(-1))[0])
                    raise ValueError(
                        f"ZLParams.{name}: value {value.detach().reshape(-1)[idx].item()!r} (agent "
                        f"{idx}) is outside the valid range {_describe_range(name)}")
            elif isinstance(value, (int, float)) and not isinstance(value, bool):
                if not math.isfinite(value) or not bool(_in_range(value, name)):
                    raise ValueError(f"ZLParams.{name}: value {value!r} is outside the valid range "
                                     f"{_describe_range(name)}")
            else:
                raise ValueError(f"ZLParams.{name}: {value!r} of type {type(value).__name__}; "
                                 f"expected a number or a tensor of shape (B,)")
        if len(sizes) > 1:
            raise ValueError(f"ZLParams: per-agent tensors have different lengths {sorted(sizes)}; "
                             f"all (B,) tensors must share one B")
        for name, choices in _CHOICES.items():
            if getattr(self, name) not in choices:
                raise ValueError(f"ZLParams.{name}: {getattr(self, name)!r}; expected one of {choices}")
        for name in _INT_FIELDS:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"ZLParams.{name}: {v!r}; expected a non-negative int")
        for name in ("move_steps", "cs_steps", "response_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"ZLParams.{name}: {getattr(self, name)!r}; expected an int >= 1")
        # The latest response starts at the last CS step and the US must fit inside the move.
        if self.cs_steps + self.response_steps + self.us_steps > self.move_steps:
            raise ValueError(
                f"ZLParams: cs_steps + response_steps + us_steps = "
                f"{self.cs_steps + self.response_steps + self.us_steps} exceeds move_steps = "
                f"{self.move_steps}; a response at the end of the CS window must be followed by its "
                f"US inside the move")
        if self.explore_noise_step > self.cs_steps:
            raise ValueError(f"ZLParams.explore_noise_step: {self.explore_noise_step}; expected "
                             f"<= cs_steps = {self.cs_steps}")

    # ------------------------------------------------------------------------------------------
    def batch_size(self) -> int | None:
        """The B of the per-agent tensors, or None where every numeric field is a scalar."""
        for name in NUMERIC_FIELDS:
            v = getattr(self, name)
            if isinstance(v, torch.Tensor) and v.dim() == 1:
                return v.shape[0]
        return None

    def replace(self, **changes: Any) -> "ZLParams":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def numeric(self) -> dict[str, Number]:
        """The numeric fields as a dict (tensors kept as they are)."""
        return {name: getattr(self, name) for name in NUMERIC_FIELDS}

    def select(self, index: torch.Tensor | slice) -> "ZLParams":
        """The parameters of a subset of agents (per-agent tensors indexed, scalars kept)."""
        changes = {}
        for name in NUMERIC_FIELDS:
            v = getattr(self, name)
            if isinstance(v, torch.Tensor) and v.dim() == 1:
                changes[name] = v[index]
        return self.replace(**changes)

    def as_tensors(self, batch: int, dtype: torch.dtype = torch.float32,
                   device: torch.device | str | None = None) -> "TensorParams":
        """Every numeric field as a tensor of shape (batch,), ready for the batched step."""
        own = self.batch_size()
        if own is not None and own != batch:
            raise ValueError(f"ZLParams holds per-agent tensors of length {own}, but the batch has "
                             f"{batch} agents")
        out = {}
        for name in NUMERIC_FIELDS:
            v = getattr(self, name)
            t = torch.as_tensor(v, dtype=dtype, device=device)
            out[name] = t.expand(batch) if t.dim() == 0 else t.to(dtype)
        return TensorParams(**out)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (per-agent tensors become lists)."""
        d = {}
        for f in fields(self):
            v = getattr(self, f.name)
            d[f.name] = v.detach().tolist() if isinstance(v, torch.Tensor) else v
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ZLParams":
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError."""
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"ZLParams.from_dict: unknown field(s) {sorted(unknown)}; known: "
                             f"{sorted(known)}")
        conv = {k: (torch.tensor(v, dtype=torch.float64) if isinstance(v, list) else v)
                for k, v in d.items()}
        return cls(**conv)

    @classmethod
    def stack(cls, sets: list["ZLParams"]) -> "ZLParams":
        """One ZLParams whose per-agent tensors hold each of ``sets`` (scalar ones only) in turn.

        Options and timing must agree across the sets."""
        if not sets:
            raise ValueError("ZLParams.stack: expected at least one parameter set")
        base = sets[0]
        for s in sets[1:]:
            for f in fields(cls):
                if f.name not in RANGES and getattr(s, f.name) != getattr(base, f.name):
                    raise ValueError(f"ZLParams.stack: option {f.name} differs between sets "
                                     f"({getattr(base, f.name)!r} vs {getattr(s, f.name)!r})")
        changes = {}
        for name in NUMERIC_FIELDS:
            vals = [getattr(s, name) for s in sets]
            if any(isinstance(v, torch.Tensor) and v.dim() > 0 for v in vals):
                raise ValueError("ZLParams.stack: takes scalar parameter sets only")
            if len({float(v) for v in vals}) > 1:
                changes[name] = torch.tensor([float(v) for v in vals], dtype=torch.float64)
        return base.replace(**changes)


@dataclass
class TensorParams:
    """Every numeric field of :class:`ZLParams` as a (B,) tensor (see ``ZLParams.as_tensors``)."""

    beta: torch.Tensor
    epsilon: torch.Tensor
    xi: torch.Tensor
    nu: torch.Tensor
    sigma: torch.Tensor
    mu: torch.Tensor
    kappa: torch.Tensor
    eta_i: torch.Tensor
    eta_d: torch.Tensor
    psi: torch.Tensor
    omega: torch.Tensor
    lambda_pos: torch.Tensor
    lambda_neg: torch.Tensor
    v_us: torch.Tensor
    us_intensity: torch.Tensor
    cs_intensity: torch.Tensor
    cx_intensity: torch.Tensor
    vx_max: torch.Tensor
    w_max: torch.Tensor
    w_init: torch.Tensor
    w_init_sd: torch.Tensor
    phi: torch.Tensor
    explore_noise: torch.Tensor
    random_response_prob: torch.Tensor
