"""Task designs for simulating choice data, and a writer of hBayesDM's file formats.

A design says, for S simulated agents, which cue is shown on each trial and which outcome an
action earns; a model (:mod:`zltorch.fit.models`) supplies the actions. ``design.start(S, g)``
returns a :class:`DesignRun` with ``cues`` (S, T) and ``outcome(t, action) -> (S,)``; the run may
keep state (the reversal criterion). Three designs, one per task of :mod:`zltorch.fit.data.choices`:

* :class:`BanditDesign` (task "bandit"): k arms, arm j pays ``win`` with probability
  ``reward_probs[j]`` and ``loss`` otherwise (hBayesDM's bandit2arm: 0.7 / 0.3, +1 / -1).
* :class:`ReversalDesign` (task "reversal", hBayesDM's prl): two arms paying +1 with probability
  0.8 and 0.2 (else -1); the probabilities swap at fixed trials (``reversal_trials``, default
  every ``every = 40`` trials) or, with ``criterion = n``, after n consecutive choices of the
  better arm (a per-agent schedule, as in den Ouden et al. 2013's criterion reversals); never
  both.
* :class:`GngDesign` (task "gng"; Guitart-Masip et al. 2012, NeuroImage 62:154): four cues
  (``GNG_CUES``: go-to-win, no-go-to-win, go-to-avoid, no-go-to-avoid, hBayesDM's order), each
  shown ``trials_per_cue`` times in a random order per agent; the correct action (go for cues 0
  and 2, no-go for 1 and 3) earns the better outcome with probability ``p_correct = 0.8``, the
  incorrect one with 0.2. Better / worse outcome: +1 / 0 for the win cues, 0 / -1 for the avoid
  cues.

:func:`write_choices` writes ChoiceData in the hBayesDM format of its task (tab-separated, 1-based
``choice`` and gng ``cue``), so that simulated data round-trip through
:func:`~zltorch.fit.data.choices.load_choices`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import torch

from .choices import ChoiceData

__all__ = ["DesignRun", "BanditDesign", "ReversalDesign", "GngDesign", "write_choices",
           "default_design"]


class DesignRun:
    """One simulation's schedule: ``cues`` (S, T) long; ``outcome(t, action)`` (S,) float64."""

    def __init__(self, cues: torch.Tensor, outcome_fn):
        self.cues = cues
        self._outcome = outcome_fn

    def outcome(self, t: int, action: torch.Tensor) -> torch.Tensor:
        return self._outcome(t, action)


@dataclass(frozen=True)
class BanditDesign:
    """k-armed bandit with fixed reward probabilities (module docstring)."""

    reward_probs: Sequence[float] = (0.7, 0.3)
    n_trials: int = 100
    win: float = 1.0
    loss: float = -1.0
    task = "bandit"

    @property
    def n_responses(self) -> int:
        return len(self.reward_probs)

    n_cues = 1

    def probs(self, S: int) -> torch.Tensor:
        """(T, S, A) reward probability of each arm on each trial."""
        p = torch.as_tensor(self.reward_probs, dtype=torch.float64)
        return p.expand(self.n_trials, S, -1)

    def start(self, S: int, generator: torch.Generator | None = None) -> DesignRun:
        p = self.probs(S)
        s_idx = torch.arange(S)

        def outcome(t, a):
            u = torch.rand(S, generator=generator, dtype=torch.float64)
            return torch.where(u < p[t, s_idx, a], self.win, self.loss).to(torch.float64)

        return DesignRun(torch.zeros(S, self.n_trials, dtype=torch.long), outcome)


@dataclass(frozen=True)
class ReversalDesign:
    """Two-armed probabilistic reversal learning (module docstring).

    reversal_trials: 0-based trials at which the arms' probabilities swap (before that trial's
    outcome); default ``every, 2 * every, ...``. criterion: reverse after this many consecutive
    choices of the currently better arm instead (the count restarts at each reversal)."""

    p_high: float = 0.8
    p_low: float = 0.2
    n_trials: int = 160
    every: int = 40
    reversal_trials: tuple[int, ...] | None = None
    criterion: int | None = None
    win: float = 1.0
    loss: float = -1.0
    task = "reversal"
    n_responses = 2
    n_cues = 1

    def schedule(self) -> tuple[int, ...]:
        if self.reversal_trials is not None:
            return tuple(self.reversal_trials)
        return tuple(range(self.every, self.n_trials, self.every))

    def probs(self, S: int) -> torch.Tensor:
        """(T, S, 2) reward probability of each arm on each trial of the fixed schedule (arm 0
        the better one until the first reversal); not for a criterion design, whose reversals
        depend on the choices."""
        if self.criterion is not None:
            raise ValueError("ReversalDesign: a criterion design has no fixed probability table")
        flips = torch.zeros(self.n_trials, dtype=torch.long)
        for t in self.schedule():
            if 0 <= t < self.n_trials:
                flips[t] = 1
        good = flips.cumsum(0) % 2                                     # (T,) the better arm
        high = torch.nn.functional.one_hot(good, 2).bool()
        p = torch.full((self.n_trials, 2), self.p_low, dtype=torch.float64)
        p[high] = self.p_high
        return p[:, None, :].expand(self.n_trials, S, 2)

    def start(self, S: int, generator: torch.Generator | None = None) -> DesignRun:
        if self.criterion is not None and self.reversal_trials is not None:
            raise ValueError("ReversalDesign: give reversal_trials or criterion, not both")
        rev = set(self.schedule()) if self.criterion is None else set()
        state = {"good": torch.zeros(S, dtype=torch.long), "run": torch.zeros(S, dtype=torch.long)}

        def outcome(t, a):
            if t in rev:
                state["good"] = 1 - state["good"]
            good = state["good"]
            p = torch.where(a == good, self.p_high, self.p_low)
            u = torch.rand(S, generator=generator, dtype=torch.float64)
            o = torch.where(u < p, self.win, self.loss).to(torch.float64)
            if self.criterion is not None:  # the swap takes effect from the next trial
                state["run"] = torch.where(a == good, state["run"] + 1, torch.zeros_like(a))
                flip = state["run"] >= self.criterion
                state["good"] = torch.where(flip, 1 - good, good)
                state["run"] = torch.where(flip, torch.zeros_like(a), state["run"])
            return o

        return DesignRun(torch.zeros(S, self.n_trials, dtype=torch.long), outcome)


@dataclass(frozen=True)
class GngDesign:
    """Orthogonalised go/no-go (Guitart-Masip et al. 2012; module docstring)."""

    trials_per_cue: int = 60
    p_correct: float = 0.8
    task = "gng"
    n_responses = 2
    n_cues = 4
    #: correct action per cue (1 go, 0 no-go) and (better, worse) outcome, hBayesDM's cue order
    CORRECT = (1, 0, 1, 0)
    OUTCOMES = ((1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, -1.0))

    @property
    def n_trials(self) -> int:
        return 4 * self.trials_per_cue

    @classmethod
    def tables(cls) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(correct action, better outcome, worse outcome) of each cue, (4,) tensors: index
        them with the cues."""
        return (torch.tensor(cls.CORRECT),
                torch.tensor([o[0] for o in cls.OUTCOMES], dtype=torch.float64),
                torch.tensor([o[1] for o in cls.OUTCOMES], dtype=torch.float64))

    def start(self, S: int, generator: torch.Generator | None = None) -> DesignRun:
        base = torch.arange(4).repeat_interleave(self.trials_per_cue)
        order = torch.argsort(torch.rand(S, base.numel(), generator=generator), dim=1)
        cues = base[order]  # (S, T), each agent its own random order
        correct, better, worse = self.tables()

        def outcome(t, a):
            c = cues[:, t]
            p = torch.where(a == correct[c], self.p_correct, 1.0 - self.p_correct)
            u = torch.rand(S, generator=generator, dtype=torch.float64)
            return torch.where(u < p, better[c], worse[c])

        return DesignRun(cues, outcome)


def default_design(task: str, n_trials: int | None = None):
    """The default design of a task ("bandit": 0.7/0.3, 100 trials; "reversal": 0.8/0.2 reversing
    every 40 trials, 160 trials; "gng": 60 trials per cue, 240 trials)."""
    if task == "bandit":
        return BanditDesign() if n_trials is None else BanditDesign(n_trials=n_trials)
    if task == "reversal":
        return ReversalDesign() if n_trials is None else ReversalDesign(n_trials=n_trials)
    if task == "gng":
        return GngDesign() if n_trials is None else GngDesign(trials_per_cue=max(1, n_trials // 4))
    raise ValueError(f"task={task!r} is unknown; expected 'bandit', 'reversal' or 'gng'")


def _fmt(x: float) -> str:
    return f"{int(x)}" if float(x).is_integer() else repr(float(x))


def write_choices(data: ChoiceData, path) -> Path:
    """Write ``data`` in the hBayesDM format of ``data.task`` (tab-separated, header first).

    bandit / reversal: ``subjID trial choice outcome`` (choice 1-based), plus our 0-based ``cue``
    column when there is more than one cue; gng: ``subjID trialNum cue keyPressed success
    congruentOutcome outcome`` (cue 1-based; success = the correct action of the cue was taken;
    congruentOutcome 1 when the outcome is the likely one of that action (80 %), else 2).
    Trial numbers are ``data.trials`` + 1 if the data were simulated (trials from 0), else as
    read. Returns the path."""
    path = Path(path)
    S, T = data.responses.shape
    shift = 1 if int(data.trials[data.mask].min()) == 0 else 0
    lines = []
    if data.task == "gng":
        lines.append("subjID\ttrialNum\tcue\tkeyPressed\tsuccess\tcongruentOutcome\toutcome")
        correct, better, worse = GngDesign.tables()
    else:
        cue_col = data.n_cues > 1
        lines.append("subjID\ttrial\tchoice\toutcome" + ("\tcue" if cue_col else ""))
    for s in range(S):
        for t in range(T):
            if not bool(data.mask[s, t]):
                continue
            trial = int(data.trials[s, t]) + shift
            a, c, o = int(data.responses[s, t]), int(data.cues[s, t]), float(data.outcomes[s, t])
            if data.task == "gng":
                ok = a == int(correct[c])
                likely = float(better[c]) if ok else float(worse[c])
                lines.append(f"{data.subjects[s]}\t{trial}\t{c + 1}\t{a}\t{int(ok)}\t"
                             f"{1 if o == likely else 2}\t{_fmt(o)}")
            else:
                lines.append(f"{data.subjects[s]}\t{trial}\t{a + 1}\t{_fmt(o)}"
                             + (f"\t{c}" if cue_col else ""))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
