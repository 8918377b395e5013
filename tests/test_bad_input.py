"""Issue 18: no command deletes or overwrites a file it did not write, and every bad input is a
one-line error (exit status 2) naming what is wrong, leaving nothing behind.

The command-line table: one row per case, ``(script and arguments, exit status, a phrase of
the message, files that must survive byte for byte)``; ``{d}`` is a folder holding the run's
input data and a foreign file (``notes.txt``), ``{t}`` the test's own folder (the working
folder of the command). Every row stops before any computation, so each is a start-up of the
script. Then the loaders under hypothesis: a malformed choice or reference-curve file is a
ChoiceFormatError / CurveFormatError naming the file (never a traceback of another kind), or
loads into data that satisfy the format's own invariants (never a silent wrong success).
"""

import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import ROOT, load_script, run_script
from zltorch import cli

CHOICES = "subjID\ttrial\tchoice\toutcome\n" + "".join(
    f"{s}\t{t}\t{1 + (s + t) % 2}\t{1 if t % 3 else -1}\n" for s in (1, 2) for t in range(1, 11))
ZL_FILE = ROOT / "experiments" / "params" / "zl_tuned_paper_1.json"
REFERENCE = ROOT / "fitting" / "references" / "zl_table3_paper_r20_t40_m12_seed0.csv"


@pytest.fixture
def folders(tmp_path):
    return make_folders(tmp_path)


def make_folders(tmp_path):
    """``{t}``: tmp_path; ``{d}``: tmp_path/data with choices.txt, zl.json, ref.csv and a
    foreign notes.txt; latin1.txt, binary.bin and three bad layouts beside it."""
    d = tmp_path / "data"
    d.mkdir()
    (d / "choices.txt").write_text(CHOICES)
    shutil.copy(ZL_FILE, d / "zl.json")
    shutil.copy(REFERENCE, d / "ref.csv")
    (d / "notes.txt").write_text("a user's notes, not zltorch's\n")
    (d / "zl_tuned_paper_1.json").write_text('{"mine": true}\n')    # a name search.py writes
    (tmp_path / "latin1.txt").write_bytes(CHOICES.encode() + "Zoë\t1\t1\t1\n".encode("latin-1"))
    (tmp_path / "binary.bin").write_bytes(b"PK\x03\x04\x00\x00\xff\xfe" * 16)
    paper = json.loads((ROOT / "zltorch" / "arena" / "layouts" / "paper.json").read_text())
    for name, start in (("outside", {"x": 250, "y": 14, "heading_deg": 90}),
                        ("inside", {"x": 40, "y": 38, "heading_deg": 0}),
                        ("touching", {"x": 188, "y": 2, "heading_deg": 90})):
        (tmp_path / f"{name}.json").write_text(json.dumps(dict(paper, start=start)))
    (tmp_path / "walled.txt").write_text("#####\n#.#.#\n##^##\n#####\n#...#\n#####\n")
    return tmp_path


DATA = ("choices.txt", "zl.json", "ref.csv", "notes.txt", "zl_tuned_paper_1.json")
FIT = "fitting/fit_choices.py"
REC = "fitting/recover.py"
MAKE = "fitting/make_reference.py"
AVOID = "experiments/avoid.py"

#: Every script that writes an --out, given its input data's folder (or a folder holding a
#: foreign file) as --out: refused, every file intact.
OUT_HOLDS_DATA = [
    (FIT, "{d}/choices.txt --quick --out {d}", "holds the input"),
    (REC, "--quick --out {d}", "did not write"),
    ("fitting/tune.py", "--reference {d}/ref.csv --quick --out {d}", "holds the input"),
    ("fitting/search.py", "--storage sqlite:///{t}/s.db --rounds 0 --export-top 1 --out {d}",
     "zl_tuned_paper_1.json exists and was not written"),
    (MAKE, "--from-choices {d}/choices.txt --out {d}/choices.txt", "is the input"),
    (MAKE, "--reps 2 --trials 2 --moves 2 --out {d}/notes.txt", "was not written by"),
    (MAKE, "--task bandit --subjects 2 --trials 10 --out {d}/notes.txt", "was not written by"),
    ("experiments/ablate.py", "--zl-params {d}/zl.json --out {d}", "holds the input"),
    ("experiments/why.py", "--zl-params {d}/zl.json --out {d}", "holds the input"),
    ("experiments/validate.py", "--params {d}/zl.json --out {d}", "holds the input"),
    (AVOID, "--agents zl_tuned --zl-params {d}/zl.json --quick --out {d}", "holds the input"),
    (AVOID, "--quick --out {d}", "did not write"),
    ("experiments/ceiling.py", "--agents 2 --moves 2 --out {d}", "did not write"),
    ("experiments/conditioning.py", "--agents 2 --out {d}", "did not write"),
    ("experiments/dqn_baseline.py", "--reps 1 --episodes 2 --out {d}", "did not write"),
    ("fitting/fit_rt.py", "{d}/choices.txt --out {d}", "holds the input"),
    ("fitting/recover_rt.py", "{d}/choices.txt --out {d}", "holds the input"),
    ("fitting/fit_bayes.py", "{d}/choices.txt --out {d}", "holds the input"),
    ("fitting/gng_readings.py", "{d}/choices.txt --out {d}", "holds the input"),
    ("experiments/spin_study.py", "--rooms 1 --reps 1 --trials 2 --moves 2 --out {d}",
     "did not write"),
    (FIT, "{d}/choices.txt --quick --out {t}/data/..", "not '.' or '..'"),
    (FIT, "{d}/choices.txt --quick --out .", "not '.' or '..'"),
    (REC, "--quick --out ..", "not '.' or '..'"),
    (REC, "--quick --out {t}", "current folder"),
]

#: Bad inputs: refused with exit status 2 and a message naming the value.
BAD_INPUT = [
    (REC, "--datasets 0 --model-recovery rw,rw2 --out {t}/r", "--datasets 0: expected >= 1"),
    (REC, "--datasets -1 --out {t}/r", "--datasets -1: expected >= 1"),
    (REC, "--subjects 0 --out {t}/r", "--subjects 0: expected >= 1"),
    (REC, "--subjects -3 --out {t}/r", "--subjects -3: expected >= 1"),
    (MAKE, "--reps 0 --out {t}/r.csv", "--reps 0: expected >= 1"),
    (MAKE, "--trials -5 --out {t}/r.csv", "--trials -5: expected >= 1"),
    (MAKE, "--moves 0 --out {t}/r.csv", "--moves 0: expected >= 1"),
    (MAKE, "--set unknown=1 --out {t}/r.csv", "known: "),
    (MAKE, "--task bandit --set unknown=1 --out {t}/r.csv", "temperature"),
    (MAKE, "--from-choices {t}/latin1.txt --out {t}/r.csv", "must be UTF-8 text"),
    (FIT, "{t}/latin1.txt --quick --out {t}/r", "latin1.txt, line 22: not UTF-8"),
    (FIT, "{t}/binary.bin --quick --out {t}/r", "binary.bin, line 1: a binary file"),
    ("fitting/tune.py", "--reference {t}/latin1.txt --quick --out {t}/r", "latin1.txt"),
    ("fitting/tune.py", "--reference {t}/binary.bin --quick --out {t}/r", "must be UTF-8"),
    (AVOID, "--agents zl_tuned --zl-params {t}/latin1.txt --quick --out {t}/r", "latin1.txt"),
    ("experiments/ablate.py", "--zl-params {t}/binary.bin --out {t}/r", "binary.bin"),
    ("experiments/validate.py", "--params {t}/latin1.txt --out {t}/r", "must be UTF-8"),
    (AVOID, "--layout {t}/outside.json --quick --out {t}/r", "outside the 200 cm square"),
    (AVOID, "--layout {t}/inside.json --quick --out {t}/r", "inside obstacle 'o1'"),
    (AVOID, "--layout {t}/touching.json --quick --out {t}/r", "touches a wall"),
    (AVOID, "--arena grid --layout {t}/walled.txt --quick --out {t}/r", "walled in"),
    (AVOID, "--trials 10 --last 20 --out {t}/r", "--last 20 exceeds --trials 10"),
    ("experiments/ablate.py", "--zl-params {d}/zl.json --trials 5 --last 9 --out {t}/r",
     "--last 9 exceeds --trials 5"),
    ("fitting/search.py", "--storage sqlite:///{t}/s.db --trials 5 --last 9", "exceeds"),
    ("experiments/validate.py", "--params {d}/zl.json --trials 5 --last 9 --out {t}/r",
     "exceeds"),
] + [(script, extra + " --threads 0", "--threads 0: expected") for script, extra in (
    (FIT, "{d}/choices.txt --out {t}/r"), (REC, "--out {t}/r"), (AVOID, "--out {t}/r"),
    ("experiments/ablate.py", "--zl-params {d}/zl.json --out {t}/r"),
    ("experiments/why.py", "--out {t}/r"), ("experiments/validate.py", "--out {t}/r"),
    ("experiments/dqn_baseline.py", "--out {t}/r"),
    ("fitting/search.py", "--storage sqlite:///{t}/s.db"),
    ("benchmarks/bench_arena.py", ""), ("benchmarks/bench_fit.py", ""),
    ("benchmarks/bench_kernel.py", ""), ("benchmarks/bench_loop.py", ""))]


def _run_row(folders, script, argv, phrase, run):
    """One row: ``run(script, args)`` gives (exit status, stderr); the status is 2, the message
    names the value, and the data folder and the test's folder are as they were."""
    d = folders / "data"
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    top = sorted(p.name for p in folders.iterdir())
    code, err = run(script, [a.format(d=d, t=folders) for a in argv.split()])
    assert code == 2, (code, err[-1500:])
    assert "Traceback" not in err, err[-1500:]
    assert phrase in err, err[-800:]
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before     # byte for byte
    assert sorted(p.name for p in folders.iterdir()) == top            # nothing left behind


def _as_command(folders):
    """The row as a user types it: a fresh interpreter (start-up and imports included)."""
    def run(script, args):
        r = run_script(ROOT / script, *args, cwd=folders)
        return r.returncode, r.stderr
    return run


def _in_this_process(folders, monkeypatch, capsys):
    """The row through the script's own ``main(argv)`` in this interpreter, from the test's
    folder: the same checks at a fraction of a start-up's cost, so that every row runs in the
    default suite. An exception other than SystemExit fails the test (it would be a traceback)."""
    monkeypatch.chdir(folders)

    def run(script, args):
        capsys.readouterr()
        try:
            code = load_script(script).main(args)
        except SystemExit as stop:           # argparse's and parse's exit status
            code = stop.code
        return code, capsys.readouterr().err
    return run


@pytest.mark.parametrize("script,argv,phrase", OUT_HOLDS_DATA,
                         ids=[f"{s.split('/')[1]}:{a[:40]}" for s, a, _ in OUT_HOLDS_DATA])
def test_an_out_holding_data_or_a_foreign_file_is_refused(folders, script, argv, phrase):
    _run_row(folders, script, argv, phrase, _as_command(folders))


BAD_INPUT_IDS = [f"{s.split('/')[1]}:{a[:40]}" for s, a, _ in BAD_INPUT]


@pytest.mark.parametrize("script,argv,phrase", BAD_INPUT, ids=BAD_INPUT_IDS)
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(folders, script, argv, phrase,
                                                         monkeypatch, capsys):
    _run_row(folders, script, argv, phrase, _in_this_process(folders, monkeypatch, capsys))


@pytest.mark.slow
@pytest.mark.parametrize("script,argv,phrase", BAD_INPUT, ids=BAD_INPUT_IDS)
def test_bad_input_as_a_command(folders, script, argv, phrase):
    """The same table, each row a fresh interpreter (a start-up each: slow)."""
    _run_row(folders, script, argv, phrase, _as_command(folders))


def test_a_folder_the_same_command_wrote_is_replaced_whole(tmp_path):
    """A second run replaces its own earlier result (with a file only the earlier run wrote),
    and refuses it once a file its manifest does not list is put in it."""
    out = tmp_path / "c"
    args = (ROOT / "experiments" / "ceiling.py", "--agents", "2", "--moves", "2",
            "--p-forward", "0.5", "--out", out)
    assert run_script(*args, cwd=tmp_path).returncode == 0
    manifest = json.loads((out / cli.MANIFEST).read_text())
    assert manifest["command"] == "ceiling.py" and manifest["files"] == ["ceiling.json"]
    (out / "stale.png").write_text("from an earlier version of the script")
    manifest["files"].append("stale.png")
    (out / cli.MANIFEST).write_text(json.dumps(manifest))
    (out / "ceiling.json").write_text("old")
    r = run_script(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-1500:]
    assert sorted(p.name for p in out.iterdir()) == [cli.MANIFEST, "ceiling.json"]
    assert json.loads((out / "ceiling.json").read_text())["rows"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]      # no staging folder left
    (out / "mine.txt").write_text("keep")
    r = run_script(*args, cwd=tmp_path)
    assert r.returncode == 2 and "mine.txt" in r.stderr
    assert (out / "mine.txt").read_text() == "keep"


def test_quick_yields_to_explicit_sizes():
    load = load_script
    rec = load("fitting/recover.py").parse_args(["--quick", "--trials", "50"])
    assert (rec.trials, rec.starts, rec.iters) == (50, 2, 3)
    av = load("experiments/avoid.py").parse_args(["--quick", "--reps", "4", "--out", "x"])
    assert (av.reps, av.trials, av.moves, av.last) == (4, 12, 40, 12)   # default --last cut
    fc = load("fitting/fit_choices.py").parse_args(["d.txt", "--quick", "--starts", "4"])
    assert (fc.starts, fc.iters, fc.subjects) == (4, 3, 3)


def test_search_export_top_names_the_settings_that_differ(tmp_path):
    """--rounds 0 --export-top N on a study made with other settings: which ones differ."""
    db = f"sqlite:///{tmp_path}/s.db"
    first = run_script("fitting/search.py", "--storage", db, "--rounds", "0", "--reps", "4",
                       "--no-progress")
    assert first.returncode == 0, first.stderr[-1500:]
    r = run_script("fitting/search.py", "--storage", db, "--rounds", "0", "--reps", "8",
                   "--export-top", "1", "--out", tmp_path / "p", "--no-progress")
    assert r.returncode == 2 and "other settings" in r.stderr and "'reps': (4, 8)" in r.stderr
    assert not (tmp_path / "p").exists()


# ------------------------------------------------------------------------------------------------
# The loaders under hypothesis
# ------------------------------------------------------------------------------------------------
CELLS = st.sampled_from(["1", "2", "0", "-1", "3", "x", "", "1.5", "nan", "inf", "1e309", "é",
                         "subjID", "trial", "choice", "outcome", "cue", "keyPressed", "#"])
ROWS = st.lists(st.lists(CELLS, min_size=0, max_size=6), min_size=0, max_size=12)
SEPARATOR = st.sampled_from(["\t", ",", " "])
HEADERS = st.sampled_from(["subjID\ttrial\tchoice\toutcome", "subject,trial,response,outcome",
                           "subjID\ttrialNum\tcue\tkeyPressed\toutcome", "agent,trial,successes,n",
                           "trial,proportion", "trial,proportion,n", ""])


def _text(header, rows, sep):
    return header + "\n" + "\n".join(sep.join(r) for r in rows) + "\n"


BYTES = st.one_of(st.binary(max_size=200),
                  st.builds(lambda h, r, s: _text(h, r, s).encode("utf-8"), HEADERS, ROWS,
                            SEPARATOR),
                  st.builds(lambda h, r, s: _text(h, r, s).encode("latin-1", "replace"),
                            HEADERS, ROWS, SEPARATOR))
SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


@SETTINGS
@given(raw=BYTES)
def test_choice_loader_never_tracebacks_nor_loads_nonsense(tmp_path, raw):
    import torch

    from zltorch.fit.data.choices import ChoiceFormatError, load_choices
    path = tmp_path / "c.txt"
    path.write_bytes(raw)
    try:
        data = load_choices(path)
    except ChoiceFormatError as e:
        assert str(e).startswith(str(path)) and "\n" not in str(e)
        return
    valid = data.mask
    assert data.n_subjects >= 1 and bool(valid.any())
    r = data.responses[valid]
    assert int(r.min()) >= 0 and int(r.max()) < data.n_responses
    assert bool(torch.isfinite(data.outcomes[valid]).all())


@SETTINGS
@given(raw=BYTES)
def test_curve_loader_never_tracebacks_nor_loads_nonsense(tmp_path, raw):
    import numpy as np

    from zltorch.fit.data.curves import CurveFormatError, load_curve
    path = tmp_path / "r.csv"
    path.write_bytes(raw)
    try:
        curve = load_curve(path)
    except CurveFormatError as e:
        assert str(e).startswith(str(path)) and "\n" not in str(e)
        return
    p = np.asarray(curve.proportion, dtype=float)
    assert len(p) >= 1 and np.isfinite(p).all() and ((p >= 0) & (p <= 1)).all()
    assert (np.asarray(curve.trials) >= 0).all()
