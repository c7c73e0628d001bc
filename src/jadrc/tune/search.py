"""The default tuner's batched stages: a global search over the tuner's log box, then a batched
quasi-Newton polish of its best distinct candidates.

The engine's cost per simulation falls steeply with batch size, so both stages ask for many
points at once:

* :class:`GlobalSearch` evaluates a space-filling population (shifted Halton points in the log
  box, the start among them) as one batched program, optionally followed by a few generations
  of CMA-ES (the ``cmaes`` package's ask/tell interface, each generation one batch).  With
  ``[tune.robustness]`` the exact float64 host analysis runs only where the ranking needs it:
  candidates are visited in order of their simulated cost and analysed until enough feasible,
  distinct ones are found, so that feasible candidates rank first without analysing the whole
  population.
* :class:`BatchedPolish` steps the K best distinct candidates at once: one batched
  value-and-gradient program per iteration, a BFGS direction and a backtracking (Armijo) step
  per row, projected onto the bounds and ratio constraints.

Each stage has the solver interface ``run(problem, tracker, start)`` and records what it
evaluates in the :class:`~jadrc.tune.optimize.Tracker` (its simulations counted there).
:func:`jadrc.tune.solvers.solver_for` picks the solver of ``tune.optimizer``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .optimize import Evaluated, run_lbfgs, run_slsqp

__all__ = ["GlobalSearch", "BatchedPolish", "Candidate", "run_auto", "halton"]


@dataclass
class Candidate:
    """One evaluated point of a stage: log-coordinates ``z``, penalized cost ``J`` (with the
    ``[tune.robustness]`` penalty once analysed), its summary, and whether it was analysed."""

    z: np.ndarray
    J: float
    summary: dict
    analysed: bool
    start: bool = False  # the tuner's start point (or what the polish made of it)


_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79,
           83, 89, 97, 101, 103, 107, 109, 113, 127, 131, 137, 139, 149, 151, 157, 163, 167, 173)


def halton(n: int, d: int, seed: int = 0) -> np.ndarray:
    """``n`` points of the ``d``-dimensional Halton sequence (radical inverses of 1..n in the
    first ``d`` primes) in ``[0, 1)^d``, shifted modulo 1 by one uniform random vector
    (Cranley-Patterson rotation, seeded): a space-filling design whose every projection onto one
    coordinate is stratified.  (scipy.stats.qmc's Sobol would do as well, but importing
    scipy.stats costs about 2 s of every run.)"""
    if d > len(_PRIMES):
        raise ValueError(f"halton: at most {len(_PRIMES)} dimensions, got {d}")
    out = np.zeros((n, d))
    idx = np.arange(1, n + 1)
    for j, b in enumerate(_PRIMES[:d]):
        k, f, v = idx.copy(), 1.0, np.zeros(n)
        while np.any(k > 0):
            f /= b
            v += f * (k % b)
            k //= b
        out[:, j] = v
    shift = np.random.default_rng(seed).uniform(size=d)
    return (out + shift) % 1.0


def _rows(aux, i):
    return {k: (v[i] if np.ndim(v) else v) for k, v in aux.items()}


def _distinct(z, chosen, span, min_dist):
    """``z`` at least ``min_dist`` (a fraction of the box, max-norm) from every chosen point."""
    return all(np.max(np.abs(z - c) / span) >= min_dist for c in chosen)


class GlobalSearch:
    """The global stage (see the module): ``run(problem, tracker, start)`` returns the best
    ``keep`` distinct :class:`Candidate` s, feasible first."""

    name = "search"

    def __init__(self, population: int, generations: int = 0, keep: int = 4,
                 min_distance: float = 0.05, seed: int = 0):
        self.population, self.generations, self.keep = population, generations, keep
        self.min_distance, self.seed = min_distance, seed
        self.info = {}

    def initial_population(self, problem, start):
        """The start and ``population - 1`` points of a randomly shifted Halton sequence in
        the log box (:func:`halton`), projected onto the ratio constraints."""
        d = len(problem.names)
        u = halton(self.population - 1, d, self.seed)
        Z = problem.lo + u * (problem.hi - problem.lo)
        return np.stack([problem.project(start)] + [problem.project(z) for z in Z])

    def _evaluate(self, problem, tracker, Z):
        """Simulated cost and summaries of the rows of ``Z`` (one batch, no host analysis)."""
        J, aux = problem.value_batch_unpenalized(Z)
        tracker.sims += problem.sims_per_eval * len(Z)
        from .objective import summarize_aux

        return [Candidate(Z[i], float(J[i]), summarize_aux(_rows(aux, i)), False)
                for i in range(len(Z))]

    def _analyse(self, problem, c: Candidate):
        """Add the exact ``[tune.robustness]`` penalty (host, float64) to ``c``."""
        if c.analysed:
            return c
        if problem.robustness is not None:
            pen, viol, _ = problem.robustness.penalty(np.asarray(c.z, np.float64))
            c.J = c.J + pen
            c.summary = dict(c.summary, violation=float(max(0.0, float(np.max(viol)))))
        c.analysed = True
        return c

    def _select(self, problem, tracker, cands):
        """The best ``keep`` distinct candidates (analysed lazily, in order of simulated cost):
        the start (the first candidate) where it is finite, then the best feasible ones, and
        with ``[tune.robustness]`` up to half of them the best by penalized cost, which may
        violate a constraint a little: a low-cost point next to a binding bound is a better
        start for the constrained local stage than a feasible point far away."""
        span = np.maximum(problem.hi - problem.lo, 1e-12)
        order = sorted(range(len(cands)), key=lambda i: cands[i].J)
        rc = problem.robustness
        feasible, others = [], []
        n_analysed = 0
        for i in order:
            c = cands[i]
            if not np.isfinite(c.J):
                continue
            was = c.analysed
            self._analyse(problem, c)
            n_analysed += not was
            tracker.offer(c.J, c.z, c.summary)
            ok = rc is None or c.summary.get("violation", 0.0) <= rc.tolerance
            if ok and _distinct(c.z, [f.z for f in feasible], span, self.min_distance):
                feasible.append(c)
                if len(feasible) >= self.keep:
                    break
            elif not ok:
                others.append(c)
        start = cands[0]
        start.start = True
        chosen = [start] if np.isfinite(start.J) else []
        if chosen and not start.analysed:
            self._analyse(problem, start)
            n_analysed += 1
        n_pen = self.keep // 2 if rc is not None else 0
        by_pen = sorted(others, key=lambda c: c.J)  # J holds the penalty once analysed
        # in this order, skipping points too close to one already chosen: the best feasible
        # (leaving room for n_pen by penalized cost), those, the other feasible ones, and the
        # least violating
        picks = (feasible[: self.keep - len(chosen) - min(n_pen, len(by_pen))] + by_pen
                 + feasible
                 + sorted(others, key=lambda c: (c.summary.get("violation", 0.0), c.J)))
        for c in picks:
            if len(chosen) >= self.keep:
                break
            if _distinct(c.z, [f.z for f in chosen], span, self.min_distance):
                chosen.append(c)
        chosen.sort(key=lambda c: tracker._rank(c.J, c.summary))  # feasible first
        return chosen, len(feasible), n_analysed

    def run(self, problem, tracker, start):
        Z = self.initial_population(problem, start)
        cands = self._evaluate(problem, tracker, Z)
        best_by_gen = []
        chosen, n_feasible, n_analysed = self._select(problem, tracker, cands)
        tracker.record_stage(self.name, 0, chosen[0].z, chosen[0].J, chosen[0].summary)
        best_by_gen.append(chosen[0].J)
        if self.generations:
            chosen, n_feasible, more = self._cma(problem, tracker, cands, chosen, best_by_gen)
            n_analysed += more
        self.info = {"population": self.population, "generations": self.generations,
                     "evaluated": len(cands), "analysed": n_analysed,
                     "feasible_kept": n_feasible, "best_cost": float(chosen[0].J),
                     "best_by_generation": best_by_gen,
                     "kept": [problem.params(c.z) for c in chosen]}
        for c in cands:
            tracker.evaluated.append(Evaluated("search", problem.params(c.z), c.J,
                                      c.summary["tracking"], c.summary["noise"]))
        return chosen

    def _cma(self, problem, tracker, cands, chosen, best_by_gen):
        """CMA-ES generations from the best candidate (each generation one batch; every member
        analysed, its penalized cost told)."""
        from cmaes import CMA

        span = problem.hi - problem.lo
        lam = max(4, self.population // 4)
        es = CMA(mean=np.asarray(chosen[0].z, float), sigma=float(0.15 * np.max(span)),
                 bounds=np.stack([problem.lo, problem.hi], 1), population_size=lam,
                 seed=self.seed)
        n_analysed = 0
        for g in range(self.generations):
            X = np.stack([es.ask() for _ in range(es.population_size)])
            Z = np.stack([problem.project(x) for x in X])
            new = self._evaluate(problem, tracker, Z)
            for c in new:
                self._analyse(problem, c)
                n_analysed += 1
                tracker.offer(c.J, c.z, c.summary)
            es.tell([(x, c.J if np.isfinite(c.J) else 1e30) for x, c in zip(X, new)])
            cands.extend(new)
            chosen, n_feasible, more = self._select(problem, tracker, cands)
            n_analysed += more
            tracker.record_stage(self.name, g + 1, chosen[0].z, chosen[0].J, chosen[0].summary)
            best_by_gen.append(chosen[0].J)
        return chosen, n_feasible, n_analysed


class BatchedPolish:
    """BFGS with projected backtracking steps from every start at once (see the module):
    ``run(problem, tracker, starts)`` with ``starts`` a list of :class:`Candidate` returns them
    polished.  ``batched=False`` evaluates the rows one at a time through the problem's
    single-point program (the same algorithm: the unbatched reference)."""

    name = "polish"

    def __init__(self, iterations: int = 15, min_delta: float = 1e-4, batched: bool = True,
                 step: float = 0.3):
        self.iterations, self.min_delta, self.batched, self.step = (iterations, min_delta,
                                                                    batched, step)
        self.info = {}

    def _vg(self, problem, Z):
        if self.batched:
            return problem.value_and_grad_batch(Z)
        rows = [problem.value_and_grad(z) for z in Z]
        return (np.array([r[0] for r in rows]), [r[1] for r in rows],
                np.stack([r[2] for r in rows]))

    def run(self, problem, tracker, starts):
        K = len(starts)
        Z = np.stack([np.asarray(c.z, float) for c in starts])
        n = Z.shape[1]
        J, summ, G = self._vg(problem, Z)
        tracker.sims += problem.sims_per_eval * K
        G = np.where(np.isfinite(G), G, 0.0)
        H = np.stack([np.eye(n)] * K)
        # first step: SLSQP's rule, a move of `step` in log coordinates along the gradient
        alpha = np.ones(K)
        scale = np.array([self.step / max(np.linalg.norm(g), 1e-300) for g in G])
        H = H * scale[:, None, None]
        active = np.ones(K, bool)
        stall = np.zeros(K, int)
        best0 = J.copy()
        for r in range(K):
            tracker.offer(float(J[r]), Z[r].copy(), summ[r])
        tracker.record_stage(self.name, 0, Z[int(np.argmin(J))], float(np.min(J)),
                             summ[int(np.argmin(J))])
        it = 0
        for it in range(1, self.iterations + 1):
            if not active.any():
                break
            D = -np.einsum("kij,kj->ki", H, G)
            Zt = np.stack([problem.project(Z[r] + alpha[r] * D[r]) for r in range(K)])
            Jt, st, Gt = self._vg(problem, Zt)
            tracker.sims += problem.sims_per_eval * K
            Gt = np.where(np.isfinite(Gt), Gt, 0.0)
            for r in range(K):
                if not active[r]:
                    continue
                tracker.offer(float(Jt[r]), Zt[r].copy(), st[r])
                s = Zt[r] - Z[r]
                decrease = J[r] - Jt[r]
                ok = np.isfinite(Jt[r]) and st[r]["diverged"] <= summ[r]["diverged"] and \
                    decrease >= 1e-4 * max(-(G[r] @ s), 0.0) and decrease > 0
                if ok:
                    y = Gt[r] - G[r]
                    sy = float(s @ y)
                    if sy > 1e-12 * max(float(np.linalg.norm(s) * np.linalg.norm(y)), 1e-300):
                        rho = 1.0 / sy
                        I = np.eye(n)
                        H[r] = (I - rho * np.outer(s, y)) @ H[r] @ (I - rho * np.outer(y, s)) \
                            + rho * np.outer(s, s)
                    small = decrease < self.min_delta * abs(J[r])
                    Z[r], J[r], summ[r], G[r] = Zt[r], Jt[r], st[r], Gt[r]
                    alpha[r] = min(1.0, alpha[r] * 2.0)
                    stall[r] = stall[r] + 1 if small else 0
                else:  # backtrack along the same direction
                    alpha[r] *= 0.25
                if stall[r] >= 2 or alpha[r] < 1e-3 or np.linalg.norm(s) < 1e-9:
                    active[r] = False
            b = int(np.argmin(J))
            tracker.record_stage(self.name, it, Z[b], float(J[b]), summ[b])
        self.info = {"starts": K, "iterations": it, "start_costs": best0.tolist(),
                     "final_costs": J.tolist()}
        for r in range(K):
            tracker.evaluated.append(Evaluated("polish", problem.params(Z[r]), float(J[r]),
                                      summ[r]["tracking"], summ[r]["noise"]))
        return [Candidate(Z[r].copy(), float(J[r]), summ[r], True, starts[r].start)
                for r in range(K)]


#: the local stage's stopping tolerance, as a fraction of ``tune.min_delta``: it starts next
#: to the optimum (polished), where a quasi-Newton step gains digits cheaply
LOCAL_MIN_DELTA = 1.0
#: polished points closer than this in every log coordinate (1 %) are one start of the local
#: stage
SAME_BASIN = 0.01


def run_auto(problem, tr, si, z, J, summ, g=None):
    """The default tuner (``tune.optimizer = "auto"``) from the start ``z``:

    1. the local stage from the start itself (SLSQP with the ``[tune.robustness]`` constraints
       as constraints where any is set, L-BFGS where none is; ``tune.iterations``): a
       gradient run costs tens of evaluations at any number of parameters, and the start is
       where the engineer's knowledge is, so the answer is never worse than the gradient
       run's from it;
    2. the global stage (:class:`GlobalSearch`, :func:`~jadrc.tune.config.population_size`
       candidates and ``tune.generations`` CMA-ES generations), the locally refined start its
       first candidate;
    3. the batched polish of its ``tune.polish_starts`` best distinct candidates
       (:class:`BatchedPolish`, ``tune.polish_iterations``);
    4. the local stage again from the best polished point outside the refined start's basin
       (farther than :data:`SAME_BASIN`).

    Each stage's numbers land in ``tr.stages`` (``start``, ``search``, ``polish``,
    ``local``)."""
    import time

    from .config import population_size

    cfg = problem.cfg
    local = run_slsqp if problem.robustness is not None else run_lbfgs
    name = "slsqp" if problem.robustness is not None else "lbfgs"

    def local_stage(key, z, J, summ):
        t, s = time.perf_counter(), tr.sims
        tr.stage = name
        try:
            with tr.scope() as best:
                if cfg.iterations:
                    local(problem, tr, si, np.asarray(z, float), J, summ, None,
                          min_delta=LOCAL_MIN_DELTA * cfg.min_delta)
        finally:
            tr.stage = None
            tr.stages[key] = {"method": name, "start": problem.params(z),
                              "start_cost": float(J) if J is not None else None,
                              "simulations": tr.sims - s, "seconds": time.perf_counter() - t}
        out = best[0]
        if out is not None:
            tr.stages[key]["final_cost"] = float(out[0])
        return out

    refined = local_stage("start", z, J, summ)
    z_start = np.asarray(problem.project(z if refined is None else refined[1]), float)
    t0, s0 = time.perf_counter(), tr.sims
    search = GlobalSearch(population_size(cfg), cfg.generations, keep=cfg.polish_starts,
                          seed=cfg.seed)
    with tr.exclusive():  # the batched stages use every core
        chosen = search.run(problem, tr, z_start)
    tr.stages["search"] = dict(search.info, simulations=tr.sims - s0,
                               seconds=time.perf_counter() - t0)
    t1, s1 = time.perf_counter(), tr.sims
    if cfg.polish_iterations:
        polish = BatchedPolish(cfg.polish_iterations, cfg.min_delta)
        with tr.exclusive():
            chosen = polish.run(problem, tr, chosen)
        tr.stages["polish"] = dict(polish.info, simulations=tr.sims - s1,
                                   seconds=time.perf_counter() - t1)
    # the best polished point of another basin than the refined start's: a candidate of the
    # global stage is polished only a few iterations, so it would rarely beat a local minimum
    # yet, however deep its own basin
    others = [c for c in sorted(chosen, key=lambda c: tr._rank(c.J, c.summary))
              if np.isfinite(c.J) and np.max(np.abs(np.asarray(c.z) - z_start)) > SAME_BASIN]
    if others:
        local_stage("local", others[0].z, others[0].J, others[0].summary)
