"""Choice models with one declaration each: parameters, likelihood and simulator from the same
trial step (docs/group_fitting.md).

A :class:`ChoiceModel` declares ``name``, ``dims`` (``{name: Dimension}``, each parameter once:
bounds, scale, default and the box that recovery draws true values from; the unconstrained
fitting coordinate θ is :meth:`Dimension.to_natural` / :meth:`Dimension.to_theta`, a scaled
sigmoid on the fitting scale) and ``tasks`` (the task formats it applies to), and implements the
trial step as three methods on per-agent state:

* ``init_state(values, B, n_cues, n_responses, dtype)`` -> state (a tuple of tensors);
* ``log_probs(state, values, cue_onehot (B, C)) -> (B, A)`` log-probability of each response;
* ``update(state, values, cue_onehot, action_onehot (B, A), outcome (B,), valid (B,))`` -> the
  next state (out of place, so autograd sees it; ``valid`` False leaves the state as it is).

From them the base class gives :meth:`ChoiceModel.trial_logp` (B, T), differentiable in the
values, and :meth:`ChoiceModel.simulate` on a design of :mod:`zltorch.fit.data.designs`; both are
vectorised over agents (one agent = one subject x start, or one simulated subject) with only the
trial loop in Python. Any other model (the ZL network) plugs in by subclassing and overriding
``trial_logp`` and ``simulate`` directly.

Models (sources and equations in docs/group_fitting.md):

* ``rw`` (:class:`RW`): Rescorla-Wagner + softmax, Q per (cue, response), alpha, beta; the same
  numbers as zltorch 0.1's ``rw_loglik`` (hBayesDM bandit2arm_delta). Applies to
  every task: on gng it is a per-cue Q-learner over go / no-go with no bias terms (a baseline for
  gng).
* ``rw2`` (:class:`RW2`): RW with a learning rate for wins (outcome > 0) and one for the rest
  (alpha_win, alpha_loss, beta), as hBayesDM's prl_rp (Arew / Apun; den Ouden et al. 2013).
* ``gng`` (:class:`GNG`): Guitart-Masip et al. 2012 as hBayesDM's gng_m4 (Cavanagh et al. 2013):
  xi, ep, b, pi, rhoRew, rhoPun; gng task only.
"""

from __future__ import annotations

import math
from typing import Mapping

import torch

from zltorch.params import from_scale
from zltorch.studies.search_space import Dimension

from ..data.choices import ChoiceData, choice_data_from_tensors

__all__ = ["ChoiceModel", "RW", "RW2", "GNG", "MODELS", "get_model"]


class ChoiceModel:
    """Base class: a declared parameter space and a trial step (module docstring)."""

    name: str = ""
    dims: dict[str, Dimension] = {}
    tasks: tuple[str, ...] = ("bandit", "reversal", "gng", "pst")

    # -- parameters -----------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.dims)

    @property
    def k(self) -> int:
        return len(self.dims)

    def theta_to_values(self, theta: torch.Tensor) -> dict[str, torch.Tensor]:
        """(..., k) unconstrained θ -> {name: (...) natural value}."""
        return {n: d.to_natural(theta[..., i]) for i, (n, d) in enumerate(self.dims.items())}

    def values_to_theta(self, values: Mapping, dtype=torch.float64) -> torch.Tensor:
        """{name: (...) value} -> (..., k) θ (values clamped just inside the bounds)."""
        return torch.stack([d.to_theta(torch.as_tensor(values[n], dtype=dtype)).to(dtype)
                            for n, d in self.dims.items()], dim=-1)

    def fitting_scale(self, values: Mapping) -> dict[str, torch.Tensor]:
        """Each value on its fitting scale (log for log-scaled parameters): for correlations."""
        return {n: d.fitting_scale(values[n]) for n, d in self.dims.items()}

    def sample_values(self, n: int, generator: torch.Generator | None = None,
                      dtype=torch.float64) -> dict[str, torch.Tensor]:
        """n values per parameter, uniform on the fitting scale in [sample_low, sample_high]."""
        out = {}
        for name, d in self.dims.items():
            lo, hi = d.fitting_scale(d.sample_low), d.fitting_scale(d.sample_high)
            u = torch.rand(n, generator=generator, dtype=dtype)
            z = lo + (hi - lo) * u
            out[name] = from_scale(d.scale, z)   # log, log(1 - value) or linear
        return out

    def defaults(self) -> dict[str, float]:
        return {n: d.default for n, d in self.dims.items()}

    def check_data(self, data: ChoiceData) -> None:
        if data.task not in self.tasks:
            raise ValueError(f"model {self.name!r} applies to tasks {self.tasks}, not to "
                             f"{data.task!r} data")

    # -- the trial step (implemented by subclasses) ---------------------------------------------
    def init_state(self, values, B: int, n_cues: int, n_responses: int, dtype):
        raise NotImplementedError

    def log_probs(self, state, values, cue_oh: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def update(self, state, values, cue_oh, act_oh, outcome, valid):
        raise NotImplementedError

    # -- generic likelihood and simulator -------------------------------------------------------
    def _values(self, values: Mapping, B: int, dtype) -> dict[str, torch.Tensor]:
        missing = set(self.names) - set(values)
        if missing:
            raise ValueError(f"model {self.name!r}: no value for {sorted(missing)}")
        return {n: torch.as_tensor(values[n], dtype=dtype).expand(B) for n in self.names}

    def trial_logp(self, values: Mapping, data: ChoiceData,
                   agent_subject: torch.Tensor | None = None,
                   dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """(B, T) log-probability of each observed response (0 on padding), differentiable in
        ``values`` ({name: (B,) tensor or float}); agent b plays subject ``agent_subject[b]``
        (default: agent b = subject b)."""
        self.check_data(data)
        if agent_subject is None:
            agent_subject = torch.arange(data.n_subjects)
        agent_subject = torch.as_tensor(agent_subject, dtype=torch.long)
        B = agent_subject.shape[0]
        v = self._values(values, B, dtype)
        A, C = data.n_responses, data.n_cues
        oa = torch.nn.functional.one_hot(data.responses[agent_subject], A).to(dtype)  # (B, T, A)
        oc = torch.nn.functional.one_hot(data.cues[agent_subject], C).to(dtype)  # (B, T, C)
        out_t = data.outcomes[agent_subject].to(dtype)
        valid = data.mask[agent_subject]
        validf = valid.to(dtype)
        state = self.init_state(v, B, C, A, dtype)
        cols = []
        for t in range(data.responses.shape[1]):
            logp = self.log_probs(state, v, oc[:, t])
            cols.append((logp * oa[:, t]).sum(-1) * validf[:, t])
            state = self.update(state, v, oc[:, t], oa[:, t], out_t[:, t], validf[:, t])
        return torch.stack(cols, dim=1)

    def loglik(self, values: Mapping, data: ChoiceData, agent_subject=None,
               trial_mask: torch.Tensor | None = None, dtype=torch.float64) -> torch.Tensor:
        """(B,) summed log-likelihood over the real trials (and ``trial_mask`` (S, T), if given,
        indexed by subject): the state runs through every trial."""
        if agent_subject is None:
            agent_subject = torch.arange(data.n_subjects)
        agent_subject = torch.as_tensor(agent_subject, dtype=torch.long)
        lp = self.trial_logp(values, data, agent_subject, dtype=dtype)
        if trial_mask is not None:
            lp = lp * trial_mask[agent_subject].to(dtype)
        return lp.sum(dim=1)

    def _start_simulation(self, values: Mapping, design, generator, dtype) -> tuple:
        """(S, values as (S,) tensors, the design's run) of a simulation of ``design``; ValueError
        for a design of a task the model does not apply to."""
        if design.task not in self.tasks:
            raise ValueError(f"model {self.name!r} applies to tasks {self.tasks}, "
                             f"not {design.task!r}")
        S = int(torch.as_tensor(next(iter(values.values()))).reshape(-1).shape[0])
        return S, self._values(values, S, dtype), design.start(S, generator)

    def simulate(self, values: Mapping, design, generator: torch.Generator | None = None,
                 dtype: torch.dtype = torch.float64) -> ChoiceData:
        """Simulate S = len(values[...]) agents on ``design`` (zltorch.fit.data.designs); ChoiceData
        of the design's task with trials numbered 0..T-1."""
        S, v, run = self._start_simulation(values, design, generator, dtype)
        A, C, T = design.n_responses, design.n_cues, design.n_trials
        state = self.init_state(v, S, C, A, dtype)
        resp = torch.zeros(S, T, dtype=torch.long)
        outc = torch.zeros(S, T, dtype=dtype)
        ones = torch.ones(S, dtype=dtype)
        for t in range(T):
            oc = torch.nn.functional.one_hot(run.cues[:, t], C).to(dtype)
            probs = torch.exp(self.log_probs(state, v, oc))
            u = torch.rand(S, 1, generator=generator, dtype=dtype)
            a = (u > probs.cumsum(dim=-1)).sum(dim=-1).clamp(max=A - 1)  # inverse CDF
            o = run.outcome(t, a).to(dtype)
            oa = torch.nn.functional.one_hot(a, A).to(dtype)
            state = self.update(state, v, oc, oa, o, ones)
            resp[:, t], outc[:, t] = a, o
        return choice_data_from_tensors(resp, outc, A, cues=run.cues,
                                        subjects=[f"sim{i}" for i in range(S)],
                                        task=design.task, n_cues=C)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(d.describe() for d in self.dims.values())})"


def _cue_values(Q: torch.Tensor, cue_oh: torch.Tensor) -> torch.Tensor:
    """(B, C, A) values, (B, C) one-hot cue -> (B, A) values of the cue shown."""
    return (Q * cue_oh[..., None]).sum(dim=-2)


class RW(ChoiceModel):
    """Rescorla-Wagner + softmax (docs/group_fitting.md, Eqs. RW1-RW2; hBayesDM bandit2arm_delta).

    P(a_t = j) = softmax_j(beta Q_t(c_t, .)); Q_{t+1}(c_t, a_t) = Q_t + alpha (o_t - Q_t(c_t, a_t)),
    Q_0 = 0. The same numbers as zltorch 0.1's rw_loglik."""

    name = "rw"
    dims = {
        "alpha": Dimension("alpha", 0.0, 1.0, False, default=0.3, sample_low=0.1,
                           sample_high=0.9, doc="learning rate"),
        "beta": Dimension("beta", 1e-3, 100.0, True, default=2.0, sample_low=0.5,
                          sample_high=10.0, doc="inverse temperature of the softmax"),
    }

    @staticmethod
    def grad_fn_factory(model, data, agent_subject, trial_mask=None):
        """The closed-form derivatives (zltorch.fit.models.closed_form) used by fit_ml."""
        from .closed_form import fast_grad_factory
        return fast_grad_factory(model, data, agent_subject, trial_mask)

    def init_state(self, values, B, n_cues, n_responses, dtype):
        return (torch.zeros(B, n_cues, n_responses, dtype=dtype),)

    def log_probs(self, state, values, cue_oh):
        return torch.log_softmax(values["beta"][:, None] * _cue_values(state[0], cue_oh), dim=-1)

    def _rate(self, values, outcome):
        return values["alpha"]

    def update(self, state, values, cue_oh, act_oh, outcome, valid):
        (Q,) = state
        q_chosen = (_cue_values(Q, cue_oh) * act_oh).sum(-1)  # (B,)
        step = self._rate(values, outcome) * (outcome - q_chosen) * valid
        return (Q + step[:, None, None] * cue_oh[:, :, None] * act_oh[:, None, :],)


class RW2(RW):
    """RW with separate learning rates: alpha_win when o_t > 0, alpha_loss otherwise (hBayesDM
    prl_rp: ``if (outcome > 0) ev += Arew * PE; else ev += Apun * PE``)."""

    name = "rw2"
    dims = {
        "alpha_win": Dimension("alpha_win", 0.0, 1.0, False, default=0.3, sample_low=0.1,
                               sample_high=0.9, doc="learning rate after a win (outcome > 0)"),
        "alpha_loss": Dimension("alpha_loss", 0.0, 1.0, False, default=0.3, sample_low=0.1,
                                sample_high=0.9, doc="learning rate after a loss (outcome <= 0)"),
        "beta": RW.dims["beta"],
    }

    def _rate(self, values, outcome):
        return torch.where(outcome > 0, values["alpha_win"], values["alpha_loss"])


class GNG(ChoiceModel):
    """Guitart-Masip et al. 2012 go/no-go model, as hBayesDM's ``gng_m4`` (Cavanagh et al. 2013,
    "RW(rew/pun) + noise + bias + pi"; hBayesDM commons/stan_files/gng_m4.stan). Per cue c, with
    Q_go, Q_nogo, V (all 0 at the start):

        W_go = Q_go(c) + b + pi V(c),   W_nogo = Q_nogo(c)
        P(go) = (1 - xi) sigmoid(W_go - W_nogo) + xi / 2
        r = rhoRew o if o >= 0 else rhoPun o
        V(c) += ep (r - V(c));   Q_a(c) += ep (r - Q_a(c)) for the action a taken.

    Response 1 is go, 0 no-go (keyPressed). hBayesDM's priors are not used; its transforms are
    replaced by the Dimension bounds below (xi, ep in (0, 1); b, pi in (-10, 10) linear;
    rhoRew, rhoPun in (0.01, 100) log)."""

    name = "gng"
    tasks = ("gng",)
    dims = {
        "xi": Dimension("xi", 0.0, 1.0, False, default=0.1, sample_low=0.02, sample_high=0.3,
                        doc="irreducible noise (lapse)"),
        "ep": Dimension("ep", 0.0, 1.0, False, default=0.2, sample_low=0.05, sample_high=0.5,
                        doc="learning rate"),
        "b": Dimension("b", -10.0, 10.0, False, default=0.0, sample_low=-1.0, sample_high=1.5,
                       doc="go bias"),
        "pi": Dimension("pi", -10.0, 10.0, False, default=0.0, sample_low=-0.5, sample_high=1.5,
                        doc="Pavlovian bias"),
        "rhoRew": Dimension("rhoRew", 0.01, 100.0, True, default=5.0, sample_low=2.0,
                            sample_high=15.0, doc="reward sensitivity"),
        "rhoPun": Dimension("rhoPun", 0.01, 100.0, True, default=5.0, sample_low=2.0,
                            sample_high=15.0, doc="punishment sensitivity"),
    }

    @staticmethod
    def grad_fn_factory(model, data, agent_subject, trial_mask=None):
        """The closed-form derivatives (zltorch.fit.models.closed_form) used by fit_ml."""
        from .closed_form import gng_grad_factory
        return gng_grad_factory(model, data, agent_subject, trial_mask)

    def check_data(self, data):
        super().check_data(data)
        if data.n_responses != 2:
            raise ValueError(f"model 'gng' needs 2 responses (no-go, go); data have "
                             f"{data.n_responses}")

    def init_state(self, values, B, n_cues, n_responses, dtype):
        z = torch.zeros(B, n_cues, dtype=dtype)
        return (z, z.clone(), z.clone())  # Q_go, Q_nogo, V

    def log_probs(self, state, values, cue_oh):
        qg, qng, sv = ((x * cue_oh).sum(-1) for x in state)
        w = qg + values["b"] + values["pi"] * sv - qng
        xi = values["xi"]
        log_go = torch.log((1 - xi) * torch.sigmoid(w) + xi / 2)
        log_nogo = torch.log((1 - xi) * torch.sigmoid(-w) + xi / 2)
        return torch.stack([log_nogo, log_go], dim=-1)

    def update(self, state, values, cue_oh, act_oh, outcome, valid):
        qg, qng, sv = state
        rho = torch.where(outcome >= 0, values["rhoRew"], values["rhoPun"])
        r = rho * outcome
        ep = values["ep"] * valid
        go = act_oh[:, 1]

        def move(x, gate):
            xc = (x * cue_oh).sum(-1)
            return x + (ep * gate * (r - xc))[:, None] * cue_oh

        return move(qg, go), move(qng, 1 - go), move(sv, torch.ones_like(go))


#: The models by name.
MODELS: dict[str, ChoiceModel] = {m.name: m for m in (RW(), RW2(), GNG())}


def get_model(name: str | ChoiceModel) -> ChoiceModel:
    if isinstance(name, ChoiceModel):
        return name
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"model {name!r} is unknown; known: {sorted(MODELS)}") from None


assert all(math.isfinite(d.low) for m in MODELS.values() for d in m.dims.values())
