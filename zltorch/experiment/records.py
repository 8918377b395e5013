"""What each trial leaves: the :class:`Records` of a run and the coverage cells behind them.

A trial records its outcome (the paper's metric: no collision after ``moves`` moves), the moves,
the forward moves, the distance travelled and the number of distinct coverage cells visited: the
arena's ``cover_cell`` squares (10 cm in the raycast arena, one cell in the grid arena) on a
``COVER_SIDE`` x ``COVER_SIDE`` grid, start cell included.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

COVER_SIDE = 64   # coverage cells per side (enough for 640 cm at 10 cm, or 64 grid cells)


@dataclass
class Records:
    """Per agent and trial, shape (n_agents, trials).

    success  bool   the trial ended with no collision after ``moves`` moves (the paper's metric)
    moves    long   moves made in the trial (the colliding one included)
    forward  long   forward moves completed in the trial
    distance float  path length of the robot's centre in the trial (cm, or cells in the grid arena)
    cells    long   distinct coverage cells visited in the trial (start cell included)
    """

    success: torch.Tensor
    moves: torch.Tensor
    forward: torch.Tensor
    distance: torch.Tensor
    cells: torch.Tensor

    def select(self, index) -> "Records":
        return Records(**{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)})

    @property
    def forward_fraction(self) -> torch.Tensor:
        return self.forward.double() / self.moves.clamp(min=1).double()

    @staticmethod
    def zeros(n_agents: int, trials: int) -> "Records":
        B, T = n_agents, trials
        return Records(success=torch.zeros(B, T, dtype=torch.bool),
                       moves=torch.zeros(B, T, dtype=torch.long),
                       forward=torch.zeros(B, T, dtype=torch.long),
                       distance=torch.zeros(B, T, dtype=torch.float64),
                       cells=torch.zeros(B, T, dtype=torch.long))

    def write_ended(self, ended: list[torch.Tensor], ended_cells: list[torch.Tensor]) -> None:
        """Write the trials the torch loop collected as they ended (each (agent, trial) ends
        once): per move with ends, one (6, n) float64 stack ``distance, agent, trial, collided,
        moves, forward`` (exact for these counts and the float32 distances) and the cells."""
        if not ended:
            return
        T = self.success.shape[1]
        dist, g, tr, col, n_moves, n_fwd = torch.cat(ended, dim=1)
        at = g.long() * T + tr.long()                                       # flat (agent, trial)
        self.success.view(-1)[at] = col == 0
        self.moves.view(-1)[at] = n_moves.long()
        self.forward.view(-1)[at] = n_fwd.long()
        self.distance.view(-1)[at] = dist
        self.cells.view(-1)[at] = torch.cat(ended_cells).long()


_COVER_STRIDE = torch.tensor([[COVER_SIDE], [1]])    # (cx, cy) -> cx * COVER_SIDE + cy


def cover_index(state, cell: float) -> torch.Tensor:
    """(B,) coverage cell of each robot centre (``cell`` cm or grid cells per coverage cell)."""
    # x and y in one (2, B) tensor: half the small ops of doing them one at a time (hot loop)
    c = torch.div(torch.stack([state.x, state.y]).double(), cell, rounding_mode="floor")
    return (c.long().clamp_(0, COVER_SIDE - 1) * _COVER_STRIDE).sum(0)


def cover_cell(arena, state=None) -> float:
    """The side of one coverage cell in ``arena``'s units (its declared ``cover_cell``)."""
    return float(arena.cover_cell)
