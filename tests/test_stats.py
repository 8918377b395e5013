"""Statistics: golden values by hand, permutation test sanity, and the pooled-vs-per-repetition
point."""

import json

import numpy as np
import pytest

from zltorch.stats import bin_curve, pairwise_tests, per_repetition_test, pooled_chi2, proportion_ci


def test_wilson_known_case():
    lo, hi = proportion_ci(8, 10)
    assert float(lo) == pytest.approx(0.4902, abs=5e-4)
    assert float(hi) == pytest.approx(0.9433, abs=5e-4)


def test_ci_vectorised_and_edges():
    lo, hi = proportion_ci(np.array([0, 5, 10]), np.array([10, 10, 10]))
    assert lo.shape == (3,) and lo[0] == 0.0 and hi[2] == pytest.approx(1.0)
    assert (lo <= np.array([0, 0.5, 1.0])).all() and (hi >= np.array([0, 0.5, 1.0])).all()
    # Clopper-Pearson: 0/10 upper bound is 1 - 0.025**(1/10); it contains Wilson for 8/10.
    lo, hi = proportion_ci(np.array([0, 8]), np.array([10, 10]), method="clopper-pearson")
    assert hi[0] == pytest.approx(1 - 0.025 ** 0.1, rel=1e-9)
    assert lo[1] == pytest.approx(0.4439, abs=5e-4) and hi[1] == pytest.approx(0.9748, abs=5e-4)
    lo, hi = proportion_ci(0, 0)
    assert np.isnan(lo) and np.isnan(hi)
    with pytest.raises(ValueError, match="successes"):
        proportion_ci(11, 10)
    with pytest.raises(ValueError, match="method"):
        proportion_ci(1, 10, method="agresti")


def test_pooled_chi2_hand_computed():
    # Table [[30, 10], [20, 20]]; expected [[25, 15], [25, 15]].
    # X2 = 25/25 + 25/15 + 25/25 + 25/15 = 2 + 10/3;
    # Yates: (|o-e| - 0.5)^2 = 20.25 -> 20.25 * (2/25 + 2/15).
    out = pooled_chi2(30, 40, 20, 40)
    assert out["no_yates"]["statistic"] == pytest.approx(2 + 10 / 3)
    assert out["yates"]["statistic"] == pytest.approx(20.25 * (2 / 25 + 2 / 15))
    assert out["no_yates"]["dof"] == 1
    assert out["no_yates"]["p"] == pytest.approx(0.020921, abs=1e-5)  # chi2.sf(16/3, 1)
    degenerate = pooled_chi2(40, 40, 40, 40)
    assert degenerate["yates"]["p"] == 1.0
    with pytest.raises(ValueError, match="successes"):
        pooled_chi2(41, 40, 1, 40)


def test_permutation_identical_and_different():
    same = np.array([20, 22, 25, 18, 30, 21, 27, 24])
    out = per_repetition_test(same, same.copy(), 30, n_perm=2000, n_boot=2000)
    assert out["permutation_p"] == pytest.approx(1.0)
    assert out["mannwhitney_p"] == pytest.approx(1.0)
    assert out["effect"] == 0.0
    rng = np.random.default_rng(0)
    hi = rng.binomial(30, 0.9, size=20)
    lo = rng.binomial(30, 0.4, size=20)
    out = per_repetition_test(hi, lo, 30, n_perm=5000, n_boot=2000)
    assert out["permutation_p"] < 1e-3 and out["mannwhitney_p"] < 1e-3
    assert out["effect_ci"][0] < out["effect"] < out["effect_ci"][1]
    assert 0.3 < out["effect_ci"][0]
    # Seeded: the same call twice gives the same numbers.
    assert (per_repetition_test(hi, lo, 30, n_perm=500, n_boot=500)
            == per_repetition_test(hi, lo, 30, n_perm=500, n_boot=500))


def test_pooled_p_much_smaller_than_per_repetition_when_heterogeneous():
    # Repetitions are all-or-nothing: a repetition either learned (30/30) or never did (0/30).
    # A: 6 of 10 learned, B: 4 of 10. Pooling 300 trials each makes this look decisive; with the
    # repetition as the unit it is 6 vs 4 out of 10, which is nothing.
    a = np.array([30] * 6 + [0] * 4)
    b = np.array([30] * 4 + [0] * 6)
    pooled = pooled_chi2(a.sum(), 300, b.sum(), 300)
    per_rep = per_repetition_test(a, b, 30, n_perm=5000, n_boot=1000)
    assert pooled["yates"]["p"] < 1e-5
    assert per_rep["permutation_p"] > 0.3 and per_rep["mannwhitney_p"] > 0.3
    assert per_rep["permutation_p"] > 1e4 * pooled["yates"]["p"]


def test_pairwise_tests_json_and_shapes():
    rng = np.random.default_rng(1)
    data = {
        "zl": rng.random((12, 40)) < 0.8,
        "q4": rng.random((12, 40)) < 0.6,
        "q32": rng.random((10, 40)) < 0.2,
    }
    out = pairwise_tests(data, last=30, n_perm=500, n_boot=500)
    json.dumps(out)  # serialisable
    assert [(p["a"], p["b"]) for p in out["pairs"]] == [("zl", "q4"), ("zl", "q32"), ("q4", "q32")]
    assert out["agents"]["q32"]["n"] == 300
    assert out["agents"]["zl"]["successes"] == int(data["zl"][:, -30:].sum())
    with pytest.raises(ValueError, match="last=50"):
        pairwise_tests(data, last=50)


def test_bin_curve():
    c, y = bin_curve(np.arange(150.0), 5)
    assert y.shape == (30,) and c[0] == 2.0 and y[0] == 2.0 and y[-1] == 147.0
    x = np.arange(24.0).reshape(2, 12)
    c, y = bin_curve(x, 5)
    assert y.shape == (2, 3) and c.tolist() == [2.0, 7.0, 10.5]
    assert y[1, 2] == pytest.approx(np.mean([22.0, 23.0]))
    c, y = bin_curve(x, 5, drop_partial=True)
    assert y.shape == (2, 2)
