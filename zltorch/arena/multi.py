"""Many layouts in one batch: each agent of a :class:`MultiRaycastArena` moves in its own layout
(issue 22, item 2), so that one batched simulation scores K parameter sets on L rooms at once.

The rooms share everything but their walls and start (the robot, the sensors, the 200 cm square and
its 10 cm candidate cells). Their per-cell candidate tables are stacked, one block of ``n_cells**2``
rows per layout (padded with the far-away rows of :func:`.geometry.cell_table`, which no ray
reaches and no robot touches); an agent looks up its own block. The C kernel takes each agent's
block index (``arena.c``, ``layout``), and so does the compiled experiment loop (its restarts go
to each agent's own start). The state is a :class:`MultiArenaState`, an :class:`ArenaState` with
``layout`` (B,), so compaction and masked resets carry it.

Each agent's run is the run of its layout alone: same sensor energies, flags and poses, bit for
bit (tests/test_multi_arena.py compares the two, and the experiment's records).

    >>> arena = MultiRaycastArena(["paper", "field", "sparse:3"], agent_layout=[0, 0, 1, 2])
    >>> arena.reset(4).layout
    tensor([0, 0, 1, 2])

Agent ``b`` of a batch of any size has layout ``agent_layout[b % len(agent_layout)]`` (so
``repeat_interleave(arange(L), R)`` gives K sets x L layouts x R repetitions, set-major).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from . import geometry as geo
from .backend import c_kernel
from .generate import generate_layout, is_generated
from .raycast import RaycastArena
from .state import ArenaState, check_state


@dataclass(frozen=True)
class MultiArenaState(ArenaState):
    """An :class:`ArenaState` with each agent's layout index ``layout`` (B,) long."""

    layout: torch.Tensor


class MultiRaycastArena(RaycastArena):
    """A :class:`RaycastArena` whose agents each have a layout of ``layouts`` (module docstring).

    Args:
        layouts: layout names (packaged, generated ``FAMILY:SEED``: see :mod:`.generate`), paths
            or :class:`~zltorch.arena.Layout` objects; all of the same size.
        agent_layout: (n,) ints in ``[0, len(layouts))``, agent b's layout being
            ``agent_layout[b % n]``; default ``range(len(layouts))``.
        **options: the arena options of :class:`RaycastArena` (step_length, dtype, backend, ...).
    """

    def __init__(self, layouts: Sequence, agent_layout=None, **options) -> None:
        if isinstance(layouts, (str, bytes)) or not len(layouts):
            raise ValueError(f"layouts: expected a non-empty list of layouts, got {layouts!r}")
        backend = options.pop("backend", "auto")
        alone = [RaycastArena(generate_layout(lay) if is_generated(lay) else lay,
                              backend="torch", **options) for lay in layouts]
        rooms = [a.layout for a in alone]
        sizes = {r.size for r in rooms}
        if len(sizes) > 1:
            raise ValueError(f"layouts: every layout must have the same size, got {sorted(sizes)}")
        self.layouts = tuple(rooms)
        super().__init__(rooms[0], backend="torch", **options)
        self.name = "+".join(r.name for r in rooms)
        k = max(a.segments_per_cell for a in alone)
        far = 1e4 + self.size          # the padding row of geometry.cell_table: no ray reaches it
        pad = torch.tensor([far, far, 1.0, 0.0, 1.0], dtype=self.dtype)
        blocks = []
        for a in alone:
            c = a._cells
            extra = pad.expand(c.shape[0], k - c.shape[1], 5)
            blocks.append(torch.cat([c, extra], dim=1))
        self._cells = torch.cat(blocks, dim=0)            # (L * n_cells^2, K, 5)
        self.segments_per_cell = k
        #: (L, 3) start poses (x cm, y cm, heading rad) in the arena dtype
        self.start_poses = torch.tensor([r.start for r in rooms],
                                        dtype=torch.float64).to(self.dtype)
        if agent_layout is None:
            agent_layout = range(len(rooms))
        al = torch.as_tensor(list(agent_layout) if not isinstance(agent_layout, torch.Tensor)
                             else agent_layout).long().reshape(-1)
        if al.numel() == 0 or bool(((al < 0) | (al >= len(rooms))).any()):
            raise ValueError(f"agent_layout: expected indices in [0, {len(rooms)}), got "
                             f"{al.tolist()[:20]}")
        self.agent_layout = al
        self._fast = c_kernel(self, backend)
        self.backend = "c" if self._fast is not None else "torch"

    # ------------------------------------------------------------------ layout lookup
    def _local_segments(self, x, y, state):
        return geo.local_segments(self._cells, self._n_cells, self._cell_size, x, y,
                                  getattr(state, "layout", None))

    def _layout_of(self, state):
        lay = getattr(state, "layout", None)
        if lay is None:
            return None
        return lay if lay.dtype == torch.long and lay.is_contiguous() else lay.long().contiguous()

    # ------------------------------------------------------------------ state
    def make_state(self, x, y, heading, layout=None) -> MultiArenaState:
        """A state at the given poses in the given layouts (default: layout 0), counters zero."""
        s = super().make_state(x, y, heading)
        b = s.x.shape[0]
        lay = (torch.zeros(b, dtype=torch.long) if layout is None
               else torch.as_tensor(layout).long().reshape(-1))
        if lay.shape[0] != b or bool(((lay < 0) | (lay >= len(self.layouts))).any()):
            raise ValueError(f"layout: expected {b} indices in [0, {len(self.layouts)})")
        return MultiArenaState(**{f: getattr(s, f) for f in
                                  ("x", "y", "heading", "distance", "n_forward", "n_moves")},
                               layout=lay)

    def _starts(self, layout: torch.Tensor) -> MultiArenaState:
        p = self.start_poses[layout]
        n = layout.shape[0]
        zeros = torch.zeros(n, dtype=torch.long)
        return MultiArenaState(p[:, 0].clone(), p[:, 1].clone(), p[:, 2].clone(),
                               torch.zeros(n, dtype=self.dtype), zeros, zeros.clone(),
                               layout.clone())

    def reset(self, n_agents: int, generator: torch.Generator | None = None, *,
              state: ArenaState | None = None, where: torch.Tensor | None = None):
        """Agent b at the start of layout ``agent_layout[b % n]``; with ``state`` (and ``where``),
        the (masked) agents at the start of their own layout, ``state.layout``."""
        if not isinstance(n_agents, int) or n_agents < 1:
            raise ValueError(f"n_agents must be a positive int, got {n_agents!r}")
        if state is None:
            if where is not None:
                raise ValueError("reset(where=...) needs the state to reset")
            n = self.agent_layout.shape[0]
            return self._starts(self.agent_layout[torch.arange(n_agents) % n])
        b = check_state(state)
        if b != n_agents or not isinstance(state, MultiArenaState):
            raise ValueError(f"reset: expected a MultiArenaState of {n_agents} agents")
        fresh = self._starts(state.layout)
        if where is None:
            return fresh
        if (not isinstance(where, torch.Tensor) or where.dtype != torch.bool
                or tuple(where.shape) != (b,)):
            raise ValueError(f"where must be a bool tensor of shape ({b},)")
        return state.where(where, fresh)

    def free_poses(self, spacing: float | None = None):
        raise ValueError("free_poses of several layouts: use RaycastArena(layout) for each")

    def __repr__(self) -> str:
        return (f"MultiRaycastArena({len(self.layouts)} layouts: {self.name[:60]!r}, "
                f"{self.agent_layout.shape[0]} agent slots, backend={self.backend!r})")
