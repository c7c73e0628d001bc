"""Identification that chooses its model (`jadrc.analysis.process_id`), logger CSVs, and the
spec that `jadrc autotune --from-step` builds."""

import json
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from scipy import signal

from jadrc.analysis.identify import load_step_csv
from jadrc.analysis.process_id import identify_process, simulate_model
from jadrc.tune.from_step import simc_equivalent_start, spec_from_fit

DT = 0.1


def truth(num, den, L, t, u, fine=20):
    """An independent reference: scipy's lsim on a grid ``fine`` times finer, of the recorded
    input held between samples and delayed by ``L``."""
    dt = t[1] - t[0]
    tf = np.arange(0, t[-1] + dt / 2, dt / fine)
    k = np.floor((tf - L) / dt + 1e-9).astype(int)
    uf = np.where(k >= 0, u[np.clip(k, 0, u.size - 1)], u[0]) - u[0]
    _, yf, _ = signal.lsim((num, den), uf, tf)
    return yf[::fine][: t.size]


def record(kind, noise, seed=0):
    """A step test with a non-ideal input (a 1 s ramp up at t = 5 s, a second step at 70 s,
    input noise) of one of the literature's process types."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, 120, DT)
    u = 0.5 + np.clip((t - 5) / 1.0, 0, 1) + np.where(t >= 70, 0.3, 0.0)
    u = u + 0.002 * rng.standard_normal(t.size)
    num, den, L = PROCESSES[kind]
    y = truth(num, den, L, t, u)
    y = 3.0 + y + noise * np.ptp(y) * rng.standard_normal(t.size)
    return t, u, y


PROCESSES = {
    "fopdt_small_delay": ([2.0], [10.0, 1.0], 1.0),
    "fopdt_large_delay": ([2.0], [5.0, 1.0], 8.0),
    "sopdt": ([1.0], np.polymul([10, 1], [4, 1]), 2.0),
    "integrating": ([0.1], np.polymul([1, 0], [3, 1]), 2.0),
    "nonminimum_phase": (np.array([-3.0, 1.0]), np.polymul([10, 1], [5, 1]), 1.0),
}


def test_simulated_model_is_the_exact_sampled_response_with_a_fractional_delay():
    t = np.arange(0, 40, DT)
    u = np.where(t >= 1.0, 1.0, 0.0) + np.where(t >= 15, -0.4, 0.0)
    for taus, L, integ in (([5.0], 0.37, False), ([6.0, 2.5], 1.23, False), ([3.0], 0.05, True)):
        den = np.poly([-1 / tv for tv in taus]) * np.prod(taus)
        if integ:
            den = np.polymul(den, [1, 0])
        ref = truth([2.0], den, L, t, u, fine=100)
        y = simulate_model(2.0, taus, L, u, DT, integrating=integ)
        np.testing.assert_allclose(y, ref, atol=2e-3 * np.ptp(ref))
        # whole samples of delay: equal to scipy's exact ZOH discretization to rounding
        y2 = simulate_model(2.0, taus, 1.2, u, DT, integrating=integ)
        num_d, den_d, _ = signal.cont2discrete(([2.0], den), DT, method="zoh")
        w = np.concatenate([np.zeros(12), u[:-12]])
        ref2 = signal.lfilter(np.ravel(num_d), den_d, w)
        np.testing.assert_allclose(y2, ref2, atol=1e-9 * np.ptp(ref2))


@pytest.mark.parametrize("noise", [0.01, 0.05])
def test_the_chosen_model_and_its_parameters_on_literature_processes(noise):
    expect = {"fopdt_small_delay": ("fopdt", 2.0, 10.0, 1.0),
              "fopdt_large_delay": ("fopdt", 2.0, 5.0, 8.0),
              "sopdt": ("sopdt", 1.0, 10.0, 2.0),
              "integrating": ("ipdt", 0.1, None, None),
              "nonminimum_phase": ("sopdt", 1.0, None, None)}
    for name, (kind, K, T, L) in expect.items():
        t, u, y = record(name, noise)
        fit = identify_process(t, u, y)
        b = fit.best
        assert b.kind == kind, (name, noise, {k: m.bic for k, m in fit.candidates.items()})
        assert abs(b.K - K) <= 0.03 * abs(K), (name, b.K)
        if T is not None:
            # within 6 % / 0.1 L + 0.2 s, or (at 5 % noise, where a second lag and the dead
            # time trade off) within 4 standard errors, which must stay small
            sd_t, sd_l = b.std["tau.1"], b.std["dead_time"]
            assert sd_t <= 0.1 * T and sd_l <= 0.25 * L + 0.1, (name, b.std)
            assert abs(b.tau[0] - T) <= max(0.06 * T, 4 * sd_t), (name, b.tau, b.std)
            assert abs(b.dead_time - L) <= max(0.1 * L + 0.2, 4 * sd_l), (name, b.dead_time)
        if name == "integrating":  # the apparent dead time L + T is what a step test shows
            # (5 % of a ramp's range is a lot of noise: 0.6 in y here)
            assert abs(b.dead_time + sum(b.tau) - 5.0) <= (0.3 if noise < 0.02 else 0.8)
        if name == "nonminimum_phase":  # the inverse response shows up as extra dead time
            assert b.dead_time > 2.5
        assert not b.problems(), (name, b.problems())
        assert b.residual_ratio < 1.2
        assert 0.5 < b.noise_std / (noise * np.ptp(y - 3.0)) < 1.6


def test_poor_fits_are_named():
    t, u, _ = record("sopdt", 0.01)
    rng = np.random.default_rng(3)
    b = identify_process(t, u, rng.standard_normal(t.size)).best
    assert any("does not respond" in p for p in b.problems())
    # an oscillating process that no candidate describes
    y = 3.0 + truth([1.0], [25.0, 1.0, 1.0], 1.0, t, u) + 0.002 * rng.standard_normal(t.size)
    b = identify_process(t, u, y).best
    assert any("misses part of the response" in p for p in b.problems()), b.problems()
    with pytest.raises(ValueError, match="uniformly sampled"):
        tt = t.copy()
        tt[50:] += 0.5
        identify_process(tt, u, y)
    with pytest.raises(ValueError, match="constant"):
        identify_process(t, np.ones_like(t), y)
    with pytest.raises(ValueError, match="allowed: fopdt, sopdt, ipdt"):
        identify_process(t, u, y, models=("foo",))


def test_logger_csvs(tmp_path):
    t, u, y = record("fopdt_small_delay", 0.01)
    p = tmp_path / "noheader.csv"
    np.savetxt(p, np.column_stack([t, u, y]), delimiter="\t")
    t2, u2, y2 = load_step_csv(p)
    np.testing.assert_allclose(y2, y, rtol=1e-12)
    p = tmp_path / "index.csv"
    np.savetxt(p, np.column_stack([np.arange(t.size) + 100, u, y]), delimiter=";",
               header="sample;u;y", comments="")
    with pytest.raises(ValueError, match="missing column"):
        load_step_csv(p)
    t3, _, _ = load_step_csv(p, dt=DT, columns=["sample", "u", "y"])
    np.testing.assert_allclose(t3, t, atol=1e-9)
    p = tmp_path / "two.csv"
    np.savetxt(p, np.column_stack([u, y]), delimiter=",")
    with pytest.raises(ValueError, match="needs the sample time --dt"):
        load_step_csv(p)
    t4, u4, _ = load_step_csv(p, dt=DT)
    np.testing.assert_allclose(t4, t, atol=1e-9)
    p = tmp_path / "logger.csv"
    p.write_text("# exported by a logger\nTime,Valve,Level,Temp\n"
                 + "".join(f"{a},{b},{c},20\n" for a, b, c in zip(t, u, y)))
    t5, u5, y5 = load_step_csv(p, columns=["Time", "Valve", "3"])
    np.testing.assert_allclose(y5, y)
    p.write_text("Time,Valve,Level\n0,0,1\n0.1,0,x\n")
    with pytest.raises(ValueError, match="row 3, column 'Level'"):
        load_step_csv(p, columns=["1", "2", "3"])
    with pytest.raises(ValueError, match="no column named 'flow'"):
        load_step_csv(p, columns=["Time", "flow", "Level"])


def test_spec_from_fit_is_a_valid_tuning_spec_with_a_simc_start():
    from jadrc.config.spec import parse_spec

    for name in ("fopdt_small_delay", "sopdt", "integrating"):
        t, u, y = record(name, 0.01)
        fit = identify_process(t, u, y)
        text = spec_from_fit(fit, "x.csv", ms=1.6)
        data = tomllib.loads(text)
        spec = parse_spec(data, "gen", tables=("tune",))
        assert spec.tune.robustness.ms == 1.6 and spec.tune.robust.samples == 4
        # the default tuner (its local stage takes the Ms bound as a constraint), the setpoint
        # and the load step as separate scenarios, the 2-DOF setpoint path tuned
        assert spec.tune.optimizer == "auto" and "optimizer" not in data["tune"]
        assert [sc.name for sc in spec.scenarios] == ["setpoint", "load"]
        assert "r_tau" in spec.tune.params and float(spec.controller.r_tau) > 0
        lo, hi = spec.tune.bounds["wo"]
        assert hi == pytest.approx(1.0 / DT)  # wo up to the sampled loop's limit
        assert set(spec.tune.robust.vary) >= {"K", "dead_time", "tau.1"}
        assert data["controller"]["input_delay"] == pytest.approx(
            round(fit.best.dead_time / DT) * DT)
        assert data["plant"].get("integrating", False) is (name == "integrating")
    # order 1: the LADRC start has SIMC's PI as its continuous equivalent
    t, u, y = record("fopdt_small_delay", 0.01)
    m = identify_process(t, u, y).best
    s = simc_equivalent_start(m)
    wc, wo, b0 = s["wc"], s["wo"], s["b0"]
    kp = wo * (2 * wc + wo) / (b0 * (2 * wo + wc))
    ki = wc * wo**2 / (b0 * (2 * wo + wc))
    theta = m.dead_time
    assert kp == pytest.approx(m.tau[0] / (m.K * 2 * theta))
    assert kp / ki == pytest.approx(min(m.tau[0], 8 * theta))
    with pytest.raises(ValueError, match="--ms must be > 1"):
        spec_from_fit(identify_process(t, u, y), ms=0.9)


def test_autotune_from_step_cli(tmp_path):
    t, u, y = record("fopdt_small_delay", 0.01)
    data = tmp_path / "step.csv"
    np.savetxt(data, np.column_stack([t, u, y]), delimiter=",", header="t,u,y", comments="")
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "jadrc.cli", "autotune", "--from-step", str(data),
                        "--out", str(out), "--iterations", "2", "--robust-samples", "2",
                        "--no-baselines", "--no-figures", "--quiet", "--ms", "1.8"],
                       capture_output=True, text=True)
    assert p.returncode in (0, 4), p.stderr
    assert "chosen: fopdt" in p.stdout
    spec = tomllib.loads((out / "spec.toml").read_text())
    assert spec["plant"]["type"] == "process" and spec["tune"]["robustness"]["ms"] == 1.8
    ident = json.loads((out / "identify.json").read_text())
    assert ident["kind"] == "fopdt" and abs(ident["K"] - 2.0) < 0.05
    res = json.loads((out / "result.json").read_text())
    ms = res["final"]["robustness"]["ms"]
    assert (p.returncode == 0) == (ms <= 1.8 + 1e-6)
    assert res["spec"]["toml"] == (out / "spec.toml").read_text()
    # the tuned controller exports
    p = subprocess.run([sys.executable, "-m", "jadrc.cli", "export", str(out / "result.json"),
                        "--format", "json", "--out", str(tmp_path / "x")],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    d = json.loads((tmp_path / "x" / "jadrc_controller.json").read_text())
    assert d["order"] == 1 and d["delay_steps"] == round(ident["dead_time"] / DT)
    assert d["tuning"]["wc"] == pytest.approx(res["final"]["params"]["wc"])
    # a spec and --from-step together are refused
    p = subprocess.run([sys.executable, "-m", "jadrc.cli", "autotune", str(out / "spec.toml"),
                        "--from-step", str(data)], capture_output=True, text=True)
    assert p.returncode == 2 and "not both" in p.stderr
