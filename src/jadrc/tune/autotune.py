"""``autotune``: the gradient run (one or several starts) and the baselines on one objective."""

from __future__ import annotations

import dataclasses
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
from .solvers import Auto, Start, guard_penalty, solver_for

__all__ = ["autotune", "autotune_spec"]

#: the keywords of the Python call that build a problem (not allowed beside a Spec)
_OBJECT_ARGS = ("params", "scenarios", "cost", "robustness", "robust", "init", "constraints",
                "config")


def autotune(spec_or_plant, controller=None, *, params=None, scenarios=None, cost=None,
             robustness=None, robust=None, baselines=True, optimizer=None, init=None,
             constraints=None, config: TuneConfig | None = None, progress: bool = False,
             background=None, **tune_keys) -> TuneResult:
    """Tune a controller through its simulated closed loop; returns a :class:`TuneResult`.

    Two forms, one engine (the same numbers to the last bit for the same problem):

    * ``autotune(spec, cfg=None)``: a :class:`jadrc.config.spec.Spec` with a ``[tune]`` table
      (``jadrc.config.load_spec(path)``), ``cfg`` a :class:`TuneConfig` to use instead;
    * ``autotune(plant, controller, params=..., scenarios=..., ...)``: Python objects, no TOML.
      ``params``: ``{name: (low, high)}`` (``None`` for the default box, a decade either side
      of the controller's value) or a list of names; ``scenarios``: a dict of ``[scenario]``
      keys with the signals as :mod:`jadrc.signals` objects (``reference``, ``disturbance``,
      ``noise``), or a list of such dicts (each with ``name`` and ``weight``, as
      ``[[scenario]]``); ``cost``, ``robustness``, ``robust``: a :class:`CostConfig`,
      :class:`LoopConstraintsConfig`, :class:`PlantBatchConfig` or a dict of their keys;
      ``init``: start values (default the controller's); ``constraints``: ``(num, den, k)``
      ratio constraints ``num >= k den``; ``config``: a :class:`TuneConfig` whose other
      settings to start from; any other ``[tune]`` key as a keyword (``iterations``,
      ``seed``, ``population``, ...).  Every value is checked with the spec parser's messages.

    ``optimizer``: a ``tune.optimizer`` name, an optax ``GradientTransformation`` (run as
    given by :class:`~jadrc.tune.solvers.FirstOrder`) or a :class:`~jadrc.tune.solvers.Solver`;
    default the auto tuner.  ``baselines``: ``False`` runs none; a :class:`BaselineConfig` or a
    dict sets them.  ``progress``: a progress bar on stderr.  Ctrl-C keeps the best so far
    (``interrupted``)."""
    from ..sim.spec import Spec
    from .config import BaselineConfig

    solver = None if optimizer is None or isinstance(optimizer, str) else solver_for(optimizer)
    if isinstance(spec_or_plant, Spec):
        obj = dict(params=params, scenarios=scenarios, cost=cost, robustness=robustness,
                   robust=robust, init=init, constraints=constraints, config=config)
        given = [k for k in _OBJECT_ARGS if obj[k] is not None] + sorted(tune_keys)
        if given:
            raise TypeError(f"autotune(spec, ...): {', '.join(given)} build a problem from "
                            f"Python objects; with a Spec, change its [tune] table or pass a "
                            f"TuneConfig as the second argument")
        cfg = controller
        if isinstance(optimizer, str):
            cfg = dataclasses.replace(cfg or spec_or_plant.tune, optimizer=optimizer)
        if isinstance(baselines, (dict, BaselineConfig)):  # a dict: TuneConfig converts it
            cfg = dataclasses.replace(cfg or spec_or_plant.tune, baselines=baselines)
        return autotune_spec(spec_or_plant, cfg, progress=progress,
                             baselines=baselines is not False, background=background,
                             solver=solver)
    spec = problem_spec(spec_or_plant, controller, params=params, scenarios=scenarios,
                        cost=cost, robustness=robustness, robust=robust,
                        baselines=baselines if isinstance(baselines, (dict, BaselineConfig))
                        else None, init=init, constraints=constraints, config=config,
                        optimizer=optimizer if isinstance(optimizer, str) else None,
                        **tune_keys)
    return autotune_spec(spec, progress=progress, baselines=baselines is not False,
                         background=background, solver=solver)


def problem_spec(plant, controller, *, params, scenarios, cost=None, robustness=None,
                 robust=None, baselines=None, init=None, constraints=None,
                 config: TuneConfig | None = None, optimizer: str | None = None, **tune_keys):
    """The :class:`~jadrc.config.spec.Spec` (with its resolved :class:`TuneConfig`) that
    :func:`autotune` tunes for Python objects; the arguments as there."""
    from .._schema import SpecError, _plain, check_table
    from ..sim.spec import spec_of
    from .config import TUNE_KEYS

    spec = spec_of(plant, controller, scenarios)
    if params is None:
        raise SpecError("params: required: the controller leaves to tune, e.g. "
                        "params={'wc': (1.0, 20.0), 'wo': (5.0, 200.0)} or ['wc', 'wo']")
    if isinstance(params, str):
        params = [params]
    if isinstance(params, dict):
        names = list(params)
        bounds = {n: _plain(b) for n, b in params.items() if b is not None}
    else:
        names, bounds = list(params), {}
    base = config if config is not None else TuneConfig(params=names)
    if not isinstance(base, TuneConfig):
        raise SpecError(f"config: must be a jadrc.tune.TuneConfig, got {type(base).__name__}")
    # an unknown key named as the parser names it (the values: TuneConfig checks them)
    check_table("tune", {k: _plain(v) for k, v in tune_keys.items()},
                {k: v for k, v in TUNE_KEYS.items() if k != "params"})
    over = dict(params=names, bounds=bounds, **tune_keys)
    for k, v in (("cost", cost), ("robustness", robustness), ("robust", robust),
                 ("baselines", baselines), ("init", init), ("constraints", constraints),
                 ("optimizer", optimizer)):
        if v is not None:
            over[k] = v
    return dataclasses.replace(spec, tune=dataclasses.replace(base, **over).for_spec(spec))


def autotune_spec(spec, cfg: TuneConfig | None = None, *, progress: bool = False,
                  baselines: bool = True, background=None, solver=None) -> TuneResult:
    """Tune the controller of ``spec`` (a :class:`jadrc.config.spec.Spec` with a ``[tune]`` table).

    Returns a :class:`TuneResult`.  Ctrl-C (KeyboardInterrupt) during the gradient run stops it
    and keeps the best result so far (``interrupted=True``).  ``background(problem)``, if given,
    runs in the baselines' thread while the gradient run runs (after the baselines that need
    nothing from it), e.g. :func:`jadrc.tune.outputs.warm_up`.  ``solver``: a
    :class:`~jadrc.tune.solvers.Solver` instead of ``tune.optimizer``'s.
    """
    t_start = time.perf_counter()
    problem = Problem(spec, cfg, lbfgs_ahead=True)  # its L-BFGS step compiles meanwhile
    cfg = problem.cfg
    rng = np.random.default_rng(cfg.seed)
    spe = problem.sims_per_eval
    solver = solver_for(cfg) if solver is None else solver
    auto = isinstance(solver, Auto)
    starts = [problem.project(problem.z0)]
    for _ in range(cfg.multi_start - 1 if not auto else 0):  # auto: its global stage instead
        starts.append(problem.project(rng.uniform(problem.lo, problem.hi)))
    total = cfg.iterations * len(starts) + (
        1 + cfg.generations + cfg.polish_iterations + 1 if auto else 0)
    tr = Tracker(problem, Progress("autotune", progress), total, len(starts) > 1)
    J0, s0 = problem.value(starts[0])
    guard_penalty(problem, J0, s0)  # every later evaluation sees it (J0 healthy: unchanged)
    tr.sims += spe
    tr.offer(J0, starts[0], s0)
    initial = entry(problem, starts[0], J0, s0)
    interrupted = False
    # the baselines that need nothing from the gradient run, and a head start on those that
    # do, computed meanwhile on the other core (jadrc.tune.baselines.Ahead: the same numbers)
    ahead = Ahead(problem, rng, lambda: tr.sims // spe, background) if baselines else None
    if ahead is not None:
        tr.exclusive = ahead.paused
    start_info = []
    try:
        for si, z in enumerate(starts):
            st = Start(z, J0, s0) if si == 0 else \
                Start(z).complete(problem, tr, gradient=solver.wants_gradient)
            if st.summary["diverged"] == problem.S and not auto:  # rescue by random search
                Z = np.stack([problem.project(rng.uniform(problem.lo, problem.hi))
                              for _ in range(cfg.rescue_samples)])
                Js, _ = problem.value_batch(Z)
                tr.sims += spe * len(Z)
                st = Start(Z[int(np.argmin(Js))]).complete(problem, tr, gradient=False)
            start_info.append({"start": problem.params(st.z), "cost": st.cost})
            solver.run(problem, tr, st, si)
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
                      stages=tr.stages, solver=solver.name)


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
        small, large = ("upper", "lower") if problem.sign[i] < 0 else ("lower", "upper")
        if z[i] <= problem.lo[i] + rel * w:
            out[n] = small  # the smallest magnitude
        elif z[i] >= problem.hi[i] - rel * w:
            out[n] = large
    return out


