"""The Bayesian workflow on the project's own likelihoods (docs/bayes.md): hierarchical models
of every ChoiceModel (hierarchical.py, priors.py, loglik.py), Pyro NUTS and SVI (engines.py),
diagnostics (diagnostics.py), ArviZ output (idata.py) and model comparison (compare.py).

Needs the optional extra ``pip install -e ".[bayes]"`` (pyro-ppl, arviz, groupBMC); importing
this package does not import them."""
