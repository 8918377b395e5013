"""Parameter files (zltorch.paramfile): the round trip, the other formats it reads, its errors, and
the per-agent parameter changes of run_experiment that run a file's set (AgentSpec.q_changes)."""

from __future__ import annotations

import json
import math

import pytest

from zltorch import experiment, paramfile
from zltorch.agents.qlearning import QParams
from zltorch.experiment import AgentSpec, ExperimentConfig, run_experiment
from zltorch.params import ZLParams


def test_round_trip_zl(tmp_path):
    zp = ZLParams(mu=0.41, w_max=3.0, trace_reset="trial")
    prov = {"command": "python fitting/search.py --kind zl", "n_sets": 64}
    path = paramfile.save(tmp_path / "zl.json", "zl", zp, "zl_tuned_paper_1", "raycast:paper", prov)
    pf = paramfile.load(path, "zl")
    assert pf.params == zp
    assert (pf.label, pf.arena, pf.family, pf.provenance) == ("zl_tuned_paper_1", "raycast:paper",
                                                             "zl", prov)
    d = pf.describe()
    assert d["file"] == str(path) and d["tuned_in"] == "raycast:paper"
    assert d["params"]["mu"] == 0.41 and d["params"]["trace_reset"] == "trial"
    assert set(d["params"]) == set(ZLParams().to_dict())


@pytest.mark.parametrize("eps_trials", [math.inf, 25.0])
def test_round_trip_q(tmp_path, eps_trials):
    qp = QParams(lr_numerator=0.5, lr_power=0.0, epsilon=0.2, epsilon_trials=eps_trials, q_init=0.1)
    path = paramfile.save(tmp_path / "q.json", "q", qp, "q4_tuned_paper_1", "raycast:paper")
    pf = paramfile.load(path, "q")
    assert pf.params == qp
    assert pf.params.epsilon_trials == eps_trials


def test_toml_table_of_two_fields(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text("mu = 0.3\nw_max = 3.0\n")
    pf = paramfile.load(path, "zl")
    assert pf.params == ZLParams(mu=0.3, w_max=3.0)
    assert pf.arena is None
    q = tmp_path / "q.toml"
    q.write_text("epsilon = 0.1\nepsilon_trials = inf\n")
    assert paramfile.load(q, "q").params == QParams(epsilon=0.1)


@pytest.mark.parametrize("arena, expected", [("paper", "raycast:paper"), ("grid", "grid:paper"),
                                             ("/some/where/field.json", "raycast:field")])
def test_tune_best_params_arena(tmp_path, arena, expected):
    """fitting/tune.py's best_params.json: its arena named as fitting/search.py names it."""
    path = tmp_path / "best_params.json"
    path.write_text(json.dumps({"objective": "performance", "arena": arena, "best_value": 0.5,
                                "params": {"mu": 0.3}}))
    pf = paramfile.load(path, "zl")
    assert pf.arena == expected and pf.params.mu == 0.3
    paramfile.check_arena(pf, expected)


@pytest.mark.parametrize("content, needle", [
    ('{"mu": 0.3, "bogus": 1}', "bogus"),
    ('{"mu": -1}', "mu"),
    ('{"mu": ', "not valid JSON"),
    ('{"format": "zltorch-params/9", "family": "zl", "params": {}}', "format"),
    ('{"format": "zltorch-params/1", "family": "q", "params": {}}', "family"),
])
def test_errors_name_the_file_and_field(tmp_path, content, needle):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(paramfile.ParamFileError) as err:
        paramfile.load(path, "zl")
    assert str(path) in str(err.value) and needle in str(err.value)


def test_other_field_list(tmp_path):
    path = paramfile.save(tmp_path / "q.json", "q", QParams(), "q", "raycast:paper")
    doc = json.loads(path.read_text())
    doc["fields"].remove("q_init")
    del doc["params"]["q_init"]
    path.write_text(json.dumps(doc))
    with pytest.raises(paramfile.ParamFileError, match="q_init"):
        paramfile.load(path, "q")


@pytest.mark.parametrize("family", ["zl", "q"])
def test_shipped_files_predate_the_extension_fields(family):
    """Files written before the extensions' fields existed (every shipped one) load, with the
    paper's value there."""
    from pathlib import Path
    files = sorted((Path(__file__).resolve().parents[1] / "experiments" / "params").glob(
        "zl_*.json" if family == "zl" else "q*_tuned_*.json"))
    assert files
    for f in files:
        pf = paramfile.load(f, family)
        assert (pf.params.turn_us if family == "zl" else pf.params.turn_punishment) == 0.0


def test_check_arena(tmp_path):
    path = paramfile.save(tmp_path / "f.json", "zl", ZLParams(), "zl_tuned_field_1",
                          "raycast:field")
    pf = paramfile.load(path, "zl")
    with pytest.raises(paramfile.ParamFileError, match="raycast:field.*--allow-other-arena"):
        paramfile.check_arena(pf, "raycast:paper")
    paramfile.check_arena(pf, "raycast:paper", allow_other=True)
    paramfile.check_arena(pf, "raycast:field")


# --- AgentSpec.q_changes in run_experiment -----------------------------------------------------

def _tiny(agents, **kw):
    return ExperimentConfig(agents=agents, reps=2, trials=2, moves=5, seed=3, route_reps=1, **kw)


def test_q_changes_only_for_q_kinds():
    with pytest.raises(ValueError, match="q_changes given for a ZL agent"):
        run_experiment(_tiny([AgentSpec("zz", "zl", q_changes={"epsilon": 0.1})]), progress=False)
    with pytest.raises(ValueError, match="zl_changes given for a Q-learning agent"):
        run_experiment(_tiny([AgentSpec("qq", "q4", zl_changes={"mu": 0.3})]), progress=False)


def test_q_changes_group_their_own_controller(monkeypatch):
    made = []
    real = experiment.make_controller

    def spy(kinds, zp, qp, backend):
        made.append((list(kinds), qp))
        return real(kinds, zp, qp, backend)

    monkeypatch.setattr(experiment, "make_controller", spy)
    tuned = {"epsilon": 0.2, "epsilon_trials": 1.0}
    res = run_experiment(_tiny(["q4", "q32", AgentSpec("q4_tuned", "q4", q_changes=tuned),
                                AgentSpec("q32_tuned", "q32", q_changes=tuned)]), progress=False)
    assert res.names == ["q4", "q32", "q4_tuned", "q32_tuned"]
    assert [(k, q) for k, q in made] == [(["q4"] * 2 + ["q32"] * 2, QParams()),
                                         (["q4"] * 2 + ["q32"] * 2, QParams(**tuned))]
    assert all(res.records[n].success.shape == (2, 2) for n in res.names)
