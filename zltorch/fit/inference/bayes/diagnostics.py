"""Convergence diagnostics of a posterior a reviewer asks for (docs/bayes.md): rank-normalised
split R-hat, bulk and tail ESS (Vehtari et al. 2021, through arviz), divergences, E-BFMI
(Betancourt 2016: sum (E_n - E_{n-1})^2 / sum (E_n - mean E)^2 per chain) and tree-depth
saturation; each failed criterion one warning line naming the parameter (and subject):
R-hat > 1.01, bulk or tail ESS < 400, any divergence, E-BFMI < 0.3, saturation > 0."""

from __future__ import annotations

import numpy as np

__all__ = ["RHAT_MAX", "ESS_MIN", "BFMI_MIN", "diagnose"]

RHAT_MAX, ESS_MIN, BFMI_MIN = 1.01, 400, 0.3


def _per_entry(ds, name):
    """[(label, value)] of one variable of an arviz Dataset (one entry per subject)."""
    da = ds[name]
    if "subject" in da.dims:
        return [(f"{name}[{s}]", float(v)) for s, v in zip(da["subject"].values, da.values)]
    if "covariate" in da.dims:
        return [(f"{name}[{c}]", float(v)) for c, v in zip(da["covariate"].values, da.values)]
    return [(name, float(da.values))]


def diagnose(idata, max_tree_depth: int | None = None, rejected: int = 0) -> dict:
    """{"rhat": {param: value}, "ess_bulk", "ess_tail", "divergences", "ebfmi" (per chain),
    "tree_depth_saturated" (fraction), "rejected_draws", "warnings": [line, ...]}."""
    import arviz as az

    post = idata.posterior
    n_chains = post.sizes["chain"]
    out = {"chains": int(n_chains), "draws": int(post.sizes["draw"])}
    warnings = []
    checks = {"rhat": az.rhat(post, method="rank"),
              "ess_bulk": az.ess(post, method="bulk"),
              "ess_tail": az.ess(post, method="tail")}
    for key, ds in checks.items():
        vals = dict(e for n in ds.data_vars for e in _per_entry(ds, n))
        out[key] = vals
        for label, v in vals.items():
            if key == "rhat" and n_chains > 1 and not v <= RHAT_MAX:
                warnings.append(f"R-hat of {label} is {v:.3f} > {RHAT_MAX}")
            if key != "rhat" and not v >= ESS_MIN:
                what = "bulk" if key == "ess_bulk" else "tail"
                warnings.append(f"{what} ESS of {label} is {v:.0f} < {ESS_MIN}")
    stats = getattr(idata, "sample_stats", None)
    if stats is not None and "diverging" in stats:
        div = stats["diverging"].values.astype(bool)
        out["divergences"] = int(div.sum())
        out["divergences_per_chain"] = div.sum(axis=1).tolist()
        if div.any():
            warnings.append(f"{int(div.sum())} divergent transitions after warm-up (per chain "
                            f"{div.sum(axis=1).tolist()}): the posterior of the group sds "
                            f"(sigma_*) is where they usually sit; raise --target-accept")
        energy = stats["energy"].values
        bfmi = (np.square(np.diff(energy, axis=1)).sum(1)
                / np.square(energy - energy.mean(1, keepdims=True)).sum(1))
        out["ebfmi"] = bfmi.tolist()
        for c, b in enumerate(bfmi):
            if not b >= BFMI_MIN:
                warnings.append(f"E-BFMI of chain {c} is {b:.2f} < {BFMI_MIN}")
        if max_tree_depth is not None:
            sat = float((stats["tree_depth"].values >= max_tree_depth).mean())
            out["tree_depth_saturated"] = sat
            out["max_tree_depth"] = max_tree_depth
            if sat > 0:
                warnings.append(f"{100 * sat:.1f}% of the transitions hit the maximum tree depth "
                                f"{max_tree_depth}")
    out["rejected_draws"] = int(rejected)
    if rejected:
        warnings.append(f"{rejected} proposals had a non-finite likelihood and were rejected")
    out["warnings"] = warnings
    return out
