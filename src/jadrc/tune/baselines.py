"""Baselines on the tuner's own objective, plant batch and noise keys: the initial point, the
hand tuning (when the spec names it), the rule of thumb ``wo = k wc`` with the best ``wc`` on a
grid for each ``k``, random search and Nelder-Mead (scipy) with the gradient run's simulation
count."""

from __future__ import annotations

import math

import jax
import numpy as np

from .objective import Problem, summarize_aux
from .result import entry

__all__ = ["run_baselines"]


def run_baselines(problem: Problem, rng, *, n_evals, evaluated):
    """Every baseline of ``problem.cfg.baselines`` on the same objective (see module)."""
    cfg = problem.cfg
    bl = cfg.baselines
    spe = problem.sims_per_eval
    out = {}
    J0, s0 = problem.value(problem.project(problem.z0))
    out["initial"] = entry(problem, problem.project(problem.z0), J0, s0, sims=spe)
    if bl.hand:
        z = problem.z_of(bl.hand)  # hand values are taken as given (not projected)
        J, s = problem.value(z)
        out["hand_tuned"] = entry(problem, z, J, s, sims=spe)
        evaluated.append(("hand", problem.params(z), J, s["tracking"], s["noise"]))
    if "wc" in problem.names and "wo" in problem.names and bl.rule_k:
        iwc, iwo = problem.names.index("wc"), problem.names.index("wo")
        for k in bl.rule_k:
            wcs = np.linspace(problem.lo[iwc], problem.hi[iwc], bl.rule_grid)
            Z = np.tile(problem.project(problem.z0), (bl.rule_grid, 1))
            Z[:, iwc] = wcs
            Z[:, iwo] = wcs + math.log(k)
            Js, aux = problem.value_batch(Z)
            i = int(np.argmin(Js))
            s = summarize_aux(jax.tree.map(lambda a, i=i: a[i], aux))
            name = f"rule_wo_{k:g}wc"
            out[name] = entry(problem, Z[i], float(Js[i]), s, sims=spe * bl.rule_grid)
            for j in range(len(Z)):
                evaluated.append(("rule", problem.params(Z[j]), float(Js[j]),
                                  float(np.mean(aux["tracking"][j])),
                                  float(np.mean(aux["noise"][j]))))
    if bl.random_search:
        Z = np.stack([problem.project(rng.uniform(problem.lo, problem.hi))
                      for _ in range(n_evals)])
        Js, aux = problem.value_batch(Z)
        i = int(np.argmin(Js))
        s = summarize_aux(jax.tree.map(lambda a, i=i: a[i], aux))
        out["random_search"] = entry(problem, Z[i], float(Js[i]), s, sims=spe * n_evals)
        for j in range(len(Z)):
            evaluated.append(("random", problem.params(Z[j]), float(Js[j]),
                              float(np.mean(aux["tracking"][j])), float(np.mean(aux["noise"][j]))))
    if bl.nelder_mead:
        from scipy.optimize import minimize  # a core dependency: never skipped

        count = [0]

        def f(z):
            count[0] += 1
            return problem.value(problem.project(z))[0]

        r = minimize(f, problem.project(problem.z0), method="Nelder-Mead",
                     options={"maxfev": n_evals, "xatol": 1e-6, "fatol": 1e-9})
        z = problem.project(r.x)
        J, s = problem.value(z)
        out["nelder_mead"] = entry(problem, z, J, s, sims=spe * count[0])
        evaluated.append(("nelder_mead", problem.params(z), J, s["tracking"], s["noise"]))
    return out
