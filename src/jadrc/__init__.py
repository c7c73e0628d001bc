"""jadrc: differentiable, vectorized active disturbance rejection control in JAX."""

from . import analysis as analysis
from . import design as design
from . import gains as gains
from . import han as han
from . import plants as plants
from . import signals as signals
from .controllers import LADRC as LADRC
from .controllers import LADRCState as LADRCState
from .ddc import DDC as DDC
from .metrics import Metrics as Metrics
from .observers import ESO as ESO
from .simulate import SimResult as SimResult
from .simulate import simulate as simulate

__version__ = "0.1.0"

__all__ = ["LADRC", "LADRCState", "DDC", "ESO", "Metrics", "SimResult", "simulate", "analysis",
           "design", "gains", "han", "plants", "signals", "__version__"]
