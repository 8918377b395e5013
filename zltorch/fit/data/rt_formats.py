"""Response-time files of the field, read into the rows of :func:`zltorch.fit.choices.load_choices`
(docs/fitting_data.md, "Response times").

Three formats, detected from the header (:func:`detect`):

* ``hddm``: HDDM's ``subj_idx, response, cond, rt, trial, split_by, feedback, q_init`` (the
  rlddm_data.csv example of HDDMrl; Pedersen, Frank & Biele 2017). ``response`` 1 = the option
  of the pair with the higher reward probability (the upper boundary), 0 = the other; ``cond``
  the pair (``AB``, ``CD``, ``EF``) and/or ``split_by`` (0, 1, 2; if both, they must agree);
  ``feedback`` 1 / 0; ``trial``, optional, the presentation count of the pair, which must
  increase within a subject's pair; ``q_init``, optional, the starting value, one value per
  file. Task ``"pst"``.
* ``hbayesdm_pstrt``: hBayesDM's pstRT (``pstRT_ddm``, ``pstRT_rlddm1/6``): ``subjID, cond,
  choice, RT, feedback`` and optional ``prob``, ``iter``; ``cond`` 1..3 (AB, CD, EF), ``choice`` 1
  = the upper-boundary (correct) option, 2 = the lower one (hBayesDM's Stan files: "Upper
  boundary choice -> 1"), read as response 1 and 0; ``prob``, if given, must be the pair's
  reward probability of the design. Task ``"pst"``.
* ``hbayesdm_choicert``: hBayesDM's choiceRT (``choiceRT_ddm``): ``subjID, choice, RT``, choice
  1 = lower, 2 = upper boundary (read as response 0 and 1); no cue, no outcome (0). Task
  ``"choicert"``.

RTs are seconds: a field that is empty, ``NA`` or ``nan`` is a trial without an RT (NaN, a
choice-only trial); text, infinity or a value <= 0 is an error naming file, line and subject;
a data set whose median RT is above :data:`MS_MEDIAN` is refused as milliseconds.

This module imports nothing of zltorch (choices.py imports it while loading): errors are made
by the ``fail(line, problem)`` callable the loader passes in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import torch

__all__ = ["PST_PAIRS", "PST_REWARD_PROBS", "FORMAT_TASK", "MS_MEDIAN", "detect", "parse_rt",
           "check_seconds", "read_rows", "check_min_trials", "ParsedRows", "write_pst"]

#: The probabilistic selection task's pairs (cue codes 0, 1, 2) and the reward probability of
#: each pair's better option (the worse one pays with 1 - p; Frank et al. 2004).
PST_PAIRS = ("AB", "CD", "EF")
PST_REWARD_PROBS = (0.8, 0.7, 0.6)
#: The task each format holds.
FORMAT_TASK = {"hddm": "pst", "hbayesdm_pstrt": "pst", "hbayesdm_choicert": "choicert"}
#: A data set whose median RT exceeds this many seconds is refused as milliseconds.
MS_MEDIAN = 10.0
_MISSING = {"", "na", "nan", "n/a"}


def detect(header: list[str]) -> str | None:
    """The RT format of a header, or None (our own format, read by load_choices itself)."""
    cols = set(header)
    if {"subj_idx", "rt"} <= cols:
        return "hddm"
    if {"subjID", "RT"} <= cols:
        return "hbayesdm_pstrt" if "cond" in cols else "hbayesdm_choicert"
    return None


def parse_rt(text: str, line: int, subject: str, fail) -> float:
    """One RT field in seconds (NaN if missing; module docstring)."""
    if text.strip().lower() in _MISSING:
        return math.nan
    try:
        v = float(text)
    except ValueError:
        raise fail(line, f"subject {subject!r}: rt={text!r} is not a number (seconds; leave "
                         f"the field empty or NA for a trial without an RT)") from None
    if not math.isfinite(v) or v <= 0:
        raise fail(line, f"subject {subject!r}: rt={text!r}; a response time must be a finite "
                         f"number of seconds > 0")
    return v


def check_seconds(rt: torch.Tensor, fail_file) -> None:
    """Refuse RTs that look like milliseconds (median > MS_MEDIAN)."""
    seen = rt[~torch.isnan(rt)]
    if seen.numel() and float(seen.median()) > MS_MEDIAN:
        raise fail_file(f"the median response time is {float(seen.median()):g} (range "
                        f"{float(seen.min()):g}-{float(seen.max()):g}): these look like "
                        f"milliseconds; give seconds (divide by 1000)")


@dataclass
class ParsedRows:
    """Rows per subject: (trial, response, cue, outcome, line, rt); the task; q_init."""

    task: str
    per_subject: dict = field(default_factory=dict)
    q_init: float | None = None

    def tensors(self, dtype) -> dict:
        """The keyword arguments of ChoiceData."""
        subjects = list(self.per_subject)
        S, T = len(subjects), max(len(r) for r in self.per_subject.values())
        out = {k: torch.zeros(S, T, dtype=torch.long) for k in ("responses", "cues", "trials")}
        out["outcomes"] = torch.zeros(S, T, dtype=dtype)
        out["mask"] = torch.zeros(S, T, dtype=torch.bool)
        out["rt"] = torch.full((S, T), math.nan, dtype=torch.float64)
        for s, subj in enumerate(subjects):
            rows = self.per_subject[subj]
            L = len(rows)
            out["trials"][s, :L] = torch.arange(1, L + 1)   # the position in the subject's file
            out["responses"][s, :L] = torch.tensor([r[1] for r in rows])
            out["cues"][s, :L] = torch.tensor([r[2] for r in rows])
            out["outcomes"][s, :L] = torch.tensor([r[3] for r in rows], dtype=dtype)
            out["rt"][s, :L] = torch.tensor([r[5] for r in rows], dtype=torch.float64)
            out["mask"][s, :L] = True
        pst = self.task == "pst"
        return dict(out, subjects=subjects, n_responses=2, n_cues=3 if pst else 1,
                    task=self.task, q_init=self.q_init)


def _col(header, names, fail, line, required=True):
    found = [n for n in names if n in header]
    if len(found) > 1 and names != ("cond", "split_by"):
        raise fail(line, f"give only one of the columns {found}")
    if not found:
        if required:
            raise fail(line, f"missing column {names[0]!r} (header: {header})")
        return None
    return header.index(found[0])


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def _code(text, line, subject, column, allowed, fail, what):
    v = _number(text)
    if not math.isfinite(v) or v != int(v) or int(v) not in allowed:
        raise fail(line, f"subject {subject!r}: {column}={text!r} is outside {what}")
    return int(v)


def read_rows(fmt: str, header: list[str], rows: list[tuple[int, list[str]]], fail,
              header_line: int) -> ParsedRows:
    """Parse the data rows ((line, fields) pairs) of a file of format ``fmt`` (module docstring);
    ``fail(line, problem)`` returns the exception to raise."""
    if not rows:
        raise fail(header_line, "empty file: a header but no data rows")
    hddm = fmt == "hddm"
    i_subj = _col(header, ("subj_idx",) if hddm else ("subjID",), fail, header_line)
    i_rt = _col(header, ("rt",) if hddm else ("RT",), fail, header_line)
    i_resp = _col(header, ("response",) if hddm else ("choice",), fail, header_line)
    i_cond = i_split = i_fb = i_trial = i_q = i_prob = None
    if fmt != "hbayesdm_choicert":
        i_fb = _col(header, ("feedback",), fail, header_line)
        i_cond = _col(header, ("cond",), fail, header_line, required=not hddm)
        i_split = _col(header, ("split_by",), fail, header_line, required=False) if hddm else None
        if i_cond is None and i_split is None:
            raise fail(header_line, f"missing column 'cond' or 'split_by' (the pair shown; "
                                    f"header: {header})")
        i_trial = _col(header, ("trial",) if hddm else ("iter", "trial"), fail, header_line,
                       required=False)
        i_q = _col(header, ("q_init",), fail, header_line, required=False)
        i_prob = _col(header, ("prob",), fail, header_line, required=False)
    out = ParsedRows(FORMAT_TASK[fmt])
    last_trial: dict = {}   # (subject, pair) -> (trial, line), HDDM's per-pair count
    pairs = "AB, CD, EF" if hddm else "1..3 (AB, CD, EF)"
    for line, row in rows:
        row = [c.strip().strip('"') for c in row]
        if len(row) < len(header):
            raise fail(line, f"{len(row)} fields, expected {len(header)} ({header})")
        subj = row[i_subj]
        rt = parse_rt(row[i_rt], line, subj, fail)
        if fmt == "hbayesdm_choicert":
            resp = _code(row[i_resp], line, subj, "choice", (1, 2), fail, "{1, 2}") - 1
            out.per_subject.setdefault(subj, []).append((0, resp, 0, 0.0, line, rt))
            continue
        if hddm:
            resp = _code(row[i_resp], line, subj, "response", (0, 1), fail, "{0, 1}")
        else:   # hBayesDM: choice 1 is the upper boundary (the better option)
            resp = 2 - _code(row[i_resp], line, subj, "choice", (1, 2), fail, "{1, 2}")
        cue = None
        if i_cond is not None:
            text = row[i_cond]
            if hddm:
                if text not in PST_PAIRS:
                    raise fail(line, f"subject {subj!r}: cond={text!r} is not a pair of the "
                                     f"design ({pairs})")
                cue = PST_PAIRS.index(text)
            else:
                cue = _code(text, line, subj, "cond", (1, 2, 3), fail,
                            f"the design's pairs {pairs}") - 1
        if i_split is not None:
            sb = _code(row[i_split], line, subj, "split_by", (0, 1, 2), fail,
                       "the design's pairs 0, 1, 2 (AB, CD, EF)")
            if cue is not None and sb != cue:
                raise fail(line, f"subject {subj!r}: split_by={sb} but cond={row[i_cond]!r} "
                                 f"(pair {cue})")
            cue = sb
        fb = _code(row[i_fb], line, subj, "feedback", (0, 1), fail, "{0, 1}")
        if i_prob is not None and not abs(_number(row[i_prob]) - PST_REWARD_PROBS[cue]) < 1e-9:
            raise fail(line, f"subject {subj!r}: prob={row[i_prob]!r} for pair "
                             f"{PST_PAIRS[cue]}; the design's is {PST_REWARD_PROBS[cue]}")
        if i_q is not None:
            q = _number(row[i_q])
            if not math.isfinite(q) or (out.q_init is not None and q != out.q_init):
                raise fail(line, f"subject {subj!r}: q_init={row[i_q]!r}; one finite value "
                                 f"per file is supported (first: {out.q_init})")
            out.q_init = q
        if i_trial is not None:
            trial = _number(row[i_trial])
            if not math.isfinite(trial):
                raise fail(line, f"subject {subj!r}: trial={row[i_trial]!r} is not a number")
            prev = last_trial.get((subj, cue))
            if prev is not None and trial <= prev[0]:
                raise fail(line, f"subject {subj!r}: trial {trial:g} of pair {PST_PAIRS[cue]} "
                                 f"after trial {prev[0]:g} (line {prev[1]}); a pair's trials "
                                 f"must increase within a subject")
            last_trial[(subj, cue)] = (trial, line)
        out.per_subject.setdefault(subj, []).append((0, resp, cue, float(fb), line, rt))
    rt_all = torch.tensor([r[5] for rs in out.per_subject.values() for r in rs],
                          dtype=torch.float64)
    check_seconds(rt_all, lambda problem: fail(None, problem))
    return out


def check_min_trials(parsed: ParsedRows, min_trials: int, fail) -> None:
    for subj, rows in parsed.per_subject.items():
        if len(rows) < min_trials:
            raise fail(rows[0][4], f"subject {subj!r} has {len(rows)} trial(s); a "
                                   f"{parsed.task} subject needs at least {min_trials} "
                                   f"(min_trials={min_trials})")


def write_pst(data, path) -> None:
    """Write PST ChoiceData in HDDM's format (``subj_idx, response, cond, rt, trial, split_by,
    feedback, q_init``; ``trial`` the pair's presentation count, an empty rt where NaN), so that
    simulated data round-trip through load_choices."""
    lines = ["subj_idx,response,cond,rt,trial,split_by,feedback,q_init"]
    q = 0.5 if data.q_init is None else data.q_init
    S, T = data.responses.shape
    for s in range(S):
        count = [0, 0, 0]
        for t in range(T):
            if not bool(data.mask[s, t]):
                continue
            c = int(data.cues[s, t])
            count[c] += 1
            rt = float(data.rt[s, t]) if data.rt is not None else math.nan
            lines.append(f"{data.subjects[s]},{int(data.responses[s, t])},{PST_PAIRS[c]},"
                         f"{'' if math.isnan(rt) else repr(rt)},{count[c]},{c},"
                         f"{int(data.outcomes[s, t])},{q!r}")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
