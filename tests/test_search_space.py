"""zltorch.studies.search_space: the dimensions of an Optuna search over ZLParams (default
space, overrides, files, batching of sets into one ZLParams)."""

import json

import pytest
import torch

from zltorch.params import ZLParams
from zltorch.studies.search_space import (
    DEFAULT_SPACE,
    Dimension,
    SearchSpace,
    build_space,
    load_space_file,
    parse_param_override,
)


def test_default_space_is_valid_and_contains_table3():
    names = DEFAULT_SPACE.names
    assert "mu" in names and "1-psi" in names and len(names) == 9
    t3 = ZLParams()
    for d in DEFAULT_SPACE:
        x = d.from_value(getattr(t3, d.field))
        assert d.low <= x <= d.high, d.name


def test_empty_space_is_an_error():
    with pytest.raises(ValueError, match="empty"):
        SearchSpace([])
    with pytest.raises(ValueError, match="empty"):
        build_space(only=True)
    with pytest.raises(ValueError, match="empty"):
        build_space(overrides=[f"{n}=drop" for n in DEFAULT_SPACE.names])


@pytest.mark.parametrize("text, match", [
    ("foo=0:1", "not a numeric ZLParams field"),
    ("mu=-1:2", "outside the valid range of mu"),
    ("epsilon=0.1:1.5", "outside the valid range of epsilon"),
    ("beta=0.1:1.0", "outside the valid range of beta"),          # beta is open at 1
    ("1-psi=0.5:1.5", "gives psi=-0.5"),
    ("mu=0:1:log", "log scale needs low > 0"),
    ("mu=0.5:0.2", "must be <"),
    ("mu=a:b", "must be numbers"),
    ("mu", "expected name=low:high"),
])
def test_bad_dimensions_are_clear_errors(text, match):
    with pytest.raises(ValueError, match=match):
        build_space(overrides=[text])


def test_overrides_merge_replace_and_drop(tmp_path):
    s = build_space(overrides=["mu=0.2:0.5", "psi=0.99:0.9999", "beta=drop"])
    assert s["mu"] == Dimension("mu", 0.2, 0.5, False)
    assert "1-psi" not in s.names and "psi" in s.names and "beta" not in s.names
    f = tmp_path / "space.json"
    f.write_text(json.dumps({"replace": True, "params": {
        "mu": [0.2, 0.6], "eta_i": {"low": 0.1, "high": 1, "log": True}}}))
    assert build_space(f).names == ["mu", "eta_i"]
    t = tmp_path / "space.toml"
    t.write_text("[params.omega]\nlow = 0.3\nhigh = 0.9\n")
    s = build_space(t)
    assert s["omega"].low == 0.3 and len(s) == len(DEFAULT_SPACE)
    bad = tmp_path / "bad.json"
    bad.write_text('{"params": {"nope": [0, 1]}}')
    with pytest.raises(ValueError, match=r"bad\.json.*nope"):
        load_space_file(bad)
    with pytest.raises(ValueError, match="cannot drop"):
        build_space(overrides=["kappa=drop"])
    assert parse_param_override("1-psi=1e-5:1e-3:log")[1].log


def test_batch_params_repeat_interleave():
    space = SearchSpace([Dimension("mu", 0.1, 1.0), Dimension("1-psi", 1e-5, 1e-2, log=True)])
    sets = [{"mu": 0.2, "psi": 0.999}, {"mu": 0.3, "psi": 0.99}, {"mu": 0.4, "psi": 0.9}]
    p = space.batch_params(sets, reps=2)
    assert p.batch_size() == 6
    assert torch.allclose(p.mu, torch.tensor([0.2, 0.2, 0.3, 0.3, 0.4, 0.4], dtype=torch.float64))
    assert torch.allclose(p.psi, torch.tensor([0.999, 0.999, 0.99, 0.99, 0.9, 0.9],
                                              dtype=torch.float64))
    assert p.kappa == ZLParams().kappa                     # unsearched fields untouched

