"""fitting/fit_choices.py's issue-20 options: --method nuts|svi (the Bayesian run of
zltorch.fit.inference.bayes.workflow into --out) and --covariates in the group EM (Eq. E1 of
zltorch.fit.inference.em), with the covariate file's bad input (exit 2 naming it)."""

import json

import pytest
import torch

from conftest import load_script
from zltorch.fit.data.designs import BanditDesign, write_choices
from zltorch.fit.models import RW

pytest.importorskip("pyro")
pytest.importorskip("arviz")


def _run(argv):
    try:
        return load_script("fitting/fit_choices.py").main([str(a) for a in argv])
    except SystemExit as e:
        return e.code


@pytest.fixture(scope="module")
def bandit(tmp_path_factory):
    """6 RW subjects (subject ids 1..6) and a covariate file for them."""
    g = torch.Generator().manual_seed(5)
    sim = RW().simulate(RW().sample_values(6, g), BanditDesign(n_trials=40), generator=g)
    folder = tmp_path_factory.mktemp("bandit")
    path = write_choices(sim, folder / "bandit.txt")
    return path, [str(s) for s in sim.subjects]


def _covariates(folder, subjects, values, name="age"):
    path = folder / "cov.csv"
    path.write_text("subject,name,value\n" + "".join(
        f"{s},{name},{v}\n" for s, v in zip(subjects, values)))
    return path


def test_method_svi_writes_the_bayesian_files(bandit, tmp_path, capsys):
    data, _ = bandit
    out = tmp_path / "svi"
    assert _run([data, "--method", "svi", "--models", "rw", "--draws", "40",
                 "--out", out]) == 0
    for f in ("rw_posterior.nc", "rw_summary.csv", "rw_diagnostics.json", "summary.json"):
        assert (out / f).is_file(), f
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["method"] == "svi" and summary["settings"]["models"] == ["rw"]
    assert "rw: svi" in capsys.readouterr().out


def test_covariates_in_the_group_em(bandit, tmp_path):
    data, subjects = bandit
    cov = _covariates(tmp_path, subjects, [31, 45, 22, 60, 38, 50])
    out = tmp_path / "em"
    assert _run([data, "--models", "rw", "--covariates", cov, "--em-samples", "0",
                 "--ppc-sims", "2", "--no-progress", "--out", out]) == 0
    em = json.loads((out / "fit_choices.json").read_text())["rw"]["em"]
    coef = em["covariates"]["age"]
    assert set(coef) == {"alpha", "beta"} and all(c["se"] > 0 for c in coef.values())


@pytest.mark.parametrize("method", ["em", "svi"])
@pytest.mark.parametrize("values,needle", [
    (["31", "45", "22", "60", "38"], "has no value for subject"),          # one subject missing
    (["31", "45", "x", "60", "38", "50"], "'x' is not a finite number"),
    (["7", "7", "7", "7", "7", "7"], "'age' is constant"),
])
def test_bad_covariate_file_exits_2_naming_it(bandit, tmp_path, capsys, method, values, needle):
    data, subjects = bandit
    cov = _covariates(tmp_path, subjects[:len(values)], values)
    out = tmp_path / "out"
    assert _run([data, "--models", "rw", "--method", method, "--covariates", cov,
                 "--out", out]) == 2
    err = capsys.readouterr().err
    assert needle in err and str(cov) in err and not out.exists()
