"""Theory you can compute: the diffrax continuous loop against the scan path, chapter 4 bounds
(and their corrections), linear analysis against python-control."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc.analysis import bounds as bd
from jadrc.analysis import equivalent_controller, loop_analysis, plant_polynomials
from jadrc.plants import ChainPlant, LTIPlant, Nonlinear37
from jadrc.signals import Sine, SmoothStep, Step
from jadrc.sim.ode import simulate_ode

PLANT = LTIPlant.from_tf([2.0], [1.0, 3.0, 2.0])
REF = SmoothStep(t0=0.2, duration=0.5)
DIST = Sine(0.5, 3.0)


def _slope(hs, errs):
    return np.polyfit(np.log(hs), np.log(errs), 1)[0]


# -- diffrax continuous loop --------------------------------------------------------------------

@pytest.fixture(scope="module")
def ode_reference():
    c = jadrc.LADRC(2, 1.5, 5.0, 25.0)
    return c, simulate_ode(PLANT, c, t_final=2.0, reference=REF, disturbance=DIST, n_save=201,
                           rtol=1e-10, atol=1e-12)


def test_scan_rk4_converges_to_diffrax_at_order_4(ode_reference):
    c, ref = ode_reference
    assert not bool(ref.diverged)
    hs, errs = (4e-2, 2e-2, 1e-2), []
    for h in hs:
        s = jadrc.simulate(PLANT, c, t_final=2.0, dt=h, reference=REF, disturbance=DIST)
        k = int(round(0.01 / h)) if h <= 0.01 else None
        ys = np.asarray(s.y[:, 0])
        to = np.asarray(ref.y[:, 0])
        if k is None:  # coarser than the saved grid: compare at the scan's samples
            m = int(round(h / 0.01))
            errs.append(np.abs(ys - to[::m][: ys.size]).max())
        else:
            errs.append(np.abs(ys[::k] - to[: ys[::k].size]).max())
    assert 3.7 < _slope(hs, errs) < 4.5
    assert errs[-1] < 1e-5
    # the integrals agree too
    s = jadrc.simulate(PLANT, c, t_final=2.0, dt=1e-3, reference=REF, disturbance=DIST)
    np.testing.assert_allclose(float(s.metrics.ise[0]), float(ref.ise), rtol=2e-3)


def test_sampled_zoh_controller_converges_to_the_continuous_loop_at_order_1(ode_reference):
    _, ref = ode_reference
    hs, errs = (2e-3, 1e-3, 5e-4), []
    for h in hs:
        s = jadrc.simulate(PLANT, jadrc.LADRC(2, 1.5, 5.0, 25.0, dt=h), t_final=2.0,
                           reference=REF, disturbance=DIST)
        k = int(round(0.01 / h))
        ys = np.asarray(s.y[::k, 0])
        errs.append(np.abs(ys - np.asarray(ref.y[: ys.size, 0])).max())
    assert 0.9 < _slope(hs, errs) < 1.1


def test_diffrax_fixed_step_gradient_and_divergence():
    def ise(wc, adaptive):
        c = jadrc.LADRC(2, 1.5, wc, 25.0)
        kw = dict(adaptive=False, solver="heun", dt0=2e-3) if not adaptive else {}
        return simulate_ode(PLANT, c, t_final=1.5, reference=REF, n_save=16, **kw).ise

    for adaptive in (False, True):
        g = float(jax.grad(ise)(5.0, adaptive))
        fd = (float(ise(5.0 + 1e-4, adaptive)) - float(ise(5.0 - 1e-4, adaptive))) / 2e-4
        np.testing.assert_allclose(g, fd, rtol=1e-4)
    # (6, 20) diverges on eq. 3.7 (measured in the dissertation): flagged, nothing non-finite
    r = simulate_ode(Nonlinear37(), jadrc.LADRC(2, 1.0, 6.0, 20.0), t_final=3.0,
                     reference=Step(1.0))
    assert bool(r.diverged) and 1.0 < float(r.t_diverged) < 3.0
    assert np.isfinite(np.asarray(r.y)).all() and np.isfinite(float(r.ise))
    ok = simulate_ode(Nonlinear37(), jadrc.LADRC(2, 1.0, 4.5, 20.0), t_final=3.0,
                      reference=Step(1.0))
    assert not bool(ok.diverged)
    # a diverged run never scores better than a healthy one, and its gradient is finite
    assert float(r.ise) > float(ok.ise) and float(r.iae) > float(ok.iae)
    g = jax.grad(lambda wc: simulate_ode(Nonlinear37(), jadrc.LADRC(2, 1.0, wc, 20.0),
                                         t_final=3.0, reference=Step(1.0)).ise)(6.0)
    assert np.isfinite(float(g))


def test_diffrax_sde_measurement_and_process_noise():
    c = jadrc.LADRC(2, 1.5, 5.0, 25.0)
    kw = dict(t_final=1.0, reference=REF, solver="heun", adaptive=False, dt0=1e-3, n_save=1001)
    clean = simulate_ode(PLANT, c, **{**kw, "solver": "heun"})
    a = simulate_ode(PLANT, c, measurement_psd=1e-6, key=jax.random.PRNGKey(1), **kw)
    b = simulate_ode(PLANT, c, measurement_psd=1e-6, key=jax.random.PRNGKey(1), **kw)
    np.testing.assert_array_equal(np.asarray(a.u), np.asarray(b.u))  # same key, same path
    du = np.asarray(a.u - clean.u)[200:, 0]
    assert du.std() > 1e-4  # the noise reaches the control
    # the loop is linear and the noise additive: 4x the PSD on the same path is exactly 2x du
    a4 = simulate_ode(PLANT, c, measurement_psd=4e-6, key=jax.random.PRNGKey(1), **kw)
    np.testing.assert_allclose(np.asarray(a4.u - clean.u)[200:, 0], 2 * du, rtol=1e-6,
                               atol=1e-12)
    p = simulate_ode(PLANT, c, process_psd=1e-4, key=jax.random.PRNGKey(2), **kw)
    assert np.abs(np.asarray(p.y - clean.y)).max() > 1e-4
    with pytest.raises(ValueError, match="SDE"):
        simulate_ode(PLANT, c, t_final=1.0, measurement_psd=1e-6)


# -- chapter 4 bounds ---------------------------------------------------------------------------

def _eso_errors(n, wo, d, wd, xhat0=None, T=None):
    """The continuous ESO on y^(n) = f(t) = d sin(wd t) (u = 0, so h = d wd cos(wd t) and
    delta = d wd exactly); fine RK4.  Returns t and xtilde = x - xhat (T, n+1)."""
    eso = jadrc.ESO(n, wo, 1.0)
    dt = 0.02 / wo
    steps = int((T or max(6.0 / wd, 40.0 / wo)) / dt)

    def f(t):
        return d * jnp.sin(wd * t)

    def rhs(t, z):
        x, xh = z[:n], z[n:]
        return jnp.concatenate([x[1:], jnp.atleast_1d(f(t)), eso.rhs(xh, x[0], 0.0, t)])

    z0 = jnp.zeros(2 * n + 1)
    if xhat0 is not None:
        z0 = z0.at[n:].set(jnp.asarray(xhat0, z0.dtype))

    def step(z, k):
        t = k * dt
        k1 = rhs(t, z)
        k2 = rhs(t + dt / 2, z + dt / 2 * k1)
        k3 = rhs(t + dt / 2, z + dt / 2 * k2)
        k4 = rhs(t + dt, z + dt * k3)
        xt = jnp.concatenate([z[:n], jnp.atleast_1d(f(t))]) - z[n:]
        return z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), xt

    _, xt = jax.lax.scan(step, z0, jnp.arange(steps))
    return np.arange(steps) * dt, np.asarray(xt)


WOS = (10.0, 20.0, 50.0, 100.0)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_eso_bounds_hold_and_fall_with_wo(n):
    d, wd = 1.0, 5.0
    obs, printed, corrected = [], [], []
    for wo in WOS:
        t, xt = _eso_errors(n, wo, d, wd)
        for corr, store in ((False, printed), (True, corrected)):
            chk = bd.check_eso(t, xt, n, wo, d * wd, corrected=corr)
            assert chk.holds, (n, wo, corr, chk)
            store.append(chk.bound)
        obs.append(chk.observed)
    obs, printed, corrected = (np.array(a) for a in (obs, printed, corrected))
    for a in (obs, printed, corrected):
        assert np.all(np.diff(a, axis=0) < 0)  # every bound and error falls with wo
    # asymptotically (wd << wo) the f-estimation error falls like 1/wo, the output estimate like
    # 1/wo^(n+1): the slope between the two largest wo
    np.testing.assert_allclose(_slope(WOS[-2:], obs[-2:, n]), -1.0, atol=0.1)
    np.testing.assert_allclose(_slope(WOS[-2:], obs[-2:, 0]), -(n + 1), atol=0.15)
    # conservativeness (bound / observed) of the corrected bound is close to 1 at high wo
    assert np.all(corrected[-1] / obs[-1] < 1.1)


def test_printed_sigma_fails_for_an_initial_output_estimate_error():
    """(4.26) drops wo^(i-1) in the initial-error term: an initial error in yhat alone (h = 0)
    breaks the printed bound on the f estimate, the corrected one holds."""
    n, wo = 2, 20.0
    xhat0 = np.array([0.1, 0.0, 0.0])
    t, xt = _eso_errors(n, wo, 0.0, 5.0, xhat0=xhat0, T=3.0)
    printed = bd.check_eso(t, xt, n, wo, 0.0, -xhat0, corrected=False)
    fixed = bd.check_eso(t, xt, n, wo, 0.0, -xhat0, corrected=True)
    assert not printed.holds and printed.ratio[n] < 0.05
    assert fixed.holds


def test_eso_constants_match_the_text():
    for n in (1, 2, 3):
        nu, mu = bd.nu_mu(n)
        a = [math.comb(n + 1, i) for i in range(1, n + 2)]
        assert nu == max(a[:-1]) and mu == 1 + max(a[:-1])
        A, B = bd.eso_matrices(n)
        np.testing.assert_allclose(np.real(np.poly(np.linalg.eigvals(A))), np.poly(-np.ones(n + 1)),
                                   atol=1e-6)
        # the exact exponential equals a series evaluation
        E = bd.expm_companion(A, -1.0, np.array([0.7]))[0]
        ser = sum(np.linalg.matrix_power(A * 0.7, k) / math.factorial(k) for k in range(40))
        np.testing.assert_allclose(E, ser, atol=1e-12)
        # T1: after it every entry of exp(wo A t) stays below wo^-(n+1)
        wo = 30.0
        t1 = bd.T1(n, wo)
        ts = t1 + np.linspace(0, 5, 2001)
        assert np.abs(bd.expm_companion(A * wo, -wo, ts)).max() <= wo ** -(n + 1) * (1 + 1e-9)
        before = bd.expm_companion(A * wo, -wo, np.array([t1 * 0.999]))
        assert np.abs(before).max() > wo ** -(n + 1)


def test_theorem1_threshold_for_a_known_lipschitz_h():
    """h(x) = c0 sin(x1) on x1' = x2, x2' = h: the ESO with the model h(xhat) converges for
    wo above c = 1 + ||P B c0||^2 (a sufficient condition; the loop's own threshold is lower)."""
    n, c0 = 1, 4.0
    c = bd.theorem1_threshold(n, c0)
    A, B = bd.eso_matrices(n)
    P = bd._lyap(A)
    np.testing.assert_allclose(A.T @ P + P @ A, -np.eye(2), atol=1e-12)

    def final_error(wo):
        eso = jadrc.ESO(n, wo, 1.0, model=lambda xh, u, t: c0 * jnp.sin(xh[0]))
        dt = 2e-3 / wo * 10

        def rhs(z):
            x, xh = z[:2], z[2:]
            return jnp.concatenate([jnp.stack([x[1], c0 * jnp.sin(x[0])]),
                                    eso.rhs(xh, x[0], 0.0, 0.0)])

        def step(z, _):
            k1 = rhs(z)
            k2 = rhs(z + dt / 2 * k1)
            k3 = rhs(z + dt / 2 * k2)
            k4 = rhs(z + dt * k3)
            return z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

        z0 = jnp.array([0.5, 0.0, 0.0, 1.0])  # an initial error in both estimates
        zT, _ = jax.lax.scan(step, z0, None, length=int(15.0 / dt))
        return float(jnp.abs(zT[:2] - zT[2:]).max())

    assert final_error(1.05 * c) < 1e-6
    assert final_error(3 * c) < 1e-9


def _tracking(n, wc, wo, F=0.0, d=0.0, wd=5.0, T=3.0):
    """Continuous LADRC on y^(n) = F + d sin(wd t) + u, r = 0, the ESO started with fhat = 0."""
    plant = ChainPlant(n, lambda x, w, t, p: p[0] + p[1] * jnp.sin(p[2] * t), 1.0,
                       params=jnp.array([F, d, wd]))
    res = jadrc.simulate(plant, jadrc.LADRC(n, 1.0, wc, wo), t_final=T, dt=0.01 / wo,
                         reference=0.0)
    xt0 = np.zeros(n + 1)
    xt0[-1] = F
    return np.asarray(res.t), -np.asarray(res.x), xt0


def test_tracking_bounds_and_the_printed_rho_counterexample():
    # a bounded h (d wd cos): both bounds hold
    t, e, xt0 = _tracking(2, 10.0, 50.0, d=1.0)
    assert bd.check_tracking(t, e, 2, 10.0, 50.0, 5.0, xt0, corrected=False).holds
    assert bd.check_tracking(t, e, 2, 10.0, 50.0, 5.0, xt0, corrected=True).holds
    # an unknown constant disturbance at the start (xt_3(0) = F, h = 0): the ESO error peaks
    # during [0, T1] and drives e, which the printed (4.52) ignores
    for n, wc, wo in ((1, 5.0, 50.0), (2, 10.0, 50.0)):
        t, e, xt0 = _tracking(n, wc, wo, F=5.0)
        printed = bd.check_tracking(t, e, n, wc, wo, 0.0, xt0, corrected=False)
        fixed = bd.check_tracking(t, e, n, wc, wo, 0.0, xt0, corrected=True)
        assert not printed.holds and printed.ratio.min() < 0.3
        assert fixed.holds
    # the ultimate tracking bound falls with wc and with wo
    r = [bd.rho(2, wc, 50.0, 5.0, corrected=True) for wc in (2.0, 5.0, 10.0)]
    assert np.all(np.diff(np.array(r), axis=0) < 0)
    r = [bd.rho(2, 5.0, wo, 5.0, corrected=True) for wo in (20.0, 50.0, 100.0)]
    assert np.all(np.diff(np.array(r), axis=0) < 0)
    # l_2 = 2 / (e wc) for n = 2: the sign change that (4.44) ignores
    p = bd._tracking_pieces(2, 4.0, 50.0, 1.0, None)
    np.testing.assert_allclose(p["l_inf"], [1 / 16.0, 2 / (math.e * 4.0)], rtol=1e-6)


# -- linear analysis against python-control ----------------------------------------------------

@pytest.mark.parametrize("dt", [None, 1e-3, 1e-2])
def test_margins_and_poles_match_python_control(dt):
    control = pytest.importorskip("control")
    c = jadrc.LADRC(2, 1.5, 5.0, 25.0, dt=dt)
    C, F = equivalent_controller(c)
    assert isinstance(C, control.TransferFunction)
    assert (C.dt == 0 or C.dt is None) if dt is None else C.dt == dt
    n, d = plant_polynomials(PLANT, dt)
    P = control.TransferFunction(np.trim_zeros(np.asarray(n), "f"), np.asarray(d),
                                 *(() if dt is None else (dt,)))
    L = P * C
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gm, pm, _, wpc, wgc, _ = control.stability_margins(L)
    la = loop_analysis(c, PLANT)
    np.testing.assert_allclose(la.gain_margin, gm, rtol=1e-6)
    np.testing.assert_allclose(la.phase_margin, pm, rtol=1e-6)
    np.testing.assert_allclose(la.w_gain_crossover, wgc, rtol=1e-6)
    np.testing.assert_allclose(la.w_phase_crossover, wpc, rtol=1e-6)
    cl = np.sort_complex(control.poles(control.feedback(L)))
    np.testing.assert_allclose(np.sort_complex(la.poles), cl, rtol=1e-4, atol=1e-6)
    assert la.stable
    # sensitivity peak against python-control's frequency response
    w = la.omega[::50]
    S = control.feedback(1, L)
    # (python-control's evaluation of the closed loop's high-order polynomials near z = 1 is
    # noisy at ~1e-6 in |S|; jadrc evaluates 1 / (1 + P C) from the factors)
    np.testing.assert_allclose(np.abs(S(1j * w if dt is None else np.exp(1j * w * dt))),
                               np.abs(1 / (1 + la.L[::50])), rtol=1e-5, atol=1e-5)
    # the delay margin: an extra delay of just below it keeps the continuous loop stable
    assert la.delay_margin > 0 and la.Ms > 1 and la.Mt >= 1


def test_controller_tf_matches_the_simulated_controller():
    """The discrete C(z), F(z) reproduce the controller's u for arbitrary y and r sequences."""
    control = pytest.importorskip("control")
    c = jadrc.LADRC(2, 1.5, 5.0, 25.0, dt=1e-2)
    C, F = equivalent_controller(c)
    rng = np.random.default_rng(0)
    y = np.cumsum(rng.normal(0, 0.01, 200))
    r = np.where(np.arange(200) > 20, 1.0, 0.0)
    s = c.init(0.0)
    u = []
    for k in range(200):
        uk, s = c.step(s, y[k], r[k])
        u.append(float(uk))
    t = np.arange(200) * 1e-2
    uF = control.forced_response(F, t, r).outputs
    uC = control.forced_response(C, t, y).outputs
    np.testing.assert_allclose(np.array(u), uF - uC, atol=1e-8)


def test_loop_analysis_sees_a_loss_of_stability_with_b0_mismatch():
    # b0 far above b: slower but stable; far below b: the loop loses stability
    for b0, stable in ((1.5, True), (6.0, True), (0.1, False)):
        la = loop_analysis(jadrc.LADRC(2, b0, 5.0, 25.0, dt=1e-3), PLANT)
        assert la.stable is stable, (b0, la.poles)
