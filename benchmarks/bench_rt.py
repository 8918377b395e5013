#!/usr/bin/env python
"""Speed of the choice-and-RT models (zltorch/fit/models/ddm): the batched Wiener density
against the per-trial loop over the reference density, the fast derivatives against autograd
through the trial loop, and the wall time of the RL-DDM's individual and EM fits of a data set.

    python benchmarks/bench_rt.py DATA          # DATA: HDDM's rlddm_data.csv (28 subjects)

Sections:

1. the log density of every trial of DATA at one parameter set: wfpt_logpdf (one batched call)
   against wfpt_logpdf_loop (a Python loop over the trials, the slow transcription), seconds and
   ratio;
2. one (log-likelihood, gradient, Hessian) of the RL-DDM for every subject: the fast path
   (zltorch.fit.models.ddm.fast) against autograd through the trial loop with central differences
   (fit_ml's default), seconds and ratio;
3. the RL-DDM fits of all subjects: fit_ml (3 starts) and fit_em (its iBIC on --samples prior
   samples), seconds; target: both together <= 60 s.

Timings are wall-clock, the best of --repeat runs, after one warm-up call (torch loads part of
its autograd machinery on the first double backward, a one-time cost of seconds). Prints its
report; writes no file.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from zltorch import cli
from zltorch.cli import arg


@dataclass
class Args:
    data: str | None = arg(None, "PST data with RTs (HDDM's rlddm_data.csv); required",
                           positional=True)
    repeat: int = arg(3, "runs per timing (the best is reported)")
    samples: int = arg(500, "prior samples of the EM's iBIC")
    threads: int = arg(1, "torch threads")


def _best(fn, repeat):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog="bench_rt.py")


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.data is None:
        return cli.fail("bench_rt.py", "give the data file")
    import torch

    from zltorch.fit.data.choices import load_choices
    from zltorch.fit.inference.em import fit_em
    from zltorch.fit.inference.ml import autograd_grad_fn, fit_ml, hessian_from_grad
    from zltorch.fit.models.ddm.models import RLDDM
    from zltorch.fit.models.ddm.wfpt import wfpt_logpdf, wfpt_logpdf_loop

    torch.set_num_threads(args.threads)
    try:
        data = load_choices(args.data)
    except ValueError as e:
        return cli.fail("bench_rt.py", e)
    t = data.rt[data.has_rt]
    up = data.responses[data.has_rt] == 1
    v = torch.linspace(-2, 2, t.numel(), dtype=torch.float64)
    batched, ref = _best(lambda: wfpt_logpdf(t, v, 1.7, 0.5, 0.19, up), args.repeat)
    loop, ref_loop = _best(lambda: [wfpt_logpdf_loop(float(a), float(b), 1.7, 0.5, 0.19, bool(c))
                                    for a, b, c in zip(t, v, up)], 1)
    diff = float((ref - torch.tensor(ref_loop, dtype=torch.float64)).abs().max())
    print(f"1. density of {t.numel()} trials: batched {batched * 1e3:.2f} ms, per-trial loop "
          f"{loop * 1e3:.0f} ms: {loop / batched:.0f}x (max |difference| {diff:.1e})")

    model = RLDDM()
    S = data.n_subjects
    agents = torch.arange(S)
    theta = model.values_to_theta(model.defaults()).expand(S, -1).clone()
    fast = model.grad_fn_factory(model, data, agents)
    fast.hessian(theta)   # warm-up
    t_fast, _ = _best(lambda: fast.hessian(theta), args.repeat)
    slow = autograd_grad_fn(model, data, agents)
    t_slow, _ = _best(lambda: hessian_from_grad(slow, theta), 1)
    print(f"2. RL-DDM ll + gradient + Hessian of {S} subjects: fast {t_fast:.2f} s, autograd "
          f"through the trial loop + central differences {t_slow:.1f} s: {t_slow / t_fast:.0f}x")

    t0 = time.perf_counter()
    ml = fit_ml(model, data, n_starts=3, seed=0)
    t_ml = time.perf_counter() - t0
    t0 = time.perf_counter()
    em = fit_em(model, data, ml=ml, n_samples=args.samples)
    t_em = time.perf_counter() - t0
    total = t_ml + t_em
    print(f"3. RL-DDM fits of {S} subjects: ML (3 starts) {t_ml:.1f} s (log L "
          f"{float(ml.loglik.sum()):.1f}), EM {t_em:.1f} s ({em.n_iter} iterations, iBIC "
          f"{em.ibic:.1f} on {args.samples} samples): {total:.1f} s "
          f"({'within' if total <= 60 else 'OVER'} the 60 s target)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
