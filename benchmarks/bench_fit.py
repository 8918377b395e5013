#!/usr/bin/env python
"""Speed of fitting the ZL network to choice data: one likelihood + gradient pass over the bandit
data on the fused kernel (forward-mode sensitivities) against torch autograd through zl_step, in
the same run, and the wall time of the fitting commands.

    python benchmarks/bench_fit.py DATA                       # everything (a few minutes)
    python benchmarks/bench_fit.py DATA --sizes 20 --skip-scripts

DATA: a choice file (hBayesDM's bandit2arm_exampleData.txt, 20 subjects x 100 trials; README
says where it comes from).

Sections:

1. one pass (log-likelihood of every trial of every agent and its gradient with respect to the
   default fitted parameters, lambda_pos, lambda_neg, psi, temperature, through their fitting
   transforms) at B = 20 and B = 200 agents (each subject played by B/20 agents with different
   parameters): passes per second of the fused path and of torch autograd, and their ratio
   (target: >= 100x at B = 200).  Both on --threads threads (default 1).
2. the whole Rescorla-Wagner fit of the data (fit_ml of the model rw, 10 starts; target <= 1 s).
3. the ZL fits (fit_zl, all trials, both choice rules): Adam (5 starts x 150 iterations, the
   fit_choices default before Gauss-Newton) against damped Gauss-Newton on the per-trial scores
   (10 starts, <= 100 iterations, fit_choices' default now): total log-likelihood and seconds
   (--skip-optimizers to leave out).
4. the wall time of ``python fitting/fit_choices.py DATA`` with its defaults (target <= 30 s)
   and of ``python fitting/recover.py`` with the settings docs/fitting.md documents.

Timings are wall-clock, the best of --repeat runs (section 1: the kernel's --repeat runs before
each of the --torch-repeat torch runs and after the last, so that both see the same phases of a
machine whose speed drifts). Prints its report; writes no file (the
scripts of section 4 write into a temporary folder, removed at the end).
"""

from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from zltorch import cli  # noqa: E402
from zltorch.cli import arg  # noqa: E402
from zltorch.fit.data.choices import load_choices  # noqa: E402
from zltorch.fit.inference.ml import fit_ml  # noqa: E402
from zltorch.fit.inference.zl_fit import fit_zl  # noqa: E402
from zltorch.fit.models import RW  # noqa: E402
from zltorch.fit.models.zl.likelihood import (  # noqa: E402
    DEFAULT_FIT,
    theta_to_values,
    zl_params_from_values,
    zl_trial_logprobs,
)  # noqa: E402
from zltorch.kernels import set_kernel_options  # noqa: E402
from zltorch.kernels.fit import fit_available  # noqa: E402

#: recover.py as docs/fitting.md documents it.
RECOVER_ARGS = ("--sets", "50", "--starts", "3", "--iters", "25", "--optuna-rounds", "12",
                "--seed", "0", "--no-progress")


@dataclass
class Args:
    data: str | None = arg(None, "choice data file (hBayesDM bandit2arm_exampleData.txt); "
                           "required", positional=True, metavar="DATA")
    sizes: str = arg("20,200", "comma-separated batch sizes B of section 1")
    repeat: int = arg(3, "best of this many runs")
    threads: int = arg(1, "torch and kernel threads")
    torch_repeat: int = arg(1, "runs of the (slow) torch pass")
    skip_optimizers: bool = arg(False, "skip section 3 (Adam against Gauss-Newton)")
    skip_scripts: bool = arg(False, "skip section 4 (the commands' wall times)")


def parse_args(argv=None) -> Args:
    """The arguments; creates nothing."""
    def check(a: Args) -> None:
        if a.data is None or not Path(a.data).is_file():
            raise ValueError(f"DATA {a.data!r} is not a file")
        for s in a.sizes.split(","):
            if not s.strip().isdigit() or int(s) < 1:
                raise ValueError(f"--sizes: {s!r} is not a positive integer")
    return cli.parse(Args, argv, __doc__, prog="bench_fit.py", check=check)


def _best(fn, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _best_interleaved(fast, slow, repeat: int, slow_repeat: int) -> tuple[float, float]:
    """Best times of ``fast`` and ``slow``, measured in alternation: ``repeat`` runs of ``fast``
    before each run of ``slow`` and after the last, so that both see the same phases of the
    machine (this VM's speed drifts by tens of per cent within minutes; a ratio of two bests
    taken in different minutes would measure the drift)."""
    t_fast = t_slow = math.inf
    for i in range(slow_repeat + 1):
        t_fast = min(t_fast, _best(fast, repeat))
        if i < slow_repeat:
            t_slow = min(t_slow, _best(slow, 1))
    return t_fast, t_slow


def one_pass(data, B: int, backend: str, seed: int = 0):
    """A closure running one likelihood + gradient pass for B agents on ``backend``."""
    S = data.n_subjects
    agent_subject = torch.arange(B) % S
    g = torch.Generator().manual_seed(seed)
    theta0 = torch.rand(B, len(DEFAULT_FIT), generator=g, dtype=torch.float64) * 2 - 1

    def run():
        theta = theta0.clone().requires_grad_(True)
        params, temp, lapse = zl_params_from_values(theta_to_values(theta, DEFAULT_FIT))
        lp = zl_trial_logprobs(params, temp, data, agent_subject, lapse=lapse, backend=backend)
        (grad,) = torch.autograd.grad(lp.sum(), theta)
        return lp.detach(), grad
    return run


def _script(argv, cwd) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, *argv], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed:\n{proc.stderr[-2000:]}")
    return time.perf_counter() - t0


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    set_kernel_options(threads=args.threads)
    data = load_choices(args.data, dtype=torch.float64)
    S, T = data.responses.shape
    print(f"data: {args.data}: {S} subjects x {T} trials; threads {args.threads}; "
          f"kernel available: {fit_available()}")

    print("\n1. one likelihood + gradient pass (4 fitted parameters)")
    print(f"{'B':>6} {'fused passes/s':>15} {'torch passes/s':>15} {'ratio':>8} "
          f"{'max |dlogp|':>12} {'max rel dgrad':>14}")
    for B in (int(s) for s in args.sizes.split(",")):
        fused, ref = one_pass(data, B, "fused"), one_pass(data, B, "torch")
        t_f, t_t = _best_interleaved(fused, ref, args.repeat, args.torch_repeat)
        (lp_f, g_f), (lp_t, g_t) = fused(), ref()
        rel = float(((g_f - g_t).abs() / g_t.abs().clamp(min=1e-12)).max())
        print(f"{B:>6} {1 / t_f:>15.1f} {1 / t_t:>15.3f} {t_t / t_f:>7.0f}x "
              f"{float((lp_f - lp_t).abs().max()):>12.1e} {rel:>14.1e}")

    print("\n2. Rescorla-Wagner fit (fit_ml of the model rw, 10 starts)")
    t_rw = _best(lambda: fit_ml(RW(), data, n_starts=10), args.repeat)
    print(f"   {t_rw:.3f} s (target <= 1 s)")

    if not args.skip_optimizers:
        print("\n3. ZL fits of every subject (all trials): Adam against Gauss-Newton")
        print(f"   {'rule':<8} {'optimizer':<28} {'total LL':>10} {'seconds':>8}")
        for rule in ("softmax", "zl"):
            for opt, starts, iters in (("adam", 5, 150), ("newton", 10, 100)):
                t0 = time.perf_counter()
                fit = fit_zl(data, n_starts=starts, iters=iters, seed=0, choice_rule=rule,
                             optimizer=opt)[0]
                what = f"{opt}, {starts} starts x {'<= ' if opt == 'newton' else ''}{iters}"
                print(f"   {rule:<8} {what:<28} {float(fit.loglik.sum()):>10.1f} "
                      f"{time.perf_counter() - t0:>8.1f}")

    if not args.skip_scripts:
        print("\n4. the commands, wall time (threads as their defaults)")
        with tempfile.TemporaryDirectory() as tmp:
            t_fc = _script([str(ROOT / "fitting" / "fit_choices.py"), args.data, "--out",
                            str(Path(tmp) / "fc"), "--no-progress"], ROOT)
            print(f"   fit_choices.py DATA (defaults): {t_fc:.1f} s (target <= 30 s)")
            t_rc = _script([str(ROOT / "fitting" / "recover.py"), *RECOVER_ARGS, "--out",
                            str(Path(tmp) / "rc")], ROOT)
            print(f"   recover.py {' '.join(RECOVER_ARGS)}: {t_rc:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
