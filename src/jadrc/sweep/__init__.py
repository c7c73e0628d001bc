"""Vectorized robustness studies: one closed-loop simulation per parameter variation.

``config`` (the ``[sweep]`` table) -> ``variations`` (names, table, applying one) -> ``run``
(vmapped chunks sharded over the devices, online metrics) -> ``summary``.
"""

from .config import GRID_KEYS as GRID_KEYS
from .config import METRICS as METRICS
from .config import RANDOM_KEYS as RANDOM_KEYS
from .config import SWEEP_KEYS as SWEEP_KEYS
from .config import SweepConfig as SweepConfig
from .config import parse_sweep_table as parse_sweep_table
from .run import SweepResult as SweepResult
from .run import chunk_memory as chunk_memory
from .run import estimate as estimate
from .run import result_bytes as result_bytes
from .run import run_sweep as run_sweep
from .run import trajectories as trajectories
from .summary import QUANTILES as QUANTILES
from .summary import csv_text as csv_text
from .summary import grid_map as grid_map
from .summary import rank as rank
from .summary import summarize as summarize
from .variations import apply_variation as apply_variation
from .variations import targets as targets
from .variations import variation_rows as variation_rows
from .variations import variation_table as variation_table

__all__ = ["run_sweep", "SweepConfig", "SweepResult", "parse_sweep_table", "summarize", "csv_text",
           "grid_map", "rank", "trajectories", "variation_table", "chunk_memory", "targets",
           "apply_variation", "METRICS", "QUANTILES", "estimate", "variation_rows", "result_bytes"]
