#!/usr/bin/env python
"""Hierarchical Rescorla-Wagner by NUTS: zltorch (Pyro NUTS on the project's likelihood) against
hBayesDM's own ``bandit2arm_delta.stan`` through pystan, the same model (prior "hbayesdm") and
the same data in the same run.

    python benchmarks/bench_bayes.py DATA --stan-file PATH/bandit2arm_delta.stan \\
        --stan-python /path/to/pystan-venv/bin/python --fresh-build --rounds 2 --out bench.json

DATA: hBayesDM's bandit2arm_exampleData.txt (20 subjects x 100 trials). The Stan file is never
shipped with zltorch: give its path, or install hbayesdm (its stan_files are searched). pystan
3.9 may live in another environment (it pins numpy < 2): --stan-python runs the Stan half there,
as a subprocess running benchmarks/stan/run_stan.py, which builds the model by httpstan's own
build function (pystan's HTTP client gives up after 300 s, which a C++ build exceeds on a loaded
machine) and then samples through pystan. Without pystan or the Stan file the Stan half is
skipped with the reason.

--fresh-build builds Stan's model in a new, empty httpstan cache (a temporary folder, removed at
the end), so the build is timed in this run; without it, the default cache decides (a cached
build is reported as cached, with its 0 s and the cache hit's time beside it). --rounds R runs
the two samplers in the order Stan, zltorch, zltorch, Stan, ... (R of each; the later Stan rounds
hit the cache), so that a load that drifts weighs on both; every wall time is reported with the
CPU seconds it took and the 1-minute loadavg (os.getloadavg) before and after it.

Reports: the seconds to compile zltorch's rw kernel (delta_fit.c, into an empty cache) and per
potential + gradient of zltorch's NUTS (the closed-form potential on that kernel, against
autograd through Pyro's traced model on the torch likelihood, the reference); the leapfrog steps
per draw of each sampler (after warm-up; zltorch's stacked chains share one trajectory); wall and
CPU time of each sampler; bulk ESS (minimum and
median over the subjects' A and tau) and ESS per second of wall time; divergences; the
per-subject posterior means of A (alpha) and tau (beta) side by side, with r and the largest
difference (and the SVI and EM MAP means, if run). Writes the JSON report to --out if given.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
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

RUN_STAN = Path(__file__).resolve().parent / "stan" / "run_stan.py"


@dataclass
class Args:
    data: str = arg(None, "choice file (hBayesDM bandit2arm format)", positional=True)
    stan_file: str | None = arg(None, "hBayesDM's bandit2arm_delta.stan (default: an installed "
                                "hbayesdm's)")
    stan_python: str = arg(sys.executable, "python with pystan 3.9 for the Stan half")
    fresh_build: bool = arg(False, "build Stan's model in a new, empty cache (timed)")
    rounds: int = arg(1, "runs of each sampler, alternated Stan, zltorch, zltorch, Stan, ...")
    chains: int = arg(4, "chains of both")
    draws: int = arg(1000, "draws per chain after warm-up")
    warmup: int = arg(1000, "warm-up iterations per chain")
    max_tree_depth: int = arg(10, "maximum tree depth of both (Stan's max_depth)")
    stack: bool = arg(True, "zltorch: every chain in one batched potential")
    svi_steps: int = arg(0, "zltorch SVI steps (low-rank guide; 0: no SVI)")
    em: bool = arg(True, "zltorch's group EM MAP beside")
    grad_repeat: int = arg(200, "gradient evaluations timed")
    seed: int = size("seed", 0, "both samplers")
    out: str | None = arg(None, "write the JSON report here")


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


def _json(o):
    """json's default: numpy numbers as floats, sets as sorted lists, anything else as text."""
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    try:
        return float(o)
    except (TypeError, ValueError):
        return str(o)


def _load() -> float:
    return os.getloadavg()[0]


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_stan(args, data, stan_file, cache: str | None):
    """One Stan run in --stan-python: ({build_s, cached, cache_hit_s, sample_s, A, tau, ...,
    wall_s, cpu_s, load}, None) or (None, the reason)."""
    check = subprocess.run([args.stan_python, "-c", "import stan"], capture_output=True,
                           text=True)
    if check.returncode:
        return None, f"pystan is not importable by {args.stan_python}: " \
                     f"{check.stderr.strip().splitlines()[-1]}"
    S, T = data.responses.shape
    stan_data = {"N": S, "T": T, "Tsubj": data.n_trials.tolist(),
                 "choice": (data.responses + 1).tolist(),         # Stan's categorical: 1-based
                 "outcome": data.outcomes.double().tolist()}
    env = dict(os.environ)
    if cache is not None:
        env["XDG_CACHE_HOME"] = cache                             # where httpstan caches
    with tempfile.TemporaryDirectory() as tmp:
        spec, res = Path(tmp) / "spec.json", Path(tmp) / "res.json"
        spec.write_text(json.dumps({"stan_file": str(stan_file), "data": stan_data,
                                    "seed": args.seed + 1, "chains": args.chains,
                                    "draws": args.draws, "warmup": args.warmup,
                                    "max_depth": args.max_tree_depth}))
        load0, cpu0, t0 = _load(), _children_cpu(), time.time()
        r = subprocess.run([args.stan_python, str(RUN_STAN), str(spec), str(res)],
                           capture_output=True, text=True, env=env)
        wall = time.time() - t0
        if r.returncode:
            return None, f"the Stan run failed: {r.stderr.strip().splitlines()[-1]}"
        out = json.loads(res.read_text())
    out.update(wall_s=wall, cpu_s=_children_cpu() - cpu0, load=[load0, _load()])
    return out, None


def _ess(draws_by_chain):
    import arviz as az
    return float(az.ess(np.asarray(draws_by_chain), method="bulk"))


def _ess_summary(x):
    """x (S, chains, draws) -> {min, median} bulk ESS over the subjects."""
    ess = [_ess(x[s]) for s in range(x.shape[0])]
    return {"min": min(ess), "median": float(np.median(ess))}


def gradient_seconds(spec, chains: int, repeat: int, fused: bool) -> float:
    """Seconds per potential + gradient of zltorch's NUTS (``chains`` stacked): the closed-form
    potential on the compiled kernel (fused) or autograd through Pyro's traced model on the torch
    likelihood (the reference)."""
    from dataclasses import replace

    import torch
    from pyro.infer.mcmc.util import initialize_model

    from zltorch.fit.inference.bayes.hierarchical import hierarchical_model
    from zltorch.fit.inference.bayes.potential import potential

    spec = replace(spec, stacked=chains, fused=fused)
    init, pyro_pe, _, _ = initialize_model(hierarchical_model, model_args=(spec,))
    pot = potential(spec) if fused else pyro_pe
    z = {k: v.detach().clone().requires_grad_(True) for k, v in init.items()}
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(repeat):
            torch.autograd.grad(pot(z), list(z.values()))
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best


def run_zltorch_nuts(args, spec):
    """One zltorch NUTS run: {wall_s, cpu_s, load, divergences, n_leapfrog, ess..., means}."""
    from zltorch.fit.inference.bayes.engines import NutsSpec, run_nuts
    from zltorch.fit.inference.bayes.hierarchical import derived

    load0, cpu0, t0 = _load(), time.process_time(), time.time()
    post = run_nuts(spec, NutsSpec(chains=args.chains, draws=args.draws, warmup=args.warmup,
                                   seed=args.seed, max_tree_depth=args.max_tree_depth,
                                   stack=args.stack, progress=True))
    out = {"wall_s": time.time() - t0, "cpu_s": time.process_time() - cpu0,
           "load": [load0, _load()],
           "divergences": int(post.stats["diverging"][0].sum() if args.stack
                              else post.stats["diverging"].sum()),
           # stacked: one trajectory of the joint serves every copy
           "leapfrog_per_draw": float(post.stats["n_steps"].float().mean()),
           "step_size": post.settings["step_size"]}
    C, D = post.shape
    d = derived(spec, post.flat())
    for ours in ("alpha", "beta"):
        x = d["values"][ours].reshape(C, D, -1).permute(2, 0, 1).numpy()    # (S, C, D)
        out[f"ess_bulk_{ours}"] = _ess_summary(x)
        out[f"ess_per_s_{ours}"] = out[f"ess_bulk_{ours}"]["median"] / out["wall_s"]
        out[f"mean_{ours}"] = x.mean((1, 2)).tolist()
    out["mean_mu_alpha"] = float(d["group"]["alpha"].mean())
    out["mean_mu_beta"] = float(d["group"]["beta"].mean())
    return out


def stan_summary(args, stan, S):
    st = {k: stan[k] for k in ("model", "build_s", "cached", "cache_hit_s", "sample_s",
                               "wall_s", "cpu_s", "load")}
    st["divergences"] = stan["divergent"]
    st["leapfrog_per_draw"] = stan["n_leapfrog"] / (args.chains * args.draws)   # each chain
    st["build_plus_sample_s"] = stan["build_s"] + stan["sample_s"]
    for ours, theirs in (("alpha", "A"), ("beta", "tau")):
        x = np.asarray(stan[theirs]).reshape(S, args.chains, args.draws)   # chain-major draws
        st[f"ess_bulk_{ours}"] = _ess_summary(x)
        st[f"ess_per_s_{ours}"] = st[f"ess_bulk_{ours}"]["median"] / st["build_plus_sample_s"]
        st[f"mean_{ours}"] = x.mean((1, 2)).tolist()
    st["mean_mu_alpha"] = float(np.mean(stan["mu_A"]))
    st["mean_mu_beta"] = float(np.mean(stan["mu_tau"]))
    return st


def compare_means(report, stan_means: dict, others: dict):
    """r and the largest |difference| of each of ``others`` against Stan's subject means."""
    for ours in ("alpha", "beta"):
        m = np.asarray(stan_means[ours])
        for who, means in others.items():
            if ours in means:
                o = np.asarray(means[ours])
                report["agreement"][f"r_{who}_{ours}"] = float(np.corrcoef(m, o)[0, 1])
                report["agreement"][f"max_abs_diff_{who}_{ours}"] = float(np.abs(m - o).max())


def check(a: Args) -> None:
    find_stan_file(a.stan_file)
    if a.rounds < 1:
        raise ValueError(f"--rounds must be a positive integer, got {a.rounds}")


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog="bench_bayes.py", check=check)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from zltorch.fit.data.choices import load_choices
    from zltorch.fit.inference.bayes.engines import SviSpec, run_svi
    from zltorch.fit.inference.bayes.hierarchical import HierSpec, derived
    from zltorch.fit.inference.em import fit_em
    from zltorch.fit.models.delta_rule import RW
    from zltorch.kernels.delta_kernel import delta_kernel_available, delta_kernel_info

    torch.set_num_threads(1)
    data = load_choices(args.data, dtype=torch.float64)
    S = data.n_subjects
    spec = HierSpec(RW(), data, prior="hbayesdm")
    report = {"settings": vars(args), "zltorch": {}, "stan_rounds": [], "zltorch_rounds": [],
              "agreement": {}}
    z = report["zltorch"]
    # zltorch's compile step: delta_fit.c built into an empty kernel cache, timed (the library
    # stays loaded for the run)
    with tempfile.TemporaryDirectory() as tmp:
        before = os.environ.get("ZLTORCH_CACHE")
        os.environ["ZLTORCH_CACHE"] = tmp
        t0 = time.time()
        z["kernel_available"] = delta_kernel_available()
        z["kernel_compile_s_fresh"] = time.time() - t0
        if before is None:
            del os.environ["ZLTORCH_CACHE"]
        else:
            os.environ["ZLTORCH_CACHE"] = before
    z["kernel"] = delta_kernel_info()
    z["gradient_s_1_chain"] = gradient_seconds(spec, 1, args.grad_repeat, True)
    z["gradient_s_stacked"] = gradient_seconds(spec, args.chains, args.grad_repeat, True)
    z["gradient_s_stacked_torch_reference"] = gradient_seconds(
        spec, args.chains, max(10, args.grad_repeat // 10), False)
    stan_file = find_stan_file(args.stan_file)
    cache = tempfile.mkdtemp(prefix="stan-cache-") if args.fresh_build else None
    reason = None if stan_file else "no Stan file (give --stan-file or install hbayesdm)"
    try:
        for i in range(2 * args.rounds):
            stan_turn = (i % 4) in (0, 3)                 # Stan, zltorch, zltorch, Stan, ...
            if stan_turn and reason is None:
                stan, reason = run_stan(args, data, stan_file, cache)
                if stan is not None:
                    report["stan_rounds"].append(stan_summary(args, stan, S))
                    print(f"Stan round: {report['stan_rounds'][-1]['wall_s']:.1f} s wall",
                          flush=True)
            elif not stan_turn:
                report["zltorch_rounds"].append(run_zltorch_nuts(args, spec))
                print(f"zltorch round: {report['zltorch_rounds'][-1]['wall_s']:.1f} s wall",
                      flush=True)
    finally:
        if cache is not None:
            shutil.rmtree(cache, ignore_errors=True)      # the temporary cache this run made
    others = {}
    if report["zltorch_rounds"]:
        zr = report["zltorch_rounds"][0]
        others["nuts"] = {o: zr[f"mean_{o}"] for o in ("alpha", "beta")}
    if args.svi_steps:
        t0 = time.time()
        svi = run_svi(spec, SviSpec("lowrank", steps=args.svi_steps, draws=1000, seed=args.seed))
        z["svi_seconds"] = time.time() - t0
        sv = derived(spec, svi.flat())["values"]
        others["svi"] = {o: sv[o].mean(0).tolist() for o in ("alpha", "beta")}
    if args.em:
        t0 = time.time()
        em = fit_em(RW(), data, seed=args.seed, n_samples=0)
        z["em_seconds"] = time.time() - t0
        others["em"] = {o: em.values[o].tolist() for o in ("alpha", "beta")}
    report["means_other"] = others
    if report["stan_rounds"]:
        st = report["stan_rounds"][0]
        compare_means(report, {o: st[f"mean_{o}"] for o in ("alpha", "beta")}, others)
        total = st["build_plus_sample_s"]
        report["ratios"] = {
            "stan_build_plus_sample_over_zltorch_nuts": [total / r["wall_s"]
                                                         for r in report["zltorch_rounds"]],
            "stan_sample_over_zltorch_nuts": [s["sample_s"] / r["wall_s"] for s, r in zip(
                report["stan_rounds"], report["zltorch_rounds"])],
            "stan_cpu_over_zltorch_cpu": [s["cpu_s"] / r["cpu_s"] for s, r in zip(
                report["stan_rounds"], report["zltorch_rounds"])]}
    else:
        report["stan_skipped"] = reason
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1, default=_json))
    short = json.loads(json.dumps({k: v for k, v in report.items() if k != "settings"},
                                  default=_json))
    for rnd in short.get("stan_rounds", []) + short.get("zltorch_rounds", []):
        for key in [k for k in rnd if k.startswith("mean_") and isinstance(rnd[k], list)]:
            rnd[key] = "(in --out)"
    short.pop("means_other", None)
    print(json.dumps(short, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
