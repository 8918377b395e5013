"""The passability checks of generated layouts (:mod:`.generate`) and their grid maps.

Raycast: the deterministic free-path follower (the policy of experiments/ceiling.py with
``p_forward = 1``: follow the free path of Fig. 4, forward where none is signalled) runs
``moves`` moves from each candidate start in one batch; a start passes when the robot never
collides and visits at least ``cells`` distinct 10 cm coverage cells (the travel threshold of the
experiment). So a collision-free policy that travels exists from a passing start.

Grid (:func:`grid_map_text`): the layout rasterised to 10 cm cells as the packaged maps were
(obstacle cells by centre, walls by the cells they cross, a border of walls); it passes when the
start cell is free and at least ``cells`` free cells are reachable from it by forward moves
(4-neighbour flood fill).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .freepath import NONE, free_path
from .layout import Layout


def follower_passes(layout: Layout, starts, moves: int, cells: int) -> int | None:
    """Index of the first start ``(x, y, heading_deg)`` from which the follower passes (module
    docstring), or None."""
    from .raycast import RaycastArena
    arena = RaycastArena(layout)
    st = torch.tensor(starts, dtype=torch.float64)
    state = arena.make_state(st[:, 0], st[:, 1], torch.deg2rad(st[:, 2]))
    B, side = st.shape[0], math.ceil(layout.size / arena.cover_cell)
    visited = torch.zeros(B, side * side, dtype=torch.bool)
    alive = torch.ones(B, dtype=torch.bool)
    rows = torch.arange(B)

    def visit(s):
        ix = torch.clamp((s.x / arena.cover_cell).long(), 0, side - 1)
        iy = torch.clamp((s.y / arena.cover_cell).long(), 0, side - 1)
        visited[rows, ix * side + iy] = True
    visit(state)
    for _ in range(moves):
        code = free_path(arena.sense(state))
        action = torch.where(code == NONE, torch.zeros_like(code), code)
        _, collided, state = arena.step(state, action)
        alive &= ~collided
        visit(state)
        if not alive.any():
            return None
    ok = alive & (visited.sum(1) >= cells)
    return int(ok.nonzero()[0]) if ok.any() else None


def _crossed_cells(seg, cell: float, n: int) -> set[tuple[int, int]]:
    """Cells (ix, iy) a segment crosses (sampled every cell / 20 along it)."""
    x1, y1, x2, y2 = seg
    k = max(2, int(math.hypot(x2 - x1, y2 - y1) / (cell / 20)) + 1)
    t = np.linspace(0.0, 1.0, k)
    ix = np.clip(((x1 + t * (x2 - x1)) / cell).astype(int), 0, n - 1)
    iy = np.clip(((y1 + t * (y2 - y1)) / cell).astype(int), 0, n - 1)
    return set(zip(ix.tolist(), iy.tolist()))


def grid_blocked(layout: Layout, cell: float = 10.0) -> np.ndarray:
    """(n, n) bool, row 0 the southern row: obstacle cells by centre, walls by crossed cells."""
    from matplotlib.path import Path as MplPath
    n = math.ceil(layout.size / cell)
    centres = (np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="xy"), -1)
               .reshape(-1, 2) + 0.5) * cell
    blocked = np.zeros(n * n, dtype=bool)
    for poly in layout.obstacles:
        blocked |= MplPath(np.asarray(poly)).contains_points(centres)
    blocked = blocked.reshape(n, n)          # [iy, ix]
    for seg in layout.labyrinth:
        for ix, iy in _crossed_cells(seg, cell, n):
            blocked[iy, ix] = True
    return blocked


def grid_map_text(layout: Layout, cells: int = 10, cell: float = 10.0) -> str:
    """The GridArena map of ``layout`` (module docstring); ValueError if it does not pass."""
    blocked = grid_blocked(layout, cell)
    n = blocked.shape[0]
    x, y, th = layout.start
    sx, sy = min(int(x / cell), n - 1), min(int(y / cell), n - 1)
    if blocked[sy, sx]:
        raise ValueError(f"layout {layout.name!r}: its start cell ({sx}, {sy}) is blocked in the "
                         f"grid map")
    seen, todo = {(sx, sy)}, [(sx, sy)]
    while todo:
        cx, cy = todo.pop()
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            q = (cx + dx, cy + dy)
            if 0 <= q[0] < n and 0 <= q[1] < n and not blocked[q[1], q[0]] and q not in seen:
                seen.add(q)
                todo.append(q)
    if len(seen) < cells:
        raise ValueError(f"layout {layout.name!r}: only {len(seen)} grid cells are reachable from "
                         f"the start (expected >= {cells})")
    marker = ">^<v"[int(round(math.degrees(th) / 90.0)) % 4]
    rows = []
    for iy in reversed(range(n)):
        row = "".join("#" if blocked[iy, ix] else "." for ix in range(n))
        if iy == sy:
            row = row[:sx] + marker + row[sx + 1:]
        rows.append("#" + row + "#")
    border = "#" * (n + 2)
    head = (f"; GridArena map {layout.name!r}: the generated raycast layout rasterised to "
            f"{cell:g} cm cells (obstacles by centre, walls by crossed cells), a border of walls")
    return "\n".join([head, border, *rows, border]) + "\n"
