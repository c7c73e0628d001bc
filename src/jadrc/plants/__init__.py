"""Plants: pure continuous-time dynamics with parameters as array leaves."""

from .base import AbstractPlant as AbstractPlant
from .base import AbstractSampledPlant as AbstractSampledPlant
from .cstr import CSTR as CSTR
from .delay import InputDelay as InputDelay
from .distillation import WoodBerry as WoodBerry
from .lti import LTIPlant as LTIPlant
from .matrix import ProcessMatrix as ProcessMatrix
from .mems import MEMSGyro as MEMSGyro
from .motion import MotionStage as MotionStage
from .nonlinear import ChainPlant as ChainPlant
from .nonlinear import Nonlinear37 as Nonlinear37
from .nonlinear import Nonlinear37Model as Nonlinear37Model
from .process import ProcessPlant as ProcessPlant

__all__ = ["AbstractPlant", "AbstractSampledPlant",
           "CSTR", "InputDelay", "LTIPlant", "MEMSGyro", "MotionStage", "ChainPlant",
           "Nonlinear37", "Nonlinear37Model", "ProcessMatrix", "ProcessPlant", "WoodBerry"]

from .._deprecated import aliases  # noqa: E402

# the name used before the abstract bases (one minor version, with a DeprecationWarning)
__getattr__ = aliases(globals(), {"Plant": "AbstractPlant"})
