"""Drift-diffusion models of choice and response time as ChoiceModels (docs/fitting_rt.md), so
that the batched ML fit (zltorch.fit.inference.ml), the group EM (zltorch.fit.inference.em) and
recovery serve them as they serve rw:

* ``ddm`` (:class:`DDM`): boundary a, non-decision time t0, one drift per pair (v_AB, v_CD,
  v_EF), unbiased start w = 1/2 (hBayesDM's ``pstRT_ddm``: a, tau, d1, d2, d3);
* ``rlddm`` (:class:`RLDDM`): HDDMrl's parameterisation (Pedersen, Frank & Biele 2017; HDDM's
  ``HDDMrl`` and hBayesDM's ``pstRT_rlddm1``): drift v_t = v (Q_t(c, upper) - Q_t(c, lower))
  (Eq. D2), Q of the chosen option moved by alpha (feedback - Q) (Eq. D3), Q_0 = the data's
  ``q_init`` (HDDM's 0.5 when absent); a, t0, v, alpha;
* ``rlddm2`` (:class:`RLDDM2`): as rlddm with alpha_pos for a positive prediction error and
  alpha_neg otherwise (HDDMrl's ``dual=True``, Pedersen et al.'s model with two rates).

Each trial with an RT scores the joint density of its choice and RT, a mixture of the Wiener
first-passage density (zltorch.fit.models.ddm.wfpt, W1) and a contaminant, uniform over the RT range
[RT_FLOOR, rt_max] and the two responses, with weight p_outlier (Eq. D1; fixed at P_OUTLIER =
0.05 by default, or fitted with ``p_outlier="fit"``); a trial without an RT scores its choice
only, the same mixture of the boundary probability (W6) and 1/2. :meth:`trial_parts` splits each
trial's log-likelihood into the choice part log P(c) and the RT part log f(t | c).

The trial step (init_state, drift, update) is the ChoiceModel's, with ``drift`` in place of
``log_probs``; :meth:`drifts` runs it over the trials (the reference, autograd through the
loop), :mod:`zltorch.fit.models.ddm.fast` gives the fitters the same numbers faster.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping

import numpy as np
import torch

from ....studies.dimension import Dimension
from ...data.choices import ChoiceData, choice_data_from_tensors
from ..delta_rule import ChoiceModel
from .fast import rl_drift_derivatives, rt_grad_factory, trial_parts
from .sampler import sample_wiener

__all__ = ["RT_FLOOR", "P_OUTLIER", "DiffusionModel", "DDM", "RLDDM", "RLDDM2", "RT_MODELS"]

#: The lower bound of t0 (s): an RT at or below it is refused (no model can produce it).
RT_FLOOR = 0.05
#: The default fixed contaminant weight (the value of HDDM's documented examples).
P_OUTLIER = 0.05
#: The contaminant's RT range ends at the data's longest RT unless ``rt_window`` is given; the
#: simulators draw contaminant RTs up to this many seconds.
SIM_RT_MAX = 5.0

_COMMON = {
    "a": Dimension("a", 0.3, 10.0, True, default=1.5, sample_low=1.0, sample_high=2.5,
                   doc="boundary separation"),
    "t0": Dimension("t0", RT_FLOOR, 1.5, False, default=0.3, sample_low=0.15, sample_high=0.45,
                    doc="non-decision time (s)"),
}


class DiffusionModel(ChoiceModel):
    """Base class of the RT models (module docstring)."""

    tasks = ("pst",)
    base_dims: dict[str, Dimension] = {}

    def __init__(self, p_outlier: float | str = P_OUTLIER, rt_window: float | None = None):
        self.fit_outlier = p_outlier == "fit"
        if not self.fit_outlier and not 0.0 <= float(p_outlier) < 1.0:
            raise ValueError(f"p_outlier={p_outlier!r}: a weight in [0, 1) or 'fit'")
        self.p_outlier = None if self.fit_outlier else float(p_outlier)
        self.rt_window = rt_window
        self.dims = dict(self.base_dims)
        if self.fit_outlier:
            self.dims["p_outlier"] = Dimension("p_outlier", 0.0, 0.5, False, default=P_OUTLIER,
                                               sample_low=0.01, sample_high=0.1,
                                               doc="contaminant weight")

    # -- the trial step -------------------------------------------------------------------------
    def init_state(self, values, B, n_cues, n_responses, dtype, q0: float = 0.5):
        return ()

    def drift(self, state, values, cue_oh) -> torch.Tensor:
        raise NotImplementedError

    def update(self, state, values, cue_oh, act_oh, outcome, valid):
        return state

    # -- the likelihood -------------------------------------------------------------------------
    def check_data(self, data: ChoiceData) -> None:
        super().check_data(data)
        if data.rt is None:
            return
        low = data.has_rt & (data.rt <= RT_FLOOR)
        if bool(low.any()):
            s, t = (int(i) for i in torch.nonzero(low)[0])
            raise ValueError(f"subject {data.subjects[s]!r}, trial {int(data.trials[s, t])}: "
                             f"rt={float(data.rt[s, t]):g} s is at or below {RT_FLOOR} s, the "
                             f"lower bound of model {self.name!r}'s non-decision time t0 "
                             f"({int(low.sum())} such trial(s)); mark them NA to score their "
                             f"choice only")

    def rt_max(self, data: ChoiceData) -> float:
        """The end of the contaminant's RT range (s)."""
        if self.rt_window is not None:
            return float(self.rt_window)
        if data.rt is None or not bool(data.has_rt.any()):
            return SIM_RT_MAX
        return float(data.rt[data.has_rt].max())

    def log_contaminant(self, data: ChoiceData) -> float:
        """log of the contaminant's density per response and second (Eq. D1)."""
        return -math.log(2 * (self.rt_max(data) - RT_FLOOR))

    @staticmethod
    def grad_fn_factory(model, data, agent_subject, trial_mask=None):
        """The fast (ll, gradient, Hessian) of zltorch.fit.models.ddm.fast, used by fit_ml."""
        return rt_grad_factory(model, data, agent_subject, trial_mask)

    def drift_derivatives(self, nat: dict, cues, resp, fb, valid, q0, derivatives=True):
        """numpy (drift (N, T), D (N, T, P), D2 (N, T, P, P), names P): the drift and its
        derivatives in the drift's parameters (the fast path; D, D2 None without
        ``derivatives``)."""
        raise NotImplementedError

    def outlier_weight(self, v: dict) -> torch.Tensor:
        return v["p_outlier"] if self.fit_outlier else torch.full_like(v["a"], self.p_outlier)

    def drifts(self, v: dict, data: ChoiceData, agent_subject: torch.Tensor,
               dtype=torch.float64) -> torch.Tensor:
        """(B, T) drift of every trial (the trial step over the data; 0 on padding)."""
        A, C = data.n_responses, data.n_cues
        oc = torch.nn.functional.one_hot(data.cues[agent_subject], C).to(dtype)
        oa = torch.nn.functional.one_hot(data.responses[agent_subject], A).to(dtype)
        fb = data.outcomes[agent_subject].to(dtype)
        validf = data.mask[agent_subject].to(dtype)
        q0 = 0.5 if data.q_init is None else data.q_init
        state = self.init_state(v, agent_subject.shape[0], C, A, dtype, q0)
        cols = []
        for t in range(data.responses.shape[1]):
            cols.append(self.drift(state, v, oc[:, t]))
            state = self.update(state, v, oc[:, t], oa[:, t], fb[:, t], validf[:, t])
        return torch.stack(cols, dim=1) * validf

    def trial_parts(self, values: Mapping, data: ChoiceData, agent_subject=None,
                    dtype=torch.float64, drift: torch.Tensor | None = None):
        """(choice (B, T), rt (B, T)) log-likelihood parts: log P(c_t) and log f(t_t | c_t)
        (0 without an RT and on padding); their sum is :meth:`trial_logp` (Eq. D1)."""
        self.check_data(data)
        if agent_subject is None:
            agent_subject = torch.arange(data.n_subjects)
        agent_subject = torch.as_tensor(agent_subject, dtype=torch.long)
        v = self._values(values, agent_subject.shape[0], dtype)
        if drift is None:
            drift = self.drifts(v, data, agent_subject, dtype)
        has_rt = data.has_rt[agent_subject]
        rt = (torch.where(has_rt, data.rt[agent_subject], torch.ones_like(drift))
              if data.rt is not None else torch.ones_like(drift))
        x = [drift, v["a"][:, None], v["t0"][:, None], self.outlier_weight(v)[:, None]]
        choice, joint = trial_parts(x, rt, data.responses[agent_subject] == 1, has_rt,
                                    data.mask[agent_subject], self.log_contaminant(data))
        return choice, joint - choice

    def trial_logp(self, values: Mapping, data: ChoiceData, agent_subject=None,
                   dtype: torch.dtype = torch.float64) -> torch.Tensor:
        choice, rt = self.trial_parts(values, data, agent_subject, dtype)
        return choice + rt

    # -- simulation -----------------------------------------------------------------------------
    def simulate(self, values: Mapping, design, generator: torch.Generator | None = None,
                 dtype: torch.dtype = torch.float64) -> ChoiceData:
        """S agents on a PST design: choices, feedback and RTs (seconds); a trial is a
        contaminant with probability p_outlier (response 1/2 each, RT uniform on [RT_FLOOR,
        rt_window or SIM_RT_MAX])."""
        S, v, run = self._start_simulation(values, design, generator, dtype)
        A, C, T = design.n_responses, design.n_cues, design.n_trials
        mask = design.mask(S) if hasattr(design, "mask") else torch.ones(S, T, dtype=torch.bool)
        state = self.init_state(v, S, C, A, dtype, 0.5)
        resp = torch.zeros(S, T, dtype=torch.long)
        outc = torch.zeros(S, T, dtype=dtype)
        rts = torch.full((S, T), math.nan, dtype=torch.float64)
        p = self.outlier_weight(v)
        hi = SIM_RT_MAX if self.rt_window is None else float(self.rt_window)
        for t in range(T):
            oc = torch.nn.functional.one_hot(run.cues[:, t], C).to(dtype)
            upper, rt = sample_wiener(self.drift(state, v, oc), v["a"], v["t0"], generator)
            junk = torch.rand(S, generator=generator, dtype=dtype) < p
            j_up = torch.rand(S, generator=generator, dtype=dtype) < 0.5
            j_rt = RT_FLOOR + (hi - RT_FLOOR) * torch.rand(S, generator=generator, dtype=dtype)
            a = torch.where(junk, j_up, upper).long()
            o = run.outcome(t, a).to(dtype)
            state = self.update(state, v, oc, torch.nn.functional.one_hot(a, A).to(dtype), o,
                                mask[:, t].to(dtype))
            resp[:, t], outc[:, t], rts[:, t] = a, o, torch.where(junk, j_rt, rt)
        rts[~mask] = math.nan
        data = choice_data_from_tensors(resp * mask, outc * mask, A, cues=run.cues * mask,
                                        mask=mask, subjects=[f"sim{i}" for i in range(S)],
                                        task=design.task, n_cues=C)
        return dataclasses.replace(data, rt=rts.to(torch.float64), q_init=0.5)


class DDM(DiffusionModel):
    """The DDM without learning: one drift per pair (module docstring)."""

    name = "ddm"
    base_dims = {**_COMMON, **{
        f"v_{pair}": Dimension(f"v_{pair}", -10.0, 10.0, False, default=0.5, sample_low=-0.5,
                               sample_high=2.0, doc=f"drift of pair {pair}")
        for pair in ("AB", "CD", "EF")}}

    def drift(self, state, values, cue_oh):
        v = torch.stack([values["v_AB"], values["v_CD"], values["v_EF"]], dim=-1)
        return (v * cue_oh).sum(-1)

    def drifts(self, v, data, agent_subject, dtype=torch.float64):
        table = torch.stack([v["v_AB"], v["v_CD"], v["v_EF"]], dim=-1)   # no state: one gather
        return table.gather(1, data.cues[agent_subject]) * data.mask[agent_subject].to(dtype)

    def drift_derivatives(self, nat, cues, resp, fb, valid, q0, derivatives=True):
        names = ["v_AB", "v_CD", "v_EF"]
        table = np.stack([nat[n] for n in names], 1)
        D = np.eye(3)[cues] * valid[..., None]
        return (np.take_along_axis(table, cues, 1) * valid, D, np.zeros(D.shape + (3,)),
                names)


class RLDDM(DiffusionModel):
    """The RL-DDM with one learning rate (module docstring; Eqs. D2, D3)."""

    name = "rlddm"
    base_dims = {**_COMMON,
                 "v": Dimension("v", -20.0, 50.0, False, default=3.0, sample_low=1.0,
                                sample_high=8.0, doc="drift scaling of Q_upper - Q_lower"),
                 "alpha": Dimension("alpha", 0.0, 1.0, False, default=0.2, sample_low=0.05,
                                    sample_high=0.6, doc="learning rate")}

    def init_state(self, values, B, n_cues, n_responses, dtype, q0=0.5):
        return (torch.full((B, n_cues, n_responses), float(q0), dtype=dtype),)

    def drift(self, state, values, cue_oh):
        q = (state[0] * cue_oh[..., None]).sum(-2)             # (B, 2) the pair's values
        return values["v"] * (q[:, 1] - q[:, 0])                # Eq. D2

    def _rate(self, values, pe):
        return values["alpha"]

    rate_names = ("alpha",)

    def drift_derivatives(self, nat, cues, resp, fb, valid, q0, derivatives=True):
        rates = np.stack([nat[n] for n in self.rate_names], 1)
        drift, D, D2 = rl_drift_derivatives(nat["v"], rates, cues, resp, fb, valid, q0,
                                            derivatives)
        return drift, D, D2, ["v", *self.rate_names]

    def update(self, state, values, cue_oh, act_oh, outcome, valid):
        (Q,) = state
        q_chosen = ((Q * cue_oh[..., None]).sum(-2) * act_oh).sum(-1)
        pe = outcome - q_chosen
        step = self._rate(values, pe) * pe * valid              # Eq. D3
        return (Q + step[:, None, None] * cue_oh[:, :, None] * act_oh[:, None, :],)


class RLDDM2(RLDDM):
    """The RL-DDM with alpha_pos (prediction error > 0) and alpha_neg (otherwise)."""

    name = "rlddm2"
    base_dims = {**_COMMON, "v": RLDDM.base_dims["v"],
                 "alpha_pos": Dimension("alpha_pos", 0.0, 1.0, False, default=0.2,
                                        sample_low=0.05, sample_high=0.6,
                                        doc="learning rate after a positive prediction error"),
                 "alpha_neg": Dimension("alpha_neg", 0.0, 1.0, False, default=0.2,
                                        sample_low=0.05, sample_high=0.6,
                                        doc="learning rate after a negative prediction error")}

    rate_names = ("alpha_pos", "alpha_neg")

    def _rate(self, values, pe):
        return torch.where(pe > 0, values["alpha_pos"], values["alpha_neg"])


#: The RT models by name (fixed p_outlier = P_OUTLIER).
RT_MODELS: dict[str, DiffusionModel] = {m.name: m for m in (DDM(), RLDDM(), RLDDM2())}
