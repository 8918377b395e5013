"""The ZL network as a :class:`~zltorch.fit.models.ChoiceModel`, beside rw, rw2 and gng, so that
the same fitters (zltorch.fit.inference.ml, the group EM of zltorch.fit.inference.em) and recovery
(zltorch.fit.inference.recovery) serve it; and the registry of every model by name.

Two ZL models, one per choice rule (zltorch.fit.models.zl.likelihood):

* ``zl``: ZL's own rule, Eq. 8's threshold crossing with Gaussian noise of sd ``choice_noise``
  (zltorch.fit.models.zl.rule); any number of responses (more than two on the torch path);
* ``zl_softmax``: the softmax stand-in on Y at the decision step (``temperature``).

Each fits ``default_fit(rule)`` (λ_pos, λ_neg, ψ and the rule's parameter) unless other names
are given, with the transforms and bounds of FIT_SPACE (the one declaration). The likelihood and
its gradient run in the compiled kernel (zltorch.fit.models.zl.fused); simulation too.  Tasks: the
bandit and the reversal task with a fixed schedule (a choice-dependent reversal criterion needs the
choices trial by trial, which the one-call simulator does not give).
"""

from __future__ import annotations

from typing import Mapping, Optional, Sequence

import torch

from ...data.choices import ChoiceData, choice_data_from_tensors
from ...data.designs import BanditDesign, GngDesign, ReversalDesign
from ..ddm.models import RT_MODELS  # the drift-diffusion models (issue 21)
from ..delta_rule import MODELS, ChoiceModel
from .fused import fused_simulate, fused_unsupported, trial_cs
from .likelihood import (
    DEFAULT_RELAX,
    FIT_SPACE,
    FITTING_BASE,
    TaskMapping,
    default_fit,
    simulate_zl_bandit,
    zl_params_from_values,
    zl_trial_logprobs,
)
from .rt_model import ZLTimeModel
from .scores import score_fgh
from .spec import ZLChoiceSpec, check_names

__all__ = ["ZLModel", "ALL_MODELS", "model_names", "model_list", "get_any_model", "reward_table",
           "simulate_zl_gng"]


class ZLModel(ChoiceModel):
    """The relaxed ZL network with one choice rule ("zl" or "softmax") as a ChoiceModel: the
    fitted names, the base parameters, the task mapping and the relaxation of Eq. 9 (the
    fitting default DEFAULT_RELAX)."""

    def __init__(self, rule: str = "zl", names: Optional[Sequence[str]] = None,
                 mapping: TaskMapping = TaskMapping(), base=FITTING_BASE, relax=DEFAULT_RELAX):
        names = check_names(names if names is not None else default_fit(rule), rule)
        self.rule, self.mapping, self.base, self.relax = rule, mapping, base, relax
        self.name = "zl" if rule == "zl" else "zl_softmax"
        # go/no-go: the no-go is the network not firing, which only ZL's own rule scores
        self.tasks = ("bandit", "reversal", "gng") if rule == "zl" else ("bandit", "reversal")
        self.dims = {n: FIT_SPACE[n] for n in names}

    @staticmethod
    def grad_fn_factory(model, data: ChoiceData, agent_subject, trial_mask=None):
        """The grad_fn of :func:`zltorch.fit.inference.ml.fit_ml` from the kernel's per-trial
        scores: θ -> (ll, dll/dθ), and ``hessian(θ) -> (ll, g, H)`` with H = -Σ_t s_t s_tᵀ (BHHH;
        one pass, negative semi-definite everywhere, so a MAP Hessian with the prior's precision
        added is positive definite: the Laplace step of the group EM stays defined on the
        piecewise-smooth ZL likelihood, where central differences of the gradient are not).
        None where the kernel cannot run (fit_ml then takes autograd through the torch path)."""
        if fused_unsupported(model.base, data, model.mapping, model.relax, (),
                             model.rule) is not None:
            return None
        return _ScoreGradFn(model, data, torch.as_tensor(agent_subject, dtype=torch.long),
                            trial_mask)

    def check_data(self, data: ChoiceData) -> None:
        if data.task == "gng" and self.rule != "zl":
            raise ValueError(f"model {self.name!r} does not apply to go/no-go data: the "
                             f"network's no-go is not firing, which ZL's own rule ('zl') scores")
        if data.task not in self.tasks:
            raise ValueError(f"model {self.name!r} applies to tasks {self.tasks}, not "
                             f"{data.task!r}")

    def trial_logp(self, values: Mapping, data: ChoiceData,
                   agent_subject: Optional[torch.Tensor] = None,
                   dtype: torch.dtype = torch.float64) -> torch.Tensor:
        self.check_data(data)
        if agent_subject is None:
            agent_subject = torch.arange(data.n_subjects)
        agent_subject = torch.as_tensor(agent_subject, dtype=torch.long)
        v = self._values(values, agent_subject.shape[0], dtype)
        params, rule_param, lapse = zl_params_from_values(v, self.base, self.rule)
        return zl_trial_logprobs(params, rule_param, data, agent_subject, lapse=lapse,
                                 mapping=self.mapping, relax=self.relax, dtype=dtype,
                                 choice_rule=self.rule)

    def simulate(self, values: Mapping, design, generator: Optional[torch.Generator] = None,
                 dtype: torch.dtype = torch.float64) -> ChoiceData:
        if isinstance(design, ReversalDesign) and design.criterion is not None:
            raise ValueError("ZL simulation takes a fixed reversal schedule, not a criterion")
        if not isinstance(design, (BanditDesign, ReversalDesign, GngDesign)):
            raise ValueError(f"model {self.name!r} simulates the bandit, reversal and go/no-go "
                             f"tasks, not {design.task!r}")
        S = int(torch.as_tensor(next(iter(values.values()))).reshape(-1).shape[0])
        v = self._values(values, S, dtype)
        if isinstance(design, GngDesign):
            if self.rule != "zl":
                raise ValueError(f"model {self.name!r} does not simulate go/no-go (use 'zl')")
            return simulate_zl_gng(v, design, generator, base=self.base, mapping=self.mapping,
                                   relax=self.relax)
        sim = simulate_zl_bandit(v, reward_table(design, S), design.n_trials,
                                 generator=generator, base=self.base, mapping=self.mapping,
                                 relax=self.relax, win=design.win, loss=design.loss,
                                 choice_rule=self.rule)
        sim.task = design.task
        return sim


class _ScoreGradFn:
    """ZLModel.grad_fn_factory's grad_fn: rows of θ (..., B, k) play ``agent_subject``."""

    def __init__(self, model: ZLModel, data: ChoiceData, agent_subject: torch.Tensor,
                 trial_mask: Optional[torch.Tensor]):
        mask = data.mask if trial_mask is None else data.mask & trial_mask.bool()
        self.B = agent_subject.shape[0]
        spec = ZLChoiceSpec(model.names, model.base, model.mapping, model.relax, model.rule)
        self.fgh = score_fgh(data, spec, agent_subject, mask[agent_subject].to(torch.float64))

    def hessian(self, theta: torch.Tensor):
        f, g, H = self.fgh(theta, torch.arange(self.B))
        return -f, -g, -H

    def __call__(self, theta: torch.Tensor):
        lead, k = theta.shape[:-2], theta.shape[-1]
        th = theta.reshape(-1, k)
        f, g, _ = self.fgh(th, torch.arange(self.B).repeat(th.shape[0] // self.B))
        return -f.reshape(*lead, self.B), -g.reshape(*lead, self.B, k)


@torch.no_grad()
def simulate_zl_gng(values: dict, design: GngDesign, generator: Optional[torch.Generator],
                    *, base, mapping, relax) -> ChoiceData:
    """B agents of the ZL network (ZL's own rule, one neuron) on ``design``; values {name: (B,)}.

    Draws, in this order: each agent's cue order (``design.start``), then per trial the outcome
    of a go and of a no-go with one uniform (the better outcome if u < p of that action), then
    the uniforms of the choices. The moves run in the compiled kernel (one call), which draws
    the firing step and the go/no-go from the rule, with the lapse where ``values`` has one (a
    uniform choice, fired where the likelihood's teacher-forced move fires it). Returns gng
    ChoiceData (1 go, 0 no-go; the realised outcome)."""
    B = next(iter(values.values())).shape[0]
    values = dict(values)
    values.setdefault("choice_noise", torch.full((B,), FIT_SPACE["choice_noise"].default,
                                                 dtype=torch.float64))
    params, noise_sd, lapse = zl_params_from_values(values, base, "zl")
    run = design.start(B, generator)
    cues = run.cues                                                    # (B, T)
    T = cues.shape[1]
    shape = choice_data_from_tensors(torch.zeros(B, T, dtype=torch.long), torch.zeros(B, T), 2,
                                     cues=cues, task="gng", n_cues=design.n_cues)
    why = fused_unsupported(params, shape, mapping, relax, (), "zl")
    if why is not None:
        raise ValueError(f"simulating ZL on go/no-go needs the compiled kernel, which cannot run "
                         f"here ({why})")
    correct, better, worse = (x[cues] for x in design.tables())
    u_out = torch.rand(B, T, generator=generator, dtype=torch.float64)
    p_go = torch.where(correct == 1, design.p_correct, 1.0 - design.p_correct)
    out_go = torch.where(u_out < p_go, better, worse)
    out_nogo = torch.where(u_out < 1.0 - p_go, better, worse)
    u = torch.rand(B, T, generator=generator, dtype=torch.float64)
    tp = params.as_tensors(B, torch.float64)
    us_int = tp.us_intensity.detach()[:, None]
    reading = mapping.gng
    go_all = torch.ones(B, T, dtype=torch.bool)
    us_if = reading.us_columns(reading.outcome_us(cues, out_go, go_all, us_int),
                               reading.outcome_us(cues, out_nogo, ~go_all, us_int))
    cs = trial_cs(params, cues, design.n_cues, mapping)
    res = fused_simulate(params, noise_sd, lapse, cs, us_if.contiguous(), u, aversive=False,
                         relax=relax, rule="zl", go_nogo=reading.silent_nogo,
                         trial_aversive=reading.aversive(cues))
    go = reading.is_go(res.choice)
    outcome = torch.where(go, out_go, out_nogo)
    return choice_data_from_tensors(go.long(), outcome, 2, cues=cues,
                                    subjects=[f"sim{i}" for i in range(B)], task="gng",
                                    n_cues=design.n_cues)


def reward_table(design, S: int) -> torch.Tensor:
    """(T, S, A) reward probability of each arm on each trial of a fixed design (a bandit, or a
    reversal schedule): the design's own table."""
    return design.probs(S)


#: Every model by name: the ZL network (two choice rules; ZL's rule with response times,
#: zltorch.fit.models.zl.rt_model) and the baselines of delta_rule.py and ddm/.
ALL_MODELS: dict[str, ChoiceModel] = {"zl": ZLModel("zl"), "zl_softmax": ZLModel("softmax"),
                                      "zl_rt": ZLTimeModel(), **MODELS, **RT_MODELS}


def model_names() -> tuple[str, ...]:
    return tuple(ALL_MODELS)


def model_list(spec: str, flag: str = "--models") -> list[str]:
    """The model names of a comma-separated ``spec`` (a command's --models), each of
    ALL_MODELS and named once; ValueError naming the flag, the bad name and the known ones."""
    names = [s.strip() for s in spec.split(",") if s.strip()]
    if not names:
        raise ValueError(f"{flag} {spec!r}: no model named; known: {', '.join(ALL_MODELS)}")
    for n in names:
        if n not in ALL_MODELS:
            raise ValueError(f"{flag}: unknown model {n!r}; known: {', '.join(ALL_MODELS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"{flag} {spec!r}: a model is named twice")
    return names


def get_any_model(name) -> ChoiceModel:
    """A model of ALL_MODELS by name (a ChoiceModel passes through); ValueError naming the
    known ones."""
    if isinstance(name, ChoiceModel):
        return name
    if name not in ALL_MODELS:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(ALL_MODELS)}")
    return ALL_MODELS[name]
