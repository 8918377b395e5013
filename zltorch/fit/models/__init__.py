"""Choice models: the :class:`ChoiceModel` base and the delta-rule family (rw, rw2, gng;
delta_rule, with their closed-form derivatives in closed_form) and the ZL choice model
(:mod:`zltorch.fit.models.zl`); ``get_any_model`` / ``ALL_MODELS`` hold every one by name.

``zltorch.fit.models`` was one module in zltorch 0.1: its names (ChoiceModel, RW, RW2, GNG,
MODELS, get_model) are the same objects here."""

from .delta_rule import GNG, MODELS, RW, RW2, ChoiceModel, get_model
from .zl.model import ALL_MODELS, ZLModel, get_any_model, model_names

__all__ = ["ChoiceModel", "RW", "RW2", "GNG", "MODELS", "get_model", "ZLModel", "ALL_MODELS",
           "get_any_model", "model_names"]
