"""The two collaborators of the move loop, declared: a :class:`Controller` and an :class:`Arena`.

The engine calls nothing else and reads only the capabilities declared here; every controller
(:class:`~zltorch.agents.controllers.ZLController`,
:class:`~zltorch.agents.controllers.QController`, the test doubles) and every arena
(:class:`~zltorch.arena.RaycastArena`, :class:`~zltorch.arena.GridArena`) declares each of them.
One move of a group of B agents::

    actions, pending = ctrl.act(cstate, sensors, arena, arena_state, trial, generator)
    sensors2, collided, arena_state = arena.step(arena_state, actions)
    cstate = ctrl.learn(cstate, pending, sensors2, collided, active)
    cstate = ctrl.new_trial(cstate, where=trial_ended)

Capabilities (class attributes or properties):

* ``needs_outcomes``: ``act`` uses ``arena.outcomes(arena_state)`` (which moves would collide).
  The engine then computes the outcomes once for the whole batch, passes them as ``outcomes=``
  to every ``act`` and to ``arena.step``, and, to a controller that reads the arena state only for
  them, ``arena_state=None``.
* ``reads_arena_state``: ``act`` reads ``arena_state`` (else the engine may pass None).
* ``wastes_moves``: ``act`` may answer -1, "no move" (ZL's ``no_response="wasted"``): the agent
  stays where it is, does not collide and keeps its sensors; else every answer is an action
  0 (forward), 1 (turn left 45°) or 2 (turn right 45°) and the engine skips that handling.
"""

from __future__ import annotations

from typing import Any, Optional, Protocol, runtime_checkable

import torch


@runtime_checkable
class Controller(Protocol):
    """B agents of one controller, in one batch (their state is the controller's own object)."""

    n_agents: int
    needs_outcomes: bool
    reads_arena_state: bool
    wastes_moves: bool

    def init(self, generator: Optional[torch.Generator] = None) -> Any:
        """The state of B naive agents."""

    def select(self, index: torch.Tensor, cstate: Any) -> tuple["Controller", Any]:
        """The controller and state of the agents ``index`` ((b,) long, sorted)."""

    def act(self, cstate: Any, sensors: torch.Tensor, arena: "Arena", arena_state: Any,
            trial: torch.Tensor, generator: Optional[torch.Generator] = None,
            outcomes: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, Any]:
        """(B,) long actions (see ``wastes_moves``) and what ``learn`` needs (``pending``), from
        the (B, 5) bool sensors, each agent's trial number (B,) and, with ``needs_outcomes``, the
        (B, 3) bool outcomes of the three moves."""

    def learn(self, cstate: Any, pending: Any, sensors2: torch.Tensor, collided: torch.Tensor,
              active: torch.Tensor) -> Any:
        """The state after the move: (B, 5) new sensors, (B,) collided, and (B,) active (an agent
        that has done all its trials keeps its state)."""

    def new_trial(self, cstate: Any, where: torch.Tensor) -> Any:
        """The state after the trials ``where`` ((B,) bool) ended (the agents restart)."""


@runtime_checkable
class Arena(Protocol):
    """A batch of robots in one arena. Poses are a dataclass state
    (:class:`~zltorch.arena.ArenaState`) with ``x``, ``y``, ``heading``, ``distance``,
    ``n_forward``, ``n_moves`` per robot, floating for a continuous arena, integer for a cell
    arena."""

    size: float                 # side of the arena, in its units (cm, or cells)
    cover_cell: float           # side of one coverage cell (records.COVER_SIDE per side)

    def reset(self, n_agents: int, generator: Optional[torch.Generator] = None, *,
              state: Any = None, where: Optional[torch.Tensor] = None) -> Any:
        """``n_agents`` robots at the start pose, or ``state`` with the rows ``where`` restarted."""

    def make_state(self, x: torch.Tensor, y: torch.Tensor, heading: torch.Tensor) -> Any:
        """Robots at the given poses."""

    def sense(self, state: Any) -> torch.Tensor:
        """(B, 5) bool sensors."""

    def outcomes(self, state: Any) -> torch.Tensor:
        """(B, 3) bool: whether each of the three moves would collide."""

    def step(self, state: Any, actions: torch.Tensor,
             outcomes: Optional[torch.Tensor] = None) -> tuple[torch.Tensor, torch.Tensor, Any]:
        """(B, 5) sensors, (B,) collided and the new state after ``actions``; ``outcomes``, when
        given, are ``self.outcomes(state)`` computed already (the arena may use them)."""

    # Diagnostics (zltorch.experiment.report.spin_check), not used by the move loop:
    def free_poses(self, spacing: Optional[float] = None) -> Any:
        """Poses on a grid (``spacing`` apart; an arena may ignore it) x the eight headings
        reachable from the start heading, outside every obstacle."""


CONTROLLER_MEMBERS = ("n_agents", "needs_outcomes", "reads_arena_state", "wastes_moves", "init",
                      "select", "act", "learn", "new_trial")
# What the move loop uses of an arena (spin_check also uses free_poses; draw_arena size).
ARENA_MEMBERS = ("cover_cell", "reset", "sense", "outcomes", "step")


def check_collaborators(arena: Any, controllers) -> None:
    """TypeError naming what an arena or a controller does not declare (see the module doc)."""
    for what, obj, members in [("arena", arena, ARENA_MEMBERS)] + [
            ("controller", c, CONTROLLER_MEMBERS) for c in controllers]:
        missing = [m for m in members if not hasattr(obj, m)]
        if missing:
            proto = "Arena" if what == "arena" else "Controller"
            raise TypeError(f"{what} {type(obj).__name__} does not declare {', '.join(missing)} "
                            f"(zltorch.experiment.protocols.{proto})")
