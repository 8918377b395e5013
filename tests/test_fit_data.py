"""Fitting data layer: reference-curve CSV, choice-data files, binomial likelihood."""

import math

import numpy as np
import pytest
import torch
from scipy import stats

from example_data import BANDIT, needs_bandit
from zltorch.fit.data.choices import ChoiceFormatError, load_choices
from zltorch.fit.data.curves import (
    CurveFormatError,
    LearningCurve,
    binomial_loglik,
    load_curve,
    save_curve,
)


def write(tmp_path, text, name="f.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------- curves


def test_load_counts_with_agents_and_comments(tmp_path):
    p = write(tmp_path, "# source: test\n# second line\n"
                        "agent,trial,successes,n\nzl,0,10,50\nzl,1,20,50\n\nq4,0,5,50\n")
    c = load_curve(p)
    assert len(c) == 3 and c.agents == ["zl", "q4"]
    np.testing.assert_allclose(c.proportion, [0.2, 0.4, 0.1])
    zl = c.select("zl")
    assert (zl.trials.tolist() == [0, 1] and zl.n.tolist() == [50, 50]
            and zl.successes.tolist() == [10, 20])
    with pytest.raises(KeyError, match="q32"):
        c.select("q32")


def test_load_proportion_only_and_condition_alias(tmp_path):
    c = load_curve(write(tmp_path, "trial,proportion,condition\n0,0.5,a\n1,0.75,a\n"))
    assert c.n is None and c.successes is None and c.agents == ["a"]
    c = load_curve(write(tmp_path, "trial,proportion,n\n0,0.5,10\n"))
    assert c.successes.tolist() == [5.0] and c.agent.tolist() == [""]


def test_round_trip(tmp_path):
    c = LearningCurve(
        trials=np.arange(4), proportion=np.array([0.0, 0.5, 0.25, 1.0]),
        successes=np.array([0.0, 2.0, 1.0, 4.0]), n=np.array([4, 4, 4, 4]),
        agent=np.array(["zl", "zl", "q4", "q4"], dtype=object),
    )
    p = tmp_path / "out.csv"
    save_curve(c, p, comment="made by a test\nsecond line")
    text = p.read_text()
    assert text.startswith("# made by a test\n# second line\nagent,trial,successes,n\n")
    c2 = load_curve(p)
    assert c2.trials.tolist() == c.trials.tolist() and c2.successes.tolist() == c.successes.tolist()
    assert c2.agent.tolist() == c.agent.tolist()
    # proportion-only round trip keeps the values exactly
    c3 = LearningCurve(np.arange(2), np.array([0.123456789, 0.9]), None, None,
                       np.array(["", ""], dtype=object))
    save_curve(c3, p)
    assert load_curve(p).proportion.tolist() == [0.123456789, 0.9]


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("", None, "empty file"),
        ("# only a comment\n", None, "empty file"),
        ("trial,successes,n\n", 1, "no data rows"),
        ("successes,n\n1,2\n", 1, "missing column 'trial'"),
        ("trial,n\n0,2\n", 1, "'proportion'"),
        ("trial,successes\n0,2\n", 1, "column 'n'"),
        ("trial,successes,n\n0,1,4\n1.5,1,4\n", 3, "trial='1.5' is not an integer"),
        ("trial,successes,n\n0,1,4\nx,1,4\n", 3, "trial='x'"),
        ("trial,successes,n\n-1,1,4\n", 2, "trial=-1 must be >= 0"),
        ("trial,successes,n\n0,5,4\n", 2, "successes=5 > n=4"),
        ("trial,proportion\n0,0.5\n1,1.2\n", 3, "outside [0, 1]"),
        ("# c\nagent,trial,successes,n\nzl,0,1,4\nq,0,1,4\nzl,0,2,4\n", 5,
         "duplicate trial 0 for agent 'zl'"),
        ("trial,successes,n\n0,1\n", 2, "fields"),
    ],
)
def test_curve_errors_name_file_line_problem(tmp_path, text, line, words):
    p = write(tmp_path, text)
    with pytest.raises(CurveFormatError) as err:
        load_curve(p)
    msg = str(err.value)
    assert str(p) in msg and words in msg
    assert err.value.line == line
    if line is not None:
        assert f"line {line}" in msg
    assert isinstance(err.value, ValueError)


def test_binomial_loglik_matches_scipy_numpy_and_torch():
    k = np.array([0, 3, 10, 7])
    n = np.array([10, 10, 10, 12])
    p = np.array([0.1, 0.3, 1.0, 0.5])
    got = binomial_loglik(k, n, p)
    want = stats.binom.logpmf(k, n, np.clip(p, 1e-6, 1 - 1e-6))
    np.testing.assert_allclose(got, want, rtol=1e-10)
    # p = 0 with successes observed: finite, thanks to the clip
    assert np.isfinite(binomial_loglik(3, 10, 0.0))
    pt = torch.tensor(p, requires_grad=True)
    lt = binomial_loglik(torch.tensor(k), torch.tensor(n), pt)
    assert isinstance(lt, torch.Tensor)
    np.testing.assert_allclose(lt.detach().numpy(), want, rtol=1e-10)
    lt.sum().backward()
    # d/dp [k log p + (n-k) log(1-p)] = k/p - (n-k)/(1-p) for p inside the clip
    assert pt.grad[1].item() == pytest.approx(3 / 0.3 - 7 / 0.7)
    # exp of it sums to 1 over all outcomes: a true pmf, coefficient included.
    assert math.fsum(np.exp(binomial_loglik(np.arange(11), 10, 0.37))) == pytest.approx(1.0)


# ---------------------------------------------------------------- choices


def test_load_choices_our_format_unequal_lengths(tmp_path):
    p = write(tmp_path, "subject,trial,cue,response,outcome\n"
                        "a,1,0,0,1\na,2,1,1,0.5\nb,1,1,2,-1\n# c\na,5,0,1,2\n")
    d = load_choices(p)
    assert d.subjects == ["a", "b"] and d.n_responses == 3 and d.n_cues == 2
    assert d.responses.shape == (2, 3)
    assert d.mask.tolist() == [[True, True, True], [True, False, False]]
    assert d.responses[0].tolist() == [0, 1, 1] and d.cues[0].tolist() == [0, 1, 0]
    assert d.outcomes[0].tolist() == [1.0, 0.5, 2.0] and d.trials[0].tolist() == [1, 2, 5]
    assert d.n_trials.tolist() == [3, 1]


def test_load_choices_hbayesdm_names_tab_one_based(tmp_path):
    p = write(tmp_path, "subjID\ttrial\tchoice\toutcome\n1\t1\t1\t1\n1\t2\t2\t-1\n2\t1\t2\t1\n",
              "x.txt")
    d = load_choices(p)
    assert d.responses.tolist() == [[0, 1], [1, 0]]  # choice 1 -> response 0
    assert d.cues.abs().sum() == 0 and d.n_responses == 2


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("subject,trial,response\na,1,0\n", 1, "missing column 'outcome'"),
        ("subject,trial,outcome\na,1,0\n", 1, "missing column 'response'"),
        ("subjID\ttrial\tchoice\toutcome\n1\t1\t0\t1\n", 2, "choice=0"),
        ("subject,trial,response,outcome\na,1,-1,1\n", 2, "unknown response code response=-1"),
        ("subject,trial,response,outcome\na,1,0,win\n", 2, "outcome='win' is not numeric"),
        ("subject,trial,response,outcome\na,1,0,1\nb,1,0,1\na,1,1,1\n", 4,
         "trials out of order for subject 'a'"),
        ("subject,trial,response,outcome\na,2,0,1\na,1,0,1\n", 3, "trial 1 after trial 2"),
        ("subject,trial,response,outcome\na,x,0,1\n", 2, "trial='x'"),
        ("subject,trial,response,outcome\na,1,0.5,1\n", 2, "response='0.5'"),
        ("subject,trial,response,outcome\n", 1, "no data rows"),
        ("", None, "empty file"),
    ],
)
def test_choice_errors_name_file_line_problem(tmp_path, text, line, words):
    p = write(tmp_path, text)
    with pytest.raises(ChoiceFormatError) as err:
        load_choices(p)
    msg = str(err.value)
    assert str(p) in msg and words in msg and err.value.line == line


def test_choice_n_responses_enforced(tmp_path):
    p = write(tmp_path, "subjID,trial,choice,outcome\n1,1,3,1\n")
    with pytest.raises(ChoiceFormatError, match=r"choice=3; expected 1\.\.2"):
        load_choices(p, n_responses=2)
    assert load_choices(p).n_responses == 3


def test_byte_order_mark_is_accepted(tmp_path):
    """Issue 10: a CSV saved with a UTF-8 byte-order mark (Excel's "CSV UTF-8") loads."""
    bom = "\ufeff"
    p = tmp_path / "choices.csv"
    p.write_text(bom + "subject,trial,response,outcome\na,1,0,1\na,2,1,-1\n", encoding="utf-8")
    d = load_choices(p)
    assert d.subjects == ["a"] and d.responses.tolist() == [[0, 1]]
    p = tmp_path / "hbayesdm.txt"
    p.write_text(bom + "subjID\ttrial\tchoice\toutcome\n1\t1\t2\t1\n", encoding="utf-8")
    assert load_choices(p).responses.tolist() == [[1]]
    p = tmp_path / "curve.csv"
    p.write_text(bom + "trial,successes,n\n0,1,2\n1,2,2\n", encoding="utf-8")
    np.testing.assert_allclose(load_curve(p).proportion, [0.5, 1.0])
    p = tmp_path / "curve_comment.csv"                # a '#' provenance line first
    p.write_text(bom + "# source: test\ntrial,proportion\n0,0.5\n", encoding="utf-8")
    np.testing.assert_allclose(load_curve(p).proportion, [0.5])
    from zltorch.studies.search_space import load_space_file
    p = tmp_path / "space.json"
    p.write_text(bom + '{"params": {"mu": [0.2, 0.6]}}', encoding="utf-8")
    assert "mu" in load_space_file(p)[0]


def test_choice_outside_n_responses_names_file_and_line(tmp_path):
    """Issue 10: a 2-armed file with one choice = 3 is an error at that line with n_responses=2."""
    p = write(tmp_path, "subjID\ttrial\tchoice\toutcome\n1\t1\t1\t1\n1\t2\t2\t-1\n1\t3\t3\t1\n",
              name="two_armed.txt")
    with pytest.raises(ChoiceFormatError) as err:
        load_choices(p, n_responses=2)
    assert err.value.line == 4 and str(p) in str(err.value) and "choice=3" in str(err.value)
    assert "1..2" in str(err.value)


@needs_bandit
def test_real_bandit_file():
    d = load_choices(BANDIT)
    assert d.responses.shape == (20, 100) and d.mask.all() and d.n_responses == 2
    assert set(d.responses.unique().tolist()) == {0, 1}
    assert set(d.outcomes.unique().tolist()) == {-1.0, 1.0}
    # First data row of the file: subject 1, trial 1, choice 1, outcome 1.
    assert d.subjects[0] == "1" and d.responses[0, 0].item() == 0 and d.outcomes[0, 0].item() == 1.0
