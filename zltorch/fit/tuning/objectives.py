"""What a tune.py trial is scored on: reference curves and the two objectives.

* ``fit`` (minimise): the negative binomial log-likelihood of a reference curve's successes
  ``k_t`` of ``n_t`` under each set's simulated proportion,
  ``NLL = -sum_t log Binom(k_t; n_t, p_t)``, ``p_t = (s_t + 1/2) / (R + 1)`` where ``s_t`` of the
  set's ``R`` repetitions succeeded on trial t (the +1/2, +1 keeps p off 0 and 1, so one unlucky
  trial cannot give -inf; it is the Jeffreys-prior posterior mean of the simulated rate).
* ``performance`` (maximise): the proportion of the last ``last`` trials (default 30, the Fig. 10
  metric) ending without a collision, times ``min(1, f / min_forward)`` where ``f`` is the
  forward-move fraction in those trials: a robot that only turns in place also never collides, and
  without the factor the study finds it (``min_forward = 0`` switches the factor off).

:class:`CurveScorer` runs the seed blocks of one round (one batched ``run_agents`` call per block)
and pools each set's counts over its blocks, for :func:`zltorch.studies.ask_tell.ask_score_tell`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Optional

import numpy as np
import torch

from zltorch.studies.ask_tell import block_seed

from ..data.curves import LearningCurve, binomial_loglik, load_curve

__all__ = ["Reference", "load_reference", "simulated_proportion", "fit_nll", "performance_value",
           "CurveScorer", "default_engine"]


# ----------------------------------------------------------------------------------------------
# reference curves
@dataclass
class Reference:
    """A reference curve for the ``fit`` objective: ``trials`` (N,) sorted, ``successes`` and ``n``
    (N,) float; ``meta``: the ``# key: value`` provenance lines of the file (moves, arena, ...)."""

    path: Path
    agent: str
    trials: np.ndarray
    successes: np.ndarray
    n: np.ndarray
    meta: dict[str, str]

    @property
    def proportion(self) -> np.ndarray:
        return self.successes / self.n

    def first(self, n_trials: int) -> "Reference":
        keep = self.trials < n_trials
        if not keep.any():
            raise ValueError(f"{self.path}: no reference trial below {n_trials}")
        return dataclasses.replace(self, trials=self.trials[keep], successes=self.successes[keep],
                                   n=self.n[keep])


def _read_meta(path: Path) -> dict[str, str]:
    meta = {}
    try:
        for line in path.read_text().splitlines():
            s = line.strip()
            if s.startswith("#") and ":" in s:
                k, v = s[1:].split(":", 1)
                meta[k.strip().lower()] = v.strip()
    except OSError:
        pass
    return meta


def load_reference(path, agent: str | None = None) -> Reference:
    """Load a reference-curve CSV (:func:`zltorch.fit.data.curves.load_curve`) and pick one agent
    (``agent``; default ``zl`` if present, else the only one).  A curve with proportions only
    (no ``n``) is read as ``n = 1`` per trial, the smooth Bernoulli continuation of the binomial."""
    path = Path(path)
    curve: LearningCurve = load_curve(path)
    agents = curve.agents
    if agent is None:
        agent = "zl" if "zl" in agents else agents[0]
        if len(agents) > 1 and "zl" not in agents:
            raise ValueError(f"{path}: several curves {agents}; choose one with --reference-agent")
    c = curve.select(agent)
    if c.n is None:
        n = np.ones(len(c), dtype=float)
        s = c.proportion.astype(float)
    else:
        n = c.n.astype(float)
        s = c.successes.astype(float)
    return Reference(path=path, agent=agent, trials=c.trials.astype(np.int64), successes=s, n=n,
                     meta=_read_meta(path))


# ----------------------------------------------------------------------------------------------
# objectives
def simulated_proportion(successes: torch.Tensor, reps: torch.Tensor | int) -> torch.Tensor:
    """``(s + 1/2) / (R + 1)``: the simulated success rate kept off 0 and 1 (see module doc)."""
    return (successes.double() + 0.5) / (torch.as_tensor(reps, dtype=torch.float64) + 1.0)


def fit_nll(ref: Reference, succ_sum: torch.Tensor, reps: int) -> torch.Tensor:
    """Negative binomial log-likelihood of ``ref`` for each set: ``succ_sum`` (K, T) successes of
    ``reps`` repetitions per trial -> (K,)."""
    p = simulated_proportion(succ_sum[:, torch.as_tensor(ref.trials)], reps)
    ll = binomial_loglik(torch.as_tensor(ref.successes), torch.as_tensor(ref.n), p)
    return -ll.sum(dim=1)


def performance_value(p_last: torch.Tensor, fwd: torch.Tensor, min_forward: float) -> torch.Tensor:
    """``p_last * min(1, fwd / min_forward)`` (``p_last`` when ``min_forward`` is 0)."""
    if min_forward <= 0:
        return p_last.double()
    return p_last.double() * torch.clamp(fwd.double() / min_forward, max=1.0)


# ----------------------------------------------------------------------------------------------
# one round's seed blocks
def rescored_curve(cfg, values: Mapping[str, float], engine: Callable, arena, reps: int,
                   seed: int) -> np.ndarray:
    """(T,) success proportion per trial of ONE arena parameter set (``values``: {field: value})
    over ``reps`` repetitions on ``seed``, one ``engine`` call: the set's curve with little
    simulation noise, to judge a fit by (a study's own curve of a set has only ``cfg.reps``)."""
    params = cfg.space.batch_params([values], reps, base=cfg.base_params)
    rec = engine("zl", arena, reps, cfg.trials, cfg.moves, zl_params=params, seed=seed)
    return rec.success.double().mean(0).numpy()


class CurveScorer:
    """The ``score`` / ``record`` pair of one tune.py round of ``K`` sets: block ``b`` simulates
    ``len(alive) * sizes[b]`` agents in ONE ``engine`` call (``run_agents``'s signature) and the
    value of each set pools the success counts (and forward moves) of all its blocks so far."""

    def __init__(self, cfg, ref: Optional[Reference], engine: Callable, arena, K: int,
                 sizes: list[int]):
        self.cfg, self.ref, self.engine, self.arena, self.sizes = cfg, ref, engine, arena, sizes
        T = cfg.trials
        self.L = min(cfg.last, T)
        def z(*shape):
            return torch.zeros(*shape, dtype=torch.float64)

        self.succ = z(K, T)                # successes summed over repetitions so far
        self.last_succ, self.fwd, self.mov, self.reps = z(K), z(K), z(K), z(K)
        self.p_last, self.fwd_frac = z(K), torch.ones(K, dtype=torch.float64)
        self.blocks_done = [0] * K

    def score(self, b: int, alive: list[int], trials, sets) -> list[float]:
        cfg, T, L, rb = self.cfg, self.cfg.trials, self.L, self.sizes[b]
        params = cfg.space.batch_params([sets[i] for i in alive], rb, base=cfg.base_params)
        rec = self.engine("zl", self.arena, len(alive) * rb, T, cfg.moves, zl_params=params,
                          seed=block_seed(cfg.seed, trials[0].number, b))
        idx = torch.as_tensor(alive)
        s = rec.success.double().reshape(len(alive), rb, T)
        self.succ[idx] += s.sum(1)
        self.last_succ[idx] += s[:, :, T - L:].sum((1, 2))
        f, mv = getattr(rec, "forward", None), getattr(rec, "moves", None)
        if f is not None and mv is not None:
            self.fwd[idx] += f.double().reshape(len(alive), rb, T)[:, :, T - L:].sum((1, 2))
            self.mov[idx] += mv.double().reshape(len(alive), rb, T)[:, :, T - L:].sum((1, 2))
        self.reps[idx] += rb
        for i in alive:
            self.blocks_done[i] = b + 1
        self.p_last = self.last_succ / (self.reps.clamp(min=1) * L)
        mov = self.mov
        self.fwd_frac = torch.where(mov > 0, self.fwd / mov.clamp(min=1), torch.ones_like(mov))
        if cfg.objective == "fit":
            vals = torch.stack([fit_nll(self.ref, self.succ[i:i + 1], int(self.reps[i]))[0]
                                for i in alive])
        else:
            vals = performance_value(self.p_last, self.fwd_frac,
                                     cfg.min_forward if f is not None else 0.0)[idx]
        return vals.tolist()

    def record(self, i: int, pruned: bool) -> dict:
        n = float(self.reps[i])
        if pruned:
            p_last, fwd_frac = self.p_last[i], self.fwd_frac[i]
        else:
            p_last = self.last_succ[i] / (self.reps[i] * self.L)
            fwd_frac = self.fwd[i] / self.mov[i] if self.mov[i] > 0 else float("nan")
        return {"reps": int(n), "blocks": int(self.blocks_done[i]),
                "p_last": round(float(p_last), 6), "forward_fraction": round(float(fwd_frac), 6),
                "curve": [round(float(x) / max(n, 1.0), 6) for x in self.succ[i].tolist()]}


# ----------------------------------------------------------------------------------------------
# arena and engine
def default_engine():
    """:func:`zltorch.experiment.run_agents`, imported when first needed."""
    from zltorch.experiment import run_agents
    return run_agents
