"""Trial-by-trial choice data (human or animal) as padded per-subject tensors.

The format (docs/fitting_data.md) is a delimited text file with a header, one row per trial:

    subject  trial  cue  response  outcome       <- our names; 'cue' is optional
    subjID   trial       choice    outcome       <- hBayesDM names, also accepted

- ``subject`` (alias ``subjID``): any label; a subject's rows need not be contiguous, but its
  ``trial`` numbers must increase strictly in file order (gaps are allowed).
- ``response``: 0-based integer code (0 .. n_responses-1). ``choice`` (hBayesDM): 1-based, as in
  hBayesDM's bandit tasks (1 or 2); it is converted to 0-based on reading (choice 1 -> response 0).
- ``outcome``: a number: +1/-1 win/loss as in hBayesDM's bandit2arm, or a reward magnitude.
- ``cue`` (alias ``stimulus``): optional 0-based integer stimulus code; 0 for every trial if absent.

Tab- or comma-separated, detected from the header line ('#' lines before or between rows are
comments). Errors raise ``ChoiceFormatError`` naming file, line and problem.

**Tasks** (``ChoiceData.task``; docs/group_fitting.md): ``"bandit"`` (k-armed bandit, the columns
above), ``"reversal"`` (probabilistic reversal learning, hBayesDM's ``prl`` format: the same
columns, outcome +1 / -1; chosen only by ``task="reversal"``, it cannot be told from a bandit
file) and ``"gng"`` (hBayesDM's orthogonalised go/no-go format, detected from its
``keyPressed`` column)::

    subjID  trialNum  cue  keyPressed  success  congruentOutcome  outcome

where ``cue`` is 1-based (1..4, read as 0..3), ``keyPressed`` is 0 (no-go) or 1 (go), read as the
response (n_responses = 2, n_cues = 4), and ``outcome`` is 1, 0 or -1; ``success`` and
``congruentOutcome`` are optional and not used. A subject with fewer than ``min_trials`` trials is
an error (default :data:`MIN_TRIALS`: 10 for reversal and gng, 1 for bandit, as before).

**Response times** (``ChoiceData.rt``; docs/fitting_data.md, "Response times"): an ``rt``
column in our format (seconds) is read with any task; the probabilistic selection task
(``"pst"``) is read from HDDM's ``subj_idx response cond rt ...`` files and hBayesDM's pstRT
files, and hBayesDM's choiceRT files (``subjID choice RT``) as task ``"choicert"``, by
:mod:`zltorch.fit.data.rt_formats` (detected from the header). RTs in milliseconds are refused.

Example data: hBayesDM's ``bandit2arm_exampleData.txt`` (Ahn, Haines & Zhang 2017; 20 subjects x
100 trials), from the ``extdata`` folder of the hBayesDM package (GPL-3, not shipped; README).
A UTF-8 byte-order mark at the start of the file is accepted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch

from zltorch.inputs import NotText, read_text

from . import rt_formats  # HDDM's and hBayesDM's RT formats

__all__ = ["ChoiceFormatError", "ChoiceData", "load_choices", "choice_data_from_tensors", "TASKS",
           "MIN_TRIALS", "OUTCOME_SETS", "GNG_CUES"]

#: The task formats the loader knows (module docstring).
TASKS = ("bandit", "reversal", "gng", "pst", "choicert")
#: Default minimum number of trials per subject, by task (``load_choices(min_trials=...)``).
MIN_TRIALS = {"bandit": 1, "reversal": 10, "gng": 10, "pst": 10, "choicert": 1}
#: The outcomes a task allows (None: any finite number).
OUTCOME_SETS = {"bandit": None, "reversal": (-1.0, 1.0), "gng": (-1.0, 0.0, 1.0),
                "pst": (0.0, 1.0), "choicert": None}
#: The go/no-go conditions of cues 1..4 (0-based 0..3 here), as in hBayesDM's
#: ``gng_exampleData.txt`` (inferred from its success and outcome columns: cue 1 is rewarded for a
#: press, cue 2 for withholding, cue 3 avoids a loss by a press, cue 4 by withholding).
GNG_CUES = ("go-to-win", "nogo-to-win", "go-to-avoid", "nogo-to-avoid")


class ChoiceFormatError(ValueError):
    """A choice-data file does not follow the format; the message names file, line and problem."""

    def __init__(self, path, line: int | None, problem: str):
        where = f"{path}" + (f", line {line}" if line is not None else "")
        super().__init__(f"{where}: {problem}")
        self.path, self.line, self.problem = path, line, problem


@dataclass
class ChoiceData:
    """Per-subject choice sequences padded to the longest one.

    responses (S, T) long 0-based; outcomes (S, T) float; cues (S, T) long (0 if none);
    trials (S, T) long, the file's trial numbers; mask (S, T) bool, True on real trials (padding
    holds 0). subjects: S labels in order of first appearance; n_responses, n_cues: code counts.
    task: "bandit", "reversal", "gng", "pst" or "choicert" (module docstring; for gng responses
    are 0 no-go, 1 go; for pst 1 = the better option of the pair, the upper boundary).
    rt: (S, T) float64 response times in seconds, NaN on a trial without an RT and on padding;
    None when the data have no RT column. q_init: the initial value of the file's ``q_init``
    column (HDDM), None if it has none.
    """

    responses: torch.Tensor
    outcomes: torch.Tensor
    cues: torch.Tensor
    trials: torch.Tensor
    mask: torch.Tensor
    subjects: list[str]
    n_responses: int
    n_cues: int = 1
    task: str = "bandit"
    rt: torch.Tensor | None = None
    q_init: float | None = None

    @property
    def has_rt(self) -> torch.Tensor:
        """(S, T) bool: real trials with a response time."""
        if self.rt is None:
            return torch.zeros_like(self.mask)
        return self.mask & ~torch.isnan(self.rt)

    @property
    def n_subjects(self) -> int:
        return self.responses.shape[0]

    @property
    def n_trials(self) -> torch.Tensor:
        """(S,) long: real trials per subject."""
        return self.mask.sum(dim=1)

    def subset(self, index) -> "ChoiceData":
        """The subjects at ``index`` (list of ints or bool mask), same padding."""
        idx = torch.as_tensor(index)
        if idx.dtype == torch.bool:
            idx = torch.nonzero(idx).flatten()
        return ChoiceData(
            responses=self.responses[idx], outcomes=self.outcomes[idx], cues=self.cues[idx],
            trials=self.trials[idx], mask=self.mask[idx],
            subjects=[self.subjects[i] for i in idx.tolist()],
            n_responses=self.n_responses, n_cues=self.n_cues, task=self.task,
            rt=None if self.rt is None else self.rt[idx], q_init=self.q_init,
        )


_ALIASES = {
    "subject": ("subject", "subjID"),
    "trial": ("trial", "trialNum"),
    "response": ("response", "choice", "keyPressed"),
    "outcome": ("outcome",),
    "cue": ("cue", "stimulus"),
    "rt": ("rt",),
}


def _find_column(header: list[str], key: str, path, line: int,
                 required: bool) -> tuple[int | None, str | None]:
    found = [(header.index(a), a) for a in _ALIASES[key] if a in header]
    if len(found) > 1:
        raise ChoiceFormatError(path, line, f"give only one of the columns {[a for _, a in found]}")
    if not found:
        if required:
            raise ChoiceFormatError(
                path, line, f"missing column {key!r} (accepted names: {list(_ALIASES[key])}; "
                            f"header: {header})"
            )
        return None, None
    return found[0]


def _int_field(text: str, path, line: int, column: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise ChoiceFormatError(path, line, f"{column}={text!r} is not an integer") from None
    if not math.isfinite(v) or v != int(v):
        raise ChoiceFormatError(path, line, f"{column}={text!r} is not an integer")
    return int(v)


def load_choices(path, n_responses: int | None = None, dtype: torch.dtype = torch.float32,
                 task: str | None = None, min_trials: int | None = None) -> ChoiceData:
    """Read a choice-data file into padded tensors (format in the module docstring).

    n_responses: number of response codes; a code outside 0..n_responses-1 ('response') or
    1..n_responses ('choice') is an error naming file and line. ``None`` infers it as the number
    seen, max code + 1 (at least 2).
    task: None detects it from the header ("gng" if it has a ``keyPressed`` column, else
    "bandit"); "reversal" must be given. min_trials: fewest trials a subject may have (default
    ``MIN_TRIALS[task]``).

    >>> d = load_choices("bandit2arm_exampleData.txt")                           # doctest: +SKIP
    >>> d.responses.shape, d.n_responses                                           # doctest: +SKIP
    (torch.Size([20, 100]), 2)
    """
    path = Path(path)
    try:
        lines = read_text(path, "a choice-data file").splitlines()  # UTF-8, a BOM dropped
    except OSError as e:
        raise ChoiceFormatError(path, None, f"cannot read file ({e.strerror})") from None
    except NotText as e:
        raise ChoiceFormatError(path, e.line, e.problem) from None
    numbered = [(i, ln) for i, ln in enumerate(lines, start=1)
                if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        raise ChoiceFormatError(path, None, "empty file: no header and no data rows")
    header_line, header_text = numbered[0]
    # Delimiter from the header: a tab wins (hBayesDM), then a comma, else runs of whitespace.
    if "\t" in header_text:
        split = lambda s: [c.strip() for c in s.split("\t")]  # noqa: E731
    elif "," in header_text:
        split = lambda s: [c.strip() for c in s.split(",")]  # noqa: E731
    else:
        split = lambda s: s.split()  # noqa: E731
    header = [h.strip().strip('"') for h in split(header_text)]
    fail = lambda line, problem: ChoiceFormatError(path, line, problem)  # noqa: E731
    field_format = rt_formats.detect(header)
    if field_format is not None:
        if task not in (None, rt_formats.FORMAT_TASK[field_format]):
            raise fail(header_line, f"a {field_format} file holds the "
                                    f"{rt_formats.FORMAT_TASK[field_format]!r} task, not {task!r}")
        parsed = rt_formats.read_rows(field_format, header, [(i, split(t)) for i, t in
                                                            numbered[1:]], fail, header_line)
        min_trials = MIN_TRIALS[parsed.task] if min_trials is None else int(min_trials)
        rt_formats.check_min_trials(parsed, min_trials, fail)
        return ChoiceData(**parsed.tensors(dtype))
    gng_cols = {"keyPressed", "trialNum", "congruentOutcome", "success"}
    if task is None:
        task = "gng" if gng_cols & set(header) else "bandit"
    if task not in TASKS:
        raise ValueError(f"task={task!r} is unknown; expected one of {TASKS}")
    if task == "gng" and "keyPressed" not in header:
        raise ChoiceFormatError(path, header_line, f"missing column 'keyPressed' (the go/no-go "
                                f"response, 0 or 1, of hBayesDM's gng format; header: {header})")
    if task != "gng" and "keyPressed" in header:
        raise ChoiceFormatError(path, header_line, f"a 'keyPressed' column (go/no-go) in a "
                                f"{task} file; load it with task='gng'")
    gng = task == "gng"
    if task == "pst":   # our columns for the PST: response 1 = the better option, cue = pair
        n_responses = 2
    if gng:
        if n_responses not in (None, 2):
            raise ValueError(f"n_responses={n_responses}: a go/no-go task has 2 responses")
        n_responses = 2
    min_trials = MIN_TRIALS[task] if min_trials is None else int(min_trials)
    allowed = OUTCOME_SETS[task]
    i_subj, _ = _find_column(header, "subject", path, header_line, True)
    i_trial, _ = _find_column(header, "trial", path, header_line, True)
    i_resp, resp_name = _find_column(header, "response", path, header_line, True)
    i_out, _ = _find_column(header, "outcome", path, header_line, True)
    i_cue, _ = _find_column(header, "cue", path, header_line, gng)
    i_rt, _ = _find_column(header, "rt", path, header_line, False)
    one_based = resp_name == "choice"  # hBayesDM convention
    if len(numbered) == 1:
        raise ChoiceFormatError(path, header_line, "empty file: a header but no data rows")

    per_subject: dict[str, list[tuple[int, int, int, float, int, float]]] = {}
    for lineno, text in numbered[1:]:
        row = [c.strip().strip('"') for c in split(text)]
        if len(row) < len(header):
            raise ChoiceFormatError(path, lineno,
                                    f"{len(row)} fields, expected {len(header)} ({header})")
        subj = row[i_subj]
        trial = _int_field(row[i_trial], path, lineno, "trial")
        code = _int_field(row[i_resp], path, lineno, resp_name)
        if one_based:
            if code < 1:
                raise ChoiceFormatError(
                    path, lineno, f"unknown response code choice={code}: 'choice' is 1-based "
                                  f"(hBayesDM), expected >= 1"
                )
            code -= 1
        elif code < 0 or (gng and code > 1):
            valid = "0 (no-go) or 1 (go)" if gng else "a 0-based code >= 0"
            raise ChoiceFormatError(path, lineno, f"unknown response code {resp_name}={code}: "
                                                  f"expected {valid}")
        if n_responses is not None and code >= n_responses:
            shown = code + 1 if one_based else code
            valid = f"1..{n_responses}" if one_based else f"0..{n_responses - 1}"
            raise ChoiceFormatError(path, lineno, f"unknown response code {resp_name}={shown}; "
                                                  f"expected {valid}")
        try:
            outcome = float(row[i_out])
        except ValueError:
            raise ChoiceFormatError(path, lineno,
                                    f"outcome={row[i_out]!r} is not numeric") from None
        if not math.isfinite(outcome):
            raise ChoiceFormatError(path, lineno, f"outcome={row[i_out]!r} is not a finite number")
        if allowed is not None and outcome not in allowed:
            raise ChoiceFormatError(path, lineno, f"outcome={row[i_out]!r} is outside the {task} "
                                    f"task's outcomes {{{', '.join(f'{a:g}' for a in allowed)}}}")
        cue = 0
        if i_cue is not None:
            cue = _int_field(row[i_cue], path, lineno, "cue")
            if gng:
                if not 1 <= cue <= 4:
                    raise ChoiceFormatError(path, lineno, f"cue={cue} is outside 1..4 (the four "
                                            f"go/no-go cues, 1-based as in hBayesDM)")
                cue -= 1
            elif cue < 0 or (task == "pst" and cue > 2):
                raise ChoiceFormatError(path, lineno, f"cue={cue} must be a 0-based code >= 0"
                                        + (" and a PST pair 0..2 (AB, CD, EF)"
                                           if task == "pst" else ""))
        rows = per_subject.setdefault(subj, [])
        if rows and trial <= rows[-1][0]:
            raise ChoiceFormatError(
                path, lineno,
                f"trials out of order for subject {subj!r}: trial {trial} after trial "
                f"{rows[-1][0]} (line {rows[-1][4]}); trials must increase within a subject",
            )
        rt = math.nan
        if i_rt is not None:
            rt = rt_formats.parse_rt(row[i_rt], lineno, subj, fail)
        rows.append((trial, code, cue, outcome, lineno, rt))

    subjects = list(per_subject)
    for subj, rows in per_subject.items():
        if len(rows) < min_trials:
            raise ChoiceFormatError(path, rows[0][4], f"subject {subj!r} has {len(rows)} trial(s); "
                                    f"a {task} subject needs at least {min_trials} "
                                    f"(min_trials={min_trials})")
    S, T = len(subjects), max(len(r) for r in per_subject.values())
    responses = torch.zeros(S, T, dtype=torch.long)
    cues = torch.zeros(S, T, dtype=torch.long)
    trials = torch.zeros(S, T, dtype=torch.long)
    outcomes = torch.zeros(S, T, dtype=dtype)
    mask = torch.zeros(S, T, dtype=torch.bool)
    for s, subj in enumerate(subjects):
        rows = per_subject[subj]
        L = len(rows)
        trials[s, :L] = torch.tensor([r[0] for r in rows])
        responses[s, :L] = torch.tensor([r[1] for r in rows])
        cues[s, :L] = torch.tensor([r[2] for r in rows])
        outcomes[s, :L] = torch.tensor([r[3] for r in rows], dtype=dtype)
        mask[s, :L] = True
    rt = None
    if i_rt is not None:
        rt = torch.full((S, T), math.nan, dtype=torch.float64)
        for s, subj in enumerate(subjects):
            rt[s, :len(per_subject[subj])] = torch.tensor([r[5] for r in per_subject[subj]],
                                                          dtype=torch.float64)
        rt_formats.check_seconds(rt, lambda problem: fail(None, problem))
    if n_responses is None:
        n_responses = max(2, int(responses.max()) + 1)
    return ChoiceData(
        responses=responses, outcomes=outcomes, cues=cues, trials=trials, mask=mask,
        subjects=subjects, n_responses=int(n_responses),
        n_cues=4 if gng else 3 if task == "pst" else int(cues.max()) + 1, task=task, rt=rt,
    )


def choice_data_from_tensors(
    responses: torch.Tensor,
    outcomes: torch.Tensor,
    n_responses: int,
    cues: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    subjects: list[str] | None = None,
    task: str = "bandit",
    n_cues: int | None = None,
) -> ChoiceData:
    """Wrap (S, T) tensors (e.g. simulated choices) as ChoiceData; trials numbered 0..T-1.
    Response times: ``dataclasses.replace(data, rt=..., q_init=...)`` (rt (S, T) float64
    seconds, NaN for none)."""
    S, T = responses.shape
    cues = torch.zeros(S, T, dtype=torch.long) if cues is None else cues.long()
    mask = torch.ones(S, T, dtype=torch.bool) if mask is None else mask.bool()
    return ChoiceData(
        responses=responses.long(), outcomes=outcomes, cues=cues,
        trials=torch.arange(T).expand(S, T).clone(), mask=mask,
        subjects=subjects if subjects is not None else [f"s{i}" for i in range(S)],
        n_responses=int(n_responses),
        n_cues=n_cues if n_cues is not None else (int(cues.max()) + 1 if cues.numel() else 1),
        task=task,
    )
