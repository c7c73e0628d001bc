"""Weighted scenario lists (``[[scenario]]``): parsing, the tuning objective as the weighted sum
of single-scenario objectives (values and gradients), divergence, robustness at every operating
point, and the autotune / simulate outputs per scenario."""

import json
import subprocess
import sys
import textwrap
import tomllib

import numpy as np
import pytest

from jadrc.config.spec import SpecError, parse_spec
from jadrc.tune import Problem

HEAD = """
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
"""
SETPOINT = """
t_final = 20.0
reference = { type = "step", t0 = 0.0 }
"""
LOAD = """
t_final = 30.0
disturbance = { type = "step", t0 = 1.0, amplitude = 1.0 }
"""
TUNE = """
[tune]
params = ["wc", "wo"]
iterations = 2
population = 16
polish_iterations = 2
[tune.bounds]
wc = [0.1, 2.0]
wo = [0.3, 10.0]
[tune.cost]
tracking = "ise"
"""


def _two(w_load=0.5, load_extra='tracking = "iae"\n', tune=TUNE):
    return (HEAD + '[[scenario]]\nname = "setpoint"\n' + SETPOINT
            + f'[[scenario]]\nname = "load"\nweight = {w_load}\n' + load_extra + LOAD + tune)


def _spec(text):
    return parse_spec(tomllib.loads(text), "<test>")


def test_scenario_list_parses_with_names_weights_and_the_first_as_sim_kwargs():
    spec = _spec(_two())
    assert [sc.name for sc in spec.scenarios] == ["setpoint", "load"]
    assert [sc.weight for sc in spec.scenarios] == [1.0, 0.5]
    assert [sc.tracking for sc in spec.scenarios] == [None, "iae"]
    assert spec.sim_kwargs is spec.scenarios[0].sim_kwargs
    assert spec.scenarios[1].sim_kwargs["t_final"] == 30.0
    one = _spec(HEAD + "[scenario]\n" + SETPOINT)
    assert len(one.scenarios) == 1 and one.scenarios[0].name == "scenario"


@pytest.mark.parametrize("text,match", [
    ("scenario = []\n" + HEAD, r"scenario: an empty list"),
    (HEAD + '[[scenario]]\nname = "a"\n' + SETPOINT + '[[scenario]]\nname = "a"\n' + LOAD,
     r"scenario\[1\]\.name: 'a' is already the name of scenario\[0\]"),
    (HEAD + '[[scenario]]\nname = "a b"\n' + SETPOINT, r"scenario\[0\]\.name: must be a str"),
    (HEAD + '[[scenario]]\nname = 3\n' + SETPOINT, r"scenario\[0\]\.name: must be a str"),
    (HEAD + '[[scenario]]\nweight = 0.0\n' + SETPOINT + '[[scenario]]\nweight = 0.0\n' + LOAD,
     r"scenario: every \[\[scenario\]\] has weight 0"),
    (HEAD + '[[scenario]]\nweight = -1.0\n' + SETPOINT, r"scenario\[0\]\.weight: must be a fin"),
    (HEAD + '[[scenario]]\n' + SETPOINT + '[[scenario]]\ntracking = "rms"\n' + LOAD,
     r"scenario\[1\]\.tracking: must be one of 'ise', 'iae', 'itae'"),
    (HEAD + '[[scenario]]\n' + SETPOINT + '[[scenario]]\nt_final = 5.0\n'
     'reference = { type = "stp" }\n', r"scenario\[1\]\.reference\.type: must be one of"),
    (HEAD + '[[scenario]]\n' + SETPOINT + '[[scenario]]\nfoo = 1\n' + LOAD,
     r"scenario\[1\]\.foo: unknown key"),
    (_two(tune="") + '[sweep]\naxes = { "controller.wc" = [0.3, 0.6] }\n',
     r"sweep: a sweep runs one scenario; this spec has 2 \[\[scenario\]\] tables"),
])
def test_scenario_list_errors_name_the_key(text, match):
    with pytest.raises(SpecError, match=match):
        _spec(text)


@pytest.mark.parametrize("normalize", ["start", "none"])
def test_objective_is_the_weighted_sum_of_single_scenario_objectives_and_gradients(normalize):
    """Two scenarios (an ISE setpoint step, an IAE load step with weight 0.5) in one objective
    equal the two single-scenario objectives, each divided by its value at the start point
    (normalize = "start", the default) or not ("none"), summed with the weights: value and
    gradient."""
    tune = TUNE + f'normalize = "{normalize}"\n'
    multi = Problem(_spec(_two(tune=tune)))
    a = Problem(_spec(HEAD + "[scenario]\n" + SETPOINT + TUNE))
    b = Problem(_spec(HEAD + "[scenario]\n" + LOAD + TUNE.replace('"ise"', '"iae"')))
    assert multi.sims_per_eval == a.sims_per_eval + b.sims_per_eval
    Ta, Tb = (a.value(a.z0)[0], b.value(b.z0)[0]) if normalize == "start" else (1.0, 1.0)
    np.testing.assert_allclose(multi.tracking_scale(), [Ta, Tb], rtol=1e-10)
    assert multi.tracking_scale_note == ("start" if normalize == "start" else "raw")
    if normalize == "start":  # every scenario's term starts at its weight
        assert multi.value(multi.z0)[0] == pytest.approx(1.0 + 0.5, rel=1e-10)
    for z in (multi.z0, multi.z0 + np.array([0.3, -0.2])):
        Jm, sm, gm = multi.value_and_grad(z)
        Ja, sa, ga = a.value_and_grad(z)
        Jb, sb, gb = b.value_and_grad(z)
        assert Jm == pytest.approx(Ja / Ta + 0.5 * Jb / Tb, rel=1e-10)
        np.testing.assert_allclose(gm, ga / Ta + 0.5 * gb / Tb, rtol=1e-8)
        assert sm["scenario_tracking"] == pytest.approx([sa["tracking"], sb["tracking"]],
                                                         rel=1e-10)
        assert sm["tracking"] == pytest.approx(sa["tracking"] / Ta + 0.5 * sb["tracking"] / Tb,
                                               rel=1e-10)
        assert multi.value(z)[0] == pytest.approx(Jm, rel=1e-10)  # the batched program too
    # the divisors are an argument of the programs: the block program that evaluated the start
    # (with divisors 1) serves every later block
    prog = multi._value_batch

    def programs():
        return prog.fn._cache_size() + sum(v is not None for v in prog._calls.values())

    Z = multi.z0[None] + np.linspace(0, 0.3, multi.block)[:, None]
    if normalize == "none":  # no start evaluation: the block program compiles here
        multi.value_batch(Z + 0.1)
    n = programs()
    J, _ = multi.value_batch(Z)
    assert programs() == n and J[0] == pytest.approx(multi.value(multi.z0)[0], rel=1e-10)
    # the gradient against central differences of the objective
    z, h = multi.z0, 1e-5
    fd = [(multi.value(z + e)[0] - multi.value(z - e)[0]) / (2 * h) for e in np.eye(2) * h]
    np.testing.assert_allclose(multi.value_and_grad(z)[2], fd, rtol=1e-5)


def test_a_diverging_scenario_costs_the_penalty_for_the_whole_point():
    """A load scenario that diverges (b0 of the wrong sign would, here: a huge load drives the
    state past the divergence bound) makes the point cost the divergence penalty, never the
    finite cost of the healthy scenario alone."""
    text = _two(load_extra="").replace("amplitude = 1.0", "amplitude = 1e12")
    p = Problem(_spec(text))
    J, summ = p.value(p.z0)
    assert summ["diverged"] == 1
    assert J == p.cfg.cost.diverged_penalty
    healthy = Problem(_spec(HEAD + "[scenario]\n" + SETPOINT + TUNE))
    assert healthy.value(healthy.z0)[0] < J


def test_a_scenario_weight_scales_its_tracking_term_alone():
    """Doubling the noisy scenario's weight adds its normalized tracking term once more and
    leaves the noise term as it was (the weight is the tracking term's alone)."""
    noisy = '[scenario.noise]\nstd = 0.01\n'

    def problem(w):
        return Problem(_spec(HEAD + f'[[scenario]]\nname = "setpoint"\nweight = {w}\n'
                             + SETPOINT + noisy + '[[scenario]]\nname = "load"\n' + LOAD + TUNE
                             + "noise_weight = 1.0\n"))

    one, two = problem(1.0), problem(2.0)
    z = one.z0 + np.array([0.2, 0.1])
    J1, s1 = one.value(z)
    J2, s2 = two.value(z)
    np.testing.assert_allclose(two.tracking_scale(), one.tracking_scale(), rtol=1e-12)
    assert s1["noise"] == s2["noise"] > 0
    term = s1["scenario_tracking"][0] / one.tracking_scale()[0]
    assert J2 - J1 == pytest.approx(term, rel=1e-9)
    assert J1 == pytest.approx(s1["tracking"] + s1["noise"], rel=1e-12)


def test_noise_twin_only_in_the_scenario_with_noise():
    noisy = '[scenario.noise]\nstd = 0.01\n'
    text = (HEAD + '[[scenario]]\nname = "setpoint"\n' + SETPOINT + noisy
            + '[[scenario]]\nname = "load"\n' + LOAD + TUNE
            + "noise_weight = 1.0\nnoise_keys = 2\n")
    p = Problem(_spec(text))
    assert [sc.twin for sc in p.scenarios] == [True, False]
    assert p.sims_per_eval == 2 * 2 + 1
    J, summ = p.value(p.z0)
    assert summ["scenario_noise"][0] > 0 and summ["scenario_noise"][1] == 0.0


def _cubic(x, w, t, params):  # y'' = -y^3 - y' + w + u: the gain at rest grows with r^2
    return -x[0] ** 3 - x[1] + w[0]


def test_robustness_constraints_see_every_operating_point_of_a_nonlinear_plant():
    """A nonlinear plant linearizes differently at different references: with two scenarios
    ending at r = 0.5 and r = 1 the constraints hold both linearizations (and are met only if
    met at both); an LTI plant keeps one loop (the same at every reference)."""
    import dataclasses

    from jadrc.plants import ChainPlant

    text = (HEAD.replace("dead_time = 0.6", "dead_time = 0.0").replace("order = 1", "order = 2")
            .replace("b0 = 0.25", "b0 = 1.0")
            + '[[scenario]]\nreference = { type = "step", amplitude = 0.5 }\nt_final = 5.0\n'
            + '[[scenario]]\nreference = { type = "step", amplitude = 1.0 }\nt_final = 5.0\n'
            + TUNE + "[tune.robustness]\nms = 2.0\n")
    spec = dataclasses.replace(_spec(text), plant=ChainPlant(2, _cubic))
    p = Problem(spec)
    assert len(p.robustness.plants) == 2
    ms_each = [m["ms"] for m in p.robustness.measures(p.z0)]
    assert ms_each[0] != pytest.approx(ms_each[1], rel=1e-3)
    rep = p.robustness.report(p.z0)["ms"]
    assert rep["value"] == pytest.approx(max(ms_each), rel=1e-9)
    lti = Problem(_spec(_two() + "[tune.robustness]\nms = 2.0\n"))
    assert len(lti.robustness.plants) == 1


def test_autotune_and_simulate_write_each_scenario(tmp_path):
    spec_path = tmp_path / "s.toml"
    spec_path.write_text(_two(tune=TUNE + textwrap.dedent("""
        [tune.baselines]
        rule_k = []
        random_search = false
        nelder_mead = false
        cmaes = false
        tuned_pid = false
        """)))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "jadrc.cli", "autotune", str(spec_path), "--out",
                        str(out), "--quiet"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    d = json.loads((out / "result.json").read_text())
    for e in (d["initial"], d["final"]):
        sc = e["scenarios"]
        assert list(sc) == ["setpoint", "load"]
        assert sc["load"]["measure"] == "iae" and sc["setpoint"]["measure"] == "ise"
        assert e["tracking"] == pytest.approx(
            sc["setpoint"]["tracking"] / sc["setpoint"]["scale"]
            + 0.5 * sc["load"]["tracking"] / sc["load"]["scale"], rel=1e-5)
    # normalized by the start's values: the start costs the sum of the weights
    assert d["initial"]["tracking"] == pytest.approx(1.5, rel=1e-5)
    for n in ("setpoint", "load"):
        assert d["final"]["scenarios"][n]["scale"] == pytest.approx(
            d["initial"]["scenarios"][n]["tracking"], rel=1e-6)
    rep = (out / "report.md").read_text()
    assert "| method | setpoint (ISE, weight 1, / " in rep and "load (IAE, weight 0.5, / " in rep
    assert (out / "responses.png").stat().st_size > 0
    assert (out / "responses.load.png").stat().st_size > 0
    sim = tmp_path / "sim"
    r = subprocess.run([sys.executable, "-m", "jadrc.cli", "simulate", str(spec_path), "--out",
                        str(sim), "--no-figures", "--scenario", "load"], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    t = np.load(sim / "trajectories.npz")["t"]
    assert t[-1] == pytest.approx(30.0 - 0.2)  # the load scenario's horizon
    r = subprocess.run([sys.executable, "-m", "jadrc.cli", "simulate", str(spec_path), "--out",
                        str(sim), "--no-figures", "--scenario", "nope"], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode != 0 and "--scenario: 'nope' is not a scenario" in r.stderr
    assert "'setpoint', 'load'" in r.stderr
