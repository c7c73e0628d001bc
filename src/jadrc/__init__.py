"""jadrc: differentiable, vectorized active disturbance rejection control in JAX.

The curated public API; the subpackages hold the rest (see docs/ARCHITECTURE.md):
:mod:`jadrc.control`, :mod:`jadrc.plants`, :mod:`jadrc.signals`, :mod:`jadrc.sim`,
:mod:`jadrc.analysis`, :mod:`jadrc.tune`, :mod:`jadrc.sweep`, :mod:`jadrc.apps.gyro`,
:mod:`jadrc.config`, :mod:`jadrc.export`; the tuner, the sweep, the spec parser and the
exporters are imported on first use (``import jadrc`` then ``jadrc.tune.autotune(...)``).
"""

from . import analysis as analysis
from . import control as control
from . import plants as plants
from . import signals as signals
from .control import DDC as DDC
from .control import DMC as DMC
from .control import ESO as ESO
from .control import LADRC as LADRC
from .control import PID as PID
from .control import AbstractController as AbstractController
from .control import LADRCState as LADRCState
from .plants import AbstractPlant as AbstractPlant
from .plants import AbstractSampledPlant as AbstractSampledPlant
from .sim import Metrics as Metrics
from .sim import SimResult as SimResult
from .sim import simulate as simulate

__version__ = "0.1.0"

#: subpackages imported on first use (``jadrc.tune.autotune(...)`` after ``import jadrc``):
#: the tuner, the sweep, the spec parser and the exporters pull in optax, scipy and the file
#: writers, which ``import jadrc`` alone does not need
_LAZY = ("apps", "config", "export", "io", "sim", "sweep", "tune")

__all__ = ["AbstractController", "AbstractPlant", "AbstractSampledPlant", "LADRC",
           "LADRCState", "DDC", "DMC", "ESO", "PID", "Metrics", "SimResult", "simulate",
           "analysis", "control", "plants", "signals", *_LAZY, "__version__"]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'jadrc' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
