"""The avoidance experiment's figures (Figs. 6-10 of Gutnisky & Zanutto 2004) and printed
table, as experiments/avoid.py draws and prints them from a run's result and summary.

The route figures take a third to a half of the report's time and Fig. 9 a quarter, so
:func:`start_in_child` draws each in a forked child while the parent computes the statistics and
draws Fig. 10."""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import stats
from .report import travelled

__all__ = ["ROUTE_FIGS", "FigureSpec", "plot_fig9", "plot_fig10", "route_file", "plot_routes",
           "start_in_child", "finish_children", "print_table"]

ROUTE_FIGS = {"q32": "fig6_route_q32.png", "q4": "fig7_route_q4.png", "zl": "fig8_route_zl.png"}


@dataclass(frozen=True)
class FigureSpec:
    """How the figures read a run: the agents' labels, trials per mark of Fig. 9 (``bin``), the
    cells of a travelling trial, the arena's kind ("raycast" or "grid")."""

    labels: dict = field(default_factory=dict)
    bin: int = 5
    travel_cells: int = 10
    arena: str = "raycast"

    def label(self, name: str) -> str:
        return self.labels.get(name, name)


def plot_fig9(result, spec: FigureSpec, path: Path) -> None:
    """Fig. 9: the proportion of repetitions with no collision (and travelling), the forward
    fraction and the cells covered, per bin of trials."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for n in result.names:
        r = result.records[n]
        x, p = stats.bin_curve(r.success.double().mean(0).numpy(), spec.bin)
        _, pt = stats.bin_curve(travelled(r, spec.travel_cells).double().mean(0).numpy(), spec.bin)
        _, ff = stats.bin_curve(r.forward_fraction.mean(0).numpy(), spec.bin)
        _, cells = stats.bin_curve(r.cells.double().mean(0).numpy(), spec.bin)
        line, = axes[0].plot(x, p, "o-", ms=3, label=spec.label(n))
        axes[0].plot(x, pt, "--", color=line.get_color(), lw=1)
        axes[1].plot(x, ff, "o-", ms=3, color=line.get_color())
        axes[2].plot(x, cells, "o-", ms=3, color=line.get_color())
    axes[0].set_ylabel("proportion of repetitions with no collision")
    axes[0].set_title(f"Fig. 9: no collision (solid); and travelling >= {spec.travel_cells} cells "
                      "(dashed)",
                      fontsize=9)
    axes[1].set_ylabel("forward-move fraction")
    axes[1].set_title("forward moves / moves", fontsize=9)
    axes[2].set_ylabel("coverage cells visited per trial")
    axes[2].set_title("area covered (10 cm cells)" if spec.arena == "raycast" else "cells visited",
                      fontsize=9)
    for ax in axes:
        ax.set_xlabel(f"trial (mean of {spec.bin})")
        ax.axvline(29.5, color="0.7", lw=0.8, ls=":")
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].set_ylim(-0.02, 1.02)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{spec.arena} arena, "
                 f"{result.config.arena.name if hasattr(result.config.arena, 'name') else ''} — "
                 f"{result.config.reps} reps x {result.config.trials} trials x "
                 f"{result.config.moves} moves", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fig10(result, summary: dict, spec: FigureSpec, path: Path) -> None:
    """Fig. 10: the last trials per agent, the paper's pooled interval beside the one over
    repetitions."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    last = summary["last"]
    names = result.names
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    xs = np.arange(len(names))
    for j, (key, title) in enumerate((("tests", "no collision"),
                                      ("tests_travel",
                                       f"no collision and >= {spec.travel_cells} cells"))):
        ag = summary[key]["agents"]
        p = np.array([ag[n]["proportion"] for n in names])
        lo = np.array([ag[n]["wilson_ci"][0] for n in names])
        hi = np.array([ag[n]["wilson_ci"][1] for n in names])
        # per-repetition mean with a t-interval over repetitions (the honest unit)
        per = [result.records[n].success[:, -last:].double().mean(1).numpy() if key == "tests" else
               travelled(result.records[n], spec.travel_cells)[:, -last:].double().mean(1)
               .numpy()
               for n in names]
        se = np.array([v.std(ddof=1) / math.sqrt(len(v)) if len(v) > 1 else 0.0 for v in per])
        axes[j].bar(xs, p, color="0.8", edgecolor="0.3")
        axes[j].errorbar(xs - 0.1, p, yerr=[p - lo, hi - p], fmt="none", ecolor="k", capsize=4,
                         label="95 % Wilson (pooled trials, as the paper)")
        axes[j].errorbar(xs + 0.1, p, yerr=1.96 * se, fmt="none", ecolor="tab:red", capsize=4,
                         label="95 % over repetitions")
        for i, n in enumerate(names):
            ff = summary["agents"][n]["last_forward_fraction"]
            axes[j].text(xs[i], min(hi[i] + 0.03, 0.97), f"fwd {ff:.2f}", ha="center", fontsize=7)
        axes[j].set_xticks(xs, [spec.label(n) for n in names], rotation=15, fontsize=8)
        axes[j].set_ylim(0, 1.05)
        axes[j].set_ylabel(f"proportion, last {last} trials")
        axes[j].set_title(f"Fig. 10: {title}", fontsize=9)
        axes[j].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def route_file(name: str) -> str:
    """The route figure of agent ``name`` (Figs. 6-8 for q32, q4, zl)."""
    return ROUTE_FIGS.get(name, f"route_{name}.png")


def plot_routes(result, spec: FigureSpec, out: Path) -> list[str]:
    """Figs. 6-8: one recorded route per agent (a collision-free one where there is one)."""
    from zltorch.arena.draw import draw_arena
    written = []
    for n in result.names:
        route = result.routes.get(n)
        fname = route_file(n)
        if route is None:
            draw_arena(result.config.arena, [], out / fname,
                       title=f"{spec.label(n)}: no route recorded")
        else:
            tag = ("NO collision-free trial recorded: the longest one, which collided"
                   if route.collided else "a collision-free route")
            d = float(result.records[n].distance[route.repetition, route.trial])
            title = (f"{spec.label(n)}: {tag}\nrepetition {route.repetition}, trial "
                     f"{route.trial}, {route.moves} moves, "
                     f"{int(result.records[n].forward[route.repetition, route.trial])} forward, "
                     f"{int(result.records[n].cells[route.repetition, route.trial])} cells, "
                     f"distance {d:.0f}")
            draw_arena(result.config.arena, [route.poses], out / fname, title=title)
        written.append(fname)
    return written


def start_in_child(draw, *args):
    """Run ``draw(*args)`` (a figure drawn into the staging folder) in a forked child, while
    this process goes on with the statistics and the other figures: the same files, on a second
    core. Serially (returns None) where fork is not available or there is one CPU."""
    if "fork" not in multiprocessing.get_all_start_methods() or (os.cpu_count() or 1) < 2:
        draw(*args)
        return None
    child = multiprocessing.get_context("fork").Process(target=_draw_in_child, args=(draw, args),
                                                        name=f"avoid-{draw.__name__}")
    child.start()
    return child


def _draw_in_child(draw, args) -> None:
    """A child's body: Ctrl-C (which the terminal sends to the child too) ends it with status
    130 and no traceback; the parent prints the one line."""
    try:
        draw(*args)
    except KeyboardInterrupt:
        sys.exit(130)


def finish_children(children) -> None:
    """Wait for :func:`start_in_child`'s children; RuntimeError if one failed (its traceback is
    on stderr), so that no run without its figures counts as finished."""
    for child in children:
        if child is None:
            continue
        child.join()
        if child.exitcode != 0:
            raise RuntimeError(f"{child.name} failed (exit status {child.exitcode})")


def print_table(summary: dict, names: list[str]) -> None:
    """The last trials per agent, the tuned agents' files, the pairwise tests and the spin
    check of avoid.py's summary."""
    last = summary["last"]
    print(f"\nLast {last} trials, per agent (wall time {summary['wall_time_s']:.1f} s, "
          f"{summary['loop_moves']} loop moves)")
    head = f"{'agent':<14}{'P(no coll.)':>12}{'95% CI':>16}{'per-rep sd':>11}{'P(travel)':>10}" \
           f"{'fwd frac':>9}{'cells':>7}{'moves':>7}"
    print(head)
    print("-" * len(head))
    for n in names:
        a, t = summary["agents"][n], summary["tests"]["agents"][n]
        ci = "[%.3f, %.3f]" % tuple(t["wilson_ci"])
        print(f"{n:<14}{a['last_p_no_collision']:>12.3f}{ci:>16}"
              f"{t['per_rep_sd']:>11.3f}{a['last_p_travel_no_collision']:>10.3f}"
              f"{a['last_forward_fraction']:>9.2f}{a['last_mean_cells']:>7.1f}"
              f"{a['last_mean_moves']:>7.1f}")
    tuned = [n for n in names if "paramfile" in summary["agents"][n]]
    for n in tuned:
        a = summary["agents"][n]
        where = a["tuned_in"] or "no stated arena"
        if a["tuned_in"] not in (None, a["run_arena"]):
            where += f", run here in {a['run_arena']} (--allow-other-arena)"
        print(f"  {n}: {a['label']}, from {a['paramfile']['file']}, tuned in {where}")
    w = max([18] + [len(pr["a"] + pr["b"]) + 6 for pr in summary["tests"]["pairs"]])
    print(f"\nPairwise tests on the last {last} trials (no collision | travelling)")
    print(f"{'pair':<{w}}{'chi2 p (pooled)':>16}{'MW p (per rep)':>16}{'perm p':>9}   "
          f"{'chi2 p':>9}{'MW p':>9}")
    for pr, pt in zip(summary["tests"]["pairs"], summary["tests_travel"]["pairs"]):
        rep, rep_t = pr["per_repetition"], pt["per_repetition"]
        print(f"{pr['a'] + ' vs ' + pr['b']:<{w}}{pr['pooled_chi2']['yates']['p']:>16.3g}"
              f"{rep['mannwhitney_p']:>16.3g}{rep['permutation_p']:>9.3g}   "
              f"{pt['pooled_chi2']['yates']['p']:>9.3g}{rep_t['mannwhitney_p']:>9.3g}")
    sp = summary["spin"]
    print("\nSpinning in place: collision-free at the start pose: left "
          f"{sp['spin_left_safe_at_start']}, right {sp['spin_right_safe_at_start']}; at "
          f"{sp['spin_left_safe_fraction']:.0%} (left) / {sp['spin_right_safe_fraction']:.0%} "
          f"(right) of {sp['poses']} free poses")
