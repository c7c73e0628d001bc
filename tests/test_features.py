"""Practical LADRC features: rate limit, half-gain, incremental / error-based / transfer-function
forms, bumpless transfer, Han's TD and fal, input delay, tuning helpers, PID equivalence."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc.analysis import controller_polynomials
from jadrc.analysis.design import (
    pid_equivalent,
    settling_time_factor,
    wc_from_settling_time,
    wo_from_ratio,
)
from jadrc.analysis.identify import identify_step, load_step_csv
from jadrc.control import han
from jadrc.plants import InputDelay, LTIPlant, Nonlinear37
from jadrc.signals import Step, WhiteNoise

DT = 1e-3


def _plant2():
    return LTIPlant.from_tf([2.0], [1.0, 3.0, 2.0])  # 2 / ((s+1)(s+2)), b = 2, DC gain 1


def _double_integrator(b=1.0):
    return LTIPlant.from_tf([b], [1.0, 0.0, 0.0])


def _loop(ctrl, plant=None, t_final=1.5, **kw):
    plant = _plant2() if plant is None else plant
    kw.setdefault("reference", Step(t0=0.05))
    return jadrc.simulate(plant, ctrl, t_final=t_final, **kw)


# -- rate limit ---------------------------------------------------------------------------------

def test_rate_limit_bounds_du_and_feeds_the_eso_the_limited_u():
    R = 200.0
    ctrl = jadrc.LADRC(2, 1.0, 10.0, 50.0, dt=DT, rate_limit=R, u_max=8.0, u_min=-8.0)
    res = jadrc.simulate(_double_integrator(), ctrl, t_final=3.0, reference=Step(0.0))
    u = np.asarray(res.u[:, 0])
    du = np.abs(np.diff(np.concatenate([[0.0], u])))
    assert du.max() <= R * DT * (1 + 1e-12)
    # the command is far above the limit at first: u ramps at exactly R
    np.testing.assert_allclose(u[:20], R * DT * np.arange(1, 21), rtol=1e-12)
    assert np.abs(u).max() <= 8.0 and np.abs(u).max() == 8.0  # the magnitude limit is reached
    # the exact ZOH model of b/s^2 with the ESO fed the applied u: the estimate of f stays 0
    assert np.abs(np.asarray(res.xhat[:, 2])).max() < 1e-8
    assert abs(float(res.y[-1, 0]) - 1.0) < 1e-6
    # without the limit the first control is k1 r / b0 = 100
    free = jadrc.simulate(_double_integrator(), jadrc.LADRC(2, 1.0, 10.0, 50.0, dt=DT),
                          t_final=0.01, reference=Step(0.0))
    assert float(free.u[0, 0]) > 50


def test_rate_limit_is_a_leaf_no_recompile_and_gradient():
    plant = _plant2()

    @jax.jit
    def ise(R):
        c = jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT, rate_limit=R)
        return _loop(c, plant, save="metrics").metrics.ise[0]

    a, b = float(ise(10.0)), float(ise(12.0))
    assert ise._cache_size() == 1
    assert a > b  # a tighter rate limit tracks worse
    g = float(jax.grad(ise)(10.0))
    # piecewise smooth (the clip switches): a small FD step stays on one piece
    fd = (float(ise(10.0 + 1e-5)) - float(ise(10.0 - 1e-5))) / 2e-5
    np.testing.assert_allclose(g, fd, rtol=1e-5)


# -- half gain ----------------------------------------------------------------------------------

def test_half_gain_controller_is_the_lqr_gain_and_keeps_dc_gain_one():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    wc = 10.0
    c = jadrc.LADRC(2, 1.0, wc, 60.0, half_gain=(True, False))
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    P = scipy_linalg.solve_continuous_are(A, B, np.diag([wc**4 / 4, 0.0]), np.eye(1))
    np.testing.assert_allclose(np.asarray(c.controller_gains()), (B.T @ P)[0], rtol=1e-10)
    # continuous loop on the exact model: the ESO error stays 0, so y follows
    # s^2 + wc s + wc^2/2 exactly: y = 1 - exp(-wc t/2) (cos(wc t/2) + sin(wc t/2))
    res = jadrc.simulate(_double_integrator(), c, t_final=1.5, dt=1e-3, reference=1.0)
    t = np.asarray(res.t)
    ref = 1 - np.exp(-wc * t / 2) * (np.cos(wc * t / 2) + np.sin(wc * t / 2))
    np.testing.assert_allclose(np.asarray(res.y[:, 0]), ref, atol=1e-8)
    assert abs(float(res.y[-1, 0]) - 1.0) < 1e-3  # DC gain 1 (halving k1 on r as well)


def test_half_gain_observer_halves_the_characteristic_polynomial():
    wo = 30.0
    for dt in (None, DT):
        eso = jadrc.LADRC(2, 1.0, 5.0, wo, dt=dt, half_gain=(False, True)).eso
        full = jadrc.LADRC(2, 1.0, 5.0, wo, dt=dt).eso
        np.testing.assert_allclose(np.asarray(eso.gains()), 0.5 * np.asarray(full.gains()))
    ev = np.linalg.eigvals(np.asarray(jadrc.LADRC(2, 1.0, 5.0, wo, half_gain=(False, True))
                                      .eso.error_matrix()))
    np.testing.assert_allclose(np.real(np.poly(ev)), [1, 1.5 * wo, 1.5 * wo**2, 0.5 * wo**3],
                               rtol=1e-10)
    with pytest.raises(ValueError, match="half_gain"):
        jadrc.LADRC(2, 1.0, 5.0, wo, half_gain=(True,))


# -- incremental, transfer-function and error-based forms ---------------------------------------

CASES = [  # (order, plant, b0, wc, wo, limits)
    (1, LTIPlant.from_tf([3.0], [1.0, 1.0]), 2.5, 6.0, 30.0, 2.0),
    (2, LTIPlant.from_tf([2.0], [1.0, 3.0, 2.0]), 1.5, 8.0, 40.0, 1.5),
    (3, LTIPlant.from_tf([6.0], [1.0, 6.0, 11.0, 6.0]), 5.0, 4.0, 20.0, 3.0),
]


@pytest.mark.parametrize("disc", ["zoh", "euler"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"n{c[0]}")
def test_incremental_and_tf_forms_equal_positional_with_limits_and_noise(case, disc):
    n, plant, b0, wc, wo, lim = case
    kw = dict(t_final=1.2, reference=Step(t0=0.05), disturbance=Step(t0=0.6, amplitude=0.3),
              noise=WhiteNoise(std=0.01), key=jax.random.PRNGKey(3))

    def run(**opts):
        c = jadrc.LADRC(n, b0, wc, wo, dt=DT, discretization=disc, u_min=-lim, u_max=lim, **opts)
        return jadrc.simulate(plant, c, **kw)

    pos = run()
    assert float(pos.metrics.time_saturated[0]) > 0.01  # the limits are active
    inc = run(form="incremental")
    tf = run(form="transfer_function")
    np.testing.assert_allclose(np.asarray(inc.u), np.asarray(pos.u), atol=1e-9)
    np.testing.assert_allclose(np.asarray(inc.xhat), np.asarray(pos.xhat), atol=1e-7, rtol=1e-9)
    # the difference equation is worse conditioned (coefficients ~ binomials of beta near 1)
    tol = 1e-7 if n < 3 else 1e-6
    np.testing.assert_allclose(np.asarray(tf.u), np.asarray(pos.u), atol=tol)
    assert np.isnan(np.asarray(tf.xhat)).all()  # the TF form has no state estimate
    if n != 2:
        return
    # and with the other linear options on
    opts = dict(half_gain=(True, True), rate_limit=200.0)
    pos2 = run(**opts)
    np.testing.assert_allclose(np.asarray(run(form="incremental", **opts).u),
                               np.asarray(pos2.u), atol=1e-9)
    np.testing.assert_allclose(np.asarray(run(form="transfer_function", **opts).u),
                               np.asarray(pos2.u), atol=tol)


def test_incremental_form_with_nonlinear_feedback_equals_positional():
    kw = dict(sef_fal_delta=0.05, eso_fal_delta=0.01, u_min=-2.0, u_max=2.0)
    pos = _loop(jadrc.LADRC(2, 1.5, 8.0, 40.0, dt=DT, **kw))
    inc = _loop(jadrc.LADRC(2, 1.5, 8.0, 40.0, dt=DT, form="incremental", **kw))
    np.testing.assert_allclose(np.asarray(inc.u), np.asarray(pos.u), atol=1e-9)


def _zoh_eso_on(eso, r_seq):
    """The discrete ESO run on the signal r with u = 0 (corrected estimates)."""
    x = jnp.zeros(eso.n_states).at[0].set(r_seq[0])
    out = []
    for r in r_seq:
        x = eso.correct(eso.predict(x, 0.0, 0.0), r)
        out.append(x)
    return out


def test_error_form_is_the_output_form_with_an_eso_filtered_reference():
    """Linearity: ESO(y - r, u) = ESO(y, u) - ESO(r, 0), so the error-based law equals the
    output-based law fed rho = ESO(r, 0) as [r, r', r'']; holds with the limits active."""
    b0, wc, wo = 1.5, 8.0, 40.0
    ce = jadrc.LADRC(2, b0, wc, wo, dt=DT, form="error", u_min=-3.0, u_max=3.0)
    cp = jadrc.LADRC(2, b0, wc, wo, dt=DT, u_min=-3.0, u_max=3.0)
    rng = np.random.default_rng(0)
    T = 300
    y_seq = np.cumsum(rng.normal(0, 0.01, T)) + 0.2
    r_seq = np.where(np.arange(T) > 50, 1.0, 0.2) + 0.1 * np.sin(np.arange(T) * 0.05)
    rho = _zoh_eso_on(cp.eso, r_seq)
    se = ce.init(y_seq[0], r0=r_seq[0])
    sp = cp.init(y_seq[0])
    step_e, step_p = eqx.filter_jit(ce.step), eqx.filter_jit(cp.step)
    ue, up = [], []
    for k in range(T):
        u1, se = step_e(se, y_seq[k], r_seq[k])
        u2, sp = step_p(sp, y_seq[k], rho[k])
        ue.append(float(u1))
        up.append(float(u2))
    ue, up = np.array(ue), np.array(up)
    assert (np.abs(up) >= 3.0).sum() > 3  # saturated samples included
    np.testing.assert_allclose(ue, up, atol=1e-9)
    # one degree of freedom: the prefilter equals the feedback controller
    (nc, dc), (nf, df) = controller_polynomials(ce)
    np.testing.assert_allclose(np.asarray(nf), np.asarray(nc))


def test_error_form_kicks_on_a_reference_step():
    kw = dict(u_min=-50.0, u_max=50.0)
    pos = _loop(jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT, **kw))
    err = _loop(jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT, form="error", **kw))
    assert float(err.metrics.peak_u[0]) > 2 * float(pos.metrics.peak_u[0])
    assert abs(float(err.y[-1, 0]) - 1.0) < 0.01  # it still tracks


def test_form_errors():
    with pytest.raises(ValueError, match="form must be one of"):
        jadrc.LADRC(2, 1.0, 1.0, 5.0, dt=DT, form="velocity")
    with pytest.raises(ValueError, match="needs a discrete controller"):
        jadrc.LADRC(2, 1.0, 1.0, 5.0, form="incremental")
    with pytest.raises(ValueError, match="linear"):
        jadrc.LADRC(2, 1.0, 1.0, 5.0, dt=DT, form="transfer_function", eso_fal_delta=0.1)
    with pytest.raises(ValueError, match="model=None"):
        jadrc.LADRC(2, 1.0, 1.0, 5.0, dt=DT, form="error",
                    model=Nonlinear37().eso_model("complete"))
    with pytest.raises(ValueError, match="rate_limit needs a discrete"):
        jadrc.LADRC(2, 1.0, 1.0, 5.0, rate_limit=1.0)
    with pytest.raises(ValueError, match="rate_limit must be > 0"):
        jadrc.LADRC(2, 1.0, 1.0, 5.0, dt=DT, rate_limit=-1.0)


# -- bumpless transfer --------------------------------------------------------------------------

@pytest.mark.parametrize("form", ["positional", "incremental", "error", "transfer_function"])
def test_bumpless_transfer_from_a_running_loop(form):
    plant = _plant2()
    u_prev = 0.7
    x0 = jnp.array([0.35, 0.0])  # steady state of 2/(s^2+3s+2) under u = 0.7: y = 0.7
    ctrl = jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT, form=form)
    kw = dict(t_final=1.0, reference=0.7, x0=x0)
    bump = jadrc.simulate(plant, ctrl, **kw)
    smooth = jadrc.simulate(plant, ctrl, controller_state=ctrl.init_bumpless(0.7, u_prev), **kw)
    assert abs(float(bump.u[0, 0]) - u_prev) > 0.3  # the default start drops u
    np.testing.assert_allclose(np.asarray(smooth.u[:, 0]), u_prev, atol=1e-9)
    np.testing.assert_allclose(np.asarray(smooth.y[:, 0]), 0.7, atol=1e-9)


def test_bumpless_transfer_with_a_new_setpoint():
    plant = _plant2()
    ctrl = jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT)
    kw = dict(t_final=1.5, reference=1.0, x0=jnp.array([0.35, 0.0]))
    smooth = jadrc.simulate(plant, ctrl, controller_state=ctrl.init_bumpless(0.7, 0.7, r=1.0),
                            **kw)
    assert abs(float(smooth.u[0, 0]) - 0.7) < 0.05
    assert abs(float(smooth.y[-1, 0]) - 1.0) < 0.01


# -- Han's TD, fal, NLESO, NLSEF ----------------------------------------------------------------

def test_tracking_differentiator_is_time_optimal_without_overshoot():
    R, A = 10.0, 1.0

    def body(v, _):
        v1, v2, a = han.tracking_differentiator_step(v[0], v[1], A, DT, R, DT)
        return jnp.stack([v1, v2]), jnp.stack([v1, v2, a])

    _, out = jax.lax.scan(body, jnp.zeros(2), None, length=2000)
    v1, v2, a = (np.asarray(out[:, i]) for i in range(3))
    t = DT * np.arange(1, 2001)
    t_min = 2 * math.sqrt(A / R)  # bang-bang minimum time
    assert v1.max() <= A + R * DT**2  # the discrete fhan overshoots by at most r h^2
    assert np.abs(a).max() <= R * (1 + 1e-9)
    assert v1[t < 0.9 * t_min].max() < 0.99  # it cannot be faster than the bound allows
    reached = t[np.argmax(np.abs(v1 - A) < 1e-3)]
    assert reached < t_min + 0.02
    np.testing.assert_allclose(v2.max(), math.sqrt(A * R), rtol=0.02)
    assert np.abs(v1[t > t_min + 0.05] - A).max() < 1e-6


def test_td_in_the_loop_softens_the_control_and_still_tracks():
    plant = _plant2()
    base = _loop(jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT), plant, t_final=4.0)
    td = _loop(jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT, td_speed=5.0), plant, t_final=4.0)
    assert float(td.metrics.peak_u[0]) < 0.5 * float(base.metrics.peak_u[0])
    assert abs(float(td.y[-1, 0]) - 1.0) < 0.01
    assert not bool(td.metrics.diverged)


def test_fal_definition_and_smoothness():
    e = jnp.linspace(-2.0, 2.0, 401)
    for alpha, delta in ((0.5, 0.1), (0.25, 0.3), (1.5, 0.2)):
        f = np.asarray(han.fal(e, alpha, delta))
        en = np.asarray(e)
        inside = np.abs(en) <= delta
        np.testing.assert_allclose(f[inside], en[inside] / delta ** (1 - alpha), rtol=1e-12)
        np.testing.assert_allclose(f[~inside], np.abs(en[~inside]) ** alpha
                                   * np.sign(en[~inside]), rtol=1e-12)
        np.testing.assert_allclose(float(han.fal_normalized(delta, alpha, delta)), delta)
        g = jax.vmap(jax.grad(lambda x, a=alpha, d=delta: han.fal_normalized(x, a, d)))(e)
        assert np.isfinite(np.asarray(g)).all()
        assert float(jax.grad(lambda x, a=alpha, d=delta: han.fal_normalized(x, a, d))(0.0)) == 1.0


def test_nonlinear_eso_reduces_peaking_and_equals_linear_for_small_errors():
    wo = 40.0
    lin = jadrc.ESO(2, wo, 1.0, dt=DT)
    nl = jadrc.ESO(2, wo, 1.0, dt=DT, fal_delta=0.02)

    def run(eso):
        def body(x, _):
            x = eso.correct(eso.predict(x, 0.0, 0.0), 1.0)  # y jumps to 1 from a zero estimate
            return x, x

        return np.asarray(jax.lax.scan(body, jnp.zeros(3), None, length=5000)[1])

    xl, xn = run(lin), run(nl)
    assert np.abs(xn[:, 1]).max() < 0.5 * np.abs(xl[:, 1]).max()
    assert np.abs(xn[:, 2]).max() < 0.2 * np.abs(xl[:, 2]).max()
    np.testing.assert_allclose(xn[-1], [1.0, 0.0, 0.0], atol=1e-3)
    # errors inside +-delta: identical to the linear ESO
    big = jadrc.ESO(2, wo, 1.0, dt=DT, fal_delta=10.0)
    # to rounding: 1e-13 of each estimate's peak (f peaks at about 160; the two programs round
    # differently by about 1e-12 there once it has decayed to 1e-12)
    peak = np.abs(xl).max(0)
    np.testing.assert_allclose(run(big) / peak, xl / peak, rtol=1e-12, atol=1e-13)


def test_nlsef_and_nleso_in_the_loop_are_differentiable():
    plant = _plant2()

    def ise(d):
        c = jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT, sef_fal_delta=d, eso_fal_delta=0.05)
        return _loop(c, plant, save="metrics").metrics.ise[0]

    g = float(jax.grad(ise)(0.2))
    fd = (float(ise(0.2 + 1e-5)) - float(ise(0.2 - 1e-5))) / 2e-5
    np.testing.assert_allclose(g, fd, rtol=1e-3)
    lin = float(_loop(jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT), plant, save="metrics").metrics.ise[0])
    big = float(ise(1e3))  # NLSEF linear region covers every error: the linear law
    assert abs(big - float(_loop(jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=DT, eso_fal_delta=0.05),
                                 plant, save="metrics").metrics.ise[0])) < 1e-12
    assert np.isfinite(lin)


# -- input delay --------------------------------------------------------------------------------

class _Playback(eqx.Module):
    """An open-loop 'controller' that plays back a control sequence (tests the protocol)."""

    useq: jax.Array
    dt: float = eqx.field(static=True)
    n_inputs = 1
    n_outputs = 1
    reference_order = 1

    def init(self, y0, u0=0.0, t0=0.0, **_):
        return (jnp.zeros((), jnp.int32), jnp.zeros(()))

    def sim_step(self, state, y, r):
        k, _ = state
        u = self.useq[k].reshape(1)
        return u, (k + 1, u[0])

    def limits(self):
        return jnp.full((1,), -jnp.inf), jnp.full((1,), jnp.inf)

    def estimate(self, state):
        return jnp.zeros(2)

    def aligned_estimate(self, old, new):
        return jnp.zeros(2)

    def total_disturbance(self, ydn, u):
        return ydn[1] - u

    def true_extended_state(self, ydn, u):
        return jnp.concatenate([ydn[0], ydn[1] - u])


def test_input_delay_plant_shifts_the_input_exactly():
    plant = LTIPlant.from_tf([1.0], [0.5, 1.0])
    m = 37
    useq = jnp.asarray(np.random.default_rng(1).normal(size=400))
    delayed = jadrc.simulate(InputDelay(plant, m * DT, DT), _Playback(useq, DT), t_final=0.4)
    shifted = jnp.concatenate([jnp.zeros(m), useq[:-m]])
    ref = jadrc.simulate(plant, _Playback(shifted, DT), t_final=0.4)
    np.testing.assert_allclose(np.asarray(delayed.y), np.asarray(ref.y), atol=1e-14)
    with pytest.raises(ValueError, match="multiple of the sample time"):
        InputDelay(plant, 0.0105, DT)
    with pytest.raises(ValueError, match="sampled at dt"):
        jadrc.simulate(InputDelay(plant, 0.01, DT), jadrc.LADRC(1, 2.0, 5.0, 20.0, dt=2e-3),
                       t_final=0.1)


def test_delayed_input_eso_stabilizes_a_dead_time_loop():
    plant = InputDelay(LTIPlant.from_tf([1.0], [1.0, 1.0]), 0.1, DT)
    kw = dict(t_final=10.0, reference=Step(0.0), save="metrics")
    std = jadrc.simulate(plant, jadrc.LADRC(1, 1.0, 5.0, 50.0, dt=DT), **kw).metrics
    dly = jadrc.simulate(plant, jadrc.LADRC(1, 1.0, 5.0, 50.0, dt=DT, input_delay=0.1),
                         **kw).metrics
    assert bool(std.diverged)
    assert not bool(dly.diverged) and float(dly.final_error[0]) < 1e-3
    assert float(dly.overshoot[0]) < 0.1


# -- tuning helpers -----------------------------------------------------------------------------

def test_settling_time_factors_closed_form_and_in_simulation():
    np.testing.assert_allclose(settling_time_factor(1), math.log(50), rtol=1e-10)
    t2 = settling_time_factor(2)
    np.testing.assert_allclose(math.exp(-t2) * (1 + t2), 0.02, rtol=1e-10)
    np.testing.assert_allclose(settling_time_factor(1, half_gain=True), 2 * math.log(50),
                               rtol=1e-3)
    ts = 0.5
    for n, half in ((2, False), (2, True), (3, False)):
        wc = wc_from_settling_time(ts, n, half_gain=half)
        c = jadrc.LADRC(n, 1.0, wc, 40 * wc, half_gain=(half, False))
        plant = LTIPlant.from_tf([1.0], [1.0] + [0.0] * n)
        m = jadrc.simulate(plant, c, t_final=1.5, dt=1e-4, reference=1.0,
                           save="metrics").metrics
        np.testing.assert_allclose(float(m.settling_time[0]), ts, rtol=0.03)
    assert wo_from_ratio(4.0, 5.0) == 20.0
    with pytest.raises(ValueError, match="ratio must be > 1"):
        wo_from_ratio(4.0, 0.5)
    with pytest.raises(ValueError, match="band"):
        settling_time_factor(2, band=2.0)


def test_identify_step_recovers_b0(tmp_path):
    K, T, L, n = 2.0, 0.4, 0.15, 2
    plant = InputDelay(LTIPlant.from_tf([K], [T * T, 2 * T, 1.0]), L, 1e-2)
    useq = jnp.where(jnp.arange(500) >= 50, 1.5, 0.0)
    res = jadrc.simulate(plant, _Playback(useq, 1e-2), t_final=5.0)
    t, u = np.asarray(res.t), np.asarray(res.u[:, 0])
    y = np.asarray(res.y[:, 0]) + np.random.default_rng(2).normal(0, 0.002, t.size)
    model = identify_step(t, u, y, n)
    np.testing.assert_allclose(model.b0, K / T**2, rtol=0.03)
    np.testing.assert_allclose(model.delay, L + 1e-2, atol=0.02)  # + one sample of ZOH
    assert model.fit_fraction > 0.99
    path = tmp_path / "step.csv"
    np.savetxt(path, np.column_stack([t, u, y]), delimiter=",", header="time,u,y", comments="")
    t2, u2, y2 = load_step_csv(path)
    np.testing.assert_allclose(y2, y)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,v\n0,1\n")
    with pytest.raises(ValueError, match="missing column"):
        load_step_csv(bad)
    with pytest.raises(ValueError, match="no step"):
        identify_step(t, np.ones_like(t), y, 2)


def test_pid_equivalent_closed_form_and_frequency_response():
    b0, wc, wo = 2.0, 3.0, 15.0
    p = pid_equivalent(jadrc.LADRC(1, b0, wc, wo))
    np.testing.assert_allclose(p.kp, (2 * wo * wc + wo**2) / (b0 * (2 * wo + wc)), rtol=1e-12)
    np.testing.assert_allclose(p.ki, wc * wo**2 / (b0 * (2 * wo + wc)), rtol=1e-12)
    np.testing.assert_allclose(p.filter, [1 / (2 * wo + wc)], rtol=1e-12)
    assert p.kd == 0.0
    from jadrc.control import gains

    for half in ((False, False), (True, True)):
        c = jadrc.LADRC(2, b0, wc, wo, half_gain=half)
        pid = pid_equivalent(c)
        A, B, C, _ = gains.extended_model(2)
        L = np.asarray(c.eso.continuous_gains())
        K = np.concatenate([np.asarray(c.controller_gains()), [1.0]]) / b0
        M = A - np.outer(L, C) - b0 * np.outer(B, K)
        for w in (0.1, 1.0, 10.0, 100.0):
            s = 1j * w
            direct = K @ np.linalg.solve(s * np.eye(3) - M, L)
            np.testing.assert_allclose(pid(s), direct, rtol=1e-10)
    with pytest.raises(ValueError, match="order 1"):
        pid_equivalent(jadrc.LADRC(3, 1.0, 1.0, 5.0))
    with pytest.raises(ValueError, match="continuous"):
        pid_equivalent(jadrc.LADRC(2, 1.0, 1.0, 5.0, dt=DT))


# -- specs, autotune and sweeps -----------------------------------------------------------------

def _dead_time_spec(**over):
    import tomllib
    from pathlib import Path

    data = tomllib.loads((Path(__file__).parents[1] / "tuning/dead_time_process.toml")
                         .read_text())
    data["scenario"]["t_final"] = 3.0
    data["scenario"]["disturbance"]["t0"] = 2.0
    for k, v in over.items():
        data[k].update(v)
    return data


def test_spec_keys_build_the_options():
    from jadrc.config.spec import parse_spec

    spec = parse_spec(_dead_time_spec())
    c = spec.controller
    assert isinstance(spec.plant, InputDelay) and spec.plant.steps == 100
    assert c.delay_steps == 100 and c.half_gain == (True, False)
    np.testing.assert_allclose(float(c.wc), wc_from_settling_time(1.5, 1, half_gain=True))
    np.testing.assert_allclose(float(c.wo), 5 * float(c.wc))
    assert float(c.rate_limit) == 20.0 and float(c.td_speed) == 4.0
    data = _dead_time_spec(controller={"form": "incremental", "eso_fal_delta": 0.05,
                                       "eso_fal_alpha": [1.0, 0.5], "sef_fal_delta": 0.1,
                                       "td_h": 0.005})
    c2 = parse_spec(data).controller
    assert c2.form == "incremental" and c2.eso_fal_alpha == (1.0, 0.5)
    assert float(c2.td_h) == 0.005
    # x0 is the wrapped plant's state; the delay line starts empty
    data = _dead_time_spec(scenario={"x0": [0.5]})
    x0 = parse_spec(data).sim_kwargs["x0"]
    assert x0.shape == (101,) and float(x0[0]) == 0.5


@pytest.mark.parametrize("over,match", [
    ({"controller": {"wc": 3.0}}, "give wc or settling_time"),
    ({"controller": {"wo_ratio": 0.5}}, "wo_ratio: must be > 1"),
    ({"controller": {"half_gain": [True]}}, "half_gain: must be a pair"),
    ({"controller": {"form": "pid"}}, "form: must be one of"),
    ({"controller": {"input_delay": 0.1005}}, "multiple of the sample time"),
    ({"plant": {"input_delay": -1.0}}, "plant.input_delay: must be a finite number >= 0"),
    ({"controller": {"eso_fal_alpha": [1.0]}}, "eso_fal_alpha needs eso_fal_delta"),
])
def test_spec_option_errors(over, match):
    from jadrc.config.spec import SpecError, parse_spec

    with pytest.raises(SpecError, match=match):
        parse_spec(_dead_time_spec(**over))


def test_options_in_autotune_and_sweep():
    from jadrc import sweep as sw
    from jadrc.config.spec import parse_spec
    from jadrc.tune import autotune

    data = _dead_time_spec(tune={"optimizer": "adam", "iterations": 4, "learning_rate": 0.1,
                                 "params": ["wc", "td_speed", "rate_limit"],
                                 "bounds": {"wc": [0.5, 20.0], "td_speed": [0.5, 50.0],
                                            "rate_limit": [1.0, 200.0]}})
    data["tune"]["bounds"].pop("wo", None)
    res = autotune(parse_spec(data), baselines=False)
    assert res.final["cost"] < res.initial["cost"]
    assert set(res.final["params"]) == {"wc", "td_speed", "rate_limit"}
    data = _dead_time_spec()
    data["sweep"]["grid"] = {"controller.rate_limit": {"values": [2.0, 50.0]},
                             "controller.td_speed": {"values": [1.0, 20.0]}}
    spec = parse_spec(data)
    assert {"controller.rate_limit", "controller.td_speed", "controller.td_h"} <= set(
        sw.targets(spec))
    r = sw.run_sweep(spec)
    iae = np.asarray(r.metrics["iae"]).reshape(-1)
    assert iae.shape == (4,) and np.isfinite(iae).all()
    # each variation equals a direct simulation with that controller
    c = eqx.tree_at(lambda o: (o.rate_limit, o.td_speed), spec.controller,
                    (jnp.asarray(2.0), jnp.asarray(20.0)))
    m = jadrc.simulate(spec.plant, c, save="metrics", noise_twin=True,
                       **spec.sim_kwargs).metrics  # the sweep's noise twin: noise-free tracking
    row = [i for i in range(4) if r.params["controller.rate_limit"][i] == 2.0
           and r.params["controller.td_speed"][i] == 20.0][0]
    np.testing.assert_allclose(iae[row], float(m.iae[0]), rtol=1e-9)


def test_cli_identify(tmp_path, capsys):
    from jadrc.cli import main

    t = np.arange(0, 6, 0.01)
    u = np.where(t >= 0.5, 2.0, 0.0)
    y = 3.0 * (1 - np.exp(-np.maximum(t - 0.5, 0) / 0.8))  # K = 3/2, T = 0.8: b0 = 1.875
    path = tmp_path / "step.csv"
    np.savetxt(path, np.column_stack([t, u, y]), delimiter=",", header="t,u,y",
               comments="")
    assert main(["identify", str(path), "--order", "1", "--out", str(tmp_path / "o"),
                 "--settling-time", "1.0"]) == 0
    out = capsys.readouterr().out
    assert "b0 = K / T^1 = 1.87" in out and "[controller]" in out
    import json
    import tomllib

    res = json.loads((tmp_path / "o/identify.json").read_text())
    np.testing.assert_allclose(res["b0"], 1.875, rtol=1e-4)
    block = tomllib.loads((tmp_path / "o/controller.toml").read_text())["controller"]
    np.testing.assert_allclose(block["wc"], math.log(50), rtol=1e-4)
    assert (tmp_path / "o/fit.png").stat().st_size > 1000
    assert main(["identify", str(tmp_path / "missing.csv")]) == 2
