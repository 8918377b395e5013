#!/usr/bin/env python
"""Why a ZL parameter set learns obstacle avoidance, or why it does not: behaviour by free-path
state.

    python experiments/why.py --zl-params experiments/params/zl_tuned_paper_1.json \
        --out docs/results/why

For Table 3 and each parameter file: responses by free-path state (ahead, left, right, no signal)
in a late window of trials, the share of each response that collided, where the punishment landed,
and each response's drive from the context CX alone (W[CX] x CX intensity) against the threshold μ,
which decides what the agent does when nothing is detected (zltorch.diagnostics). Writes
why.json and why.png into --out and prints the comparison.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size


@dataclass
class Args:
    zl_params: tuple = arg((), "ZL parameter files to explain beside Table 3", input="text")
    layout: str = arg("paper", "raycast layout name or JSON path")
    agents: int = arg(20, "naive agents per parameter set")
    trials: int = size("trials", 150, "one repetition per agent")
    moves: int = size("moves", 400)
    window: str = arg("120:150", "trials FIRST:LAST whose moves are counted")
    seed: int = size("seed", 40009, "choose one no search or validation used")
    out: str = arg("results/why", "output folder (written whole at the end)", output="folder")
    threads: int = arg(1, "torch CPU threads")


def _check(args: Args) -> None:
    try:
        first, last = (int(x) for x in args.window.split(":"))
    except ValueError:
        raise ValueError(f"--window {args.window!r}: expected FIRST:LAST, e.g. 120:150") from None
    if not 0 <= first < last <= args.trials:
        raise ValueError(f"--window {args.window}: expected 0 <= FIRST < LAST <= --trials "
                         f"{args.trials}")
    if args.agents < 1 or args.moves < 1:
        raise ValueError("--agents and --moves must be positive")


def parse_args(argv=None) -> Args:
    """The checked arguments; creates nothing. Bad input: a message and exit status 2."""
    return cli.parse(Args, argv, __doc__, prog="experiments/why.py", check=_check)


def main(argv=None) -> int:
    args = parse_args(argv)
    seed = args.seed                  # every parameter set runs from this seed (same agents' draws)
    import torch
    torch.set_num_threads(args.threads)
    window = tuple(int(x) for x in args.window.split(":"))
    try:
        sets, arena = load_inputs(args)
    except ValueError as e:
        return cli.fail("why.py", e)
    try:
        with cli.staged(args.out, "why.py", inputs=args.zl_params) as tmp:
            report = explain(sets, arena, args, window, seed)
            write_outputs(tmp, report)
    except (cli.OutputRefused, OSError) as e:
        return cli.fail("why.py", e)
    except KeyboardInterrupt:
        return cli.interrupted("why.py")
    print_report(report, window)
    print(f"\nwrote {Path(args.out)}/why.json, why.png")
    return 0


def load_inputs(args: Args) -> tuple[list, object]:
    """([(name, ZLParams)]: Table 3 and each --zl-params file, arena); ValueError for a bad one."""
    from zltorch import paramfile
    from zltorch.arena import make_arena
    from zltorch.params import ZLParams
    try:
        sets = [("table3", ZLParams())]
        sets += [(pf.label, pf.params) for pf in (paramfile.load(f, "zl") for f in args.zl_params)]
        return sets, make_arena(args.layout)
    except paramfile.ParamFileError as e:
        raise ValueError(str(e)) from None


def explain(sets: list, arena, args: Args, window: tuple, seed: int) -> dict:
    """{name: diagnose_zl's report plus the set's "params"} for every set."""
    from zltorch import paramfile
    from zltorch.diagnostics import diagnose_zl
    report = {}
    for name, params in sets:
        report[name] = diagnose_zl(params, arena, args.agents, args.trials, args.moves, window,
                                   seed)
        report[name]["params"] = paramfile.params_dict(params)
    return report


def write_outputs(tmp: Path, report: dict) -> None:
    """why.json and why.png."""
    from zltorch.diagnostics import RESPONSES, STATES
    (tmp / "why.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    _plot(tmp / "why.png", report, STATES, RESPONSES)


def print_report(report: dict, window: tuple) -> None:
    from zltorch.diagnostics import STATES
    for name, d in report.items():
        print(f"\n{name}: no collision in trials {window[0]}-{window[1] - 1}: "
              f"{d['no_collision_in_window']:.3f}")
        for s in STATES:
            b = d["by_state"][s]
            share = ", ".join(f"{r} {v:.2f}" for r, v in b["response_share"].items() if v)
            print(f"  {s:<10} {b['moves']:6d} moves: {share}")
        drive = ", ".join(f"{r} {v['mean_drive']:+.2f} ({v['share_crossing_mu']:.0%} > mu "
                          f"{v['mu']:.2f})" for r, v in d["cx_drive"].items())
        print(f"  CX drive: {drive}")
        top = sorted(d["punished"].items(), key=lambda kv: -kv[1])[:4]
        print("  punished: " + (", ".join(f"{k} {v}" for k, v in top) or "nothing"))


def _plot(path, report, states, responses) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(report), figsize=(4.5 * len(report), 4), squeeze=False,
                             sharey=True)
    for ax, (name, d) in zip(axes[0], report.items()):
        bottom = [0.0] * len(states)
        for r in responses:
            h = [d["by_state"][s]["response_share"][r] or 0.0 for s in states]
            ax.bar(states, h, bottom=bottom, label=r)
            bottom = [b + x for b, x in zip(bottom, h)]
        ax.set_title(f"{name}\n(no collision {d['no_collision_in_window']:.2f})", fontsize=9)
        ax.tick_params(axis="x", labelsize=8)
    axes[0][0].set_ylabel("share of moves by response")
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
