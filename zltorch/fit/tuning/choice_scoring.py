"""A tune.py round on a choice task (``fitting/tune.py --task bandit|reversal|gng``): the
simulated successes of relaxed-ZL sets on a design of :mod:`zltorch.fit.data.success`, their
scorer against a reference curve, and the distance of a study's best set from the generating
parameters of a simulated reference."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from zltorch.studies.ask_tell import block_seed

from ..data.success import ChoiceDesign, gng_success
from ..models.zl.model import simulate_zl_gng
from ..models.zl.simulate import simulate_zl_bandit
from ..models.zl.spec import DEFAULT_RELAX, FITTING_BASE, TaskMapping
from .objectives import Reference, fit_nll

__all__ = ["simulate_successes", "ChoiceTaskScorer", "reference_design", "generating_file",
           "load_generating", "compare_to_generating", "generating_distance", "base_value"]


# ----------------------------------------------------------------------------------------------
# simulation
def simulate_successes(values: dict, design: ChoiceDesign, seed: int, base=None):
    """Simulate B relaxed-ZL agents (values {field: (B,)}, the choice rule's parameter included)
    on ``design`` in ONE kernel call (:func:`~zltorch.fit.models.zl.likelihood.simulate_zl_bandit`;
    go/no-go:
    :func:`~zltorch.fit.models.zl.model.simulate_zl_gng`, ZL's own rule); return ``(ChoiceData,
    success (B, T))`` (go/no-go: in the cue-major presentation layout)."""
    B = next(iter(values.values())).shape[0]
    if design.task == "gng":
        data = simulate_zl_gng(values, design.gng_design(), torch.Generator().manual_seed(
            int(seed)), base=FITTING_BASE if base is None else base, mapping=TaskMapping(),
            relax=DEFAULT_RELAX)
        return data, gng_success(data)[0]
    table = design.schedule()[:, None, :].expand(design.trials, B, design.n_arms).contiguous()
    g = torch.Generator().manual_seed(int(seed))
    data = simulate_zl_bandit(values, table, design.trials, generator=g,
                              base=FITTING_BASE if base is None else base)
    return data, data.responses == design.best_arm()[None, :]


class ChoiceTaskScorer:
    """The ``score`` / ``record`` pair of one tune.py round on a choice task, as
    :class:`~zltorch.fit.tuning.objectives.CurveScorer` for the arena: block ``b`` simulates the
    ``len(alive) * sizes[b]`` agents of the alive sets in ONE ``simulate_zl_bandit`` call; a set's
    value is the fit NLL of the reference under its success counts pooled over its blocks."""

    def __init__(self, cfg, ref: Reference, design: ChoiceDesign, K: int, sizes: list[int]):
        self.cfg, self.ref, self.design, self.sizes = cfg, ref, design, sizes
        T = design.trials
        self.L = min(cfg.last, T)
        self.succ = torch.zeros(K, T, dtype=torch.float64)
        self.reps = torch.zeros(K, dtype=torch.float64)
        self.blocks_done = [0] * K

    def score(self, b: int, alive: list[int], trials, sets) -> list[float]:
        rb, T = self.sizes[b], self.design.trials
        values = {k: torch.repeat_interleave(
            torch.tensor([float(sets[i][k]) for i in alive], dtype=torch.float64), rb)
            for k in sets[alive[0]]}
        _, s = simulate_successes(values, self.design, block_seed(self.cfg.seed,
                                                                  trials[0].number, b),
                                  self.cfg.base_params)
        idx = torch.as_tensor(alive)
        self.succ[idx] += s.double().reshape(len(alive), rb, T).sum(1)
        self.reps[idx] += rb
        for i in alive:
            self.blocks_done[i] = b + 1
        return [float(fit_nll(self.ref, self.succ[i:i + 1], int(self.reps[i]))[0]) for i in alive]

    def record(self, i: int, pruned: bool) -> dict:
        n = max(float(self.reps[i]), 1.0)
        curve = (self.succ[i] / n).tolist()
        return {"reps": int(self.reps[i]), "blocks": int(self.blocks_done[i]),
                "p_last": round(float(np.mean(curve[-self.L:])), 6),
                "curve": [round(float(x), 6) for x in curve]}


def reference_design(ref: Reference) -> ChoiceDesign:
    """The design of a choice-task reference (its provenance lines; trials: its last + 1)."""
    return ChoiceDesign.from_meta(ref.meta, ref.path, int(ref.trials.max()) + 1)



# ----------------------------------------------------------------------------------------------
# a simulated reference: distance of the best set from its generating parameters
def generating_file(ref: Reference) -> Optional[Path]:
    """The JSON of generating parameters beside a simulated reference: its ``# generating:``
    line (relative to the reference's folder), else ``<stem>.json`` if it exists."""
    name = ref.meta.get("generating")
    path = Path(ref.path).parent / name if name else Path(ref.path).with_suffix(".json")
    return path if path.is_file() else None


def load_generating(path) -> dict:
    """``{field: value}`` of a make_reference.py generating-parameter JSON (its ``values``)."""
    import json
    try:
        data = json.loads(Path(path).read_text())
        values = {str(k): float(v) for k, v in data["values"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"{path}: not a generating-parameter file ({type(e).__name__}: {e})") \
            from None
    return values


def compare_to_generating(cfg, ref: Reference, best: dict, best_value: float,
                          seed_offset: int = 977, many_reps: int = 200) -> Optional[dict]:
    """When ``ref`` is a simulated reference with generating parameters: per searched parameter,
    the generating and best values and their difference on the search scale (log or linear, of
    the searched quantity: log(1 - psi) for 1-psi; also as a fraction of the dimension's range),
    and the fit NLL of the generating set beside the best one's, both scored again on the same
    fresh seed (``cfg.reps`` repetitions each, then ``many_reps``; one simulation call each), so
    that the two are compared on equal terms (the study's best value is the minimum of many noisy
    values, biased low)."""
    path = generating_file(ref)
    if path is None:
        return None
    gen_all = load_generating(path)
    out = generating_distance(cfg, gen_all, best, best_value, str(path))
    gen = out["values"]
    for tag, R in (("", cfg.reps), ("_many", many_reps)):
        values = {k: torch.tensor([gen[k]] * R + [float(best[k])] * R, dtype=torch.float64)
                  for k in gen}
        _, s = simulate_successes(values, cfg.design, block_seed(cfg.seed, -seed_offset, len(tag)),
                                  cfg.base_params)
        nll = fit_nll(ref, s.double().reshape(2, R, -1).sum(1), R)
        out.update({f"nll_generating_rescored{tag}": round(float(nll[0]), 4),
                    f"nll_best_rescored{tag}": round(float(nll[1]), 4),
                    f"rescore_reps{tag}": R})
    out["note"] = ("distance: best - generating of each searched quantity (as named: 1-psi is "
                   "1 - psi) on its search scale (log or linear) and as a fraction of its range; "
                   "rescored NLLs: both sets simulated on the same fresh seed with R = --reps "
                   "repetitions (comparable to the study's values) and with many repetitions "
                   "(close to the NLL of the sets' own success probabilities)")
    return out


def generating_distance(cfg, gen_all: dict, best: dict, best_value: float, source: str) -> dict:
    """Per searched parameter of ``cfg`` (a TuneConfig), the generating value (from ``gen_all``,
    else the base's) beside the best one and their difference on the search scale."""
    gen = {d.field: gen_all.get(d.field, base_value(cfg, d)) for d in cfg.space}
    dist = {}
    for d in cfg.space:
        g, b = gen[d.field], float(best[d.field])
        # on the searched quantity's scale (1-psi: log(1 - psi)), as a fraction of its range
        xb, xg = d.from_value(b), d.from_value(g)
        if d.log:
            diff, width = math.log(xb) - math.log(xg), math.log(d.high) - math.log(d.low)
        else:
            diff, width = xb - xg, d.high - d.low
        dist[d.name] = {"generating": d.from_value(g), "best": d.from_value(b),
                        "field": d.field, "generating_value": g, "best_value": b,
                        "scale": "log" if d.log else "linear",
                        "difference": round(diff, 6), "fraction_of_range": round(diff / width, 6)}
    return {"file": source, "values": gen,
            "not_searched": sorted(k for k in gen_all if k not in gen),
            "distance": dist, "nll_best_in_study": float(best_value)}


def base_value(cfg, d) -> float:
    """The base value of a dimension of ``cfg`` (a TuneConfig): ``cfg.base_params``' field, or
    (the temperature of a choice task, not a ZLParams field) the dimension's own default."""
    if d.field in cfg.space.extra:
        return float(d.default)
    return float(getattr(cfg.base_params, d.field))
