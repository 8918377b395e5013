"""Response times in ChoiceData: HDDM's, hBayesDM's pstRT / choiceRT and our own rt column
(zltorch.fit.data.rt_formats, docs/fitting_data.md "Response times"), and their bad input."""

import dataclasses
import math

import pytest
import torch

from example_data import RLDDM, needs_rlddm
from zltorch.fit.data.choices import ChoiceFormatError, choice_data_from_tensors, load_choices
from zltorch.fit.data.rt_formats import write_pst

HDDM_HEADER = "subj_idx,response,cond,rt,trial,split_by,feedback,q_init"


def _write(tmp_path, text, name="d.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _hddm_rows(n=12, rt="0.5"):
    pairs = ["AB", "CD", "EF"]
    rows = [f"7,{t % 2},{pairs[t % 3]},{rt},{t // 3 + 1},{t % 3},{(t + 1) % 2},0.5"
            for t in range(n)]
    return "\n".join([HDDM_HEADER] + rows) + "\n"


@needs_rlddm
def test_hddm_example_file():
    d = load_choices(RLDDM)
    assert d.task == "pst" and d.n_subjects == 28 and d.n_cues == 3 and d.n_responses == 2
    assert int(d.n_trials.sum()) == 5280
    assert int(d.n_trials.min()) == 113 and int(d.n_trials.max()) == 360
    assert d.q_init == 0.5 and d.rt.dtype == torch.float64
    assert bool(d.has_rt.eq(d.mask).all())          # every trial has an RT, padding is NaN
    assert bool(torch.isnan(d.rt[~d.mask]).all())
    # subject 42's first rows: 42,0.0,CD,1.255,... / 42,1.0,EF,0.778,...
    assert d.subjects[0] == "42"
    assert d.cues[0, :2].tolist() == [1, 2] and d.responses[0, :2].tolist() == [0, 1]
    assert d.rt[0, :2].tolist() == [1.255, 0.778]
    sub = d.subset([1, 0])
    assert sub.rt[1, 0] == d.rt[0, 0] and sub.q_init == 0.5


def test_round_trip_and_missing_rt(tmp_path):
    rt = torch.tensor([[0.5, math.nan, 0.7, 1.1], [0.4, 0.6, math.nan, math.nan]],
                      dtype=torch.float64)
    d = choice_data_from_tensors(torch.tensor([[1, 0, 1, 1], [0, 0, 1, 0]]),
                                 torch.tensor([[1.0, 0, 1, 0], [0, 1, 1, 0]]), 2,
                                 cues=torch.tensor([[0, 1, 2, 0], [2, 2, 1, 0]]),
                                 mask=torch.tensor([[1, 1, 1, 1], [1, 1, 1, 0]]).bool(),
                                 task="pst", n_cues=3)
    d = dataclasses.replace(d, rt=rt)
    p = tmp_path / "sim.csv"
    write_pst(d, p)
    e = load_choices(p, min_trials=1)
    assert e.task == "pst" and e.responses[e.mask].tolist() == d.responses[d.mask].tolist()
    assert e.cues[e.mask].tolist() == d.cues[d.mask].tolist()
    assert torch.equal(torch.isnan(e.rt), torch.isnan(rt) | ~d.mask)
    assert torch.allclose(e.rt[e.has_rt], rt[d.mask & ~torch.isnan(rt)])
    assert e.has_rt.sum() == 5


def test_hbayesdm_pstrt_and_choicert(tmp_path):
    pst = _write(tmp_path, "subjID\titer\tcond\tprob\tchoice\tRT\tfeedback\n" + "".join(
        f"1\t{t + 1}\t{t % 3 + 1}\t{(0.8, 0.7, 0.6)[t % 3]}\t{1 + t % 2}\t0.6\t1\n"
        for t in range(12)), "pst.txt")
    d = load_choices(pst)
    assert d.task == "pst" and d.responses[0, :2].tolist() == [1, 0]   # choice 1 = upper
    assert d.cues[0, :3].tolist() == [0, 1, 2]
    crt = _write(tmp_path, "subjID\tchoice\tRT\n1\t1\t0.4\n1\t2\t0.9\n2\t2\t0.5\n", "crt.txt")
    c = load_choices(crt)
    assert c.task == "choicert" and c.responses[0, :2].tolist() == [0, 1] and c.n_cues == 1
    assert c.rt[1, 0] == 0.5 and bool(torch.isnan(c.rt[1, 1]))


def test_own_format_with_rt(tmp_path):
    p = _write(tmp_path, "subject,trial,cue,response,outcome,rt\n" + "".join(
        f"s1,{t},{t % 3},{t % 2},{t % 2},{'NA' if t == 3 else 0.5 + t / 10}\n"
        for t in range(12)))
    d = load_choices(p, task="pst")
    assert d.task == "pst" and d.n_cues == 3 and d.has_rt.sum() == 11
    b = load_choices(p)   # bandit: the rt column is read with any task
    assert b.task == "bandit" and b.rt is not None and b.rt[0, 1] == pytest.approx(0.6)


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace("0.5", "-0.2", 1), r"line 2: subject '7': rt='-0.2'.*> 0"),
    (lambda s: s.replace(",0.5,", ",0,", 1), r"line 2: subject '7': rt='0'"),
    (lambda s: s.replace(",0.5,", ",fast,", 1), r"line 2: subject '7': rt='fast' is not a number"),
    (lambda s: s.replace(",AB,", ",XY,", 1), r"line 2: subject '7': cond='XY' is not a pair"),
    (lambda s: s.replace("7,0,AB", "7,2,AB", 1), r"line 2: subject '7': response='2' is outside"),
    (lambda s: s.replace("0.5,1,0,1,", "0.5,1,1,1,", 1), r"split_by=1 but cond='AB'"),
])
def test_bad_input(tmp_path, edit, match):
    p = _write(tmp_path, edit(_hddm_rows()))
    with pytest.raises(ChoiceFormatError, match=match):
        load_choices(p)


def test_milliseconds_refused(tmp_path):
    p = _write(tmp_path, _hddm_rows(rt="650"))
    with pytest.raises(ChoiceFormatError, match="look like milliseconds; give seconds"):
        load_choices(p)
    q = _write(tmp_path, "subject,trial,response,outcome,rt\n"
                         + "".join(f"s,{t},0,1,{700 + t}\n" for t in range(5)), "own.csv")
    with pytest.raises(ChoiceFormatError, match="milliseconds"):
        load_choices(q)


def test_fit_rt_bad_input_exits_2(tmp_path, capsys):
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "fit_rt", Path(__file__).resolve().parents[1] / "fitting" / "fit_rt.py")
    fit_rt = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fit_rt)
    p = _write(tmp_path, _hddm_rows(rt="650"))
    assert fit_rt.main([str(p), "--out", str(tmp_path / "out")]) == 2
    assert "look like milliseconds" in capsys.readouterr().err
    q = _write(tmp_path, _hddm_rows().replace(",AB,", ",XY,", 1), "bad.csv")
    assert fit_rt.main([str(q), "--out", str(tmp_path / "out")]) == 2
    assert "line 2: subject '7': cond='XY'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
