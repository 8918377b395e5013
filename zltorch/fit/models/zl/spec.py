"""The relaxed ZL choice model's declarations: the fitted parameters and their transforms, the
relaxation, the base parameters and the task mapping (docs/fitting.md, "Fitting choice data by
gradient"); used by the likelihood (zltorch.fit.models.zl.likelihood, which re-exports every name)
and the fused kernel's wrapper (zltorch.fit.models.zl.fused).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import torch

from zltorch.network import Relaxation
from zltorch.params import RANGES, ZLParams
from zltorch.studies.search_space import FIT_DIMENSIONS, Dimension as FitParam, SearchSpace

from .gng_readings import GngReading

__all__ = [
    "FitParam", "FIT_SPACE", "DEFAULT_FIT", "DEFAULT_RELAX", "TaskMapping", "FITTING_BASE",
    "OUTCOME_US", "CHOICE_RULES", "CHOICE_TASK_FIT", "CHOICE_TASK_SPACE", "GNG_TASK_SPACE",
    "default_fit",
    "rule_param", "parse_fit_names", "check_names", "theta_to_values", "values_to_theta",
    "zl_params_from_values", "ZLChoiceSpec",
]

# ------------------------------------------------------------------------------------------------
# The declared parameter space
# ------------------------------------------------------------------------------------------------
#: The fittable parameters: every ZL parameter with a ``fit`` row in the table
#: (zltorch.params.PARAMS, derived in zltorch.studies.search_space.FIT_DIMENSIONS, the same bounds
#: as Optuna's default space) and the two of the choice rule.  Ψ is fitted as log(1 - ψ).
FIT_SPACE: dict[str, FitParam] = {
    **FIT_DIMENSIONS,
    "temperature": FitParam("temperature", 0.01, 10.0, True, default=0.3, sample_low=0.05,
                            sample_high=1.0,
                            doc="softmax temperature of the choice rule on Y(t*)"),
    "choice_noise": FitParam("choice_noise", 0.005, 2.0, True, default=0.1, sample_low=0.02,
                             sample_high=0.5,
                             doc="sd s of Eq. 8's Gaussian noise in ZL's own choice rule"),
    "lapse": FitParam("lapse", 1e-4, 0.5, True, default=0.01, sample_low=0.005, sample_high=0.1,
                      doc="lapse rate: probability of a uniformly random choice"),
}

#: The choice rules (zltorch.fit.models.zl.likelihood) and the parameter each one adds: the softmax
#: stand-in on Y(t*), or ZL's own rule (Eq. 8 with Gaussian noise, zltorch.fit.models.zl.rule).
CHOICE_RULES: dict[str, str] = {"softmax": "temperature", "zl": "choice_noise"}
_RULE_PARAMS = set(CHOICE_RULES.values()) | {"lapse"}
for _p in FIT_SPACE.values():  # legality against the network's declared ranges
    if _p.field in RANGES:
        _p.validate()
    _lo, _hi = _p.bounds
    assert _lo <= _p.sample_low < _p.sample_high <= _hi, _p

#: The default fitted subset: three learning parameters of Eq. 9 and the choice rule's own
#: parameter (the softmax temperature; with ZL's rule, its noise sd).
DEFAULT_FIT: tuple[str, ...] = ("lambda_pos", "lambda_neg", "psi", "temperature")


#: tune.py's space for a choice task (--task bandit|reversal): the learning parameters of Eq. 9
#: and the choice rule's temperature, with FIT_SPACE's bounds and scales (Ψ searched as 1-psi).
CHOICE_TASK_FIT: tuple[str, ...] = ("lambda_pos", "lambda_neg", "psi", "omega", "eta_i", "eta_d",
                                    "temperature")
CHOICE_TASK_SPACE = SearchSpace((FIT_SPACE[n] for n in CHOICE_TASK_FIT),
                                extra=("temperature", "lapse"))
#: The same for go/no-go, whose network scores its choices by ZL's own rule (the no-go is not
#: firing): the noise sd in place of the temperature (zltorch.fit.models.zl.gng).
GNG_TASK_SPACE = SearchSpace((FIT_SPACE[n] for n in CHOICE_TASK_FIT[:-1] + ("choice_noise",)),
                             extra=("choice_noise", "lapse"))


def default_fit(rule: str = "softmax") -> tuple[str, ...]:
    """DEFAULT_FIT with the parameter of ``rule`` in place of the temperature."""
    return DEFAULT_FIT[:-1] + (rule_param(rule),)


def rule_param(rule: str) -> str:
    """The parameter a choice rule adds ("temperature" or "choice_noise")."""
    if rule not in CHOICE_RULES:
        raise ValueError(f"choice rule {rule!r}; expected one of {tuple(CHOICE_RULES)}")
    return CHOICE_RULES[rule]


def parse_fit_names(spec: Optional[str], rule: str = "softmax") -> tuple[str, ...]:
    """The fitted parameters named by a comma-separated ``spec`` (None: :func:`default_fit`).

    Raises ValueError naming an unknown parameter, or where the choice rule's own parameter
    ('temperature', or 'choice_noise' for the ZL rule) is missing."""
    if spec is None:
        return default_fit(rule)
    names = tuple(s.strip() for s in spec.split(",") if s.strip())
    for n in names:
        if n not in FIT_SPACE:
            raise ValueError(f"unknown parameter {n!r}; known: {', '.join(sorted(FIT_SPACE))}")
    return check_names(names, rule)

#: The relaxation of Eq. 9 used for fitting (docs/fitting.md).
DEFAULT_RELAX = Relaxation(omega_temperature=0.05, mean_field_pick=True)

#: Table 3, with no exploration noise (teacher forcing: the subject's choice is executed).
FITTING_BASE = ZLParams(explore_noise=0.0, random_response_prob=0.0)

OUTCOME_US = ("win_appetitive", "loss_aversive")


@dataclass(frozen=True)
class TaskMapping:
    """How a choice task becomes ZL moves (module docstring).

    outcome_us: "win_appetitive" or "loss_aversive". use_cues: one CS per cue (True), a single
    task CS (False), or decided by the data (None: cues if the data have more than one).
    gng: how go/no-go trials become moves (zltorch.fit.models.zl.gng_readings; outcome_us does not
    apply to them)."""

    outcome_us: str = "win_appetitive"
    use_cues: Optional[bool] = None
    gng: GngReading = GngReading()

    def __post_init__(self):
        if self.outcome_us not in OUTCOME_US:
            raise ValueError(f"TaskMapping.outcome_us: {self.outcome_us!r}; expected one of "
                             f"{OUTCOME_US}")

    @property
    def aversive(self) -> bool:
        return self.outcome_us == "loss_aversive"

    def n_cs(self, n_cues: int) -> int:
        return (n_cues if self._cues(n_cues) else 1) + 1

    def _cues(self, n_cues: int) -> bool:
        return (n_cues > 1) if self.use_cues is None else bool(self.use_cues)

    def cs(self, cues: torch.Tensor, n_cues: int, cs_int: torch.Tensor,
           cx_int: torch.Tensor) -> torch.Tensor:
        """(B, n_cs) CS intensities for cues (B,) long: [cue one-hot or task CS] *
        cs_intensity, then CX."""
        B = cues.shape[0]
        if self._cues(n_cues):
            task = torch.nn.functional.one_hot(cues, n_cues).to(cs_int.dtype)
        else:
            task = torch.ones(B, 1, dtype=cs_int.dtype)
        return torch.cat([task * cs_int[:, None], cx_int[:, None]], dim=1)

    def us(self, outcome: torch.Tensor, us_int: torch.Tensor) -> torch.Tensor:
        """(B,) US intensity of an outcome (B,)."""
        mag = outcome.clamp(min=0) if not self.aversive else (-outcome).clamp(min=0)
        return us_int * mag


# ------------------------------------------------------------------------------------------------
# Transforms
# ------------------------------------------------------------------------------------------------
def check_names(names: Sequence[str], rule: str = "softmax") -> tuple[str, ...]:
    """``names`` as a tuple, or ValueError: an undeclared or repeated name, the rule's own
    parameter missing, or the other rule's parameter present."""
    names = tuple(names)
    for n in names:
        if n not in FIT_SPACE:
            raise ValueError(f"fitted parameter {n!r} is not declared; known: {sorted(FIT_SPACE)}")
    if len(set(names)) != len(names):
        raise ValueError(f"fitted parameters {names} repeat a name")
    own = rule_param(rule)
    if own not in names:
        raise ValueError(f"fitted parameters {names} must include {own!r} (the {rule} rule's)")
    other = [n for n in names if n in CHOICE_RULES.values() and n != own]
    if other:
        raise ValueError(f"{other[0]!r} belongs to another choice rule than {rule!r}")
    return names


def theta_to_values(theta: torch.Tensor, names: Sequence[str]) -> dict[str, torch.Tensor]:
    """(B, k) unconstrained θ -> {name: (B,) natural value}."""
    return {n: FIT_SPACE[n].to_natural(theta[:, i]) for i, n in enumerate(names)}


def values_to_theta(values: dict, names: Sequence[str], dtype=torch.float64) -> torch.Tensor:
    """{name: (B,) value} -> (B, k) θ (values clamped just inside the bounds)."""
    return torch.stack([FIT_SPACE[n].to_theta(values[n]).to(dtype) for n in names], dim=1)


def zl_params_from_values(values: dict, base: ZLParams = FITTING_BASE, rule: str = "softmax"
                          ) -> tuple[ZLParams, torch.Tensor, Optional[torch.Tensor]]:
    """Split fitted values into (ZLParams with per-agent tensors, the choice rule's parameter
    (B,) (the temperature, or the ZL rule's noise sd), lapse or None)."""
    net = {k: v for k, v in values.items() if k not in _RULE_PARAMS}
    return base.replace(**net), values[rule_param(rule)], values.get("lapse")


@dataclass(frozen=True)
class ZLChoiceSpec:
    """One ZL choice model, handed down whole instead of its settings one by one: the fitted
    parameters (``names``, the choice rule's own among them), the base parameters they change,
    the task mapping, the relaxation of Eq. 9 and the choice rule ("softmax" or "zl")."""

    names: tuple[str, ...]
    base: ZLParams = FITTING_BASE
    mapping: TaskMapping = TaskMapping()
    relax: Optional[Relaxation] = DEFAULT_RELAX
    choice_rule: str = "softmax"

    def __post_init__(self):
        object.__setattr__(self, "names", check_names(self.names, self.choice_rule))

    def network(self, values: dict):
        """(ZLParams, rule parameter, lapse) at ``values`` {name: (B,)} (zl_params_from_values)."""
        return zl_params_from_values(values, self.base, self.choice_rule)

