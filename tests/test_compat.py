"""The module paths of zltorch 0.1 (flat zltorch.fit) still import in 0.2, with a
DeprecationWarning, and give the same objects as the new modules (zltorch/fit/_compat.py)."""

from __future__ import annotations

import importlib
import sys
import warnings

import pytest

from zltorch.fit._compat import MOVED

ROOT_FIT = importlib.import_module("zltorch.fit").__path__[0]


def test_no_file_left_at_an_old_path():
    from pathlib import Path
    left = [name for name in MOVED if (Path(ROOT_FIT) / f"{name}.py").exists()]
    assert not left, f"stub files at the old paths: {left}"


@pytest.mark.parametrize("old", sorted(MOVED))
def test_old_path_warns_and_gives_the_new_objects(old):
    sys.modules.pop(f"zltorch.fit.{old}", None)   # as if imported for the first time
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mod = importlib.import_module(f"zltorch.fit.{old}")
    dep = [w for w in caught if issubclass(w.category, DeprecationWarning)]
    assert len(dep) == 1 and MOVED[old][0] in str(dep[0].message), [str(w.message) for w in dep]
    news = [importlib.import_module(t) for t in MOVED[old]]
    if len(news) == 1:
        assert mod is news[0]
    for new in news:
        for name in getattr(new, "__all__", ()):
            assert getattr(mod, name) is getattr(new, name), f"{old}.{name}"


def test_split_modules_keep_every_name():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from zltorch.fit.choice_task import ChoiceDesign, ChoiceTaskScorer
        from zltorch.fit.likelihood import ZLFit, fit_zl, zl_loglik
    from zltorch.fit.data.success import ChoiceDesign as CD
    from zltorch.fit.inference.zl_fit import ZLFit as ZF, fit_zl as fz
    from zltorch.fit.models.zl.likelihood import zl_loglik as zll
    from zltorch.fit.tuning.choice_scoring import ChoiceTaskScorer as CTS
    assert (ChoiceDesign, ChoiceTaskScorer, ZLFit, fit_zl, zl_loglik) == (CD, CTS, ZF, fz, zll)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import zltorch.fit.likelihood as old
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        old.nothing_here


def test_old_models_module_names_are_the_package_names():
    import zltorch.fit.models as pkg
    from zltorch.fit.models import delta_rule
    for name in delta_rule.__all__:
        assert getattr(pkg, name) is getattr(delta_rule, name)


def test_an_unknown_old_name_is_not_an_alias():
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("zltorch.fit.no_such_module")
