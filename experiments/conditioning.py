"""Which conditioning paradigm the ZL network shows under which reading and parameter set.

Runs, for 50 agents each: the free-path avoidance toy task (Table 3, traces reset per move vs never
reset), classical acquisition with a US-only control, extinction, blocking, and appetitive reward
learning, under Table 3 and under zltorch's stated CLASSICAL_PARAMS.  Prints the table of
docs/model.md ("Which paradigm works under which reading"), writes conditioning.png and
conditioning.json into --out.

    python experiments/conditioning.py --out results/conditioning
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from zltorch import ZLNetwork, ZLParams, cli
from zltorch.cli import arg, size
from zltorch.paradigms import (
    CLASSICAL_PARAMS,
    TABLE3,
    ClassicalSchedule,
    classical_trials,
    free_path_task,
    reward_task,
)


@dataclass
class Args:
    out: str = arg("results/conditioning", "output folder (written whole at the end)",
                   output="folder")
    agents: int = arg(50, "agents per condition")
    moves: int = arg(1500, "moves of the avoidance toy task")
    trials: int = arg(30, "classical trials per phase")
    seed: int = size("seed", 0)


def _check(args: Args) -> None:
    for name in ("agents", "moves", "trials"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be >= 1, got {getattr(args, name)}")


def parse_args(argv=None) -> Args:
    """The checked arguments; creates nothing. Bad input: a message and exit status 2."""
    return cli.parse(Args, argv, __doc__, prog="experiments/conditioning.py", check=_check)


def classical_suite(params: ZLParams, args: Args, g: torch.Generator) -> dict:
    B, T = args.agents, args.trials
    n2 = ZLNetwork(2, 3, params)
    paired, state = classical_trials(n2, T, ClassicalSchedule(cs_columns=(0,)), batch=B,
                                     generator=g)
    control, _ = classical_trials(n2, T, ClassicalSchedule(cs_columns=()), batch=B, generator=g)
    control_carried, _ = classical_trials(n2, T, ClassicalSchedule(cs_columns=()), batch=B,
                                          reset_traces=False, generator=g)
    paired_carried, _ = classical_trials(n2, T, ClassicalSchedule(cs_columns=(0,)), batch=B,
                                         reset_traces=False, generator=g)
    extinct, _ = classical_trials(n2, T, ClassicalSchedule(cs_columns=(0,), us=False),
                                  state=state, generator=g)
    n3 = ZLNetwork(3, 3, params)
    test_b = ClassicalSchedule(cs_columns=(1,), us=False)
    _, s = classical_trials(n3, T, ClassicalSchedule(cs_columns=(0,)), batch=B, generator=g)
    _, s = classical_trials(n3, T, ClassicalSchedule(cs_columns=(0, 1)), state=s, generator=g)
    blocked, _ = classical_trials(n3, 1, test_b, state=s, generator=g)
    _, s = classical_trials(n3, T, ClassicalSchedule(cs_columns=(0, 1)), batch=B, generator=g)
    compound, _ = classical_trials(n3, 1, test_b, state=s, generator=g)
    _, s = classical_trials(n3, T, ClassicalSchedule(cs_columns=(1,)), batch=B, generator=g)
    alone, _ = classical_trials(n3, 1, test_b, state=s, generator=g)
    mean = lambda x: x.mean(dim=1).tolist()   # noqa: E731  (per-trial mean over agents)
    return {
        "acquisition_p_before_us": mean(paired),
        "us_only_control_reset": mean(control),
        "us_only_control_carried": mean(control_carried),
        "acquisition_carried": mean(paired_carried),
        "extinction_p_before_us": mean(extinct),
        "blocking": {"B_after_A_pretraining": blocked.mean().item(),
                     "B_in_compound_only": compound.mean().item(),
                     "B_alone": alone.mean().item()},
    }


def block_means(x: torch.Tensor, width: int) -> list[float]:
    f = x.float().mean(dim=1)
    return [f[i:i + width].mean().item() for i in range(0, len(f), width)]


def main(argv=None) -> int:
    args = parse_args(argv)
    g = torch.Generator().manual_seed(args.seed)     # the one random stream of every paradigm
    out = Path(args.out)
    try:
        with cli.staged(out, "conditioning.py") as tmp:
            res = run_paradigms(args, g)
            (tmp / "conditioning.json").write_text(json.dumps(res, indent=1))
            plot(res, tmp / "conditioning.png")
    except (cli.OutputRefused, OSError) as e:
        return cli.fail("conditioning.py", e)
    except KeyboardInterrupt:
        return cli.interrupted("conditioning.py")
    summary(res)
    print(f"\nwrote {out / 'conditioning.json'} and {out / 'conditioning.png'} "
          f"in {res['wall_seconds']:.0f} s")
    return 0


def run_paradigms(args: Args, g: torch.Generator) -> dict:
    """Every paradigm in turn, all drawing from ``g`` (so their order is part of the seed):
    avoidance toy task, the classical suite under two parameter sets, reward learning."""
    t0 = time.time()
    res: dict = {"seed": args.seed, "agents": args.agents,
                 "classical_params": {"eta_d": CLASSICAL_PARAMS.eta_d,
                                      "us_intensity": CLASSICAL_PARAMS.us_intensity}}
    for name, reset in (("move", "move"), ("never", "never")):
        net = ZLNetwork(4, 3, TABLE3.replace(trace_reset=reset))
        correct, _ = free_path_task(net, args.moves, batch=args.agents, generator=g)
        res[f"avoidance_table3_reset_{name}"] = block_means(correct, 100)
    res["classical_table3"] = classical_suite(TABLE3, args, g)
    res["classical_classical_params"] = classical_suite(CLASSICAL_PARAMS, args, g)
    for name, params in (("table3", TABLE3), ("table3_reset_never", TABLE3.replace(
            trace_reset="never")), ("classical_params", CLASSICAL_PARAMS)):
        chosen, _ = reward_task(ZLNetwork(2, 3, params, us="appetitive"), 400,
                                batch=args.agents, generator=g)
        res[f"reward_{name}"] = block_means(chosen, 50)
    res["wall_seconds"] = time.time() - t0
    return res


def plot(res: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 4, figsize=(17, 3.8))
    for k, lab in (("avoidance_table3_reset_move", "Table 3, reset each move"),
                   ("avoidance_table3_reset_never", "Table 3, never reset (literal)")):
        ax[0].plot([100 * i + 50 for i in range(len(res[k]))], res[k], "o-", label=lab)
    ax[0].axhline(1 / 3, color="grey", ls=":", label="chance")
    ax[0].set(title="Avoidance (free-path toy)", xlabel="move", ylabel="safe response chosen",
              ylim=(0, 1.05))
    ax[0].legend(fontsize=8)
    for k, lab, ls in (("classical_table3", "Table 3", "--"),
                       ("classical_classical_params", "CLASSICAL_PARAMS", "-")):
        c = res[k]
        n = len(c["acquisition_p_before_us"])
        ax[1].plot(range(n), c["acquisition_p_before_us"], ls, label=f"CS-US, {lab}")
        ax[1].plot(range(n), c["us_only_control_carried"], ls, alpha=0.6,
                   label=f"US only (trace carried), {lab}")
        ax[1].plot(range(n, 2 * n), c["extinction_p_before_us"], ls, label=f"extinction, {lab}")
    ax[1].set(title="Acquisition, control, extinction", xlabel="trial",
              ylabel="P just before the US")
    ax[1].legend(fontsize=7)
    names = ["B_after_A_pretraining", "B_in_compound_only", "B_alone"]
    for i, (k, lab) in enumerate((("classical_table3", "Table 3"),
                                  ("classical_classical_params", "CLASSICAL_PARAMS"))):
        ax[2].bar([j + 0.4 * i for j in range(3)], [res[k]["blocking"][n] for n in names], 0.4,
                  label=lab)
    ax[2].set_xticks([j + 0.2 for j in range(3)], ["B after A+", "B in AB+ only", "B alone"])
    ax[2].set(title="Blocking: P to B alone", ylabel="P")
    ax[2].legend(fontsize=8)
    for k, lab in (("reward_table3", "Table 3"),
                   ("reward_table3_reset_never", "Table 3, never reset"),
                   ("reward_classical_params", "CLASSICAL_PARAMS")):
        ax[3].plot([50 * i + 25 for i in range(len(res[k]))], res[k], "o-", label=lab)
    ax[3].axhline(1 / 3, color="grey", ls=":")
    ax[3].set(title="Appetitive reward learning", xlabel="move",
              ylabel="rewarded response chosen", ylim=(0, 1.05))
    ax[3].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def summary(res: dict) -> None:
    f = lambda v: f"{v:.3f}"   # noqa: E731
    print("paradigm                         Table3/move   Table3/never  CLASSICAL_PARAMS")
    am, an = res["avoidance_table3_reset_move"], res["avoidance_table3_reset_never"]
    print(f"avoidance toy (first, last 100)  {f(am[0])},{f(am[-1])}  {f(an[0])},{f(an[-1])}   -")
    for key in ("acquisition_p_before_us", "us_only_control_reset", "acquisition_carried",
                "us_only_control_carried", "extinction_p_before_us"):
        a, c = res["classical_table3"][key], res["classical_classical_params"][key]
        print(f"{key:32s} {f(a[0])}->{f(a[-1])}               -     {f(c[0])}->{f(c[-1])}")
    for k in ("B_after_A_pretraining", "B_in_compound_only", "B_alone"):
        print(f"blocking {k:23s} {f(res['classical_table3']['blocking'][k])}"
              f"                      {f(res['classical_classical_params']['blocking'][k])}")
    r = (res["reward_table3"], res["reward_table3_reset_never"], res["reward_classical_params"])
    print(f"reward (first, last 50 moves)    {f(r[0][0])},{f(r[0][-1])}  {f(r[1][0])},"
          f"{f(r[1][-1])}   {f(r[2][0])},{f(r[2][-1])}")


if __name__ == "__main__":
    sys.exit(main())
