"""tune.py's default demo (issue 18 item 5): a shipped reference that learns, the generating
values beside the best, fit_vs_reference.csv and the R² of the best curve."""

import csv
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from zltorch.fit.data.curves import load_curve
from zltorch.fit.tuning.study import load_reference

ROOT = Path(__file__).resolve().parents[1]


def _main(name):
    spec = importlib.util.spec_from_file_location(name[:-3], ROOT / "fitting" / name)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_default_reference_learns_and_names_its_set():
    tune = _main("tune.py")
    ref = load_reference(tune.DEFAULT_REFERENCE)
    p = ref.proportion
    assert p[:3].max() == 0 and p[-10:].mean() > 0.7 and p[-10:].mean() > p[5:15].mean() + 0.3
    text = tune.DEFAULT_REFERENCE.read_text()
    assert "--zl-params experiments/params/zl_minimal_paper.json" in text
    gen = json.loads(ref.meta["zl_params"])
    assert gen["w_bound"] == "none" and abs(gen["lambda_neg"] - 9.048) < 1e-3
    for spec in tune.DEMO_PARAMS:       # the generating values lie inside the demo's space
        name, rng = spec.split("=")
        lo, hi = (float(x) for x in rng.split(":")[:2])
        assert lo < gen[name] < hi


def test_demo_writes_the_fit_csv_and_compares_to_the_generating_set(tmp_path, capsys):
    out = tmp_path / "demo"
    assert _main("tune.py").main(["--quick", "--rounds", "1", "--no-progress",
                                  "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "default demo" in text and "R² of the best curve" in text
    assert "generating parameters" in text and "lambda_neg" in text
    with open(out / "fit_vs_reference.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["trial", "reference", "best_fit", "best_in_study"]
    assert [int(r["trial"]) for r in rows] == list(range(6))       # --quick: the first 6 trials
    best = json.loads((out / "best_params.json").read_text())
    assert set(best["generating"]["distance"]) == {"lambda_pos", "lambda_neg"}
    assert set(best["space"]) == {"lambda_pos", "lambda_neg"}
    assert "100 repetitions" in best["r2_curve"]
    ref = np.array([float(r["reference"]) for r in rows])
    fit = np.array([float(r["best_fit"]) for r in rows])
    r2 = 1 - ((ref - fit) ** 2).sum() / ((ref - ref.mean()) ** 2).sum()
    assert abs(best["r2_best_vs_reference"] - r2) < 1e-9


@pytest.mark.slow
def test_default_reference_regenerates(tmp_path):
    tune = _main("tune.py")
    text = tune.DEFAULT_REFERENCE.read_text()
    cmd = next(ln for ln in text.splitlines() if ln.startswith("# command:"))
    argv = cmd.split("make_reference.py", 1)[1].split()
    assert _main("make_reference.py").main(argv + ["--out", str(tmp_path / "again.csv")]) == 0
    again, shipped = load_curve(tmp_path / "again.csv"), load_curve(tune.DEFAULT_REFERENCE)
    assert np.array_equal(again.successes, shipped.successes)
