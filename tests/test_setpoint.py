"""The 2-DOF setpoint path (LADRC ``r_tau``): the feedback loop stays the same to the last digits
(S, T, C S, the load response) while the setpoint response changes; the reference path's
transfer function equals the prefilter's step; gradients; refusals."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.signal import lfilter

import jadrc
from jadrc.analysis.linear import controller_polynomials, loop_analysis
from jadrc.control import _linear
from jadrc.control.forms import prefilter_step
from jadrc.plants import LTIPlant
from jadrc.signals import Step

DT = 0.01
PLANT = LTIPlant.from_tf([2.0], [0.5, 1.5, 1.0])


def _pair(order, tau, **kw):
    base = dict(order=order, b0=4.0, wc=3.0, wo=15.0, dt=DT, **kw)
    return jadrc.LADRC(**base), jadrc.LADRC(**base, r_tau=tau)


@pytest.mark.parametrize("order,tau", [(1, 0.1), (2, 0.25), (3, 0.6)])
def test_the_loop_is_unchanged_and_the_setpoint_response_is_not(order, tau):
    plain, shaped = _pair(order, tau)
    (nc0, dc0), (nf0, df0) = controller_polynomials(plain)
    (nc1, dc1), (nf1, df1) = controller_polynomials(shaped)
    np.testing.assert_array_equal(nc0, nc1)  # the feedback path C: the same numbers
    np.testing.assert_array_equal(dc0, dc1)
    a0, a1 = loop_analysis(plain, PLANT), loop_analysis(shaped, PLANT)
    L0, L1 = np.asarray(a0.L), np.asarray(a1.L)
    np.testing.assert_allclose(L1, L0, rtol=1e-12, atol=0)
    S0, S1 = 1 / (1 + L0), 1 / (1 + L1)
    np.testing.assert_allclose(np.abs(S1), np.abs(S0), rtol=1e-12)
    np.testing.assert_allclose(np.abs(L1 * S1), np.abs(L0 * S0), rtol=1e-12)  # T
    for k in ("Ms", "Mt", "noise_to_control", "gain_margin", "phase_margin"):
        assert getattr(a1, k) == pytest.approx(getattr(a0, k), rel=1e-12), k
    # the reference path does change: F has the prefilter's poles
    assert len(df1) == len(df0) + order
    kw = dict(t_final=4.0, reference=Step(t0=0.5))
    r0, r1 = jadrc.simulate(PLANT, plain, **kw), jadrc.simulate(PLANT, shaped, **kw)
    assert float(np.max(np.abs(np.asarray(r1.y) - np.asarray(r0.y)))) > 0.05
    # a load step at a constant reference: the prefilter rests, the responses are the same
    from jadrc.signals import Step as D

    kw = dict(t_final=4.0, disturbance=D(t0=0.5, amplitude=0.3))
    l0, l1 = jadrc.simulate(PLANT, plain, **kw), jadrc.simulate(PLANT, shaped, **kw)
    np.testing.assert_allclose(np.asarray(l1.u), np.asarray(l0.u), rtol=0, atol=1e-12)
    assert float(np.ptp(np.asarray(l0.y))) > 0.01


@pytest.mark.parametrize("order", [1, 2, 3])
def test_reference_path_polynomial_equals_the_prefilter_steps(order):
    _, c = _pair(order, 0.3)
    K = np.asarray(_linear.law_gains(c, jnp.float64))
    r = np.where(np.arange(300) >= 3, 1.0, 0.0) + np.where(np.arange(300) >= 150, -2.5, 0.0)
    s = jnp.zeros(order)
    out = []
    for rk in r:
        s, rho = prefilter_step(c, s, jnp.asarray(rk), jnp.float64)
        out.append(float(K @ np.asarray(rho)))
    num, den = (np.asarray(p) for p in _linear.prefilter_polynomials(c, jnp.float64))
    np.testing.assert_allclose(lfilter(num, den, r), out, rtol=0, atol=1e-8)
    # unit DC gain: the law's reference term settles at k_1 r / b0 (evaluated where the
    # denominator (1 - a)^n is small: rounding of order 1e-11 relative at n = 3)
    assert np.polyval(num, 1.0) / np.polyval(den, 1.0) == pytest.approx(K[0], rel=1e-9)


def test_every_form_steps_the_same_shaped_loop_and_r_tau_has_a_gradient():
    outs = []
    for form in ("positional", "incremental", "transfer_function"):
        c = jadrc.LADRC(2, 4.0, 3.0, 15.0, dt=DT, r_tau=0.3, form=form)
        outs.append(np.asarray(jadrc.simulate(PLANT, c, t_final=3.0,
                                              reference=Step(t0=0.2)).u))
    np.testing.assert_allclose(outs[1], outs[0], atol=1e-9)
    np.testing.assert_allclose(outs[2], outs[0], atol=1e-7)

    def ise(tau):
        c = jadrc.LADRC(2, 4.0, 3.0, 15.0, dt=DT, r_tau=tau)
        return jadrc.simulate(PLANT, c, t_final=3.0, reference=Step(t0=0.2),
                              save="metrics").metrics.ise[0]

    g = float(jax.grad(ise)(0.3))
    h = 1e-6
    fd = (float(ise(0.3 + h)) - float(ise(0.3 - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-5)
    assert g > 0  # a slower reference model tracks the step later


def test_r_tau_refusals_and_spec_key():
    with pytest.raises(ValueError, match="r_tau.*discrete"):
        jadrc.LADRC(1, 1.0, 2.0, 10.0, r_tau=0.5)
    with pytest.raises(ValueError, match="td_speed"):
        jadrc.LADRC(1, 1.0, 2.0, 10.0, dt=DT, r_tau=0.5, td_speed=10.0)
    with pytest.raises(ValueError, match="error form"):
        jadrc.LADRC(1, 1.0, 2.0, 10.0, dt=DT, r_tau=0.5, form="error")
    with pytest.raises(ValueError, match="r_tau"):
        jadrc.LADRC(1, 1.0, 2.0, 10.0, dt=DT, r_tau=-1.0)
    from jadrc._params import param_names
    from jadrc.config.spec import parse_spec

    spec = parse_spec({"plant": {"type": "lti", "num": [1.0], "den": [1.0, 1.0]},
                       "controller": {"order": 1, "b0": 1.0, "wc": 2.0, "wo": 10.0,
                                      "dt": DT, "r_tau": 0.4},
                       "scenario": {"t_final": 1.0}})
    assert float(spec.controller.r_tau) == 0.4
    assert "r_tau" in param_names(spec.controller)
