"""Reference learning curves: a small CSV format, its reader and writer, and the binomial
likelihood.

A reference curve is what a simulation is fitted to: per trial, how many of n repetitions (or
subjects) succeeded, e.g. the proportion of the 50 repetitions whose trial t ends without a
collision (Gutnisky & Zanutto 2004, §4.4, Fig. 9; docs/model.md, reading R23). The format is
described in docs/fitting_data.md:

    # source: experiments/avoid.py --seed 0 (say how it was made)  <- '#' lines: provenance
    agent,trial,successes,n
    zl,0,12,50
    zl,1,15,50

Columns: ``trial`` (int >= 0), then either ``successes`` and ``n`` (ints, 0 <= successes <= n) or
``proportion`` (0..1, optionally with ``n``); optional ``agent`` (alias ``condition``). Column order
is free; extra columns are ignored. Errors raise ``CurveFormatError`` naming file, line and problem.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zltorch.inputs import NotText, read_text

__all__ = ["CurveFormatError", "LearningCurve", "load_curve", "save_curve", "binomial_loglik"]


class CurveFormatError(ValueError):
    """A reference-curve file does not follow the format; the message names file, line and
    problem."""

    def __init__(self, path, line: int | None, problem: str):
        where = f"{path}" + (f", line {line}" if line is not None else "")
        super().__init__(f"{where}: {problem}")
        self.path, self.line, self.problem = path, line, problem


@dataclass
class LearningCurve:
    """One or more learning curves, one row per (agent, trial), in file order.

    trials (N,) int; proportion (N,) float; n (N,) int or None (when the file gives only
    proportions); successes (N,) float or None (= proportion * n when only those were given, so it
    may be non-integer); agent (N,) str labels ("" when the file has no agent column).
    """

    trials: np.ndarray
    proportion: np.ndarray
    successes: np.ndarray | None
    n: np.ndarray | None
    agent: np.ndarray

    def __len__(self) -> int:
        return int(self.trials.size)

    @property
    def agents(self) -> list[str]:
        """Distinct agent labels in order of first appearance."""
        return list(dict.fromkeys(self.agent.tolist()))

    def select(self, agent: str) -> "LearningCurve":
        """The rows of one agent, sorted by trial."""
        idx = np.flatnonzero(self.agent == agent)
        if idx.size == 0:
            raise KeyError(f"agent {agent!r} not in curve; available: {self.agents}")
        idx = idx[np.argsort(self.trials[idx], kind="stable")]
        return LearningCurve(
            trials=self.trials[idx],
            proportion=self.proportion[idx],
            successes=None if self.successes is None else self.successes[idx],
            n=None if self.n is None else self.n[idx],
            agent=self.agent[idx],
        )


_AGENT_ALIASES = ("agent", "condition")


def _parse_int(text: str, path, line: int, column: str, minimum: int = 0) -> int:
    t = text.strip()
    try:
        v = int(t)
    except ValueError:
        try:
            f = float(t)
        except ValueError:
            raise CurveFormatError(path, line, f"{column}={t!r} is not an integer") from None
        if not math.isfinite(f) or f != int(f):
            raise CurveFormatError(path, line, f"{column}={t!r} is not an integer") from None
        v = int(f)
    if v < minimum:
        raise CurveFormatError(path, line, f"{column}={v} must be >= {minimum}")
    return v


def _parse_float(text: str, path, line: int, column: str) -> float:
    t = text.strip()
    try:
        v = float(t)
    except ValueError:
        raise CurveFormatError(path, line, f"{column}={t!r} is not a number") from None
    if not math.isfinite(v):
        raise CurveFormatError(path, line, f"{column}={t!r} is not a finite number")
    return v


def load_curve(path) -> LearningCurve:
    """Read a reference-curve CSV (format in the module docstring and docs/fitting_data.md).

    >>> curve = load_curve("refs/fig9.csv")            # doctest: +SKIP
    >>> curve.select("zl").proportion.shape            # doctest: +SKIP
    (150,)
    """
    path = Path(path)
    try:
        text = read_text(path, "a reference curve")  # UTF-8, a byte-order mark dropped
    except OSError as e:
        raise CurveFormatError(path, None, f"cannot read file ({e.strerror})") from None
    except NotText as e:
        raise CurveFormatError(path, e.line, e.problem) from None
    # Keep the physical line numbers: blank and '#' lines are skipped but still counted.
    rows: list[tuple[int, list[str]]] = []
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        rows.append((lineno, [c.strip() for c in row]))
    if not rows:
        raise CurveFormatError(path, None, "empty file: no header and no data rows")
    header_line, header = rows[0]
    cols = {name: i for i, name in enumerate(header)}
    if len(cols) != len(header):
        raise CurveFormatError(path, header_line, f"duplicate column names in header {header}")
    if "trial" not in cols:
        raise CurveFormatError(path, header_line, f"missing column 'trial' (header: {header})")
    has_counts = "successes" in cols
    if has_counts and "n" not in cols:
        raise CurveFormatError(path, header_line, "column 'successes' needs a column 'n'")
    if not has_counts and "proportion" not in cols:
        raise CurveFormatError(
            path, header_line,
            f"missing columns: need 'successes' and 'n', or 'proportion' (header: {header})"
        )
    agent_cols = [a for a in _AGENT_ALIASES if a in cols]
    if len(agent_cols) > 1:
        raise CurveFormatError(path, header_line, "give either 'agent' or 'condition', not both")
    agent_col = agent_cols[0] if agent_cols else None
    has_n = "n" in cols
    if len(rows) == 1:
        raise CurveFormatError(path, header_line, "empty file: a header but no data rows")

    trials, props, succs, ns, agents = [], [], [], [], []
    seen: dict[tuple[str, int], int] = {}
    for lineno, row in rows[1:]:
        if len(row) < len(header):
            raise CurveFormatError(path, lineno,
                                   f"{len(row)} fields, expected {len(header)} ({header})")
        trial = _parse_int(row[cols["trial"]], path, lineno, "trial")
        agent = row[cols[agent_col]] if agent_col else ""
        if (agent, trial) in seen:
            raise CurveFormatError(
                path, lineno,
                f"duplicate trial {trial} for agent {agent!r} (first on line "
                f"{seen[(agent, trial)]})"
            )
        seen[(agent, trial)] = lineno
        n = _parse_int(row[cols["n"]], path, lineno, "n", minimum=1) if has_n else None
        if has_counts:
            s = _parse_int(row[cols["successes"]], path, lineno, "successes")
            if s > n:
                raise CurveFormatError(path, lineno, f"successes={s} > n={n}")
            p = s / n
            if "proportion" in cols:  # both given: they must agree
                p_file = _parse_float(row[cols["proportion"]], path, lineno, "proportion")
                if abs(p_file - p) > 0.5 / n + 1e-9:
                    raise CurveFormatError(path, lineno,
                                           f"proportion={p_file} disagrees with "
                                           f"successes/n={s}/{n}")
        else:
            p = _parse_float(row[cols["proportion"]], path, lineno, "proportion")
            if not 0.0 <= p <= 1.0:
                raise CurveFormatError(path, lineno, f"proportion={p} is outside [0, 1]")
            s = p * n if has_n else None
        trials.append(trial)
        props.append(p)
        succs.append(s)
        ns.append(n)
        agents.append(agent)

    return LearningCurve(
        trials=np.asarray(trials, dtype=np.int64),
        proportion=np.asarray(props, dtype=float),
        successes=np.asarray(succs, dtype=float) if has_n else None,
        n=np.asarray(ns, dtype=np.int64) if has_n else None,
        agent=np.asarray(agents, dtype=object),
    )


def save_curve(curve: LearningCurve, path, comment: str | None = None) -> None:
    """Write ``curve`` in the reference-curve format; ``comment`` (may span lines) becomes '#'
    lines.

    Integer successes with n are written as ``successes,n``; otherwise ``proportion`` (and ``n`` if
    known). The ``agent`` column is written when any label is non-empty.
    """
    path = Path(path)
    with_agent = any(a != "" for a in curve.agent.tolist())
    integer_counts = (
        curve.successes is not None
        and curve.n is not None
        and np.allclose(curve.successes, np.rint(curve.successes), atol=1e-9)
    )
    header = (["agent"] if with_agent else []) + ["trial"]
    if integer_counts:
        header += ["successes", "n"]
    else:
        header += ["proportion"] + (["n"] if curve.n is not None else [])
    buf = io.StringIO()
    if comment:
        for line in str(comment).splitlines():
            buf.write(f"# {line}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for i in range(len(curve)):
        row = ([curve.agent[i]] if with_agent else []) + [int(curve.trials[i])]
        if integer_counts:
            row += [int(round(curve.successes[i])), int(curve.n[i])]
        else:
            row += [repr(float(curve.proportion[i]))] + ([int(curve.n[i])] if curve.n is not None
                                                         else [])
        w.writerow(row)
    path.write_text(buf.getvalue())


def binomial_loglik(successes, n, p_sim, eps: float = 1e-6):
    """Elementwise log-likelihood of observed ``successes`` out of ``n`` under simulated
    proportions.

        log L = log C(n, k) + k log p + (n - k) log(1 - p),   p = clip(p_sim, eps, 1 - eps)

    The log-binomial coefficient (via lgamma) is included, so this is a true log-likelihood that can
    be compared across models and turned into AIC/BIC; it is exact for integer k (for non-integer k,
    e.g. from digitised proportions, it is the smooth continuation). The clip keeps a simulated
    proportion of exactly 0 or 1 from giving -inf when the data disagree.

    Works on numpy arrays / floats (returns numpy) or torch tensors (returns torch, differentiable
    in ``p_sim``). Inputs broadcast; sum the result for a total.
    """
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        torch = None
    if torch is not None and any(isinstance(v, torch.Tensor) for v in (successes, n, p_sim)):
        ref = next(v for v in (p_sim, successes, n) if isinstance(v, torch.Tensor))
        dt = ref.dtype if ref.is_floating_point() else torch.get_default_dtype()
        k = torch.as_tensor(successes, dtype=dt, device=ref.device)
        nn = torch.as_tensor(n, dtype=dt, device=ref.device)
        p = torch.as_tensor(p_sim, dtype=dt, device=ref.device).clamp(eps, 1 - eps)
        log_coef = torch.lgamma(nn + 1) - torch.lgamma(k + 1) - torch.lgamma(nn - k + 1)
        return log_coef + k * torch.log(p) + (nn - k) * torch.log1p(-p)
    from scipy.special import gammaln

    k = np.asarray(successes, dtype=float)
    nn = np.asarray(n, dtype=float)
    p = np.clip(np.asarray(p_sim, dtype=float), eps, 1 - eps)
    log_coef = gammaln(nn + 1) - gammaln(k + 1) - gammaln(nn - k + 1)
    return log_coef + k * np.log(p) + (nn - k) * np.log1p(-p)
