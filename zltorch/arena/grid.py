"""A cell-based arena with the same interface as :class:`RaycastArena` (Gutnisky & Zanutto 2004,
§4).

The continuous arena of §4.2 reduced to cells, for fast experiments and for checking that a result
does not hang on the raycast details. Any controller that runs in one arena runs in the other: the
same actions (0 forward, 1 turn left 45°, 2 turn right 45°), the same five sensor columns, the same
``reset / sense / outcomes / step`` and the same :class:`ArenaState`.

Definitions on cells:

* the map is ASCII, one character per cell, the first line the northern row: ``#`` blocked,
  ``.`` free, and exactly one start cell ``^`` (or ``S``), ``>``, ``v``, ``<`` heading north,
  east, south, west; everything outside the map is blocked;
* heading: 8 directions, eighths of a turn counter-clockwise from east (2 = north), so that a 45°
  turn means something; forward moves one cell along the heading, diagonals included;
* sensors: column k looks along heading + (2, 1, 0, -1, -2) eighths (left-facing, front-left,
  front-centre, front-right, right-facing) and reads 1 when a blocked cell lies within ``reach``
  cells (default 1, the neighbour);
* collisions: forward into a blocked cell, or diagonally between two blocked orthogonal
  neighbours (no squeezing through a corner). A turn rotates the robot in its cell and never
  collides: at cell scale the 3.8 cm displacement of Fig. 3 is invisible, so *spinning in place is
  collision-free everywhere in a GridArena* (docs/arena.md).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from .layout import read_layout_text
from .state import ArenaState, check_actions, check_state

_DX = (1, 1, 0, -1, -1, -1, 0, 1)
_DY = (0, 1, 1, 1, 0, -1, -1, -1)
_START = {"^": 2, "S": 2, ">": 0, "v": 6, "<": 4}
_SENSOR_OFFSETS = (2, 1, 0, -1, -2)  # eighths, per sensor column


def parse_grid(text: str, source: str = "map") -> tuple[np.ndarray, tuple[int, int, int]]:
    """Parse an ASCII map; returns ``blocked`` (rows, cols) bool with row 0 the southern row, and
    the start ``(x, y, heading)``. Bad maps raise ``ValueError`` naming the problem."""
    lines = [ln.rstrip("\n") for ln in text.splitlines() if ln.strip()
             and not ln.lstrip().startswith(";")]
    if not lines:
        raise ValueError(f"{source}: the map is empty")
    width = len(lines[0])
    for i, ln in enumerate(lines):
        if len(ln) != width:
            raise ValueError(f"{source}: row {i} has {len(ln)} cells, expected {width} like row 0")
        bad = set(ln) - set("#.") - set(_START)
        if bad:
            raise ValueError(f"{source}: row {i} has unknown cell characters {sorted(bad)}; "
                             f"expected '#', '.', or a start marker ^ S > v <")
    starts = [(r, c) for r, ln in enumerate(lines) for c, ch in enumerate(ln) if ch in _START]
    if not starts:
        raise ValueError(f"{source}: the map has no free start cell "
                         "(mark one with ^, S, >, v or <)")
    if len(starts) > 1:
        raise ValueError(f"{source}: the map has {len(starts)} start cells at (row, col) {starts}; "
                         "expected one")
    rows = len(lines)
    blocked = np.array([[ch == "#" for ch in ln] for ln in reversed(lines)], dtype=bool)
    r, c = starts[0]
    x, y = c, rows - 1 - r

    def free(cx: int, cy: int) -> bool:
        return 0 <= cy < blocked.shape[0] and 0 <= cx < blocked.shape[1] and not blocked[cy, cx]

    # A move is possible if its cell is free and a diagonal does not squeeze between two walls
    # (GridArena.outcomes); with none, the agent could only turn on the spot.
    if not any(free(x + dx, y + dy) and (dx == 0 or dy == 0 or free(x + dx, y) or free(x, y + dy))
               for dx, dy in zip(_DX, _DY)):
        raise ValueError(f"{source}: the start cell (row {r}, col {c}) is walled in: no move "
                         f"leaves it; expected a free neighbouring cell")
    return blocked, (x, y, _START[lines[r][c]])


class GridArena:
    """Batched cell arena, same interface as :class:`RaycastArena` (module docstring).

    Args:
        layout: packaged map name (``"paper"``, default) or a path to a ``.txt`` ASCII map.
        reach: sensor reach in cells.

    Example:
        >>> arena = GridArena()
        >>> s = arena.reset(2)
        >>> sensors, collided, s = arena.step(s, torch.tensor([0, 1]))
    """

    #: side of one coverage cell of the experiment's records (cells; zltorch.experiment.records)
    cover_cell = 1.0

    def __init__(self, layout: str | Path = "paper", *, reach: int = 1) -> None:
        text, source = read_layout_text(layout, ".txt")
        self._build(text, source, Path(source).stem, reach)

    @classmethod
    def from_text(cls, text: str, name: str, *, reach: int = 1) -> "GridArena":
        """A grid arena from the text of a map (e.g. a generated layout's,
        :func:`zltorch.arena.passable.grid_map_text`), called ``name``."""
        arena = cls.__new__(cls)
        arena._build(text, name, name, reach)
        return arena

    def _build(self, text: str, source: str, name: str, reach: int) -> None:
        if not (isinstance(reach, int) and reach >= 1):
            raise ValueError(f"reach must be a positive int (cells), got {reach!r}")
        blocked, start = parse_grid(text, source)
        self.name = name
        self.blocked = blocked
        self.rows, self.cols = blocked.shape
        self.size = float(max(self.rows, self.cols))
        self.start_pose = start  # (x cell, y cell, heading eighths)
        self.reach = reach
        self.step_length = 1.0  # cells (diagonal moves travel sqrt(2))
        self.turn_angle = math.pi / 4
        self.robot_size = 0.8  # cells, for drawing only
        # Blocked lookup with a one-cell (times reach) blocked margin, so indices never leave it.
        m = reach
        pad = np.ones((self.rows + 2 * m, self.cols + 2 * m), dtype=bool)
        pad[m:-m, m:-m] = blocked
        self._pad, self._m = torch.tensor(pad), m
        self._dx = torch.tensor(_DX)
        self._dy = torch.tensor(_DY)
        self._offsets = torch.tensor(_SENSOR_OFFSETS)

    def _is_blocked(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        m = self._m
        xi = torch.clamp(x + m, 0, self._pad.shape[1] - 1)
        yi = torch.clamp(y + m, 0, self._pad.shape[0] - 1)
        return self._pad[yi, xi]

    def make_state(self, x, y, heading) -> ArenaState:
        """A state at the given cells and headings (eighths), counters zero; each argument (B,)."""
        x, y, heading = (torch.as_tensor(v, dtype=torch.long).reshape(-1) for v in (x, y, heading))
        zeros = torch.zeros(x.shape[0], dtype=torch.long)
        return ArenaState(x, y, torch.remainder(heading, 8), torch.zeros(x.shape[0]), zeros,
                          zeros.clone())

    def free_poses(self, spacing: float | None = None) -> ArenaState:
        """Every free cell x the eight headings (a diagnostic: ``spin_check`` in
        :mod:`zltorch.experiment.report`; ``spacing`` is for the common interface, unused)."""
        X, Y, H = torch.meshgrid(torch.arange(self.cols), torch.arange(self.rows), torch.arange(8),
                                 indexing="ij")
        X, Y, H = X.reshape(-1), Y.reshape(-1), H.reshape(-1)
        ok = ~torch.as_tensor(np.asarray(self.blocked))[Y, X]
        return self.make_state(X, Y, H).select(ok.nonzero().squeeze(1))

    def reset(self, n_agents: int, generator: torch.Generator | None = None, *,
              state: ArenaState | None = None, where: torch.Tensor | None = None) -> ArenaState:
        """All agents at the start cell, or only those where ``where`` (B,) is true (§4.3)."""
        if not isinstance(n_agents, int) or n_agents < 1:
            raise ValueError(f"n_agents must be a positive int, got {n_agents!r}")
        x, y, h = self.start_pose
        fresh = self.make_state([x] * n_agents, [y] * n_agents, [h] * n_agents)
        if state is None:
            if where is not None:
                raise ValueError("reset(where=...) needs the state to reset")
            return fresh
        b = check_state(state)
        if b != n_agents:
            raise ValueError(f"n_agents={n_agents} does not match the state's batch of {b}")
        if where is None:
            return fresh
        if (not isinstance(where, torch.Tensor) or where.dtype != torch.bool
                or tuple(where.shape) != (b,)):
            got = tuple(where.shape) if isinstance(where, torch.Tensor) else type(where).__name__
            raise ValueError(f"where must be a bool tensor of shape ({b},), got {got}")
        return state.where(where, fresh)

    def sense(self, state: ArenaState) -> torch.Tensor:
        """(B, 5) bool: a blocked cell within ``reach`` along each sensor direction."""
        check_state(state)
        d = torch.remainder(state.heading[:, None] + self._offsets, 8)  # (B, 5)
        k = torch.arange(1, self.reach + 1)  # (reach,)
        x = state.x[:, None, None] + self._dx[d][..., None] * k  # (B, 5, reach)
        y = state.y[:, None, None] + self._dy[d][..., None] * k
        return self._is_blocked(x, y).any(dim=-1)

    def outcomes(self, state: ArenaState) -> torch.Tensor:
        """(B, 3) bool: forward / left / right would collide (turns never do, module docstring)."""
        check_state(state)
        h = state.heading
        dx, dy = self._dx[h], self._dy[h]
        target = self._is_blocked(state.x + dx, state.y + dy)
        squeeze = ((dx != 0) & (dy != 0) & self._is_blocked(state.x + dx, state.y)
                   & self._is_blocked(state.x, state.y + dy))
        fwd = target | squeeze
        no = torch.zeros_like(fwd)
        return torch.stack([fwd, no, no], dim=1)

    def step(self, state: ArenaState, actions: torch.Tensor, outcomes: torch.Tensor | None = None):
        """``sensors, collided, new_state`` for (B,) actions; a colliding agent stays put."""
        b = check_state(state)
        a = check_actions(actions, b)
        out = self.outcomes(state) if outcomes is None else outcomes  # same contract as
                                                                      # RaycastArena.step
        collided = out.gather(1, a[:, None])[:, 0]
        h = state.heading
        go = (a == 0) & ~collided
        x = state.x + torch.where(go, self._dx[h], 0)
        y = state.y + torch.where(go, self._dy[h], 0)
        turn = torch.where(a == 1, 1, torch.where(a == 2, -1, 0))
        heading = torch.remainder(h + torch.where(collided, 0, turn), 8)
        diag = (self._dx[h] != 0) & (self._dy[h] != 0)
        travelled = torch.where(go, torch.where(diag, math.sqrt(2.0), 1.0), 0.0)
        new = ArenaState(x, y, heading, state.distance + travelled.to(state.distance.dtype),
                         state.n_forward + go.long(), state.n_moves + 1)
        return self.sense(new), collided, new

    def robot_polygon(self, x: float, y: float, heading: float) -> np.ndarray:
        """(4, 2) corners of the robot drawn in its cell, rotated to its heading (eighths)."""
        th = float(heading) * math.pi / 4
        c, s, h = math.cos(th), math.sin(th), self.robot_size / 2
        corners = ((h, h), (h, -h), (-h, -h), (-h, h))                  # (forward, left)
        return np.array([[x + f * c - lt * s, y + f * s + lt * c] for f, lt in corners])

    def __repr__(self) -> str:
        return (f"GridArena(layout={self.name!r}, {self.cols}x{self.rows} cells, "
                f"start={self.start_pose}, reach={self.reach})")
