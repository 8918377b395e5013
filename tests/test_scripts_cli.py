"""Every command-line script: --help works, and an --out that cannot be created is a one-line
error with exit status 2, not a traceback."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ALL_SCRIPTS = sorted(str(p.relative_to(ROOT)) for d in ("experiments", "fitting", "benchmarks")
                     for p in (ROOT / d).glob("*.py"))
UNWRITABLE = "/proc/zltorch-cannot-create-this"
#: Words about the machine the project was developed on (issue 10 item 7).
MACHINE = re.compile(r"this (2-core|two-core)|(this|the|an|on the) (shared |idle |busy )?machine"
                     r"|machine is shared|\b\d+-core\b|load average", re.IGNORECASE)


def run(*args):
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("script", ALL_SCRIPTS)
def test_help(script):
    """--help works and speaks of no particular machine."""
    out = run(script, "--help")
    assert out.returncode == 0, out.stderr
    assert "usage" in out.stdout.lower()
    hits = [line for line in out.stdout.splitlines() if MACHINE.search(line)]
    assert not hits, hits


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to make an uncreatable path")
@pytest.mark.parametrize("script,extra", [
    ("experiments/avoid.py", ["--quick"]), ("experiments/conditioning.py", []),
    ("experiments/ceiling.py", ["--agents", "2", "--moves", "2"]), ("fitting/tune.py", ["--quick"]),
    ("fitting/recover.py", ["--quick"]), ("fitting/fit_choices.py", ["--quick"])])
def test_unwritable_out_exits_2_with_a_message(script, extra, tmp_path):
    if script == "fitting/fit_choices.py":       # DATA is required: a small valid file
        data = tmp_path / "choices.txt"
        data.write_text("subjID\ttrial\tchoice\toutcome\n1\t1\t1\t1\n1\t2\t2\t-1\n")
        extra = [str(data), *extra]
    out = run(script, *extra, "--out", UNWRITABLE)
    assert out.returncode == 2, (out.stdout[-500:], out.stderr[-1500:])
    assert "Traceback" not in out.stderr
    assert "zltorch-cannot-create-this" in out.stderr
