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
    from zltorch.fit.inference.result import FitResult
    from zltorch.fit.inference.zl_fit import fit_zl as fz
    from zltorch.fit.models.zl.likelihood import zl_loglik as zll
    from zltorch.fit.tuning.choice_scoring import ChoiceTaskScorer as CTS
    assert (ChoiceDesign, ChoiceTaskScorer, ZLFit, fit_zl, zl_loglik) == (CD, CTS, FitResult, fz,
                                                                          zll)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import zltorch.fit.likelihood as old
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        old.nothing_here


def test_zlfit_is_fitresult_with_its_old_names_warning():
    """0.2: one result type; ZLFit, its bound / iters / trial_logp and heldout_loglik(mask) stay
    one release as aliases that warn."""
    import torch

    from zltorch.fit.data.choices import choice_data_from_tensors
    from zltorch.fit.inference import zl_fit
    from zltorch.fit.inference.result import FitResult

    with pytest.warns(DeprecationWarning, match="FitResult"):
        assert zl_fit.ZLFit is FitResult
    g = torch.Generator().manual_seed(0)
    d = choice_data_from_tensors(torch.randint(0, 2, (2, 12), generator=g),
                                 torch.randint(0, 2, (2, 12), generator=g).double(), 2)
    fit, = zl_fit.fit_zl(d, names=("temperature",), n_starts=1, iters=0)
    test = torch.zeros(2, 12, dtype=torch.bool)
    test[:, 8:] = True
    with pytest.warns(DeprecationWarning, match="at_bound"):
        assert fit.bound is fit.at_bound
    with pytest.warns(DeprecationWarning, match="n_iter"):
        assert fit.iters == fit.n_iter == 0
    with pytest.warns(DeprecationWarning, match="trial_logprobs"):
        assert fit.trial_logp is fit.trial_logprobs(d)
    with pytest.warns(DeprecationWarning, match="heldout_loglik"):
        old = fit.heldout_loglik(test)
    assert torch.equal(old, fit.heldout_loglik(d, test))
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        fit.nothing


def test_old_models_module_names_are_the_package_names():
    import zltorch.fit.models as pkg
    from zltorch.fit.models import delta_rule
    for name in delta_rule.__all__:
        assert getattr(pkg, name) is getattr(delta_rule, name)


def test_an_unknown_old_name_is_not_an_alias():
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("zltorch.fit.no_such_module")
