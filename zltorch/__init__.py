"""zltorch: the Zanutto-Lew operant-conditioning network in PyTorch, batched over agents and
parameter sets, with the obstacle-avoidance study of Gutnisky & Zanutto (2004)."""

from .params import ZLParams
from .network import (Relaxation, StepRandom, ZLNetwork, ZLOutput, ZLState, initial_state,
                      zl_step)
from .move import MoveRandom, MoveResult, draw_move_random, run_move

__all__ = [
    "ZLParams", "ZLNetwork", "Relaxation", "ZLOutput", "ZLState", "StepRandom", "zl_step", "initial_state",
    "MoveRandom", "MoveResult", "draw_move_random", "run_move",
]
__version__ = "0.1.0"
