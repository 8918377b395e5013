"""The documentation stands on its own (issue 10 item 7): README.md and docs/ name no file outside
the repository, and neither they nor any script's --help speak of one particular machine."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: Words about the machine the project was developed on ("this 2-core machine", ...).
MACHINE = re.compile(r"this (2-core|two-core)|(this|the|an|on the) (shared |idle |busy )?machine"
                     r"(?! learning)|machine is shared|busy machine", re.IGNORECASE)
#: References to files outside the repository.
OUTSIDE = re.compile(r"\.\./|shared/(notes|data|seeds)|reading notes|/work/|reading-the-paper")


@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_docs_name_no_file_outside_the_repository(path):
    hits = [f"{path.name}:{i}: {line.strip()}" for i, line in
            enumerate(path.read_text().splitlines(), start=1) if OUTSIDE.search(line)]
    assert not hits, "\n".join(hits)


def test_readme_speaks_of_no_particular_machine():
    text = (ROOT / "README.md").read_text()
    hits = [line for line in text.splitlines() if MACHINE.search(line)]
    assert not hits, "\n".join(hits)


def test_readme_says_where_the_hbayesdm_files_come_from():
    text = (ROOT / "README.md").read_text()
    assert "hBayesDM" in text and "extdata" in text and "GPL-3" in text and "not shipped" in text


def test_r_numbers_are_explained_in_the_docs():
    """docs/model.md says what R1-R23 are, and every R-number cited in docs/ is one of them."""
    model = (ROOT / "docs" / "model.md").read_text()
    listed = set(re.findall(r"^\| (R\d+) \|", model, re.MULTILINE))
    assert listed == {f"R{i}" for i in range(1, 24)}, sorted(listed)
    for path in DOCS:
        cited = set(re.findall(r"\bR(\d+)\b", path.read_text()))
        assert {f"R{c}" for c in cited} <= listed, (path.name, sorted(cited))
