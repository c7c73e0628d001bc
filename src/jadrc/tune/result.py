"""The outcome of a tuning run (every tuner returns a :class:`TuneResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["TuneResult", "Point", "entry", "operating_point", "operating_reference",
           "add_robustness"]

#: the keys of a point that are not its summary
_NOT_SUMMARY = ("params", "cost", "robustness", "constraints")


class Point(dict):
    """One evaluated point of a :class:`TuneResult`: a dict (what ``result.json`` writes) with
    typed attributes: ``params`` (``{name: value}``), ``cost`` (the objective), ``summary``
    (its measures: ``tracking``, ``noise``, ``diverged_runs``, per-scenario numbers, ...),
    ``robustness`` (the loop analysis: stability, Ms, margins; None where not analysed) and
    ``constraints`` (each ``[tune.robustness]`` bound: value, met)."""

    __slots__ = ()

    @property
    def params(self) -> dict:
        return self["params"]

    @property
    def cost(self) -> float:
        return self["cost"]

    @property
    def summary(self) -> dict:
        return {k: v for k, v in self.items() if k not in _NOT_SUMMARY}

    @property
    def robustness(self) -> dict | None:
        return self.get("robustness")

    @property
    def constraints(self) -> dict:
        return self.get("constraints", {})

    def __repr__(self):
        return f"Point(params={self.get('params')!r}, cost={self.get('cost')!r})"


def _point(v):
    """``v`` as a :class:`Point` where it is a point's dict."""
    return v if isinstance(v, Point) or not isinstance(v, dict) or "params" not in v \
        else Point(v)


def _points(d: dict) -> dict:
    return {k: _point(v) for k, v in d.items()}


@dataclass
class TuneResult:
    """Initial, final and baseline points (:class:`Point`: ``params``, ``cost``, ``summary``,
    ``robustness``), the iteration history, the simulation count and wall time;
    ``interrupted`` after Ctrl-C (best so far)."""

    names: list
    initial: dict
    final: dict
    baselines: dict
    history: list
    simulations: int
    wall_s: float
    interrupted: bool = False
    starts: list = field(default_factory=list)
    #: every point evaluated (:class:`~jadrc.tune.optimize.Evaluated`: method, params, cost,
    #: tracking, noise)
    evaluated: list = field(default_factory=list)
    mode: str = "reverse"
    #: PID references (simc_pid, tuned_pid) on the same objective, why any was skipped, and
    #: the PID's Problem (to simulate them; not serialized)
    references: dict = field(default_factory=dict)
    references_skipped: dict = field(default_factory=dict)
    reference_problem: object = field(default=None, repr=False)
    #: the :class:`~jadrc.tune.Problem` that was tuned (to simulate and analyse its points
    #: again, e.g. for the outputs, without building it twice; not serialized)
    problem: object = field(default=None, repr=False)
    #: wall time of each phase, s: gradient_s (problem, compilation and the gradient run),
    #: baselines_s, pid_references_s, robustness_s (the exact analysis of every point)
    timings: dict = field(default_factory=dict)
    #: tuner-specific JSON entries (e.g. the rate tuner's spec, estimator and notes)
    extra: dict = field(default_factory=dict)
    #: the auto tuner's stages (search, polish, local): counts, costs, seconds
    stages: dict = field(default_factory=dict)
    #: the solver that ran (``tune.optimizer``'s name, or a solver's own)
    solver: str = ""

    def __post_init__(self):
        self.initial, self.final = _point(self.initial), _point(self.final)
        self.baselines = _points(self.baselines)
        self.references = _points(self.references)
        from .optimize import Evaluated

        self.evaluated = [e if isinstance(e, Evaluated) else Evaluated(*e)
                          for e in self.evaluated]

    @property
    def points(self) -> dict:
        """Every point by name: ``final``, ``initial``, the baselines and the PID references."""
        return {"final": self.final, "initial": self.initial, **self.baselines,
                **self.references}

    def controller(self, point="final"):
        """The controller of ``point`` ("final", "initial", a baseline's or a PID reference's
        name, or a :class:`Point` of this result), ready for :func:`jadrc.simulate`,
        :mod:`jadrc.analysis` and :mod:`jadrc.export`: the spec's controller with that point's
        tuned parameters."""
        import numpy as np

        named = {"final": self.final, "initial": self.initial, **self.baselines}
        problem = self.problem
        if isinstance(point, dict):
            if any(point is p for p in self.references.values()):
                problem = self.reference_problem
            elif not any(point is p for p in named.values()):
                raise ValueError("TuneResult.controller: that point is not one of this "
                                 "result's; pass it by name: " + ", ".join(
                                     repr(k) for k in [*named, *self.references]))
            params = point["params"]
        else:
            if point in self.references:
                named, problem = self.references, self.reference_problem
            if point not in named:
                raise ValueError(f"TuneResult.controller: no point {point!r}; the points are "
                                 + ", ".join(repr(k) for k in [*named, *self.references]))
            params = named[point]["params"]
        if problem is None:
            raise ValueError("TuneResult.controller: this result holds no problem to build "
                             "the controller from (a result read back from JSON: use "
                             "jadrc.export.load_controller)")
        return problem.controller(np.exp(np.asarray(problem.z_of(params))))

    def as_json(self):
        return {**self.extra, "initial": self.initial, "final": self.final,
                "baselines": self.baselines,
                "history": self.history, "simulations": self.simulations, "wall_s": self.wall_s,
                "interrupted": self.interrupted, "parameters": self.names,
                "gradient_mode": self.mode, "starts": self.starts,
                "pid_references": self.references,
                "pid_references_skipped": self.references_skipped, "timings": self.timings,
                **({"stages": self.stages} if self.stages else {})}


def entry(problem, z, J, summ, sims=None):
    """A JSON-ready summary of the point ``z`` with cost ``J`` and summary ``summ``."""
    d = {"params": problem.params(z), "cost": J, "tracking": summ["tracking"],
         "noise": summ["noise"], "diverged_runs": summ["diverged"]}
    if "saturated" in summ:  # the longest time any run spent at a control limit, s
        d["saturated_s"] = summ["saturated"]
    if "scenario_tracking" in summ:  # a [[scenario]] list: each scenario's own measures
        sat = summ.get("scenario_saturated") or [None] * len(problem.scenarios)
        # scale: the divisor of the scenario's tracking term in the cost (its start value)
        d["scenarios"] = {sc.name: {"weight": sc.weight, "measure": sc.tracking,
                                    "scale": float(T), "tracking": t, "noise": n,
                                    "saturated_s": ts}
                          for sc, T, t, n, ts in zip(problem.scenarios, problem.tracking_scale(),
                                                     summ["scenario_tracking"],
                                                     summ["scenario_noise"], sat)}
    if sims is not None:
        d["simulations"] = sims
    return d




def operating_point(spec, kw=None):
    """The scenario's final reference: a float for one loop, a tuple of one value per loop for
    a MIMO loop (the operating point of the robustness analysis: a nonlinear plant is
    linearized there, a schedule frozen there; the first scenario's, with a ``[[scenario]]``
    list, unless ``kw`` gives a scenario's simulate keywords)."""
    import numpy as np

    kw = spec.sim_kwargs if kw is None else kw
    m = spec.controller.n_outputs
    r = kw.get("reference")
    if r is None:
        return 0.0 if m == 1 else (0.0,) * m
    t_end = kw["t_final"] - (spec.controller.dt or kw.get("dt", 0.0))
    v = np.asarray(r(t_end), dtype=float).reshape(m, -1)[:, 0]
    return float(v[0]) if m == 1 else tuple(float(x) for x in v)


def operating_reference(spec, kw=None) -> float:
    """The first loop's value of :func:`operating_point` (one number for one loop)."""
    p = operating_point(spec, kw)
    return p if isinstance(p, float) else p[0]


def add_robustness(problem, entries) -> None:
    """Give every entry (``{params, ...}``) a ``robustness`` object: Ms, Mt, margins, noise gain
    and stability of its controller with the spec's nominal plant (exact for LTI plants, at the
    final reference's equilibrium for nonlinear ones: :func:`jadrc.analysis.robustness`)."""
    import numpy as np

    from ..analysis.robustness import robustness_report

    spec = problem.spec
    r_op = operating_point(spec)
    for e in entries:
        ctrl = problem.controller(np.exp(np.asarray(problem.z_of(e["params"]))))
        e["robustness"] = robustness_report(ctrl, spec.plant, r_op)
