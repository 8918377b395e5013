"""Layouts as a distribution: seeded random rooms for :class:`~zltorch.arena.RaycastArena` (and,
rasterised, :class:`~zltorch.arena.GridArena`), so that a controller can be tuned on some rooms and
validated on rooms no search saw (issue 22; docs/arena.md, "Generated layouts").

A layout is named ``FAMILY:SEED`` (``sparse:3``, ``dense:17``, ``corridors:0``; ``random:SEED`` is
the family ``random``), optionally with changed settings, ``FAMILY:SEED:key=value,...`` (e.g.
``dense:4:obstacles=20-24,gap=30``); the name is accepted wherever a layout name is (the loader of
:mod:`.layout` builds it on demand). The same name is always the same room.

A room is the ``size`` square with, drawn from the family's :class:`LayoutSpec` ranges:

* ``obstacles``: a count of convex obstacles, each a shape of ``shapes`` (rect: sides drawn
  independently in ``extent``; square, triangle, diamond, hexagon: their width across in
  ``extent``), rotated uniformly, placed uniformly;
* ``walls``: a count of wall segments of length ``wall_length``; each, with probability
  ``attached``, starts on the boundary and points inwards (a corridor's side), else stands free at
  a uniform angle;
* every obstacle and wall at least ``gap`` cm from every other and from the boundary (attached
  walls: from the other boundary sides), so there is a way around everything and room to turn
  (24 cm, as in the packaged layouts: narrower gaps were traps); the obstacles cover at most
  ``density`` of the floor (an obstacle that would exceed it is drawn again);
* the start: a uniform point whose robot (square of half-diagonal 7.07 cm) is ``start_clear`` cm
  clear of every wall, at a uniform heading (whole degrees).

**Passable** (the stated check, :mod:`.passable`): the deterministic free-path follower (the
policy of experiments/ceiling.py with forward where no free path is signalled) survives
``check_moves`` moves (400, a trial of §4.3) from the start and visits at least ``check_cells``
(10) coverage cells, so a collision-free *travelling* policy exists; up to ``starts_per_try``
start poses are tried per room. A room failing placement or the check is drawn again, at most
``attempts`` times; then the settings are a ValueError naming them and what failed.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, fields, replace

import numpy as np

from .layout import Layout

SHAPES = ("rect", "square", "triangle", "diamond", "hexagon")


@dataclass(frozen=True)
class LayoutSpec:
    """The ranges a family draws its rooms from (module docstring). Ranges are (low, high),
    inclusive; counts are integers."""

    obstacles: tuple[int, int] = (3, 6)
    extent: tuple[float, float] = (15.0, 35.0)      # cm across
    shapes: tuple[str, ...] = SHAPES
    walls: tuple[int, int] = (0, 2)
    wall_length: tuple[float, float] = (30.0, 70.0)  # cm
    attached: float = 0.5                            # probability a wall starts on the boundary
    density: float = 0.15                            # max fraction of the floor under obstacles
    gap: float = 24.0                                # cm between any two things
    size: float = 200.0                              # cm, the square
    start_clear: float = 1.0                         # cm between the start robot and any wall
    check_moves: int = 400
    check_cells: int = 10
    starts_per_try: int = 16
    attempts: int = 60

    def validate(self, name: str) -> None:
        def rng(key, lo_min, integer=False):
            lo, hi = getattr(self, key)
            kind = int if integer else (int, float)
            if not (isinstance(lo, kind) and isinstance(hi, kind) and lo_min <= lo <= hi):
                raise ValueError(f"layout {name!r}: {key}={lo}-{hi}; expected {lo_min} <= low "
                                 f"<= high{' (integers)' if integer else ''}")
        rng("obstacles", 0, True)
        rng("walls", 0, True)
        rng("extent", 1.0)
        rng("wall_length", 1.0)
        if not self.shapes or set(self.shapes) - set(SHAPES):
            raise ValueError(f"layout {name!r}: shapes={'+'.join(self.shapes)}; expected some of "
                             f"{'+'.join(SHAPES)}")
        for key, lo, hi in (("attached", 0.0, 1.0), ("density", 0.0, 1.0), ("gap", 0.0, 1e9),
                            ("size", 30.0, 1e4), ("start_clear", 0.0, 1e9)):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise ValueError(f"layout {name!r}: {key}={v}; expected a number in [{lo}, {hi}]")
        for key in ("check_moves", "check_cells", "starts_per_try", "attempts"):
            v = getattr(self, key)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"layout {name!r}: {key}={v}; expected a positive integer")


#: The named families. ``random`` mixes everything the others do.
FAMILIES: dict[str, LayoutSpec] = {
    "sparse": LayoutSpec(obstacles=(3, 6), extent=(15.0, 35.0), walls=(0, 2),
                         wall_length=(30.0, 70.0), density=0.10),
    "dense": LayoutSpec(obstacles=(7, 10), extent=(12.0, 24.0), walls=(1, 3),
                        wall_length=(30.0, 60.0), density=0.25),
    "corridors": LayoutSpec(obstacles=(0, 3), extent=(12.0, 25.0), walls=(4, 7),
                            wall_length=(60.0, 140.0), attached=0.85, density=0.10),
    "random": LayoutSpec(obstacles=(0, 12), extent=(12.0, 40.0), walls=(0, 5),
                         wall_length=(30.0, 120.0), density=0.25),
}


def is_generated(name) -> bool:
    """Whether ``name`` is a generated layout's name (``FAMILY:SEED[:settings]``)."""
    return isinstance(name, str) and name.split(":", 1)[0] in FAMILIES and ":" in name


def parse_name(name: str) -> tuple[str, int, LayoutSpec]:
    """``FAMILY:SEED[:key=value,...]`` -> (family, seed, spec). ValueError naming a bad part."""
    parts = name.split(":")
    if len(parts) not in (2, 3) or parts[0] not in FAMILIES:
        raise ValueError(f"layout {name!r}: expected FAMILY:SEED[:key=value,...] with FAMILY one "
                         f"of {sorted(FAMILIES)}")
    family, seed_text = parts[0], parts[1]
    if not seed_text.isdigit():
        raise ValueError(f"layout {name!r}: seed {seed_text!r}; expected a non-negative integer")
    spec = FAMILIES[family]
    if len(parts) == 3 and parts[2]:
        spec = replace(spec, **_settings(name, parts[2]))
    spec.validate(name)
    return family, int(seed_text), spec


def _settings(name: str, text: str) -> dict:
    kinds = {f.name: f.type for f in fields(LayoutSpec)}
    out = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or key not in kinds:
            raise ValueError(f"layout {name!r}: setting {item!r}; expected key=value with key one "
                             f"of {sorted(kinds)}")
        try:
            if key == "shapes":
                out[key] = tuple(value.split("+"))
            elif "tuple" in str(kinds[key]):
                lo, _, hi = value.partition("-")
                conv = int if key in ("obstacles", "walls") else float
                out[key] = (conv(lo), conv(hi or lo))
            else:
                out[key] = int(value) if "int" in str(kinds[key]) else float(value)
        except ValueError:
            raise ValueError(f"layout {name!r}: setting {item!r} is not a valid {key}") from None
    return out


# ----------------------------------------------------------------------------------------------
# geometry of placement (float64 numpy)
def _shape(kind: str, rng: np.random.Generator, extent: tuple[float, float]) -> np.ndarray:
    """(n, 2) vertices of one obstacle centred on the origin, before rotation."""
    w = rng.uniform(*extent)
    if kind == "rect":
        h = rng.uniform(*extent)
        return np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    if kind == "square":
        return np.array([[-w, -w], [w, -w], [w, w], [-w, w]]) / 2
    n, r = {"triangle": (3, w / math.sqrt(3)), "diamond": (4, w / 2), "hexagon": (6, w / 2)}[kind]
    a = 2 * math.pi * np.arange(n) / n + math.pi / 2
    return r * np.stack([np.cos(a), np.sin(a)], 1)


def _edges(poly: np.ndarray) -> np.ndarray:
    return np.concatenate([poly, np.roll(poly, -1, 0)], 1)


def _point_seg_dist(p: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Distances of points p (N, 2) to segments s (M, 4): (N, M)."""
    a, d = s[None, :, :2], s[None, :, 2:] - s[None, :, :2]
    w = p[:, None, :] - a
    t = np.clip((w * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(w - t[..., None] * d, axis=-1)


def seg_distance(s1: np.ndarray, s2: np.ndarray) -> float:
    """Smallest distance between two sets of segments (N, 4), (M, 4); 0 where any cross."""
    if len(s1) == 0 or len(s2) == 0:
        return math.inf
    p1, q1 = s1[:, None, :2], s1[:, None, 2:]
    p2, q2 = s2[None, :, :2], s2[None, :, 2:]

    def orient(a, b, c):
        return np.sign((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
                       - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))
    cross = ((orient(p1, q1, p2) * orient(p1, q1, q2) < 0)
             & (orient(p2, q2, p1) * orient(p2, q2, q1) < 0))
    if cross.any():
        return 0.0
    ends1 = np.concatenate([s1[:, :2], s1[:, 2:]])
    ends2 = np.concatenate([s2[:, :2], s2[:, 2:]])
    return float(min(_point_seg_dist(ends1, s2).min(), _point_seg_dist(ends2, s1).min()))


def _inside(p: np.ndarray, poly: np.ndarray) -> bool:
    """Whether point p lies inside the convex polygon (counter-clockwise or clockwise)."""
    e = np.roll(poly, -1, 0) - poly
    c = e[:, 0] * (p[1] - poly[:, 1]) - e[:, 1] * (p[0] - poly[:, 0])
    return bool((c >= 0).all() or (c <= 0).all())


def _boundary(size: float) -> np.ndarray:
    s = size
    return np.array([[0, 0, s, 0], [s, 0, s, s], [s, s, 0, s], [0, s, 0, 0]], dtype=float)


@dataclass
class _Room:
    size: float
    polys: list            # (n, 2) arrays
    walls: list            # (4,) arrays

    def items(self):
        return [_edges(p) for p in self.polys] + [w[None] for w in self.walls]

    def clear_of(self, segs: np.ndarray, centre, gap: float, skip_side: int = -1) -> bool:
        bnd = _boundary(self.size)
        keep = [i for i in range(4) if i != skip_side]
        if seg_distance(segs, bnd[keep]) < gap:
            return False
        if any(seg_distance(segs, it) < gap for it in self.items()):
            return False
        return not any(_inside(centre, p) for p in self.polys)


def _draw_room(spec: LayoutSpec, rng: np.random.Generator) -> _Room | str:
    """One placement try: a room, or the reason it failed."""
    size, room = spec.size, _Room(spec.size, [], [])
    n_obst = int(rng.integers(spec.obstacles[0], spec.obstacles[1] + 1))
    n_walls = int(rng.integers(spec.walls[0], spec.walls[1] + 1))
    area = 0.0
    for _ in range(n_walls):
        for _try in range(200):
            length = rng.uniform(*spec.wall_length)
            if rng.uniform() < spec.attached:
                side = int(rng.integers(4))
                u = rng.uniform(spec.gap, size - spec.gap)
                start, inward = [(np.array([u, 0.0]), (0, 1)), (np.array([size, u]), (-1, 0)),
                                 (np.array([u, size]), (0, -1)), (np.array([0.0, u]), (1, 0))][side]
                end = start + length * np.array(inward, dtype=float)
            else:
                side = -1
                start = rng.uniform(0, size, 2)
                a = rng.uniform(0, math.pi)
                end = start + length * np.array([math.cos(a), math.sin(a)])
            if not ((end >= 0).all() and (end <= size).all()):
                continue
            seg = np.concatenate([start, end])
            if room.clear_of(seg[None], end, spec.gap, side):
                room.walls.append(seg)
                break
        else:
            return "no room for every wall"
    for _ in range(n_obst):
        for _try in range(200):
            poly = _shape(spec.shapes[int(rng.integers(len(spec.shapes)))], rng, spec.extent)
            a = rng.uniform(0, 2 * math.pi)
            rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            poly = poly @ rot.T
            lo, hi = -poly.min(0), size + 0.0 - poly.max(0)
            if (lo > hi).any():
                continue
            centre = rng.uniform(lo, hi)
            poly = poly + centre
            x, y = poly[:, 0], poly[:, 1]
            pa = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
            if (area + pa) / size ** 2 > spec.density:
                continue
            if room.clear_of(_edges(poly), centre, spec.gap) and not any(
                    _inside(w[:2], poly) for w in room.walls):
                room.polys.append(poly)
                area += pa
                break
        else:
            return "no room for every obstacle"
    return room


def _start_candidates(room: _Room, spec: LayoutSpec, rng: np.random.Generator, n: int):
    """Up to ``n`` start poses (x, y, heading_deg) whose robot is start_clear cm clear."""
    segs = np.concatenate([_boundary(room.size)] + room.items())
    need = 5.0 * math.sqrt(2.0) + spec.start_clear
    out = []
    for _ in range(50 * n):
        p = rng.uniform(need, room.size - need, 2)
        if _point_seg_dist(p[None], segs).min() >= need and not any(
                _inside(p, q) for q in room.polys):
            out.append((round(float(p[0]), 2), round(float(p[1]), 2), int(rng.integers(360))))
            if len(out) == n:
                break
    return out


def layout_dict(room: _Room, start, name: str, spec: LayoutSpec, seed: int) -> dict:
    rnd = lambda v: round(float(v), 3)  # noqa: E731
    return {
        "name": name, "size": room.size,
        "description": (f"Generated layout (zltorch.arena.generate, not from the paper): {name}, "
                        f"{len(room.polys)} obstacles and {len(room.walls)} walls, gaps >= "
                        f"{spec.gap:g} cm, seed {seed}; passable: the free-path follower survives "
                        f"{spec.check_moves} moves from the start and visits >= "
                        f"{spec.check_cells} cells."),
        "start": {"x": start[0], "y": start[1], "heading_deg": start[2]},
        "obstacles": [{"name": f"o{i + 1}", "polygon": [[rnd(x), rnd(y)] for x, y in p]}
                      for i, p in enumerate(room.polys)],
        "labyrinth": [[rnd(v) for v in w] for w in room.walls],
    }


_CACHE: dict[str, dict] = {}


def generate_layout_dict(name: str) -> dict:
    """The JSON dictionary of the generated layout ``name`` (module docstring; cached)."""
    if name in _CACHE:
        return _CACHE[name]
    from .layout import parse_layout
    from .passable import follower_passes
    family, seed, spec = parse_name(name)
    rng = np.random.default_rng([seed, zlib.crc32(family.encode())])
    why: dict[str, int] = {}
    for _attempt in range(spec.attempts):
        room = _draw_room(spec, rng)
        starts = [] if isinstance(room, str) else _start_candidates(room, spec, rng,
                                                                    spec.starts_per_try)
        ok = None
        if starts:
            probe = parse_layout(layout_dict(room, starts[0], name, spec, seed), name)
            ok = follower_passes(probe, starts, spec.check_moves, spec.check_cells)
        if ok is None:
            reason = (room if isinstance(room, str) else
                      "no free start" if not starts else "the follower fails from every start")
            why[reason] = why.get(reason, 0) + 1
            continue
        doc = layout_dict(room, starts[ok], name, spec, seed)
        _CACHE[name] = doc
        return doc
    raise ValueError(
        f"layout {name!r}: no passable layout in {spec.attempts} attempts with obstacles="
        f"{spec.obstacles[0]}-{spec.obstacles[1]}, extent={spec.extent[0]:g}-{spec.extent[1]:g}, "
        f"walls={spec.walls[0]}-{spec.walls[1]}, wall_length={spec.wall_length[0]:g}-"
        f"{spec.wall_length[1]:g}, density={spec.density:g}, gap={spec.gap:g} in a "
        f"{spec.size:g} cm square ({', '.join(f'{k}: {v}' for k, v in why.items())}); lower "
        f"the counts, sizes or gap, or raise density")


def generate_layout(name: str) -> Layout:
    """The generated layout ``name`` as a :class:`Layout` (``RaycastArena(name)`` does this)."""
    from .layout import parse_layout
    return parse_layout(generate_layout_dict(name), name)


def family_names(family: str, n: int, first_seed: int = 0) -> list[str]:
    """``n`` layout names of ``family`` (``FAMILY:first_seed`` ... ``FAMILY:first_seed+n-1``)."""
    if family not in FAMILIES:
        raise ValueError(f"family {family!r}; expected one of {sorted(FAMILIES)}")
    return [f"{family}:{first_seed + i}" for i in range(n)]
