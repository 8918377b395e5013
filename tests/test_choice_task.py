"""Choice-task references and tuning (issue 12 item 7): make_reference.py --from-choices and
--task bandit|reversal, tune.py --task bandit|reversal, the distance to generating parameters,
bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("optuna")

from conftest import load_script  # noqa: E402
from zltorch.fit.data.choices import choice_data_from_tensors, load_choices  # noqa: E402
from zltorch.fit.data.curves import load_curve  # noqa: E402
from zltorch.fit.data.success import (  # noqa: E402
    BEST_ARM_FROM,
    TASKS,
    ChoiceDesign,
    empirical_best_arm,
    success_curve,
)
from zltorch.fit.tuning.objectives import load_reference  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
ARENA_REF = ROOT / "fitting" / "references" / "zl_table3_paper_r20_t40_m12_seed0.csv"


def _main(script):
    return load_script(ROOT / "fitting" / script)


def _simulate(tmp_path, *extra, name="ref.csv"):
    out = tmp_path / name
    rc = _main("make_reference.py").main(["--task", "bandit", "--subjects", "6", "--trials", "30",
                                          "--set", "temperature=0.1", "--out", str(out), *extra])
    assert rc == 0
    return out


def test_declared_once():
    mr, tu = _main("make_reference.py"), _main("tune.py")
    assert mr.TASKS == TASKS == tu.TASKS and mr.BEST_ARM_FROM == BEST_ARM_FROM


def test_design_schedule_and_best_arm():
    d = ChoiceDesign("reversal", (0.8, 0.2), 10, 4)
    assert d.best_arm().tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 0, 0]
    assert torch.allclose(d.schedule()[5], torch.tensor([0.2, 0.8], dtype=torch.float64))
    with pytest.raises(ValueError, match="reversal-every"):
        ChoiceDesign("reversal", (0.8, 0.2), 10)
    with pytest.raises(ValueError, match="no arm is better"):
        ChoiceDesign("bandit", (0.5, 0.5), 10)


def test_success_curve_counts_and_cues():
    resp = torch.tensor([[0, 1, 0], [1, 1, 0]])
    outc = torch.tensor([[1.0, -1, 1], [-1, 1, 1]])
    cues = torch.tensor([[0, 1, 0], [1, 1, 0]])
    d = choice_data_from_tensors(resp, outc, 2, cues=cues)
    c = success_curve(d, torch.tensor([0, 1]))
    # cue0: trial 0 (subject 0, success), trial 2 (s0 success, s1 chose 0 != best 1)
    rows = list(zip(c.agent.tolist(), c.trials.tolist(), c.successes.tolist(), c.n.tolist()))
    assert rows == [("cue0", 0, 1, 1), ("cue0", 2, 1, 2), ("cue1", 0, 1, 1), ("cue1", 1, 1, 2)]
    # empirical (wins + 1) / (chosen + 2): subject 0: arm 0 3/4, arm 1 1/3; subject 1: arm 0
    # 2/3, arm 1 2/4
    assert empirical_best_arm(d).tolist() == [0, 0]


def test_from_choices_gives_the_simulated_counts(tmp_path):
    ref = _simulate(tmp_path)
    choices = tmp_path / "ref_choices.txt"
    meta = json.loads((tmp_path / "ref.json").read_text())
    assert meta["values"]["temperature"] == 0.1 and meta["design"]["probs"] == [0.8, 0.2]
    data = load_choices(choices)
    assert data.responses.shape == (6, 30)
    # by hand: the best arm is arm 0 (choice 1) on every trial
    k = (data.responses == 0).sum(0).numpy()
    out = tmp_path / "fc.csv"
    assert _main("make_reference.py").main(["--from-choices", str(choices), "--probs",
                                            "0.8,0.2", "--out", str(out)]) == 0
    got, sim = load_curve(out), load_curve(ref)
    assert np.array_equal(got.successes, k) and np.array_equal(got.n, np.full(30, 6))
    assert np.array_equal(got.successes, sim.successes)
    text = out.read_text()
    assert "# task: bandit" in text and "best' column" in text and f"{choices.name}" in text
    # without the best column: the empirical best arm
    plain = tmp_path / "plain.txt"
    plain.write_text("\n".join(ln.rsplit("\t", 1)[0] for ln in choices.read_text().splitlines()
                               if not ln.startswith("#")) + "\n")
    out2 = tmp_path / "fc2.csv"
    assert _main("make_reference.py").main(["--from-choices", str(plain), "--probs",
                                            "0.8,0.2", "--out", str(out2)]) == 0
    assert "empirical win rate" in out2.read_text()


def test_reversal_reference_records_its_design(tmp_path):
    ref = _simulate(tmp_path, "--reversal-every", "10", "--task", "reversal")
    r = load_reference(ref)
    assert r.meta["task"] == "reversal" and r.meta["reversal every"] == "10"
    from zltorch.fit.tuning.choice_scoring import reference_design
    d = reference_design(r)
    assert d.trials == 30 and d.reversal_every == 10 and d.probs == (0.8, 0.2)


def test_shipped_choice_references_carry_signal():
    tune = _main("tune.py")
    for task in ("bandit", "reversal"):
        path = tune.DEFAULT_REFERENCES[task]
        r = load_reference(path)
        assert r.meta["task"] == task and "SIMULATED" in path.read_text()
        assert path.with_suffix(".json").is_file()
        p = r.proportion
        assert p[0] <= 0.6 and p[-10:].mean() >= 0.75, (task, p[0], p[-10:].mean())
        if task == "reversal":        # the reversal at trial 50 knocks the curve down
            assert p[50:53].mean() < 0.5


def test_shipped_bandit_reference_regenerates(tmp_path):
    tune = _main("tune.py")
    path = tune.DEFAULT_REFERENCES["bandit"]
    cmd = next(ln for ln in path.read_text().splitlines() if ln.startswith("# command:"))
    argv = cmd.split("make_reference.py", 1)[1].split()
    out = tmp_path / "again.csv"
    assert _main("make_reference.py").main([*argv, "--out", str(out)]) == 0
    assert np.array_equal(load_curve(out).successes, load_curve(path).successes)


def test_tune_bandit_quick_end_to_end(tmp_path, capsys):
    out = tmp_path / "q"
    rc = _main("tune.py").main(["--task", "bandit", "--quick", "--no-progress", "--out",
                                str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    for f in ("best_params.json", "fit_vs_reference.png", "optuna_history.png",
              "optuna_importance.png", "trials.csv", "study.db"):
        assert (out / f).stat().st_size > 0, f
    best = json.loads((out / "best_params.json").read_text())
    assert best["task"] == "bandit" and best["arena"] is None and best["trials"] == 100
    assert set(best["choice_rule"]) == {"temperature"} and "temperature" not in best["params"]
    gen = best["generating"]
    assert set(gen["distance"]) == {"lambda_pos", "lambda_neg", "1-psi", "omega", "eta_i",
                                    "eta_d", "temperature"}
    for k in ("nll_generating_rescored", "nll_best_rescored", "nll_generating_rescored_many"):
        assert np.isfinite(gen[k])
    assert "generating parameters" in text and "difference" in text
    # best_params.json feeds back as a parameter file
    from zltorch.paramfile import load
    pf = load(out / "best_params.json", "zl")
    assert pf.params.lambda_pos == pytest.approx(best["best_values"]["lambda_pos"])


def test_tune_reversal_reference_simulated_here(tmp_path, capsys):
    ref = _simulate(tmp_path, "--reversal-every", "10", "--task", "reversal")
    rc = _main("tune.py").main(["--reference", str(ref), "--quick", "--no-progress",
                                "--rounds", "1", "--out", str(tmp_path / "q")])
    assert rc == 0        # the task comes from the reference's '# task:' line
    best = json.loads((tmp_path / "q" / "best_params.json").read_text())
    assert best["task"] == "reversal" and best["design"]["reversal_every"] == 10


def test_bad_input_exits_2(tmp_path, capsys):
    tune, mr = _main("tune.py"), _main("make_reference.py")
    with pytest.raises(SystemExit) as e:
        tune.main(["--task", "maze"])
    assert e.value.code == 2 and "invalid choice: 'maze'" in capsys.readouterr().err
    # a reference whose task does not match --task
    rc = tune.main(["--task", "bandit", "--reference", str(ARENA_REF), "--quick", "--no-progress",
                    "--out", str(tmp_path / "e")])
    err = capsys.readouterr().err
    assert rc == 2 and "a reference of task 'arena'" in err and "Traceback" not in err
    ref = _simulate(tmp_path)
    rc = tune.main(["--task", "arena", "--reference", str(ref), "--quick", "--no-progress",
                    "--out", str(tmp_path / "e2")])
    assert rc == 2 and "of task 'bandit'" in capsys.readouterr().err
    # a malformed choice file: one line naming file and line
    bad = tmp_path / "bad.txt"
    bad.write_text("subjID\ttrial\tchoice\toutcome\n1\t1\t0\t1\n")
    assert mr.main(["--from-choices", str(bad), "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"{bad}, line 2" in err and "1-based" in err
    # reversal data without a 'best' column
    plain = tmp_path / "plain.txt"
    plain.write_text("subjID\ttrial\tchoice\toutcome\n1\t1\t1\t1\n")
    assert mr.main(["--from-choices", str(plain), "--task", "reversal"]) == 2
    assert "need a column 'best'" in capsys.readouterr().err
    assert mr.main(["--task", "reversal", "--out", str(tmp_path / "y.csv")]) == 2
    assert "--reversal-every" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:     # checked while parsing, before anything runs
        mr.main(["--task", "bandit", "--set", "nope=1", "--out", str(tmp_path / "z.csv")])
    assert e.value.code == 2 and "nope" in capsys.readouterr().err
    # a choice-task reference with no '# probs:' line
    fc = tmp_path / "noprobs.csv"
    fc.write_text("# task: bandit\ntrial,successes,n\n0,1,2\n1,2,2\n")
    rc = tune.main(["--reference", str(fc), "--quick", "--no-progress", "--out",
                    str(tmp_path / "e3")])
    assert rc == 2 and "no '# probs:'" in capsys.readouterr().err


def test_from_choices_reversal_feeds_tune(tmp_path, capsys):
    """A reversal curve made from choice data (best column, --probs, --reversal-every) is a
    reference tune.py runs on."""
    _simulate(tmp_path, "--reversal-every", "10", "--task", "reversal")
    out = tmp_path / "fc.csv"
    mr = _main("make_reference.py")
    assert mr.main(["--from-choices", str(tmp_path / "ref_choices.txt"), "--task", "reversal",
                    "--probs", "0.8,0.2", "--reversal-every", "10", "--out", str(out)]) == 0
    assert np.array_equal(load_curve(out).successes, load_curve(tmp_path / "ref.csv").successes)
    rc = _main("tune.py").main(["--reference", str(out), "--quick", "--no-progress",
                                "--rounds", "1", "--out", str(tmp_path / "q")])
    assert rc == 0
    best = json.loads((tmp_path / "q" / "best_params.json").read_text())
    assert best["design"]["reversal_every"] == 10 and "generating" not in best


def test_choice_space_overrides_keep_the_temperature(tmp_path):
    from zltorch.fit.models.zl.spec import CHOICE_TASK_SPACE, FITTING_BASE
    from zltorch.studies.search_space import build_space
    sp = build_space(None, ["temperature=0.02:1:log", "mu=0.2:0.6", "omega=drop"],
                     base=CHOICE_TASK_SPACE)
    assert sp["temperature"].high == 1 and "omega" not in sp.names and sp.extra
    f = tmp_path / "space.json"
    f.write_text(json.dumps({"params": {"temperature": [0.05, 0.5, "log"]}}))
    sp2 = build_space(f, [], base=CHOICE_TASK_SPACE)
    assert sp2["temperature"].low == 0.05
    only = build_space(None, ["temperature=0.05:0.5:log"], only=True, base=CHOICE_TASK_SPACE)
    assert only.names == ["temperature"]
    p = sp.params_for({"mu": 0.3, "temperature": 0.2}, FITTING_BASE)
    assert p.mu == 0.3 and sp.extra_values({"mu": 0.3, "temperature": 0.2}) == {"temperature": 0.2}
    with pytest.raises(ValueError, match="low=1 must be < high=0.5"):
        build_space(None, ["temperature=1:0.5"], base=CHOICE_TASK_SPACE)
    rc = _main("tune.py").main(["--task", "bandit", "--objective", "performance", "--quick",
                                "--no-progress", "--out", str(tmp_path / "e")])
    assert rc == 2


def test_gng_reference_tune_and_from_choices(tmp_path, capsys):
    """Go/no-go end to end: the shipped simulated reference (cue-major presentations) carries
    signal and regenerates; --from-choices of its choices file gives the same counts; tune.py
    --task gng fits it on ZL's own rule (choice_noise in the space, not the temperature)."""
    from zltorch.fit.data.choices import load_choices
    from zltorch.fit.data.success import gng_success_curve

    tune, mr = _main("tune.py"), _main("make_reference.py")
    path = tune.DEFAULT_REFERENCES["gng"]
    r = load_reference(path)
    assert r.meta["task"] == "gng" and int(r.meta["trials per cue"]) == 60
    assert len(r.trials) == 240 and "SIMULATED" in path.read_text()
    first = np.concatenate([r.successes[c * 60:c * 60 + 10] for c in range(4)]).sum() / 800
    last = np.concatenate([r.successes[c * 60 + 50:c * 60 + 60] for c in range(4)]).sum() / 800
    assert last > first + 0.05, (first, last)
    cmd = next(ln for ln in path.read_text().splitlines() if ln.startswith("# command:"))
    again = tmp_path / "again.csv"
    assert mr.main([*cmd.split("make_reference.py", 1)[1].split(), "--out", str(again)]) == 0
    assert np.array_equal(load_curve(again).successes, load_curve(path).successes)
    choices = again.with_name(again.stem + "_choices.txt")
    data = load_choices(choices)
    assert data.task == "gng" and data.n_subjects == 20
    fc = tmp_path / "fc.csv"
    assert mr.main(["--from-choices", str(choices), "--probs", "0.9", "--out", str(fc)]) == 0
    assert np.array_equal(load_curve(fc).successes, load_curve(path).successes)
    assert np.array_equal(gng_success_curve(data).successes, load_curve(path).successes)
    out = tmp_path / "t"
    assert tune.main(["--task", "gng", "--quick", "--no-progress", "--out", str(out)]) == 0
    best = json.loads((out / "best_params.json").read_text())
    assert best["task"] == "gng" and best["trials"] == 240
    assert "choice_noise" in best["generating"]["distance"]
    assert "temperature" not in best["generating"]["distance"]
    assert "generating parameters" in capsys.readouterr().out
    # bad input: --trials on a cue-major curve, a gng design of trials not a multiple of 4, a
    # temperature for ZL's own rule
    assert tune.main(["--task", "gng", "--trials", "100", "--quick", "--no-progress",
                      "--out", str(tmp_path / "t2")]) == 2
    assert "cue-major" in capsys.readouterr().err
    assert mr.main(["--task", "gng", "--trials", "30", "--out", str(tmp_path / "b.csv")]) == 2
    with pytest.raises(SystemExit) as e:     # checked while parsing, before anything runs
        mr.main(["--task", "gng", "--set", "temperature=0.1", "--out", str(tmp_path / "c.csv")])
    assert e.value.code == 2 and "temperature" in capsys.readouterr().err


def test_from_choices_gng_needs_probs_then_feeds_tune(tmp_path, capsys):
    """make_reference.py --from-choices on go/no-go data refuses a curve tune.py could not run
    (no '# probs:'), naming --probs; with --probs, tune.py --reference OUT runs on it."""
    from zltorch.fit.data.designs import GngDesign, write_choices
    from zltorch.fit.models import GNG

    g = torch.Generator().manual_seed(4)
    sim = GNG().simulate(GNG().sample_values(3, g), GngDesign(trials_per_cue=8), generator=g)
    data = write_choices(sim, tmp_path / "gng.txt")
    mr, out = _main("make_reference.py"), tmp_path / "gng_curve.csv"
    assert mr.main(["--from-choices", str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--probs P" in err and str(data) in err
    assert not out.exists()
    assert mr.main(["--from-choices", str(data), "--probs", "0.8", "--out", str(out)]) == 0
    assert "# probs: 0.8" in out.read_text()
    rc = _main("tune.py").main(["--reference", str(out), "--quick", "--no-progress",
                                "--rounds", "1", "--out", str(tmp_path / "t")])
    assert rc == 0
    best = json.loads((tmp_path / "t" / "best_params.json").read_text())
    assert best["task"] == "gng" and best["trials"] == 32
