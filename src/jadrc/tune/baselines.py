"""Baselines on the tuner's own objective, plant batch and noise keys: the initial point, the
hand tuning (when the spec names it), the rule of thumb ``wo = k wc`` with the best ``wc`` on a
grid for each ``k``, random search, Nelder-Mead (scipy) and CMA-ES (the ``cmaes`` package)
with the gradient run's simulation count.

**While the gradient run runs** (:class:`Ahead`).  The gradient run is sequential: one core
computes it while the other (this machine has two) waits.  XLA releases Python's lock while a
program runs, so a second thread computes the baselines meanwhile:

* the initial point, the hand tuning and the rules do not depend on the gradient run: they are
  computed there whole;
* random search and Nelder-Mead get the gradient run's simulation count, known only when it
  ends; the thread gives both a head start.  Random search's points are drawn from a copy of
  the tuner's generator as the baselines will find it, and its full blocks up to the count so
  far (a lower bound of the final one) are simulated and kept by their bytes.  Nelder-Mead
  runs with no evaluation cap until the gradient run ends, keeping every point's value: the
  real run (the cap now known) takes the same path up to its cap and finds its points there.

The thread starts no simulation while the tuner runs a batched stage (:meth:`Ahead.paused`):
those programs use every core (sharing them slowed the default main job's global stage and
polish 2-3x).

Nothing changes in the numbers: every kept value is the one the same compiled program gives the
same input, and a point or block not kept (a rescue drew from the generator, the head start was
cut short) is simulated as before.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import threading

import jax
import numpy as np

from .objective import Problem, summarize_aux
from .optimize import Evaluated
from .result import entry

__all__ = ["run_baselines", "Ahead"]


class _Stopped(Exception):
    """The head start ends (the gradient run ended, or Ctrl-C)."""


def _row_summary(aux, i):
    """The summary of row ``i`` of a batch's aux."""
    return summarize_aux(jax.tree.map(lambda a: a[i], aux))


def _batch_evaluated(problem, method, Z, Js, aux):
    """The :class:`Evaluated` records of a batch ``Z`` with costs ``Js`` and aux ``aux``."""
    return [Evaluated(method, problem.params(Z[j]), float(Js[j]),
                      float(np.mean(aux["tracking"][j])), float(np.mean(aux["noise"][j])))
            for j in range(len(Z))]


def fixed_baselines(problem: Problem, check=None):
    """``(out, evaluated)``: the baselines that do not depend on the gradient run (initial, hand,
    rules), and their evaluated points.  ``check()``, called before each simulation after the
    first, may wait (the tuner's batched stage runs) or raise :class:`_Stopped` (Ctrl-C)."""
    bl = problem.cfg.baselines
    spe = problem.sims_per_eval
    out, evaluated = {}, []
    check = check or (lambda: None)

    J0, s0 = problem.value(problem.project(problem.z0))
    out["initial"] = entry(problem, problem.project(problem.z0), J0, s0, sims=spe)
    if bl.hand:
        check()
        z = problem.z_of(bl.hand)  # hand values are taken as given (not projected)
        J, s = problem.value(z)
        out["hand_tuned"] = entry(problem, z, J, s, sims=spe)
        evaluated.append(Evaluated("hand", problem.params(z), J, s["tracking"], s["noise"]))
    if "wc" in problem.names and "wo" in problem.names and bl.rule_k:
        iwc, iwo = problem.names.index("wc"), problem.names.index("wo")
        for k in bl.rule_k:
            check()
            wcs = np.linspace(problem.lo[iwc], problem.hi[iwc], bl.rule_grid)
            Z = np.tile(problem.project(problem.z0), (bl.rule_grid, 1))
            Z[:, iwc] = wcs
            Z[:, iwo] = wcs + math.log(k)
            Js, aux = problem.value_batch(Z)
            i = int(np.argmin(Js))
            out[f"rule_wo_{k:g}wc"] = entry(problem, Z[i], float(Js[i]), _row_summary(aux, i),
                                            sims=spe * bl.rule_grid)
            evaluated.extend(_batch_evaluated(problem, "rule", Z, Js, aux))
    return out, evaluated


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform
        return os.cpu_count() or 1


def _random_points(problem, rng, n):
    return np.stack([problem.project(rng.uniform(problem.lo, problem.hi)) for _ in range(n)])


def _nelder_mead(problem, f, n_evals):
    from scipy.optimize import minimize  # a core dependency: never skipped

    return minimize(f, problem.project(problem.z0), method="Nelder-Mead",
                    options={"maxfev": n_evals, "xatol": 1e-6, "fatol": 1e-9})


def _cmaes(problem, n_evals):
    """``(entry, evaluated)``: CMA-ES (the ``cmaes`` package's ask/tell) in the tuner's log
    coordinates, started at the start point with a step of a quarter of the box's widest side,
    with the gradient run's evaluation count (at least one generation).  Each generation is
    one batch (``value_batch``, the same penalized objective random search ranks by), its
    members projected onto the bounds and the ratio constraints; every simulation is counted.
    Its generator is seeded from ``tune.seed`` alone (the other baselines' draws are
    untouched)."""
    from cmaes import CMA

    lo, hi = np.asarray(problem.lo, float), np.asarray(problem.hi, float)
    z0 = np.clip(np.asarray(problem.project(problem.z0), float), lo, hi)
    seed = int(np.random.default_rng([int(problem.cfg.seed), 0xC3A5]).integers(2**31 - 1))
    es = CMA(mean=z0, sigma=float(0.25 * np.max(hi - lo)), bounds=np.stack([lo, hi], axis=1),
             seed=seed)
    pop, done, best, evaluated = es.population_size, 0, None, []
    while done + pop <= max(n_evals, pop):
        X = [es.ask() for _ in range(pop)]
        Z = np.stack([problem.project(x) for x in X])
        Js, aux = problem.value_batch(Z)
        es.tell([(x, float(J)) for x, J in zip(X, Js)])
        done += pop
        i = int(np.argmin(Js))
        if best is None or float(Js[i]) < best[0]:
            best = (float(Js[i]), Z[i], _row_summary(aux, i))
        evaluated.extend(_batch_evaluated(problem, "cmaes", Z, Js, aux))
        if es.should_stop():
            break
    J, z, s = best
    return entry(problem, z, J, s, sims=problem.sims_per_eval * done), evaluated


class Ahead:
    """The baselines computed in a second thread while the gradient run runs (see the module).
    ``count()`` is the gradient run's evaluation count so far; ``rng`` the tuner's generator
    as the baselines will use it (copied here); ``also(problem)`` runs after the fixed
    baselines, before the head start (e.g. compiling what the outputs will run)."""

    def __init__(self, problem: Problem, rng, count, also=None):
        self.problem, self.count, self.also = problem, count, also
        self.rng = copy.deepcopy(rng)
        self.done = threading.Event()  # the gradient run ended: no more head start
        self.abort = threading.Event()  # Ctrl-C: stop everything
        self.go = threading.Event()  # cleared while the tuner runs a batched stage
        self.go.set()
        self.fixed = None  # (out, evaluated) of fixed_baselines
        self.blocks = {}  # random search's full blocks: bytes -> (J, aux)
        self.points = {}  # Nelder-Mead's points: bytes -> (J, summary)
        self.error = None
        from ..io.xla_cache import serialize_compiles

        serialize_compiles()  # the thread compiles beside the tuner (see the function)
        self.thread = threading.Thread(target=self._run, name="jadrc-baselines", daemon=True)
        self.thread.start()

    def _run(self):
        try:
            self.fixed = fixed_baselines(self.problem, self._check_fixed)
            if self.also is not None and not self.abort.is_set():
                self.also(self.problem)
            bl = self.problem.cfg.baselines
            if _cores() < 2:  # no idle core: a head start would slow the gradient run
                return
            if bl.random_search:
                self._random_blocks()
            if bl.nelder_mead and not self.done.is_set():
                def f(z):
                    if bl.random_search:
                        self._random_blocks()  # the blocks the count has reached since
                    if not self._wait():
                        raise _Stopped
                    return self._value(self.problem.project(z))[0]

                _nelder_mead(self.problem, f, 10**9)
        except _Stopped:
            pass
        except BaseException as e:  # re-raised by join
            self.error = e

    @contextlib.contextmanager
    def paused(self):
        """While in this block the thread starts no simulation (the tuner's batched stages)."""
        self.go.clear()
        try:
            yield
        finally:
            self.go.set()

    def _wait(self):
        """Wait while paused; False once the gradient run ended or on Ctrl-C."""
        while not self.go.wait(0.05):
            if self.abort.is_set():
                break
        return not (self.done.is_set() or self.abort.is_set())

    def _check_fixed(self):
        """Between the fixed baselines: wait while paused (they run whole, unless Ctrl-C)."""
        while not self.go.wait(0.05):
            if self.abort.is_set() or self.done.is_set():
                break
        if self.abort.is_set():
            raise _Stopped

    def _random_blocks(self):
        """Simulate random search's full blocks below the count so far."""
        p, B = self.problem, self.problem.block
        while self._wait():
            have = len(self.blocks) * B
            if have + B > max(1, self.count()):
                return
            p.value_batch(_random_points(p, self.rng, B), memo=self.blocks)

    def _value(self, z):
        """``problem.value(z)``, kept (Nelder-Mead's points)."""
        k = np.asarray(z).tobytes()
        if k not in self.points:
            self.points[k] = self.problem.value(z)
        return self.points[k]

    def join(self, abort=False):
        """Wait for the thread (the fixed baselines finish unless ``abort``)."""
        (self.abort if abort else self.done).set()
        self.thread.join()
        if self.error is not None:
            raise self.error


def run_baselines(problem: Problem, rng, *, n_evals, evaluated, ahead: Ahead | None = None):
    """Every baseline of ``problem.cfg.baselines`` on the same objective (see module), with
    what ``ahead`` (an :class:`Ahead`, joined here) computed already."""
    cfg = problem.cfg
    bl = cfg.baselines
    spe = problem.sims_per_eval
    if ahead is not None:
        ahead.join()
    out, ev = ahead.fixed if ahead is not None else fixed_baselines(problem)
    evaluated.extend(ev)
    if bl.random_search:
        Z = _random_points(problem, rng, n_evals)
        Js, aux = problem.value_batch(Z, memo=None if ahead is None else ahead.blocks)
        i = int(np.argmin(Js))
        out["random_search"] = entry(problem, Z[i], float(Js[i]), _row_summary(aux, i),
                                     sims=spe * n_evals)
        evaluated.extend(_batch_evaluated(problem, "random", Z, Js, aux))
    if bl.nelder_mead:
        count = [0]
        value = problem.value if ahead is None else ahead._value

        def f(z):
            count[0] += 1
            return value(problem.project(z))[0]

        r = _nelder_mead(problem, f, n_evals)
        z = problem.project(r.x)
        J, s = value(z)
        out["nelder_mead"] = entry(problem, z, J, s, sims=spe * count[0])
        evaluated.append(Evaluated("nelder_mead", problem.params(z), J, s["tracking"], s["noise"]))
    if bl.cmaes:
        out["cmaes"], ev = _cmaes(problem, n_evals)
        evaluated.extend(ev)
    return out
