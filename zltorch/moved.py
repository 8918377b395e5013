"""The module paths that zltorch 0.2 renamed outside ``zltorch.fit`` (CHANGELOG.md), kept one
release as aliases that warn: importing ``zltorch.move`` warns once (DeprecationWarning) and gives
``zltorch.network_move`` itself, so every attribute is the same object.  ``zltorch/__init__.py``
installs the finder; no file is left at the old paths (as zltorch.fit._compat does for fit/)."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings

__all__ = ["RENAMED", "install"]

#: old module -> new module (names that explain themselves: the network's one move, the
#: compiled loop's C bindings, the batched move loop and its compiled version)
RENAMED: dict[str, str] = {
    "zltorch.move": "zltorch.network_move",
    "zltorch.loop": "zltorch.loop_kernel",
    "zltorch.experiment.moves": "zltorch.experiment.move_loop",
    "zltorch.experiment.compiled": "zltorch.experiment.compiled_loop",
}


class _Loader(importlib.abc.Loader):
    def create_module(self, spec):
        return None

    def exec_module(self, module):
        # the import system returns what sys.modules holds under the name after exec_module
        new = RENAMED[module.__name__]
        warnings.warn(f"{module.__name__} was renamed {new} in zltorch 0.2; the old path goes in "
                      f"a later release (CHANGELOG.md)", DeprecationWarning, stacklevel=3)
        sys.modules[module.__name__] = importlib.import_module(new)


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname in RENAMED:
            return importlib.machinery.ModuleSpec(fullname, _Loader())
        return None


def install() -> None:
    """Put the finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
