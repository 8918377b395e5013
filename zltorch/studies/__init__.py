"""The Optuna plumbing shared by tune.py (zltorch.fit.tuning) and the controller search
(zltorch.search): search dimensions derived from the parameter table (dimension), search spaces
and --space files (search_space), the one batched ask-score-tell loop (ask_tell), storages shared
by several workers and the recovery of a dead worker's trials (storage)."""

from .ask_tell import RoundStats, ask_score_tell, block_seed, block_sizes
from .dimension import Dimension
from .search_space import DEFAULT_SPACE, FIT_DIMENSIONS, SearchSpace
from .storage import StorageError, open_storage, recover_dead_trials

__all__ = ["Dimension", "SearchSpace", "FIT_DIMENSIONS", "DEFAULT_SPACE", "RoundStats",
           "ask_score_tell", "block_sizes", "block_seed", "StorageError", "open_storage",
           "recover_dead_trials"]
