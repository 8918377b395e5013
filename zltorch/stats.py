"""Statistics for the avoidance study: intervals, the paper's pooled chi-square, honest
per-repetition tests.

Gutnisky & Zanutto (2004), §4.4 and Figures 9-10: the metric is, per trial, whether the trial ends
without a collision; Figure 9 averages bins of 5 consecutive trials, Figure 10 the last 30 trials,
and the comparison is a "chi-square test, P < 0.001" (docs/model.md, reading R23).

The paper's test pools the last 30 trials of all 50 repetitions into one 2x2 table, treating 1500
trials per agent as independent Bernoulli draws. Trials within a repetition are not independent (the
same learned policy runs them all), so the pooled test overstates the evidence when repetitions
differ from each other. ``per_repetition_test`` uses the repetition as the unit (one success
proportion per repetition) and is the test we report beside the paper's.

All functions take and return numpy (or plain Python) values; ``pairwise_tests`` returns a
JSON-serialisable dict.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np

__all__ = [
    "proportion_ci",
    "pooled_chi2",
    "per_repetition_test",
    "pairwise_tests",
    "bin_curve",
]


def _scipy_stats():
    """scipy.stats, imported on first use: it takes about as long to import as torch, and a
    script that imports this module for a figure or a CI (or before a long simulation) should
    not wait for it at start-up."""
    from scipy import stats
    return stats


def _check_level(level: float) -> float:
    if not 0.0 < float(level) < 1.0:
        raise ValueError(f"level={level!r} must lie in (0, 1), e.g. 0.95")
    return float(level)


def proportion_ci(successes, n, level: float = 0.95, method: str = "wilson"):
    """Confidence interval for a binomial proportion, vectorised over arrays.

    successes, n: array-like of the same (broadcastable) shape, 0 <= successes <= n.
    method: "wilson" (score interval, default) or "clopper-pearson" (exact, conservative).
    Returns (low, high) numpy arrays (0-d for scalar input); n = 0 gives (nan, nan).

    >>> lo, hi = proportion_ci(8, 10)          # Wilson: (0.490, 0.943)
    >>> lo, hi = proportion_ci([8, 0], [10, 5], method="clopper-pearson")
    """
    level = _check_level(level)
    k = np.asarray(successes, dtype=float)
    n = np.asarray(n, dtype=float)
    k, n = np.broadcast_arrays(k, n)
    if np.any(k < 0) or np.any(k > n):
        raise ValueError(f"successes must satisfy 0 <= successes <= n; got successes={k}, n={n}")
    alpha = 1.0 - level
    with np.errstate(divide="ignore", invalid="ignore"):
        if method == "wilson":
            z = _scipy_stats().norm.ppf(1.0 - alpha / 2.0)
            p = k / n
            denom = 1.0 + z**2 / n
            centre = (p + z**2 / (2 * n)) / denom
            half = z / denom * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
            # At k = 0 (k = n) the Wilson bound is exactly 0 (1); snap away the rounding error.
            low = np.where(k == 0, 0.0, centre - half)
            high = np.where(k == n, 1.0, centre + half)
        elif method in ("clopper-pearson", "clopper_pearson", "exact"):
            # Beta quantiles; the endpoint at k = 0 (k = n) is exactly 0 (1).
            low = np.where(k > 0, _scipy_stats().beta.ppf(alpha / 2, k, n - k + 1), 0.0)
            high = np.where(k < n, _scipy_stats().beta.ppf(1 - alpha / 2, k + 1, n - k), 1.0)
        else:
            raise ValueError(f"method={method!r} is unknown; expected 'wilson' or "
                             "'clopper-pearson'")
    empty = n == 0
    low = np.where(empty, np.nan, np.clip(low, 0.0, 1.0))
    high = np.where(empty, np.nan, np.clip(high, 0.0, 1.0))
    return low, high


def pooled_chi2(succ_a, n_a, succ_b, n_b) -> dict:
    """The paper's test (§4.4, Fig. 10): a 2x2 chi-square on successes pooled over trials and
    repetitions.

    Table ``[[succ_a, n_a - succ_a], [succ_b, n_b - succ_b]]`` through
    ``scipy.stats.chi2_contingency``, with and without Yates' continuity correction. A table with an
    empty row or column (e.g. both agents always succeed) carries no evidence of a difference:
    statistic 0, p = 1.

    Returns ``{"table": [[..],[..]], "yates": {"statistic", "p", "dof"}, "no_yates": {...}}``.
    """
    sa, na, sb, nb = (int(v) for v in (succ_a, n_a, succ_b, n_b))
    for name, s, n in (("a", sa, na), ("b", sb, nb)):
        if not 0 <= s <= n or n == 0:
            raise ValueError(f"group {name}: need 0 <= successes <= n and n > 0; got "
                             f"successes={s}, n={n}")
    table = np.array([[sa, na - sa], [sb, nb - sb]])
    out: dict = {"table": table.tolist()}
    degenerate = (table.sum(axis=0) == 0).any()
    for key, corr in (("yates", True), ("no_yates", False)):
        if degenerate:
            out[key] = {"statistic": 0.0, "p": 1.0, "dof": 1}
            continue
        res = _scipy_stats().chi2_contingency(table, correction=corr)
        out[key] = {"statistic": float(res.statistic), "p": float(res.pvalue), "dof": int(res.dof)}
    return out


def per_repetition_test(
    counts_a,
    counts_b,
    n_trials: int,
    n_perm: int = 10000,
    n_boot: int = 10000,
    level: float = 0.95,
    seed: int = 0,
) -> dict:
    """Compare two agents with the repetition as the unit of analysis.

    counts_a (R_a,), counts_b (R_b,): successes per repetition out of ``n_trials`` each (e.g. the
    number of collision-free trials among the last 30). Each repetition gives one proportion.

    - Mann-Whitney U (scipy, two-sided) on the per-repetition proportions;
    - a two-sided permutation test of the difference of mean proportions, relabelling repetitions
      (``n_perm`` random permutations, numpy, seeded; p = (1 + #{|d*| >= |d|}) / (1 + n_perm));
    - effect = mean(p_a) - mean(p_b) with a percentile bootstrap interval (resampling repetitions
      within each group, ``n_boot`` draws).

    Returns a JSON-serialisable dict.
    """
    level = _check_level(level)
    ca = np.asarray(counts_a, dtype=float).ravel()
    cb = np.asarray(counts_b, dtype=float).ravel()
    if n_trials <= 0:
        raise ValueError(f"n_trials={n_trials!r} must be a positive integer")
    if ca.size < 1 or cb.size < 1:
        raise ValueError(f"need at least one repetition per group; got {ca.size} and {cb.size}")
    for name, c in (("counts_a", ca), ("counts_b", cb)):
        if (c < 0).any() or (c > n_trials).any():
            raise ValueError(f"{name} must lie in [0, n_trials={n_trials}]; got range [{c.min()}, "
                             f"{c.max()}]")
    pa, pb = ca / n_trials, cb / n_trials
    effect = float(pa.mean() - pb.mean())
    relabelled, boot_a, boot_b = _resampling_draws(seed, n_perm, n_boot, pa.size, pb.size)

    # Mann-Whitney: all-equal samples make the statistic uninformative; scipy returns p = 1 or nan.
    if np.all(np.concatenate([pa, pb]) == pa[0]):
        mw_stat, mw_p = float(pa.size * pb.size / 2), 1.0
    else:
        mw = _scipy_stats().mannwhitneyu(pa, pb, alternative="two-sided")
        mw_stat, mw_p = float(mw.statistic), float(mw.pvalue)

    # Permutation test: group a of each random relabelling (see _resampling_draws).
    pooled = np.concatenate([pa, pb])
    sum_a = pooled[relabelled].sum(axis=1)
    d_perm = sum_a / pa.size - (pooled.sum() - sum_a) / pb.size  # (n_perm,)
    # A small tolerance so that permutations tying the observed difference count as "as extreme".
    tol = 1e-12 * max(1.0, abs(effect))
    perm_p = float((1 + np.count_nonzero(np.abs(d_perm) >= abs(effect) - tol)) / (1 + n_perm))

    # Bootstrap of the effect, resampling repetitions within each group. (n_boot,)
    boot = pa[boot_a].mean(axis=1) - pb[boot_b].mean(axis=1)
    alpha = 1.0 - level
    lo, hi = np.quantile(boot, [alpha / 2, 1 - alpha / 2])
    return {
        "n_reps": [int(pa.size), int(pb.size)],
        "n_trials": int(n_trials),
        "mean_a": float(pa.mean()),
        "mean_b": float(pb.mean()),
        "effect": effect,
        "effect_ci": [float(lo), float(hi)],
        "level": level,
        "mannwhitney_u": mw_stat,
        "mannwhitney_p": mw_p,
        "permutation_p": perm_p,
        "n_perm": int(n_perm),
        "seed": int(seed),
    }


@functools.lru_cache(maxsize=4)
def _resampling_draws(seed: int, n_perm: int, n_boot: int, n_a: int, n_b: int):
    """The random draws of :func:`per_repetition_test`, from ``default_rng(seed)`` in this order:
    the relabellings (n_perm, n_a): positions in the pooled sample of group a, as the n_a
    smallest of n_a + n_b uniform keys per row (argpartition finds that set without the full
    sort; only the order of the sums differs, by rounding far below the test's tolerance); then
    the bootstrap resamples (n_boot, n_a) and (n_boot, n_b).

    They depend on the seed and the group sizes only, not on the counts, so the tests of every
    pair of agents with the same sizes (Fig. 10's table: 12 tests of 50 vs 50) draw them once:
    the same numbers as drawing them per test, at a twelfth of the cost. Read-only arrays."""
    rng = np.random.default_rng(seed)
    keys = rng.random((n_perm, n_a + n_b))
    relabelled = np.argpartition(keys, n_a - 1, axis=1)[:, :n_a]
    boot_a = rng.integers(0, n_a, (n_boot, n_a))
    boot_b = rng.integers(0, n_b, (n_boot, n_b))
    for a in (relabelled, boot_a, boot_b):
        a.setflags(write=False)
    return relabelled, boot_a, boot_b


def pairwise_tests(per_rep_success: dict, last: int = 30, level: float = 0.95, seed: int = 0,
                   **kwargs) -> dict:
    """Every pair of agents on their last ``last`` trials (Fig. 10): the paper's pooled chi-square
    and the per-repetition tests.

    per_rep_success: ``{name: (R, T) bool array}``, True where trial t of repetition r ended without
    a collision. Extra keyword arguments go to ``per_repetition_test`` (n_perm, n_boot).
    Returns a JSON-serialisable dict ``{"last", "agents": {name: summary}, "pairs": [...]}``.

    >>> out = pairwise_tests({"zl": np.ones((50, 150), bool), "q4": np.zeros((50, 150), bool)})
    """
    if last < 1:
        raise ValueError(f"last={last!r} must be a positive number of trials")
    counts = {}
    agents = {}
    for name, arr in per_rep_success.items():
        a = np.asarray(arr)
        if a.ndim != 2:
            raise ValueError(f"agent {name!r}: expected an (R, T) array of successes, got shape "
                             f"{a.shape}")
        if a.shape[1] < last:
            raise ValueError(f"agent {name!r}: has {a.shape[1]} trials, fewer than last={last}")
        c = a[:, -last:].astype(bool).sum(axis=1)  # (R,)
        counts[name] = c
        k, n = int(c.sum()), int(c.size * last)
        lo, hi = proportion_ci(k, n, level=level)
        agents[name] = {
            "n_reps": int(c.size),
            "successes": k,
            "n": n,
            "proportion": k / n,
            "wilson_ci": [float(lo), float(hi)],
            "per_rep_mean": float(c.mean() / last),
            "per_rep_sd": float(c.std(ddof=1) / last) if c.size > 1 else float("nan"),
        }
    pairs = []
    for a, b in itertools.combinations(counts, 2):
        pairs.append(
            {
                "a": a,
                "b": b,
                "pooled_chi2": pooled_chi2(agents[a]["successes"], agents[a]["n"],
                                           agents[b]["successes"], agents[b]["n"]),
                "per_repetition": per_repetition_test(counts[a], counts[b], last, level=level,
                                                      seed=seed, **kwargs),
            }
        )
    return {"last": int(last), "level": level, "agents": agents, "pairs": pairs}


def bin_curve(x, width: int = 5, drop_partial: bool = False):
    """Average consecutive bins of ``width`` trials along the last axis (Fig. 9: 5-trial bins).

    x: (T,) or (R, T) (any leading dims). Returns (centres (n_bins,), binned (..., n_bins)), with
    ``centres`` the mean trial index (0-based) of each bin. A last, shorter bin is averaged over the
    trials it has, or dropped with ``drop_partial=True``.

    >>> c, y = bin_curve(np.arange(150.0), 5)   # c = [2, 7, ...], y.shape = (30,)
    """
    a = np.asarray(x, dtype=float)
    if a.ndim < 1 or a.shape[-1] == 0:
        raise ValueError(f"x must have at least one trial along its last axis; got shape {a.shape}")
    if int(width) != width or width < 1:
        raise ValueError(f"width={width!r} must be a positive integer")
    T = a.shape[-1]
    n_full = T // width
    edges = list(range(0, n_full * width + 1, width))
    if T % width and not drop_partial:
        edges.append(T)
    if len(edges) < 2:
        raise ValueError(f"no complete bin of width {width} in {T} trials and drop_partial=True")
    starts, stops = edges[:-1], edges[1:]
    binned = np.stack([a[..., s:e].mean(axis=-1) for s, e in zip(starts, stops)], axis=-1)
    centres = np.array([(s + e - 1) / 2 for s, e in zip(starts, stops)])
    return centres, binned
