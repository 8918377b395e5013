"""The engines: Pyro NUTS (several chains) and SVI with Pyro's autoguides (docs/bayes.md).

Both return a :class:`Posterior`: the latent sites by chain and draw, {site: (chains, draws,
...)}, and the sampler's statistics. A draw whose potential is not finite (the likelihood of
an edge of ZL's piecewise likelihood, an overflow) is counted (``rejected``) and returned to the
sampler as +inf potential with a zero gradient: NUTS treats it as a divergence and never moves
there; SVI skips that step. Nothing NaN reaches the samples.

NUTS: Stan's defaults (target acceptance 0.8, maximum tree depth 10, diagonal mass matrix adapted
in warm-up). Chains run one after the other (``stack=False``; seed + c for chain c) or all in ONE
potential as C independent copies of the model (``stack=True``: one batched likelihood call
per leapfrog step for every chain; the copies share the step size and the trajectory length, so
their statistics are those of the joint run).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import torch

from .hierarchical import HierSpec, hierarchical_model
from .potential import Layout, flat_potential

__all__ = ["Posterior", "NutsSpec", "SviSpec", "run_nuts", "run_svi"]


@dataclass(frozen=True)
class NutsSpec:
    chains: int = 4
    draws: int = 1000
    warmup: int = 1000
    seed: int = 0
    target_accept: float = 0.8
    max_tree_depth: int = 10
    stack: bool = False
    progress: bool = False


@dataclass(frozen=True)
class SviSpec:
    guide: str = "normal"          # "normal" (mean field), "lowrank", "mvn" (full rank)
    steps: int = 3000
    lr: float = 0.02
    draws: int = 1000
    seed: int = 0
    rank: int = 10
    progress: bool = False


@dataclass
class Posterior:
    """Latent sites {site: (chains, draws, ...)}; stats {name: (chains, draws)} (NUTS: diverging,
    energy, n_steps, tree_depth); rejected: draws whose potential was not finite."""

    method: str
    samples: dict
    stats: dict
    rejected: int
    seconds: float
    settings: dict
    extra: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(next(iter(self.samples.values())).shape[:2])

    def flat(self) -> dict:
        """{site: (chains * draws, ...)}."""
        return {k: v.reshape(-1, *v.shape[2:]) for k, v in self.samples.items()}


class _Guarded:
    """A potential that returns +inf (zero gradient) where it is not finite, and counts it."""

    def __init__(self, fn):
        self.fn, self.rejected, self.calls = fn, 0, 0

    def __call__(self, params):
        self.calls += 1
        pe = self.fn(params)
        if bool(torch.isfinite(pe)):
            return pe
        self.rejected += 1
        return sum((v * 0).sum() for v in params.values()) + math.inf


def _recording_nuts(NUTS):
    class RecordingNUTS(NUTS):
        """NUTS that records, per transition, the energy at its start, the leapfrog steps, the
        tree depth and whether it diverged (Pyro's own NUTS keeps only the divergences)."""

        _first_ke = 0.0     # outside sample(): not recorded

        def _kinetic_energy(self, r_unscaled):
            ke = super()._kinetic_energy(r_unscaled)
            if self._first_ke is None:
                self._first_ke = float(ke)
            return ke

        def sample(self, params):
            self._first_ke = None
            pe0 = self._potential_energy_last
            calls0 = self.potential_fn.calls
            n_div = len(self._divergences)
            z = super().sample(params)
            ke, self._first_ke = self._first_ke, 0.0
            steps = self.potential_fn.calls - calls0
            if self._t > self._warmup_steps:
                pe = float("nan") if pe0 is None else float(pe0)
                self.records.append((pe + ke, steps,
                                     math.ceil(math.log2(steps + 1)) if steps else 0,
                                     len(self._divergences) > n_div))
            return z

    return RecordingNUTS


def _one_nuts(spec: HierSpec, nuts: NutsSpec, seed: int):
    import pyro
    from pyro.infer import MCMC, NUTS
    from pyro.infer.autoguide.initialization import init_to_uniform
    from pyro.infer.mcmc.util import initialize_model

    pyro.set_rng_seed(seed)
    init, _, transforms, _ = initialize_model(
        hierarchical_model, model_args=(spec,), init_strategy=init_to_uniform(radius=1.0))
    # one flat site: Pyro's integrator and tree do their per-site work once per step
    layout = Layout(spec)
    guarded = _Guarded(flat_potential(spec))
    kernel = _recording_nuts(NUTS)(potential_fn=guarded, target_accept_prob=nuts.target_accept,
                                   max_tree_depth=nuts.max_tree_depth, full_mass=False)
    kernel.records = []
    mcmc = MCMC(kernel, num_samples=nuts.draws, warmup_steps=nuts.warmup,
                initial_params={"flat": layout.flatten(init)}, num_chains=1,
                disable_progbar=not nuts.progress)
    mcmc.run()
    raw = layout.unflatten(mcmc.get_samples()["flat"])
    samples = {k: transforms[k].inv(v) if k in transforms else v for k, v in raw.items()}
    rec = kernel.records
    stats = {"energy": torch.tensor([r[0] for r in rec], dtype=torch.float64),
             "n_steps": torch.tensor([r[1] for r in rec]),
             "tree_depth": torch.tensor([r[2] for r in rec]),
             "diverging": torch.tensor([r[3] for r in rec])}
    return samples, stats, guarded.rejected, float(kernel.step_size)


def run_nuts(spec: HierSpec, nuts: NutsSpec = NutsSpec()) -> Posterior:
    """NUTS on the hierarchical model (module docstring)."""
    t0 = time.time()
    runs = []
    if nuts.stack:
        samples, stats, rej, eps = _one_nuts(replace(spec, stacked=nuts.chains), nuts, nuts.seed)
        # sites (draws, C, ...) -> (C, draws, ...); the joint's stats shared by every copy
        per = {k: v.movedim(1, 0) for k, v in samples.items()}
        st = {k: v[None].expand(nuts.chains, *v.shape) for k, v in stats.items()}
        runs = [(per, st, rej, [eps] * nuts.chains)]
    else:
        for c in range(nuts.chains):
            samples, stats, rej, eps = _one_nuts(replace(spec, stacked=1), nuts, nuts.seed + c)
            runs.append(({k: v[:, 0][None] for k, v in samples.items()},
                         {k: v[None] for k, v in stats.items()}, rej, [eps]))
    samples = {k: torch.cat([r[0][k] for r in runs]) for k in runs[0][0]}
    stats = {k: torch.cat([r[1][k] for r in runs]) for k in runs[0][1]}
    settings = {"chains": nuts.chains, "draws": nuts.draws, "warmup": nuts.warmup,
                "seed": nuts.seed, "target_accept": nuts.target_accept,
                "max_tree_depth": nuts.max_tree_depth, "stacked_chains": nuts.stack,
                "step_size": [e for r in runs for e in r[3]], "prior": spec.prior}
    return Posterior("nuts", samples, stats, sum(r[2] for r in runs), time.time() - t0, settings)


_GUIDES = {"normal": "AutoNormal", "lowrank": "AutoLowRankMultivariateNormal",
           "mvn": "AutoMultivariateNormal"}


def run_svi(spec: HierSpec, svi: SviSpec = SviSpec()) -> Posterior:
    """SVI (Trace_ELBO, Adam) with an autoguide; ``draws`` draws of the fitted guide as one
    chain. A step whose loss is not finite is skipped and counted."""
    import pyro
    from pyro import infer
    from pyro.infer import autoguide
    from tqdm import tqdm

    if svi.guide not in _GUIDES:
        raise ValueError(f"guide {svi.guide!r} is unknown; expected one of {sorted(_GUIDES)}")
    t0 = time.time()
    spec = replace(spec, stacked=1)
    pyro.set_rng_seed(svi.seed)
    pyro.clear_param_store()
    kind = getattr(autoguide, _GUIDES[svi.guide])
    kwargs = {"rank": svi.rank} if svi.guide == "lowrank" else {}
    guide = kind(hierarchical_model, init_loc_fn=autoguide.init_to_median, **kwargs)
    elbo = infer.Trace_ELBO()
    guide(spec)                                           # creates the parameters
    params = list(guide.parameters())
    opt = torch.optim.Adam(params, lr=svi.lr)
    losses, rejected = [], 0
    for _ in tqdm(range(svi.steps), desc=f"SVI {svi.guide}", disable=not svi.progress):
        opt.zero_grad()
        loss = elbo.differentiable_loss(hierarchical_model, guide, spec)
        if not bool(torch.isfinite(loss)):
            rejected += 1
            continue
        loss.backward()
        if not all(bool(torch.isfinite(p.grad).all()) for p in params if p.grad is not None):
            rejected += 1
            continue
        opt.step()
        losses.append(float(loss.detach()))
    with torch.no_grad():
        pred = infer.Predictive(guide, num_samples=svi.draws, return_sites=None)(spec)
    latent = {k: v[:, 0][None] for k, v in pred.items() if k in ("mu", "sigma", "sigma_cauchy",
                                                                  "coef", "z")}
    settings = {"guide": _GUIDES[svi.guide], "steps": svi.steps, "lr": svi.lr,
                "draws": svi.draws, "seed": svi.seed, "prior": spec.prior,
                "final_elbo": -sum(losses[-100:]) / max(1, len(losses[-100:]))}
    return Posterior("svi", latent, {}, rejected, time.time() - t0, settings,
                     extra={"losses": losses})
