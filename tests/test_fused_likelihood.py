"""The fused choice likelihood (zltorch/fit/models/zl/fused.py, kernels/zl_fit_body.h) against the
torch reference (zl_trial_logprobs(backend="torch"): autograd through zl_step): log-probabilities
and gradients for every fittable parameter, both outcome mappings, with cues and without, over 100
trials of Table 2's move; per-trial scores; float32; gradcheck; what the kernel cannot run.

A gradient that differs is accepted only where the decision step t* of some trial sat within
rounding of its threshold (the FusedPass margin): that is reported, never absorbed into a looser
tolerance."""

import math
import warnings

import pytest
import torch

from zltorch.fit.data.choices import choice_data_from_tensors
from zltorch.fit.inference.zl_recovery import sample_true_values
from zltorch.fit.models.zl import fused
from zltorch.fit.models.zl.likelihood import (
    DEFAULT_RELAX,
    FIT_SPACE,
    FITTING_BASE,
    TaskMapping,
    zl_params_from_values,
    zl_trial_logprobs,
)
from zltorch.kernels.fit import fit_available

pytestmark = pytest.mark.skipif(not fit_available(), reason="the compiled kernel is not available")

# every ZL parameter with a fit row, the temperature and the lapse (the ZL rule's noise sd is
# tested with that rule, tests/test_zl_rule.py)
FITTABLE = tuple(n for n in FIT_SPACE if n != "choice_noise")
OTHER_KERNEL = ("xi", "nu", "sigma", "kappa", "v_us", "phi", "w_max", "vx_max")
ROUNDING = 1e-9                      # a trigger margin below this may flip between implementations


def _task(S, T, n_r, n_cues, seed):
    g = torch.Generator().manual_seed(seed)
    resp = torch.randint(0, n_r, (S, T), generator=g)
    outc = torch.where(torch.rand(S, T, generator=g) < 0.5, 1.0, -1.0).to(torch.float64)
    cues = torch.randint(0, n_cues, (S, T), generator=g) if n_cues > 1 else None
    mask = torch.ones(S, T, dtype=torch.bool)
    mask[0, T - 7:] = False                      # a shorter subject: padding keeps the state
    return choice_data_from_tensors(resp, outc, n_r, cues=cues, mask=mask)


def _values(names, S, seed, extra=None):
    out = {n: v.to(torch.float64) for n, v in
           sample_true_values(S, names, torch.Generator().manual_seed(seed)).items()}
    if "temperature" not in out:
        out["temperature"] = torch.full((S,), 0.3, dtype=torch.float64)
    for n, v in (extra or {}).items():
        out[n] = torch.full((S,), v, dtype=torch.float64)
    return out


def _both(values, data, mapping, base=FITTING_BASE, grad=None):
    """(logp, grads) of the fused and the torch path, and the fused pass."""
    grad = tuple(values) if grad is None else grad
    results = []
    for backend in ("fused", "torch"):
        leaves = {n: v.clone().requires_grad_(n in grad) for n, v in values.items()}
        params, temp, lapse = zl_params_from_values(leaves, base)
        lp = zl_trial_logprobs(params, temp, data, lapse=lapse, mapping=mapping,
                               relax=DEFAULT_RELAX, backend=backend)
        # mu only enters the trigger test (piecewise constant): autograd sees no path to it
        gs = torch.autograd.grad(lp.sum(), [leaves[n] for n in grad], allow_unused=True)
        gs = [torch.zeros_like(values[n]) if g is None else g for n, g in zip(grad, gs)]
        results.append((lp.detach(), dict(zip(grad, gs))))
    params, temp, lapse = zl_params_from_values(values, base)
    _, res = fused.fused_trial_logprobs(params, temp, data, torch.arange(data.n_subjects),
                                        lapse=lapse, mapping=mapping, relax=DEFAULT_RELAX,
                                        dtype=torch.float64, return_pass=True)
    return results[0], results[1], res


def _check_agreement(fz, tr, res, rtol=1e-8):
    (lp_f, g_f), (lp_t, g_t) = fz, tr
    near = res.margin.amin(dim=1) < ROUNDING              # (S,) a t* within rounding
    if bool(near.any()):
        warnings.warn(f"subjects {near.nonzero().flatten().tolist()}: a decision step within "
                      f"{ROUNDING} of the threshold; their gradients are not compared")
    ok = ~near
    assert int(ok.sum()) >= 1
    assert torch.allclose(lp_f[ok], lp_t[ok], rtol=1e-12, atol=1e-12)
    for n in g_t:
        a, b = g_f[n][ok], g_t[n][ok]
        # relative rtol, with an absolute floor at the rounding of sums of terms of size max|b|
        tol = rtol * b.abs() + 1e-12 * (float(b.abs().max()) + 1.0)
        worst = float((a - b).abs().max())
        assert bool(((a - b).abs() <= tol).all()), f"{n}: gradient difference {worst:.2e}"


# Both mappings and both cue settings in the default run; their other two pairings are slow.
@pytest.mark.parametrize("outcome_us,n_cues", [
    ("win_appetitive", 1), ("loss_aversive", 3),
    pytest.param("win_appetitive", 3, marks=pytest.mark.slow),
    pytest.param("loss_aversive", 1, marks=pytest.mark.slow)])
def test_gradients_agree_for_every_fittable_parameter(outcome_us, n_cues):
    S, T = 6, 100
    data = _task(S, T, 2, n_cues, seed=11 + n_cues)
    values = _values(FITTABLE, S, seed=5 + n_cues)
    fz, tr, res = _both(values, data, TaskMapping(outcome_us=outcome_us))
    _check_agreement(fz, tr, res)
    # the decision steps vary (some crossings of mu, some forced at the last CS step)
    assert int(res.response_step[data.mask].unique().numel()) >= 2


def test_gradients_agree_for_the_other_kernel_parameters_and_the_w_clip():
    # Large lambdas drive W to the clip |W| <= w_max: the clipped weights follow their bound.
    S, T = 4, 100
    data = _task(S, T, 3, 1, seed=3)
    values = _values(("lambda_pos", "lambda_neg", "temperature"), S, seed=2,
                     extra={n: float(getattr(FITTING_BASE, n)) for n in OTHER_KERNEL})
    values["lambda_neg"] = values["lambda_neg"] * 20
    fz, tr, res = _both(values, data, TaskMapping(), grad=OTHER_KERNEL + ("temperature",))
    _check_agreement(fz, tr, res)


def test_the_default_fit_with_the_w_clip():
    # lambda_pos, lambda_neg, psi are parameters of Eq. 9 only: the kernel runs them without the
    # tangents of Eqs. 1-7 (zf_critic_free), in its specialisation for two CSs and two responses.
    # Large lambdas drive W into its clip; without the clip the log-probabilities differ.
    S, T = 4, 100
    data = _task(S, T, 2, 1, seed=6)
    values = _values(("lambda_pos", "lambda_neg", "psi", "temperature"), S, seed=6)
    values["lambda_pos"] = values["lambda_pos"] * 20
    values["lambda_neg"] = values["lambda_neg"] * 20
    fz, tr, res = _both(values, data, TaskMapping())
    _check_agreement(fz, tr, res)
    unclipped = _both(values, data, TaskMapping(), base=FITTING_BASE.replace(w_bound="none"))
    _check_agreement(*unclipped)
    assert not torch.allclose(fz[0], unclipped[0][0], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("names", [("lambda_pos", "eta_i", "epsilon"),
                                   ("lambda_pos", "lambda_neg", "psi", "beta")])
def test_three_and_four_tangents_with_parameters_of_eqs_1_to_7(names):
    # the full forward mode in the kernel's specialisations for 3 and 4 tangents (two CSs, two
    # responses): a parameter of Eqs. 1-7 among them, so nothing is pruned
    S, T = 4, 100
    data = _task(S, T, 2, 1, seed=12)
    values = _values(names + ("temperature",), S, seed=12)
    fz, tr, res = _both(values, data, TaskMapping(outcome_us="loss_aversive"))
    _check_agreement(fz, tr, res)


def test_every_reading_the_kernel_takes():
    S, T = 3, 40
    data = _task(S, T, 2, 1, seed=8)
    values = _values(("lambda_pos", "lambda_neg", "psi", "omega", "temperature"), S, seed=9)
    for base in (FITTING_BASE.replace(w_bound="none"), FITTING_BASE.replace(trace_reset="never")):
        fz, tr, res = _both(values, data, TaskMapping(), base=base)
        _check_agreement(fz, tr, res)


def test_per_trial_scores_are_the_gradients_of_each_trial():
    S, T = 3, 100
    data = _task(S, T, 2, 1, seed=4)
    names = ("lambda_pos", "psi")
    values = _values(names + ("temperature", "lapse"), S, seed=4)
    params, temp, lapse = zl_params_from_values(values)
    res = fused.fused_scores(params, temp, data, torch.arange(S), lapse=lapse,
                             mapping=TaskMapping(), relax=DEFAULT_RELAX, names=names)
    assert res.score.shape == (S, T, len(names) + 2)
    leaves = {n: v.clone().requires_grad_(True) for n, v in values.items()}
    p2, t2, l2 = zl_params_from_values(leaves)
    lp = zl_trial_logprobs(p2, t2, data, lapse=l2, backend="torch")
    for t in (0, 1, 50, T - 1):
        g = torch.autograd.grad(lp[:, t].sum(), [leaves[n] for n in names + ("temperature",
                                                                            "lapse")],
                                retain_graph=True)
        want = torch.stack(g, dim=1)
        assert torch.allclose(res.score[:, t], want, rtol=1e-8, atol=1e-12), t
    assert torch.equal(res.score[0, ~data.mask[0]], torch.zeros_like(res.score[0, ~data.mask[0]]))


def test_float32_inputs_are_computed_in_float64():
    S, T = 4, 100
    data = _task(S, T, 2, 1, seed=6)
    values = _values(("lambda_pos", "lambda_neg", "psi", "temperature", "lapse"), S, seed=6)
    params, temp, lapse = zl_params_from_values(values)
    lp32 = zl_trial_logprobs(params, temp, data, lapse=lapse, dtype=torch.float32)
    assert lp32.dtype == torch.float32
    # float32 temperature and lapse are rounded to float32; the move runs in float64
    lp64 = zl_trial_logprobs(params, temp.float().double(), data, lapse=lapse.float().double())
    assert torch.equal(lp32, lp64.to(torch.float32))
    # the torch path in float32 is the rounding of float64 to about 1e-4 relative over 100 moves
    ref32 = zl_trial_logprobs(params, temp, data, lapse=lapse, dtype=torch.float32,
                              backend="torch")
    assert torch.allclose(ref32.sum(1).double(), lp64.sum(1), rtol=1e-4)


def test_gradcheck_on_the_fused_function():
    S, T = 2, 12
    data = _task(S, T, 2, 1, seed=1)
    base = FITTING_BASE.replace(move_steps=20, cs_steps=6, response_steps=3, us_steps=5,
                                explore_noise_step=6)
    vals = _values(("lambda_pos", "lambda_neg", "psi", "eta_i", "temperature", "lapse"), S, 7)

    def f(lam_pos, lam_neg, psi, eta_i, temperature, lapse):
        params = base.replace(lambda_pos=lam_pos, lambda_neg=lam_neg, psi=psi, eta_i=eta_i)
        return zl_trial_logprobs(params, temperature, data, lapse=lapse, backend="fused")

    inputs = tuple(vals[n].clone().requires_grad_(True) for n in
                   ("lambda_pos", "lambda_neg", "psi", "eta_i", "temperature", "lapse"))
    params = base.replace(lambda_pos=inputs[0], lambda_neg=inputs[1], psi=inputs[2],
                          eta_i=inputs[3])
    _, res = fused.fused_trial_logprobs(params, inputs[4], data, torch.arange(S), lapse=inputs[5],
                                        mapping=TaskMapping(), relax=DEFAULT_RELAX,
                                        dtype=torch.float64, return_pass=True)
    assert float(res.margin.min()) > 1e-4       # finite differences cannot flip t*
    assert torch.autograd.gradcheck(f, inputs, eps=1e-7, atol=1e-6, rtol=1e-5)


def test_what_the_kernel_cannot_run():
    data = _task(2, 5, 2, 1, seed=0)
    params, temp, lapse = zl_params_from_values(_values(("temperature",), 2, 0))
    # parameters outside the kernel's table: the torch path, with one warning
    grad_cs = FITTING_BASE.replace(cs_intensity=torch.ones(2, dtype=torch.float64,
                                                           requires_grad=True))
    why = fused.fused_unsupported(grad_cs, data, TaskMapping(), DEFAULT_RELAX)
    assert "cs_intensity" in why
    with pytest.raises(ValueError, match="cs_intensity"):
        zl_trial_logprobs(grad_cs, temp, data, backend="fused")
    with pytest.warns(RuntimeWarning, match="torch path"):
        lp = zl_trial_logprobs(grad_cs, temp, data)
    (g,) = torch.autograd.grad(lp.sum(), grad_cs.cs_intensity)
    assert torch.isfinite(g).all()
    # more responses than the kernel holds
    wide = choice_data_from_tensors(torch.tensor([[8, 0]]), torch.tensor([[1.0, 1.0]]), 9)
    assert "responses" in fused.fused_unsupported(FITTING_BASE, wide, TaskMapping(), DEFAULT_RELAX)
    # other devices and float16 are named
    meta = torch.empty(2, device="meta")
    assert "meta" in fused.fused_unsupported(FITTING_BASE, data, TaskMapping(), DEFAULT_RELAX,
                                             (meta,))
    half = torch.ones(2, dtype=torch.float16)
    assert "float16" in fused.fused_unsupported(FITTING_BASE, data, TaskMapping(), DEFAULT_RELAX,
                                                (half,))
    with pytest.raises(ValueError, match="float16"):
        zl_trial_logprobs(params, temp, data, dtype=torch.float16)
    # the exact pick of Eq. 9 is the torch path's
    assert "pick" in fused.fused_unsupported(FITTING_BASE, data, TaskMapping(), None)
    with pytest.warns(RuntimeWarning, match="pick"):
        assert math.isfinite(float(zl_trial_logprobs(params, temp, data, relax=None).sum()))
