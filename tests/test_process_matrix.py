"""Transfer-matrix process plants (jadrc.plants.ProcessMatrix) and the Ogunnaike-Ray column: the
published open-loop numbers, the simulated element responses against closed forms and
python-control, the units-free multivariable Ms, the spec types, and tuning a negative b0."""

import tomllib
from pathlib import Path

import control as ct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc._rk4 import rk4
from jadrc.analysis.mimo import _element_response, ddc_loop_analysis, perron_scaled, plant_elements
from jadrc.config.spec import SpecError, parse_spec
from jadrc.plants import ProcessMatrix
from jadrc.plants.matrix import OGUNNAIKE_RAY

ROOT = Path(__file__).resolve().parents[1]
DT = 0.1


def test_ogunnaike_ray_open_loop_numbers_are_the_published_ones():
    p = ProcessMatrix.ogunnaike_ray(dt=DT)
    # Ogunnaike et al. (1983) / Luyben (1986): gains, dead times (min), G33's zero and lags
    want_k = [[0.66, -0.61, -0.0049], [1.11, -2.36, -0.01], [-34.68, 46.2, 0.87]]
    want_theta = [[2.6, 3.5, 1.0], [6.5, 3.0, 1.2], [9.2, 9.4, 1.0]]
    np.testing.assert_allclose(p.steady_state_gains(), want_k, rtol=1e-6)
    assert p.dead_time == tuple(map(tuple, want_theta))
    assert p.delay_steps == ((26, 35, 10), (65, 30, 12), (92, 94, 10))
    num, den = p.element_polynomials(2, 2)
    np.testing.assert_allclose(num, [0.87 * 11.61, 0.87], rtol=1e-6)
    np.testing.assert_allclose(den, np.polymul([3.89, 1.0], [18.8, 1.0]), rtol=1e-6)
    assert p.second == ((False,) * 3, (False,) * 3, (False, False, True))
    assert p.n_inputs == p.n_outputs == p.n_disturbances == 3 and p.time_unit == "min"
    S = p.step_response(np.array([1e4]))[0]  # long after every transient: the gains
    np.testing.assert_allclose(S, want_k, rtol=1e-6)


def test_simulated_steps_equal_the_closed_forms_and_python_control():
    with jax.enable_x64(True):
        p = ProcessMatrix(**OGUNNAIKE_RAY, dt=DT)
        n = 110  # past the longest dead time (94 samples)

        @jax.jit
        def run(j):  # a unit step on input j, one scan over the samples
            def sample(x, k):
                u = jnp.zeros(3).at[j].set(1.0)
                xs, ue = p.sample_input(x, u)
                f = lambda t, z: p.dynamics(t, z, ue, jnp.zeros(3))  # noqa: E731
                xs = jax.lax.fori_loop(0, 20, lambda _, z: rk4(f, z, 0.0, DT / 20), xs)
                return xs, p.output(xs)

            return jax.lax.scan(sample, p.initial_state(), jnp.arange(n))[1]

        t = DT * np.arange(1, n + 1)
        want = p.step_response(t)
        elems = plant_elements(p, DT)
        zs = np.exp(1j * np.array([0.01, 0.2, 2.0]) * DT)
        for j in range(3):
            y = np.asarray(run(j))
            np.testing.assert_allclose(y, want[:, :, j], rtol=0, atol=1e-9)
            for i in range(3):  # zero up to the dead time, nonzero from the next sample on
                m = p.delay_steps[i][j]
                assert np.all(y[:m, i] == 0) and y[m, i] != 0
                sysd = ct.c2d(ct.tf(*p.element_polynomials(i, j)), DT, "zoh")
                np.testing.assert_allclose(_element_response(elems[i][j], zs),
                                           sysd(zs) * zs ** (-m), rtol=1e-9)


def test_scaled_multivariable_ms_does_not_depend_on_the_outputs_units():
    p = ProcessMatrix.ogunnaike_ray(dt=DT)
    ddc = jadrc.DDC([1, 1, 1], [0.0985, -0.472, 0.138], 0.05, 0.25, dt=DT,
                    input_delays=(2.6, 3.0, 1.0))
    a = ddc_loop_analysis(ddc, p)
    assert a.stable and max(lo["ms"] for lo in a.loops) < 1.6
    # in raw units sigma_max(S) mixes mole fractions and degrees; scaled it is near the loops'
    assert a.ms > 10 and 1.0 < a.ms_scaled < 2.5
    # the same column with y3 in tenths of a degree and y1 in percent: each loop's b0 scaled
    # with its output, so that the loops are the same and S becomes D S D^-1
    d = np.array([100.0, 1.0, 10.0])
    q = ProcessMatrix(**{**OGUNNAIKE_RAY, "K": np.asarray(OGUNNAIKE_RAY["K"]) * d[:, None]},
                      dt=DT)
    b = ddc_loop_analysis(jadrc.DDC([1, 1, 1], d * np.array([0.0985, -0.472, 0.138]), 0.05,
                                    0.25, dt=DT, input_delays=(2.6, 3.0, 1.0)), q)
    assert b.ms_scaled == pytest.approx(a.ms_scaled, rel=1e-6)
    assert b.mt_scaled == pytest.approx(a.mt_scaled, rel=1e-6)
    for x, y in zip(a.loops, b.loops):
        assert y["ms"] == pytest.approx(x["ms"], rel=1e-6)
    assert abs(b.ms / a.ms - 1) > 0.1  # the unscaled peak is not


def test_perron_scaling_bounds_the_best_diagonal_scaling():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(50, 2, 2)) + 1j * rng.normal(size=(50, 2, 2))
    M[:, 0, 1] *= 100.0  # badly scaled
    got = np.linalg.svd(perron_scaled(M), compute_uv=False)[:, 0]
    grid = np.geomspace(1e-3, 1e3, 2001)  # D = diag(d, 1): the best on a fine grid
    best = np.min([np.linalg.svd(np.array([[1, d], [1 / d, 1]]) * M, compute_uv=False)[:, 0]
                   for d in grid], axis=0)
    rho = np.max(np.abs(np.linalg.eigvals(np.abs(M))), axis=-1)
    assert np.all(got >= best * (1 - 1e-3)) and np.all(got <= rho * (1 + 1e-9))
    assert np.all(got <= 1.5 * best)  # close to the best
    assert np.median(np.linalg.svd(M, compute_uv=False)[:, 0] / best) > 5  # unscaled is not


def test_spec_types_and_their_errors():
    spec = parse_spec(tomllib.loads((ROOT / "tuning" / "ogunnaike_ray.toml").read_text()))
    assert isinstance(spec.plant, ProcessMatrix) and spec.plant.dt == pytest.approx(0.1)
    assert spec.tune.bounds["b0.2"] == (-5.0, -0.15) and len(spec.tune.params) == 9
    base = {"controller": {"order": [1, 1], "b0": [1.0, 1.0], "wc": 1.0, "wo": 5.0, "dt": 0.1},
            "scenario": {"t_final": 1.0}}
    ok = {"type": "process_matrix", "K": [[1.0, 0.2], [0.3, 2.0]],
          "tau1": [[5.0, 6.0], [7.0, 8.0]], "dead_time": [[0.5, 1.0], [0.0, 0.2]]}
    s = parse_spec({**base, "plant": ok})
    assert s.plant.delay_steps == ((5, 10), (0, 2))
    for bad, msg in (({"dead_time": [[0.55, 1.0], [0.0, 0.2]]}, "multiple of the sample time"),
                     ({"tau1": [[5.0, 6.0]]}, r"tau1 must be shape \[2, 2\]"),
                     ({"tz": [[1.0, 0.0], [0.0, 0.0]]}, "tz must be 0 on first-order"),
                     ({"K": [[1.0, 0.0], [0.3, 2.0]]}, "nonzero in every element")):
        with pytest.raises(SpecError, match=msg):
            parse_spec({**base, "plant": {**ok, **bad}})
    with pytest.raises(SpecError, match="needs K and tau1"):
        parse_spec({**base, "plant": {"type": "process_matrix", "K": [[1.0]]}})
    cont = {**base, "controller": {**base["controller"], "continuous": True},
            "plant": {"type": "ogunnaike_ray"}}
    with pytest.raises(SpecError, match="needs a discrete controller"):
        parse_spec(cont)


def test_a_negative_b0_is_tuned_in_log_magnitude():
    from jadrc.tune.objective import Problem

    raw = tomllib.loads((ROOT / "tuning" / "wood_berry.toml").read_text())
    raw["scenario"]["t_final"] = 10.0
    raw["tune"]["params"] = ["wc.2", "b0.2"]
    raw["tune"]["bounds"] = {"wc.2": [0.05, 2.0], "b0.2": [-3.0, -0.5]}
    raw["tune"]["baselines"] = {"hand": {"wc.2": 0.2, "b0.2": -1.4}}
    p = Problem(parse_spec(raw))
    assert list(p.sign) == [1.0, -1.0]
    np.testing.assert_allclose(np.exp(p.lo), [0.05, 0.5]) and np.testing.assert_allclose(
        np.exp(p.hi), [2.0, 3.0])
    z = p.z_of({"b0.2": -2.0})
    assert p.params(z)["b0.2"] == pytest.approx(-2.0)
    assert float(p.controller(np.exp(z)).b0[1]) == pytest.approx(-2.0)
    J, _, g = p.value_and_grad(z)
    h = 1e-3
    fd = (p.value_and_grad(z + [0, h])[0] - p.value_and_grad(z - [0, h])[0]) / (2 * h)
    assert g[1] == pytest.approx(fd, rel=2e-2, abs=1e-6) and abs(g[1]) > 1e-4
    with pytest.raises(ValueError, match="sign of tune.bounds.b0.2"):
        p.z_of({"b0.2": 1.0})
    raw["tune"]["init"] = {"b0.2": 1.0}
    with pytest.raises(SpecError, match="tune.init.b0.2: must be nonzero with the sign"):
        parse_spec(raw)
