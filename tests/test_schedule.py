"""Gain-scheduled LADRC and DDC (jadrc.control.schedule): the interpolation's values and
gradients, the frozen schedule against the fixed controller, the spec table, the constraints at
every operating point, and the export's refusal."""

import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc._params import set_params
from jadrc.analysis.linear import loop_analysis
from jadrc.config.spec import SpecError, parse_spec
from jadrc.control.schedule import Scheduled
from jadrc.plants import ProcessPlant
from jadrc.signals import Steps

ROOT = Path(__file__).resolve().parents[1]
KNOTS = [0.0, 1.0, 3.0]
WC = [2.0, 4.0, 1.0]
B0 = [-4.0, -2.0, -8.0]


def _siso(variable="reference", tau=0.0):
    base = jadrc.LADRC(2, b0=-4.0, wc=2.0, wo=12.0, dt=0.01)
    return Scheduled(base, KNOTS, {"wc": WC, "b0": B0}, variable=variable, tau=tau)


def test_values_are_log_linear_between_the_knots_and_held_beyond():
    with jax.enable_x64(True):
        c = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64) if isinstance(a, jax.Array)
                         else a, _siso())
        for s, wc, b0 in ((0.0, 2.0, -4.0), (1.0, 4.0, -2.0), (3.0, 1.0, -8.0),
                          (0.5, np.sqrt(8.0), -np.sqrt(8.0)),  # geometric means
                          (2.0, 2.0, -4.0), (-5.0, 2.0, -4.0), (7.0, 1.0, -8.0)):
            v = c.values(s)
            assert float(v["wc"]) == pytest.approx(wc, rel=1e-12)
            assert float(v["b0"]) == pytest.approx(b0, rel=1e-12)
        # d wc(s) / d wc_knot: at s = 0.25, wc = wc1^0.75 wc2^0.25
        g = jax.grad(lambda t: set_params(c, ["wc.2"], [t]).values(0.25)["wc"])(4.0)
        assert float(g) == pytest.approx(0.25 * 2.0 ** 0.75 * 4.0 ** -0.75, rel=1e-12)
        # the unscheduled wo is the base's, frozen controllers are plain LADRCs
        frozen = c.at(0.5)
        assert isinstance(frozen, jadrc.LADRC) and float(frozen.wo) == 12.0


def test_frozen_at_each_knot_is_the_fixed_controller():
    plant = ProcessPlant(K=-2.0, tau=[1.0, 0.5])
    c = _siso()
    for k, s in enumerate(KNOTS):
        fixed = jadrc.LADRC(2, b0=B0[k], wc=WC[k], wo=12.0, dt=0.01)
        # the knot's values to the float32 rounding of exp(log(value))
        np.testing.assert_allclose([float(c.at(s).wc), float(c.at(s).b0)], [WC[k], B0[k]],
                                   rtol=3e-7)
        a, b = loop_analysis(c.at(s), plant), loop_analysis(fixed, plant)
        assert a.Ms == pytest.approx(b.Ms, rel=1e-6)
        assert a.phase_margin == pytest.approx(b.phase_margin, rel=1e-6)
        np.testing.assert_allclose(np.sort_complex(a.poles), np.sort_complex(b.poles), rtol=1e-6)
        # and in closed loop: a constant reference at the knot schedules that controller (a
        # load step at 0.5 s for it to reject)
        ref = Steps(times=[0.0], values=[s], initial=s)
        load = Steps(times=[0.5], values=[1.0])
        r1 = jadrc.simulate(plant, c, t_final=2.0, reference=ref, disturbance=load)
        r2 = jadrc.simulate(plant, fixed, t_final=2.0, reference=ref, disturbance=load)
        np.testing.assert_allclose(np.asarray(r1.u), np.asarray(r2.u), rtol=1e-5, atol=1e-6)
        assert np.abs(np.asarray(r2.u)).max() > 0.1  # a loop that does something


def test_simulated_gradient_and_vmap_of_the_knot_values():
    plant = ProcessPlant(K=-2.0, tau=[1.0, 0.5])
    ref = Steps(times=[0.2, 2.0], values=[1.0, 2.5])
    with jax.enable_x64(True):
        c = _siso(variable="output", tau=0.1)

        def cost(v):
            return jadrc.simulate(plant, set_params(c, ["wc.2", "b0.3"], [v[0], v[1]]),
                                  t_final=4.0, reference=ref, save="metrics").metrics.iae[0]

        v = jnp.array([4.0, -8.0])
        g = jax.grad(cost)(v)
        h = 1e-6
        fd = [(cost(v.at[i].add(h)) - cost(v.at[i].add(-h))) / (2 * h) for i in range(2)]
        np.testing.assert_allclose(np.asarray(g), np.asarray(fd), rtol=1e-5)
        assert abs(float(g[0])) > 1e-4  # the middle knot matters on this path
        V = jnp.array([[3.0, -6.0], [4.0, -8.0], [5.0, -9.0]])
        batched = jax.jit(jax.vmap(cost))(V)
        np.testing.assert_allclose(np.asarray(batched), [float(cost(x)) for x in V], rtol=1e-12)
    # a schedule on the output moves with it: not the reference-scheduled run
    r_out = jadrc.simulate(plant, _siso("output"), t_final=4.0, reference=ref, save="metrics")
    r_ref = jadrc.simulate(plant, _siso("reference"), t_final=4.0, reference=ref, save="metrics")
    assert float(r_out.metrics.iae[0]) != float(r_ref.metrics.iae[0])


def _spec(schedule, controller=None):
    return {"plant": {"type": "lti", "num": [-2.0], "den": [0.5, 1.5, 1.0]},
            "controller": {"order": 2, "b0": -4.0, "wc": 2.0, "wo": 12.0, "dt": 0.01,
                           **(controller or {}), "schedule": schedule},
            "scenario": {"t_final": 1.0}}


def test_spec_table_and_its_errors():
    s = parse_spec(_spec({"knots": KNOTS, "wc": WC, "b0": B0, "variable": "output",
                          "tau": 0.5}))
    assert isinstance(s.controller, Scheduled) and s.controller.variable == "output"
    assert s.controller.scheduled == ("wc", "b0") and float(s.controller.tau) == 0.5
    for bad, msg in (({"knots": [0.0, 0.0, 1.0], "wc": WC}, "strictly increasing"),
                     ({"knots": KNOTS, "wc": [1.0, 2.0]}, r"shape \(3,\)"),
                     ({"knots": KNOTS, "b0": [1.0, -1.0, 1.0]}, "one sign per loop"),
                     ({"knots": KNOTS, "wc": [1.0, 0.0, 1.0]}, "nonzero"),
                     ({"knots": KNOTS}, "at least one of wc, wo, b0"),
                     ({"wc": WC}, "knots: required"),
                     ({"knots": KNOTS, "wc": WC, "r_tau": 1.0}, "unknown key"),
                     ({"knots": KNOTS, "wc": WC, "variable": "error"}, "one of")):
        with pytest.raises(SpecError, match=msg):
            parse_spec(_spec(bad))
    with pytest.raises(SpecError, match="prefilter"):
        parse_spec(_spec({"knots": KNOTS, "wc": WC}, {"r_tau": 0.5}))
    raw = tomllib.loads((ROOT / "tuning" / "cstr_scheduled.toml").read_text())
    s = parse_spec(raw)
    assert s.controller.knots.shape == (2, 3) and len(s.tune.params) == 12
    raw["controller"]["schedule"]["knots"] = [0.55, 0.65, 0.78]  # one row for two loops
    with pytest.raises(SpecError, match="knots: must be a list of lists of numbers"):
        parse_spec(raw)
    with pytest.raises(ValueError, match="one row of knots per loop"):
        Scheduled(s.controller.base, [0.55, 0.65, 0.78], {"wc": [1.0, 1.0, 1.0]})


def test_constraints_freeze_the_schedule_at_every_operating_point():
    from jadrc.analysis.mimo import ddc_loop_analysis, worst_case
    from jadrc.analysis.robustness import linearize
    from jadrc.tune import Problem

    raw = tomllib.loads((ROOT / "tuning" / "cstr_scheduled.toml").read_text())
    sch = raw["controller"]["schedule"]
    sch["wc"] = [[0.5, 1.0, 2.0], [0.6, 1.0, 1.5]]  # a schedule that is not flat
    p = Problem(parse_spec(raw))
    rc = p.robustness
    assert [tuple(round(v, 6) for v in r) for r, _ in rc.plants] == [
        (0.55, 300.0), (0.7, 310.0), (0.78, 314.0)]
    z = p.z0
    got = [m["ms"] for m in rc.measures(z)]
    with jax.enable_x64(True):
        ctrl = p.controller(np.exp(z))
        for (r_op, _), ms in zip(rc.plants, got):
            lti = linearize(p.spec.plant, r_op)[0]
            want = worst_case(ddc_loop_analysis(ctrl.at(np.asarray(r_op)), lti))["ms"]
            assert ms == pytest.approx(want, rel=1e-9)
    assert len(set(np.round(got, 6))) == 3  # three operating points, three loops
    # the report says it is the frozen view at the first scenario's operating point
    from jadrc.analysis.robustness import robustness_report

    rep = robustness_report(ctrl, p.spec.plant, rc.plants[0][0])
    assert rep["available"] and rep["scheduled"] and rep["linearized"]


def test_export_describes_the_schedule_and_a_frozen_point():
    from jadrc.export.model import describe

    d = describe(_siso())  # replayed in tests/test_export_multi.py
    assert d["type"] == "scheduled" and d["schedule"]["loops"][0]["knots"] == pytest.approx(
        np.asarray(_siso().knots).tolist())
    assert describe(_siso().at(1.0))["type"] == "ladrc"  # one frozen point, deliberately
