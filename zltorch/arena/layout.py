"""Layout files for :class:`~zltorch.arena.RaycastArena` (Gutnisky & Zanutto 2004, §4.2, Fig. 5).

Figure 5 (a 200 cm square with eight obstacles and a labyrinth) is not in the text, so the layout
is a choice, kept as data in ``zltorch/arena/layouts/<name>.json``:

.. code-block:: json

    {"name": "paper", "size": 200.0,
     "start": {"x": 188.0, "y": 14.0, "heading_deg": 90.0},
     "obstacles": [{"name": "o1", "polygon": [[x, y], ...]}, ...],
     "labyrinth": [[x1, y1, x2, y2], ...]}

The four boundary walls of the ``size`` x ``size`` square are added by the loader; obstacles are
closed polygons (their edges become segments), the labyrinth is a list of wall segments. Every
malformed entry is a ``ValueError`` naming the entry.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from zltorch.inputs import read_text


@dataclass(frozen=True)
class Layout:
    """A parsed layout: all wall segments (boundary, obstacle edges, labyrinth) in cm.

    ``segments`` is a tuple of ``(x1, y1, x2, y2)``; ``obstacles`` keeps each polygon for drawing
    and for the "inside an obstacle" check; ``start`` is ``(x, y, heading_radians)``.
    """

    name: str
    size: float
    start: tuple[float, float, float]
    obstacles: tuple[tuple[tuple[float, float], ...], ...]
    obstacle_names: tuple[str, ...]
    labyrinth: tuple[tuple[float, float, float, float], ...]
    description: str = ""

    @property
    def boundary(self) -> tuple[tuple[float, float, float, float], ...]:
        s = self.size
        return ((0.0, 0.0, s, 0.0), (s, 0.0, s, s), (s, s, 0.0, s), (0.0, s, 0.0, 0.0))

    @property
    def segments(self) -> tuple[tuple[float, float, float, float], ...]:
        segs = list(self.boundary)
        for poly in self.obstacles:
            for i in range(len(poly)):
                (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % len(poly)]
                segs.append((x1, y1, x2, y2))
        segs.extend(self.labyrinth)
        return tuple(segs)


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _point(value, where: str, size: float) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"{where}: expected a point [x, y], got {value!r}")
    x, y = (_number(v, where) for v in value)
    if not (0.0 <= x <= size and 0.0 <= y <= size):
        raise ValueError(f"{where}: point {value!r} lies outside the {size:g} cm square")
    return x, y


def parse_layout(data: dict, source: str = "layout") -> Layout:
    """Validate a layout dictionary (the JSON above) and return a :class:`Layout`."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a JSON object, got {type(data).__name__}")
    for key in ("size", "start", "obstacles", "labyrinth"):
        if key not in data:
            raise ValueError(f"{source}: missing key {key!r}")
    size = _number(data["size"], f"{source}: size")
    if size <= 0:
        raise ValueError(f"{source}: size must be positive, got {size}")
    st = data["start"]
    if not isinstance(st, dict) or not {"x", "y", "heading_deg"} <= set(st):
        raise ValueError(f"{source}: start must be {{'x', 'y', 'heading_deg'}}, got {st!r}")
    start = (
        _number(st["x"], f"{source}: start.x"),
        _number(st["y"], f"{source}: start.y"),
        math.radians(_number(st["heading_deg"], f"{source}: start.heading_deg")),
    )
    if not isinstance(data["obstacles"], list):
        raise ValueError(f"{source}: obstacles must be a list, got {data['obstacles']!r}")
    obstacles, names = [], []
    for i, ob in enumerate(data["obstacles"]):
        where = f"{source}: obstacle {i}"
        poly = ob.get("polygon") if isinstance(ob, dict) else None
        if not isinstance(poly, list) or len(poly) < 3:
            raise ValueError(f"{where}: expected {{'polygon': [[x, y], ...]}} with >= 3 points, "
                             f"got {ob!r}")
        pts = tuple(_point(p, f"{where} point {j}", size) for j, p in enumerate(poly))
        obstacles.append(pts)
        names.append(str(ob.get("name", f"o{i + 1}")))
    if not isinstance(data["labyrinth"], list):
        raise ValueError(f"{source}: labyrinth must be a list of segments, got "
                         f"{data['labyrinth']!r}")
    labyrinth = []
    for i, seg in enumerate(data["labyrinth"]):
        where = f"{source}: labyrinth segment {i}"
        if not isinstance(seg, (list, tuple)) or len(seg) != 4:
            raise ValueError(f"{where}: expected [x1, y1, x2, y2], got {seg!r}")
        x1, y1 = _point(seg[:2], where, size)
        x2, y2 = _point(seg[2:], where, size)
        if x1 == x2 and y1 == y2:
            raise ValueError(f"{where}: zero-length segment {seg!r}")
        labyrinth.append((x1, y1, x2, y2))
    _check_start(start, size, obstacles, names, source)
    return Layout(
        name=str(data.get("name", source)),
        size=size,
        start=start,
        obstacles=tuple(obstacles),
        obstacle_names=tuple(names),
        labyrinth=tuple(labyrinth),
        description=str(data.get("description", "")),
    )


def _inside(x: float, y: float, poly) -> bool:
    """Whether (x, y) lies inside the polygon ``poly`` (even-odd rule, a ray to +x)."""
    inside = False
    for (x1, y1), (x2, y2) in zip(poly, (*poly[1:], poly[0])):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def _check_start(start, size: float, obstacles, names, source: str) -> None:
    """ValueError for a start outside the square or inside an obstacle (a start whose robot
    touches a wall is refused by the arena, which knows the robot's size)."""
    x, y, _ = start
    if not (0.0 < x < size and 0.0 < y < size):
        raise ValueError(f"{source}: start ({x:g}, {y:g}) lies outside the {size:g} cm square; "
                         f"expected 0 < x, y < {size:g}")
    for poly, name in zip(obstacles, names):
        if _inside(x, y, poly):
            raise ValueError(f"{source}: start ({x:g}, {y:g}) lies inside obstacle {name!r}; "
                             f"expected a free point")


def packaged_layouts(suffix: str) -> list[str]:
    """Names of the layout files shipped in ``zltorch/arena/layouts`` with the given suffix."""
    root = resources.files("zltorch.arena") / "layouts"
    return sorted(p.name[: -len(suffix)] for p in root.iterdir() if p.name.endswith(suffix))


def read_layout_text(layout: str | Path, suffix: str) -> tuple[str, str]:
    """Text of a layout given as a packaged name (``"paper"``) or a file path; returns (text,
    source)."""
    path = Path(layout)
    if path.suffix == suffix or path.exists():
        if not path.exists():
            raise ValueError(f"layout file {str(path)!r} does not exist")
        return read_text(path, "a layout file"), str(path)
    names = packaged_layouts(suffix)
    if str(layout) not in names:
        raise ValueError(f"unknown layout {layout!r}: expected one of {names} or a path to a "
                         f"{suffix} file")
    root = resources.files("zltorch.arena") / "layouts"
    return (root / f"{layout}{suffix}").read_text(), f"{layout}{suffix}"


def load_layout(layout: str | Path) -> Layout:
    """Load a raycast layout by packaged name or path (JSON)."""
    text, source = read_layout_text(layout, ".json")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{source}: not valid JSON ({err})") from None
    return parse_layout(data, source)
