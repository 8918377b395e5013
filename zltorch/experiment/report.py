"""Reporting: the per-trial table, the travel metric, and the arena's spin check.

Beside the paper's metric (the trial ends with no collision) a run records the moves, the forward
moves, the distance and the coverage cells of each trial (:class:`.records.Records`), because a
robot spinning in place can end 400 moves without a collision and travel nowhere:
:func:`travelled` counts only collision-free trials that visited enough cells, and
:func:`spin_check` tells whether spinning in place is collision-free in an arena at all.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from .compaction import _slice_state
from .config import ExperimentResult
from .records import Records


def travelled(rec: Records, min_cells: int) -> torch.Tensor:
    """(n, T) bool: a collision-free trial in which the robot visited at least ``min_cells``
    coverage cells — a trial that avoided obstacles while going somewhere."""
    return rec.success & (rec.cells >= min_cells)


def per_trial_rows(result: ExperimentResult, min_cells: int, level: float = 0.95) -> list[dict]:
    """The per-trial table: one row per agent and trial (proportions over repetitions, means)."""
    from ..stats import proportion_ci
    rows = []
    for name in result.names:
        r = result.records[name]
        R, T = r.success.shape
        succ = r.success.sum(0).numpy()
        trav = travelled(r, min_cells).sum(0).numpy()
        lo, hi = proportion_ci(succ, np.full(T, R), level=level)
        ff = r.forward_fraction.mean(0).numpy()
        for t in range(T):
            rows.append({
                "agent": name, "trial": t, "reps": R,
                "p_no_collision": succ[t] / R, "ci_low": float(lo[t]), "ci_high": float(hi[t]),
                "p_travel_no_collision": trav[t] / R,
                "mean_moves": float(r.moves[:, t].double().mean()),
                "mean_forward_fraction": float(ff[t]),
                "mean_distance": float(r.distance[:, t].mean()),
                "mean_cells": float(r.cells[:, t].double().mean()),
            })
    return rows


def spin_check(arena, spacing: Optional[float] = None, n_turns: int = 8) -> dict:
    """Is "turn in place for the whole trial" collision-free, at the start and anywhere?

    Eight 45° turns the same way bring the robot back to its pose, so spinning from a pose is
    collision-free for ever iff those eight turns are. Poses: the arena's diagnostic
    ``free_poses(spacing)`` (a grid of centres, ``spacing`` cm, or every cell of a grid arena, x
    the eight headings reachable from the start heading, not inside an obstacle); a pose counts
    when not all three moves collide there (e.g. touching).
    Returns the fraction of those poses where spinning left / right is collision-free, and the
    verdict at the start pose."""
    s0 = arena.reset(1)
    state = arena.free_poses(spacing)
    legal = ~arena.outcomes(state).all(dim=1)
    state = _slice_state(state, legal.nonzero().squeeze(1))
    out = {"poses": int(legal.sum())}
    for name, a in (("left", 1), ("right", 2)):
        safe = torch.ones(state.x.shape[0], dtype=torch.bool)
        st = state
        for _ in range(n_turns):
            acts = torch.full((st.x.shape[0],), a, dtype=torch.long)
            _, col, st = arena.step(st, acts)
            safe &= ~col
        st0 = s0
        safe0 = True
        for _ in range(n_turns):
            _, col, st0 = arena.step(st0, torch.tensor([a]))
            safe0 &= not bool(col[0])
        out[f"spin_{name}_safe_fraction"] = (float(safe.double().mean()) if safe.numel()
                                             else float("nan"))
        out[f"spin_{name}_safe_at_start"] = bool(safe0)
    return out


def write_rows_csv(path, rows: list[dict]) -> None:
    """Rows (e.g. :func:`per_trial_rows`) as CSV, floats to 6 significant digits: the format of
    every per_trial.csv the scripts write."""
    with open(Path(path), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
