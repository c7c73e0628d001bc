"""jadrc: differentiable, vectorized active disturbance rejection control in JAX.

The curated public API; the subpackages hold the rest (see docs/ARCHITECTURE.md):
:mod:`jadrc.control`, :mod:`jadrc.plants`, :mod:`jadrc.signals`, :mod:`jadrc.sim`,
:mod:`jadrc.analysis`, :mod:`jadrc.tune`, :mod:`jadrc.sweep`, :mod:`jadrc.apps.gyro`,
:mod:`jadrc.config`.
"""

from . import analysis as analysis
from . import control as control
from . import plants as plants
from . import signals as signals
from .control import DDC as DDC
from .control import DMC as DMC
from .control import ESO as ESO
from .control import LADRC as LADRC
from .control import AbstractController as AbstractController
from .control import LADRCState as LADRCState
from .plants import AbstractPlant as AbstractPlant
from .plants import AbstractSampledPlant as AbstractSampledPlant
from .sim import Metrics as Metrics
from .sim import SimResult as SimResult
from .sim import simulate as simulate

__version__ = "0.1.0"

__all__ = ["AbstractController", "AbstractPlant", "AbstractSampledPlant", "LADRC",
           "LADRCState", "DDC", "DMC", "ESO", "Metrics", "SimResult", "simulate", "analysis",
           "control", "plants", "signals", "__version__"]
