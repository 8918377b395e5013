"""The files of a Bayesian run (fitting/fit_bayes.py; docs/bayes.md): per model the posterior
(netCDF), the az.summary table, the diagnostics, LOO by trial and by subject, trace / rank plots
and the posterior predictive learning curves; then the comparison of the models (az.compare)
and the random-effects model selection (groupBMC)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import torch

from ..ppc import learning_curves
from .compare import compare_table, loo_tables, model_selection
from .diagnostics import diagnose
from .engines import Posterior
from .hierarchical import HierSpec
from .idata import observed_index, to_inference_data

__all__ = ["write_model", "write_comparison", "posterior_predictive_curves"]


def posterior_predictive_curves(spec: HierSpec, der: dict, design, n_sims: int, window: int,
                                seed: int) -> tuple[dict, dict]:
    """({label: (mean, lo, hi)}, {label: data curve}): ``n_sims`` posterior draws, each
    simulating every subject once on ``design`` (one batch); band 2.5-97.5 % over the draws."""
    S = spec.data.n_subjects
    N = next(iter(der["values"].values())).shape[0]
    g = torch.Generator().manual_seed(seed)
    pick = torch.randperm(N, generator=g)[:n_sims]
    values = {n: v[pick].reshape(-1) for n, v in der["values"].items()}
    sim = spec.model.simulate(values, design, generator=g)
    per = [learning_curves(sim.subset(list(range(r * S, (r + 1) * S))), design, window)
           for r in range(pick.shape[0])]
    data_curves = learning_curves(spec.data, design, window)
    out = {}
    for label in data_curves:
        c = torch.stack([p[label] for p in per])
        lo, hi = torch.quantile(c, torch.tensor([0.025, 0.975], dtype=c.dtype), dim=0)
        out[label] = (c.mean(0), lo, hi)
    return out, data_curves


def _plots(idata, name: str, folder: Path, ppc: dict, data_curves: dict) -> list[str]:
    import arviz as az
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    group = [v for v in idata.posterior.data_vars if v.startswith(("mu_", "sigma_"))]
    written = []
    az.plot_trace(idata, var_names=group, compact=True)
    plt.gcf().suptitle(f"{name}: group parameters")
    plt.savefig(folder / f"{name}_trace.png", dpi=80)
    plt.close("all")
    written.append(f"{name}_trace.png")
    if idata.posterior.sizes["chain"] > 1:
        az.plot_rank(idata, var_names=group)
        plt.savefig(folder / f"{name}_rank.png", dpi=80)
        plt.close("all")
        written.append(f"{name}_rank.png")
    fig, axes = plt.subplots(1, len(data_curves), figsize=(6 * len(data_curves), 4),
                             squeeze=False)
    for ax, (label, curve) in zip(axes[0], data_curves.items()):
        m, lo, hi = (c.numpy() for c in ppc[label])
        x = np.arange(1, m.shape[0] + 1)
        ax.fill_between(x, lo, hi, alpha=0.3, label="posterior predictive 95%")
        ax.plot(x, m, label="posterior predictive mean")
        ax.plot(np.arange(1, curve.shape[0] + 1), curve.numpy(), "k", label="data")
        ax.set_xlabel("trial")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    fig.suptitle(f"{name}: posterior predictive learning curve")
    fig.savefig(folder / f"{name}_ppc.png", dpi=80)
    plt.close(fig)
    written.append(f"{name}_ppc.png")
    return written


def write_model(folder: Path, name: str, spec: HierSpec, post: Posterior, design, *,
                max_tree_depth=None, n_sims: int = 20, window: int = 9, seed: int = 0) -> dict:
    """Every file of one model (module docstring); returns its summary (diagnostics, LOO)."""
    import arviz as az

    idata, der = to_inference_data(spec, post, seed)
    idata.to_netcdf(str(folder / f"{name}_posterior.nc"))
    names = list(spec.model.names)
    group = [f"mu_{n}" for n in names] + [f"sigma_{n}" for n in names]
    extra = [v for v in idata.posterior.data_vars if v.startswith("beta_")]
    az.summary(idata, var_names=group + extra + names).to_csv(folder / f"{name}_summary.csv")
    diag = diagnose(idata, max_tree_depth=max_tree_depth, rejected=post.rejected)
    loo = loo_tables(idata)
    s, t = observed_index(spec)
    with open(folder / f"{name}_loo_pointwise.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["subject", "trial", "elpd_loo", "pareto_k"])
        elpd, k = loo["trial"]["pointwise_elpd"], loo["trial"]["k"]
        for i in range(s.shape[0]):
            w.writerow([spec.data.subjects[s[i]], int(t[i]), f"{elpd[i]:.6g}", f"{k[i]:.4g}"])
    ppc, data_curves = posterior_predictive_curves(spec, der, design, n_sims, window, seed)
    with open(folder / f"{name}_ppc.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["curve", "trial", "data", "sim_mean", "sim_lo", "sim_hi"])
        for label, curve in data_curves.items():
            m, lo, hi = ppc[label]
            for i in range(curve.shape[0]):
                w.writerow([label, i + 1, f"{float(curve[i]):.4g}", f"{float(m[i]):.4g}",
                            f"{float(lo[i]):.4g}", f"{float(hi[i]):.4g}"])
    figures = _plots(idata, name, folder, ppc, data_curves)
    means = {n: der["values"][n].mean(0).tolist() for n in names}
    summary = {"model": name, "method": post.method, "seconds": post.seconds,
               "settings": post.settings, "diagnostics": diag,
               "loo": {lvl: {k: v for k, v in tab.items()
                             if k not in ("k", "pointwise_elpd")} for lvl, tab in loo.items()},
               "subject_elpd": loo["subject"]["pointwise_elpd"].tolist(),
               "posterior_means": means, "figures": figures}
    (folder / f"{name}_diagnostics.json").write_text(json.dumps(summary, indent=1))
    return {"summary": summary, "idata": idata, "der": der}


def write_comparison(folder: Path, fits: dict, laplace: dict | None = None) -> dict:
    """compare.csv (az.compare by PSIS-LOO), model_selection.json (groupBMC from the per-subject
    elpd, and from ``laplace`` {model: (S,) EM Laplace evidence} if given); the verdict."""
    out = {}
    if len(fits) > 1:
        table = compare_table({n: f["idata"] for n, f in fits.items()})
        table.to_csv(folder / "compare.csv")
        out["loo_best"] = str(table.index[0])
        out["compare"] = json.loads(table.to_json(orient="index"))
        sources = {"subject elpd (PSIS-LOO)": {n: f["summary"]["subject_elpd"]
                                               for n, f in fits.items()}}
        if laplace:
            sources["EM Laplace evidence"] = laplace
        out["model_selection"] = {}
        for what, ev in sources.items():
            res = model_selection(ev)
            res["best"] = res["models"][int(np.argmax(res["pxp"]))]
            out["model_selection"][what] = res
        (folder / "model_selection.json").write_text(json.dumps(out["model_selection"],
                                                                indent=1))
        parts = [f"PSIS-LOO prefers {out['loo_best']}"]
        parts += [f"PXP ({what}) prefers {r['best']} ({max(r['pxp']):.3f}, BOR {r['bor']:.3g})"
                  for what, r in out["model_selection"].items()]
        out["verdict"] = "; ".join(parts)
    return out
