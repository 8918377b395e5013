"""The commands on PST data with response times: fit_choices.py (the RT comparison's table, with
separate choice / RT / joint columns), make_reference.py --from-choices (the accuracy and RT
quantile curves, refused by tune.py), recover.py --task pst (its options checked)."""

import csv
import math

import pytest
import torch

from tests.conftest import load_script
from zltorch.fit.data.choices import load_choices
from zltorch.fit.data.pst import PSTDesign
from zltorch.fit.data.pst_curves import presentation_index, pst_accuracy_curve, pst_rt_quantiles
from zltorch.fit.models.ddm.models import RT_MODELS


def _pst_file(path, S=2, per_pair=10, seed=0):
    """Simulated DDM subjects on the PST, written in HDDM's rlddm_data.csv format."""
    model = RT_MODELS["ddm"]
    v = {"a": torch.full((S,), 1.5), "t0": torch.full((S,), 0.3), "v_AB": torch.full((S,), 1.0),
         "v_CD": torch.full((S,), 0.5), "v_EF": torch.full((S,), 0.2)}
    sim = model.simulate(v, PSTDesign(trials_per_pair=per_pair),
                         torch.Generator().manual_seed(seed))
    pairs = ("AB", "CD", "EF")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["subj_idx", "response", "cond", "rt", "trial", "split_by", "feedback",
                    "q_init"])
        for s in range(S):
            for t in range(sim.responses.shape[1]):
                c = int(sim.cues[s, t])
                w.writerow([s, float(sim.responses[s, t]), pairs[c], f"{float(sim.rt[s, t]):.3f}",
                            t + 1, c, float(sim.outcomes[s, t]), 0.5])
    return path


def test_presentation_index_counts_each_pair_on_its_own(tmp_path):
    d = load_choices(_pst_file(tmp_path / "pst.csv"))
    k = presentation_index(d)
    for s in range(d.n_subjects):
        for c in range(3):
            on = d.cues[s] == c
            assert k[s][on].tolist() == list(range(int(on.sum())))


def test_pst_curves_count_the_data(tmp_path):
    d = load_choices(_pst_file(tmp_path / "pst.csv", S=3, per_pair=12))
    curve = pst_accuracy_curve(d)
    assert len(curve) == 36 and set(curve.agent.tolist()) == {"AB", "CD", "EF"}
    assert (curve.n == 3).all()
    k = presentation_index(d)
    ab0 = (d.responses[(d.cues == 0) & (k == 0)] == 1).sum()
    assert curve.successes[(curve.agent == "AB") & (curve.trials == 0)][0] == float(ab0)
    rows = pst_rt_quantiles(d, bin_size=6)
    assert len(rows) == 3 * 2 * 2
    r = rows[0]                                   # AB, presentations 0-5, the better option
    cell = (d.cues == 0) & (k < 6) & (d.responses == 1)
    if r["n"] >= 5:
        assert math.isclose(r["q0.5"], float(torch.quantile(d.rt[cell], 0.5)), rel_tol=1e-12)
    assert r["n"] == int(cell.sum())


def test_make_reference_writes_the_pst_curves_and_tune_refuses_them(tmp_path, capsys):
    data = _pst_file(tmp_path / "pst.csv")
    make_reference = load_script("fitting/make_reference.py")
    out = tmp_path / "ref" / "acc.csv"
    assert make_reference.main(["--from-choices", str(data), "--out", str(out)]) == 0
    rt = tmp_path / "ref" / "acc_rt.csv"
    assert out.is_file() and rt.is_file()
    assert "# task: pst\n" in out.read_text() and "# task: pst-rt\n" in rt.read_text()
    header = [line for line in rt.read_text().splitlines() if not line.startswith("#")][0]
    assert header == "agent,first,last,response,n,q0.1,q0.3,q0.5,q0.7,q0.9"
    # a second run replaces its own files; a foreign file at the RT path is refused
    assert make_reference.main(["--from-choices", str(data), "--out", str(out)]) == 0
    rt.write_text("mine\n")
    assert make_reference.main(["--from-choices", str(data), "--out", str(out)]) == 2
    assert rt.read_text() == "mine\n"
    capsys.readouterr()
    tune = load_script("fitting/tune.py")
    assert tune.main(["--reference", str(out), "--reference-agent", "AB",
                      "--out", str(tmp_path / "t")]) == 2
    assert "'# task: pst' is not one of" in capsys.readouterr().err
    rt.unlink()
    assert make_reference.main(["--from-choices", str(data), "--out", str(out)]) == 0
    assert tune.main(["--reference", str(rt), "--out", str(tmp_path / "t")]) == 2
    assert "missing column 'trial'" in capsys.readouterr().err


def test_recover_pst_needs_response_times_and_data(tmp_path, capsys):
    recover = load_script("fitting/recover.py")
    with pytest.raises(SystemExit) as e:
        recover.main(["--task", "pst", "--out", str(tmp_path / "r")])
    assert e.value.code == 2
    assert "--response-times and --data" in capsys.readouterr().err
    recover_rt = load_script("fitting/recover_rt.py")
    data = _pst_file(tmp_path / "pst.csv")
    assert recover_rt.main([str(data), "--out", str(tmp_path / "r"), "--models", "gng"]) == 2
    assert recover_rt.main([str(data), "--out", str(tmp_path / "r"), "--confusion", "ddm"]) == 2


def test_fit_choices_on_pst_keeps_choice_rt_and_joint_apart(tmp_path, capsys):
    data = _pst_file(tmp_path / "pst.csv", S=2, per_pair=8)
    fit_choices = load_script("fitting/fit_choices.py")
    out = tmp_path / "out"
    assert fit_choices.main([str(data), "--models", "ddm,rw", "--starts", "1", "--em-samples",
                             "10", "--ppc-sims", "1", "--out", str(out), "--threads", "1"]) == 0
    printed = capsys.readouterr().out
    assert "choice LL" in printed and "RT LL" in printed and "joint LL" in printed
    with open(out / "table.csv") as f:
        rows = {r["model"]: r for r in csv.DictReader(f)}
    assert rows["rw"]["rt_ll"] == "" and rows["rw"]["joint_ll"] == ""
    assert rows["rw"]["heldout_joint_ll"] == ""
    ddm = {k: float(v) for k, v in rows["ddm"].items() if k != "model"}
    assert math.isclose(ddm["choice_ll"] + ddm["rt_ll"], ddm["joint_ll"], abs_tol=0.02)
    for name in ("table.json", "values.csv", "ppc.json", "accuracy.png", "qp.png"):
        assert (out / name).is_file()


def test_pooled_starts_keep_the_first_round_and_see_only_the_training_trials(tmp_path):
    from zltorch.fit.inference.ml import fit_ml
    from zltorch.fit.inference.rt_compare import fit_ml_pooled, last_fraction

    d = load_choices(_pst_file(tmp_path / "pst.csv", S=4, per_pair=10))
    model = RT_MODELS["ddm"]
    train, _ = last_fraction(d)
    first = fit_ml(model, d, n_starts=2, seed=3, train_mask=train)
    pooled = fit_ml_pooled(model, d, n_starts=2, seed=3, train_mask=train, pool=2)
    assert bool((pooled.loglik >= first.loglik - 1e-8).all())
    assert pooled.all_theta.shape[0] == 1 + 2            # its own best and two donors
    # the test trials do not move the pooled fit: other choices and RTs there change nothing
    # (but the largest RT, which sets the contaminant's range R: docs/fitting_rt.md)
    d2 = load_choices(_pst_file(tmp_path / "pst.csv", S=4, per_pair=10))
    test = ~train & d2.mask
    top = d2.rt == d2.rt[d2.mask].max()
    d2.rt[test] = torch.where(top[test], d2.rt[test], torch.full_like(d2.rt[test], 0.5))
    d2.responses[test] = 1 - d2.responses[test]
    again = fit_ml_pooled(model, d2, n_starts=2, seed=3, train_mask=train, pool=2)
    assert torch.allclose(again.theta, pooled.theta)
