"""Learning curves of a choice task (a two-armed bandit, with or without reversals; go/no-go):
the success of a choice, the curve of a choice-data file and the task design a reference records
(the scorer of a tune.py round on that task is zltorch.fit.tuning.choice_scoring).

**Go/no-go** (``task="gng"``): a choice succeeds when it is the cue's correct action (go for
go-to-win and go-to-avoid, no-go for the two no-go cues; GngDesign.CORRECT). The curve is indexed
by *presentation*: row ``c * trials_per_cue + k`` is the k-th presentation of cue c (cue-major,
one agent ``gng``), whatever the order the cues came in, so that one curve holds the four cues'
learning and a tune.py round compares like with like; the design's ``probs`` is
``(p_correct,)``, the probability of the better outcome after the correct action.

**Success** (docs/fitting_data.md, "Learning curves from choice data"): on trial t a subject
succeeds when it chooses the *best arm*, the arm with the highest reward probability.

* When it is known, the file says so in a column ``best`` (coded like the response column:
  1-based beside hBayesDM's ``choice``, 0-based beside ``response``); simulated data
  (``fitting/make_reference.py --task bandit|reversal``) carry it, trial by trial, so reversal
  data need nothing else.
* Otherwise (hBayesDM's files do not say which arm is better) the best arm of a subject is the arm
  with the higher empirical win rate over all of that subject's trials, ``(wins + 1) / (times
  chosen + 2)`` (an arm never chosen counts 1/2; a tie goes to the lower code). A win is an
  outcome > 0. This is meaningless after a reversal, so ``--best-arm-from column`` makes the
  column compulsory.

The curve has one row per trial *position* t (the subject's t-th trial, 0-based, whatever the
file's trial numbers): ``successes`` of ``n`` subjects that have a t-th trial. With several cues,
one curve per cue, labelled ``cue<k>`` in the format's ``agent`` column: on row (cue k, t), ``n``
counts the subjects whose t-th trial showed cue k.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from .choices import ChoiceData, ChoiceFormatError
from .curves import LearningCurve

__all__ = ["TASKS", "CHOICE_TASKS", "ChoiceDesign", "read_best_column", "empirical_best_arm",
           "success_curve", "gng_success", "gng_success_curve", "BEST_ARM_FROM", "parse_probs"]

TASKS = ("arena", "bandit", "reversal", "gng")
CHOICE_TASKS = ("bandit", "reversal", "gng")
BEST_ARM_FROM = ("auto", "column", "empirical")


# ----------------------------------------------------------------------------------------------
# the task design
@dataclass(frozen=True)
class ChoiceDesign:
    """A bandit's design: reward probability of each arm, trial count and, for a reversal task,
    the arms' probabilities swapped (reversed order) every ``reversal_every`` trials."""

    task: str
    probs: tuple[float, ...]
    trials: int
    reversal_every: Optional[int] = None

    def __post_init__(self):
        if self.task not in CHOICE_TASKS:
            raise ValueError(f"task {self.task!r}; a choice task is one of {CHOICE_TASKS}")
        if self.task == "gng":
            if len(self.probs) != 1 or not 0.5 < self.probs[0] <= 1.0:
                raise ValueError(f"probs {self.probs}: go/no-go takes one probability in "
                                 f"(0.5, 1], that of the better outcome after the correct action")
            if self.trials < 4 or self.trials % 4:
                raise ValueError(f"trials={self.trials}: go/no-go needs a multiple of 4 "
                                 f"(the same number of trials per cue)")
            if self.reversal_every:
                raise ValueError("--reversal-every is for --task reversal")
            return
        if len(self.probs) < 2 or not all(0.0 <= p <= 1.0 for p in self.probs):
            raise ValueError(f"probs {self.probs}: expected >= 2 reward probabilities in [0, 1]")
        if len(set(self.probs)) < 2:
            raise ValueError(f"probs {self.probs}: no arm is better than the others")
        if self.trials < 1:
            raise ValueError(f"trials={self.trials}; expected >= 1")
        if self.task == "reversal" and not (self.reversal_every or 0) >= 1:
            raise ValueError("a reversal task needs --reversal-every N (N >= 1)")
        if self.task == "bandit" and self.reversal_every:
            raise ValueError("--reversal-every is for --task reversal")

    @property
    def n_arms(self) -> int:
        return len(self.probs)

    def gng_design(self):
        """The go/no-go design (zltorch.fit.data.designs.GngDesign) of a gng ChoiceDesign."""
        from .designs import GngDesign
        return GngDesign(trials_per_cue=self.trials // 4, p_correct=self.probs[0])

    def schedule(self) -> torch.Tensor:
        """(trials, n_arms) reward probability of each arm on each trial."""
        p = torch.tensor(self.probs, dtype=torch.float64)
        rows = []
        for t in range(self.trials):
            flipped = self.reversal_every and (t // self.reversal_every) % 2 == 1
            rows.append(p.flip(0) if flipped else p)
        return torch.stack(rows)

    def best_arm(self) -> torch.Tensor:
        """(trials,) long: the arm of highest reward probability on each trial."""
        return self.schedule().argmax(dim=1)

    def meta_lines(self) -> list[str]:
        lines = [f"task: {self.task}", f"probs: {','.join(f'{p:g}' for p in self.probs)}",
                 f"trials: {self.trials}"]
        if self.reversal_every:
            lines.append(f"reversal every: {self.reversal_every}")
        return lines

    @classmethod
    def from_meta(cls, meta: dict, path, trials: int) -> "ChoiceDesign":
        """The design recorded in a reference's ``# task:``, ``# probs:`` and ``# reversal
        every:`` lines (``trials``: the reference's trial count)."""
        task = meta.get("task", "arena")
        if "probs" not in meta:
            raise ValueError(f"{path}: no '# probs:' provenance line: the reward probabilities of "
                             f"the task are unknown (make the reference with make_reference.py "
                             f"--probs P1,P2)")
        probs = parse_probs(meta["probs"], f"{path}: '# probs:'", 1 if task == "gng" else 2)
        rev = meta.get("reversal every")
        try:
            rev = int(rev) if rev else None
        except ValueError:
            raise ValueError(f"{path}: '# reversal every: {rev}' is not an integer") from None
        return cls(task, probs, trials, rev)


def parse_probs(text: str, what: str = "--probs", n_min: int = 2) -> tuple[float, ...]:
    try:
        probs = tuple(float(x) for x in str(text).split(",") if x.strip())
    except ValueError:
        raise ValueError(f"{what} {text!r}: expected reward probabilities such as 0.8,0.2") \
            from None
    if len(probs) < n_min or not all(math.isfinite(p) and 0 <= p <= 1 for p in probs):
        raise ValueError(f"{what} {text!r}: expected >= {n_min} reward probabilities in [0, 1]")
    return probs


# ----------------------------------------------------------------------------------------------
# choice data -> success curve
def read_best_column(path, data: ChoiceData) -> Optional[torch.Tensor]:
    """(S, T) long best arm (0-based; -1 on padding) from the file's ``best`` column, or None when
    it has none. Call after :func:`~zltorch.fit.data.choices.load_choices` accepted the file (the
    same rows, in the same order)."""
    path = Path(path)
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    numbered = [(i, ln) for i, ln in enumerate(lines, start=1)
                if ln.strip() and not ln.lstrip().startswith("#")]
    header_line, header_text = numbered[0]
    sep = "\t" if "\t" in header_text else ("," if "," in header_text else None)

    def split(s):
        return [c.strip().strip('"') for c in (s.split(sep) if sep else s.split())]

    header = split(header_text)
    if "best" not in header:
        return None
    ib = header.index("best")
    isub = header.index("subjID") if "subjID" in header else header.index("subject")
    one_based = "choice" in header
    S, T = data.responses.shape
    out = torch.full((S, T), -1, dtype=torch.long)
    pos = {s: 0 for s in data.subjects}
    index = {s: i for i, s in enumerate(data.subjects)}
    for lineno, text in numbered[1:]:
        row = split(text)
        try:
            v = float(row[ib])
        except ValueError:
            raise ChoiceFormatError(path, lineno, f"best={row[ib]!r} is not an integer") from None
        code = int(v) - (1 if one_based else 0)
        if v != int(v) or not 0 <= code < data.n_responses:
            shown = f"1..{data.n_responses}" if one_based else f"0..{data.n_responses - 1}"
            raise ChoiceFormatError(path, lineno, f"best={row[ib]} is not an arm ({shown})")
        s = row[isub]
        out[index[s], pos[s]] = code
        pos[s] += 1
    return out


def empirical_best_arm(data: ChoiceData) -> torch.Tensor:
    """(S,) long: each subject's arm of highest ``(wins + 1) / (chosen + 2)`` (module doc)."""
    m = data.mask
    onehot = torch.nn.functional.one_hot(data.responses, data.n_responses).double()
    onehot = onehot * m[..., None]
    chosen = onehot.sum(1)
    wins = (onehot * (data.outcomes > 0)[..., None]).sum(1)
    rate = (wins + 1) / (chosen + 2)
    return rate.argmax(dim=1)      # ties: the first (lower code)


def success_curve(data: ChoiceData, best: torch.Tensor) -> LearningCurve:
    """The success curve(s) of ``data``: ``best`` (S,) or (S, T) best arm per subject (and
    trial); one curve per cue when the data have several (module doc)."""
    S, T = data.responses.shape
    if best.dim() == 1:
        best = best[:, None].expand(S, T)
    succ = (data.responses == best) & data.mask
    trials, ks, ns, labels = [], [], [], []
    cues = range(data.n_cues) if data.n_cues > 1 else [None]
    for c in cues:
        on = data.mask if c is None else data.mask & (data.cues == c)
        n = on.sum(0)
        k = (succ & on).sum(0)
        for t in range(T):
            if int(n[t]) > 0:
                trials.append(t)
                ks.append(float(k[t]))
                ns.append(int(n[t]))
                labels.append("" if c is None else f"cue{c}")
    ks_a, ns_a = np.asarray(ks), np.asarray(ns, dtype=np.int64)
    return LearningCurve(trials=np.asarray(trials, dtype=np.int64), proportion=ks_a / ns_a,
                         successes=ks_a, n=ns_a, agent=np.asarray(labels, dtype=object))


def gng_success(data: ChoiceData) -> tuple[torch.Tensor, torch.Tensor]:
    """Go/no-go data -> (success (S, 4 N) float, seen (S, 4 N) bool) in the cue-major
    presentation layout (module doc; N: the most presentations of a cue to one subject)."""
    from .designs import GngDesign
    S, T = data.responses.shape
    correct = GngDesign.tables()[0][data.cues]
    ok = (data.responses == correct) & data.mask
    onehot = torch.nn.functional.one_hot(data.cues, 4).bool() & data.mask[:, :, None]
    rank = onehot.long().cumsum(dim=1) - 1                  # k-th presentation of its cue
    N = max(int(onehot.sum(dim=1).max()), 1)
    succ = torch.zeros(S, 4 * N, dtype=torch.float64)
    seen = torch.zeros(S, 4 * N, dtype=torch.bool)
    for c in range(4):
        on = onehot[:, :, c]
        s_idx, t_idx = on.nonzero(as_tuple=True)
        col = c * N + rank[s_idx, t_idx, c]
        succ[s_idx, col] = ok[s_idx, t_idx].double()
        seen[s_idx, col] = True
    return succ, seen


def gng_success_curve(data: ChoiceData) -> LearningCurve:
    """The go/no-go success curve of ``data`` (module doc): row c N + k = the k-th
    presentation of cue c, successes of the n subjects that had it; one agent, ``gng``."""
    succ, seen = gng_success(data)
    n = seen.sum(0)
    keep = (n > 0).numpy()
    ks = succ.sum(0).numpy()[keep]
    ns = n.numpy()[keep].astype(np.int64)
    trials = np.nonzero(keep)[0].astype(np.int64)
    return LearningCurve(trials=trials, proportion=ks / ns, successes=ks, n=ns,
                         agent=np.asarray(["gng"] * len(trials), dtype=object))


