"""Gymnasium environments over the arena of Gutnisky & Zanutto (2004), §4.2-4.3 (docs/arena.md,
"gymnasium"). Needs ``pip install -e ".[gym]"``; ``import zltorch`` itself does not import
gymnasium.

Importing this module registers ``zltorch/Avoid-v0`` (both entry points)::

    import gymnasium, zltorch.envs
    env = gymnasium.make("zltorch/Avoid-v0", layout="paper", observation="freepath")
    envs = gymnasium.make_vec("zltorch/Avoid-v0", num_envs=8,
                              vectorization_mode="vector_entry_point")
"""

from __future__ import annotations

import gymnasium

from .avoid import AvoidEnv, AvoidVectorEnv, observation_space
from .core import ARENAS, OBSERVATIONS, ArenaEpisodes

ENV_ID = "zltorch/Avoid-v0"

# No max_episode_steps here: the env truncates at its own max_moves (§4.3: 400), so gym.make adds
# no TimeLimit wrapper whose limit could disagree with it.
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="zltorch.envs.avoid:AvoidEnv",
                       vector_entry_point="zltorch.envs.avoid:AvoidVectorEnv")

__all__ = ["ARENAS", "ENV_ID", "OBSERVATIONS", "ArenaEpisodes", "AvoidEnv", "AvoidVectorEnv",
           "observation_space"]
