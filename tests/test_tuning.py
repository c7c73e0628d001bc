"""jadrc autotune: known optimum, gradients, robust tuning, divergence, CLI, determinism."""

import copy
import json
import math
import tomllib

import jax
import numpy as np
import pytest

import jadrc
from jadrc import cli
from jadrc.config.spec import SpecError, default_spec_text, parse_spec
from jadrc.tune import Problem, autotune

B, LAM = 2.0, 0.04  # plant b/s; J(wc) = 1/(2 wc) + LAM wc/(2 B^2) -> wc* = B / sqrt(LAM) = 10


def _known_optimum_spec(optimizer, iterations, lr=0.1):
    return parse_spec({
        "plant": {"type": "lti", "num": [B], "den": [1.0, 0.0]},
        "controller": {"order": 1, "b0": B, "wc": 3.0, "wo": 50.0, "continuous": True},
        "scenario": {"t_final": 1.5, "dt": 2e-4, "reference": {"type": "step", "t0": 0.0}},
        "tune": {"params": ["wc"], "optimizer": optimizer, "iterations": iterations,
                 "learning_rate": lr, "patience": 40, "min_delta": 1e-7,
                 "bounds": {"wc": [1.0, 100.0]},
                 "cost": {"tracking": "ise", "effort_weight": LAM, "noise_weight": 0.0},
                 "baselines": {"random_search": False, "nelder_mead": False,
                               "cmaes": False}},
    })


@pytest.mark.parametrize("optimizer,iterations,tol", [("lbfgs", 30, 0.005), ("adam", 200, 0.03)])
def test_lands_on_closed_form_optimum(optimizer, iterations, tol):
    """Matched first-order loop: e = exp(-wc t), u = wc e / b0, so
    ISE + LAM * effort = 1/(2 wc) + LAM wc / (2 b0^2), minimized at wc = b0 / sqrt(LAM)."""
    spec = _known_optimum_spec(optimizer, iterations)
    res = autotune(spec, baselines=False)
    wc = res.final["params"]["wc"]
    assert wc == pytest.approx(B / math.sqrt(LAM), rel=tol)
    J_closed = 1 / (2 * wc) + LAM * wc / (2 * B**2)
    assert res.final["cost"] == pytest.approx(J_closed, rel=2e-3)
    assert res.final["cost"] < res.initial["cost"]
    # the tuned controller back from the result, ready to simulate
    ctrl = res.controller()
    assert float(ctrl.wc) == pytest.approx(wc, rel=1e-12)
    assert float(res.controller("initial").wc) == pytest.approx(res.initial["params"]["wc"])
    assert type(ctrl) is type(spec.controller)
    with pytest.raises(ValueError, match=r"no point 'best'; the points are 'final', 'initial'"):
        res.controller("best")


def _short_default(**tune_over):
    data = tomllib.loads(default_spec_text())
    data["scenario"]["t_final"] = 5.0
    data["tune"].update(tune_over)
    return data


@pytest.mark.parametrize("mode", ["forward", "reverse"])
def test_full_objective_gradient_matches_finite_differences(mode):
    data = _short_default(mode=mode)
    data["tune"]["cost"]["effort_weight"] = 1e-4
    p = Problem(parse_spec(data))
    z = np.log([4.6, 24.0])
    J, summ, g = p.value_and_grad(z)
    assert summ["diverged"] == 0 and summ["noise"] > 0
    for i in range(2):
        h = 1e-5
        e = np.zeros(2)
        e[i] = h
        fd = (p.value(z + e)[0] - p.value(z - e)[0]) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-4), (mode, i, g[i], fd)


def _motion_spec(robust, samples=8, iterations=25):
    spec = {
        "plant": {"type": "motion_stage"},
        "controller": {"order": 2, "b0": 25.0, "wc": 15.0, "wo": 150.0, "dt": 1e-3,
                       "u_min": -3.5, "u_max": 3.5},
        "scenario": {"t_final": 1.0, "reference": {"type": "smooth_step", "duration": 0.3},
                     "disturbance": {"type": "step", "t0": 0.6, "amplitude": 0.2},
                     "noise": {"std": 1e-4}},
        "tune": {"params": ["wc", "wo"], "iterations": iterations, "optimizer": "adam",
                 "learning_rate": 0.1, "bounds": {"wc": [2.0, 80.0], "wo": [5.0, 400.0]},
                 "cost": {"tracking": "iae", "noise_weight": 1e-3},
                 "baselines": {"rule_grid": 4, "nelder_mead": False}},
    }
    if robust:
        spec["tune"]["robust"] = {"samples": samples, "aggregate": "cvar", "alpha": 0.75,
                                  "vary": {"inertia_scale": {"dist": "uniform", "low": 0.5,
                                                             "high": 2.0}}}
    return spec


def test_cvar_tuning_lowers_cvar_over_the_batch():
    robust = parse_spec(_motion_spec(True))
    nominal = parse_spec(_motion_spec(False))
    r_rob = autotune(robust, baselines=False)
    r_nom = autotune(nominal, baselines=False)
    p = Problem(robust)
    cvar_rob = p.value(p.z_of(r_rob.final["params"]))[0]
    cvar_nom = p.value(p.z_of(r_nom.final["params"]))[0]
    assert cvar_rob < cvar_nom
    assert p.S == 8 and np.ptp(p.variations["inertia_scale"]) > 0.5


def test_diverging_start_is_rescued_without_nan():
    # a small global stage: the rescue is the point here, not the search's resolution
    data = _short_default(iterations=8, population=16, polish_iterations=2)
    data["scenario"]["t_final"] = 8.0
    data["controller"]["wc"] = 6.0  # (6, 20) diverges on eq. 3.7
    data["tune"]["cost"]["noise_keys"] = 1  # the rescue is the point here, not the noise measure
    res = autotune(parse_spec(data), baselines=False)
    assert res.initial["diverged_runs"] == 1 and res.initial["cost"] == 10.0
    assert res.final["diverged_runs"] == 0 and res.final["cost"] < 1.0
    assert all(np.isfinite(h["cost"]) for h in res.history)
    # Adam path: rejected steps never leave NaN in the optimizer state
    data["tune"]["optimizer"] = "adam"
    res2 = autotune(parse_spec(data), baselines=False)
    assert res2.final["cost"] < 10.0
    assert all(np.isfinite(v) for h in res2.history for v in h["params"].values())


def test_same_seed_same_result():
    spec = _motion_spec(True, samples=4, iterations=6)
    a = autotune(parse_spec(copy.deepcopy(spec)), baselines=True)
    b = autotune(parse_spec(copy.deepcopy(spec)), baselines=True)
    assert a.final == b.final and a.history == b.history
    assert a.baselines == b.baselines
    spec["tune"]["seed"] = 1
    c = autotune(parse_spec(spec), baselines=False)
    assert c.history[0]["cost"] != a.history[0]["cost"]  # other plant samples, other keys


def test_cli_autotune_end_to_end(tmp_path):
    spec = _motion_spec(False, iterations=5)
    spec["tune"]["baselines"]["hand"] = {"wc": 20.0, "wo": 60.0}
    path = tmp_path / "tiny.toml"
    lines = []

    def dump(prefix, d):
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {json.dumps(v)}")
        for k, v in d.items():
            if isinstance(v, dict):
                dump(f"{prefix}.{k}" if prefix else k, v)

    dump("", spec)
    path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    rc = cli.main(["autotune", str(path), "--out", str(out), "--quiet"])
    assert rc == 0
    r = json.loads((out / "result.json").read_text())
    for k in ("initial", "final", "baselines", "history", "simulations", "wall_s"):
        assert k in r
    t = r["timings"]  # every phase timed, within the run's wall time
    assert set(t) == {"gradient_s", "baselines_s", "pid_references_s", "robustness_s"}
    assert all(v >= 0 for v in t.values()) and sum(t.values()) <= r["wall_s"] + 1e-6
    assert t["baselines_s"] > 0
    assert set(r["final"]["params"]) == {"wc", "wo"} and np.isfinite(r["final"]["cost"])
    assert {"initial", "hand_tuned", "random_search"} <= set(r["baselines"])
    assert any(k.startswith("rule_wo_") for k in r["baselines"])
    for b in r["baselines"].values():
        assert b["simulations"] >= 1 and "cost" in b and "params" in b
    assert r["history"][0]["iteration"] == 0 and "params" in r["history"][0]
    assert r["final"]["cost"] <= r["initial"]["cost"]
    for f in ("loss.png", "responses.png", "tradeoff.png", "report.md"):
        assert (out / f).stat().st_size > 100
    assert "| method |" in (out / "report.md").read_text()


@pytest.mark.parametrize("over,match", [
    ({"params": ["wq"]}, r"tune\.params: 'wq' is not a scalar controller leaf"),
    ({"params": []}, r"tune\.params: must be a non-empty list"),
    ({"iterations": 0}, r"tune\.iterations: must be an integer >= 1"),
    ({"optimizer": "newton"}, r"tune\.optimizer: must be one of"),
    ({"bounds": {"wc": [5.0, 1.0]}}, r"tune\.bounds\.wc: must be \[low, high\]"),
    ({"bounds": {"wx": [1.0, 2.0]}}, r"tune\.bounds\.wx: not a tuned parameter"),
    ({"robust": {"samples": 4, "vary": {"mass": {"low": 1, "high": 2}}}},
     r"tune\.robust\.vary\.mass: not a scalar parameter"),
    ({"robust": {"aggregate": "median"}}, r"tune\.robust\.aggregate: must be one of"),
    ({"cost": {"tracking": "rms"}}, r"tune\.cost\.tracking: must be one of"),
    ({"constraints": [{"num": "wo", "den": "wc"}]}, r"tune\.constraints\[0\]: must be a table"),
])
def test_tune_spec_errors(over, match):
    data = _short_default()
    data["tune"] = {**data["tune"], **over}
    with pytest.raises(SpecError, match=match):
        parse_spec(data)


def test_ratio_constraint_is_enforced():
    data = _short_default(iterations=5, population=16, polish_iterations=2)
    data["tune"]["cost"]["noise_keys"] = 1
    data["tune"]["constraints"] = [{"num": "wo", "den": "wc", "min_ratio": 6.0}]
    spec = parse_spec(data)
    p = Problem(spec)
    z = p.project(np.log([5.0, 20.0]))
    assert math.exp(z[1]) >= 6.0 * math.exp(z[0]) - 1e-9
    res = autotune(spec, baselines=False)
    for h in res.history:
        assert h["params"]["wo"] >= 6.0 * h["params"]["wc"] * (1 - 1e-9)


def test_h2_penalty_option():
    data = _short_default(iterations=3)
    data["tune"]["cost"]["h2_weight"] = 1.0
    p = Problem(parse_spec(data))
    J, s, g = p.value_and_grad(np.log([4.6, 24.0]))
    assert s["h2"] > 0 and np.all(np.isfinite(g))


def test_jax_float64_enabled_for_reference_tests():
    assert jax.config.jax_enable_x64


def test_default_spec_is_stored_once_and_show_spec_prints_it(capsys):
    from pathlib import Path

    from jadrc.cli import main

    repo = Path(__file__).resolve().parents[1]
    assert not (repo / "tuning" / "default.toml").exists()  # one copy: the packaged spec
    assert main(["show-spec"]) == 0
    assert capsys.readouterr().out == default_spec_text()
    assert parse_spec(tomllib.loads(default_spec_text())).tune is not None
    for name in ("motion_stage.toml", "motion_stage_robust.toml"):
        from jadrc.config.spec import load_spec

        spec = load_spec(repo / "tuning" / name)
        assert spec.tune is not None
        assert spec.tune.baselines.hand == {"wc": 50.0, "wo": 100.0, "b0": 25.0}


def test_ctrl_c_keeps_the_best_so_far(monkeypatch):
    spec = parse_spec(_motion_spec(False, iterations=20))
    calls = {"n": 0}
    orig = Problem.value_and_grad

    def interrupting(self, z):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return orig(self, z)

    monkeypatch.setattr(Problem, "value_and_grad", interrupting)
    res = autotune(spec)
    assert res.interrupted and len(res.history) == 3
    assert res.final["cost"] == min(h["cost"] for h in res.history)
    assert res.baselines == {}


def test_loop_weights_scale_the_tracking_cost():
    base = _motion_spec(False, iterations=2)
    p1 = Problem(parse_spec(copy.deepcopy(base)))
    base["tune"]["cost"]["loop_weights"] = [3.0]
    p3 = Problem(parse_spec(base))
    z = np.log([15.0, 150.0])
    assert p3.value(z)[1]["tracking"] == pytest.approx(3 * p1.value(z)[1]["tracking"], rel=1e-9)
    base["tune"]["cost"]["loop_weights"] = [1.0, 2.0]
    with pytest.raises(SpecError, match="loop_weights: must have 1 value"):
        parse_spec(base)


def test_noise_measure_is_the_mean_over_fixed_noise_keys():
    """One noise draw must not decide the result: with noise_keys = K the measure is the mean
    of K fixed realizations (the same for every candidate)."""
    data = _short_default()
    data["scenario"]["t_final"] = 3.0
    data["tune"]["cost"]["noise_keys"] = 4
    spec = parse_spec(data)
    p = Problem(spec)
    assert p.sims_per_eval == 8
    z = np.log([4.5, 20.0])
    J, summ = p.value(z)
    kw = {k: v for k, v in spec.sim_kwargs.items() if k != "key"}
    ctrl = p.controller(np.exp(z))
    one = [float(jadrc.simulate(spec.plant, ctrl, key=k, save="metrics", noise_twin=True,
                                **kw).metrics.u_noise_var[0])
           for k in jax.random.split(p.keys[0], 4)]
    assert summ["noise"] == pytest.approx(np.mean(one), rel=1e-9)
    assert np.std(one) > 0.05 * np.mean(one)  # the draws differ: the mean is not one of them
    assert p.value(z)[0] == J  # fixed keys: the same value again
    with pytest.raises(SpecError, match=r"tune\.cost\.noise_keys"):
        bad = _short_default()
        bad["tune"]["cost"]["noise_keys"] = 0
        parse_spec(bad)


def test_batches_of_any_size_run_through_one_compiled_program():
    """value_batch evaluates in blocks of ``block`` rows (the last padded): each row equals its
    single evaluation, and batches of 5, 12 and 30 rows compile the batched objective once."""
    data = _short_default()
    data["scenario"]["t_final"] = 0.5
    data["tune"]["baselines"]["rule_grid"] = 4
    p = Problem(parse_spec(data))
    assert p.block == 4
    rng = np.random.default_rng(1)
    Z = np.stack([p.project(rng.uniform(p.lo, p.hi)) for _ in range(30)])
    J30, aux30 = p.value_batch(Z)
    assert J30.shape == (30,) and np.asarray(aux30["tracking"]).shape[0] == 30
    before = p._value_batch._cache_size()
    J5, _ = p.value_batch(Z[:5])
    J12, _ = p.value_batch(Z[:12])
    assert p._value_batch._cache_size() == before == 1
    np.testing.assert_allclose(J5, J30[:5], rtol=1e-12)
    np.testing.assert_allclose(J12, J30[:12], rtol=1e-12)
    for i in (0, 4, 29):
        assert p.value(Z[i])[0] == pytest.approx(J30[i], rel=1e-10)


def test_lbfgs_step_compiles_once():
    """optax's initial L-BFGS state has weak-typed scalars and the returned state none: the
    problem strips them, so every iteration reuses the first compilation."""
    data = _short_default()
    data["scenario"]["t_final"] = 0.05
    data["tune"]["cost"]["noise_keys"] = 1
    del data["tune"]["robustness"]
    p = Problem(parse_spec(data))
    z, state = p.project(p.z0), None
    for _ in range(3):
        J, _, _, z, state, _, _ = p.lbfgs_step(z, state)
        z = p.project(z)
        assert np.isfinite(J)
    assert p._lbfgs.step._cache_size() == 1


def test_lbfgs_step_simulates_each_point_once_and_caps_a_stalled_search(monkeypatch):
    """The search's accepted trial is the next iteration's start: simulated once, with the
    values a fresh evaluation gives; a stalled iteration's search stops at
    LBFGS_STALLED_TRIALS points (one compilation for both lengths)."""
    from jadrc.tune import lbfgs
    from jadrc.tune.lbfgs import LBFGS_STALLED_TRIALS

    data = _short_default()
    data["scenario"]["t_final"] = 0.5
    data["tune"]["cost"]["noise_keys"] = 1
    p = Problem(parse_spec(data))
    z, state = p.project(p.z0), None
    J, _, g, z_new, state, n_ls, n_sim = p.lbfgs_step(z, state)
    assert n_sim == 1 + n_ls  # nothing remembered yet: the start and every trial
    z2 = p.project(z_new)
    J2, s2, g2, _, _, n_ls2, n_sim2 = p.lbfgs_step(z2, state)
    assert n_sim2 == n_ls2  # the start was the accepted trial: not simulated again
    Jf, sf, gf = p.value_and_grad(z2)  # a fresh evaluation of the same point
    assert J2 == Jf and s2 == sf and np.array_equal(g2, gf)
    assert J == p.value_and_grad(z)[0]
    # from the same start as a stall (any cost is at or above -inf) the search gets the short
    # cap: here one trial point (the uncapped search above needed more)
    assert n_ls >= 2 and LBFGS_STALLED_TRIALS >= 2
    monkeypatch.setattr(lbfgs, "LBFGS_STALLED_TRIALS", 1)
    _, _, _, _, _, n_ls3, n_sim3 = p.lbfgs_step(z, None, stall_at=-np.inf)
    assert n_ls3 == 1 and n_sim3 <= 2
    assert p._lbfgs.step._cache_size() == 1


def test_lbfgs_stops_after_a_line_search_that_found_no_decrease():
    """A line search that used all its trial points after an iteration that improved by less
    than min_delta: the float32 noise floor, where the next iteration would repeat it, so
    L-BFGS stops there. A failed search while the cost still falls (a penalty's kink) does
    not stop it."""
    from types import SimpleNamespace

    from jadrc.tune.lbfgs import LBFGS_LINESEARCH_STEPS as MAX
    from jadrc.tune.lbfgs import LBFGS_STALLED_TRIALS as STALLED
    from jadrc.tune.optimize import run_lbfgs

    class Fake:
        sims_per_eval = 2

        def __init__(self, costs, searches):
            self.costs, self.searches, self.calls = costs, searches, 0
            self.stalled = []
            self.cfg = SimpleNamespace(iterations=len(searches), min_delta=1e-4, patience=10)

        def lbfgs_step(self, z, state, stall_at):
            J, n_ls = self.costs[self.calls], self.searches[self.calls]
            self.calls += 1
            self.stalled.append(not J < stall_at)
            return J, {}, np.zeros(1), z - 0.1, state, n_ls, 1 + n_ls

        def project(self, z):
            return z

    def run(p):
        tr = SimpleNamespace(sims=0, record=lambda *a: None)
        run_lbfgs(p, tr, 0, np.zeros(1), None, None, None)
        return tr.sims

    p = Fake([1.0, 0.5, 0.49999, 0.49998, 0.49997], [1, 3, MAX, 1, 1])
    assert run(p) == 2 * (2 + 4 + 1 + MAX)
    assert p.calls == 3  # the failed search at the noise floor ends the run
    assert p.stalled == [False, False, True]  # the threshold the problem caps the search at
    p = Fake([1.0, 0.5, 0.49999, 0.49998, 0.49997], [1, 3, STALLED, 1, 1])
    run(p)
    assert p.calls == 3  # a stalled iteration's search is exhausted at STALLED points
    p = Fake([1.0, 0.5, 0.49999, 0.49998, 0.49997], [1, 3, STALLED - 1, 1, 1])
    run(p)
    assert p.calls == 5  # one that succeeded within them does not stop the run
    p = Fake([1.0, 0.5, 0.4, 0.3, 0.2], [1, MAX, MAX, 1, 1])
    run(p)
    assert p.calls == 5  # failed searches while the cost falls: it ran all its iterations


def test_a_diverged_run_never_scores_below_a_healthy_start():
    """A cost scaled so that the healthy start costs more than diverged_penalty (10): the
    penalty is raised above it (a program input: nothing recompiles), with a note, and a
    diverged point then costs more than the start."""
    data = _short_default(iterations=2, population=8, polish_iterations=1)
    data["tune"]["cost"]["tracking_weight"] = 1e5
    data["tune"]["cost"]["noise_keys"] = 1
    p = Problem(parse_spec(data))
    J0, s0 = p.value(p.z0)
    pen = p.cfg.cost.diverged_penalty
    assert s0["diverged"] == 0 and J0 > pen
    z_bad = p.z_of({"wc": 6.0, "wo": 20.0})  # diverges on eq. 3.7 (see the rescue test)
    Jb, sb = p.value(z_bad)
    assert sb["diverged"] == 1 and Jb == pytest.approx(pen) and Jb < J0  # the defect
    note = p.raise_penalty_above(J0)
    assert "raised to" in note and p.penalty > 10 * J0
    Jb2, _ = p.value(z_bad)
    assert Jb2 == pytest.approx(p.penalty) and Jb2 > J0
    assert p.raise_penalty_above(J0) == ""  # already above: unchanged
    res = autotune(parse_spec(data), baselines=False, progress=False)
    assert res.problem.penalty > res.initial["cost"] and res.problem.notes
    assert all(h["cost"] <= res.problem.penalty for h in res.history)


def test_a_solver_run_on_a_problem_directly_raises_the_penalty_too():
    """The Python API's path (a solver on a Problem, no autotune): the start's evaluation in
    Start.complete sets the penalty's floor, noted once."""
    from jadrc.io.progress import Progress
    from jadrc.tune.optimize import Tracker
    from jadrc.tune.solvers import LBFGS, Start

    data = _short_default(iterations=2, population=8, polish_iterations=1)
    data["tune"]["cost"]["tracking_weight"] = 1e5
    data["tune"]["cost"]["noise_keys"] = 1
    p = Problem(parse_spec(data))
    pen = p.penalty
    tr = Tracker(p, Progress("t", False), 2, False)
    st = Start(p.z0).complete(p, tr, gradient=True)
    assert st.cost > pen and p.penalty > 10 * st.cost and len(p.notes) == 1
    LBFGS().run(p, tr, st)
    assert len(p.notes) == 1 and tr.best[0] <= st.cost
