#!/usr/bin/env python
"""Hierarchical Rescorla-Wagner by NUTS: zltorch (Pyro NUTS on the project's likelihood) against
hBayesDM's own ``bandit2arm_delta.stan`` through pystan, the same model (prior "hbayesdm") and
the same data in the same run.

    python benchmarks/bench_bayes.py DATA --stan-file PATH/bandit2arm_delta.stan
    python benchmarks/bench_bayes.py DATA --stan-python /path/to/venv/bin/python

DATA: hBayesDM's bandit2arm_exampleData.txt (20 subjects x 100 trials). The Stan file is never
shipped with zltorch: give its path, or install hbayesdm (its stan_files are searched). pystan
3.9 may live in another environment (it pins numpy < 2): --stan-python runs the Stan half there
(a subprocess; its build and sampling timed apart). Without pystan or the Stan file the Stan half
is skipped with the reason.

Reports: the cost of one potential + gradient evaluation of zltorch's NUTS (one chain, and the
chains stacked) against Stan's (its sampling time over its leapfrog steps); wall time of
zltorch's NUTS (no compile step; --no-nuts: projected from Stan's leapfrog steps), of its SVI
(low-rank guide) and its group EM, against Stan's build + sampling; bulk ESS per second
(minimum and median over the subject parameters), divergences, and the per-subject posterior
means of A (alpha) and tau (beta) of Stan against zltorch's NUTS, SVI and EM MAP, with r.
Writes the JSON report to --out if given (nothing otherwise).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from zltorch import cli  # noqa: E402
from zltorch.cli import arg, size  # noqa: E402


@dataclass
class Args:
    data: str = arg(None, "choice file (hBayesDM bandit2arm format)", positional=True)
    stan_file: str | None = arg(None, "hBayesDM's bandit2arm_delta.stan (default: an installed "
                                "hbayesdm's)")
    stan_python: str = arg(sys.executable, "python with pystan 3.9 for the Stan half")
    chains: int = arg(4, "chains of both")
    draws: int = arg(1000, "draws per chain after warm-up")
    warmup: int = arg(1000, "warm-up iterations per chain")
    max_tree_depth: int = arg(10, "maximum tree depth of both (Stan's max_depth)")
    stack: bool = arg(True, "zltorch: every chain in one batched potential")
    nuts: bool = arg(True, "run zltorch's NUTS with these settings (else only its gradient "
                     "cost, SVI and EM, and the NUTS time projected from Stan's leapfrog steps)")
    svi_steps: int = arg(2000, "zltorch SVI steps (low-rank guide)")
    grad_repeat: int = arg(50, "gradient evaluations timed")
    seed: int = size("seed", 0, "both samplers")
    out: str | None = arg(None, "write the JSON report here")


_STAN_RUN = r"""
import json, sys, time
import stan
spec = json.load(open(sys.argv[1]))
t0 = time.time()
import re
# hBayesDM's files open with an #include of its licence header, which is not shipped with them,
# and declare arrays in the syntax Stan 2.33 removed: "int x[N, T];" -> "array[N, T] int x;"
old = re.compile(r"^(\s*)((?:int|real)(?:<[^>]*>)?)\s+(\w+)\[([^\]]+)\];")
code = "".join(old.sub(r"\1array[\4] \2 \3;", l) for l in open(spec["stan_file"])
               if not l.startswith("#include"))
post = stan.build(code, data=spec["data"], random_seed=spec["seed"])
t1 = time.time()
fit = post.sample(num_chains=spec["chains"], num_samples=spec["draws"],
                  num_warmup=spec["warmup"], max_depth=spec["max_depth"])
t2 = time.time()
out = {"build_s": t1 - t0, "sample_s": t2 - t1}
for name in ("A", "tau", "mu_A", "mu_tau"):
    out[name] = fit[name].tolist()
out["divergent"] = int(sum(fit["divergent__"].ravel()))
out["n_leapfrog"] = int(sum(fit["n_leapfrog__"].ravel()))
json.dump(out, open(sys.argv[2], "w"))
"""


def find_stan_file(given):
    if given:
        p = Path(given)
        if not p.is_file():
            raise ValueError(f"--stan-file {given}: no such file")
        return p
    try:
        import hbayesdm
    except ImportError:
        return None
    hits = list(Path(hbayesdm.__file__).parent.rglob("bandit2arm_delta.stan"))
    return hits[0] if hits else None


def run_stan(args, data, stan_file):
    """The Stan half in --stan-python: {build_s, sample_s, A, tau (draws, S) ...} or a reason."""
    check = subprocess.run([args.stan_python, "-c", "import stan"], capture_output=True,
                           text=True)
    if check.returncode:
        return None, f"pystan is not importable by {args.stan_python}: " \
                     f"{check.stderr.strip().splitlines()[-1]}"
    S, T = data.responses.shape
    choice = (data.responses + 1).tolist()            # Stan's categorical is 1-based
    stan_data = {"N": S, "T": T, "Tsubj": data.n_trials.tolist(), "choice": choice,
                 "outcome": data.outcomes.double().tolist()}
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "spec.json"
        res = Path(tmp) / "res.json"
        spec.write_text(json.dumps({"stan_file": str(stan_file), "data": stan_data,
                                    "seed": args.seed + 1, "chains": args.chains,
                                    "draws": args.draws, "warmup": args.warmup,
                                    "max_depth": args.max_tree_depth}))
        script = Path(tmp) / "run.py"
        script.write_text(_STAN_RUN)
        r = subprocess.run([args.stan_python, str(script), str(spec), str(res)],
                           capture_output=True, text=True)
        if r.returncode:
            return None, f"the Stan run failed: {r.stderr.strip().splitlines()[-1]}"
        return json.loads(res.read_text()), None


def _ess(draws_by_chain):
    import arviz as az
    return float(az.ess(np.asarray(draws_by_chain), method="bulk"))


def gradient_seconds(spec, chains: int, repeat: int) -> float:
    """Seconds per potential + gradient evaluation of zltorch's NUTS (``chains`` stacked)."""
    from dataclasses import replace

    import torch
    from pyro.infer.mcmc.util import initialize_model

    from zltorch.fit.inference.bayes.hierarchical import hierarchical_model, potential

    spec = replace(spec, stacked=chains)
    init, _, _, _ = initialize_model(hierarchical_model, model_args=(spec,))
    pot = potential(spec)
    z = {k: v.detach().clone().requires_grad_(True) for k, v in init.items()}
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(repeat):
            pe = pot(z)
            torch.autograd.grad(pe, list(z.values()))
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best


def _subject_means(values, C, D):
    return {n: v.reshape(C, D, -1).numpy() for n, v in values.items()}



def check(a: Args) -> None:
    find_stan_file(a.stan_file)


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog="bench_bayes.py", check=check)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from zltorch.fit.data.choices import load_choices
    from zltorch.fit.inference.bayes.engines import NutsSpec, SviSpec, run_nuts, run_svi
    from zltorch.fit.inference.bayes.hierarchical import HierSpec, derived
    from zltorch.fit.inference.em import fit_em
    from zltorch.fit.models.delta_rule import RW

    torch.set_num_threads(1)
    data = load_choices(args.data, dtype=torch.float64)
    spec = HierSpec(RW(), data, prior="hbayesdm")
    report = {"settings": vars(args), "zltorch": {}}
    # Stan first: a failure to build shows before zltorch's half has run
    stan_file = find_stan_file(args.stan_file)
    if stan_file is None:
        stan, reason = None, "no Stan file (give --stan-file or install hbayesdm)"
    else:
        stan, reason = run_stan(args, data, stan_file)
    z = report["zltorch"]
    z["gradient_s_1_chain"] = gradient_seconds(spec, 1, args.grad_repeat)
    z["gradient_s_stacked"] = gradient_seconds(spec, args.chains, args.grad_repeat)
    means = {}
    if args.nuts:
        t0 = time.time()
        post = run_nuts(spec, NutsSpec(chains=args.chains, draws=args.draws, warmup=args.warmup,
                                       seed=args.seed, max_tree_depth=args.max_tree_depth,
                                       stack=args.stack, progress=True))
        z["nuts_seconds"] = time.time() - t0
        z["nuts_divergences"] = int(post.stats["diverging"].sum())
        C, D = post.shape
        vals = _subject_means(derived(spec, post.flat())["values"], C, D)
        for ours in ("alpha", "beta"):
            ess = [_ess(vals[ours][:, :, s]) for s in range(vals[ours].shape[2])]
            z[f"ess_bulk_{ours}"] = {"min": min(ess), "median": float(np.median(ess))}
            z[f"ess_per_s_{ours}"] = float(np.median(ess)) / z["nuts_seconds"]
            means[f"nuts_{ours}"] = vals[ours].mean((0, 1))
    t0 = time.time()
    svi = run_svi(spec, SviSpec("lowrank", steps=args.svi_steps, draws=1000, seed=args.seed))
    z["svi_seconds"] = time.time() - t0
    sv = derived(spec, svi.flat())["values"]
    t0 = time.time()
    em = fit_em(RW(), data, seed=args.seed, n_samples=0)
    z["em_seconds"] = time.time() - t0
    for ours in ("alpha", "beta"):
        means[f"svi_{ours}"] = sv[ours].mean(0).numpy()
        means[f"em_{ours}"] = em.values[ours].numpy()
    z["means"] = {k: v.tolist() for k, v in means.items()}
    if stan is not None:
        total = stan["build_s"] + stan["sample_s"]
        st = {"build_s": stan["build_s"], "sample_s": stan["sample_s"], "total_s": total,
              "divergences": stan["divergent"], "n_leapfrog": stan["n_leapfrog"],
              "gradient_s": stan["sample_s"] / stan["n_leapfrog"]}
        st["zltorch_gradient_over_stan"] = z["gradient_s_1_chain"] / st["gradient_s"]
        # zltorch's NUTS time for Stan's leapfrog steps: one chain at a time, or stacked chains
        # (each stacked step serves every chain)
        z["nuts_projected_s_sequential"] = stan["n_leapfrog"] * z["gradient_s_1_chain"]
        z["nuts_projected_s_stacked"] = stan["n_leapfrog"] / args.chains * z["gradient_s_stacked"]
        for ours, theirs in (("alpha", "A"), ("beta", "tau")):
            x = np.asarray(stan[theirs]).reshape(data.n_subjects, args.chains, args.draws)
            ess = [_ess(x[s]) for s in range(x.shape[0])]
            st[f"ess_bulk_{ours}"] = {"min": min(ess), "median": float(np.median(ess))}
            st[f"ess_per_s_{ours}"] = float(np.median(ess)) / total
            m = x.mean((1, 2))
            st.setdefault("means", {})[ours] = m.tolist()
            for who in ("nuts", "svi", "em"):
                if f"{who}_{ours}" in means:
                    st[f"r_{who}_{ours}"] = float(np.corrcoef(m, means[f"{who}_{ours}"])[0, 1])
                    st[f"max_abs_diff_{who}_{ours}"] = float(
                        np.abs(m - means[f"{who}_{ours}"]).max())
        report["stan"] = st
        if "nuts_seconds" in z:
            report["ratio_stan_over_zltorch_nuts"] = total / z["nuts_seconds"]
        report["ratio_stan_over_zltorch_svi"] = total / z["svi_seconds"]
    else:
        report["stan"] = {"skipped": reason}
    short = {k: v for k, v in report.items() if k != "settings"}
    print(json.dumps(short, indent=1, default=float))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
