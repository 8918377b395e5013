"""Calibration of the hierarchical posteriors: simulation-based calibration (Talts et al. 2018,
arXiv:1804.06788), the coverage of credible intervals, and NUTS against the group EM's Laplace
approximation (docs/bayes.md, "Calibration").

SBC: for replication r, draw the group parameters and every subject's raw coordinate from the
prior of Eqs. H1-H4 (zltorch.fit.inference.bayes.hierarchical), simulate the choices of the
subjects on a design, fit the hierarchical model by NUTS and take L draws (thinned by ``thin``
against autocorrelation). For every scalar q (mu_j, sigma_j, each subject's x_sj):

    (C1)  rank_r(q) = #{l : q_l < q_true}  in 0..L;

if the posterior is right, ranks are uniform on 0..L (Talts et al., Theorem 1). The uniformity
test bins them into B equal bins over the R replications (expected R / B each):

    (C2)  X^2 = sum_b (n_b - R / B)^2 / (R / B),  p = P(chi^2_{B - 1} > X^2).

Coverage: the fraction of the true x_sj inside their central 90 % posterior interval (the
(0.05, 0.95) quantiles of the draws), over subjects, parameters and replications; calibrated, it
is 0.90 in expectation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ...data.designs import BanditDesign
from ...models.delta_rule import ChoiceModel
from .engines import NutsSpec, run_nuts
from .hierarchical import HierSpec, natural, sigma_of, subject_x

__all__ = ["SbcSpec", "SbcResult", "run_sbc", "uniformity_p", "draw_from_prior"]


@dataclass(frozen=True)
class SbcSpec:
    """The replications (R), the simulated group (subjects x trials on a two-armed bandit) and
    the NUTS run of each (warm-up, draws before thinning, thinning)."""

    replications: int = 40
    subjects: int = 5
    trials: int = 60
    prior: str = "zltorch"
    warmup: int = 200
    draws: int = 200
    thin: int = 2
    bins: int = 5
    seed: int = 0


@dataclass
class SbcResult:
    """ranks {quantity: (R,) int} in 0..L; L; coverage90 (the pooled fraction); per-replication
    divergences and rejected draws; p {quantity: uniformity p (Eq. C2)}."""

    ranks: dict
    n_draws: int
    coverage90: float
    divergences: list
    rejected: list
    p: dict = field(default_factory=dict)
    seconds: float = 0.0


def draw_from_prior(spec: HierSpec, generator: torch.Generator) -> dict:
    """One draw of Eqs. H1-H4 for S subjects: {"mu" (k,), "sigma" (k,), "z" (S, k), "x" (S, k)}
    (no covariates)."""
    f64 = torch.float64
    S, k = spec.data.n_subjects, spec.model.k
    pri = spec.priors
    mu = torch.tensor([p.mu_sd for p in pri], dtype=f64) * torch.randn(k, generator=generator,
                                                                       dtype=f64)
    scale = torch.tensor([p.sigma_scale for p in pri], dtype=f64)
    cauchy = torch.tensor([p.sigma_cauchy for p in pri])
    u = torch.randn(k, generator=generator, dtype=f64).abs()
    c = torch.tan(0.5 * torch.pi * torch.rand(k, generator=generator, dtype=f64))  # |Cauchy|
    sigma = scale * torch.where(cauchy, c, u)
    z = torch.randn(S, k, generator=generator, dtype=f64)
    return {"mu": mu, "sigma": sigma, "z": z, "x": subject_x(spec, mu, sigma, z)}


def uniformity_p(ranks: np.ndarray, n_draws: int, bins: int) -> float:
    """Eq. C2's p-value of ranks in 0..n_draws (equal bins of the L + 1 possible ranks)."""
    from scipy.stats import chi2

    edges = np.linspace(0, n_draws + 1, bins + 1)
    counts, _ = np.histogram(ranks, bins=edges)
    expected = len(ranks) / bins
    stat = float(((counts - expected) ** 2 / expected).sum())
    return float(chi2.sf(stat, bins - 1))


def run_sbc(model: ChoiceModel, sbc: SbcSpec = SbcSpec(), progress: bool = False) -> SbcResult:
    """SBC and 90 % coverage of the hierarchical model of ``model`` (module docstring)."""
    import time

    from tqdm import tqdm

    t0 = time.time()
    g = torch.Generator().manual_seed(sbc.seed)
    design = BanditDesign(n_trials=sbc.trials)
    ranks: dict = {}
    inside, total, divergences, rejected = 0, 0, [], []
    template = None
    for r in tqdm(range(sbc.replications), desc=f"SBC {model.name}", disable=not progress):
        if template is None:        # only the sizes of the data matter to the prior's draw
            dummy = model.simulate(model.sample_values(sbc.subjects, g), design, g)
            template = HierSpec(model, dummy, prior=sbc.prior)
        truth = draw_from_prior(template, g)
        values = {n: v for n, v in natural(template, truth["x"]).items()}
        data = model.simulate(values, design, g)
        spec = HierSpec(model, data, prior=sbc.prior)
        post = run_nuts(spec, NutsSpec(chains=1, draws=sbc.draws, warmup=sbc.warmup,
                                       seed=sbc.seed + 1000 + r))
        flat = {k: v[:, ::sbc.thin] for k, v in post.samples.items()}
        flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in flat.items()}
        sigma = sigma_of(spec, flat)
        x = subject_x(spec, flat["mu"], sigma, flat["z"])                 # (L, S, k)
        L = x.shape[0]
        for j, name in enumerate(model.names):
            _rank(ranks, f"mu_{name}", flat["mu"][:, j], truth["mu"][j])
            _rank(ranks, f"sigma_{name}", sigma[:, j], truth["sigma"][j])
            for s in range(sbc.subjects):
                _rank(ranks, f"x_{name}", x[:, s, j], truth["x"][s, j])
        lo, hi = torch.quantile(x, torch.tensor([0.05, 0.95], dtype=x.dtype), dim=0)
        inside += int(((truth["x"] >= lo) & (truth["x"] <= hi)).sum())
        total += truth["x"].numel()
        divergences.append(int(post.stats["diverging"].sum()))
        rejected.append(int(post.rejected))
    res = SbcResult({k: np.asarray(v) for k, v in ranks.items()}, L, inside / total,
                    divergences, rejected, seconds=time.time() - t0)
    res.p = {k: uniformity_p(v, L, sbc.bins) for k, v in res.ranks.items()}
    return res


def _rank(ranks: dict, key: str, draws: torch.Tensor, true_value: torch.Tensor) -> None:
    """Eq. C1, appended to ranks[key]."""
    ranks.setdefault(key, []).append(int((draws < true_value).sum()))
