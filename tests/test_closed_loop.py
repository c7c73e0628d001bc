"""Closed-loop reference tests: closed forms and the dissertation's claims (ch. 3-4)."""

import math

import jax
import numpy as np
import pytest

import jadrc
from jadrc.plants import ChainPlant, Nonlinear37
from jadrc.signals import PulseTrain, Sine, SmoothStep, Step

FIG1_DISTURBANCE = PulseTrain(amplitude=20.0, period=4.0, width=0.05, delay=4.0, bipolar=True)


def _integrator_plant(n, b):
    return ChainPlant(n, lambda x, w, t, p: 0.0 * x[0], b=b)


def _analytic_error(n, wc, t):
    # (s + wc)^n e = 0, e(0) = 1, e'(0) = ... = 0
    return np.exp(-wc * t) * sum((wc * t) ** j / math.factorial(j) for j in range(n))


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_matched_plant_gives_analytic_response_continuous(n):
    wc, b = 3.0, 2.0
    ctrl = jadrc.LADRC(n, b0=b, wc=wc, wo=10.0)
    res = jadrc.simulate(_integrator_plant(n, b), ctrl, t_final=4.0, reference=Step(0.0, 1.0),
                         dt=1e-3)
    t = np.asarray(res.t)
    np.testing.assert_allclose(1.0 - np.asarray(res.y[:, 0]), _analytic_error(n, wc, t),
                               atol=1e-10)
    # matched ESO start: the estimate equals the state, fhat stays 0
    np.testing.assert_allclose(res.xhat[:, :n], res.x, atol=1e-10)
    np.testing.assert_allclose(res.xhat[:, n], 0.0, atol=1e-10)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_matched_plant_discrete_is_exact_estimator_and_first_order_in_dt(n):
    wc, b = 3.0, 2.0
    errs = []
    for dt in (2e-3, 1e-3, 5e-4):
        ctrl = jadrc.LADRC(n, b0=b, wc=wc, wo=10.0, dt=dt)
        res = jadrc.simulate(_integrator_plant(n, b), ctrl, t_final=4.0,
                             reference=Step(0.0, 1.0))
        # the ZOH current observer is exact for the matched sampled plant
        np.testing.assert_allclose(res.xhat[:, :n], res.x, atol=1e-9)
        t = np.asarray(res.t)
        errs.append(np.abs(1.0 - np.asarray(res.y[:, 0]) - _analytic_error(n, wc, t)).max())
    slope = np.polyfit(np.log([2e-3, 1e-3, 5e-4]), np.log(errs), 1)[0]
    assert errs[-1] < 1e-3
    assert 0.8 < slope < 1.2, slope  # sampled control: first order in dt


def test_theorem1_known_lipschitz_model_error_vanishes():
    """Th. 1: h known (ESO3) and Lipschitz -> estimation error -> 0 (w = 0, wrong start)."""
    plant = Nonlinear37()
    ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, model=plant.eso_model("complete"))
    res = jadrc.simulate(plant, ctrl, t_final=6.0, reference=Step(1.0), dt=1e-3, x0=[0.3, 0.5])
    err = np.abs(np.asarray(res.x) - np.asarray(res.xhat[:, :2])).max(axis=1)
    ferr = np.abs(np.asarray(res.f[:, 0] - res.xhat[:, 2]))
    assert err[0] == pytest.approx(0.5)  # the ESO starts at [y0, 0, 0]: a wrong start
    assert err[-1000:].max() < 1e-12 and ferr[-1000:].max() < 1e-12
    # without model information the error does not vanish while f varies
    ctrl1 = jadrc.LADRC(2, 1.0, 4.5, 20.0)
    res1 = jadrc.simulate(plant, ctrl1, t_final=6.0, reference=Step(1.0), dt=1e-3, x0=[0.3, 0.5])
    ferr1 = np.abs(np.asarray(res1.f[:, 0] - res1.xhat[:, 2]))
    assert ferr1[1000:2500].max() > 1e3 * ferr[1000:2500].max()


@pytest.mark.parametrize("dt", [None, 1e-4])
def test_theorem2_estimation_error_falls_with_wo(dt):
    """Th. 2 (4.26): bounded h -> |f - fhat| ~ 1/wo, |y - yhat| ~ 1/wo^(n+1) (n = 2)."""
    plant = Nonlinear37()
    wos = np.array([10.0, 20.0, 40.0, 80.0, 160.0])
    ef, ey = [], []
    for wo in wos:
        ctrl = jadrc.LADRC(2, 1.0, 2.0, wo, dt=dt)
        res = jadrc.simulate(plant, ctrl, t_final=5.0, reference=SmoothStep(1.0, 1.0, 0.5),
                             disturbance=Sine(1.0, 2.0), dt=1e-4 if dt is None else None)
        late = np.asarray(res.t) > 2.0
        ef.append(np.abs(np.asarray(res.f[late, 0] - res.xhat[late, 2])).max())
        ey.append(np.abs(np.asarray(res.x[late, 0] - res.xhat[late, 0])).max())
    assert np.all(np.diff(ef) < 0) and np.all(np.diff(ey) < 0)
    slope_f = np.polyfit(np.log(wos), np.log(ef), 1)[0]
    slope_y = np.polyfit(np.log(wos), np.log(ey), 1)[0]
    assert -1.35 < slope_f < -0.8, slope_f
    assert -3.5 < slope_y < -2.7, slope_y


def _fig1_runs():
    plant = Nonlinear37()
    out = {}
    for level in ("none", "partial", "complete"):
        ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3, model=plant.eso_model(level))
        out[level] = jadrc.simulate(plant, ctrl, t_final=8.0, reference=Step(1.0),
                                    disturbance=FIG1_DISTURBANCE, window=(4.0, 8.0))
    return out


def test_fig1_fig2_ordering_and_ranges():
    runs = _fig1_runs()

    def rms(r, i):
        truth = r.f[:, 0] if i == 2 else r.x[:, i]
        return float(np.sqrt(np.mean((np.asarray(truth) - np.asarray(r.xhat[:, i])) ** 2)))

    for i in range(3):
        e1, e2, e3 = (rms(runs[k], i) for k in ("none", "partial", "complete"))
        assert e1 > 1.3 * e2, (i, e1, e2)  # ESO1 error > ESO2
        assert abs(e2 - e3) < 0.05 * e2, (i, e2, e3)  # ESO2 ~ ESO3 ("almost overlapped")
    r1 = runs["none"]
    # Fig. 1 axis ranges: y error within 0.02, y' error within 2, f error within 50
    assert np.abs(np.asarray(r1.x[:, 0] - r1.xhat[:, 0])).max() < 0.02
    assert np.abs(np.asarray(r1.x[:, 1] - r1.xhat[:, 1])).max() < 2.0
    assert np.abs(np.asarray(r1.f[:, 0] - r1.xhat[:, 2])).max() < 50.0
    # Fig. 2: the output goes to 1, tracking error within 0.5 after the step, |u| within 50
    for r in runs.values():
        assert not bool(r.metrics.diverged)
        assert abs(float(r.y[-1, 0]) - 1.0) < 0.01
        assert np.abs(np.asarray(r.u)).max() < 50.0
    # ... and the tracking error after the disturbance falls with model information
    assert float(runs["none"].metrics.ise[0]) > float(runs["partial"].metrics.ise[0])


def test_fragile_tunings_diverge_and_are_flagged():
    """CASES.md: (4.5, 20) is stable; (6, 20), (5, 25), (7, 18) diverge at 1 kHz."""
    plant = Nonlinear37()
    for (wc, wo), expect in {(4.5, 20.0): False, (6.0, 20.0): True, (5.0, 25.0): True,
                             (7.0, 18.0): True}.items():
        ctrl = jadrc.LADRC(2, 1.0, wc, wo, dt=1e-3)
        res = jadrc.simulate(plant, ctrl, t_final=8.0, reference=Step(1.0),
                             disturbance=FIG1_DISTURBANCE)
        assert bool(res.metrics.diverged) == expect, (wc, wo)
        # never a NaN: trajectories and metrics stay finite
        for leaf in (res.y, res.u, res.xhat, res.metrics.ise, res.metrics.iae):
            assert np.all(np.isfinite(np.asarray(leaf)))
        if expect:
            assert 0.0 < float(res.metrics.t_diverged) < 8.0


def test_saturation_and_anti_windup():
    plant = _integrator_plant(2, 1.0)
    ctrl = jadrc.LADRC(2, 1.0, 5.0, 30.0, dt=1e-3, u_min=-2.0, u_max=2.0)
    res = jadrc.simulate(plant, ctrl, t_final=6.0, reference=Step(0.0, 1.0))
    u = np.asarray(res.u[:, 0])
    assert u.max() <= 2.0 + 1e-12 and u.min() >= -2.0 - 1e-12
    assert float(res.metrics.time_saturated[0]) > 0.1
    # the ESO was fed the applied (clipped) control, so the matched estimate stays exact
    np.testing.assert_allclose(res.xhat[:, :2], res.x, atol=1e-9)
    assert abs(float(res.y[-1, 0]) - 1.0) < 1e-3


def test_step_api_matches_simulate():
    plant = Nonlinear37()
    ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3)
    res = jadrc.simulate(plant, ctrl, t_final=0.05, reference=Step(0.0, 1.0))
    state = ctrl.init(0.0)
    for k in range(10):
        u, state = ctrl.step(state, res.y[k, 0], 1.0)
        assert float(u) == pytest.approx(float(res.u[k, 0]), rel=1e-12, abs=1e-12)


def test_metrics_against_trajectory():
    plant = _integrator_plant(1, 1.0)
    ctrl = jadrc.LADRC(1, 1.0, 2.0, 20.0, dt=1e-3)
    res = jadrc.simulate(plant, ctrl, t_final=5.0, reference=Step(0.5, 1.0))
    t, y, u = (np.asarray(a) for a in (res.t, res.y[:, 0], res.u[:, 0]))
    e = np.where(t >= 0.5, 1.0, 0.0) - y
    m = res.metrics
    np.testing.assert_allclose(m.ise[0], np.sum(e**2) * 1e-3, rtol=1e-10)
    np.testing.assert_allclose(m.iae[0], np.sum(np.abs(e)) * 1e-3, rtol=1e-10)
    np.testing.assert_allclose(m.itae[0], np.sum(t * np.abs(e)) * 1e-3, rtol=1e-10)
    np.testing.assert_allclose(m.total_variation[0], np.sum(np.abs(np.diff(u))) + abs(u[0]),
                               rtol=1e-10)
    np.testing.assert_allclose(m.peak_u[0], np.abs(u).max(), rtol=1e-12)
    np.testing.assert_allclose(m.u_var[0], np.var(u), rtol=1e-8)
    outside = np.abs(y - 1.0) > 0.02
    np.testing.assert_allclose(m.settling_time[0], t[outside].max(), rtol=1e-12)
    assert float(m.overshoot[0]) == pytest.approx(max(0.0, (y.max() - 1.0)), abs=1e-12)


def test_reverse_gradient_keeps_one_state_per_step():
    """Each step is rematerialized under reverse mode: the backward pass stores the loop's
    state per sample (plant 2, ESO 3, the last control and the divergence flags: about 8
    floats), not every intermediate of the step (24 floats per sample without it)."""

    def temp(t_final):
        def loss(wo):
            ctrl = jadrc.LADRC(2, 1.0, 4.5, wo, dt=1e-3)
            return jadrc.simulate(Nonlinear37(), ctrl, t_final=t_final, reference=Step(1.0),
                                  save="metrics").metrics.ise[0]

        return jax.jit(jax.grad(loss)).lower(20.0).compile().memory_analysis().temp_size_in_bytes

    per_sample = (temp(2.0) - temp(1.0)) / 1000
    assert 0 < per_sample <= 12 * 8  # float64 (the tests' precision)


def test_freeze_clips_as_nan_to_num_then_clip_with_fewer_selects():
    """freeze's single NaN select gives nan_to_num-then-clip's values (and gradient) for every
    float, +-inf and NaN included, and keeps the old rule where the limit is not finite."""
    import jax.numpy as jnp

    from jadrc.sim._loop import freeze

    a = jnp.array([0.5, -3.0, 7.0, jnp.inf, -jnp.inf, jnp.nan, 1e300, -0.0])
    old = jnp.full_like(a, 9.0)
    keep = jnp.array([True] * 7 + [False])
    for limit in (2.0, 1e308, math.inf):
        got = freeze(keep, a, old, limit)
        want = jnp.where(keep, jnp.clip(jnp.nan_to_num(a), -limit, limit), old)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
        g = jax.grad(lambda x, lim=limit: jnp.sum(freeze(keep, x, old, lim)))(a)
        gw = jax.grad(lambda x, lim=limit: jnp.sum(
            jnp.where(keep, jnp.clip(jnp.nan_to_num(x), -lim, lim), old)))(a)
        np.testing.assert_array_equal(np.asarray(g), np.asarray(gw))


def test_the_divergence_flag_is_the_divergence_time():
    """A diverging run reports diverged with the time it left the bound, a healthy one neither
    (the loop carries the time alone: NaN until the run diverges)."""
    plant = Nonlinear37()
    bad = jadrc.LADRC(order=2, b0=-1.0, wc=4.5, wo=20.0, dt=0.001)  # the wrong sign: diverges
    good = jadrc.LADRC(order=2, b0=1.0, wc=4.5, wo=20.0, dt=0.001)
    r = jadrc.simulate(plant, bad, reference=Step(t0=0.1), t_final=3.0, save="metrics")
    assert bool(r.metrics.diverged) and 0.1 < float(r.metrics.t_diverged) < 3.0
    r = jadrc.simulate(plant, good, reference=Step(t0=0.1), t_final=3.0, save="metrics")
    assert not bool(r.metrics.diverged) and math.isnan(float(r.metrics.t_diverged))


@pytest.mark.parametrize("substeps", [1, 3])
def test_rk4_stage_times_are_one_rounding_of_the_sample_grid(substeps):
    from jadrc._rk4 import stage_times

    dt = 1e-3
    h = dt / substeps
    k = np.array([0, 1, 999, 3999, 4199, 7999, 123456])
    for i in range(substeps):
        t0, tm, t1 = (np.asarray(a) for a in stage_times(k, i, substeps, dt, np.float64))
        n = (k * substeps + i).astype(np.float64)
        np.testing.assert_array_equal(t0, k * dt if i == 0 else n * h)
        np.testing.assert_array_equal(tm, (n + 0.5) * h)
        np.testing.assert_array_equal(t1, (k + 1) * dt if i == substeps - 1 else (n + 1) * h)
        # a fori_loop's traced index (more than 8 substeps) gives the same times
        traced = jax.jit(lambda k, i: stage_times(k, i, substeps, dt, np.float64))(k, i)
        for a, b in zip(traced, (t0, tm, t1)):
            np.testing.assert_array_equal(np.asarray(a), b)
    # the last stage of a sample ends at the next sample's time, the first starts at its own
    assert np.array_equal(np.asarray(stage_times(k, substeps - 1, substeps, dt, np.float64)[2]),
                          np.asarray(stage_times(k + 1, 0, substeps, dt, np.float64)[0]))


def test_edges_on_the_sample_grid_do_not_depend_on_how_xla_fuses_the_step():
    """The Figs. 1-2 pulse switches at t = 4.0 and 4.2 s, on the 1 ms grid.  RK4's stage time
    ``t + h`` rounded twice, and XLA contracts it into a fused multiply-add or not depending on
    what it folds: with the plant's constants traced or folded into the program the ISE
    differed by 2e-5 (float64), and by 6e-3 under XLA's multi-output fusion.  The stage times
    are now single roundings of the grid: the same result bit for bit."""
    kw = dict(t_final=8.0, reference=Step(1.0, 1.0), disturbance=FIG1_DISTURBANCE,
              save="metrics")
    ctrl = jadrc.LADRC(2, b0=1.0, wc=4.5, wo=20.0, dt=1e-3)
    traced = jadrc.simulate(Nonlinear37(), ctrl, **kw).metrics
    folded = jax.jit(lambda: jadrc.simulate(Nonlinear37(), ctrl, **kw).metrics)()
    for name in ("ise", "iae", "effort", "u_var"):
        np.testing.assert_array_equal(np.asarray(getattr(traced, name)),
                                      np.asarray(getattr(folded, name)), err_msg=name)
