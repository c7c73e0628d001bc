import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc.plants import ChainPlant, LTIPlant, MotionStage, Nonlinear37
from jadrc.signals import (
    Constant,
    PulseTrain,
    Ramp,
    Sine,
    SmoothStep,
    Stack,
    Step,
    Steps,
    WhiteNoise,
)


def test_smoothstep_derivatives_are_exact_and_smooth():
    s = SmoothStep(t0=1.0, duration=2.0, amplitude=3.0, initial=1.0, smoothness=3)
    d = np.asarray(s.derivatives(2.0, 3))  # midpoint
    assert d[0] == pytest.approx(1.0 + 1.5)
    # numerical derivative check of the first derivative
    h = 1e-6
    assert d[1] == pytest.approx((float(s(2.0 + h)) - float(s(2.0 - h))) / (2 * h), rel=1e-6)
    for t in (1.0, 3.0):  # derivatives 1..3 vanish at both ends
        np.testing.assert_allclose(s.derivatives(t, 3)[1:], 0.0, atol=1e-12)
    assert float(s(10.0)) == pytest.approx(4.0) and float(s(0.0)) == pytest.approx(1.0)


def test_step_ramp_sine_steps_values_and_derivatives():
    np.testing.assert_allclose(Step(1.0, 2.0).derivatives(1.5, 2), [2.0, 0.0, 0.0])
    assert float(Step(1.0, 2.0)(0.5)) == 0.0
    np.testing.assert_allclose(Ramp(1.0, 3.0).derivatives(2.0, 2), [3.0, 3.0, 0.0])
    w = 2.0
    np.testing.assert_allclose(Sine(1.5, w).derivatives(0.3, 2),
                               [1.5 * np.sin(w * 0.3), 1.5 * w * np.cos(w * 0.3),
                                -1.5 * w**2 * np.sin(w * 0.3)], rtol=1e-12)
    s = Steps([1.0, 2.0], [0.5, 0.8], initial=0.1)
    assert [float(s(t)) for t in (0.0, 1.0, 1.5, 2.5)] == pytest.approx([0.1, 0.5, 0.5, 0.8])
    v = Stack([Constant(1.0), Ramp(0.0, 2.0)])
    assert v.derivatives(1.0, 1).shape == (2, 2)
    np.testing.assert_allclose(v.derivatives(1.0, 1), [[1.0, 2.0], [0.0, 2.0]])
    np.testing.assert_allclose((Step(0.0, 1.0) + 2.0 * Constant(1.0))(1.0), 3.0)


def test_pulse_train_like_the_dissertation():
    p = PulseTrain(amplitude=20.0, period=4.0, width=0.05, delay=4.0, bipolar=True)
    t = np.arange(0, 16, 0.01)
    v = np.asarray(jax.vmap(p)(jnp.asarray(t)))
    assert np.all(v[t < 4.0] == 0.0)
    on = (t >= 4.0) & (t < 4.2 - 1e-9)
    assert np.all(v[on] == 20.0)
    assert np.all(v[(t >= 8.0) & (t < 8.19)] == -20.0)  # bipolar: the next pulse is negative
    assert np.all(v[(t > 4.21) & (t < 7.99)] == 0.0)
    assert np.mean(v != 0) == pytest.approx(0.05 * 12 / 16, abs=0.01)


def test_white_noise_psd_gives_variance_psd_over_dt():
    dt, psd = 1e-3, 2.5e-4
    n = WhiteNoise(psd=psd)
    key = jax.random.PRNGKey(1)
    samples = np.asarray(jax.vmap(lambda k: n.sample(key, k, dt))(jnp.arange(200_000)))
    assert np.var(samples) == pytest.approx(psd / dt, rel=0.02)
    assert abs(np.mean(samples)) < 5 * np.sqrt(psd / dt / 200_000)
    # reproducible, and independent of how the run is chunked
    assert float(n.sample(key, 17, dt)) == float(n.sample(key, 17, dt))
    assert float(WhiteNoise(std=0.3).sample_std(dt)) == pytest.approx(0.3)


def test_noise_enters_measurement_and_is_reproducible():
    plant = Nonlinear37()
    ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3)
    kw = dict(t_final=2.0, reference=Step(0.5), noise=WhiteNoise(std=0.01))
    a = jadrc.simulate(plant, ctrl, key=jax.random.PRNGKey(5), **kw)
    b = jadrc.simulate(plant, ctrl, key=jax.random.PRNGKey(5), **kw)
    c = jadrc.simulate(plant, ctrl, key=jax.random.PRNGKey(6), **kw)
    np.testing.assert_array_equal(a.u, b.u)
    assert np.abs(np.asarray(a.u - c.u)).max() > 0
    assert np.std(np.asarray(a.y_meas - a.y)) == pytest.approx(0.01, rel=0.1)


@pytest.mark.parametrize("opts", [dict(), dict(checkpoint=True), dict(save_every=3)])
def test_noise_drawn_per_block_is_the_per_sample_draw(opts):
    # the loop draws a block's noise at once; sample k must still be noise.sample(key, k), in
    # every block layout (one block, ~sqrt(T) checkpoint blocks, groups of save_every) and
    # across padding (1001 samples fill none of them exactly)
    plant = Nonlinear37()
    ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3)
    noise, key = WhiteNoise(std=0.01), jax.random.PRNGKey(3)
    res = jadrc.simulate(plant, ctrl, t_final=1.001, reference=Step(0.5), noise=noise, key=key,
                         **opts)
    ks = np.arange(1001)[::opts.get("save_every", 1)]
    want = np.array([float(noise.sample(key, int(k), 1e-3, (1,))[0]) for k in ks[:40]])
    got = np.asarray(res.y_meas - res.y)[:, 0]
    assert got.shape == (len(ks),)
    np.testing.assert_allclose(got[:40], want, rtol=1e-9, atol=1e-15)
    want_last = float(noise.sample(key, int(ks[-1]), 1e-3, (1,))[0])
    assert got[-1] == pytest.approx(want_last, rel=1e-9, abs=1e-15)


def test_total_disturbance_of_eq37_is_the_true_f():
    plant = Nonlinear37()
    ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3)
    res = jadrc.simulate(plant, ctrl, t_final=6.0, reference=Step(1.0),
                         disturbance=PulseTrain(20.0, 4.0, 0.05, 4.0))
    x, w = np.asarray(res.x), np.asarray(res.w[:, 0])
    np.testing.assert_allclose(res.f[:, 0], x[:, 1] ** 3 + x[:, 0] + w, rtol=1e-12, atol=1e-12)
    # b0 != b: f contains (b - b0) u
    ctrl2 = jadrc.LADRC(2, 0.8, 4.5, 20.0, dt=1e-3)
    res2 = jadrc.simulate(plant, ctrl2, t_final=1.0, reference=Step(0.1))
    x2 = np.asarray(res2.x)
    np.testing.assert_allclose(res2.f[:, 0], x2[:, 1] ** 3 + x2[:, 0] + 0.2 * res2.u[:, 0],
                               rtol=1e-12, atol=1e-12)


def test_lti_from_tf_matches_closed_form_step():
    # G = 2 / (s^2 + 3 s + 2) = 2/((s+1)(s+2)); unit step response 1 - 2 e^-t + e^-2t
    plant = LTIPlant.from_tf([2.0], [1.0, 3.0, 2.0])
    assert plant.relative_degree() == (2,)

    class OpenLoop(jadrc.LADRC):  # unity input, the ESO just watches
        def control(self, xhat, r):
            return 1.0 + 0.0 * xhat[0]

    ctrl = OpenLoop(2, 2.0, 1.0, 10.0, dt=1e-3)
    res = jadrc.simulate(plant, ctrl, t_final=3.0, substeps=2)
    t = np.asarray(res.t) + 1e-3  # y_k is sampled before the step: compare y(t_k) shifted
    np.testing.assert_allclose(res.y[1:, 0], (1 - 2 * np.exp(-t) + np.exp(-2 * t))[:-1],
                               atol=1e-10)


def test_lti_mimo_and_chain_plant():
    plant = LTIPlant.from_tf_matrix([[[1.0], [2.0]], [[0.5], [1.0]]],
                                    [[[1.0, 1.0], [2.0, 1.0]], [[1.0, 3.0], [1.0, 1.0]]])
    assert (plant.n_outputs, plant.n_inputs, plant.n_states) == (2, 2, 4)
    x = jnp.ones(4)
    u = jnp.array([1.0, -1.0])
    # DC gains K_ij = -C A^-1 B = num(0)/den(0)
    A, B, C = (np.asarray(m) for m in (plant.A, plant.B, plant.C))
    np.testing.assert_allclose(-C @ np.linalg.solve(A, B), [[1.0, 2.0], [0.5 / 3.0, 1.0]],
                               rtol=1e-12)
    assert plant.dynamics(0.0, x, u, jnp.zeros(2)).shape == (4,)
    assert plant.output(x).shape == (2,)
    cp = ChainPlant(3, lambda x, w, t, p: -p["a"] * x[2] + w[0], b=2.0, params={"a": 0.5})
    np.testing.assert_allclose(cp.dynamics(0.0, jnp.array([1.0, 2.0, 3.0]), jnp.array([1.0]),
                                           jnp.array([0.25])), [2.0, 3.0, -1.5 + 0.25 + 2.0])


def test_motion_stage_nominal_gain_and_dead_zone():
    p = MotionStage()
    assert float(p.b) == pytest.approx(25.0)
    assert float(MotionStage(inertia_scale=2.0).b) == pytest.approx(12.5)
    zero = jnp.zeros(1)
    # inside the dead zone nothing moves; outside, b (u - 0.5)
    np.testing.assert_allclose(p.dynamics(0.0, jnp.zeros(2), jnp.array([0.4]), zero), [0, 0])
    np.testing.assert_allclose(p.dynamics(0.0, jnp.zeros(2), jnp.array([1.5]), zero),
                               [0, 25.0], rtol=1e-12)
    # Fig. 4: ESO compensation makes the stage an ideal double integrator
    assert float(p.peak_torque) == pytest.approx(1.5)


def test_noisy_batch_holds_little_memory_per_run():
    """Each run of a vmapped batch with its own noise key holds its block of drawn noise (and
    the hash's intermediates) while the block runs: the block stays small, so a million runs
    fit (float64: 0.4 KB per run drawn per sample, 0.9 KB in blocks of 16, 10 KB in blocks of
    256)."""
    def run(key):
        ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3)
        return jadrc.simulate(Nonlinear37(), ctrl, t_final=10.0, reference=Step(1.0),
                              noise=WhiteNoise(std=0.01), key=key, save="metrics").metrics.ise

    keys = jax.random.split(jax.random.PRNGKey(0), 512)
    stats = jax.jit(jax.vmap(run)).lower(keys).compile().memory_analysis()
    assert stats.temp_size_in_bytes / 512 <= 2048
