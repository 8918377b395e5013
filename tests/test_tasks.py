"""Task formats (bandit, reversal, go/no-go), their errors, the designs and write_choices."""

import pytest
import torch

from zltorch.fit.data.choices import GNG_CUES, ChoiceFormatError, load_choices
from zltorch.fit.data.designs import BanditDesign, GngDesign, ReversalDesign, write_choices
from zltorch.fit.models import GNG, RW

# hBayesDM's gng_exampleData.txt layout: quoted header, subjID last (first rows of subject 1)
GNG_HEADER = '"trialNum"\t"cue"\t"keyPressed"\t"success"\t"congruentOutcome"\t"outcome"\t"subjID"\n'
GNG_ROWS = ["1\t1\t1\t1\t2\t0\t1", "2\t2\t0\t1\t1\t1\t1", "3\t4\t0\t1\t1\t0\t1",
            "4\t4\t1\t0\t1\t-1\t1", "5\t4\t0\t1\t1\t0\t1", "6\t1\t1\t1\t1\t1\t1",
            "7\t3\t0\t0\t1\t-1\t1", "8\t1\t1\t1\t1\t1\t1", "9\t3\t1\t1\t1\t0\t1",
            "10\t3\t0\t0\t1\t-1\t1"]


def write(tmp_path, text, name="f.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_gng_file_in_hbayesdm_layout(tmp_path):
    p = write(tmp_path, GNG_HEADER + "\n".join(GNG_ROWS) + "\n")
    d = load_choices(p)
    assert d.task == "gng" and d.n_responses == 2 and d.n_cues == 4
    assert d.cues[0, :4].tolist() == [0, 1, 3, 3]          # 1-based cue -> 0..3
    assert d.responses[0, :4].tolist() == [1, 0, 0, 1]     # keyPressed: 1 go, 0 no-go
    assert d.outcomes[0, :4].tolist() == [0.0, 1.0, 0.0, -1.0]
    assert d.trials[0, -1].item() == 10
    assert GNG_CUES[0] == "go-to-win" and GNG_CUES[3] == "nogo-to-avoid"


def test_reversal_is_chosen_by_argument(tmp_path):
    rows = "".join(f"1\t{t}\t{1 + t % 2}\t{1 if t % 3 else -1}\n" for t in range(1, 13))
    p = write(tmp_path, "subjID\ttrial\tchoice\toutcome\n" + rows)
    assert load_choices(p).task == "bandit"
    d = load_choices(p, task="reversal")
    assert d.task == "reversal" and d.responses.shape == (1, 12)
    assert d.subset([0]).task == "reversal"


@pytest.mark.parametrize("text, task, line, words", [
    # a gng file without keyPressed (detected from its other gng columns, or forced)
    ("subjID\ttrialNum\tcue\toutcome\n1\t1\t1\t1\n", None, 1, "missing column 'keyPressed'"),
    ("subjID\ttrial\tcue\toutcome\n1\t1\t1\t1\n", "gng", 1, "missing column 'keyPressed'"),
    # cue outside 1..4
    (GNG_HEADER + "1\t5\t1\t1\t1\t1\t1\n", None, 2, "cue=5 is outside 1..4"),
    (GNG_HEADER + "1\t0\t1\t1\t1\t1\t1\n", None, 2, "cue=0 is outside 1..4"),
    # outcome outside the task's set
    (GNG_HEADER + "1\t1\t1\t1\t1\t2\t1\n", None, 2, "outside the gng task's outcomes {-1, 0, 1}"),
    ("subjID\ttrial\tchoice\toutcome\n1\t1\t1\t0.5\n", "reversal", 2,
     "outside the reversal task's outcomes {-1, 1}"),
    # keyPressed not 0/1
    (GNG_HEADER + "1\t1\t2\t1\t1\t1\t1\n", None, 2, "keyPressed=2"),
    # too few trials: a reversal subject with 3 trials (default minimum 10)
    ("subjID\ttrial\tchoice\toutcome\n" + "".join(f"a\t{t}\t1\t1\n" for t in range(1, 12))
     + "b\t1\t1\t1\nb\t2\t2\t-1\nb\t3\t1\t1\n", "reversal", 13,
     "subject 'b' has 3 trial(s); a reversal subject needs at least 10"),
    (GNG_HEADER + "\n".join(GNG_ROWS[:3]) + "\n", None, 2, "a gng subject needs at least 10"),
    # a keyPressed column in a choice task
    (GNG_HEADER + "\n".join(GNG_ROWS) + "\n", "bandit", 1, "load it with task='gng'"),
])
def test_task_errors_name_file_line_problem(tmp_path, text, task, line, words):
    p = write(tmp_path, text)
    with pytest.raises(ChoiceFormatError) as err:
        load_choices(p, task=task)
    assert str(p) in str(err.value) and words in str(err.value), str(err.value)
    assert err.value.line == line


def test_min_trials_is_a_parameter(tmp_path):
    p = write(tmp_path, "subjID\ttrial\tchoice\toutcome\n1\t1\t1\t1\n1\t2\t2\t-1\n")
    assert load_choices(p).n_subjects == 1                  # bandit: 1 by default, as before
    with pytest.raises(ChoiceFormatError, match="needs at least 5"):
        load_choices(p, min_trials=5)
    assert load_choices(p, task="reversal", min_trials=2).task == "reversal"


@pytest.mark.parametrize("model, design", [
    (RW(), BanditDesign((0.8, 0.5, 0.2), n_trials=30)),
    (RW(), ReversalDesign(n_trials=30, every=10)),
    (GNG(), GngDesign(trials_per_cue=8)),
])
def test_simulated_data_round_trip(tmp_path, model, design):
    g = torch.Generator().manual_seed(0)
    d = model.simulate(model.sample_values(4, g), design, g)
    assert d.task == design.task
    p = write_choices(d, tmp_path / f"{design.task}.txt")
    e = load_choices(p, task=design.task if design.task == "reversal" else None)
    assert e.task == d.task and e.subjects == d.subjects
    assert torch.equal(e.responses, d.responses) and torch.equal(e.cues, d.cues)
    assert torch.equal(e.outcomes.double(), d.outcomes) and torch.equal(e.trials, d.trials + 1)
    assert e.n_responses == d.n_responses and e.n_cues == d.n_cues
    # written again, the same file
    q = write_choices(e, tmp_path / "again.txt")
    assert q.read_text() == p.read_text()


def test_reversal_schedule_and_criterion():
    g = torch.Generator().manual_seed(1)
    des = ReversalDesign(p_high=1.0, p_low=0.0, n_trials=120, every=40)
    assert des.schedule() == (40, 80)
    run = des.start(3, g)
    a = torch.zeros(3, dtype=torch.long)
    outs = torch.stack([run.outcome(t, a) for t in range(120)])
    assert (outs[:40] == 1).all() and (outs[40:80] == -1).all() and (outs[80:] == 1).all()
    crit = ReversalDesign(p_high=1.0, p_low=0.0, n_trials=20, criterion=4).start(1, g)
    outs = [float(crit.outcome(t, torch.zeros(1, dtype=torch.long))) for t in range(10)]
    assert outs == [1, 1, 1, 1, -1, -1, -1, -1, -1, -1]  # arm 0 is good until 4 in a row


def test_gng_design():
    g = torch.Generator().manual_seed(2)
    des = GngDesign(trials_per_cue=400, p_correct=0.8)
    run = des.start(2, g)
    assert run.cues.shape == (2, 1600)
    assert (torch.bincount(run.cues[0], minlength=4) == 400).all()
    assert not torch.equal(run.cues[0], run.cues[1])     # each agent its own order
    go = torch.ones(2, dtype=torch.long)
    o = torch.stack([run.outcome(t, go) for t in range(1600)])  # (T, 2), always go
    for c, (p_win, vals) in enumerate([(0.8, (1.0, 0.0)), (0.2, (1.0, 0.0)),
                                       (0.8, (0.0, -1.0)), (0.2, (0.0, -1.0))]):
        oc = o.T[run.cues == c]
        assert set(oc.unique().tolist()) <= set(vals)
        assert abs(float((oc == vals[0]).double().mean()) - p_win) < 0.05


def test_reversal_probability_table_follows_the_schedule():
    """ReversalDesign.probs against a trial-by-trial transcription of the schedule (float64
    values exactly: the table feeds the simulator's draws)."""
    for d in (ReversalDesign(), ReversalDesign(n_trials=50, every=7, p_high=0.9, p_low=0.3),
              ReversalDesign(reversal_trials=(0, 3, 3, 99), n_trials=10)):
        want = torch.empty(d.n_trials, 3, 2, dtype=torch.float64)
        good, rev = 0, set(d.schedule())
        for t in range(d.n_trials):
            if t in rev:
                good = 1 - good
            want[t, :, good], want[t, :, 1 - good] = d.p_high, d.p_low
        assert torch.equal(d.probs(3), want)
    with pytest.raises(ValueError, match="criterion"):
        ReversalDesign(criterion=5).probs(2)
