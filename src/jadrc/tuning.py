"""Gradient-based tuning of ADRC parameters through the simulated closed loop.

The objective of a parameter vector ``theta`` (optimized as ``z = log theta``) is

    J(theta) = aggregate_i  c(theta; plant_i, key_i)

over a batch of plant variations (vmapped), with per-plant cost

    c = w_track * tracking + w_effort * effort + w_noise * noise + w_h2 * sigma^2 Var_h2(u)
        + w_sat * time_saturated + w_over * overshoot

where ``tracking`` is the ISE / IAE / ITAE of the *noise-free* run (optionally in a time
window), ``noise`` the variance (or total variation) of the noise-induced control
``u_noisy - u_clean`` from a lockstep twin run with fixed PRNG keys (common random numbers), and
``Var_h2`` the analytic noise-to-control variance
(:func:`jadrc.analysis.noise_to_control_variance`).
A diverged run costs ``diverged_penalty`` (finite, zero gradient).  ``aggregate`` is the mean,
CVaR_alpha (mean of the worst ``1 - alpha`` fraction) or a smooth max (log-sum-exp).

Optimization: optax (Adam by default) in log space, projected onto the bounds and the ratio
constraints (e.g. ``wo >= 3 wc``) after every step; a step that lands on a diverging candidate
is rejected (back to the best point, step size halved); early stop on stalled improvement;
optional multi-start.  Gradients by reverse mode (default: measured at 0.9-1.5x one forward
evaluation on this machine, against 1.7-1.9x for forward mode with 2-3 parameters, see
``benchmarks/bench_autotune.py``) or forward mode (``jacfwd``).

Baselines, on the same objective, plant batch and noise keys: the initial parameters, the
dissertation's hand tuning (when the spec names it), the rule of thumb ``wo = k wc`` with the
best ``wc`` on a grid for each ``k``, random search and Nelder-Mead (scipy) given as many
simulations as the gradient run.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ._params import get_param, param_names, set_params
from ._schema import (
    BOOL,
    DIST_KEYS,
    INT1,
    NUM,
    NUMLIST,
    POS,
    SpecError,
    check_distribution,
    check_table,
    check_value,
)
from .analysis import noise_to_control_variance
from .simulate import simulate

__all__ = ["TuneConfig", "CostConfig", "RobustConfig", "Problem", "autotune", "TuneResult",
           "parse_tune_table", "TUNE_KEYS", "COST_KEYS", "ROBUST_KEYS", "BASELINE_KEYS"]

TRACKING = ("ise", "iae", "itae")
AGGREGATES = ("mean", "cvar", "smoothmax")

TUNE_KEYS = {
    "params": (NUMLIST.replace("numbers", "names"), None,
               "controller leaves to tune, e.g. [\"wc\", \"wo\"] (any of wc, wo, b0, ...)"),
    "iterations": (INT1, 60, "gradient iterations per start"),
    "learning_rate": (POS, 0.05, "Adam step in log space (0.05 ~ 5 % per step)"),
    "optimizer": ("'adam' | 'sgd' | 'adabelief' | 'lbfgs'", "adam",
                  "optax optimizer; lbfgs: quasi-Newton with a zoom line search"),
    "schedule": ("'constant' | 'cosine'", "constant", "learning-rate schedule"),
    "clip": (POS, 1.0, "gradient clipping by global norm (log space)"),
    "patience": (INT1, 15, "stop after this many iterations without improvement"),
    "min_delta": (NUM, 1e-4, "relative improvement that counts"),
    "multi_start": (INT1, 1, "starts: the initial point plus random points in the bounds"),
    "mode": ("'reverse' | 'forward'", "reverse",
             "autodiff mode (benchmarks/bench_autotune.py measures both)"),
    "seed": ("integer >= 0", 0, "seed of plant samples, noise keys, starts and random search"),
    "rescue_samples": (INT1, 32, "random candidates tried when every run of a start diverges"),
}
COST_KEYS = {
    "tracking": ("'ise' | 'iae' | 'itae'", "ise", "tracking measure (noise-free run)"),
    "tracking_weight": (NUM, 1.0, ""),
    "loop_weights": (NUMLIST, None, "per-output (loop) weights of the tracking measure"),
    "effort_weight": (NUM, 0.0, "weight of the control effort (integral of u^2)"),
    "noise_weight": (NUM, 1.0, "weight of the noise-induced control measure"),
    "noise_measure": ("'variance' | 'total_variation'", "variance",
                      "variance or total variation of u_noisy - u_clean"),
    "h2_weight": (NUM, 0.0, "weight of the analytic noise-to-control variance (sigma^2 Var_h2)"),
    "saturation_weight": (NUM, 0.0, "weight of the time in saturation"),
    "overshoot_weight": (NUM, 0.0, "weight of the overshoot (fraction)"),
    "diverged_penalty": (POS, 100.0, "cost of a diverged run"),
}
ROBUST_KEYS = {
    "samples": (INT1, 1, "plant variations in the batch"),
    "aggregate": ("'mean' | 'cvar' | 'smoothmax'", "mean", "aggregation over the batch"),
    "alpha": (NUM, 0.8, "CVaR level: mean of the worst (1 - alpha) fraction"),
    "temperature": (POS, 0.1, "smooth max temperature, relative to the mean cost"),
}
VARY_KEYS = DIST_KEYS
BASELINE_KEYS = {
    "hand": ("table of parameter values", None,
             "the dissertation's hand tuning, e.g. {wc=4.5, wo=20}"),
    "rule_k": (NUMLIST, [3.0, 5.0, 10.0], "ratios k of the rule of thumb wo = k wc"),
    "rule_grid": (INT1, 12, "wc grid points (log-spaced in the wc bounds) per k"),
    "random_search": (BOOL, True, "random search with the gradient run's simulation count"),
    "nelder_mead": (BOOL, True, "scipy Nelder-Mead with the same simulation count"),
}


@dataclass
class CostConfig:
    tracking: str = "ise"
    tracking_weight: float = 1.0
    loop_weights: list | None = None
    effort_weight: float = 0.0
    noise_weight: float = 1.0
    noise_measure: str = "variance"
    h2_weight: float = 0.0
    saturation_weight: float = 0.0
    overshoot_weight: float = 0.0
    diverged_penalty: float = 100.0


@dataclass
class RobustConfig:
    samples: int = 1
    aggregate: str = "mean"
    alpha: float = 0.8
    temperature: float = 0.1
    vary: dict = field(default_factory=dict)  # plant param -> {dist, low, high | mean, std}


@dataclass
class TuneConfig:
    params: list
    bounds: dict
    init: dict = field(default_factory=dict)
    constraints: list = field(default_factory=list)  # (num, den, k): num >= k den
    iterations: int = 60
    learning_rate: float = 0.05
    optimizer: str = "adam"
    schedule: str = "constant"
    clip: float = 1.0
    patience: int = 15
    min_delta: float = 1e-4
    multi_start: int = 1
    mode: str = "reverse"
    seed: int = 0
    rescue_samples: int = 32
    cost: CostConfig = field(default_factory=CostConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    hand: dict | None = None
    rule_k: list = field(default_factory=lambda: [3.0, 5.0, 10.0])
    rule_grid: int = 12
    random_search: bool = True
    nelder_mead: bool = True


def _controller_leaves(controller):
    return param_names(controller)


def parse_tune_table(data, *, plant_kind, plant_params, controller, has_noise):
    """Validate the ``[tune]`` table of a spec into a :class:`TuneConfig`."""
    if not isinstance(data, dict):
        raise SpecError("tune: must be a table")
    sub = ("bounds", "init", "constraints", "cost", "robust", "baselines")
    raw = {k: v for k, v in data.items() if k not in sub}
    if "params" not in raw:
        raise SpecError("tune.params: required, e.g. params = [\"wc\", \"wo\"]")
    names = raw.pop("params")
    leaves = _controller_leaves(controller)
    if (not isinstance(names, list) or not names
            or not all(isinstance(n, str) for n in names)):
        raise SpecError(f"tune.params: must be a non-empty list of names from {leaves}, "
                        f"got {names!r}")
    for n in names:
        if n not in leaves:
            raise SpecError(f"tune.params: {n!r} is not a scalar controller leaf; allowed: "
                            f"{', '.join(leaves)}")
    if len(set(names)) != len(names):
        raise SpecError(f"tune.params: repeated names in {names}")
    keys = {k: v for k, v in TUNE_KEYS.items() if k != "params"}
    kw = check_table("tune", raw, keys)
    # initial values and bounds
    init = {}
    bounds = {}
    bt = data.get("bounds", {})
    it = data.get("init", {})
    for t, tbl in (("bounds", bt), ("init", it)):
        if not isinstance(tbl, dict):
            raise SpecError(f"tune.{t}: must be a table keyed by parameter name")
        for k in tbl:
            if k not in names:
                raise SpecError(f"tune.{t}.{k}: not a tuned parameter; tuned: {', '.join(names)}")
    for n in names:
        v0 = float(np.asarray(get_param(controller, n)))
        init[n] = check_value(f"tune.init.{n}", NUM, it[n]) if n in it else v0
        if n in bt:
            b = check_value(f"tune.bounds.{n}", NUMLIST, bt[n])
            if len(b) != 2 or not (0 < b[0] < b[1]) or not all(map(math.isfinite, b)):
                raise SpecError(f"tune.bounds.{n}: must be [low, high] with 0 < low < high, "
                                f"got {bt[n]!r}")
        else:
            if init[n] <= 0:
                raise SpecError(f"tune.bounds.{n}: required (log-space tuning needs a positive "
                                f"value; the initial value is {init[n]})")
            b = [init[n] / 10.0, init[n] * 10.0]
        if init[n] <= 0:
            raise SpecError(f"tune.init.{n}: must be > 0 for log-space tuning, got {init[n]}")
        if not (b[0] <= init[n] <= b[1]):
            raise SpecError(f"tune.init.{n}: {init[n]} is outside tune.bounds.{n} = {b}")
        bounds[n] = (b[0], b[1])
    # constraints: [{num = "wo", den = "wc", min_ratio = 3.0}]
    cons = []
    raw_cons = data.get("constraints", [])
    if not isinstance(raw_cons, list):
        raise SpecError("tune.constraints: must be a list of tables {num, den, min_ratio}")
    for i, c in enumerate(raw_cons):
        path = f"tune.constraints[{i}]"
        if not isinstance(c, dict) or set(c) != {"num", "den", "min_ratio"}:
            raise SpecError(f"{path}: must be a table with exactly num, den, min_ratio "
                            f"(meaning num >= min_ratio * den)")
        for k in ("num", "den"):
            if c[k] not in names:
                raise SpecError(f"{path}.{k}: {c[k]!r} is not a tuned parameter")
        k = check_value(f"{path}.min_ratio", POS, c["min_ratio"])
        cons.append((c["num"], c["den"], k))
    cost = CostConfig(**check_table("tune.cost", data.get("cost", {}), COST_KEYS))
    if cost.loop_weights is not None and len(cost.loop_weights) != controller.n_outputs:
        raise SpecError(f"tune.cost.loop_weights: must have {controller.n_outputs} value(s), one "
                        f"per loop, got {len(cost.loop_weights)}")
    if cost.noise_weight != 0 and not has_noise and cost.h2_weight == 0:
        cost.noise_weight = 0.0  # no noise in the scenario: nothing to penalize
    rdata = data.get("robust", {})
    if not isinstance(rdata, dict):
        raise SpecError("tune.robust: must be a table")
    rkw = check_table("tune.robust", {k: v for k, v in rdata.items() if k != "vary"}, ROBUST_KEYS)
    if not (0 <= rkw["alpha"] < 1):
        raise SpecError(f"tune.robust.alpha: must be in [0, 1), got {rkw['alpha']}")
    vary = {}
    vdata = rdata.get("vary", {})
    if not isinstance(vdata, dict):
        raise SpecError("tune.robust.vary: must be a table keyed by plant parameter")
    for pname, d in vdata.items():
        path = f"tune.robust.vary.{pname}"
        if pname not in plant_params or not isinstance(plant_params[pname], float):
            allowed = [k for k, v in plant_params.items() if isinstance(v, float)]
            raise SpecError(f"{path}: not a scalar parameter of plant type {plant_kind!r}; "
                            f"allowed: {', '.join(allowed)}")
        dv = check_distribution(path, d)
        vary[pname] = dv
    if vary and rkw["samples"] < 2:
        raise SpecError("tune.robust.samples: must be >= 2 when tune.robust.vary is given")
    robust = RobustConfig(vary=vary, **rkw)
    bl = data.get("baselines", {})
    if not isinstance(bl, dict):
        raise SpecError("tune.baselines: must be a table")
    hand = bl.get("hand")
    bkw = check_table("tune.baselines", {k: v for k, v in bl.items() if k != "hand"},
                      {k: v for k, v in BASELINE_KEYS.items() if k != "hand"})
    if hand is not None:
        if not isinstance(hand, dict) or not hand:
            raise SpecError("tune.baselines.hand: must be a table of parameter values")
        for k, v in hand.items():
            if k not in names:
                raise SpecError(f"tune.baselines.hand.{k}: not a tuned parameter")
            check_value(f"tune.baselines.hand.{k}", POS, v)
        hand = {k: float(v) for k, v in hand.items()}
    for k in bkw["rule_k"]:
        if k <= 0:
            raise SpecError(f"tune.baselines.rule_k: ratios must be > 0, got {k}")
    return TuneConfig(params=names, bounds=bounds, init=init, constraints=cons, cost=cost,
                      robust=robust, hand=hand, **kw, **bkw)


# -- the objective ------------------------------------------------------------------------------

def _sample_variations(cfg: TuneConfig, plant_params):
    """Plant parameter values (S each), seeded; the nominal plant when nothing varies."""
    S = cfg.robust.samples if cfg.robust.vary else 1
    key = jax.random.PRNGKey(cfg.seed)
    vals = {}
    for i, (name, d) in enumerate(sorted(cfg.robust.vary.items())):
        k = jax.random.fold_in(key, 1000 + i)
        if d["dist"] == "uniform":
            v = jax.random.uniform(k, (S,), minval=d["low"], maxval=d["high"])
        elif d["dist"] == "loguniform":
            v = jnp.exp(jax.random.uniform(k, (S,), minval=math.log(d["low"]),
                                           maxval=math.log(d["high"])))
        else:
            v = d["mean"] + d["std"] * jax.random.normal(k, (S,))
        vals[name] = v
    return S, vals


class Problem:
    """The tuning objective of a spec: plant batch, noise keys, cost and constraints."""

    def __init__(self, spec, cfg: TuneConfig | None = None):
        from .spec import make_plant

        cfg = cfg if cfg is not None else spec.tune
        if cfg is None:
            raise ValueError("the spec has no [tune] table")
        self.spec, self.cfg = spec, cfg
        self.names = list(cfg.params)
        self.lo = np.log([cfg.bounds[n][0] for n in self.names])
        self.hi = np.log([cfg.bounds[n][1] for n in self.names])
        self.z0 = np.log([cfg.init[n] for n in self.names])
        self.S, vals = _sample_variations(cfg, spec.plant_params)
        base = {k: v for k, v in spec.plant_params.items()}
        self.variations = {k: np.asarray(v).tolist() for k, v in vals.items()}
        self.plants = jax.vmap(lambda v: make_plant(spec, {**base, **v}))(
            {k: v for k, v in vals.items()}) if vals else jax.tree.map(
            lambda a: jnp.asarray(a)[None], spec.plant)
        kw = dict(spec.sim_kwargs)
        key = kw.pop("key")
        self.keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(self.S))
        self.noise = kw.get("noise")
        self.twin = self.noise is not None and cfg.cost.noise_weight != 0
        if self.twin:
            kw["noise_twin"] = True
        elif self.noise is not None:
            kw.pop("noise")  # noise not penalized: tune on the noise-free loop
        self.sim_kwargs = kw
        self.sims_per_eval = self.S * (2 if self.twin else 1)
        self._value_batch = jax.jit(jax.vmap(self._objective))
        if cfg.mode == "forward":
            self._grad_fn = self._value_and_grad_fwd
        else:
            self._grad_fn = jax.value_and_grad(self._objective, has_aux=True)
        self._grad = jax.jit(self._grad_fn)

    # -- pieces
    def controller(self, theta):
        c = self.spec.controller
        return set_params(c, self.names, [theta[i] for i in range(len(self.names))])

    def per_plant(self, theta, plant, key):
        cfg = self.cfg.cost
        ctrl = self.controller(theta)
        m = simulate(plant, ctrl, key=key, save="metrics", **self.sim_kwargs).metrics
        per_loop = getattr(m, cfg.tracking)
        if cfg.loop_weights is not None:
            per_loop = per_loop * jnp.asarray(cfg.loop_weights, per_loop.dtype)
        tracking = jnp.sum(per_loop)
        noise = jnp.sum(m.u_noise_var if cfg.noise_measure == "variance" else m.u_noise_tv)
        c = cfg.tracking_weight * tracking
        if cfg.effort_weight:
            c = c + cfg.effort_weight * jnp.sum(m.effort)
        if self.twin:
            c = c + cfg.noise_weight * noise
        if cfg.saturation_weight:
            c = c + cfg.saturation_weight * jnp.sum(m.time_saturated)
        if cfg.overshoot_weight:
            c = c + cfg.overshoot_weight * jnp.sum(m.overshoot)
        c = jnp.where(m.diverged | ~jnp.isfinite(c), cfg.diverged_penalty, c)
        return c, dict(tracking=tracking, noise=noise, diverged=m.diverged,
                       effort=jnp.sum(m.effort))

    def aggregate(self, c):
        r = self.cfg.robust
        if r.aggregate == "mean" or c.shape[0] == 1:
            return jnp.mean(c)
        if r.aggregate == "cvar":
            k = max(1, int(math.ceil((1.0 - r.alpha) * c.shape[0])))
            return jnp.mean(jnp.sort(c)[-k:])
        scale = jax.lax.stop_gradient(jnp.mean(jnp.abs(c))) * r.temperature + 1e-12
        return scale * (jax.scipy.special.logsumexp(c / scale) - math.log(c.shape[0]))

    def _objective(self, z):
        theta = jnp.exp(z)
        costs, aux = jax.vmap(self.per_plant, in_axes=(None, 0, 0))(theta, self.plants,
                                                                     self.keys)
        J = self.aggregate(costs)
        if self.cfg.cost.h2_weight:
            sigma2 = self.noise.sample_std(self.spec.controller.dt) ** 2 if self.noise else 1.0
            h2 = noise_to_control_variance(self.controller(theta)) * sigma2
            J = J + self.cfg.cost.h2_weight * h2
            aux["h2"] = h2
        aux = dict(aux, costs=costs)
        return J, aux

    def _value_and_grad_fwd(self, z):
        """Value and gradient by forward mode: one jvp per parameter, vmapped (jacfwd)."""
        def f(zz):
            J, aux = self._objective(zz)
            return J, (J, aux)

        g, (J, aux) = jax.jacfwd(f, has_aux=True)(z)
        return (J, aux), g

    def lbfgs_step(self, z, state):
        """One optax L-BFGS iteration (value, gradient and line search), jitted once."""
        if not hasattr(self, "_lbfgs"):
            opt = optax.lbfgs()

            def step(z, state):
                (J, aux), g = self._grad_fn(z)
                upd, state = opt.update(g, state, z, value=J, grad=g,
                                        value_fn=lambda zz: self._objective(zz)[0])
                n_ls = optax.tree_utils.tree_get(state, "num_linesearch_steps")
                return J, aux, g, optax.apply_updates(z, upd), state, n_ls

            self._lbfgs = (opt, jax.jit(step))
        opt, step = self._lbfgs
        if state is None:
            state = opt.init(jnp.asarray(z))
        J, aux, g, z_new, state, n_ls = step(jnp.asarray(z), state)
        return float(J), _summ(aux), np.asarray(g), np.asarray(z_new), state, int(n_ls)

    # -- public
    def project(self, z):
        z = np.clip(np.asarray(z, dtype=float), self.lo, self.hi)
        for num, den, k in self.cfg.constraints:
            i, j = self.names.index(num), self.names.index(den)
            z[i] = max(z[i], z[j] + math.log(k))
            z[i] = min(z[i], self.hi[i])
            z[j] = min(z[j], z[i] - math.log(k))
        return z

    def value(self, z):
        # one compiled program serves single points and batches (a batch of one here)
        J, aux = self._value_batch(jnp.asarray(z)[None])
        return float(J[0]), _summ(jax.tree.map(lambda a: a[0], aux))

    def value_batch(self, Z):
        J, aux = self._value_batch(jnp.asarray(Z))
        return np.asarray(J), aux

    def value_and_grad(self, z):
        (J, aux), g = self._grad(jnp.asarray(z))
        return float(J), _summ(aux), np.asarray(g)

    def params(self, z):
        return {n: float(math.exp(v)) for n, v in zip(self.names, np.asarray(z))}

    def z_of(self, params):
        return np.log([params.get(n, self.cfg.init[n]) for n in self.names])


def _summ(aux):
    out = {"tracking": float(np.mean(aux["tracking"])), "noise": float(np.mean(aux["noise"])),
           "diverged": int(np.sum(aux["diverged"])), "effort": float(np.mean(aux["effort"]))}
    if "h2" in aux:
        out["h2"] = float(aux["h2"])
    return out


# -- the optimizer ------------------------------------------------------------------------------

@dataclass
class TuneResult:
    names: list
    initial: dict
    final: dict
    baselines: dict
    history: list
    simulations: int
    wall_s: float
    interrupted: bool = False
    starts: list = field(default_factory=list)
    evaluated: list = field(default_factory=list)  # (method, params, cost, tracking, noise)
    mode: str = "reverse"

    def as_json(self):
        return {"initial": self.initial, "final": self.final, "baselines": self.baselines,
                "history": self.history, "simulations": self.simulations, "wall_s": self.wall_s,
                "interrupted": self.interrupted, "parameters": self.names,
                "gradient_mode": self.mode, "starts": self.starts}


def _make_optimizer(cfg: TuneConfig):
    if cfg.schedule == "cosine":
        lr = optax.cosine_decay_schedule(cfg.learning_rate, max(cfg.iterations, 1))
    else:
        lr = cfg.learning_rate
    opt = {"adam": optax.adam, "sgd": optax.sgd, "adabelief": optax.adabelief}[cfg.optimizer]
    return optax.chain(optax.clip_by_global_norm(cfg.clip), opt(lr))


class _Progress:
    def __init__(self, total, enabled):
        self.total, self.enabled = total, enabled
        self.tty = enabled and sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def update(self, i, cost, best, label=""):
        if not self.enabled:
            return
        frac = min(1.0, (i + 1) / max(self.total, 1))
        bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
        msg = (f"autotune {label}[{bar}] {i + 1}/{self.total} cost {cost:.5g} best {best:.5g} "
               f"({time.perf_counter() - self.t0:.1f} s)")
        if self.tty:
            print("\r" + msg, end="", file=sys.stderr, flush=True)
        elif (i + 1) % 10 == 0 or i + 1 == self.total:
            print(msg, file=sys.stderr, flush=True)

    def close(self, i=None, cost=None, best=None):
        if self.tty:
            print(file=sys.stderr)
        elif self.enabled and i is not None:
            print(f"autotune stopped after {i} iterations: cost {cost:.5g} best {best:.5g} "
                  f"({time.perf_counter() - self.t0:.1f} s)", file=sys.stderr, flush=True)


def _entry(problem, z, J, summ, sims=None):
    d = {"params": problem.params(z), "cost": J, "tracking": summ["tracking"],
         "noise": summ["noise"], "diverged_runs": summ["diverged"]}
    if sims is not None:
        d["simulations"] = sims
    return d


class _Tracker:
    """Bookkeeping of a gradient run: best point, simulation count, history, progress."""

    def __init__(self, problem, bar, multi):
        self.problem, self.bar, self.multi = problem, bar, multi
        self.best = None  # (J, z, summary)
        self.sims = 0
        self.iteration = 0
        self.history = []
        self.evaluated = []

    def offer(self, J, z, summ):
        if self.best is None or J < self.best[0]:
            self.best = (J, z, summ)

    def record(self, si, z, J, summ):
        """One optimizer iteration at ``z`` (cost ``J``)."""
        p = self.problem
        self.offer(J, z, summ)
        self.history.append({"iteration": self.iteration, "start": si, "cost": J,
                             "params": p.params(z), "tracking": summ["tracking"],
                             "noise": summ["noise"], "diverged_runs": summ["diverged"]})
        self.evaluated.append(("gradient", p.params(z), J, summ["tracking"], summ["noise"]))
        self.bar.update(self.iteration, J, self.best[0],
                        label=f"start {si + 1} " if self.multi else "")
        self.iteration += 1


def _run_first_order(problem, tr, si, z, J, summ, g):
    """An optax first-order optimizer (Adam, ...) from ``z``: a step onto more diverged runs
    than the start had is rejected (back to the best point, step halved; it regrows by 1.5x
    per accepted step); stops after ``patience`` iterations without improvement."""
    cfg = problem.cfg
    if g is None:
        J, summ, g = problem.value_and_grad(z)
        tr.sims += problem.sims_per_eval
    opt = _make_optimizer(cfg)
    state = opt.init(jnp.asarray(z))
    loc_best = (J, z, summ, g)
    base_div = summ["diverged"]
    scale = 1.0
    stall = 0
    for it in range(cfg.iterations):
        tr.record(si, z, J, summ)
        if it == cfg.iterations - 1:
            break
        gg = np.where(np.isfinite(g), g, 0.0)
        upd, state = opt.update(jnp.asarray(gg), state, jnp.asarray(z))
        z_new = problem.project(np.asarray(z) + scale * np.asarray(upd))
        Jn, sn, gn = problem.value_and_grad(z_new)
        tr.sims += problem.sims_per_eval
        if sn["diverged"] > base_div or not np.isfinite(Jn):
            J, z, summ, g = loc_best
            scale *= 0.5
            state = opt.init(jnp.asarray(z))
            stall += 1
        else:
            improved = Jn < loc_best[0] - cfg.min_delta * abs(loc_best[0])
            J, z, summ, g = Jn, z_new, sn, gn
            scale = min(1.0, scale * 1.5)
            if improved:
                loc_best = (J, z, summ, g)
                stall = 0
            else:
                stall += 1
        if stall >= cfg.patience:
            tr.offer(J, z, summ)
            break
    tr.offer(*loc_best[:3])


def _run_lbfgs(problem, tr, si, z, J, summ, g):
    """L-BFGS from ``z``: each iteration costs one value-and-gradient plus the line search's
    evaluations; stops after 3 iterations without relative improvement ``min_delta``."""
    cfg = problem.cfg
    state = None
    loc_best = np.inf
    stall = 0
    for _it in range(cfg.iterations):
        J, summ, _, z_new, state, n_ls = problem.lbfgs_step(z, state)
        tr.sims += problem.sims_per_eval * (1 + n_ls)
        tr.record(si, z, J, summ)
        if not np.isfinite(loc_best) or J < loc_best - cfg.min_delta * abs(loc_best):
            loc_best, stall = J, 0
        else:
            stall += 1
        if stall >= min(3, cfg.patience) or not np.all(np.isfinite(z_new)):
            break
        z = problem.project(z_new)


def autotune(spec, cfg: TuneConfig | None = None, *, progress=False, baselines=True):
    """Tune the controller of ``spec`` (a :class:`jadrc.spec.Spec` with a ``[tune]`` table).

    Returns a :class:`TuneResult`.  Ctrl-C (KeyboardInterrupt) during the gradient run stops it
    and keeps the best result so far (``interrupted=True``).
    """
    t_start = time.perf_counter()
    problem = Problem(spec, cfg)
    cfg = problem.cfg
    rng = np.random.default_rng(cfg.seed)
    spe = problem.sims_per_eval
    starts = [problem.project(problem.z0)]
    for _ in range(cfg.multi_start - 1):
        starts.append(problem.project(rng.uniform(problem.lo, problem.hi)))
    tr = _Tracker(problem, _Progress(cfg.iterations * len(starts), progress), len(starts) > 1)
    J0, s0 = problem.value(starts[0])
    tr.sims += spe
    tr.offer(J0, starts[0], s0)
    initial = _entry(problem, starts[0], J0, s0)
    run = _run_lbfgs if cfg.optimizer == "lbfgs" else _run_first_order
    interrupted = False
    start_info = []
    try:
        for si, z in enumerate(starts):
            g = None  # L-BFGS's jitted step computes its own gradient
            if si == 0:
                J, summ = J0, s0
            elif cfg.optimizer == "lbfgs":
                J, summ = problem.value(z)
                tr.sims += spe
            else:
                J, summ, g = problem.value_and_grad(z)
                tr.sims += spe
            if summ["diverged"] == problem.S:  # every run diverges: rescue by random search
                Z = np.stack([problem.project(rng.uniform(problem.lo, problem.hi))
                              for _ in range(cfg.rescue_samples)])
                Js, _ = problem.value_batch(Z)
                z = Z[int(np.argmin(Js))]
                J, summ = problem.value(z)
                tr.sims += spe * (len(Z) + 1)
                g = None
            start_info.append({"start": problem.params(z), "cost": J})
            run(problem, tr, si, z, J, summ, g)
    except KeyboardInterrupt:
        interrupted = True
    tr.bar.close(tr.iteration, tr.history[-1]["cost"] if tr.history else J0, tr.best[0])
    J, z, summ = tr.best
    final = _entry(problem, z, J, summ)
    base = {}
    if baselines and not interrupted:
        try:
            base = _baselines(problem, rng, n_evals=max(1, tr.sims // spe),
                              evaluated=tr.evaluated)
        except KeyboardInterrupt:
            interrupted = True
    return TuneResult(names=problem.names, initial=initial, final=final, baselines=base,
                      history=tr.history, simulations=tr.sims,
                      wall_s=time.perf_counter() - t_start, interrupted=interrupted,
                      starts=start_info, evaluated=tr.evaluated, mode=cfg.mode)


def _baselines(problem: Problem, rng, *, n_evals, evaluated):
    cfg = problem.cfg
    spe = problem.sims_per_eval
    out = {}
    J0, s0 = problem.value(problem.project(problem.z0))
    out["initial"] = _entry(problem, problem.project(problem.z0), J0, s0, sims=spe)
    if cfg.hand:
        z = problem.z_of(cfg.hand)  # hand values are taken as given (not projected)
        J, s = problem.value(z)
        out["hand_tuned"] = _entry(problem, z, J, s, sims=spe)
        evaluated.append(("hand", problem.params(z), J, s["tracking"], s["noise"]))
    if "wc" in problem.names and "wo" in problem.names and cfg.rule_k:
        iwc, iwo = problem.names.index("wc"), problem.names.index("wo")
        for k in cfg.rule_k:
            wcs = np.linspace(problem.lo[iwc], problem.hi[iwc], cfg.rule_grid)
            Z = np.tile(problem.project(problem.z0), (cfg.rule_grid, 1))
            Z[:, iwc] = wcs
            Z[:, iwo] = wcs + math.log(k)
            Js, aux = problem.value_batch(Z)
            i = int(np.argmin(Js))
            s = _summ(jax.tree.map(lambda a, i=i: a[i], aux))
            name = f"rule_wo_{k:g}wc"
            out[name] = _entry(problem, Z[i], float(Js[i]), s, sims=spe * cfg.rule_grid)
            for j in range(len(Z)):
                evaluated.append(("rule", problem.params(Z[j]), float(Js[j]),
                                  float(np.mean(aux["tracking"][j])),
                                  float(np.mean(aux["noise"][j]))))
    if cfg.random_search:
        Z = np.stack([problem.project(rng.uniform(problem.lo, problem.hi))
                      for _ in range(n_evals)])
        Js, aux = problem.value_batch(Z)
        i = int(np.argmin(Js))
        s = _summ(jax.tree.map(lambda a, i=i: a[i], aux))
        out["random_search"] = _entry(problem, Z[i], float(Js[i]), s, sims=spe * n_evals)
        for j in range(len(Z)):
            evaluated.append(("random", problem.params(Z[j]), float(Js[j]),
                              float(np.mean(aux["tracking"][j])), float(np.mean(aux["noise"][j]))))
    if cfg.nelder_mead:
        try:
            from scipy.optimize import minimize
        except ImportError:  # pragma: no cover - scipy is a dependency
            minimize = None
        if minimize is not None:
            count = [0]

            def f(z):
                count[0] += 1
                return problem.value(problem.project(z))[0]

            r = minimize(f, problem.project(problem.z0), method="Nelder-Mead",
                         options={"maxfev": n_evals, "xatol": 1e-6, "fatol": 1e-9})
            z = problem.project(r.x)
            J, s = problem.value(z)
            out["nelder_mead"] = _entry(problem, z, J, s, sims=spe * count[0])
            evaluated.append(("nelder_mead", problem.params(z), J, s["tracking"], s["noise"]))
    return out
