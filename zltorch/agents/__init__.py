"""Controllers for the arena: tabular Q-learning (Table 4) and the ZL network behind one
interface."""

from .qlearning import QParams, QState

__all__ = ["QParams", "QState"]
