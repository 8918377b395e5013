"""experiments/avoid.py as a user runs it: --quick writes every promised file, the JSON has the
promised keys, the same seed gives the same CSV, and bad input exits with status 2 and a message."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import load_script
from zltorch import cli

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
    for key in ("config", "wall_time_s", "agents", "tests", "tests_travel", "spin", "last",
                "files"):
        assert key in s, key
    assert set(s["agents"]) == {"zl", "q4", "q32", "zl_raw"}
    assert len(s["tests"]["pairs"]) == 6
    for pair in s["tests"]["pairs"]:
        assert {"a", "b", "pooled_chi2", "per_repetition"} <= set(pair)
        assert 0.0 <= pair["pooled_chi2"]["yates"]["p"] <= 1.0
        assert 0.0 <= pair["per_repetition"]["mannwhitney_p"] <= 1.0
        assert 0.0 < pair["per_repetition"]["permutation_p"] <= 1.0
    for a in s["agents"].values():
        for k in ("last_p_no_collision", "last_forward_fraction", "last_mean_distance",
                  "last_mean_cells"):
            assert k in a
    header = (out / "per_trial.csv").read_text().splitlines()[0].split(",")
    assert header == CSV_COLUMNS
    assert "Last" in r.stdout and "Pairwise" in r.stdout


def test_same_seed_same_csv(tmp_path):
    avoid = load_script("experiments/avoid.py")
    common = ["--reps", "2", "--trials", "3", "--moves", "12", "--agents", "zl,q4", "--no-progress",
              "--backend", "torch", "--seed", "7", "--n-perm", "200"]
    assert avoid.main(common + ["--out", str(tmp_path / "a")]) == 0
    assert avoid.main(common + ["--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "a" / "per_trial.csv").read_bytes() == (tmp_path / "b"
                                                               / "per_trial.csv").read_bytes()


@pytest.mark.parametrize("argv, needle", [
    (["--agents", "zl,dqn"], "unknown agent"),
    (["--arena", "maze"], "invalid choice"),
    (["--reps", "0"], "--reps 0: expected >= 1"),
    (["--trials", "-3"], "--trials -3: expected >= 1"),
    (["--moves", "0"], "--moves 0: expected >= 1"),
    (["--layout", "no-such-layout"], "cannot build"),
])
def test_bad_input_exits_2(argv, needle, tmp_path, capsys):
    avoid = load_script("experiments/avoid.py")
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


# --- tuned parameter files: --zl-params / --q-params --------------------------------------------

def _paramfile(tmp_path, name, family="zl", arena="raycast:paper", label=None, **values):
    from zltorch import paramfile
    from zltorch.agents.qlearning import QParams
    from zltorch.params import ZLParams
    params = (ZLParams if family == "zl" else QParams)(**values)
    return paramfile.save(tmp_path / name, family, params, label or name.split(".")[0], arena,
                          {"command": "test", "note": "tuned set: not the paper's values"})


def test_tuned_agents_are_labelled_and_recorded(tmp_path):
    zf = _paramfile(tmp_path, "zl_tuned_paper_1.json", mu=0.3, w_max=3.0)
    qf = _paramfile(tmp_path, "q4_tuned_paper_1.json", "q", epsilon=0.1, epsilon_trials=math.inf)
    out = tmp_path / "t"
    r = run("--quick", "--agents", "zl,zl_tuned,q4,q4_tuned", "--zl-params", str(zf),
            "--q-params", str(qf), "--out", str(out), "--no-progress", "--n-perm", "200")
    assert r.returncode == 0, r.stderr
    assert "ZL tuned (zl_tuned_paper_1)" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert list(s["agents"]) == ["zl", "zl_tuned", "q4", "q4_tuned"]
    zt, qt = s["agents"]["zl_tuned"], s["agents"]["q4_tuned"]
    assert zt["label"] == "ZL tuned (zl_tuned_paper_1)"
    assert zt["paramfile"]["file"] == str(zf) and zt["paramfile"]["label"] == "zl_tuned_paper_1"
    assert zt["paramfile"]["params"]["mu"] == 0.3 and zt["paramfile"]["params"]["w_max"] == 3.0
    assert zt["paramfile"]["provenance"]["command"] == "test"
    assert zt["tuned_in"] == zt["run_arena"] == "raycast:paper"
    assert qt["paramfile"]["params"]["epsilon"] == 0.1
    assert qt["paramfile"]["params"]["epsilon_trials"] == math.inf
    assert "paramfile" not in s["agents"]["zl"] and "paramfile" not in s["agents"]["q4"]
    agents = {line.split(",")[0] for line in (out / "per_trial.csv").read_text().splitlines()[1:]}
    assert agents == {"zl", "zl_tuned", "q4", "q4_tuned"}
    assert (out / "route_zl_tuned.png").is_file()


def test_defaults_file_reproduces_the_untuned_agent(tmp_path):
    """A file holding exactly Table 3, run as the only ZL agent, gives zl's per-trial numbers (the
    same batch, the same random draws; beside other ZL agents the batch, and the draws, differ)."""
    avoid = load_script("experiments/avoid.py")
    f = _paramfile(tmp_path, "zl_defaults.json")
    common = ["--quick", "--no-progress", "--n-perm", "200", "--seed", "5"]
    assert avoid.main(common + ["--agents", "zl_tuned", "--zl-params", str(f),
                                "--out", str(tmp_path / "t")]) == 0
    assert avoid.main(common + ["--agents", "zl", "--out", str(tmp_path / "u")]) == 0
    tuned = (tmp_path / "t" / "per_trial.csv").read_text().splitlines()
    plain = (tmp_path / "u" / "per_trial.csv").read_text().splitlines()
    assert all(line.startswith("zl_tuned,") for line in tuned[1:])
    assert [line.replace("zl_tuned,", "zl,", 1) for line in tuned] == plain


def test_toml_file_of_two_fields(tmp_path):
    avoid = load_script("experiments/avoid.py")
    f = tmp_path / "mine.toml"
    f.write_text("mu = 0.3\nw_max = 3.0\n")
    out = tmp_path / "t"
    assert avoid.main(["--quick", "--no-progress", "--n-perm", "200", "--agents", "zl,zl_tuned",
                       "--zl-params", str(f), "--out", str(out)]) == 0
    p = json.loads((out / "summary.json").read_text())["agents"]["zl_tuned"]["paramfile"]["params"]
    assert p["mu"] == 0.3 and p["w_max"] == 3.0 and p["beta"] == 0.005


def test_other_arena_with_allow(tmp_path):
    f = _paramfile(tmp_path, "zl_tuned_field_1.json", arena="raycast:field", mu=0.3)
    out = tmp_path / "t"
    r = run("--quick", "--agents", "zl_tuned", "--zl-params", str(f), "--allow-other-arena",
            "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    a = json.loads((out / "summary.json").read_text())["agents"]["zl_tuned"]
    assert a["tuned_in"] == "raycast:field" and a["run_arena"] == "raycast:paper"


def _bad_file(tmp_path, case):
    """(file, --agents, option) of one bad input; the file is named after the case."""
    if case == "other_arena":
        return _paramfile(tmp_path, "zl_tuned_field_1.json",
                          arena="raycast:field"), "zl_tuned", "--zl-params"
    if case == "wrong_family":
        return _paramfile(tmp_path, "q_set.json", "q"), "zl_tuned", "--zl-params"
    if case == "other_fields":
        f = _paramfile(tmp_path, "old_q.json", "q")
        doc = json.loads(f.read_text())
        doc["fields"].remove("q_init")
        del doc["params"]["q_init"]
        f.write_text(json.dumps(doc))
        return f, "q4_tuned", "--q-params"
    text = {"unknown_field": '{"mu": 0.3, "bogus": 1}', "out_of_range": '{"epsilon": 1.5}',
            "bad_json": '{"mu": 0.3,', "bad_toml": "mu = = 0.3\n"}[case]
    f = tmp_path / f"{case}.{'toml' if case == 'bad_toml' else 'json'}"
    f.write_text(text)
    return f, ("q32_tuned" if case == "out_of_range" else "zl_tuned"), \
        ("--q-params" if case == "out_of_range" else "--zl-params")


@pytest.mark.parametrize("case, needle", [
    ("unknown_field", "bogus"),
    ("out_of_range", "epsilon"),
    ("wrong_family", "family"),
    ("other_fields", "q_init"),
    ("bad_json", "not valid JSON"),
    ("bad_toml", "not valid TOML"),
    ("other_arena", "raycast:field"),
])
def test_bad_paramfile_exits_2_naming_file_and_field(tmp_path, case, needle):
    f, agent, opt = _bad_file(tmp_path, case)
    r = run("--quick", "--agents", f"zl,{agent}", opt, str(f), "--out", str(tmp_path / "x"),
            "--no-progress", timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert str(f) in r.stderr and needle in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("argv, needle", [
    (["--agents", "zl,zl_tuned"], "give its file with --zl-params"),
    (["--agents", "q4,q32_tuned"], "give its file with --q-params"),
    (["--agents", "zl", "--zl-params", "x.json"], "names none of its agents"),
])
def test_tuned_agent_without_its_file_exits_2(argv, needle, tmp_path, capsys):
    avoid = load_script("experiments/avoid.py")
    with pytest.raises(SystemExit) as err:
        avoid.main(argv + ["--out", str(tmp_path / "x")])
    assert err.value.code == 2
    assert needle in capsys.readouterr().err


# --- an interrupted run leaves nothing that looks finished ----------------------------------------

LONG = ["--agents", "zl", "--reps", "2", "--trials", "2000", "--moves", "400", "--no-progress",
        "--backend", "torch", "--n-perm", "200"]


def _interrupt(out: Path):
    """Start a long run, wait until it is running (its first lines printed), send SIGINT."""
    import signal
    import time
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, str(SCRIPT), *LONG, "--out", str(out)], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:               # the second line, printed just before the run
            if "reps x" in line:
                break
        time.sleep(1.0)
        assert proc.poll() is None, "the run finished before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, stderr


@pytest.mark.parametrize("existed", [False, True])
def test_ctrl_c_exits_130_with_one_line_and_no_finished_looking_folder(tmp_path, existed):
    """Issue 10: Ctrl-C is exit status 130 and a one-line message, no traceback; the output folder
    does not hold a per_trial.csv (nor anything else) that could be taken for a finished run."""
    out = tmp_path / "run"
    if existed:                                  # an earlier result of avoid.py (its manifest)
        with cli.staged(out, "avoid.py") as tmp:
            (tmp / "summary.json").write_text("{}")
    code, stderr = _interrupt(out)
    assert code == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert lines == [f"avoid.py: interrupted; nothing written to {out}"], stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == (["run"] if existed else [])
    if existed:                                  # the earlier result stays
        assert sorted(p.name for p in out.iterdir()) == [cli.MANIFEST, "summary.json"]


@pytest.mark.parametrize("existed", [False, True])
def test_interrupt_while_writing_leaves_no_per_trial_csv(tmp_path, monkeypatch, capsys, existed):
    """Interrupted after per_trial.csv is written but before the figures and summary.json: the
    CSV is not left in --out on its own."""
    avoid = load_script("experiments/avoid.py")

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(avoid, "summarise", interrupted)
    out = tmp_path / "run"
    if existed:
        out.mkdir()
    try:
        code = avoid.main(["--reps", "1", "--trials", "2", "--moves", "5", "--agents", "zl",
                           "--no-progress", "--n-perm", "50", "--out", str(out)])
    except KeyboardInterrupt:
        pytest.fail("KeyboardInterrupt escaped avoid.main")
    assert code == 130
    assert "avoid.py: interrupted" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == (["run"] if existed else [])
    assert not out.exists() or list(out.iterdir()) == []


def test_parse_args_creates_nothing(tmp_path, monkeypatch):
    """Issue 10 item 5 (for avoid.py): parse_args checks, main creates the folder and the arena."""
    avoid = load_script("experiments/avoid.py")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(avoid, "make_arena", lambda args: pytest.fail("parse_args built the arena"))
    args = avoid.parse_args(["--quick", "--out", str(tmp_path / "a" / "b")])
    assert args.reps == 3 and not (tmp_path / "a").exists()
    args = avoid.parse_args(["--quick"])       # the default folder under results/ is only named
    assert args.out.startswith("results") and list(tmp_path.iterdir()) == []
