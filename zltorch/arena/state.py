"""The arena state shared by :class:`RaycastArena` and :class:`GridArena`.

Gutnisky & Zanutto (2004), §4.3: a trial is 400 moves or until a collision, always from the same
start. The state holds only what changes during a trial, one row per agent (leading dimension B);
the arena object holds the constants (layout, robot and sensor geometry), so a step is a pure
function ``step(state, actions) -> new state`` and per-agent restarts are masks.

``distance`` and ``n_forward`` are kept because the paper's metric (a trial with no collision)
cannot tell a robot that avoids obstacles from one that spins in place; the experiment reports the
forward-move fraction and the distance beside it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass(frozen=True)
class ArenaState:
    """Per-agent pose and counters, every field shaped (B,).

    Attributes:
        x, y: centre of the robot (RaycastArena: cm, float; GridArena: cell column / row counted
            from the bottom, long). y grows to the north.
        heading: RaycastArena: radians, counter-clockwise from east (north = pi/2);
            GridArena: eighths of a turn counter-clockwise from east (north = 2), long.
        distance: path length travelled by the centre since the last reset (cm or cells).
        n_forward: forward moves completed since the last reset (long).
        n_moves: moves attempted since the last reset, the colliding one included (long).

    Example:
        >>> s = arena.reset(3); s.x.shape
        torch.Size([3])
    """

    x: torch.Tensor
    y: torch.Tensor
    heading: torch.Tensor
    distance: torch.Tensor
    n_forward: torch.Tensor
    n_moves: torch.Tensor

    @property
    def batch_size(self) -> int:
        return int(self.x.shape[0])

    def replace(self, **changes: torch.Tensor) -> "ArenaState":
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return type(self)(**values)

    def select(self, index: torch.Tensor) -> "ArenaState":
        """The rows ``index`` ((b,) long, or (B,) bool) of every field."""
        return type(self)(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def where(self, mask: torch.Tensor, other: "ArenaState") -> "ArenaState":
        """Rows of ``other`` where ``mask`` (B,) is true, rows of ``self`` elsewhere."""
        return type(self)(
            **{
                f.name: torch.where(mask, getattr(other, f.name), getattr(self, f.name))
                for f in fields(self)
            }
        )

    def poses(self) -> torch.Tensor:
        """(B, 3) float tensor of ``x, y, heading`` (heading as stored), e.g. for a route."""
        return torch.stack(
            [self.x.double(), self.y.double(), self.heading.double()], dim=-1
        )


def check_batch(name: str, value: torch.Tensor, n: int | None = None) -> None:
    """Raise ValueError unless ``value`` is a 1-D tensor (of length ``n`` when given)."""
    if not isinstance(value, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape (B,), got {type(value).__name__}")
    if value.dim() != 1 or (n is not None and value.shape[0] != n):
        want = "(B,)" if n is None else f"({n},)"
        raise ValueError(f"{name} must have shape {want}, got {tuple(value.shape)}")


def check_actions(actions: torch.Tensor, n: int) -> torch.Tensor:
    """Validate a (B,) batch of actions in {0 forward, 1 left, 2 right}; return it as long."""
    check_batch("actions", actions, n)
    if actions.dtype.is_floating_point or actions.dtype == torch.bool:
        raise ValueError(f"actions must be an integer tensor, got dtype {actions.dtype}")
    actions = actions.long()
    bad = (actions < 0) | (actions > 2)
    if bool(bad.any()):
        value = int(actions[bad][0])
        raise ValueError(
            f"unknown action {value}: expected 0 (forward), 1 (turn left 45°) or 2 (turn right 45°)"
        )
    return actions


def check_state(state: ArenaState) -> int:
    """Validate that every field of ``state`` is (B,) with the same B; return B."""
    if not isinstance(state, ArenaState):
        raise ValueError(f"state must be an ArenaState, got {type(state).__name__}")
    n = state.x.shape[0] if state.x.dim() == 1 else None
    for f in fields(state):
        check_batch(f"state.{f.name}", getattr(state, f.name), n)
    return int(n)
