"""Parameter recovery (zltorch/fit/inference/zl_recovery.py, fitting/recover.py): sampling,
correlation, a tiny end-to-end run, the command's errors."""

import math

import pytest
import torch

from conftest import load_script
from zltorch.fit.inference.zl_recovery import (
    identification,
    pearson_r,
    run_recovery,
    sample_true_values,
)
from zltorch.fit.models.zl.likelihood import FIT_SPACE


def test_sample_inside_boxes_and_reproducible():
    a = sample_true_values(200, tuple(FIT_SPACE), torch.Generator().manual_seed(0))
    b = sample_true_values(200, tuple(FIT_SPACE), torch.Generator().manual_seed(0))
    for n, v in a.items():
        p = FIT_SPACE[n]
        assert torch.equal(v, b[n])
        assert (float(v.min()) >= p.sample_low * (1 - 1e-9)
                and float(v.max()) <= p.sample_high * (1 + 1e-9)), n
        # uniform on the fitting scale: the median sits mid-box on that scale
        mid = 0.5 * (float(p.fitting_scale(p.sample_low)) + float(p.fitting_scale(p.sample_high)))
        width = abs(float(p.fitting_scale(p.sample_high)) - float(p.fitting_scale(p.sample_low)))
        assert abs(float(p.fitting_scale(v).median()) - mid) < 0.15 * width, n


def test_pearson_and_verdict():
    x = torch.arange(10.0)
    assert pearson_r(x, 2 * x + 1) == pytest.approx(1.0)
    assert pearson_r(x, -x) == pytest.approx(-1.0)
    assert math.isnan(pearson_r(x, torch.ones(10)))
    assert identification(0.9) == "identified"
    assert identification(0.5) == "weakly identified"
    assert identification(0.1) == "not identified"
    assert identification(float("nan")) == "not identified"


def test_tiny_recovery_runs_and_is_reproducible():
    kw = dict(n_sets=3, names=("lambda_neg", "temperature"), n_trials=2, seed=5, starts=1, iters=1,
              optuna_rounds=1, optuna_per_round=2)
    a = run_recovery(**kw)
    b = run_recovery(**kw)
    for n in kw["names"]:
        assert torch.equal(a.true[n], b.true[n])
        assert torch.equal(a.gradient[n], b.gradient[n])
        assert torch.equal(a.optuna[n], b.optuna[n])
        assert math.isfinite(a.r_gradient[n])
    assert a.data.responses.shape == (3, 2)
    assert torch.isfinite(a.loglik_optuna).all()


def _cli(argv, capsys):
    mod = load_script("fitting/recover.py")
    with pytest.raises(SystemExit) as e:
        mod.main(argv)
    return e.value.code, capsys.readouterr().err


@pytest.mark.parametrize("argv, needle", [
    (["--sets", "2"], "--sets 2"),
    (["--probs", "0.7,x"], "0.7,x"),
    (["--probs", "1.5,0.2"], "1.5,0.2"),
    (["--params", "lambda_pos,foo"], "foo"),
    (["--params", "lambda_pos"], "temperature"),
])
def test_cli_bad_options(argv, needle, capsys, tmp_path):
    code, err = _cli(argv + ["--out", str(tmp_path)], capsys)
    assert code == 2 and needle in err and "Traceback" not in err
