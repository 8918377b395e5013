"""ZLNetwork: the thin ``nn.Module`` shell of the ZL network (Gutnisky & Zanutto 2004, §3, Fig. 1).

It holds the parameters and the US mode and passes an explicit :class:`~zltorch.network.ZLState`
in and out: one time step is :func:`zltorch.network.zl_step`, one move
:func:`zltorch.network_move.run_move`.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from .network import (
    StepRandom,
    ZLOutput,
    ZLState,
    check_finite,
    draw_step_random,
    initial_state,
    zl_step,
)
from .network_move import run_move
from .params import TensorParams, ZLParams

US_MODES = ("aversive", "appetitive")


class ZLNetwork(nn.Module):
    """The ZL operant-conditioning network (paper §3, Fig. 1) for B agents at once.

    >>> net = ZLNetwork(n_cs=4, n_responses=3)              # Table 3, aversive US
    >>> state = net.initial_state(8)                        # 8 naive agents
    >>> out, state = net.step(torch.zeros(8, 4), torch.zeros(8), state)
    >>> out.p.shape, out.y.shape, state.w.shape
    (torch.Size([8]), torch.Size([8, 3]), torch.Size([8, 3, 6]))

    ``params`` may hold per-agent tensors (shape (B,)): the agents then run different parameter
    sets side by side.  The module keeps no state of its own: pass the state in and out.
    """

    def __init__(self, n_cs: int, n_responses: int, params: ZLParams = ZLParams(),
                 us: str = "aversive", dtype: torch.dtype = torch.float32):
        super().__init__()
        if not isinstance(n_cs, int) or n_cs < 1:
            raise ValueError(f"n_cs: {n_cs!r}; expected an int >= 1")
        if not isinstance(n_responses, int) or n_responses < 1:
            raise ValueError(f"n_responses: {n_responses!r}; expected an int >= 1")
        if us not in US_MODES:
            raise ValueError(f"us: {us!r}; expected one of {US_MODES}")
        if not isinstance(params, ZLParams):
            raise ValueError(f"params: {type(params).__name__}; expected a ZLParams")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype: {dtype}; expected torch.float32 or torch.float64")
        self.n_cs = n_cs
        self.n_responses = n_responses
        self.params = params
        self.us_mode = us
        self.dtype = dtype

    @property
    def aversive(self) -> bool:
        return self.us_mode == "aversive"

    def extra_repr(self) -> str:
        return f"n_cs={self.n_cs}, n_responses={self.n_responses}, us={self.us_mode!r}"

    def initial_state(self, batch: int, generator: Optional[torch.Generator] = None) -> ZLState:
        """Naive agents (traces 0, VX 0, W = w_init)."""
        if not isinstance(batch, int) or batch < 1:
            raise ValueError(f"batch: {batch!r}; expected an int >= 1")
        return initial_state(batch, self.n_cs, self.n_responses, self.params, generator, self.dtype)

    def tensor_params(self, batch: int) -> TensorParams:
        return self.params.as_tensors(batch, self.dtype)

    def step(self, cs: torch.Tensor, us: torch.Tensor, state: Optional[ZLState] = None,
             generator: Optional[torch.Generator] = None, *, noise_level=0.0,
             can_respond: Optional[torch.Tensor] = None, override: Optional[torch.Tensor] = None,
             force: Optional[torch.Tensor] = None,
             rand: Optional[StepRandom] = None) -> tuple[ZLOutput, ZLState]:
        """Advance B agents by one time step of Eqs. 1-9 (see :func:`zl_step`).

        ``cs`` (B, n_cs), ``us`` (B,); ``state=None`` starts from naive agents.  The random numbers
        (noise, the asynchronously updated neuron) come from ``generator`` unless ``rand`` gives
        them."""
        if cs.dim() != 2 or cs.shape[1] != self.n_cs:
            raise ValueError(f"cs has shape {tuple(cs.shape)}; expected (B, {self.n_cs})")
        B = cs.shape[0]
        check_finite("cs", cs, "CS intensities")
        check_finite("us", torch.as_tensor(us), "US intensities")
        if state is None:
            state = self.initial_state(B)
        else:
            state.check(B, self.n_cs, self.n_responses)
        if rand is None:
            rand = draw_step_random(B, self.n_responses, self.params.noise_dist, generator,
                                    self.dtype)
        tp = self.tensor_params(B)
        return zl_step(tp, self.aversive, cs, us, state, rand, noise_level,
                       can_respond, override, force)

    forward = step

    def run_move(self, state: ZLState, cs: torch.Tensor, us_if: torch.Tensor, **kwargs):
        """One 60-step move of Table 2 for B agents; see :func:`zltorch.network_move.run_move`."""
        return run_move(self.params, state, cs, us_if, aversive=self.aversive, **kwargs)
