"""Route recording (Figs. 6-8): the poses of chosen agents during their last trials.

The move loop records, at every move, the new pose of each route agent in its last
``route_last`` trials (:class:`RouteRecorder`); after the run :func:`_pick_routes` keeps one
trial per agent name: the collision-free one covering most ground, else the longest.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import torch

from .records import Records


@dataclass
class Route:
    """The poses of one trial of one agent: ``poses`` (L+1, 3) x, y, heading (as the arena stores
    it), start pose first; ``collided`` True when no recorded trial was collision-free (then the
    longest one is kept)."""

    agent: str
    repetition: int
    trial: int
    poses: np.ndarray
    collided: bool
    moves: int


class RouteRecorder:
    """The route buffer of one run: ``buf`` holds (global ids (n,), poses (n, 3) float64,
    trials (n,)) per move that recorded poses, in time order."""

    def __init__(self, route_agents: Sequence[int], trials: int, route_last: int) -> None:
        self.sel = torch.as_tensor(list(route_agents), dtype=torch.long)       # global ids
        self.trials, self.last = trials, route_last
        self.buf: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []

    def rows(self, gid: torch.Tensor) -> Optional[torch.Tensor]:
        """(Bc,) bool: the batch rows that are route agents (None: there are none). Changes only
        when the batch is compacted."""
        return torch.isin(gid, self.sel) if self.sel.numel() else None

    def here(self, is_route: torch.Tensor, active: torch.Tensor,
             trial: torch.Tensor) -> torch.Tensor:
        """(Bc,) bool: the rows recorded at this move (changes only when a trial ends)."""
        return is_route & active & (trial >= self.trials - self.last)

    def record(self, gid: torch.Tensor, trial: torch.Tensor, here: torch.Tensor, state) -> None:
        """The new poses of the rows ``here`` (the torch loop)."""
        pose = torch.stack([state.x[here].double(), state.y[here].double(),
                            state.heading[here].double()], dim=1)       # (n, 3)
        self.buf.append((gid[here], pose, trial[here]))

    def record_first(self, n: int, gid: torch.Tensor, pose: torch.Tensor,
                     trial: torch.Tensor) -> None:
        """The first ``n`` rows of the compiled loop's route buffers (copied: C reuses them)."""
        self.buf.append((gid[:n].clone(), pose[:n].clone(), trial[:n].clone()))


def _pick_routes(names_of: list[str], rep_of: list[int], rec: Records, route) -> dict:
    """Per agent name, over its recorded repetitions: the collision-free recorded trial with the
    most coverage, or, if there is none, the longest recorded trial (labelled collided)."""
    buf, start = route
    out: dict[str, Route] = {}
    scores: dict[str, tuple] = {}
    if not buf:
        return out
    gids = torch.cat([g for g, _, _ in buf]).numpy()
    poses = torch.cat([p for _, p, _ in buf]).numpy()          # (L, 3), in time order per agent
    tri = torch.cat([t for _, _, t in buf]).numpy()
    s0 = np.array([float(start.x[0]), float(start.y[0]), float(start.heading[0])])
    T = rec.success.shape[1]
    for b in np.unique(gids):
        name = names_of[b]
        mine = gids == b
        for t in np.unique(tri[mine]):
            if t >= T:
                continue
            keep = mine & (tri == t)
            ok = bool(rec.success[b, t])
            # collision-free: the one covering most ground; else the longest (most moves)
            score = ((ok, int(rec.cells[b, t]), int(rec.moves[b, t])) if ok
                     else (ok, int(rec.moves[b, t]), int(rec.cells[b, t])))
            if name not in scores or score > scores[name]:
                scores[name] = score
                out[name] = Route(agent=name, repetition=rep_of[b], trial=int(t),
                                  poses=np.vstack([s0[None], poses[keep]]), collided=not ok,
                                  moves=int(rec.moves[b, t]))
    return out
