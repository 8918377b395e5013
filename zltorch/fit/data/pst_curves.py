"""Reference curves of PST data with response times (fitting/make_reference.py --from-choices):
the accuracy curve of each pair and its RT quantile curves.

* **Accuracy** (the reference-curve format of :mod:`.curves`, one agent per pair AB, CD, EF):
  trial k = the pair's k-th presentation (0-based), successes = subjects whose k-th
  presentation of the pair chose the better option (response 1), n = subjects with a k-th
  presentation. Its '# task: pst' line makes tune.py refuse it with a message naming the task
  (tune.py simulates the bandit, reversal and go/no-go tasks and the arena, not the PST).
* **RT quantiles** (a CSV of its own, ``RT_COLUMNS``): per pair, per bin of ``bin_size``
  presentations and per response (better / worse), the RT quantiles 0.1, 0.3, 0.5, 0.7, 0.9 (s)
  of the trials with an RT, pooled over subjects, and their count n (empty quantiles where
  n < 5). It is not a learning curve: tune.py's reader refuses it (no 'successes' or
  'proportion' column), and the '# task: pst-rt' line says what it is.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import torch

from .choices import ChoiceData
from .curves import LearningCurve, save_curve
from .pst import PST_PAIRS

__all__ = ["RT_QUANTILES", "RT_COLUMNS", "presentation_index", "pst_accuracy_curve",
           "pst_rt_quantiles", "save_rt_quantiles", "write_pst_references"]

RT_QUANTILES = (0.1, 0.3, 0.5, 0.7, 0.9)
RT_COLUMNS = ("agent", "first", "last", "response", "n") + tuple(f"q{q:g}" for q in RT_QUANTILES)
#: the fewest RTs of a cell whose quantiles are written
MIN_RTS = 5


def presentation_index(data: ChoiceData) -> torch.Tensor:
    """(S, T) long: trial t is the k-th presentation (0-based) of its pair for its subject
    (-1 on padding)."""
    onehot = torch.nn.functional.one_hot(data.cues, data.n_cues) * data.mask[..., None]
    k = (torch.cumsum(onehot, dim=1) - onehot).gather(2, data.cues[..., None])[..., 0]
    return torch.where(data.mask, k, torch.full_like(k, -1))


def _check_pst(data: ChoiceData) -> None:
    if data.task != "pst":
        raise ValueError(f"PST curves need PST data, not {data.task!r}")


def pst_accuracy_curve(data: ChoiceData) -> LearningCurve:
    """The accuracy curve of each pair by presentation (module docstring)."""
    _check_pst(data)
    k = presentation_index(data)
    trials, succ, ns, labels = [], [], [], []
    for c, pair in enumerate(PST_PAIRS):
        on = data.mask & (data.cues == c)
        for j in range(int(k[on].max()) + 1 if bool(on.any()) else 0):
            cell = on & (k == j)
            trials.append(j)
            succ.append(float((data.responses[cell] == 1).sum()))
            ns.append(int(cell.sum()))
            labels.append(pair)
    s, n = np.asarray(succ), np.asarray(ns, dtype=np.int64)
    return LearningCurve(trials=np.asarray(trials, dtype=np.int64), proportion=s / n,
                         successes=s, n=n, agent=np.asarray(labels, dtype=object))


def pst_rt_quantiles(data: ChoiceData, bin_size: int = 10) -> list[dict]:
    """The RT quantile rows (module docstring), pair-major, then bin, then response."""
    _check_pst(data)
    if data.rt is None:
        raise ValueError("the data have no response times (no RT column)")
    if bin_size < 1:
        raise ValueError(f"bin_size={bin_size!r}: expected >= 1")
    k = presentation_index(data)
    has = data.mask & ~torch.isnan(data.rt)
    q = torch.tensor(RT_QUANTILES, dtype=torch.float64)
    rows = []
    for c, pair in enumerate(PST_PAIRS):
        on = data.mask & (data.cues == c)
        top = int(k[on].max()) + 1 if bool(on.any()) else 0
        for first in range(0, top, bin_size):
            in_bin = on & (k >= first) & (k < first + bin_size)
            for resp, label in ((1, "better"), (0, "worse")):
                rts = data.rt[in_bin & has & (data.responses == resp)]
                vals = (torch.quantile(rts, q).tolist() if rts.numel() >= MIN_RTS
                        else [math.nan] * len(RT_QUANTILES))
                rows.append({"agent": pair, "first": first, "last": first + bin_size - 1,
                             "response": label, "n": int(rts.numel()),
                             **{f"q{p:g}": v for p, v in zip(RT_QUANTILES, vals)}})
    return rows


def save_rt_quantiles(rows: list[dict], path, comment: str | None = None) -> None:
    """Write :func:`pst_rt_quantiles`' rows as CSV (``comment``: '#' lines; NaN: empty)."""
    buf = io.StringIO()
    for line in (comment or "").splitlines():
        buf.write(f"# {line}\n")
    w = csv.DictWriter(buf, fieldnames=list(RT_COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({key: ("" if isinstance(v, float) and math.isnan(v)
                          else f"{v:.4f}" if isinstance(v, float) else v)
                    for key, v in r.items()})
    Path(path).write_text(buf.getvalue())


def write_pst_references(data: ChoiceData, accuracy_path, rt_path, provenance: list[str],
                         bin_size: int = 10) -> str:
    """Both files of the module docstring, each with its '#' lines (``provenance``: the
    command and the stamp, appended); returns the one-line summary a command prints."""
    _check_pst(data)
    source = (f"source: PST choice data ({data.n_subjects} subjects, "
              f"{int(data.n_trials.min())}-{int(data.n_trials.max())} trials, pairs "
              f"{', '.join(PST_PAIRS)})")
    curve = pst_accuracy_curve(data)
    save_curve(curve, accuracy_path, comment="\n".join([
        source, "metric: successes = subjects whose k-th presentation of the pair (trial k, "
        "0-based; agent = the pair) chose the better option (response 1), n = subjects with a "
        "k-th presentation", f"rt quantiles: {Path(rt_path).name}", "task: pst", *provenance]))
    rows = pst_rt_quantiles(data, bin_size)
    save_rt_quantiles(rows, rt_path, comment="\n".join([
        source, f"metric: RT quantiles {', '.join(f'{q:g}' for q in RT_QUANTILES)} (s) of the "
        f"trials with an RT, pooled over subjects, per pair, per bin of {bin_size} "
        f"presentations (first..last, 0-based) and response (better / worse); n the RTs; "
        f"empty where n < {MIN_RTS}", f"accuracy: {Path(accuracy_path).name}", "task: pst-rt",
        *provenance]))
    first = [float(curve.successes[(curve.agent == p) & (curve.trials < 10)].sum()
                   / curve.n[(curve.agent == p) & (curve.trials < 10)].sum()) for p in PST_PAIRS]
    return (f"wrote {accuracy_path} ({len(curve)} rows: accuracy of {', '.join(PST_PAIRS)} by "
            f"presentation; first-10 {', '.join(f'{x:.3f}' for x in first)}) and {rt_path} "
            f"({len(rows)} rows of RT quantiles)")
