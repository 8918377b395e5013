#!/usr/bin/env python
"""Speed of one ZL move (60 steps of Eqs. 1-9, Table 2): the fused C kernel against the pure-torch
loop and a plain-Python per-agent loop, in the same run, as agent-steps per second and ratios.

    python benchmarks/bench_kernel.py                    # everything (a few minutes)
    python benchmarks/bench_kernel.py --skip-scripts     # without the avoid.py / tune.py timings
    python benchmarks/bench_kernel.py --sizes 50,1024 --skip-denormal --skip-scripts

Sections:

1. agent-steps/s at B = 1, 50, 1024, 16384 for the fused kernel, the pure-torch path
   (run_move_torch) and a plain-Python loop over agents (zltorch/reference.py, the scalar
   transcription of the equations that the tests check the batched paths against; its rate does
   not depend on B, so it is measured on min(B, --python-agents) agents); with the
   ratios fused/torch and fused/python.  Targets: fused >= 8x torch at B=1024, >= 50x at B=50.
2. subnormals: throughput at the start of a long run and once the traces have decayed into
   subnormal floats (trace_reset="never", stimuli withdrawn), for the fused kernel with and
   without its flush-to-zero, and for the torch path with and without
   torch.set_flush_denormal(True).
3. the wall time of the default ``python experiments/avoid.py`` (goal: < 60 s) and of one
   batched Optuna round of 64 parameter sets (``fitting/tune.py --rounds 1 --batch 64``).
4. (--profile) where the time of one move of the torch experiment loop (``compiled=False``)
   goes at B = 200, beside the compiled loop's time (benchmarks/bench_loop.py has the rest).

Timings are wall-clock, the best of --repeat runs (the best run is the one least disturbed by
other load), with torch and the kernel on --threads threads (default 1). Prints its report;
writes no file (section 3 runs the scripts into a temporary folder, removed at the end).
"""

from __future__ import annotations

import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from zltorch import ZLParams, cli, draw_move_random, initial_state, reference  # noqa: E402
from zltorch.cli import arg  # noqa: E402
from zltorch.kernels import fused_available, kernel_info, set_kernel_options  # noqa: E402
from zltorch.network_move import (  # noqa: E402
    MoveRandom,  # noqa: E402
    _fused_move as run_move_fused,
    torch_move as run_move_torch,
)

N_CS, N_R = 4, 3


def python_batch(params: ZLParams, state, cs, us_if, rand: MoveRandom, n: int):
    """The plain-Python loop over the first n agents: zltorch.reference's scalar transcription of
    Eqs. 1-9 and the move timeline, one agent at a time (lists of floats, as a naive port)."""
    return reference.scalar_move_batch(params, state, cs, us_if, rand, n)


# ------------------------------------------------------------------------------------------------
def _inputs(B: int, dtype=torch.float32, seed: int = 0, params: ZLParams = ZLParams()):
    g = torch.Generator().manual_seed(seed)
    state = initial_state(B, N_CS, N_R, params, dtype=dtype)
    cs = torch.zeros(B, N_CS, dtype=dtype)
    cs[torch.arange(B), torch.randint(0, 3, (B,), generator=g)] = 1.0
    cs[:, 3] = 0.15
    us_if = (torch.rand(B, N_R, generator=g) < 0.5).to(dtype) * 6.0
    rand = draw_move_random(params, B, N_R, 0.4, g, dtype=dtype)
    return state, cs, us_if, rand


def _best(fn, repeat: int, min_time: float = 0.2) -> float:
    """Best-of-repeat seconds per call (each sample loops until min_time has passed)."""
    fn()
    best = math.inf
    for _ in range(repeat):
        n, t0 = 0, time.perf_counter()
        while True:
            fn()
            n += 1
            el = time.perf_counter() - t0
            if el >= min_time:
                break
        best = min(best, el / n)
    return best


def bench_sizes(sizes, repeat, python_agents, dtype):
    print(f"\n== 1. agent-steps per second, one 60-step move, {str(dtype).replace('torch.', '')} "
          f"(best of {repeat}) ==")
    hdr = (f"{'B':>6} | {'fused':>12} {'torch':>12} {'python':>12} | {'fused/torch':>11} "
           f"{'fused/python':>12} | {'fused us/move':>13} {'torch ms/move':>13}")
    print(hdr)
    print("-" * len(hdr))
    rows = []
    params = ZLParams()
    for B in sizes:
        state, cs, us_if, rand = _inputs(B, dtype)
        steps = B * params.move_steps
        tf = _best(lambda: run_move_fused(params, state, cs, us_if, rand), repeat)
        # torch: about 7-30 ms per move at small B, seconds at B = 16384
        big = B > 4096
        tt = _best(lambda: run_move_torch(params, state, cs, us_if, rand),
                   max(1, repeat // 2) if big else repeat, min_time=0.0 if big else 0.3)
        n_py = min(B, python_agents)
        tp = _best(lambda: python_batch(params, state, cs, us_if, rand, n_py), max(1, repeat // 2),
                   min_time=0.0)
        # the plain-Python loop gives the same responses as the torch path (a sanity check)
        ref = run_move_torch(params, state, cs, us_if, rand)
        py = python_batch(params, state, cs, us_if, rand, n_py)
        n_bad = sum(a != b for a, b in zip([r[0] for r in py], ref.response[:n_py].tolist()))
        if n_bad:
            print(f"   note: the python loop (float64) and torch ({dtype}) differ in {n_bad} "
                  f"responses of {n_py} (a float32 near-tie)")
        rf, rt, rp = steps / tf, steps / tt, n_py * params.move_steps / tp
        rows.append((B, rf, rt, rp))
        print(f"{B:>6} | {rf:>12.3e} {rt:>12.3e} {rp:>12.3e} | {rf / rt:>10.1f}x "
              f"{rf / rp:>11.0f}x | "
              f"{tf * 1e6:>13.1f} {tt * 1e3:>13.2f}")
    print("(python: measured on min(B, %d) agents; its rate does not depend on B)" % python_agents)
    for B, rf, rt, _ in rows:
        if B == 1024:
            print(f"target fused >= 8x torch at B=1024: {rf / rt:.1f}x "
                  f"{'MET' if rf / rt >= 8 else 'NOT MET'}")
        if B == 50:
            print(f"target fused >= 50x torch at B=50:  {rf / rt:.1f}x "
                  f"{'MET' if rf / rt >= 50 else 'NOT MET'}")
    return rows


# ------------------------------------------------------------------------------------------------
def _aged_inputs(B: int, g: torch.Generator, move: int, last_shown: torch.Tensor, dtype):
    """Stimuli of a long run: each agent sees its CSs and gets USs until move last_shown[b],
    and then only the context CX (so the other traces decay, with trace_reset="never")."""
    cs = torch.zeros(B, N_CS, dtype=dtype)
    on = move <= last_shown
    cs[on, :3] = (torch.rand(int(on.sum()), 3, generator=g) < 0.5).to(dtype)
    cs[:, 3] = 0.15
    us_if = torch.where(on[:, None], torch.full((B, N_R), 6.0, dtype=dtype),
                        torch.zeros(B, N_R, dtype=dtype))
    return cs, us_if


def _subnormal_share(state) -> float:
    tiny = torch.finfo(state.t_us.dtype).tiny
    vals = torch.cat([state.t_cs.reshape(-1), state.t_us, state.t_r.reshape(-1),
                      state.w.reshape(-1)])
    return float(((vals != 0) & (vals.abs() < tiny)).double().mean())


def bench_denormal(B: int, repeat: int, dtype=torch.float32):
    print(f"\n== 2. long runs: subnormal floats (B={B}, {str(dtype).replace('torch.', '')}, "
          f"trace_reset='never') ==")
    params = ZLParams(trace_reset="never", random_response_prob=0.0)
    g = torch.Generator().manual_seed(1)
    last_shown = torch.randint(0, 40, (B,), generator=g)
    # the age at which beta = 0.005 traces (from ~1) fall below the smallest normal float:
    # ln(tiny)/ln(1 - beta) steps; measure there and at the start
    tiny = torch.finfo(dtype).tiny
    age_steps = math.log(tiny) / math.log(1 - 0.005)
    late = int(age_steps / params.move_steps) + 40 + 5          # moves, past the last stimuli
    n_start = 21
    print(f"stimuli withdrawn by move 40; their traces reach the subnormal range after "
          f"~{age_steps:.0f} more steps; 'start' = best of moves 1..{n_start - 1}, 'late' = best "
          f"of moves {late}..{late + 9} (~{late * params.move_steps} steps into the run)")

    def run_long(flush: bool):
        set_kernel_options(flush_denormals=flush)
        state = initial_state(B, N_CS, N_R, params, dtype=dtype)
        gg = torch.Generator().manual_seed(2)
        times = {}
        aged = None
        m = 0
        for phase, until in (("warm", 1), ("start", n_start), ("skip", late), ("late", late + 10)):
            best = math.inf
            while m < until:
                cs, us_if = _aged_inputs(B, gg, m, last_shown, dtype)
                rand = draw_move_random(params, B, N_R, 0.0, gg, dtype=dtype)
                t1 = time.perf_counter()
                state = run_move_fused(params, state, cs, us_if, rand).state
                best = min(best, time.perf_counter() - t1)
                m += 1
                if phase == "late" and aged is None:
                    aged = (state, cs, us_if, rand)
            times[phase] = best
        set_kernel_options(flush_denormals=True)
        return times, aged, state

    t_on, _, s_on = run_long(True)
    t_off, aged_off, s_off = run_long(False)
    steps = B * params.move_steps
    print(f"{'path':<38} {'start':>12} {'late':>12} {'late/start':>10}  subnormal share (late)")
    print(f"{'fused, flush-to-zero on (default)':<38} {steps / t_on['start']:>12.3e} "
          f"{steps / t_on['late']:>12.3e} {t_on['start'] / t_on['late']:>10.2f}  "
          f"{_subnormal_share(s_on):.3f}")
    print(f"{'fused, flush-to-zero off':<38} {steps / t_off['start']:>12.3e} "
          f"{steps / t_off['late']:>12.3e} {t_off['start'] / t_off['late']:>10.2f}  "
          f"{_subnormal_share(s_off):.3f}")
    # torch path from the same naive state and from the aged (subnormal) state
    state0 = initial_state(B, N_CS, N_R, params, dtype=dtype)
    s_aged, cs_a, us_a, rand_a = aged_off
    cs0, us0 = _aged_inputs(B, torch.Generator().manual_seed(3), 0, last_shown, dtype)
    rand0 = draw_move_random(params, B, N_R, 0.0, torch.Generator().manual_seed(3), dtype=dtype)
    for flush in (False, True):
        torch.set_flush_denormal(flush)
        try:
            ts = _best(lambda: run_move_torch(params, state0, cs0, us0, rand0), repeat, 0.3)
            tl = _best(lambda: run_move_torch(params, s_aged, cs_a, us_a, rand_a), repeat, 0.3)
        finally:
            torch.set_flush_denormal(False)
        label = f"torch, set_flush_denormal({flush})"
        print(f"{label:<38} {steps / ts:>12.3e} {steps / tl:>12.3e} {ts / tl:>10.2f}")
    return t_on, t_off


# ------------------------------------------------------------------------------------------------
def _run_timed(cmd, label):
    print(f"$ {' '.join(cmd)}")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    el = time.perf_counter() - t0
    status = ("ok" if proc.returncode == 0
              else f"exit {proc.returncode}: {proc.stderr.strip()[-500:]}")
    print(f"{label}: {el:.1f} s wall ({status})")
    return el, proc.returncode


def bench_scripts():
    print("\n== 3. scripts (wall time) ==")
    res = {}
    avoid = ROOT / "experiments" / "avoid.py"
    tune = ROOT / "fitting" / "tune.py"
    with tempfile.TemporaryDirectory() as tmp:
        if avoid.exists():
            el, rc = _run_timed([sys.executable, str(avoid), "--out", f"{tmp}/avoid",
                                 "--no-progress"], "python experiments/avoid.py (default)")
            res["avoid"] = el
            print(f"goal < 60 s: {'MET' if rc == 0 and el < 60 else 'NOT MET'}")
        else:
            print("experiments/avoid.py: PENDING (script does not exist yet)")
        if tune.exists():
            el, _ = _run_timed([sys.executable, str(tune), "--rounds", "1", "--batch", "64",
                                "--out", f"{tmp}/tune", "--no-progress"],
                               "one Optuna round of 64 parameter sets (fitting/tune.py)")
            res["tune"] = el
        else:
            print("fitting/tune.py: PENDING (script does not exist yet)")
    return res


# ------------------------------------------------------------------------------------------------
def bench_profile(B: int = 200, trials: int = 20, moves: int = 40, kind: str = "zl"):
    """Where the time of the experiment's move loop goes (zltorch.experiment.simulate)."""
    print(f"\n== 4. profile of the experiment loop (run_agents({kind!r}), B={B}, {trials} trials "
          f"x {moves} moves, raycast arena) ==")
    try:
        from zltorch.arena import RaycastArena
        from zltorch.experiment import run_agents
    except ImportError as exc:
        print(f"PENDING: the experiment engine is not importable ({exc})")
        return
    import cProfile
    import pstats

    from zltorch.agents.controllers import make_controller
    from zltorch.experiment import simulate

    def run(compiled):
        # run_agents(kind, arena, B, trials, moves, seed=0) with the loop's path chosen: this
        # profile is of the torch loop (compiled=False); the compiled loop (the default) has
        # no Python parts to profile, its time is printed beside (benchmarks/bench_loop.py).
        ctrl = make_controller([kind] * B)
        g = torch.Generator().manual_seed(0)
        return simulate(arena, [(ctrl, B)], trials, moves, g, compiled=compiled)[2]

    arena = RaycastArena()
    run_agents(kind, arena, B, 2, 5, seed=0)                       # warm up
    wall = wall_c = float("inf")
    for _ in range(5):                   # best of 5: one run is ~0.15 s, easily disturbed
        t0 = time.perf_counter()
        run(False)
        wall = min(wall, time.perf_counter() - t0)
        t0 = time.perf_counter()
        n_c = run(None)
        wall_c = min(wall_c, time.perf_counter() - t0)
    pr = cProfile.Profile()
    pr.enable()
    run(False)
    pr.disable()
    st = pstats.Stats(pr)
    groups = {  # (file suffix, function): label; cumulative times
        ("experiment/move_loop.py", "simulate"): "whole loop (simulate)",
        ("controllers.py", "act"): "controller.act (CS coding, us_if, move)",
        ("move.py", "draw_move_random"): "  of which: draw_move_random",
        ("move.py", "run_move_unchecked"): "  of which: ZL move (run_move_unchecked)",
        ("move.py", "_fused_move"): "    of which: C call + glue (_fused_move)",
        ("controllers.py", "learn"): "controller.learn",
        ("controllers.py", "new_trial"): "controller.new_trial",
        ("raycast.py", "outcomes"): "arena.outcomes (raycast of the 3 actions)",
        ("raycast.py", "step"): "arena.step",
        ("raycast.py", "sense"): "arena.sense",
        ("raycast.py", "reset"): "arena.reset",
    }
    found = {}
    n_loop = 0
    for (fname, _line, func), (_cc, nc, _tt, ct, _callers) in st.stats.items():
        for (suffix, f), label in groups.items():
            if fname.endswith(suffix) and func == f:
                c, t = found.get(label, (0, 0.0))
                found[label] = (c + nc, t + ct)
                if (suffix, f) == ("raycast.py", "step"):   # one arena step per batched move
                    n_loop += nc
    total = found.get("whole loop (simulate)", (1, wall))[1]
    n_loop = max(n_loop, 1)
    print(f"torch loop (compiled=False): {n_loop} batched moves (B <= {B}; finished agents are "
          f"dropped) in {wall:.2f} s without the profiler (best of 5): "
          f"{wall / n_loop * 1e3:.2f} ms per batched move")
    print(f"compiled loop (the default): {n_c} batched moves in {wall_c:.3f} s (best of 5): "
          f"{wall_c / max(n_c, 1) * 1e3:.3f} ms per batched move")
    print(f"{'part (profiled, cumulative)':<46} {'calls':>6} {'s':>7} {'ms/move':>8} {'share':>6}")
    for label in groups.values():
        if label in found:
            c, t = found[label]
            print(f"{label:<46} {c:>6} {t:>7.3f} {t / n_loop * 1e3:>8.3f} {t / total:>6.1%}")
    print("top functions by own time:")
    st.sort_stats("tottime").print_stats(12)


# ------------------------------------------------------------------------------------------------
@dataclass
class Args:
    sizes: str = arg("1,50,1024,16384", "comma-separated batch sizes B of section 1")
    repeat: int = arg(5, "best of REPEAT timings")
    threads: int = arg(1, "torch and kernel threads")
    python_agents: int = arg(50, "agents of the plain-Python loop (its rate does not depend on B)")
    dtype: str = arg("float32", "dtype of section 1", choices=("float32", "float64"))
    denormal_agents: int = arg(1024, "agents of section 2 (subnormal floats)")
    skip_denormal: bool = arg(False, "skip section 2")
    skip_scripts: bool = arg(False, "skip section 3 (the avoid.py / tune.py timings)")
    profile: bool = arg(False, "profile the experiment loop (B=200): section 4")


def parse_args(argv=None) -> Args:
    """The arguments; creates nothing."""
    return cli.parse(Args, argv, __doc__, prog="benchmarks/bench_kernel.py")


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    set_kernel_options(threads=args.threads)
    if not fused_available():
        print("the fused kernel is not available:", kernel_info()["reason"])
        return 1
    print_setup(args, argv if argv is not None else sys.argv[1:])
    dtype = getattr(torch, args.dtype)
    bench_sizes([int(s) for s in args.sizes.split(",")], args.repeat, args.python_agents, dtype)
    if not args.skip_denormal:
        bench_denormal(args.denormal_agents, args.repeat)
    if args.profile:
        bench_profile()
    if not args.skip_scripts:
        bench_scripts()
    return 0


def print_setup(args: Args, shown: list[str]) -> None:
    """What the numbers were measured on: CPU, load, versions, kernel build, the command."""
    info = kernel_info()
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"machine: {cpu}, {os.cpu_count()} CPUs, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}; Python {platform.python_version()}, "
          f"torch {torch.__version__}; threads {args.threads}")
    print(f"kernel: {info['compiler']}, flags {' '.join(info['flags'])}; vector group "
          f"{info['group_width_f32']} float32 / {info['group_width_f64']} float64 agents")
    print(f"command: python benchmarks/bench_kernel.py {' '.join(shown)}")


if __name__ == "__main__":
    sys.exit(main())
