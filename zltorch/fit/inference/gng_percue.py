"""The per-cue posterior predictive check of go/no-go (issue 23): P(go) per cue and per block of
presentations, of the data and of each model simulated at its fitted values on the task's design
(GngDesign: each subject's values ``n_sims`` times, a fresh cue order and fresh outcomes), with
the 2.5-97.5 % band over the simulated groups (one group = every subject once). ZL's lapse is
simulated as its likelihood has it (the kernel's draw: a uniform choice, fired where the
teacher-forced move fires it; zltorch.fit.models.zl.model.simulate_zl_gng).

:func:`percue_table` gives the rows, :func:`write_percue` the CSV and the figure (one panel per
cue, every model beside the data).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Mapping

import torch

from ..data.choices import GNG_CUES, ChoiceData
from ..data.designs import GngDesign

__all__ = ["block_pgo", "percue_table", "write_percue"]


def block_pgo(d: ChoiceData, block: int) -> torch.Tensor:
    """(4, n_blocks) P(go) per cue and per block of ``block`` presentations of that cue, pooled
    over subjects (NaN where a block has no trial)."""
    n = int(max(int(((d.cues == c) & d.mask).sum(1).max()) for c in range(4)))
    nb = -(-n // block)
    num, den = torch.zeros(4, nb), torch.zeros(4, nb)
    for c in range(4):
        for s in range(d.n_subjects):
            on = d.mask[s] & (d.cues[s] == c)
            r = d.responses[s][on].float()
            idx = torch.arange(r.numel()) // block
            num[c].index_add_(0, idx, r)
            den[c].index_add_(0, idx, torch.ones_like(r))
    return torch.where(den > 0, num / den.clamp(min=1), torch.full_like(num, float("nan")))


def percue_table(models: Mapping, values: Mapping, data: ChoiceData, *, n_sims: int = 20,
                 block: int = 10, seed: int = 0) -> list[dict]:
    """Rows {source, cue, block, first_presentation, p_go, lo, hi} for the data (lo = hi = p_go)
    and each model of ``models`` ({name: ChoiceModel}) at ``values[name]`` ({param: (S,)})."""
    S = data.n_subjects
    per_cue = int(max(int(((data.cues == c) & data.mask).sum(1).max()) for c in range(4)))
    design = GngDesign(trials_per_cue=per_cue)
    rows = []

    def emit(source, mean, lo, hi):
        for c in range(4):
            for b in range(mean.shape[1]):
                rows.append({"source": source, "cue": GNG_CUES[c], "block": b + 1,
                             "first_presentation": b * block + 1, "p_go": float(mean[c, b]),
                             "lo": float(lo[c, b]), "hi": float(hi[c, b])})

    d = block_pgo(data, block)
    emit("data", d, d, d)
    g = torch.Generator().manual_seed(seed)
    for name, model in models.items():
        v = {n: torch.as_tensor(values[name][n], dtype=torch.float64).repeat(n_sims)
             for n in model.names}
        sim = model.simulate(v, design, generator=g)
        per = torch.stack([block_pgo(sim.subset(list(range(r * S, (r + 1) * S))), block)
                           for r in range(n_sims)])
        q = torch.quantile(per, torch.tensor([0.025, 0.975]), dim=0)
        emit(name, per.mean(0), q[0], q[1])
    return rows


def write_percue(rows: list[dict], out_dir, title: str = "") -> tuple[Path, Path]:
    """percue.csv and percue.png (one panel per cue: the data and every model) in ``out_dir``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    csv_path, png_path = out_dir / "percue.csv", out_dir / "percue.png"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    sources = list(dict.fromkeys(r["source"] for r in rows))
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.8), sharey=True)
    for ax, cue in zip(axes, GNG_CUES):
        for src in sources:
            rs = [r for r in rows if r["source"] == src and r["cue"] == cue]
            x = [r["first_presentation"] for r in rs]
            y = [r["p_go"] for r in rs]
            if src == "data":
                ax.plot(x, y, "k-o", lw=2, ms=4, label="data", zorder=5)
            else:
                line, = ax.plot(x, y, lw=1.5, label=src)
                ax.fill_between(x, [r["lo"] for r in rs], [r["hi"] for r in rs],
                                color=line.get_color(), alpha=0.15, lw=0)
        ax.set_title(cue)
        ax.set_xlabel("presentation of the cue (block start)")
        ax.set_ylim(0, 1)
    axes[0].set_ylabel("P(go)")
    axes[0].legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return csv_path, png_path
