"""The minimizer every tuner uses: optax in the tuner's coordinates (log space for ADRC
bandwidths), projected onto the bounds and constraints after every step.

* :func:`run_first_order`: an optax first-order method (Adam, SGD, AdaBelief) with gradient
  clipping; a step onto more diverged runs than the start had (or a non-finite cost) is
  rejected (back to the best point, step halved, regrowing by 1.5x per accepted step); early
  stop after ``patience`` iterations without a relative improvement ``min_delta``;
* :func:`run_lbfgs`: optax's L-BFGS with its zoom line search, one jitted step.

Both take a *problem* (``value_and_grad(z)``, ``lbfgs_step``, ``project(z)``, ``params(z)``,
``sims_per_eval``, ``cfg``) and a :class:`Tracker` that keeps the best point, the history and
the simulation count.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import optax

from .config import TuneConfig

__all__ = ["make_optimizer", "Tracker", "run_first_order", "run_lbfgs"]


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

    def _rank(self, J, summ):
        """Feasible (every [tune.robustness] constraint met within its tolerance) before
        infeasible; among infeasible points the least violating; then the cost."""
        rc = getattr(self.problem, "robustness", None)
        v = summ.get("violation", 0.0)
        bad = rc is not None and v > rc.tolerance
        return (bad, v if bad else 0.0, J)

    def offer(self, J, z, summ):
        if self.best is None or self._rank(J, summ) < self._rank(self.best[0], self.best[2]):
            self.best = (J, z, summ)

    def record(self, si, z, J, summ):
        """One optimizer iteration at ``z`` (cost ``J``)."""
        p = self.problem
        self.offer(J, z, summ)
        self.history.append({"iteration": self.iteration, "start": si, "cost": J,
                             "params": p.params(z), "tracking": summ["tracking"],
                             "noise": summ["noise"], "diverged_runs": summ["diverged"]})
        self.evaluated.append(("gradient", p.params(z), J, summ["tracking"], summ["noise"]))
        self.bar.update(self.iteration + 1, self.total,
                        (f"start {si + 1} " if self.multi else "")
                        + f"cost {J:.5g} best {self.best[0]:.5g}")
        self.iteration += 1


def run_first_order(problem, tr, si, z, J, summ, g):
    """An optax first-order optimizer (Adam, ...) from ``z``: a step onto more diverged runs
    than the start had is rejected (back to the best point, step halved; it regrows by 1.5x
    per accepted step); stops after ``patience`` iterations without improvement."""
    cfg = problem.cfg
    if g is None:
        J, summ, g = problem.value_and_grad(z)
        tr.sims += problem.sims_per_eval
    opt = make_optimizer(cfg)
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


def run_lbfgs(problem, tr, si, z, J, summ, g):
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


