"""Linear analysis of DDC loops over MIMO plants (jadrc.analysis.mimo): a decoupled plant gives
the SISO analysis of each loop; the Wood-Berry elements (dead times as delay lines) match the
plant's own simulated impulse responses; stability agrees with the closed-loop simulation; the
robustness report and the [tune.robustness] constraints use it."""

import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc._rk4 import rk4
from jadrc.analysis.linear import loop_analysis
from jadrc.analysis.mimo import _element_response, ddc_loop_analysis, plant_elements, worst_case
from jadrc.analysis.robustness import robustness_report
from jadrc.control import DDC
from jadrc.plants import LTIPlant, WoodBerry

ROOT = Path(__file__).resolve().parents[1]


def test_decoupled_plant_gives_each_loops_siso_analysis():
    A, B = np.diag([-1.0, -0.5]), np.diag([2.0, 1.0])
    ddc = DDC([1, 1], [2.0, 1.0], [2.0, 1.0], [10.0, 5.0], dt=0.01)
    m = ddc_loop_analysis(ddc, LTIPlant(A, B, np.eye(2)))
    radii = []
    for i in range(2):
        s = loop_analysis(ddc.loop(i), LTIPlant([[A[i, i]]], [[B[i, i]]], [[1.0]]))
        lo = m.loops[i]
        assert lo["ms"] == pytest.approx(s.Ms, rel=1e-9)
        assert lo["mt"] == pytest.approx(s.Mt, rel=1e-9)
        assert lo["noise_gain"] == pytest.approx(s.noise_to_control, rel=1e-9)
        assert lo["phase_margin"] == pytest.approx(s.phase_margin, rel=1e-9)
        assert lo["gain_margin"] == s.gain_margin  # inf: no phase crossover
        radii.append(np.max(np.abs(s.poles)))
    # sigma_max(S) of a diagonal S is the larger |S_ii|, and no scaling changes it; the poles
    # are the loops' together
    assert m.ms == pytest.approx(max(lo["ms"] for lo in m.loops), rel=1e-9)
    assert m.ms_scaled == pytest.approx(m.ms, rel=1e-9)
    assert m.radius == pytest.approx(max(radii), rel=1e-9) and m.stable


def test_wood_berry_elements_equal_the_plants_simulated_impulse_responses():
    dt = 0.2
    plant = WoodBerry(delays=True, dt=dt)
    elems = plant_elements(plant, dt)
    n = 120

    @jax.jit
    def run(j):  # one scan over the samples (an eager Python loop took two minutes)
        def sample(x, k):
            u = jnp.zeros(2).at[j].set(jnp.where(k == 0, 1.0, 0.0))
            xs, ue = plant.sample_input(x, u)
            f = lambda t, z: plant.dynamics(t, z, ue, jnp.zeros(1))  # noqa: E731
            # 20 RK4 substeps: the ZOH solution to ~1e-13
            xs = jax.lax.fori_loop(0, 20, lambda _, z: rk4(f, z, 0.0, dt / 20), xs)
            return xs, plant.output(x)

        return jax.lax.scan(sample, plant.initial_state(), jnp.arange(n))[1]

    for j in range(2):
        y = np.asarray(run(j))
        for i in range(2):
            Ad, bd, c, m = elems[i][j]
            h = np.zeros(n)  # impulse response of c (zI - Ad)^-1 bd z^-m
            for k in range(m + 1, n):
                h[k] = c @ np.linalg.matrix_power(Ad, k - 1 - m) @ bd
            np.testing.assert_allclose(y[:, i], h, rtol=0, atol=1e-9 * np.abs(h).max())
            # and the frequency response is the closed form K (1 - a) z^-(1+m) / (1 - a z^-1)
            K, T = (np.asarray(v, float)[i, j] for v in plant.gains_and_time_constants())
            a = np.exp(-dt / T)
            z = np.exp(1j * np.array([0.01, 0.1, 1.0]) * dt)
            want = K * (1 - a) * z ** (-1.0 - m) / (1 - a / z)
            np.testing.assert_allclose(_element_response(elems[i][j], z), want, rtol=1e-12)


@pytest.mark.parametrize("wc,stable", [(0.05, True), (0.5, False)])
def test_stability_agrees_with_the_closed_loop_simulation(wc, stable):
    plant = WoodBerry(delays=True, dt=0.02)
    ddc = DDC([1, 1], [0.8, -1.4], [wc, wc], [5 * wc, 5 * wc], dt=0.02,
              input_delays=(1.0, 3.0))
    a = ddc_loop_analysis(ddc, plant)
    assert a.stable is stable
    assert (a.radius < 1) is stable
    ref = jadrc.signals.Stack([jadrc.signals.Constant(0.0), jadrc.signals.Step(t0=1.0)])
    r = jadrc.simulate(plant, ddc, t_final=400.0, reference=ref, save="metrics")
    assert bool(r.metrics.diverged) is (not stable)
    w = worst_case(a)
    if stable:
        assert 1.0 < a.ms_scaled <= w["ms"] < 3.0 and w["phase_margin"] > 45.0
        assert a.ms_scaled <= a.ms * (1 + 1e-12)


def test_robustness_report_and_tuning_constraint_of_a_ddc():
    raw = tomllib.loads((ROOT / "tuning" / "wood_berry.toml").read_text())
    raw["scenario"]["t_final"] = 10.0
    raw["tune"]["robustness"] = {"ms": 1.2, "phase_margin": 60.0}
    from jadrc.config.spec import parse_spec

    spec = parse_spec(raw)
    info = robustness_report(spec.controller, spec.plant)
    assert info["available"] and info["mimo"] and info["stable"]
    mv = info["multivariable"]
    assert info["ms"] >= mv["ms_scaled"] > 1.0 and mv["ms_scaled"] <= mv["ms"] * (1 + 1e-12)
    assert len(info["loops"]) == 2 and info["phase_margin"] == min(
        lo["phase_margin"] for lo in info["loops"])
    from jadrc.tune.objective import Problem

    p = Problem(spec)
    z = np.asarray(p.z_of({"wc.1": 0.2, "wc.2": 0.2, "wo.1": 3.0, "wo.2": 3.0}))
    g = p.robustness.violations(z)
    assert g[0] == pytest.approx(info["ms"] / 1.2 - 1.0, rel=1e-9)
    assert g[0] > 0  # Ms 1.26 breaks the bound 1.2
    assert g[1] == pytest.approx(1.0 - info["phase_margin"] / 60.0, rel=1e-9)
    rep = p.robustness.report(z)
    assert rep["ms"]["met"] is False and rep["phase_margin"]["met"] is True


def test_mimo_analysis_refuses_what_it_cannot_analyse():
    ddc = DDC([1, 1], [1.0, 1.0], 1.0, 5.0, dt=0.01)
    with pytest.raises(ValueError, match="must be discrete"):
        ddc_loop_analysis(DDC([1, 1], [1.0, 1.0], 1.0, 5.0), WoodBerry())
    with pytest.raises(ValueError, match="covers WoodBerry, ProcessMatrix and LTIPlant"):
        plant_elements(jadrc.plants.Nonlinear37(), 0.01)
    with pytest.raises(ValueError, match="2 loops"):
        ddc_loop_analysis(ddc, LTIPlant([[-1.0]], [[1.0]], [[1.0]]))

