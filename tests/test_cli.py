"""zltorch.cli: the scripts' one argument convention (issue 10 item 5)."""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

from zltorch import cli
from zltorch.cli import arg

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p for d in ("experiments", "fitting", "benchmarks")
                 for p in (ROOT / d).glob("*.py"))


@dataclass
class Args:
    reps: int = arg(50, "repetitions")
    rate: float = arg(0.5, "a rate")
    arena: str = arg("raycast", "arena", choices=("raycast", "grid"))
    progress: bool = arg(True, "progress bar")
    quick: bool = arg(False, "a small run")
    files: tuple = arg((), "files")
    name: str | None = arg(None, "a name", show_default=False)
    batch: int = arg(8, "sets per round", aliases=("-K",))
    set: tuple = arg((), "NAME=VALUE, repeatable", action="append")


def _check(args: Args) -> None:
    if args.reps < 1:
        raise ValueError(f"--reps must be a positive integer, got {args.reps}")


def test_defaults_types_and_flags():
    a = cli.parse(Args, [], "Title.\n\nWrites nothing.")
    assert a == Args() and a.files == () and a.name is None
    a = cli.parse(Args, ["--reps", "3", "--rate", "0.25", "--arena", "grid", "--no-progress",
                         "--quick", "--files", "a", "b", "--name", "x", "-K", "4",
                         "--set", "mu=1", "--set", "nu=2"])
    assert (a.reps, a.rate, a.arena, a.progress, a.quick) == (3, 0.25, "grid", False, True)
    assert a.files == ("a", "b") and a.name == "x" and a.batch == 4
    assert a.set == ("mu=1", "nu=2")


def test_bad_input_is_exit_2_with_the_message(capsys):
    with pytest.raises(SystemExit) as e:
        cli.parse(Args, ["--reps", "0"], "Title.", prog="t.py", check=_check)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "usage: t.py" in err and "t.py: error: --reps must be a positive integer, got 0" in err
    with pytest.raises(SystemExit) as e:
        cli.parse(Args, ["--arena", "maze"], "Title.")
    assert e.value.code == 2 and "invalid choice: 'maze'" in capsys.readouterr().err


def test_help_is_the_field_metadata_and_the_docstring(capsys):
    with pytest.raises(SystemExit) as e:
        cli.parse(Args, ["--help"], "Title line.\n\nWrites out.csv into --out.", prog="t.py")
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "Title line." in text and "Writes out.csv into --out." in text
    assert "repetitions (default: 50)" in text and "--no-progress" in text
    assert "a name" in text and "(default: None)" not in text


def test_a_field_without_help_is_refused():
    @dataclass
    class Bad:
        reps: int = 3

    with pytest.raises(ValueError, match="no help"):
        cli.parser(Bad, "Title.")
    with pytest.raises(ValueError, match="help"):
        arg(3)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_script_uses_the_convention(script):
    """An Args dataclass whose fields all come from cli.arg; no argparse, no help read from the
    source, no HELP table beside the dataclass."""
    tree = ast.parse(script.read_text())
    imports = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imports |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert "argparse" not in imports and "inspect" not in imports
    names = {t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets
             if isinstance(t, ast.Name)}
    assert "HELP" not in names
    cls = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args"]
    assert cls, "no Args dataclass"
    fields = [s for s in cls[0].body if isinstance(s, ast.AnnAssign)]
    assert fields and all(isinstance(f.value, ast.Call)
                          and getattr(f.value.func, "id", "") in ("arg", "size") for f in fields)
    assert any(isinstance(n, ast.FunctionDef) and n.name == "parse_args" for n in tree.body)


def test_run_sizes_are_declared_once(capsys):
    """cli.size: the run-size fields' one help and one check (issue 19 item 4); a script's note
    is added in parentheses."""
    @dataclass
    class Sized:
        reps: int = cli.size("reps", 50, "§4.3: 50")
        travel_cells: int = cli.size("travel_cells", 10)
        trials: int | None = cli.size("trials", None, show_default=False)
        seed: int = cli.size("seed", -3)

    text = cli.parser(Sized, "Title.").format_help()
    assert f"{cli.SIZES['reps'][0]} (§4.3: 50) (default: 50)" in " ".join(text.split())
    assert cli.parse(Sized, ["--travel-cells", "0"]).travel_cells == 0     # >= 0 for cells
    assert cli.parse(Sized, []).seed == -3                                 # any seed
    for argv, message in ((["--reps", "0"], "--reps 0: expected >= 1"),
                          (["--trials", "-2"], "--trials -2: expected >= 1"),
                          (["--travel-cells", "-1"], "--travel-cells -1: expected >= 0")):
        with pytest.raises(SystemExit) as e:
            cli.parse(Sized, argv, "Title.", prog="t.py")
        assert e.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(KeyError):
        cli.size("nonsense", 1)


def test_every_run_size_field_is_a_size():
    """No script declares reps, trials, moves, last, travel_cells or seed with its own arg()
    where the field is the run's size (the exceptions mean something else there)."""
    others = {("experiments/ceiling.py", "moves"), ("experiments/conditioning.py", "moves"),
              ("experiments/conditioning.py", "trials"), ("fitting/recover.py", "trials")}
    for path in SCRIPTS:
        tree = ast.parse(path.read_text())
        for cls in (n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args"):
            for f in (s for s in cls.body if isinstance(s, ast.AnnAssign)):
                name, rel = f.target.id, str(path.relative_to(ROOT))
                if name in cli.SIZES and (rel, name) not in others:
                    assert f.value.func.id == "size", f"{rel}: {name} is not a cli.size field"


def test_staged_replaces_its_own_out_whole_or_leaves_nothing(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(cli.OutputRefused, match="old.txt"):     # a file it did not write
        cli.staged(out, "x.py")
    assert (out / "old.txt").read_text() == "old"
    (out / "old.txt").unlink()
    with cli.staged(out, "x.py") as tmp:
        (tmp / "first.txt").write_text("first")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "deep.txt").write_text("deep")
    assert cli.read_manifest(out)["files"] == ["first.txt", "sub/deep.txt"]
    with cli.staged(out, "x.py") as tmp:                        # its own result: replaced whole
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == [cli.MANIFEST, "new.txt"]
    with pytest.raises(KeyboardInterrupt):
        with cli.staged(out, "x.py") as tmp:
            (tmp / "half.txt").write_text("half")
            raise KeyboardInterrupt
    assert sorted(p.name for p in out.iterdir()) == [cli.MANIFEST, "new.txt"]  # the last stays
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]        # and no partial folder
    with pytest.raises(cli.OutputRefused, match="y.py"):        # another command's result
        cli.staged(out, "y.py")
    (out / "mine.txt").write_text("a user's note")              # a file the manifest lacks
    with pytest.raises(cli.OutputRefused, match="mine.txt"):
        cli.staged(out, "x.py")
    with pytest.raises(cli.OutputRefused, match="cannot write to"):
        cli.staged("/proc/zltorch-cannot-create-this/x", "x.py")   # before any run starts


def test_staged_refuses_the_current_folder_its_parents_and_an_input_s_folder(tmp_path,
                                                                             monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "data.txt").write_text("x")
    for out in (".", "..", str(tmp_path), str(tmp_path.parent)):
        with pytest.raises(cli.OutputRefused):
            cli.check_out(out, "x.py")
    with pytest.raises(cli.OutputRefused, match="holds the input"):
        cli.check_out(tmp_path / "d", "x.py", inputs=[tmp_path / "d" / "data.txt"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]  # the probe left nothing


def test_staged_carries_a_file_the_command_keeps_in_out(tmp_path):
    out = tmp_path / "t"
    with pytest.raises(RuntimeError):
        with cli.staged(out, "t.py", carry=("study.db",)):
            (out / "study.db").write_text("trials")          # written in place while running
            raise RuntimeError
    assert (out / "study.db").read_text() == "trials"           # kept for the next run
    with cli.staged(out, "t.py", carry=("study.db",)) as tmp:
        (tmp / "best.json").write_text("{}")
    assert sorted(p.name for p in out.iterdir()) == [cli.MANIFEST, "best.json", "study.db"]


def test_owned_file_reads_the_provenance_line(tmp_path):
    mine, theirs = tmp_path / "a.csv", tmp_path / "b.csv"
    mine.write_text("# command: python fitting/make_reference.py --reps 2\ntrial\n")
    theirs.write_text("trial,proportion\n")
    assert cli.owned_file(mine, "fitting/make_reference.py")
    assert not cli.owned_file(theirs, "fitting/make_reference.py")
    with pytest.raises(cli.OutputRefused, match="b.csv"):
        cli.check_file_out(theirs, "fitting/make_reference.py")
    assert cli.check_file_out(mine, "fitting/make_reference.py") == mine


def test_fail_and_interrupted_are_one_line_with_their_status(capsys):
    assert cli.fail("x.py", "bad --out") == 2
    assert cli.interrupted("x.py") == 130
    assert capsys.readouterr().err.splitlines() == ["x.py: error: bad --out",
                                                    "x.py: interrupted; nothing written"]
