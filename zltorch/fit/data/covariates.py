"""Subject covariates of the group means (docs/bayes.md): θ_s ~ N(mu + X_s beta, Σ), in the group
EM (Eq. E1 of zltorch.fit.inference.em) and the hierarchical Bayesian models (Eqs. H3-H4 of
zltorch.fit.inference.bayes.hierarchical).

The file is long format, one row per subject and covariate, with a header naming the columns
``subject``, ``name``, ``value`` (comma- or tab-separated). Each covariate column of X is
standardised (mean 0, sd 1 over the data's subjects), so beta is the change of the group mean of
x per standard deviation of the covariate; the means and sds are returned to undo it.
Bad input is a ValueError naming the file, line, subject or covariate: a data subject without a
value, a value that is not a finite number, a repeated (subject, name), a constant column, or
columns that are collinear with each other and the intercept.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import torch

__all__ = ["Covariates", "load_covariates"]


@dataclass(frozen=True)
class Covariates:
    """X (S, P) float64 standardised, in the data's subject order; names (P,); mean, sd (P,) of
    the raw columns."""

    X: torch.Tensor
    names: tuple
    mean: torch.Tensor
    sd: torch.Tensor


def load_covariates(path, subjects) -> Covariates:
    """Read ``path`` (module docstring) for the data's ``subjects``."""
    path = Path(path)
    text = path.read_text()
    dialect = "excel-tab" if "\t" in text.splitlines()[0] else "excel"
    rows = list(csv.reader(text.splitlines(), dialect=dialect))
    if not rows:
        raise ValueError(f"{path}: empty covariate file")
    header = [h.strip().lower() for h in rows[0]]
    try:
        i_s, i_n, i_v = (header.index(c) for c in ("subject", "name", "value"))
    except ValueError:
        raise ValueError(f"{path}: line 1: expected the columns subject, name, value; found "
                         f"{rows[0]}") from None
    table: dict = {}
    for line, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) <= max(i_s, i_n, i_v):
            raise ValueError(f"{path}: line {line}: {len(row)} fields, expected "
                             f"{len(header)}")
        s, n, v = row[i_s].strip(), row[i_n].strip(), row[i_v].strip()
        try:
            x = float(v)
        except ValueError:
            x = math.nan
        if not math.isfinite(x):
            raise ValueError(f"{path}: line {line}: covariate {n!r} of subject {s!r}: {v!r} is "
                             f"not a finite number")
        if (s, n) in table:
            raise ValueError(f"{path}: line {line}: covariate {n!r} of subject {s!r} given twice")
        table[(s, n)] = x
    names = tuple(dict.fromkeys(n for _, n in table))
    if not names:
        raise ValueError(f"{path}: no covariate rows")
    X = torch.empty(len(subjects), len(names), dtype=torch.float64)
    for j, n in enumerate(names):
        for i, s in enumerate(subjects):
            if (str(s), n) not in table:
                raise ValueError(f"{path}: covariate {n!r} has no value for subject {s!r}")
            X[i, j] = table[(str(s), n)]
    mean, sd = X.mean(0), X.std(0)
    for j, n in enumerate(names):
        if not sd[j] > 1e-12 * max(1.0, float(mean[j].abs())):
            raise ValueError(f"{path}: covariate {n!r} is constant over the subjects "
                             f"({float(mean[j]):g}): it is collinear with the group mean")
    Z = (X - mean) / sd
    design = torch.cat([torch.ones(len(subjects), 1, dtype=torch.float64), Z], dim=1)
    if int(torch.linalg.matrix_rank(design)) < design.shape[1]:
        raise ValueError(f"{path}: the covariates {list(names)} are collinear (with each other "
                         f"and the intercept)")
    return Covariates(Z, names, mean, sd)
