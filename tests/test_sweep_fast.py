"""The sweeps' fast path (structure of arrays, invariants hoisted) against the general path
(one run's loop, vmapped): the same numbers on every shipped sweep spec, diverging variations
included; metric selection; the structure-of-arrays interpreter against jax.vmap."""

import math
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jadrc import sweep as sw
from jadrc.config.spec import SpecError, parse_spec
from jadrc.sim import soa

ROOT = Path(__file__).resolve().parents[1]


def small(name, t_final, grid=3, samples=2):
    """A shipped sweep spec, shortened: ``grid`` points per grid axis, ``samples`` draws.

    eq. 3.7's pulse switches on the sample grid (4.0 s, 4.2 s): the RK4 stage that ends there
    sees the edge in both paths (the stage times are single roundings, jadrc._rk4.stage_times;
    before, the last bit of ``k dt + h``, one fused multiply-add in one path and two roundings
    in the other, moved the edge by a stage: 1e-4 in the measures)."""
    raw = tomllib.loads((ROOT / "tuning" / name).read_text())
    raw["scenario"]["t_final"] = t_final
    sw_ = raw["sweep"]
    for d in sw_["grid"].values():
        (kind, v), = d.items()
        if kind in ("linear", "log"):
            d[kind] = [v[0], v[1], grid]
    if name == "sweep_motion_stage.toml":
        # up to wc dt = 0.05: beyond, the loop chatters against the dead zone at the sample
        # rate and the last bit of a rounding moves its (tiny) measures by percents
        sw_["grid"]["controller.wc"] = {"log": [5.0, 50.0, grid]}
    if "random" in sw_:
        sw_["samples"] = samples
    raw.pop("tune", None)
    return parse_spec(raw)


def assert_same(a, b, rtol=1e-10):
    """Every metric to ``rtol`` of its value or of its largest value in the sweep (a loop that
    chatters at the sample rate, e.g. wc dt = 0.5 against a dead zone, has an ISE of 5e-11 that
    the last bit of a rounding moves by 1e-12)."""
    assert list(a.metrics) == list(b.metrics)
    for k in a.metrics:
        x, y = np.asarray(a.metrics[k]), np.asarray(b.metrics[k])
        tol = rtol * np.maximum(np.abs(x), np.max(np.abs(x))) + 1e-14
        assert np.all(np.abs(x - y) <= tol), (k, x, y)
    np.testing.assert_array_equal(a.diverged, b.diverged)
    np.testing.assert_array_equal(a.unstable, b.unstable)
    np.testing.assert_array_equal(a.settled, b.settled)
    np.testing.assert_allclose(a.t_diverged, b.t_diverged, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name,t_final", [
    ("sweep_eq37.toml", 5.0),            # nonlinear plant, pulse disturbance, wide b0 / wo grid
    ("dead_time_process.toml", 1.5),     # delay line, delayed-input ESO, TD, rate limit, twin
    ("sweep_motion_stage.toml", 0.4),    # friction, smooth step, noise twin, random plants
    ("sweep_wood_berry.toml", 40.0),     # MIMO DDC, a dead-time plant of two loops
])
def test_fast_path_equals_general_path(name, t_final):
    spec = small(name, t_final)
    fast = sw.run_sweep(spec, engine="fast", devices=1)
    general = sw.run_sweep(spec, engine="general", devices=1)
    assert fast.engine == "fast" and general.engine == "general"
    assert jnp.result_type(float) == jnp.float64
    assert_same(fast, general)


def test_fast_path_freezes_diverging_variations_like_the_general_path():
    spec = small("sweep_eq37.toml", 6.0, grid=5)
    fast = sw.run_sweep(spec, engine="fast", devices=1)
    general = sw.run_sweep(spec, engine="general", devices=1)
    # the grid reaches b0 ten times too small and too large: some runs diverge, some settle
    assert 0 < fast.diverged.sum() < fast.size and fast.settled.sum() > 0
    assert np.all(np.isfinite(fast.metrics["ise"]))
    assert_same(fast, general)


def test_fast_path_per_variation_noise_and_sharding():
    spec = small("sweep_motion_stage.toml", 0.3, grid=2)
    cfg = spec.sweep.__class__(**{**spec.sweep.__dict__, "common_noise": False})
    a = sw.run_sweep(spec, cfg, engine="fast", devices=2, chunk=6)
    b = sw.run_sweep(spec, cfg, engine="general", devices=1)
    assert_same(a, b)


def test_only_the_requested_metrics_are_computed_and_they_are_unchanged():
    spec = small("sweep_eq37.toml", 3.0)
    full = sw.run_sweep(spec, devices=1)
    cfg = spec.sweep.__class__(**{**spec.sweep.__dict__, "metrics": ["iae", "effort"]})
    part = sw.run_sweep(spec, cfg, devices=1)
    # the flags' metrics and rank_by (ise in this spec) always come along
    assert list(part.metrics) == ["ise", "iae", "settling_time", "final_error", "effort"]
    for k, v in part.metrics.items():
        np.testing.assert_array_equal(v, full.metrics[k])


def test_sweep_metrics_and_engine_keys_are_checked():
    text = (ROOT / "tuning" / "sweep_eq37.toml").read_text()
    with pytest.raises(SpecError, match=r"sweep.metrics: must be a non-empty list of distinct "
                                        r"names from 'ise'"):
        parse_spec(tomllib.loads(text.replace("[sweep]\n", "[sweep]\nmetrics = ['ise', 'x']\n")))
    with pytest.raises(SpecError, match=r"sweep.engine: must be one of 'fast', 'general'"):
        parse_spec(tomllib.loads(text.replace("[sweep]\n", "[sweep]\nengine = 'c'\n")))
    spec = parse_spec(tomllib.loads(text.replace(
        "[sweep]\n", "[sweep]\nmetrics = ['iae']\nengine = 'general'\n")))
    assert spec.sweep.metrics == ["iae"] and spec.sweep.engine == "general"
    with pytest.raises(ValueError, match="engine must be one of"):
        sw.run_sweep(spec, engine="gpu")


def test_automatic_chunks_are_whole_vector_lanes_per_device():
    from jadrc.sweep.engine import LANES, _auto_chunk

    for n_dev, n in ((1, 1681), (2, 1681), (2, 10**6), (1, 3)):
        c = _auto_chunk(n_dev, n)
        assert c % (n_dev * LANES) == 0 and c >= min(n, 16384 * n_dev)
        assert c // n_dev <= max(16384, LANES)


def _fn(x, A, i):
    """A step-like function of one variation: indexing, a matrix product, reductions, a scatter,
    a concatenation, a cond (opaque) and integer arithmetic."""
    y = A @ x + jnp.sum(x**2) * x[::-1]
    y = y.at[1].add(jnp.max(jnp.abs(x)))
    z = jnp.concatenate([y[1:], jnp.stack([jnp.prod(x), jnp.min(x)])])
    w = jax.lax.cond(z[0] > 0, lambda v: v * 2.0, lambda v: -v, z)
    t = jnp.sin(i.astype(x.dtype) * 0.1)  # shared: depends on the step only
    return jnp.where(jnp.isfinite(w), w + t, 0.0), jnp.clip(x, -0.5, 0.5)


def test_structure_of_arrays_evaluation_equals_vmap():
    key = jax.random.PRNGKey(3)
    N = 5
    x = jax.random.normal(key, (N, 3))
    A = jax.random.normal(jax.random.fold_in(key, 1), (N, 3, 3))
    i = jnp.asarray(7)
    ref = jax.vmap(_fn, in_axes=(0, 0, None))(x, A, i)
    closed = jax.make_jaxpr(_fn)(x[0], A[0], i)
    outs = soa.eval_jaxpr(closed.jaxpr, closed.consts, [
        soa.to_elements(x, True), soa.to_elements(A, True), soa.to_elements(i, False)])
    for r, o in zip(ref, outs):
        np.testing.assert_allclose(np.asarray(soa.from_elements(o, N)), np.asarray(r),
                                   rtol=1e-13, atol=1e-14)
    # the cond is the only primitive that is vmapped whole (opaque)
    assert set(soa.opaque_primitives(_fn, x[0], A[0], i)) == {"cond"}


def test_hoisted_step_moves_the_invariant_work_out_of_the_loop():
    def step(inv, carry, k):
        wo, = inv
        beta = jnp.exp(-wo * 0.01)  # invariant: computed once
        return carry * beta + jnp.cos(k.astype(carry.dtype))

    known, unknown, n_res, _ = soa.hoisted_step(
        step, (jax.ShapeDtypeStruct((), jnp.float64),), jax.ShapeDtypeStruct((), jnp.float64),
        jax.ShapeDtypeStruct((), jnp.int32))
    prims = {e.primitive.name for e in unknown.jaxpr.eqns}
    assert "exp" not in prims and "exp" in {e.primitive.name for e in known.jaxpr.eqns}
    assert n_res >= 1
    wo = jnp.asarray([1.0, 5.0, 20.0])
    res = soa.eval_jaxpr(known.jaxpr, known.consts, [soa.to_elements(wo, True)])[-n_res:]
    out = soa.eval_jaxpr(unknown.jaxpr, unknown.consts,
                         [*res, soa.to_elements(jnp.ones(3), True),
                          soa.to_elements(jnp.asarray(2, jnp.int32), False)])
    np.testing.assert_allclose(np.asarray(soa.from_elements(out[0], 3)),
                               np.exp(-np.asarray(wo) * 0.01) + math.cos(2.0), rtol=1e-14)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_stored_state_is_bit_identical_and_its_division_survives_compilation(dtype):
    """The fast path's stored plant state (closed_loop._stored): the same bits for every value
    (signed zero, the smallest normal number, inf and NaN included; subnormals are flushed to
    zero, as by every arithmetic op of XLA's CPU code), the integer leaves untouched, and the
    division by 1 left in the compiled program (XLA must not fold it, or the plant step is
    recomputed once per carried value again)."""
    from jadrc.sim.closed_loop import _stored

    tiny = np.finfo(np.dtype(dtype)).tiny
    x = jnp.asarray([0.0, -0.0, 1.5, -3e7, tiny, -tiny, np.inf, -np.inf, np.nan], dtype)
    n = jnp.arange(3)
    f = jax.jit(lambda x, n, t: _stored((x, n), t))
    t = jnp.asarray(0.25, dtype)
    xs, ns = f(x, n, t)
    assert xs.dtype == x.dtype and ns.dtype == n.dtype
    np.testing.assert_array_equal(np.asarray(xs).view(np.uint8), np.asarray(x).view(np.uint8))
    np.testing.assert_array_equal(np.asarray(ns), np.asarray(n))
    assert " divide(" in f.lower(x, n, t).compile().as_text()
