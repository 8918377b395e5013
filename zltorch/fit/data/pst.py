"""The probabilistic selection task (Frank, Seeberger & O'Reilly 2004; the training phase) as a
design of :mod:`zltorch.fit.data.designs`: three pairs AB, CD, EF (cues 0, 1, 2) whose better option
(response 1, the upper boundary of a diffusion) is rewarded with probability 0.8, 0.7, 0.6 and
the other with 0.2, 0.3, 0.4; feedback 1 (reward) or 0.

``PSTDesign(trials_per_pair=40)`` shows each pair ``trials_per_pair`` times in a random order per
agent; ``PSTDesign.from_data(data)`` replays the pair sequences and trial counts of real
subjects (agent s plays subject s mod S), the design of recovery "at the data's trial counts".
``mask(S)`` says which trials an agent has; ``start(S, g)`` is the :class:`DesignRun` of the
other designs (cues, ``outcome(t, action)``), so every ChoiceModel's simulator runs on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .designs import DesignRun
from .rt_formats import PST_PAIRS, PST_REWARD_PROBS

__all__ = ["PST_PAIRS", "PST_REWARD_PROBS", "PSTDesign"]


@dataclass(frozen=True, eq=False)
class PSTDesign:
    """The PST's training phase (module docstring). pairs: (S0, T) cues to replay and
    lengths (S0,) the trials of each, or None for a random order of ``trials_per_pair`` x 3."""

    trials_per_pair: int = 40
    reward_probs: tuple = PST_REWARD_PROBS
    pairs: torch.Tensor | None = None
    lengths: torch.Tensor | None = None
    task = "pst"
    n_responses = 2
    n_cues = 3

    @classmethod
    def from_data(cls, data) -> "PSTDesign":
        """The pair sequences and trial counts of PST ChoiceData."""
        if data.task != "pst":
            raise ValueError(f"PSTDesign.from_data needs PST data, not {data.task!r}")
        return cls(pairs=data.cues.clone(), lengths=data.n_trials.clone())

    @property
    def n_trials(self) -> int:
        return 3 * self.trials_per_pair if self.pairs is None else self.pairs.shape[1]

    def cues(self, S: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(S, T) long: the pair of each trial."""
        if self.pairs is not None:
            return self.pairs[torch.arange(S) % self.pairs.shape[0]].clone()
        base = torch.arange(3).repeat_interleave(self.trials_per_pair)
        order = torch.argsort(torch.rand(S, base.numel(), generator=generator), dim=1)
        return base[order]

    def mask(self, S: int) -> torch.Tensor:
        """(S, T) bool: the trials each agent has."""
        if self.lengths is None:
            return torch.ones(S, self.n_trials, dtype=torch.bool)
        n = self.lengths[torch.arange(S) % self.lengths.shape[0]]
        return torch.arange(self.n_trials)[None, :] < n[:, None]

    def start(self, S: int, generator: torch.Generator | None = None) -> DesignRun:
        cues = self.cues(S, generator)
        better = torch.as_tensor(self.reward_probs, dtype=torch.float64)

        def outcome(t, a):
            p_better = better[cues[:, t]]
            p = torch.where(a == 1, p_better, 1 - p_better)
            u = torch.rand(S, generator=generator, dtype=torch.float64)
            return (u < p).to(torch.float64)

        return DesignRun(cues, outcome)
