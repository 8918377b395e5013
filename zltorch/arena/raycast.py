"""The continuous arena of Gutnisky & Zanutto (2004), §4.1-4.2, Table 1, Figs 2, 3 and 5.

A 200 cm square with eight obstacles and a labyrinth (the layout is a data file, see
:mod:`zltorch.arena.layout`; Fig. 5 is not in the text). The robot is a 10 x 10 cm square with five
IR sensors (Fig. 2): three on the front edge facing forward, one on each side facing out; each has a
60° cone and a 10 cm reach (Table 1, Fig. 5). Three moves (§4.1, Fig. 3): forward by
``step_length``, or a 45° turn about a pivot ``turning_radius`` = 5 cm to the turning side, which
moves the centre of mass by ``2 r sin(22.5°)`` = 3.83 cm.

Sensor energy (§4.2: "each segment is integrated with respect to the inverse square of the
distance"): ``E = scale * ∫ ds / d²`` over the obstacle boundary visible inside the cone and within
the reach. It is computed with a fan of ``n_rays`` rays per cone (midpoint rule in the ray angle
θ); a ray stops at its nearest hit (occlusion), and since ``ds = d dθ / cos(incidence)`` the
contribution of a ray is ``dθ / (d cos(incidence)) = dθ / h`` with ``h`` the perpendicular distance
from the sensor to the line of the segment hit. With ``scale = 1`` and lengths in cm, E is in cm⁻¹
and ``scale = 1.5`` (the default) the 0.1 threshold of Table 1 means a flat wall facing a sensor
head-on is detected from :attr:`RaycastArena.detection_distance` = 9.54 cm (docs/arena.md).

Collisions are exact: a move collides when the robot's square touches a wall segment at any
moment of the move. Forward: the swept 10 x (10 + step) rectangle against each segment
(separating axes). Turn: the square at the start, the arcs traced by its four corners against the
segments, and the arcs traced (in the robot's frame) by the segment end points against the square's
edges; first contact between two convex shapes is always a vertex of one touching the other, so
this misses nothing.

Everything is batched: one tensor computation over agents × cones × rays × segments. Each agent
only looks at the segments listed for its 10 cm cell (every segment that can matter from anywhere in
that cell, precomputed), which keeps the tensors small without changing any result.

Two backends compute the same thing (docs/arena.md, "Fast path"): ``"torch"``, the batched tensor
code below and the reference, and ``"c"``, ``zltorch/kernels/arena.c``, the same arithmetic one agent
at a time (about 25x faster at B = 200). ``backend="auto"`` (the default) uses C where it builds
and otherwise the torch path, with one warning.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from .layout import Layout, load_layout
from .state import ArenaState, check_actions, check_batch, check_state

# Sensor columns (docs/architecture.md): 0 left-facing, 1 front-left, 2 front-centre,
# 3 front-right, 4 right-facing.
SENSOR_NAMES = ("left", "front_left", "front_centre", "front_right", "right")

BACKENDS = ("auto", "torch", "c")
_warned_fallback = False


def _c_kernel(arena: "RaycastArena", backend: str):
    """The compiled fast path for ``arena`` (an ArenaKernel), or None for the torch path."""
    global _warned_fallback
    if backend == "torch":
        return None
    try:
        from ..kernels.arena_kernel import ArenaKernel, unavailable_reason
        reason = unavailable_reason()
        if reason is None:
            return ArenaKernel(arena)
    except Exception as exc:  # import / build / layout surprises: fall back and say why
        reason = f"{type(exc).__name__}: {exc}"
    if backend == "c":
        raise RuntimeError(f"RaycastArena(backend='c'): the C arena kernel is not available ({reason})")
    if not _warned_fallback and os.environ.get("ZLTORCH_NO_ARENA_C", "") in ("", "0"):
        _warned_fallback = True
        warnings.warn(f"zltorch: the C arena kernel is not available ({reason}); RaycastArena uses "
                      f"the pure-torch path instead (same results, about 20x slower).",
                      RuntimeWarning, stacklevel=3)
    return None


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
            [[side_offset, h], [h, front_spacing], [h, 0.0], [h, -front_spacing], [side_offset, -h]],
            dtype=torch.float64,
        )
        self.sensor_angles = torch.tensor([math.pi / 2, 0.0, 0.0, 0.0, -math.pi / 2], dtype=torch.float64)
        # Midpoint rule over the cone: n_rays rays at the centres of equal angular bins.
        self.ray_width = self.cone_angle / n_rays
        self.ray_offsets = (torch.arange(n_rays, dtype=torch.float64) + 0.5) * self.ray_width - self.cone_angle / 2

        self.segments = torch.tensor(self.layout.segments, dtype=torch.float64)  # (S, 4)
        self._build_cells(cell_size)
        self._sp = self.sensor_positions.to(dtype)
        self._angles = (self.sensor_angles[:, None] + self.ray_offsets[None, :]).to(dtype)  # (5, R)
        start = self.make_state(*(torch.tensor([v]) for v in self.start_pose))
        if self._touching(start):
            raise ValueError(f"layout {self.name!r}: the start pose {self.start_pose} touches a wall")
        self._start_cache: dict[int, ArenaState] = {}
        self._fast = _c_kernel(self, backend)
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
        n = max(1, math.ceil(self.size / cell_size))
        self._cell_size, self._n_cells = float(cell_size), n
        seg = self.segments.numpy()
        a, d = seg[:, :2], seg[:, 2:] - seg[:, :2]
        centres = (np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="xy"), -1).reshape(-1, 2) + 0.5) * cell_size
        # distance from each cell centre to each segment, (n*n, S)
        w = centres[:, None, :] - a[None]
        t = np.clip((w * d[None]).sum(-1) / (d * d).sum(-1)[None], 0.0, 1.0)
        dist = np.linalg.norm(w - t[..., None] * d[None], axis=-1)
        near = dist <= margin
        k = max(1, int(near.sum(1).max()))
        # A padding segment far outside the arena: no ray reaches it, no robot touches it.
        far = 1e4 + self.size
        pad = np.array([far, far, far + 1.0, far])
        table = np.tile(pad, (n * n, k, 1))
        for c in range(n * n):
            idx = np.nonzero(near[c])[0]
            table[c, : len(idx)] = seg[idx]
        table = torch.tensor(table, dtype=self.dtype)
        dxy = table[..., 2:] - table[..., :2]
        self._cells = torch.cat([table[..., :2], dxy, 1.0 / dxy.norm(dim=-1, keepdim=True)], dim=-1)  # (C, K, 5)
        self.segments_per_cell = k

    @property
    def detection_distance(self) -> float:
        """Distance (cm) at which a flat wall facing a sensor head-on reaches the threshold."""
        offs = self.ray_offsets.numpy()

        def energy(dist: float) -> float:
            hit = dist / np.cos(offs) <= self.reach
            return self.energy_scale * float(hit.sum()) * self.ray_width / dist

        lo, hi = 1e-3, self.reach
        if energy(hi) >= self.threshold:
            return hi
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if energy(mid) >= self.threshold else (lo, mid)
        return lo

    # ------------------------------------------------------------------ state
    def make_state(self, x, y, heading) -> ArenaState:
        """A state at the given poses (cm, cm, radians), counters zero; each argument (B,)."""
        x, y, heading = (torch.as_tensor(v, dtype=self.dtype).reshape(-1) for v in (x, y, heading))
        if not (x.shape == y.shape == heading.shape):
            raise ValueError(f"x, y, heading must have the same shape, got {tuple(x.shape)}, {tuple(y.shape)}, {tuple(heading.shape)}")
        zeros = torch.zeros(x.shape[0], dtype=torch.long)
        return ArenaState(x, y, heading, torch.zeros_like(x), zeros, zeros.clone())

    def reset(self, n_agents: int, generator: torch.Generator | None = None, *, state: ArenaState | None = None, where: torch.Tensor | None = None) -> ArenaState:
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
        if not isinstance(where, torch.Tensor) or where.dtype != torch.bool or tuple(where.shape) != (b,):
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
        return ArenaState(full(x), full(y), full(th), torch.zeros(n, dtype=self.dtype), zeros, zeros.clone())

    # ------------------------------------------------------------------ geometry
    def _frame(self, state: ArenaState):
        x, y, th = (t.to(self.dtype) for t in (state.x, state.y, state.heading))
        return x, y, torch.cos(th), torch.sin(th)

    def _local_segments(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        n = self._n_cells
        ix = torch.clamp((x / self._cell_size).long(), 0, n - 1)
        iy = torch.clamp((y / self._cell_size).long(), 0, n - 1)
        return self._cells[iy * n + ix]  # (B, K, 5): ax, ay, dx, dy, 1/len

    def robot_corners(self, state: ArenaState) -> torch.Tensor:
        """(B, 4, 2) corners of each robot's square: front-left, front-right, rear-right, rear-left."""
        x, y, c, s = self._frame(state)
        h = self.robot_size / 2
        f = torch.tensor([1.0, 1.0, -1.0, -1.0], dtype=self.dtype) * h
        l = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=self.dtype) * h
        cx = x[:, None] + f * c[:, None] - l * s[:, None]
        cy = y[:, None] + f * s[:, None] + l * c[:, None]
        return torch.stack([cx, cy], dim=-1)

    def robot_polygon(self, x: float, y: float, heading: float) -> np.ndarray:
        """(4, 2) numpy corners of one robot at a pose, for drawing."""
        st = self.make_state([x], [y], [heading])
        return self.robot_corners(st)[0].double().numpy()

    # ------------------------------------------------------------------ backend dispatch
    def _fast_inputs(self, state: ArenaState):
        """x, y, heading as contiguous CPU tensors of the arena dtype for the C path, or None
        (torch backend, other devices, or tensors that require grad: the torch path)."""
        if self._fast is None:
            return None
        out = []
        for t in (state.x, state.y, state.heading):
            if t.device.type != "cpu" or t.requires_grad:
                return None
            if t.dtype != self.dtype:
                t = t.to(self.dtype)
            out.append(t if t.is_contiguous() else t.contiguous())
        return out

    def energy(self, state: ArenaState) -> torch.Tensor:
        """(B, 5) sensor energies ``scale * Σ_rays dθ / h`` (§4.2; module docstring)."""
        check_state(state)
        fast = self._fast_inputs(state)
        if fast is not None:
            return self._fast.energy(*fast)
        return self._energy_torch(state)

    def sense(self, state: ArenaState) -> torch.Tensor:
        """(B, 5) bool sensor bits at the current pose: energy above the threshold (Table 1)."""
        check_state(state)
        fast = self._fast_inputs(state)
        if fast is not None:
            return self._fast.sense(*fast)
        return self._energy_torch(state) > self.threshold

    def outcomes(self, state: ArenaState) -> torch.Tensor:
        """(B, 3) bool: whether forward / turn left / turn right would collide from the current
        pose (no move is made). :meth:`step` reports exactly these flags."""
        check_state(state)
        fast = self._fast_inputs(state)
        if fast is not None:
            return self._fast.outcomes(*fast)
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
        if fast is not None and not (
            state.distance.dtype == self.dtype and state.n_forward.dtype == torch.long
            and state.n_moves.dtype == torch.long and state.distance.device.type == "cpu"
        ):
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
        bad, (x, y, th, dist), (nfwd, nmov), collided, sensors = self._fast.step(*fast, *args, out)
        if bad >= 0:
            check_actions(actions, b)  # raises: unknown action ...
            raise AssertionError("arena.c rejected an action check_actions accepts")  # pragma: no cover
        return sensors, collided, ArenaState(x=x, y=y, heading=th, distance=dist, n_forward=nfwd, n_moves=nmov)

    @staticmethod
    def _check_outcomes(outcomes, b: int) -> torch.Tensor:
        if not isinstance(outcomes, torch.Tensor) or outcomes.dtype != torch.bool or tuple(outcomes.shape) != (b, 3):
            got = tuple(outcomes.shape) if isinstance(outcomes, torch.Tensor) else type(outcomes).__name__
            raise ValueError(f"outcomes must be the (B, 3) bool tensor from arena.outcomes(state) with B={b}, got {got}")
        return outcomes

    # ------------------------------------------------------------------ torch path (the reference)
    def _energy_torch(self, state: ArenaState) -> torch.Tensor:
        """Batched tensor version of :meth:`energy`."""
        x, y, c, s = self._frame(state)
        sp = self._sp
        ox = x[:, None] + sp[:, 0] * c[:, None] - sp[:, 1] * s[:, None]  # (B, 5)
        oy = y[:, None] + sp[:, 0] * s[:, None] + sp[:, 1] * c[:, None]
        ang = state.heading.to(self.dtype)[:, None, None] + self._angles  # (B, 5, R)
        ux, uy = torch.cos(ang)[..., None], torch.sin(ang)[..., None]  # (B, 5, R, 1)
        seg = self._local_segments(x, y)
        ax, ay, dx, dy, inv = (seg[:, None, :, i] for i in range(5))  # (B, 1, K)
        wx, wy = ax - ox[..., None], ay - oy[..., None]  # (B, 5, K): segment start from sensor
        num_t = (wx * dy - wy * dx)[:, :, None, :]  # (B, 5, 1, K)
        dx, dy = dx[:, :, None, :], dy[:, :, None, :]
        denom = ux * dy - uy * dx  # (B, 5, R, K)
        num_s = wx[:, :, None, :] * uy - wy[:, :, None, :] * ux
        # t: distance along the ray, s: position on the segment (O + t u = A + s D). A ray
        # parallel to a segment gives inf or nan here, and every comparison below is then false.
        t = num_t / denom
        s = num_s / denom
        hit = (t > 0) & (t <= self.reach) & (s >= 0) & (s <= 1)
        t = t.masked_fill(~hit, math.inf)
        tmin, idx = t.min(dim=-1)  # (B, 5, R): nearest hit per ray (occlusion)
        h_line = (num_t.abs() * inv[:, :, None, :]).expand_as(t)  # perpendicular distance to each line
        h_sel = torch.gather(h_line, -1, idx[..., None])[..., 0]
        contrib = torch.where(torch.isfinite(tmin), self.ray_width / h_sel, torch.zeros_like(tmin))
        return self.energy_scale * contrib.sum(dim=-1)

    @staticmethod
    def _rect_hits(cx, cy, c, s, hf, hl, seg) -> torch.Tensor:
        """Whether the rectangle (centre cx, cy; axes (c, s) and (-s, c); half sides hf, hl),
        shapes (B,), touches any of the segments ``seg`` (B, K, 5). Separating axes; (B,) bool."""
        ax, ay, dx, dy, inv = seg.unbind(-1)
        rx, ry = ax - cx[:, None], ay - cy[:, None]
        c, s = c[:, None], s[:, None]
        f1, l1 = rx * c + ry * s, -rx * s + ry * c
        f2, l2 = f1 + dx * c + dy * s, l1 - dx * s + dy * c
        ov_f = (torch.maximum(f1, f2) >= -hf) & (torch.minimum(f1, f2) <= hf)
        ov_l = (torch.maximum(l1, l2) >= -hl) & (torch.minimum(l1, l2) <= hl)
        nx, ny = -dy * inv, dx * inv
        ov_n = (rx * nx + ry * ny).abs() <= hf * (nx * c + ny * s).abs() + hl * (-nx * s + ny * c).abs()
        return (ov_f & ov_l & ov_n).any(dim=-1)

    @staticmethod
    def _arc_hits(px, py, vx, vy, ex, ey, sign, ax, ay, dx, dy) -> torch.Tensor:
        """Whether the arc about (px, py) from vector v to vector e (turning with ``sign``, less
        than 180°) meets the segment a + u d, u in [0, 1]. All arguments broadcast; bool."""
        wx, wy = ax - px, ay - py
        a = dx * dx + dy * dy
        b = dx * wx + dy * wy
        cq = wx * wx + wy * wy - (vx * vx + vy * vy)
        disc = b * b - a * cq
        sq = torch.sqrt(torch.clamp(disc, min=0.0))
        out = torch.zeros_like(disc, dtype=torch.bool)
        for root in ((-b - sq) / a, (-b + sq) / a):
            qx, qy = wx + root * dx, wy + root * dy
            inside = (sign * (vx * qy - vy * qx) >= 0) & (sign * (qx * ey - qy * ex) >= 0)
            out = out | ((disc >= 0) & (root >= 0) & (root <= 1) & inside)
        return out

    def _outcomes_torch(self, state: ArenaState) -> torch.Tensor:
        """Batched tensor version of :meth:`outcomes`."""
        x, y, c, s = self._frame(state)
        seg = self._local_segments(x, y)  # (B, K, 5)
        h, st = self.robot_size / 2, self.step_length
        # Forward: the swept 10 x (10 + step) rectangle.
        fwd = self._rect_hits(x + 0.5 * st * c, y + 0.5 * st * s, c, s, h + 0.5 * st, h, seg)
        start = self._rect_hits(x, y, c, s, h, h, seg)
        # Turns, left (sign +1) and right (sign -1) stacked on dim 1.
        sign = torch.tensor([1.0, -1.0], dtype=self.dtype)[None, :]  # (1, 2)
        r = self.turning_radius
        px = x[:, None] - sign * r * s[:, None]  # pivot = centre + sign * r * left, (B, 2)
        py = y[:, None] + sign * r * c[:, None]
        cosd, sind = math.cos(self.turn_angle), math.sin(self.turn_angle)
        corners = self.robot_corners(state)  # (B, 4, 2)
        # Corner arcs against the wall segments: (B, 2, 4, K).
        vx = corners[:, None, :, 0] - px[:, :, None]
        vy = corners[:, None, :, 1] - py[:, :, None]
        ex, ey = vx * cosd - sign[..., None] * vy * sind, sign[..., None] * vx * sind + vy * cosd
        P = lambda t: t[:, :, None, None]  # noqa: E731  (B, 2) -> (B, 2, 1, 1)
        S = lambda t: t[:, None, None, :]  # noqa: E731  (B, K) -> (B, 1, 1, K)
        V = lambda t: t[..., None]  # noqa: E731  (B, 2, 4) -> (B, 2, 4, 1)
        ax, ay, dx, dy = seg[..., 0], seg[..., 1], seg[..., 2], seg[..., 3]
        sg = sign[:, :, None, None]
        corner_hit = self._arc_hits(P(px), P(py), V(vx), V(vy), V(ex), V(ey), sg, S(ax), S(ay), S(dx), S(dy))
        # Segment end points, rotating the other way in the robot's frame, against the square's
        # edges: (B, 2, 2K, 4).
        qx = torch.cat([ax, ax + dx], dim=1)  # (B, 2K)
        qy = torch.cat([ay, ay + dy], dim=1)
        wx, wy = qx[:, None, :] - px[:, :, None], qy[:, None, :] - py[:, :, None]  # (B, 2, 2K)
        fx, fy = wx * cosd + sign[..., None] * wy * sind, -sign[..., None] * wx * sind + wy * cosd
        e0 = corners  # edges corner i -> corner i+1
        e1 = torch.roll(corners, -1, dims=1)
        E = lambda t: t[:, None, None, :]  # noqa: E731  (B, 4) -> (B, 1, 1, 4)
        end_hit = self._arc_hits(
            P(px), P(py), wx[..., None], wy[..., None], fx[..., None], fy[..., None], -sg,
            E(e0[..., 0]), E(e0[..., 1]), E(e1[..., 0] - e0[..., 0]), E(e1[..., 1] - e0[..., 1]),
        )
        turn = corner_hit.flatten(2).any(-1) | end_hit.flatten(2).any(-1) | start[:, None]  # (B, 2)
        return torch.cat([(fwd | start)[:, None], turn], dim=1)

    def _touching(self, state: ArenaState) -> bool:
        x, y, c, s = self._frame(state)
        h = self.robot_size / 2
        return bool(self._rect_hits(x, y, c, s, h, h, self._local_segments(x, y)).any())

    def next_poses(self, state: ArenaState) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Poses after each action if nothing were in the way: x, y, heading, each (B, 3).

        Fig. 3: forward moves the centre by ``step_length`` along the heading; a turn rotates the
        robot by 45° about the pivot ``turning_radius`` to the turning side, so the centre moves
        ``r (l - l')`` (left unit vector before and after), 2 r sin(22.5°) = 3.83 cm.
        """
        x, y, c, s = self._frame(state)
        th = state.heading.to(self.dtype)
        r, st, d = self.turning_radius, self.step_length, self.turn_angle
        thl, thr = th + d, th - d
        lx, ly = -s, c
        xl = x + r * (lx + torch.sin(thl))
        yl = y + r * (ly - torch.cos(thl))
        xr = x - r * (lx + torch.sin(thr))
        yr = y - r * (ly - torch.cos(thr))
        two_pi = 2 * math.pi
        nx = torch.stack([x + st * c, xl, xr], dim=1)
        ny = torch.stack([y + st * s, yl, yr], dim=1)
        nh = torch.stack([th, torch.remainder(thl, two_pi), torch.remainder(thr, two_pi)], dim=1)
        return nx, ny, nh

    def _step_torch(self, state: ArenaState, actions: torch.Tensor, outcomes: torch.Tensor | None = None):
        """Batched tensor version of :meth:`step`."""
        b = check_state(state)
        a = check_actions(actions, b)
        out = self._outcomes_torch(state) if outcomes is None else self._check_outcomes(outcomes, b)
        collided = out.gather(1, a[:, None])[:, 0]
        nx, ny, nh = self.next_poses(state)
        pick = a[:, None]
        x = torch.where(collided, state.x.to(self.dtype), nx.gather(1, pick)[:, 0])
        y = torch.where(collided, state.y.to(self.dtype), ny.gather(1, pick)[:, 0])
        th = torch.where(collided, state.heading.to(self.dtype), nh.gather(1, pick)[:, 0])
        moved = ~collided
        fwd = moved & (a == 0)
        travelled = torch.where(a == 0, self.step_length, self.turning_radius * self.turn_angle)
        new = ArenaState(
            x=x, y=y, heading=th,
            distance=state.distance + torch.where(moved, travelled, 0.0).to(state.distance.dtype),
            n_forward=state.n_forward + fwd.long(),
            n_moves=state.n_moves + 1,
        )
        return self._energy_torch(new) > self.threshold, collided, new

    def __getstate__(self) -> dict:
        # the compiled kernel (ctypes objects) is not picklable: rebuilt on unpickling
        d = self.__dict__.copy()
        d["_fast"], d["_start_cache"] = None, {}
        return d

    def __setstate__(self, d: dict) -> None:
        self.__dict__.update(d)
        if self.backend == "c":
            self._fast = _c_kernel(self, "auto")
            self.backend = "c" if self._fast is not None else "torch"

    def __repr__(self) -> str:
        return (
            f"RaycastArena(layout={self.name!r}, size={self.size:g} cm, step_length={self.step_length:g} cm, "
            f"segments={self.segments.shape[0]}, n_rays={self.n_rays}, detection_distance={self.detection_distance:.2f} cm, "
            f"backend={self.backend!r})"
        )
