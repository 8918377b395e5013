"""The fused move kernel (zltorch.kernels) against the pure-torch reference move (run_move,
backend="torch").

Given the same pre-drawn random numbers, both paths must make the same executed responses and
agree to 1e-5 on every state tensor, move after move, for B agents with different parameters.
Where float rounding (last-ulp differences of exp and of summation order) flips a threshold
decision (Y_j > mu, P < Omega, argmax of Y), the agent's trajectories part for good; such a flip
is not hidden by a looser tolerance: it is detected, checked to be a genuine near-tie in the
reference's own recorded P and Y, REPORTED (a warning naming the agent, move and margin), and that
agent is re-synchronised from the reference so that the rest of the run is still compared.  Any
disagreement that no near-tie explains fails the test.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import warnings

import pytest
import torch

from zltorch import ZLParams, draw_move_random, initial_state, run_move
from zltorch.kernels import fused_available, kernel_info, set_kernel_options
from zltorch.network import ZLState


def run_move_fused(params, state, cs, us_if, rand, aversive=True):
    """The public run_move on the compiled kernel."""
    return run_move(params, state, cs, us_if, rand=rand, aversive=aversive, backend="fused")


def run_move_torch(params, state, cs, us_if, rand, aversive=True, record=False):
    """The public run_move on the pure-torch reference loop."""
    return run_move(params, state, cs, us_if, rand=rand, aversive=aversive, backend="torch",
                    record=record)


TOL = 1e-5
N_CS, N_R = 4, 3
STATE_FIELDS = ("t_cs", "t_us", "t_r", "vx", "w")

needs_kernel = pytest.mark.skipif(not fused_available(),
                                  reason=f"fused kernel unavailable: {kernel_info()['reason']}")


def _uniform(g, B, lo, hi):
    return lo + (hi - lo) * torch.rand(B, generator=g, dtype=torch.float64)


def agent_params(B: int, g: torch.Generator, **options) -> ZLParams:
    """B different parameter sets around Table 3 (every numeric field the move uses varies)."""
    return ZLParams(
        beta=_uniform(g, B, 0.002, 0.02), epsilon=_uniform(g, B, 0.1, 0.5),
        xi=_uniform(g, B, 0.8, 1.5), nu=_uniform(g, B, 5.0, 15.0),
        sigma=_uniform(g, B, 0.2, 0.6), mu=_uniform(g, B, 0.2, 0.5),
        kappa=_uniform(g, B, 0.05, 0.5), eta_i=_uniform(g, B, 0.1, 0.8),
        eta_d=_uniform(g, B, 0.5, 2.5), psi=_uniform(g, B, 0.999, 0.99999),
        omega=_uniform(g, B, 0.4, 0.8), lambda_pos=_uniform(g, B, 0.05, 0.4),
        lambda_neg=_uniform(g, B, 0.5, 3.0), v_us=_uniform(g, B, 0.05, 0.4),
        phi=_uniform(g, B, 0.5, 2.0), explore_noise=_uniform(g, B, 1.0, 6.0),
        vx_max=_uniform(g, B, 5.0, 12.0), w_max=_uniform(g, B, 0.6, 1.5),
        w_init=0.1, **options)


def move_inputs(B, g, dtype):
    cs = (torch.rand(B, N_CS, generator=g) < 0.5).to(dtype)
    cs[:, N_CS - 1] = 0.15                                      # CX, always on
    us_if = (torch.rand(B, N_R, generator=g) < 0.4).to(dtype) * 6.0
    return cs, us_if


def _state_diff(a: ZLState, b: ZLState, relative_above_1: bool = False) -> torch.Tensor:
    """(B,) largest absolute difference over every float state tensor (with
    ``relative_above_1``: |a - b| / max(1, |a|), for unbounded W in float32, whose values reach
    the hundreds, where 1e-5 is less than one ulp)."""
    d = torch.zeros(a.batch_size, dtype=torch.float64)
    for name in STATE_FIELDS:
        x, y = getattr(a, name).double(), getattr(b, name).double()
        e = (x - y).abs()
        if relative_above_1:
            e = e / x.abs().clamp(min=1.0)
        d = torch.maximum(d, e.reshape(a.batch_size, -1).amax(dim=1))
    return d


def _agent_ok(ra, rb, b) -> bool:
    return (int(ra.response[b]) == int(rb.response[b])
            and int(ra.response_step[b]) == int(rb.response_step[b])
            and bool(ra.us[b]) == bool(rb.us[b])
            and int(ra.state.r_active[b]) == int(rb.state.r_active[b])
            and int(ra.state.r_left[b]) == int(rb.state.r_left[b]))


def _tie_margin(params, state, cs, us_if, rand, aversive, b) -> float:
    """Smallest distance to a threshold decision (Y_j vs mu, P vs Omega, Y_i vs Y_j) along the
    reference's own trajectory of agent b in this move."""
    rec = run_move_torch(params, state, cs, us_if, rand, aversive=aversive, record=True)
    tp = params.as_tensors(state.batch_size, torch.float64)
    p, y = rec.p[:, b].double(), rec.y[:, b].double()                    # (S,), (S, n_r)
    m = [(y - tp.mu[b]).abs().min(), (p - tp.omega[b]).abs().min()]
    for i in range(y.shape[1]):
        for j in range(i + 1, y.shape[1]):
            m.append((y[:, i] - y[:, j]).abs().min())
    return float(torch.stack(m).min())


def compare_runs(params, dtype, aversive, n_moves=12, B=None, seed=0, random_prob=0.4,
                 relative_above_1=False):
    """Chain n_moves moves through both paths from the same naive agents; returns the list of
    reported flips (agent, move, margin) and the largest state difference seen otherwise."""
    B = B or params.batch_size()
    g = torch.Generator().manual_seed(seed)
    s_ref = initial_state(B, N_CS, N_R, params, dtype=dtype)
    s_fus = s_ref.clone()
    flips, worst = [], 0.0
    tie_tol = 1e-3 if dtype == torch.float32 else 1e-9
    n_resp = n_us = 0
    for m in range(n_moves):
        cs, us_if = move_inputs(B, g, dtype)
        rand = draw_move_random(params, B, N_R, random_prob, g, dtype=dtype)
        before = s_fus.clone()
        ra = run_move_torch(params, s_ref, cs, us_if, rand, aversive=aversive)
        rb = run_move_fused(params, s_fus, cs, us_if, rand, aversive=aversive)
        # the input state is not modified, the output is a new state of the same dtype
        for name in STATE_FIELDS + ("r_active", "r_left"):
            assert torch.equal(getattr(before, name), getattr(s_fus, name)), name
            assert getattr(rb.state, name).dtype == getattr(ra.state, name).dtype, name
            assert getattr(rb.state, name).shape == getattr(ra.state, name).shape, name
        assert rb.p is None and rb.y is None
        diff = _state_diff(ra.state, rb.state, relative_above_1)
        bad = [b for b in range(B) if not _agent_ok(ra, rb, b) or not diff[b] <= TOL]
        if bad:
            # Trajectories part only after a threshold decision that rounding can flip: both
            # paths start this move from the same state for these agents?  (They do unless an
            # earlier flip was re-synchronised, which also copies the reference state.)
            for b in bad:
                margin = _tie_margin(params, s_ref, cs, us_if, rand, aversive, b)
                assert margin < tie_tol, (
                    f"agent {b}, move {m}: fused and torch disagree (response "
                    f"{int(ra.response[b])} vs {int(rb.response[b])}, state diff "
                    f"{float(diff[b]):.3g}) with no near-tie (closest threshold margin "
                    f"{margin:.3g})")
                flips.append((b, m, margin))
                warnings.warn(f"float rounding flipped a threshold decision ({dtype}, aversive="
                              f"{aversive}): agent {b}, move {m}, margin {margin:.2g}; agent "
                              f"re-synchronised from the reference", UserWarning)
            where = torch.zeros(B, dtype=torch.bool)
            where[bad] = True
            new_fus = rb.state.merge(ra.state, where)
        else:
            new_fus = rb.state
        ok = torch.ones(B, dtype=torch.bool)
        ok[bad] = False
        if ok.any():
            worst = max(worst, float(diff[ok].max()))
        n_resp += int((ra.response >= 0).sum())
        n_us += int(ra.us.sum())
        s_ref, s_fus = ra.state, new_fus
    # the moves did make responses, and some of them brought a US
    assert n_resp > 0.5 * B * n_moves and n_us > 0.05 * B * n_moves, (n_resp, n_us)
    return flips, worst


@needs_kernel
@pytest.mark.parametrize("aversive", [True, False], ids=["aversive", "appetitive"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_equivalence_default_options(dtype, aversive):
    B = 70                                     # not a multiple of the vector width: a partial group
    params = agent_params(B, torch.Generator().manual_seed(11))
    flips, worst = compare_runs(params, dtype, aversive, n_moves=12, seed=1)
    assert worst <= TOL
    if dtype == torch.float64:
        assert not flips, f"float64 flips: {flips}"
    print(f"{dtype} aversive={aversive}: max state diff {worst:.3g}, flips {flips}")


@needs_kernel
@pytest.mark.parametrize("opts", [
    dict(trace_reset="never", w_bound="none", noise_dist="uniform"),
    dict(trace_reset="trial", no_response="wasted"),
    dict(trace_reset="never", no_response="wasted", w_bound="clip", noise_dist="uniform"),
], ids=["never-none-uniform", "trial-wasted", "never-wasted-uniform"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
def test_equivalence_options(dtype, opts):
    B = 64
    params = agent_params(B, torch.Generator().manual_seed(5), **opts)
    # Unbounded W grows to the hundreds: in float32 1e-5 is then below one ulp, so there (only)
    # the 1e-5 is relative to the value above magnitude 1.  (Both float32 paths are ~1e-4 away
    # from a float64 run there; their mutual difference is 1-2 ulps.)
    rel = dtype == torch.float32 and opts.get("w_bound") == "none"
    for aversive in (True, False):
        flips, worst = compare_runs(params, dtype, aversive, n_moves=10, seed=2, random_prob=0.2,
                                    relative_above_1=rel)
        assert worst <= TOL
        if dtype == torch.float64:
            assert not flips, f"float64 flips: {flips}"


@needs_kernel
def test_run_move_auto_uses_fused_and_matches():
    B = 20
    params = agent_params(B, torch.Generator().manual_seed(3))
    g = torch.Generator().manual_seed(4)
    state = initial_state(B, N_CS, N_R, params, dtype=torch.float64)
    cs, us_if = move_inputs(B, g, torch.float64)
    rand = draw_move_random(params, B, N_R, 0.3, g, dtype=torch.float64)
    auto = run_move(params, state, cs, us_if, rand=rand)                  # backend="auto"
    fused = run_move_fused(params, state, cs, us_if, rand)
    ref = run_move(params, state, cs, us_if, rand=rand, backend="torch")
    for name in STATE_FIELDS + ("r_active", "r_left"):
        assert torch.equal(getattr(auto.state, name), getattr(fused.state, name))
        torch.testing.assert_close(getattr(auto.state, name), getattr(ref.state, name),
                                   rtol=0, atol=TOL)
    assert torch.equal(auto.response, ref.response)


@needs_kernel
def test_threads_give_identical_results():
    B = 333
    params = agent_params(B, torch.Generator().manual_seed(8))
    g = torch.Generator().manual_seed(9)
    state = initial_state(B, N_CS, N_R, params)
    cs, us_if = move_inputs(B, g, torch.float32)
    rand = draw_move_random(params, B, N_R, 0.4, g)
    old = set_kernel_options(threads=1)
    try:
        one = run_move_fused(params, state, cs, us_if, rand)
        set_kernel_options(threads=2)
        two = run_move_fused(params, state, cs, us_if, rand)
        set_kernel_options(threads=7)
        seven = run_move_fused(params, state, cs, us_if, rand)
    finally:
        set_kernel_options(threads=old["threads"])
    for name in STATE_FIELDS + ("r_active", "r_left"):
        assert torch.equal(getattr(one.state, name), getattr(two.state, name))
        assert torch.equal(getattr(one.state, name), getattr(seven.state, name))
    assert torch.equal(one.response, two.response) and torch.equal(one.us, seven.us)


@needs_kernel
def test_noncontiguous_and_mixed_dtype_inputs():
    B = 40
    params = ZLParams(mu=_uniform(torch.Generator().manual_seed(1), B, 0.25, 0.45))
    g = torch.Generator().manual_seed(2)
    big = initial_state(2 * B, N_CS, N_R, params.replace(mu=params.mu.repeat(2)))
    state = big.select(slice(0, 2 * B, 2))                  # strided views
    assert not state.t_cs.is_contiguous()
    cs, us_if = move_inputs(B, g, torch.float64)            # float64 inputs, float32 state
    rand = draw_move_random(params, B, N_R, 0.4, g)
    a = run_move_torch(params, state, cs, us_if, rand)
    b = run_move_fused(params, state, cs, us_if, rand)
    assert torch.equal(a.response, b.response)
    assert float(_state_diff(a.state, b.state).max()) <= TOL


@needs_kernel
def test_subnormals_are_flushed_in_the_kernel():
    # trace_reset="never": a subnormal trace going in comes out as 0 with the flush (DAZ/FTZ),
    # and as a (smaller) subnormal without it.  Only where the CPU has MXCSR (x86 with SSE).
    if not any(a in os.uname().machine for a in ("x86_64", "i686", "AMD64")):
        pytest.skip("flush-to-zero is set through MXCSR on x86 only")
    B = 16
    params = ZLParams(trace_reset="never")
    state = initial_state(B, N_CS, N_R, params)
    tiny = torch.full((B, N_CS), 1e-40)
    state.t_cs = tiny.clone()
    assert float(state.t_cs[0, 0]) != 0.0 and abs(float(state.t_cs[0, 0])) < 1.2e-38
    cs = torch.zeros(B, N_CS)
    us_if = torch.zeros(B, N_R)
    rand = draw_move_random(params, B, N_R, 0.0, torch.Generator().manual_seed(0))
    flushed = run_move_fused(params, state, cs, us_if, rand)
    old = set_kernel_options(flush_denormals=False)
    try:
        kept = run_move_fused(params, state, cs, us_if, rand)
    finally:
        set_kernel_options(flush_denormals=old["flush_denormals"])
    assert torch.all(flushed.state.t_cs == 0)
    assert torch.all(kept.state.t_cs > 0)
    # the caller's floating-point mode is restored: subnormals still work in torch afterwards
    assert float(torch.tensor(1e-40) * 0.5) != 0.0


@needs_kernel
def test_nan_propagates_like_torch():
    B = 16
    params = ZLParams(w_init=0.2)
    g = torch.Generator().manual_seed(6)
    state = initial_state(B, N_CS, N_R, params, dtype=torch.float64)
    state.vx[3, 1] = float("nan")
    cs, us_if = move_inputs(B, g, torch.float64)
    rand = draw_move_random(params, B, N_R, 0.4, g, dtype=torch.float64)
    a = run_move_torch(params, state, cs, us_if, rand)
    b = run_move_fused(params, state, cs, us_if, rand)
    for name in STATE_FIELDS:
        x, y = getattr(a.state, name), getattr(b.state, name)
        assert torch.equal(torch.isnan(x), torch.isnan(y)), name
        assert torch.allclose(x.nan_to_num(), y.nan_to_num(), atol=TOL, rtol=0), name
    assert torch.equal(a.response, b.response)


@needs_kernel
def test_generic_sizes_match():
    # sizes other than the specialised (4 CSs, 3 responses): the generic kernel path
    for n_cs, n_r in ((2, 1), (5, 4)):
        B = 24
        params = agent_params(B, torch.Generator().manual_seed(n_cs))
        g = torch.Generator().manual_seed(10 + n_r)
        state = initial_state(B, n_cs, n_r, params, dtype=torch.float64)
        for _ in range(4):
            cs = (torch.rand(B, n_cs, generator=g) < 0.6).double()
            us_if = (torch.rand(B, n_r, generator=g) < 0.5).double() * 6
            rand = draw_move_random(params, B, n_r, 0.4, g, dtype=torch.float64)
            a = run_move_torch(params, state, cs, us_if, rand)
            b = run_move_fused(params, state, cs, us_if, rand)
            assert torch.equal(a.response, b.response) and torch.equal(a.us, b.us)
            assert float(_state_diff(a.state, b.state).max()) <= TOL
            state = a.state


def test_fallback_without_compiler_warns_once(tmp_path):
    """No compiler: fused_available() is False with ONE warning, and run_move / run_move_fused
    give the pure-torch results."""
    code = textwrap.dedent("""
        import warnings, torch
        warnings.simplefilter("always")
        with warnings.catch_warnings(record=True) as caught:
            from zltorch import ZLParams, initial_state, draw_move_random, run_move
            from zltorch.kernels import fused_available
            ok = [fused_available() for _ in range(3)]
            p = ZLParams(); s = initial_state(4, 4, 3, p)
            rand = draw_move_random(p, 4, 3, 0.4, torch.Generator().manual_seed(0))
            cs = torch.ones(4, 4); us_if = torch.zeros(4, 3)
            a = run_move(p, s, cs, us_if, rand=rand, backend="fused")
            b = run_move(p, s, cs, us_if, rand=rand)
            c = run_move(p, s, cs, us_if, rand=rand, backend="torch")
        mine = [w for w in caught if "fused move kernel" in str(w.message)]
        assert ok == [False] * 3, ok
        assert len(mine) == 1, [str(w.message) for w in caught]
        assert "pure-torch" in str(mine[0].message) and "compiler" in str(mine[0].message)
        assert torch.equal(a.state.w, c.state.w) and torch.equal(b.state.w, c.state.w)
        print("OK")
    """)
    env = {k: v for k, v in os.environ.items() if k not in ("CC", "ZLTORCH_CC", "ZLTORCH_NO_FUSED")}
    env["PATH"] = str(tmp_path)                  # no compiler on PATH
    env["ZLTORCH_CACHE"] = str(tmp_path / "cache")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert "OK" in out.stdout


@needs_kernel
def test_quick_experiment_learning_curves_match():
    """A whole --quick-sized experiment (12 trials x 40 moves, raycast arena) through both
    backends from the same seed: the same random numbers are drawn either way, so the records
    agree agent for agent except after a float rounding flip (reported), and the learning curves
    agree within sampling error."""
    from zltorch.arena import RaycastArena
    from zltorch.experiment import run_agents
    n, trials, moves = 24, 12, 40
    arena = RaycastArena()
    rec_t = run_agents("zl", arena, n, trials, moves, seed=7, backend="torch")
    rec_f = run_agents("zl", arena, n, trials, moves, seed=7, backend="fused")
    same = (rec_t.success == rec_f.success).all(dim=1) & (rec_t.moves == rec_f.moves).all(dim=1)
    if not bool(same.all()):
        warnings.warn(f"quick experiment: {int((~same).sum())} of {n} agents' records differ "
                      f"between the torch and fused backends (a float rounding flip)", UserWarning)
    assert int(same.sum()) >= n - 2
    # learning curves (proportion of trials with no collision, per trial) within sampling error
    pt, pf = rec_t.success.double().mean(0), rec_f.success.double().mean(0)
    p = (pt + pf) / 2
    se = (p * (1 - p) * 2 / n).sqrt().clamp(min=1.0 / n)
    assert bool(((pt - pf).abs() <= 3 * se).all()), (pt.tolist(), pf.tolist())
    # mean moves per trial: the same within 3 standard errors
    mt, mf = rec_t.moves.double(), rec_f.moves.double()
    se_m = ((mt.var(0) + mf.var(0)) / n).sqrt().clamp(min=1.0)
    assert bool(((mt.mean(0) - mf.mean(0)).abs() <= 3 * se_m).all())


def test_fused_backend_with_grad_raises_never_drops_the_gradient():
    """backend="fused" with parameters (or a state) that require grad is a clear error; "auto"
    takes the torch path and the gradient flows; under no_grad "fused" runs."""
    psi = torch.full((4,), 0.99977, requires_grad=True)
    params = ZLParams(psi=psi, w_init=0.3)
    state = initial_state(4, 4, 3, params)
    cs, us_if = torch.ones(4, 4), torch.ones(4, 3)
    rand = draw_move_random(params, 4, 3, 0.0, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="require grad"):
        run_move(params, state, cs, us_if, rand=rand, backend="fused")
    st = initial_state(4, 4, 3, ZLParams(w_init=0.3))
    st.w.requires_grad_(True)
    with pytest.raises(ValueError, match="require grad"):
        run_move(ZLParams(w_init=0.3), st, cs, us_if, rand=rand, backend="fused")
    auto = run_move(params, state, cs, us_if, rand=rand, backend="auto")
    assert auto.state.w.requires_grad
    auto.state.w.sum().backward()
    assert psi.grad is not None and bool((psi.grad != 0).any())
    with torch.no_grad():
        run_move(params, state, cs, us_if, rand=rand, backend="fused")
