"""The tuner's interfaces as code: the problem a solver minimizes (:class:`TuneProblem`), the
point it starts from (:class:`Start`) and the solvers (``run(problem, tracker, start)``).

Every stage of :func:`jadrc.tune.autotune`, the PID reference's tuning and the gyro's rate
tuner go through these, so the start-up glue (the start's cost, and its gradient where the
solver wants one) is written once, in :meth:`Start.complete`.

=====================  ==========================================================================
solver                 what it is
=====================  ==========================================================================
:class:`FirstOrder`    an optax ``GradientTransformation`` (``tune.optimizer`` adam, sgd,
                       adabelief, or any transformation a user passes) with rejection of steps
                       onto diverging runs and early stopping
:class:`LBFGS`         optax's L-BFGS with its zoom line search, one jitted step
:class:`SLSQP`         scipy's SLSQP with the ``[tune.robustness]`` constraints as constraints
:class:`Auto`          the default: SLSQP or L-BFGS from the start, the global stage, the
                       batched polish, then SLSQP or L-BFGS from the best
=====================  ==========================================================================
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from .config import TUNE_KEYS, TuneConfig
from .optimize import run_first_order, run_lbfgs, run_slsqp
from .search import run_auto

__all__ = ["TuneProblem", "Solver", "Start", "FirstOrder", "LBFGS", "SLSQP", "Auto",
           "solver_for", "guard_penalty", "SOLVER_NAMES"]


@runtime_checkable
class TuneProblem(Protocol):
    """What every solver needs of a tuning problem, in the tuner's coordinates ``z`` (the log of
    the tuned values for the bandwidths).  :class:`jadrc.tune.Problem` implements it (and what
    :class:`LBFGS`, :class:`SLSQP` and :class:`Auto` need beyond it: ``lbfgs_step``,
    ``value_and_grad_unpenalized``, ``value_batch_unpenalized``, ``value_and_grad_batch``);
    :class:`jadrc.apps.gyro.tune.RateProblem` implements it for the first-order solver."""

    #: the tuned names, in the order of ``z``
    names: list
    #: the box in ``z`` (arrays of ``len(names)``)
    lo: np.ndarray
    hi: np.ndarray
    #: the ``[tune]`` settings (iterations, learning rate, patience, ...)
    cfg: TuneConfig
    #: simulations one evaluation costs (the tracker counts them)
    sims_per_eval: int
    #: the ``[tune.robustness]`` constraints (``None``: none imposed)
    robustness: Any

    def value(self, z) -> tuple[float, dict]:
        """``(cost, summary)``; the summary has ``tracking``, ``noise`` and ``diverged``."""
        ...

    def value_and_grad(self, z) -> tuple[float, dict, np.ndarray]:
        """``(cost, summary, gradient)``."""
        ...

    def project(self, z) -> np.ndarray:
        """``z`` onto the box and the ratio constraints."""
        ...

    def params(self, z) -> dict:
        """``{name: value}`` of ``z``."""
        ...

    def z_of(self, params) -> np.ndarray:
        """The inverse of :meth:`params`."""
        ...


class Start(NamedTuple):
    """A solver's start: the point ``z`` and, where already known, its cost, summary and
    gradient (``None``: :meth:`complete` computes what the solver needs)."""

    z: np.ndarray
    cost: float | None = None
    summary: dict | None = None
    grad: np.ndarray | None = None

    def complete(self, problem, tracker, *, gradient: bool) -> Start:
        """This start with its cost and summary (and, ``gradient=True``, its gradient), each
        computed once and counted in ``tracker.sims`` where missing.  A healthy start's cost
        also sets the floor of the diverged penalty (:func:`guard_penalty`)."""
        if self.cost is not None and (self.grad is not None or not gradient):
            guard_penalty(problem, self.cost, self.summary)
            return self
        if gradient:
            J, summ, g = problem.value_and_grad(self.z)
        else:
            (J, summ), g = problem.value(self.z), None
        tracker.sims += problem.sims_per_eval
        guard_penalty(problem, J, summ)
        return Start(self.z, J, summ, g)


def guard_penalty(problem, J, summary) -> None:
    """A diverged run must score worse than a healthy start (of cost ``J``): where the
    problem's penalty is not above it, raise it (``problem.raise_penalty_above``, a program
    input: nothing recompiles) and add the note to ``problem.notes``.  A no-op for a problem
    without a diverged penalty, and for a start that diverged."""
    raise_above = getattr(problem, "raise_penalty_above", None)
    if raise_above is None or summary is None or summary.get("diverged"):
        return
    note = raise_above(J)
    if note and note not in problem.notes:
        problem.notes.append(note)


@runtime_checkable
class Solver(Protocol):
    """A solver: ``run(problem, tracker, start, index=0)`` minimizes from ``start`` (a
    :class:`Start`), records every iteration in the tracker (:class:`~jadrc.tune.optimize.
    Tracker`: best point, history, simulation count) and returns nothing; ``index`` numbers the
    start of a multi-start run in the history."""

    #: the name recorded for it (``tune.optimizer``'s value where it has one)
    name: str
    #: whether it uses the start's gradient (:meth:`Start.complete` computes it beforehand)
    wants_gradient: bool

    def run(self, problem, tracker, start: Start, index: int = 0) -> None:
        ...


class FirstOrder:
    """An optax first-order method from the start (:func:`~jadrc.tune.optimize.
    run_first_order`): ``optimizer`` an optax ``GradientTransformation`` used as given, or
    ``None`` for ``tune.optimizer`` with its learning rate, schedule and clipping
    (:func:`~jadrc.tune.optimize.make_optimizer`)."""

    wants_gradient = True

    def __init__(self, optimizer=None, name: str | None = None):
        self.optimizer = optimizer
        self.name = name or ("optax" if optimizer is not None else "first_order")

    def run(self, problem, tracker, start: Start, index: int = 0) -> None:
        s = start.complete(problem, tracker, gradient=True)
        run_first_order(problem, tracker, index, s.z, s.cost, s.summary, s.grad,
                        optimizer=self.optimizer)


class _Local:
    """A local quasi-Newton solver from the start point alone: ``min_delta`` overrides
    ``tune.min_delta``; the run function computes the start's value and gradient itself."""

    name = ""
    wants_gradient = False
    _function = None  # run_lbfgs or run_slsqp (jadrc.tune.optimize)

    def __init__(self, min_delta: float | None = None):
        self.min_delta = min_delta

    def run(self, problem, tracker, start: Start, index: int = 0) -> None:
        self._function(problem, tracker, index, np.asarray(start.z), None, None, None,
                       min_delta=self.min_delta)


class LBFGS(_Local):
    """L-BFGS with a zoom line search (:func:`~jadrc.tune.optimize.run_lbfgs`; its jitted step
    computes the start's value and gradient)."""

    name = "lbfgs"
    _function = staticmethod(run_lbfgs)


class SLSQP(_Local):
    """scipy's SLSQP with the ``[tune.robustness]`` constraints as constraints
    (:func:`~jadrc.tune.optimize.run_slsqp`; it evaluates the start's unpenalized value and
    gradient)."""

    name = "slsqp"
    _function = staticmethod(run_slsqp)


class Auto:
    """The default tuner (:func:`~jadrc.tune.search.run_auto`): SLSQP (with
    ``[tune.robustness]``) or L-BFGS from the start, the global stage, the batched polish of
    its best distinct candidates, then the local stage again from the best of another
    basin."""

    name = "auto"
    wants_gradient = False

    def run(self, problem, tracker, start: Start, index: int = 0) -> None:
        s = start.complete(problem, tracker, gradient=False)
        run_auto(problem, tracker, index, np.asarray(s.z), s.cost, s.summary)


#: the solvers ``tune.optimizer`` names (its key's choices)
SOLVER_NAMES = tuple(TUNE_KEYS["optimizer"][0])


def solver_for(optimizer) -> Solver:
    """The solver of ``optimizer``: a name of ``tune.optimizer`` (or a :class:`TuneConfig`, for
    its ``optimizer``), an optax ``GradientTransformation`` (run by :class:`FirstOrder` as
    given) or a :class:`Solver` (returned as is)."""
    if isinstance(optimizer, TuneConfig):
        optimizer = optimizer.optimizer
    if isinstance(optimizer, str):
        if optimizer == "auto":
            return Auto()
        if optimizer == "lbfgs":
            return LBFGS()
        if optimizer == "slsqp":
            return SLSQP()
        if optimizer in ("adam", "sgd", "adabelief"):
            return FirstOrder(name=optimizer)
        raise ValueError(f"optimizer: {optimizer!r} is not a solver; allowed: "
                         f"{', '.join(map(repr, SOLVER_NAMES))}, an optax "
                         f"GradientTransformation or a jadrc.tune.solvers.Solver")
    if _is_transformation(optimizer):
        return FirstOrder(optimizer)
    if isinstance(optimizer, Solver):
        return optimizer
    raise ValueError(f"optimizer: must be one of {', '.join(map(repr, SOLVER_NAMES))}, an optax "
                     f"GradientTransformation (e.g. optax.adam(0.05)) or a "
                     f"jadrc.tune.solvers.Solver, got {type(optimizer).__name__}")


def _is_transformation(x) -> bool:
    """An optax ``GradientTransformation`` (its ``init`` / ``update`` pair)."""
    import optax

    return isinstance(x, optax.GradientTransformation) or (
        callable(getattr(x, "init", None)) and callable(getattr(x, "update", None))
        and not hasattr(x, "run"))
