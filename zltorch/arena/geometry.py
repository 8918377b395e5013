"""The raycast arena's geometry as pure functions of tensors (:class:`.raycast.RaycastArena` is a
thin class over them: the layout, the parameters, the backend).

Conventions: a pose is ``x, y`` (cm) and the heading's ``c = cos``, ``s = sin`` (the robot's
*frame*, :func:`frame`); wall segments are rows ``ax, ay, dx, dy, 1/len`` (start, direction and
inverse length), ``seg`` (B, K, 5) being the K candidate segments of each robot's 10 cm cell
(:func:`cell_table`, :func:`local_segments`). These functions are the reference the C kernel
(``zltorch/kernels/arena.c``) reproduces operation for operation.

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
"""

from __future__ import annotations

import math

import numpy as np
import torch


def frame(x: torch.Tensor, y: torch.Tensor, heading: torch.Tensor, dtype: torch.dtype):
    """``x, y, cos(heading), sin(heading)`` in ``dtype``, each (B,)."""
    x, y, th = (t.to(dtype) for t in (x, y, heading))
    return x, y, torch.cos(th), torch.sin(th)


def cell_table(segments: np.ndarray, size: float, cell_size: float, margin: float,
               dtype: torch.dtype) -> tuple[torch.Tensor, int, int]:
    """Per ``cell_size`` cell of the ``size`` square, the segments within ``margin`` of its centre
    (every segment that can matter to a robot centred anywhere in it): ``(cells (n*n, K, 5), n,
    K)``, rows padded with a segment far outside the arena (no ray reaches it, no robot touches
    it). Cell ``iy * n + ix``."""
    n = max(1, math.ceil(size / cell_size))
    seg = segments
    a, d = seg[:, :2], seg[:, 2:] - seg[:, :2]
    centres = (np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="xy"), -1)
               .reshape(-1, 2) + 0.5) * cell_size
    # distance from each cell centre to each segment, (n*n, S)
    w = centres[:, None, :] - a[None]
    t = np.clip((w * d[None]).sum(-1) / (d * d).sum(-1)[None], 0.0, 1.0)
    dist = np.linalg.norm(w - t[..., None] * d[None], axis=-1)
    near = dist <= margin
    k = max(1, int(near.sum(1).max()))
    far = 1e4 + size
    pad = np.array([far, far, far + 1.0, far])
    table = np.tile(pad, (n * n, k, 1))
    for c in range(n * n):
        idx = np.nonzero(near[c])[0]
        table[c, : len(idx)] = seg[idx]
    table = torch.tensor(table, dtype=dtype)
    dxy = table[..., 2:] - table[..., :2]
    cells = torch.cat([table[..., :2], dxy, 1.0 / dxy.norm(dim=-1, keepdim=True)], dim=-1)
    return cells, n, k


def local_segments(cells: torch.Tensor, n_cells: int, cell_size: float, x: torch.Tensor,
                   y: torch.Tensor, layout: torch.Tensor | None = None) -> torch.Tensor:
    """(B, K, 5) candidate segments of each robot's cell (:func:`cell_table`); with ``layout``
    (B,) long, of its layout's block of ``n_cells**2`` rows (several layouts, multi.py)."""
    n = n_cells
    ix = torch.clamp((x / cell_size).long(), 0, n - 1)
    iy = torch.clamp((y / cell_size).long(), 0, n - 1)
    if layout is not None:
        return cells[layout * (n * n) + iy * n + ix]
    return cells[iy * n + ix]  # (B, K, 5): ax, ay, dx, dy, 1/len


def robot_corners(x, y, c, s, half: float, dtype: torch.dtype) -> torch.Tensor:
    """(B, 4, 2) corners of each robot's square (half side ``half``): front-left, front-right,
    rear-right, rear-left."""
    f = torch.tensor([1.0, 1.0, -1.0, -1.0], dtype=dtype) * half
    l = torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=dtype) * half  # noqa: E741
    cx = x[:, None] + f * c[:, None] - l * s[:, None]
    cy = y[:, None] + f * s[:, None] + l * c[:, None]
    return torch.stack([cx, cy], dim=-1)


def sensor_energy(x, y, c, s, heading, seg, sensor_xy, angles, reach: float, ray_width: float,
                  scale: float) -> torch.Tensor:
    """(B, 5) energies ``scale * Σ_rays dθ / h`` (§4.2): ``sensor_xy`` (5, 2) mounting points in
    the robot frame (forward, left), ``angles`` (5, R) ray directions relative to the heading,
    ``heading`` (B,) in the arena dtype; a ray stops at its nearest hit within ``reach``."""
    sp = sensor_xy
    ox = x[:, None] + sp[:, 0] * c[:, None] - sp[:, 1] * s[:, None]  # (B, 5)
    oy = y[:, None] + sp[:, 0] * s[:, None] + sp[:, 1] * c[:, None]
    ang = heading[:, None, None] + angles  # (B, 5, R)
    ux, uy = torch.cos(ang)[..., None], torch.sin(ang)[..., None]  # (B, 5, R, 1)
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
    hit = (t > 0) & (t <= reach) & (s >= 0) & (s <= 1)
    t = t.masked_fill(~hit, math.inf)
    tmin, idx = t.min(dim=-1)  # (B, 5, R): nearest hit per ray (occlusion)
    h_line = (num_t.abs() * inv[:, :, None, :]).expand_as(t)  # perpendicular distance to each line
    h_sel = torch.gather(h_line, -1, idx[..., None])[..., 0]
    contrib = torch.where(torch.isfinite(tmin), ray_width / h_sel, torch.zeros_like(tmin))
    return scale * contrib.sum(dim=-1)


def rect_hits(cx, cy, c, s, hf, hl, seg) -> torch.Tensor:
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
    ov_n = ((rx * nx + ry * ny).abs()
            <= hf * (nx * c + ny * s).abs() + hl * (-nx * s + ny * c).abs())
    return (ov_f & ov_l & ov_n).any(dim=-1)


def arc_hits(px, py, vx, vy, ex, ey, sign, ax, ay, dx, dy) -> torch.Tensor:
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


def move_outcomes(x, y, c, s, seg, half: float, step: float, turning_radius: float,
                  turn_angle: float, dtype: torch.dtype) -> torch.Tensor:
    """(B, 3) bool: whether forward / turn left / turn right would collide (module docstring: the
    swept rectangle forward; for the turns the square at the start, the corners' arcs against the
    segments and the segments' end points' arcs against the edges)."""
    h, st = half, step
    # Forward: the swept 10 x (10 + step) rectangle.
    fwd = rect_hits(x + 0.5 * st * c, y + 0.5 * st * s, c, s, h + 0.5 * st, h, seg)
    start = rect_hits(x, y, c, s, h, h, seg)
    # Turns, left (sign +1) and right (sign -1) stacked on dim 1.
    sign = torch.tensor([1.0, -1.0], dtype=dtype)[None, :]  # (1, 2)
    r = turning_radius
    px = x[:, None] - sign * r * s[:, None]  # pivot = centre + sign * r * left, (B, 2)
    py = y[:, None] + sign * r * c[:, None]
    cosd, sind = math.cos(turn_angle), math.sin(turn_angle)
    corners = robot_corners(x, y, c, s, half, dtype)  # (B, 4, 2)
    # Corner arcs against the wall segments: (B, 2, 4, K).
    vx = corners[:, None, :, 0] - px[:, :, None]
    vy = corners[:, None, :, 1] - py[:, :, None]
    ex, ey = vx * cosd - sign[..., None] * vy * sind, sign[..., None] * vx * sind + vy * cosd
    P = lambda t: t[:, :, None, None]  # noqa: E731  (B, 2) -> (B, 2, 1, 1)
    S = lambda t: t[:, None, None, :]  # noqa: E731  (B, K) -> (B, 1, 1, K)
    V = lambda t: t[..., None]  # noqa: E731  (B, 2, 4) -> (B, 2, 4, 1)
    ax, ay, dx, dy = seg[..., 0], seg[..., 1], seg[..., 2], seg[..., 3]
    sg = sign[:, :, None, None]
    corner_hit = arc_hits(P(px), P(py), V(vx), V(vy), V(ex), V(ey), sg, S(ax), S(ay), S(dx),
                          S(dy))
    # Segment end points, rotating the other way in the robot's frame, against the square's
    # edges: (B, 2, 2K, 4).
    qx = torch.cat([ax, ax + dx], dim=1)  # (B, 2K)
    qy = torch.cat([ay, ay + dy], dim=1)
    wx, wy = qx[:, None, :] - px[:, :, None], qy[:, None, :] - py[:, :, None]  # (B, 2, 2K)
    fx, fy = wx * cosd + sign[..., None] * wy * sind, -sign[..., None] * wx * sind + wy * cosd
    e0 = corners  # edges corner i -> corner i+1
    e1 = torch.roll(corners, -1, dims=1)
    E = lambda t: t[:, None, None, :]  # noqa: E731  (B, 4) -> (B, 1, 1, 4)
    end_hit = arc_hits(
        P(px), P(py), wx[..., None], wy[..., None], fx[..., None], fy[..., None], -sg,
        E(e0[..., 0]), E(e0[..., 1]), E(e1[..., 0] - e0[..., 0]), E(e1[..., 1] - e0[..., 1]),
    )
    turn = corner_hit.flatten(2).any(-1) | end_hit.flatten(2).any(-1) | start[:, None]  # (B, 2)
    return torch.cat([(fwd | start)[:, None], turn], dim=1)


def next_poses(x, y, c, s, th, turning_radius: float, step: float, turn_angle: float):
    """Poses after each action if nothing were in the way: x, y, heading, each (B, 3).

    Fig. 3: forward moves the centre by ``step`` along the heading; a turn rotates the robot by
    ``turn_angle`` about the pivot ``turning_radius`` to the turning side, so the centre moves
    ``r (l - l')`` (left unit vector before and after), 2 r sin(22.5°) = 3.83 cm.
    """
    r, st, d = turning_radius, step, turn_angle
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


def apply_moves(x, y, heading, distance, n_forward, actions, collided, nx, ny, nh, step: float,
                turn_length: float):
    """The poses, distances and forward counts after ``actions`` (B,): the :func:`next_poses`
    ``nx, ny, nh`` (B, 3) of each action, or the pose before the move where ``collided`` (a
    colliding robot stays put). A forward move travels ``step``, a turn ``turn_length`` (the
    pivot's arc)."""
    pick = actions[:, None]
    x = torch.where(collided, x, nx.gather(1, pick)[:, 0])
    y = torch.where(collided, y, ny.gather(1, pick)[:, 0])
    th = torch.where(collided, heading, nh.gather(1, pick)[:, 0])
    moved = ~collided
    fwd = moved & (actions == 0)
    travelled = torch.where(actions == 0, step, turn_length)
    distance = distance + torch.where(moved, travelled, 0.0).to(distance.dtype)
    return x, y, th, distance, n_forward + fwd.long()


def detection_distance(ray_offsets: np.ndarray, reach: float, ray_width: float, scale: float,
                       threshold: float) -> float:
    """Distance (cm) at which a flat wall facing a sensor head-on reaches ``threshold``
    (bisection on the fan's energy ``scale * n_hits * ray_width / distance``)."""
    offs = ray_offsets

    def energy(dist: float) -> float:
        hit = dist / np.cos(offs) <= reach
        return scale * float(hit.sum()) * ray_width / dist

    lo, hi = 1e-3, reach
    if energy(hi) >= threshold:
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if energy(mid) >= threshold else (lo, mid)
    return lo


def pose_grid(size: float, spacing: float, heading0: float, obstacles):
    """Centres every ``spacing`` inside the ``size`` square x the eight headings ``heading0 + k
    45°``: ``x, y, heading`` (N,) float64 and (N,) bool, the centre outside every obstacle
    polygon (a list of (n, 2) vertex lists)."""
    from matplotlib.path import Path as MplPath
    sp = spacing
    xs = torch.arange(sp, size - sp / 2, sp, dtype=torch.float64)
    eighths = torch.arange(8, dtype=torch.float64) * math.pi / 4
    headings = torch.remainder(heading0 + eighths, 2 * math.pi)
    X, Y, H = torch.meshgrid(xs, xs, headings, indexing="ij")
    X, Y, H = X.reshape(-1), Y.reshape(-1), H.reshape(-1)
    pts = np.stack([X.numpy(), Y.numpy()], 1)
    ok = np.ones(pts.shape[0], bool)
    for poly in obstacles:
        ok &= ~MplPath(np.asarray(poly)).contains_points(pts)
    return X, Y, H, torch.as_tensor(ok)
