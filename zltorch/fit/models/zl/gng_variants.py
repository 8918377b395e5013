"""The named ZL go/no-go variants compared in issue 23: a reading of the task
(zltorch.fit.models.zl.gng_readings.GngReading), the fitted parameters and the base parameters,
each a :class:`~zltorch.fit.models.zl.model.ZLModel` with ZL's own rule (docs/model.md, "Go/no-go:
the readings compared"; docs/fitting.md, "ZL on real go/no-go data").

:data:`DEFAULT_GNG_VARIANT` is the variant fit_choices.py fits as ``zl`` on go/no-go data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .gng_readings import GngReading
from .model import ZLModel
from .spec import FITTING_BASE, TaskMapping, default_fit

__all__ = ["GngVariant", "GNG_VARIANTS", "DEFAULT_GNG_VARIANT", "gng_variant", "gng_model"]

#: Eq. 9's learning and the rule's noise (the fit's default subset, zltorch.fit.models.zl.spec)
_LEARN = default_fit("zl")[:-1]
#: the go bias: the threshold μ of Eq. 8 (a go needs Y + noise > μ) and a lapse
_BIAS = ("mu", "lapse")


@dataclass(frozen=True)
class GngVariant:
    """A reading, the fitted ZL parameters (the rule's noise sd last) and the base parameters'
    changes (e.g. the context's intensity); ``why``: the paper's words or the model's logic."""

    name: str
    reading: GngReading
    names: tuple[str, ...]
    base: dict = field(default_factory=dict)
    why: str = ""

    def model(self) -> ZLModel:
        m = ZLModel("zl", names=self.names, mapping=TaskMapping(gng=self.reading),
                    base=FITTING_BASE.replace(**self.base) if self.base else FITTING_BASE)
        return m


def _v(name, reading=GngReading(), extra=_BIAS, base=None, why=""):
    return GngVariant(name, reading, _LEARN + tuple(extra) + ("choice_noise",), base or {}, why)


GNG_VARIANTS: dict[str, GngVariant] = {v.name: v for v in (
    _v("ext", extra=(), why="the extension as first built: one neuron, |outcome| as US, the "
       "mode per cue; Table 3's threshold, no lapse"),
    _v("bias", why="+ the threshold mu fitted (a go bias: how easily Y + noise crosses) and a "
       "lapse"),
    _v("relief", GngReading(us="relief"), why="+ the avoided loss as the appetitive US, the "
       "loss as none: one US type per task, as in each of the paper's tasks"),
    _v("quiet", GngReading(nogo_outcome="none"), why="+ a no-go's outcome is no US (nothing "
       "executed, nothing to pair)"),
    _v("neuron", GngReading(nogo="neuron"), why="+ an explicit no-go neuron competing with the "
       "go (Eq. 8's largest crossing, R18's forced response)"),
    _v("cx0", base={"cx_intensity": 0.0}, why="+ no context CS (CX off)"),
    _v("cx1", base={"cx_intensity": 1.0}, why="+ the context as strong as a cue (W_CX: a "
       "go tendency learned on every cue)"),
    _v("relief_quiet", GngReading(us="relief", nogo_outcome="none"),
       why="relief and quiet together"),
    _v("relief_neuron", GngReading(nogo="neuron", us="relief"),
       why="relief with the explicit no-go neuron"),
    _v("neuron_cx0", GngReading(nogo="neuron"), base={"cx_intensity": 0.0},
       why="the explicit no-go neuron with no context CS"),
    _v("neuron_learn", GngReading(nogo="neuron"), extra=_BIAS + ("omega", "eta_i", "eta_d"),
       why="the explicit no-go neuron, + Eq. 9's threshold Omega and the prediction's rates "
       "eta_i, eta_d (Eq. 6) fitted: the ZL papers fitted them per paradigm"),
    _v("neuron_omega", GngReading(nogo="neuron"), extra=_BIAS + ("omega",),
       why="the explicit no-go neuron, + Eq. 9's threshold Omega fitted"),
    _v("bias_w0", extra=_BIAS + ("w_init",),
       why="bias + the initial weights fitted: W(0) = w_init on the go neuron's CS inputs "
       "(reading R12's w_init; a go bias a naive network carries, gng's b)"),
    _v("neuron_w0", GngReading(nogo="neuron"), extra=_BIAS + ("w_init",),
       why="the explicit no-go neuron + the go neuron's initial CS weights w_init fitted (the "
       "two neurons no longer start alike: a go bias on the first trials)"),
    _v("relief_neuron_w0", GngReading(nogo="neuron", us="relief"), extra=_BIAS + ("w_init",),
       why="relief_neuron + the go neuron's initial CS weights w_init fitted"),
)}

#: fit_choices.py's ``zl`` on go/no-go data (chosen by the comparison of docs/fitting.md).
DEFAULT_GNG_VARIANT = "neuron_cx0"


def gng_variant(name: str) -> GngVariant:
    if name not in GNG_VARIANTS:
        raise ValueError(f"unknown go/no-go ZL variant {name!r}; known: {', '.join(GNG_VARIANTS)}")
    return GNG_VARIANTS[name]


def gng_model(name: str = DEFAULT_GNG_VARIANT, names=None) -> ZLModel:
    """The ZLModel of a named variant (``names``: other fitted parameters, same reading)."""
    v = gng_variant(name)
    if names is not None:
        v = GngVariant(v.name, v.reading, tuple(names), v.base, v.why)
    return v.model()
