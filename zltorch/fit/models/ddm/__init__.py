"""Choice and response time: the field's RT file formats, the probabilistic selection task, the
Wiener first-passage time density and the drift-diffusion models (docs/fitting_rt.md).

Kept empty on purpose: :mod:`zltorch.fit.data.choices` imports :mod:`.formats` while it loads, so
this package must not import the models (which import choices) on its own.
"""
