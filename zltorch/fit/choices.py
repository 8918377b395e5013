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

Example data: hBayesDM's ``bandit2arm_exampleData.txt`` (Ahn, Haines & Zhang 2017; 20 subjects x
100 trials), from the ``extdata`` folder of the hBayesDM package (GPL-3, not shipped; README).
A UTF-8 byte-order mark at the start of the file is accepted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch

__all__ = ["ChoiceFormatError", "ChoiceData", "load_choices", "choice_data_from_tensors"]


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
    """

    responses: torch.Tensor
    outcomes: torch.Tensor
    cues: torch.Tensor
    trials: torch.Tensor
    mask: torch.Tensor
    subjects: list[str]
    n_responses: int
    n_cues: int = 1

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
            n_responses=self.n_responses, n_cues=self.n_cues,
        )


_ALIASES = {
    "subject": ("subject", "subjID"),
    "trial": ("trial",),
    "response": ("response", "choice"),
    "outcome": ("outcome",),
    "cue": ("cue", "stimulus"),
}


def _find_column(header: list[str], key: str, path, line: int, required: bool) -> tuple[int | None, str | None]:
    found = [(header.index(a), a) for a in _ALIASES[key] if a in header]
    if len(found) > 1:
        raise ChoiceFormatError(path, line, f"give only one of the columns {[a for _, a in found]}")
    if not found:
        if required:
            raise ChoiceFormatError(
                path, line, f"missing column {key!r} (accepted names: {list(_ALIASES[key])}; header: {header})"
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


def load_choices(path, n_responses: int | None = None, dtype: torch.dtype = torch.float32) -> ChoiceData:
    """Read a choice-data file into padded tensors (format in the module docstring).

    n_responses: number of response codes; a code outside 0..n_responses-1 ('response') or
    1..n_responses ('choice') is an error naming file and line. ``None`` infers it as the number
    seen, max code + 1 (at least 2).

    >>> d = load_choices("bandit2arm_exampleData.txt")                           # doctest: +SKIP
    >>> d.responses.shape, d.n_responses                                           # doctest: +SKIP
    (torch.Size([20, 100]), 2)
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()  # a byte-order mark is dropped
    except OSError as e:
        raise ChoiceFormatError(path, None, f"cannot read file ({e.strerror})") from None
    numbered = [(i, ln) for i, ln in enumerate(lines, start=1) if ln.strip() and not ln.lstrip().startswith("#")]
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
    i_subj, _ = _find_column(header, "subject", path, header_line, True)
    i_trial, _ = _find_column(header, "trial", path, header_line, True)
    i_resp, resp_name = _find_column(header, "response", path, header_line, True)
    i_out, _ = _find_column(header, "outcome", path, header_line, True)
    i_cue, _ = _find_column(header, "cue", path, header_line, False)
    one_based = resp_name == "choice"  # hBayesDM convention
    if len(numbered) == 1:
        raise ChoiceFormatError(path, header_line, "empty file: a header but no data rows")

    per_subject: dict[str, list[tuple[int, int, int, float, int]]] = {}
    for lineno, text in numbered[1:]:
        row = [c.strip().strip('"') for c in split(text)]
        if len(row) < len(header):
            raise ChoiceFormatError(path, lineno, f"{len(row)} fields, expected {len(header)} ({header})")
        subj = row[i_subj]
        trial = _int_field(row[i_trial], path, lineno, "trial")
        code = _int_field(row[i_resp], path, lineno, resp_name)
        if one_based:
            if code < 1:
                raise ChoiceFormatError(
                    path, lineno, f"unknown response code choice={code}: 'choice' is 1-based (hBayesDM), expected >= 1"
                )
            code -= 1
        elif code < 0:
            raise ChoiceFormatError(path, lineno, f"unknown response code response={code}: "
                                                  f"expected a 0-based code >= 0")
        if n_responses is not None and code >= n_responses:
            shown = code + 1 if one_based else code
            valid = f"1..{n_responses}" if one_based else f"0..{n_responses - 1}"
            raise ChoiceFormatError(path, lineno, f"unknown response code {resp_name}={shown}; expected {valid}")
        try:
            outcome = float(row[i_out])
        except ValueError:
            raise ChoiceFormatError(path, lineno, f"outcome={row[i_out]!r} is not numeric") from None
        if not math.isfinite(outcome):
            raise ChoiceFormatError(path, lineno, f"outcome={row[i_out]!r} is not a finite number")
        cue = 0
        if i_cue is not None:
            cue = _int_field(row[i_cue], path, lineno, "cue")
            if cue < 0:
                raise ChoiceFormatError(path, lineno, f"cue={cue} must be a 0-based code >= 0")
        rows = per_subject.setdefault(subj, [])
        if rows and trial <= rows[-1][0]:
            raise ChoiceFormatError(
                path, lineno,
                f"trials out of order for subject {subj!r}: trial {trial} after trial {rows[-1][0]} "
                f"(line {rows[-1][4]}); trials must increase within a subject",
            )
        rows.append((trial, code, cue, outcome, lineno))

    subjects = list(per_subject)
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
    if n_responses is None:
        n_responses = max(2, int(responses.max()) + 1)
    return ChoiceData(
        responses=responses, outcomes=outcomes, cues=cues, trials=trials, mask=mask,
        subjects=subjects, n_responses=int(n_responses), n_cues=int(cues.max()) + 1,
    )


def choice_data_from_tensors(
    responses: torch.Tensor,
    outcomes: torch.Tensor,
    n_responses: int,
    cues: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    subjects: list[str] | None = None,
) -> ChoiceData:
    """Wrap (S, T) tensors (e.g. simulated choices) as ChoiceData; trials numbered 0..T-1."""
    S, T = responses.shape
    cues = torch.zeros(S, T, dtype=torch.long) if cues is None else cues.long()
    mask = torch.ones(S, T, dtype=torch.bool) if mask is None else mask.bool()
    return ChoiceData(
        responses=responses.long(), outcomes=outcomes, cues=cues,
        trials=torch.arange(T).expand(S, T).clone(), mask=mask,
        subjects=subjects if subjects is not None else [f"s{i}" for i in range(S)],
        n_responses=int(n_responses), n_cues=int(cues.max()) + 1 if cues.numel() else 1,
    )
