"""Controllers: the abstract controller protocol, gains, the ESO, LADRC (every form), Han's
nonlinear pieces, DDC (one LADRC per loop of a square MIMO plant) and the DMC baseline."""

from . import gains as gains
from . import han as han
from .base import AbstractController as AbstractController
from .ddc import DDC as DDC
from .ddc import relative_gains as relative_gains
from .dmc import DMC as DMC
from .dmc import dmc_gain as dmc_gain
from .eso import ESO as ESO
from .ladrc import FORMS as FORMS
from .ladrc import LADRC as LADRC
from .ladrc import LADRCState as LADRCState
from .pid import PID as PID
from .pid import PIDState as PIDState

__all__ = ["AbstractController", "LADRC", "LADRCState", "PID", "PIDState", "FORMS", "ESO",
           "DDC", "DMC",
           "dmc_gain", "relative_gains", "gains", "han"]
