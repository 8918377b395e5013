#!/usr/bin/env python
"""Which change from Table 3 makes the tuned ZL set learn? An ablation, and the smallest change set.

    python experiments/ablate.py --zl-params experiments/params/zl_tuned_paper_1.json \\
        --q-params experiments/params/q4_tuned_paper_1.json --out docs/results/ablation

Every field where the tuned set differs from the paper's (Table 3 and the default readings) is a
*change*. Run 1 (one batch): the tuned set, Table 3, each "tuned minus one change" (that field set
back to the paper's) and each "Table 3 plus one change", beside the paper's Q-4 and the tuned Q-4.
The changes are ranked by how much the tuned set loses without each. Run 2 (one batch): Table 3 plus
the top 1, 2, ... k changes of that ranking. Two smallest change sets are reported: the first
prefix *ahead* of the tuned Q-4 (higher travelling score, per-repetition Mann-Whitney p < --alpha)
and the first that *keeps up* with it (not significantly behind: higher score, or p >= --alpha).
Where the tuned Q-4 is at the ceiling (1.0) no set can be ahead in that layout; then the one that
keeps up is written as a parameter file (``zl_minimal_<layout>.json``; else the one ahead) for
experiments/validate.py to confirm on seeds and layouts neither run used. Runs 1 and 2 use seeds
--seed and --seed + 1.

Writes into --out: ablation.json, ablation.csv, ablation.png and the minimal set's parameter file.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, fields
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size


@dataclass
class Args:
    zl_params: str = arg("",
                         "the tuned ZL parameter file (fitting/search.py --export-top); required",
                         input="text")
    q_params: str = arg("", "the tuned Q-4 parameter file to beat ('' = the paper's Q-4)",
                        input="text")
    layout: str = arg("paper", "raycast layout name or JSON path, or grid")
    reps: int = size("reps", 30, "per variant")
    trials: int = size("trials", 150, "§4.3: 150")
    moves: int = size("moves", 400, "§4.3: 400")
    last: int = size("last", 30, "Fig. 10: 30")
    travel_cells: int = size("travel_cells", 10)
    alpha: float = arg(0.05, "per-repetition Mann-Whitney level for 'beats the tuned Q-4'")
    seed: int = size("seed", 30011,
                     "of run 1; run 2 uses seed + 1; choose one no search or validation used")
    out: str = arg("results/ablation", "output folder (written whole at the end)",
                   output="folder")
    threads: int = arg(1, "torch CPU threads")


def _check(args: Args) -> None:
    if not args.zl_params:
        raise ValueError("--zl-params FILE is required")
    for name in ("threads",):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer")
    cli.check_last(args)
    if not 0 < args.alpha < 1:
        raise ValueError(f"--alpha must lie in (0, 1), got {args.alpha}")


def parse_args(argv=None) -> Args:
    """The checked arguments; creates nothing. Bad input: a message and exit status 2."""
    return cli.parse(Args, argv, __doc__, prog="experiments/ablate.py", check=_check)


def changes_from_paper(tuned) -> list[str]:
    """The fields where a scalar ZLParams differs from the paper's ZLParams()."""
    from zltorch.params import ZLParams
    paper = ZLParams()
    out = []
    for f in fields(paper):
        a, b = getattr(tuned, f.name), getattr(paper, f.name)
        same = (abs(float(a) - float(b)) <= 1e-12 * max(1.0, abs(float(b)))
                if isinstance(a, (int, float)) and not isinstance(a, bool) else a == b)
        if not same:
            out.append(f.name)
    return out


def _score(recs, args: Args) -> dict:
    from zltorch.search.evaluate import travel_per_rep
    return {n: travel_per_rep(r, args.last, args.travel_cells).numpy() for n, r in recs.items()}


def _mw_p(a, b) -> float:
    from zltorch.stats import per_repetition_test
    return per_repetition_test(a * 1000, b * 1000, 1000, n_perm=1000, n_boot=200)["mannwhitney_p"]


def main(argv=None) -> int:
    args = parse_args(argv)
    seeds = (args.seed, args.seed + 1)            # run 1, run 2: every random number of the run
    import torch
    torch.set_num_threads(args.threads)
    try:
        tuned_pf, q_pf, arena = load_inputs(args)
    except ValueError as e:
        return cli.fail("ablate.py", e)
    try:
        with cli.staged(args.out, "ablate.py", inputs=[args.zl_params, args.q_params]) as tmp:
            run1 = run_single_changes(tuned_pf.params, q_pf, arena, args, seeds[0])
            run2 = run_top_k(tuned_pf.params, run1["ranked"], q_pf, arena, args, seeds[1])
            steps, first = verdicts(run2, args.alpha)
            result = make_result(args, tuned_pf, q_pf, run1, steps, first)
            write_outputs(tmp, args, tuned_pf, run1, steps, first, result)
    except (cli.OutputRefused, OSError) as e:
        return cli.fail("ablate.py", e)
    except KeyboardInterrupt:
        return cli.interrupted("ablate.py")
    print_summary(run1, steps, first)
    print(f"wrote {args.out}")
    return 0


def load_inputs(args: Args):
    """(tuned ZL parameter file, tuned Q-4 file or None, arena); ValueError for a bad one."""
    from zltorch import paramfile
    from zltorch.arena import make_arena
    try:
        tuned_pf = paramfile.load(args.zl_params, "zl")
        q_pf = paramfile.load(args.q_params, "q") if args.q_params else None
        return tuned_pf, q_pf, make_arena(args.layout)
    except paramfile.ParamFileError as e:
        raise ValueError(str(e)) from None


def _q_tuned(q_pf):
    from zltorch.agents.qlearning import QParams
    return q_pf.params if q_pf else QParams()


def run_single_changes(tuned, q_pf, arena, args: Args, seed: int) -> dict:
    """Run 1 (one batch): one change at a time, both directions, beside Q-4 and the tuned Q-4;
    ``{"changes", "scores", "loss", "ranked"}`` (the changes ranked by the loss without each)."""
    from zltorch.agents.qlearning import QParams
    from zltorch.params import ZLParams
    from zltorch.search.evaluate import Candidate, evaluate
    paper = ZLParams()
    changes = changes_from_paper(tuned)
    cands = [Candidate("tuned", "zl", tuned), Candidate("table3", "zl", paper),
             Candidate("q4", "q4", QParams()), Candidate("q4_tuned", "q4", _q_tuned(q_pf))]
    for f in changes:
        cands.append(Candidate(f"tuned-{f}", "zl", tuned.replace(**{f: getattr(paper, f)})))
        cands.append(Candidate(f"table3+{f}", "zl", paper.replace(**{f: getattr(tuned, f)})))
    print(f"run 1: {len(cands)} agents x {args.reps} reps ({len(changes)} changes)", flush=True)
    recs, *_ = evaluate(cands, args.reps, args.trials, args.moves, arena, seed, progress=True)
    s1 = _score(recs, args)
    loss = {f: float(s1["tuned"].mean() - s1[f"tuned-{f}"].mean()) for f in changes}
    return {"changes": changes, "scores": s1, "loss": loss,
            "ranked": sorted(changes, key=lambda f: -loss[f])}


def run_top_k(tuned, ranked: list[str], q_pf, arena, args: Args, seed: int) -> dict:
    """Run 2 (one batch): Table 3 plus the top k changes of the ranking, k = 1, 2, ..., beside
    the tuned Q-4; ``{"prefix": candidates, "scores", "ranked"}``."""
    from zltorch.params import ZLParams
    from zltorch.search.evaluate import Candidate, evaluate
    paper = ZLParams()
    prefix = [Candidate(f"top{k}", "zl",
                        paper.replace(**{f: getattr(tuned, f) for f in ranked[:k]}))
              for k in range(1, len(ranked) + 1)]
    cands = prefix + [Candidate("q4_tuned", "q4", _q_tuned(q_pf))]
    print(f"run 2: {len(cands)} agents x {args.reps} reps", flush=True)
    recs, *_ = evaluate(cands, args.reps, args.trials, args.moves, arena, seed, progress=True)
    return {"prefix": prefix, "scores": _score(recs, args), "ranked": ranked}


def verdicts(run2: dict, alpha: float) -> tuple[list[dict], dict]:
    """Per k, Table 3 + top k against the tuned Q-4 (ahead / keeps up), and the first k of each
    verdict with its parameters: ``(steps, {"ahead": (k, params) | None, "keeps_up": ...})``."""
    s2, ranked = run2["scores"], run2["ranked"]
    q_best = s2["q4_tuned"]
    steps, first = [], {"ahead": None, "keeps_up": None}
    for k, c in enumerate(run2["prefix"], start=1):
        p = _mw_p(s2[c.name], q_best)
        higher = bool(s2[c.name].mean() > q_best.mean())
        verdict = {"ahead": higher and p < alpha, "keeps_up": higher or p >= alpha}
        steps.append({"k": k, "added": ranked[k - 1], "travel": float(s2[c.name].mean()),
                      "q4_tuned": float(q_best.mean()), "mannwhitney_p": p, **verdict})
        for key, ok in verdict.items():
            if ok and first[key] is None:
                first[key] = (k, c.params)
    return steps, first


def _minimal(first: dict):
    """The smallest change set written as a parameter file: the one that keeps up, else the one
    ahead (module docstring)."""
    return first["keeps_up"] or first["ahead"]


def make_result(args: Args, tuned_pf, q_pf, run1: dict, steps: list[dict], first: dict) -> dict:
    """ablation.json."""
    tuned, ranked, minimal = tuned_pf.params, run1["ranked"], _minimal(first)
    return {"config": {f.name: getattr(args, f.name) for f in fields(Args)},
            "tuned_file": tuned_pf.describe(), "q_file": q_pf.describe() if q_pf else None,
            "changes": run1["changes"],
            "run1": {n: {"travel": float(v.mean()), "sd": float(v.std())}
                     for n, v in run1["scores"].items()},
            "loss_without": run1["loss"], "ranking": ranked, "run2": steps,
            "smallest": {key: None if v is None else {
                "k": v[0], "changes": {f: getattr(tuned, f) for f in ranked[:v[0]]}}
                for key, v in first.items()},
            "minimal_written": None if minimal is None else minimal[0]}


def write_outputs(tmp: Path, args: Args, tuned_pf, run1: dict, steps: list[dict], first: dict,
                  result: dict) -> None:
    """ablation.json, ablation.csv, ablation.png and the minimal set's parameter file."""
    import numpy as np

    from zltorch import paramfile
    ranked, loss, s1, minimal = run1["ranked"], run1["loss"], run1["scores"], _minimal(first)
    (tmp / "ablation.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    with open(tmp / "ablation.csv", "w") as fh:
        fh.write("change,loss_without,travel_tuned_minus,travel_table3_plus\n")
        for f in ranked:
            fh.write(f"{f},{loss[f]:.4f},{s1[f'tuned-{f}'].mean():.4f},"
                     f"{s1[f'table3+{f}'].mean():.4f}\n")
    if minimal is not None:
        layout = Path(args.layout).stem
        command = "python experiments/ablate.py " + " ".join(sys.argv[1:])
        paramfile.save(tmp / f"zl_minimal_{layout}.json", "zl", minimal[1], f"zl_minimal_{layout}",
                       tuned_pf.arena, {"command": command,
                                        "from": str(args.zl_params), "changes": ranked[:minimal[0]],
                                        "tuning_score_travel": steps[minimal[0] - 1]["travel"],
                                        "search": {"kind": "zl"},
                                        "criterion": "keeps up with" if minimal is first["keeps_up"]
                                        else "ahead of", "q_file": args.q_params or "Q-4 (Table 4)",
                                        "note": "Table 3 plus the smallest change set (ablate.py "
                                                "run 2); not the paper's values"})
    _plot(tmp / "ablation.png", ranked, loss, s1, steps, np)


def print_summary(run1: dict, steps: list[dict], first: dict) -> None:
    s1, loss, ranked = run1["scores"], run1["loss"], run1["ranked"]
    print(f"tuned {s1['tuned'].mean():.3f}, Table 3 {s1['table3'].mean():.3f}, "
          f"Q-4 {s1['q4'].mean():.3f}, tuned Q-4 {s1['q4_tuned'].mean():.3f} (run 1)")
    for f in ranked:
        print(f"  without {f:<22} loses {loss[f]:+.3f}   Table 3 + it: "
              f"{s1[f'table3+{f}'].mean():.3f}")
    for st in steps:
        mark = "  ahead" if st["ahead"] else "  keeps up" if st["keeps_up"] else ""
        print(f"  Table 3 + top {st['k']:2d} (+{st['added']}): {st['travel']:.3f} vs tuned Q-4 "
              f"{st['q4_tuned']:.3f}, p = {st['mannwhitney_p']:.2g}{mark}")
    for key, v in first.items():
        print(f"smallest change set {key.replace('_', ' ')} with the tuned Q-4: "
              + (", ".join(ranked[:v[0]]) if v else "none"))


def _plot(path, ranked, loss, s1, steps, np) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    y = np.arange(len(ranked))
    a.barh(y, [loss[f] for f in ranked], color="C0", label="tuned minus the change: loss")
    a.barh(y, [s1[f"table3+{f}"].mean() for f in ranked], color="C2", alpha=0.5,
           label="Table 3 plus the change: score")
    a.set_yticks(y, ranked, fontsize=7)
    a.invert_yaxis()
    a.set_xlabel("travelling score (last trials)")
    a.legend(fontsize=7)
    b.plot([s["k"] for s in steps], [s["travel"] for s in steps], "-o", label="Table 3 + top k")
    if steps:
        b.axhline(steps[0]["q4_tuned"], color="C1", ls="--", label="tuned Q-4")
    b.set_xlabel("k (changes added, in ranking order)")
    b.set_ylabel("travelling score")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
