"""The parameter table of the Zanutto-Lew network: every parameter declared ONCE.

:data:`PARAMS` holds, per parameter, its name, Table 2/3 default (Gutnisky & Zanutto 2004), unit,
source, meaning, valid range, kind (per-agent number or fixed option), row of the compiled kernel,
fitting scale and bounds, and controller-search dimension.  This module derives from it what needs
no ZLParams: :data:`RANGES`, the field lists, the kernel's row order (:data:`KERNEL_PARAMS`,
:func:`kernel_header`) and the fitting scales; :mod:`zltorch.params` builds ZLParams, ZLOptions and
TensorParams from it and exports every name of this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import torch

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
    """The parameter's dimension in the controller search (zltorch.search.evaluate).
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
#: the generated zl_params.h), the fitting space (zltorch.studies.search_space.FIT_SPACE and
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
       range=(-_INF, _INF, _OPEN, _OPEN), fit=Fit("linear", -1.0, 1.0, -0.5, 0.5)),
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
    # --- extensions of the paper (docs/model.md, "Extensions"); their defaults are the paper ---
    _P("turn_us", 0.0, "", "extension E1 (issue 22)",
       "aversive US a turn brings when it does not collide (in the units of us_intensity; "
       "0: none, the paper): a cost of moves that make no forward progress, against spinning",
       range=(0.0, _INF, _CLOSED, _OPEN)),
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


def describe_range(name: str) -> str:
    lo, hi, lo_in, hi_in = RANGES[name]
    return f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"


def _in_range(value: torch.Tensor | float, name: str) -> Any:
    lo, hi, lo_in, hi_in = RANGES[name]
    v = torch.as_tensor(value, dtype=torch.float64)
    ok_lo = (v >= lo) if lo_in else (v > lo)
    ok_hi = (v <= hi) if hi_in else (v < hi)
    return ok_lo & ok_hi
