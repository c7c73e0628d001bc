"""Closed-loop simulation: the one scan driver (``_loop``), ``simulate`` (``closed_loop``), the
online ``metrics`` and the continuous-time loop in diffrax (``ode``)."""

from .closed_loop import SimResult as SimResult
from .closed_loop import simulate as simulate
from .metrics import Metrics as Metrics

__all__ = ["simulate", "SimResult", "Metrics"]
