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
from .engine import SweepResult as SweepResult
from .engine import chunk_memory as chunk_memory
from .engine import estimate as estimate
from .engine import result_bytes as result_bytes
from .engine import run_sweep as run_sweep
from .engine import trajectories as trajectories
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

__all__ += ["run"]


def run(plant, controller, *, scenario, grid=None, random=None, chunk: int | None = None,
        engine: str | None = None, progress=None, **options) -> SweepResult:
    """A sweep from Python objects, no TOML: every variation of ``plant`` and ``controller``
    over the ``grid`` axes (``{"controller.wo": values}``: a list or array of values, or a
    ``{"log" | "linear": [start, stop, num]}`` / ``{"values": [...]}`` table) and the Monte Carlo
    ``random`` axes (``{"plant.K": {"dist": "uniform", "low": ..., "high": ...}}``), run in the
    one ``scenario`` (a dict of ``[scenario]`` keys with :mod:`jadrc.signals` objects, as in
    :func:`jadrc.tune.autotune`).  ``options``: any other ``[sweep]`` key (``samples``,
    ``seed``, ``metrics``, ``rank_by``, ...).  Returns the :class:`SweepResult` of
    :func:`run_sweep`: ``params`` and ``metrics`` arrays keyed by name, one row per
    variation."""
    import numpy as np

    from ..sim.spec import spec_of

    spec = spec_of(plant, controller, scenario)
    if len(spec.scenarios) != 1:
        raise ValueError(f"scenario: a sweep runs one scenario, got {len(spec.scenarios)}")

    def axis(v):
        if isinstance(v, dict):
            return v
        return {"values": np.asarray(v, dtype=float).ravel().tolist()}

    table = {**options, "grid": {k: axis(v) for k, v in (grid or {}).items()},
             "random": {k: dict(v) for k, v in (random or {}).items()}}
    cfg = parse_sweep_table(table, spec)
    return run_sweep(spec, cfg, chunk=chunk, engine=engine, progress=progress)

