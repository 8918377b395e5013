"""The batched ZL network against the scalar transcription of Eqs. 1-9; parameters; determinism."""

import math

import pytest
import torch

from zltorch import ZLNetwork, ZLParams
from zltorch.network import Relaxation, StepRandom
from zltorch.network_move import MoveRandom, draw_move_random, run_move
from zltorch.reference import ScalarZL, agent_dict, options

B = 10


def varied_params(batch=B, **options):
    """Per-agent parameter sets spread around Table 3 (every agent different)."""
    g = torch.Generator().manual_seed(123)
    base = ZLParams()

    def spread(name, rel=0.3, lo=None, hi=None):
        v = float(getattr(base, name)) * (1 + rel * (2 * torch.rand(batch, generator=g,
                                                                  dtype=torch.float64) - 1))
        if lo is not None or hi is not None:
            v = v.clamp(lo, hi)
        return v

    return ZLParams(
        beta=spread("beta"), epsilon=spread("epsilon"), mu=spread("mu"), eta_i=spread("eta_i"),
        eta_d=spread("eta_d"), omega=spread("omega"), lambda_pos=spread("lambda_pos"),
        lambda_neg=spread("lambda_neg"), psi=spread("psi", rel=0.0002, hi=1.0),
        kappa=spread("kappa"), nu=spread("nu"), sigma=spread("sigma"),
        w_init=torch.linspace(-0.2, 0.3, batch, dtype=torch.float64),
        random_response_prob=torch.linspace(0.0, 0.6, batch, dtype=torch.float64), **options)


def assert_state_matches(state, refs, rel=1e-9, abs_=1e-12):
    for b, ref in enumerate(refs):
        for name, got, want in [("t_cs", state.t_cs[b].tolist(), ref.t_cs),
                                ("t_r", state.t_r[b].tolist(), ref.t_r),
                                ("vx", state.vx[b].tolist(), ref.vx),
                                ("t_us", [state.t_us[b].item()], [ref.t_us]),
                                ("w", sum(state.w[b].tolist(), []), sum(ref.w, []))]:
            for k, (g_, w_) in enumerate(zip(got, want)):
                assert math.isclose(g_, w_, rel_tol=rel, abs_tol=abs_), \
                    f"agent {b} {name}[{k}]: batched {g_!r} vs scalar {w_!r}"
        assert state.r_active[b].item() == ref.active and state.r_left[b].item() == ref.left


@pytest.mark.parametrize("aversive", [True, False])
@pytest.mark.parametrize("reading", [dict(trace_reset="move"), dict(trace_reset="never"),
                                     dict(w_bound="none", no_response="wasted")])
def test_moves_match_scalar_transcription(aversive, reading):
    """≥ 1000 steps (20 moves x 60), 10 agents with different parameters, float64, same random
    numbers: the same executed responses and every state value to a relative 1e-9."""
    params = varied_params(**reading)
    net = ZLNetwork(4, 3, params, us="aversive" if aversive else "appetitive", dtype=torch.float64)
    state = net.initial_state(B)
    refs = [ScalarZL(4, 3, agent_dict(params, b), options(params), aversive) for b in range(B)]
    g = torch.Generator().manual_seed(7)
    n_moves = 20
    for m in range(n_moves):
        cue = torch.randint(0, 4, (B,), generator=g)
        cs = torch.zeros(B, 4, dtype=torch.float64)
        cs[torch.arange(B), cue] = 1.0
        cs[:, 3] = 0.15
        us_if = 6.0 * (torch.rand(B, 3, generator=g) < 0.5).double()
        rand = draw_move_random(params, B, 3, params.random_response_prob, g, torch.float64)
        res = run_move(params, state, cs, us_if, aversive=aversive, rand=rand, backend="torch")
        for b, ref in enumerate(refs):
            resp, us = ref.move(cs[b].tolist(), us_if[b].tolist(), rand.noise[:, b].tolist(),
                                rand.pick[:, b].tolist(), bool(rand.random_move[b]),
                                int(rand.random_response[b]))
            assert res.response[b].item() == resp, f"move {m} agent {b}"
            assert bool(res.us[b]) == us
        assert_state_matches(res.state, refs)
        state = res.state
    assert n_moves * params.move_steps >= 1000


def test_single_steps_match_with_noise_and_overrides():
    """Step-level: arbitrary CS/US inputs, noise on, overrides and forced responses."""
    params = varied_params()
    net = ZLNetwork(3, 4, params, dtype=torch.float64)
    state = net.initial_state(B)
    refs = [ScalarZL(3, 4, agent_dict(params, b), options(params)) for b in range(B)]
    g = torch.Generator().manual_seed(3)
    for n in range(1200):
        cs = (torch.rand(B, 3, generator=g, dtype=torch.float64) < 0.4).double() * \
            torch.rand(B, 3, generator=g, dtype=torch.float64) * 2
        us = (torch.rand(B, generator=g, dtype=torch.float64) < 0.1).double() * 6
        rand = StepRandom(noise=torch.randn(B, 4, generator=g, dtype=torch.float64),
                          pick=torch.randint(0, 4, (B,), generator=g))
        level = 0.3 * torch.rand(B, generator=g, dtype=torch.float64)
        can = torch.rand(B, generator=g) < 0.7
        override = torch.where(torch.rand(B, generator=g) < 0.2,
                               torch.randint(0, 4, (B,), generator=g), torch.full((B,), -1))
        force = torch.rand(B, generator=g) < 0.05
        out, state = net.step(cs, us, state, noise_level=level, can_respond=can,
                              override=override, force=force, rand=rand)
        for b, ref in enumerate(refs):
            P, y, started = ref.step(cs[b].tolist(), us[b].item(), rand.noise[b].tolist(),
                                     int(rand.pick[b]), level[b].item(), bool(can[b]),
                                     int(override[b]), bool(force[b]))
            assert math.isclose(out.p[b].item(), P, rel_tol=1e-9, abs_tol=1e-12)
            for j in range(4):
                assert math.isclose(out.y[b, j].item(), y[j], rel_tol=1e-9, abs_tol=1e-12)
            assert out.response[b].item() == started, f"step {n} agent {b}"
    assert_state_matches(state, refs)


def test_shapes_and_outputs():
    net = ZLNetwork(4, 3)
    state = net.initial_state(8)
    assert state.t_cs.shape == (8, 4) and state.t_us.shape == (8,) and state.t_r.shape == (8, 3)
    assert state.vx.shape == (8, 7) and state.w.shape == (8, 3, 6)
    out, state = net.step(torch.ones(8, 4), torch.zeros(8), state)
    assert out.p.shape == (8,) and out.y.shape == (8, 3) and out.response.shape == (8,)
    # naive agents, no noise: nothing crosses mu, so nothing is executed
    assert (out.response == -1).all()
    # the CS trace rose by epsilon (Eq. 1), the US trace stayed 0
    assert torch.allclose(state.t_cs, torch.full((8, 4), 0.25))
    # naive P is the sigmoid at X = 0 (Eq. 5)
    assert torch.allclose(out.p, torch.full((8,), 1.2 / (1 + math.exp(4.0))))


def test_state_of_another_batch_size_is_named():
    """Issue 10: a state of 5 agents stepped with a cs of 3 blames the state, not cs."""
    net = ZLNetwork(4, 3)
    with pytest.raises(ValueError, match=r"state\.t_cs holds 5 agents .*expected 3"):
        net.step(torch.zeros(3, 4), torch.zeros(3), net.initial_state(5))
    state = net.initial_state(3)
    state.w = state.w[:2]                    # one field of the wrong size is named
    with pytest.raises(ValueError, match=r"state\.w holds 2 agents .*expected 3"):
        net.step(torch.zeros(3, 4), torch.zeros(3), state)
    state = ZLNetwork(4, 2).initial_state(3)  # right batch, wrong number of responses
    with pytest.raises(ValueError, match=r"state\.t_r has shape \(3, 2\); expected \(3, 3\)"):
        net.step(torch.zeros(3, 4), torch.zeros(3), state)


def test_float32_and_float64_agree():
    params = ZLParams()
    cs = torch.zeros(16, 4)
    cs[:, 0] = 1
    cs[:, 3] = 0.15
    us_if = torch.zeros(16, 3)
    us_if[:, 1:] = 6
    g = torch.Generator().manual_seed(0)
    rands = [draw_move_random(params, 16, 3, 0.0, g, torch.float64) for _ in range(5)]
    outs = []
    for dt in (torch.float32, torch.float64):
        net = ZLNetwork(4, 3, params, dtype=dt)
        state = net.initial_state(16)
        for rand in rands:
            rand = MoveRandom(rand.noise.to(dt), rand.pick, rand.random_move, rand.random_response)
            state = net.run_move(state, cs.to(dt), us_if.to(dt), rand=rand, backend="torch").state
        outs.append(state)
    assert outs[0].w.dtype == torch.float32 and outs[1].w.dtype == torch.float64
    assert torch.allclose(outs[0].w.double(), outs[1].w, atol=1e-4)


def test_determinism_same_seed_same_numbers_different_seed_differs():
    def run(seed):
        params = ZLParams()
        net = ZLNetwork(4, 3, params)
        state, g = net.initial_state(20), torch.Generator().manual_seed(seed)
        responses = []
        for _ in range(15):
            fp = torch.randint(0, 3, (20,), generator=g)
            cs = torch.zeros(20, 4)
            cs[torch.arange(20), fp] = 1
            cs[:, 3] = 0.15
            us_if = torch.full((20, 3), 6.0)
            us_if[torch.arange(20), fp] = 0
            res = net.run_move(state, cs, us_if, generator=g, random_prob=0.4, backend="torch")
            state = res.state
            responses.append(res.response)
        return torch.stack(responses), state.w

    r1, w1 = run(5)
    r2, w2 = run(5)
    r3, w3 = run(6)
    assert torch.equal(r1, r2) and torch.equal(w1, w2)
    assert not torch.equal(r1, r3)


def test_differentiable_wrt_tensor_parameters():
    """Gradients flow to every continuous parameter passed as a tensor with requires_grad."""
    names = ["beta", "epsilon", "xi", "nu", "sigma", "kappa", "eta_i", "eta_d", "psi",
             "lambda_pos", "lambda_neg", "v_us", "phi"]
    leaves = {n: torch.full((4,), float(getattr(ZLParams(), n)), dtype=torch.float64,
                            requires_grad=True) for n in names}
    params = ZLParams(**leaves, w_init=0.3)
    net = ZLNetwork(2, 2, params, dtype=torch.float64)
    state = net.initial_state(4)
    g = torch.Generator().manual_seed(0)
    total = 0.0
    for t in range(60):
        cs = torch.tensor([[1.0, 0.15]] * 4, dtype=torch.float64) if t < 25 else \
            torch.zeros(4, 2, dtype=torch.float64)
        us = torch.full((4,), 6.0 if 20 <= t < 30 else 0.0, dtype=torch.float64)
        override = torch.full((4,), 0) if t == 5 else None
        force = torch.ones(4, dtype=torch.bool) if t == 5 else None
        out, state = net.step(cs, us, state, g, override=override, force=force)
        total = total + out.p.sum() + out.y.sum()
    total = total + state.w.sum() + state.vx.sum()
    total.backward()
    for n, leaf in leaves.items():
        assert leaf.grad is not None and torch.isfinite(leaf.grad).all(), n
        assert leaf.grad.abs().sum() > 0, f"no gradient reaches {n}"


def test_relaxation_is_exact_in_its_limits_and_smooth():
    """mean_field_pick averages Eq. 9 over the pick; a tiny omega_temperature equals the step."""
    params = ZLParams(w_init=0.2)
    net = ZLNetwork(2, 3, params, dtype=torch.float64)
    st = net.initial_state(6)
    st.t_r[:] = torch.tensor([0.5, 0.2, 0.0], dtype=torch.float64)
    cs = torch.tensor([[1.0, 0.15]] * 6, dtype=torch.float64)
    us = torch.zeros(6, dtype=torch.float64)
    from zltorch.network import zl_step
    tp = params.as_tensors(6, torch.float64)
    zero = torch.zeros(6, 3, dtype=torch.float64)
    # expectation over the pick = mean of the three exact picks
    exact = [zl_step(tp, True, cs, us, st, StepRandom(zero, torch.full((6,), j)))[1].w
             for j in range(3)]
    mf = zl_step(tp, True, cs, us, st, StepRandom(zero, None),
                 relax=Relaxation(mean_field_pick=True))[1].w
    assert torch.allclose(mf, sum(exact) / 3, atol=1e-12)
    sharp = zl_step(tp, True, cs, us, st, StepRandom(zero, torch.zeros(6, dtype=torch.long)),
                    relax=Relaxation(omega_temperature=1e-9))[1].w
    assert torch.allclose(sharp, exact[0], atol=1e-12)


@pytest.mark.parametrize("field,value,fragment", [
    ("beta", 0.0, "beta"), ("beta", 1.5, "(0, 1)"), ("mu", 0.0, "mu"), ("mu", -1.0, "mu"),
    ("epsilon", float("nan"), "epsilon"), ("psi", float("inf"), "psi"), ("eta_d", -0.1, "eta_d"),
    ("random_response_prob", 1.2, "random_response_prob"),
])
def test_invalid_scalar_parameters_raise(field, value, fragment):
    with pytest.raises(ValueError) as e:
        ZLParams(**{field: value})
    assert fragment in str(e.value) and field in str(e.value)


def test_invalid_tensor_parameters_raise():
    with pytest.raises(ValueError, match=r"mu.*shape \(2, 2\)"):
        ZLParams(mu=torch.ones(2, 2))
    with pytest.raises(ValueError, match=r"beta.*agent 1"):
        ZLParams(beta=torch.tensor([0.1, 2.0]))
    with pytest.raises(ValueError, match="different lengths"):
        ZLParams(beta=torch.full((3,), 0.01), mu=torch.full((4,), 0.3))
    with pytest.raises(ValueError, match="trace_reset"):
        ZLParams(trace_reset="sometimes")
    with pytest.raises(ValueError, match="exceeds move_steps"):
        ZLParams(move_steps=30)
    with pytest.raises(ValueError, match="8 agents"):
        ZLParams(mu=torch.full((3,), 0.3)).as_tensors(8)
    with pytest.raises(ValueError, match="cs has shape"):
        ZLNetwork(4, 3).step(torch.zeros(2, 5), torch.zeros(2))
    with pytest.raises(ValueError, match="us"):
        ZLNetwork(4, 3, us="sweet")


def test_per_agent_parameters_equal_separate_runs():
    """A batch of two parameter sets runs exactly as the two sets run alone."""
    mus = torch.tensor([0.2, 0.5], dtype=torch.float64)
    both = ZLParams(mu=mus, w_init=0.3)
    cs = torch.tensor([[1.0, 0.15]] * 2, dtype=torch.float64)
    us_if = torch.tensor([[0.0, 6.0]] * 2, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    rand = draw_move_random(both, 2, 2, 0.0, g, torch.float64)
    net = ZLNetwork(2, 2, both, dtype=torch.float64)
    res = net.run_move(net.initial_state(2), cs, us_if, rand=rand, backend="torch")
    for b in range(2):
        alone = ZLParams(mu=float(mus[b]), w_init=0.3)
        net1 = ZLNetwork(2, 2, alone, dtype=torch.float64)
        r1 = MoveRandom(rand.noise[:, b:b + 1], rand.pick[:, b:b + 1], rand.random_move[b:b + 1],
                        rand.random_response[b:b + 1])
        res1 = net1.run_move(net1.initial_state(1), cs[b:b + 1], us_if[b:b + 1], rand=r1,
                             backend="torch")
        assert res1.response.item() == res.response[b].item()
        assert torch.equal(res1.state.w[0], res.state.w[b])


def test_stack_and_dict_round_trip():
    sets = [ZLParams(mu=0.3), ZLParams(mu=0.4, lambda_neg=1.0)]
    stacked = ZLParams.stack(sets)
    assert stacked.batch_size() == 2
    assert stacked.select(1).mu.item() == pytest.approx(0.4)
    again = ZLParams.from_dict(stacked.to_dict())
    assert torch.equal(again.mu, stacked.mu)
    with pytest.raises(ValueError, match="unknown"):
        ZLParams.from_dict({"mu": 0.3, "gamma": 1})
