#!/usr/bin/env python
"""Speed of ZL with response times (model ``zl_rt``, zltorch.fit.models.zl.timing): one likelihood +
score pass on the kernel against the torch reference (autograd through the trial loop) in the
same run, and the individual (Newton on the kernel's scores) and group (EM) fits of a data set
shaped like HDDM's PST example (28 subjects, 113-360 trials; target: both fits <= 120 s).

    python benchmarks/bench_zl_time.py [--csv /work/shared/data/hddm/rlddm_data.csv] [--seed 0]

The data are simulated (zl_rt's simulator on a 0.8/0.2 two-choice bandit, the sampling box of
its parameters), with the trial count of each subject of --csv (its ``subj_idx`` rows; without
the file, 28 subjects of 300 trials), and, for the fit, the three pairs of the PST as cues
(cue uniform in 0..2: the network then has one CS per pair and the context, 4 CSs, as it will on
the real data; the timing depends on the shapes, not on where the choices came from).
Prints its report; writes no file.
"""

from __future__ import annotations

import csv
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from zltorch import cli  # noqa: E402
from zltorch.cli import arg, size  # noqa: E402
from zltorch.fit.data.choices import ChoiceData  # noqa: E402
from zltorch.fit.data.designs import BanditDesign  # noqa: E402
from zltorch.fit.inference.em import fit_em  # noqa: E402
from zltorch.fit.inference.ml import fit_ml  # noqa: E402
from zltorch.fit.models.zl.rt_model import ZLTimeModel, time_scores, zl_rt_trial_logprobs  # noqa: E402
from zltorch.fit.models.zl.timing import response_times, with_response_times  # noqa: E402
from zltorch.kernels.fit import fit_available  # noqa: E402


@dataclass
class Args:
    csv: str = arg("/work/shared/data/hddm/rlddm_data.csv",
                   "HDDM's rlddm_data.csv: the trial counts per subject (optional)")
    seed: int = size("seed", 0, "the simulated data and the fits")
    starts: int = arg(5, "ML starts per subject")
    torch_trials: int = arg(60, "trials of the torch reference pass (it is slow)")
    threads: int = arg(1, "torch and kernel threads")


def trial_counts(path: Path) -> list[int]:
    """Trials per subject of an HDDM csv (its subj_idx column); 28 x 300 without the file."""
    if not path.is_file():
        return [300] * 28
    with path.open() as f:
        counts = Counter(row["subj_idx"] for row in csv.DictReader(f))
    return list(counts.values())


def pst_shaped(counts: list[int], seed: int) -> tuple[ZLTimeModel, ChoiceData, dict]:
    model = ZLTimeModel()
    g = torch.Generator().manual_seed(seed)
    S, T = len(counts), max(counts)
    truth = model.sample_values(S, g)
    sim = model.simulate(truth, BanditDesign(reward_probs=(0.8, 0.2), n_trials=T), g)
    mask = torch.arange(T)[None] < torch.tensor(counts)[:, None]
    cues = torch.randint(0, 3, (S, T), generator=g)
    data = ChoiceData(responses=sim.responses * mask, outcomes=sim.outcomes * mask,
                      cues=cues * mask, trials=sim.trials, mask=mask,
                      subjects=[f"s{i}" for i in range(S)], n_responses=2, n_cues=3,
                      task="bandit")
    return model, with_response_times(data, response_times(sim)), truth


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, description=__doc__)


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    if not fit_available():
        return cli.fail("bench_zl_time.py", "the compiled kernel is not available")
    counts = trial_counts(Path(args.csv))
    model, data, truth = pst_shaped(counts, args.seed)
    S = data.n_subjects
    print(f"data: {S} subjects, {int(data.mask.sum())} trials ({min(counts)}-{max(counts)} "
          f"per subject), 3 cues, RTs {float(data.rt.nanquantile(0.5)):.2f} s median")

    # 1. one pass, kernel against torch autograd, on the first --torch-trials trials
    short = ChoiceData(responses=data.responses[:, :args.torch_trials],
                       outcomes=data.outcomes[:, :args.torch_trials],
                       cues=data.cues[:, :args.torch_trials],
                       trials=data.trials[:, :args.torch_trials],
                       mask=data.mask[:, :args.torch_trials], subjects=data.subjects,
                       n_responses=2, n_cues=3, task="bandit")
    with_response_times(short, data.rt[:, :args.torch_trials])
    agents = torch.arange(S)
    t = time.perf_counter()
    for _ in range(5):
        time_scores(truth, model.names, short, agents)
    fast = (time.perf_counter() - t) / 5
    t = time.perf_counter()
    leaf = {n: v.clone().requires_grad_(True) for n, v in truth.items()}
    lp = zl_rt_trial_logprobs(leaf, short, agents, backend="torch")
    torch.autograd.grad(lp.sum(), list(leaf.values()))
    slow = time.perf_counter() - t
    print(f"1. one pass (log p and scores of {S} x {args.torch_trials} trials, "
          f"{model.k} parameters): kernel {fast * 1e3:.1f} ms, torch autograd {slow:.2f} s, "
          f"ratio {slow / fast:.0f}x")

    # 2. the individual fits and the EM on the whole set
    # wall and CPU time: on a shared machine the CPU time is what one free core would take
    t, c = time.perf_counter(), time.process_time()
    ml = fit_ml(model, data, n_starts=args.starts, seed=args.seed)
    t_ml, c_ml = time.perf_counter() - t, time.process_time() - c
    t, c = time.perf_counter(), time.process_time()
    em = fit_em(model, data, ml=ml, n_samples=0)
    t_em, c_em = time.perf_counter() - t, time.process_time() - c
    print(f"2. individual fit (Newton on the kernel's scores, {args.starts} starts): "
          f"{t_ml:.1f} s wall, {c_ml:.1f} s CPU, sum LL {float(ml.loglik.sum()):.1f}")
    print(f"   EM ({em.n_iter} iterations, {em.stopped}): {t_em:.1f} s wall, {c_em:.1f} s CPU")
    total, cpu = t_ml + t_em, c_ml + c_em
    print(f"summary: zl_rt individual + EM on {S} subjects: {total:.1f} s wall, {cpu:.1f} s "
          f"CPU ({'within' if cpu <= 120 else 'OVER'} the 120 s target in CPU time); one "
          f"pass {slow / fast:.0f}x faster than torch autograd")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(cli.interrupted("bench_zl_time.py"))
