"""Fitting choice data and tuning the ZL network, in four layers, each importing only the ones
before it (tests/test_imports.py):

* :mod:`zltorch.fit.data`: choice files and their formats, the task designs, reference learning
  curves, the success curves of choice data;
* :mod:`zltorch.fit.models`: the ChoiceModel base and the registry of every model, the
  delta-rule family (rw, rw2, gng) and :mod:`zltorch.fit.models.zl`, the ZL choice model;
* :mod:`zltorch.fit.inference`: Newton, ML/MAP with SEs, the ZL fit, group EM with iBIC,
  posterior predictive checks, parameter and model recovery;
* :mod:`zltorch.fit.tuning`: tune.py's Optuna study of the ZL network (objectives, report).

The Optuna plumbing shared with the controller search is :mod:`zltorch.studies`; the controller
search is :mod:`zltorch.search`.  The command-line entry points are in fitting/.  The module
paths of zltorch 0.1 (``zltorch.fit.likelihood``, ...) still import, with a DeprecationWarning
(:mod:`zltorch.fit._compat`)."""

from ._compat import MOVED as _MOVED, install as _install

_install()


def __getattr__(name: str):
    # ``zltorch.fit.likelihood`` as an attribute, before anything imported it
    if name in _MOVED:
        import importlib
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
