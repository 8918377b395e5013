"""Readings of the ZL network on the orthogonalised go/no-go task (issue 23; docs/model.md,
"Go/no-go: the readings compared").

The go/no-go extension (zltorch.fit.models.zl.gng) makes three choices the paper does not: a
no-go is the response neuron *not firing*, every outcome is a US of intensity |outcome| with Eq. 9's
mode set by the cue, and a no-go's outcome arrives when a response at the last CS step would have
had it. :class:`GngReading` names each choice as an option, so the likelihood (both paths), the
kernel's inputs and the simulator read the task through one object:

* ``nogo``: ``"silence"`` (the extension: one neuron, not firing in the CS window is the no-go,
  probability S_{L+1}) or ``"neuron"`` (two response neurons, no-go and go, competing as the
  arena's three do: Eq. 8's largest crossing fires, and R18's forced random response where none
  has by the end of the window; §3.3 "At any instant, only one response can be executed");
* ``us``: ``"magnitude"`` (the extension: a reward and a loss are each a US of intensity 1, the
  mode aversive on the avoid cues) or ``"relief"`` (on an avoid cue the avoided loss is the
  appetitive US and the loss is no US; every trial appetitive: the outcome measured from the
  worst outcome of its cue, so the network meets one US type, as in each task of the paper);
* ``nogo_outcome``: ``"us"`` (the extension: a no-go's outcome is a US like a go's) or
  ``"none"`` (a no-go's outcome is no US: nothing was executed, so no response-outcome pairing
  exists for Eq. 9 and the prediction neuron sees no US either).

Each option changes only the network's inputs (the choices, the US of each trial and of each
response, Eq. 9's mode per trial) and the number of response neurons; the compiled kernel takes
all of them as inputs, so every reading runs on the kernel and on the torch reference alike
(tests/test_gng_readings.py checks the two against each other per option).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ...data.designs import GngDesign
from .gng import network_choices, trial_aversive, us_magnitude

__all__ = ["GngReading", "NOGO", "US", "NOGO_OUTCOME", "cue_worst_outcome", "w_init_mask"]

NOGO = ("silence", "neuron")
US = ("magnitude", "relief")
NOGO_OUTCOME = ("us", "none")


def cue_worst_outcome(cues: torch.Tensor) -> torch.Tensor:
    """(...) the worse outcome of each trial's cue in the design (GngDesign.OUTCOMES): 0 on a
    win cue, -1 on an avoid cue."""
    worse = torch.tensor([w for _, w in GngDesign.OUTCOMES], dtype=torch.float64)
    return worse[cues]


def w_init_mask(n_r: int, n_cs: int, gng: bool) -> torch.Tensor:
    """(n_r, 2 + n_cs) float64: where the initial weight ``w_init`` (reading R12) is placed in
    W(0). Any other task: every weight (zltorch.network.initial_state). Go/no-go (every reading):
    the go neuron's (the last: the only one, or neuron 1 beside the no-go's 0) weights on its CS
    inputs, the four cues and CX, and nothing else: a fitted w_init is then a go bias, the
    network's counterpart of gng's b (Guitart-Masip et al. 2012), which learning changes per
    cue through Eq. 9 and Ψ decays; the no-go neuron and the P and T_US inputs start at 0."""
    mask = torch.ones(n_r, 2 + n_cs, dtype=torch.float64)
    if gng:
        mask.zero_()
        mask[-1, 2:] = 1.0
    return mask


@dataclass(frozen=True)
class GngReading:
    """How go/no-go trials become ZL moves (module docstring). The default is the extension
    of docs/model.md as first built."""

    nogo: str = "silence"
    us: str = "magnitude"
    nogo_outcome: str = "us"

    def __post_init__(self):
        for name, allowed in (("nogo", NOGO), ("us", US), ("nogo_outcome", NOGO_OUTCOME)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"GngReading.{name}: {getattr(self, name)!r}; expected one of "
                                 f"{allowed}")

    @property
    def silent_nogo(self) -> bool:
        """One response neuron whose not firing is the no-go (the kernel's ``go_nogo``)."""
        return self.nogo == "silence"

    @property
    def n_neurons(self) -> int:
        return 1 if self.silent_nogo else 2

    def choices(self, responses: torch.Tensor) -> torch.Tensor:
        """Data responses (1 go, 0 no-go) -> the network's choice: silence, 0 (its neuron
        fires) or -1; neuron, the response itself (0 the no-go neuron, 1 the go neuron)."""
        if self.silent_nogo:
            return network_choices(responses)
        return responses.to(torch.long)

    def is_go(self, choice: torch.Tensor) -> torch.Tensor:
        """The network's choice (as :meth:`choices` gives it) -> bool go."""
        return choice >= 0 if self.silent_nogo else choice == 1

    def aversive(self, cues: torch.Tensor) -> torch.Tensor:
        """(...) bool: Eq. 9's US mode of each trial (magnitude: the avoid cues aversive;
        relief: every trial appetitive)."""
        if self.us == "relief":
            return torch.zeros(cues.shape, dtype=torch.bool)
        return trial_aversive(cues)

    def outcome_us(self, cues: torch.Tensor, outcomes: torch.Tensor, go: torch.Tensor,
                   us_intensity: torch.Tensor) -> torch.Tensor:
        """(...) the US intensity of an outcome on a trial of ``cues`` whose action was ``go``
        (bool): magnitude, us_intensity * |outcome|; relief, us_intensity * (outcome - the cue's
        worse outcome); 0 for a no-go with nogo_outcome "none"."""
        if self.us == "relief":
            us = us_intensity * (outcomes - cue_worst_outcome(cues).to(outcomes.dtype))
        else:
            us = us_magnitude(outcomes, us_intensity)
        if self.nogo_outcome == "none":
            us = torch.where(go, us, torch.zeros((), dtype=us.dtype))
        return us

    def trial_us(self, cues, outcomes, responses, us_intensity) -> torch.Tensor:
        """The US of each observed trial (the subject's own outcome, teacher forcing)."""
        return self.outcome_us(cues, outcomes, responses == 1, us_intensity)

    def us_columns(self, us_go: torch.Tensor, us_nogo: torch.Tensor) -> torch.Tensor:
        """(..., 2) the kernel's ``us_if`` columns from the US of a go and of a no-go: silence,
        (the go neuron, not firing); neuron, (the no-go neuron, the go neuron)."""
        cols = (us_go, us_nogo) if self.silent_nogo else (us_nogo, us_go)
        return torch.stack(cols, dim=-1)
