"""Issue 17: numbers at the edges never mislead (diverged runs, NaN gradients, JSON, files)."""

import json
import os
import stat

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc.io import files
from jadrc.plants import Nonlinear37
from jadrc.signals import Step

TRACKING = ("ise", "iae", "itae", "max_abs_error", "final_error", "settling_time", "overshoot")
B0S = [1.0, 0.0, 1e-6, 1e-3, -1.0]  # 1.0 healthy; the others diverge (README tour, issue 17)


def _tour(b0):
    ctrl = jadrc.LADRC(2, b0, 4.5, 20.0, dt=1e-3)
    return jadrc.simulate(Nonlinear37(), ctrl, t_final=3.0, reference=Step(0.2),
                          save="metrics").metrics


@pytest.mark.parametrize("x64", [True, False])
def test_a_diverged_run_never_scores_better_than_a_healthy_one(x64):
    with jax.enable_x64(x64):
        m = jax.vmap(_tour)(jnp.asarray(B0S))
        div = np.asarray(m.diverged)
        assert div.tolist() == [False, True, True, True, True]
        for name in TRACKING:
            v = np.asarray(getattr(m, name)).reshape(len(B0S), -1)[:, 0]
            assert np.all(np.isfinite(v)), name
            assert np.all(v[1:] > v[0]), (name, v)
        # the documented penalty: W (whole horizon) + the same integral after the divergence
        bound, t_final, dt = 50.0, 3.0, 1e-3
        ts = np.arange(3000) * dt
        ew = np.where(ts >= 0.2, 1.0, 0.0) + bound  # Step(0.2): r = 1 from t = 0.2 s
        t_div = np.asarray(m.t_diverged)[1:]
        expect = [np.sum(ew**2) * dt + np.sum(ew[ts > td + dt / 2] ** 2) * dt for td in t_div]
        np.testing.assert_allclose(np.asarray(m.ise)[1:, 0], expect, rtol=1e-4 if x64 else 1e-3)
        # an earlier divergence scores worse
        order = np.argsort(t_div)
        assert np.all(np.diff(np.asarray(m.ise)[1:, 0][order]) <= 0)
        np.testing.assert_allclose(np.asarray(m.settling_time)[1:, 0], t_final)


@pytest.mark.parametrize("x64", [True, False])
def test_gradients_are_finite_at_the_freeze_and_at_tiny_b0(x64):
    with jax.enable_x64(x64):
        def f(b0):
            return _tour(b0).ise[0]

        b0s = jnp.asarray(B0S)
        single = np.array([float(jax.grad(f)(b)) for b in b0s])
        batched = np.asarray(jax.vmap(jax.grad(f))(b0s))
        fwd = np.asarray(jax.vmap(jax.jacfwd(f))(b0s))
        for g in (single, batched, fwd):
            assert np.all(np.isfinite(g)), g
            assert np.all(g[1:] == 0.0)  # a diverged run's tracking measure is flat
            assert g[0] != 0.0
        np.testing.assert_allclose(batched, single, rtol=1e-5)
        if x64:  # the healthy gradient against central differences
            h = 1e-6
            fd = (float(f(1.0 + h)) - float(f(1.0 - h))) / (2 * h)
            assert single[0] == pytest.approx(fd, rel=1e-5)


def test_gradient_guard_changes_no_value_and_no_healthy_gradient():
    from jadrc._guard import guard, guard_tree

    x = jnp.array([1.0, -2.0, 3.0])
    assert np.array_equal(np.asarray(guard(x)), np.asarray(x))
    assert guard(jnp.array([1, 2])).dtype == jnp.array([1, 2]).dtype  # integers untouched
    g = jax.grad(lambda v: jnp.sum(guard(v) ** 3))(x)
    np.testing.assert_allclose(g, 3 * x**2)
    # 0 * inf in the backward pass of a discarded branch: NaN without, 0 with the guard
    def bad(v, wrap):
        v = wrap(v)
        return jnp.where(v > 0, v, jnp.log(v) * 0.0)

    assert np.isnan(float(jax.grad(lambda v: bad(v, lambda a: a))(0.0)))
    assert float(jax.grad(lambda v: bad(v, guard))(0.0)) == 0.0
    tree = guard_tree({"a": x, "n": 3, "s": "text"})
    assert tree["n"] == 3 and tree["s"] == "text"
    assert float(jax.jit(jax.grad(lambda v: bad(v, guard)))(0.0)) == 0.0
    np.testing.assert_allclose(jax.jacfwd(lambda v: guard(v) * 2.0)(x), 2.0 * np.eye(3))


def test_json_is_strict_and_files_respect_the_umask(tmp_path):
    obj = {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float32(2.5),
           "d": np.array([np.nan, 1.0]), "e": {"f": -float("inf")}, "g": "x", "h": None}
    p = files.atomic_write_json(tmp_path / "x.json", obj)
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON token {c}"))
    assert back == {"a": None, "b": [1.0, None], "c": 2.5, "d": [None, 1.0], "e": {"f": None},
                    "g": "x", "h": None}
    old = os.umask(0o022)
    try:
        mode = stat.S_IMODE(files.atomic_write_text(tmp_path / "m.txt", "x").stat().st_mode)
        assert mode == 0o644
        os.umask(0o077)
        mode = stat.S_IMODE(files.atomic_write_text(tmp_path / "m2.txt", "x").stat().st_mode)
        assert mode == 0o600
    finally:
        os.umask(old)


@pytest.mark.parametrize("x64", [True, False])
def test_linear_analysis_is_exact_in_float32_too(x64):
    from jadrc.analysis import controller_polynomials, plant_polynomials

    with jax.enable_x64(x64):
        (nc, dc), (nf, _) = controller_polynomials(jadrc.LADRC(2, 1.0, 4.5, 20.0))
        assert nc.dtype == np.float64
        # C(s) = wc^2 wo^3 (...)/(...): the constant term of the numerator, the closed form
        assert nc[-1] == pytest.approx(4.5**2 * 20.0**3, rel=1e-12)
        wc, wo = 4.5, 20.0  # den = s (s^2 + (3 wo + 2 wc) s + 3 wo^2 + 6 wo wc + wc^2)
        np.testing.assert_allclose(dc, [1.0, 3 * wo + 2 * wc, 3 * wo**2 + 6 * wo * wc + wc**2,
                                        0.0], rtol=1e-12, atol=1e-9)
        (nd, dd), _ = controller_polynomials(jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3))
        npl, dpl = plant_polynomials(jadrc.plants.LTIPlant([[0.0, 1.0], [0.0, 0.0]],
                                                           [[0.0], [1.0]], [[1.0, 0.0]]), 1e-3)
    with jax.enable_x64(True):
        (nd64, dd64), _ = controller_polynomials(jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3))
    np.testing.assert_allclose(nd, nd64, rtol=1e-12)
    np.testing.assert_allclose(dd, dd64, rtol=1e-12)
    # the discrete controller has its integrator at z = 1 exactly (float32 put it at 0.9999966)
    assert np.min(np.abs(np.roots(dd) - 1.0)) < 1e-9
    # ZOH double integrator: num = dt^2/2 (z + 1), den = (z - 1)^2
    np.testing.assert_allclose(dpl, [1.0, -2.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(npl[-2:], [0.5e-6, 0.5e-6], rtol=1e-9)


def test_float32_noise_twin_agrees_with_float64():
    """The noise-induced control of the default spec's fragile tuning: both precisions see the
    same noise draws, and agree to a few percent (before, the draws differed by precision)."""
    from jadrc.config.spec import load_spec

    out = {}
    for x64 in (True, False):
        with jax.enable_x64(x64):
            spec = load_spec(None, tables=())
            kw = dict(spec.sim_kwargs, t_final=5.0)
            m = jadrc.simulate(spec.plant, spec.controller, save="metrics", noise_twin=True,
                               **kw).metrics
            out[x64] = (float(m.u_noise_var[0]), float(m.u_noise_tv[0]))
            assert not bool(m.diverged)
    assert out[False][0] == pytest.approx(out[True][0], rel=0.05)
    assert out[False][1] == pytest.approx(out[True][1], rel=0.05)


BAD_SPECS = [
    (("tune", "cost", "noise_weight"), -1.0, "tune.cost.noise_weight: must be a finite number"),
    (("tune", "cost", "loop_weights"), [-1.0], "tune.cost.loop_weights: must be >= 0"),
    (("scenario", "window"), [50.0, 60.0], "does not overlap the run"),
    (("description",), 3, "description: must be a string"),
]


@pytest.mark.parametrize("path, value, msg", BAD_SPECS)
def test_careless_spec_values_are_clear_errors(path, value, msg):
    """Found going through every key once more as a careless user (issue 17, beyond the list)."""
    import copy
    import tomllib

    from jadrc.config.spec import SpecError, default_spec_text, parse_spec

    data = copy.deepcopy(tomllib.loads(default_spec_text()))
    d = data
    for k in path[:-1]:
        d = d.setdefault(k, {})
    d[path[-1]] = value
    with pytest.raises(SpecError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        parse_spec(data)


def test_simulate_ignores_tune_and_sweep_tables_but_autotune_does_not():
    import copy
    import tomllib

    from jadrc.config.spec import SpecError, default_spec_text, parse_spec

    data = copy.deepcopy(tomllib.loads(default_spec_text()))
    data["tune"]["init"] = {"wc": 1e6}
    data["sweep"] = {"grid": {"controller.wc": {"values": [-1.0]}}}
    spec = parse_spec(data, tables=())
    assert spec.tune is None and spec.sweep is None
    with pytest.raises(SpecError, match="tune.init.wc"):
        parse_spec(data, tables=("tune",))
    with pytest.raises(SpecError, match="sweep.grid.controller.wc: the value -1 is not allowed"):
        parse_spec(data, tables=("sweep",))


def test_sizes_are_refused_before_the_work():
    ctrl = jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3)
    with pytest.raises(ValueError, match="samples; a run has at most"):
        jadrc.simulate(Nonlinear37(), ctrl, t_final=1e9, save="metrics")
    from jadrc._resources import available_memory

    avail = available_memory()
    assert avail is None or avail > 0
    if avail is not None and avail < 100e9:  # 1e9 samples of ~100 bytes: more than is free
        with pytest.raises(ValueError, match="of memory but .* are available: use save='metrics'"):
            jadrc.simulate(Nonlinear37(), ctrl, t_final=1e6)


def test_variation_rows_equal_the_table_and_need_only_the_chunk():
    from pathlib import Path

    from jadrc.config.spec import load_spec
    from jadrc.sweep import variation_rows, variation_table

    spec = load_spec(Path(__file__).resolve().parents[1] / "tuning" / "sweep_eq37.toml")
    cfg = spec.sweep
    table = variation_table(cfg)
    idx = np.array([0, 7, 41, cfg.size - 1])
    rows = variation_rows(cfg, idx)
    for j, n in enumerate(cfg.names):
        np.testing.assert_array_equal(rows[:, j], table[n][idx])


def test_loop_analysis_of_a_plant_with_dead_time_is_the_sampled_loop():
    """A dead time of d samples is z^-d in the sampled loop: |L| is unchanged, so the gain
    crossover is, and the phase margin falls by w_gc d dt, the delay margin by d dt."""
    from jadrc.analysis import loop_analysis
    from jadrc.plants import InputDelay, LTIPlant

    dt = 1e-2
    plant = LTIPlant.from_tf([1.0], [1.0, 1.0])
    ctrl = jadrc.LADRC(1, 1.0, 1.0, 5.0, dt=dt)
    base = loop_analysis(ctrl, plant)
    d = 10
    dl = loop_analysis(ctrl, InputDelay(plant, d * dt, dt))
    assert dl.w_gain_crossover == pytest.approx(base.w_gain_crossover, rel=1e-9)
    assert dl.phase_margin == pytest.approx(
        base.phase_margin - np.degrees(base.w_gain_crossover * d * dt), abs=1e-6)
    assert dl.delay_margin == pytest.approx(base.delay_margin - d * dt, abs=1e-9)
    assert dl.stable and dl.Ms > base.Ms
    with pytest.raises(ValueError, match="continuous"):
        loop_analysis(jadrc.LADRC(1, 1.0, 1.0, 5.0), InputDelay(plant, d * dt, dt))
