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
from jadrc.mpc import DMC, dmc_gain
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
