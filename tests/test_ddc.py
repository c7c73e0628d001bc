"""Disturbance decoupling control of square MIMO plants and the DMC baseline (ch. 5-6)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc.control.dmc import DMC, dmc_gain
from jadrc.plants import WoodBerry
from jadrc.signals import Constant, Stack, Step, Steps

REPO = Path(__file__).resolve().parents[1]
FEED = Steps(times=[50.0, 100.0], values=[0.735, 0.0])


def test_dmc_step_equals_an_independent_least_squares_solve():
    plant = WoodBerry()
    mpc = DMC.for_plant(plant)
    K0, A = dmc_gain(np.asarray(mpc.S), 90, 30, (1.0, 1.0), (0.1, 0.1))
    rng = np.random.default_rng(0)
    state = mpc.init(jnp.zeros(2))
    yhat = rng.normal(size=state.yhat.shape)
    state = type(state)(yhat=jnp.asarray(yhat), u=jnp.zeros(2), t=state.t)
    y = rng.normal(size=2)
    r = np.array([0.3, -0.7])
    du = np.asarray(mpc.moves(state, jnp.asarray(y), jnp.asarray(r)))
    # independent: min ||Wy (e - A d)||^2 + ||Wu d||^2 as one stacked least-squares problem
    e = (r[None] - (yhat[1:91] + (y - yhat[0])[None])).reshape(-1)
    wy = np.tile([1.0, 1.0], 90)
    wu = np.tile([0.1, 0.1], 30)
    lhs = np.vstack([wy[:, None] * A, np.diag(wu)])
    rhs = np.concatenate([wy * e, np.zeros(60)])
    d = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    # (the closed form goes through the normal equations, which square A's condition number)
    np.testing.assert_allclose(du, d[:2], rtol=1e-6, atol=1e-12)
    # the dynamic matrix holds the step responses on and below the block diagonal
    np.testing.assert_allclose(A[:2, :2], np.asarray(mpc.S[0]))
    np.testing.assert_allclose(A[4:6, 2:4], np.asarray(mpc.S[1]))
    assert np.all(A[:2, 2:] == 0)


def _run_wood_berry(ctrl, **kw):
    kw.setdefault("reference", Stack([Constant(0.0), Constant(1.0)]))
    kw.setdefault("disturbance", FEED)
    return jadrc.simulate(WoodBerry(), ctrl, t_final=180.0, **kw)


def test_ddc_beats_dmc_after_the_feed_disturbance_on_both_loops():
    ddc = jadrc.DDC([1, 1], b0=[0.8, -1.4], wc=0.2, wo=3.0, dt=0.01)
    rd = _run_wood_berry(ddc, save_every=100)
    rm = _run_wood_berry(DMC.for_plant(WoodBerry()), substeps=20)
    assert not bool(rd.metrics.diverged) and not bool(rm.metrics.diverged)

    def iae_after(res):
        t = np.asarray(res.t)
        e = np.abs(np.asarray(res.r) - np.asarray(res.y))
        return e[t >= 50].sum(0) * (t[1] - t[0])

    a, b = iae_after(rd), iae_after(rm)
    assert np.all(a < 0.5 * b), (a, b)
    # both track the setpoints at the end
    np.testing.assert_allclose(np.asarray(rd.y[-1]), [0.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(np.asarray(rm.y[-1]), [0.0, 1.0], atol=1e-2)


class _NoCancel(jadrc.LADRC):
    """The same observer-based law without the disturbance compensation -xhat_(n+1)/b0."""

    def control(self, xhat, r):
        n = self.order
        return self._sef(r[:n] - xhat[:n]) / self.b0


class _DDCNoCancel(jadrc.DDC):
    def loop(self, i):
        return _NoCancel(self.orders[i], self.b0[i], self.wc[i], self.wo[i], dt=self.dt,
                         u_min=self.u_min[i], u_max=self.u_max[i])


def test_the_eso_decouples_the_loops():
    """A setpoint step in loop 2 disturbs loop 1 far less with the ESO's cancellation."""
    kw = dict(reference=Stack([Constant(0.0), Step(10.0)]), disturbance=None, save_every=100)
    with_eso = _run_wood_berry(jadrc.DDC([1, 1], [0.8, -1.4], 0.2, 3.0, dt=0.01), **kw)
    without = _run_wood_berry(_DDCNoCancel([1, 1], [0.8, -1.4], 0.2, 3.0, dt=0.01), **kw)
    c_with = np.abs(np.asarray(with_eso.y[:, 0])).max()
    c_without = np.abs(np.asarray(without.y[:, 0])).max()
    i_with, i_without = float(with_eso.metrics.iae[0]), float(without.metrics.iae[0])
    assert c_with < 0.5 * c_without, (c_with, c_without)
    assert i_with < 0.1 * i_without, (i_with, i_without)
    assert abs(float(with_eso.y[-1, 1]) - 1.0) < 1e-3


def test_ddc_is_a_pytree_of_per_loop_leaves():
    plant = WoodBerry()

    def iae(wc):
        c = jadrc.DDC([1, 1], [0.8, -1.4], wc, 3.0, dt=0.05)
        m = jadrc.simulate(plant, c, t_final=60.0, reference=Stack([Constant(0.0),
                                                                     Constant(1.0)]),
                           save="metrics").metrics
        return jnp.sum(m.iae)

    wc = jnp.array([0.2, 0.25])
    g = np.asarray(jax.grad(iae)(wc))
    for i in range(2):
        h = jnp.zeros(2).at[i].set(1e-5)
        fd = (float(iae(wc + h)) - float(iae(wc - h))) / 2e-5
        np.testing.assert_allclose(g[i], fd, rtol=1e-4)
    batch = jax.vmap(iae)(jnp.array([[0.2, 0.2], [0.3, 0.3]]))
    np.testing.assert_allclose(np.asarray(batch), [float(iae(jnp.array([0.2, 0.2]))),
                                                   float(iae(jnp.array([0.3, 0.3])))],
                               rtol=1e-10)
    with pytest.raises(ValueError, match="permutation"):
        jadrc.DDC([1, 1], [0.8, -1.4], 0.2, 3.0, dt=0.01, pairing=(0, 0))
    with pytest.raises(ValueError, match="one per loop"):
        jadrc.DDC([1, 1], [0.8, -1.4, 2.0], 0.2, 3.0, dt=0.01)


def test_wood_berry_dead_times_are_exact_delays():
    plant = WoodBerry(delays=True, dt=0.5)
    S = plant.step_response(np.arange(0.5, 20.0, 0.5))
    # u1 -> y2 has the 7 min dead time
    assert np.all(S[np.arange(0.5, 20.0, 0.5) <= 7.0, 1, 0] == 0)
    mpc = DMC.for_plant(plant, Ts=0.5, N=240, P=120, M=40)
    r = jadrc.simulate(plant, mpc, t_final=160.0, reference=Stack([Constant(0.0),
                                                                    Constant(1.0)]),
                       substeps=5)
    np.testing.assert_allclose(np.asarray(r.y[-1]), [0.0, 1.0], atol=1e-3)


def test_sim_wood_berry(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, str(REPO / "sims/wood_berry.py"), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    d = np.load(tmp_path / "wood_berry.npz")
    T = d["t"].shape[0]
    assert T == 180
    for k in ("r", "y_ddc", "u_ddc", "y_mpc", "u_mpc"):
        assert d[k].shape == (T, 2), k
    assert d["d"].shape == (T,)
    for i in range(2):
        assert s["ddc"]["iae_after_disturbance"][i] < s["mpc"]["iae_after_disturbance"][i]
    assert (tmp_path / "wood_berry.png").stat().st_size > 10000


# -- CSTR ---------------------------------------------------------------------------------------

def test_cstr_steady_states_and_input_gains_match_the_text():
    from jadrc.plants import CSTR

    p = CSTR()
    for Fin, Fw in ((0.005, 4.0), (0.0075, 7.0), (0.01, 8.0)):
        y = np.asarray(p.output(p.steady_state(Fin, Fw)))
        assert 0.5 <= y[0] <= 0.8 and 300.0 <= y[1] <= 315.0, (Fin, Fw, y)
    x0 = p.initial_state()
    u0 = jnp.array([0.0075, 7.0])
    J = jax.jacfwd(lambda u: p.dynamics(0.0, x0, u, jnp.zeros(2)))(u0)
    b11 = -float(J[0, 0]) / float(p.CA_in)  # d(y1')/dFin
    b22 = float(p.U * p.A / (p.rho * p.Cp)) * float(J[2, 1])  # d(T'')/dFw through Tj
    assert -0.7 < b11 < -0.4 and -0.08 < b22 < -0.04
    assert float(jnp.abs(p.dynamics(0.0, x0, u0, jnp.zeros(2))).max()) < 1e-9


def _cstr_sim():
    sys.path.insert(0, str(REPO / "sims"))
    try:
        import cstr
    finally:
        sys.path.pop(0)
    return cstr


def test_cstr_tracks_setpoints_under_noise_and_wo_raises_control_noise():
    cstr = _cstr_sim()
    res = cstr.run(1.0, 0.15, t_final=1000.0)
    t = np.asarray(res.t)
    y, r = np.asarray(res.y), np.asarray(res.r)
    assert not bool(res.metrics.diverged)
    # settled after each setpoint change (conversion at 300 s, temperature at 700 s)
    for t0, t1 in ((250.0, 300.0), (600.0, 700.0), (950.0, 1000.0)):
        w = (t >= t0) & (t < t1)
        assert np.abs(y[w, 0] - r[w, 0]).mean() < 0.01
        assert np.abs(y[w, 1] - r[w, 1]).mean() < 0.5
    # the larger observer bandwidth passes more measurement noise to the controls
    lo = cstr.run(1.0, 0.05, t_final=150.0, noise_twin=True).metrics.u_noise_var
    hi = cstr.run(1.0, 0.15, t_final=150.0, noise_twin=True).metrics.u_noise_var
    assert np.all(np.asarray(hi) > 2 * np.asarray(lo))


# -- wrong pairing ------------------------------------------------------------------------------

def _sim_module(name):
    sys.path.insert(0, str(REPO / "sims"))
    try:
        return __import__(name)
    finally:
        sys.path.pop(0)


def test_wrong_pairing_fast_eso_criterion_and_simulation():
    """(6.3) with b12 = 5 b11, b21 = 5 b22: the fast-ESO loop matrix B B0^-1 has eigenvalues
    1 +- 5 for b0 = b_ii, so the non-dominant pairing diverges (contrary to the text; flagged,
    no NaN); the dominant pairing settles, as the eigenvalues 1 +- 0.2 predict."""
    wp = _sim_module("wrong_pairing")
    B = wp.plant().high_frequency_gains()
    np.testing.assert_allclose(B[0, 1], 5 * B[0, 0])
    np.testing.assert_allclose(B[1, 0], 5 * B[1, 1])
    ev = np.sort(np.linalg.eigvals(wp.loop_matrix(B, (B[0, 0], B[1, 1]), (0, 1))).real)
    np.testing.assert_allclose(ev, [-4.0, 6.0])
    ev = np.sort(np.linalg.eigvals(wp.loop_matrix(B, (B[0, 1], B[1, 0]), (1, 0))).real)
    assert np.all(ev > 0)
    wrong = wp.run((0, 1), (0.8, -1.4))
    assert bool(wrong.metrics.diverged)
    assert np.isfinite(np.asarray(wrong.y)).all() and np.isfinite(np.asarray(wrong.u)).all()
    dom = wp.run((1, 0), (B[0, 1], B[1, 0]))
    assert not bool(dom.metrics.diverged)
    assert np.all(np.asarray(dom.metrics.final_error) < 1e-4)


@pytest.mark.parametrize("script,extra,keys", [
    ("wrong_pairing.py", [], {"t": 1, "y": 2, "u": 2, "y_dominant": 2, "u_dominant": 2}),
    ("cstr.py", ["--t-final", "200"],
     {"t": 1, "r": 2, "y_set1": 2, "u_set1": 2, "y_set2": 2, "u_set2": 2}),
])
def test_sims_write_their_arrays(tmp_path, script, extra, keys):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, str(REPO / "sims" / script), "--out", str(tmp_path)]
                       + extra, capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stderr
    d = np.load(tmp_path / script.replace(".py", ".npz"))
    T = d["t"].shape[0]
    for k, ndim in keys.items():
        assert d[k].shape == ((T,) if ndim == 1 else (T, 2)), k
        assert np.isfinite(d[k]).all()
    assert json.loads((tmp_path / "summary.json").read_text())
    assert (tmp_path / script.replace(".py", ".png")).stat().st_size > 10000


# -- specs: DDC in simulate, autotune and sweep ---------------------------------------------------

def _spec_data(name, **over):
    import tomllib

    data = tomllib.loads((REPO / "tuning" / name).read_text())
    for k, v in over.items():
        data.setdefault(k, {}).update(v)
    return data


def test_mimo_specs_parse_and_match_the_python_objects():
    from jadrc.config.spec import SpecError, parse_spec

    spec = parse_spec(_spec_data("wood_berry.toml"))
    c = spec.controller
    assert isinstance(c, jadrc.DDC) and c.orders == (1, 1)
    np.testing.assert_allclose(np.asarray(c.b0), [0.8, -1.4])
    assert isinstance(spec.plant, WoodBerry)
    spec2 = parse_spec(_spec_data("cstr.toml"))
    assert spec2.controller.orders == (1, 2)
    np.testing.assert_allclose(np.asarray(spec2.sim_kwargs["noise"].std), [0.006, 0.3])
    for over, match in (({"controller": {"wc": [0.2]}}, "must have 2 values"),
                        ({"controller": {"rate_limit": 1.0}}, "not available for a 2-loop"),
                        ({"controller": {"pairing": [1, 1]}}, "permutation"),
                        ({"plant": {"K": [[1.0, 2.0]]}}, r"plant.K: must have shape")):
        with pytest.raises(SpecError, match=match):
            parse_spec(_spec_data("wood_berry.toml", **over))
    # the spec's run equals the hand-built one
    m = jadrc.simulate(spec.plant, spec.controller, save="metrics", **spec.sim_kwargs).metrics
    ref = jadrc.DDC([1, 1], [0.8, -1.4], 0.2, 3.0, dt=0.02, u_min=-1.0, u_max=1.0)
    kw = dict(spec.sim_kwargs)
    m2 = jadrc.simulate(WoodBerry(), ref, save="metrics", **kw).metrics
    np.testing.assert_allclose(np.asarray(m.iae), np.asarray(m2.iae), rtol=1e-12)


def test_ddc_autotune_and_sweep_per_loop_parameters():
    from jadrc import sweep as sw
    from jadrc.config.spec import parse_spec
    from jadrc.tune import autotune

    data = _spec_data("wood_berry.toml", scenario={"t_final": 60.0},
                      tune={"optimizer": "adam", "iterations": 4, "learning_rate": 0.2})
    data["scenario"]["disturbance"] = {"type": "steps", "times": [20.0, 40.0],
                                       "values": [0.735, 0.0]}
    res = autotune(parse_spec(data), baselines=False)
    assert res.final["cost"] < 0.7 * res.initial["cost"]
    assert set(res.final["params"]) == {"wc.1", "wc.2", "wo.1", "wo.2"}
    data = _spec_data("sweep_wood_berry.toml", scenario={"t_final": 60.0})
    data["scenario"]["disturbance"] = {"type": "steps", "times": [20.0, 40.0],
                                       "values": [0.735, 0.0]}
    data["sweep"].update(samples=2)
    data["sweep"]["grid"] = {"plant.gain_scale": {"values": [0.8, 1.2]},
                             "controller.wo.2": {"values": [2.0, 4.0]}}
    spec = parse_spec(data)
    assert {"plant.k_scale.1", "plant.t_scale.4", "controller.wc.2"} <= set(sw.targets(spec))
    r = sw.run_sweep(spec)
    assert r.size == 8 and not r.diverged.any()
    i = 5
    p = spec.plant
    from jadrc._params import set_params

    names = list(r.params)
    p = set_params(p, [n.split(".", 1)[1] for n in names if n.startswith("plant.")],
                   [r.params[n][i] for n in names if n.startswith("plant.")])
    c = set_params(spec.controller, ["wo.2"], [r.params["controller.wo.2"][i]])
    m = jadrc.simulate(p, c, save="metrics", **spec.sim_kwargs).metrics
    np.testing.assert_allclose(r.metrics["iae"][i], np.asarray(m.iae), rtol=1e-9)


def test_per_loop_delayed_input_esos_stabilize_the_column_with_dead_times():
    plant = WoodBerry(delays=True, dt=0.05)
    kw = dict(t_final=180.0, reference=Stack([Constant(0.0), Constant(1.0)]),
              disturbance=Steps(times=[50.0, 100.0], values=[0.735, 0.0]), save="metrics")
    plain = jadrc.simulate(plant, jadrc.DDC([1, 1], [0.8, -1.4], 0.1, 1.0, dt=0.05),
                           **kw).metrics
    fed = jadrc.simulate(plant, jadrc.DDC([1, 1], [0.8, -1.4], 0.1, 1.0, dt=0.05,
                                          input_delays=(1.0, 3.0)), **kw).metrics
    assert bool(plain.diverged)
    assert not bool(fed.diverged) and np.all(np.asarray(fed.final_error) < 0.05)
    with pytest.raises(ValueError, match="multiple of the sample time"):
        jadrc.DDC([1, 1], [0.8, -1.4], 0.1, 1.0, dt=0.05, input_delays=(1.02, 3.0))
