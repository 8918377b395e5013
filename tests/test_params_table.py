"""The one parameter table (zltorch.params.PARAMS) and what is derived from it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from zltorch.fit.models.zl.likelihood import FIT_SPACE
from zltorch.params import (
    KERNEL_PARAMS,
    NUMERIC_FIELDS,
    OPTION_FIELDS,
    PARAMS,
    RANGES,
    TensorParams,
    ZLOptions,
    ZLParams,
    kernel_header,
)
from zltorch.search.evaluate import ZL_SPACE
from zltorch.studies.search_space import DEFAULT_SPACE

HEADER = Path(__file__).resolve().parents[1] / "zltorch" / "kernels" / "zl_params.h"


def test_generated_kernel_header_is_current():
    """kernels/zl_params.h is what the table generates (python -m zltorch.params)."""
    assert HEADER.read_text() == kernel_header()


def test_fields_checks_and_tensors_come_from_the_table():
    names = [p.name for p in PARAMS]
    assert [f.name for f in dataclasses.fields(ZLParams)] == names
    assert ZLParams().to_dict() == {p.name: p.default for p in PARAMS}
    assert set(NUMERIC_FIELDS) | set(OPTION_FIELDS) == set(names)
    assert set(RANGES) == set(NUMERIC_FIELDS)
    assert [f.name for f in dataclasses.fields(ZLOptions)] == list(OPTION_FIELDS)
    assert [f.name for f in dataclasses.fields(TensorParams)] == list(NUMERIC_FIELDS) + ["options"]
    assert set(KERNEL_PARAMS) <= set(NUMERIC_FIELDS)
    tp = ZLParams(mu=torch.tensor([0.3, 0.4])).as_tensors(2)
    assert tp.options == ZLParams().options() and tp.mu.shape == (2,)


def test_one_set_of_fitting_bounds():
    """Optuna's default space and the gradient fit share each dimension (same object)."""
    for d in DEFAULT_SPACE:
        assert FIT_SPACE[d.field] is d
    row = {p.name: p for p in PARAMS}
    for name, d in FIT_SPACE.items():
        if name in row:
            assert d.bounds == (row[name].fit.low, row[name].fit.high) or d.complement
            assert d.scale == row[name].fit.scale


def test_controller_search_space_is_the_stored_one():
    """Stored studies depend on ZL_SPACE's names, bounds and order (issue 9)."""
    got = [(d.name, d.low, d.high, d.log, d.choices) for d in ZL_SPACE]
    assert got == [
        ("beta", 1e-4, 0.1, True, ()), ("epsilon", 0.05, 1.0, False, ()),
        ("xi", 0.5, 3.0, False, ()), ("nu", 2.0, 30.0, True, ()), ("sigma", 0.1, 0.9, False, ()),
        ("mu", 0.05, 1.0, False, ()), ("kappa", 0.05, 1.0, True, ()),
        ("eta_i", 0.02, 2.0, True, ()), ("eta_d", 0.01, 5.0, True, ()),
        ("1-psi", 1e-5, 1e-2, True, ()), ("omega", 0.2, 1.1, False, ()),
        ("lambda_pos", 0.01, 2.0, True, ()), ("lambda_neg", 0.1, 10.0, True, ()),
        ("v_us", 0.05, 1.0, False, ()), ("us_intensity", 1.0, 10.0, False, ()),
        ("cs_intensity", 0.25, 2.0, False, ()), ("cx_intensity", 0.05, 1.0, False, ()),
        ("w_max", 0.5, 10.0, True, ()), ("explore_noise", 0.0, 10.0, False, ()),
        ("random_response_prob", 0.0, 0.6, False, ()),
        ("trace_reset", 0.0, 1.0, False, ("move", "trial", "never")),
        ("w_bound", 0.0, 1.0, False, ("clip", "none")),
        ("no_response", 0.0, 1.0, False, ("random", "wasted")),
        ("noise_dist", 0.0, 1.0, False, ("gaussian", "uniform")),
    ]


def test_a_stale_kernel_header_is_never_compiled(monkeypatch):
    """Rows other than the header's: the kernel is not built (and not used), with the reason."""
    from zltorch import kernels
    monkeypatch.setitem(kernels._param_rows, "names", tuple(reversed(KERNEL_PARAMS)))
    lib, reason = kernels._build_and_load()
    assert lib is None and "python -m zltorch.params" in reason
