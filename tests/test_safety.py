"""Issue 40, safe to deploy: nothing unsafe leaves jadrc without a loud word.  The command-line
cases run the real command in a subprocess, the exports in a fresh directory."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from jadrc.analysis.robustness import b0_sign_problem, input_gain_sign, robustness_report
from jadrc.control import LADRC
from jadrc.export import load_checked
from jadrc.plants import LTIPlant, ProcessPlant

PROCESS = """
[plant]
type = "process"
K = 2.0
tau = [1.0]
dead_time = 0.2
[controller]
order = 1
b0 = {b0}
wc = 1.0
wo = 5.0
dt = 0.05
[scenario]
t_final = 5.0
reference = {{ type = "step" }}
"""

# the unstable plant 2/(s - 1) with u within +-10
UNSTABLE = """
[plant]
type = "lti"
A = [[1.0]]
B = [[2.0]]
C = [[1.0]]
[controller]
order = 1
b0 = {b0}
wc = 2.0
wo = 10.0
dt = 0.01
u_min = -10.0
u_max = 10.0
[scenario]
t_final = 5.0
reference = {{ type = "step" }}
"""


def _cli(args, cwd):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "jadrc.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def _lti(a, b, c=1.0):
    return LTIPlant(np.array([[a]]), np.array([[b]]), np.array([[c]]))


def test_input_gain_sign_of_stable_unstable_and_nonminimum_phase_plants():
    with jax.enable_x64(True):
        assert input_gain_sign(_lti(1.0, 2.0)) == 1  # 2/(s-1): DC gain -2, but b0 > 0
        assert input_gain_sign(_lti(-1.0, -3.0)) == -1
        assert input_gain_sign(ProcessPlant(K=-2.0, tau=[1.0, 2.0], dt=0.05)) == -1
        # (1 - 2 s) / (s + 1)^2: a right-half-plane zero, stable: the DC gain's sign
        nmp = LTIPlant(np.array([[0.0, 1.0], [-1.0, -2.0]]), np.array([[0.0], [1.0]]),
                       np.array([[1.0, -2.0]]))
        assert input_gain_sign(nmp) == 1
        # the same zero on an unstable plant: no clear sign, no verdict
        nmpu = LTIPlant(np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([[0.0], [1.0]]),
                        np.array([[1.0, -2.0]]))
        assert input_gain_sign(nmpu) is None
        plant = _lti(1.0, 2.0)
        bad = LADRC(1, -2.0, 2.0, 10.0, dt=0.01)
        assert "opposite sign" in b0_sign_problem(bad, plant)
        assert b0_sign_problem(LADRC(1, 2.0, 2.0, 10.0, dt=0.01), plant) is None
        assert not robustness_report(bad, plant)["stable"]


def test_export_refuses_an_unsafe_controller_and_force_writes_the_reasons(tmp_path):
    (tmp_path / "bad.toml").write_text(PROCESS.format(b0=-2.0))
    p = _cli(["export", "bad.toml", "--out", "x"], tmp_path)
    assert p.returncode == 4, p.stderr
    assert "refused, unsafe" in p.stderr and "opposite sign" in p.stderr
    assert "UNSTABLE" in p.stderr and "--force" in p.stderr
    assert not (tmp_path / "x").exists()  # nothing written
    p = _cli(["export", "bad.toml", "--out", "x", "--force"], tmp_path)
    assert p.returncode == 0, p.stderr
    head = (tmp_path / "x" / "jadrc_controller.h").read_text()
    assert "WARNING: UNSAFE, exported with --force" in head and "opposite sign" in head
    assert "Closed loop with the nominal plant: UNSTABLE" in head


def test_export_checks_read_the_tuning_and_state_the_real_loop(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(PROCESS.format(b0=2.0))
    res = {"final": {"params": {"wc": 1.0, "wo": 5.0}, "cost": 0.3, "diverged_runs": 2,
                     "robustness": {"ms": 1.29},  # a recorded number: not what is written
                     "constraints": {"ms": {"bound": 1.6, "sense": "max", "value": 2.29,
                                            "met": False}}},
           "initial": {"params": {"wc": 1.0, "wo": 5.0}, "cost": 0.5, "diverged_runs": 0},
           "baselines": {}, "parameters": ["wc", "wo"],
           "spec": {"source": str(spec), "toml": spec.read_text()}}
    rj = tmp_path / "result.json"
    rj.write_text(json.dumps(res))
    ctrl, tuning, _, checks = load_checked(rj)
    assert len(checks["unsafe"]) == 2
    assert "2 run(s) of this point diverged" in checks["unsafe"][0]
    assert "ms <= 1.6 (reached 2.29)" in checks["unsafe"][1]
    assert "ms" not in tuning  # the loop's numbers are recomputed, never copied
    with jax.enable_x64(True):
        ms = robustness_report(ctrl, ProcessPlant(K=2.0, tau=[1.0], dead_time=0.2, dt=0.05))["ms"]
    assert f"stable, Ms = {ms:.4g}" in checks["loop"]
    _, _, _, checks = load_checked(rj, "initial")  # the same loop, healthy records
    assert checks["unsafe"] == [] and f"Ms = {ms:.4g}" in checks["loop"]


def test_simulate_flags_a_runaway_output_and_the_sign_of_b0(tmp_path):
    (tmp_path / "u.toml").write_text(UNSTABLE.format(b0=-2.0))
    p = _cli(["simulate", "u.toml", "--out", "o", "--no-figures"], tmp_path)
    assert p.returncode == 3, p.stderr  # y reaches about -2000 for a reference of 1
    assert "opposite sign" in p.stderr and "DIVERGED" in p.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())["metrics"]
    assert m["diverged"] is True and "1000 x the run's scale" in m["diverged_reason"]
    assert 0 < m["t_diverged"] < 5.0
    # the right sign, with measurement noise: healthy; simulate makes no noise-free twin, so
    # the noise-induced control measures are null (not 0) and a note says why
    (tmp_path / "g.toml").write_text(UNSTABLE.format(b0=2.0) + "[scenario.noise]\nstd = 0.001\n")
    p = _cli(["simulate", "g.toml", "--out", "g", "--no-figures"], tmp_path)
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "g" / "metrics.json").read_text())["metrics"]
    assert m["diverged"] is False
    assert m["u_noise_var"] is None and m["u_noise_tv"] is None
    assert "twin" in m["u_noise_note"] and m["u_var"][0] > 0


def test_autotune_of_an_unstable_final_loop_exits_4_naming_b0_first(tmp_path):
    (tmp_path / "t.toml").write_text(
        PROCESS.format(b0=-2.0).replace("wo = 5.0", "wo = 1.9")
        + '[tune]\nparams = ["wc", "wo"]\niterations = 2\n'
        "population = 8\npolish_starts = 1\npolish_iterations = 1\n"
        "[tune.robustness]\nms = 1.6\n")
    p = _cli(["autotune", "t.toml", "--out", "o", "--no-figures", "--no-baselines", "--quiet"],
             tmp_path)
    assert p.returncode == 4, p.stderr
    err = [ln for ln in p.stderr.splitlines() if ln.startswith("jadrc: error")]
    assert "opposite sign" in err[0]  # the cause first
    assert "UNSTABLE" in err[1] and "Relax the bound" not in p.stderr
    assert "warning: the start's b0 = -2" in p.stderr  # said before the work too
    assert "warning: the start's wo/wc = 1.9" in p.stderr and "min_ratio = 3" in p.stderr
    assert (tmp_path / "o" / "result.json").is_file()


def test_all_diverged_with_a_stable_linear_loop_suggests_substeps():
    from types import SimpleNamespace

    from jadrc.cli.autotune import _all_diverged_hint

    res = SimpleNamespace(final={"diverged_runs": 4})
    hint = _all_diverged_hint(SimpleNamespace(controller=None), res, SimpleNamespace(S=4),
                              {"available": True, "stable": True, "ms": 1.2})
    assert "substeps" in hint and "integration" in hint and "b0" not in hint
    hint = _all_diverged_hint(SimpleNamespace(controller=SimpleNamespace(b0=1.0)), res,
                              SimpleNamespace(S=4), {"available": True, "stable": False})
    assert "sign of b0" in hint
    # the physics of that case: a 5 ms pole at dt = 0.02 with one RK4 substep per sample
    from jadrc.sim.closed_loop import simulate

    with jax.enable_x64(True):
        plant = LTIPlant(np.array([[0.0, 1.0], [0.0, -200.0]]), np.array([[0.0], [200.0]]),
                         np.array([[1.0, 0.0]]))
        ctrl = LADRC(2, 200.0, 2.0, 10.0, dt=0.02)
        assert robustness_report(ctrl, plant)["stable"]
        kw = dict(t_final=2.0, reference=1.0)
        assert bool(np.any(simulate(plant, ctrl, substeps=1, **kw).metrics.diverged))
        assert not bool(np.any(simulate(plant, ctrl, substeps=10, **kw).metrics.diverged))


STEP_CSV = Path(__file__).resolve().parents[1] / "docs" / "data" / "step_test.csv"


def _fit():
    from jadrc.analysis.identify import load_step_csv
    from jadrc.analysis.process_id import identify_process

    t, u, y = load_step_csv(STEP_CSV, columns=["time", "valve", "level"])
    return identify_process(t, u, y, models=("fopdt",))


def test_from_step_spec_carries_the_actuator_range_in_deviation_terms(tmp_path):
    import tomllib

    from jadrc.config.spec import load_spec
    from jadrc.export import operating_point
    from jadrc.tune.from_step import spec_from_fit

    fit = _fit()
    m = fit.best
    path = tmp_path / "spec.toml"
    path.write_text(spec_from_fit(fit, ms=1.7, u_range=(0.0, 100.0)))
    spec = load_spec(path)
    assert float(spec.controller.u_min) == pytest.approx(-m.u0, abs=1e-4)
    assert float(spec.controller.u_max) == pytest.approx(100.0 - m.u0, abs=1e-4)
    assert operating_point(spec)["u_op"] == pytest.approx(m.u0, abs=1e-4)
    raw = tomllib.loads(path.read_text())
    sp, ld = raw["scenario"]
    # room above (60) > below (40): both steady states move the valve up, a unit step's worth
    assert sp["reference"]["amplitude"] == pytest.approx(1.0)
    assert ld["disturbance"]["amplitude"] == pytest.approx(-1.0 / m.K, rel=1e-5)
    # an actuator with 0.2 of room: the steps shrink to 80 % of it, and say so
    tight = spec_from_fit(fit, ms=1.7, u_range=(m.u0 - 0.1, m.u0 + 0.2))
    raw = tomllib.loads(tight)
    assert raw["scenario"][1]["disturbance"]["amplitude"] == pytest.approx(-0.16, rel=1e-5)
    assert raw["scenario"][0]["reference"]["amplitude"] == pytest.approx(0.16 * m.K, rel=1e-5)
    assert "80 % of the actuator's room" in tight
    for bad, why in (((100.0, 0.0), "LO < HI"), ((50.0, 100.0), "lies outside it")):
        with pytest.raises(ValueError, match=why):
            spec_from_fit(fit, u_range=bad)
    # on the command line, a malformed range is refused before the identification runs
    data = Path(__file__).resolve().parents[1] / "docs" / "data" / "step_test.csv"
    p = _cli(["autotune", "--from-step", str(data), "--columns", "time,valve,level",
              "--u-range", "0;100", "--out", "o"], tmp_path)
    assert p.returncode == 2 and "--u-range: give LO,HI" in p.stderr, p.stderr
    assert "chosen" not in p.stdout and not (tmp_path / "o" / "spec.toml").exists()


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="no C compiler on this machine")
def test_exported_absolute_limits_replay_the_saturating_deviation_loop(tmp_path):
    """The spec's loop runs in deviation variables with the limits u_op + [u_min, u_max]; the
    exported C runs in absolute terms: with saturation active both give the same control."""
    from test_export import run_c

    from jadrc.export import describe, load_checked

    u_op, y_op, K, T, dt = 40.0, 62.0, 1.5, 8.0, 0.2
    spec = tmp_path / "s.toml"
    spec.write_text(f'[plant]\ntype = "process"\nK = {K}\ntau = [{T}]\nu_op = {u_op}\n'
                    f'y_op = {y_op}\n[controller]\norder = 1\nb0 = 0.19\nwc = 0.4\nwo = 2.0\n'
                    f'dt = {dt}\nr_tau = 2.0\nu_min = {-u_op}\nu_max = {100 - u_op}\n'
                    '[scenario]\nt_final = 5.0\n')
    ctrl_abs, _, _, checks = load_checked(spec)
    assert float(ctrl_abs.u_min) == 0.0 and float(ctrl_abs.u_max) == 100.0
    assert "u_op = 40" in checks["operating_point"] and checks["unsafe"] == []
    with jax.enable_x64(True):
        ctrl = LADRC(1, 0.19, 0.4, 2.0, dt=dt, r_tau=2.0, u_min=-u_op, u_max=100 - u_op)
        a = np.exp(-dt / T)
        n = 1500
        t = np.arange(n) * dt
        r = np.where(t >= 2, 120.0, 0.0) + np.where(t >= 150, -150.0, 0.0)  # both limits
        d = np.where(t >= 80, -20.0, 0.0)
        x, s = 0.0, ctrl.init_bumpless(0.0, 0.0, 0.0)
        ys, us = [], []
        for k in range(n):  # the deviation loop (a first-order process, exact ZOH)
            ys.append(x)
            u, s = ctrl.step(s, x, r[k])
            us.append(float(u))
            x = a * x + (1 - a) * K * (float(u) + d[k])
    y_dev, u_dev = np.array(ys), np.array(us)
    assert np.sum(u_dev >= 100 - u_op - 1e-12) > 20 and np.sum(u_dev <= -u_op + 1e-12) > 20
    d_abs = describe(ctrl_abs)
    assert d_abs["u_min"] == 0.0 and d_abs["u_max"] == 100.0
    u_c = run_c(d_abs, y_dev + y_op, r + y_op, tmp_path, init=(1, y_op, u_op, y_op))
    assert np.max(np.abs((u_c - u_op) - u_dev)) < 1e-9 * 100


def test_small_things_a_new_user_met():
    """Issue 40's smaller cases: a decimal-comma CSV is named as such; an Ms bound of 160 (for
    1.60) is refused; wo/wc under 2 is flagged; heat-map axes and colour bar carry units; a long
    title wraps instead of being clipped."""
    from jadrc.analysis.identify import load_step_csv
    from jadrc.cli.autotune import low_ratio_text
    from jadrc.config.spec import SpecError, parse_spec
    from jadrc.io import plotting

    csv = Path(os.environ.get("TMPDIR", "/tmp"))
    path = csv / f"jadrc-comma-{os.getpid()}.csv"
    path.write_text("t;u;y\n0,0;1,0;0,5\n0,1;1,0;0,6\n")
    try:
        with pytest.raises(ValueError, match=r"row 2, column 't'.*got '0,0' \(a decimal comma"):
            load_step_csv(path)
    finally:
        path.unlink()
    import tomllib

    base = tomllib.loads(PROCESS.format(b0=2.0) + '[tune]\nparams = ["wc"]\n')
    for key, v in (("ms", 160.0), ("mt", 12.0)):
        data = dict(base, tune=dict(base["tune"], robustness={key: v}))
        with pytest.raises(SpecError, match=rf"tune.robustness.{key}: {v:g} .*allowed: .*"
                                            rf"{key} <= 10"):
            parse_spec(data, "<t>")
    ok = dict(base, tune=dict(base["tune"], robustness={"ms": 1.6}))
    assert parse_spec(ok, "<t>").tune.robustness.ms == 1.6
    assert "wo/wc = 1.93" in low_ratio_text(LADRC(1, 2.0, 10.0, 19.3, dt=0.01))
    assert low_ratio_text(LADRC(1, 2.0, 10.0, 30.0, dt=0.01)) == ""
    assert plotting.key_label("controller.wo") == "controller.wo (rad/s)"
    assert plotting.key_label("plant.dead_time") == "plant.dead_time (s)"
    v = np.array([1.0, 2.0])
    fig = plotting.plot_heatmap(v, v, np.ones((2, 2)), np.ones((2, 2)), "controller.wc",
                                "controller.wo", "iae")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "controller.wc (rad/s)" and ax.get_ylabel() == "controller.wo (rad/s)"
    assert any("iae (output · s)" in a.get_ylabel() for a in fig.axes[2:])  # the colour bar
    from types import SimpleNamespace

    t = np.linspace(0, 1, 5)
    run = SimpleNamespace(t=t, y=t[:, None], r=t[:, None], u=t[:, None], metrics=None)
    long = "a motor speed loop with a load torque input, tuned for a fast setpoint " * 3
    fig = plotting.plot_response({"LADRC": run}, title=long)
    assert "\n" in fig._suptitle.get_text()
    assert fig.axes[1].get_ylabel() == "error r - y (plant units)"


def test_report_flags_a_scenario_that_ends_worse_than_at_the_start():
    from jadrc.io.reports import scenarios_md

    def point(sp, ld, scale=(1.0, 1.0), sat=0.0):
        return {"scenarios": {
            "setpoint": {"weight": 1.0, "measure": "iae", "scale": scale[0], "tracking": sp,
                         "noise": 0.0, "saturated_s": sat},
            "load": {"weight": 1.0, "measure": "iae", "scale": scale[1], "tracking": ld,
                     "noise": 0.0, "saturated_s": 0.0}}}

    # the raw sums: the setpoint term dominated and the load IAE got worse
    text = "\n".join(scenarios_md([("final (gradient, auto)", point(0.5, 0.0028, sat=0.3), 1),
                                   ("initial", point(0.9, 0.0011), 1)]))
    assert "Warning: scenario 'load' ends worse than at the start (IAE 0.0028 against 0.0011)" \
        in text
    assert "setpoint' ends worse" not in text and 'normalize = "start"' in text
    assert "0.5 (sat. 0.3 s)" in text  # the time at a control limit
    # normalized: the header gives each divisor, and no advice to normalize
    text = "\n".join(scenarios_md([("final (gradient, auto)", point(0.5, 0.0028, (0.9, 0.0011)),
                                    1), ("initial", point(0.9, 0.0011, (0.9, 0.0011)), 1)]))
    assert "load (IAE, weight 1, / 0.0011)" in text and "normalize =" not in text
    assert "ends worse" in text


def test_a_reference_line_states_the_batch_worst_ms_its_bound_is_judged_on():
    """The thermal case: SIMC at Ms 1.59 on the nominal plant, 1.72 at the batch's worst
    against a bound of 1.70: the line must not read as healthy."""
    from jadrc.cli.autotune import _ms_text

    simc = {"robustness": {"ms": 1.59},
            "constraints": {"ms": {"value": 1.7216, "bound": 1.7, "met": False}}}
    assert _ms_text(simc) == (", Ms 1.59 nominal, 1.72 worst of the batch > 1.7: the bound is "
                              "NOT met")
    ok = {"robustness": {"ms": 1.58}, "constraints": {"ms": {"value": 1.62, "bound": 1.7,
                                                             "met": True}}}
    assert _ms_text(ok) == ", Ms 1.58 nominal, 1.62 worst of the batch"
    assert _ms_text({"robustness": {"ms": 1.4}}) == ", Ms 1.4"
    assert _ms_text({"robustness": {}}) == ""


def test_loss_plot_gives_baselines_of_one_cost_one_labelled_line():
    from types import SimpleNamespace

    from jadrc.io import plotting

    res = SimpleNamespace(
        history=[{"iteration": i, "cost": 1.0 / (i + 1), "stage": "lbfgs"} for i in range(4)],
        baselines={"initial": {"cost": 1.0}, "hand_tuned": {"cost": 1.0},
                   "random_search": {"cost": 0.4}, "nelder_mead": {"cost": float("nan")}})
    ax = plotting.plot_loss(res).axes[0]
    labels = ax.get_legend_handles_labels()[1]
    assert "initial = hand_tuned" in labels and "random_search" in labels
    assert "initial" not in labels and "hand_tuned" not in labels and "nelder_mead" not in labels


def test_export_checks_a_schedule_at_every_scenario_operating_point(tmp_path):
    """A schedule stable at the first scenario's operating point and unstable at the second's
    (wc = 60 there against a 0.2 s dead time) is refused, naming that point."""
    spec = tmp_path / "s.toml"
    spec.write_text(PROCESS.format(b0=2.0).replace(
        "[scenario]\nt_final = 5.0\nreference = { type = \"step\" }\n",
        "[controller.schedule]\nknots = [0.0, 1.0]\nwc = [1.0, 60.0]\n"
        "[[scenario]]\nt_final = 5.0\nreference = { type = \"step\", amplitude = 0.0 }\n"
        "[[scenario]]\nt_final = 5.0\nreference = { type = \"step\", amplitude = 1.0 }\n"))
    ctrl, _, _, checks = load_checked(spec)
    assert len(checks["unsafe"]) == 1 and "UNSTABLE" in checks["unsafe"][0]
    assert "at r = 1" in checks["unsafe"][0] and "2 operating points" in checks["loop"]
    p = subprocess.run([sys.executable, "-m", "jadrc.cli", "export", str(spec), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert p.returncode == 4 and "UNSTABLE" in p.stderr and not (tmp_path / "o").exists()
