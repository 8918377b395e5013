"""zltorch.fit.tuning.objectives: the fit objective (binomial NLL against a reference curve) and
the performance objective (the travelling penalty of a spinning robot)."""

from pathlib import Path

import numpy as np
import pytest
import torch

from zltorch.fit.tuning.objectives import Reference, fit_nll, performance_value


def test_fit_nll_is_smallest_at_the_reference_proportion():
    ref = Reference(path=Path("r.csv"), agent="zl", trials=np.arange(3),
                    successes=np.array([2.0, 5.0, 8.0]), n=np.array([10.0, 10.0, 10.0]), meta={})
    R = 9
    # successes s with (s + 1/2)/(R + 1) closest to 0.2, 0.5, 0.8 -> s = 1.5, 4.5, 7.5: use 2, 5, 7
    good = torch.tensor([[1.5, 4.5, 7.5]])
    bad = torch.tensor([[7.5, 4.5, 1.5]])
    assert fit_nll(ref, good, R)[0] < fit_nll(ref, bad, R)[0]
    zero = torch.zeros(1, 3)
    assert torch.isfinite(fit_nll(ref, zero, R)).all()    # never -inf: p kept off 0


def test_performance_penalises_spinning():
    p = torch.tensor([0.9, 0.9, 0.5])
    f = torch.tensor([0.0, 0.6, 0.6])
    v = performance_value(p, f, 0.3)
    assert v[0] == 0 and v[1] == pytest.approx(0.9) and v[2] == pytest.approx(0.5)
    assert performance_value(p, f, 0.0)[0] == pytest.approx(0.9)

