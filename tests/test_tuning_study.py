"""zltorch.fit.tuning.study: the batched Optuna study of tune.py (one simulation per round, pruning
across seed blocks, outputs, recovery of a dead worker's trials), with a stand-in engine of
zltorch.experiment.run_agents' signature (success probability rising with mu), so that each test
takes milliseconds."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

optuna = pytest.importorskip("optuna")
from optuna.trial import TrialState  # noqa: E402

from zltorch.fit.tuning import study as os_mod  # noqa: E402
from zltorch.fit.tuning.study import (  # noqa: E402
    TuneConfig,
    open_storage,
    run_study,
    write_outputs,
)
from zltorch.params import ZLParams  # noqa: E402
from zltorch.studies.search_space import Dimension, SearchSpace  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "fitting" / "references" / "zl_table3_paper_r20_t40_m12_seed0.csv"
OUTPUTS = ("best_params.json", "fit_vs_reference.png", "optuna_history.png",
           "optuna_importance.png", "trials.csv")


def fake_engine(calls):
    def run_agents(kind, arena, n_agents, trials, moves, *, zl_params, seed=0, **kw):
        assert kind == "zl"
        calls.append(SimpleNamespace(n=n_agents, params=zl_params, seed=seed, trials=trials))
        g = torch.Generator().manual_seed(seed)
        tp = zl_params.as_tensors(n_agents, torch.float64)
        prob = torch.sigmoid(6 * (tp.mu - 0.5))[:, None].expand(n_agents, trials)
        success = torch.rand(n_agents, trials, generator=g, dtype=torch.float64) < prob
        mv = torch.full((n_agents, trials), moves, dtype=torch.long)
        return SimpleNamespace(success=success, moves=mv, forward=mv // 2)
    return run_agents


def _cfg(tmp_path, **kw):
    base = dict(objective="performance", space=SearchSpace([Dimension("mu", 0.1, 1.0),
                                                             Dimension("beta", 1e-4, 0.1, True)]),
                trials=5, moves=3, reps=2, batch=3, rounds=1, seed_blocks=1, out=tmp_path,
                progress=False, study_name="t")
    base.update(kw)
    return TuneConfig(**base)


def test_one_round_is_one_batched_simulation(tmp_path):
    calls = []
    study, cfg, _, _ = run_study(_cfg(tmp_path), engine=fake_engine(calls), arena=object(),
                              log=lambda m: None)
    assert len(calls) == 1 and calls[0].n == 3 * 2
    trials = sorted(study.trials, key=lambda t: t.number)
    mus = torch.tensor([t.params["mu"] for t in trials], dtype=torch.float64)
    assert torch.allclose(calls[0].params.mu, torch.repeat_interleave(mus, 2))
    assert all(t.state == TrialState.COMPLETE for t in trials)
    # the value is the stand-in's success rate x the forward factor (forward fraction 1/3 >= 0.3)
    for k, t in enumerate(trials):
        s = torch.tensor(t.user_attrs["curve"])
        assert t.value == pytest.approx(float(s.mean()), abs=1e-5)


def test_pruning_across_seed_blocks_runs_only_survivors(tmp_path):
    calls = []
    cfg = _cfg(tmp_path, batch=8, reps=4, seed_blocks=2, rounds=3, trials=10)
    study, _, _, _ = run_study(cfg, engine=fake_engine(calls), arena=object(),
                               log=lambda m: None)
    assert [c.n for c in calls[:2]] == [8 * 2, 8 * 2]      # round 1: no pruning before 5 complete
    pruned = [t for t in study.trials if t.state == TrialState.PRUNED]
    assert pruned, "the MedianPruner pruned nothing in rounds 2-3"
    later = calls[2:]
    assert any(c.n < 16 for c in later[1::2])               # second blocks ran fewer agents
    n_second = sum(c.n for c in later[1::2]) // 2
    assert n_second == 16 - len(pruned)
    for t in pruned:
        assert t.user_attrs["reps"] == 2 and 0 in t.intermediate_values


def test_fit_objective_and_outputs(tmp_path):
    calls = []
    cfg = _cfg(tmp_path, objective="fit", reference=REFERENCE, trials=8, moves=None, rounds=2,
               batch=4)
    study, cfg, ref, _ = run_study(cfg, engine=fake_engine(calls), arena=object(),
                                   log=lambda m: None)
    assert cfg.moves == 12 and cfg.trials == 8 and len(ref.trials) == 8   # from '# moves: 12'
    assert study.direction.name == "MINIMIZE"
    write_outputs(study, cfg, ref, tmp_path / "out")
    for f in OUTPUTS:
        assert (tmp_path / "out" / f).stat().st_size > 0, f
    best = json.loads((tmp_path / "out" / "best_params.json").read_text())
    assert best["best_value"] == pytest.approx(study.best_value)
    assert ZLParams.from_dict(best["params"]).mu == pytest.approx(study.best_params["mu"])


def test_outputs_with_too_few_trials_for_importance(tmp_path):
    cfg = _cfg(tmp_path, batch=1, reps=1)
    study, cfg, ref, _ = run_study(cfg, engine=fake_engine([]), arena=object(),
                                   log=lambda m: None)
    summary = write_outputs(study, cfg, ref, tmp_path / "out")
    assert "needs >= 2 completed trials" in summary["importance_note"]
    assert (tmp_path / "out" / "optuna_importance.png").stat().st_size > 0


def test_dead_local_worker_trials_are_failed_and_requeued(tmp_path):
    cfg = _cfg(tmp_path, rounds=1, batch=2)
    storage = open_storage(cfg.storage_url())
    study = optuna.create_study(study_name="t", storage=storage, direction="maximize")
    t = study.ask()
    t.suggest_float("mu", 0.1, 1.0)
    t.suggest_float("beta", 1e-4, 0.1, log=True)
    dead = subprocess.Popen(["true"])
    dead.wait()
    t.set_user_attr("worker", f"{os_mod.HOST}:{dead.pid}")
    lost = t.number
    study2, _, _, _ = run_study(cfg, engine=fake_engine([]), arena=object(),
                                log=lambda m: None)
    by_num = {x.number: x for x in study2.trials}
    assert by_num[lost].state == TrialState.FAIL
    retry = [x for x in study2.trials if x.user_attrs.get("retry_of") == lost]
    assert len(retry) == 1 and retry[0].state == TrialState.COMPLETE
    assert retry[0].params == by_num[lost].params


def test_stale_heartbeat_of_another_host_is_failed_and_requeued(tmp_path):
    cfg = _cfg(tmp_path, rounds=1, batch=2, heartbeat=1, grace=1)
    storage = open_storage(cfg.storage_url(), heartbeat=1, grace=1)
    study = optuna.create_study(study_name="t", storage=storage, direction="maximize")
    t = study.ask()
    t.suggest_float("mu", 0.1, 1.0)
    t.suggest_float("beta", 1e-4, 0.1, log=True)
    t.set_user_attr("worker", "some-other-machine:1")
    storage.record_heartbeat(t._trial_id)
    time.sleep(2.2)
    study2, _, _, _ = run_study(cfg, engine=fake_engine([]), arena=object(),
                                log=lambda m: None)
    assert study2.trials[t.number].state == TrialState.FAIL
    assert any(x.user_attrs.get("retry_of") == t.number and x.state == TrialState.COMPLETE
               for x in study2.trials)

