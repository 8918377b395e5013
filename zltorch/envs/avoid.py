"""Gymnasium views of the obstacle-avoidance arena of Gutnisky & Zanutto (2004).

* §4.1-4.2 (Table 1, Figs 2-5): the arena, the robot's three moves (0 forward, 1 turn left 45°,
  2 turn right 45°) and its five IR sensors, the free-path preprocessing of Fig. 4;
* §4.3: a trial ("episode") is up to 400 moves or until a collision, always from the same start
  pose; the only reinforcement is the punishment at a collision.

:class:`AvoidEnv` is one arena (batch 1), :class:`AvoidVectorEnv` N arenas stepped in one batched
arena call. Both delegate every move to the arena itself
(:class:`~zltorch.envs.core.ArenaEpisodes`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..arena import make_arena
from .core import ArenaEpisodes, check_arena, check_max_moves, check_observation, encode

INFO_KEYS = ("collided", "forward", "cells", "moves", "distance")


def observation_space(observation: str) -> spaces.Space:
    """The single-env space of an observation mode.

    ``"freepath"``: Discrete(4), the Q-4 state (0 ahead, 1 left, 2 right, 3 none; §4.2, Fig. 4);
    ``"raw"``: Discrete(32), the Q-32 state ``sum(bit_k << k)`` (§4.4);
    ``"sensors"``: Box(0, 1, (5,)), the five sensor bits (left, front-left, front-centre,
    front-right, right), as float32.
    """
    check_observation(observation)
    if observation == "freepath":
        return spaces.Discrete(4)
    if observation == "raw":
        return spaces.Discrete(32)
    return spaces.Box(0.0, 1.0, shape=(5,), dtype=np.float32)


def _torch_generator(np_random: np.random.Generator) -> torch.Generator:
    # The arena's reset takes a torch.Generator (its start pose is fixed, §4.3, so it draws
    # nothing today); seeding it from gymnasium's np_random keeps reset(seed=...) the one seed.
    return torch.Generator().manual_seed(int(np_random.integers(0, 2**63 - 1)))


class AvoidEnv(gym.Env):
    """One robot in the arena (§4.2), one episode per trial (§4.3).

    Args:
        arena: ``"raycast"`` (continuous, §4.2) or ``"grid"`` (the same layout in 10 cm cells).
        layout: any layout the arena accepts (packaged ``"paper"``, ``"open"``, or a file path).
        observation: ``"freepath"`` | ``"raw"`` | ``"sensors"`` (:func:`observation_space`).
        max_moves: moves per episode before truncation (§4.3: 400).

    Reward -1 on the colliding move (``terminated=True``; the robot stays where it was), else 0;
    ``truncated=True`` after ``max_moves`` moves without a collision. ``info``: ``collided``
    (this move), and since the episode start ``forward`` moves, ``cells`` (distinct 10 cm coverage
    cells, start included, as in :mod:`zltorch.experiment`), ``moves`` and ``distance``.

    >>> env = AvoidEnv(layout="paper", observation="freepath")
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(0)
    """

    metadata = {"render_modes": []}

    def __init__(self, arena: str = "raycast", layout: str = "paper", observation: str = "freepath",
                 max_moves: int = 400, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: AvoidEnv does not render (draw routes "
                             f"with zltorch.arena.draw_arena)")
        self.observation = check_observation(observation)
        self.max_moves = check_max_moves(max_moves)
        self.arena = make_arena(check_arena(arena), layout)
        self.arena_kind, self.layout = arena, layout
        self.observation_space = observation_space(observation)
        self.action_space = spaces.Discrete(3)
        self.episodes = ArenaEpisodes(self.arena, 1, self.max_moves)

    @property
    def state(self):
        """The arena state (an ArenaState of batch 1): the pose the env is in."""
        return self.episodes.state

    def _obs(self):
        o = encode(self.episodes.sensors, self.observation)
        return o[0] if self.observation == "sensors" else np.int64(o[0])

    def _info(self, collided: bool) -> dict[str, Any]:
        c = self.episodes.counters()
        return {"collided": bool(collided), "forward": int(c["forward"][0]),
                "cells": int(c["cells"][0]),
                "moves": int(c["moves"][0]), "distance": float(c["distance"][0])}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.episodes.generator = _torch_generator(self.np_random)
        self.episodes.reset()
        return self._obs(), self._info(False)

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r}: expected 0 (forward), 1 (left) or 2 (right)")
        out = self.episodes.step([int(action)])
        collided = bool(out["collided"][0])
        reward = -1.0 if collided else 0.0
        return self._obs(), reward, collided, bool(out["truncated"][0]), self._info(collided)


class AvoidVectorEnv(VectorEnv):
    """``num_envs`` robots, each its own episode, stepped in ONE batched arena call per step.

    Same arguments as :class:`AvoidEnv`, plus ``num_envs`` and ``autoreset_mode``
    (``AutoresetMode.NEXT_STEP``, gymnasium's default, or ``SAME_STEP``; see
    https://farama.org/Vector-Autoreset-Mode). NEXT_STEP: the step after an episode ended resets
    that sub-env (its action is ignored, reward 0, both flags False, the reset's info). SAME_STEP:
    the ending step returns the reset observation, with ``info["final_obs"]`` and
    ``info["final_info"]`` for the ended sub-envs. Infos are dicts of (num_envs,) arrays, each key
    with its ``_key`` mask, as gymnasium's SyncVectorEnv builds them.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, arena: str = "raycast", layout: str = "paper",
                 observation: str = "freepath", max_moves: int = 400,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None):
        if (isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer))
                or num_envs < 1):
            raise ValueError(f"num_envs {num_envs!r}: expected a positive integer")
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: AvoidVectorEnv does not render")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode {autoreset_mode!r}: expected NEXT_STEP or "
                             "SAME_STEP") from None
        if mode == AutoresetMode.DISABLED:
            raise ValueError("autoreset_mode DISABLED is not supported: use NEXT_STEP or SAME_STEP")
        self.num_envs = int(num_envs)
        self.observation = check_observation(observation)
        self.max_moves = check_max_moves(max_moves)
        self.arena = make_arena(check_arena(arena), layout)
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.single_observation_space = observation_space(observation)
        self.single_action_space = spaces.Discrete(3)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.episodes = ArenaEpisodes(self.arena, self.num_envs, self.max_moves)
        self._ended = np.zeros(self.num_envs, dtype=bool)

    @property
    def state(self):
        """The batched arena state (an ArenaState of batch num_envs)."""
        return self.episodes.state

    def _obs(self) -> np.ndarray:
        return encode(self.episodes.sensors, self.observation)

    def _info(self, collided: np.ndarray, mask: np.ndarray | None = None) -> dict[str, Any]:
        info: dict[str, Any] = {"collided": collided.copy(), **self.episodes.counters()}
        m = np.ones(self.num_envs, dtype=bool) if mask is None else mask
        for key in INFO_KEYS:
            info[f"_{key}"] = m.copy()
        return info

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        if seed is not None:
            # one seed for the whole batch: the arena is deterministic, the generator is for
            # the interface (see _torch_generator); a list of seeds uses its first entry
            first = seed if isinstance(seed, (int, np.integer)) else list(seed)[0]
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(int(first))
        self.episodes.generator = _torch_generator(self.np_random)
        self.episodes.reset()
        self._ended[:] = False
        return self._obs(), self._info(np.zeros(self.num_envs, dtype=bool))

    def step(self, actions):
        actions = np.asarray(actions)
        if (actions.shape != (self.num_envs,)
                or not self.action_space.contains(actions.astype(np.int64))):
            raise ValueError(f"actions {actions!r}: expected {self.num_envs} actions in "
                             f"{{0, 1, 2}}")
        restart = self._ended.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else None
        # Every arena moves in one batched call; the ones restarting this step (NEXT_STEP) are put
        # back at the start right after, which discards their move exactly.
        out = self.episodes.step(actions)
        collided, truncated = out["collided"], out["truncated"]
        if restart is not None and restart.any():
            self.episodes.reset(where=restart)
            collided = collided & ~restart
            truncated = truncated & ~restart
        rewards = np.where(collided, -1.0, 0.0)
        ended = collided | truncated
        info = self._info(collided)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            obs_now = self._obs()
            for i in np.flatnonzero(ended):
                final_obs[i] = obs_now[i]
            final_info = self._info(collided, mask=ended)
            for key in INFO_KEYS:
                final_info[key] = np.where(ended, final_info[key], np.zeros_like(final_info[key]))
            self.episodes.reset(where=ended)
            info = self._info(collided)
            info.update(final_obs=final_obs, _final_obs=ended.copy(), final_info=final_info,
                        _final_info=ended.copy())
            # the step's own info (counters) after the reset is the reset's, as in SyncVectorEnv
            info["collided"] = np.where(ended, False, collided)
        self._ended = (ended if self.autoreset_mode == AutoresetMode.NEXT_STEP
                       else np.zeros_like(ended))
        return self._obs(), rewards, collided.copy(), truncated.copy(), info
