"""The comparison of choice-and-RT models on PST data as a command runs it (fitting/fit_rt.py,
and fitting/fit_choices.py on PST data with response times): every model fitted by
:func:`~zltorch.fit.inference.rt_compare.fit_model`, its posterior predictive summary, the
files of the result folder and the printed table. The table keeps the choice, RT and joint
log-likelihoods in separate columns, so that a joint LL never stands beside a choice-only one:
a model on choices only (rw) has its RT and joint columns empty.

Files: table.csv and table.json (per model: choice, RT and joint log-likelihood, summed BIC,
iBIC, held-out choice and joint log-likelihood, group values, the fits' diagnostics),
values.csv (each subject's ML values), ppc.json (accuracy and RT quantiles by pair and trial
bin, data and each model's simulations), accuracy.png and qp.png (the quantile-probability
plot).
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from ...outputs import staged
from ..data.choices import ChoiceData
from ..data.pst import PST_PAIRS
from .rt_compare import BIN_EDGES, ModelReport, data_summary, fit_model, ppc_summary

__all__ = ["RTRun", "compare_rt_models", "write_rt_results", "format_rt_table", "rt_command"]


@dataclass(frozen=True)
class RTRun:
    """The settings of a comparison: ML ``starts`` per subject (``zl_starts`` for zl_rt, whose
    starts are a grid of clocks; ``pool`` donors of the pooled starts, rt_compare.fit_ml_pooled),
    ``samples`` prior samples of the iBIC, ``ppc_reps`` simulations per subject, ``seed``."""

    starts: int = 3
    zl_starts: int = 9
    pool: int = 8
    samples: int = 500
    ppc_reps: int = 20
    seed: int = 0


def compare_rt_models(models, data: ChoiceData, run: RTRun = RTRun(), progress: bool = True
                      ) -> tuple[list[ModelReport], dict, dict]:
    """(reports, {model: its PPC summary}, the data's summary) of every model on ``data``."""
    from tqdm import tqdm

    reports, ppc = [], {}
    for m in tqdm(models, desc="models", unit="model", disable=not progress):
        starts = run.zl_starts if m.name == "zl_rt" else run.starts
        rep = fit_model(m, data, n_starts=starts, seed=run.seed, n_samples=run.samples,
                        pool=run.pool)
        reports.append(rep)
        ppc[m.name] = ppc_summary(m, rep.values, data, run.ppc_reps, run.seed)
    return reports, ppc, data_summary(data)


def write_rt_results(folder: Path, data_path: str, data: ChoiceData, run: RTRun,
                     results: tuple) -> None:
    """The files of the module docstring into ``folder``; results: compare_rt_models'."""
    reports, ppc, data_sum = results
    folder = Path(folder)
    rows = [r.row() for r in reports]
    with open(folder / "table.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (folder / "table.json").write_text(json.dumps(
        {"data": str(data_path), **asdict(run), "ibic_samples": run.samples,
         "models": [dict(r.row(), group_values=r.group_values, n_flags=r.n_flags, **r.extra)
                    for r in reports]}, indent=1))
    with open(folder / "values.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["model", "subject", "parameter", "value"])
        for r in reports:
            for n, v in r.values.items():
                w.writerows([r.model, s, n, f"{float(x):.6g}"] for s, x in zip(data.subjects, v))
    (folder / "ppc.json").write_text(json.dumps({"data": data_sum, "models": ppc}))
    _plots(folder, data_sum, ppc)


def format_rt_table(reports: list[ModelReport]) -> str:
    """The printed table: one row per model, '-' in the columns a model does not have."""
    lines = [f"{'model':8s} {'k':>2s} {'choice LL':>10s} {'RT LL':>9s} {'joint LL':>9s} "
             f"{'BIC':>9s} {'iBIC':>9s} {'held-out choice':>15s} {'held-out joint':>14s}"]
    for r in (rep.row() for rep in reports):
        cells = [f"{r[c]:>9.1f}" if r[c] is not None else f"{'-':>9s}"
                 for c in ("choice_ll", "rt_ll", "joint_ll", "bic", "ibic")]
        hj = (f"{r['heldout_joint_ll']:>14.1f}" if r["heldout_joint_ll"] is not None
              else f"{'-':>14s}")
        lines.append(f"{r['model']:8s} {r['k']:>2d} {' '.join(cells)} "
                     f"{r['heldout_choice_ll']:>15.1f} {hj}")
    lines.append("(rw's BIC and iBIC are on the choices only: compare it with the RT models by "
                 "the choice columns)" if any(r.rt_ll is None for r in reports) else "")
    return "\n".join(x for x in lines if x)


def rt_command(prog: str, data_path: str, data: ChoiceData, models, run: RTRun, out: str
               ) -> int:
    """A command's whole run (checked models and data in): the header line, the fits, the
    result folder ``out`` (staged, with its manifest), the table; returns 0."""
    no_rt = [s for s, n in zip(data.subjects, data.has_rt.sum(1).tolist()) if n == 0]
    print(f"{data_path}: task {data.task}, {data.n_subjects} subjects, "
          f"{int(data.n_trials.sum())} trials ({int(data.has_rt.sum())} with an RT); models "
          f"{', '.join(m.name for m in models)}"
          + (f"; no RT at all for {no_rt}: their choices only" if no_rt else ""))
    with staged(out, prog, inputs=[data_path]) as tmp:
        results = compare_rt_models(models, data, run)
        write_rt_results(tmp, data_path, data, run, results)
    print(format_rt_table(results[0]))
    print(f"wrote {out}")
    return 0


def _plots(out: Path, data_sum: dict, ppc: dict) -> None:
    """accuracy.png and qp.png (the quantile-probability plot) in ``out``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nb = len(BIN_EDGES) - 1
    labels = [f"{BIN_EDGES[b] + 1}-{BIN_EDGES[b + 1] if b < nb - 1 else 'end'}"
              for b in range(nb)]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
    for c, ax in enumerate(axes):
        ax.plot(range(nb), data_sum["accuracy"][c], "ko-", label="data", lw=2)
        for name, summ in ppc.items():
            ax.plot(range(nb), summ["accuracy"][c], "--", marker=".", label=name)
        ax.set_title(f"pair {PST_PAIRS[c]}")
        ax.set_xticks(range(nb), labels)
        ax.set_xlabel("trials")
    axes[0].set_ylabel("P(better option)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "accuracy.png", dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(nb, 3, figsize=(12, 3 * nb), sharex=True, sharey=True)
    for b in range(nb):
        for c in range(3):
            ax = axes[b, c]
            for summ, style, name in [(data_sum, "ko", "data")] + [
                    (s, "x", n) for n, s in ppc.items() if n != "rw"]:
                acc = summ["accuracy"][c][b]
                xs = [acc] * 5 + [1 - acc] * 5
                ys = summ["q_correct"][c][b] + summ["q_error"][c][b]
                ax.plot(xs, ys, style, ms=4, label=name)
            ax.set_title(f"{PST_PAIRS[c]}, trials {labels[b]}", fontsize=9)
            if c == 0:
                ax.set_ylabel("RT quantile (s)")
            if b == nb - 1:
                ax.set_xlabel("response proportion (right: better option)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "qp.png", dpi=100)
    plt.close(fig)


