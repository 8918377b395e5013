"""experiments/dqn_baseline.py as a user runs it: a tiny budget writes every promised file with
avoid.py's per_trial.csv columns, the same seed gives the same numbers, bad input exits 2, missing
Stable-Baselines3 is a message naming the extra. Skips where stable-baselines3 is not installed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import load_script

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "dqn_baseline.py"
CSV_COLUMNS = ["agent", "trial", "reps", "p_no_collision", "ci_low", "ci_high",
               "p_travel_no_collision", "mean_moves", "mean_forward_fraction", "mean_distance",
               "mean_cells"]
TINY = ["--reps", "2", "--episodes", "3", "--moves", "20", "--no-progress"]


def run(*args, timeout=120, pre=""):
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    cmd = [sys.executable, str(SCRIPT), *args] if not pre else [
        sys.executable, "-c", f"{pre}\nimport runpy, sys\nsys.argv = {[str(SCRIPT), *args]!r}\n"
                              f"runpy.run_path({str(SCRIPT)!r}, run_name='__main__')"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


def test_missing_sb3_names_the_extra(tmp_path):
    r = run(*TINY, "--out", str(tmp_path / "x"),
            pre="import sys; sys.modules['stable_baselines3'] = None")
    assert r.returncode == 2, r.stderr
    assert 'pip install -e ".[rl]"' in r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("bad, message", [
    (["--reps", "0"], "--reps 0: expected >= 1"),
    (["--episodes", "-1"], "--episodes must be a positive integer"),
    (["--layout", "nowhere"], "'nowhere'"),
    (["--observation", "pixels"], "invalid choice: 'pixels'"),
    (["--eps-final", "1.5"], "--eps-final must be in [0, 1]"),
    (["--net-arch", "32,x"], "--net-arch"),
])
def test_bad_input_exits_2(tmp_path, capsys, bad, message):
    # in-process: parse_args is what the script runs first, and creates nothing
    dqn_baseline = load_script(SCRIPT)
    with pytest.raises(SystemExit) as exc:
        dqn_baseline.main([*TINY, "--out", str(tmp_path / "x"), *bad])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_help_says_what_it_writes():
    r = run("--help")
    assert r.returncode == 0
    for word in ("per_trial.csv", "summary.json", "learning_curve.png", "--eps-trials"):
        assert word in r.stdout, word


def test_tiny_run_writes_every_file_and_repeats(tmp_path):
    pytest.importorskip("stable_baselines3",
                        reason="stable-baselines3 not installed: pip install -e '.[rl]'")
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        r = run(*TINY, "--seed", "5", "--out", str(out))
        assert r.returncode == 0, r.stderr
    for f in ("per_trial.csv", "per_episode.csv", "summary.json", "learning_curve.png"):
        assert (a / f).is_file() and (a / f).stat().st_size > 0, f
    assert not any(p.name.endswith(".partial") for p in tmp_path.iterdir())
    assert (a / "per_trial.csv").read_text().splitlines()[0].split(",") == CSV_COLUMNS
    rows = (a / "per_episode.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 3  # exactly --episodes trials per repetition
    s = json.loads((a / "summary.json").read_text())
    assert len(s["per_rep_last_p_no_collision"]) == 2
    assert len(s["per_rep_last_p_travel_no_collision"]) == 2
    assert s["hyperparameters"]["policy_kwargs"] == {"net_arch": [32, 32]}
    assert s["config"]["episodes"] == 3 and s["wall_time_s"] > 0
    for f in ("per_trial.csv", "per_episode.csv"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f  # same seed, same numbers
    # an existing non-empty --out is refused without --overwrite
    r = run(*TINY, "--out", str(a))
    assert r.returncode == 2 and "--overwrite" in r.stderr


def test_ctrl_c_exits_130_and_leaves_no_output(tmp_path):
    pytest.importorskip("stable_baselines3",
                        reason="stable-baselines3 not installed: pip install -e '.[rl]'")
    out = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, str(SCRIPT), "--reps", "50", "--no-progress", "--out",
                          str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                         env=env)
    try:
        assert p.stdout.readline().startswith("SB3 DQN")  # printed just before training starts
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == f"dqn_baseline.py: interrupted; nothing written to {out}"
    assert not out.exists() and list(tmp_path.iterdir()) == []  # no --out, no partial folder
