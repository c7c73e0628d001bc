"""MEMS gyroscope (ch. 7): plant, noise discretization, DDC, rate estimation, gradients, tuning."""

import importlib.util
import json
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jadrc.apps import gyro
from jadrc.apps.gyro.tune import parse_rate_spec
from jadrc.plants import MEMSGyro
from jadrc.plants.mems import LENGTH_UNIT, MASS

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-7
T = 3e-3  # one horizon (and save_every=10, literal noise) for most runs: one compilation each
LIT = gyro.GyroNoise(units="literal")


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def _run(plant, **kw):
    ctrl = kw.pop("controller", None) or gyro.dissertation_controller(DT)
    est = kw.pop("estimator", None)
    return gyro.simulate_gyro(plant, ctrl, est, **kw)


def test_plant_equations_and_perturbation():
    p = MEMSGyro(f_rate=50.0)
    x = jnp.array([1.0, 2e3, -0.5, 3e2])
    u = jnp.array([0.3, -0.2])
    w = jnp.array([5.0, 7.0])
    t = 1.3e-3
    om = 0.1 * math.sin(2 * math.pi * 50 * t)
    wn, wy, z, zy, wxy, b = 81681.4, 80864.6, 4.5455e-5, 3.125e-4, 6000.0, 0.8338 / 2e-9
    ax = -(2 * z * wn * 2e3 + wn**2 * 1.0 + wxy * -0.5 - 2 * om * 3e2) + b * 0.3 + 5.0
    ay = -(2 * zy * wy * 3e2 + wy**2 * -0.5 + wxy * 1.0 + 2 * om * 2e3) + b * -0.2 + 7.0
    np.testing.assert_allclose(p.dynamics(t, x, u, w), [2e3, ax, 3e2, ay], rtol=1e-12)
    assert float(p.b) == pytest.approx(4.169e8)
    q = MEMSGyro.perturbed()
    ax_q = q.dynamics(0.0, jnp.array([1.0, 0, 0, 0]), jnp.zeros(2), jnp.zeros(2))
    np.testing.assert_allclose(ax_q[1], -(1.1 * wn) ** 2, rtol=1e-12)
    np.testing.assert_allclose(ax_q[3], -1.2 * wxy, rtol=1e-12)


def test_noise_discretization_reproduces_psd():
    n = gyro.GyroNoise()
    key = jax.random.PRNGKey(3)
    ks = jnp.arange(40000)
    for dt in (1e-7, 1e-8):
        w, v = jax.vmap(lambda k, dt=dt: n.sample(key, k, dt))(ks)
        # per-sample variance PSD/dt, i.e. var * dt recovers the two-sided PSD (3 % ~ 4 sigma)
        np.testing.assert_allclose(gyro.measure_psd(w, dt), n.accel_psd(), rtol=0.03)
        np.testing.assert_allclose(gyro.measure_psd(v, dt), n.meas_psd(), rtol=0.03)
        # white: lag-1 autocorrelation ~ 0
        assert abs(np.corrcoef(np.asarray(v[:-1]), np.asarray(v[1:]))[0, 1]) < 0.02
    # the documented scaling: F / (m L) and x / L
    np.testing.assert_allclose(n.accel_psd(), np.array([2.4e-28, 1.63e-27]) / (MASS * LENGTH_UNIT)
                               ** 2, rtol=1e-12)
    np.testing.assert_allclose(n.meas_psd(), 1.49e-27 / LENGTH_UNIT**2, rtol=1e-12)
    lit = gyro.GyroNoise(units="literal", scale=2.0)
    np.testing.assert_allclose(lit.accel_psd(), [4.8e-28, 3.26e-27], rtol=1e-12)
    # inside the loop: y_meas - y is the measurement noise, with the same PSD
    res = _run(MEMSGyro(), t_final=2e-4, noise=n, save_every=1)
    v_loop = np.asarray(res.y_meas[:, 1] - res.x[:, 2])
    assert float(gyro.measure_psd(v_loop, DT)) == pytest.approx(float(n.meas_psd()), rel=0.1)
    with pytest.raises(ValueError, match="units must be one of"):
        gyro.GyroNoise(units="si")
    with pytest.raises(ValueError, match="psd_sense must be >= 0"):
        gyro.GyroNoise(psd_sense=-1.0)


@pytest.fixture(scope="module")
def drive_runs():
    with jax.enable_x64(True):
        out = {}
        for v in ("nominal", "perturbed"):
            plant = MEMSGyro() if v == "nominal" else MEMSGyro.perturbed()
            res = _run(plant, t_final=T, save_every=10, noise=LIT)
            opened = _run(plant, t_final=T, sense_open=True, noise=LIT)
            out[v] = (res, opened)
        return out


def test_drive_amplitude_and_sense_nulling(drive_runs):
    res, opened = drive_runs["nominal"]
    m = res.metrics
    assert not bool(m.diverged)
    # Fig. 15: the amplitude is held at 50 after ~1 ms (with the +-100 limit of Fig. 18)
    assert float(m.drive_amp_err) < 0.005 * 50
    x = np.asarray(res.x)
    t = np.asarray(res.t)
    amp = np.hypot(x[:, 0], x[:, 1] / gyro.DRIVE_FREQUENCY)
    bad = np.nonzero(np.abs(amp - 50) > 0.5)[0]
    assert 0.6e-3 < t[bad[-1] + 1] < 1.1e-3
    assert float(np.max(np.abs(res.u))) <= 100.0 + 1e-9
    # Fig. 16: the sense output is nulled to well under 0.01 % of the uncontrolled amplitude
    assert float(opened.metrics.sense_peak) > 1e-3
    assert float(m.sense_peak) / float(opened.metrics.sense_peak) < 1e-4
    # the controlled drive frequency is the reference's: zero crossings every pi/w
    late = t > 2e-3
    zc = t[late][np.nonzero(np.diff(np.sign(x[late, 0])))[0]]
    np.testing.assert_allclose(np.mean(np.diff(zc)), math.pi / gyro.DRIVE_FREQUENCY, rtol=2e-3)


def test_perturbed_plant_needs_more_than_the_limit(drive_runs):
    # wn + 10 % needs |ud| ~ 117 > 100 to hold A = 50 off resonance: the drive saturates
    res, opened = drive_runs["perturbed"]
    need = 50 * ((1.1 * 81681.4) ** 2 - gyro.DRIVE_FREQUENCY**2) / (0.8338 / 2e-9)
    assert need > 100
    assert float(res.metrics.u_peak_after[0]) == pytest.approx(100.0)
    assert 0.005 * 50 < float(res.metrics.drive_amp_err) < 0.05 * 50
    # without the limit the perturbed drive is held as well as the nominal one
    free = _run(MEMSGyro.perturbed(), t_final=T,
                controller=gyro.dissertation_controller(DT, u_limit=None))
    assert float(free.metrics.drive_amp_err) < 0.005 * 50
    assert float(free.metrics.u_peak_after[0]) == pytest.approx(need, rel=0.02)
    # the sense axis is still nulled
    assert float(res.metrics.sense_peak) / float(opened.metrics.sense_peak) < 1e-3


def _lpf_error(f, tau):
    """Instantaneous error amplitude |1 - H(j 2 pi f)| of the 2-stage LPF."""
    return abs(1 - 1 / (1j * 2 * math.pi * f * tau + 1) ** 2)


@pytest.mark.parametrize("variation", ["nominal", "perturbed"])
def test_rate_estimate_within_tolerance(variation):
    f = 200.0
    plant = MEMSGyro(f_rate=f) if variation == "nominal" else MEMSGyro.perturbed(f_rate=f)
    m = _run(plant, t_final=10e-3, noise=gyro.GyroNoise(units="literal")).metrics
    tau = 6.7e-5
    # amplitude within 2 % ("~1 %" of the dissertation is the amplitude), the lag is the LPF's
    assert abs(float(m.rate_amp) - 0.1) < 0.002
    assert float(m.rate_lag) == pytest.approx(2 * math.atan(2 * math.pi * f * tau), abs=0.005)
    # the instantaneous error is the LPF's |1 - H| (17 % at 200 Hz), plus < 1 % of 0.1 rad/s
    e_lpf = 0.1 * _lpf_error(f, tau)
    assert e_lpf > 0.15 * 0.1
    assert float(m.rate_peak_err) < e_lpf + 0.001
    assert float(m.rate_rms_err) == pytest.approx(e_lpf / math.sqrt(2), rel=0.05)


def test_rate_phase_correction_removes_quadrature_leak():
    # with Omega = 0 the estimate is the quadrature leak through the sense ESO's phase lag
    plant = MEMSGyro(omega0=0.0, f_rate=500.0)  # f_rate: the fit's basis over [1 ms, T]
    base = _run(plant, t_final=T, t_rate=1e-3).metrics
    assert abs(float(base.rate_offset)) > 2e-4
    # qhat ~ wxy A cos(w t - lag): the demodulated offset is -wxy sin(phase + lag) / (2 w), so
    # lag = asin(-2 w offset / wxy), and phase = -lag cancels it
    lag = math.asin(-2 * gyro.DRIVE_FREQUENCY * float(base.rate_offset) / 6000.0)
    # about the continuous ESO's 3 w / wo, plus up to a sample's delay (the discrete ESO)
    assert 3 * gyro.DRIVE_FREQUENCY / 2e7 < lag < 3 * gyro.DRIVE_FREQUENCY / 2e7 + \
        gyro.DRIVE_FREQUENCY * DT
    fixed = _run(plant, t_final=T, t_rate=1e-3, estimator=gyro.RateEstimator(phase=-lag)).metrics
    assert abs(float(fixed.rate_offset)) < 0.05 * abs(float(base.rate_offset))


def test_thermal_noise_floor_matches_closed_form():
    # noise-only run: sense thermal force, physically scaled; Omega_hat = LPF(w_y sin / (A w))
    plant = MEMSGyro(omega0=0.0)
    nz = gyro.GyroNoise(psd_drive=0.0, psd_meas=0.0)
    tau = 6.7e-5
    m = _run(plant, t_final=10e-3, t_rate=2e-3, noise=nz,
             estimator=gyro.RateEstimator(tau=tau)).metrics
    S = float(nz.accel_psd()[1])
    pred = math.sqrt(S / 2 / (4 * tau)) / (50 * gyro.DRIVE_FREQUENCY)
    assert float(m.rate_rms_err) == pytest.approx(pred, rel=0.2)
    assert pred > 0.05 * 0.1  # 10 % of the rate amplitude: physically scaled noise matters


def test_vmap_equals_loop_and_dt_convergence():
    plants = [MEMSGyro(f_rate=500.0), MEMSGyro.perturbed(f_rate=200.0)]  # 500 Hz: a period in T
    ctrl = gyro.dissertation_controller(DT)
    batch = jax.tree.map(lambda *a: jnp.stack(a), *plants)
    mb = jax.vmap(lambda p: gyro.simulate_gyro(p, ctrl, t_final=T).metrics)(batch)
    for i, p in enumerate(plants):
        mi = gyro.simulate_gyro(p, ctrl, t_final=T).metrics
        for a, b in zip(jax.tree.leaves(mi), jax.tree.leaves(mb)):
            np.testing.assert_allclose(np.asarray(b)[i], np.asarray(a), rtol=1e-9, atol=1e-15)
    # halving dt changes the rate metrics by < 1 % (dt = 1e-7 is converged)
    fine = gyro.simulate_gyro(plants[0], gyro.dissertation_controller(DT / 2), t_final=T,
                              t_rate=1e-3)
    coarse = gyro.simulate_gyro(plants[0], ctrl, t_final=T, t_rate=1e-3)
    np.testing.assert_allclose(fine.metrics.rate_rms_err, coarse.metrics.rate_rms_err, rtol=0.01)
    np.testing.assert_allclose(fine.metrics.rate_lag, coarse.metrics.rate_lag, rtol=0.01)


def test_gradients_forward_reverse_checkpoint_fd():
    plant = MEMSGyro(f_rate=200.0)
    ctrl = gyro.dissertation_controller(DT)

    def J(theta, checkpoint):
        tau, wo = jnp.exp(theta[0]), jnp.exp(theta[1])
        c = eqx.tree_at(lambda c: c.wo, ctrl, jnp.stack([ctrl.wo[0], wo]))
        est = gyro.RateEstimator(tau=tau, lead=theta[2] * tau)
        m = gyro.simulate_gyro(plant, c, est, t_final=T, t_rate=1e-3,
                               checkpoint=checkpoint).metrics
        return m.rate_rms_err**2

    th = jnp.array([math.log(6.7e-5), math.log(2e7), 0.3])
    g_rev = jax.grad(J)(th, True)  # checkpointed reverse pass (memory O(sqrt T))
    g_fwd = jax.jacfwd(J)(th, False)  # forward mode, what the tuner uses
    np.testing.assert_allclose(g_fwd, g_rev, rtol=1e-7)
    for i in range(3):
        h = 1e-4
        e = jnp.zeros(3).at[i].set(h)
        fd = (J(th + e, False) - J(th - e, False)) / (2 * h)
        np.testing.assert_allclose(g_rev[i], fd, rtol=2e-4)
    assert all(abs(float(g)) > 0 for g in g_rev)


def test_divergence_is_flagged_not_nan():
    bad = gyro.dissertation_controller(DT, b0=-0.8338 / 2e-9, u_limit=None)  # wrong sign of b0
    m = _run(MEMSGyro(), controller=bad, t_final=T).metrics
    assert bool(m.diverged)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree.leaves(m))


def test_input_errors():
    with pytest.raises(ValueError, match="2-loop jadrc.DDC"):
        gyro.simulate_gyro(MEMSGyro(), object(), t_final=1e-3)
    with pytest.raises(ValueError, match="shorter than two samples"):
        gyro.simulate_gyro(MEMSGyro(), gyro.dissertation_controller(DT), t_final=1e-8)
    with pytest.raises(ValueError, match="tau must be > 0"):
        gyro.RateEstimator(tau=0.0)
    with pytest.raises(ValueError, match="noise must be a jadrc.apps.gyro.GyroNoise"):
        gyro.simulate_gyro(MEMSGyro(), gyro.dissertation_controller(DT), t_final=1e-3, noise=1.0)


def _spec(**tune):
    return {"gyro": {"dt": 1e-7, "t_final": 0.003, "t_rate": 0.001, "frates": [200.0],
                     "plants": ["nominal"], "noise": {"units": "literal"}},
            "tune": {"params": ["tau", "lead"], "iterations": 2, "learning_rate": 0.2, **tune}}


def test_rate_spec_errors():
    with pytest.raises(ValueError, match=r"gyro.dtt: unknown key; allowed: dt, estimator"):
        parse_rate_spec({"gyro": {"dtt": 1e-7}})
    with pytest.raises(ValueError, match="gyro.t_rate: must be below gyro.t_final = 0.005"):
        parse_rate_spec({"gyro": {"t_final": 0.005, "t_rate": 0.01}})
    with pytest.raises(ValueError, match="gyro.noise.units: must be one of 'physical', 'literal'"):
        parse_rate_spec({"gyro": {"noise": {"units": "si"}}})
    with pytest.raises(ValueError, match="tune.params: must be a non-empty list of 'tau'"):
        parse_rate_spec({"gyro": {}, "tune": {"params": ["wc"]}})
    with pytest.raises(ValueError, match="the initial tau = 6.7e-05 is outside"):
        parse_rate_spec({"gyro": {}, "tune": {"params": ["tau"], "bounds": {"tau": [1e-4, 1e-3]}}})
    with pytest.raises(ValueError, match="gyro.plants: must be a non-empty list of 'nominal'"):
        parse_rate_spec({"gyro": {"plants": ["worst"]}})
    s = parse_rate_spec(_spec())
    assert s.params == ("tau", "lead") and s.bounds["lead"] == (0.0, 4.0)


def _write_toml(path, spec):
    g, t = spec["gyro"], spec["tune"]
    lines = ["[gyro]", f"dt = {g['dt']}", f"t_final = {g['t_final']}", f"t_rate = {g['t_rate']}",
             f"frates = {g['frates']}", 'plants = ["nominal"]', "[gyro.noise]",
             'units = "literal"', "[tune]", f"params = {json.dumps(t['params'])}",
             f"iterations = {t['iterations']}", f"learning_rate = {t['learning_rate']}"]
    path.write_text("\n".join(lines) + "\n")


def test_autotune_cli_rate_spec(tmp_path):
    from jadrc.cli import main

    spec = tmp_path / "rate.toml"
    _write_toml(spec, _spec(iterations=3))
    out = tmp_path / "out"
    assert main(["autotune", str(spec), "--out", str(out), "--quiet"]) == 0
    res = json.loads((out / "result.json").read_text())
    assert res["final"]["cost"] < res["initial"]["cost"]
    # the tuned estimator beats the dissertation's on the instantaneous error
    assert (res["final"]["mean_rms_err_pct"]
            < res["baselines"]["dissertation"]["mean_rms_err_pct"])
    assert {"report.md", "loss.png", "rate.png"} <= {p.name for p in out.iterdir()}
    assert "| dissertation | 2 stages |" in (out / "report.md").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text("[gyro]\nframes = [50.0]\n")
    assert main(["autotune", str(bad), "--out", str(out)]) == 2


def test_sims_script_writes_everything(tmp_path):
    spec = importlib.util.spec_from_file_location("mems_gyro", ROOT / "sims" / "mems_gyro.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "mg"
    assert mod.main(["--frate", "200", "--variation", "perturbed", "--t-final", "0.003",
                     "--out", str(out)]) == 0
    tag = "perturbed_200hz"
    d = np.load(out / f"{tag}.npz")
    assert set(d.files) == {"t", "x", "y", "rx", "ud", "us", "omega", "omega_hat"}
    assert d["t"].shape == (3000,)  # 30000 steps, decimated by 10
    m = json.loads((out / f"{tag}_metrics.json").read_text())
    assert m["variation"] == "perturbed" and m["frate"] == 200 and not m["diverged"]
    assert m["sense_residual_pct"] < 0.1
    for fig in ("drive", "sense", "rate", "controls"):
        assert (out / f"{tag}_{fig}.png").stat().st_size > 1000


def test_mems_page_block_runs_and_documents_the_rate_spec():
    import re

    from jadrc.apps.gyro.tune import (
        EST_KEYS,
        GYRO_EXTRA,
        GYRO_KEYS,
        NOISE_KEYS,
        TUNE_EXTRA,
        TUNE_KEYS,
    )

    section = (ROOT / "docs" / "how-to" / "mems.md").read_text()
    block = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    ns = {}
    exec(compile(block, "docs/how-to/mems.md", "exec"), ns)
    assert not bool(ns["m"].diverged) and ns["res"].t.shape == (10000,)
    assert ns["mb"].rate_lag.shape == (3,)
    toml = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    for k in [*GYRO_KEYS, *GYRO_EXTRA, *NOISE_KEYS, *EST_KEYS, *TUNE_KEYS, *TUNE_EXTRA]:
        assert re.search(rf"\b{k}\b", toml), k


def test_new_values_do_not_recompile():
    traces = []
    ctrl = gyro.dissertation_controller(DT)

    @eqx.filter_jit
    def run(plant, ctrl, est):
        traces.append(1)
        return gyro.simulate_gyro(plant, ctrl, est, t_final=T).metrics

    run(MEMSGyro(), ctrl, gyro.RateEstimator())
    c2 = eqx.tree_at(lambda c: c.wo, ctrl, jnp.array([3e6, 1e7]))
    run(MEMSGyro.perturbed(f_rate=123.0), c2, gyro.RateEstimator(tau=3e-5, lead=1e-5, phase=0.1))
    assert len(traces) == 1
    run(MEMSGyro(), ctrl, gyro.RateEstimator(stages=3))  # structure is static: a new trace
    assert len(traces) == 2


@pytest.mark.parametrize("x64", [True, False])
def test_estimator_filter_matches_its_transfer_function(x64):
    # the exactly discretized filter reproduces |F(jw)| of (1 + lead s) N(s) / (tau s + 1)^2, in
    # float64 and float32 (the notch realization is scaled so that its expm is accurate)
    tau, lead, b = 2e-5, 1e-5, 3e4
    w2 = 2 * gyro.DRIVE_FREQUENCY
    with jax.enable_x64(x64):
        for notch in (False, True):
            est = gyro.RateEstimator(tau=tau, lead=lead, notch=notch, notch_width=b)
            Ad, Bd = est.discretize(DT)
            for w in (1257.0, 5e4, w2):
                n = 60000
                t = jnp.arange(n) * DT
                d = jnp.sin(w * t)

                def body(z, dk, Ad=Ad, Bd=Bd, est=est):
                    return jnp.sum(Ad * z, axis=1) + Bd * dk, est.output(z, dk)

                _, y = jax.lax.scan(body, jnp.zeros(est.n_states, d.dtype), d)
                tt, yy = np.asarray(t[n // 2:], float), np.asarray(y[n // 2:], float)
                c = np.linalg.lstsq(np.stack([np.sin(w * tt), np.cos(w * tt)], 1), yy,
                                    rcond=None)[0]
                s = 1j * w
                H = (1 + lead * s) / (tau * s + 1) ** 2
                if notch:
                    H *= (s * s + w2**2) / (s * s + b * s + w2**2)
                # the ZOH input adds a half-sample delay: |H| is unchanged, the depth is ~1e-5
                assert abs(np.hypot(*c) - abs(H)) < (2e-5 if x64 else 2e-4), (notch, w)


def test_diverged_run_errors_are_worst_and_gradients_finite():
    """Issue 17: a diverged gyro run never scores better than a healthy one, and the gradient
    through a diverging run is finite (the guarded step, as in jadrc.sim)."""
    plant = MEMSGyro()
    good = _run(plant, t_final=T).metrics
    bad_ctrl = gyro.dissertation_controller(DT, b0=-0.8338 / 2e-9, u_limit=None)
    bad = _run(plant, controller=bad_ctrl, t_final=T).metrics
    assert bool(bad.diverged) and not bool(good.diverged)
    for name in ("drive_amp_err", "drive_track_err", "sense_peak", "sense_rms",
                 "rate_peak_err", "rate_rms_err"):
        assert float(getattr(bad, name)) > float(getattr(good, name)), name

    def J(log_wo):
        c = eqx.tree_at(lambda c: c.wo, bad_ctrl, jnp.stack([bad_ctrl.wo[0], jnp.exp(log_wo)]))
        m = gyro.simulate_gyro(plant, c, None, t_final=T).metrics
        return m.rate_rms_err + m.sense_rms

    g = jax.grad(J)(jnp.log(2e7))
    assert np.isfinite(float(g)) and float(g) == 0.0  # the penalty is constant in the tuning
