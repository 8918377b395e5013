"""The search space of the Optuna study (``fitting/tune.py``): which Table 3 parameters, their
ranges and scales, in one place.

A :class:`SearchSpace` is a tuple of :class:`Dimension` ``(name, low, high, log)``, each naming a
numeric field of :class:`~zltorch.params.ZLParams`.  Bounds are checked against
``zltorch.params.RANGES`` (the same table that validates a ZLParams), so a space can never hand the
simulation an illegal value.  A name written ``1-<field>`` searches the *complement* ``1 - value``
instead of the value; the default space searches Ψ (Table 3: 0.99977, a decay rate within a
hair of 1) as ``1-psi`` on a log scale, where equal steps mean equal ratios of the time constant
``1 / (1 - Ψ)``.

The default space is the table's: the ``fit`` column of :data:`zltorch.params.PARAMS` (rows
marked ``tune``), the same bounds as the gradient fit's ``FIT_SPACE``.  Table 3 values for
reference (docs/fitting.md, "Tuning with Optuna")::

    name         low      high    scale  Table 3
    beta         1e-4     0.1     log    0.005
    epsilon      0.05     1.0     lin    0.25
    mu           0.1      1.0     lin    0.35
    eta_i        0.01     5.0     log    0.4
    eta_d        0.01     5.0     log    1.5
    1-psi        1e-6     0.1     log    2.3e-4  (Ψ = 0.99977)
    omega        0.05     1.15    lin    0.6
    lambda_pos   1e-3     10      log    0.16
    lambda_neg   1e-3     10      log    2

Overrides: a JSON or TOML file (``--space FILE``) and ``name=low:high[:log]`` strings
(``--params``).  File format, JSON::

    {"replace": false,
     "params": {"mu": {"low": 0.2, "high": 0.6, "log": false},
                "1-psi": [1e-5, 1e-3, "log"]}}

or TOML::

    replace = false
    [params.mu]
    low = 0.2
    high = 0.6

With ``replace = true`` (or ``--only``) the listed dimensions *are* the space; otherwise they are
merged into the base space (replacing same-named dimensions).  A dimension given as ``null`` / the
string ``"drop"`` (``--params mu=drop``) is removed.  An empty resulting space is a ValueError.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import torch

from ..params import (
    COMPLEMENT,
    NUMERIC_FIELDS,
    PARAMS,
    RANGES,
    Param,
    ZLParams,
    _describe_range,
    from_scale,
    to_scale,
)
from ..tables import read_table

__all__ = ["Dimension", "SearchSpace", "DEFAULT_SPACE", "parse_param_override", "load_space_file",
           "build_space"]

@dataclass(frozen=True)
class Dimension:
    """One searched or fitted parameter: THE search-space type of the gradient fit
    (``zltorch.fit.likelihood.FIT_SPACE``), Optuna tuning (:class:`SearchSpace`), parameter
    recovery and the controller search.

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
            raise ValueError(f"search space: {self.name}: low={self.low:g} must be < high={self.high:g}")
        if self.log and self.low <= 0:
            raise ValueError(f"search space: {self.name}: a log scale needs low > 0 (got {self.low:g})")
        lo, hi, lo_in, hi_in = RANGES[self.field]
        for b in (self.low, self.high):
            v = self.to_value(float(b))
            ok = (v >= lo if lo_in else v > lo) and (v <= hi if hi_in else v < hi)
            if not ok:
                shown = f"{self.name}={b:g} gives {self.field}={v:g}" if self.complement else \
                    f"{self.name}={b:g}"
                raise ValueError(f"search space: {shown} is outside the valid range of "
                                 f"{self.field} {_describe_range(self.field)} (zltorch.params.RANGES)")

    def describe(self) -> str:
        return f"{self.name}={self.low:g}:{self.high:g}{':log' if self.log else ''}"


class SearchSpace:
    """An ordered, validated set of :class:`Dimension`\\ s (no two setting the same field)."""

    def __init__(self, dims: Iterable[Dimension]):
        dims = tuple(dims)
        if not dims:
            raise ValueError("search space is empty: give at least one parameter to search "
                             "(e.g. --params mu=0.1:1.0)")
        seen: dict[str, str] = {}
        for d in dims:
            d.validate()
            if d.field in seen:
                raise ValueError(f"search space: {d.name!r} and {seen[d.field]!r} both set "
                                 f"ZLParams.{d.field}")
            seen[d.field] = d.name
        self.dims = dims

    def __iter__(self):
        return iter(self.dims)

    def __len__(self) -> int:
        return len(self.dims)

    def __getitem__(self, name: str) -> Dimension:
        for d in self.dims:
            if d.name == name:
                return d
        raise KeyError(name)

    @property
    def names(self) -> list[str]:
        return [d.name for d in self.dims]

    def __repr__(self) -> str:
        return f"SearchSpace({', '.join(d.describe() for d in self.dims)})"

    def to_dict(self) -> dict[str, Any]:
        return {"params": {d.name: {"low": d.low, "high": d.high, "log": d.log} for d in self.dims}}

    # -- Optuna --------------------------------------------------------------------------------
    def distributions(self) -> dict[str, Any]:
        """``{name: optuna.distributions.FloatDistribution}``, e.g. for ``study.ask(fixed_distributions)``."""
        import optuna
        return {d.name: optuna.distributions.FloatDistribution(d.low, d.high, log=d.log)
                for d in self.dims}

    def suggest(self, trial) -> dict[str, float]:
        """Ask an Optuna trial for every dimension; return ``{field: ZLParams value}``."""
        return {d.field: d.to_value(trial.suggest_float(d.name, d.low, d.high, log=d.log))
                for d in self.dims}

    def values_from_trial_params(self, params: Mapping[str, float]) -> dict[str, float]:
        """``{field: value}`` from an Optuna trial's ``params`` (searched names)."""
        return {d.field: d.from_trial(params[d.name]) for d in self.dims if d.name in params}

    def params_for(self, values: Mapping[str, float], base: ZLParams | None = None) -> ZLParams:
        """One scalar ZLParams: ``base`` with the searched fields set to ``values``."""
        base = ZLParams() if base is None else base
        return base.replace(**{k: float(v) for k, v in values.items()})

    def batch_params(self, sets: Sequence[Mapping[str, float]], reps: int = 1,
                     base: ZLParams | None = None) -> ZLParams:
        """One ZLParams for ``K = len(sets)`` parameter sets x ``reps`` repetitions: every searched
        field a ``(K * reps,)`` float64 tensor, set k occupying agents ``k*reps .. k*reps+reps-1``
        (``torch.repeat_interleave``); unsearched fields stay those of ``base``."""
        if not sets:
            raise ValueError("batch_params: no parameter sets")
        if reps < 1:
            raise ValueError(f"batch_params: reps={reps}; expected >= 1")
        base = ZLParams() if base is None else base
        changes = {}
        for d in self.dims:
            col = torch.tensor([float(s[d.field]) for s in sets], dtype=torch.float64)
            changes[d.field] = torch.repeat_interleave(col, reps)
        return base.replace(**changes)

    # -- construction --------------------------------------------------------------------------
    def merged(self, overrides: Mapping[str, Dimension | None], replace: bool = False) -> "SearchSpace":
        """A new space: ``overrides`` merged into this one (same name replaced, ``None`` drops),
        or, with ``replace``, only the overrides."""
        if replace:
            return SearchSpace(d for d in overrides.values() if d is not None)
        dims = {d.name: d for d in self.dims}
        for name, d in overrides.items():
            same_field = [o for o in dims if _field_of(o) == _field_of(name)]
            if d is None and not same_field:
                raise ValueError(f"search space: cannot drop {name!r}: not in the space "
                                 f"({', '.join(dims) or 'empty'})")
            # an override of "psi" replaces a "1-psi" dimension and vice versa
            for other in same_field:
                del dims[other]
            if d is not None:
                dims[name] = d
        return SearchSpace(dims.values())


def _field_of(name: str) -> str:
    return name[len(COMPLEMENT):] if name.startswith(COMPLEMENT) else name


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


#: Every fittable ZL parameter (the table's ``fit`` column), by field name.
FIT_DIMENSIONS: dict[str, Dimension] = {p.name: fit_dimension(p) for p in PARAMS if p.fit}

#: Optuna's default space: the fittable parameters marked ``tune`` in the table, same bounds as
#: the gradient fit.
DEFAULT_SPACE = SearchSpace(FIT_DIMENSIONS[p.name] for p in PARAMS if p.fit and p.fit.tune)


def parse_param_override(text: str) -> tuple[str, Dimension | None]:
    """``"name=low:high[:log|lin]"`` -> ``(name, Dimension)``; ``"name=drop"`` -> ``(name, None)``."""
    if "=" not in text:
        raise ValueError(f"--params {text!r}: expected name=low:high[:log] (e.g. mu=0.1:1.0, "
                         f"1-psi=1e-5:1e-2:log) or name=drop")
    name, spec = (s.strip() for s in text.split("=", 1))
    if spec.lower() == "drop":
        return name, None
    parts = [p.strip() for p in spec.split(":")]
    if len(parts) not in (2, 3) or (len(parts) == 3 and parts[2].lower() not in ("log", "lin", "linear")):
        raise ValueError(f"--params {text!r}: expected name=low:high[:log|lin]")
    try:
        low, high = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"--params {text!r}: low and high must be numbers") from None
    d = Dimension(name, low, high, log=len(parts) == 3 and parts[2].lower() == "log")
    d.validate()
    return name, d


def _dim_from_entry(name: str, entry: Any, where: str) -> Dimension | None:
    if entry is None or (isinstance(entry, str) and entry.lower() == "drop"):
        return None
    if isinstance(entry, Mapping):
        unknown = set(entry) - {"low", "high", "log"}
        if unknown or "low" not in entry or "high" not in entry:
            raise ValueError(f"{where}: params.{name}: expected keys low, high and optional log "
                             f"(got {sorted(entry)})")
        log = entry.get("log", False)
        if not isinstance(log, bool):
            raise ValueError(f"{where}: params.{name}: log must be true or false")
        d = Dimension(name, entry["low"], entry["high"], log)
    elif isinstance(entry, (list, tuple)) and len(entry) in (2, 3):
        log = len(entry) == 3 and entry[2] in ("log", True)
        d = Dimension(name, entry[0], entry[1], log)
    else:
        raise ValueError(f"{where}: params.{name}: expected {{low, high, log}}, [low, high(, \"log\")] "
                         f"or null (got {entry!r})")
    try:
        d.validate()
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    return d


def load_space_file(path) -> tuple[dict[str, Dimension | None], bool]:
    """Read a JSON (``.json``) or TOML (``.toml``) space file; return ``(overrides, replace)``."""
    path = Path(path)
    data = read_table(path, "search-space")
    if not isinstance(data, Mapping) or "params" not in data or not isinstance(data["params"], Mapping):
        raise ValueError(f"{path}: expected a table/object with a 'params' mapping "
                         f"(see zltorch/fit/search_space.py)")
    unknown = set(data) - {"params", "replace"}
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {sorted(unknown)}; expected 'params' and optional 'replace'")
    replace = data.get("replace", False)
    if not isinstance(replace, bool):
        raise ValueError(f"{path}: 'replace' must be true or false")
    return {name: _dim_from_entry(name, e, str(path)) for name, e in data["params"].items()}, replace


def build_space(space_file=None, overrides: Sequence[str] = (), only: bool = False,
                base: SearchSpace = DEFAULT_SPACE) -> SearchSpace:
    """The space of a command line: ``base``, then ``space_file`` merged (or replacing, if the file
    says ``replace = true``), then each ``name=low:high[:log]`` override; with ``only`` the
    ``--params`` alone make the space."""
    space = base
    if space_file is not None:
        ov, replace = load_space_file(space_file)
        if replace:
            dims = [d for d in ov.values() if d is not None]
            if not dims:
                raise ValueError(f"search space is empty: {space_file} replaces the space with no "
                                 f"parameter")
            space = SearchSpace(dims)
        else:
            space = space.merged(ov)
    parsed = dict(parse_param_override(t) for t in overrides)
    if only:
        dims = [d for d in parsed.values() if d is not None]
        if not dims:
            raise ValueError("search space is empty: --only needs at least one --params name=low:high")
        return SearchSpace(dims)
    if parsed:
        space = space.merged(parsed)
    return space
