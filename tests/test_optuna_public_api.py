"""zltorch uses only Optuna's public API: no private module (``optuna.storages._heartbeat``), no
private attribute of a study or trial (``study._storage``, ``trial._trial_id``), nothing set on a
study object.  A minor Optuna release may change any of those without notice."""

from __future__ import annotations

import io
import re
import tokenize
from pathlib import Path

PKG = Path(__file__).resolve().parent.parent / "zltorch"

PRIVATE = [
    (re.compile(r"\boptuna(\.[A-Za-z_][A-Za-z0-9_]*)*\._[A-Za-z]"), "private Optuna module/name"),
    (re.compile(r"\bfrom optuna[\w.]* import (\( )?_[A-Za-z]"), "private Optuna name"),
    (re.compile(r"\._(storage|study_id|trial_id|cached_frozen_trial|optimize_lock)\b"),
     "private attribute of an Optuna object"),
    (re.compile(r"\bstudy\._?[A-Za-z]\w* =(?!=)"), "attribute set on a study"),
    (re.compile(r"\bsetattr \( study\b"), "attribute set on a study"),
]


def code_lines(text: str) -> dict[int, str]:
    """The source's lines as code tokens only: strings and comments dropped (docstrings may name
    the private API they avoid), names joined by '.' without spaces."""
    skip = {tokenize.STRING, tokenize.COMMENT, getattr(tokenize, "FSTRING_MIDDLE", -1)}
    lines: dict[int, list[str]] = {}
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type not in skip and tok.string.strip():
            lines.setdefault(tok.start[0], []).append(tok.string)
    return {n: re.sub(r" ?\. ?", ".", " ".join(parts)) for n, parts in lines.items()}


def _flag(code: str) -> list[str]:
    return [what for pattern, what in PRIVATE if pattern.search(code)]


def test_no_private_optuna_api_in_the_package():
    hits = []
    for path in sorted(PKG.rglob("*.py")):
        text = path.read_text()
        source = text.splitlines()
        for n, code in code_lines(text).items():
            for what in _flag(code):
                hits.append(f"{path.relative_to(PKG.parent)}:{n}: {what}: {source[n - 1].strip()}")
    assert not hits, "private Optuna API:\n" + "\n".join(hits)


def test_the_check_catches_what_it_should():
    bad = ["from optuna.storages._heartbeat import is_heartbeat_enabled",
           "from optuna.study import _optimize",
           "study._storage.set_trial_user_attr(t._trial_id, 'x', 1)",
           "optuna.storages._heartbeat.fail_stale_trials(study)",
           "study._last_round_stats = stats",
           "study.last_round_stats = stats",
           "setattr(study, 'x', 1)"]
    for line in bad:
        assert _flag(code_lines(line + "\n")[1]), line
    good = ["optuna.storages.fail_stale_trials(study)", "study.tell(t.number, state=FAIL)",
            "study.set_user_attr('alive:h:1', 0.0)", "x = 1  # study._storage is private",
            "y = 'not trial._trial_id'", "ok = study.direction == d"]
    for line in good:
        assert not _flag(code_lines(line + "\n").get(1, "")), line
