"""The report of a tune.py study: best_params.json, trials.csv and three figures.

:func:`write_outputs` writes into one folder ``best_params.json`` (the summary), ``trials.csv``
(:func:`write_trials_csv`), ``fit_vs_reference.png`` (the best set's curve against the reference),
``optuna_history.png`` and ``optuna_importance.png`` (a placeholder figure saying why when Optuna
cannot draw one), and for a fit ``fit_vs_reference.csv`` (the two curves; :func:`write_fit_csv`,
whose R² the summary records).
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path
from typing import Any, Optional

import numpy as np

from zltorch.params import ZLParams
from zltorch.studies.storage import redact

from .objectives import Reference

__all__ = ["write_outputs", "write_trials_csv"]


def _completed(study):
    from optuna.trial import TrialState
    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def write_outputs(study, cfg, ref: Optional[Reference], out: Path,
                  rescored: Optional[tuple[np.ndarray, int]] = None) -> dict:
    """Write best_params.json, fit_vs_reference.png, optuna_history.png, optuna_importance.png and
    trials.csv into ``out``; return the summary dict (also the JSON's content). ``rescored``:
    (the best set's curve, its repetitions) simulated again on a fresh seed
    (:func:`~zltorch.fit.objectives.rescored_curve`): the curve that fit_vs_reference.csv, the
    figure and the R² judge the fit by."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    done = _completed(study)
    choice_task = cfg.design is not None
    summary: dict[str, Any] = {
        "study_name": study.study_name, "storage": redact(cfg.storage_url()),
        "objective": cfg.objective, "direction": cfg.direction,
        "value_meaning": ("negative binomial log-likelihood of the reference (lower is better)"
                          if cfg.objective == "fit" else
                          f"proportion of the last {min(cfg.last, cfg.trials)} trials with no "
                          f"collision x min(1, forward fraction / {cfg.min_forward})"),
        "reference": str(cfg.reference) if cfg.reference else None,
        "task": cfg.task,
        "arena": None if choice_task else cfg.arena, "trials": cfg.trials, "moves": cfg.moves,
        "reps": cfg.reps,
        "n_trials": len(study.trials), "n_complete": len(done),
        "n_pruned": sum(t.state.name == "PRUNED" for t in study.trials),
        "n_failed": sum(t.state.name == "FAIL" for t in study.trials),
        "space": {d.name: {"low": d.low, "high": d.high, "log": d.log} for d in cfg.space},
    }
    best = None
    if done:
        best = study.best_trial
        values = cfg.space.values_from_trial_params(best.params)
        summary.update({
            "best_value": best.value, "best_trial": best.number,
            "best_searched": dict(best.params), "best_values": values,
            "best_p_last": best.user_attrs.get("p_last"),
            "best_forward_fraction": best.user_attrs.get("forward_fraction"),
            "best_worker": best.user_attrs.get("worker"),
            "params": cfg.space.params_for(values, cfg.base_params).to_dict(),
        })
        if choice_task:
            summary["design"] = dataclasses.asdict(cfg.design)
            summary["choice_rule"] = cfg.space.extra_values(values)
        if choice_task:
            summary["table3_values"] = {d.field: float(d.default if d.field in cfg.space.extra
                                                       else getattr(ZLParams(), d.field))
                                        for d in cfg.space}
        elif cfg.objective == "fit":
            table3 = cfg.space.params_for({d.field: getattr(ZLParams(), d.field)
                                           for d in cfg.space},
                                          cfg.base_params)
            summary["table3_values"] = {d.field: getattr(table3, d.field) for d in cfg.space}
        if choice_task:
            from .choice_scoring import compare_to_generating
            gen = compare_to_generating(cfg, ref, values, best.value)
            if gen is not None:
                summary["generating"] = gen
        elif cfg.objective == "fit" and "zl_params" in ref.meta:   # make_reference.py's set
            from .choice_scoring import generating_distance
            summary["generating"] = generating_distance(
                cfg, json.loads(ref.meta["zl_params"]), values, best.value,
                f"{ref.path} ('# zl_params:' line)")
    else:
        summary.update({"best_value": None, "params": None,
                        "note": "no completed trial yet: nothing to report as best"})
    (out / "best_params.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")

    # trials table
    write_trials_csv(study, out / "trials.csv")

    # fitted vs reference
    if best is not None and "curve" in best.user_attrs and ref is not None:
        in_study = np.asarray(best.user_attrs["curve"])
        summary["r2_best_vs_reference"] = write_fit_csv(
            ref, in_study if rescored is None else rescored[0], in_study,
            out / "fit_vs_reference.csv")
        summary["r2_curve"] = (f"the best set simulated again, {rescored[1]} repetitions on a "
                               f"fresh seed" if rescored is not None else
                               f"the best set's curve in the study ({best.user_attrs.get('reps')} "
                               f"repetitions)")
    fig, ax = plt.subplots(figsize=(7, 4))
    if best is not None and "curve" in best.user_attrs:
        curve = np.asarray(best.user_attrs["curve"])
        ax.plot(np.arange(curve.size), curve, "-o", ms=3, alpha=0.5 if rescored else 1.0,
                label=f"best (trial {best.number}, {best.user_attrs.get('reps')} reps)")
        if rescored is not None:
            ax.plot(np.arange(rescored[0].size), rescored[0], "-", lw=2, color="tab:red",
                    label=f"best, simulated again ({rescored[1]} reps; R² "
                          f"{summary['r2_best_vs_reference']:.2f})")
    if ref is not None:
        p, n, z = ref.proportion, ref.n, 1.96
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)            # Wilson score interval
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        yerr = np.clip([p - (centre - half), centre + half - p], 0, None)   # rounding at 0, 1
        ax.errorbar(ref.trials, p, yerr=yerr, fmt="s", ms=3,
                    color="k", alpha=0.6,
                    label=f"reference {'' if choice_task else Path(ref.path).name + ' '}"
                          f"(n={int(n.max())}, 95% Wilson)")
    gng = choice_task and cfg.design.task == "gng"
    if gng:   # the cue-major presentation layout of zltorch.fit.data.success
        per_cue = cfg.design.trials // 4
        for c in range(1, 4):
            ax.axvline(c * per_cue - 0.5, color="0.7", lw=0.8)
        ax.set_xlabel(f"presentation of cue 1 | 2 | 3 | 4 ({per_cue} each; hBayesDM's order: "
                      f"go-to-win, no-go-to-win, go-to-avoid, no-go-to-avoid)", fontsize=8)
    else:
        ax.set_xlabel("trial")
    ax.set_ylabel("proportion taking the cue's correct action" if gng
                  else "proportion choosing the best arm" if choice_task
                  else "proportion with no collision")
    ax.set_ylim(-0.02, 1.02)
    ttl = ("fit: best simulated curve vs reference" if cfg.objective == "fit"
           else "performance: curve of the best parameter set")
    if best is not None:
        ttl += f"  (value {best.value:.4g})"
    ax.set_title(ttl, fontsize=10)
    ax.legend(fontsize=8, **({"loc": "lower right"} if choice_task else {}))
    if best is None:
        ax.text(0.5, 0.5, "no completed trial yet", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(out / "fit_vs_reference.png", dpi=110)
    plt.close(fig)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        _optuna_plot(lambda: optuna.visualization.matplotlib.plot_optimization_history(study),
                     out / "optuna_history.png", "optimisation history",
                     None if done else "no completed trial yet")
        why = _importance_unavailable(done, cfg.space)
        _optuna_plot(lambda: optuna.visualization.matplotlib.plot_param_importances(study),
                     out / "optuna_importance.png", "parameter importance", why)
        summary["importance_note"] = why
        if why is None:
            try:
                summary["importance"] = {k: round(float(v), 4) for k, v in
                                         optuna.importance.get_param_importances(study).items()}
            except Exception as e:
                summary["importance_note"] = f"importance failed: {e}"
    (out / "best_params.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return summary


def write_fit_csv(ref: Reference, curve: np.ndarray, in_study: np.ndarray, path: Path) -> float:
    """fit_vs_reference.csv (trial, reference, best_fit, best_in_study: the reference's
    proportions, the best set's curve ``curve`` and its curve in the study, on the reference's
    trials); returns R² of ``curve`` against the reference on those trials,
    1 - Σ(ref - fit)² / Σ(ref - mean ref)² (NaN for a flat reference)."""
    ref_p, fit = np.asarray(ref.proportion, dtype=float), curve[ref.trials].astype(float)
    ss_tot = float(((ref_p - ref_p.mean()) ** 2).sum())
    r2 = 1.0 - float(((ref_p - fit) ** 2).sum()) / ss_tot if ss_tot > 0 else float("nan")
    with open(path, "w") as f:
        f.write("trial,reference,best_fit,best_in_study\n")
        f.writelines(f"{int(t)},{float(p)!r},{float(b)!r},{float(s)!r}\n"
                     for t, p, b, s in zip(ref.trials, ref_p, fit, in_study[ref.trials]))
    return r2


def write_trials_csv(study, path: Path) -> None:
    """``study.trials_dataframe()`` as CSV; without pandas, the same columns written by hand
    (number, value, datetime_start, datetime_complete, duration, params_*, user_attrs_*, state;
    list-valued user attributes such as the curve as JSON)."""
    try:
        import pandas  # noqa: F401
        study.trials_dataframe().to_csv(path, index=False)
        return
    except ImportError:
        pass
    import csv
    trials = study.get_trials(deepcopy=False)
    pnames = list(dict.fromkeys(k for t in trials for k in t.params))
    unames = sorted({k for t in trials for k in t.user_attrs})
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["number", "value", "datetime_start", "datetime_complete", "duration"]
                   + [f"params_{n}" for n in pnames] + [f"user_attrs_{n}" for n in unames]
                   + ["state"])
        for t in trials:
            dur = (t.datetime_complete - t.datetime_start
                   if t.datetime_complete and t.datetime_start else None)
            ua = [json.dumps(t.user_attrs[n]) if isinstance(t.user_attrs.get(n), (list, dict))
                  else t.user_attrs.get(n, "") for n in unames]
            w.writerow([t.number, "" if t.value is None else repr(t.value),
                        t.datetime_start or "", t.datetime_complete or "", dur or ""]
                       + [t.params.get(n, "") for n in pnames] + ua + [t.state.name])


def _importance_unavailable(done, space) -> Optional[str]:
    if len(done) < 2:
        return f"parameter importance needs >= 2 completed trials (have {len(done)})"
    if len({t.value for t in done}) < 2:
        return "parameter importance needs completed trials with different values (all equal)"
    if len(space) < 2:
        return None
    return None


def _optuna_plot(make, path: Path, title: str, unavailable: Optional[str]) -> None:
    import matplotlib.pyplot as plt
    if unavailable is None:
        try:
            ax = make()
            fig = ax.figure if hasattr(ax, "figure") else plt.gcf()
            fig.set_size_inches(7, 4.5)
            fig.tight_layout()
            fig.savefig(path, dpi=110)
            plt.close(fig)
            return
        except Exception as e:
            unavailable = f"{title} failed: {type(e).__name__}: {e}"
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.axis("off")
    ax.text(0.5, 0.5, f"{title}\n\n{unavailable}", ha="center", va="center", wrap=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
