"""Parameters of the Zanutto-Lew (ZL) network: Tables 2 and 3 of Gutnisky & Zanutto (2004).

Gutnisky, D. A. & Zanutto, B. S. (2004). Learning obstacle avoidance with an operant behavior
model. *Artificial Life* 10(1), 65-81. Table 3 gives the network constants, Table 2 the timing of
one move, §4.3 the exploration schedule.

Every numeric field may be a Python number or a tensor of shape ``(B,)`` holding one value per
agent, so that one batched simulation runs many parameter sets side by side::

    >>> p = ZLParams(mu=torch.tensor([0.3, 0.35, 0.4]))   # three agents, three thresholds
    >>> p.batch_size()
    3

Every parameter is declared ONCE, in the table :data:`PARAMS` (name, Table 2/3 default, unit,
source, meaning, valid range, per-agent number or fixed option, row of the compiled kernel, fitting
scale and bounds, controller-search dimension); ZLParams, its checks, :data:`RANGES`,
:class:`TensorParams`, :class:`ZLOptions`, the kernel's row order :data:`KERNEL_PARAMS` (and the
generated ``kernels/zl_params.h``) and the search spaces of ``zltorch.fit`` are derived from it.

The per-agent numbers may be tensors; the *options* (the timing of Table 2, the integers of the
§4.3 schedule, and the *readings*: where the paper is silent or contradicts itself, a named option
with the reading chosen as its default, docs/model.md gives the paper's words beside each) hold one
value for the whole batch.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Mapping, Optional, Union

import torch

Number = Union[float, int, torch.Tensor]

# ------------------------------------------------------------------------------------------------
# The table: every parameter of the ZL network declared once
# ------------------------------------------------------------------------------------------------
_OPEN, _CLOSED = False, True
_INF = math.inf


@dataclass(frozen=True)
class Fit:
    """How a parameter is fitted (gradient fit, Optuna tuning and parameter recovery alike).

    scale: "linear", "log" (the log of the value), or "log1m" (the log of 1 - value, for a rate
    within a hair of 1 such as Ψ; Optuna searches it as ``1-<name>`` on a log scale).
    low, high: the bounds of the natural value. sample_low, sample_high: the narrower box that
    parameter recovery draws true values from.  tune: whether Optuna's default space holds it."""

    scale: str
    low: float
    high: float
    sample_low: float
    sample_high: float
    tune: bool = False


@dataclass(frozen=True)
class Search:
    """The parameter's dimension in the controller search (zltorch.fit.controller_search).
    Numbers: ``low .. high`` of the searched quantity (``1 - value`` where ``complement``),
    log-uniform with ``log``; reading options: ``choices``.  ``rank`` orders the dimensions
    (the order in which stored studies asked for them)."""

    rank: int
    low: float = 0.0
    high: float = 1.0
    log: bool = False
    complement: bool = False
    choices: tuple = ()


@dataclass(frozen=True)
class Param:
    """One parameter of the ZL network.

    kind: "number" (a per-agent number: a Python number or a (B,) tensor, one value per agent),
    "int" (a fixed integer of the move's timing or the §4.3 schedule), or "choice" (a fixed
    reading option).  Numbers have a valid ``range`` (low, high, low_inclusive, high_inclusive);
    ints a minimum ``int_min``; choices their ``choices`` (the first is not necessarily the
    default).  ``kernel``: a row of the packed parameter table of the compiled move kernel."""

    name: str
    default: Any
    unit: str
    source: str
    doc: str
    kind: str = "number"
    range: tuple = (0.0, _INF, _OPEN, _OPEN)
    int_min: int = 0
    choices: tuple = ()
    kernel: bool = False
    fit: Optional[Fit] = None
    search: Optional[Search] = None


_P = Param
#: THE parameter table (name, default, unit, source, meaning, kind, valid range, kernel row,
#: fitting scale and bounds, controller-search dimension).  Everything else is derived from it:
#: the ZLParams fields and checks, RANGES, TensorParams, the kernel's row order (KERNEL_PARAMS and
#: the generated zl_params.h), the fitting space (zltorch.fit.search_space.FIT_SPACE and
#: DEFAULT_SPACE) and the controller search's ZL_SPACE.
PARAMS: tuple[Param, ...] = (
    # --- Table 3 -----------------------------------------------------------------------------
    _P("beta", 0.005, "1/step", "Table 3, β", "short-term memory decay rate (Eqs. 2-3)",
       range=(0.0, 1.0, _OPEN, _OPEN), kernel=True,
       fit=Fit("log", 1e-4, 0.1, 1e-3, 0.02, tune=True), search=Search(0, 1e-4, 0.1, log=True)),
    _P("epsilon", 0.25, "1/step", "Table 3, ε", "short-term memory rise rate (Eqs. 1, 3)",
       range=(0.0, 1.0, _OPEN, _CLOSED), kernel=True,
       fit=Fit("linear", 0.05, 1.0, 0.1, 0.5, tune=True), search=Search(1, 0.05, 1.0)),
    _P("xi", 1.2, "", "Table 3, ξ", "prediction neuron maximum value (Eq. 5)", kernel=True,
       search=Search(2, 0.5, 3.0)),
    _P("nu", 10.0, "", "Table 3, ν", "prediction neuron nonlinear output parameter (Eq. 5 slope)",
       kernel=True, search=Search(3, 2.0, 30.0, log=True)),
    _P("sigma", 0.4, "", "Table 3, σ",
       "prediction neuron nonlinear output parameter (Eq. 5 midpoint)",
       range=(-_INF, _INF, _OPEN, _OPEN), kernel=True, search=Search(4, 0.1, 0.9)),
    _P("mu", 0.35, "", "Table 3, μ", "response neuron threshold (Eq. 8 clamp)", kernel=True,
       fit=Fit("linear", 0.1, 1.0, 0.2, 0.6, tune=True), search=Search(5, 0.05, 1.0)),
    _P("kappa", 0.2, "", "Table 3, κ", "slope parameter of the clamping equation (Eq. 7)",
       kernel=True, search=Search(6, 0.05, 1.0, log=True)),
    _P("eta_i", 0.4, "", "Table 3, η_i", "rise rate of P neuron synaptic weights (Eq. 6, US > 0)",
       range=(0.0, _INF, _CLOSED, _OPEN), kernel=True,
       fit=Fit("log", 0.01, 5.0, 0.05, 2.0, tune=True), search=Search(7, 0.02, 2.0, log=True)),
    _P("eta_d", 1.5, "", "Table 3, η_d", "decay rate of P neuron synaptic weights (Eq. 6, US = 0)",
       range=(0.0, _INF, _CLOSED, _OPEN), kernel=True,
       fit=Fit("log", 0.01, 5.0, 0.1, 3.0, tune=True), search=Search(8, 0.01, 5.0, log=True)),
    _P("psi", 0.99977, "1/step", "Table 3, Ψ",
       "decay rate of response neuron synaptic weights (Eq. 9)",
       range=(0.0, 1.0, _OPEN, _CLOSED), kernel=True,
       fit=Fit("log1m", 0.9, 1 - 1e-6, 0.99, 0.9999, tune=True),
       search=Search(9, 1e-5, 1e-2, log=True, complement=True)),
    _P("omega", 0.6, "", "Table 3, Ω", "Hebbian learning threshold on P (Eq. 9)", kernel=True,
       fit=Fit("linear", 0.05, 1.15, 0.2, 1.0, tune=True), search=Search(10, 0.2, 1.1)),
    _P("lambda_pos", 0.16, "", "Table 3, λ_pos",
       "Hebbian constant when P is below the threshold (Eq. 9)",
       range=(0.0, _INF, _CLOSED, _OPEN), kernel=True,
       fit=Fit("log", 1e-3, 10.0, 0.01, 1.0, tune=True), search=Search(11, 0.01, 2.0, log=True)),
    _P("lambda_neg", 2.0, "", "Table 3, λ_neg",
       "Hebbian constant when P is above the threshold (Eq. 9)",
       range=(0.0, _INF, _CLOSED, _OPEN), kernel=True,
       fit=Fit("log", 1e-3, 10.0, 0.01, 1.0, tune=True), search=Search(12, 0.1, 10.0, log=True)),
    _P("v_us", 0.2, "", "Table 3, V[US]", "fixed weight of the US input of P (Eq. 4)",
       range=(-1.0, 1.0, _CLOSED, _CLOSED), kernel=True, search=Search(13, 0.05, 1.0)),
    _P("us_intensity", 6.0, "", "Table 3, US intensity", "intensity of the US",
       search=Search(14, 1.0, 10.0)),
    _P("cs_intensity", 1.0, "", "Table 3, CS intensity", "intensity of a sensor CS",
       search=Search(15, 0.25, 2.0)),
    _P("cx_intensity", 0.15, "", "Table 3, CX intensity", "intensity of the context CS (always on)",
       range=(0.0, _INF, _CLOSED, _OPEN), search=Search(16, 0.05, 1.0)),
    # --- Table 2: one move, in time steps ------------------------------------------------------
    _P("move_steps", 60, "steps", "Table 2, Move", "time steps of one move", kind="int",
       int_min=1),
    _P("cs_steps", 25, "steps", "Table 2, CS", "sensor CSs shown in steps 0 .. cs_steps-1",
       kind="int", int_min=1),
    _P("response_steps", 5, "steps", "Table 2, Response", "an executed response lasts this long",
       kind="int", int_min=1),
    _P("us_steps", 10, "steps", "Table 2, US", "the US lasts this long", kind="int"),
    # --- §4.3 exploration ----------------------------------------------------------------------
    _P("explore_noise", 5.0, "", "§4.3", "the noise level is raised from 0 to this (Eq. 8)",
       range=(0.0, _INF, _CLOSED, _OPEN), kernel=True, search=Search(18, 0.0, 10.0)),
    _P("explore_noise_step", 15, "steps", "§4.3",
       "if in the first this-many time steps no action is executed, the noise is raised",
       kind="int"),
    _P("random_response_prob", 0.4, "", "§4.3",
       "probability of a random response in the first trials",
       range=(0.0, 1.0, _CLOSED, _CLOSED), search=Search(19, 0.0, 0.6)),
    _P("random_response_trials", 30, "trials", "§4.3",
       "random responses in trials 0 .. this-1, then probability 0", kind="int"),
    # --- readings of the paper's silences (docs/model.md, "Readings") --------------------------
    _P("trace_reset", "move", "", "reading R20",
       "traces reset at each \"move\" (default), each \"trial\", or \"never\"", kind="choice",
       choices=("move", "trial", "never"),
       search=Search(20, choices=("move", "trial", "never"))),
    _P("vx_max", 10.0, "", "§3.2", "VX values are bounded between vx_max and -vx_max",
       kernel=True),
    _P("w_bound", "clip", "", "reading R11",
       "response weights W \"clip\"ped to ±w_max, or \"none\"", kind="choice",
       choices=("clip", "none"), search=Search(21, choices=("clip", "none"))),
    _P("w_max", 1.0, "", "reading R11", "bound of |W| (same range as V, Eq. 7)", kernel=True,
       search=Search(17, 0.5, 10.0, log=True)),
    _P("w_init", 0.0, "", "reading R12", "initial response weights (VX starts at 0)",
       range=(-_INF, _INF, _OPEN, _OPEN)),
    _P("w_init_sd", 0.0, "", "reading R12",
       "sd of Gaussian jitter on the initial W (0: every agent alike)",
       range=(0.0, _INF, _CLOSED, _OPEN)),
    _P("phi", 1.0, "", "reading R10", "φ of Eq. 9, which the paper never gives a value",
       kernel=True),
    _P("noise_dist", "gaussian", "", "reading R7",
       "noise(n) of Eq. 8: \"gaussian\" (sd = level) or \"uniform\" (±level)", kind="choice",
       choices=("gaussian", "uniform"), search=Search(23, choices=("gaussian", "uniform"))),
    _P("no_response", "random", "", "reading R18",
       "no response by the end of the CS window: \"random\" or \"wasted\"", kind="choice",
       choices=("random", "wasted"), search=Search(22, choices=("random", "wasted"))),
)
del _P

PARAM_BY_NAME: dict[str, Param] = {p.name: p for p in PARAMS}

#: Valid ranges of the per-agent numbers: (low, high, low_inclusive, high_inclusive).
RANGES: dict[str, tuple[float, float, bool, bool]] = {
    p.name: p.range for p in PARAMS if p.kind == "number"}
#: The per-agent numbers, in table order (also the fields of TensorParams).
NUMERIC_FIELDS: tuple[str, ...] = tuple(RANGES)
#: The fixed options (timing, schedule, readings): one value for a whole batch.
OPTION_FIELDS: tuple[str, ...] = tuple(p.name for p in PARAMS if p.kind != "number")
#: Rows of the compiled kernel's packed (len(KERNEL_PARAMS), B) table, in this order
#: (zltorch/kernels/zl_params.h is generated from it, see :func:`kernel_header`).
KERNEL_PARAMS: tuple[str, ...] = tuple(p.name for p in PARAMS if p.kernel)

_CHOICES = {p.name: p.choices for p in PARAMS if p.kind == "choice"}
_INT_MIN = {p.name: p.int_min for p in PARAMS if p.kind == "int"}


def kernel_header() -> str:
    """The text of zltorch/kernels/zl_params.h: the enum ZP_* of the packed table's rows."""
    rows = ",\n".join(f"    ZP_{n.upper()}" for n in KERNEL_PARAMS)
    names = " ".join(KERNEL_PARAMS)
    return ("/* Generated from zltorch.params.PARAMS by zltorch.params.kernel_header(); do not "
            "edit.\n   Rows of the packed (ZP_COUNT, B) parameter table. */\n"
            "#ifndef ZL_PARAMS_H\n#define ZL_PARAMS_H\n"
            f"enum {{\n{rows},\n    ZP_COUNT\n}};\n"
            f"#define ZL_PARAM_NAMES \"{names}\"\n"
            "#endif\n")


# ------------------------------------------------------------------------------------------------
# Scales of fitting (the "1 - ψ on a log scale" trick, once)
# ------------------------------------------------------------------------------------------------
def to_scale(scale: str, value):
    """A natural value on a fitting scale: log(v), log(1 - v) ("log1m") or v.  Floats or tensors."""
    if scale == "log":
        return torch.log(value) if isinstance(value, torch.Tensor) else math.log(value)
    if scale == "log1m":
        return torch.log(1 - value) if isinstance(value, torch.Tensor) else math.log(1 - value)
    if scale == "linear":
        return value
    raise ValueError(f"fitting scale {scale!r}; expected 'linear', 'log' or 'log1m'")


def from_scale(scale: str, z):
    """Inverse of :func:`to_scale`."""
    if scale == "log":
        return torch.exp(z) if isinstance(z, torch.Tensor) else math.exp(z)
    if scale == "log1m":
        return 1 - (torch.exp(z) if isinstance(z, torch.Tensor) else math.exp(z))
    if scale == "linear":
        return z
    raise ValueError(f"fitting scale {scale!r}; expected 'linear', 'log' or 'log1m'")


#: The complement prefix: a search dimension ``1-psi`` searches 1 - ψ (the "log1m" scale).
COMPLEMENT = "1-"


def _describe_range(name: str) -> str:
    lo, hi, lo_in, hi_in = RANGES[name]
    return f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"


def _in_range(value: torch.Tensor | float, name: str) -> Any:
    lo, hi, lo_in, hi_in = RANGES[name]
    v = torch.as_tensor(value, dtype=torch.float64)
    ok_lo = (v >= lo) if lo_in else (v > lo)
    ok_hi = (v <= hi) if hi_in else (v < hi)
    return ok_lo & ok_hi


# ------------------------------------------------------------------------------------------------
# ZLParams, ZLOptions and TensorParams, built from the table
# ------------------------------------------------------------------------------------------------
def _check_number(name: str, value: Any, sizes: set[int]) -> None:
    if isinstance(value, torch.Tensor):
        if value.dim() == 1:
            sizes.add(value.shape[0])
        elif value.dim() != 0:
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


def _check_options(owner: str, o: Any) -> None:
    """The checks of the fixed options (choices, integers, the timing of one move)."""
    for name, choices in _CHOICES.items():
        if getattr(o, name) not in choices:
            raise ValueError(f"{owner}.{name}: {getattr(o, name)!r}; expected one of {choices}")
    for name, low in _INT_MIN.items():
        v = getattr(o, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ValueError(f"{owner}.{name}: {v!r}; expected a non-negative int")
        if v < low:
            raise ValueError(f"{owner}.{name}: {v!r}; expected an int >= {low}")
    # The latest response starts at the last CS step and the US must fit inside the move.
    if o.cs_steps + o.response_steps + o.us_steps > o.move_steps:
        raise ValueError(
            f"{owner}: cs_steps + response_steps + us_steps = "
            f"{o.cs_steps + o.response_steps + o.us_steps} exceeds move_steps = "
            f"{o.move_steps}; a response at the end of the CS window must be followed by its "
            f"US inside the move")
    if o.explore_noise_step > o.cs_steps:
        raise ValueError(f"{owner}.explore_noise_step: {o.explore_noise_step}; expected "
                         f"<= cs_steps = {o.cs_steps}")


def _field_type(p: Param) -> Any:
    return {"number": Number, "int": int, "choice": str}[p.kind]


class _ZLParamsMethods:
    """The methods of :class:`ZLParams` (its fields come from :data:`PARAMS`)."""

    def __post_init__(self) -> None:
        sizes: set[int] = set()
        for name in NUMERIC_FIELDS:
            _check_number(name, getattr(self, name), sizes)
        if len(sizes) > 1:
            raise ValueError(f"ZLParams: per-agent tensors have different lengths {sorted(sizes)}; "
                             f"all (B,) tensors must share one B")
        _check_options("ZLParams", self)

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

    def options(self) -> "ZLOptions":
        """The fixed options (timing, §4.3 schedule, readings), one value for the whole batch."""
        return ZLOptions(**{name: getattr(self, name) for name in OPTION_FIELDS})

    def needs_grad(self) -> bool:
        """Whether any per-agent parameter tensor requires grad."""
        return any(isinstance(v := getattr(self, name), torch.Tensor) and v.requires_grad
                   for name in NUMERIC_FIELDS)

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
        """Every numeric field as a tensor of shape (batch,), with the fixed options: the one
        parameter object of the batched step (:func:`zltorch.network.zl_step`)."""
        own = self.batch_size()
        if own is not None and own != batch:
            raise ValueError(f"ZLParams holds per-agent tensors of length {own}, but the batch has "
                             f"{batch} agents")
        out = {}
        for name in NUMERIC_FIELDS:
            v = getattr(self, name)
            t = torch.as_tensor(v, dtype=dtype, device=device)
            out[name] = t.expand(batch) if t.dim() == 0 else t.to(dtype)
        return TensorParams(**out, options=self.options())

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
            for name in OPTION_FIELDS:
                if getattr(s, name) != getattr(base, name):
                    raise ValueError(f"ZLParams.stack: option {name} differs between sets "
                                     f"({getattr(base, name)!r} vs {getattr(s, name)!r})")
        changes = {}
        for name in NUMERIC_FIELDS:
            vals = [getattr(s, name) for s in sets]
            if any(isinstance(v, torch.Tensor) and v.dim() > 0 for v in vals):
                raise ValueError("ZLParams.stack: takes scalar parameter sets only")
            if len({float(v) for v in vals}) > 1:
                changes[name] = torch.tensor([float(v) for v in vals], dtype=torch.float64)
        return base.replace(**changes)


def _doc_lines(kinds: tuple[str, ...]) -> str:
    return "\n".join(f"    {p.name} = {p.default!r}: {p.source}, {p.doc}"
                     + (f" [{p.unit}]" if p.unit else "") for p in PARAMS if p.kind in kinds)


ZLParams = dataclasses.make_dataclass(
    "ZLParams", [(p.name, _field_type(p), dataclasses.field(default=p.default)) for p in PARAMS],
    bases=(_ZLParamsMethods,), frozen=True,
    namespace={"__module__": __name__, "__doc__": (
        "Constants of the ZL network (Table 3), of one move (Table 2), of exploration (§4.3), and "
        "the options that the paper's silences need; the fields are the rows of "
        ":data:`zltorch.params.PARAMS`.  See the module docstring for per-agent tensors.\n\n"
        "Fields::\n\n" + _doc_lines(("number", "int", "choice")) + "\n")})


def _options_post_init(self) -> None:
    _check_options("ZLOptions", self)


ZLOptions = dataclasses.make_dataclass(
    "ZLOptions", [(p.name, _field_type(p), dataclasses.field(default=p.default))
                  for p in PARAMS if p.kind != "number"],
    frozen=True, namespace={"__module__": __name__, "__post_init__": _options_post_init,
                            "__doc__": (
        "The fixed options of a batch: the timing of one move (Table 2), the integers of the "
        "§4.3 schedule and the readings; one value for every agent (``ZLParams.options()``)."
        "\n\nFields::\n\n" + _doc_lines(("int", "choice")) + "\n")})

TensorParams = dataclasses.make_dataclass(
    "TensorParams", [(name, torch.Tensor) for name in NUMERIC_FIELDS]
    + [("options", ZLOptions, dataclasses.field(default_factory=ZLOptions))],
    namespace={"__module__": __name__, "__doc__": (
        "The one parameter object of the batched step: every per-agent number of "
        ":class:`ZLParams` as a (B,) tensor (``ZLParams.as_tensors``), and the fixed "
        "``options`` (:class:`ZLOptions`).")})


if __name__ == "__main__":      # python -m zltorch.params: regenerate kernels/zl_params.h
    from pathlib import Path
    _out = Path(__file__).resolve().parent / "kernels" / "zl_params.h"
    _out.write_text(kernel_header())
    print(f"wrote {_out}")
