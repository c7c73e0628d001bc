"""`jadrc export`: the exported C and Python controllers replay 10^4 closed-loop samples of
jadrc's own step (limits, rate limit, delay, every linear form, PID anti-windup)."""

import importlib.util
import json
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jadrc import LADRC
from jadrc.control import PID
from jadrc.control._linear import zoh
from jadrc.export import ExportError, describe, export_sources, load_controller, write_export

STEPS = 10_000
DT = 0.01
CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")

HARNESS = r"""
#include <stdio.h>
#include "%(p)s_controller.h"
int main(void) {
    %(p)s_state s;
    int mode; double y0, u0, r0, y, r;
    if (scanf("%%d %%lf %%lf %%lf", &mode, &y0, &u0, &r0) != 4) return 1;
    if (mode) %(p)s_init_bumpless(&s, (%(p)s_real)y0, (%(p)s_real)u0, (%(p)s_real)r0);
    else %(p)s_init(&s, (%(p)s_real)y0);
    while (scanf("%%lf %%lf", &y, &r) == 2)
        printf("%%.17g\n", (double)%(p)s_step(&s, (%(p)s_real)y, (%(p)s_real)r));
    return 0;
}
"""


def closed_loop(ctrl, order, *, bumpless=None, steps=STEPS, seed=0):
    """jadrc's own step in a closed loop with a lag-chain plant (gain 2, lags 0.3 s), a
    reference with steps and a ramp, a load step and measurement noise: ``(y, r, u)``."""
    A = np.zeros((order, order))
    B = np.zeros(order)
    for i in range(order):
        A[i, i] = -1 / 0.3
        if i:
            A[i, i - 1] = 1 / 0.3
    B[0] = 2.0 / 0.3
    Ad, Bd = zoh(A, B, DT)
    k = np.arange(steps)
    t = k * DT
    r = np.where(t >= 0.5, 1.0, 0.0) + np.where(t >= 40, -2.0, 0.0) + np.clip(t - 60, 0, 10) * 0.1
    d = np.where(t >= 20, -0.4, 0.0)
    noise = 0.01 * np.random.default_rng(seed).standard_normal(steps)
    y0 = 0.2
    x0 = np.full(order, y0)
    if bumpless is None:
        s0 = ctrl.init(y0)
    else:
        u_b, r_b = bumpless
        x0 = np.full(order, y0)
        s0 = ctrl.init_bumpless(y0, u_b, r_b)

    def body(carry, inp):
        x, s = carry
        rk, dk, nk = inp
        y = x[-1] + nk
        u, s = ctrl.step(s, y, rk)
        x = jnp.asarray(Ad) @ x + jnp.asarray(Bd) * (u + dk)
        return (x, s), (y, u)

    _, (y, u) = jax.lax.scan(body, (jnp.asarray(x0), s0), (jnp.asarray(r), jnp.asarray(d),
                                                          jnp.asarray(noise)))
    return np.asarray(y), r, np.asarray(u)


def run_c(d, y, r, tmp_path, *, precision="double", prefix="jadrc", init=(0, 0.2, 0.0, 0.0)):
    write_export(d, "c", tmp_path, precision=precision, prefix=prefix)
    (tmp_path / "main.c").write_text(HARNESS % {"p": prefix})
    exe = tmp_path / "replay"
    cmd = [CC, "-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror",
           "-o", str(exe), str(tmp_path / "main.c"), str(tmp_path / f"{prefix}_controller.c"),
           "-lm"]
    c = subprocess.run(cmd, capture_output=True, text=True)
    assert c.returncode == 0, c.stderr  # warning-free under -Wall -Wextra -pedantic
    head = f"{init[0]} {init[1]!r} {init[2]!r} {init[3]!r}\n"
    data = head + "".join(f"{a!r} {b!r}\n" for a, b in zip(y.tolist(), r.tolist()))
    out = subprocess.run([str(exe)], input=data, check=True, capture_output=True, text=True)
    return np.array([float(v) for v in out.stdout.split()])


def run_python(d, y, r, tmp_path, *, bumpless=None):
    src = export_sources(d, "python")["jadrc_controller.py"]
    path = tmp_path / "jadrc_controller_py.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("jadrc_controller_py", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    c = mod.Controller()
    if bumpless is None:
        c.init(0.2)
    else:
        c.init_bumpless(0.2, *bumpless)
    return np.array([c.step(a, b) for a, b in zip(y.tolist(), r.tolist())])


def rel_err(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


LADRC_CASES = {
    "order1_zoh": dict(order=1, b0=6.0, wc=3.0, wo=15.0),
    "order2_zoh_limits_rate": dict(order=2, b0=20.0, wc=4.0, wo=20.0, u_min=-0.25, u_max=1.0,
                                   rate_limit=5.0),
    "order3_zoh": dict(order=3, b0=60.0, wc=2.0, wo=10.0, u_max=1.0),
    "order2_euler": dict(order=2, b0=20.0, wc=4.0, wo=20.0, discretization="euler",
                         u_min=-0.25, u_max=1.0),
    "order2_half_gain": dict(order=2, b0=20.0, wc=5.0, wo=25.0, half_gain=(True, True)),
    "order2_incremental": dict(order=2, b0=20.0, wc=4.0, wo=20.0, form="incremental",
                               u_min=-0.25, u_max=1.0, rate_limit=5.0),
    "order2_error": dict(order=2, b0=20.0, wc=4.0, wo=20.0, form="error", u_max=1.0),
    "order2_transfer_function": dict(order=2, b0=20.0, wc=4.0, wo=20.0,
                                     form="transfer_function", u_min=-0.25, u_max=1.0),
    "order1_delay_zoh": dict(order=1, b0=6.0, wc=2.0, wo=10.0, input_delay=0.03, u_max=0.85),
    "order2_delay_euler": dict(order=2, b0=20.0, wc=3.0, wo=15.0, input_delay=0.02,
                               discretization="euler"),
    # the 2-DOF setpoint path (r_tau): its stages and reference term, with every form it allows
    "order1_prefilter_delay": dict(order=1, b0=6.0, wc=3.0, wo=15.0, r_tau=0.4,
                                   input_delay=0.03, u_max=0.9),
    "order2_prefilter_limits": dict(order=2, b0=20.0, wc=4.0, wo=20.0, r_tau=0.3, u_min=-0.25,
                                    u_max=1.0, rate_limit=5.0),
    "order3_prefilter_euler": dict(order=3, b0=60.0, wc=2.0, wo=10.0, r_tau=0.5,
                                   discretization="euler", u_max=1.0),
    "order2_prefilter_incremental": dict(order=2, b0=20.0, wc=4.0, wo=20.0, r_tau=0.2,
                                         form="incremental", u_max=1.0),
}


@pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc or clang) on this machine: the "
                    "exported C is not compiled here")
@pytest.mark.parametrize("name", list(LADRC_CASES))
def test_c_and_python_export_equal_jadrc_step(name, tmp_path):
    kw = LADRC_CASES[name]
    ctrl = LADRC(dt=DT, **kw)
    y, r, u = closed_loop(ctrl, kw["order"])
    assert np.all(np.isfinite(u)) and np.ptp(u) > 0.1
    for key, hit in (("u_max", u >= kw.get("u_max", 0) - 1e-12),
                     ("u_min", u <= kw.get("u_min", 0) + 1e-12),
                     ("rate_limit", np.abs(np.diff(u, prepend=0.0))
                      >= kw.get("rate_limit", 0) * DT * (1 - 1e-9))):
        if key in kw:  # the limits are exercised, not only present
            assert np.mean(hit) > 0.001, key
    d = describe(ctrl)
    uc = run_c(d, y, r, tmp_path)
    assert uc.shape == u.shape
    assert rel_err(uc, u) <= 1e-9, rel_err(uc, u)
    uf = run_c(d, y, r, tmp_path / "f", precision="float")
    assert rel_err(uf, u) <= 1e-4, rel_err(uf, u)
    up = run_python(d, y, r, tmp_path)
    assert rel_err(up, u) <= 1e-9, rel_err(up, u)


PID_CASES = {
    "pi_back_calculation": dict(kp=0.5, ki=1.2, u_min=-0.25, u_max=1.0),
    "pid_clamping": dict(kp=0.8, ki=1.0, kd=0.1, b=0.7, c=0.2, u_min=-0.25, u_max=1.0,
                         anti_windup="clamping"),
    "pid_negative_sign": dict(kp=0.5, ki=1.0, kd=0.05, sign=-1.0),
}


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
@pytest.mark.parametrize("name", list(PID_CASES))
def test_pid_export_equals_jadrc_step(name, tmp_path):
    kw = PID_CASES[name]
    ctrl = PID(dt=DT, **kw)
    if kw.get("sign", 1.0) < 0:  # a plant with a negative gain: flip the loop's plant by sign
        ctrl_loop = ctrl
        y, r, u = closed_loop(_Neg(ctrl_loop), 1)
        u = -u
    else:
        y, r, u = closed_loop(ctrl, 2)
    d = describe(ctrl)
    uc = run_c(d, y, r, tmp_path)
    assert rel_err(uc, u) <= 1e-9
    assert rel_err(run_python(d, y, r, tmp_path), u) <= 1e-9
    assert rel_err(run_c(d, y, r, tmp_path / "f", precision="float"), u) <= 1e-4


class _Neg:
    """A negative-gain loop: the plant sees -u (the PID's sign = -1 compensates)."""

    def __init__(self, c):
        self.c = c

    def init(self, y0):
        return self.c.init(y0)

    def step(self, s, y, r):
        u, s = self.c.step(s, y, r)
        return -u, s


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
@pytest.mark.parametrize("kw", [dict(order=2, b0=20.0, wc=4.0, wo=20.0, u_max=1.2),
                                dict(order=1, b0=6.0, wc=2.0, wo=10.0, input_delay=0.03,
                                     form="incremental"),
                                dict(order=2, b0=20.0, wc=4.0, wo=20.0, r_tau=0.3)])
def test_bumpless_start_and_prefix(kw, tmp_path):
    """init_bumpless in C and Python equals jadrc's; two prefixes link into one program."""
    ctrl = LADRC(dt=DT, **kw)
    y, r, u = closed_loop(ctrl, kw["order"], bumpless=(0.3, 0.0), steps=2000)
    d = describe(ctrl)
    uc = run_c(d, y, r, tmp_path, prefix="pitch", init=(1, 0.2, 0.3, 0.0))
    assert rel_err(uc, u) <= 1e-9
    assert abs(uc[0] - 0.3) < 0.01  # continues from u = 0.3 (a cold start gives -0.07..-0.17)
    assert rel_err(run_python(d, y, r, tmp_path, bumpless=(0.3, 0.0)), u) <= 1e-9
    # two controllers in one firmware: distinct prefixes, no clashing symbols
    write_export(d, "c", tmp_path / "two", prefix="roll")
    write_export(describe(PID(kp=1.0, ki=0.5, dt=DT)), "c", tmp_path / "two", prefix="yaw")
    main = tmp_path / "two" / "main.c"
    main.write_text('#include "roll_controller.h"\n#include "yaw_controller.h"\n'
                    "int main(void) { roll_state a; yaw_state b; roll_init(&a, 0); "
                    "yaw_init(&b, 0); return (int)(roll_step(&a, 0, 1) + yaw_step(&b, 0, 1)) "
                    "* 0; }\n")
    subprocess.run([CC, "-std=c99", "-Wall", "-Werror", "-o", str(tmp_path / "two" / "a.out"),
                    str(main), str(tmp_path / "two" / "roll_controller.c"),
                    str(tmp_path / "two" / "yaw_controller.c"), "-lm"],
                   check=True, capture_output=True, text=True)


def test_json_export_schema_and_refusals(tmp_path):
    ctrl = LADRC(2, 20.0, 4.0, 20.0, dt=DT, u_max=1.0, half_gain=(True, False))
    (path,) = write_export(describe(ctrl, tuning={"wc": 4.0}, source="test"), "json", tmp_path)
    d = json.loads(path.read_text())
    assert d["schema"] == "jadrc.controller/1" and d["type"] == "ladrc"
    assert np.asarray(d["Ad"]).shape == (3, 3) and len(d["L"]) == 3 and len(d["k"]) == 2
    assert d["k"] == pytest.approx([8.0, 4.0])  # halved (wc^2, 2 wc) / 2
    assert d["u_min"] is None and d["u_max"] == 1.0 and d["tuning"] == {"wc": 4.0}
    for bad, why in [(dict(eso_fal_delta=0.1), "nonlinear"), (dict(td_speed=100.0), "tracking"),
                     (dict(sef_fal_delta=0.1), "nonlinear")]:
        with pytest.raises(ExportError, match=why):
            describe(LADRC(2, 20.0, 4.0, 20.0, dt=DT, **bad))
    with pytest.raises(ExportError, match="continuous"):
        describe(LADRC(2, 20.0, 4.0, 20.0))
    with pytest.raises(ValueError, match="prefix must be a C identifier"):
        export_sources(describe(ctrl), "c", prefix="9lives")
    with pytest.raises(ValueError, match="format must be one of c, json, python"):
        export_sources(describe(ctrl), "rust")
    with pytest.raises(ValueError, match="C export only"):
        export_sources(describe(ctrl), "json", precision="float")


def test_load_controller_from_spec_and_result(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('[plant]\ntype = "process"\nK = 2.0\ntau = [1.0]\ndead_time = 0.2\n'
                    '[controller]\norder = 1\nb0 = 2.0\nwc = 1.0\nwo = 5.0\ndt = 0.05\n'
                    'u_max = 3.0\n[scenario]\nt_final = 5.0\n')
    ctrl, tuning, source = load_controller(spec)
    assert isinstance(ctrl, LADRC) and float(ctrl.wc) == 1.0 and tuning == {}
    res = {"final": {"params": {"wc": 1.5, "wo": 7.0}, "cost": 0.3,
                     "robustness": {"ms": 1.4}},
           "initial": {"params": {"wc": 1.0, "wo": 5.0}, "cost": 0.5},
           "baselines": {}, "parameters": ["wc", "wo"],
           "pid_references": {"simc_pid": {"params": {"kp": 0.5, "ki": 0.4}, "cost": 0.4}},
           "spec": {"source": str(spec), "toml": spec.read_text()}}
    rj = tmp_path / "result.json"
    rj.write_text(json.dumps(res))
    ctrl, tuning, source = load_controller(rj)
    assert float(ctrl.wc) == 1.5 and float(ctrl.wo) == 7.0 and float(ctrl.u_max) == 3.0
    assert ctrl.wc.dtype == jnp.float64
    # the recorded Ms is not copied: jadrc export recomputes the loop (tests/test_safety.py)
    assert tuning["objective"] == 0.3 and "ms" not in tuning and "final" in source
    pid, _, _ = load_controller(rj, "simc_pid")
    assert isinstance(pid, PID) and float(pid.kp) == 0.5 and float(pid.kd) == 0.0
    with pytest.raises(ValueError, match="allowed: final, initial, simc_pid"):
        load_controller(rj, "best")
    del res["spec"]
    rj.write_text(json.dumps(res))
    with pytest.raises(ValueError, match="no embedded spec"):
        load_controller(rj)


def test_export_cli(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('[plant]\ntype = "process"\nK = 2.0\ntau = [1.0]\n'
                    '[controller]\norder = 1\nb0 = 2.0\nwc = 1.0\nwo = 5.0\ndt = 0.05\n'
                    '[scenario]\nt_final = 5.0\n')
    run = [sys.executable, "-m", "jadrc.cli", "export", str(spec)]
    p = subprocess.run(run + ["--format", "python", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "o" / "jadrc_controller.py").is_file()
    p = subprocess.run(run + ["--format", "c", "--prefix", "1x", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "prefix must be a C identifier" in p.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(spec.read_text().replace("dt = 0.05", "dt = 0.05\neso_fal_delta = 0.1"))
    p = subprocess.run([sys.executable, "-m", "jadrc.cli", "export", str(bad), "--out",
                        str(tmp_path / "b")], capture_output=True, text=True)
    assert p.returncode == 2 and "nonlinear" in p.stderr and not (tmp_path / "b").exists()
