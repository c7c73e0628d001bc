"""Tuning the gyroscope's rate estimator by gradients through the closed loop (beyond ch. 7).

A spec with a ``[gyro]`` table (``tuning/mems_rate.toml``) names the runs (rate frequencies x
plants, :func:`jadrc.apps.gyro.simulate_gyro` with the noise of
:class:`jadrc.apps.gyro.GyroNoise`), the
initial estimator (default the dissertation's: ``tau = 6.7e-5``, 2 stages, no lead, no phase
correction, no notch, sense ``wo = 2e7``) and a ``[tune]`` table: which of ``tau``, ``lead``,
``phase``, ``notch_width``, ``wo_sense``, ``wc_sense`` to tune, their bounds, the optimizer's
iterations and step.

Objective: the mean over all runs of the mean-square *instantaneous* rate error
``(Omega_hat - Omega)^2`` for ``t >= t_rate`` (a diverged run costs ``diverged_penalty``).
``tau``, ``notch_width``, ``wo_sense`` and ``wc_sense`` are optimized in log space; ``lead``
(in units of ``tau``: the filter's zero is at ``lead * tau`` seconds) and ``phase`` (rad)
linearly.  The minimizer is the one every tuner uses (:class:`jadrc.tune.solvers.FirstOrder`):
Adam with a cosine-decayed step (to 10 %), a projection onto the bounds, and a step onto more
diverged runs (or a non-finite cost) rejected (back to the best point, step halved).  The
gradient is taken in forward mode (one tangent per tuned parameter; as exact as the reverse pass
and cheaper for a handful of parameters).  The runs are one ``vmap``.  :func:`autotune_rate`
returns a :class:`jadrc.tune.TuneResult` (the dissertation's estimator is its baseline).
"""

from __future__ import annotations

import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._schema import (
    BOOL,
    INT1,
    NONNEG,
    NUM,
    NUMLIST,
    POS,
    Choice,
    SpecError,
    check_table,
    check_value,
)
from ...io.programs import Program
from ...io.progress import Progress
from ...plants.mems import MEMSGyro
from ...tune.config import TuneConfig
from ...tune.optimize import Tracker
from ...tune.result import TuneResult
from ...tune.solvers import FirstOrder, Start
from . import loop as gyro

#: gradient clipping off (a global-norm bound no float32 gradient reaches)
NO_CLIP = 1e30

__all__ = ["build", "RateTuneSpec", "load_rate_spec", "parse_rate_spec", "RateProblem",
           "autotune_rate", "is_rate_spec", "PARAMS"]

#: tunable names -> (log-space?, default bounds)
PARAMS = {"tau": (True, (1e-6, 1e-2)), "wo_sense": (True, (1e5, 1e9)),
          "wc_sense": (True, (1e4, 1e7)), "lead": (False, (0.0, 4.0)),
          "phase": (False, (-0.5, 0.5)), "notch_width": (True, (1e2, 1e6))}
#: the estimator of §7.5
DISSERTATION = {"tau": 6.7e-5, "stages": 2, "lead": 0.0, "phase": 0.0, "wo_sense": 2e7,
                "wc_sense": 5e5, "notch": False, "notch_width": 2e4}
STATIC = ("stages", "notch")
# key: (kind, default, help) for jadrc._schema.check_table
GYRO_KEYS = {
    "dt": (POS, 1e-7, "s, the loop's sample time"),
    "t_final": (POS, 0.0225, "s per run"),
    "t_rate": (NONNEG, 2.5e-3, "s: the rate error counts from here"),
    "frates": (NUMLIST, None, "Hz (default 25, 50, 100, 200: FRATES)"),
    "u_limit": (NONNEG, 100.0, "both controls within +-u_limit (0: none)"),
    "seed": ("integer >= 0", 0, "noise key"),
}
#: [gyro] keys checked by hand: plants (a list of names) and the two sub-tables
GYRO_EXTRA = ("plants", "noise", "estimator")
NOISE_KEYS = {
    "units": (Choice("physical", "literal"), "physical",
              "how the PSDs enter (jadrc.apps.gyro.GyroNoise)"),
    "psd_drive": (NONNEG, 2.4e-28, "N^2 s"),
    "psd_sense": (NONNEG, 1.63e-27, "N^2 s"),
    "psd_meas": (NONNEG, 1.49e-27, "m^2 s (physical)"),
    "scale": (NONNEG, 1.0, "multiplies the three PSDs"),
}
EST_KEYS = {
    "tau": (POS, None, "s, LPF time constant"),
    "stages": (INT1, None, "LPF stages (static)"),
    "lead": (NUM, None, "the lead zero in units of tau"),
    "phase": (NUM, None, "rad, demodulation phase"),
    "notch": (BOOL, None, "the 2-omega notch (static)"),
    "notch_width": (POS, None, "rad/s"),
    "wo_sense": (POS, None, "sense observer bandwidth"),
    "wc_sense": (POS, None, "sense controller bandwidth"),
}
TUNE_KEYS = {
    "iterations": ("integer >= 0", 40, "Adam iterations"),
    "learning_rate": (POS, 0.05, "Adam step, cosine-decayed to 10 %"),
    "diverged_penalty": (POS, 1.0, "cost of a diverged run"),
}
#: [tune] keys checked by hand: params (a list of names) and the bounds table
TUNE_EXTRA = ("params", "bounds")
PLANTS = ("nominal", "perturbed")
FRATES = (25.0, 50.0, 100.0, 200.0)


@dataclass(frozen=True)
class RateTuneSpec:
    """A parsed ``[gyro]`` + ``[tune]`` spec (see module); frozen, change with
    ``dataclasses.replace``."""

    source: str = "<spec>"
    description: str = ""
    dt: float = GYRO_KEYS["dt"][1]
    t_final: float = GYRO_KEYS["t_final"][1]
    t_rate: float = GYRO_KEYS["t_rate"][1]
    frates: tuple = FRATES
    plants: tuple = PLANTS
    u_limit: float | None = GYRO_KEYS["u_limit"][1]
    noise: dict | None = None
    seed: int = GYRO_KEYS["seed"][1]
    estimator: dict = field(default_factory=lambda: dict(DISSERTATION))
    params: tuple = ("tau", "wo_sense")
    iterations: int = TUNE_KEYS["iterations"][1]
    learning_rate: float = TUNE_KEYS["learning_rate"][1]
    bounds: dict = field(default_factory=dict)
    diverged_penalty: float = TUNE_KEYS["diverged_penalty"][1]


def is_rate_spec(data: dict) -> bool:
    return "gyro" in data


def _list_of(path, value, allowed):
    if not isinstance(value, list) or not value or any(v not in allowed for v in value):
        raise SpecError(f"{path}: must be a non-empty list of {', '.join(map(repr, allowed))}, "
                        f"got {value!r}")
    return tuple(value)


def parse_rate_spec(data: dict, source="<spec>") -> RateTuneSpec:
    """Validate a ``[gyro]`` spec (errors name the key path and what is allowed)."""
    check_table("spec", data, {}, extra=("description", "gyro", "tune"))
    g = check_table("gyro", data["gyro"], GYRO_KEYS, extra=GYRO_EXTRA)
    kw = {k: g[k] for k in ("dt", "t_final", "t_rate", "seed")}
    if kw["t_rate"] >= kw["t_final"]:
        raise SpecError(f"gyro.t_rate: must be below gyro.t_final = {kw['t_final']}, got "
                        f"{kw['t_rate']}")
    if "frates" in g:
        if not g["frates"] or min(g["frates"]) <= 0:
            raise SpecError(f"gyro.frates: must be a non-empty list of rates > 0 (Hz), got "
                            f"{g['frates']}")
        kw["frates"] = tuple(g["frates"])
    if "plants" in data["gyro"]:
        kw["plants"] = _list_of("gyro.plants", data["gyro"]["plants"], PLANTS)
    kw["u_limit"] = None if g["u_limit"] == 0 else g["u_limit"]
    if "noise" in data["gyro"]:
        kw["noise"] = check_table("gyro.noise", data["gyro"]["noise"], NOISE_KEYS)
    estimator = dict(DISSERTATION)
    if "estimator" in data["gyro"]:
        estimator.update(check_table("gyro.estimator", data["gyro"]["estimator"], EST_KEYS))
    t = check_table("tune", data.get("tune", {}), TUNE_KEYS, extra=TUNE_EXTRA)
    kw.update({k: t[k] for k in ("iterations", "learning_rate", "diverged_penalty")})
    params = RateTuneSpec.params
    if "params" in data.get("tune", {}):
        params = _list_of("tune.params", data["tune"]["params"], tuple(PARAMS))
    bounds = {}
    raw_bounds = data.get("tune", {}).get("bounds", {})
    check_table("tune.bounds", raw_bounds, {}, extra=tuple(PARAMS))
    for k, v in raw_bounds.items():
        if not isinstance(v, list) or len(v) != 2:
            raise SpecError(f"tune.bounds.{k}: must be [low, high], got {v!r}")
        lo, hi = (check_value(f"tune.bounds.{k}", NUM, x) for x in v)
        if not lo < hi or (PARAMS[k][0] and lo <= 0):
            raise SpecError(f"tune.bounds.{k}: must be [low, high] with low < high"
                            + (" and low > 0" if PARAMS[k][0] else "") + f", got {v}")
        bounds[k] = (lo, hi)
    for k in params:
        bounds.setdefault(k, PARAMS[k][1])
        lo, hi = bounds[k]
        v = estimator[k]
        if not lo <= v <= hi:
            raise SpecError(f"the initial {k} = {v} is outside tune.bounds.{k} = [{lo}, {hi}]")
    return RateTuneSpec(source=source, description=str(data.get("description", "")),
                        estimator=estimator, params=params, bounds=bounds, **kw)


def load_rate_spec(path) -> RateTuneSpec:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(f"spec: no such file: {path}") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"spec: {path} is not valid TOML: {e}") from None
    return parse_rate_spec(data, str(path))


def build(e, dt=1e-7, u_limit=100.0):
    """``(controller, estimator)`` from estimator values ``e`` (the keys of ``[gyro.estimator]``,
    e.g. ``result.json``'s ``"estimator"``; ``lead`` in units of ``tau``): the dissertation's
    DDC with the sense loop's ``wc_sense`` / ``wo_sense``, and the :class:`RateEstimator`."""
    e = {**DISSERTATION, **e}
    ctrl = gyro.dissertation_controller(dt, u_limit=u_limit)
    wc = jnp.stack([ctrl.wc[0], jnp.asarray(e["wc_sense"], ctrl.wc.dtype)])
    wo = jnp.stack([ctrl.wo[0], jnp.asarray(e["wo_sense"], ctrl.wo.dtype)])
    ctrl = eqx.tree_at(lambda c: (c.wc, c.wo), ctrl, (wc, wo))
    est = gyro.RateEstimator(tau=e["tau"], stages=int(e["stages"]), lead=e["lead"] * e["tau"],
                             phase=e["phase"], notch=bool(e["notch"]),
                             notch_width=e["notch_width"])
    return ctrl, est


class RateProblem:
    """The objective of a :class:`RateTuneSpec` over normalized coordinates ``z``."""

    def __init__(self, spec: RateTuneSpec):
        self.spec = spec
        self.names = spec.params
        self.steps = int(round(spec.t_final / spec.dt))
        plants = []
        for f in spec.frates:
            for p in spec.plants:
                plants.append(MEMSGyro.perturbed(f_rate=f) if p == "perturbed"
                              else MEMSGyro(f_rate=f))
        self.runs = [(f, p) for f in spec.frates for p in spec.plants]
        self.plants = jax.tree.map(lambda *a: jnp.stack(a), *plants)
        self.noise = None if spec.noise is None else gyro.GyroNoise(**spec.noise)
        self.keys = jax.random.split(jax.random.PRNGKey(spec.seed), len(plants))
        # kept across runs where the command line keeps programs (jadrc.io.programs)
        def context():
            return (type(self), self.spec, self.names, self.steps, self.plants, self.noise,
                    self.keys)

        self._vg = Program(jax.jit(self._value_and_grad_fwd), "rate_value_and_grad_forward",
                           context)
        self._vg_rev = Program(jax.jit(jax.value_and_grad(self._objective, has_aux=True)),
                               "rate_value_and_grad_reverse", context)
        self._val = Program(jax.jit(lambda z: self._objective(z, checkpoint=False)),
                            "rate_value", context)
        #: the shared minimizer's settings: ``iterations`` evaluations after the start, Adam on
        #: a cosine schedule to 10 %, no clipping, no early stop
        self.cfg = TuneConfig(params=list(self.names), iterations=spec.iterations + 1,
                              learning_rate=spec.learning_rate, optimizer="adam",
                              schedule="cosine", lr_floor=0.1, clip=NO_CLIP,
                              patience=spec.iterations + 2, min_delta=0.0, mode="forward")
        self.sims_per_eval = len(self.runs)
        self.robustness = None  # no [tune.robustness] constraints here
        #: the box in the tuner's coordinates (jadrc.tune.solvers.TuneProblem)
        self.lo = np.array([math.log(spec.bounds[k][0]) if PARAMS[k][0] else spec.bounds[k][0]
                            for k in self.names])
        self.hi = np.array([math.log(spec.bounds[k][1]) if PARAMS[k][0] else spec.bounds[k][1]
                            for k in self.names])

    # -- coordinates: log for positive parameters, lead in units of tau, phase in rad --
    def z_of(self, params):
        return jnp.asarray([math.log(params[k]) if PARAMS[k][0] else params[k]
                            for k in self.names], jnp.result_type(float))

    def params(self, z):
        z = np.asarray(z, dtype=float)
        return {k: float(math.exp(v) if PARAMS[k][0] else v) for k, v in zip(self.names, z)}

    def project(self, z):
        return jnp.clip(z, jnp.asarray(self.lo.tolist()), jnp.asarray(self.hi.tolist()))

    def _values(self, z):
        e = dict(self.spec.estimator)
        for i, k in enumerate(self.names):
            e[k] = jnp.exp(z[i]) if PARAMS[k][0] else z[i]
        return e

    def build(self, e):
        """``(controller, estimator)`` for estimator values ``e`` (numbers or tracers)."""
        return build(e, self.spec.dt, self.spec.u_limit)

    def _metrics(self, e, *, checkpoint):
        ctrl, est = self.build(e)

        def one(plant, key):
            return gyro.simulate_gyro(plant, ctrl, est, t_final=self.spec.t_final,
                                      noise=self.noise, key=key, t_rate=self.spec.t_rate,
                                      checkpoint=checkpoint).metrics

        return jax.vmap(one)(self.plants, self.keys)

    def _objective(self, z, checkpoint=True):
        m = self._metrics(self._values(z), checkpoint=checkpoint)
        return jnp.mean(_run_costs(m, self.spec.diverged_penalty)), m

    def _value_and_grad_fwd(self, z):
        # forward mode: one pass carrying a tangent per tuned parameter (few parameters, no
        # stored trajectory at all); about 3x cheaper here than the checkpointed reverse pass
        def f(zz):
            return self._objective(zz, checkpoint=False)

        basis = jnp.eye(z.shape[0], dtype=z.dtype)
        (J, m), dJ = jax.vmap(lambda v: jax.jvp(f, (z,), (v,)), out_axes=((None, None), 0))(basis)
        return (J, m), dJ[0]

    def value(self, z):
        """``(J, summary)`` without the gradient (one forward pass)."""
        J, m = self._val(z)
        J = float(J)
        return J, {"tracking": J, "noise": 0.0,
                   "diverged": int(np.sum(np.asarray(m.diverged)))}

    def value_and_grad(self, z, *, mode="forward"):
        """``(J, summary, dJ/dz)`` as the shared minimizer takes them (``summary``: tracking = J,
        noise = 0, diverged runs); ``mode="reverse"`` uses the checkpointed reverse pass."""
        (J, m), g = (self._vg if mode == "forward" else self._vg_rev)(z)
        J = float(J)
        return J, {"tracking": J, "noise": 0.0,
                   "diverged": int(np.sum(np.asarray(m.diverged)))}, np.asarray(g)

    def evaluate(self, params):
        """Per-run metrics (numpy) for estimator values ``params`` (any of the tuned names and
        ``stages`` / ``notch``; the rest from the spec).  One compilation per structure."""
        e = dict(self.spec.estimator)
        e.update(params)
        static = tuple((k, e.pop(k)) for k in STATIC)
        vals = {k: jnp.asarray(float(v), jnp.result_type(float)) for k, v in e.items()}
        return jax.tree.map(np.asarray, self._eval(vals, static))

    @eqx.filter_jit
    def _eval(self, vals, static):
        return self._metrics({**vals, **dict(static)}, checkpoint=False)


def _run_costs(m, penalty):
    """The objective's per-run terms: the mean-square rate error, or ``penalty`` if diverged."""
    return jnp.where(m.diverged, penalty, m.rate_rms_err**2)


def _summary(problem, m):
    om0 = np.asarray(problem.plants.omega0)
    rows = []
    for i, (f, p) in enumerate(problem.runs):
        rows.append({"frate": f, "plant": p, "diverged": bool(m.diverged[i]),
                     "rate_rms_err_pct": 100 * float(m.rate_rms_err[i] / om0[i]),
                     "rate_peak_err_pct": 100 * float(m.rate_peak_err[i] / om0[i]),
                     "rate_amp_err_pct": 100 * float((m.rate_amp[i] - om0[i]) / om0[i]),
                     "rate_lag_rad": float(m.rate_lag[i]),
                     "rate_offset": float(m.rate_offset[i]),
                     "sense_peak": float(m.sense_peak[i]),
                     "us_peak_after_1ms": float(m.u_peak_after[i, 1])})
    return {"runs": rows,
            "objective": float(jnp.mean(_run_costs(m, problem.spec.diverged_penalty))),
            "mean_rms_err_pct": float(np.mean([r["rate_rms_err_pct"] for r in rows])),
            "max_peak_err_pct": float(np.max([r["rate_peak_err_pct"] for r in rows])),
            "diverged_runs": int(sum(r["diverged"] for r in rows))}


def autotune_rate(spec: RateTuneSpec, *, progress=False,
                  problem: RateProblem | None = None) -> TuneResult:
    """Run the shared minimizer from the spec's estimator; returns a :class:`TuneResult` whose
    ``initial``, ``final`` and ``baselines["dissertation"]`` entries carry the tuned ``params``,
    the full ``estimator``, the ``cost`` and the per-run summary (``runs``, ``objective``,
    ``mean_rms_err_pct``, ``max_peak_err_pct``, ``diverged_runs``).  Ctrl-C keeps the best so
    far (``interrupted``).  ``problem``: the spec's :class:`RateProblem` if the caller has one."""
    if problem is None:
        problem = RateProblem(spec)
    init = {k: spec.estimator[k] for k in problem.names}
    z = problem.project(problem.z_of(init))
    t0 = time.perf_counter()
    cfg = problem.cfg
    tr = Tracker(problem, Progress("autotune", progress), cfg.iterations, False)
    interrupted = False
    J0 = None
    try:
        J0, s0, g0 = problem.value_and_grad(z)
        tr.sims += problem.sims_per_eval
        FirstOrder().run(problem, tr, Start(z, J0, s0, g0))
    except KeyboardInterrupt:  # keep the best so far (the CLI exits 130)
        interrupted = True
    wall = time.perf_counter() - t0
    best = (math.nan if J0 is None else J0, z) if tr.best is None else tr.best[:2]
    tr.bar.close(f"stopped after {tr.iteration} iterations: mean-square rate error "
                 f"{best[0]:.5g}")
    final = problem.params(best[1])

    def point(params, cost=None):
        est = {**spec.estimator, **params}
        summ = _summary(problem, problem.evaluate(est))
        cost = summ["objective"] if cost is None else cost
        return {"params": {k: est[k] for k in problem.names}, "estimator": est, "cost": cost,
                "tracking": cost, "noise": 0.0, **summ}

    return TuneResult(
        names=list(problem.names), initial=point(init, J0), final=point(final, best[0]),
        baselines={"dissertation": point(dict(DISSERTATION))}, history=tr.history,
        simulations=tr.sims, wall_s=wall, interrupted=interrupted, evaluated=tr.evaluated,
        mode="forward",
        extra={"spec": spec.source, "iterations": max(len(tr.history) - 1, 0),
               "estimator": {**spec.estimator, **final},
               "lead_note": "lead is in units of tau (the filter zero is at lead * tau seconds)"})
