"""Fitting the ZL model: learning curves and choice data (curves, choices), the Rescorla-Wagner
baseline (rw), the relaxed choice likelihood (likelihood), Optuna tuning (search_space,
optuna_study) and parameter recovery (recovery).  The command-line entry points are in fitting/."""
