"""The continuous arena of Gutnisky & Zanutto (2004), §4.1-4.2, Table 1, Figs 2, 3 and 5.

A 200 cm square with eight obstacles and a labyrinth (the layout is a data file, see
:mod:`zltorch.arena.layout`; Fig. 5 is not in the text). The robot is a 10 x 10 cm square with five
IR sensors (Fig. 2): three on the front edge facing forward, one on each side facing out; each has a
60° cone and a 10 cm reach (Table 1, Fig. 5). Three moves (§4.1, Fig. 3): forward by
``step_length``, or a 45° turn about a pivot ``turning_radius`` = 5 cm to the turning side, which
moves the centre of mass by ``2 r sin(22.5°)`` = 3.83 cm.

Sensor energy (§4.2, ``E = scale * ∫ ds / d²`` over the visible boundary, by a fan of rays) and
the exact collision tests (a move collides when the square touches a wall at any moment of it) are
pure functions in :mod:`zltorch.arena.geometry`; this class holds the layout, the parameters and the
per-cell segment table, and picks the backend.

Everything is batched: one tensor computation over agents × cones × rays × segments. Each agent
only looks at the segments listed for its 10 cm cell (every segment that can matter from anywhere in
that cell, precomputed), which keeps the tensors small without changing any result.

Two backends compute the same thing (docs/arena.md, "Fast path"): ``"torch"``, the batched
tensor code below and the reference, and ``"c"``, ``zltorch/kernels/arena.c``, the same arithmetic
one agent at a time (about 25x faster at B = 200). ``backend="auto"`` (the default) uses C where it
builds and otherwise the torch path, with one warning (the choice: :mod:`zltorch.arena.backend`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from . import geometry as geo
from .backend import BACKENDS, c_kernel, counters_fit_c, fast_inputs
from .layout import Layout, load_layout
from .state import ArenaState, check_actions, check_batch, check_state

# Sensor columns (docs/architecture.md): 0 left-facing, 1 front-left, 2 front-centre,
# 3 front-right, 4 right-facing.
SENSOR_NAMES = ("left", "front_left", "front_centre", "front_right", "right")

class RaycastArena:
    """Batched continuous arena with raycast IR sensors (§4.2).

    Args:
        layout: packaged layout name (``"paper"``, the default, ``"open"``, or ``"field"``, the
            validation layout of docs/arena.md) or a path to a JSON layout file
            (:mod:`zltorch.arena.layout`).
        step_length: forward move in cm (not in the paper; 3 cm is the largest step that always
            leaves room for a 90° turn after a wall is first seen head-on, docs/arena.md).
        robot_size: side of the square robot, cm (Table 1: 10 x 10).
        turning_radius: distance from the centre to the turn's pivot, cm (Table 1: 5).
        turn_deg: turn angle (§4.1: 45°).
        cone_deg: sensor opening angle (Table 1: 60°).
        reach: sensor reach, cm (Fig. 5 caption: 10).
        threshold: energy above which a sensor reads 1 (Table 1: 0.1).
        energy_scale: E = energy_scale * ∫ ds/d² (cm⁻¹); 1.5 puts the head-on detection distance
            at 9.5 cm, which the 3 cm step and the 6.2 cm a 90° turn sweeps need.
        n_rays: rays per cone for the energy integral.
        front_spacing: lateral distance between neighbouring front sensors, cm (three equidistant
            sensors on the 10 cm front edge: 2.5 cm apart, at the quarter points).
        side_offset: how far forward of the centre the side sensors sit, cm ("in the front of the
            mobile", Fig. 2; 2.5 = halfway along the front half of each side).
        dtype: float32 (default) or float64.
        backend: ``"auto"`` (default: the compiled C path where it builds, else torch with one
            warning), ``"torch"`` (the batched tensor reference) or ``"c"`` (C, error if it does
            not build). :attr:`backend` says which one is used. Same results either way
            (docs/arena.md, "Fast path"); the C path runs on CPU tensors only (others use torch).

    Example:
        >>> arena = RaycastArena()
        >>> state = arena.reset(4)
        >>> sensors, collided, state = arena.step(state, torch.zeros(4, dtype=torch.long))
        >>> sensors.shape, collided.shape
        (torch.Size([4, 5]), torch.Size([4]))
    """

    #: side of one coverage cell of the experiment's records (cm; zltorch.experiment.records)
    cover_cell = 10.0

    def __init__(
        self,
        layout: str | Path | Layout = "paper",
        *,
        step_length: float = 3.0,
        robot_size: float = 10.0,
        turning_radius: float = 5.0,
        turn_deg: float = 45.0,
        cone_deg: float = 60.0,
        reach: float = 10.0,
        threshold: float = 0.1,
        energy_scale: float = 1.5,
        n_rays: int = 12,
        front_spacing: float = 2.5,
        side_offset: float = 2.5,
        cell_size: float = 10.0,
        dtype: torch.dtype = torch.float32,
        backend: str = "auto",
    ) -> None:
        for name, value in (
            ("step_length", step_length), ("robot_size", robot_size), ("turn_deg", turn_deg),
            ("cone_deg", cone_deg), ("reach", reach), ("threshold", threshold),
            ("energy_scale", energy_scale), ("cell_size", cell_size),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if not (isinstance(turning_radius, (int, float)) and turning_radius >= 0):
            raise ValueError(f"turning_radius must be >= 0, got {turning_radius!r}")
        if not (isinstance(n_rays, int) and n_rays >= 1):
            raise ValueError(f"n_rays must be a positive int, got {n_rays!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        if not 0 < turn_deg < 180:
            raise ValueError(f"turn_deg must be in (0, 180), got {turn_deg}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.layout = layout if isinstance(layout, Layout) else load_layout(layout)
        self.name = self.layout.name
        self.size = self.layout.size
        self.step_length = float(step_length)
        self.robot_size = float(robot_size)
        self.turning_radius = float(turning_radius)
        self.turn_angle = math.radians(turn_deg)
        self.cone_angle = math.radians(cone_deg)
        self.reach = float(reach)
        self.threshold = float(threshold)
        self.energy_scale = float(energy_scale)
        self.n_rays = n_rays
        self.dtype = dtype
        self.start_pose = self.layout.start  # (x cm, y cm, heading rad)

        h = self.robot_size / 2
        # Sensor mounting points in the robot frame (forward, left), cm, and facing angles (rad).
        self.sensor_positions = torch.tensor(
            [[side_offset, h], [h, front_spacing], [h, 0.0], [h, -front_spacing],
             [side_offset, -h]],
            dtype=torch.float64,
        )
        self.sensor_angles = torch.tensor([math.pi / 2, 0.0, 0.0, 0.0, -math.pi / 2],
                                          dtype=torch.float64)
        # Midpoint rule over the cone: n_rays rays at the centres of equal angular bins.
        self.ray_width = self.cone_angle / n_rays
        self.ray_offsets = ((torch.arange(n_rays, dtype=torch.float64) + 0.5) * self.ray_width
                            - self.cone_angle / 2)

        self.segments = torch.tensor(self.layout.segments, dtype=torch.float64)  # (S, 4)
        self._build_cells(cell_size)
        self._sp = self.sensor_positions.to(dtype)
        self._angles = (self.sensor_angles[:, None] + self.ray_offsets[None, :]).to(dtype)  # (5, R)
        start = self.make_state(*(torch.tensor([v]) for v in self.start_pose))
        if self._touching(start):
            raise ValueError(f"layout {self.name!r}: the start pose {self.start_pose} touches a "
                             f"wall")
        self._start_cache: dict[int, ArenaState] = {}
        self._fast = c_kernel(self, backend)
        #: the backend in use, ``"c"`` or ``"torch"``
        self.backend = "c" if self._fast is not None else "torch"

    # ------------------------------------------------------------------ construction helpers
    def _build_cells(self, cell_size: float) -> None:
        """Per 10 cm cell, the segments that can matter to a robot centred anywhere in it."""
        h = self.robot_size / 2
        sensor_far = float(self.sensor_positions.norm(dim=1).max()) + self.reach
        turn_far = self.turning_radius + math.hypot(self.turning_radius + h, h)
        forward_far = math.hypot(h + self.step_length, h)
        margin = max(sensor_far, turn_far, forward_far) + 1.0 + cell_size / math.sqrt(2)
        self._cell_size = float(cell_size)
        self._cells, self._n_cells, self.segments_per_cell = geo.cell_table(
            self.segments.numpy(), self.size, cell_size, margin, self.dtype)  # (C, K, 5)

    @property
    def detection_distance(self) -> float:
        """Distance (cm) at which a flat wall facing a sensor head-on reaches the threshold."""
        return geo.detection_distance(self.ray_offsets.numpy(), self.reach, self.ray_width,
                                      self.energy_scale, self.threshold)

    # ------------------------------------------------------------------ state
    def make_state(self, x, y, heading) -> ArenaState:
        """A state at the given poses (cm, cm, radians), counters zero; each argument (B,)."""
        x, y, heading = (torch.as_tensor(v, dtype=self.dtype).reshape(-1) for v in (x, y, heading))
        if not (x.shape == y.shape == heading.shape):
            raise ValueError(f"x, y, heading must have the same shape, got {tuple(x.shape)}, "
                             f"{tuple(y.shape)}, {tuple(heading.shape)}")
        zeros = torch.zeros(x.shape[0], dtype=torch.long)
        return ArenaState(x, y, heading, torch.zeros_like(x), zeros, zeros.clone())

    def free_poses(self, spacing: float | None = None) -> ArenaState:
        """Robot centres on a ``spacing`` cm grid (default 10) outside every obstacle x the eight
        headings reachable from the start heading (a diagnostic: ``spin_check`` in
        :mod:`zltorch.experiment.report`; a pose may still touch a wall)."""
        X, Y, H, ok = geo.pose_grid(float(self.size), spacing or 10.0,
                                    float(self.reset(1).heading[0]), self.layout.obstacles)
        return self.make_state(X, Y, H).select(ok.nonzero().squeeze(1))

    def reset(self, n_agents: int, generator: torch.Generator | None = None, *,
              state: ArenaState | None = None, where: torch.Tensor | None = None) -> ArenaState:
        """All agents at the start pose (§4.3: every trial starts from the same position), or,
        with ``state`` and ``where`` (B,) bool, only the agents where the mask is true.

        ``generator`` is accepted for the common interface; the start is fixed, so it is unused.
        """
        if not isinstance(n_agents, int) or n_agents < 1:
            raise ValueError(f"n_agents must be a positive int, got {n_agents!r}")
        if state is None:
            if where is not None:
                raise ValueError("reset(where=...) needs the state to reset")
            return self._start_state(n_agents)
        b = check_state(state)
        if b != n_agents:
            raise ValueError(f"n_agents={n_agents} does not match the state's batch of {b}")
        if where is None:
            return self._start_state(n_agents)
        if (not isinstance(where, torch.Tensor) or where.dtype != torch.bool
                or tuple(where.shape) != (b,)):
            got = tuple(where.shape) if isinstance(where, torch.Tensor) else type(where).__name__
            raise ValueError(f"where must be a bool tensor of shape ({b},), got {got}")
        # The start state of this batch size is cached for the masked reset (every move of the
        # experiment): torch.where makes new tensors, so the cached ones never leave this method.
        fresh = self._start_cache.get(n_agents)
        if fresh is None:
            if len(self._start_cache) >= 8:
                self._start_cache.clear()
            fresh = self._start_cache[n_agents] = self._start_state(n_agents)
        return state.where(where, fresh)

    def _start_state(self, n: int) -> ArenaState:
        """n agents at the start pose (as ``make_state`` of n copies of it), counters zero."""
        x, y, th = self.start_pose
        full = lambda v: torch.full((n,), v, dtype=self.dtype)  # noqa: E731
        zeros = torch.zeros(n, dtype=torch.long)
        return ArenaState(full(x), full(y), full(th), torch.zeros(n, dtype=self.dtype), zeros,
                          zeros.clone())

    # ------------------------------------------------------------------ geometry
    def _frame(self, state: ArenaState):
        return geo.frame(state.x, state.y, state.heading, self.dtype)

    def _local_segments(self, x: torch.Tensor, y: torch.Tensor, state: ArenaState) -> torch.Tensor:
        """(B, K, 5) candidates of each robot's cell (``state``: for the layouts of multi.py)."""
        return geo.local_segments(self._cells, self._n_cells, self._cell_size, x, y)

    def _layout_of(self, state: ArenaState):
        """Each agent's layout for the C path: None here, one layout (multi.py: (B,) long)."""
        return None

    def robot_corners(self, state: ArenaState) -> torch.Tensor:
        """(B, 4, 2) corners of each robot's square: front-left, front-right, rear-right,
        rear-left."""
        x, y, c, s = self._frame(state)
        return geo.robot_corners(x, y, c, s, self.robot_size / 2, self.dtype)

    def robot_polygon(self, x: float, y: float, heading: float) -> np.ndarray:
        """(4, 2) numpy corners of one robot at a pose, for drawing."""
        st = self.make_state([x], [y], [heading])
        return self.robot_corners(st)[0].double().numpy()

    # ------------------------------------------------------------------ backend dispatch
    def _fast_inputs(self, state: ArenaState):
        """The C path's x, y, heading for ``state``, or None for the torch path (backend.py)."""
        return fast_inputs(self._fast, self.dtype, state)

    def energy(self, state: ArenaState) -> torch.Tensor:
        """(B, 5) sensor energies ``scale * Σ_rays dθ / h`` (§4.2; module docstring)."""
        check_state(state)
        fast = self._fast_inputs(state)
        if fast is not None:
            return self._fast.energy(*fast, self._layout_of(state))
        return self._energy_torch(state)

    def sense(self, state: ArenaState) -> torch.Tensor:
        """(B, 5) bool sensor bits at the current pose: energy above the threshold (Table 1)."""
        check_state(state)
        fast = self._fast_inputs(state)
        if fast is not None:
            return self._fast.sense(*fast, self._layout_of(state))
        return self._energy_torch(state) > self.threshold

    def outcomes(self, state: ArenaState) -> torch.Tensor:
        """(B, 3) bool: whether forward / turn left / turn right would collide from the current
        pose (no move is made). :meth:`step` reports exactly these flags."""
        check_state(state)
        fast = self._fast_inputs(state)
        if fast is not None:
            return self._fast.outcomes(*fast, self._layout_of(state))
        return self._outcomes_torch(state)

    def step(self, state: ArenaState, actions: torch.Tensor, outcomes: torch.Tensor | None = None):
        """Apply one move per agent (§4.1): ``sensors, collided, new_state``.

        ``outcomes`` may pass in ``self.outcomes(state)`` already computed for this state (the
        experiment computes it for the US), which saves recomputing it; it must be that tensor.

        ``actions`` (B,) long in {0 forward, 1 turn left 45°, 2 turn right 45°}. A colliding agent
        stays at its pose before the move (docs/architecture.md); ``collided`` (B,) bool equals
        ``outcomes(state)[b, actions[b]]``; ``sensors`` (B, 5) bool are read at the new pose.
        """
        b = check_state(state)
        fast = self._fast_inputs(state)
        if fast is not None and not counters_fit_c(state, self.dtype):
            fast = None
        if fast is None:
            return self._step_torch(state, actions, outcomes)
        check_batch("actions", actions, b)
        if actions.dtype.is_floating_point or actions.dtype == torch.bool:
            check_actions(actions, b)  # raises the interface's error message
        a = actions if actions.dtype == torch.long else actions.long()
        out = None if outcomes is None else self._check_outcomes(outcomes, b).contiguous()
        args = [t if t.is_contiguous() else t.contiguous()
                for t in (state.distance, state.n_forward, state.n_moves, a)]
        bad, (x, y, th, dist), (nfwd, nmov), collided, sensors = self._fast.step(
            *fast, self._layout_of(state), *args, out)
        if bad >= 0:
            check_actions(actions, b)  # raises: unknown action ...
            raise AssertionError(  # pragma: no cover
                "arena.c rejected an action check_actions accepts")
        return sensors, collided, state.replace(x=x, y=y, heading=th, distance=dist,
                                                n_forward=nfwd, n_moves=nmov)

    @staticmethod
    def _check_outcomes(outcomes, b: int) -> torch.Tensor:
        if (not isinstance(outcomes, torch.Tensor) or outcomes.dtype != torch.bool
                or tuple(outcomes.shape) != (b, 3)):
            got = (tuple(outcomes.shape) if isinstance(outcomes, torch.Tensor)
                   else type(outcomes).__name__)
            raise ValueError(f"outcomes must be the (B, 3) bool tensor from arena.outcomes(state) "
                             f"with B={b}, got {got}")
        return outcomes

    # ------------------------------------------------------------------ torch path (the reference)
    def _energy_torch(self, state: ArenaState) -> torch.Tensor:
        """Batched tensor version of :meth:`energy`."""
        x, y, c, s = self._frame(state)
        return geo.sensor_energy(x, y, c, s, state.heading.to(self.dtype),
                                 self._local_segments(x, y, state), self._sp, self._angles,
                                 self.reach,
                                 self.ray_width, self.energy_scale)

    def _outcomes_torch(self, state: ArenaState) -> torch.Tensor:
        """Batched tensor version of :meth:`outcomes`."""
        x, y, c, s = self._frame(state)
        return geo.move_outcomes(x, y, c, s, self._local_segments(x, y, state), self.robot_size / 2,
                                 self.step_length, self.turning_radius, self.turn_angle,
                                 self.dtype)

    def _touching(self, state: ArenaState) -> bool:
        x, y, c, s = self._frame(state)
        h = self.robot_size / 2
        return bool(geo.rect_hits(x, y, c, s, h, h, self._local_segments(x, y, state)).any())

    def next_poses(self, state: ArenaState) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Poses after each action if nothing were in the way: x, y, heading, each (B, 3)
        (Fig. 3; :func:`zltorch.arena.geometry.next_poses`)."""
        x, y, c, s = self._frame(state)
        return geo.next_poses(x, y, c, s, state.heading.to(self.dtype), self.turning_radius,
                              self.step_length, self.turn_angle)

    def _step_torch(self, state: ArenaState, actions: torch.Tensor,
                    outcomes: torch.Tensor | None = None):
        """Batched tensor version of :meth:`step`."""
        b = check_state(state)
        a = check_actions(actions, b)
        out = self._outcomes_torch(state) if outcomes is None else self._check_outcomes(outcomes, b)
        collided = out.gather(1, a[:, None])[:, 0]
        x, y, th, dist, nfwd = geo.apply_moves(
            state.x.to(self.dtype), state.y.to(self.dtype), state.heading.to(self.dtype),
            state.distance, state.n_forward, a, collided, *self.next_poses(state),
            self.step_length, self.turning_radius * self.turn_angle)
        new = state.replace(x=x, y=y, heading=th, distance=dist, n_forward=nfwd,
                            n_moves=state.n_moves + 1)
        return self._energy_torch(new) > self.threshold, collided, new

    def __getstate__(self) -> dict:
        # the compiled kernel (ctypes objects) is not picklable: rebuilt on unpickling
        d = self.__dict__.copy()
        d["_fast"], d["_start_cache"] = None, {}
        return d

    def __setstate__(self, d: dict) -> None:
        self.__dict__.update(d)
        if self.backend == "c":
            self._fast = c_kernel(self, "auto")
            self.backend = "c" if self._fast is not None else "torch"

    def __repr__(self) -> str:
        return (
            f"RaycastArena(layout={self.name!r}, size={self.size:g} cm, "
            f"step_length={self.step_length:g} cm, segments={self.segments.shape[0]}, "
            f"n_rays={self.n_rays}, detection_distance={self.detection_distance:.2f} cm, "
            f"backend={self.backend!r})"
        )
