"""``autotune``: the gradient run (one or several starts) and the baselines on one objective."""

from __future__ import annotations

import time

import numpy as np

from ..io.progress import Progress
from ..plants import ProcessPlant
from .baselines import Ahead, run_baselines
from .config import TuneConfig
from .objective import Problem
from .optimize import Tracker
from .pid_reference import pid_references
from .result import TuneResult, add_robustness, entry
from .search import runner

__all__ = ["autotune"]


def autotune(spec, cfg: TuneConfig | None = None, *, progress: bool = False,
             baselines: bool = True, background=None) -> TuneResult:
    """Tune the controller of ``spec`` (a :class:`jadrc.config.spec.Spec` with a ``[tune]`` table).

    Returns a :class:`TuneResult`.  Ctrl-C (KeyboardInterrupt) during the gradient run stops it
    and keeps the best result so far (``interrupted=True``).  ``background(problem)``, if given,
    runs in the baselines' thread while the gradient run runs (after the baselines that need
    nothing from it), e.g. :func:`jadrc.tune.outputs.warm_up`.
    """
    t_start = time.perf_counter()
    problem = Problem(spec, cfg, lbfgs_ahead=True)  # its L-BFGS step compiles meanwhile
    cfg = problem.cfg
    rng = np.random.default_rng(cfg.seed)
    spe = problem.sims_per_eval
    auto = cfg.optimizer == "auto"
    starts = [problem.project(problem.z0)]
    for _ in range(cfg.multi_start - 1 if not auto else 0):  # auto: its global stage instead
        starts.append(problem.project(rng.uniform(problem.lo, problem.hi)))
    total = cfg.iterations * len(starts) + (
        1 + cfg.generations + cfg.polish_iterations + 1 if auto else 0)
    tr = Tracker(problem, Progress("autotune", progress), total, len(starts) > 1)
    J0, s0 = problem.value(starts[0])
    tr.sims += spe
    tr.offer(J0, starts[0], s0)
    initial = entry(problem, starts[0], J0, s0)
    run, own_gradient = runner(cfg)
    interrupted = False
    # the baselines that need nothing from the gradient run, and a head start on those that
    # do, computed meanwhile on the other core (jadrc.tune.baselines.Ahead: the same numbers)
    ahead = Ahead(problem, rng, lambda: tr.sims // spe, background) if baselines else None
    if ahead is not None:
        tr.exclusive = ahead.paused
    start_info = []
    try:
        for si, z in enumerate(starts):
            g = None  # L-BFGS and SLSQP compute their own first gradient (runner)
            if si == 0:
                J, summ = J0, s0
            elif own_gradient:
                J, summ = problem.value(z)
                tr.sims += spe
            else:
                J, summ, g = problem.value_and_grad(z)
                tr.sims += spe
            if summ["diverged"] == problem.S and not auto:  # rescue by random search
                Z = np.stack([problem.project(rng.uniform(problem.lo, problem.hi))
                              for _ in range(cfg.rescue_samples)])
                Js, _ = problem.value_batch(Z)
                z = Z[int(np.argmin(Js))]
                J, summ = problem.value(z)
                tr.sims += spe * (len(Z) + 1)
                g = None
            start_info.append({"start": problem.params(z), "cost": J})
            run(problem, tr, si, z, J, summ, g)
    except BaseException as e:  # the baselines' thread stops too
        if ahead is not None:
            ahead.join(abort=True)
        if not isinstance(e, KeyboardInterrupt):
            raise
        interrupted = True
    last = tr.history[-1]["cost"] if tr.history else J0
    tr.bar.close(f"stopped after {tr.iteration} iterations: cost {last:.5g} best {tr.best[0]:.5g}")
    J, z, summ = tr.best
    final = entry(problem, z, J, summ)
    timings = {"gradient_s": time.perf_counter() - t_start}  # the problem and its compilation too
    t_phase = time.perf_counter()
    base = {}
    if baselines and not interrupted:
        try:
            base = run_baselines(problem, rng, n_evals=max(1, tr.sims // spe),
                                 evaluated=tr.evaluated, ahead=ahead)
        except KeyboardInterrupt:
            interrupted = True
            ahead.join(abort=True)
    timings["baselines_s"] = time.perf_counter() - t_phase
    t_phase = time.perf_counter()
    refs, skipped, pid_problem = {}, {}, None
    bl = cfg.baselines
    if baselines and not interrupted and (bl.simc_pid or bl.tuned_pid) and \
            isinstance(spec.plant, ProcessPlant):
        try:
            refs, skipped, pid_problem = pid_references(problem, tuned=bl.tuned_pid)
            if not bl.simc_pid:
                refs.pop("simc_pid", None)
        except KeyboardInterrupt:
            interrupted = True
    timings["pid_references_s"] = time.perf_counter() - t_phase
    t_phase = time.perf_counter()
    add_robustness(problem, [initial, final, *base.values()])
    if problem.robustness is not None:  # the constraints, exactly, at every reported point
        for e in [initial, final, *base.values()]:
            e["constraints"] = problem.robustness.report(problem.z_of(e["params"]))
    timings["robustness_s"] = time.perf_counter() - t_phase
    adopted = _best_baseline(final, base)
    if adopted is not None:  # a baseline beat every point the tuner's stages evaluated
        final = dict({k: v for k, v in base[adopted].items() if k != "simulations"},
                     adopted_from=adopted)
    final["on_bound"] = on_bounds(problem, final["params"])
    return TuneResult(names=problem.names, initial=initial, final=final, baselines=base,
                      history=tr.history, simulations=tr.sims,
                      wall_s=time.perf_counter() - t_start, interrupted=interrupted,
                      starts=start_info, evaluated=tr.evaluated, mode=cfg.mode,
                      references=refs, references_skipped=skipped,
                      reference_problem=pid_problem, problem=problem, timings=timings,
                      stages=tr.stages)


def _unmet(e) -> bool:
    return any(not c["met"] for c in e.get("constraints", {}).values())


def _best_baseline(final, base):
    """The name of the baseline that ranks before the tuner's final point (every constraint
    met before not; then the cost), or None."""
    best, key = None, (_unmet(final), final["cost"])
    for name, e in base.items():
        k = (_unmet(e), e["cost"])
        if name != "initial" and k < key:
            best, key = name, k
    return best


def on_bounds(problem, params, rel=1e-6) -> dict:
    """``{name: "lower" | "upper"}`` of the parameters at a bound of ``[tune.bounds]`` (within
    ``rel`` in log coordinates of the box's width)."""
    out = {}
    z = problem.z_of(params)
    for i, n in enumerate(problem.names):
        w = max(problem.hi[i] - problem.lo[i], 1e-300)
        if z[i] <= problem.lo[i] + rel * w:
            out[n] = "lower"
        elif z[i] >= problem.hi[i] - rel * w:
            out[n] = "upper"
    return out


