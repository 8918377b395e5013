"""The one search-space type, :class:`Dimension`: one searched or fitted parameter of the gradient
fit, Optuna tuning, parameter recovery and the controller search, and its derivation from the
parameter table (:func:`fit_dimension`, :func:`search_dimension`).

A name written ``1-<field>`` searches the *complement* ``1 - value`` (Ψ is searched as ``1-psi``
on a log scale, the "log1m" fitting scale).  :mod:`zltorch.studies.search_space` builds spaces of
them and exports this module's names too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from ..params import (
    COMPLEMENT,
    NUMERIC_FIELDS,
    RANGES,
    Param,
    describe_range,
    from_scale,
    to_scale,
)

__all__ = ["Dimension", "fit_dimension", "search_dimension"]


@dataclass(frozen=True)
class Dimension:
    """One searched or fitted parameter: THE search-space type of the gradient fit
    (``zltorch.fit.models.zl.likelihood.FIT_SPACE``), Optuna tuning (:class:`SearchSpace`),
    parameter recovery and the controller search.

    ``name`` is a parameter field, or ``1-<field>`` to search ``1 - value`` (the "log1m" scale of
    the fit: Ψ is searched as ``1-psi`` on a log scale); values are drawn in ``[low, high]`` (of
    the searched quantity), uniformly or log-uniformly (``log=True``), or among ``choices`` (a
    categorical reading option).  ``default``, ``sample_low`` and ``sample_high`` (natural
    values) are the start of the gradient fit and the box that recovery draws true values from.
    The ZL dimensions are derived from the table :data:`zltorch.params.PARAMS`
    (:func:`fit_dimension`, :func:`search_dimension`)."""

    name: str
    low: float = 0.0
    high: float = 1.0
    log: bool = False
    choices: tuple = ()
    default: Any = None
    sample_low: Any = None
    sample_high: Any = None
    doc: str = ""

    @property
    def field(self) -> str:
        """The parameter field this dimension sets."""
        return self.name[len(COMPLEMENT):] if self.complement else self.name

    @property
    def complement(self) -> bool:
        return self.name.startswith(COMPLEMENT)

    @property
    def scale(self) -> str:
        """The fitting scale: "log", "log1m" (log of 1 - value) or "linear"."""
        if self.log:
            return "log1m" if self.complement else "log"
        return "linear"

    @property
    def bounds(self) -> tuple[float, float]:
        """(low, high) of the parameter's natural value (for ``1-psi``: 1 - high, 1 - low)."""
        return (1.0 - self.high, 1.0 - self.low) if self.complement else (self.low, self.high)

    def to_value(self, x: float) -> float:
        """The parameter value for a searched value ``x``."""
        return 1.0 - x if self.complement else x

    def from_value(self, v: float) -> float:
        """The searched value for a parameter value ``v`` (inverse of :meth:`to_value`)."""
        return 1.0 - v if self.complement else v

    searched = from_value

    def from_trial(self, x: Any) -> Any:
        """The parameter value for an Optuna trial's ``params[self.name]``: a categorical choice
        as it is, a searched number through :meth:`to_value`."""
        return x if self.choices else self.to_value(float(x))

    def suggest(self, trial) -> Any:
        """Ask an Optuna trial; return the parameter value."""
        if self.choices:
            return trial.suggest_categorical(self.name, list(self.choices))
        return self.to_value(trial.suggest_float(self.name, self.low, self.high, log=self.log))

    # -- the gradient fit's unconstrained coordinate theta: value = ends[0] + (ends[1] - ends[0])
    #    * sigmoid(theta) on the fitting scale --------------------------------------------------
    def _ends(self) -> tuple[float, float]:
        if self.complement:     # the natural value runs 1 - high .. 1 - low
            if self.log:        # log(1 - natural) runs log(high) .. log(low)
                return math.log(self.high), math.log(self.low)
            return 1 - self.high, 1 - self.low
        return to_scale(self.scale, self.low), to_scale(self.scale, self.high)

    def to_natural(self, theta: torch.Tensor) -> torch.Tensor:
        a, b = self._ends()
        return from_scale(self.scale, a + (b - a) * torch.sigmoid(theta))

    def to_unit(self, value) -> torch.Tensor:
        """Position in [0, 1] between the bounds on the fitting scale (sigmoid(θ))."""
        a, b = self._ends()
        return (self.fitting_scale(value) - a) / (b - a)

    def to_theta(self, value) -> torch.Tensor:
        u = self.to_unit(value).clamp(1e-6, 1 - 1e-6)
        return torch.log(u) - torch.log1p(-u)

    def fitting_scale(self, value) -> torch.Tensor:
        """The value on the scale it is fitted on (log, log(1-v) or linear), for correlations."""
        return to_scale(self.scale, torch.as_tensor(value, dtype=torch.float64))

    def validate(self) -> None:
        """Raise ValueError (naming the dimension) for an unknown field or bounds outside RANGES."""
        if self.field not in NUMERIC_FIELDS:
            raise ValueError(
                f"search space: {self.name!r} is not a numeric ZLParams field; known: "
                f"{', '.join(NUMERIC_FIELDS)} (or '1-<field>' to search the complement)")
        for what, b in (("low", self.low), ("high", self.high)):
            if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b):
                raise ValueError(f"search space: {self.name}: {what}={b!r} is not a finite number")
        if not self.low < self.high:
            raise ValueError(f"search space: {self.name}: low={self.low:g} must be < "
                             f"high={self.high:g}")
        if self.log and self.low <= 0:
            raise ValueError(f"search space: {self.name}: a log scale needs low > 0 (got "
                             f"{self.low:g})")
        lo, hi, lo_in, hi_in = RANGES[self.field]
        for b in (self.low, self.high):
            v = self.to_value(float(b))
            ok = (v >= lo if lo_in else v > lo) and (v <= hi if hi_in else v < hi)
            if not ok:
                shown = f"{self.name}={b:g} gives {self.field}={v:g}" if self.complement else \
                    f"{self.name}={b:g}"
                raise ValueError(f"search space: {shown} is outside the valid range of "
                                 f"{self.field} {describe_range(self.field)} "
                                 "(zltorch.params.RANGES)")

    def describe(self) -> str:
        return f"{self.name}={self.low:g}:{self.high:g}{':log' if self.log else ''}"


def fit_dimension(p: Param) -> Dimension:
    """The fitting dimension of a row of the parameter table (its ``fit`` column): a "log1m"
    parameter is searched as ``1-<name>`` on a log scale."""
    f = p.fit
    if f.scale == "log1m":
        return Dimension(COMPLEMENT + p.name, 1 - f.high, 1 - f.low, True, default=p.default,
                         sample_low=f.sample_low, sample_high=f.sample_high, doc=p.doc)
    return Dimension(p.name, f.low, f.high, f.scale == "log", default=p.default,
                     sample_low=f.sample_low, sample_high=f.sample_high, doc=p.doc)


def search_dimension(p: Param) -> Dimension:
    """The controller-search dimension of a row of the parameter table (its ``search`` column)."""
    s = p.search
    if s.choices:
        return Dimension(p.name, choices=tuple(s.choices))
    return Dimension((COMPLEMENT if s.complement else "") + p.name, s.low, s.high, s.log)
