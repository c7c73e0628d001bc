"""The ``[sweep]`` table: axes (grid and Monte Carlo) and options, one definition per key."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._schema import (
    BOOL,
    DIST_KEYS,
    INT0,
    INT1,
    NUM,
    NUMLIST,
    POS,
    Choice,
    ChoiceList,
    SpecError,
    check_distribution,
    check_fields,
    check_table,
    key,
    keys_of,
)
from .variations import check_names, check_values, random_draws

__all__ = ["SweepConfig", "parse_sweep_table", "METRICS"]

METRICS = ("ise", "iae", "itae", "max_abs_error", "overshoot", "settling_time", "final_error",
           "effort", "total_variation", "peak_u", "time_saturated", "u_var", "u_noise_var")

GRID_KEYS = {
    "values": (NUMLIST, None, "explicit values"),
    "linear": (NUMLIST, None, "[start, stop, num] linearly spaced"),
    "log": (NUMLIST, None, "[start, stop, num] log spaced (start, stop > 0)"),
}
RANDOM_KEYS = DIST_KEYS


@dataclass(frozen=True)
class SweepConfig:
    """``[sweep]``: the grid axes (name -> values), the random axes (name -> distribution
    table) and the options below (each field with a kind is one spec key)."""

    grid: dict = field(default_factory=dict)  # name -> np.ndarray of values
    random: dict = field(default_factory=dict)  # name -> {dist, low, high | mean, std}
    grid_scale: dict = field(default_factory=dict)  # name -> "linear" | "log"
    samples: int = key(INT1, 1, "Monte Carlo draws per grid point (of the [sweep.random] axes)")
    seed: int = key(INT0, 0, "seed of the Monte Carlo draws")
    chunk: int = key(INT0, 0, "variations per chunk (0: automatic, 16384 per device)")
    unstable_error: float = key(POS, 0.5, "final |e| above this fraction of the reference step "
                                          "|r_end - y0| (absolute if the reference does not "
                                          "move): unstable")
    settle_by: float = key(POS, 0.9, "fraction of the horizon by which a run counts as settled")
    noise_twin: bool = key(BOOL, True, "with noise: noise-free tracking + noise-induced control "
                                       "variance from a lockstep noisy twin (2 simulations per "
                                       "run)")
    common_noise: bool = key(BOOL, True, "the same noise realization for every variation")
    trajectories: int = key(INT0, 3, "save the trajectories of the k best and k worst")
    rank_by: str = key(Choice(*METRICS), "iae", "metric ranking best / worst and shown in heat "
                                                "maps")
    cvar_alpha: float = key(NUM, 0.9, "CVaR level: mean of the worst (1 - alpha) fraction")
    metrics: list = key(ChoiceList(*METRICS), None,
                        "the metrics to compute (default: all); final_error, settling_time (the "
                        "unstable and settled flags) and rank_by are always computed, the others "
                        "cost nothing when left out")
    store: str = key(Choice("all", "summary"), "all",
                     "'all': every variation's parameters, metrics and flags (variations.csv; "
                     "O(N) memory); 'summary': only the online summary (statistics with "
                     "histogram quantiles, the extreme runs, heat-map cells; O(chunk) memory)")
    engine: str = key(Choice("fast", "general"), "fast",
                      "the loop: 'fast' (each array element its own batch of scalars, the "
                      "per-variation constants computed once per chunk, shared signals once per "
                      "step) or 'general' (one run's loop, vmapped); the same results")
    heatmaps: list = key("list of [axis, axis] pairs", None,
                         "grid axis pairs to map (default: the first two grid axes)")

    def __post_init__(self):
        check_fields(self, "sweep")  # the keys' kinds, as the spec parser checks them
        if not (0 <= self.cvar_alpha < 1):
            raise SpecError(f"sweep.cvar_alpha: must be in [0, 1), got {self.cvar_alpha}")
        if self.settle_by > 1:
            raise SpecError(f"sweep.settle_by: must be a fraction of the horizon in (0, 1], "
                            f"got {self.settle_by}")

    @property
    def names(self):
        return list(self.grid) + list(self.random)

    @property
    def size(self):
        return int(np.prod([len(v) for v in self.grid.values()], dtype=np.int64)) * self.samples


SWEEP_KEYS = keys_of(SweepConfig)


def _flatten(path, tbl, leaf_keys):
    """``{"controller": {"wc": {...}}}`` and ``{"controller.wc": {...}}`` -> flat names."""
    out = {}
    for k, v in tbl.items():
        # a nested part table holds tables; a table of numbers / lists is an axis (checked
        # against leaf_keys, so a misspelled key is named as such)
        if isinstance(v, dict) and v and not (set(v) & set(leaf_keys)) and all(
                isinstance(x, dict) for x in v.values()):
            for kk, vv in _flatten(f"{path}.{k}", v, leaf_keys).items():
                out[f"{k}.{kk}"] = vv
        else:
            out[k] = v
    return out


def _grid_values(path, d):
    kw = check_table(path, d, GRID_KEYS)
    if len(kw) != 1:
        raise SpecError(f"{path}: give exactly one of values, linear = [start, stop, num], "
                        f"log = [start, stop, num]")
    (kind, v), = kw.items()
    if kind == "values":
        if not v:
            raise SpecError(f"{path}.values: must not be empty")
        return np.asarray(v, float), "linear"
    if len(v) != 3 or v[2] < 1 or v[2] != int(v[2]):
        raise SpecError(f"{path}.{kind}: must be [start, stop, num] with an integer num >= 1, "
                        f"got {v}")
    if kind == "log":
        if v[0] <= 0 or v[1] <= 0:
            raise SpecError(f"{path}.log: start and stop must be > 0, got {v}")
        return np.geomspace(v[0], v[1], int(v[2])), "log"
    return np.linspace(v[0], v[1], int(v[2])), "linear"


def parse_sweep_table(data, spec, rebuild=None) -> SweepConfig:
    """Validate the ``[sweep]`` table of a spec (``spec``: the plant, controller and scenario
    parsed so far, which give the sweepable names).  ``rebuild(raw)``: parses a changed TOML
    document, to check that every swept value obeys the rules of its key (None: not checked)."""
    if not isinstance(data, dict):
        raise SpecError("sweep: must be a table")
    kw = check_table("sweep", {k: v for k, v in data.items() if k not in ("grid", "random")},
                     {k: v for k, v in SWEEP_KEYS.items() if k != "heatmaps"},
                     extra=("heatmaps",))
    SweepConfig(**kw)  # the values' own rules (cvar_alpha, settle_by), before the axes
    grid = data.get("grid", {})
    rand = data.get("random", {})
    for t, tbl in (("grid", grid), ("random", rand)):
        if not isinstance(tbl, dict):
            raise SpecError(f"sweep.{t}: must be a table keyed by target name, e.g. "
                            f"\"controller.wo\"")
    grid = _flatten("sweep.grid", grid, GRID_KEYS)
    rand = _flatten("sweep.random", rand, RANDOM_KEYS)
    check_names(spec, list(grid) + list(rand), "sweep")
    both = set(grid) & set(rand)
    if both:
        raise SpecError(f"sweep: {sorted(both)[0]} is in both sweep.grid and sweep.random")
    gv, gs, rv = {}, {}, {}
    for n, d in grid.items():
        gv[n], gs[n] = _grid_values(f"sweep.grid.{n}", d)
    for n, d in rand.items():
        rv[n] = check_distribution(f"sweep.random.{n}", d)
    if not gv and not rv:
        raise SpecError("sweep: give at least one axis in [sweep.grid] or [sweep.random]")
    if rv and kw["samples"] < 2 and not gv:
        raise SpecError("sweep.samples: must be >= 2 for a Monte Carlo sweep")
    heatmaps = []
    if "heatmaps" in data:
        hm = data["heatmaps"]
        if not isinstance(hm, list) or not all(
                isinstance(p, list) and len(p) == 2 and all(a in gv for a in p)
                and p[0] != p[1] for p in hm):
            raise SpecError(f"sweep.heatmaps: must be a list of [axis, axis] pairs of distinct "
                            f"grid axes ({', '.join(gv) or 'none'}), got {hm!r}")
        heatmaps = [tuple(p) for p in hm]
    elif len(gv) >= 2:
        heatmaps = [tuple(list(gv)[:2])]
    cfg = SweepConfig(grid=gv, random=rv, grid_scale=gs, heatmaps=heatmaps, **kw)
    if rebuild is not None:
        check_values(spec, gv, "sweep.grid", rebuild)
        check_values(spec, random_draws(cfg), "sweep.random", rebuild)
    return cfg
