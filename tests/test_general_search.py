"""The search over layouts (zltorch.search): training rooms by name, one batch per block over
every layout, the score the mean over layouts; validation on fresh rooms of a family."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from zltorch.params import ZLParams
from zltorch.search.evaluate import Candidate, evaluate, travel_per_rep
from zltorch.search.layouts import TrainingRooms, expand_layouts
from zltorch.search.study import SearchConfig, run_search, top_trials

ROOT = Path(__file__).resolve().parents[1]


def test_expand_layouts():
    assert expand_layouts("paper, sparse:2-4,dense:7") == ["paper", "sparse:2", "sparse:3",
                                                           "sparse:4", "dense:7"]
    with pytest.raises(ValueError, match="A <= B"):
        expand_layouts("sparse:4-2")
    with pytest.raises(ValueError, match="twice"):
        expand_layouts("paper,paper")
    with pytest.raises(ValueError, match="names no layout"):
        expand_layouts(" , ")


def test_a_block_scores_each_layout_as_alone():
    """Set-major agents (set, layout, rep): each layout's rows of a set are that layout's run."""
    rooms = TrainingRooms("paper,sparse:1")
    cands = [Candidate("a", "zl", ZLParams()), Candidate("b", "zl", ZLParams(w_max=3.0))]
    recs, *_ = evaluate(cands, 2 * 3, 4, 40, rooms.arena(3), seed=2)
    lay = rooms.arena(3).reset(12).layout
    assert lay.tolist() == [0, 0, 0, 1, 1, 1] * 2
    per = rooms.per_layout(travel_per_rep(recs["a"], 2, 1), 3)
    assert len(per) == 2
    assert per[0] == pytest.approx(float(travel_per_rep(recs["a"], 2, 1)[:3].mean()))


def test_search_over_layouts_records_every_layout(tmp_path):
    cfg = SearchConfig(kind="zl", layouts="paper,sparse:1", trials=3, moves=15, reps=2,
                       seed_blocks=2, batch=3, rounds=1, storage=f"sqlite:///{tmp_path / 's.db'}",
                       progress=False, heartbeat=0)
    assert cfg.name == "search-zl-paper+sparse1"
    study, _ = run_search(cfg, log=lambda m: None)
    assert study.user_attrs["search_config"]["layouts"] == "paper,sparse:1"
    for t in top_trials(study, 3):
        per = t.user_attrs["travel_per_layout"]
        assert list(per) == ["paper", "sparse:1"]
        assert len(t.user_attrs["travel_per_rep"]) == 4              # 2 reps x 2 layouts
        assert t.value == pytest.approx(sum(per.values()) / 2, abs=1e-5)


def test_validate_script_on_a_family(tmp_path):
    d = tmp_path / "v"
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "validate.py"),
                        "--baselines", "zl,q4", "--layouts", "paper", "--families", "sparse",
                        "--family-layouts", "2", "--reps", "2", "--trials", "4", "--moves", "30",
                        "--last", "2", "--n-perm", "50", "--no-progress", "--out", str(d)],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    fam = json.loads((d / "families.json").read_text())["sparse"]
    assert fam["layouts"] == ["sparse:1000", "sparse:1001"] and len(fam["difficulty"]) == 2
    assert set(fam["agents"]) == {"zl", "q4"}
    assert (d / "difficulty.png").stat().st_size > 0
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "validate.py"),
                        "--baselines", "zl", "--families", "mazes", "--out", str(d / "x")],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and "mazes" in r.stderr


def test_torch_and_c_multi_arena_score_the_same():
    rooms = ["paper", "corridors:2"]
    from zltorch.arena import MultiRaycastArena
    al = torch.repeat_interleave(torch.arange(2), 2)
    cands = [Candidate("a", "q4", __import__("zltorch").agents.qlearning.QParams())]
    a, *_ = evaluate(cands, 4, 3, 40, MultiRaycastArena(rooms, al, backend="c"), seed=1)
    b, *_ = evaluate(cands, 4, 3, 40, MultiRaycastArena(rooms, al, backend="torch"), seed=1)
    assert torch.equal(a["a"].success, b["a"].success) and torch.equal(a["a"].moves, b["a"].moves)


def test_sb3_search_tiny(tmp_path):
    pytest.importorskip("stable_baselines3")
    url = f"sqlite:///{tmp_path / 'sb3.db'}"
    base = [sys.executable, str(ROOT / "experiments" / "sb3_search.py"), "--layouts", "paper",
            "--reps", "1", "--episodes", "3", "--moves", "20", "--last", "2", "--storage", url]
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))
    for algo in ("ppo", "dqn"):
        r = subprocess.run(base + ["--algo", algo], capture_output=True, text=True, cwd=ROOT,
                           timeout=600, env=env)
        assert r.returncode == 0, r.stderr
        assert f"study 'sb3-{algo}-paper': 1 sets" in r.stdout
    assert [p.name for p in tmp.glob("SB3-*")] == []     # no SB3 logger folder left behind
    r = subprocess.run(base[:2] + ["--algo", "ppo"], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2 and "--storage" in r.stderr
