"""Fitting the ZL model: learning curves and choice data (curves, choices), the Rescorla-Wagner
baseline (rw), the relaxed choice likelihood (likelihood), Optuna tuning (search_space;
ask_tell, the one batched loop; storage; objectives; optuna_study; tune_report; search_study) and
parameter recovery (recovery).  The command-line entry points are in fitting/."""
