"""The ``[tune]`` table: one frozen dataclass per sub-table, each field one spec key (kind,
default and help in its metadata; the parser, ``jadrc autotune --help`` and the README tables
come from these definitions).  Overrides go through :func:`dataclasses.replace`."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .._deprecated import aliases
from .._params import get_param, param_names
from .._schema import (
    BOOL,
    DIST_KEYS,
    INT0,
    INT1,
    NONNEG,
    NUM,
    NUMLIST,
    POS,
    Choice,
    SpecError,
    _plain,
    check_distribution,
    check_fields,
    check_value,
    key,
    keys_of,
)

__all__ = ["TuneConfig", "CostConfig", "PlantBatchConfig", "LoopConstraintsConfig",
           "BaselineConfig"]



@dataclass(frozen=True)
class CostConfig:
    """``[tune.cost]``."""

    tracking: str = key(Choice("ise", "iae", "itae"), "ise", "tracking measure (noise-free run)")
    tracking_weight: float = key(NONNEG, 1.0, "")
    loop_weights: list | None = key(NUMLIST, None,
                                    "per-output (loop) weights of the tracking measure")
    effort_weight: float = key(NONNEG, 0.0, "weight of the control effort (integral of u^2)")
    noise_weight: float = key(NONNEG, 1.0, "weight of the noise-induced control measure (0 when "
                                         "the scenario has no noise)")
    noise_measure: str = key(Choice("variance", "total_variation"), "variance",
                             "variance or total variation of u_noisy - u_clean")
    noise_keys: int = key(INT1, 1, "noise realizations per plant (fixed keys, common to every "
                                   "candidate); the noise measure is their mean")
    h2_weight: float = key(NONNEG, 0.0, "weight of the analytic noise-to-control variance "
                                     "(sigma^2 Var_h2)")
    saturation_weight: float = key(NONNEG, 0.0, "weight of the time in saturation")
    overshoot_weight: float = key(NONNEG, 0.0, "weight of the overshoot (fraction)")
    diverged_penalty: float = key(POS, 100.0, "cost of a diverged run")
    normalize: str = key(Choice("start", "none"), "start",
                         "with several scenarios: each scenario's tracking term divided by its "
                         "value at the start point (\"none\": raw sums)")

    def __post_init__(self):
        check_fields(self, "tune.cost")
        if self.loop_weights is not None and min(self.loop_weights, default=0.0) < 0:
            raise SpecError(f"tune.cost.loop_weights: must be >= 0, got {self.loop_weights}")


@dataclass(frozen=True)
class PlantBatchConfig:
    """``[tune.robust]``: the batch of plant variations the cost is aggregated over; ``vary``:
    plant parameter -> ``{dist, low, high | mean, std}``."""

    samples: int = key(INT1, 1, "plant variations in the batch")
    aggregate: str = key(Choice("mean", "cvar", "smoothmax"), "mean",
                         "aggregation over the batch")
    alpha: float = key(NUM, 0.8, "CVaR level: mean of the worst (1 - alpha) fraction")
    temperature: float = key(POS, 0.1, "smooth max temperature, relative to the mean cost")
    vary: dict = field(default_factory=dict)

    def __post_init__(self):
        check_fields(self, "tune.robust")
        if not (0 <= self.alpha < 1):
            raise SpecError(f"tune.robust.alpha: must be in [0, 1), got {self.alpha}")
        if not isinstance(self.vary, dict):
            raise SpecError("tune.robust.vary: must be a table keyed by plant parameter")
        object.__setattr__(self, "vary", {k: check_distribution(f"tune.robust.vary.{k}", d)
                                          for k, d in self.vary.items()})
        if self.vary and self.samples < 2:
            raise SpecError("tune.robust.samples: must be >= 2 when tune.robust.vary is given")


@dataclass(frozen=True)
class BaselineConfig:
    """``[tune.baselines]``."""

    hand: dict | None = key("table of parameter values", None,
                            "the dissertation's hand tuning, e.g. {wc=4.5, wo=20}")
    rule_k: list = key(NUMLIST, [3.0, 5.0, 10.0], "ratios k of the rule of thumb wo = k wc")
    rule_grid: int = key(INT1, 12, "wc grid points (log-spaced in the wc bounds) per k")
    random_search: bool = key(BOOL, True,
                              "random search with the gradient run's simulation count")
    nelder_mead: bool = key(BOOL, True, "scipy Nelder-Mead with the same simulation count")
    cmaes: bool = key(BOOL, True, "CMA-ES (the cmaes package; each generation one batch) with "
                                  "the same simulation count")
    simc_pid: bool = key(BOOL, True, "Skogestad's SIMC PI/PID (tau_c = theta) from the process "
                                     "model (plant type 'process' only)")
    tuned_pid: bool = key(BOOL, True, "a PID tuned by the same objective and constraints, "
                                      "started at SIMC (plant type 'process' only)")

    def __post_init__(self):
        check_fields(self, "tune.baselines", skip=("hand",))
        hand = self.hand
        if hand is not None:
            if not isinstance(hand, dict) or not hand:
                raise SpecError("tune.baselines.hand: must be a table of parameter values")
            for k, v in hand.items():
                if check_value(f"tune.baselines.hand.{k}", NUM, _plain(v)) == 0:
                    raise SpecError(f"tune.baselines.hand.{k}: must be nonzero (with the sign "
                                    f"of tune.bounds.{k}), got 0")
            object.__setattr__(self, "hand", {k: float(v) for k, v in hand.items()})
        for k in self.rule_k:
            if k <= 0:
                raise SpecError(f"tune.baselines.rule_k: ratios must be > 0, got {k}")


@dataclass(frozen=True)
class LoopConstraintsConfig:
    """``[tune.robustness]``: the loop-robustness constraints, enforced (worst case over the plant
    batch, each plant linearized at the final reference's equilibrium).  None: not imposed."""

    ms: float | None = key(POS, None, "upper bound on the sensitivity peak Ms (1 < ms <= 10; "
                                      "1.4-2 usual)")
    mt: float | None = key(POS, None, "upper bound on the complementary sensitivity peak Mt")
    gain_margin: float | None = key(POS, None, "lower bound on the gain margin (factor > 1)")
    phase_margin: float | None = key(POS, None, "lower bound on the phase margin, degrees")
    delay_margin: float | None = key(POS, None, "lower bound on the delay margin, seconds")
    noise_gain: float | None = key(POS, None, "upper bound on the peak |C S| (noise to control)")
    penalty: float | None = key(POS, None, "exact-penalty weight per unit relative violation "
                                "(default: 10 x tune.cost.diverged_penalty)")
    tolerance: float = key(POS, 1e-3, "relative violation still counted as met")

    def __post_init__(self):
        check_fields(self, "tune.robustness")
        if self.ms is not None and self.ms <= 1:
            raise SpecError(f"tune.robustness.ms: must be > 1 (|S| >= 1 at some frequency for "
                            f"every loop), got {self.ms}")
        if self.mt is not None and self.mt < 1:
            raise SpecError(f"tune.robustness.mt: must be >= 1, got {self.mt}")
        for name in ("ms", "mt"):
            v = getattr(self, name)
            if v is not None and v > MAX_PEAK:
                raise SpecError(
                    f"tune.robustness.{name}: {v:g} bounds nothing a usable loop reaches "
                    f"(1.2 - 2.0 is the usual range; a peak of {MAX_PEAK:g} allows a gain "
                    f"margin of {MAX_PEAK / (MAX_PEAK - 1):.2f}); allowed: "
                    f"{'1 <' if name == 'ms' else '1 <='} {name} <= {MAX_PEAK:g}")
        if self.gain_margin is not None and self.gain_margin <= 1:
            raise SpecError(f"tune.robustness.gain_margin: must be a factor > 1, got "
                            f"{self.gain_margin}")
        if self.phase_margin is not None and self.phase_margin >= 90:
            raise SpecError(f"tune.robustness.phase_margin: must be in (0, 90) degrees, got "
                            f"{self.phase_margin}")

    @property
    def active(self) -> dict:
        """``{name: bound}`` of the imposed constraints."""
        return {k: getattr(self, k) for k in ROBUSTNESS_NAMES if getattr(self, k) is not None}


#: the constraint names of [tune.robustness], with their sense
ROBUSTNESS_NAMES = {"ms": "max", "mt": "max", "noise_gain": "max", "gain_margin": "min",
                    "phase_margin": "min", "delay_margin": "min"}


@dataclass(frozen=True)
class TuneConfig:
    """``[tune]``: the tuned parameters, their bounds and start, the ratio constraints
    ``(num, den, k)`` meaning ``num >= k den``, the optimizer settings and the sub-tables."""

    params: list = key(NUMLIST.replace("numbers", "names"), None,
                       "controller leaves to tune, e.g. [\"wc\", \"wo\"] (any of wc, wo, b0, ...)")
    bounds: dict = field(default_factory=dict)
    init: dict = field(default_factory=dict)
    constraints: list = field(default_factory=list)
    iterations: int = key(INT1, 60, "gradient iterations per start")
    learning_rate: float = key(POS, 0.05, "Adam step in log space (0.05 ~ 5 % per step)")
    optimizer: str = key(Choice("auto", "adam", "sgd", "adabelief", "lbfgs", "slsqp"), "auto",
                         "auto: a local stage from the start (SLSQP with [tune.robustness] as "
                         "constraints, or L-BFGS without them), a global stage (population, "
                         "generations), a batched polish of its best candidates "
                         "(polish_starts), then the local stage from the best; a name "
                         "overrides it with that optimizer alone from the start point(s): "
                         "adam, sgd, adabelief (optax), lbfgs (a zoom line search), slsqp")
    population: int = key(INT0, 0, "auto: candidates of the global stage (shifted Halton "
                                   "points of the log box, the start among them), simulated "
                                   "as one batch; 0: 32 per tuned parameter, at least 64 and "
                                   "at most 1024")
    generations: int = key(INT0, 0, "auto: CMA-ES generations after the population (each "
                                    "population / 4 candidates, one batch)")
    polish_starts: int = key(INT1, 3, "auto: the best distinct candidates polished at once "
                                      "(batched BFGS)")
    polish_iterations: int = key(INT0, 5, "auto: iterations of the batched polish")
    schedule: str = key(Choice("constant", "cosine"), "constant", "learning-rate schedule")
    lr_floor: float = key(NONNEG, 0.0, "cosine schedule: the step at the last iteration, as a "
                                     "fraction of learning_rate")
    clip: float = key(POS, 1.0, "gradient clipping by global norm (log space)")
    patience: int = key(INT1, 15, "stop after this many iterations without improvement")
    min_delta: float = key(NUM, 1e-4, "relative improvement that counts")
    multi_start: int = key(INT1, 1, "named optimizers: starts (the initial point plus random "
                                    "points in the bounds); auto: its global stage")
    mode: str = key(Choice("reverse", "forward"), "reverse",
                    "autodiff mode (benchmarks/bench_autotune.py measures both)")
    seed: int = key(INT0, 0, "seed of plant samples, noise keys, starts and random search")
    rescue_samples: int = key(INT1, 32, "random candidates tried when every run of a start "
                                        "diverges")
    cost: CostConfig = field(default_factory=CostConfig)
    robust: PlantBatchConfig = field(default_factory=PlantBatchConfig)
    baselines: BaselineConfig = field(default_factory=BaselineConfig)
    robustness: LoopConstraintsConfig = field(default_factory=LoopConstraintsConfig)

    def __post_init__(self):
        names = self.params
        if isinstance(names, tuple):
            names = list(names)
        if (not isinstance(names, list) or not names
                or not all(isinstance(n, str) for n in names)):
            raise SpecError(f"tune.params: must be a non-empty list of controller leaf names, "
                            f"got {names!r}")
        if len(set(names)) != len(names):
            raise SpecError(f"tune.params: repeated names in {names}")
        object.__setattr__(self, "params", names)
        check_fields(self, "tune", skip=("params",))
        for name, cls in (("cost", CostConfig), ("robust", PlantBatchConfig),
                          ("baselines", BaselineConfig), ("robustness", LoopConstraintsConfig)):
            v = getattr(self, name)
            if isinstance(v, dict):  # a Python user's table
                object.__setattr__(self, name, cls(**v))
            elif not isinstance(v, cls):
                raise SpecError(f"tune.{name}: must be a {cls.__name__} (or a dict of its "
                                f"keys), got {type(v).__name__}")
        for t in ("bounds", "init"):
            tbl = getattr(self, t)
            if not isinstance(tbl, dict):
                raise SpecError(f"tune.{t}: must be a table keyed by parameter name")
            for k in tbl:
                if k not in names:
                    raise SpecError(f"tune.{t}.{k}: not a tuned parameter; tuned: "
                                    f"{', '.join(names)}")
        init = {n: check_value(f"tune.init.{n}", NUM, _plain(v)) for n, v in self.init.items()}
        bounds = {}
        for n, b in self.bounds.items():
            b = check_value(f"tune.bounds.{n}", NUMLIST, _plain(b))
            if len(b) != 2 or not (0 < b[0] < b[1] or b[0] < b[1] < 0) or \
                    not all(map(math.isfinite, b)):
                raise SpecError(f"tune.bounds.{n}: must be [low, high] with 0 < low < high, or "
                                f"low < high < 0 for a negative parameter (a b0 of a loop "
                                f"whose input gain is negative; tuning runs in log |value|), "
                                f"got {_plain(self.bounds[n])!r}")
            bounds[n] = (b[0], b[1])
        for n, v in init.items():
            if n in bounds and (v <= 0) != (bounds[n][1] < 0) or v == 0:
                raise SpecError(f"tune.init.{n}: must be nonzero with the sign of "
                                f"tune.bounds.{n} (log |value| tuning), got {v}")
            if n in bounds:
                v = init[n] = _snap(v, bounds[n])
            if n in bounds and not (bounds[n][0] <= v <= bounds[n][1]):
                raise SpecError(f"tune.init.{n}: {v} is outside tune.bounds.{n} = "
                                f"{list(bounds[n])}")
        object.__setattr__(self, "init", init)
        object.__setattr__(self, "bounds", bounds)
        object.__setattr__(self, "constraints", _constraints(self.constraints, names))
        for k, v in (self.baselines.hand or {}).items():
            if k not in names:
                raise SpecError(f"tune.baselines.hand.{k}: not a tuned parameter")
            if k in bounds and (v < 0) != (bounds[k][1] < 0):
                raise SpecError(f"tune.baselines.hand.{k}: {v} has not the sign of "
                                f"tune.bounds.{k} = {list(bounds[k])}")

    def for_spec(self, spec) -> TuneConfig:
        """:meth:`resolved` against a spec's plant, controller and scenarios."""
        return self.resolved(plant=spec.plant, controller=spec.controller,
                             has_noise=any("noise" in sc.sim_kwargs
                                           for sc in [*spec.scenarios] or [spec]))

    def resolved(self, *, plant, controller, has_noise: bool) -> TuneConfig:
        """This config checked against the plant and the controller it tunes, with what they
        decide filled in: each tuned name a scalar leaf of ``controller``; ``init`` from the
        controller's values and ``bounds`` a decade either side of it where not given;
        ``cost.loop_weights`` one per loop; ``robust.vary`` names the plant's parameters within
        their range; the noise weight 0 where no scenario has noise (``has_noise``)."""
        leaves = param_names(controller)
        for n in self.params:
            if n not in leaves:
                raise SpecError(f"tune.params: {n!r} is not a scalar controller leaf; allowed: "
                                f"{', '.join(leaves)}")
        init, bounds = _init_and_bounds(self.bounds, self.init, self.params, controller)
        cost = self.cost
        if cost.loop_weights is not None and len(cost.loop_weights) != controller.n_outputs:
            raise SpecError(f"tune.cost.loop_weights: must have {controller.n_outputs} value(s), "
                            f"one per loop, got {len(cost.loop_weights)}")
        if cost.noise_weight != 0 and not has_noise and cost.h2_weight == 0:
            cost = dataclasses.replace(cost, noise_weight=0.0)  # no noise: nothing to penalize
        allowed = plant.parameter_names()
        for pname, d in self.robust.vary.items():
            path = f"tune.robust.vary.{pname}"
            if pname not in allowed:
                raise SpecError(f"{path}: not a scalar parameter of the plant "
                                f"({type(plant).__name__}); allowed: {', '.join(allowed)}")
            _check_bounds(path, pname, d, plant)
        return dataclasses.replace(self, init=init, bounds=bounds, cost=cost)


def population_size(cfg: TuneConfig) -> int:
    """The global stage's population: ``tune.population``, or where that is 0 (the default)
    32 per tuned parameter, at least 64 and at most 1024."""
    return cfg.population or min(1024, max(64, 32 * len(cfg.params)))


TUNE_KEYS = keys_of(TuneConfig)
ROBUSTNESS_KEYS = keys_of(LoopConstraintsConfig)
COST_KEYS = keys_of(CostConfig)
ROBUST_KEYS = keys_of(PlantBatchConfig)
VARY_KEYS = DIST_KEYS
BASELINE_KEYS = keys_of(BaselineConfig)


#: the largest Ms / Mt bound accepted: above it the bound constrains no usable loop (a likely
#: typo, e.g. 160 for 1.60)
MAX_PEAK = 10.0


#: a start this close to a bound (relative) is on it: a tuned value read back (exp of its log
#: coordinate) may miss the bound it ended on by a rounding
_SNAP = 1e-9


def _snap(v, b):
    """``v`` onto the bound of ``b = (low, high)`` it misses by a rounding (:data:`_SNAP`; in
    magnitude: a negative box is ``low < high < 0``)."""
    sign = -1.0 if b[1] < 0 else 1.0
    lo, hi = sorted((abs(b[0]), abs(b[1])))
    a = abs(v) if (v < 0) == (sign < 0) else None
    if a is None:
        return v
    if lo * (1 - _SNAP) <= a < lo:
        return sign * lo
    if hi < a <= hi * (1 + _SNAP):
        return sign * hi
    return v


def _init_and_bounds(bt, it, names, controller):
    """``(init, bounds)`` of every tuned name: the given values (checked by
    :class:`TuneConfig`), else the controller's value and a decade either side of it."""
    init, bounds = {}, {}
    for n in names:
        init[n] = it[n] if n in it else float(np.asarray(get_param(controller, n)))
        if n in bt:
            b = list(bt[n])
        else:
            if init[n] == 0:
                raise SpecError(f"tune.bounds.{n}: required (log |value| tuning needs a nonzero "
                                f"value; the initial value is 0)")
            b = sorted([init[n] / 10.0, init[n] * 10.0])
        if init[n] == 0 or (init[n] < 0) != (b[1] < 0):
            raise SpecError(f"tune.init.{n}: must be nonzero with the sign of tune.bounds.{n} "
                            f"(log |value| tuning), got {init[n]}")
        init[n] = _snap(init[n], b)
        if not (b[0] <= init[n] <= b[1]):
            raise SpecError(f"tune.init.{n}: {init[n]} is outside tune.bounds.{n} = {b}")
        bounds[n] = (b[0], b[1])
    return init, bounds


def _constraints(raw_cons, names):
    """``[{num = "wo", den = "wc", min_ratio = 3.0}]`` (or ``(num, den, k)`` tuples) ->
    ``[(num, den, k)]``."""
    if not isinstance(raw_cons, (list, tuple)):
        raise SpecError("tune.constraints: must be a list of tables {num, den, min_ratio}")
    cons = []
    for i, c in enumerate(raw_cons):
        path = f"tune.constraints[{i}]"
        if isinstance(c, tuple) and len(c) == 3:
            c = {"num": c[0], "den": c[1], "min_ratio": _plain(c[2])}
        if not isinstance(c, dict) or set(c) != {"num", "den", "min_ratio"}:
            raise SpecError(f"{path}: must be a table with exactly num, den, min_ratio "
                            f"(meaning num >= min_ratio * den)")
        for k in ("num", "den"):
            if c[k] not in names:
                raise SpecError(f"{path}.{k}: {c[k]!r} is not a tuned parameter")
        cons.append((c["num"], c["den"], check_value(f"{path}.min_ratio", POS, c["min_ratio"])))
    return cons


def _check_bounds(path, name, d, plant):
    """A variation within the plant's structural range (e.g. a dead time within its delay
    line); normal draws are checked when they are drawn (:class:`~jadrc.tune.Problem`)."""
    if d["dist"] != "normal":
        try:
            plant.check_range(name, d["low"], d["high"])
        except ValueError as e:
            raise SpecError(f"{path}: {e}") from None


# the names before (one minor version, with a DeprecationWarning)
__getattr__ = aliases(globals(), {"RobustConfig": "PlantBatchConfig",
                                  "RobustnessConfig": "LoopConstraintsConfig"})
