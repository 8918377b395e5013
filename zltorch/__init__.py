"""zltorch: the Zanutto-Lew operant-conditioning network in PyTorch, batched over agents and
parameter sets, with the obstacle-avoidance study of Gutnisky & Zanutto (2004).

    >>> from zltorch import ZLNetwork, ZLParams
    >>> net = ZLNetwork(n_cs=4, n_responses=3, params=ZLParams())

docs/model.md gives the equations and every reading of the paper; docs/results.md what the
faithful model reproduces."""

from .moved import install as _install_renamed

_install_renamed()     # zltorch 0.1's zltorch.move, zltorch.loop, ... as aliases that warn

from .params import ZLParams  # noqa: E402
from .network import Relaxation, StepRandom, ZLOutput, ZLState, initial_state, zl_step  # noqa: E402
from .module import ZLNetwork  # noqa: E402
from .network_move import MoveRandom, MoveResult, draw_move_random, run_move  # noqa: E402
from .arena import GridArena, RaycastArena, free_path, free_path_cs, raw_code  # noqa: E402
from .agents.qlearning import QParams  # noqa: E402
from .experiment import AgentSpec, ExperimentConfig, run_agents, run_experiment  # noqa: E402

__all__ = [
    "ZLParams", "ZLNetwork", "Relaxation", "ZLOutput", "ZLState", "StepRandom", "zl_step",
    "initial_state", "MoveRandom", "MoveResult", "draw_move_random", "run_move",
    "RaycastArena", "GridArena", "free_path", "free_path_cs", "raw_code", "QParams",
    "AgentSpec", "ExperimentConfig", "run_agents", "run_experiment",
]
__version__ = "0.2.0"
