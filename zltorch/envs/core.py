"""The batched arena seen as N independent episodes (shared by :mod:`zltorch.envs.avoid`).

Gutnisky & Zanutto (2004), §4.3: a trial is up to 400 moves or until a collision, always from the
same start pose. :class:`ArenaEpisodes` keeps one :class:`~zltorch.arena.ArenaState` of batch N,
the per-episode coverage cells and move counters, and steps all N arenas in one batched arena
call. It imports no gymnasium, so the gymnasium classes only convert its numpy results into spaces
and dicts: both the single and the vector env are views of the same arena, not a second simulator.

Coverage cells use the helpers of :mod:`zltorch.experiment` itself (10 cm squares in the raycast
arena, grid cells in the grid arena, start cell included), so ``info["cells"]`` is the number the
experiment's "travelling" metric counts.
"""

from __future__ import annotations

import numpy as np
import torch

from ..agents.controllers import sensor_codes
from ..arena import ARENAS
from ..experiment import COVER_SIDE, cover_cell, cover_index

OBSERVATIONS = ("freepath", "raw", "sensors")


def check_arena(arena: str) -> str:
    """The env takes an arena kind ("raycast" or "grid") and a layout, never a bare layout name."""
    if not isinstance(arena, str) or arena not in ARENAS:
        raise ValueError(f"arena {arena!r}: expected one of {ARENAS}")
    return arena


def check_observation(observation: str) -> str:
    if not isinstance(observation, str) or observation not in OBSERVATIONS:
        raise ValueError(f"observation {observation!r}: expected one of {OBSERVATIONS}")
    return observation


def check_max_moves(max_moves) -> int:
    if isinstance(max_moves, bool) or not isinstance(max_moves, (int, np.integer)) or max_moves < 1:
        raise ValueError(f"max_moves {max_moves!r}: expected a positive integer (§4.3: 400)")
    return int(max_moves)


def encode(sensors: torch.Tensor, observation: str) -> np.ndarray:
    """(N, 5) bool sensors -> (N,) int64 free-path codes (Q-4 state, §4.2 / Fig. 4), (N,) int64 raw
    codes (Q-32 state, §4.4) or (N, 5) float32 sensor bits."""
    if observation == "sensors":
        return sensors.numpy().astype(np.float32)
    raw, fp = sensor_codes(sensors)
    return (fp if observation == "freepath" else raw).numpy().astype(np.int64)


class ArenaEpisodes:
    """N episodes of the §4.3 trial in one batched arena.

    ``step(actions)`` moves every arena once (one ``arena.step`` call for the batch) and returns
    numpy arrays: sensors after the move, collided, truncated (``max_moves`` reached without a
    collision), and the counters. ``reset(where)`` puts the masked episodes back at the start pose
    (``arena.reset(..., where=...)``), clearing their counters and coverage.
    """

    def __init__(self, arena, n: int, max_moves: int, generator: torch.Generator | None = None):
        self.arena = arena
        self.n = int(n)
        self.max_moves = check_max_moves(max_moves)
        self.generator = generator
        self.state = arena.reset(self.n, generator=generator)
        self.sensors = arena.sense(self.state)
        self._cell = cover_cell(arena, self.state)
        self._visited = torch.zeros(self.n, COVER_SIDE * COVER_SIDE, dtype=torch.bool)
        self._mark()

    def _mark(self) -> None:
        self._visited.scatter_(1, cover_index(self.state, self._cell)[:, None], True)

    def reset(self, where: np.ndarray | None = None) -> None:
        """Every episode (``where`` None) or the masked ones back to the start (§4.3)."""
        if where is None:
            self.state = self.arena.reset(self.n, generator=self.generator)
            self.sensors = self.arena.sense(self.state)
            self._visited.zero_()
        else:
            mask = torch.as_tensor(np.asarray(where, dtype=bool))
            if not bool(mask.any()):
                return
            self.state = self.arena.reset(self.n, generator=self.generator, state=self.state,
                                          where=mask)
            # the start pose's sensors are read again for the reset rows only: arena.sense is
            # the arena's answer, so a reset episode sees exactly what a fresh one sees
            self.sensors = torch.where(mask[:, None], self.arena.sense(self.state), self.sensors)
            self._visited[mask] = False
        self._mark()

    def step(self, actions) -> dict:
        a = torch.as_tensor(np.asarray(actions).reshape(self.n), dtype=torch.long)
        sensors, collided, self.state = self.arena.step(self.state, a)
        self.sensors = sensors
        self._mark()
        col = collided.numpy().copy()
        return {"collided": col, "truncated": ~col & (self.state.n_moves.numpy() >= self.max_moves)}

    def counters(self) -> dict:
        """Per episode since its start: ``forward`` moves, distinct coverage ``cells``, ``moves``
        (the colliding one included) and the ``distance`` travelled (cm, or cells in the grid)."""
        return {
            "forward": self.state.n_forward.numpy().astype(np.int64),
            "cells": self._visited.sum(dim=1).numpy().astype(np.int64),
            "moves": self.state.n_moves.numpy().astype(np.int64),
            "distance": self.state.distance.numpy().astype(np.float64),
        }
