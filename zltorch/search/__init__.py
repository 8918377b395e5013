"""The controller search (fitting/search.py): does any ZL (or Q-learning) parameter set, under
the paper's protocol, avoid obstacles while travelling?  evaluate scores many controllers in one
batch of the experiment engine; study runs it as an Optuna study (zltorch.studies)."""

from .evaluate import SPACES, Candidate, evaluate
from .study import SearchConfig, open_search_study, run_search

__all__ = ["SPACES", "Candidate", "evaluate", "SearchConfig", "run_search", "open_search_study"]
