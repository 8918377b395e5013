"""A modern baseline: Stable-Baselines3 DQN on zltorch/Avoid-v0 at the budget of Gutnisky & Zanutto
(2004), §4.3.

Each repetition is a fresh DQN agent trained for exactly --episodes trials (§4.3: 150) of up to
--moves moves (400) from the start pose; a callback stops learning after the last trial, and the
metric, as the paper's, is measured on those training trials themselves (exploration included).
Writes into --out (built in a temporary folder beside it and renamed at the end, so an
interrupted run leaves no --out):

  per_trial.csv       per trial over repetitions: the columns of experiments/avoid.py (agent "dqn")
  per_episode.csv     per repetition and trial: success, travelling, moves, forward, forward
                      fraction, cells, distance
  summary.json        config, DQN hyperparameters, per-repetition last-30 success and travelling
                      proportions (arrays, for per-repetition tests against other agents), means,
                      wall time, versions
  learning_curve.png  proportion collision-free / travelling and forward fraction vs trial

    python experiments/dqn_baseline.py --reps 10 --out docs/results/dqn_paper
    python experiments/dqn_baseline.py --layout open --arena grid --observation raw
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path

import torch

from zltorch import cli, stats
from zltorch.cli import arg, size
from zltorch.experiment import (
    ExperimentResult,
    Records,
    per_trial_rows,
    travelled,
    write_rows_csv,
)

SB3_MISSING = ('experiments/dqn_baseline.py needs Stable-Baselines3 and gymnasium: '
               'pip install -e ".[rl]"')


@dataclass
class Args:
    arena: str = arg("raycast",
                     "arena: raycast (continuous, §4.2) or grid", choices=("raycast", "grid"))
    layout: str = arg("paper", "layout name or file the arena accepts (paper, open, ...)")
    observation: str = arg("freepath",
                           "DQN input: freepath (Q-4 "
                           "state), raw (Q-32 state) or "
                           "sensors (5 bits)", choices=("freepath", "raw", "sensors"))
    reps: int = size("reps", 10)
    episodes: int = arg(150, "training trials per repetition (§4.3: 150)")
    moves: int = size("moves", 400, "§4.3: 400")
    seed: int = size("seed", 0, "repetition r uses seed + r: SB3 seed=, env, torch, numpy")
    out: str = arg("", "output folder (\"\" = a new folder under results/)", output="folder")
    overwrite: bool = arg(False, "replace an --out that holds an earlier result of this script "
                          "(a folder with any other file is always refused)")
    last: int = size("last", 30, "summarised; §4.4: 30")
    travel_cells: int = size("travel_cells", 10)
    bin: int = arg(5, "trials per point of the learning curve (Fig. 9: 5)")
    threads: int = arg(1, "torch CPU threads")
    progress: bool = arg(True, "progress bar over repetitions (--no-progress to hide it)")
    # --- DQN (SB3) hyperparameters, chosen for a 4-state, 3-action problem -----------------------
    net_arch: str = arg("32,32", "hidden layers of the Q MLP (one-hot Discrete input)")
    learning_rate: float = arg(1e-3, "Adam step size")
    buffer_size: int = arg(60000, "replay buffer: holds every move of a 150 x 400 run")
    learning_starts: int = arg(100, "random moves collected before the first gradient step")
    batch_size: int = arg(32, "transitions per gradient step")
    gamma: float = arg(0.9, "discount (as zltorch's Q-4/Q-32 QParams: 0.9)")
    train_freq: int = arg(1, "moves between gradient steps")
    gradient_steps: int = arg(1, "gradient steps each time")
    target_update_interval: int = arg(250, "moves between target-network copies")
    eps_start: float = arg(1.0, "epsilon-greedy: exploration rate in trial 0 ...")
    eps_final: float = arg(0.01, "... decaying linearly to this ...")
    eps_trials: int = arg(30,
                          "... by this trial, then constant (cf. §4.3: ZL explores in trials "
                          "0-29)")


def _check(args: Args) -> None:
    """Bad input: ValueError with a one-line message (exit status 2)."""
    for name in ("episodes", "bin", "threads", "buffer_size", "batch_size", "train_freq",
                 "gradient_steps", "target_update_interval", "eps_trials"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer, "
                             f"got {getattr(args, name)}")
    for name in ("learning_starts",):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    for name in ("eps_start", "eps_final", "gamma"):
        v = getattr(args, name)
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            raise ValueError(f"--{name.replace('_', '-')} must be in [0, 1], got {v}")
    if not (math.isfinite(args.learning_rate) and args.learning_rate > 0):
        raise ValueError(f"--learning-rate must be a positive number, got {args.learning_rate}")
    try:
        if not all(int(h) > 0 for h in args.net_arch.split(",")):
            raise ValueError
    except ValueError:
        raise ValueError(f"--net-arch must be comma-separated positive layer sizes like 32,32, "
                         f"got {args.net_arch!r}") from None
    if args.last > args.episodes and "last" in cli.given(args):   # the default one is cut
        raise ValueError(f"--last {args.last} exceeds --episodes {args.episodes}")
    if args.out and not args.overwrite:
        out = Path(args.out)
        if out.is_dir() and any(out.iterdir()) and cli.read_manifest(out) is not None:
            raise ValueError(f"--out {args.out!r} holds an earlier result; choose another folder "
                             f"or pass --overwrite to replace it")


def _help_text() -> tuple[str, str]:
    doc = __doc__.split("\n\n")
    return "\n\n".join(doc[:2]), "\n\n".join(doc[2:])


def parse_args(argv=None) -> Args:
    """Parse and check the command line (bad input: a message and exit 2). Creates nothing."""
    return cli.parse(Args, argv, *_help_text(), check=_check)


def check_arena(args: Args) -> None:
    """The arena and layout, checked by the env itself (a ValueError naming the value): bad
    input exits 2 with its message, a missing Stable-Baselines3 / gymnasium exits 2 saying so."""
    p = cli.parser(Args, *_help_text())
    try:
        from zltorch.arena import make_arena
        make_arena(args.arena, args.layout)
    except ImportError:
        p.exit(2, SB3_MISSING + "\n")
    except ValueError as err:
        p.error(str(err))


def dqn_kwargs(args: Args) -> dict:
    """The SB3 DQN constructor arguments (recorded in summary.json)."""
    return dict(policy="MlpPolicy", learning_rate=args.learning_rate, buffer_size=args.buffer_size,
                learning_starts=args.learning_starts, batch_size=args.batch_size, gamma=args.gamma,
                train_freq=args.train_freq, gradient_steps=args.gradient_steps,
                target_update_interval=args.target_update_interval,
                exploration_initial_eps=args.eps_start, exploration_final_eps=args.eps_final,
                policy_kwargs={"net_arch": [int(h) for h in args.net_arch.split(",")]})


class TrialEpsilon:
    """Epsilon by trial, not by move: linear from ``start`` in trial 0 to ``final`` at trial
    ``n_trials``. SB3's own schedule runs over the move budget, but early trials last a few moves,
    so a move-based schedule would still be exploring heavily when the 150 trials are over."""

    def __init__(self, start: float, final: float, n_trials: int):
        self.start, self.final, self.n_trials, self.trial = start, final, n_trials, 0

    def __call__(self, progress_remaining: float) -> float:  # SB3's Schedule signature
        frac = min(self.trial / self.n_trials, 1.0)
        return self.start + frac * (self.final - self.start)


def make_recorder(n_episodes: int, schedule: TrialEpsilon):
    from stable_baselines3.common.callbacks import BaseCallback

    class TrialRecorder(BaseCallback):
        """Records each finished trial from the env's info and stops learning after
        ``n_episodes``."""

        def __init__(self):
            super().__init__()
            self.rows: list[dict] = []

        def _on_step(self) -> bool:
            done, info = bool(self.locals["dones"][0]), self.locals["infos"][0]
            if done:  # SB3's VecEnv keeps the info of the trial's last move, before its reset
                self.rows.append({k: info[k]
                                  for k in ("collided", "moves", "forward", "cells", "distance")})
                schedule.trial = len(self.rows)
            return len(self.rows) < n_episodes

    return TrialRecorder()


def run_repetition(args: Args, seed: int) -> list[dict]:
    """One fresh DQN agent trained for exactly ``args.episodes`` trials; their records."""
    import gymnasium
    from stable_baselines3 import DQN

    import zltorch.envs  # noqa: F401  (registers zltorch/Avoid-v0)

    env = gymnasium.make("zltorch/Avoid-v0", arena=args.arena, layout=args.layout,
                         observation=args.observation, max_moves=args.moves)
    model = DQN(env=env, seed=seed, device="cpu", verbose=0, **dqn_kwargs(args))
    schedule = TrialEpsilon(args.eps_start, args.eps_final, args.eps_trials)
    model.exploration_schedule = schedule
    recorder = make_recorder(args.episodes, schedule)
    # every trial is at most `moves` moves, so this budget always ends at the callback's stop
    model.learn(total_timesteps=args.episodes * args.moves + 1, callback=recorder)
    env.close()
    if len(recorder.rows) != args.episodes:
        raise RuntimeError(f"seed {seed}: {len(recorder.rows)} trials recorded, expected "
                           f"{args.episodes}")
    return recorder.rows


def to_records(reps: list[list[dict]]) -> Records:
    col = lambda k, dt: torch.tensor([[r[k] for r in rep] for rep in reps], dtype=dt)  # noqa: E731
    return Records(success=~col("collided", torch.bool), moves=col("moves", torch.long),
                   forward=col("forward", torch.long), distance=col("distance", torch.float64),
                   cells=col("cells", torch.long))


def episode_rows(rec: Records, args: Args) -> list[dict]:
    trav, ff = travelled(rec, args.travel_cells), rec.forward_fraction
    R, T = rec.success.shape
    return [{"agent": "dqn", "repetition": r, "trial": t, "success": int(rec.success[r, t]),
             "travelling": int(trav[r, t]), "moves": int(rec.moves[r, t]),
             "forward": int(rec.forward[r, t]), "forward_fraction": float(ff[r, t]),
             "cells": int(rec.cells[r, t]), "distance": float(rec.distance[r, t])}
            for r in range(R) for t in range(T)]


def summarise(rec: Records, args: Args, wall: float) -> dict:
    import gymnasium
    import stable_baselines3
    last = min(args.last, args.episodes)
    w = slice(args.episodes - last, args.episodes)
    succ = rec.success[:, w].double().mean(1).numpy()
    trav = travelled(rec, args.travel_cells)[:, w].double().mean(1).numpy()
    sd = lambda v: float(v.std(ddof=1)) if len(v) > 1 else 0.0  # noqa: E731
    return {
        "agent": "dqn", "config": asdict(args), "hyperparameters": dqn_kwargs(args),
        "exploration": f"epsilon-greedy, linear from {args.eps_start} in trial 0 to "
                       f"{args.eps_final} at trial {args.eps_trials}, then constant; the metric "
                       "includes it",
        "last": last,
        "per_rep_last_p_no_collision": succ.tolist(),
        "per_rep_last_p_travel_no_collision": trav.tolist(),
        "last_p_no_collision": float(succ.mean()), "last_p_no_collision_sd": sd(succ),
        "last_p_travel_no_collision": float(trav.mean()), "last_p_travel_no_collision_sd": sd(trav),
        "last_forward_fraction": float(rec.forward_fraction[:, w].mean()),
        "last_mean_cells": float(rec.cells[:, w].double().mean()),
        "last_mean_moves": float(rec.moves[:, w].double().mean()),
        "all_p_no_collision": float(rec.success.double().mean()),
        "total_moves": int(rec.moves.sum()),
        "wall_time_s": wall, "torch_threads": torch.get_num_threads(),
        "versions": {"torch": torch.__version__, "gymnasium": gymnasium.__version__,
                     "stable_baselines3": stable_baselines3.__version__},
    }


def plot_curve(rec: Records, args: Args, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    x, p = stats.bin_curve(rec.success.double().mean(0).numpy(), args.bin)
    _, pt = stats.bin_curve(travelled(rec, args.travel_cells).double().mean(0).numpy(), args.bin)
    _, ff = stats.bin_curve(rec.forward_fraction.mean(0).numpy(), args.bin)
    axes[0].plot(x, p, "o-", ms=3, label="no collision")
    axes[0].plot(x, pt, "--", label=f"no collision, >= {args.travel_cells} cells")
    axes[0].set_ylabel("proportion of repetitions")
    axes[0].legend(fontsize=8)
    axes[1].plot(x, ff, "o-", ms=3, color="tab:green")
    axes[1].set_ylabel("forward-move fraction")
    for ax in axes:
        ax.set_xlabel(f"trial (mean of {args.bin})")
        ax.set_ylim(-0.02, 1.02)
        ax.axvline(args.eps_trials - 0.5, color="0.7", lw=0.8, ls=":")
    fig.suptitle(f"SB3 DQN on zltorch/Avoid-v0 ({args.arena}, {args.layout}, {args.observation}): "
                 f"{args.reps} reps x {args.episodes} trials x {args.moves} moves", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    seeds = [args.seed + r for r in range(args.reps)]     # repetition r: SB3, env, torch, numpy
    check_arena(args)
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        print(SB3_MISSING, file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    out = Path(args.out or Path("results") / f"dqn-{args.arena}-{Path(args.layout).stem}-"
                                              f"{datetime.now():%Y%m%d-%H%M%S}")
    try:
        stage = cli.staged(out, "dqn_baseline.py")   # a bad --out fails before training
    except cli.OutputRefused as err:
        return cli.fail("dqn_baseline.py", err)
    except OSError as err:
        return cli.fail("dqn_baseline.py",
                        f"cannot write to --out {str(out)!r}: {err.strerror or err}")
    print(f"SB3 DQN, {args.reps} reps x {args.episodes} trials x {args.moves} moves, {args.arena} "
          f"arena, layout {args.layout!r}, observation {args.observation!r}; out {out}")
    try:
        with stage as tmp:
            t0 = time.perf_counter()
            rec = to_records(train(args, seeds))
            wall = time.perf_counter() - t0
            summary = write_outputs(rec, args, wall, tmp)
    except KeyboardInterrupt:
        print(file=sys.stderr)                 # end the progress bar's line first
        return cli.interrupted("dqn_baseline.py", f"nothing written to {out}")
    print_summary(summary, wall)
    print(f"wrote {', '.join(summary['files'])} to {out}")
    return 0


def train(args: Args, seeds: list[int]) -> list[list[dict]]:
    """One fresh agent per seed, trained in turn; their per-trial records."""
    from tqdm.auto import tqdm
    return [run_repetition(args, seed)
            for seed in tqdm(seeds, desc="repetitions", disable=not args.progress)]


def write_outputs(rec: Records, args: Args, wall: float, tmp: Path) -> dict:
    """per_trial.csv, per_episode.csv, learning_curve.png and summary.json; the summary."""
    result = ExperimentResult(config=None, names=["dqn"], records={"dqn": rec}, routes={},
                              wall_time=wall, loop_moves=int(rec.moves.sum()))
    write_rows_csv(tmp / "per_trial.csv", per_trial_rows(result, args.travel_cells))
    write_rows_csv(tmp / "per_episode.csv", episode_rows(rec, args))
    summary = summarise(rec, args, wall)
    summary["files"] = ["per_trial.csv", "per_episode.csv", "summary.json",
                        "learning_curve.png"]
    plot_curve(rec, args, tmp / "learning_curve.png")
    (tmp / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def print_summary(s: dict, wall: float) -> None:
    print(f"last {s['last']} trials: P(no collision) {s['last_p_no_collision']:.3f} (per-rep sd "
          f"{s['last_p_no_collision_sd']:.3f}), P(travel) {s['last_p_travel_no_collision']:.3f} "
          f"(sd {s['last_p_travel_no_collision_sd']:.3f}), forward fraction "
          f"{s['last_forward_fraction']:.2f}, cells {s['last_mean_cells']:.1f}; wall {wall:.0f} s")


if __name__ == "__main__":
    sys.exit(main())
