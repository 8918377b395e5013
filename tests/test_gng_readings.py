"""The readings of ZL on go/no-go (zltorch/fit/gonogo/; issue 23): what each option gives the
network, the kernel against the torch reference under every option (log p 1e-12, gradients
1e-8), the simulator against the likelihood, and the variants' declarations."""

import math

import pytest
import torch

from example_data import GNG, needs_gng
from zltorch.fit.data.choices import choice_data_from_tensors
from zltorch.fit.data.designs import GngDesign
from zltorch.fit.models.zl.gng_readings import GngReading
from zltorch.fit.models.zl.gng_variants import DEFAULT_GNG_VARIANT, GNG_VARIANTS, gng_variant
from zltorch.fit.models.zl.likelihood import zl_params_from_values, zl_trial_logprobs
from zltorch.fit.models.zl.model import ZLModel
from zltorch.fit.models.zl.spec import TaskMapping
from zltorch.kernels.fit import fit_available

needs_kernel = pytest.mark.skipif(not fit_available(),
                                  reason="the compiled kernel is not available")

NAMES = ("lambda_pos", "lambda_neg", "psi", "mu", "choice_noise", "lapse")
CUES = torch.tensor([0, 1, 2, 3, 2, 3])
OUT = torch.tensor([1.0, 0.0, 0.0, -1.0, -1.0, 0.0])
RESP = torch.tensor([1, 1, 1, 1, 0, 0])


def test_the_default_reading_is_the_first_extension():
    r = GngReading()
    assert r.silent_nogo and r.n_neurons == 1
    assert r.choices(RESP).tolist() == [0, 0, 0, 0, -1, -1]
    assert r.aversive(CUES).tolist() == [False, False, True, True, True, True]
    assert r.trial_us(CUES, OUT, RESP, torch.tensor(6.0)).tolist() == [6, 0, 0, 6, 6, 0]


def test_each_option_changes_what_it_says():
    six = torch.tensor(6.0)
    relief = GngReading(us="relief")   # the avoided loss is the US; every trial appetitive
    assert relief.trial_us(CUES, OUT, RESP, six).tolist() == [6, 0, 6, 0, 0, 6]
    assert not bool(relief.aversive(CUES).any())
    quiet = GngReading(nogo_outcome="none")   # a no-go's outcome is no US
    assert quiet.trial_us(CUES, OUT, RESP, six).tolist() == [6, 0, 0, 6, 0, 0]
    neuron = GngReading(nogo="neuron")   # two neurons: 0 the no-go, 1 the go
    assert neuron.n_neurons == 2 and neuron.choices(RESP).tolist() == RESP.tolist()
    assert neuron.is_go(torch.tensor([0, 1])).tolist() == [False, True]
    go, nogo = torch.tensor([1.0]), torch.tensor([2.0])
    assert neuron.us_columns(go, nogo).tolist() == [[2.0, 1.0]]
    assert GngReading().us_columns(go, nogo).tolist() == [[1.0, 2.0]]
    with pytest.raises(ValueError, match="GngReading.us"):
        GngReading(us="signed")


def _data(reading, S=2, per_cue=4, seed=0):
    model = ZLModel("zl", mapping=TaskMapping(gng=reading))
    g = torch.Generator().manual_seed(seed)
    vals = model.sample_values(S, g)
    return model.simulate(vals, GngDesign(trials_per_cue=per_cue), generator=g)


def _grads(values, data, reading, backend):
    leaves = {n: v.clone().requires_grad_(True) for n, v in values.items()}
    params, s, lapse = zl_params_from_values(leaves, rule="zl")
    lp = zl_trial_logprobs(params, s, data, lapse=lapse, backend=backend, choice_rule="zl",
                           mapping=TaskMapping(gng=reading))
    gs = torch.autograd.grad(lp.sum(), list(leaves.values()))
    return lp.detach(), dict(zip(leaves, gs))


@needs_kernel
@pytest.mark.parametrize("reading", [GngReading(us="relief"), GngReading(nogo_outcome="none"),
                                     GngReading(nogo="neuron"),
                                     GngReading(nogo="neuron", us="relief",
                                                nogo_outcome="none")],
                         ids=lambda r: f"{r.nogo}-{r.us}-{r.nogo_outcome}")
def test_kernel_matches_the_torch_reference(reading):
    data = _data(reading, seed=hash(reading) % 1000)
    from zltorch.fit.inference.zl_recovery import sample_true_values
    g = torch.Generator().manual_seed(4)
    values = {n: v.double() for n, v in sample_true_values(2, NAMES, g).items()}
    values["lambda_pos"] = values["lambda_pos"] * 5   # learning that changes the go rate
    lp_f, g_f = _grads(values, data, reading, "fused")
    lp_t, g_t = _grads(values, data, reading, "torch")
    assert torch.allclose(lp_f, lp_t, rtol=1e-12, atol=1e-12)
    for n in NAMES:
        a, b = g_f[n], g_t[n]
        tol = 1e-8 * b.abs() + 1e-12 * (float(b.abs().max()) + 1.0)
        assert bool(((a - b).abs() <= tol).all()), (n, float((a - b).abs().max()))
    # P(go) + P(no-go) = 1 on the first trial (the state before it is the same)
    flipped = choice_data_from_tensors(1 - data.responses, data.outcomes, 2, cues=data.cues,
                                       task="gng", n_cues=4)
    lp_flip, _ = _grads(values, flipped, reading, "fused")
    total = lp_f[:, 0].exp() + lp_flip[:, 0].exp()
    assert torch.allclose(total, torch.ones_like(total), atol=1e-12)


@needs_kernel
@pytest.mark.parametrize("name", ["neuron", "relief"])
def test_the_simulator_draws_what_the_likelihood_scores(name):
    # one trial per agent: the simulated go rate of each cue is the likelihood's P(go)
    model = gng_variant(name).model()
    B = 4000
    vals = {n: torch.full((B,), model.dims[n].default, dtype=torch.float64)
            for n in model.names if n != "lapse"}
    vals["mu"] = torch.full((B,), 0.15, dtype=torch.float64)
    model_nl = ZLModel("zl", names=tuple(vals), mapping=model.mapping)
    sim = model_nl.simulate(vals, GngDesign(trials_per_cue=1), torch.Generator().manual_seed(1))
    first = sim.subset(list(range(B)))
    go_data = choice_data_from_tensors(torch.ones(1, 1, dtype=torch.long), torch.zeros(1, 1), 2,
                                       cues=torch.zeros(1, 1, dtype=torch.long), task="gng",
                                       n_cues=4)
    one = {n: v[:1] for n, v in vals.items()}
    p_go = float(model_nl.trial_logp(one, go_data)[0, 0].exp())
    rate = float(first.responses[:, 0].double().mean())
    se = math.sqrt(p_go * (1 - p_go) / B)
    assert abs(rate - p_go) < 4 * se + 1e-9, (rate, p_go)


def test_the_variants_declare_the_rule_noise_last_and_the_default_exists():
    assert DEFAULT_GNG_VARIANT in GNG_VARIANTS
    for v in GNG_VARIANTS.values():
        assert v.names[-1] == "choice_noise" and len(set(v.names)) == len(v.names)
        assert v.why
    with pytest.raises(ValueError, match="unknown go/no-go ZL variant"):
        gng_variant("nope")


@needs_kernel
@needs_gng
def test_the_default_on_the_real_data_kernel_matches_torch():
    # the first 24 trials of hBayesDM's first subject, scored by the default go/no-go ZL
    from zltorch.fit.data.choices import load_choices
    d = load_choices(GNG, task="gng")
    part = choice_data_from_tensors(d.responses[:1, :24], d.outcomes[:1, :24], 2,
                                    cues=d.cues[:1, :24], task="gng", n_cues=4)
    model = gng_variant(DEFAULT_GNG_VARIANT).model()
    values = {n: torch.tensor([model.dims[n].default], dtype=torch.float64) for n in model.names}
    params, s, lapse = zl_params_from_values(values, model.base, "zl")
    lp = {b: zl_trial_logprobs(params, s, part, lapse=lapse, backend=b, choice_rule="zl",
                               mapping=model.mapping) for b in ("fused", "torch")}
    assert torch.allclose(lp["fused"], lp["torch"], rtol=1e-12, atol=1e-12)
    assert bool((lp["fused"] < 0).all()) and math.isfinite(float(lp["fused"].sum()))


def test_the_script_says_what_it_writes_and_names_bad_input(tmp_path, capsys):
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "gng_readings", Path(__file__).resolve().parents[1] / "fitting" / "gng_readings.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    with pytest.raises(SystemExit) as e:
        script.main(["--help"])
    assert e.value.code == 0 and "percue.png" in capsys.readouterr().out
    missing = tmp_path / "nope.txt"
    assert script.main([str(missing), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "nope.txt" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


# --- the initial weights fitted (w_init: a go bias) and the lapse in the simulation -------------
W0_NAMES = ("lambda_pos", "lambda_neg", "psi", "mu", "w_init", "choice_noise", "lapse")


def _w0_case(reading, seed):
    model = ZLModel("zl", names=W0_NAMES, mapping=TaskMapping(gng=reading))
    g = torch.Generator().manual_seed(seed)
    values = model.sample_values(3, g)
    values["lambda_pos"] = values["lambda_pos"] * 5
    return values, model.simulate(values, GngDesign(trials_per_cue=5), generator=g)


@needs_kernel
@pytest.mark.parametrize("reading", [GngReading(), GngReading(nogo="neuron")],
                         ids=["silence", "neuron"])
def test_the_kernel_differentiates_the_initial_weights_as_torch_does(reading):
    values, data = _w0_case(reading, 5)
    lp_f, g_f = _grads(values, data, reading, "fused")
    lp_t, g_t = _grads(values, data, reading, "torch")
    assert torch.allclose(lp_f, lp_t, rtol=1e-12, atol=1e-12)
    assert float(g_t["w_init"].abs().max()) > 1e-3     # W(0) does move the likelihood
    for n in W0_NAMES:
        a, b = g_f[n], g_t[n]
        tol = 1e-8 * b.abs() + 1e-12 * (float(b.abs().max()) + 1.0)
        assert bool(((a - b).abs() <= tol).all()), (n, float((a - b).abs().max()))


@needs_kernel
def test_the_kernel_differentiates_w_init_on_a_bandit_too():
    # any other task: w_init is every weight of W(0) (zltorch.network.initial_state)
    g = torch.Generator().manual_seed(2)
    data = choice_data_from_tensors(torch.randint(0, 2, (2, 12), generator=g),
                                    torch.randint(0, 2, (2, 12), generator=g).double(), 2)
    res = {}
    for backend in ("fused", "torch"):
        leaves = {"lambda_pos": torch.tensor([0.3, 0.6], dtype=torch.float64),
                  "w_init": torch.tensor([0.2, -0.1], dtype=torch.float64),
                  "choice_noise": torch.tensor([0.1, 0.2], dtype=torch.float64)}
        leaves = {n: v.requires_grad_(True) for n, v in leaves.items()}
        params, s, lapse = zl_params_from_values(leaves, rule="zl")
        lp = zl_trial_logprobs(params, s, data, lapse=lapse, backend=backend, choice_rule="zl")
        res[backend] = (lp.detach(), torch.autograd.grad(lp.sum(), leaves["w_init"])[0])
    assert torch.allclose(res["fused"][0], res["torch"][0], rtol=1e-12, atol=1e-12)
    assert torch.allclose(res["fused"][1], res["torch"][1], rtol=1e-8, atol=1e-12)


def test_w_init_is_a_go_bias_of_the_go_neuron_alone():
    from zltorch.fit.models.zl.gng_readings import w_init_mask
    mask = w_init_mask(2, 5, gng=True)
    assert mask[0].sum() == 0 and mask[1, :2].sum() == 0 and bool((mask[1, 2:] == 1).all())
    assert bool((w_init_mask(3, 2, gng=False) == 1).all())
    # two neurons that start alike go on half of the first trials; w_init > 0 tips them to go
    model = ZLModel("zl", names=("w_init", "choice_noise"), mapping=TaskMapping(
        gng=GngReading(nogo="neuron")))
    go = choice_data_from_tensors(torch.ones(1, 1, dtype=torch.long), torch.zeros(1, 1), 2,
                                  cues=torch.zeros(1, 1, dtype=torch.long), task="gng", n_cues=4)
    p = {w: float(model.trial_logp({"w_init": torch.tensor([w]),
                                     "choice_noise": torch.tensor([0.1])}, go)[0, 0].exp())
         for w in (0.0, 0.3, -0.3)}
    assert p[0.0] == pytest.approx(0.5, abs=1e-12)
    # a negative one only holds the go neuron below mu: nothing crosses, and R18's forced random
    # response is a coin flip again (less the few windows where the no-go's noise crosses)
    assert p[0.3] > 0.9 and 0.45 < p[-0.3] < 0.5


@needs_kernel
@pytest.mark.parametrize("reading", [GngReading(), GngReading(nogo="neuron")],
                         ids=["silence", "neuron"])
def test_a_simulated_lapse_fires_where_the_likelihood_fires_it(reading, monkeypatch):
    # every trial a lapse: the choice is a coin flip, and it fires at the most probable step given
    # the choice, as the likelihood's teacher-forced move does, so the two runs' states agree
    # trial after trial and so do their firing steps
    import zltorch.fit.models.zl.model as zl_model
    from zltorch.fit.models.zl.fused import fused_trial_logprobs
    from zltorch.fit.models.zl.spec import DEFAULT_RELAX
    seen = []
    real = zl_model.fused_simulate
    monkeypatch.setattr(zl_model, "fused_simulate",
                        lambda *a, **k: seen.append(real(*a, **k)) or seen[-1])
    values, _ = _w0_case(reading, 9)
    values["lapse"] = torch.full((3,), 1.0 - 1e-12, dtype=torch.float64)
    model = ZLModel("zl", names=W0_NAMES, mapping=TaskMapping(gng=reading))
    data = model.simulate(values, GngDesign(trials_per_cue=10), torch.Generator().manual_seed(3))
    params, s, lapse = zl_params_from_values(values, model.base, "zl")
    _, res = fused_trial_logprobs(params, s, data, torch.arange(3), lapse=lapse,
                                  mapping=model.mapping, relax=DEFAULT_RELAX,
                                  dtype=torch.float64, rule="zl", return_pass=True)
    assert torch.equal(res.response_step, seen[-1].response_step)
    rate = float(data.responses.double().mean())
    assert abs(rate - 0.5) < 4 * math.sqrt(0.25 / data.responses.numel())


@needs_kernel
def test_the_simulated_lapse_has_its_rate():
    # a threshold no naive Y reaches: the rule never goes on a first trial, so its go rate is
    # lapse / 2 (later trials learn from the lapses' outcomes)
    model = ZLModel("zl", names=("mu", "choice_noise", "lapse"))
    B = 8000
    values = {"mu": torch.full((B,), 1.0, dtype=torch.float64),
              "choice_noise": torch.full((B,), 0.005, dtype=torch.float64),
              "lapse": torch.full((B,), 0.3, dtype=torch.float64)}
    sim = model.simulate(values, GngDesign(trials_per_cue=1), torch.Generator().manual_seed(0))
    rate = float(sim.responses[:, 0].double().mean())
    assert abs(rate - 0.15) < 4 * math.sqrt(0.15 * 0.85 / B)


@needs_kernel
@pytest.mark.slow
def test_the_script_scores_every_reading_by_kfold_and_recovery(tmp_path, capsys):
    import csv
    import importlib.util
    import json
    from pathlib import Path

    from zltorch.fit.data.designs import write_choices
    spec = importlib.util.spec_from_file_location(
        "gng_readings", Path(__file__).resolve().parents[1] / "fitting" / "gng_readings.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    src = write_choices(_data(GngReading(nogo="neuron"), S=2, per_cue=8), tmp_path / "g.txt")
    out = tmp_path / "o"
    assert script.main([str(src), "--variants", "neuron_w0", "--baselines", "rw", "--quick",
                        "--em", "--folds", "2", "--recover-sets", "3", "--out", str(out),
                        "--no-progress", "--threads", "1"]) == 0
    rows = list(csv.DictReader(open(out / "readings.csv")))
    assert [r["model"] for r in rows] == ["zl:neuron_w0", "rw"]
    assert all(float(r["elpd_kfold"]) < 0 for r in rows) and rows[0]["r_w_init"] != ""
    assert "| zl:neuron_w0 | 7 |" in (out / "readings.md").read_text()
    rec = json.loads((out / "recovery.json").read_text())
    assert rec["zl:neuron_w0"]["n_sets"] == 3 and "w_init" in rec["zl:neuron_w0"]["r"]
    # the per-cue check again from the saved values, without fitting
    assert script.main([str(src), "--variants", "neuron_w0", "--baselines", "rw",
                        "--ppc-from", str(out / "readings.json"), "--ppc", "zl:neuron_w0",
                        "--ppc-sims", "2", "--out", str(tmp_path / "p"), "--no-progress"]) == 0
    assert (tmp_path / "p" / "percue.png").exists()
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        script.main([str(src), "--recover-sets", "3", "--out", str(tmp_path / "q")])
    assert e.value.code == 2 and "--em" in capsys.readouterr().err
