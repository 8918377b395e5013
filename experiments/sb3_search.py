#!/usr/bin/env python
"""The modern baselines given the controllers' search (issue 22, item 4): Stable-Baselines3 DQN or
PPO on zltorch/Avoid-v0, their usual hyperparameters tuned with Optuna, each set scored as the
controllers are: every repetition a fresh agent trained for exactly --episodes trials (§4.3: 150)
of up to --moves moves on each training layout, the score the mean over layouts and repetitions
of the travelling proportion of the last --last trials, measured on those training trials.

    python experiments/sb3_search.py --algo ppo --storage sqlite:///results/sb3.db --n-trials 64
    python experiments/sb3_search.py --algo dqn --layouts paper,sparse:0-4,dense:0-4,corridors:0-4 \
        --reps 4 --storage postgresql://tuner@127.0.0.1:5433/zlstudies --n-trials 1024

Dimensions. DQN: hidden layers, learning rate, γ, batch size, train frequency, target-update
interval, ε at the end and the trial by which it gets there (by trial, as dqn_baseline.py).
PPO: hidden layers, learning rate, γ, n_steps, batch size, epochs, GAE λ, clip range, entropy
coefficient. Each set's per-layout scores are kept as user attributes; the MedianPruner stops a set
after a layout where it is below the median of completed sets. A killed worker loses no completed
set: run the same command again (the study resumes by name). Writes only into --storage; prints the
best sets at the end.

Cost: one DQN repetition of 150 x 400 is about 48 s of one core (docs/arena.md), PPO of the
same order; a set on 16 layouts x 4 repetitions is 64 of them, about 50 core-minutes, so 1,024
sets are about 850 core-hours.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

from zltorch import cli
from zltorch.cli import arg, size

ALGOS = ("dqn", "ppo")


@dataclass
class Args:
    algo: str = arg("ppo", "dqn or ppo", choices=ALGOS)
    layouts: str = arg("paper", "training layouts, as fitting/search.py --layouts")
    observation: str = arg("freepath", "env observation: freepath, raw or sensors",
                           choices=("freepath", "raw", "sensors"))
    reps: int = size("reps", 4, "per set and layout")
    episodes: int = arg(150, "training trials per repetition (§4.3: 150)")
    moves: int = size("moves", 400, "§4.3: 400")
    last: int = size("last", 30)
    travel_cells: int = size("travel_cells", 10)
    storage: str = arg("", "Optuna storage URL (sqlite:///F.db, postgresql://...)")
    study_name: str = arg("", "study name (default: sb3-<algo>-<layouts>)")
    n_trials: int = arg(1, "sets this invocation evaluates")
    seed: int = size("seed", 0,
                     "the sampler's; repetition r of set n uses seed*1000003 + n*1000 + r")
    threads: int = arg(1, "torch CPU threads")


def _check(a: Args) -> None:
    if not a.storage:
        raise ValueError("--storage is required (e.g. sqlite:///results/sb3.db)")
    for name in ("episodes", "n_trials", "threads"):
        if getattr(a, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer")
    if a.last > a.episodes:
        raise ValueError(f"--last {a.last} exceeds --episodes {a.episodes}")


def suggest(algo: str, trial) -> dict:
    """The SB3 constructor arguments of one Optuna trial (module docstring: the dimensions)."""
    net = trial.suggest_categorical("net_arch", ["16", "32", "32,32", "64,64"])
    kw = {"learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
          "gamma": trial.suggest_float("gamma", 0.8, 0.999),
          "policy_kwargs": {"net_arch": [int(h) for h in net.split(",")]}}
    if algo == "dqn":
        kw.update(batch_size=trial.suggest_categorical("batch_size", [16, 32, 64]),
                  train_freq=trial.suggest_categorical("train_freq", [1, 4]),
                  target_update_interval=trial.suggest_int("target_update_interval", 50, 2000,
                                                           log=True),
                  buffer_size=60000, learning_starts=100)
        kw["eps_final"] = trial.suggest_float("eps_final", 0.0, 0.1)
        kw["eps_trials"] = trial.suggest_int("eps_trials", 5, 100, log=True)
    else:
        n_steps = trial.suggest_categorical("n_steps", [128, 256, 512, 1024])
        kw.update(n_steps=n_steps,
                  batch_size=trial.suggest_categorical("batch_size", [32, 64, 128]),
                  n_epochs=trial.suggest_categorical("n_epochs", [3, 5, 10]),
                  gae_lambda=trial.suggest_float("gae_lambda", 0.8, 1.0),
                  clip_range=trial.suggest_float("clip_range", 0.1, 0.3),
                  ent_coef=trial.suggest_float("ent_coef", 1e-4, 0.05, log=True))
    return kw


def run_repetition(algo: str, kw: dict, layout: str, a: Args, seed: int) -> list[dict]:
    """One fresh agent trained for exactly ``a.episodes`` trials in ``layout``; their records."""
    import gymnasium
    from dqn_baseline import TrialEpsilon, make_recorder
    from stable_baselines3 import DQN, PPO

    import zltorch.envs  # noqa: F401  (registers zltorch/Avoid-v0)
    env = gymnasium.make("zltorch/Avoid-v0", arena="raycast", layout=layout,
                         observation=a.observation, max_moves=a.moves)
    kw = dict(kw)
    if algo == "dqn":
        schedule = TrialEpsilon(1.0, kw.pop("eps_final"), kw.pop("eps_trials"))
        model = DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kw)
        model.exploration_schedule = schedule
    else:
        schedule = TrialEpsilon(0.0, 0.0, 1)        # unused by PPO; the recorder sets .trial
        model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kw)
    recorder = make_recorder(a.episodes, schedule)
    model.learn(total_timesteps=a.episodes * a.moves + 1, callback=recorder)
    env.close()
    return recorder.rows


def objective_for(a: Args, layouts: list[str]):
    import numpy as np
    import optuna

    def objective(trial) -> float:
        kw = suggest(a.algo, trial)
        per_layout = {}
        for li, lay in enumerate(layouts):
            scores = []
            for r in range(a.reps):
                seed = (a.seed * 1_000_003 + trial.number * 1000 + li * a.reps + r) % 2**31
                rows = run_repetition(a.algo, kw, lay, a, seed)[-a.last:]
                scores.append(float(np.mean([(not x["collided"]) and x["cells"] >= a.travel_cells
                                             for x in rows])))
            per_layout[lay] = float(np.mean(scores))
            value = float(np.mean(list(per_layout.values())))
            trial.report(value, li)
            trial.set_user_attr("travel_per_layout", per_layout)
            if li + 1 < len(layouts) and trial.should_prune():
                raise optuna.TrialPruned()
        return value
    return objective


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog="experiments/sb3_search.py", check=_check)


def main(argv=None) -> int:
    a = parse_args(argv)
    try:
        import optuna
        import stable_baselines3  # noqa: F401
        import torch
    except ImportError as e:
        return cli.fail("sb3_search.py", f"{e}: pip install -e \".[rl]\" (stable-baselines3, "
                        f"gymnasium, optuna)")
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
    from zltorch.search.layouts import expand_layouts
    from zltorch.studies.storage import StorageError, open_storage
    torch.set_num_threads(a.threads)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        layouts = expand_layouts(a.layouts)
        name = a.study_name or f"sb3-{a.algo}-{a.layouts.replace(',', '+').replace(':', '')}"
        study = optuna.create_study(
            study_name=name, storage=open_storage(a.storage, None), direction="maximize",
            load_if_exists=True, sampler=optuna.samplers.TPESampler(seed=a.seed),
            pruner=optuna.pruners.MedianPruner(n_startup_trials=8, n_warmup_steps=0))
        study.optimize(objective_for(a, layouts), n_trials=a.n_trials)
    except (StorageError, ValueError) as e:
        return cli.fail("sb3_search.py", e)
    except KeyboardInterrupt:
        return cli.interrupted("sb3_search.py", "completed sets are kept in the storage")
    done = [t for t in study.trials if t.value is not None and not math.isnan(t.value)]
    print(f"study {name!r}: {len(study.trials)} sets")
    for t in sorted(done, key=lambda t: -t.value)[:5]:
        print(f"  set {t.number}: travel {t.value:.3f} {t.params}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
