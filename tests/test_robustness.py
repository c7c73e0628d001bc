"""Issue 16 (first part): the robustness of a tuning (Ms, margins, noise gain), exact for LTI
plants in both precisions, nonlinear plants linearized at the final reference's equilibrium."""

import json

import jax
import numpy as np
import pytest

import jadrc
from jadrc.analysis import linearize, loop_analysis, robustness_report
from jadrc.plants import InputDelay, LTIPlant, MotionStage, Nonlinear37

PLANT = LTIPlant.from_tf([2.0], [1.0, 3.0, 2.0])


@pytest.mark.parametrize("x64", [True, False])
def test_robustness_of_an_lti_loop_is_the_loop_analysis_in_both_precisions(x64):
    with jax.enable_x64(x64):
        ctrl = jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=1e-3)
        r = robustness_report(ctrl, PLANT)
    with jax.enable_x64(True):
        la = loop_analysis(jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=1e-3), PLANT)
    assert r["available"] and r["stable"] and r["plant_stable"] and not r["linearized"]
    for k, v in (("ms", la.Ms), ("mt", la.Mt), ("gain_margin", la.gain_margin),
                 ("phase_margin", la.phase_margin), ("delay_margin", la.delay_margin),
                 ("noise_gain", la.noise_to_control)):
        assert r[k] == pytest.approx(v, rel=1e-9), k  # float32 included: host float64
    assert r["wo_over_wc"] == pytest.approx(5.0)
    json.dumps(r, allow_nan=False)  # JSON-ready: no inf / NaN


def test_nonlinear_plant_is_linearized_at_the_final_reference():
    lti, x_op, u_op = linearize(Nonlinear37(a3=1.0, a1=0.5, b=2.0), 1.5)
    # y'' = a3 y'^3 + a1 y + b u at y = 1.5, y' = 0: u = -a1 y / b, A = [[0, 1], [a1, 0]]
    np.testing.assert_allclose(x_op, [1.5, 0.0], atol=1e-12)
    assert float(u_op[0]) == pytest.approx(-0.5 * 1.5 / 2.0, rel=1e-12)
    np.testing.assert_allclose(np.asarray(lti.A), [[0.0, 1.0], [0.5, 0.0]], atol=1e-12)
    np.testing.assert_allclose(np.asarray(lti.B), [[0.0], [2.0]], atol=1e-12)
    r = robustness_report(jadrc.LADRC(2, 2.0, 4.5, 20.0, dt=1e-3), Nonlinear37(a1=0.5, b=2.0), 1.5)
    assert r["linearized"] and not r["plant_stable"] and r["stable"]
    assert r["operating_point"]["u"] == pytest.approx(-0.375)
    assert r["gain_margin"] < 1  # open-loop unstable: a lower gain margin


def test_dead_time_is_kept_and_degenerate_linearizations_are_refused():
    dt = 1e-2
    ctrl = jadrc.LADRC(1, 1.0, 1.0, 5.0, dt=dt)
    plain = robustness_report(ctrl, LTIPlant.from_tf([1.0], [1.0, 1.0]))
    delayed = robustness_report(ctrl, InputDelay(LTIPlant.from_tf([1.0], [1.0, 1.0]), 0.1, dt))
    assert delayed["delay_margin"] == pytest.approx(plain["delay_margin"] - 0.1, abs=1e-9)
    assert delayed["ms"] > plain["ms"]
    r = robustness_report(jadrc.LADRC(2, 25.0, 20.0, 80.0, dt=1e-3), MotionStage(), 0.0)
    assert not r["available"] and "no gain from u to y" in r["reason"]
    r = robustness_report(jadrc.LADRC(2, 1.0, 4.5, 20.0, dt=1e-3, td_speed=50.0), PLANT)
    assert not r["available"] and "tracking differentiator" in r["reason"]
    unstable = robustness_report(jadrc.LADRC(2, -1.0, 4.5, 20.0, dt=1e-3), PLANT)
    assert not unstable["stable"] and unstable["phase_margin"] is None  # meaningless: None


def test_autotune_reports_robustness_of_every_point(tmp_path):
    from jadrc.config.spec import parse_spec
    from jadrc.io.reports import tune_report_md
    from jadrc.tune import Problem, autotune

    spec = parse_spec({
        "plant": {"type": "lti", "num": [2.0], "den": [1.0, 3.0, 2.0]},
        "controller": {"order": 2, "b0": 2.0, "wc": 3.0, "wo": 15.0, "dt": 0.002},
        "scenario": {"t_final": 3.0, "reference": {"type": "step", "t0": 0.1}},
        "tune": {"params": ["wc", "wo"], "iterations": 3, "optimizer": "adam",
                 "baselines": {"rule_grid": 2, "nelder_mead": False}}})
    res = autotune(spec)
    for e in [res.initial, res.final, *res.baselines.values()]:
        r = e["robustness"]
        assert r["available"] and r["ms"] >= 1.0 and r["stable"]
    md = tune_report_md(spec, res, Problem(spec))
    assert "| method | Ms | Mt | gain margin" in md and "exact sampled-data loop" in md


def _lti_spec(robustness=None, **tune):
    from jadrc.config.spec import parse_spec

    d = {"plant": {"type": "lti", "num": [2.0], "den": [1.0, 3.0, 2.0]},
         "controller": {"order": 2, "b0": 2.0, "wc": 3.0, "wo": 15.0, "dt": 0.005},
         "scenario": {"t_final": 2.0, "reference": {"type": "step", "t0": 0.1},
                      "disturbance": {"type": "step", "t0": 1.0, "amplitude": 1.0}},
         "tune": {"params": ["wc", "wo"], "iterations": 6, "optimizer": "lbfgs",
                  "bounds": {"wc": [0.5, 30.0], "wo": [2.0, 300.0]}, **tune}}
    if robustness is not None:
        d["tune"]["robustness"] = robustness
    return parse_spec(d)


@pytest.mark.parametrize("optimizer", ["lbfgs", "slsqp"])
def test_robustness_constraints_are_enforced_or_reported(optimizer):
    from jadrc.tune import autotune

    free = autotune(_lti_spec(optimizer=optimizer), baselines=False)
    ms_free = free.final["robustness"]["ms"]
    ms_init = free.initial["robustness"]["ms"]
    assert ms_free > ms_init + 0.1  # the unconstrained optimum buys tracking with robustness
    bound = 0.5 * (ms_free + ms_init)
    res = autotune(_lti_spec({"ms": bound}, optimizer=optimizer), baselines=False)
    c = res.final["constraints"]["ms"]
    assert c["met"] and c["value"] <= bound * (1 + 1e-3)
    assert res.final["robustness"]["ms"] == pytest.approx(c["value"], rel=1e-9)
    assert res.final["tracking"] >= free.final["tracking"]  # robustness costs tracking


def test_slsqp_takes_binding_constraints_in_fewer_simulations_than_the_penalty():
    """The same binding constraint (the unconstrained optimum has PM 40 deg): L-BFGS on the
    exact penalty stalls along it (71 simulations, 85 before its noise-floor stop, and a cost
    of 0.31 where SLSQP finds 0.053 in 12); SLSQP takes it as a constraint.  (Ms <= 1.35 reads
    alike: 89 simulations and 0.71 against 14 and 0.375, measured before that stop; not
    repeated here.)"""
    from jadrc.tune import autotune

    runs = {o: autotune(_lti_spec({"phase_margin": 55.0}, optimizer=o, iterations=30),
                        baselines=False) for o in ("lbfgs", "slsqp")}
    for r in runs.values():
        assert all(c["met"] for c in r.final["constraints"].values()), r.final
    assert runs["slsqp"].simulations * 4 <= runs["lbfgs"].simulations
    assert runs["slsqp"].final["cost"] <= runs["lbfgs"].final["cost"] * (1 + 1e-3)


def test_slsqp_keeps_the_bounds_and_ratio_constraints_and_records_its_iterations():
    from jadrc.tune import autotune
    from jadrc.tune.config import TuneConfig
    from jadrc.tune.solvers import LBFGS, SLSQP, FirstOrder, solver_for

    # the solver of each optimizer (autotune's gradient run and the tuned PID share it)
    for opt, cls in (("lbfgs", LBFGS), ("slsqp", SLSQP), ("adam", FirstOrder)):
        assert type(solver_for(TuneConfig(params=["wc"], optimizer=opt))) is cls

    res = autotune(_lti_spec({"phase_margin": 55.0}, optimizer="slsqp", iterations=8,
                             constraints=[{"num": "wo", "den": "wc", "min_ratio": 3.0}]),
                   baselines=False)
    for h in res.history:
        p = h["params"]
        assert p["wo"] >= 3.0 * p["wc"] * (1 - 1e-9), h
        assert 0.5 * (1 - 1e-9) <= p["wc"] <= 30.0 * (1 + 1e-9), h
    assert res.history[0]["params"] == pytest.approx(res.initial["params"], rel=1e-12)
    assert 2 <= len(res.history) <= 8
    assert res.final["constraints"]["phase_margin"]["met"]
    assert res.final["cost"] < res.initial["cost"]
    assert res.final["params"]["wo"] >= 3.0 * res.final["params"]["wc"] * (1 - 1e-9)
    one = autotune(_lti_spec({"phase_margin": 55.0}, optimizer="slsqp", iterations=1),
                   baselines=False)
    assert len(one.history) == 1 and one.final["params"] == pytest.approx(one.initial["params"])


@pytest.mark.parametrize("optimizer", ["lbfgs", "slsqp"])
def test_an_infeasible_constraint_exits_4_naming_it(tmp_path, optimizer):
    import os
    import subprocess
    import sys

    spec = tmp_path / "s.toml"
    spec.write_text("""
[plant]
type = "lti"
num = [2.0]
den = [1.0, 3.0, 2.0]
[controller]
order = 2
b0 = 2.0
wc = 3.0
wo = 15.0
dt = 0.005
[scenario]
t_final = 2.0
[scenario.reference]
type = "step"
t0 = 0.1
[tune]
params = ["wc", "wo"]
iterations = 4
optimizer = "OPTIMIZER"
[tune.robustness]
ms = 1.0001
""".replace("OPTIMIZER", optimizer))
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "jadrc.cli", "autotune", str(spec), "--out",
                        str(out), "--no-baselines", "--no-figures", "--quiet"],
                       env=dict(os.environ, JAX_PLATFORMS="cpu"), capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 4, p.stderr
    assert "[tune.robustness] not met: ms <= 1.0001" in p.stderr
    assert ('tune.optimizer = "slsqp"' in p.stderr) is (optimizer != "slsqp")
    res = json.loads((out / "result.json").read_text())
    c = res["final"]["constraints"]["ms"]
    assert not c["met"] and c["value"] <= res["initial"]["constraints"]["ms"]["value"]
    assert "NOT MET" in (out / "report.md").read_text()


@pytest.mark.parametrize("table, msg", [
    ({"ms": 1.0}, "tune.robustness.ms: must be > 1"),
    ({"gain_margin": 0.5}, "tune.robustness.gain_margin: must be a factor > 1"),
    ({"phase_margin": -10.0}, "tune.robustness.phase_margin: must be a finite number > 0"),
    ({"phase_margin": 95.0}, "in \\(0, 90\\) degrees"),
    ({"delay_margin": -1.0}, "tune.robustness.delay_margin: must be a finite number > 0"),
    ({"Ms": 2.0}, "tune.robustness.Ms: unknown key"),
])
def test_robustness_constraint_keys_are_checked(table, msg):
    from jadrc.config.spec import SpecError

    with pytest.raises(SpecError, match=msg):
        _lti_spec(table)


def test_constraint_gradients_match_central_differences():
    from jadrc.tune import Problem

    pr = Problem(_lti_spec({"ms": 1.5, "phase_margin": 50.0}))
    rc = pr.robustness
    z = np.log([8.0, 20.0])  # both constraints violated here (Ms 1.59, PM 47 deg)
    g = rc.violations(z)
    J = rc.jacobian(z)
    assert g.shape == (2,) and J.shape == (2, 2)
    h = 1e-4
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (rc.violations(z + e) - rc.violations(z - e)) / (2 * h)
        np.testing.assert_allclose(J[:, j], fd, rtol=1e-3, atol=1e-6)
    # the penalty and its gradient, where a constraint is violated (else both are flat zero)
    assert np.any(g > 0), g
    pen, viol, d = rc.penalty(z, grad=True)
    np.testing.assert_array_equal(viol, g)
    assert pen > 0
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (rc.penalty(z + e)[0] - rc.penalty(z - e)[0]) / (2 * h)
        assert d[j] == pytest.approx(fd, rel=1e-3, abs=1e-6), (j, d, fd)
    # the full objective's gradient carries it: value_and_grad against central differences
    J0, _, gz = pr.value_and_grad(z)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (pr.value(z + e)[0] - pr.value(z - e)[0]) / (2 * h)
        assert gz[j] == pytest.approx(fd, rel=1e-3), (j, gz, fd)


@pytest.mark.parametrize("names", [("ms",), ("mt", "noise_gain"), ("gain_margin",),
                                   ("phase_margin", "delay_margin", "ms")])
def test_the_constraints_compute_only_their_measures_with_the_full_analysis_values(names):
    """The constraints' host analysis computes only the quantities they bound (an Ms bound
    skips the margins and |T|); each is the full loop analysis's value, bit for bit."""
    from jadrc.analysis.linear import loop_quantities
    from jadrc.analysis.margins import MEASURES
    from jadrc.tune import Problem

    bounds = {"ms": 1.5, "mt": 1.3, "noise_gain": 50.0, "gain_margin": 2.0,
              "phase_margin": 50.0, "delay_margin": 0.01}
    pr = Problem(_lti_spec({n: bounds[n] for n in names}))
    z = np.log([8.0, 20.0])
    (m,) = pr.robustness.measures(z)
    assert set(m) == {*names, "stable", "radius"}
    with jax.enable_x64(True):
        la = loop_analysis(pr.controller(np.exp(z)), PLANT)
    full = {"ms": la.Ms, "mt": la.Mt, "noise_gain": la.noise_to_control,
            "gain_margin": la.gain_margin, "phase_margin": la.phase_margin,
            "delay_margin": la.delay_margin}
    for n in names:
        assert m[n] == full[n], n
    assert m["stable"] == la.stable
    assert m["radius"] == float(np.max(np.abs(la.poles)))
    # what is not asked for is not computed: no margins and no |T| for an Ms bound
    (nc, dc), _ = jadrc.analysis.controller_polynomials(pr.controller(np.exp(z)))
    _, (npl, dpl) = pr.robustness.plants[0]  # (operating point, polynomials)
    q = loop_quantities(nc, dc, npl, dpl, 0.005, wc=8.0, wo=20.0, want=("Ms",))
    assert set(q) == {"Ms", "stable", "poles"}
    with pytest.raises(ValueError, match="unknown measures.*'margin'"):
        loop_quantities(nc, dc, npl, dpl, 0.005, wc=8.0, wo=20.0, want=("margin",))
    assert "margins" in MEASURES


def test_the_grid_cache_serves_the_plant_response_with_the_same_values():
    """The constraints keep each plant's response on recent grids: a point that differs in
    wo alone (a central difference) reuses it, and every value is the uncached one."""
    from jadrc.analysis.linear import frequency_scale, loop_quantities
    from jadrc.tune import Problem

    pr = Problem(_lti_spec({"ms": 1.5, "mt": 1.3}))
    rc = pr.robustness
    grids = rc._grids[0]
    for z in (np.log([8.0, 20.0]), np.log([8.0, 20.5]), np.log([8.0, 19.5])):
        (m,) = rc.measures(z)
        with jax.enable_x64(True):
            la = loop_analysis(pr.controller(np.exp(z)), PLANT)
        assert (m["ms"], m["mt"]) == (la.Ms, la.Mt)
    assert len(grids) == 1  # the same wc: one grid (the sampled loop's ends at Nyquist)
    (omega, zz, c, d), = grids.values()
    assert not c.flags.writeable
    _, (npl, dpl) = rc.plants[0]  # (operating point, polynomials)
    with jax.enable_x64(True):
        ctrl = pr.controller(np.exp(z))
        (nc, dc), _ = jadrc.analysis.controller_polynomials(ctrl)
        wc, wo = frequency_scale(ctrl)
    cached = loop_quantities(nc, dc, npl, dpl, 0.005, wc=wc, wo=wo, cache=grids)
    assert len(grids) == 1  # served from the cache
    fresh = loop_quantities(nc, dc, npl, dpl, 0.005, wc=wc, wo=wo)
    for k in ("Ms", "Mt", "gain_margin", "phase_margin", "delay_margin", "noise"):
        assert cached[k] == fresh[k], k
    rc.measures(np.log([8.5, 20.0]))  # another wc: another grid
    assert len(grids) == 2


def test_a_point_that_cannot_be_analysed_is_the_worst_not_a_crash():
    """An L-BFGS trial far outside the bounds (exp(z) overflows) crashed the host callback
    with LinAlgError ("Array must not contain infs or NaNs"); it now violates every constraint
    by UNUSABLE, worse than any analysable (even unstable) loop, and the penalized objective
    stays finite."""
    from jadrc.tune import Problem

    pr = Problem(_lti_spec({"ms": 1.5, "phase_margin": 50.0}))
    rc = pr.robustness
    for z in ([800.0, 3.0], [3.0, float("nan")], [300.0, 300.0]):
        g = rc.violations(np.asarray(z))
        assert np.all(np.isfinite(g)) and np.all(g == rc.UNUSABLE), (z, g)
        pen, _, d = rc.penalty(np.asarray(z), grad=True)
        assert np.isfinite(pen) and np.all(np.isfinite(d)), (z, pen, d)
    ok = rc.violations(np.log([4.0, 20.0]))
    unstable = rc.violations(np.log([4.0, 1e4]))
    assert np.all(ok < rc.UNUSABLE) and np.all(unstable < rc.UNUSABLE)


def test_a_binding_constraint_is_recognised_for_the_cli_note():
    from jadrc.cli.autotune import _binds

    assert _binds({"value": 1.699, "bound": 1.7, "sense": "max"})
    assert not _binds({"value": 1.5, "bound": 1.7, "sense": "max"})
    assert _binds({"value": 45.0, "bound": 45.0, "sense": "min"})
    assert not _binds({"value": 60.0, "bound": 45.0, "sense": "min"})
    assert not _binds({"value": None, "bound": 45.0, "sense": "min"})


def test_robustness_figure_shows_the_peaks_and_the_bound_from_minus_60_db(tmp_path):
    """|T| of this loop falls to ~1e-8 at the Nyquist frequency: the |S| and |T| axes start at
    1e-3 (-60 dB) so that the peaks and the bound fill them, and each loop's Ms is labelled."""
    import matplotlib

    matplotlib.use("Agg")
    from jadrc.io import plotting

    la = loop_analysis(jadrc.LADRC(2, 2.0, 5.0, 25.0, dt=1e-3), PLANT)
    T = np.abs(np.asarray(la.L) / (1 + np.asarray(la.L)))
    assert T.min() < 1e-5
    fig = plotting.plot_robustness({"final": la}, ms_bound=2.0)
    fig.savefig(tmp_path / "r.png")
    for ax in fig.axes[:2]:
        lo, hi = ax.get_ylim()
        assert lo == pytest.approx(1e-3) and hi > 2.0
    assert any(f"Ms {la.Ms:.2f}" in t.get_text() for t in fig.axes[0].get_legend().get_texts())
