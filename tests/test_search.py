"""The controller search (issue 9): per-agent Q parameters, batched candidate evaluation, spaces,
the Optuna loop, parameter files, and the command line."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from zltorch import paramfile
from zltorch.agents import qlearning as ql
from zltorch.agents.controllers import ZLController
from zltorch.arena.raycast import RaycastArena
from zltorch.experiment import run_agents, simulate
from zltorch.params import ZLParams
from zltorch.search.evaluate import (
    Q_SPACE,
    SPACES,
    ZL_SPACE,
    Candidate,
    evaluate,
    params_from_values,
    travel_per_rep,
    trial_values,
)
from zltorch.search.study import SearchConfig, run_search, top_trials

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def arena():
    torch.set_num_threads(1)
    return RaycastArena()


def test_per_agent_q_update_equals_row_by_row():
    """A (B,) QParams updates each agent exactly as its own scalar QParams would."""
    g = torch.Generator().manual_seed(0)
    B, S = 5, 4
    sets = [ql.QParams(lr_numerator=0.3 + i, lr_power=i / 4, gamma=0.2 * i, q_init=0.1 * i)
            for i in range(B)]
    stacked = ql.QParams.stack(sets)
    # float64: a Python float and a float64 tensor are the same number, so rows must agree exactly
    st = ql.initial_state(B, S, dtype=torch.float64,
                          q_init=stacked.per_agent("q_init", B, torch.float64))
    for _ in range(30):
        obs = torch.randint(S, (B,), generator=g)
        nxt = torch.randint(S, (B,), generator=g)
        act = torch.randint(3, (B,), generator=g)
        coll = torch.rand(B, generator=g) < 0.3
        new = ql.update(stacked, st, obs, act, ql.collision_reward(stacked, coll, torch.float64),
                        nxt, coll)
        for b, p in enumerate(sets):
            one = ql.QState(q=st.q[b:b + 1], n=st.n[b:b + 1])
            ref = ql.update(p, one, obs[b:b + 1], act[b:b + 1],
                            ql.collision_reward(p, coll[b:b + 1]), nxt[b:b + 1], coll[b:b + 1])
            # float32: a scalar exponent and a per-agent tensor one round alike to a few ulps
            torch.testing.assert_close(new.q[b], ref.q[0], rtol=1e-6, atol=1e-7)
            assert torch.equal(new.n[b], ref.n[0])
        st = new
    assert st.q[1].ne(0.1).any()       # the test exercised updates


def test_q_params_per_agent_checks():
    with pytest.raises(ValueError, match=r"gamma.*agent 1"):
        ql.QParams(gamma=torch.tensor([0.5, 1.5]))
    with pytest.raises(ValueError, match="different lengths"):
        ql.QParams(gamma=torch.tensor([0.5, 0.5]), epsilon=torch.tensor([0.1, 0.1, 0.1]))
    with pytest.raises(ValueError, match="lr_numerator"):
        ql.QParams(lr_numerator=math.inf)
    assert ql.QParams(epsilon_trials=math.inf).epsilon_trials == math.inf


def test_spaces_hold_the_papers_values():
    """Every dimension holds the paper's value, so the paper's set is a point of the search."""
    for family, space in SPACES.items():
        base = params_from_values(family, {})
        for d in space:
            v = getattr(base, d.field)
            if d.choices:
                assert v in d.choices, d.name
            else:
                x = d.searched(v)
                assert d.low <= x <= d.high, (d.name, x)
    names = {d.field for d in ZL_SPACE}
    assert {"trace_reset", "w_bound", "no_response", "noise_dist", "w_max", "psi"} <= names
    assert {"gamma", "lr_numerator", "lr_power", "epsilon", "q_init"} <= {d.field for d in Q_SPACE}


def test_single_candidate_equals_run_agents(arena):
    """evaluate() of one candidate is the engine's own run of that agent (same seed)."""
    p = ZLParams(mu=0.3, w_max=3.0)
    recs, *_ = evaluate([Candidate("a", "zl", p)], 6, 4, 30, arena, seed=11)
    ref = run_agents("zl", arena, 6, 4, 30, zl_params=p, seed=11)
    assert torch.equal(recs["a"].success, ref.success) and torch.equal(recs["a"].cells, ref.cells)


def test_unbounded_w_runs_as_a_wide_clip(arena):
    """w_bound="none" is run as a clip at +-1e30: the same numbers as the unclipped network."""
    p = ZLParams(w_bound="none", lambda_pos=1.5, mu=0.2)
    recs, *_ = evaluate([Candidate("free", "zl", p)], 6, 5, 40, arena, seed=3)
    g = torch.Generator().manual_seed(3)
    ref, *_ = simulate(arena, [(ZLController(p, torch.zeros(6, dtype=torch.bool)), 6)], 5, 40, g)
    assert torch.equal(recs["free"].success, ref.success)
    assert torch.equal(recs["free"].moves, ref.moves)


def test_evaluate_mixed_batch_is_deterministic(arena):
    cands = [Candidate("zl_a", "zl", ZLParams()), Candidate("zl_b", "zl", ZLParams(mu=0.2)),
             Candidate("zl_c", "zl", ZLParams(trace_reset="never")),
             Candidate("q_a", "q4", ql.QParams()), Candidate("q_b", "q32", ql.QParams(gamma=0.5,
                                                                                   epsilon=0.1))]
    a, *_ = evaluate(cands, 3, 4, 25, arena, seed=5)
    b, *_ = evaluate(cands, 3, 4, 25, arena, seed=5)
    for n in a:
        assert torch.equal(a[n].success, b[n].success) and torch.equal(a[n].moves, b[n].moves)
        assert a[n].success.shape == (3, 4)
        assert travel_per_rep(a[n], 2, 10).shape == (3,)


def test_candidate_checks():
    with pytest.raises(ValueError, match="kind"):
        Candidate("x", "dqn", ZLParams())
    with pytest.raises(ValueError, match="QParams"):
        Candidate("x", "q4", ZLParams())


def _cfg(tmp_path, **kw):
    base = dict(kind="zl", trials=3, moves=15, reps=2, seed_blocks=2, batch=4, rounds=2,
                storage=f"sqlite:///{tmp_path / 's.db'}", progress=False, heartbeat=0)
    base.update(kw)
    return SearchConfig(**base)


def test_search_runs_resumes_and_refuses_other_settings(tmp_path):
    study, rounds = run_search(_cfg(tmp_path), log=lambda m: None)
    assert len(study.trials) == 8 and sum(r.completed + r.pruned for r in rounds) == 8
    first = study.trials[0]
    assert first.user_attrs.get("enqueued") == "the paper's parameter set"
    assert trial_values("zl", first.params)["mu"] == pytest.approx(0.35)
    for t in top_trials(study, 3):
        assert len(t.user_attrs["travel_per_rep"]) == 2 and 0 <= t.value <= 1
    study2, _ = run_search(_cfg(tmp_path, rounds=1), log=lambda m: None)
    assert len(study2.trials) == 12                                    # resumed, not restarted
    with pytest.raises(ValueError, match="other settings"):
        run_search(_cfg(tmp_path, moves=16), log=lambda m: None)


def test_search_q_kind(tmp_path):
    study, _ = run_search(_cfg(tmp_path, kind="q4", rounds=1), log=lambda m: None)
    assert trial_values("q", study.trials[0].params)["lr_numerator"] == pytest.approx(1.6)


def _script(*args):
    return subprocess.run([sys.executable, str(ROOT / "fitting" / "search.py"), *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_search_script_exports_parameter_files(tmp_path):
    r = _script("--help")
    assert r.returncode == 0 and "--export-top" in r.stdout
    r = _script("--kind", "zl")
    assert r.returncode == 2 and "--storage" in r.stderr
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    r = _script("--kind", "q32", "--storage", url, "--rounds", "1", "--batch", "3", "--reps", "2",
                "--trials", "3", "--moves", "10", "--export-top", "2", "--out", str(tmp_path / "p"),
                "--no-progress")
    assert r.returncode == 0, r.stderr
    files = sorted((tmp_path / "p").glob("q32_tuned*.json"))
    assert [f.name for f in files] == ["q32_tuned_paper_1.json", "q32_tuned_paper_2.json"]
    imp = json.loads((tmp_path / "p" / "importance_q32_paper.json").read_text())
    assert imp["complete"] >= 1 and ("importance" in imp)
    pf = paramfile.load(files[0], "q")
    assert pf.label == "q32_tuned_paper_1" and pf.arena == "raycast:paper"
    assert pf.provenance["search"]["kind"] == "q32" and "tuning_score_travel" in pf.provenance
    doc = json.loads(files[0].read_text())
    assert doc["provenance"]["note"].startswith("tuned set")


def _run(script, *args):
    return subprocess.run([sys.executable, str(ROOT / "experiments" / script), *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


@pytest.fixture(scope="module")
def tuned_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("params")
    zl = paramfile.save(d / "zl.json", "zl", ZLParams(w_max=3.0), "zl_tuned_t_1", "raycast:paper",
                        {"tuning_score_travel": 0.5, "search": {"kind": "zl"}})
    q = paramfile.save(d / "q.json", "q", ql.QParams(gamma=0.99), "q4_tuned_t_1", "raycast:paper",
                       {"tuning_score_travel": 0.7, "search": {"kind": "q4"}})
    return zl, q


def test_validate_script(tuned_files, tmp_path):
    zl, q = tuned_files
    out = tmp_path / "v"
    r = _run("validate.py", "--params", str(zl), str(q), "--layouts", "paper,grid", "--reps", "2",
             "--trials", "4", "--moves", "15", "--last", "2", "--n-perm", "50", "--out", str(out),
             "--no-progress")
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "validation.json").read_text())
    assert [lay["layout"] for lay in doc["layouts"]] == ["paper", "grid"]
    agents = doc["layouts"][0]["agents"]
    assert set(agents) == {"zl", "q4", "q32", "zl_tuned_t_1", "q4_tuned_t_1"}
    assert agents["q4_tuned_t_1"]["kind"] == "q4" and len(agents["zl"]["travel_per_rep"]) == 2
    assert "tuning_score" in (out / "validation.csv").read_text().splitlines()[0]
    assert (out / "validation.png").stat().st_size > 0
    md = (out / "validation.md").read_text()
    assert "### `grid`" in md and "| zl_tuned_t_1 vs q4_tuned_t_1 |" in md
    assert not (tmp_path / "v.partial").exists()
    # an agent trained elsewhere (dqn_baseline.py's files) joins its layout's table and tests
    ext = tmp_path / "dqn"
    ext.mkdir()
    (ext / "summary.json").write_text(json.dumps({"agent": "dqn", "config": {"arena": "raycast",
                                                                          "layout": "paper"}}))
    rows = ["agent,repetition,trial,success,travelling,moves,forward,forward_fraction,cells,"
            "distance"]
    rows += [f"dqn,{r},{t},1,{int(r == 0)},15,10,0.6,12,40.0" for r in range(3) for t in range(4)]
    (ext / "per_episode.csv").write_text("\n".join(rows) + "\n")
    r = _run("validate.py", "--params", str(zl), "--external", str(ext), "--layouts", "paper",
             "--reps", "2", "--trials", "4", "--moves", "15", "--last", "2", "--n-perm", "50",
             "--out", str(tmp_path / "v2"), "--no-progress")
    assert r.returncode == 0, r.stderr
    lay = json.loads((tmp_path / "v2" / "validation.json").read_text())["layouts"][0]
    assert lay["agents"]["dqn"]["travel"] == pytest.approx(1 / 3)
    assert lay["agents"]["dqn"]["no_collision"] == 1.0
    assert any(p["b"] == "dqn" for p in lay["tests"]["travel"]["pairs"])
    toml = tmp_path / "two.toml"                      # a plain TOML table of fields: a ZL set
    toml.write_text("mu = 0.3\nw_max = 3.0\n")
    assert paramfile.family_of(toml) == "zl" and paramfile.family_of(q) == "q"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"mu": 0.3, "muu": 1.0}))
    r = _run("validate.py", "--params", str(bad), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "muu" in r.stderr and str(bad) in r.stderr
    assert not (tmp_path / "x").exists()


def test_ablate_and_why_scripts(tuned_files, tmp_path):
    zl, q = tuned_files
    r = _run("ablate.py", "--zl-params", str(zl), "--q-params", str(q), "--reps", "2", "--trials",
             "3", "--moves", "10", "--last", "2", "--out", str(tmp_path / "a"))
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "a" / "ablation.json").read_text())
    assert doc["changes"] == ["w_max"] and doc["ranking"] == ["w_max"]
    assert set(doc["run1"]) == {"tuned", "table3", "q4", "q4_tuned", "tuned-w_max", "table3+w_max"}
    r = _run("why.py", "--zl-params", str(zl), "--agents", "3", "--trials", "4", "--moves", "20",
             "--window", "2:4", "--out", str(tmp_path / "w"))
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "w" / "why.json").read_text())
    assert set(doc) == {"table3", "zl_tuned_t_1"}
    assert set(doc["table3"]["by_state"]) == {"ahead", "left", "right", "no signal"}
    moves = sum(s["moves"] for s in doc["table3"]["by_state"].values())
    assert moves > 0 and "cx_drive" in doc["table3"]
    r = _run("why.py", "--window", "9:3")
    assert r.returncode == 2 and "--window" in r.stderr


SHIPPED = ROOT / "experiments" / "params"


def test_shipped_parameter_files_load_and_are_labelled():
    """Every shipped tuned set loads with this code, says it is tuned, and names its search."""
    files = sorted(SHIPPED.glob("*_paper*.json"))
    files = [f for f in files if not f.name.startswith("importance")]
    assert len(files) >= 16
    for f in files:
        pf = paramfile.load(f, paramfile.family_of(f))
        assert "tuned" in pf.label or "minimal" in pf.label
        assert pf.arena == "raycast:paper"
        assert "not the paper's values" in pf.provenance["note"]
        if "tuned" in pf.label:
            assert pf.provenance["study_complete"] >= 900 and pf.provenance["search_commands"]


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["paper", "field"])
def test_avoid_reproduces_the_shipped_validation(layout, tmp_path):
    """`avoid.py --zl-params` reproduces the shipped validation run byte for byte (docs/results.md,
    "Validation on fresh seeds and unseen layouts"; about a minute each)."""
    out = tmp_path / layout
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "avoid.py"), "--layout", layout,
                        "--agents", "zl,zl_tuned,q4,q4_tuned,q32",
                        "--zl-params", str(SHIPPED / "zl_tuned_paper_1.json"),
                        "--q-params", str(SHIPPED / "q4_tuned_paper_1.json"),
                        "--allow-other-arena", "--seed", "50021", "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, cwd=ROOT, timeout=1200)
    assert r.returncode == 0, r.stderr
    shipped = ROOT / "docs" / "results" / f"tuned_{layout}" / "per_trial.csv"
    assert (out / "per_trial.csv").read_bytes() == shipped.read_bytes()
