"""The CMA-ES baseline: the tuner's objective, budget and simulation count, each generation one
batch, reproducible from tune.seed, off with ``cmaes = false``."""

import tomllib

import numpy as np
import pytest

from jadrc.config.spec import default_spec_text, parse_spec
from jadrc.tune import Problem
from jadrc.tune.baselines import run_baselines


def _problem(**baselines):
    data = tomllib.loads(default_spec_text())
    data["scenario"]["t_final"] = 2.0
    data["tune"]["cost"]["noise_keys"] = 1
    data["tune"].pop("robustness", None)
    data["tune"]["baselines"] = {"rule_k": [], "random_search": False, "nelder_mead": False,
                                 **baselines}
    return Problem(parse_spec(data))


def test_cmaes_counts_every_simulation_and_is_reproducible():
    p = _problem()
    evaluated = []
    out = run_baselines(p, np.random.default_rng(0), n_evals=30, evaluated=evaluated)
    c = out["cmaes"]
    cm = [e for e in evaluated if e.method == "cmaes"]
    from cmaes import CMA

    pop = CMA(mean=np.zeros(2), sigma=1.0).population_size  # the package's default for n = 2
    assert len(cm) % pop == 0 and pop <= len(cm) <= 30       # whole generations in the budget
    assert c["simulations"] == p.sims_per_eval * len(cm)
    # the reported point is the best it evaluated, on the objective the others are ranked by
    assert c["cost"] == pytest.approx(min(e.cost for e in cm), rel=1e-12)
    assert c["cost"] < out["initial"]["cost"]
    J, _ = p.value(p.z_of(c["params"]))
    assert J == pytest.approx(c["cost"], rel=1e-9)
    assert all(p.lo[i] - 1e-12 <= np.log(e.params[n]) <= p.hi[i] + 1e-12
               for e in cm for i, n in enumerate(p.names))       # inside the box
    again = run_baselines(p, np.random.default_rng(7), n_evals=30, evaluated=[])
    assert again["cmaes"] == c               # tune.seed alone seeds it, not the tuner's draws


def test_cmaes_runs_at_least_one_generation_and_can_be_turned_off():
    p = _problem()
    out = run_baselines(p, np.random.default_rng(0), n_evals=1, evaluated=[])
    assert out["cmaes"]["simulations"] >= p.sims_per_eval * 2
    off = _problem(cmaes=False)
    assert "cmaes" not in run_baselines(off, np.random.default_rng(0), n_evals=30, evaluated=[])
