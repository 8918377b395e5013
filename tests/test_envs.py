"""zltorch.envs: the gymnasium views of the arena (§4.2-4.3) are the arena itself, not a second
simulator; the vector env equals N single envs; seeds, bad arguments, registration."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium",
                          reason="zltorch.envs needs gymnasium: pip install -e '.[gym]'")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode, SyncVectorEnv  # noqa: E402

import zltorch.envs  # noqa: E402, F401  (registers zltorch/Avoid-v0)
from zltorch.arena import FREE_PATH_TABLE, GridArena, RaycastArena, free_path, raw_code  # noqa: E402
from zltorch.envs import AvoidEnv, AvoidVectorEnv  # noqa: E402

ARENAS = ("raycast", "grid")
OBS = ("freepath", "raw", "sensors")


def actions_for(n: int, seed: int) -> np.ndarray:
    # mostly forward, as a moving robot: uniform actions collide within a few moves (docs/arena.md)
    return np.random.default_rng(seed).choice(3, size=n, p=[0.7, 0.15, 0.15])


@pytest.mark.parametrize("arena", ARENAS)
@pytest.mark.parametrize("observation", OBS)
def test_check_env_passes(arena, observation):
    env = gym.make("zltorch/Avoid-v0", arena=arena, layout="paper", observation=observation)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning is a failure too
        check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert set(info) == {"collided", "forward", "cells", "moves", "distance"}
    assert info["cells"] == 1 and info["moves"] == 0


@pytest.mark.parametrize("arena_kind", ARENAS)
def test_env_trajectory_is_the_arena_trajectory(arena_kind):
    """Under a fixed action sequence the env's poses, collisions, observations and counters are
    those of the batched arena stepped directly, restarting after each ended trial."""
    arena = RaycastArena("paper") if arena_kind == "raycast" else GridArena("paper")
    env = AvoidEnv(arena=arena_kind, layout="paper", observation="raw", max_moves=60)
    obs, _ = env.reset(seed=1)
    state = arena.reset(1)
    sensors = arena.sense(state)
    n_collisions = n_truncations = 0
    noise = np.random.default_rng(2)
    for _ in range(400):
        assert obs == int(raw_code(sensors)[0])
        # the free-path follower with 10 % random moves: it meets both ends of a trial
        fp = FREE_PATH_TABLE[int(obs)]
        a = int(noise.integers(3)) if noise.random() < 0.1 else (fp if fp < 3 else 0)
        obs, reward, terminated, truncated, info = env.step(int(a))
        sensors, collided, state = arena.step(state, torch.tensor([int(a)]))
        assert torch.equal(env.state.poses(), state.poses())
        assert terminated == bool(collided[0]) == info["collided"]
        assert reward == (-1.0 if terminated else 0.0)
        assert truncated == (not terminated and int(state.n_moves[0]) == 60)
        assert (info["moves"], info["forward"]) == (int(state.n_moves[0]), int(state.n_forward[0]))
        assert math.isclose(info["distance"], float(state.distance[0]), rel_tol=1e-6)
        if terminated or truncated:
            n_collisions += terminated
            n_truncations += truncated
            obs, info = env.reset()
            state = arena.reset(1)
            sensors = arena.sense(state)
            assert torch.equal(env.state.poses(), state.poses()) and info["moves"] == 0
    assert n_collisions > 0 and n_truncations > 0, (n_collisions, n_truncations)  # both paths ran


def test_cells_count_distinct_10cm_squares():
    """info["cells"]: distinct (floor(x / 10), floor(y / 10)) squares of the poses visited in the
    episode, start included (the experiment's coverage cells), computed here independently."""
    env = AvoidEnv(observation="freepath", max_moves=400)
    obs, info = env.reset(seed=0)
    seen = {(math.floor(float(env.state.x[0]) / 10), math.floor(float(env.state.y[0]) / 10))}
    for _ in range(400):
        a = int(obs) if obs < 3 else 0          # follow the free path (docs/arena.md)
        obs, _, terminated, truncated, info = env.step(a)
        seen.add((math.floor(float(env.state.x[0]) / 10), math.floor(float(env.state.y[0]) / 10)))
        assert info["cells"] == len(seen)
        if terminated or truncated:
            break
    assert info["cells"] >= 10  # the follower travels: the count was exercised past the start


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("observation", ["freepath", "sensors"])
def test_vector_env_equals_n_single_envs(mode, observation):
    n, kw = 5, dict(arena="raycast", layout="paper", observation=observation, max_moves=25)
    vec = AvoidVectorEnv(num_envs=n, autoreset_mode=mode, **kw)
    ref = SyncVectorEnv([lambda: AvoidEnv(**kw) for _ in range(n)], autoreset_mode=mode)
    o1, i1 = vec.reset(seed=0)
    o2, i2 = ref.reset(seed=0)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(3)
    ends = 0
    for _ in range(150):
        a = rng.choice(3, size=n, p=[0.7, 0.15, 0.15])
        r1 = vec.step(a)
        r2 = ref.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            np.testing.assert_array_equal(x, y)
        for key in ("collided", "forward", "cells", "moves", "_moves"):
            np.testing.assert_array_equal(r1[4][key], r2[4][key], err_msg=key)
        np.testing.assert_allclose(r1[4]["distance"], r2[4]["distance"], rtol=1e-6)
        if mode == AutoresetMode.SAME_STEP and "final_obs" in r2[4]:
            np.testing.assert_array_equal(r1[4]["_final_obs"], r2[4]["_final_obs"])
            for i in np.flatnonzero(r2[4]["_final_obs"]):
                np.testing.assert_array_equal(r1[4]["final_obs"][i], r2[4]["final_obs"][i])
                for key in ("collided", "moves", "cells", "forward"):
                    assert r1[4]["final_info"][key][i] == r2[4]["final_info"][key][i], key
        ends += int((r1[2] | r1[3]).sum())
    assert ends >= n  # autoreset was exercised


def test_vector_env_steps_the_arena_once_per_step(monkeypatch):
    """One batched arena.step call per vector step, whatever num_envs (no per-env loop)."""
    vec = AvoidVectorEnv(num_envs=16, max_moves=10)
    vec.reset(seed=0)
    calls = []
    real = vec.arena.step
    monkeypatch.setattr(vec.arena, "step",
                        lambda s, a, *x, **k: calls.append(a.shape) or real(s, a, *x, **k))
    for _ in range(30):
        vec.step(np.zeros(16, dtype=np.int64))
    assert calls == [(16,)] * 30


def test_make_and_make_vec_from_the_registry():
    env = gym.make("zltorch/Avoid-v0", layout="paper", observation="freepath")
    assert env.observation_space == gym.spaces.Discrete(4)
    assert env.action_space == gym.spaces.Discrete(3)
    envs = gym.make_vec("zltorch/Avoid-v0", num_envs=8, vectorization_mode="vector_entry_point")
    assert isinstance(envs.unwrapped, AvoidVectorEnv) and envs.num_envs == 8
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (8,) and envs.observation_space.contains(obs)
    obs, rew, term, trunc, info = envs.step(np.zeros(8, dtype=np.int64))
    assert rew.shape == term.shape == trunc.shape == (8,)


def _episodes(env_factory, seed: int, n_steps: int):
    env = env_factory()
    out = [env.reset(seed=seed)[0].tolist()]
    env.action_space.seed(seed)
    for _ in range(n_steps):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        out.append((np.asarray(obs).tolist(), r, term, trunc, info["cells"], float(env.state.x[0])))
        if term or trunc:
            out.append(env.reset()[0].tolist())
    return out


@pytest.mark.parametrize("arena", ARENAS)
def test_same_seed_same_episodes(arena):
    make = lambda: AvoidEnv(arena=arena, observation="sensors", max_moves=40)  # noqa: E731
    a, b = _episodes(make, 11, 300), _episodes(make, 11, 300)
    assert a == b
    assert _episodes(make, 12, 300) != a  # the seed reaches the actions drawn, so this can fail


@pytest.mark.parametrize("kwargs, value", [
    ({"observation": "pixels"}, "'pixels'"),
    ({"layout": "nowhere"}, "'nowhere'"),
    ({"max_moves": -1}, "-1"),
    ({"max_moves": 0}, "0"),
    ({"arena": "hexagonal"}, "'hexagonal'"),
])
def test_bad_arguments_name_the_value(kwargs, value):
    with pytest.raises(ValueError, match=value):
        AvoidEnv(**kwargs)
    with pytest.raises(ValueError, match=value):
        AvoidVectorEnv(num_envs=2, **kwargs)
    with pytest.raises(ValueError, match=value):
        gym.make("zltorch/Avoid-v0", **kwargs)


def test_bad_action_and_num_envs():
    env = AvoidEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action 3"):
        env.step(3)
    with pytest.raises(ValueError, match="num_envs 0"):
        AvoidVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="DISABLED"):
        AvoidVectorEnv(num_envs=2, autoreset_mode=AutoresetMode.DISABLED)


def test_free_path_observation_is_the_q4_state():
    env = AvoidEnv(observation="freepath")
    obs, _ = env.reset(seed=0)
    assert obs == int(free_path(env.arena.sense(env.state))[0]) == 0  # paper start: ahead (Fig. 5)


def test_import_zltorch_without_gymnasium():
    code = ("import sys; sys.modules['gymnasium'] = None\n"
            "import zltorch, zltorch.arena, zltorch.experiment\n"
            "try:\n    import zltorch.envs\nexcept ImportError:\n    print('no-envs')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "no-envs"


def test_sb3_env_checker():
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker",
                                      reason="stable-baselines3 not installed: pip install -e "
                                             "'.[rl]'")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(AvoidEnv(observation="freepath"), warn=True)
