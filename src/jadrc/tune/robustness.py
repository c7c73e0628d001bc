"""Loop-robustness constraints of ``[tune.robustness]`` inside the tuning objective.

Each constraint becomes a relative violation ``g`` (``g <= 0``: met): ``Ms / ms - 1`` for an
upper bound, ``1 - GM / gain_margin`` for a lower one, worst case over the plant batch (each
plant linearized at the equilibrium of the scenario's final reference, of every scenario of a
``[[scenario]]`` list; LTI plants exactly, a dead time as ``z^-d``; a DDC over a MIMO plant
by :func:`jadrc.analysis.mimo.worst_case`: the larger of the scaled multivariable peak (the same
in any output units) and each loop's,
the smallest loop margin).  An unstable loop
violates every constraint by ``1 + (spectral radius of its closed-loop poles - 1)``, which still
points the way back to stability.

The values come from the exact float64 analysis on the host
(:func:`jadrc.analysis.loop_from_polynomials`) whatever the JAX default; their derivatives are
central differences of that host function in the tuner's (log) coordinates.  The
:class:`~jadrc.tune.Problem` adds the penalty and its gradient to the compiled simulation's
value and gradient on the host, so that no compiled program holds a host callback (JAX's
persistent compilation cache keeps them; L-BFGS's jitted step calls back into both).  The
exact max over the frequency grid is differentiable wherever its peak is unique, which is where
a finite difference of it is right.

**Why an exact penalty.**  The objective gains ``rho * sum(max(0, g) + max(0, g)^2)``: with
``rho`` above the largest improvement of the cost a violation can buy, the minimizers of the
penalized cost are the constrained minimizers (exact penalty), and it works unchanged with both
optimizers (L-BFGS's line search, Adam's projected steps).  Enforcement does not rest on ``rho``:
the tracker keeps the best point that meets every constraint (within ``tolerance``); where none
does, the least-violating one, and the run says which constraint it could not meet.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from .config import ROBUSTNESS_NAMES

__all__ = ["RobustnessConstraints"]

#: the measure of :func:`jadrc.analysis.loop_quantities` each constraint reads, and its key there
_MEASURE = {"ms": ("Ms", "Ms"), "mt": ("Mt", "Mt"), "noise_gain": ("noise", "noise"),
            "gain_margin": ("margins", "gain_margin"),
            "phase_margin": ("margins", "phase_margin"),
            "delay_margin": ("margins", "delay_margin")}


class RobustnessConstraints:
    """The constraints of a :class:`~jadrc.tune.Problem` (``g(z)``, differentiable)."""

    #: the violation of a point whose loop cannot be analysed at all
    UNUSABLE = 1e3

    def __init__(self, problem):
        from ..analysis.linear import plant_polynomials, to_float64
        from ..analysis.robustness import linearize
        from ..control.ddc import DDC
        from ..control.schedule import Scheduled
        from .result import operating_point

        rc = problem.cfg.robustness
        self.active = rc.active
        self.names = list(self.active)
        self.tolerance = rc.tolerance
        self.rho = rc.penalty if rc.penalty is not None else 10.0 * problem.penalty
        self.problem = problem
        self.dt = problem.spec.controller.dt
        spec = problem.spec
        # every scenario's operating point (a nonlinear plant linearizes differently at each,
        # a schedule is frozen at each)
        r_ops = sorted({operating_point(spec, sc.sim_kwargs) for sc in spec.scenarios}
                       or {operating_point(spec)})
        self.sched = isinstance(spec.controller, Scheduled)
        base = spec.controller.base if self.sched else spec.controller
        self.mimo = isinstance(base, DDC)
        #: ``(r_op, loop data)``: the plant's polynomials (SISO) or its linearization and
        #: elements (MIMO) at each operating point, once per distinct loop
        self.plants = []
        for i in range(problem.S):
            plant = jax.tree.map(lambda a, i=i: a[i] if isinstance(a, jax.Array) and a.ndim
                                 else a, problem.plants)
            for r_op in r_ops:
                try:
                    lti, _, _ = linearize(plant, r_op)
                    if self.mimo:  # the sampled MIMO loop (jadrc.analysis.mimo)
                        from ..analysis.mimo import plant_elements

                        data = (lti, plant_elements(lti, self.dt))
                    else:
                        data = plant_polynomials(lti, self.dt)
                except (ValueError, AttributeError, TypeError) as e:
                    raise ValueError(f"tune.robustness: the loop of plant {i} of the batch "
                                     f"cannot be analysed ({e})") from None
                if not self.sched and any(self._same(data, q) for _, q in self.plants):
                    continue  # an LTI plant: the same loop at every r (a schedule is not)
                self.plants.append((r_op, data))
        self.h = 1e-5  # central-difference step in the tuner's log coordinates
        self._memo = {}  # point -> violations (see violations)
        self._grids = [{} for _ in self.plants]  # each plant's response on recent grids
        with jax.enable_x64(True):  # the spec's controller in float64, converted once
            self._ctrl64 = to_float64(spec.controller)

    def _same(self, a, b) -> bool:
        """Two entries' plant data describe the same loop: the same linear plant (MIMO) or
        the same polynomials (SISO)."""
        if self.mimo:
            return a[0] is b[0]
        return all(np.array_equal(x, y) for x, y in zip(a, b))

    # -- host side (float64)
    def measures(self, z) -> list[dict]:
        """Per plant of the batch: ``{name: value}`` of every constraint's quantity, and
        ``stable`` / ``radius`` (the largest closed-loop pole modulus or real part).  Only the
        constraints' own quantities are computed (an Ms bound needs neither the margins nor
        ``|T|``), each plant's response is kept for the last few frequency grids
        (:func:`jadrc.analysis.linear.loop_quantities`; host time per point: the documentation's
        Benchmarks page)."""
        from .._params import set_params
        from ..analysis.linear import controller_polynomials, frequency_scale, loop_quantities

        theta = self.problem.sign * np.exp(np.asarray(z, dtype=np.float64))
        want = {_MEASURE[n][0] for n in self.names}
        with jax.enable_x64(True):  # float64 leaves: a float32 theta would spoil the differences
            ctrl = set_params(self._ctrl64, self.problem.names, list(theta))

            def loop_of(c):  # what the analysis reads of a controller
                return c if self.mimo else (controller_polynomials(c)[0], frequency_scale(c))

            if self.sched:  # the schedule frozen at each operating point
                frozen = {r: loop_of(ctrl.at(np.asarray(r))) for r, _ in self.plants}
            else:
                fixed = loop_of(ctrl)
        at = frozen.__getitem__ if self.sched else (lambda r: fixed)
        if self.mimo:
            from ..analysis.mimo import ddc_loop_analysis, worst_case

            return [worst_case(ddc_loop_analysis(at(r_op), lti, want=want, elements=elems))
                    for r_op, (lti, elems) in self.plants]
        out = []
        for (r_op, (npl, dpl)), grids in zip(self.plants, self._grids):
            (nc, dc), (wc, wo) = at(r_op)
            m = loop_quantities(nc, dc, npl, dpl, self.dt, wc=wc, wo=wo, want=want,
                                cache=grids)
            poles = np.asarray(m["poles"])
            radius = float(np.max(np.abs(poles))) if self.dt is not None else float(
                np.max(poles.real))
            out.append({**{n: float(m[_MEASURE[n][1]]) for n in self.names},
                        "stable": m["stable"], "radius": radius})
        return out

    def violations(self, z) -> np.ndarray:
        """``g`` per constraint, worst case over the batch (``<= 0``: met).  A point whose
        loop cannot be analysed (a line-search trial far outside the bounds: ``exp(z)``
        overflows, the polynomials are not finite) violates every constraint by
        :attr:`UNUSABLE`, more than any unstable loop that can still be analysed.  Memoized per
        point: the penalty of a simulated point and SLSQP's constraint ask for the same ones."""
        z = np.asarray(z, dtype=np.float64)
        k = z.tobytes()
        g = self._memo.get(k)  # (a baseline thread may clear the memo meanwhile)
        if g is None:
            g = self._violations(z)
            if len(self._memo) >= 256:
                self._memo.clear()
            self._memo[k] = g
        return g.copy()

    def _violations(self, z) -> np.ndarray:
        bad = np.full(len(self.names), self.UNUSABLE)
        if not np.all(np.isfinite(z)) or np.any(np.abs(z) > 700.0):
            return bad
        g = np.full(len(self.names), -np.inf)
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                measures = self.measures(z)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError, OverflowError):
            return bad
        for m in measures:
            for i, n in enumerate(self.names):
                bound = self.active[n]
                if not m["stable"]:
                    excess = m["radius"] - (1.0 if self.dt is not None else 0.0)
                    v = 1.0 + max(excess, 0.0)
                else:
                    q = m[n]
                    if ROBUSTNESS_NAMES[n] == "max":
                        v = q / bound - 1.0
                    else:  # a margin that does not exist (no crossover) is infinite: met
                        v = -1.0 if not math.isfinite(q) else 1.0 - q / bound
                g[i] = max(g[i], v if math.isfinite(v) or v < 0 else self.UNUSABLE)
        return np.minimum(g, self.UNUSABLE)

    def jacobian(self, z) -> np.ndarray:
        """``dg/dz`` (constraints x parameters) by central differences of :meth:`violations`
        (step :attr:`h` in the tuner's log coordinates; a non-finite entry is 0)."""
        z = np.asarray(z, dtype=np.float64)
        J = np.zeros((len(self.names), z.size))
        for j in range(z.size):
            e = np.zeros(z.size)
            e[j] = self.h
            J[:, j] = (self.violations(z + e) - self.violations(z - e)) / (2 * self.h)
        return np.where(np.isfinite(J), J, 0.0)

    # -- in the objective
    def penalty(self, z, *, grad: bool = False):
        """``(rho * sum(max(0, g) + max(0, g)^2), g, d/dz or None)`` at ``z`` (float64).  The
        gradient needs the Jacobian (2 analyses per parameter) only where a constraint is
        violated; elsewhere the penalty is flat zero."""
        g = self.violations(z)
        v = np.maximum(g, 0.0)
        pen = self.rho * float(np.sum(v + v**2))
        if not grad:
            return pen, g, None
        d = np.zeros(np.size(z))
        if np.any(g > 0):
            d = self.rho * (((1.0 + 2.0 * v) * (g > 0)) @ self.jacobian(z))
        return pen, g, d

    def report(self, z) -> dict:
        """``{name: {bound, value (worst case), met}}`` at ``z`` (host, exact)."""
        ms = self.measures(z)
        g = self.violations(z)
        out = {}
        for i, n in enumerate(self.names):
            vals = [m[n] for m in ms]
            worst = max(vals) if ROBUSTNESS_NAMES[n] == "max" else min(vals)
            out[n] = {"bound": self.active[n], "sense": ROBUSTNESS_NAMES[n],
                      "value": float(worst) if math.isfinite(worst) else None,
                      "stable": all(m["stable"] for m in ms),
                      "met": bool(g[i] <= self.tolerance)}
        return out
