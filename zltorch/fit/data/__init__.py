"""The data of fitting: choice files and their formats (choices), the designs of each task and a
writer of hBayesDM's files (designs), reference learning curves (curves) and the success curves
of choice data (success), train / test splits (splits).  Imports nothing of zltorch.fit above it."""

from .choices import ChoiceData, ChoiceFormatError, choice_data_from_tensors, load_choices
from .curves import LearningCurve, load_curve, save_curve
from .designs import BanditDesign, GngDesign, ReversalDesign, default_design, write_choices
from .splits import split_trials
from .success import ChoiceDesign, gng_success_curve, success_curve

__all__ = [
    "ChoiceData", "ChoiceFormatError", "load_choices", "choice_data_from_tensors",
    "BanditDesign", "ReversalDesign", "GngDesign", "default_design", "write_choices",
    "LearningCurve", "load_curve", "save_curve",
    "ChoiceDesign", "success_curve", "gng_success_curve", "split_trials",
]
