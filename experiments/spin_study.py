#!/usr/bin/env python
"""Why every agent spins where the floor around the start is open (issue 22, item 5), measured.

The only US of §4.2 is the punishment of a collision. A robot that turns on the spot never
collides where the disc its turns sweep (radius 11.2 cm about a pivot 5 cm to the side) is clear,
so from such a start the policy "always turn" ends every trial collision-free: the paper's metric
rewards it fully, and no US ever weakens it; a forward move can only ever be punished. This script
shows it per room: for --rooms fresh generated rooms of a family (and `paper`, where spinning at
the start collides), whether spinning is safe at the start, and for the paper's ZL and Q-4
(--reps repetitions each, all rooms in one batch) the last-30 proportions of trials that are
collision-free, travelling (>= 10 cells), and spinning (collision-free, < 10 cells).

    python experiments/spin_study.py --family sparse --rooms 8 --reps 5 --out results/spin

Each agent runs twice in the same batch: as the paper has it, and with extension E1 of
docs/model.md (NOT the paper), a cost of moves that make no forward progress: ZL gets an aversive
US of --turn-us (the collision's is 6) on every turn that does not collide, Q-4 a reward of
-(--turn-punishment) (the collision's is -1). The paper's metric (no collision) and the travelling
one are printed side by side; --turn-us 0 --turn-punishment 0 runs the paper's agents only.

Writes spin.json and spin.csv into --out; prints the table and the split by start type.
"""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import asdict, dataclass

from zltorch import cli
from zltorch.cli import arg, size


@dataclass
class Args:
    family: str = arg("sparse", "generated family of the rooms")
    rooms: int = arg(8, "fresh rooms (seeds --first-seed ...)")
    first_seed: int = arg(2000, "first room seed (no search or validation uses 2000+)")
    reps: int = size("reps", 5, "per agent and room")
    trials: int = size("trials", 150)
    moves: int = size("moves", 400)
    seed: int = size("seed", 7)
    zl_params: str = arg("", "a ZL parameter file instead of Table 3 (e.g. "
                         "experiments/params/zl_minimal_paper.json)", input="text")
    q_params: str = arg("", "a Q parameter file instead of Table 4", input="text")
    turn_us: float = arg(1.0, "extension E1: ZL's aversive US of a safe turn (0: not run)")
    turn_punishment: float = arg(0.1, "extension E1: Q-4's punishment of a safe turn (0: not "
                                 "run)")
    out: str = arg("results/spin", "output folder (a new one, or an earlier spin_study.py result, "
                   "replaced whole)", output="folder")


def start_spin_safe(layout: str) -> tuple[bool, bool]:
    """Whether turning left / right forever from the start never collides (8 turns = a loop)."""
    import torch

    from zltorch.arena import make_arena
    arena = make_arena(layout)
    safe = []
    for action in (1, 2):
        s, ok = arena.reset(1), True
        for _ in range(8):
            _, col, s = arena.step(s, torch.tensor([action]))
            ok &= not bool(col[0])
        safe.append(ok)
    return safe[0], safe[1]


def spin_rows(a: Args, names: list, cands: list, recs: dict) -> list[dict]:
    """One row per room and agent: whether spinning is safe at the start, and the last 30
    trials' collision-free, travelling and spinning shares and forward fraction."""
    from zltorch.experiment import travelled
    rows = []
    for j, lay in enumerate(names):
        left, right = start_spin_safe(lay)
        for c in cands:
            r = recs[c.name].select(slice(j * a.reps, (j + 1) * a.reps))
            ok = r.success[:, -30:]
            trav = travelled(r, 10)[:, -30:]
            rows.append({"layout": lay, "spin_left_safe": left, "spin_right_safe": right,
                         "agent": c.name, "no_collision": round(float(ok.double().mean()), 4),
                         "travel": round(float(trav.double().mean()), 4),
                         "spinning": round(float((ok & ~trav).double().mean()), 4),
                         "forward_fraction": round(float(r.forward[:, -30:].sum())
                                                   / max(1, int(r.moves[:, -30:].sum())), 4)})
    return rows


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog="experiments/spin_study.py")


def main(argv=None) -> int:
    a = parse_args(argv)
    from zltorch.agents.qlearning import QParams
    from zltorch.arena.generate import family_names
    from zltorch.params import ZLParams
    from zltorch.search.evaluate import Candidate, evaluate
    from zltorch.search.layouts import TrainingRooms
    try:
        names = ["paper"] + family_names(a.family, a.rooms, a.first_seed)
        rooms = TrainingRooms(",".join(names))
    except ValueError as e:
        return cli.fail("spin_study.py", e)
    if a.turn_us < 0 or a.turn_punishment < 0:
        return cli.fail("spin_study.py", f"--turn-us {a.turn_us:g} / --turn-punishment "
                        f"{a.turn_punishment:g}: expected numbers >= 0")
    from zltorch import paramfile
    try:
        zp = paramfile.load(a.zl_params, "zl").params if a.zl_params else ZLParams()
        qp = paramfile.load(a.q_params, "q").params if a.q_params else QParams()
    except paramfile.ParamFileError as e:
        return cli.fail("spin_study.py", e)
    cands = [Candidate("zl", "zl", zp), Candidate("q4", "q4", qp)]
    if a.turn_us > 0:
        cands.append(Candidate("zl+E1", "zl", zp.replace(turn_us=a.turn_us)))
    if a.turn_punishment > 0:
        cands.append(Candidate("q4+E1", "q4", qp.replace(turn_punishment=a.turn_punishment)))
    try:
        with cli.staged(a.out, "spin_study.py") as out:
            recs, *_ = evaluate(cands, rooms.n * a.reps, a.trials, a.moves, rooms.arena(a.reps),
                                a.seed)
            rows = spin_rows(a, names, cands, recs)
            (out / "spin.json").write_text(json.dumps({"args": asdict(a), "rows": rows},
                                                      indent=1))
            with open(out / "spin.csv", "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)
    except KeyboardInterrupt:
        return cli.interrupted("spin_study.py", f"nothing written to {a.out}")
    for r in rows:
        safe = f"{int(r['spin_left_safe'])}/{int(r['spin_right_safe'])}"
        print(f"{r['layout']:>14} spin-safe L/R {safe} {r['agent']:>5}: no collision "
              f"{r['no_collision']:.3f} travel {r['travel']:.3f} "
              f"spinning {r['spinning']:.3f} forward {r['forward_fraction']:.2f}")
    for c in cands:
        for safe in (True, False):
            sel = [r for r in rows if r["agent"] == c.name
                   and (r["spin_left_safe"] or r["spin_right_safe"]) == safe]
            if sel:
                m = lambda k: sum(r[k] for r in sel) / len(sel)  # noqa: E731
                print(f"{c.name}, start {'spin-safe' if safe else 'spin collides'} "
                      f"({len(sel)} rooms): no collision {m('no_collision'):.3f}, travel "
                      f"{m('travel'):.3f}, spinning {m('spinning'):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
