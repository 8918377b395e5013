"""The package's layers only point down (docs/architecture.md): every import of zltorch, at the
top of a module or inside a function, read with ast, may only name a lower layer (or its own
unit), the kernels are a leaf, and no chain of imports between modules closes a circle."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "zltorch"

#: The layer of each top-level unit of zltorch (a module or a subpackage); a unit may import only
#: units of a LOWER layer.  "kernels" is a leaf: it imports nothing of zltorch outside kernels/.
LAYERS = {
    "params": 0, "kernels": 0, "stats": 0, "inputs": 0, "outputs": 0, "moved": 0, "cli": 1,
    "tables": 1,
    "network": 1, "arena": 1, "studies": 2,
    "network_move": 2,
    "module": 3, "agents": 3,
    "paradigms": 4, "loop_kernel": 4, "paramfile": 4, "reference": 4,
    "experiment": 5,
    "diagnostics": 6, "envs": 6, "search": 6,
    "fit": 7,
    "__init__": 8,
}
LEAVES = {"kernels"}

#: Inside fit/ the same rule, one level down: data below models below inference below tuning.
#: ``_compat`` (the aliases of the 0.1 paths) names its targets as strings and imports nothing.
FIT_LAYERS = {"_compat": 0, "data": 1, "models": 2, "inference": 3, "tuning": 4, "__init__": 5}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _fit_unit(module: str) -> str:
    """The sub-package of zltorch.fit that a module of fit/ belongs to."""
    parts = module.split(".")
    return parts[2] if len(parts) > 2 else "__init__"


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported zltorch module) for every import in the file, wherever it is."""
    mod = _module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[:len(pkg.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("zltorch"):
                continue
            # "from . import x" / "from .pkg import mod" may name modules: keep the deepest one
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((node.lineno, sub if _is_module(sub) else target))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.startswith("zltorch")]
    return out


def _is_module(name: str) -> bool:
    p = ROOT.parent.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


FILES = sorted(ROOT.rglob("*.py"))


def test_every_unit_has_a_layer():
    units = {_unit(_module_name(p)) for p in FILES}
    missing = sorted(units - set(LAYERS))
    assert not missing, f"give these units a layer in LAYERS: {missing}"


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT.parent)))
def test_imports_point_down(path):
    me = _unit(_module_name(path))
    bad = []
    for line, target in _imports(path):
        them = _unit(target)
        if them == me:
            continue
        if me in LEAVES:
            bad.append(f"line {line}: {target} (a leaf imports nothing of zltorch)")
        elif LAYERS[them] >= LAYERS[me]:
            bad.append(f"line {line}: {target} (layer {LAYERS[them]} >= {me}'s {LAYERS[me]})")
    assert not bad, f"{path.relative_to(ROOT.parent)} imports up or across: " + "; ".join(bad)


FIT_FILES = [p for p in FILES if _unit(_module_name(p)) == "fit"]


def test_every_fit_unit_has_a_layer():
    units = {_fit_unit(_module_name(p)) for p in FIT_FILES}
    missing = sorted(units - set(FIT_LAYERS))
    assert not missing, f"give these parts of fit/ a layer in FIT_LAYERS: {missing}"


@pytest.mark.parametrize("path", FIT_FILES, ids=lambda p: str(p.relative_to(ROOT.parent)))
def test_fit_imports_point_down(path):
    me = _fit_unit(_module_name(path))
    bad = []
    for line, target in _imports(path):
        if _unit(target) != "fit":
            continue
        them = _fit_unit(target)
        if them != me and FIT_LAYERS[them] >= FIT_LAYERS[me]:
            bad.append(f"line {line}: {target} ({them} is not below {me})")
    assert not bad, f"{path.relative_to(ROOT.parent)} imports up or across in fit/: " + \
        "; ".join(bad)


def test_no_import_circle_between_modules():
    graph = {}
    for p in FILES:
        me = _module_name(p)
        graph[me] = {t for _, t in _imports(p) if t != me}
    # Tarjan's strongly connected components
    index, low, stack, on, comps, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    assert not comps, f"import circles: {comps}"


def _package(module: str, path: Path | None = None) -> str:
    """The package a module belongs to (a package's __init__ is its own)."""
    if path is not None and path.name == "__init__.py":
        return module
    if _is_module(module) and (ROOT.parent.joinpath(*module.split(".")) / "__init__.py").is_file():
        return module
    return module.rsplit(".", 1)[0]


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT.parent)))
def test_no_private_name_crosses_a_package(path):
    """A name with a leading underscore is its package's own: another package may not import it
    (it would depend on what the owner may change without notice)."""
    me = _package(_module_name(path), path)
    mod = _module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    bad = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            base = pkg.split(".")[:len(pkg.split(".")) - (node.level - 1)]
            target = ".".join(base + ([node.module] if node.module else []))
        else:
            target = node.module or ""
        if not target.startswith("zltorch") or _package(target) == me:
            continue
        bad += [f"line {node.lineno}: {a.name} from {target}" for a in node.names
                if a.name.startswith("_") and not a.name.startswith("__")]
    assert not bad, f"{path.relative_to(ROOT.parent)} imports private names: " + "; ".join(bad)
