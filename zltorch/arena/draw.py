"""Draw an arena and robot routes to PNG: the material of Gutnisky & Zanutto (2004), Figs 5-8.

Fig. 5 shows the environment; Figs 6-8 one collision-free route per agent type. ``draw_arena``
draws either arena (walls and obstacles of a :class:`RaycastArena`, blocked cells of a
:class:`GridArena`), the robot at the start pose, and any number of routes, each a (T, 2) or (T, 3)
array of poses ``x, y[, heading]`` in the arena's units (``ArenaState.poses()`` stacked over time).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np


def _as_route(route, i: int) -> np.ndarray:
    arr = np.asarray(route.detach().cpu() if hasattr(route, "detach") else route, dtype=float)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3) or arr.shape[0] < 1:
        raise ValueError(f"route {i} must be a (T, 2) or (T, 3) array of poses, got shape "
                         f"{arr.shape}")
    return arr


def draw_arena(
    arena,
    routes: Sequence | None = None,
    path: str | Path = "arena.png",
    title: str | None = None,
    *,
    labels: Sequence[str] | None = None,
    show_sensors: bool = True,
    dpi: int = 120,
) -> Path:
    """Draw ``arena`` (and ``routes``) and save a PNG at ``path``; returns the path.

    Example:
        >>> draw_arena(RaycastArena(), path="docs/img/arena_raycast.png", title="layout 'paper'")
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle, Wedge

    routes = [] if routes is None else list(routes)
    arrays = [_as_route(r, i) for i, r in enumerate(routes)]
    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    size = float(arena.size)
    grid = hasattr(arena, "blocked")
    if grid:
        blocked = np.asarray(arena.blocked)
        rows, cols = blocked.shape
        for r in range(rows):
            for c in range(cols):
                if blocked[r, c]:
                    ax.add_patch(Rectangle((c, r), 1, 1, facecolor="0.35", edgecolor="0.2", lw=0.3))
        ax.set_xlim(0, cols)
        ax.set_ylim(0, rows)
        offset = 0.5  # poses are cell indices; draw at cell centres
        unit = "cells"
    else:
        lay = arena.layout
        for poly in lay.obstacles:
            ax.add_patch(Polygon(poly, closed=True, facecolor="0.6", edgecolor="0.1", lw=1.0))
        for x1, y1, x2, y2 in lay.labyrinth:
            ax.plot([x1, x2], [y1, y2], color="0.1", lw=2.0, solid_capstyle="butt")
        ax.add_patch(Rectangle((0, 0), size, size, fill=False, edgecolor="0.1", lw=2.5))
        ax.set_xlim(-2, size + 2)
        ax.set_ylim(-2, size + 2)
        offset = 0.0
        unit = "cm"

    # The robot at its start pose, with the five sensor cones (Fig. 2) on the continuous arena.
    sx, sy, sh = arena.start_pose
    ax.add_patch(Polygon(arena.robot_polygon(sx, sy, sh) + offset, closed=True,
                         facecolor="tab:orange", edgecolor="k", lw=0.8, zorder=5))
    if show_sensors and not grid:
        c, s = np.cos(sh), np.sin(sh)
        for (pf, pl), face in zip(arena.sensor_positions.numpy(), arena.sensor_angles.numpy()):
            ox, oy = sx + pf * c - pl * s, sy + pf * s + pl * c
            mid = np.degrees(sh + face)
            half = np.degrees(arena.cone_angle) / 2
            ax.add_patch(Wedge((ox, oy), arena.reach, mid - half, mid + half, facecolor="tab:red",
                               alpha=0.18, edgecolor="tab:red", lw=0.4, zorder=4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, arr in enumerate(arrays):
        col = colours[i % len(colours)]
        lab = labels[i] if labels is not None and i < len(labels) else None
        ax.plot(arr[:, 0] + offset, arr[:, 1] + offset, "-", color=col, lw=1.0, label=lab, zorder=6)
        if arr.shape[1] == 3:
            ax.add_patch(Polygon(arena.robot_polygon(*arr[-1]) + offset, closed=True, fill=False,
                                 edgecolor=col, lw=1.0, zorder=7))
    if labels:
        ax.legend(loc="upper left", fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x ({unit}, east)")
    ax.set_ylabel(f"y ({unit}, north)")
    if title:
        ax.set_title(title, fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
