"""The default tuner's batched stages (jadrc.tune.search): the global stage finds a known
optimum, the batched polish equals its unbatched reference, the final point is the best any
stage or baseline evaluated, and a parameter on its bound is named."""

import math

import numpy as np
import pytest

from jadrc.config.spec import parse_spec
from jadrc.io.progress import Progress
from jadrc.tune import Problem, autotune
from jadrc.tune.optimize import Tracker
from jadrc.tune.search import BatchedPolish, Candidate, GlobalSearch

B, LAM = 2.0, 0.04  # plant b/s; J(wc) = 1/(2 wc) + LAM wc/(2 B^2) -> wc* = B / sqrt(LAM) = 10


def _spec(**tune):
    t = {"params": ["wc"], "bounds": {"wc": [1.0, 100.0]},
         "cost": {"tracking": "ise", "effort_weight": LAM, "noise_weight": 0.0},
         "baselines": {"random_search": False, "nelder_mead": False,
                       "cmaes": False}}
    t.update(tune)
    return parse_spec({
        "plant": {"type": "lti", "num": [B], "den": [1.0, 0.0]},
        "controller": {"order": 1, "b0": B, "wc": 1.5, "wo": 50.0, "continuous": True},
        "scenario": {"t_final": 1.5, "dt": 5e-4, "reference": {"type": "step", "t0": 0.0}},
        "tune": t})


def _tracker(p):
    return Tracker(p, Progress("test", False), 10, False)


def test_global_stage_alone_lands_near_the_known_optimum():
    """Population only (no polish, no local stage): the best Sobol candidate of 32 in a box of
    two decades lies within one grid step (log 100 / 32 ~ 15 %) of wc* = 10, far from the
    start 1.5; with the polish and L-BFGS it lands on it."""
    p = Problem(_spec(population=32, polish_iterations=0))
    tr = _tracker(p)
    chosen = GlobalSearch(32, keep=3, seed=0).run(p, tr, p.z0)
    assert len(chosen) == 3
    assert tr.sims == 32 * p.sims_per_eval
    wc = math.exp(chosen[0].z[0])
    assert wc == pytest.approx(B / math.sqrt(LAM), rel=0.15)
    assert chosen[0].J <= min(c.J for c in chosen)
    span = p.hi - p.lo
    for i in range(3):  # distinct: at least 5 % of the box apart
        for j in range(i):
            assert abs(chosen[i].z[0] - chosen[j].z[0]) / span[0] >= 0.05
    res = autotune(_spec(population=16, polish_starts=2, iterations=20), baselines=False)
    assert res.final["params"]["wc"] == pytest.approx(10.0, rel=5e-3)
    # L-BFGS from the start first; a second local stage only from another basin's point
    assert {"start", "search", "polish"} <= set(res.stages) <= {"start", "search", "polish",
                                                               "local"}
    assert res.stages["start"]["method"] == "lbfgs"
    assert res.stages.get("local", {"method": "lbfgs"})["method"] == "lbfgs"
    assert res.stages["start"]["final_cost"] <= res.stages["start"]["start_cost"]
    assert res.stages["search"]["simulations"] == 16 * p.sims_per_eval
    stages = {h.get("stage") for h in res.history}
    assert {"search", "polish", "lbfgs"} <= stages
    # every simulation counted, whichever stage spent it
    counted = sum(s["simulations"] for s in res.stages.values()) + p.sims_per_eval
    assert res.simulations == counted


def test_batched_polish_of_one_start_equals_the_unbatched_path():
    """K = 1: the batched program gives the same trajectory as the single-point program."""
    p = Problem(_spec())
    z = p.project(np.log([2.0]))
    J, s = p.value(z)
    runs = []
    for batched in (True, False):
        tr = _tracker(p)
        out = BatchedPolish(iterations=6, batched=batched).run(
            p, tr, [Candidate(z.copy(), J, s, True)])
        runs.append((out[0].z, out[0].J, [h["cost"] for h in tr.history], tr.sims))
    (za, Ja, ha, na), (zb, Jb, hb, nb) = runs
    np.testing.assert_allclose(za, zb, rtol=1e-12)
    assert Ja == pytest.approx(Jb, rel=1e-12)
    np.testing.assert_allclose(ha, hb, rtol=1e-12)
    assert na == nb
    assert Ja < J  # it moved downhill from wc = 2 toward wc* = 10


def test_polish_improves_every_start_and_keeps_them_apart():
    p = Problem(_spec())
    starts = [Candidate(p.project(np.log([w])), *p.value(p.project(np.log([w]))), True)
              for w in (1.5, 40.0)]
    tr = _tracker(p)
    out = BatchedPolish(iterations=8).run(p, tr, starts)
    for a, b in zip(starts, out):
        assert b.J < a.J
    # both rows in every batch: at most 1 + 8 batches of two
    assert tr.sims <= p.sims_per_eval * 2 * 9 and tr.sims % (2 * p.sims_per_eval) == 0


def test_parameter_on_its_bound_is_named_and_a_better_baseline_is_adopted():
    """A box whose upper wc bound (4) lies below wc* = 10: the answer sits on it and says so."""
    spec = _spec(population=8, polish_starts=1, polish_iterations=2, iterations=3,
                 bounds={"wc": [1.0, 4.0]})
    res = autotune(spec, baselines=False)
    assert res.final["on_bound"] == {"wc": "upper"}
    assert res.final["params"]["wc"] == pytest.approx(4.0, rel=1e-6)
    assert "adopted_from" not in res.final
    # an optimizer that cannot move (one Adam iteration: the start) loses to the hand tuning,
    # which becomes the final point, saying so
    spec = _spec(optimizer="adam", iterations=1, baselines={
        "hand": {"wc": 10.0}, "random_search": False, "nelder_mead": False,
        "cmaes": False})
    res = autotune(spec)
    assert res.final["adopted_from"] == "hand_tuned"
    assert res.final["params"] == res.baselines["hand_tuned"]["params"]
    assert res.final["cost"] == res.baselines["hand_tuned"]["cost"] < res.initial["cost"]
    assert res.final["on_bound"] == {}


def test_cma_generations_are_batches_counted_like_every_simulation():
    """CMA-ES (cmaes' ask/tell) after the population: each generation one batch of
    population / 4 candidates, every simulation counted, the best never worse."""
    p = Problem(_spec(population=16, generations=3, polish_iterations=0))
    tr = _tracker(p)
    search = GlobalSearch(16, generations=3, keep=2, seed=1)
    chosen = search.run(p, tr, p.z0)
    assert tr.sims == (16 + 3 * 4) * p.sims_per_eval
    assert search.info["evaluated"] == 16 + 3 * 4
    best = search.info["best_by_generation"]
    assert len(best) == 4 and all(b <= a for a, b in zip(best, best[1:]))
    # within 1 % of the cost at wc* = 10 (the objective is flat there: wc within about 12 %)
    assert chosen[0].J <= 1.01 * p.value(np.log([10.0]))[0]
    assert math.exp(chosen[0].z[0]) == pytest.approx(10.0, rel=0.15)
