"""Training layouts of the search over layouts (issue 22, item 3).

``--layouts`` of ``fitting/search.py`` names the training rooms: a comma-separated list of layout
names, where ``FAMILY:A-B`` stands for the generated rooms ``FAMILY:A`` ... ``FAMILY:B``
(zltorch.arena.generate), e.g. ``paper,random:0-15`` (the paper's room and 16 generated ones).
One search block then runs every set x every layout x its repetitions in ONE batch
(:class:`~zltorch.arena.MultiRaycastArena`: agent ``(set, layout, rep)`` set-major), and a set's
score is the mean over layouts of the mean over repetitions of the travelling score (every
layout weighs the same, as each has the same number of repetitions).

Validation uses other seeds of the families (``experiments/validate.py --layouts
random:1000-1049``): a search never sees them.
"""

from __future__ import annotations

import torch

from ..arena import MultiRaycastArena


def expand_layouts(text: str) -> list[str]:
    """The layout names of ``text`` (module docstring); ValueError naming a bad item."""
    from ..arena.generate import FAMILIES
    names: list[str] = []
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        fam, sep, rest = item.partition(":")
        if sep and fam in FAMILIES and "-" in rest and ":" not in rest:
            lo, _, hi = rest.partition("-")
            if not (lo.isdigit() and hi.isdigit() and int(lo) <= int(hi)):
                raise ValueError(f"layouts: {item!r}; expected FAMILY:A-B with integers A <= B")
            names += [f"{fam}:{s}" for s in range(int(lo), int(hi) + 1)]
        else:
            names.append(item)
    if not names:
        raise ValueError(f"layouts: {text!r} names no layout")
    if len(set(names)) != len(names):
        raise ValueError(f"layouts: {text!r} names a layout twice")
    return names


class TrainingRooms:
    """The training layouts and, per block size R, the arena whose agent ``(set, layout, rep)``
    (index ``(set * L + layout) * R + rep``) is in that layout."""

    def __init__(self, text: str):
        self.names = expand_layouts(text)
        self._base = MultiRaycastArena(self.names)      # builds (and checks) every room once
        self._arenas: dict[int, MultiRaycastArena] = {}

    @property
    def n(self) -> int:
        return len(self.names)

    def arena(self, reps: int) -> MultiRaycastArena:
        """The arena of a block of ``reps`` repetitions per layout (evaluate() then takes
        ``n * reps`` repetitions per set)."""
        if reps not in self._arenas:
            a = self._base
            lay = torch.repeat_interleave(torch.arange(self.n), reps)
            self._arenas[reps] = MultiRaycastArena(a.layouts, agent_layout=lay,
                                                   backend=a.backend)
        return self._arenas[reps]

    def per_layout(self, per_rep: torch.Tensor, reps: int) -> list[float]:
        """(n * reps,) per-row scores of one set -> the mean of each layout's ``reps`` rows."""
        return per_rep.reshape(self.n, reps).mean(1).tolist()
