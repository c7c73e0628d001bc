"""Issue 16: the process-model plant (lags, zero, integrator, fractional dead time as leaves), the
PID reference controller, SIMC, and their place in specs, analysis and autotune."""

import json
import subprocess
import sys
import textwrap

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jadrc
from jadrc import signals
from jadrc.analysis import loop_analysis, robustness_report
from jadrc.analysis.linear import controller_polynomials, plant_polynomials
from jadrc.config.spec import SpecError, parse_spec
from jadrc.control import PID
from jadrc.plants import ProcessPlant
from jadrc.sim import simulate
from jadrc.tune.pid_reference import simc

DT = 0.05


def _reference_plant(K, tau, tz, theta, dt, integrating=False):
    """python-control: ZOH of the rational part times the interpolating delay FIR."""
    num = np.polymul([K], [tz, 1.0]) if tz else np.array([K])
    den = np.array([1.0])
    for t in tau:
        den = np.polymul(den, [t, 1.0])
    if integrating:
        den = np.polymul(den, [1.0, 0.0])
    G = control.c2d(control.tf(num, den), dt, "zoh")
    s = theta / dt
    m = int(np.floor(s + 1e-12))
    L = int(np.ceil(s - 1e-9))
    h = np.zeros(L + 1)
    h[m] += 1 - (s - m)
    if s - m > 1e-12:
        h[m + 1] += s - m
    return G * control.tf(h, np.r_[1.0, np.zeros(L)], dt)


CASES = [  # K, tau, tz, dead time (fractional: 14.6 samples), integrating
    (2.0, [3.0, 1.0], -0.5, 0.73, False),
    (1.0, [1.0], 0.0, 0.4, False),
    (0.5, [2.0, 2.0, 2.0], 0.0, 0.0, False),
    (0.3, [1.5], 0.7, 0.21, True),
]


@pytest.mark.parametrize("K,tau,tz,theta,integ", CASES)
def test_process_loop_analysis_and_simulation_match_python_control(K, tau, tz, theta, integ):
    p = ProcessPlant(K=K, tau=tau, tz=tz, dead_time=theta, integrating=integ, dt=DT)
    ref = _reference_plant(K, tau, tz, theta, DT, integ)
    num, den = plant_polynomials(p, DT)
    z = np.exp(1j * np.array([0.01, 0.3, 2.0, 20.0]) * DT)
    np.testing.assert_allclose(np.polyval(num, z) / np.polyval(den, z), ref(z), rtol=1e-9)
    pid = PID(kp=0.4, ki=0.08, kd=0.2, dt=DT)
    la = loop_analysis(pid, p)
    (nc, dc), (nf, _) = controller_polynomials(pid)
    C = control.tf(nc, dc, DT)
    Lr = ref * C
    Sr = np.max(np.abs(1 / (1 + Lr(np.exp(1j * la.omega * DT)))))
    assert Sr * (1 - 1e-9) <= la.Ms <= Sr * (1 + 1e-4)  # the grid's max, refined
    if la.stable:
        gm, pm, _, _ = control.margin(Lr)
        assert la.phase_margin == pytest.approx(pm, rel=1e-6, abs=1e-6)
        if np.isfinite(gm):
            assert la.gain_margin == pytest.approx(gm, rel=1e-6)
    # the simulated loop is this sampled-data model (RK4 of the lags, 4 substeps at 20 Hz)
    res = simulate(p, pid, reference=signals.Step(0.0), t_final=20.0, substeps=4)
    t = np.arange(400) * DT
    _, y = control.forced_response(control.feedback(ref, C) * control.tf(nf, dc, DT), T=t,
                                   U=np.ones_like(t))
    # (python-control's polynomial arithmetic with a triple pole is good to ~eps^(1/3))
    if la.stable:
        np.testing.assert_allclose(np.asarray(res.y)[:, 0], y, atol=2e-5 * max(1, np.abs(y).max()))


def test_margins_read_every_gain_crossover_as_python_control_does():
    """A delayed-input ESO's loop (a tuned ADRC on e^-s / (s + 1)) crosses |L| = 1 three times:
    at 0.66 rad/s with arg L = -122 deg, and twice near its resonance at 4.3-4.6 rad/s with L
    close to +1.  The last crossover alone gave PM -175 deg and a delay margin of 0 for a loop
    with Ms 1.59; like python-control, jadrc now reads the crossover whose margin is smallest
    in magnitude.  (python-control's root finder on this order-25 loop also returns spurious
    crossovers up to Nyquist where |L| is 0.01-0.23, so its own pick, -10.6 deg, is wrong here:
    compare with its genuine crossovers.)"""
    p = ProcessPlant(K=1.0, tau=[1.0], dead_time=1.0, dt=DT)
    c = jadrc.LADRC(order=1, b0=2.747, wc=2.778, wo=5.198, dt=DT, input_delay=1.0)
    la = loop_analysis(c, p)
    (nc, dc), _ = controller_polynomials(c)
    n, d = plant_polynomials(p, DT)
    L = control.tf(nc, dc, DT) * control.tf(np.trim_zeros(n, "f"), d, DT)
    _, pms, _, _, wcs, _ = control.stability_margins(L, returnall=True)
    genuine = [abs(abs(L(np.exp(1j * w * DT))) - 1) < 1e-6 for w in wcs]
    pms, wcs = np.asarray(pms)[genuine], np.asarray(wcs)[genuine]
    assert la.stable and len(wcs) == 3, wcs
    j = int(np.argmin(np.abs(pms)))
    assert la.phase_margin == pytest.approx(pms[j], rel=1e-6) and 50 < la.phase_margin < 70
    assert la.w_gain_crossover == pytest.approx(wcs[j], rel=1e-6)
    # the delay margin: the smallest extra delay that takes any crossover to -1
    lag = np.radians(np.mod(pms, 360.0)) / wcs
    assert la.delay_margin == pytest.approx(float(np.min(lag)), rel=1e-6)
    assert la.delay_margin < np.radians(la.phase_margin) / la.w_gain_crossover  # a resonance's
    # an extra delay just below it keeps the sampled loop stable, just above it does not
    k = int(la.delay_margin / DT)
    for extra, stable in ((k - 1, True), (k + 2, False)):
        Le = L * control.tf([1.0], [1.0] + [0.0] * extra, DT)
        poles = control.poles(control.feedback(Le))
        assert bool(np.max(np.abs(poles)) < 1) is stable, (extra, np.max(np.abs(poles)))


def test_process_analysis_is_float64_in_the_default_float32():
    with jax.enable_x64(False):
        r32 = robustness_report(PID(kp=2.0, ki=0.2, kd=1.0, dt=0.1),
                         ProcessPlant(K=1.0, tau=[10.0, 2.0], dead_time=1.55, dt=0.1))
    r64 = robustness_report(PID(kp=2.0, ki=0.2, kd=1.0, dt=0.1),
                     ProcessPlant(K=1.0, tau=[10.0, 2.0], dead_time=1.55, dt=0.1))
    for k in ("ms", "mt", "gain_margin", "phase_margin", "delay_margin", "noise_gain"):
        assert r32[k] == pytest.approx(r64[k], rel=1e-4), k


def test_dead_time_is_a_differentiable_leaf_with_a_finite_difference_gradient():
    p0 = ProcessPlant(K=1.0, tau=[2.0], dead_time=0.5, dt=0.1, max_dead_time=1.0)
    ctrl = jadrc.LADRC(order=1, b0=0.5, wc=0.8, wo=4.0, dt=0.1)

    def iae(theta):
        p = p0.with_params(["dead_time"], [theta])
        return simulate(p, ctrl, reference=signals.Step(0.0), t_final=15.0,
                        save="metrics").metrics.iae[0]

    for th in (0.33, 0.44, 0.57):  # off the kinks at whole samples (piecewise linear)
        g = float(jax.grad(iae)(jnp.asarray(th)))
        h = 1e-5
        fd = (float(iae(th + h)) - float(iae(th - h))) / (2 * h)
        assert np.isfinite(g) and g == pytest.approx(fd, rel=1e-4)
    # more dead time, worse IAE (the same controller)
    assert float(iae(0.9)) > float(iae(0.2))
    # a batch over the dead time is a vmap over the leaf, equal to the loop
    ths = jnp.array([0.0, 0.25, 0.6, 1.0])
    batch = jax.vmap(iae)(ths)
    np.testing.assert_allclose(batch, [float(iae(t)) for t in ths], rtol=1e-10)


@pytest.mark.parametrize("kd", [0.0, 0.6])
def test_pid_gains_have_the_same_gradient_in_reverse_and_forward_mode(kd):
    """A PI (kd = 0) with back-calculation had a zero reverse-mode gradient: the tracking time
    sqrt(T_i T_d) sat in a masked branch whose derivative at T_d = 0 is inf, 0 * inf = NaN,
    and the step's gradient guard turned the NaN into 0, so the tuned PID never moved."""
    p = ProcessPlant(K=1.0, tau=[5.0], dead_time=0.5, dt=0.1)

    def iae(g):
        pid = PID(kp=g[0], ki=g[1], kd=kd, dt=0.1, u_min=-1.5, u_max=1.5,
                  anti_windup="back_calculation")
        return simulate(p, pid, reference=signals.Step(0.0), t_final=20.0,
                        disturbance=signals.Step(10.0, 0.5), save="metrics").metrics.iae[0]

    g0 = jnp.array([1.8, 0.4])
    rev = np.asarray(jax.grad(iae)(g0))
    fwd = np.asarray(jax.jacfwd(iae)(g0))
    h = 1e-6
    fd = [(float(iae(g0 + h * e)) - float(iae(g0 - h * e))) / (2 * h) for e in np.eye(2)]
    assert np.all(np.abs(rev) > 1e-3), rev
    np.testing.assert_allclose(rev, fwd, rtol=1e-9)
    np.testing.assert_allclose(rev, fd, rtol=1e-4)


def test_whole_sample_dead_time_equals_the_input_delay_wrapper():
    ctrl = jadrc.LADRC(order=1, b0=1.0, wc=1.0, wo=5.0, dt=0.1)
    a = ProcessPlant(K=1.0, tau=[1.0], dead_time=0.3, dt=0.1)
    b = jadrc.plants.InputDelay(jadrc.plants.LTIPlant.from_tf([1.0], [1.0, 1.0]), 0.3, 0.1)
    ya = simulate(a, ctrl, reference=signals.Step(0.0), t_final=8.0).y
    yb = simulate(b, ctrl, reference=signals.Step(0.0), t_final=8.0).y
    np.testing.assert_allclose(ya, yb, atol=1e-10)


def test_pid_anti_windup_and_bumpless_start():
    p = ProcessPlant(K=1.0, tau=[5.0], dead_time=0.5, dt=0.1)
    kw = dict(kp=2.0, ki=0.8, dt=0.1, u_min=-1.2, u_max=1.2)
    over = {}
    for aw in ("none", "clamping", "back_calculation"):
        res = simulate(p, PID(**kw, anti_windup=aw), reference=signals.Step(0.0), t_final=40.0,
                       save="metrics")
        over[aw] = float(res.metrics.overshoot[0])
    assert over["none"] > 2 * max(over["clamping"], over["back_calculation"])
    pid = PID(kp=1.5, ki=0.3, kd=0.4, dt=0.1, b=0.5)
    st = pid.init_bumpless(y=0.7, u=0.35, r=0.7)
    u, _ = pid.step(st, 0.7, 0.7)
    assert float(u) == pytest.approx(0.35, abs=1e-12)
    # series form converts to the parallel gains
    s = PID(kp=2.0, form="series", ti=4.0, td=1.0, dt=0.1)
    assert (float(s.kp), float(s.ki), float(s.kd)) == pytest.approx((2.5, 0.5, 2.0))


def test_simc_rules_and_half_rule():
    # FOPDT K e^-theta s / (tau s + 1), tau_c = theta (+ dt/2 in the sampled loop)
    r = simc(ProcessPlant(K=2.0, tau=[10.0], dead_time=1.0, dt=0.1), 0.1)
    th = 1.05
    assert r["form"] == "PI" and r["theta"] == pytest.approx(th)
    assert r["kc"] == pytest.approx(10.0 / (2.0 * 2 * th)) and r["ti"] == pytest.approx(8 * th)
    # half rule, SOPDT: tau = [10, 4, 1], theta0 = 0.5: tau2 = 4 + 0.5, theta = 0.5 + 0.5 + dt/2
    r = simc(ProcessPlant(K=1.0, tau=[4.0, 10.0, 1.0], dead_time=0.5, dt=0.1), 0.1)
    assert r["form"] == "PID" and r["tau1"] == 10.0 and r["tau2"] == pytest.approx(4.5)
    assert r["theta"] == pytest.approx(1.05) and r["td"] == pytest.approx(4.5)
    assert r["kp"] == pytest.approx(r["kc"] * (1 + r["td"] / r["ti"]))
    # an RHP zero adds to the dead time; an integrating process
    r = simc(ProcessPlant(K=1.0, tau=[5.0], dead_time=0.5, dt=0.1), 0.1)
    r2 = simc(ProcessPlant(K=1.0, tau=[5.0, 1e-9], tz=-0.7, dead_time=0.5, dt=0.1), 0.1)
    assert r2["theta"] == pytest.approx(r["theta"] + 0.7, rel=1e-6)
    r = simc(ProcessPlant(K=0.5, tau=[0.2], dead_time=1.0, integrating=True, dt=0.1), 0.1)
    assert r["form"] == "PI" and r["kc"] == pytest.approx(1 / (0.5 * 2 * 1.25))
    with pytest.raises(ValueError, match="left-half-plane zero"):
        simc(ProcessPlant(K=1.0, tau=[5.0, 1.0], tz=2.0, dt=0.1), 0.1)


SPEC = """
[plant]
type = "process"
K = 1.0
tau = [4.0, 1.0]
dead_time = 0.6

[controller]
order = 1
b0 = 0.25
wc = 0.5
wo = 2.0
dt = 0.2

[scenario]
t_final = 30.0
reference = { type = "step", t0 = 0.0 }
disturbance = { type = "step", t0 = 15.0, amplitude = 1.0 }
"""


def _spec(extra="", plant="", controller=None):
    import tomllib

    text = SPEC
    if controller is not None:
        text = text.split("[controller]")[0] + controller + "\n[scenario]" + \
            text.split("[scenario]")[1]
    text = text.replace('dead_time = 0.6\n', 'dead_time = 0.6\n' + plant)
    return parse_spec(tomllib.loads(text + extra), "<test>")


@pytest.mark.parametrize("plant,controller,match", [
    ("", None, None),
    ('max_dead_time = -1.0\n', None, r"plant\.max_dead_time: must be a finite number >= 0"),
    ("", "[controller]\ntype = 'pid'\nki = 0.1\ndt = 0.2\n", r"controller\.kp: required"),
    ("", "[controller]\ntype = 'pid'\nkp = 1.0\nkd = -0.5\ndt = 0.2\n", r"controller\.kd"),
    ("", "[controller]\ntype = 'pid'\nkp = 1.0\nwc = 3.0\ndt = 0.2\n", r"controller\.wc"),
    ("", "[controller]\ntype = 'pid'\nkp = 1.0\nsign = 2.0\ndt = 0.2\n", r"sign must be 1"),
    ("", "[controller]\ntype = 'PID'\nkp = 1.0\ndt = 0.2\n", r"controller\.type: must be one"),
    ("", "[controller]\norder = 1\nb0 = 1.0\nwc = 1.0\nwo = 4.0\ncontinuous = true\n",
     r"plant\.dead_time: needs a discrete controller"),
])
def test_spec_errors_name_the_key(plant, controller, match):
    if match is None:
        s = _spec(controller="[controller]\ntype = 'pid'\nkp = 1.0\nki = 0.2\ndt = 0.2\n")
        assert isinstance(s.controller, PID) and isinstance(s.plant, ProcessPlant)
        return
    with pytest.raises(SpecError, match=match):
        _spec(plant=plant, controller=controller)


@pytest.mark.parametrize("text,match", [
    ("dead_time = -0.5", r"plant\.dead_time: must be a finite number >= 0"),
    ("tau = []", r"no lag"),
    ("tz = 1.0\ntau = [2.0]", r"a zero needs at least two lags"),
    ("K = 0.0", r"K must be nonzero"),
])
def test_process_plant_errors(text, match):
    import tomllib

    base = SPEC.replace("tau = [4.0, 1.0]\ndead_time = 0.6\n", "")
    doc = base.replace('K = 1.0\n', 'K = 1.0\n' + text + "\n") if not text.startswith("K") \
        else base.replace('K = 1.0\n', text + "\n")
    with pytest.raises(SpecError, match=match):
        parse_spec(tomllib.loads(doc), "<test>")


def test_robust_batch_varies_process_and_lti_leaves_within_their_structure():
    tune = """
[tune]
params = ["wc", "wo"]
[tune.bounds]
wc = [0.1, 2.0]
wo = [0.3, 10.0]
[tune.robust]
samples = 3
[tune.robust.vary]
"""
    s = _spec(tune + "dead_time = { dist = 'uniform', low = 0.4, high = 0.9 }\n",
              plant="max_dead_time = 1.0\n")
    assert s.tune.robust.vary["dead_time"]["high"] == 0.9
    with pytest.raises(SpecError, match=r"dead_time.*raise plant\.max_dead_time"):
        _spec(tune + "dead_time = { dist = 'uniform', low = 0.4, high = 1.3 }\n")
    s = _spec(tune + "'tau.1' = { dist = 'uniform', low = 3.0, high = 5.0 }\n")
    from jadrc.tune import Problem

    pr = Problem(s)
    taus = np.asarray(pr.plants.tau)[:, 0]
    assert taus.shape == (3,) and np.all((taus >= 3.0) & (taus <= 5.0))
    # LTI matrices are leaves too: "A.2.1" (row 2, column 1)
    lti = jadrc.plants.LTIPlant.from_tf([1.0], [1.0, 3.0, 2.0])
    assert "A.2.1" in lti.parameter_names()
    assert float(lti.with_params(["A.2.1"], [-5.0]).A[1, 0]) == -5.0


def test_autotune_reports_simc_and_tuned_pid_references(tmp_path):
    spec_path = tmp_path / "p.toml"
    spec_path.write_text(SPEC + textwrap.dedent("""
        [tune]
        params = ["wc", "wo"]
        optimizer = "slsqp"  # as autotune --from-step writes
        iterations = 3
        [tune.bounds]
        wc = [0.1, 2.0]
        wo = [0.3, 10.0]
        [tune.cost]
        tracking = "iae"
        [tune.robustness]
        ms = 1.8
        [tune.baselines]
        rule_k = []
        random_search = false
        nelder_mead = false
        cmaes = false
        """))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "jadrc.cli", "autotune", str(spec_path), "--out",
                        str(out), "--quiet", "--no-figures"], capture_output=True, text=True,
                       timeout=900)
    assert r.returncode in (0, 4), r.stderr
    d = json.loads((out / "result.json").read_text())
    refs = d["pid_references"]
    assert set(refs) == {"simc_pid", "tuned_pid"}
    simc_e, tuned = refs["simc_pid"], refs["tuned_pid"]
    assert simc_e["simc"]["form"] in ("PI", "PID") and simc_e["robustness"]["available"]
    # the tuned PID starts at SIMC and keeps the best point: feasible-first, then the objective
    if simc_e["constraints"]["ms"]["met"]:
        assert tuned["cost"] <= simc_e["cost"] + 1e-9
    assert tuned["constraints"]["ms"]["value"] == pytest.approx(
        tuned["robustness"]["ms"], rel=1e-6)
    rep = (out / "report.md").read_text()
    assert "PID references" in rep and "Against simc_pid" in rep and "Against tuned_pid" in rep
    assert "reference simc_pid" in r.stdout
    # the command line's Ms is the nominal plant's beside the batch's worst, judged on the bound
    line = next(ln for ln in r.stdout.splitlines() if "reference simc_pid" in ln)
    worst = simc_e["constraints"]["ms"]["value"]
    assert f"Ms {simc_e['robustness']['ms']:.3g} nominal, {worst:.3g} worst of the batch" in line
    assert ("NOT met" in line) == (not simc_e["constraints"]["ms"]["met"])


@pytest.mark.parametrize("form", ["positional", "incremental", "transfer_function"])
@pytest.mark.parametrize("disc", ["zoh", "euler"])
def test_delayed_input_eso_transfer_function_is_the_simulated_loop(form, disc):
    dt = 0.1
    p = ProcessPlant(K=1.0, tau=[1.0], dead_time=0.3, dt=dt)
    ctrl = jadrc.LADRC(order=1, b0=1.0, wc=1.0, wo=6.0, dt=dt, input_delay=0.3, form=form,
                       discretization=disc)
    (nc, dc), (nf, _) = controller_polynomials(ctrl)
    num, den = plant_polynomials(p, dt)
    G, C, F = (control.tf(a, b, dt) for a, b in ((num, den), (nc, dc), (nf, dc)))
    t = np.arange(150) * dt
    _, y = control.forced_response(control.feedback(G, C) * F, T=t, U=np.ones_like(t))
    res = simulate(p, ctrl, reference=signals.Step(0.0), t_final=15.0, substeps=4)
    np.testing.assert_allclose(np.asarray(res.y)[:, 0], y, atol=1e-8)
    # without the delay in the analysis the loop would differ (the delay is not dropped)
    r = robustness_report(ctrl, p)
    r0 = robustness_report(jadrc.LADRC(order=1, b0=1.0, wc=1.0, wo=6.0, dt=dt, form=form,
                                discretization=disc), p)
    assert r["available"] and abs(r["ms"] - r0["ms"]) > 1e-3


def test_sweep_over_pid_gain_and_fractional_dead_time_equals_single_runs():
    from jadrc.sweep import run_sweep

    sweep = """
[sweep]
rank_by = "iae"
[sweep.grid]
"controller.kp" = { log = [0.3, 2.0, 2] }
"plant.dead_time" = { linear = [0.25, 0.95, 2] }
"""
    pid = "[controller]\ntype = 'pid'\nkp = 1.0\nki = 0.2\nkd = 0.5\ndt = 0.2\n"
    spec = _spec(sweep, plant="max_dead_time = 1.0\n", controller=pid)
    res = run_sweep(spec, devices=1)
    for i in range(4):
        kp, th = res.params["controller.kp"][i], res.params["plant.dead_time"][i]
        p = spec.plant.with_params(["dead_time"], [th])
        c = PID(kp=kp, ki=0.2, kd=0.5, dt=0.2)
        m = simulate(p, c, **{k: v for k, v in spec.sim_kwargs.items() if k != "key"},
                     save="metrics").metrics
        assert float(np.ravel(res.metrics["iae"][i])[0]) == pytest.approx(float(m.iae[0]),
                                                                          rel=1e-9)
    bad = sweep.replace("0.95, 2", "1.4, 2")
    with pytest.raises(SpecError, match=r"plant\.dead_time.*raise plant\.max_dead_time"):
        _spec(bad, plant="max_dead_time = 1.0\n", controller=pid)


def test_shipped_process_spec_parses_and_its_references_exist():
    from pathlib import Path

    from jadrc.config.spec import load_spec

    spec = load_spec(Path(__file__).parents[1] / "tuning" / "process_sopdt.toml")
    assert isinstance(spec.plant, ProcessPlant) and spec.tune.robustness.ms == 1.6
    assert spec.tune.params == ["wc", "wo", "b0"]
    rule = simc(spec.plant, spec.controller.dt)
    assert rule["form"] == "PID" and rule["theta"] == pytest.approx(1.5 + 0.05)
    r = robustness_report(spec.controller, spec.plant)
    assert r["available"] and r["stable"] and r["ms"] < 1.6  # a feasible start
