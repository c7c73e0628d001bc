"""Export of a DDC and of a gain schedule (C, JSON, Python): the exported controllers replay
jadrc's own closed loop to 1e-9 (double), knots crossed and end knots held, the pairing
applied; the scheduled CSTR of tuning/cstr_scheduled.toml through `jadrc export` too."""

import importlib.util
import json
import shutil
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jadrc import LADRC
from jadrc.control import DDC
from jadrc.control._linear import zoh
from jadrc.control.schedule import Scheduled
from jadrc.export import ExportError, describe, export_sources, write_export
from jadrc.export.model import evaluate_gains

CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


def rel_err(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))

DT = 0.01
STEPS = 4000

HARNESS = r"""
#include <stdio.h>
#include "%(p)s_controller.h"
#define M %(M)d
int main(void) {
    %(p)s_state s;
    double y0[M], r0[M];
    %(p)s_real y[M], r[M], u[M], a[M], b[M];
    int i;
    for (i = 0; i < M; ++i) if (scanf("%%lf %%lf", &y0[i], &r0[i]) != 2) return 1;
    for (i = 0; i < M; ++i) { a[i] = (%(p)s_real)y0[i]; b[i] = (%(p)s_real)r0[i]; }
    %(init)s
    for (;;) {
        for (i = 0; i < M; ++i) {
            double yy, rr;
            if (scanf("%%lf %%lf", &yy, &rr) != 2) return 0;
            y[i] = (%(p)s_real)yy; r[i] = (%(p)s_real)rr;
        }
        %(step)s
        for (i = 0; i < M; ++i) printf("%%.17g ", (double)u[i]);
        printf("\n");
    }
}
"""


def run_c(d, y0, r0, y, r, tmp_path, *, precision="double"):
    M = d["n_loops"]
    siso = d["base"] == "ladrc"
    write_export(d, "c", tmp_path, precision=precision)
    init = "jadrc_init(&s, a[0], b[0]);" if siso else "jadrc_init(&s, a, b);"
    step = "u[0] = jadrc_step(&s, y[0], r[0]);" if siso else "jadrc_step(&s, y, r, u);"
    (tmp_path / "main.c").write_text(HARNESS % {"p": "jadrc", "M": M, "init": init,
                                                "step": step})
    exe = tmp_path / "replay"
    c = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", "-o",
                        str(exe), str(tmp_path / "main.c"), str(tmp_path / "jadrc_controller.c"),
                        "-lm"], capture_output=True, text=True)
    assert c.returncode == 0, c.stderr  # warning-free under -Wall -Wextra -pedantic
    head = "".join(f"{a!r} {b!r}\n" for a, b in zip(y0, r0))
    data = head + "".join(f"{a!r} {b!r}\n" for yk, rk in zip(y.tolist(), r.tolist())
                          for a, b in zip(yk, rk))
    out = subprocess.run([str(exe)], input=data, check=True, capture_output=True, text=True)
    return np.array([float(v) for v in out.stdout.split()]).reshape(-1, M)


def run_python(d, y0, r0, y, r, tmp_path, name="ctl_py"):
    path = tmp_path / f"{name}.py"
    path.write_text(export_sources(d, "python")["jadrc_controller.py"])
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    siso = d["base"] == "ladrc"
    c = mod.Controller(y0[0] if siso else y0, r0[0] if siso else r0)
    out = [c.step(yk[0], rk[0]) if siso else c.step(yk, rk) for yk, rk in
           zip(y.tolist(), r.tolist())]
    return np.asarray(out, float).reshape(-1, d["n_loops"])


def coupled_loop(ctrl, orders, r, *, seed=0):
    """jadrc's own ``sim_step`` against a coupled plant: output i a lag chain of order
    ``orders[i]`` (lags 0.3 s) driven by input i (gain 2) and 0.3 of the other inputs, a
    load step, noise.  Returns ``(y, u)`` (T, m), ``u`` in plant-input order."""
    m = len(orders)
    Ads, Bds = [], []
    for n in orders:
        A = np.diag(np.full(n, -1 / 0.3)) + np.diag(np.full(n - 1, 1 / 0.3), -1)
        B = np.zeros(n)
        B[0] = 1 / 0.3
        Ad, Bd = zoh(A, B, DT)
        Ads.append(jnp.asarray(Ad))
        Bds.append(jnp.asarray(Bd))
    G = 2.0 * np.eye(m) + 0.3 * (1 - np.eye(m))
    steps = r.shape[0]
    t = np.arange(steps) * DT
    d = np.where(t >= 0.6 * t[-1], -0.3, 0.0)
    noise = 0.005 * np.random.default_rng(seed).standard_normal((steps, m))
    y0 = jnp.asarray(r[0])
    xs0 = tuple(jnp.full(n, r[0, i] / 2.3) for i, n in enumerate(orders))
    R = ctrl.reference_order
    r0 = jnp.zeros((m, R + 1)).at[:, 0].set(jnp.asarray(r[0]))
    s0 = ctrl.init(y0[0] if m == 1 else y0, r0=r0[0] if m == 1 else r0)

    def body(carry, inp):
        xs, s = carry
        rk, dk, nk = inp
        y = jnp.stack([x[-1] for x in xs]) + nk
        rr = jnp.zeros((m, R + 1)).at[:, 0].set(rk)
        u, s = ctrl.sim_step(s, y, rr)
        v = jnp.asarray(G) @ u + dk
        xs = tuple(Ad @ x + Bd * v[i] for i, (x, Ad, Bd) in enumerate(zip(xs, Ads, Bds)))
        return (xs, s), (y, u)

    _, (y, u) = jax.lax.scan(body, (xs0, s0), (jnp.asarray(r), jnp.asarray(d),
                                               jnp.asarray(noise)))
    return np.asarray(y), np.asarray(u)


def steps_ref(levels, m, steps=STEPS):
    """References stepping through ``levels`` (one row per loop, equal segments)."""
    k = np.arange(steps) * len(levels[0]) // steps
    return np.stack([np.asarray(levels[i], float)[k] for i in range(m)], axis=1)


def check(ctrl, orders, r, tmp_path, *, limits=()):
    y, u = coupled_loop(ctrl, orders, r)
    assert np.all(np.isfinite(u)) and np.ptp(u) > 0.05
    for i, hi in limits:  # the magnitude limit is exercised, not only present
        assert np.mean(u[:, i] >= hi - 1e-12) > 0.001
    d = json.loads(json.dumps(describe(ctrl)))  # the JSON export carries everything
    y0, r0 = r[0].tolist(), r[0].tolist()
    uc = run_c(d, y0, r0, y, r, tmp_path)
    assert uc.shape == u.shape and rel_err(uc, u) <= 1e-9, rel_err(uc, u)
    uf = run_c(d, y0, r0, y, r, tmp_path / "f", precision="float")
    assert rel_err(uf, u) <= 1e-3, rel_err(uf, u)
    up = run_python(d, y0, r0, y, r, tmp_path)
    assert rel_err(up, u) <= 1e-9, rel_err(up, u)
    return d, y, u


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
def test_ddc_export_replays_jadrc(tmp_path):
    ctrl = DDC([1, 2], [2.0, 3.0], [3.0, 2.0], [15.0, 12.0], dt=DT, u_max=[0.9, 2.0],
               pairing=(1, 0), input_delays=(0.02, 0.0))
    d, _, _ = check(ctrl, (1, 2), steps_ref([[0.0, 1.0, 0.5], [0.0, -0.5, 0.8]], 2), tmp_path,
                    limits=[(1, 0.9)])
    assert d["type"] == "ddc" and d["pairing"] == [1, 0] and len(d["loops"]) == 2
    assert d["loops"][0]["delay_steps"] == 2


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
@pytest.mark.parametrize("variable,tau", [("reference", 0.0), ("output", 0.2)])
def test_scheduled_ddc_export_replays_jadrc(variable, tau, tmp_path):
    base = DDC([1, 2], [2.0, 3.0], [3.0, 2.0], [15.0, 12.0], dt=DT, u_max=[1.5, 3.0],
               pairing=(1, 0))
    ctrl = Scheduled(base, [[0.0, 0.4, 1.0], [-0.5, 0.0, 0.6]],
                     {"wc": [[2.0, 3.5, 5.0], [1.5, 2.5, 2.0]], "wo": [[10.0, 20.0, 14.0],
                                                                       [8.0, 12.0, 16.0]],
                      "b0": [[1.5, 2.0, 3.0], [2.0, 3.0, 4.0]]}, variable=variable, tau=tau)
    # the references cross every knot and leave the table at both ends (held values)
    r = steps_ref([[0.0, 0.2, 0.7, 1.3, -0.2], [0.0, -0.8, 0.3, 0.9, -0.2]], 2)
    d, y, u = check(ctrl, (1, 2), r, tmp_path)
    # the schedule matters: the base's fixed gains on the same measurements give other controls
    fixed = run_python(describe(base), r[0].tolist(), r[0].tolist(), y, r, tmp_path, "fixed")
    assert rel_err(fixed, u) > 0.05
    sch = d["schedule"]
    assert d["type"] == "scheduled" and sch["variable"] == variable
    assert sch["loops"][1]["wo"]["values"] == [8.0, 12.0, 16.0]


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
@pytest.mark.parametrize("kw", [dict(order=2, discretization="zoh", half_gain=(True, False)),
                                dict(order=1, discretization="euler", form="error"),
                                dict(order=1, discretization="zoh", input_delay=0.03)])
def test_scheduled_ladrc_export_replays_jadrc(kw, tmp_path):
    base = LADRC(b0=2.0, wc=3.0, wo=15.0, dt=DT, u_min=-2.0, u_max=2.0, **kw)
    ctrl = Scheduled(base, [0.0, 0.5, 1.0], {"wc": [2.0, 4.0, 3.0], "b0": [1.5, 2.5, 2.0]})
    r = steps_ref([[0.0, 0.3, 0.8, 1.2, 0.6]], 1)
    check(ctrl, (kw["order"],), r, tmp_path)


def test_gain_forms_equal_jadrc_gains():
    """The closed forms the export evaluates every sample equal jadrc's gains, orders 1-4,
    both discretizations, half gains."""
    for n in (1, 2, 3, 4):
        for disc in ("zoh", "euler"):
            for hg in ((False, False), (True, True)):
                c = LADRC(n, 3.0, 2.0, 9.0, dt=0.02, discretization=disc, half_gain=hg)
                e = describe(Scheduled(c, [0.0, 1.0], {"wo": [9.0, 20.0]}))["schedule"]
                c2 = eqx.tree_at(lambda c: (c.wc, c.wo, c.b0), c,
                                 (jnp.asarray(4.5), jnp.asarray(13.0), jnp.asarray(-2.0)))
                ref = describe(c2)
                k, L, bd = evaluate_gains(e["loops"][0], 4.5, 13.0, -2.0, 0.02)
                np.testing.assert_allclose(k, ref["k"], rtol=1e-12)
                np.testing.assert_allclose(L, ref["L"], rtol=1e-12)
                np.testing.assert_allclose(bd, ref["Bd"], rtol=1e-12)


def test_scheduled_incremental_refused():
    base = LADRC(2, 2.0, 3.0, 15.0, dt=DT, form="incremental")
    with pytest.raises(ExportError, match="incremental"):
        describe(Scheduled(base, [0.0, 1.0], {"wc": [2.0, 3.0]}))


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
def test_scheduled_cstr_export_replays_jadrc_loop(tmp_path):
    """The scheduled CSTR (tuning/cstr_scheduled.toml, knots set apart) in jadrc's own
    simulation with the spec's noise, replayed by the C and Python written by `jadrc export`
    of a result.json."""
    from jadrc.config.spec import load_spec
    from jadrc.sim import simulate

    path = "tuning/cstr_scheduled.toml"
    spec = load_spec(path)
    vals = {"wc.1.1": 0.6, "wc.1.2": 1.4, "wc.1.3": 2.2, "wc.2.1": 0.5, "wc.2.2": 1.1,
            "wc.2.3": 0.8, "wo.1.1": 0.3, "wo.1.2": 0.5, "wo.1.3": 0.9, "wo.2.1": 0.25,
            "wo.2.2": 0.4, "wo.2.3": 0.6}
    res = {"final": {"params": vals, "cost": 1.0}, "initial": {"params": vals, "cost": 1.0},
           "parameters": list(vals), "spec": {"source": path, "toml": open(path).read()}}
    rj = tmp_path / "result.json"
    rj.write_text(json.dumps(res))
    out = tmp_path / "c"
    p = subprocess.run([sys.executable, "-m", "jadrc.cli", "export", str(rj), "--out",
                        str(out)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "2 loops" in p.stdout and "scheduled" in p.stdout
    assert "#include <math.h>" in (out / "jadrc_controller.c").read_text()
    from jadrc.export import load_controller

    ctrl, _, _ = load_controller(rj)
    sc = spec.scenarios[2]  # "high": across the top knots
    sim = simulate(spec.plant, ctrl, **{**sc.sim_kwargs, "t_final": 300.0})
    y, r, u = (np.asarray(a, float) for a in (sim.y_meas, sim.r, sim.u))
    assert np.all(np.isfinite(u)) and r[-1, 0] == pytest.approx(0.78)
    d = json.loads(export_sources(describe(ctrl), "json")["jadrc_controller.json"])
    y0 = np.asarray(spec.plant.output(spec.plant.initial_state()), float).tolist()
    uc = run_c(d, y0, r[0].tolist(), y, r, tmp_path)
    assert rel_err(uc, u) <= 1e-9, rel_err(uc, u)
    up = run_python(d, y0, r[0].tolist(), y, r, tmp_path, "cstr_py")
    assert rel_err(up, u) <= 1e-9, rel_err(up, u)
