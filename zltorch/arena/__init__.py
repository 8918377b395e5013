"""Arenas of Gutnisky & Zanutto (2004), §4: the continuous raycast arena, its cell version, the
free-path preprocessing of Fig. 4 and the drawing of Figs 5-8 (docs/arena.md)."""

from .draw import draw_arena
from .freepath import FREE_PATH_TABLE, free_path, free_path_cs, raw_code
from .grid import GridArena
from .layout import Layout, load_layout
from .multi import MultiArenaState, MultiRaycastArena
from .raycast import SENSOR_NAMES, RaycastArena
from .state import ArenaState

__all__ = [
    "ARENAS", "ArenaState", "FREE_PATH_TABLE", "GridArena", "Layout", "MultiArenaState",
    "MultiRaycastArena", "RaycastArena",
    "SENSOR_NAMES", "draw_arena", "free_path", "free_path_cs", "load_layout", "make_arena",
    "raw_code",
]

ARENAS = ("raycast", "grid")


def make_arena(arena: str = "raycast", layout: str = "", **options):
    """The arena for a command line: ``make_arena("raycast", "open")``, ``make_arena("grid")``, or
    one name as the search scripts take it (``"grid"``, or a raycast layout name or JSON path:
    ``make_arena("field")``). A generated layout's name (``"dense:3"``, ``"random:7"``,
    :mod:`.generate`) works for both arenas (the grid takes its rasterised map). ``options`` go to
    the arena (e.g. ``step_length``). A bad name is a ValueError naming it."""
    if not isinstance(arena, str):
        raise ValueError(f"arena {arena!r}: expected one of {ARENAS} or a raycast layout name")
    if arena not in ARENAS:
        arena, layout = "raycast", arena
    from .generate import generate_layout, is_generated
    if is_generated(layout):
        from .passable import grid_map_text
        room = generate_layout(layout)          # ValueError naming a setting that cannot work
        if arena == "raycast":
            return RaycastArena(room, **options)
        return GridArena.from_text(grid_map_text(room), layout, **options)
    try:
        if arena == "raycast":
            return RaycastArena(layout or "paper", **options)
        return GridArena(layout, **options) if layout else GridArena(**options)
    except (OSError, KeyError) as e:
        raise ValueError(f"{arena} arena, layout {layout!r}: {e}") from None
