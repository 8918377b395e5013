#!/usr/bin/env python
"""Validate tuned controllers where their search never looked: fresh seeds and unseen layouts.

    python experiments/validate.py --params experiments/params/*.json --out docs/results/validation
    python experiments/validate.py --params a.json b.json --layouts paper,field --reps 20

Every parameter file (``fitting/search.py --export-top``) becomes an agent under its label, beside
the paper's agents (ZL on Table 3, Q-4 and Q-32 on Table 4). All of them run, per layout, in one
batch of --reps naive repetitions x 150 trials x 400 moves, from a seed that no search used
(--seed; the searches draw theirs from their own study seed and trial numbers). Per layout and
agent: the travelling score (collision-free trials that visit >= --travel-cells cells, last 30
trials), the paper's metric, forward fraction, cells, and the tuning score from the file beside
them, so the selection bias shows; and for every pair of agents the pooled chi-square (the paper's
test) and the per-repetition tests, on both metrics.

--families sparse,dense,corridors,random also validates on --family-layouts fresh generated rooms
of each family (seeds --family-seed ..., never used by a search: the training rooms are seeds
0-4), every agent x every room x --reps in one batch per family, with each room's difficulty
(zltorch.search.validation): families.json, families.csv (one row per family, room and
agent) and difficulty.png (travelling against difficulty).

Writes into --out: validation.json (everything), validation.csv (one row per layout and agent),
validation.png (tuning vs validation score per layout), validation.md (the tables of
docs/results.md), and prints the table.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size

LAYOUTS = ("paper", "open", "field", "grid")


@dataclass
class Args:
    params: tuple = arg((), "parameter files of tuned agents (fitting/search.py --export-top)",
                        input="text")
    layouts: str = arg(",".join(LAYOUTS),
                       "comma-separated raycast layouts (paper, open, field, or a JSON path) "
                       "and/or grid")
    baselines: str = arg("zl,q4,q32",
                         "the paper's agents run beside the tuned ones (zl, zl_raw, q4, q32; '' "
                         "for none)")
    reps: int = size("reps", 50, "per agent; §4.3: 50")
    trials: int = size("trials", 150, "§4.3: 150")
    moves: int = size("moves", 400, "§4.3: 400")
    last: int = size("last", 30, "Fig. 10: 30")
    travel_cells: int = size("travel_cells", 10)
    seed: int = size("seed", 20041, "of validation layout 0; layout i uses seed + i")
    external: tuple = arg((),
                          "result folders of agents trained elsewhere "
                          "(experiments/dqn_baseline.py --out): their per_episode.csv joins the "
                          "table and the tests of their layout", input=True)
    families: str = arg("", "generated families to validate on too (e.g. "
                        "sparse,dense,corridors,random; '' for none)")
    family_layouts: int = arg(50, "fresh rooms per family")
    family_seed: int = arg(1000, "first room seed of each family (the searches train on 0-4)")
    n_perm: int = arg(10000, "permutations of the per-repetition test")
    out: str = arg("results/validation",
                   "output folder (written whole at the end: an interrupted run leaves none)",
                   output="folder")
    threads: int = arg(1, "torch CPU threads")
    progress: bool = arg(True, "progress bar (--no-progress: none)")


def _check(args: Args) -> None:
    for name in ("n_perm", "threads"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer, "
                             f"got {getattr(args, name)}")
    if args.last > args.trials:
        raise ValueError(f"--last {args.last} exceeds --trials {args.trials}")
    if args.family_layouts < 1 or args.family_seed < 0:
        raise ValueError("--family-layouts must be >= 1 and --family-seed >= 0")
    from zltorch.arena.generate import FAMILIES
    bad = [f for f in args.families.split(",") if f.strip() and f.strip() not in FAMILIES]
    if bad:
        raise ValueError(f"--families: unknown {bad}; expected some of {sorted(FAMILIES)}")
    if not args.params and not args.baselines.strip():
        raise ValueError("nothing to validate: give --params FILE ... and/or --baselines")


def parse_args(argv=None) -> Args:
    """The checked arguments; creates nothing. Bad input: a message and exit status 2."""
    return cli.parse(Args, argv, __doc__, prog="experiments/validate.py", check=_check)


def load_candidates(args: Args):
    """The agents: the paper's baselines, then one per parameter file (kind from its search)."""
    from zltorch import paramfile
    from zltorch.agents.qlearning import QParams
    from zltorch.params import ZLParams
    from zltorch.search.evaluate import Candidate
    cands, files = [], {}
    for name in [b.strip() for b in args.baselines.split(",") if b.strip()]:
        if name not in ("zl", "zl_raw", "q4", "q32"):
            raise paramfile.ParamFileError(f"--baselines: unknown agent {name!r}; expected zl, "
                                           f"zl_raw, q4 or q32")
        cands.append(Candidate(name, name, ZLParams() if name.startswith("zl") else QParams()))
    for path in args.params:
        pf = paramfile.load(path, paramfile.family_of(path))
        kind = (pf.provenance.get("search") or {}).get("kind") or ("zl" if pf.family == "zl"
                                                                   else "q4")
        if pf.label in files or pf.label in {c.name for c in cands}:
            raise paramfile.ParamFileError(f"{path}: label {pf.label!r} is used twice")
        cands.append(Candidate(pf.label, kind, pf.params))
        files[pf.label] = pf
    return cands, files


def load_external(folder: str) -> tuple[str, str, dict]:
    """``(layout, agent name, arrays)`` from a dqn_baseline.py result folder (summary.json and
    per_episode.csv); arrays: ``{"success", "travel": (R, T) bool, "forward", "moves", "cells":
    (R, T)}``."""
    import csv

    import numpy as np
    d = Path(folder)
    try:
        summary = json.loads((d / "summary.json").read_text())
        cfg = summary["config"]
        layout = "grid" if cfg.get("arena") == "grid" else (cfg.get("layout") or "paper")
        with open(d / "per_episode.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    except (OSError, KeyError, ValueError) as e:
        raise ValueError(f"--external {folder}: not a dqn_baseline.py result folder "
                         f"({e})") from None
    R = 1 + max(int(r["repetition"]) for r in rows)
    T = 1 + max(int(r["trial"]) for r in rows)
    arr = {k: np.zeros((R, T), dtype=float)
           for k in ("success", "travel", "forward", "moves", "cells")}
    for r in rows:
        i, t = int(r["repetition"]), int(r["trial"])
        for k, col in (("success", "success"), ("travel", "travelling"), ("forward", "forward"),
                       ("moves", "moves"), ("cells", "cells")):
            arr[k][i, t] = float(r[col])
    arr["success"], arr["travel"] = arr["success"] > 0, arr["travel"] > 0
    return Path(layout).stem, str(summary.get("agent", d.name)), arr


def make_arena(layout: str):
    from zltorch.arena import make_arena as build
    return build(layout)


def validate_layout(cands, args: Args, layout: str, seed: int, external: dict) -> dict:
    """One layout: every candidate x reps in one batch, plus the ``external`` agents' recorded
    runs ({name: arrays of load_external}); summaries and pairwise tests."""
    from zltorch.experiment import travelled
    from zltorch.search.evaluate import evaluate, forward_fraction_last
    from zltorch.stats import pairwise_tests
    t0 = time.perf_counter()
    recs, _, n_loop, *_ = evaluate(cands, args.reps, args.trials, args.moves, make_arena(layout),
                                   seed)
    L = args.last
    agents = {}
    for c in cands:
        r = recs[c.name]
        trav = travelled(r, args.travel_cells)[:, -L:].double().mean(1)
        safe = r.success[:, -L:].double().mean(1)
        agents[c.name] = {
            "kind": c.kind,
            "travel": float(trav.mean()), "travel_sd": float(trav.std()),
            "travel_per_rep": [round(float(x), 4) for x in trav],
            "no_collision": float(safe.mean()),
            "forward_fraction": forward_fraction_last(r, L),
            "cells": float(r.cells[:, -L:].double().mean()),
            "travel_first30": float(travelled(r, args.travel_cells)[:, :30].double().mean()),
        }
    travel = {n: travelled(recs[n], args.travel_cells).numpy() for n in recs}
    safe = {n: recs[n].success.numpy() for n in recs}
    for name, arr in external.items():
        trav, ok = arr["travel"][:, -L:].mean(1), arr["success"][:, -L:].mean(1)
        agents[name] = {
            "kind": "external", "travel": float(trav.mean()), "travel_sd": float(trav.std(ddof=1)),
            "travel_per_rep": [round(float(x), 4) for x in trav], "no_collision": float(ok.mean()),
            "forward_fraction": float(arr["forward"][:, -L:].sum()
                                      / max(1.0, arr["moves"][:, -L:].sum())),
            "cells": float(arr["cells"][:, -L:].mean()),
            "travel_first30": float(arr["travel"][:, :30].mean()),
            "note": "trained and recorded elsewhere (its own seeds and repetition count)"}
        travel[name], safe[name] = arr["travel"], arr["success"]
    tests = {"travel": pairwise_tests(travel, last=L, n_perm=args.n_perm),
             "no_collision": pairwise_tests(safe, last=L, n_perm=args.n_perm)}
    return {"layout": layout, "seed": seed, "loop_moves": n_loop,
            "seconds": round(time.perf_counter() - t0, 1), "agents": agents, "tests": tests}


def tuning_score(pf) -> float | None:
    v = pf.provenance.get("tuning_score_travel")
    return None if v is None else float(v)


def write_outputs(result: dict, files: dict, out: Path) -> None:
    import csv

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    (out / "validation.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    rows = []
    for lay in result["layouts"]:
        for name, a in lay["agents"].items():
            pf = files.get(name)
            rows.append({"layout": lay["layout"], "agent": name, "kind": a["kind"],
                         "tuned_in": pf.arena if pf else "",
                         "tuning_score": tuning_score(pf) if pf else "",
                         "travel": round(a["travel"], 4), "travel_sd": round(a["travel_sd"], 4),
                         "no_collision": round(a["no_collision"], 4),
                         "forward_fraction": round(a["forward_fraction"], 4),
                         "cells": round(a["cells"], 2), "reps": result["config"]["reps"]})
    with open(out / "validation.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lays = result["layouts"]
    fig, axes = plt.subplots(1, len(lays), figsize=(4.2 * len(lays), 4.2), sharey=True,
                             squeeze=False)
    for ax, lay in zip(axes[0], lays):
        names = list(lay["agents"])
        y = [lay["agents"][n]["travel"] for n in names]
        ax.bar(range(len(names)), y, color=["C0" if lay["agents"][n]["kind"].startswith("zl")
                                            else "C1" for n in names])
        tun = [tuning_score(files[n]) if n in files else None for n in names]
        xs = [i for i, t in enumerate(tun) if t is not None]
        ax.plot(xs, [tun[i] for i in xs], "k_", ms=14, mew=2, label="tuning score (search)")
        ax.set_xticks(range(len(names)), names, rotation=70, fontsize=7)
        ax.set_title(f"{lay['layout']} (fresh seed {lay['seed']})", fontsize=9)
        ax.set_ylim(0, 1.05)
    axes[0][0].set_ylabel(f"travelling, last {result['config']['last']} trials")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "validation.png", dpi=110)
    plt.close(fig)
    write_markdown(result, files, out / "validation.md")


def headline(name: str, files: dict) -> bool:
    """The agents of the Markdown pair table: the paper's, the external ones, each search's best,
    the minimal set."""
    return name not in files or name.endswith("_1") or "minimal" in name


def write_markdown(result: dict, files: dict, path: Path) -> None:
    """validation.md: per layout, every agent (tuning score beside validation) and the tests
    between the headline agents on the travelling metric (pooled chi-square and per repetition)."""
    reps, last = result["config"]["reps"], result["config"]["last"]
    lines = [f"Validation: {reps} fresh repetitions per agent, last {last} trials "
             f"(`experiments/validate.py`).", ""]
    for lay in result["layouts"]:
        lines += [f"### `{lay['layout']}` (seed {lay['seed']})", "",
                  "| agent | tuning score | travelling [sd over reps] | no collision | forward "
                  "| cells |", "|---|---|---|---|---|---|"]
        for name, a in lay["agents"].items():
            t = tuning_score(files[name]) if name in files else None
            lines.append(f"| {name} | {'%.3f' % t if t is not None else '-'} | {a['travel']:.3f} "
                         f"[{a['travel_sd']:.3f}] | {a['no_collision']:.3f} | "
                         f"{a['forward_fraction']:.2f} | {a['cells']:.1f} |")
        lines += ["", "| pair (travelling) | mean a | mean b | pooled χ² p | Mann-Whitney p "
                  "(per rep) | permutation p |", "|---|---|---|---|---|---|"]
        for pr in lay["tests"]["travel"]["pairs"]:
            if headline(pr["a"], files) and headline(pr["b"], files):
                r = pr["per_repetition"]
                lines.append(f"| {pr['a']} vs {pr['b']} | {r['mean_a']:.3f} | {r['mean_b']:.3f} | "
                             f"{pr['pooled_chi2']['yates']['p']:.2g} | {r['mannwhitney_p']:.2g} | "
                             f"{r['permutation_p']:.2g} |")
        lines.append("")
    path.write_text("\n".join(lines) + "\n")


def print_table(result: dict, files: dict) -> None:
    for lay in result["layouts"]:
        print(f"\n{lay['layout']} (seed {lay['seed']}, {result['config']['reps']} reps, "
              f"{lay['seconds']:.0f} s)")
        print(f"  {'agent':<22} {'tuning':>7} {'travel':>7} {'sd':>6} {'no coll':>8} {'fwd':>5} "
              f"{'cells':>6}")
        for name, a in lay["agents"].items():
            t = tuning_score(files.get(name)) if name in files else None
            print(f"  {name:<22} {('%.3f' % t) if t is not None else '-':>7} {a['travel']:7.3f} "
                  f"{a['travel_sd']:6.3f} {a['no_collision']:8.3f} {a['forward_fraction']:5.2f} "
                  f"{a['cells']:6.1f}")


def main(argv=None) -> int:
    args = parse_args(argv)
    layouts = [s.strip() for s in args.layouts.split(",") if s.strip()]
    seeds = [args.seed + i for i in range(len(layouts))]        # layout i runs from seed + i
    import torch

    from zltorch.paramfile import ParamFileError
    torch.set_num_threads(args.threads)
    try:
        cands, files, external = load_inputs(args, layouts)
        with cli.staged(args.out, "validate.py", inputs=[*args.params, *args.external]) as tmp:
            result = {"config": {**{f.name: getattr(args, f.name) for f in fields(Args)},
                                 "params": list(args.params)},
                      "files": {k: pf.describe() for k, pf in files.items()},
                      "layouts": run_layouts(cands, args, layouts, seeds, external)}
            fams = run_families(cands, args)
            write_outputs(result, files, tmp)
            if fams:
                write_families(fams, tmp)
    except (ParamFileError, ValueError, OSError) as e:
        return cli.fail("validate.py", e)
    except KeyboardInterrupt:
        return cli.interrupted("validate.py")
    print_table(result, files)
    print(f"\nwrote {Path(args.out)}/validation.json, validation.csv, validation.png, "
          "validation.md")
    return 0


def load_inputs(args: Args, layouts: list[str]):
    """(candidates, their parameter files, {layout stem: {name: external arrays}}); a bad file or
    layout raises before any simulation."""
    cands, files = load_candidates(args)
    external: dict = {}
    for folder in args.external:
        lay, name, arr = load_external(folder)
        external.setdefault(lay, {})[name] = arr
    for lay in layouts:
        make_arena(lay)                       # a bad layout fails before any simulation
    return cands, files, external


def run_families(cands, args: Args) -> dict:
    """{family: validate_family result + each room's difficulty} for --families."""
    from zltorch.arena.generate import family_names
    from zltorch.search.validation import follower_difficulty, validate_family
    out = {}
    for i, fam in enumerate(f.strip() for f in args.families.split(",") if f.strip()):
        names = family_names(fam, args.family_layouts, args.family_seed)
        res = validate_family(cands, names, args.reps, args.trials, args.moves,
                              args.seed + 1000 + i, args.last, args.travel_cells)
        res["difficulty"] = [round(follower_difficulty(n), 4) for n in names]
        out[fam] = res
        print(f"{fam}: " + ", ".join(f"{n} {a['travel']:.3f}" for n, a in res["agents"].items()),
              flush=True)
    return out


def write_families(fams: dict, out: Path) -> None:
    import csv

    from zltorch.search.validation import difficulty_figure
    (out / "families.json").write_text(json.dumps(fams, indent=1) + "\n")
    with open(out / "families.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["family", "layout", "difficulty", "agent", "travel", "no_collision"])
        for fam, res in fams.items():
            for j, lay in enumerate(res["layouts"]):
                for name, a in res["agents"].items():
                    w.writerow([fam, lay, res["difficulty"][j], name, a["travel_per_layout"][j],
                                a["no_collision_per_layout"][j]])
    difficulty_figure(fams, out / "difficulty.png")


def run_layouts(cands, args: Args, layouts: list[str], seeds: list[int], external: dict) -> list:
    """validate_layout for each layout in turn (with a progress bar over layouts)."""
    bar = None
    if args.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(layouts), desc="layouts", unit="layout", file=sys.stderr)
    done = []
    for lay, seed in zip(layouts, seeds):
        done.append(validate_layout(cands, args, lay, seed, external.get(Path(lay).stem, {})))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return done


if __name__ == "__main__":
    sys.exit(main())
