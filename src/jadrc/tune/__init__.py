"""Gradient-based tuning of ADRC parameters through the simulated closed loop.

``config`` (the ``[tune]`` table) -> ``objective`` (:class:`Problem`: plant batch, noise keys,
cost, aggregate) -> ``optimize`` (the one minimizer) and ``baselines`` -> :class:`TuneResult`.
:func:`autotune` runs it all.
"""

from .autotune import autotune as autotune
from .config import BASELINE_KEYS as BASELINE_KEYS
from .config import COST_KEYS as COST_KEYS
from .config import ROBUST_KEYS as ROBUST_KEYS
from .config import ROBUSTNESS_KEYS as ROBUSTNESS_KEYS
from .config import TUNE_KEYS as TUNE_KEYS
from .config import VARY_KEYS as VARY_KEYS
from .config import BaselineConfig as BaselineConfig
from .config import CostConfig as CostConfig
from .config import RobustConfig as RobustConfig
from .config import TuneConfig as TuneConfig
from .config import parse_tune_table as parse_tune_table
from .objective import Problem as Problem
from .result import TuneResult as TuneResult

__all__ = ["autotune", "Problem", "TuneResult", "TuneConfig", "CostConfig", "RobustConfig",
           "BaselineConfig", "parse_tune_table", "TUNE_KEYS", "COST_KEYS", "ROBUST_KEYS",
           "VARY_KEYS", "BASELINE_KEYS", "ROBUSTNESS_KEYS"]
