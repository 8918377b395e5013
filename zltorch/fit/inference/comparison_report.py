"""fit_choices.py's report: its files (fit_choices.csv, models.csv, fit_choices.json, ppc.csv,
comparison.png, ppc.png; the script's docstring says what each holds), the warning lines of each
model's fits and the printed table with its verdict line.

Every model is read the same way, from its :class:`~zltorch.fit.inference.comparison.ScoredModel`
(the individual fits and, with --hierarchical, the EM fits, each on all trials and on the
training trials)."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch

from ..data.choices import ChoiceData
from .caveats import bound_names, decisive_trial, too_few_subjects
from .comparison import ScoredModel
from .ml import format_hessian_flags

__all__ = ["Comparison", "print_warnings", "write_report", "print_table"]


@dataclass
class Comparison:
    """What fit_choices.py compared: ``data`` (read from ``data_path``), the held-out ``test``
    (S, T) mask, the models {name: ChoiceModel} and their fits {name: ScoredModel}, and the
    settings recorded in fit_choices.json (``hierarchical`` among them)."""

    data_path: str
    data: ChoiceData
    test: torch.Tensor
    models: dict
    scored: dict[str, ScoredModel]
    settings: dict

    @property
    def hierarchical(self) -> bool:
        return bool(self.settings["hierarchical"])


def _warn(what, lines):
    """A non-positive-definite Hessian is a warning (one line per subject), not an error."""
    for line in lines.splitlines():
        print(f"warning: {what}: {line}", flush=True)


def print_warnings(name: str, model, data: ChoiceData, scored: ScoredModel) -> None:
    """The warning lines of one model's fits: Hessians not positive definite, the EM fit's
    summary, training fits at a bound of a held-out score, subjects whose held-out LL one trial
    decides (zltorch.fit.inference.caveats)."""
    _warn(f"{name} (individual fit)", format_hessian_flags(scored.individual.full.flags))
    if scored.group is not None:
        print(f"  EM: {scored.group.full.summary()}")
        _warn(f"{name} (EM MAP)", format_hessian_flags(scored.group.full.flags))
    for subject, names in zip(data.subjects, _bound_names(scored, model)):
        if names:
            print(f"warning: {name} (held-out): subject {subject!r}: the training fit has "
                  f"{names} at a bound of its range", flush=True)
    for fit, what in ((scored.individual, "held-out"), (scored.group, "EM held-out")):
        if fit is None:
            continue
        for c in fit.caveats:
            if c.dominated:
                print(f"warning: {c.message(f'{name} ({what})')}", flush=True)


def _bound_names(scored: ScoredModel, model) -> list[str]:
    """Per subject, the parameters at a bound in the training fit (the one that scores the
    held-out trials)."""
    return bound_names(scored.individual.train.at_bound, model.names)


def _caveat_columns(prefix, caveat):
    """The CSV columns of one subject's held-out caveat (zltorch.fit.inference.caveats)."""
    return {f"{prefix}_worst_trial": caveat.trial, f"{prefix}_worst_logp": caveat.logp,
            f"{prefix}_worst_share": caveat.share, f"{prefix}_dominated": caveat.dominated}


def _verdict_warnings(c: Comparison) -> dict:
    """{criterion: warning} where a verdict may mislead: one held-out trial decides it, or a
    group fit has fewer subjects than a model's parameters + 1."""
    names, data = list(c.models), c.data
    out = {}
    pairs = [("heldout_loglik", "individual")] + ([("em_heldout_loglik", "group")]
                                                   if c.hierarchical else [])
    for key, which in pairs:
        d = decisive_trial({n: getattr(c.scored[n], which).heldout_lp for n in names}, c.test,
                           data.mask, data.subjects)
        if d is not None:
            out[key] = d.message("held-out LL")
    few = too_few_subjects(data.n_subjects, {n: c.models[n].k for n in names})
    if c.hierarchical and few is not None:
        out["ibic"] = few
    return out


def write_report(tmp: Path, c: Comparison, ppc: dict, data_curves: dict) -> dict:
    """Every file into the folder ``tmp``; returns the summary (fit_choices.json)."""
    _write_csv(tmp / "fit_choices.csv", _subject_rows(c))
    summary, model_rows = _summary(c)
    with open(tmp / "models.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(model_rows[0]))
        w.writeheader()
        w.writerows(model_rows)
    with open(tmp / "fit_choices.json", "w") as f:
        json.dump(summary, f, indent=2)
    names = list(c.models)
    with open(tmp / "ppc.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["model", "curve", "trial", "value", "lo", "hi"])
        for label, curve in data_curves.items():
            for t, v in enumerate(curve.tolist()):
                w.writerow(["data", label, t + 1, v, "", ""])
        for name, res in ppc.items():
            for label, (m, lo, hi) in res.items():
                for t in range(m.numel()):
                    w.writerow([name, label, t + 1, float(m[t]), float(lo[t]), float(hi[t])])
    _plot_comparison(summary, names, c, tmp / "comparison.png")
    _plot_ppc(ppc, data_curves, names, summary, tmp / "ppc.png")
    return summary


def _write_csv(path: Path, rows: list[dict]) -> None:
    fields = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows)


def _subject_rows(c: Comparison) -> list[dict]:
    """fit_choices.csv: one row per subject x model."""
    data, test = c.data, c.test
    rows = []
    for name, model in c.models.items():
        ind = c.scored[name].individual
        full, grp = ind.full, c.scored[name].group
        at_bound = full.at_bound.any(dim=1)
        held_bound = _bound_names(c.scored[name], model)
        for s in range(data.n_subjects):
            r = {"subject": data.subjects[s], "model": name, "n_trials": int(data.n_trials[s]),
                 "n_heldout": int(test[s].sum()), "loglik": float(full.loglik[s]),
                 "aic": float(full.aic[s]), "bic": float(full.bic[s]),
                 "heldout_loglik": float(ind.heldout[s]), "at_bound": bool(at_bound[s]),
                 "heldout_at_bound": bool(held_bound[s]),
                 "heldout_bound_params": held_bound[s],
                 **_caveat_columns("heldout", ind.caveats[s])}
            for p in model.names:
                r[p] = float(full.values[p][s])
                r[f"{p}_se"] = float(full.se[p][s])
            if grp is not None:
                em = grp.full
                r["em_loglik"] = float(em.loglik[s])
                r["em_log_evidence"] = float(em.log_evidence[s])
                r["em_heldout_loglik"] = float(grp.heldout[s])
                r.update(_caveat_columns("em_heldout", grp.caveats[s]))
                for p in model.names:
                    r[f"em_{p}"] = float(em.values[p][s])
                    r[f"em_{p}_se"] = float(em.se[p][s])
            rows.append(r)
    return rows


def _summary(c: Comparison) -> tuple[dict, list[dict]]:
    """(fit_choices.json, the rows of models.csv)."""
    data, test, models = c.data, c.test, c.models
    names = list(models)
    # best model per subject by BIC
    bic = torch.stack([c.scored[n].individual.full.bic.to(torch.float64) for n in names])  # (M, S)
    best = bic.argmin(0)
    n_trials = int(data.n_trials.sum())
    n_held = int(test.sum())
    summary = {"data": str(c.data_path), "task": data.task, "responses": data.n_responses,
               "cues": data.n_cues, "subjects": data.n_subjects,
               "subject_ids": list(data.subjects), "trials": n_trials, "heldout_trials": n_held}
    model_rows = []
    for i, name in enumerate(names):
        ind, grp = c.scored[name].individual, c.scored[name].group
        full = ind.full
        held_bound = _bound_names(c.scored[name], models[name])
        entry = {"k": models[name].k, "params": list(models[name].names),
                 "loglik": float(full.loglik.sum()), "aic": float(full.aic.sum()),
                 "bic": float(full.bic.sum()), "heldout_loglik": float(ind.heldout.sum()),
                 "seconds": ind.seconds,
                 "subjects_at_bound": int(full.at_bound.any(dim=1).sum()),
                 "heldout_subjects_at_bound": [sub for sub, b in zip(data.subjects, held_bound)
                                               if b],
                 "heldout_dominated": [cv.to_dict() for cv in ind.caveats if cv.dominated],
                 "hessian_flags": [f.message() for f in full.flags],
                 "n_subjects_best_bic": int((best == i).sum())}
        if grp is not None:
            em = grp.full
            entry["ibic"] = em.ibic
            entry["em"] = {
                "ibic": em.ibic, "ibic_laplace": em.ibic_laplace, "k_group": em.k_group,
                "cov_type": em.cov_type, "mean_theta": em.mean.tolist(),
                "cov_theta": em.cov.tolist(),
                "group_values": {p: float(v) for p, v in em.group_values.items()},
                "loglik": float(em.loglik.sum()), "log_evidence": float(em.log_evidence.sum()),
                "heldout_loglik": float(grp.heldout.sum()),
                "heldout_dominated": [cv.to_dict() for cv in grp.caveats if cv.dominated],
                "n_iter": em.n_iter, "converged": em.converged, "stopped": em.stopped,
                "history": em.history,
                "seconds": grp.seconds,
                "hessian_flags": [f.message() for f in em.flags]}
        summary[name] = entry
        model_rows.append({"model": name, **{k: entry[k] for k in (
            "k", "loglik", "aic", "bic", "heldout_loglik", "seconds")},
            "ibic": entry.get("ibic", math.nan),
            "em_heldout_loglik": (entry["em"]["heldout_loglik"] if c.hierarchical
                                  else math.nan),
            "n_subjects_best_bic": entry["n_subjects_best_bic"]})
    summary["models"] = names
    summary["chance"] = {"loglik": n_trials * math.log(1.0 / data.n_responses),
                         "heldout_loglik": n_held * math.log(1.0 / data.n_responses)}
    summary["verdict"] = _verdict(summary, names, c.hierarchical)
    summary["verdict"]["warnings"] = _verdict_warnings(c)
    summary["settings"] = c.settings
    return summary, model_rows


def _verdict(summary, names, hierarchical):
    bic = min(names, key=lambda n: summary[n]["bic"])
    held = max(names, key=lambda n: summary[n]["heldout_loglik"])
    v = {"bic": bic, "heldout_loglik": held}
    if hierarchical:
        v["ibic"] = min(names, key=lambda n: summary[n]["ibic"])
        v["em_heldout_loglik"] = max(names, key=lambda n: summary[n]["em"]["heldout_loglik"])
    return v


def print_table(summary: dict) -> None:
    """The table of every model's totals, chance, and the verdict line."""
    print(f"\n{'model':<11} {'k':>2} {'LL':>9} {'AIC':>9} {'BIC':>9} {'held-out LL':>11} "
          f"{'iBIC':>9} {'EM held-out':>11} {'best BIC':>8} {'s':>6}")
    for n in summary["models"]:
        e = summary[n]
        ibic = f"{e['ibic']:9.1f}" if "ibic" in e else f"{'-':>9}"
        em_held = f"{e['em']['heldout_loglik']:11.1f}" if "em" in e else f"{'-':>11}"
        secs = e["seconds"] + (e["em"]["seconds"] if "em" in e else 0.0)
        print(f"{n:<11} {e['k']:>2} {e['loglik']:9.1f} {e['aic']:9.1f} {e['bic']:9.1f} "
              f"{e['heldout_loglik']:11.1f} {ibic} {em_held} {e['n_subjects_best_bic']:>5}/"
              f"{summary['subjects']:<2} {secs:6.1f}")
    c = summary["chance"]
    print(f"{'chance':<11} {0:>2} {c['loglik']:9.1f} {'':>9} {'':>9} {c['heldout_loglik']:11.1f}")
    v = summary["verdict"]
    warn = {k: f" (warning: {w})" for k, w in v["warnings"].items()}
    line = (f"verdict: BIC prefers {v['bic']}; held-out LL prefers {v['heldout_loglik']}"
            f"{warn.get('heldout_loglik', '')}")
    if "ibic" in v:
        line += (f"; iBIC prefers {v['ibic']}{warn.get('ibic', '')}; held-out LL of the EM (MAP) "
                 f"fits prefers {v['em_heldout_loglik']}{warn.get('em_heldout_loglik', '')}")
    print(line + ".")


def _plot_comparison(summary, names, c: Comparison, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    hierarchical, data = c.hierarchical, c.data
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    x = np.arange(len(names))
    bic = [summary[n]["bic"] for n in names]
    axes[0].bar(x - 0.2 if hierarchical else x, bic, 0.4 if hierarchical else 0.6, label="BIC")
    if hierarchical:
        axes[0].bar(x + 0.2, [summary[n]["ibic"] for n in names], 0.4, label="iBIC")
        axes[0].legend(fontsize=8)
    lo = min(bic + ([summary[n]["ibic"] for n in names] if hierarchical else []))
    hi = max(bic + ([summary[n]["ibic"] for n in names] if hierarchical else []))
    axes[0].set_ylim(lo - 0.1 * (hi - lo + 1), hi + 0.1 * (hi - lo + 1))
    axes[0].set_xticks(x, names)
    axes[0].set_ylabel("total (lower is better)")
    axes[0].set_title("BIC" + (" and iBIC" if hierarchical else ""))
    chance = summary["chance"]["heldout_loglik"]
    held = [summary[n]["heldout_loglik"] - chance for n in names]
    if hierarchical:
        axes[1].bar(x - 0.2, held, 0.4, color="tab:green", label="individual ML fit")
        axes[1].bar(x + 0.2, [summary[n]["em"]["heldout_loglik"] - chance for n in names], 0.4,
                    color="tab:olive", label="EM (MAP) fit")
        axes[1].legend(fontsize=8)
    else:
        axes[1].bar(x, held, 0.6, color="tab:green")
    axes[1].axhline(0, color="k", lw=0.8)
    axes[1].set_xticks(x, names)
    axes[1].set_ylabel("held-out LL - chance (higher is better)")
    axes[1].set_title(f"held-out LL above chance ({summary['heldout_trials']} trials, "
                      f"chance {chance:.1f})")
    ref = "rw" if "rw" in names else names[0]
    S = data.n_subjects
    xs = np.arange(S)
    others = [n for n in names if n != ref]
    w = 0.8 / max(1, len(others))
    for j, n in enumerate(others):
        d = (c.scored[n].individual.full.bic - c.scored[ref].individual.full.bic).numpy()
        axes[2].bar(xs - 0.4 + w * (j + 0.5), d, w, label=n)
    axes[2].axhline(0, color="k", lw=0.8)
    axes[2].set_xticks(xs, data.subjects, rotation=90, fontsize=7)
    axes[2].set_ylabel(f"BIC(model) - BIC({ref})  (< 0 favours the model)")
    axes[2].set_title(f"per-subject BIC difference to {ref}")
    if others:
        axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_ppc(ppc, data_curves, names, summary, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), squeeze=False,
                             sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, name in zip(axes[0], names):
        for j, (label, dc) in enumerate(data_curves.items()):
            col = colors[j % len(colors)]
            m, lo, hi = (c.numpy() for c in ppc[name][label])
            t = np.arange(1, m.size + 1)
            ax.fill_between(t, lo, hi, color=col, alpha=0.2, lw=0)
            ax.plot(t, m, color=col, lw=1.5, label=f"sim {label}")
            ax.plot(np.arange(1, dc.numel() + 1), dc.numpy(), color=col, lw=1.0, ls="--",
                    marker=".", ms=2, label=f"data {label}")
        ax.set_title(f"{name} (BIC {summary[name]['bic']:.0f})")
        ax.set_xlabel("trial" if summary["task"] != "gng" else "presentation of the cue")
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel("proportion (moving average)")
    axes[0][0].legend(fontsize=6, loc="lower right")
    fig.suptitle(f"posterior predictive check: {summary['settings']['ppc_values']} values, "
                 f"{summary['settings']['ppc_sims']} simulations per subject (band: 95% of "
                 f"simulated groups)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

