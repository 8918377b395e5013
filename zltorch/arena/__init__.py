"""Arenas of Gutnisky & Zanutto (2004), §4: the continuous raycast arena, its cell version, the
free-path preprocessing of Fig. 4 and the drawing of Figs 5-8 (docs/arena.md)."""

from .draw import draw_arena
from .freepath import FREE_PATH_TABLE, free_path, free_path_cs, raw_code
from .grid import GridArena
from .layout import Layout, load_layout
from .raycast import SENSOR_NAMES, RaycastArena
from .state import ArenaState

__all__ = [
    "ArenaState", "FREE_PATH_TABLE", "GridArena", "Layout", "RaycastArena", "SENSOR_NAMES",
    "draw_arena", "free_path", "free_path_cs", "load_layout", "raw_code",
]
