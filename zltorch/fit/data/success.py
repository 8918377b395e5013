"""Learning curves of a choice task (a two-armed bandit, with or without reversals; go/no-go):
the success of a choice, the curve of a choice-data file, the task design a reference records,
and the scorer of a tune.py round on that task (``fitting/tune.py --task bandit|reversal|gng``).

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

from .ask_tell import block_seed
from .choices import ChoiceData, ChoiceFormatError
from .curves import LearningCurve
from .objectives import Reference, fit_nll

__all__ = ["TASKS", "CHOICE_TASKS", "ChoiceDesign", "read_best_column", "empirical_best_arm",
           "success_curve", "gng_success", "gng_success_curve", "simulate_successes",
           "ChoiceTaskScorer", "BEST_ARM_FROM",
           "reference_design", "compare_to_generating", "base_value", "parse_probs"]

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
        """The go/no-go design (zltorch.fit.tasks.GngDesign) of a gng ChoiceDesign."""
        from .tasks import GngDesign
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
    it has none. Call after :func:`~zltorch.fit.choices.load_choices` accepted the file (the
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
    from .tasks import GngDesign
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


# ----------------------------------------------------------------------------------------------
# simulation
def simulate_successes(values: dict, design: ChoiceDesign, seed: int, base=None):
    """Simulate B relaxed-ZL agents (values {field: (B,)}, the choice rule's parameter included)
    on ``design`` in ONE kernel call (:func:`~zltorch.fit.likelihood.simulate_zl_bandit`; go/no-go:
    :func:`~zltorch.fit.zl_model.simulate_zl_gng`, ZL's own rule); return ``(ChoiceData,
    success (B, T))`` (go/no-go: in the cue-major presentation layout)."""
    from .likelihood import DEFAULT_RELAX, FITTING_BASE, TaskMapping, simulate_zl_bandit
    B = next(iter(values.values())).shape[0]
    if design.task == "gng":
        from .zl_model import simulate_zl_gng
        data = simulate_zl_gng(values, design.gng_design(), torch.Generator().manual_seed(
            int(seed)), base=FITTING_BASE if base is None else base, mapping=TaskMapping(),
            relax=DEFAULT_RELAX)
        return data, gng_success(data)[0]
    table = design.schedule()[:, None, :].expand(design.trials, B, design.n_arms).contiguous()
    g = torch.Generator().manual_seed(int(seed))
    data = simulate_zl_bandit(values, table, design.trials, generator=g,
                              base=FITTING_BASE if base is None else base)
    return data, data.responses == design.best_arm()[None, :]


class ChoiceTaskScorer:
    """The ``score`` / ``record`` pair of one tune.py round on a choice task, as
    :class:`~zltorch.fit.objectives.CurveScorer` for the arena: block ``b`` simulates the
    ``len(alive) * sizes[b]`` agents of the alive sets in ONE ``simulate_zl_bandit`` call; a set's
    value is the fit NLL of the reference under its success counts pooled over its blocks."""

    def __init__(self, cfg, ref: Reference, design: ChoiceDesign, K: int, sizes: list[int]):
        self.cfg, self.ref, self.design, self.sizes = cfg, ref, design, sizes
        T = design.trials
        self.L = min(cfg.last, T)
        self.succ = torch.zeros(K, T, dtype=torch.float64)
        self.reps = torch.zeros(K, dtype=torch.float64)
        self.blocks_done = [0] * K

    def score(self, b: int, alive: list[int], trials, sets) -> list[float]:
        rb, T = self.sizes[b], self.design.trials
        values = {k: torch.repeat_interleave(
            torch.tensor([float(sets[i][k]) for i in alive], dtype=torch.float64), rb)
            for k in sets[alive[0]]}
        _, s = simulate_successes(values, self.design, block_seed(self.cfg.seed,
                                                                  trials[0].number, b),
                                  self.cfg.base_params)
        idx = torch.as_tensor(alive)
        self.succ[idx] += s.double().reshape(len(alive), rb, T).sum(1)
        self.reps[idx] += rb
        for i in alive:
            self.blocks_done[i] = b + 1
        return [float(fit_nll(self.ref, self.succ[i:i + 1], int(self.reps[i]))[0]) for i in alive]

    def record(self, i: int, pruned: bool) -> dict:
        n = max(float(self.reps[i]), 1.0)
        curve = (self.succ[i] / n).tolist()
        return {"reps": int(self.reps[i]), "blocks": int(self.blocks_done[i]),
                "p_last": round(float(np.mean(curve[-self.L:])), 6),
                "curve": [round(float(x), 6) for x in curve]}


def reference_design(ref: Reference) -> ChoiceDesign:
    """The design of a choice-task reference (its provenance lines; trials: its last + 1)."""
    return ChoiceDesign.from_meta(ref.meta, ref.path, int(ref.trials.max()) + 1)



# ----------------------------------------------------------------------------------------------
# a simulated reference: distance of the best set from its generating parameters
def generating_file(ref: Reference) -> Optional[Path]:
    """The JSON of generating parameters beside a simulated reference: its ``# generating:``
    line (relative to the reference's folder), else ``<stem>.json`` if it exists."""
    name = ref.meta.get("generating")
    path = Path(ref.path).parent / name if name else Path(ref.path).with_suffix(".json")
    return path if path.is_file() else None


def load_generating(path) -> dict:
    """``{field: value}`` of a make_reference.py generating-parameter JSON (its ``values``)."""
    import json
    try:
        data = json.loads(Path(path).read_text())
        values = {str(k): float(v) for k, v in data["values"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"{path}: not a generating-parameter file ({type(e).__name__}: {e})") \
            from None
    return values


def compare_to_generating(cfg, ref: Reference, best: dict, best_value: float,
                          seed_offset: int = 977, many_reps: int = 200) -> Optional[dict]:
    """When ``ref`` is a simulated reference with generating parameters: per searched parameter,
    the generating and best values and their difference on the search scale (log or linear, of
    the searched quantity: log(1 - psi) for 1-psi; also as a fraction of the dimension's range),
    and the fit NLL of the generating set beside the best one's, both scored again on the same
    fresh seed (``cfg.reps`` repetitions each, then ``many_reps``; one simulation call each), so
    that the two are compared on equal terms (the study's best value is the minimum of many noisy
    values, biased low)."""
    path = generating_file(ref)
    if path is None:
        return None
    gen_all = load_generating(path)
    gen = {d.field: gen_all.get(d.field, base_value(cfg, d)) for d in cfg.space}
    dist = {}
    for d in cfg.space:
        g, b = gen[d.field], float(best[d.field])
        # on the searched quantity's scale (1-psi: log(1 - psi)), as a fraction of its range
        xb, xg = d.from_value(b), d.from_value(g)
        if d.log:
            diff, width = math.log(xb) - math.log(xg), math.log(d.high) - math.log(d.low)
        else:
            diff, width = xb - xg, d.high - d.low
        dist[d.name] = {"generating": d.from_value(g), "best": d.from_value(b),
                        "field": d.field, "generating_value": g, "best_value": b,
                        "scale": "log" if d.log else "linear",
                        "difference": round(diff, 6), "fraction_of_range": round(diff / width, 6)}
    out = {"file": str(path), "values": gen,
           "not_searched": sorted(k for k in gen_all if k not in gen),
           "distance": dist, "nll_best_in_study": float(best_value)}
    for tag, R in (("", cfg.reps), ("_many", many_reps)):
        values = {k: torch.tensor([gen[k]] * R + [float(best[k])] * R, dtype=torch.float64)
                  for k in gen}
        _, s = simulate_successes(values, cfg.design, block_seed(cfg.seed, -seed_offset, len(tag)),
                                  cfg.base_params)
        nll = fit_nll(ref, s.double().reshape(2, R, -1).sum(1), R)
        out.update({f"nll_generating_rescored{tag}": round(float(nll[0]), 4),
                    f"nll_best_rescored{tag}": round(float(nll[1]), 4),
                    f"rescore_reps{tag}": R})
    out["note"] = ("distance: best - generating of each searched quantity (as named: 1-psi is "
                   "1 - psi) on its search scale (log or linear) and as a fraction of its range; "
                   "rescored NLLs: both sets simulated on the same fresh seed with R = --reps "
                   "repetitions (comparable to the study's values) and with many repetitions "
                   "(close to the NLL of the sets' own success probabilities)")
    return out


def base_value(cfg, d) -> float:
    """The base value of a dimension of ``cfg`` (a TuneConfig): ``cfg.base_params``' field, or
    (the temperature of a choice task, not a ZLParams field) the dimension's own default."""
    if d.field in cfg.space.extra:
        return float(d.default)
    return float(getattr(cfg.base_params, d.field))
