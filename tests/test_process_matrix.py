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


# a point `jadrc autotune tuning/ogunnaike_ray.toml` ended at under [tune.robustness] ms = 2
# (with narrower b0 and wo bounds than the shipped spec's)
TUNED = {"wc": [0.208052345454284, 0.36439288070228515, 0.1869336394193278],
         "wo": [1.5391393954677877, 3.0, 2.9377629925707263],
         "b0": [0.3, -1.5, 0.14098041860945654]}


def _controller_ss(d):
    """The exported loop (``jadrc.controller/1``, current observer, delay ``m``) as a discrete
    state space from ``y`` to ``u`` (reference 0): state ``[xhat, u_(k-1), ..., u_(k-1-m)]``."""
    N, m = d["order"] + 1, d["delay_steps"]
    Ad, Bd, L = (np.asarray(d[k], float) for k in ("Ad", "Bd", "L"))
    M = np.eye(N) - np.outer(L, np.eye(N)[0])
    Kv = np.concatenate([d["k"], [1.0]]) / d["b0"]  # u = -Kv . xhat_new
    n = N + m + 1
    A, B = np.zeros((n, n)), np.zeros((n, 1))
    A[:N, :N] = M @ Ad
    A[:N, N + m] = M @ Bd  # the observer sees u_(k-1-m)
    B[:N, 0] = L
    C = -Kv @ A[:N]
    D = -Kv @ B[:N]
    A[N] = C  # the register: u_k enters first
    B[N] = D
    for i in range(m):
        A[N + 1 + i, N + i] = 1.0
    return ct.ss(A, B, C.reshape(1, -1), D.reshape(1, 1), d["dt"])


def test_tuned_ddc_rechecked_by_python_control_from_the_exported_loops():
    from jadrc.export.model import describe

    p = ProcessMatrix.ogunnaike_ray(dt=DT)
    ddc = jadrc.DDC([1, 1, 1], TUNED["b0"], TUNED["wc"], TUNED["wo"], dt=DT,
                    input_delays=(2.6, 3.0, 1.0))
    a = ddc_loop_analysis(ddc, p)
    exported = describe(ddc)  # the DDC's export: one loop description per loop
    assert exported["type"] == "ddc" and exported["pairing"] == [0, 1, 2]
    ctrls = [_controller_ss(d) for d in exported["loops"]]
    w = np.geomspace(1e-4, 0.999 * np.pi / DT, 3000)
    z = np.exp(1j * w * DT)
    P = np.empty((w.size, 3, 3), complex)
    for i in range(3):
        for j in range(3):
            g = ct.c2d(ct.tf(*p.element_polynomials(i, j)), DT, "zoh")
            P[:, i, j] = g(z) * z ** (-p.delay_steps[i][j])
    Kd = np.zeros((w.size, 3, 3), complex)
    for i, c in enumerate(ctrls):  # u_i = C_i(z) y_i with C_i the exported loop
        Kd[:, i, i] = ct.frequency_response(c, w).complex.reshape(-1)
    S = np.linalg.inv(np.eye(3) + P @ (-Kd))
    sv = np.linalg.svd(S, compute_uv=False)[:, 0]
    assert sv.max() == pytest.approx(a.ms, rel=2e-3)  # the unscaled peak (grid vs refined)

    # the Perron scaling of |S| by power iteration (independent of jadrc's eig)
    A = np.abs(S)
    v = np.ones((w.size, 3))
    u = np.ones((w.size, 3))
    for _ in range(200):
        v = np.einsum("kij,kj->ki", A, v)
        v /= v.sum(1, keepdims=True)
        u = np.einsum("kji,kj->ki", A, u)
        u /= u.sum(1, keepdims=True)
    dsc = np.sqrt(u / v)
    scaled = np.linalg.svd(dsc[:, :, None] * S / dsc[:, None, :], compute_uv=False)[:, 0]
    ms_scaled = np.minimum(scaled, sv).max()
    assert ms_scaled == pytest.approx(a.ms_scaled, rel=2e-3)
    assert ms_scaled <= 2.0 * (1 + 2e-3)  # the bound the tuning was held to
    for i in range(3):  # loop i with the other two closed, from python-control's loop
        Kp = -Kd.copy()
        Kp[:, i, i] = 0.0
        G = np.linalg.solve(np.eye(3) + P @ Kp, P)
        li = -Kd[:, i, i] * G[:, i, i]
        assert np.abs(1 / (1 + li)).max() == pytest.approx(a.loops[i]["ms"], rel=2e-3)
        assert a.loops[i]["ms"] <= 2.0 * (1 + 1e-3)
    # closed-loop stability from python-control's poles of the whole sampled loop: the nine
    # elements (each ZOH'd and delayed) side by side, fed by their inputs, summed per output
    els = [ct.ss(ct.c2d(ct.tf(*p.element_polynomials(i, j)), DT, "zoh") *
                 ct.tf([1.0], [1.0] + [0.0] * p.delay_steps[i][j], DT))
           for i in range(3) for j in range(3)]
    blk = ct.append(*els)
    feed = np.tile(np.eye(3), (3, 1))  # element (i, j) reads u_j
    total = np.kron(np.eye(3), np.ones((1, 3)))  # y_i sums row i
    plant = ct.ss(blk.A, blk.B @ feed, total @ blk.C, total @ blk.D @ feed, DT)
    cl = ct.feedback(plant, -ct.append(*ctrls), sign=-1)  # u = C(z) y
    radius = np.max(np.abs(cl.poles()))
    assert a.stable and radius < 1.0 and radius == pytest.approx(a.radius, abs=1e-6)
