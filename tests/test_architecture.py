"""docs/architecture.md is the map of the code: its tree names every module of zltorch/ (a
package by its folder, each other module by its file, one line of what it holds), and nothing
that is not there."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"

#: an entry of the tree: two-space indentation per level, a module or a folder, then its line
ENTRY = re.compile(r"^(?P<indent>(?:  )+)(?P<name>[\w.]+(?:\.py|/))(?:\s{2,}\S|\s*$)")


def _tree_paths(text: str) -> set[str]:
    """The paths (relative to zltorch/) that the ``zltorch/`` tree of the document names."""
    block = text.split("```\nzltorch/\n", 1)[1].split("```", 1)[0]
    paths, stack = set(), []
    for line in block.splitlines():
        m = ENTRY.match(line)
        if not m or len(m["indent"]) > 2 * 6:
            continue          # a description's continuation line
        depth = len(m["indent"]) // 2 - 1
        if depth > len(stack):
            continue          # deeper than a folder: prose, not an entry
        del stack[depth:]
        name = m["name"]
        path = "/".join(stack + [name.rstrip("/")])
        if name.endswith("/"):
            stack.append(name.rstrip("/"))
            paths.add(path + "/__init__.py")
        else:
            paths.add(path)
    return paths


def _modules() -> set[str]:
    pkg = ROOT / "zltorch"
    return {str(p.relative_to(pkg)) for p in pkg.rglob("*.py")}


def test_every_module_is_on_the_map():
    missing = sorted(_modules() - _tree_paths(DOC.read_text(encoding="utf-8")))
    assert not missing, f"docs/architecture.md does not name: {missing}"


def test_the_map_names_no_module_that_is_gone():
    gone = sorted(_tree_paths(DOC.read_text(encoding="utf-8")) - _modules())
    assert not gone, f"docs/architecture.md names modules that do not exist: {gone}"


def test_the_reader_sees_a_missing_module():
    text = "```\nzltorch/\n  a/           a package:\n    b.py         one module\n```\n"
    assert _tree_paths(text) == {"a/__init__.py", "a/b.py"}
    assert "a/c.py" not in _tree_paths(text)
