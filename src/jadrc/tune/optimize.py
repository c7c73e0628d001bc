"""The minimizer every tuner uses: optax in the tuner's coordinates (log space for ADRC
bandwidths), projected onto the bounds and constraints after every step.

* :func:`run_first_order`: an optax first-order method (Adam, SGD, AdaBelief) with gradient
  clipping; a step onto more diverged runs than the start had (or a non-finite cost) is
  rejected (back to the best point, step halved, regrowing by 1.5x per accepted step); early
  stop after ``patience`` iterations without a relative improvement ``min_delta``;
* :func:`run_lbfgs`: optax's L-BFGS with its zoom line search, one jitted step;
* :func:`run_slsqp`: scipy's SLSQP, a quasi-Newton SQP that takes the ``[tune.robustness]``
  constraints as constraints (their float64 host values and Jacobians) instead of a penalty.

Each takes a *problem* (:class:`jadrc.tune.solvers.TuneProblem`) and a :class:`Tracker` that
keeps the best point, the history and the simulation count; :mod:`jadrc.tune.solvers` wraps
them in the solver interface ``run(problem, tracker, start)``.
"""

from __future__ import annotations

import contextlib
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import optax

from .config import TuneConfig
from .lbfgs import LBFGS_STALLED_TRIALS

__all__ = ["make_optimizer", "Tracker", "Evaluated", "run_first_order", "run_lbfgs", "run_slsqp"]


class Evaluated(NamedTuple):
    """One point a tuner or baseline evaluated (``TuneResult.evaluated``, the trade-off
    figure): the method (``"search"``, ``"polish"``, ``"gradient"``, ``"hand"``, ``"rule"``,
    ``"random"``, ``"nelder_mead"``, ``"cmaes"``), its parameters, cost, tracking and noise
    measures."""

    method: str
    params: dict
    cost: float
    tracking: float
    noise: float


def make_optimizer(cfg: TuneConfig):
    """The optax chain of ``cfg``: global-norm clipping, then the optimizer and its schedule
    (cosine: from ``learning_rate`` down to ``lr_floor * learning_rate`` at the last of the
    ``iterations - 1`` steps a run takes)."""
    if cfg.schedule == "cosine":
        lr = optax.cosine_decay_schedule(cfg.learning_rate, max(cfg.iterations - 1, 1),
                                         alpha=cfg.lr_floor)
    else:
        lr = cfg.learning_rate
    opt = {"adam": optax.adam, "sgd": optax.sgd, "adabelief": optax.adabelief}[cfg.optimizer]
    return optax.chain(optax.clip_by_global_norm(cfg.clip), opt(lr))


class Tracker:
    """Bookkeeping of a gradient run: best point, simulation count, history, progress."""

    def __init__(self, problem, bar, total, multi):
        self.problem, self.bar, self.total, self.multi = problem, bar, total, multi
        self.best = None  # (J, z, summary)
        self.sims = 0
        self.iteration = 0
        self.history = []
        self.evaluated = []
        self.stage = None  # the stage that record() records (the auto tuner's local stage)
        self.stages = {}  # each stage's numbers (jadrc.tune.search.run_auto)
        # the context a batched stage runs in: autotune pauses the baselines' thread there
        self.exclusive = contextlib.nullcontext
        self._scopes = []

    @contextlib.contextmanager
    def scope(self):
        """Within: the best point offered is also kept in the yielded list's only entry
        (``[(J, z, summary)]``, ``[None]`` until one is): a stage's own best."""
        best = [None]
        self._scopes.append(best)
        try:
            yield best
        finally:
            self._scopes.remove(best)

    def _rank(self, J, summ):
        """Feasible (every [tune.robustness] constraint met within its tolerance) before
        infeasible; among infeasible points the least violating; then the cost."""
        rc = getattr(self.problem, "robustness", None)
        v = summ.get("violation", 0.0)
        bad = rc is not None and v > rc.tolerance
        return (bad, v if bad else 0.0, J)

    def offer(self, J, z, summ):
        for b in self._scopes:
            if b[0] is None or self._rank(J, summ) < self._rank(b[0][0], b[0][2]):
                b[0] = (J, np.array(z, dtype=float), summ)
        if self.best is None or self._rank(J, summ) < self._rank(self.best[0], self.best[2]):
            self.best = (J, z, summ)

    def record_stage(self, stage, it, z, J, summ):
        """One iteration (generation) of a batched stage (jadrc.tune.search): its best point."""
        p = self.problem
        self.offer(J, z, summ)
        self.history.append({"iteration": self.iteration, "stage": stage, "stage_iteration": it,
                             "cost": J, "params": p.params(z), "tracking": summ["tracking"],
                             "noise": summ["noise"], "diverged_runs": summ["diverged"]})
        self.bar.update(self.iteration + 1, self.total,
                        f"{stage} cost {J:.5g} best {self.best[0]:.5g}")
        self.iteration += 1

    def record(self, si, z, J, summ):
        """One optimizer iteration at ``z`` (cost ``J``)."""
        p = self.problem
        self.offer(J, z, summ)
        self.history.append({"iteration": self.iteration, "start": si, "cost": J,
                             "params": p.params(z), "tracking": summ["tracking"],
                             "noise": summ["noise"], "diverged_runs": summ["diverged"]})
        if self.stage is not None:
            self.history[-1]["stage"] = self.stage
        self.evaluated.append(Evaluated("gradient", p.params(z), J, summ["tracking"],
                                        summ["noise"]))
        self.bar.update(self.iteration + 1, self.total,
                        (f"start {si + 1} " if self.multi else "")
                        + f"cost {J:.5g} best {self.best[0]:.5g}")
        self.iteration += 1


def run_first_order(problem, tr, si, z, J, summ, g, *, optimizer=None):
    """An optax first-order optimizer (Adam, ...) from ``z``: a step onto more diverged runs
    than the start had is rejected (back to the best point, step halved; it regrows by 1.5x
    per accepted step); stops after ``patience`` iterations without improvement.
    ``optimizer``: an optax ``GradientTransformation`` used as given (default
    :func:`make_optimizer` of ``problem.cfg``)."""
    cfg = problem.cfg
    if g is None:
        J, summ, g = problem.value_and_grad(z)
        tr.sims += problem.sims_per_eval
    opt = make_optimizer(cfg) if optimizer is None else optimizer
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


def run_lbfgs(problem, tr, si, z, J, summ, g, *, min_delta=None):
    """L-BFGS from ``z``: each iteration costs one value-and-gradient plus the line search's
    evaluations (the search's accepted point is the next iteration's start: simulated once);
    stops after 3 iterations without relative improvement ``min_delta``, or earlier where such
    an iteration's line search tried all its points without a decrease: the objective's
    floating-point noise floor, where the next iteration would repeat the failed search.  A
    stalled iteration's search gets :data:`~jadrc.tune.lbfgs.LBFGS_STALLED_TRIALS` trial
    points instead of :data:`~jadrc.tune.lbfgs.LBFGS_LINESEARCH_STEPS` (the step decides from
    the iteration's cost before the search, see :class:`jadrc.tune.lbfgs.LbfgsStep`).  (A
    failed search while the cost still falls, e.g. at the kink of a robustness penalty, does
    not stop the run: the next iteration often gets past it.)"""
    cfg = problem.cfg
    md = cfg.min_delta if min_delta is None else min_delta
    state = None
    loc_best = np.inf
    stall = 0
    for _it in range(cfg.iterations):
        stall_at = loc_best - md * abs(loc_best) if np.isfinite(loc_best) \
            else np.inf
        J, summ, _, z_new, state, n_ls, n_sim = problem.lbfgs_step(z, state, stall_at)
        tr.sims += problem.sims_per_eval * n_sim
        tr.record(si, z, J, summ)
        if J < stall_at:
            loc_best, stall = J, 0
        else:
            stall += 1
        # a stalled iteration's search was capped at LBFGS_STALLED_TRIALS (the same test)
        if (stall >= min(3, cfg.patience) or not np.all(np.isfinite(z_new))
                or (stall and n_ls >= LBFGS_STALLED_TRIALS)):
            break
        z = problem.project(z_new)


#: the length of SLSQP's first step in the tuner's (log) coordinates: a factor 1.35
SLSQP_STEP = 0.3


def run_slsqp(problem, tr, si, z, J, summ, g, *, min_delta=None):
    """scipy's SLSQP (sequential least-squares quadratic programming, a quasi-Newton SQP) from
    ``z``.

    The simulated objective (value and gradient in the configured mode, no penalty) is the
    function; each ``[tune.robustness]`` constraint ``g_i(z) <= 0`` (relative violation, worst
    case over the plant batch, float64 on the host) a nonlinear inequality with its Jacobian;
    the bounds are bounds and the ratio constraints linear inequalities.  SLSQP's line search
    works on its own merit function, so a binding constraint costs no more line-search
    evaluations than the objective's curvature does, where the exact penalty's kink makes
    L-BFGS's zoom line search stall along the constraint
    (``benchmarks/bench_robust_constraint.py``).  Every point it simulates is offered to the
    tracker with the penalized cost the baselines are ranked by (zero penalty where the
    constraints are met); the start and then one recorded iteration
    per SLSQP iteration; stops at ``iterations``, or when an iteration changes the cost by less
    than ``min_delta`` (relative; ``tune.min_delta`` unless given) with the constraints met."""
    from scipy.optimize import minimize

    cfg = problem.cfg
    rc = problem.robustness
    spe = problem.sims_per_eval
    seen = {}  # point -> (J, g, J_penalized, summary): SLSQP asks for points it has evaluated

    def evaluate(x):
        x = np.asarray(x, dtype=float)
        k = x.tobytes()
        if k not in seen:
            Jr, gr, Jp, s = problem.value_and_grad_unpenalized(x)
            tr.sims += spe
            tr.offer(Jp, x.copy(), s)
            if len(seen) > 64:
                seen.clear()
            seen[k] = (Jr, np.where(np.isfinite(gr), gr, 0.0), Jp, s)
        return seen[k]

    cons = []
    if rc is not None:
        cons.append({"type": "ineq", "fun": lambda x: -rc.violations(x),
                     "jac": lambda x: -rc.jacobian(x)})
    for num, den, k in cfg.constraints:  # num >= k den: z_num - z_den - log k >= 0
        a = np.zeros(len(problem.names))
        a[problem.names.index(num)] = 1.0
        a[problem.names.index(den)] = -1.0
        c = math.log(k)
        cons.append({"type": "ineq", "fun": lambda x, a=a, c=c: np.array([a @ x - c]),
                     "jac": lambda x, a=a: a[None, :]})

    def record(x):
        _, _, Jp, s = evaluate(x)
        tr.record(si, np.asarray(x, dtype=float).copy(), Jp, s)

    # SLSQP's first step is the gradient step of an identity Hessian: scaled so that it moves
    # SLSQP_STEP in the log coordinates (unscaled, a gradient of 50 threw the default spec into
    # a corner of its bounds and then onto its diverging plateau); its stopping test then reads
    # the relative improvement min_delta of the start's cost
    z = np.asarray(problem.project(z), dtype=float)
    J0, g0, _, _ = evaluate(z)
    record(z)  # iteration 0: the start, as the other optimizers record it
    if cfg.iterations <= 1:
        return
    gn = float(np.linalg.norm(g0))
    scale = SLSQP_STEP / gn if gn > 0 else 1.0 / max(abs(J0), 1e-12)
    minimize(lambda x: tuple(scale * v for v in evaluate(x)[:2]), z, jac=True, method="SLSQP",
             bounds=list(zip(problem.lo, problem.hi)), constraints=cons, callback=record,
             options={"maxiter": cfg.iterations - 1,
                      "ftol": (cfg.min_delta if min_delta is None else min_delta)
                      * max(abs(J0), 1e-12) * scale})
