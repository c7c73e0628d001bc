"""Gradient-based tuning of ADRC parameters through the simulated closed loop.

``config`` (the ``[tune]`` table) -> ``objective`` (:class:`Problem`: plant batch, noise keys,
cost, aggregate) -> ``optimize`` (the one minimizer) and ``baselines`` -> :class:`TuneResult`.
:func:`autotune` runs it all.
"""

from .._deprecated import aliases  # noqa: E402
from .autotune import autotune as autotune
from .config import BASELINE_KEYS as BASELINE_KEYS
from .config import COST_KEYS as COST_KEYS
from .config import ROBUST_KEYS as ROBUST_KEYS
from .config import ROBUSTNESS_KEYS as ROBUSTNESS_KEYS
from .config import TUNE_KEYS as TUNE_KEYS
from .config import VARY_KEYS as VARY_KEYS
from .config import BaselineConfig as BaselineConfig
from .config import CostConfig as CostConfig
from .config import LoopConstraintsConfig as LoopConstraintsConfig
from .config import PlantBatchConfig as PlantBatchConfig
from .config import TuneConfig as TuneConfig
from .objective import Problem as Problem
from .parse import parse_tune_table as parse_tune_table
from .result import Point as Point
from .result import TuneResult as TuneResult
from .solvers import Solver as Solver
from .solvers import TuneProblem as TuneProblem

# the *_KEYS tables (spec keys, for the command line's help and the README) are importable
# but not public API
__all__ = ["autotune", "Problem", "TuneResult", "Point", "TuneProblem", "Solver", "TuneConfig",
           "CostConfig", "PlantBatchConfig", "LoopConstraintsConfig", "BaselineConfig",
           "parse_tune_table"]

# the names before (one minor version, with a DeprecationWarning)
__getattr__ = aliases(globals(), {"RobustConfig": "PlantBatchConfig",
                                  "RobustnessConfig": "LoopConstraintsConfig"})
