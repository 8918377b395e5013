"""The ZL network on the orthogonalised go/no-go task: an extension of the paper (docs/model.md,
"Go/no-go: one network, two US types").

The paper's network has one US type per task (aversive in the obstacle study). Go/no-go has
rewards and losses, and which one a cue can bring is the point of the task. The reading made here:

* **one response neuron, the go**; ZL's own choice rule (zltorch.fit.models.zl.rule) with no forced
  response, so that *not firing in the CS window is the no-go* (probability S_{L+1});
* **one CS per cue** (four) and the context CX, as in any task with cues;
* **the US is |outcome|** (a reward and a loss are each a US of intensity 1; 0 is no US);
* **Eq. 9's US mode per cue**: appetitive on the trials of a win cue (go-to-win, no-go-to-win),
  aversive on those of an avoid cue (go-to-avoid, no-go-to-avoid), from the cue's outcome set in
  the task's design (:data:`AVERSIVE_CUES`). So a withheld reward weakens the response that
  missed it and an avoided loss strengthens the one that avoided it, as the paper's two modes do;
* a no-go's outcome comes when a response at the last CS step would have had its outcome.

Learning is through the response trace T_R (Eq. 9's Q T_R): a no-go trial changes W only by the
decay Ψ, so the network learns a no-go by weakening the go that was punished or unrewarded, and
its prediction neuron (Eqs. 4-7) learns from every trial.

This module holds the task's view of the data (choices, US, US mode); the likelihood runs in
zltorch.fit.models.zl.likelihood / zltorch.fit.models.zl.fused, the simulator is
zltorch.fit.models.zl.model.simulate_zl_gng.
"""

from __future__ import annotations

import torch

from ...data.choices import ChoiceData
from ...data.designs import GngDesign

__all__ = ["AVERSIVE_CUES", "is_gng", "network_choices", "trial_aversive", "us_magnitude"]

#: Cues (0-based, hBayesDM's order) whose trials run Eq. 9 in the aversive mode: those whose
#: design outcomes are losses (GngDesign.OUTCOMES (better, worse): (0, -1)).
AVERSIVE_CUES = tuple(i for i, (_, worse) in enumerate(GngDesign.OUTCOMES) if worse < 0)


def is_gng(data: ChoiceData) -> bool:
    return data.task == "gng"


def network_choices(responses: torch.Tensor) -> torch.Tensor:
    """Data responses (1 go, 0 no-go) -> the network's choice: 0 (its one neuron fires) or -1."""
    return torch.where(responses == 1, 0, -1).to(torch.long)


def trial_aversive(cues: torch.Tensor) -> torch.Tensor:
    """(..., T) bool: the US mode of each trial from its cue."""
    return torch.isin(cues, torch.tensor(AVERSIVE_CUES))


def us_magnitude(outcomes: torch.Tensor, us_intensity: torch.Tensor) -> torch.Tensor:
    """The US of an outcome: a reward and a loss are each a US of intensity |outcome|."""
    return us_intensity * outcomes.abs()
