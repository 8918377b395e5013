#!/usr/bin/env python
"""Speed of one ZL move (60 steps of Eqs. 1-9, Table 2): the fused C kernel against the pure-torch
loop and a plain-Python per-agent loop, in the same run, as agent-steps per second and ratios.

    python benchmarks/bench_kernel.py                    # everything (a few minutes)
    python benchmarks/bench_kernel.py --skip-scripts     # without the avoid.py / tune.py timings
    python benchmarks/bench_kernel.py --sizes 50,1024 --skip-denormal --skip-scripts

Sections:

1. agent-steps/s at B = 1, 50, 1024, 16384 for the fused kernel, the pure-torch path
   (run_move_torch) and a plain-Python loop over agents (written below from the equations; its
   rate does not depend on B, so it is measured on min(B, --python-agents) agents); with the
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
other load), with torch and the kernel on --threads threads (default 1).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from zltorch import ZLParams, draw_move_random, initial_state  # noqa: E402
from zltorch.kernels import fused_available, kernel_info, set_kernel_options  # noqa: E402
from zltorch.move import MoveRandom  # noqa: E402
from zltorch.move import _fused_move as run_move_fused, _torch_move as run_move_torch  # noqa: E402
from zltorch.params import KERNEL_PARAMS  # noqa: E402

N_CS, N_R = 4, 3


# ------------------------------------------------------------------------------------------------
# plain-Python per-agent reference (Eqs. 1-9 and the move timeline of zltorch/move.py)
# ------------------------------------------------------------------------------------------------
def python_move(p: dict, opt: dict, st: dict, cs: list, us_if: list, noise, pick,
                random_move: bool, random_response: int, aversive: bool = True):
    """One move of ONE agent; ``st`` (t_cs, t_us, t_r, vx, w, ra, rl) is updated in place.
    Returns (response, response_step, us)."""
    n_cs, n_r = len(cs), len(us_if)
    exp = math.exp
    beta, eps = p["beta"], p["epsilon"]
    if opt["trace_reset"] == "move":
        st["t_cs"] = [0.0] * n_cs
        st["t_us"] = 0.0
        st["t_r"] = [0.0] * n_r
        st["ra"], st["rl"] = -1, 0
    t_cs, t_r, vx, w = st["t_cs"], st["t_r"], st["vx"], st["w"]
    responded, response, response_step, us_value = False, -1, -1, 0.0
    us_start = opt["move_steps"]
    override = random_response if random_move else -1
    for t in range(opt["move_steps"]):
        in_cs = t < opt["cs_steps"]
        us = us_value if us_start <= t < us_start + opt["us_steps"] else 0.0
        level = (0.0 if responded else p["explore_noise"]) if t >= opt["explore_step"] else 0.0
        can = in_cs and not responded
        force = (t == opt["cs_steps"] - 1 and opt["no_response"] == "random" and not responded)
        ovr = random_response if force else override
        executing = st["rl"] > 0
        active = max(st["ra"], 0)
        for k in range(n_cs):                                   # Eqs. 1-2
            s = cs[k] if in_cs else 0.0
            t_cs[k] = t_cs[k] * (1 - eps) + eps * s if s > 0 else t_cs[k] * (1 - beta)
        t_us = st["t_us"]
        t_us = t_us * (1 - eps) + eps * us if us > 0 else t_us * (1 - beta)
        st["t_us"] = t_us
        for j in range(n_r):                                    # Eq. 3
            r = 1.0 if (executing and j == active) else 0.0
            t_r[j] = t_r[j] * (1 - beta) + eps * (1 - t_r[j]) * r
        ts = t_cs + t_r
        acc = 0.0                                               # Eqs. 7, 4, 5
        for i in range(n_cs + n_r):
            acc += (2.0 / (1.0 + exp(-p["kappa"] * vx[i])) - 1.0) * ts[i]
        x = p["v_us"] * t_us + acc
        P = p["xi"] / (1.0 + exp(-p["nu"] * (x - p["sigma"])))
        eta = p["eta_i"] if us > 0 else p["eta_d"]              # Eq. 6
        for i in range(n_cs + n_r):
            vx[i] = min(max(vx[i] + eta * ts[i] * (us - x), -p["vx_max"]), p["vx_max"])
        q = [P, t_us] + t_cs                                    # Eq. 8
        y = [sum(w[j][k] * q[k] for k in range(len(q))) + level * noise[t][j] for j in range(n_r)]
        crossed = any(v > p["mu"] for v in y)
        trig = (crossed or force) and not executing and can
        choice = max(range(n_r), key=lambda j: (y[j], -j))
        if ovr >= 0:
            choice = ovr
        rl = st["rl"] - 1 if executing else st["rl"]
        if trig:
            rl = opt["response_steps"]
            st["ra"] = choice
        elif rl <= 0:
            st["ra"] = -1
        st["rl"] = rl
        below = P < p["omega"]                                  # Eq. 9
        if aversive:
            coef = p["lambda_pos"] if below else -p["lambda_neg"]
        else:
            coef = -p["lambda_pos"] if below else p["lambda_neg"]
        j = pick[t]
        c = p["phi"] * coef * t_r[j]
        row = [p["psi"] * w[j][k] + c * q[k] for k in range(len(q))]
        if opt["w_bound"] == "clip":
            row = [min(max(v, -p["w_max"]), p["w_max"]) for v in row]
        w[j] = row
        if trig:
            response, response_step, responded = choice, t, True
            us_value = us_if[choice]
            us_start = t + 1 + opt["response_steps"]
    return response, response_step, responded and us_value > 0


def python_batch(params: ZLParams, state, cs, us_if, rand: MoveRandom, n: int):
    """The plain-Python loop over the first n agents (lists of floats, as a naive port would)."""
    tp = params.as_tensors(state.batch_size, torch.float64)
    opt = dict(trace_reset=params.trace_reset, move_steps=params.move_steps,
               cs_steps=params.cs_steps, us_steps=params.us_steps,
               explore_step=params.explore_noise_step, no_response=params.no_response,
               response_steps=params.response_steps, w_bound=params.w_bound)
    names = KERNEL_PARAMS    # the per-agent numbers of one move (zltorch.params.PARAMS)
    cols = {k: getattr(tp, k)[:n].tolist() for k in names}
    noise = rand.noise[:, :n].double().permute(1, 0, 2).tolist()     # (n, S, n_r)
    pick = rand.pick[:, :n].t().tolist()
    rm, rr = rand.random_move[:n].tolist(), rand.random_response[:n].tolist()
    csl, usl = cs[:n].double().tolist(), us_if[:n].double().tolist()
    out = []
    for b in range(n):
        p = {k: cols[k][b] for k in names}
        st = dict(t_cs=state.t_cs[b].tolist(), t_us=float(state.t_us[b]), t_r=state.t_r[b].tolist(),
                  vx=state.vx[b].tolist(), w=state.w[b].tolist(), ra=int(state.r_active[b]),
                  rl=int(state.r_left[b]))
        out.append(python_move(p, opt, st, csl[b], usl[b], noise[b], pick[b], rm[b], rr[b]))
    return out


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
        ("experiment.py", "simulate"): "whole loop (simulate)",
        ("controllers.py", "act"): "controller.act (CS coding, us_if, move)",
        ("move.py", "draw_move_random"): "  of which: draw_move_random",
        ("move.py", "run_move_prepared"): "  of which: ZL move (run_move_prepared)",
        ("kernels/__init__.py", "run_move_fused_unchecked"): "    of which: C call + glue",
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
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1,50,1024,16384")
    ap.add_argument("--repeat", type=int, default=5, help="best of REPEAT timings (default 5)")
    ap.add_argument("--threads", type=int, default=1, help="torch and kernel threads (default 1)")
    ap.add_argument("--python-agents", type=int, default=50)
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--denormal-agents", type=int, default=1024)
    ap.add_argument("--skip-denormal", action="store_true")
    ap.add_argument("--skip-scripts", action="store_true")
    ap.add_argument("--profile", action="store_true", help="profile the experiment loop (B=200)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    set_kernel_options(threads=args.threads)
    if not fused_available():
        print("the fused kernel is not available:", kernel_info()["reason"])
        return 1
    info = kernel_info()
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(l.split(":", 1)[1].strip() for l in f if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"machine: {cpu}, {os.cpu_count()} CPUs, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}; Python {platform.python_version()}, "
          f"torch {torch.__version__}; threads {args.threads}")
    print(f"kernel: {info['compiler']}, flags {' '.join(info['flags'])}; vector group "
          f"{info['group_width_f32']} float32 / {info['group_width_f64']} float64 agents")
    shown = argv if argv is not None else sys.argv[1:]
    print(f"command: python benchmarks/bench_kernel.py {' '.join(shown)}")
    dtype = getattr(torch, args.dtype)
    bench_sizes([int(s) for s in args.sizes.split(",")], args.repeat, args.python_agents, dtype)
    if not args.skip_denormal:
        bench_denormal(args.denormal_agents, args.repeat)
    if args.profile:
        bench_profile()
    if not args.skip_scripts:
        bench_scripts()
    return 0


if __name__ == "__main__":
    sys.exit(main())
