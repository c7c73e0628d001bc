"""Tuning and sweeping from Python objects (no TOML): the same engine and the same numbers as the
spec path, configs that check themselves with the parser's messages, typed points, and the
solver interface every tuner goes through."""

import dataclasses
import json
import tomllib

import numpy as np
import optax
import pytest

import jadrc
from jadrc.config import parse_spec
from jadrc.signals import PulseTrain, Step, WhiteNoise
from jadrc.tune import CostConfig, LoopConstraintsConfig, PlantBatchConfig, TuneConfig

#: a few candidates and iterations: the test compares the two paths, not the optimum
SMALL = dict(population=6, polish_starts=2, polish_iterations=1, iterations=2)


def _same(a, b):
    """Two results' JSON, timings apart, compared as text (every digit)."""
    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items() if k not in ("seconds", "timings",
                                                                   "wall_s")}
        if isinstance(o, list):
            return [strip(v) for v in o]
        return o

    ja = json.dumps(strip(a.as_json()), sort_keys=True, default=str)
    jb = json.dumps(strip(b.as_json()), sort_keys=True, default=str)
    return ja == jb


DEFAULT_LIKE = """
[plant]
type = "nonlinear37"
[controller]
order = 2
b0 = 1.0
wc = 4.5
wo = 20.0
dt = 0.001
[scenario]
t_final = 1.0
seed = 0
[scenario.reference]
type = "step"
t0 = 0.5
[scenario.disturbance]
type = "pulse"
amplitude = 20.0
period = 4.0
width = 0.05
delay = 0.6
bipolar = true
[scenario.noise]
std = 0.001
[tune]
params = ["wc", "wo"]
mode = "forward"
seed = 0
population = 6
polish_starts = 2
polish_iterations = 1
iterations = 2
[tune.bounds]
wc = [1.0, 20.0]
wo = [5.0, 200.0]
[tune.cost]
effort_weight = 1e-4
diverged_penalty = 10.0
[tune.robustness]
ms = 2.0
[tune.baselines]
hand = { wc = 4.5, wo = 20.0 }
rule_k = [5.0]
rule_grid = 2
random_search = false
nelder_mead = false
cmaes = false
"""


def test_python_call_equals_the_spec_path_to_the_last_bit_on_the_default_case():
    spec = parse_spec(tomllib.loads(DEFAULT_LIKE))
    a = jadrc.tune.autotune(spec)
    plant = jadrc.plants.Nonlinear37()
    ctrl = jadrc.LADRC(order=2, b0=1.0, wc=4.5, wo=20.0, dt=0.001)
    scenario = dict(t_final=1.0, seed=0, reference=Step(t0=0.5, amplitude=1.0),
                    disturbance=PulseTrain(amplitude=20.0, period=4.0, width=0.05, delay=0.6,
                                           bipolar=True),
                    noise=WhiteNoise(std=0.001))
    b = jadrc.tune.autotune(
        plant, ctrl, params={"wc": (1.0, 20.0), "wo": (5.0, 200.0)}, scenarios=scenario,
        cost=CostConfig(effort_weight=1e-4, diverged_penalty=10.0),
        robustness={"ms": 2.0}, mode="forward", seed=0,
        baselines=dict(hand={"wc": 4.5, "wo": 20.0}, rule_k=[5.0], rule_grid=2,
                       random_search=False, nelder_mead=False,
                       cmaes=False), **SMALL)
    assert b.final.cost == a.final.cost and b.final.params == a.final.params
    assert set(a.baselines) == set(b.baselines) and "hand_tuned" in b.baselines
    assert _same(a, b)
    assert b.solver == a.solver == "auto"


PROCESS = """
[plant]
type = "process"
K = 1.0
tau = [4.0, 1.0]
dead_time = 0.6
[controller]
order = 1
b0 = 0.25
wc = 0.5
wo = 2.5
dt = 0.1
input_delay = 0.6
u_min = -5.0
u_max = 5.0
[[scenario]]
name = "setpoint"
t_final = 15.0
[scenario.reference]
type = "step"
[[scenario]]
name = "load"
weight = 2.0
t_final = 15.0
[scenario.disturbance]
type = "step"
amplitude = 0.5
[tune]
params = ["wc", "wo", "b0"]
population = 6
polish_starts = 2
polish_iterations = 1
iterations = 2
[tune.cost]
tracking = "iae"
[tune.robustness]
ms = 1.6
"""


def test_python_call_equals_the_spec_path_on_a_process_model():
    spec = parse_spec(tomllib.loads(PROCESS))
    a = jadrc.tune.autotune(spec, baselines=False)
    plant = jadrc.plants.ProcessPlant(K=1.0, tau=[4.0, 1.0], dead_time=0.6, dt=0.1)
    ctrl = jadrc.LADRC(order=1, b0=0.25, wc=0.5, wo=2.5, dt=0.1, input_delay=0.6,
                       u_min=-5.0, u_max=5.0)
    scenarios = [dict(name="setpoint", t_final=15.0, reference=Step()),
                 dict(name="load", weight=2.0, t_final=15.0, disturbance=Step(amplitude=0.5))]
    b = jadrc.tune.autotune(plant, ctrl, params=["wc", "wo", "b0"], scenarios=scenarios,
                            cost={"tracking": "iae"}, robustness=LoopConstraintsConfig(ms=1.6),
                            baselines=False, **SMALL)
    assert _same(a, b)
    assert set(b.final["scenarios"]) == {"setpoint", "load"}
    # the default box: a decade either side of the controller's values
    assert b.problem.cfg.bounds["b0"] == pytest.approx((0.025, 2.5))


def test_points_are_typed_and_give_their_controller():
    spec = parse_spec(tomllib.loads(DEFAULT_LIKE))
    res = jadrc.tune.autotune(spec, baselines=False)
    p = res.final
    assert isinstance(p, jadrc.tune.Point) and isinstance(p, dict)
    assert p.params == p["params"] and p.cost == p["cost"]
    assert set(p.summary) >= {"tracking", "noise", "diverged_runs"}
    assert "params" not in p.summary and "robustness" not in p.summary
    assert p.robustness["stable"] is True and p.constraints["ms"]["met"]
    assert float(res.controller(res.initial).wo) == pytest.approx(20.0)
    with pytest.raises(ValueError, match="not one of this result's"):
        res.controller(jadrc.tune.Point(params={"wc": 1.0, "wo": 5.0}, cost=0.0))
    assert set(res.points) >= {"final", "initial"}
    # the records of every evaluated point are named tuples
    from jadrc.tune.optimize import Evaluated

    assert res.evaluated and all(isinstance(e, Evaluated) for e in res.evaluated)
    assert {e.method for e in res.evaluated} >= {"search", "polish"}
    assert all(np.isfinite(e.cost) and set(e.params) == {"wc", "wo"} for e in res.evaluated)


def test_an_optax_transformation_is_an_optimizer():
    spec = parse_spec(tomllib.loads(DEFAULT_LIKE))
    named = jadrc.tune.autotune(spec, dataclasses.replace(spec.tune, optimizer="adam"),
                                baselines=False)
    # the named optimizer's chain (clipping, then Adam at the learning rate), passed as an object
    tx = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(spec.tune.learning_rate))
    given = jadrc.tune.autotune(spec, dataclasses.replace(spec.tune, optimizer="adam"),
                                optimizer=tx, baselines=False)
    assert given.solver == "optax" and named.solver == "adam"
    assert [h["cost"] for h in given.history] == [h["cost"] for h in named.history]
    assert given.final.params == named.final.params


def test_configs_check_themselves_with_the_parsers_messages():
    from jadrc.config import SpecError

    def parser_message(tune_lines):
        text = DEFAULT_LIKE.split("[tune]")[0] + "[tune]\nparams = [\"wc\"]\n" + tune_lines
        with pytest.raises(SpecError) as e:
            parse_spec(tomllib.loads(text))
        return str(e.value)

    cases = [
        (lambda: TuneConfig(params=["wc"], iterations=0), "iterations = 0\n"),
        (lambda: TuneConfig(params=["wc"], optimizer="bfgs"), "optimizer = \"bfgs\"\n"),
        (lambda: LoopConstraintsConfig(ms=160.0), "[tune.robustness]\nms = 160.0\n"),
        (lambda: LoopConstraintsConfig(phase_margin=95.0),
         "[tune.robustness]\nphase_margin = 95.0\n"),
        (lambda: CostConfig(tracking="ise2"), "[tune.cost]\ntracking = \"ise2\"\n"),
        (lambda: PlantBatchConfig(alpha=1.5), "[tune.robust]\nalpha = 1.5\n"),
        (lambda: TuneConfig(params=["wc"], bounds={"wc": (5.0, 1.0)}),
         "[tune.bounds]\nwc = [5.0, 1.0]\n"),
        (lambda: TuneConfig(params=["wc"], bounds={"wo": (1.0, 5.0)}),
         "[tune.bounds]\nwo = [1.0, 5.0]\n"),
    ]
    for build, lines in cases:
        with pytest.raises(SpecError) as e:
            build()
        assert str(e.value) == parser_message(lines), lines
    # a tuned value read back (exp of its log coordinate) is a valid start on its bound
    c = TuneConfig(params=["b0"], bounds={"b0": (5.0, 100.0)}, init={"b0": 4.999999999999999})
    assert c.init["b0"] == 5.0
    with pytest.raises(SpecError, match="is outside tune.bounds.b0"):
        TuneConfig(params=["b0"], bounds={"b0": (5.0, 100.0)}, init={"b0": 4.99})
    # a hand-built config is complete once resolved against its controller (the default box)
    spec = parse_spec(tomllib.loads(DEFAULT_LIKE))
    problem = jadrc.tune.Problem(spec, TuneConfig(params=["wc"]))
    assert problem.cfg.bounds["wc"] == pytest.approx((0.45, 45.0))
    assert problem.cfg.init["wc"] == pytest.approx(4.5)
    with pytest.raises(SpecError, match="tune.params: 'kp' is not a scalar controller leaf"):
        jadrc.tune.Problem(spec, TuneConfig(params=["kp"]))


def test_python_call_errors_name_the_argument():
    from jadrc.config import SpecError

    plant = jadrc.plants.Nonlinear37()
    ctrl = jadrc.LADRC(order=2, b0=1.0, wc=4.5, wo=20.0, dt=0.001)
    sc = dict(t_final=1.0, reference=Step())
    with pytest.raises(SpecError, match="params: required"):
        jadrc.tune.autotune(plant, ctrl, scenarios=sc)
    with pytest.raises(SpecError, match="scenarios: required"):
        jadrc.tune.autotune(plant, ctrl, params=["wc"])
    with pytest.raises(SpecError, match=r"scenarios\.reference: must be a jadrc.signals"):
        jadrc.tune.autotune(plant, ctrl, params=["wc"], scenarios=dict(reference="step"))
    with pytest.raises(SpecError, match=r"scenarios\.t_fnal: unknown key"):
        jadrc.tune.autotune(plant, ctrl, params=["wc"], scenarios=dict(t_fnal=1.0))
    with pytest.raises(SpecError, match="tune.iteratons: unknown key"):
        jadrc.tune.autotune(plant, ctrl, params=["wc"], scenarios=sc, iteratons=3)
    with pytest.raises(SpecError, match=r"scenarios\[1\]\.name: 'a' is already"):
        jadrc.tune.autotune(plant, ctrl, params=["wc"],
                            scenarios=[dict(sc, name="a"), dict(sc, name="a")])
    with pytest.raises(SpecError, match="plant: must be a jadrc.plants.AbstractPlant"):
        jadrc.tune.autotune("nonlinear37", ctrl, params=["wc"], scenarios=sc)
    with pytest.raises(SpecError, match="tune.optimizer: must be one of 'auto', 'adam'"):
        jadrc.tune.autotune(plant, ctrl, params=["wc"], scenarios=sc, optimizer="newton")
    spec = parse_spec(tomllib.loads(DEFAULT_LIKE))
    with pytest.raises(TypeError, match="params build a problem from Python objects"):
        jadrc.tune.autotune(spec, params=["wc"])


def test_every_tuner_goes_through_the_solver_interface():
    from jadrc.apps.gyro.tune import RateProblem, load_rate_spec
    from jadrc.tune.solvers import (
        LBFGS,
        SLSQP,
        Auto,
        FirstOrder,
        Solver,
        Start,
        TuneProblem,
        solver_for,
    )

    spec = parse_spec(tomllib.loads(DEFAULT_LIKE))
    assert isinstance(jadrc.tune.Problem(spec), TuneProblem)
    assert isinstance(RateProblem(load_rate_spec("tuning/mems_rate.toml")), TuneProblem)
    for name, cls in (("auto", Auto), ("lbfgs", LBFGS), ("slsqp", SLSQP), ("sgd", FirstOrder)):
        s = solver_for(name)
        assert type(s) is cls and isinstance(s, Solver)
    assert isinstance(solver_for(optax.sgd(0.1)), FirstOrder)
    custom = LBFGS(min_delta=1e-6)
    assert solver_for(custom) is custom
    with pytest.raises(ValueError, match="GradientTransformation"):
        solver_for(3)

    # Start.complete computes what is missing once, counted
    class Count:
        sims = 0

    problem = jadrc.tune.Problem(spec)
    st = Start(problem.z0).complete(problem, Count, gradient=False)
    assert st.grad is None and np.isfinite(st.cost) and Count.sims == problem.sims_per_eval
    st2 = st.complete(problem, Count, gradient=True)
    assert st2.grad.shape == (2,) and st2.cost == pytest.approx(st.cost, rel=1e-6)
    assert Count.sims == 2 * problem.sims_per_eval
    assert st2.complete(problem, Count, gradient=True) is st2


def test_sweep_from_python_objects_equals_the_spec_sweep():
    text = DEFAULT_LIKE.split("[tune]")[0] + """
[sweep]
[sweep.grid]
"controller.wo" = { values = [10.0, 40.0] }
"controller.wc" = { log = [2.0, 8.0, 2] }
"""
    spec = parse_spec(tomllib.loads(text))
    a = jadrc.sweep.run_sweep(spec)
    plant = jadrc.plants.Nonlinear37()
    ctrl = jadrc.LADRC(order=2, b0=1.0, wc=4.5, wo=20.0, dt=0.001)
    sc = dict(t_final=1.0, seed=0, reference=Step(t0=0.5),
              disturbance=PulseTrain(amplitude=20.0, period=4.0, width=0.05, delay=0.6,
                                     bipolar=True),
              noise={"std": 0.001})
    b = jadrc.sweep.run(plant, ctrl, scenario=sc,
                        grid={"controller.wo": np.array([10.0, 40.0]),
                              "controller.wc": {"log": [2.0, 8.0, 2]}})
    assert b.size == 4
    for k in a.params:
        np.testing.assert_array_equal(a.params[k], b.params[k])
    for k in a.metrics:
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k])
    np.testing.assert_array_equal(a.diverged, b.diverged)


def test_sweep_config_checks_itself_with_the_parsers_messages():
    from jadrc.config import SpecError
    from jadrc.sweep import SweepConfig

    base = DEFAULT_LIKE.split("[tune]")[0] + '[sweep]\n[sweep.grid]\n"controller.wo" = ' \
        '{ values = [10.0, 40.0] }\n'
    for kw, line in ((dict(cvar_alpha=1.5), "cvar_alpha = 1.5\n"),
                     (dict(samples=0), "samples = 0\n"),
                     (dict(rank_by="rms"), 'rank_by = "rms"\n'),
                     (dict(settle_by=2.0), "settle_by = 2.0\n")):
        with pytest.raises(SpecError) as built:
            SweepConfig(**kw)
        with pytest.raises(SpecError) as parsed:
            parse_spec(tomllib.loads(base.replace("[sweep]\n", "[sweep]\n" + line)))
        assert str(built.value) == str(parsed.value), line
    assert SweepConfig(samples=3, seed=1).samples == 3
