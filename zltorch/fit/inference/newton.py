"""Batched damped (Levenberg-Marquardt) Newton minimisation of independent terms, projected on a
box: the optimiser of :func:`zltorch.fit.inference.ml.fit_ml` (every choice model) and of
``fit_zl(optimizer="newton")`` (Gauss-Newton on the kernel's per-trial scores).

θ is kept in [-THETA_BOUND, THETA_BOUND] (a natural value within sigmoid(-10) = 4.5e-5 of its
bounds' span)."""

from __future__ import annotations

import torch

__all__ = ["THETA_BOUND", "newton_minimize"]

THETA_BOUND = 10.0


def newton_minimize(fgh, theta0: torch.Tensor, lo: float = -THETA_BOUND,
                    hi: float = THETA_BOUND, max_iter: int = 100, gtol: float = 1e-5,
                    ftol: float = 1e-10, xtol: float = 1e-6, stall_window: int = 5,
                    stall_ftol: float = 1e-4, callback=None):
    """Minimise B independent terms from θ0 (B, k) by damped Newton, projected on [lo, hi].

    ``fgh(theta (n, k), rows (n,)) -> (f (n,), g (n, k), H (n, k, k))`` evaluates the terms
    ``rows`` (once per iteration, at the proposed steps). A term stops when its projected
    gradient is below ``gtol``, or an accepted step changes f by less than ``ftol (1 + |f|)``
    and θ by less than ``xtol``, or its damping exceeds 1e8, or it stalls: f fell by less than
    ``stall_ftol`` over the last ``stall_window`` iterations (a term crawling along a ridge
    towards a bound, e.g. RW's alpha -> 0 with beta -> infinity, which Newton follows slowly).
    ``callback(iteration, f (B,), n_active)``, if given, runs after every iteration.
    Returns (θ (B, k), f (B,), n_iter (B,), converged (B,)).
    """
    theta = theta0.clone().clamp(lo, hi)
    B, k = theta.shape
    dt = theta.dtype
    rows = torch.arange(B)
    f, g, H = fgh(theta, rows)
    lam = torch.full((B,), 1e-3, dtype=dt)
    n_iter = torch.zeros(B, dtype=torch.long)
    done = torch.zeros(B, dtype=torch.bool)
    eye = torch.eye(k, dtype=dt)

    def proj_grad_small(th, gr):
        out = ((th <= lo) & (gr > 0)) | ((th >= hi) & (gr < 0))
        pg = torch.where(out, torch.zeros_like(gr), gr)
        return pg.abs().amax(-1) < gtol

    done |= proj_grad_small(theta, g)
    f_ref = f.clone()
    for it in range(max_iter):
        act = rows[~done]
        if act.numel() == 0:
            break
        n_iter[act] += 1
        th, ga, Ha = theta[act], g[act], H[act]
        # active bounds: a coordinate on a bound whose descent direction points outward stays
        # put; Newton runs on the free coordinates only (projected Newton)
        pinned = ((th <= lo) & (ga > 0)) | ((th >= hi) & (ga < 0))
        free = (~pinned).to(dt)
        ga = ga * free
        Ha = Ha * free[:, :, None] * free[:, None, :] + torch.diag_embed(1.0 - free)
        min_eig = torch.linalg.eigvalsh(Ha)[..., 0]
        scale = 1.0 + Ha.diagonal(dim1=-2, dim2=-1).abs().amax(-1)
        shift = torch.clamp(-min_eig, min=0.0) + lam[act] * scale
        step = -torch.linalg.solve(Ha + shift[:, None, None] * eye, ga[..., None])[..., 0]
        new = (th + step).clamp(lo, hi)
        # one evaluation per iteration: f, g and H at the proposal (kept if it is accepted)
        fn, gn, Hn = fgh(new, act)
        tiny = 1e-13 * (1 + f[act].abs())  # rounding of f
        better = torch.isfinite(fn) & (fn <= f[act] + tiny)
        dx = (new - th).abs().amax(-1)
        small = better & ((f[act] - fn).abs() < ftol * (1 + f[act].abs())) & (dx < xtol)
        lam[act] = torch.where(better, lam[act] * 0.3, lam[act] * 10.0).clamp(min=1e-10)
        acc = act[better]
        theta[acc], f[acc], g[acc], H[acc] = new[better], fn[better], gn[better], Hn[better]
        done[act[lam[act] > 1e8]] = True
        done[act[small]] = True
        done[acc] |= proj_grad_small(theta[acc], g[acc])
        if stall_window:
            chk = act[n_iter[act] % stall_window == 0]
            done[chk] |= (f_ref[chk] - f[chk]) < stall_ftol
            f_ref[chk] = f[chk]
        if callback is not None:
            callback(it + 1, f, int((~done).sum()))
    converged = done.clone()
    return theta, f, n_iter, converged
