"""The import paths of zltorch 0.1 (one flat ``zltorch.fit``) as aliases of their new modules,
kept for the 0.2 releases (CHANGELOG.md): importing ``zltorch.fit.likelihood`` warns once
(DeprecationWarning) and gives the new module itself, so every attribute is the same object.

A module that was split (likelihood, choice_task) is given as a read-only view over its new
modules: an attribute is looked up in each, in order.  No file is left at the old paths; the
aliases are resolved by :class:`AliasFinder`, a ``sys.meta_path`` finder that
``zltorch/fit/__init__.py`` installs."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings

__all__ = ["MOVED", "AliasFinder", "install", "resolve"]

#: old module (under zltorch.fit) -> its new module(s); a split module lists each part, the
#: first holding the old docstring.  (``zltorch.fit.models`` is a package now that re-exports
#: every public name of the old module, so it needs no alias.)  zltorch.fit.rw keeps only
#: split_trials: its fitting API (rw_loglik, fit_rw, heldout_loglik, simulate_rw) was removed in
#: 0.2 for the model ``rw`` of the registry (CHANGELOG.md).
MOVED: dict[str, tuple[str, ...]] = {
    "choices": ("zltorch.fit.data.choices",),
    "tasks": ("zltorch.fit.data.designs",),
    "curves": ("zltorch.fit.data.curves",),
    "choice_task": ("zltorch.fit.data.success", "zltorch.fit.tuning.choice_scoring"),
    "closed_form": ("zltorch.fit.models.closed_form",),
    "zl_space": ("zltorch.fit.models.zl.spec",),
    "zl_rule": ("zltorch.fit.models.zl.rule",),
    "zl_gng": ("zltorch.fit.models.zl.gng",),
    "zl_backend": ("zltorch.fit.models.zl.backend",),
    "fused": ("zltorch.fit.models.zl.fused",),
    "likelihood": ("zltorch.fit.models.zl.likelihood", "zltorch.fit.inference.zl_fit"),
    "zl_newton": ("zltorch.fit.models.zl.scores",),
    "zl_simulate": ("zltorch.fit.models.zl.simulate",),
    "zl_model": ("zltorch.fit.models.zl.model",),
    "newton": ("zltorch.fit.inference.newton",),
    "ml": ("zltorch.fit.inference.ml",),
    "group": ("zltorch.fit.inference.em",),
    "ppc": ("zltorch.fit.inference.ppc",),
    "model_recovery": ("zltorch.fit.inference.recovery",),
    "recovery": ("zltorch.fit.inference.zl_recovery",),
    "rw": ("zltorch.fit.data.splits",),   # split_trials; the rest of rw's API is gone
    "objectives": ("zltorch.fit.tuning.objectives",),
    "optuna_study": ("zltorch.fit.tuning.study",),
    "tune_report": ("zltorch.fit.tuning.report",),
    "ask_tell": ("zltorch.studies.ask_tell",),
    "storage": ("zltorch.studies.storage",),
    "dimension": ("zltorch.studies.dimension",),
    "search_space": ("zltorch.studies.search_space",),
    "controller_search": ("zltorch.search.evaluate",),
    "search_study": ("zltorch.search.study",),
}

_PREFIX = "zltorch.fit."


class _SplitModule(types.ModuleType):
    """The old module of a split: each attribute from the first new module that has it."""

    def __init__(self, name: str, parts: list[types.ModuleType]):
        super().__init__(name, parts[0].__doc__)
        self._parts = parts
        self.__all__ = [n for p in parts for n in getattr(p, "__all__", ())]

    def __getattr__(self, attr: str):
        for part in self.__dict__.get("_parts", ()):
            if hasattr(part, attr):
                return getattr(part, attr)
        raise AttributeError(f"module {self.__name__!r} has no attribute {attr!r}")

    def __dir__(self):
        return sorted({n for p in self._parts for n in dir(p)})


def resolve(old: str) -> types.ModuleType:
    """The module an old name (``"likelihood"`` or ``"zltorch.fit.likelihood"``) stands for,
    with the DeprecationWarning that names its new path."""
    short = old[len(_PREFIX):] if old.startswith(_PREFIX) else old
    targets = MOVED[short]
    warnings.warn(f"{_PREFIX}{short} moved to {' and '.join(targets)} in zltorch 0.2; the old "
                  f"path goes in a later release (CHANGELOG.md)", DeprecationWarning,
                  stacklevel=3)
    parts = [importlib.import_module(t) for t in targets]
    return parts[0] if len(parts) == 1 else _SplitModule(_PREFIX + short, parts)


class _AliasLoader(importlib.abc.Loader):
    def create_module(self, spec):
        return None     # a plain module, replaced in sys.modules by exec_module

    def exec_module(self, module):
        # the import system returns whatever sys.modules holds under the name after exec_module,
        # so the old name ends up bound to the new module object itself
        sys.modules[module.__name__] = resolve(module.__name__)


class AliasFinder(importlib.abc.MetaPathFinder):
    """Finds ``zltorch.fit.<old module>`` for every old module of :data:`MOVED`."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname.startswith(_PREFIX) and fullname[len(_PREFIX):] in MOVED:
            return importlib.machinery.ModuleSpec(fullname, _AliasLoader())
        return None


def install() -> None:
    """Put one :class:`AliasFinder` on ``sys.meta_path`` (idempotent)."""
    if not any(isinstance(f, AliasFinder) for f in sys.meta_path):
        sys.meta_path.append(AliasFinder())
