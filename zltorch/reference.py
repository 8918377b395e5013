"""The slow references: plain-Python transcriptions, written from the paper and docs/model.md /
docs/arena.md rather than from the batched code, that the tests check the batched and compiled
paths against and the benchmarks time beside them. Nothing in zltorch uses this module.

* :class:`ScalarZL`: ONE agent of the ZL network, Eqs. 1-9 of Gutnisky & Zanutto (2004) step by
  step and one Table 2 move (:meth:`ScalarZL.move`); :func:`agent_dict` and :func:`options` read
  one agent's numbers and the reading options out of a ``ZLParams``; :func:`scalar_move_batch`
  runs one move of the first ``n`` agents of a batched state, one :class:`ScalarZL` each.
* :func:`reference_energy`: the raycast sensor energies (§4.2) with every pose, sensor, ray and
  segment a Python loop; :func:`wholly_clear`, an independent end-pose overlap check, and
  :func:`random_clear_poses`, poses near walls and anywhere that are wholly clear.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from zltorch.arena import RaycastArena

__all__ = ["ScalarZL", "agent_dict", "options", "scalar_move_batch", "reference_energy",
           "wholly_clear", "random_clear_poses", "robot_square",
           "segments_cross", "point_in_polygon"]


# ----------------------------------------------------------------------------- ZL, Eqs. 1-9
class ScalarZL:
    """One agent. ``p`` is a dict of plain floats (the numeric ZLParams fields of this agent),
    ``opt`` a dict of the options (w_bound, trace_reset, no_response, response_steps, ...)."""

    def __init__(self, n_cs, n_r, p, opt, aversive=True):
        self.n_cs, self.n_r, self.p, self.opt, self.aversive = n_cs, n_r, p, opt, aversive
        self.t_cs = [0.0] * n_cs
        self.t_us = 0.0
        self.t_r = [0.0] * n_r
        self.vx = [0.0] * (n_cs + n_r)
        self.w = [[p["w_init"]] * (2 + n_cs) for _ in range(n_r)]
        self.active = -1      # response being executed
        self.left = 0         # steps of it still to come

    def reset_traces(self):
        self.t_cs = [0.0] * self.n_cs
        self.t_us = 0.0
        self.t_r = [0.0] * self.n_r
        self.active, self.left = -1, 0

    def step(self, cs, us, noise, pick, noise_level=0.0, can_respond=True, override=-1,
             force=False):
        """One time step; returns (P, [Y_j], response started or -1)."""
        p = self.p
        eps, beta = p["epsilon"], p["beta"]
        # R_j(n): 1 for the response being executed (triggered at an earlier step).
        executing = self.left > 0
        r_now = [1.0 if (executing and j == self.active) else 0.0 for j in range(self.n_r)]
        # Eq. 1 / Eq. 2 for every CS and for the US.
        for i in range(self.n_cs):
            if cs[i] > 0:
                self.t_cs[i] = self.t_cs[i] * (1 - eps) + eps * cs[i]
            else:
                self.t_cs[i] = self.t_cs[i] * (1 - beta)
        if us > 0:
            self.t_us = self.t_us * (1 - eps) + eps * us
        else:
            self.t_us = self.t_us * (1 - beta)
        # Eq. 3
        for j in range(self.n_r):
            self.t_r[j] = self.t_r[j] * (1 - beta) + eps * (1 - self.t_r[j]) * r_now[j]
        traces = self.t_cs + self.t_r
        # Eq. 7, then Eq. 4 and Eq. 5
        v = [2.0 / (1.0 + math.exp(-p["kappa"] * a)) - 1.0 for a in self.vx]
        x = p["v_us"] * self.t_us
        for k in range(len(traces)):
            x += v[k] * traces[k]
        P = p["xi"] / (1.0 + math.exp(-p["nu"] * (x - p["sigma"])))
        # Eq. 6, VX bounded by ±vx_max
        eta = p["eta_i"] if us > 0 else p["eta_d"]
        for k in range(len(traces)):
            a = self.vx[k] + eta * traces[k] * (us - x)
            self.vx[k] = max(-p["vx_max"], min(p["vx_max"], a))
        # Eq. 8 with the weights of step n-1
        q = [P, self.t_us] + list(self.t_cs)
        y = []
        for j in range(self.n_r):
            s = sum(self.w[j][k] * q[k] for k in range(len(q)))
            y.append(s + noise_level * noise[j])
        # execution: one response at a time, the largest Y above mu
        started = -1
        if executing:
            self.left -= 1
            if self.left == 0:
                self.active = -1
        elif can_respond and (force or max(y) > p["mu"]):
            best = max(range(self.n_r), key=lambda j: (y[j], -j))
            started = override if override >= 0 else best
            self.active, self.left = started, self.opt["response_steps"]
        # Eq. 9 for the single picked neuron
        if P < p["omega"]:
            lam = p["lambda_pos"] if self.aversive else -p["lambda_pos"]
        else:
            lam = -p["lambda_neg"] if self.aversive else p["lambda_neg"]
        j = pick
        for k in range(len(q)):
            a = p["psi"] * self.w[j][k] + p["phi"] * lam * q[k] * self.t_r[j]
            if self.opt["w_bound"] == "clip":
                a = max(-p["w_max"], min(p["w_max"], a))
            self.w[j][k] = a
        return P, y, started

    def move(self, cs, us_if, noise, pick, random_move, random_response):
        """One move of Table 2 (steps 0..move_steps-1). noise[t][j], pick[t]. Returns
        (response, us_delivered)."""
        o, p = self.opt, self.p
        if o["trace_reset"] == "move":
            self.reset_traces()
        responded, response, us_value, us_start = False, -1, 0.0, None
        for t in range(o["move_steps"]):
            cs_t = cs if t < o["cs_steps"] else [0.0] * self.n_cs
            us_t = 0.0
            if us_start is not None and us_start <= t < us_start + o["us_steps"]:
                us_t = us_value
            level = p["explore_noise"] if (t >= o["explore_noise_step"] and not responded) else 0.0
            force = (t == o["cs_steps"] - 1 and not responded and o["no_response"] == "random")
            override = random_response if (random_move or force) else -1
            _, _, started = self.step(cs_t, us_t, noise[t], pick[t], level,
                                      can_respond=(t < o["cs_steps"] and not responded),
                                      override=override, force=force)
            if started >= 0:
                responded, response = True, started
                us_value = us_if[started]
                us_start = t + 1 + o["response_steps"]
        return response, responded and us_value > 0


def agent_dict(params, b: int) -> dict:
    """Agent ``b``'s numbers of a ``ZLParams`` (every numeric field) as plain floats."""
    import torch

    from zltorch.params import NUMERIC_FIELDS
    return {name: float(getattr(params, name)[b]) if isinstance(getattr(params, name), torch.Tensor)
            else float(getattr(params, name)) for name in NUMERIC_FIELDS}


def options(params) -> dict:
    """The reading options and the move timeline of a ``ZLParams``, as :class:`ScalarZL` takes
    them."""
    return {k: getattr(params, k) for k in ("w_bound", "trace_reset", "no_response", "move_steps",
                                             "cs_steps", "response_steps", "us_steps",
                                             "explore_noise_step")}


def scalar_move_batch(params, state, cs, us_if, rand, n: int, aversive: bool = True) -> list:
    """One move of the first ``n`` agents of a batched state (``zltorch.network.ZLState``), each
    by its own :class:`ScalarZL` started from that agent's state, with the same random numbers
    (``zltorch.network_move.MoveRandom``); returns [(response, us_delivered)] per agent. Lists of
    floats, as a naive port would run it."""
    n_cs, n_r = cs.shape[1], us_if.shape[1]
    opt = options(params)
    noise = rand.noise[:, :n].double().permute(1, 0, 2).tolist()     # (n, S, n_r)
    pick = rand.pick[:, :n].t().tolist()
    rm, rr = rand.random_move[:n].tolist(), rand.random_response[:n].tolist()
    csl, usl = cs[:n].double().tolist(), us_if[:n].double().tolist()
    out = []
    for b in range(n):
        agent = ScalarZL(n_cs, n_r, agent_dict(params, b), opt, aversive)
        agent.t_cs, agent.t_us = state.t_cs[b].tolist(), float(state.t_us[b])
        agent.t_r, agent.vx, agent.w = state.t_r[b].tolist(), state.vx[b].tolist(), \
            state.w[b].tolist()
        agent.active, agent.left = int(state.r_active[b]), int(state.r_left[b])
        out.append(agent.move(csl[b], usl[b], noise[b], pick[b], bool(rm[b]), int(rr[b])))
    return out


# ----------------------------------------------------------------------------- raycast, §4.2
def reference_energy(arena: RaycastArena, poses) -> np.ndarray:
    """Plain loops: for each pose, sensor and ray, the nearest hit over all segments; the ray adds
    ``dθ / h`` (h: perpendicular distance from the sensor to the hit segment's line)."""
    segs = arena.segments.tolist()
    sensors = arena.sensor_positions.tolist()
    faces = arena.sensor_angles.tolist()
    offs = arena.ray_offsets.tolist()
    out = np.zeros((len(poses), 5))
    for b, (x, y, th) in enumerate(poses):
        c, s = math.cos(th), math.sin(th)
        for k, ((pf, pl), face) in enumerate(zip(sensors, faces)):
            ox, oy = x + pf * c - pl * s, y + pf * s + pl * c
            # Skip segments that are certainly out of reach (cheap and does not change the result).
            near = []
            for ax, ay, bx, by in segs:
                r = arena.reach
                if (min(ax, bx) - r <= ox <= max(ax, bx) + r
                        and min(ay, by) - r <= oy <= max(ay, by) + r):
                    near.append((ax, ay, bx, by))
            total = 0.0
            for off in offs:
                ux, uy = math.cos(th + face + off), math.sin(th + face + off)
                best_t, best_h = math.inf, None
                for ax, ay, bx, by in near:
                    dx, dy = bx - ax, by - ay
                    den = ux * dy - uy * dx
                    if den == 0.0:
                        continue
                    wx, wy = ax - ox, ay - oy
                    t = (wx * dy - wy * dx) / den
                    u = (wx * uy - wy * ux) / den
                    if 0.0 < t <= arena.reach and 0.0 <= u <= 1.0 and t < best_t:
                        best_t = t
                        best_h = abs(wx * dy - wy * dx) / math.hypot(dx, dy)
                if best_h is not None:
                    total += arena.ray_width / best_h
            out[b, k] = arena.energy_scale * total
    return out


def robot_square(x, y, th, half=5.0):
    """The corners of the robot's square (half side ``half``) at pose (x, y, th)."""
    c, s = math.cos(th), math.sin(th)
    corners = ((half, half), (half, -half), (-half, -half), (-half, half))   # (forward, left)
    return [(x + f * c - lt * s, y + f * s + lt * c) for f, lt in corners]


def _orient(a, b, c):
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def segments_cross(p1, p2, q1, q2) -> bool:
    """Whether the segments p1-p2 and q1-q2 cross or touch."""
    d1, d2 = _orient(q1, q2, p1), _orient(q1, q2, p2)
    d3, d4 = _orient(p1, p2, q1), _orient(p1, p2, q2)
    if ((d1 > 0 > d2) or (d1 < 0 < d2)) and ((d3 > 0 > d4) or (d3 < 0 < d4)):
        return True

    def on(a, b, p):
        return (abs(_orient(a, b, p)) < 1e-9
                and min(a[0], b[0]) - 1e-9 <= p[0] <= max(a[0], b[0]) + 1e-9
                and min(a[1], b[1]) - 1e-9 <= p[1] <= max(a[1], b[1]) + 1e-9)

    return on(q1, q2, p1) or on(q1, q2, p2) or on(p1, p2, q1) or on(p1, p2, q2)


def point_in_polygon(poly, p) -> bool:
    """Whether point p lies inside the polygon ``poly`` (a list of corners; even-odd rule)."""
    x, y, inside = p[0], p[1], False
    for i in range(len(poly)):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % len(poly)]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def wholly_clear(arena: RaycastArena, x, y, th) -> bool:
    """Independent check: the robot's square touches no segment and lies in no obstacle."""
    sq = robot_square(x, y, th, arena.robot_size / 2)
    edges = [(sq[i], sq[(i + 1) % 4]) for i in range(4)]
    for ax, ay, bx, by in arena.segments.tolist():
        a, b = (ax, ay), (bx, by)
        if (point_in_polygon(sq, a) or point_in_polygon(sq, b)
                or any(segments_cross(a, b, p, q) for p, q in edges)):
            return False
    if not (0 < x < arena.size and 0 < y < arena.size):
        return False
    return not any(point_in_polygon(poly, (x, y)) for poly in arena.layout.obstacles)


def random_clear_poses(arena: RaycastArena, n: int, seed: int) -> list[tuple[float, float, float]]:
    """Poses near walls (within 12 cm of a random segment point) and anywhere, all wholly clear."""
    rng = np.random.default_rng(seed)
    segs = arena.segments.numpy()
    out = []
    while len(out) < n:
        if rng.random() < 0.8:
            ax, ay, bx, by = segs[rng.integers(len(segs))]
            u = rng.random()
            x = ax + u * (bx - ax) + rng.uniform(-12, 12)
            y = ay + u * (by - ay) + rng.uniform(-12, 12)
        else:
            x, y = rng.uniform(0, arena.size, 2)
        th = rng.uniform(-math.pi, math.pi)
        if wholly_clear(arena, x, y, th):
            out.append((x, y, th))
    return out
