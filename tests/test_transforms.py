"""jit / vmap / grad / jacfwd / checkpoint / dtype behaviour of the closed loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc.plants import MotionStage, Nonlinear37
from jadrc.signals import PulseTrain, Step, WhiteNoise

DIST = PulseTrain(20.0, 4.0, 0.05, 1.0)


def _ise(wc, wo, b0, *, t_final=2.0, checkpoint=False, a3=1.0):
    plant = Nonlinear37(a3=a3)
    ctrl = jadrc.LADRC(2, b0, wc, wo, dt=1e-3)
    res = jadrc.simulate(plant, ctrl, t_final=t_final, reference=Step(0.2), disturbance=DIST,
                         save="metrics", checkpoint=checkpoint)
    return res.metrics.ise[0] + 1e-3 * res.metrics.effort[0]


def _fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def _diverged(wc, wo, b0, a3=1.0):
    plant = Nonlinear37(a3=a3)
    ctrl = jadrc.LADRC(2, b0, wc, wo, dt=1e-3)
    return bool(jadrc.simulate(plant, ctrl, t_final=2.0, reference=Step(0.2), disturbance=DIST,
                               save="metrics").metrics.diverged)


@pytest.mark.parametrize("b0, diverges", [(0.8, False), (1.2, True)])
def test_gradients_match_central_differences(b0, diverges):
    # b0 = 1.2 diverges at t = 0.56 s: its ISE is the documented constant penalty (zero
    # gradient, and finite differences agree); the effort before the divergence still has one
    assert _diverged(4.5, 20.0, b0) == diverges
    p = jnp.array([4.5, 20.0, b0])

    def f(v):
        return _ise(v[0], v[1], v[2])

    g_rev = np.asarray(jax.grad(f)(p))
    g_fwd = np.asarray(jax.jacfwd(f)(p))
    np.testing.assert_allclose(g_rev, g_fwd, rtol=1e-9)
    for i, h in enumerate((1e-5, 1e-4, 1e-6)):
        e = jnp.zeros(3).at[i].set(1.0)
        fd = float(_fd(lambda s, e=e: f(p + s * e), 0.0, h))
        # (diverging: what is left is the effort before the divergence, whose growth there makes
        # the central difference itself less accurate)
        assert g_rev[i] == pytest.approx(fd, rel=1e-4 if diverges else 1e-5, abs=1e-9), \
            (i, g_rev[i], fd)
    assert np.all(np.abs(g_rev) > 0)


@pytest.mark.parametrize("b0", [0.8, 1.0])  # 1.0 diverges at t = 1.4 s, 0.8 does not
def test_gradient_wrt_plant_parameter_and_checkpoint_equivalence(b0):
    g = jax.grad(lambda a: _ise(4.5, 20.0, b0, a3=a))(1.0)
    fd = _fd(lambda a: _ise(4.5, 20.0, b0, a3=a), 1.0, 1e-6)
    assert float(g) == pytest.approx(float(fd), rel=1e-5)
    gp = jax.grad(lambda v: _ise(v[0], v[1], v[2]))(jnp.array([4.5, 20.0, b0]))
    gc = jax.grad(lambda v: _ise(v[0], v[1], v[2], checkpoint=True))(jnp.array([4.5, 20.0, b0]))
    np.testing.assert_allclose(gp, gc, rtol=1e-10)


def test_gradient_of_motion_stage_with_dead_zone_and_limits():
    def f(v):
        plant = MotionStage(inertia_scale=v[3])
        ctrl = jadrc.LADRC(2, v[2], v[0], v[1], dt=1e-3, u_min=-3.5, u_max=3.5)
        r = jadrc.simulate(plant, ctrl, t_final=1.0, reference=Step(0.0, 1.0), save="metrics")
        return r.metrics.iae[0]

    p = jnp.array([20.0, 80.0, 25.0, 1.5])
    g = np.asarray(jax.grad(f)(p))
    for i, h in enumerate((1e-5, 1e-5, 1e-5, 1e-6)):
        e = jnp.zeros(4).at[i].set(1.0)
        fd = float(_fd(lambda s, e=e: f(p + s * e), 0.0, h))
        assert g[i] == pytest.approx(fd, rel=1e-4, abs=1e-8), (i, g[i], fd)


def test_vmap_equals_loop():
    # (3.5, 1.1) and (6, 1) diverge on this fragile plant: they must not poison the batch
    wcs = jnp.array([3.0, 4.5, 3.5, 6.0])
    b0s = jnp.array([0.9, 1.0, 1.1, 1.0])

    def run(wc, b0):
        plant = Nonlinear37()
        ctrl = jadrc.LADRC(2, b0, wc, 20.0, dt=1e-3)
        return jadrc.simulate(plant, ctrl, t_final=8.0, reference=Step(1.0),
                              disturbance=PulseTrain(20.0, 4.0, 0.05, 4.0), save="metrics",
                              noise=WhiteNoise(std=1e-3), key=jax.random.PRNGKey(3)).metrics

    batched = jax.vmap(run)(wcs, b0s)
    for i in range(len(wcs)):
        single = run(wcs[i], b0s[i])
        for name in ("ise", "iae", "effort", "u_var", "diverged", "settling_time"):
            np.testing.assert_allclose(getattr(batched, name)[i], getattr(single, name),
                                       rtol=1e-10, err_msg=name)
    assert np.asarray(batched.diverged).tolist() == [False, False, True, True]
    assert np.all(np.isfinite(np.asarray(batched.ise)))


def test_vmap_over_plant_pytree():
    plants = jax.vmap(lambda s: MotionStage(inertia_scale=s))(jnp.array([0.5, 1.0, 2.0]))
    ctrl = jadrc.LADRC(2, 25.0, 50.0, 100.0, dt=1e-3, u_min=-3.5, u_max=3.5)
    res = jax.vmap(lambda p: jadrc.simulate(p, ctrl, t_final=1.0, reference=Step(0.0, 1.0)))(
        plants)
    assert res.y.shape == (3, 1000, 1)
    single = jadrc.simulate(MotionStage(inertia_scale=2.0), ctrl, t_final=1.0,
                            reference=Step(0.0, 1.0))
    np.testing.assert_allclose(res.y[2], single.y, rtol=1e-12)


def test_no_recompilation_when_values_change():
    traces = []

    @jax.jit
    def f(wc, wo, b0, inertia, amp):
        traces.append(1)
        plant = MotionStage(inertia_scale=inertia)
        ctrl = jadrc.LADRC(2, b0, wc, wo, dt=1e-3, u_min=-3.5, u_max=3.5)
        return jadrc.simulate(plant, ctrl, t_final=0.5, reference=Step(0.0, amp),
                              save="metrics").metrics.ise

    for vals in [(50.0, 100.0, 25.0, 1.0, 1.0), (40.0, 150.0, 20.0, 2.0, 0.5),
                 (30.0, 90.0, 30.0, 0.7, 2.0)]:
        f(*vals)
    assert len(traces) == 1
    # the public entry point (no user jit) caches too: new values -> no new trace
    calls = []

    class CountingStage(MotionStage):
        def dynamics(self, t, x, u, w):
            calls.append(1)  # runs only while tracing
            return super().dynamics(t, x, u, w)

    def run(wc, inertia):
        return jadrc.simulate(CountingStage(inertia_scale=inertia),
                              jadrc.LADRC(2, 25.0, wc, 3 * wc, dt=1e-3), t_final=0.2,
                              reference=Step(0.0, 1.0), save="metrics").metrics.ise

    run(10.0, 1.0)
    n_first = len(calls)
    assert n_first > 0
    for wc, inertia in ((11.0, 2.0), (12.0, 0.5), (30.0, 1.5)):
        run(wc, inertia)
    assert len(calls) == n_first


def test_save_every_and_checkpoint_keep_the_same_trajectory():
    plant = Nonlinear37()
    ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3)
    kw = dict(t_final=1.0, reference=Step(0.1), disturbance=DIST)
    full = jadrc.simulate(plant, ctrl, **kw)
    dec = jadrc.simulate(plant, ctrl, save_every=7, **kw)
    ck = jadrc.simulate(plant, ctrl, checkpoint=True, **kw)
    np.testing.assert_allclose(dec.y, full.y[::7], rtol=1e-12)
    np.testing.assert_allclose(dec.t, full.t[::7], rtol=1e-12)
    np.testing.assert_allclose(ck.y, full.y, rtol=1e-12)
    for name in ("ise", "itae", "total_variation"):
        np.testing.assert_allclose(getattr(dec.metrics, name), getattr(full.metrics, name),
                                   rtol=1e-12)
        np.testing.assert_allclose(getattr(ck.metrics, name), getattr(full.metrics, name),
                                   rtol=1e-12)


def test_diverging_candidate_has_finite_gradient():
    g = jax.grad(lambda v: _ise(v[0], v[1], 1.0, t_final=8.0))(jnp.array([6.0, 20.0]))
    assert np.all(np.isfinite(np.asarray(g)))


def test_float32_path():
    with jax.enable_x64(False):
        plant = Nonlinear37()
        ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3)
        res = jadrc.simulate(plant, ctrl, t_final=8.0, reference=Step(1.0),
                             disturbance=PulseTrain(20.0, 4.0, 0.05, 4.0))
        assert res.y.dtype == jnp.float32 and res.xhat.dtype == jnp.float32
        g = jax.grad(lambda wc: jadrc.simulate(
            plant, jadrc.LADRC(2, 1.0, wc, 20.0, dt=1e-3), t_final=2.0, reference=Step(1.0),
            save="metrics").metrics.ise[0])(4.5)
        assert g.dtype == jnp.float32 and np.isfinite(float(g))
        y32 = np.asarray(res.y[:, 0])
    ref = jadrc.simulate(Nonlinear37(), jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3), t_final=8.0,
                         reference=Step(1.0), disturbance=PulseTrain(20.0, 4.0, 0.05, 4.0))
    assert ref.y.dtype == jnp.float64
    np.testing.assert_allclose(y32, ref.y[:, 0], atol=2e-4)


def test_noise_twin_equals_two_separate_runs():
    plant = Nonlinear37()
    ctrl = jadrc.LADRC(2, 1.0, 4.5, 25.0, dt=1e-3)
    kw = dict(t_final=3.0, reference=Step(1.0), key=jax.random.PRNGKey(2))
    noise = WhiteNoise(std=2e-3)
    twin = jadrc.simulate(plant, ctrl, noise=noise, noise_twin=True, **kw)
    clean = jadrc.simulate(plant, ctrl, **kw)
    noisy = jadrc.simulate(plant, ctrl, noise=noise, **kw)
    np.testing.assert_allclose(twin.y, clean.y, rtol=1e-12)  # the main run is noise-free
    np.testing.assert_allclose(twin.metrics.ise, clean.metrics.ise, rtol=1e-12)
    du = np.asarray(noisy.u[:, 0] - clean.u[:, 0])
    np.testing.assert_allclose(twin.metrics.u_noise_var[0], np.var(du), rtol=1e-8)
    np.testing.assert_allclose(twin.metrics.u_noise_tv[0],
                               np.sum(np.abs(np.diff(du))) + abs(du[0]), rtol=1e-8)
    assert float(clean.metrics.u_noise_var[0]) == 0.0


@pytest.mark.parametrize("n", [1, 2, 3])
def test_analytic_noise_to_control_variance_matches_simulation(n):
    from jadrc.analysis import noise_to_control_variance
    from jadrc.plants import ChainPlant

    b0, wc, wo, std = 2.0, 3.0, 15.0, 1e-3
    ctrl = jadrc.LADRC(n, b0, wc, wo, dt=1e-3)
    plant = ChainPlant(n, lambda x, w, t, p: 0.0 * x[0], b=b0)
    res = jadrc.simulate(plant, ctrl, t_final=120.0, noise=WhiteNoise(std=std), noise_twin=True,
                         window=(5.0, 120.0), save="metrics", key=jax.random.PRNGKey(0))
    sim = float(res.metrics.u_noise_var[0]) / std**2
    ana = float(noise_to_control_variance(ctrl))
    assert sim == pytest.approx(ana, rel=0.03)
    # differentiable and increasing in both bandwidths
    g = jax.grad(lambda v: noise_to_control_variance(jadrc.LADRC(n, b0, v[0], v[1], dt=1e-3)))(
        jnp.array([wc, wo]))
    assert np.all(np.asarray(g) > 0)
