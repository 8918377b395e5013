"""The relaxed ZL choice likelihood (zltorch/fit/models/zl/likelihood.py): hand-computed cases,
gradients against finite differences, transforms, the batched fit, and the command's handling of bad
input."""

import math

import pytest
import torch

from conftest import load_script
from zltorch.fit.data.choices import choice_data_from_tensors
from zltorch.fit.inference.zl_fit import fit_zl
from zltorch.fit.models.zl.likelihood import (
    DEFAULT_FIT,
    FIT_SPACE,
    FITTING_BASE,
    TaskMapping,
    simulate_zl_bandit,
    theta_to_values,
    values_to_theta,
    zl_loglik,
    zl_params_from_values,
    zl_trial_logprobs,
)
from zltorch.params import RANGES, _in_range

# A short move (same structure as Table 2, fewer steps) keeps the finite-difference tests fast.
SHORT = dict(move_steps=20, cs_steps=6, response_steps=3, us_steps=5, explore_noise_step=6)


def _data(resp, outc, n_r=2):
    return choice_data_from_tensors(torch.tensor(resp), torch.tensor(outc, dtype=torch.float64),
                                    n_r)


@pytest.mark.parametrize("n_r", [2, 3])
def test_first_trial_is_uniform(n_r):
    # W = 0 and VX = 0 at the start: every Y is 0 at the decision step, so p = 1/n_r exactly.
    d = _data([[n_r - 1], [0]], [[1.0], [-1.0]], n_r)
    ll = zl_loglik({"temperature": 0.2}, d)
    uniform = torch.full((2,), math.log(1.0 / n_r), dtype=torch.float64)
    assert torch.allclose(ll, uniform, atol=0, rtol=1e-15)
    # A lapse mixes with the uniform distribution: still 1/n_r.
    ll = zl_loglik({"temperature": 0.2, "lapse": 0.3}, d)
    assert torch.allclose(ll, uniform, rtol=1e-14)


def _reference_loglik(p, temp, choices, outcomes, tau, n_r=2):
    """Eqs. 1-9 for one agent in plain Python floats, written from the paper, with the stated
    relaxation (sigmoid switch at Ω, mean-field pick) and choice rule softmax(Y(t*) / temp)."""
    eps, beta = p.epsilon, p.beta
    cs_in = [p.cs_intensity, p.cx_intensity]
    n_cs = 2
    vx = [0.0] * (n_cs + n_r)
    W = [[p.w_init] * (2 + n_cs) for _ in range(n_r)]
    ll = 0.0
    clip = lambda v, m: max(-m, min(m, v))  # noqa: E731
    for c, o in zip(choices, outcomes):
        tcs, tus, tr = [0.0] * n_cs, 0.0, [0.0] * n_r         # traces reset at each move
        r_active, r_left, responded, us_start = -1, 0, False, 10 ** 9
        us_val = p.us_intensity * max(o, 0.0)                  # a win is an appetitive US
        for t in range(p.move_steps):
            S = cs_in if t < p.cs_steps else [0.0] * n_cs
            US = us_val if us_start <= t < us_start + p.us_steps else 0.0
            executing = r_left > 0
            Rx = [1.0 if (executing and j == r_active) else 0.0 for j in range(n_r)]
            tcs = [tcs[i] * (1 - eps) + eps * S[i] if S[i] > 0 else tcs[i] * (1 - beta)
                   for i in range(n_cs)]
            tus = tus * (1 - eps) + eps * US if US > 0 else tus * (1 - beta)
            tr = [tr[j] * (1 - beta) + eps * (1 - tr[j]) * Rx[j] for j in range(n_r)]
            V = [2 / (1 + math.exp(-p.kappa * v)) - 1 for v in vx]
            ts = tcs + tr
            X = p.v_us * tus + sum(a * b for a, b in zip(V, ts))
            P = p.xi / (1 + math.exp(-p.nu * (X - p.sigma)))
            eta = p.eta_i if US > 0 else p.eta_d
            vx = [clip(vx[i] + eta * ts[i] * (US - X), p.vx_max) for i in range(len(vx))]
            q = [P, tus] + tcs
            Y = [sum(W[j][k] * q[k] for k in range(len(q))) for j in range(n_r)]
            free = (not executing) and t < p.cs_steps and not responded
            trigger = free and (max(Y) > p.mu or t == p.cs_steps - 1)
            if trigger:
                m = max(y / temp for y in Y)
                lse = m + math.log(sum(math.exp(y / temp - m) for y in Y))
                ll += Y[c] / temp - lse
                responded, us_start = True, t + 1 + p.response_steps
            if executing:
                r_left -= 1
            if trigger:
                r_left, r_active = p.response_steps, c
            elif r_left == 0:
                r_active = -1
            above = 1 / (1 + math.exp(-(P - p.omega) / tau))
            gain = p.phi * (-p.lambda_pos * (1 - above) + p.lambda_neg * above)   # appetitive
            W = [[W[j][k] + (clip(p.psi * W[j][k] + gain * tr[j] * q[k], p.w_max) - W[j][k]) / n_r
                  for k in range(len(q))] for j in range(n_r)]
    return ll


@pytest.mark.parametrize("mu", [0.35, 0.05])
def test_hand_computed_three_trials(mu):
    # Table 2 timing; w_init 0.1 so that Y != 0; mu = 0.05 makes responses trigger before the
    # last CS step (the threshold rule), mu = 0.35 forces some at the last CS step.
    p = FITTING_BASE.replace(w_init=0.1, mu=mu, lambda_pos=0.3, lambda_neg=0.5, psi=0.999)
    choices, outcomes = [0, 0, 1, 1], [1.0, -1.0, 1.0, -1.0]
    d = _data([choices], [outcomes])
    ll = zl_loglik({"temperature": 0.25}, d, base=p)
    ref = _reference_loglik(p, 0.25, choices, outcomes, tau=0.05)
    assert abs(float(ll[0]) - ref) < 1e-10
    assert ref != pytest.approx(4 * math.log(0.5))   # the case is not trivially uniform


def test_padding_and_trial_mask():
    d = _data([[0, 1, 1], [1, 0, 0]], [[1.0, -1.0, 1.0], [1.0, 1.0, -1.0]])
    d.mask[1, 2] = False
    vals = {"temperature": 0.3, "lambda_pos": 0.2}
    lp = zl_trial_logprobs(*zl_params_from_values({k: torch.tensor([v, v], dtype=torch.float64)
                                                   for k, v in vals.items()})[:2], d)
    assert lp[1, 2] == 0
    short = _data([[1, 0]], [[1.0, 1.0]])
    assert torch.allclose(zl_loglik(vals, short), lp[1].sum(), rtol=1e-12)
    m = torch.tensor([[False, True, True], [True, False, True]])
    assert torch.allclose(zl_loglik(vals, d, m), (lp * m).sum(1), rtol=1e-12)


def test_transforms_round_trip_and_legal():
    g = torch.Generator().manual_seed(0)
    theta = torch.randn(64, len(FIT_SPACE), generator=g, dtype=torch.float64) * 4
    names = tuple(FIT_SPACE)
    vals = theta_to_values(theta, names)
    for n, v in vals.items():
        lo, hi = FIT_SPACE[n].bounds      # natural values (1-psi is searched, psi fitted)
        assert bool(((v >= lo * (1 - 1e-12)) & (v <= hi * (1 + 1e-12))).all()), n
        if n in RANGES:
            assert bool(_in_range(v, n).all()), n
    back = values_to_theta(vals, names)
    assert torch.allclose(back, theta, atol=1e-6)


def _grad_case():
    d = _data([[0, 1, 1, 0, 1], [1, 1, 0, 0, 1]],
              [[1.0, -1.0, 1.0, 1.0, -1.0], [-1.0, 1.0, 1.0, -1.0, 1.0]])
    # mu large: every response is forced at the last CS step, so the decision step does not move
    # with the parameters and the likelihood is smooth; small lambdas keep W inside the clip.
    base = FITTING_BASE.replace(mu=50.0, w_init=0.05, **SHORT)
    return d, base


@pytest.mark.parametrize("names", [DEFAULT_FIT,
                                   pytest.param(tuple(n for n in FIT_SPACE if n != "choice_noise"),
                                                marks=pytest.mark.slow)])
def test_gradient_matches_finite_differences(names):
    d, base = _grad_case()
    S = d.n_subjects
    start = {n: FIT_SPACE[n].default for n in names} | {"lambda_pos": 0.05, "lambda_neg": 0.1,
                                                         "psi": 0.995, "temperature": 0.2}
    theta0 = values_to_theta({n: torch.full((S,), float(start[n])) for n in names}, names)
    theta0 = theta0 + 0.1 * torch.tensor([[1.0], [-1.0]], dtype=torch.float64)

    def f(th):
        vals = theta_to_values(th, names)
        params, temp, lapse = zl_params_from_values(vals, base)
        return zl_trial_logprobs(params, temp, d, lapse=lapse).sum(1)

    th = theta0.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(f, (th,), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_fit_improves_and_is_reproducible():
    d, _ = _grad_case()
    base = FITTING_BASE.replace(**SHORT)
    kw = dict(names=("lambda_neg", "temperature"), n_starts=2, iters=2, lr=0.2, seed=3, base=base)
    fit, = fit_zl(d, **kw)
    again, = fit_zl(d, **kw)
    assert torch.equal(fit.loglik, again.loglik)
    assert fit.history[-1] >= fit.history[0]
    assert torch.allclose(fit.aic, 2 * 2 - 2 * fit.loglik)
    assert torch.allclose(fit.bic, 2 * math.log(5) - 2 * fit.loglik)
    assert fit.all_loglik.shape == (2, 2)
    assert torch.allclose(fit.loglik, fit.all_loglik.max(0).values)
    # The stored per-trial log-probabilities are those of the fitted values.
    ll = zl_loglik(fit.values, d, base=base)
    assert torch.allclose(ll, fit.loglik, rtol=1e-10)
    assert torch.allclose(fit.trial_logprobs(d).sum(1), fit.loglik, rtol=1e-10)
    # ... and the fitted model itself (FitResult.choice_model: the same names, base, mapping
    # and relaxation) gives them on a copy of the data, which the fit kept no terms of
    copy = d.subset(list(range(d.n_subjects)))
    assert copy is not d
    torch.testing.assert_close(fit.trial_logprobs(copy), fit.trial_logprobs(d), rtol=1e-12,
                               atol=1e-12)


def test_two_masks_in_one_batch():
    d, _ = _grad_case()
    base = FITTING_BASE.replace(**SHORT)
    train = torch.ones_like(d.mask)
    train[:, -2:] = False
    full, tr = fit_zl(d, [d.mask, train], names=("temperature",), n_starts=1, iters=0, base=base)
    assert torch.allclose(tr.loglik + tr.heldout_loglik(d, ~train), full.loglik, rtol=1e-12)
    assert torch.equal(tr.n_trials, torch.tensor([3, 3]))


def test_simulation_reproducible_and_relaxed_rule():
    vals = {"lambda_neg": torch.tensor([0.5, 0.5]), "temperature": torch.tensor([0.05, 5.0])}
    base = FITTING_BASE.replace(**SHORT)
    a = simulate_zl_bandit(vals, (0.9, 0.1), 12, generator=torch.Generator().manual_seed(1),
                           base=base)
    b = simulate_zl_bandit(vals, (0.9, 0.1), 12, generator=torch.Generator().manual_seed(1),
                           base=base)
    assert torch.equal(a.responses, b.responses) and torch.equal(a.outcomes, b.outcomes)
    assert set(a.outcomes.unique().tolist()) <= {-1.0, 1.0}


def test_bad_inputs_are_clear_errors():
    d = _data([[0]], [[1.0]])
    with pytest.raises(ValueError, match="not declared"):
        fit_zl(d, names=("temperature", "nonsense"))
    with pytest.raises(ValueError, match="temperature"):
        fit_zl(d, names=("lambda_pos",))
    with pytest.raises(ValueError, match="n_starts"):
        fit_zl(d, n_starts=0)
    with pytest.raises(ValueError, match="outcome_us"):
        TaskMapping(outcome_us="both")


def test_loss_aversive_mapping_runs():
    d = _data([[0, 1, 0]], [[1.0, -1.0, -1.0]])
    ll = zl_loglik({"temperature": 0.3, "lambda_pos": 0.5}, d, mapping=TaskMapping("loss_aversive"),
                   base=FITTING_BASE.replace(**SHORT))
    assert torch.isfinite(ll).all() and float(ll) < 0


# --- the command ---------------------------------------------------------------------------------
def _run_cli(argv, capsys):
    mod = load_script("fitting/fit_choices.py")
    try:      # argparse's errors exit; an input found bad later is main's return value
        code = mod.main(argv)
    except SystemExit as e:
        code = e.code
    assert code != 0
    return code, capsys.readouterr().err


def test_cli_missing_file(tmp_path, capsys):
    code, err = _run_cli([str(tmp_path / "nope.txt"), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "nope.txt" in err and "cannot read" in err and "Traceback" not in err


@pytest.mark.parametrize("text, needle", [
    ("subjID\ttrial\toutcome\n1\t1\t1\n", "missing column"),
    ("subjID\ttrial\tchoice\toutcome\n1\t1\t0\t1\n", "choice=0"),
    ("subjID\ttrial\tchoice\toutcome\n1\t2\t1\t1\n1\t1\t2\t1\n", "out of order"),
    ("subjID\ttrial\tchoice\toutcome\n1\t1\t1\twin\n", "not numeric"),
    ("", "empty file"),
])
def test_cli_malformed_file(tmp_path, capsys, text, needle):
    f = tmp_path / "bad.txt"
    f.write_text(text)
    code, err = _run_cli([str(f), "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and needle in err and "Traceback" not in err, err


def test_cli_data_is_required(tmp_path, capsys):
    """Issue 10 item 7: no default data file beside the checkout; DATA missing is exit 2."""
    code, err = _run_cli(["--quick", "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "no DATA given" in err and "Traceback" not in err, err
    assert "shared" not in err


def test_cli_n_responses(tmp_path, capsys):
    """Issue 10 item 8: a choice outside 1..--n-responses is an error naming file and line; the
    default (the number seen) is stated in the printed header."""
    f = tmp_path / "two_armed.txt"
    f.write_text("subjID\ttrial\tchoice\toutcome\n1\t1\t1\t1\n1\t2\t2\t-1\n1\t3\t3\t1\n")
    code, err = _run_cli([str(f), "--n-responses", "2", "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "Traceback" not in err, err
    assert f"{f}, line 4" in err and "choice=3" in err and "1..2" in err, err
    code, err = _run_cli([str(f), "--n-responses", "1", "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "--n-responses" in err
    code = _run_main([str(f), "--quick", "--no-progress", "--out", str(tmp_path / "o")])
    out = capsys.readouterr().out
    assert code == 0 and "3 responses (seen in the data; --n-responses" in out, out


def _run_main(argv):
    return load_script("fitting/fit_choices.py").main(argv)


def test_cli_bad_options(tmp_path, capsys):
    f = tmp_path / "ok.txt"
    f.write_text("subjID\ttrial\tchoice\toutcome\n1\t1\t1\t1\n1\t2\t2\t-1\n")
    code, err = _run_cli([str(f), "--holdout", "1.5"], capsys)
    assert code == 2 and "1.5" in err
    code, err = _run_cli([str(f), "--params", "lambda_pos,bogus"], capsys)
    assert code == 2 and "bogus" in err
