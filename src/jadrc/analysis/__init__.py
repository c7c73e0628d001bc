"""Analysis: linear loop analysis (``linear``), chapter 4's bounds (``bounds``), design rules
(``design``), step-response identification (``identify``) and the robustness of a tuning
(``robustness``: :func:`robustness_report` gives Ms, margins, noise gain; nonlinear plants
linearized)."""

from . import bounds as bounds
from . import design as design
from . import identify as identify
from . import mimo as mimo
from . import robustness as robustness  # the module (callable as the deprecated function)
from .linear import LoopAnalysis as LoopAnalysis
from .linear import controller_polynomials as controller_polynomials
from .linear import discrete_lyapunov as discrete_lyapunov
from .linear import equivalent_controller as equivalent_controller
from .linear import loop_analysis as loop_analysis
from .linear import noise_to_control_variance as noise_to_control_variance
from .linear import plant_polynomials as plant_polynomials
from .robustness import linearize as linearize
from .robustness import robustness_report as robustness_report

__all__ = ["noise_to_control_variance", "discrete_lyapunov", "controller_polynomials",
           "plant_polynomials", "equivalent_controller", "loop_analysis", "LoopAnalysis",
           "bounds", "design", "identify", "mimo", "linearize", "robustness", "robustness_report"]
