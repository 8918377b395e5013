"""zltorch: the Zanutto-Lew operant-conditioning network in PyTorch, batched over agents and
parameter sets, with the obstacle-avoidance study of Gutnisky & Zanutto (2004).

    >>> from zltorch import ZLNetwork, ZLParams
    >>> net = ZLNetwork(n_cs=4, n_responses=3, params=ZLParams())

docs/model.md gives the equations and every reading of the paper; docs/results.md what the
faithful model reproduces."""

from .params import ZLParams
from .network import Relaxation, StepRandom, ZLOutput, ZLState, initial_state, zl_step
from .module import ZLNetwork
from .move import MoveRandom, MoveResult, draw_move_random, run_move
from .arena import GridArena, RaycastArena, free_path, free_path_cs, raw_code
from .agents.qlearning import QParams
from .experiment import AgentSpec, ExperimentConfig, run_agents, run_experiment

__all__ = [
    "ZLParams", "ZLNetwork", "Relaxation", "ZLOutput", "ZLState", "StepRandom", "zl_step",
    "initial_state", "MoveRandom", "MoveResult", "draw_move_random", "run_move",
    "RaycastArena", "GridArena", "free_path", "free_path_cs", "raw_code", "QParams",
    "AgentSpec", "ExperimentConfig", "run_agents", "run_experiment",
]
__version__ = "0.2.0"
