"""experiments/avoid.py as a user runs it: --quick writes every promised file, the JSON has the
promised keys, the same seed gives the same CSV, and bad input exits with status 2 and a message."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "avoid.py"
FILES = ["per_trial.csv", "fig9_proportion.png", "fig10_last30.png", "fig6_route_q32.png",
         "fig7_route_q4.png", "fig8_route_zl.png", "route_zl_raw.png", "summary.json"]
CSV_COLUMNS = ["agent", "trial", "reps", "p_no_collision", "ci_low", "ci_high",
               "p_travel_no_collision", "mean_moves", "mean_forward_fraction", "mean_distance",
               "mean_cells"]


def run(*args, timeout=120):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=env)


def test_quick_writes_every_file(tmp_path):
    out = tmp_path / "quick"
    r = run("--quick", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    for f in FILES:
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    s = json.loads((out / "summary.json").read_text())
    for key in ("config", "wall_time_s", "agents", "tests", "tests_travel", "spin", "last", "files"):
        assert key in s, key
    assert set(s["agents"]) == {"zl", "q4", "q32", "zl_raw"}
    assert len(s["tests"]["pairs"]) == 6
    for pair in s["tests"]["pairs"]:
        assert {"a", "b", "pooled_chi2", "per_repetition"} <= set(pair)
        assert 0.0 <= pair["pooled_chi2"]["yates"]["p"] <= 1.0
        assert 0.0 <= pair["per_repetition"]["mannwhitney_p"] <= 1.0
        assert 0.0 < pair["per_repetition"]["permutation_p"] <= 1.0
    for a in s["agents"].values():
        for k in ("last_p_no_collision", "last_forward_fraction", "last_mean_distance", "last_mean_cells"):
            assert k in a
    header = (out / "per_trial.csv").read_text().splitlines()[0].split(",")
    assert header == CSV_COLUMNS
    assert "Last" in r.stdout and "Pairwise" in r.stdout


def test_same_seed_same_csv(tmp_path):
    sys.path.insert(0, str(ROOT / "experiments"))
    import avoid
    common = ["--reps", "2", "--trials", "3", "--moves", "12", "--agents", "zl,q4", "--no-progress",
              "--backend", "torch", "--seed", "7", "--n-perm", "200"]
    assert avoid.main(common + ["--out", str(tmp_path / "a")]) == 0
    assert avoid.main(common + ["--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "a" / "per_trial.csv").read_bytes() == (tmp_path / "b" / "per_trial.csv").read_bytes()


@pytest.mark.parametrize("argv, needle", [
    (["--agents", "zl,dqn"], "unknown agent"),
    (["--arena", "maze"], "invalid choice"),
    (["--reps", "0"], "--reps must be a positive integer"),
    (["--trials", "-3"], "--trials must be a positive integer"),
    (["--moves", "0"], "--moves must be a positive integer"),
    (["--layout", "no-such-layout"], "cannot build"),
])
def test_bad_input_exits_2(argv, needle, tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "experiments"))
    import avoid
    with pytest.raises(SystemExit) as err:
        avoid.main(argv + ["--out", str(tmp_path / "x")])
    assert err.value.code == 2
    assert needle in capsys.readouterr().err


def test_unwritable_out_is_a_message_not_a_traceback(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    r = run("--quick", "--out", str(blocker / "sub"), timeout=60)
    assert r.returncode == 2
    assert "cannot write to --out" in r.stderr and "Traceback" not in r.stderr
