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
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import torch

from ..params import COMPLEMENT, PARAMS, ZLParams
from ..tables import read_table
from .dimension import Dimension, fit_dimension, search_dimension

# Dimension and its derivations live in .dimension; exported here too, beside the spaces.
__all__ = ["Dimension", "fit_dimension", "search_dimension", "SearchSpace", "FIT_DIMENSIONS",
           "DEFAULT_SPACE", "parse_param_override", "load_space_file", "build_space"]


class SearchSpace:
    """An ordered, validated set of :class:`Dimension`\\ s (no two setting the same field)."""

    def __init__(self, dims: Iterable[Dimension], extra: Iterable[str] = ()):
        dims = tuple(dims)
        #: fields searched beside the ZLParams ones (a choice task's ``temperature``): checked for
        #: their bounds only, and kept out of :meth:`params_for` / :meth:`batch_params`
        self.extra = tuple(extra)
        if not dims:
            raise ValueError("search space is empty: give at least one parameter to search "
                             "(e.g. --params mu=0.1:1.0)")
        seen: dict[str, str] = {}
        for d in dims:
            if d.field in self.extra:
                _check_bounds(d)
            else:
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
        """``{name: optuna.distributions.FloatDistribution}``, e.g. for
        ``study.ask(fixed_distributions)``."""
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
        return base.replace(**{k: float(v) for k, v in values.items() if k not in self.extra})

    def extra_values(self, values: Mapping[str, float]) -> dict[str, float]:
        """The values of the :attr:`extra` fields (not ZLParams fields), e.g. the temperature."""
        return {k: float(v) for k, v in values.items() if k in self.extra}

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
    def merged(self, overrides: Mapping[str, Dimension | None],
               replace: bool = False) -> "SearchSpace":
        """A new space: ``overrides`` merged into this one (same name replaced, ``None`` drops),
        or, with ``replace``, only the overrides."""
        if replace:
            return SearchSpace((d for d in overrides.values() if d is not None), self.extra)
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
        return SearchSpace(dims.values(), self.extra)


def _check_bounds(d: Dimension) -> None:
    """The checks of :meth:`Dimension.validate` that do not need a ZLParams field."""
    for what, b in (("low", d.low), ("high", d.high)):
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b):
            raise ValueError(f"search space: {d.name}: {what}={b!r} is not a finite number")
    if not d.low < d.high:
        raise ValueError(f"search space: {d.name}: low={d.low:g} must be < high={d.high:g}")
    if d.log and d.low <= 0:
        raise ValueError(f"search space: {d.name}: a log scale needs low > 0 (got {d.low:g})")


def _field_of(name: str) -> str:
    return name[len(COMPLEMENT):] if name.startswith(COMPLEMENT) else name


#: Every fittable ZL parameter (the table's ``fit`` column), by field name.
FIT_DIMENSIONS: dict[str, Dimension] = {p.name: fit_dimension(p) for p in PARAMS if p.fit}

#: Optuna's default space: the fittable parameters marked ``tune`` in the table, same bounds as
#: the gradient fit.
DEFAULT_SPACE = SearchSpace(FIT_DIMENSIONS[p.name] for p in PARAMS if p.fit and p.fit.tune)


def parse_param_override(text: str, extra: Sequence[str] = ()) -> tuple[str, Dimension | None]:
    """``"name=low:high[:log|lin]"`` -> ``(name, Dimension)``; ``"name=drop"`` -> ``(name,
    None)``."""
    if "=" not in text:
        raise ValueError(f"--params {text!r}: expected name=low:high[:log] (e.g. mu=0.1:1.0, "
                         f"1-psi=1e-5:1e-2:log) or name=drop")
    name, spec = (s.strip() for s in text.split("=", 1))
    if spec.lower() == "drop":
        return name, None
    parts = [p.strip() for p in spec.split(":")]
    if len(parts) not in (2, 3) or (len(parts) == 3
                                    and parts[2].lower() not in ("log", "lin", "linear")):
        raise ValueError(f"--params {text!r}: expected name=low:high[:log|lin]")
    try:
        low, high = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"--params {text!r}: low and high must be numbers") from None
    d = Dimension(name, low, high, log=len(parts) == 3 and parts[2].lower() == "log")
    if d.field in extra:
        _check_bounds(d)
    else:
        d.validate()
    return name, d


def _dim_from_entry(name: str, entry: Any, where: str,
                    extra: Sequence[str] = ()) -> Dimension | None:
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
        raise ValueError(f"{where}: params.{name}: expected {{low, high, log}}, "
                         f"[low, high(, \"log\")] or null (got {entry!r})")
    try:
        if d.field in extra:
            _check_bounds(d)
        else:
            d.validate()
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    return d


def load_space_file(path, extra: Sequence[str] = ()) -> tuple[dict[str, Dimension | None], bool]:
    """Read a JSON (``.json``) or TOML (``.toml``) space file; return ``(overrides, replace)``
    (``extra``: fields allowed beside the ZLParams ones, see :attr:`SearchSpace.extra`)."""
    path = Path(path)
    data = read_table(path, "search-space")
    if (not isinstance(data, Mapping) or "params" not in data
            or not isinstance(data["params"], Mapping)):
        raise ValueError(f"{path}: expected a table/object with a 'params' mapping "
                         f"(see zltorch/studies/search_space.py)")
    unknown = set(data) - {"params", "replace"}
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {sorted(unknown)}; expected 'params' and "
                         "optional 'replace'")
    replace = data.get("replace", False)
    if not isinstance(replace, bool):
        raise ValueError(f"{path}: 'replace' must be true or false")
    dims = {name: _dim_from_entry(name, e, str(path), extra)
            for name, e in data["params"].items()}
    return dims, replace


def build_space(space_file=None, overrides: Sequence[str] = (), only: bool = False,
                base: SearchSpace = DEFAULT_SPACE) -> SearchSpace:
    """The space of a command line: ``base``, then ``space_file`` merged (or replacing, if the file
    says ``replace = true``), then each ``name=low:high[:log]`` override; with ``only`` the
    ``--params`` alone make the space."""
    space = base
    if space_file is not None:
        ov, replace = load_space_file(space_file, base.extra)
        if replace:
            dims = [d for d in ov.values() if d is not None]
            if not dims:
                raise ValueError(f"search space is empty: {space_file} replaces the space with no "
                                 f"parameter")
            space = SearchSpace(dims, base.extra)
        else:
            space = space.merged(ov)
    parsed = dict(parse_param_override(t, base.extra) for t in overrides)
    if only:
        dims = [d for d in parsed.values() if d is not None]
        if not dims:
            raise ValueError("search space is empty: --only needs at least one --params "
                             "name=low:high")
        return SearchSpace(dims, base.extra)
    if parsed:
        space = space.merged(parsed)
    return space
