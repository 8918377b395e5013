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
from dataclasses import fields
from typing import Any, Mapping, Union

import torch

# The table and what derives from it without ZLParams live in .table; every name is exported here
# too, so that ``zltorch.params`` stays the one place to import a parameter name from.
from .table import (
    _CHOICES,
    _INT_MIN,
    COMPLEMENT,
    KERNEL_PARAMS,
    NUMERIC_FIELDS,
    OPTION_FIELDS,
    PARAM_BY_NAME,
    PARAMS,
    RANGES,
    Fit,
    Param,
    Search,
    _in_range,
    describe_range,
    from_scale,
    kernel_header,
    to_scale,
)

__all__ = [
    "PARAMS", "PARAM_BY_NAME", "Param", "Fit", "Search", "RANGES", "NUMERIC_FIELDS",
    "OPTION_FIELDS", "KERNEL_PARAMS", "kernel_header", "to_scale", "from_scale", "COMPLEMENT",
    "Number", "ZLParams", "ZLOptions", "TensorParams",
]

Number = Union[float, int, torch.Tensor]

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
                f"{idx}) is outside the valid range {describe_range(name)}")
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(value) or not bool(_in_range(value, name)):
            raise ValueError(f"ZLParams.{name}: value {value!r} is outside the valid range "
                             f"{describe_range(name)}")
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
