"""Parameter recovery for the relaxed ZL choice model (Wilson & Collins 2019, "simulate, fit,
check recovery").

1. Draw N parameter sets uniformly on the fitting scale (log, log(1 - ψ), or linear) inside
   each declared parameter's ``sample_low .. sample_high`` box
   (:data:`zltorch.fit.models.zl.likelihood.FIT_SPACE`).
2. Simulate each on a two-armed bandit (reward probabilities 0.7 / 0.3, outcome +1 / -1, as
   hBayesDM's bandit2arm task) with the same relaxed choice rule the fit uses
   (:func:`zltorch.fit.models.zl.likelihood.simulate_zl_bandit`); all N sets in one batch.
3. Fit each simulated data set (a) by gradient, :func:`zltorch.fit.inference.zl_fit.fit_zl`, all N
in one
   batch, and (b) by Optuna TPE, one small study per set, asked and told in lockstep so that every
   round is one batched likelihood evaluation (:func:`fit_optuna`).
4. Per-parameter Pearson r between true and fitted values on the fitting scale.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional, Sequence

import torch

from zltorch.studies.ask_tell import ask_score_tell

from ..data.choices import ChoiceData
from ..models.zl.likelihood import (
    DEFAULT_FIT,
    FIT_SPACE,
    FITTING_BASE,
    simulate_zl_bandit,
    zl_params_from_values,
    zl_trial_logprobs,
)
from .recovery import pearson, verdict
from .zl_fit import fit_zl

__all__ = ["sample_true_values", "fit_optuna", "pearson_r", "RecoveryResult", "run_recovery",
           "identification"]


def sample_true_values(n_sets: int, names: Sequence[str] = DEFAULT_FIT,
                       generator: Optional[torch.Generator] = None) -> dict[str, torch.Tensor]:
    """{name: (n_sets,)} drawn uniformly on the fitting scale inside each sample box."""
    if n_sets < 1:
        raise ValueError(f"n_sets={n_sets!r}; expected >= 1")
    out = {}
    for n in names:
        p = FIT_SPACE[n]
        u = torch.rand(n_sets, generator=generator, dtype=torch.float64)
        lo, hi = float(p.to_unit(p.sample_low)), float(p.to_unit(p.sample_high))
        theta_unit = lo + (hi - lo) * u
        theta = torch.log(theta_unit) - torch.log1p(-theta_unit)
        out[n] = p.to_natural(theta)
    return out


@torch.no_grad()
def fit_optuna(data: ChoiceData, names: Sequence[str] = DEFAULT_FIT, n_rounds: int = 15,
               per_round: int = 4, seed: int = 0, progress: bool = False,
               dtype=torch.float64) -> dict:
    """Maximum likelihood per subject by Optuna TPE (one study per subject, seeded seed + s).

    Every round asks ``per_round`` trials of every study and scores all S x per_round of them in
    one batched likelihood run, then tells them (so n_rounds x per_round trials per study).
    Returns {"values": {name: (S,)}, "loglik": (S,), "seconds", "n_trials"}.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    S = data.n_subjects
    studies = [optuna.create_study(direction="maximize",
                                   sampler=optuna.samplers.TPESampler(seed=seed + s,
                                                                      n_startup_trials=8))
               for s in range(S)]
    specs = [FIT_SPACE[n] for n in names]
    t0 = time.time()
    rounds = range(n_rounds)
    if progress:
        from tqdm import tqdm
        rounds = tqdm(rounds, desc=f"Optuna TPE ({S} studies x {per_round})", unit="round")
    agent_subject = torch.arange(S).repeat_interleave(per_round)

    def score(block, alive, trials, sets):
        # alive: all S x per_round trials, study by study (ask_score_tell's order)
        v = {p.field: torch.tensor([sets[i][k] for i in alive], dtype=dtype)
             for k, p in enumerate(specs)}
        params, temp, lapse = zl_params_from_values(v, FITTING_BASE)
        lp = zl_trial_logprobs(params, temp, data, agent_subject, lapse=lapse, dtype=dtype)
        return (lp * data.mask[agent_subject].to(dtype)).sum(dim=1).tolist()

    for _ in rounds:
        ask_score_tell(studies, per_round, lambda tr: [p.suggest(tr) for p in specs], score)
    best_vals = {n: [] for n in names}
    best_ll = []
    for st in studies:
        bp = st.best_params
        for p in specs:
            best_vals[p.field].append(p.to_value(bp[p.name]))
        best_ll.append(st.best_value)
    return {"values": {n: torch.tensor(x, dtype=torch.float64) for n, x in best_vals.items()},
            "loglik": torch.tensor(best_ll, dtype=torch.float64), "seconds": time.time() - t0,
            "n_trials": n_rounds * per_round}


#: The correlation and the verdict of every recovery (zltorch.fit.inference.recovery).
pearson_r = pearson
identification = verdict


@dataclass
class RecoveryResult:
    names: tuple
    true: dict
    gradient: dict
    optuna: dict
    r_gradient: dict
    r_optuna: dict
    loglik_true: torch.Tensor
    loglik_gradient: torch.Tensor
    loglik_optuna: torch.Tensor
    seconds: dict
    data: ChoiceData


def run_recovery(n_sets: int = 50, names: Sequence[str] = DEFAULT_FIT, n_trials: int = 100,
                 reward_probs=(0.7, 0.3), seed: int = 0, starts: int = 3, iters: int = 40,
                 lr: float = 0.1, optuna_rounds: int = 15, optuna_per_round: int = 4,
                 progress: bool = False, skip_optuna: bool = False,
                 choice_rule: str = "softmax", response_times: bool = False,
                 optimizer: str = "adam") -> RecoveryResult:
    """Simulate, fit by gradient and by Optuna, and correlate (module docstring).
    reward_probs: (n_r,) or a (n_trials, n_sets, n_r) table (a reversal schedule);
    choice_rule: "softmax" or "zl" (ZL's own rule; its parameter ``choice_noise`` in
    ``names``); response_times: with the ZL rule, the simulated firing steps are given to the
    fit (data with response times), so that its likelihood is exact; optimizer: of the gradient
    fit (fit_zl: "adam", ``iters`` steps, or "newton", Gauss-Newton on the per-trial scores, at
    most ``iters`` iterations)."""
    names = tuple(names)
    if choice_rule != "softmax" and skip_optuna is False:
        raise ValueError("the Optuna fits of recovery use the softmax rule; skip_optuna=True")
    g = torch.Generator().manual_seed(int(seed))
    true = sample_true_values(n_sets, names, g)
    t0 = time.time()
    data = simulate_zl_bandit(true, reward_probs, n_trials, generator=g, progress=progress,
                              choice_rule=choice_rule, return_steps=True)
    data, steps = data if isinstance(data, tuple) else (data, None)
    steps = steps if response_times else None
    if response_times and choice_rule != "zl":
        raise ValueError("response_times need choice_rule='zl'")
    t_sim = time.time() - t0
    with torch.no_grad():
        params, rule_param, lapse = zl_params_from_values(true, rule=choice_rule)
        ll_true = (zl_trial_logprobs(params, rule_param, data, lapse=lapse,
                                     choice_rule=choice_rule, firing_steps=steps)
                   * data.mask).sum(dim=1)
    fit = fit_zl(data, names=names, n_starts=starts, iters=iters, lr=lr, seed=seed + 1,
                 progress=progress, choice_rule=choice_rule, firing_steps=steps,
                 optimizer=optimizer)[0]
    if skip_optuna:
        opt = {"values": {n: torch.full((n_sets,), float("nan"), dtype=torch.float64)
                          for n in names},
               "loglik": torch.full((n_sets,), float("nan"), dtype=torch.float64), "seconds": 0.0}
    else:
        opt = fit_optuna(data, names, optuna_rounds, optuna_per_round, seed=seed + 2,
                         progress=progress)
    fs = {n: FIT_SPACE[n].fitting_scale for n in names}
    r_g = {n: pearson_r(fs[n](true[n]), fs[n](fit.values[n])) for n in names}
    r_o = {n: pearson_r(fs[n](true[n]), fs[n](opt["values"][n])) for n in names}
    return RecoveryResult(names=names, true=true, gradient=fit.values, optuna=opt["values"],
                          r_gradient=r_g, r_optuna=r_o, loglik_true=ll_true,
                          loglik_gradient=fit.loglik, loglik_optuna=opt["loglik"],
                          seconds={"simulate": t_sim, "gradient": fit.seconds,
                                   "optuna": opt["seconds"]},
                          data=data)
