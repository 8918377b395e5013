"""The best the free-path policy class can do in an arena, without any learning.

A free-path follower executes the action of the free-path CS (ahead / left / right) and, with no
signal (nothing detected, or no free direction), goes forward with probability --p-forward and
turns otherwise.  With |W| <= 1 (the default reading R11) the ZL agent cannot cross μ on the context
CX alone, so in the no-signal state it acts uniformly at random: p_forward = 1/3 is its ceiling.
Prints, per layout and p_forward, the proportion of agents that survive --moves moves from the
start pose and their forward fraction (docs/results.md, "Reading R11"); writes ceiling.json.

    python experiments/ceiling.py --out results/ceiling
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from zltorch import cli
from zltorch.arena import GridArena, RaycastArena, free_path
from zltorch.cli import arg, size

NONE = 3   # free-path code "no signal"


@dataclass
class Args:
    agents: int = arg(400, "independent runs per condition")
    moves: int = arg(400, "moves per run (§4.3: 400)")
    p_forward: str = arg("0.3333,0.9,1.0",
                         "comma-separated probabilities of 'forward' with no signal")
    seed: int = size("seed", 0)
    out: str = arg("results/ceiling", "output folder (written whole at the end)",
                   output="folder")


def _probs(args: Args) -> list[float]:
    return [float(x) for x in args.p_forward.split(",")]


def _check(args: Args) -> None:
    if args.agents < 1 or args.moves < 1:
        raise ValueError("--agents and --moves must be >= 1")
    try:
        probs = _probs(args)
    except ValueError:
        raise ValueError(f"--p-forward {args.p_forward!r}: expected comma-separated "
                         f"numbers") from None
    if not all(0.0 <= p <= 1.0 for p in probs):
        raise ValueError(f"--p-forward {args.p_forward!r}: each must be in [0, 1]")


def parse_args(argv=None) -> Args:
    """The checked arguments; creates nothing. Bad input: a message and exit status 2."""
    return cli.parse(Args, argv, __doc__, prog="experiments/ceiling.py", check=_check)


def follower(arena, p_forward: float, agents: int, moves: int, seed: int) -> dict:
    """Survival and forward fraction of the free-path follower, ``agents`` runs of ``moves``."""
    g = torch.Generator().manual_seed(seed)
    state = arena.reset(agents)
    alive = torch.ones(agents, dtype=torch.bool)
    forward = torch.zeros(agents)
    for _ in range(moves):
        code = free_path(arena.sense(state))
        turn = torch.randint(1, 3, (agents,), generator=g)          # left or right
        go = torch.rand(agents, generator=g) < p_forward
        action = torch.where(code == NONE, torch.where(go, torch.zeros_like(turn), turn), code)
        _, collided, state = arena.step(state, action)
        forward += ((action == 0) & alive).float()
        alive &= ~collided
    return {"survived": alive.float().mean().item(),
            "forward_fraction": (forward / moves).mean().item()}


def main(argv=None) -> int:
    a = parse_args(argv)
    seed = a.seed            # every condition runs from this seed: common random numbers
    torch.set_num_threads(1)
    out = Path(a.out)
    try:
        with cli.staged(out, "ceiling.py") as tmp:
            rows = run_conditions(make_arenas(), _probs(a), a.agents, a.moves, seed)
            (tmp / "ceiling.json").write_text(json.dumps({"args": asdict(a), "rows": rows},
                                                         indent=1))
    except (cli.OutputRefused, OSError) as e:
        return cli.fail("ceiling.py", e)
    except KeyboardInterrupt:
        return cli.interrupted("ceiling.py")
    print(f"wrote {out / 'ceiling.json'}")
    return 0


def make_arenas() -> dict:
    return {"raycast paper": RaycastArena(), "raycast open": RaycastArena(layout="open"),
            "raycast field": RaycastArena(layout="field"), "grid paper": GridArena()}


def run_conditions(arenas: dict, probs: list[float], agents: int, moves: int,
                   seed: int) -> list[dict]:
    """The follower in every arena at every p_forward; prints each row as it is done."""
    rows = []
    print(f"{'arena':15s} {'p_forward':>9s} {'survived':>9s} {'fwd frac':>9s}")
    for name, arena in arenas.items():
        for p in probs:
            r = follower(arena, p, agents, moves, seed)
            rows.append({"arena": name, "p_forward": p, **r})
            print(f"{name:15s} {p:9.3f} {r['survived']:9.3f} {r['forward_fraction']:9.3f}")
    return rows


if __name__ == "__main__":
    sys.exit(main())
