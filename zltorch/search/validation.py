"""Validation on generated rooms no search saw (issue 22, item 6): every agent x N fresh layouts
of a family x R repetitions in ONE batch, per-layout scores, and each layout's difficulty.

Difficulty of a layout (stated, independent of the agents validated): ``1 - survival`` of the
free-path follower of experiments/ceiling.py that goes forward with probability 0.9 where no free
path is signalled (else a random 45° turn) over 400 moves from the start, in 100 seeded runs;
0 = every run survives, 1 = none does (`paper` 0.43, `field` 0.55: docs/arena.md's ceiling
table). With probability 1/3 (ZL's ceiling under R11) nearly every room scores 0.8-0.97, which
separates them less.
"""

from __future__ import annotations

import torch

from ..arena import MultiRaycastArena, free_path, make_arena
from ..arena.freepath import NONE


def follower_difficulty(layout: str, runs: int = 100, moves: int = 400, seed: int = 0,
                        p_forward: float = 0.9) -> float:
    """``1 - survival`` of the random-turn free-path follower (module docstring)."""
    arena = make_arena(layout)
    g = torch.Generator().manual_seed(seed)
    state = arena.reset(runs)
    alive = torch.ones(runs, dtype=torch.bool)
    for _ in range(moves):
        code = free_path(arena.sense(state))
        turn = torch.randint(1, 3, (runs,), generator=g)
        go = torch.rand(runs, generator=g) < p_forward
        action = torch.where(code == NONE, torch.where(go, torch.zeros_like(turn), turn), code)
        _, collided, state = arena.step(state, action)
        alive &= ~collided
    return 1.0 - float(alive.double().mean())


def validate_family(cands, names: list[str], reps: int, trials: int, moves: int, seed: int,
                    last: int, travel_cells: int) -> dict:
    """Every candidate x every layout of ``names`` x ``reps`` in one batch: per agent the mean
    travelling score over layouts, per layout and agent the score and the paper's metric
    (``{"layouts": [...], "agents": {name: {...}}}``)."""
    from .evaluate import evaluate, no_collision_per_rep, travel_per_rep
    L = len(names)
    arena = MultiRaycastArena(names, agent_layout=torch.repeat_interleave(torch.arange(L), reps))
    recs, _, n_loop, *_ = evaluate(cands, L * reps, trials, moves, arena, seed)
    agents = {}
    for c in cands:
        trav = travel_per_rep(recs[c.name], last, travel_cells).reshape(L, reps)
        safe = no_collision_per_rep(recs[c.name], last).reshape(L, reps)
        agents[c.name] = {"kind": c.kind, "travel": float(trav.mean()),
                          "travel_sd_over_layouts": float(trav.mean(1).std()) if L > 1 else 0.0,
                          "no_collision": float(safe.mean()),
                          "travel_per_layout": [round(float(x), 4) for x in trav.mean(1)],
                          "no_collision_per_layout": [round(float(x), 4) for x in safe.mean(1)]}
    return {"layouts": names, "seed": seed, "reps": reps, "loop_moves": n_loop, "agents": agents}


def difficulty_figure(families: dict, path) -> None:
    """Travelling against layout difficulty, one point per agent and layout, a panel per family."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fams = list(families)
    fig, axes = plt.subplots(1, len(fams), figsize=(4.2 * len(fams), 4.0), sharey=True,
                             squeeze=False)
    for ax, fam in zip(axes[0], fams):
        res = families[fam]
        diff = res["difficulty"]
        for i, (name, a) in enumerate(res["agents"].items()):
            ax.plot(diff, a["travel_per_layout"], "o", ms=3, alpha=0.7, color=f"C{i % 10}",
                    label=name)
        ax.set_title(f"{fam} ({len(diff)} fresh layouts)", fontsize=9)
        ax.set_xlabel("difficulty: 1 - follower survival (p_fwd 0.9)")
        ax.set_ylim(-0.03, 1.03)
    axes[0][0].set_ylabel("travelling, last trials")
    axes[0][-1].legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
