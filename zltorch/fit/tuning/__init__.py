"""tune.py's Optuna study of the ZL network's parameters: what a trial is scored on (objectives;
choice_scoring on a choice task), the study (study) and its outputs (report).  The ask-tell loop
and the storages are zltorch.studies, shared with the controller search."""

from .objectives import Reference, load_reference
from .report import write_outputs
from .study import TuneConfig, TuneResult, open_study, run_study

__all__ = ["TuneConfig", "TuneResult", "open_study", "run_study", "Reference", "load_reference",
           "write_outputs"]
