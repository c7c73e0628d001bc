"""Gradient-based tuning of ADRC parameters through the simulated closed loop.

The objective of a parameter vector ``theta`` (optimized as ``z = log theta``) is

    J(theta) = aggregate_i  c(theta; plant_i, key_i)

over a batch of plant variations (vmapped), with per-plant cost the sum over the spec's
scenarios (one ``[scenario]``, or a ``[[scenario]]`` list: e.g. a setpoint step and a load step
measured apart, each with its own tracking measure) ``c = sum_s c_s`` of

    c_s = w_track * weight_s * tracking_s / T_s + w_effort * effort + w_noise * noise
        + w_h2 * sigma^2 Var_h2(u) + w_sat * time_saturated + w_over * overshoot

The scenario's ``weight`` scales its tracking term alone.  ``T_s`` normalizes the scenarios
against each other: with several scenarios (and ``[tune.cost] normalize = "start"``, the
default) it is the scenario's tracking measure at the start point (the mean over the plant
batch, noise-free), so that every scenario's term starts at its weight and a setpoint step
cannot drown a load step by its units; with one scenario, or ``normalize = "none"``, ``T_s = 1``.

where ``tracking`` is the ISE / IAE / ITAE of the *noise-free* run (optionally in a time
window), ``noise`` the variance (or total variation) of the noise-induced control
``u_noisy - u_clean`` from a lockstep twin run with fixed PRNG keys (common random numbers), and
``Var_h2`` the analytic noise-to-control variance
(:func:`jadrc.analysis.noise_to_control_variance`).
A plant on which any scenario diverged costs ``diverged_penalty`` (finite, zero gradient).
``aggregate`` is the mean, CVaR_alpha (mean of the worst ``1 - alpha`` fraction) or a smooth
max (log-sum-exp).

Optimization: optax (Adam by default) in log space, projected onto the bounds and the ratio
constraints (e.g. ``wo >= 3 wc``) after every step; a step that lands on a diverging candidate
is rejected (back to the best point, step size halved); early stop on stalled improvement;
optional multi-start.  Gradients by reverse mode or forward mode (``jacfwd``: cheaper for
two or three parameters; ``benchmarks/bench_autotune.py`` prints both against a forward
evaluation).

Baselines on the same objective, plant batch and noise keys: :mod:`jadrc.tune.baselines`.
"""

from __future__ import annotations

import math
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._params import set_params
from ..analysis.linear import noise_to_control_variance
from ..io.programs import Program
from ..sim.closed_loop import simulate
from .config import TuneConfig
from .inputs import ProgramInputs
from .lbfgs import LbfgsStep
from .terms import (
    TuneScenario,
    default_scenario,
    sample_variations,
    summarize_aux,
)

__all__ = ["Problem", "sample_variations", "summarize_aux"]


class Problem(ProgramInputs):
    """The tuning objective of a spec: plant batch, noise keys, cost and constraints."""

    def __init__(self, spec, cfg: TuneConfig | None = None, *, lbfgs_ahead: bool = False):
        """``lbfgs_ahead``: start compiling the L-BFGS step for the start point now, in a thread
        (:meth:`prepare_lbfgs`; autotune does), if the optimizer is L-BFGS."""
        cfg = cfg if cfg is not None else spec.tune
        if cfg is None:
            raise ValueError("the spec has no [tune] table")
        if any(n not in cfg.bounds or n not in cfg.init for n in cfg.params):
            cfg = cfg.for_spec(spec)  # built by hand: its defaults from the controller
        self.spec, self.cfg = spec, cfg
        self.names = list(cfg.params)
        #: +1 or -1 per parameter: a negative box (a b0 of negative input gain) is tuned in
        #: ``z = log |theta|``, the sign fixed (every z <-> theta map goes through it)
        self.sign = np.array([-1.0 if cfg.bounds[n][1] < 0 else 1.0 for n in self.names])
        mags = [sorted((abs(cfg.bounds[n][0]), abs(cfg.bounds[n][1]))) for n in self.names]
        self.lo = np.log([m[0] for m in mags])
        self.hi = np.log([m[1] for m in mags])
        self.z0 = np.log([abs(cfg.init[n]) for n in self.names])
        self.S, vals = sample_variations(cfg)
        for name, v in vals.items():  # normal draws can leave a structural range
            v = np.asarray(v)
            try:
                spec.plant.check_range(name, float(v.min()), float(v.max()))
            except ValueError as e:
                raise ValueError(f"tune.robust.vary.{name}: drawn {e}") from None
        self.variations = {k: np.asarray(v).tolist() for k, v in vals.items()}
        names = list(vals)
        self.plants = jax.vmap(lambda v: spec.plant.with_params(names, [v[n] for n in names]))(
            vals) if vals else jax.tree.map(lambda a: jnp.asarray(a)[None], spec.plant)
        self.keys = jax.vmap(lambda i: jax.random.fold_in(spec.sim_kwargs["key"], i))(
            jnp.arange(self.S))
        scenarios = spec.scenarios or (default_scenario(spec),)
        self.scenarios = []
        for j, sc in enumerate(scenarios):
            kw = dict(sc.sim_kwargs)
            key = kw.pop("key")
            noise = kw.get("noise")
            twin = noise is not None and cfg.cost.noise_weight != 0
            if twin:
                kw["noise_twin"] = True
            elif noise is not None:
                kw.pop("noise")  # noise not penalized: tune on the noise-free loop
            # scenario 0 draws with the keys of a one-scenario spec; the others with their own
            kj = jax.random.fold_in(key, 7919 + j)
            keys = self.keys if j == 0 else jax.vmap(
                lambda i, kj=kj: jax.random.fold_in(kj, i))(jnp.arange(self.S))
            self.scenarios.append(TuneScenario(sc.name, sc.weight,
                                                sc.tracking or cfg.cost.tracking, kw, twin,
                                                noise, keys))
        first = self.scenarios[0]
        self.noise, self.twin, self.sim_kwargs = first.noise, first.twin, first.kw
        self.sims_per_eval = self.S * sum(2 * cfg.cost.noise_keys if sc.twin else 1
                                          for sc in self.scenarios)
        self.robustness = None
        #: ``T_s``: each scenario's tracking divisor (see the module), fixed at the first
        #: evaluation (:meth:`tracking_scale`); a program input, so no program is compiled again
        self._scale = None if len(self.scenarios) > 1 and cfg.cost.normalize == "start" \
            else np.ones(len(self.scenarios))
        self._scale_note = "" if self._scale is None else "raw"
        self._scale_lock = threading.Lock()
        self._diverged_cost = float(cfg.cost.diverged_penalty)
        #: what a run changed on its own and the user should read (printed and in the report)
        self.notes = []
        # kept across runs where the command line keeps programs (jadrc.io.programs), by the
        # value of everything they are traced from: every attribute _objective reads is here
        def context():
            return (type(self), self.spec, self.cfg, self.names, self.S, self.plants,
                    self.scenarios)

        self._value_batch = Program(jax.jit(jax.vmap(self._objective, in_axes=(0, None))),
                                    "value_batch", context)
        #: rows per batched evaluation (one compiled program for every batch size)
        self.block = max(1, cfg.baselines.rule_grid)
        if cfg.mode == "forward":
            self._grad_fn = self._value_and_grad_fwd
        else:
            self._grad_fn = jax.value_and_grad(self._objective, has_aux=True)
        self._grad = Program(jax.jit(self._grad_fn), f"value_and_grad_{cfg.mode}", context)
        self._grad_batch = Program(jax.jit(jax.vmap(self._grad_fn, in_axes=(0, None))),
                                   f"value_and_grad_batch_{cfg.mode}", context)
        local_lbfgs = cfg.optimizer == "lbfgs" or (cfg.optimizer == "auto"
                                                   and not cfg.robustness.active)
        if lbfgs_ahead and local_lbfgs:  # compiled while the rest is set up
            self.prepare_lbfgs(self.project(self.z0))
        if cfg.robustness.active:
            from .robustness import RobustnessConstraints

            self.robustness = RobustnessConstraints(self)

    # -- pieces
    def controller(self, theta):
        """The spec's controller with the tuned leaves set to ``sign * theta`` (``theta =
        exp(z)``, the magnitudes)."""
        c = self.spec.controller
        return set_params(c, self.names, [float(self.sign[i]) * theta[i]
                                          for i in range(len(self.names))])

    def per_plant(self, theta, plant, keys, scale):
        """The cost of ``theta`` on one plant: the sum over the scenarios of each one's
        weighted, normalized tracking term (``scale``: the divisors ``T_s``) and its other
        terms (``keys``: one PRNG key per scenario); the penalty when any scenario
        diverged."""
        ctrl = self.controller(theta)
        total, diverged, per = 0.0, False, []
        w = [sc.weight / scale[s] for s, sc in enumerate(self.scenarios)] \
            if len(self.scenarios) > 1 else [self.scenarios[0].weight]
        for wi, sc, key in zip(w, self.scenarios, keys):
            track, rest, d, aux = self._scenario_cost(sc, ctrl, plant, key)
            total = total + wi * track + rest
            diverged = diverged | d
            per.append(aux)
        pen = scale[-1]  # the diverged penalty (a program input: see penalty)
        total = jnp.where(diverged | ~jnp.isfinite(total), pen.astype(total.dtype), total)
        # the tracking term as the cost counts it (weighted and normalized), the others summed
        aux = {"tracking": sum(wi * a["tracking"] for wi, a in zip(w, per))}
        aux.update({k: sum(a[k] for a in per) for k in ("noise", "effort")})
        aux["diverged"] = diverged
        aux["saturated"] = sum(a["saturated"] for a in per)  # s, over the scenarios
        if len(per) > 1:  # each scenario's own measures (unweighted), for the report
            aux["scenario_tracking"] = jnp.stack([a["tracking"] for a in per])
            aux["scenario_noise"] = jnp.stack([a["noise"] for a in per])
            aux["scenario_saturated"] = jnp.stack([a["saturated"] for a in per])
        return total, aux

    def _scenario_cost(self, sc, ctrl, plant, key):
        cfg = self.cfg.cost
        K = cfg.noise_keys if sc.twin else 1
        if K == 1:
            m = simulate(plant, ctrl, key=key, save="metrics", **sc.kw).metrics
            noise_var, noise_tv = m.u_noise_var, m.u_noise_tv
        else:  # K noise realizations (fixed keys): the clean run is the same in each
            ms = jax.vmap(lambda k: simulate(plant, ctrl, key=k, save="metrics",
                                             **sc.kw).metrics)(jax.random.split(key, K))
            m = jax.tree.map(lambda a: a[0], ms)
            m = eqx.tree_at(lambda o: o.diverged, m, jnp.any(ms.diverged))
            noise_var, noise_tv = jnp.mean(ms.u_noise_var, 0), jnp.mean(ms.u_noise_tv, 0)
        per_loop = getattr(m, sc.tracking)
        if cfg.loop_weights is not None:
            per_loop = per_loop * jnp.asarray(cfg.loop_weights, per_loop.dtype)
        tracking = jnp.sum(per_loop)
        noise = jnp.sum(noise_var if cfg.noise_measure == "variance" else noise_tv)
        track = cfg.tracking_weight * tracking
        c = 0.0
        if cfg.effort_weight:
            c = c + cfg.effort_weight * jnp.sum(m.effort)
        if sc.twin:
            c = c + cfg.noise_weight * noise
        if cfg.saturation_weight:
            c = c + cfg.saturation_weight * jnp.sum(m.time_saturated)
        if cfg.overshoot_weight:
            c = c + cfg.overshoot_weight * jnp.sum(m.overshoot)
        # time at a limit (the worst loop's), s: the report says how long each scenario
        # saturated
        return track, c, m.diverged, dict(tracking=tracking, noise=noise, effort=jnp.sum(m.effort),
                                   saturated=jnp.max(m.time_saturated))

    def aggregate(self, c):
        r = self.cfg.robust
        if r.aggregate == "mean" or c.shape[0] == 1:
            return jnp.mean(c)
        if r.aggregate == "cvar":
            k = max(1, int(math.ceil((1.0 - r.alpha) * c.shape[0])))
            return jnp.mean(jnp.sort(c)[-k:])
        scale = jax.lax.stop_gradient(jnp.mean(jnp.abs(c))) * r.temperature + 1e-12
        return scale * (jax.scipy.special.logsumexp(c / scale) - math.log(c.shape[0]))

    def _objective(self, z, scale):
        theta = jnp.exp(z)
        keys = [sc.keys for sc in self.scenarios]
        costs, aux = jax.vmap(self.per_plant, in_axes=(None, 0, 0, None))(theta, self.plants,
                                                                        keys, scale)
        J = self.aggregate(costs)
        if self.cfg.cost.h2_weight:
            sigma2 = self.noise.sample_std(self.spec.controller.dt) ** 2 if self.noise else 1.0
            h2 = noise_to_control_variance(self.controller(theta)) * sigma2
            J = J + self.cfg.cost.h2_weight * h2
            aux["h2"] = h2
        aux = dict(aux, costs=costs)
        return J, aux  # the [tune.robustness] penalty is added on the host (_penalized)

    def _value_and_grad_fwd(self, z, scale):
        """Value and gradient by forward mode: one jvp per parameter, vmapped (jacfwd)."""
        def f(zz):
            J, aux = self._objective(zz, scale)
            return J, (J, aux)

        g, (J, aux) = jax.jacfwd(f, has_aux=True)(z)
        return (J, aux), g

    def prepare_lbfgs(self, z):
        """Start compiling the L-BFGS step for points like ``z`` in a thread (see
        :meth:`jadrc.tune.lbfgs.LbfgsStep.prepare`)."""
        if not hasattr(self, "_lbfgs"):
            self._lbfgs = LbfgsStep(self)
        self._lbfgs.prepare(z)

    def lbfgs_step(self, z, state, stall_at=math.inf):
        """One optax L-BFGS iteration from ``z`` (value, gradient and line search, jitted once):
        ``(J, summary, g, z_new, state, n_ls, n_sim)``; see :class:`jadrc.tune.lbfgs.LbfgsStep`
        (``stall_at``: the cost at or above which this iteration is a stall)."""
        if not hasattr(self, "_lbfgs"):
            self._lbfgs = LbfgsStep(self)
        J, aux, g, z_new, state, n_ls, n_sim = self._lbfgs(z, state, stall_at)
        return J, summarize_aux(aux), g, z_new, state, n_ls, n_sim

    def _penalty(self, z, grad=False):
        """The ``[tune.robustness]`` exact penalty at ``z``: ``(penalty, violations, gradient
        or None)`` (host, float64: jadrc.tune.robustness), None without constraints.  It
        depends on ``z`` alone, so the callers compute it while the simulation of the same
        point runs (JAX dispatches asynchronously)."""
        rc = self.robustness
        return None if rc is None else rc.penalty(np.asarray(z, dtype=np.float64), grad=grad)

    def _penalized(self, z, J, aux, g=None, penalty=None):
        """Add the exact penalty (``penalty``, from :meth:`_penalty`, or computed here) to the
        simulated ``J`` (and its gradient ``g``) at the point ``z``; ``aux`` gains the
        violations ``robust_g``.  Outside the compiled programs, which hold no host callback
        and so can be kept by JAX's persistent compilation cache."""
        if self.robustness is None:
            return J, aux, g
        pen, viol, dpen = penalty if penalty is not None else self._penalty(z, g is not None)
        J = np.asarray(J) + np.asarray(pen, np.asarray(J).dtype)
        aux = dict(aux, robust_g=viol.astype(np.asarray(J).dtype))
        if g is not None:
            g = np.asarray(g) + dpen.astype(np.asarray(g).dtype)
        return J, aux, g

    def _values(self, Z, n=None):
        """``(J, aux)`` of the first ``n`` rows (default all) of ``Z`` (one block) as numpy,
        penalty included (padding rows past ``n`` are simulated but not analysed)."""
        out = self._value_batch(jnp.asarray(Z), self._scale_arg())  # dispatched: it runs
        if self.robustness is None:  # during the analysis
            return jax.tree.map(lambda a: np.asarray(a)[:n], out)
        pens = [self._penalty(z) for z in np.asarray(Z)[:n]]
        J, aux = jax.tree.map(lambda a: np.asarray(a)[:n], out)
        rows = [self._penalized(z, J[i], jax.tree.map(lambda a, i=i: a[i], aux),
                                penalty=pens[i]) for i, z in enumerate(np.asarray(Z)[:n])]
        return (np.stack([r[0] for r in rows]),
                jax.tree.map(lambda *a: np.stack(a), *[r[1] for r in rows]))

    def _value_and_grad(self, z):
        out = self._grad(jnp.asarray(z), self._scale_arg())  # dispatched: it runs during the
        pen = self._penalty(z, grad=True)  # analysis
        (J, aux), g = jax.tree.map(np.asarray, out)
        return self._penalized(z, J, aux, g, penalty=pen)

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
        J, aux = self._values(np.asarray(z)[None])
        return float(J[0]), summarize_aux(jax.tree.map(lambda a: a[0], aux))

    def value_batch_unpenalized(self, Z):
        """The simulated objective of every row of ``Z`` and its aux (numpy), in one batched
        program of ``len(Z)`` rows, without the ``[tune.robustness]`` penalty (the global
        stage analyses only the candidates its ranking needs: jadrc.tune.search)."""
        out = self._value_batch(jnp.asarray(np.asarray(Z, dtype=float)), self._scale_arg())
        return jax.tree.map(np.asarray, out)

    def value_and_grad_batch(self, Z):
        """``(J, summaries, G)`` of every row of ``Z``: penalized costs, their summaries and
        gradients, simulated in one batched program (the polish of jadrc.tune.search)."""
        Z = np.asarray(Z, dtype=float)
        out = self._grad_batch(jnp.asarray(Z), self._scale_arg())  # dispatched: it runs
        pens = [self._penalty(z, grad=True) for z in Z] if self.robustness is not None \
            else [None] * len(Z)
        (J, aux), G = jax.tree.map(np.asarray, out)
        Js, summs, Gs = [], [], []
        for i, z in enumerate(Z):
            Ji, ai, gi = self._penalized(z, J[i], jax.tree.map(lambda a, i=i: a[i], aux), G[i],
                                         penalty=pens[i])
            Js.append(float(Ji))
            summs.append(summarize_aux(ai))
            Gs.append(np.asarray(gi, dtype=float))
        return np.array(Js), summs, np.stack(Gs)

    def value_batch(self, Z, memo=None):
        """Objective values of the rows of ``Z`` and their aux (numpy).  Evaluated in blocks of
        :attr:`block` rows (the last padded with copies of its final row), so that every batch
        (the rules' grids, random search, a rescue) runs through one compiled program.  With
        ``memo`` (a dict), a full block found there (by its bytes) is not simulated again, and
        each full block simulated is stored there: the same numbers, from the same program."""
        Z = np.asarray(Z, dtype=float)
        n, B = Z.shape[0], self.block
        Js, auxs = [], []
        for i in range(0, n, B):
            blk = Z[i:i + B]
            m = blk.shape[0]
            if m < B:
                blk = np.concatenate([blk, np.repeat(blk[-1:], B - m, axis=0)])
            k = blk.tobytes() if memo is not None and m == B else None
            hit = None if k is None else memo.get(k)
            J, aux = hit if hit is not None else self._values(blk, m)
            if k is not None:
                memo[k] = (J, aux)
            Js.append(J)
            auxs.append(aux)
        aux = jax.tree.map(lambda *a: np.concatenate(a), *auxs)
        return np.concatenate(Js), aux

    def value_and_grad(self, z):
        J, aux, g = self._value_and_grad(z)
        return float(J), summarize_aux(aux), np.asarray(g)

    def value_and_grad_unpenalized(self, z):
        """``(J, g, J_penalized, summary)``: the simulated objective and its gradient without
        the ``[tune.robustness]`` penalty (for an optimizer that takes the constraints as
        constraints), and the penalized cost and summary (violation included) of the point."""
        (J, aux), g = jax.tree.map(np.asarray, self._grad(jnp.asarray(z), self._scale_arg()))
        Jp, auxp, _ = self._penalized(z, J, aux)
        return float(J), np.asarray(g, dtype=float), float(Jp), summarize_aux(auxp)

    def params(self, z):
        return {n: float(sg * math.exp(v)) for n, v, sg in zip(self.names, np.asarray(z),
                                                                 self.sign)}

    def z_of(self, params):
        vals = [params.get(n, self.cfg.init[n]) for n in self.names]
        for n, v, sg in zip(self.names, vals, self.sign):
            if v == 0 or (v < 0) != (sg < 0):
                raise ValueError(f"{n} = {v}: must be nonzero with the sign of tune.bounds.{n}")
        return np.log(np.abs(vals))
