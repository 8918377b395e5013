"""fitting/fit_choices.py: every model, --hierarchical, the posterior predictive check, bad inputs
(issue 12 items 6 and 8). Small simulated data written with
zltorch.fit.data.designs.write_choices."""

import csv
import json

import pytest
import torch

from conftest import load_script
from zltorch.fit.data.designs import BanditDesign, GngDesign, write_choices
from zltorch.fit.models import GNG, RW

FILES = ("fit_choices.csv", "models.csv", "fit_choices.json", "comparison.png", "ppc.png",
         "ppc.csv")
KEYS = ("loglik", "aic", "bic", "heldout_loglik", "seconds", "k")


def _mod():
    return load_script("fitting/fit_choices.py")


def _run(argv):
    """Exit status of the command (main's return value, or argparse's SystemExit)."""
    try:
        return _mod().main([str(a) for a in argv])
    except SystemExit as e:
        return e.code


def _simulated_file(tmp_path_factory, model, design, seed, name):
    """3 subjects of ``model`` on ``design``, written in hBayesDM's format."""
    g = torch.Generator().manual_seed(seed)
    sim = model.simulate(model.sample_values(3, g), design, generator=g)
    return write_choices(sim, tmp_path_factory.mktemp(name) / f"{name}.txt")


@pytest.fixture(scope="module")
def bandit_file(tmp_path_factory):
    return _simulated_file(tmp_path_factory, RW(), BanditDesign(n_trials=30), 1, "bandit")


@pytest.fixture(scope="module")
def gng_file(tmp_path_factory):
    return _simulated_file(tmp_path_factory, GNG(), GngDesign(trials_per_cue=10), 2, "gng")


def _read(out):
    summary = json.loads((out / "fit_choices.json").read_text())
    with open(out / "fit_choices.csv") as f:
        rows = list(csv.DictReader(f))
    with open(out / "models.csv") as f:
        models = list(csv.DictReader(f))
    with open(out / "ppc.csv") as f:
        ppc = list(csv.DictReader(f))
    return summary, rows, models, ppc


def test_bandit_every_model_every_file(bandit_file, tmp_path, capsys):
    out = tmp_path / "fc"
    assert _run([bandit_file, "--quick", "--no-progress", "--out", out]) == 0
    for name in FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert not (tmp_path / "fc.partial").exists()
    summary, rows, models, ppc = _read(out)
    names = ("zl", "zl_softmax", "rw", "rw2")
    assert summary["models"] == list(names) and summary["task"] == "bandit"
    for n in names:
        assert all(k in summary[n] for k in KEYS), summary[n]
        assert "ibic" not in summary[n] and "em" not in summary[n]
    assert summary["zl"]["params"][-1] == "choice_noise"       # "zl" is ZL's own rule now
    assert summary["zl_softmax"]["params"][-1] == "temperature"
    assert {"settings", "chance", "data", "task", "verdict"} <= set(summary)
    assert len(rows) == 3 * len(names) and {r["model"] for r in rows} == set(names)
    assert {"subject", "loglik", "aic", "bic", "heldout_loglik", "alpha", "alpha_se"} <= set(
        rows[0])
    # the held-out caveats (issue 18 item 3): the training fit's bounds, the worst trial
    assert {"heldout_at_bound", "heldout_bound_params", "heldout_worst_trial",
            "heldout_worst_logp", "heldout_worst_share", "heldout_dominated"} <= set(rows[0])
    assert all(float(r["heldout_worst_logp"]) <= 0 for r in rows)
    assert "heldout_dominated" in summary["rw"] and "warnings" in summary["verdict"]
    assert [r["model"] for r in models] == list(names)
    assert sum(int(r["n_subjects_best_bic"]) for r in models) == 3
    assert {r["model"] for r in ppc} == {"data", *names}
    assert {r["curve"] for r in ppc} == {"P(better arm)"}
    text = capsys.readouterr().out
    assert "verdict: BIC prefers" in text and "held-out LL prefers" in text


def test_gng_hierarchical_adds_ibic(gng_file, tmp_path, capsys):
    out = tmp_path / "g"
    assert _run([gng_file, "--quick", "--hierarchical", "--no-progress", "--out", out]) == 0
    summary, rows, models, ppc = _read(out)
    assert summary["task"] == "gng" and summary["models"] == ["zl", "rw", "gng"]
    for n in ("zl", "rw", "gng"):
        assert all(k in summary[n] for k in KEYS)
        assert isinstance(summary[n]["ibic"], float)
        assert {"ibic", "group_values", "heldout_loglik", "loglik"} <= set(summary[n]["em"])
    assert {"em_loglik", "em_heldout_loglik", "em_xi", "em_xi_se"} <= set(rows[-1])
    assert all(r["ibic"] not in ("", "nan") for r in models)
    assert len({r["curve"] for r in ppc}) == 4                      # P(go) per cue
    text = capsys.readouterr().out
    assert "iBIC prefers" in text
    # 3 subjects, fewer than k + 1 for zl (go/no-go's default ZL, the no-go neuron with mu and a
    # lapse fitted: k=6): a warning on the verdict line, and in the JSON
    verdict = next(ln for ln in text.splitlines() if ln.startswith("verdict:"))
    assert "the group prior is not identified" in verdict
    assert "zl (k=6)" in summary["verdict"]["warnings"]["ibic"]
    assert {"em_heldout_worst_logp", "em_heldout_dominated"} <= set(rows[-1])


def test_bandit_hierarchical_zl(bandit_file, tmp_path):
    out = tmp_path / "h"
    assert _run([bandit_file, "--quick", "--hierarchical", "--models", "zl,rw", "--no-progress",
                 "--out", out]) == 0
    summary, rows, _, _ = _read(out)
    assert summary["models"] == ["zl", "rw"]
    assert all("ibic" in summary[n] and "em" in summary[n] for n in ("zl", "rw"))
    assert "em_choice_noise" in rows[0]
    assert summary["settings"]["ppc_values"] == "EM MAP"


@pytest.mark.parametrize("which, argv, needles", [
    ("bandit", ["--models", "rw,bogus"], ["bogus", "known", "zl_softmax", "gng"]),
    ("bandit", ["--models", "gng"], ["gng", "bandit"]),
    ("gng", ["--models", "zl_softmax,rw"], ["'zl_softmax'", "go/no-go"]),
    ("bandit", ["--holdout", "0"], ["--holdout"]),
    ("bandit", ["--holdout", "1"], ["--holdout"]),
    ("bandit", ["--params", "lambda_pos,bogus"], ["bogus"]),
    ("bandit", ["--design-probs", "0.7,0.2,0.1"], ["--design-probs"]),
])
def test_bad_input_exits_2(which, argv, needles, bandit_file, gng_file, tmp_path, capsys):
    f = bandit_file if which == "bandit" else gng_file
    out = tmp_path / "o"
    assert _run([f, "--quick", "--no-progress", *argv, "--out", out]) == 2
    err = capsys.readouterr().err
    assert all(n in err.strip().splitlines()[-1] for n in needles), err
    last = err.strip().splitlines()[-1]     # argparse's usage may come first, then one line
    assert "Traceback" not in err and last.startswith("fit_choices.py: error: "), err
    assert not out.exists() and not (tmp_path / "o.partial").exists()


def test_bad_files_exit_2(tmp_path, capsys):
    assert _run([tmp_path / "nope.txt", "--quick", "--out", tmp_path / "o"]) == 2
    assert "nope.txt" in capsys.readouterr().err
    bad = tmp_path / "bad.txt"
    bad.write_text("subjID\ttrial\tchoice\toutcome\n1\t1\t1\t1\n1\t2\t5x\t1\n")
    assert _run([bad, "--quick", "--out", tmp_path / "o"]) == 2
    err = capsys.readouterr().err
    assert f"{bad}, line 3" in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()


def test_interrupt_exits_130_and_writes_nothing(bandit_file, tmp_path, capsys, monkeypatch):
    mod = _mod()

    def boom(*a, **k):
        raise KeyboardInterrupt

    import zltorch.fit.inference.ppc
    monkeypatch.setattr(zltorch.fit.inference.ppc, "posterior_predictive", boom)   # after the fits
    out = tmp_path / "o"
    assert mod.main([str(bandit_file), "--quick", "--no-progress", "--models", "rw",
                     "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not (tmp_path / "o.partial").exists()
