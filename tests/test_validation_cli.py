"""Bad input: clear errors in the Python API (ValueError) and the CLI (one line, exit 2)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jadrc
from jadrc import cli
from jadrc.config.spec import SpecError, load_spec, parse_spec
from jadrc.plants import MotionStage, Nonlinear37
from jadrc.signals import PulseTrain, WhiteNoise

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("kwargs,match", [
    (dict(order=0, b0=1.0, wc=1.0, wo=1.0), "order must be an integer >= 1"),
    (dict(order=2.5, b0=1.0, wc=1.0, wo=1.0), "order must be an integer >= 1"),
    (dict(order=2, b0=0.0, wc=1.0, wo=1.0), "b0 must be nonzero"),
    (dict(order=2, b0=1.0, wc=-1.0, wo=1.0), "wc must be > 0"),
    (dict(order=2, b0=1.0, wc=1.0, wo=0.0), "wo must be > 0"),
    (dict(order=2, b0=1.0, wc=1.0, wo=1.0, dt=0.0), "dt must be a positive number"),
    (dict(order=2, b0=1.0, wc=1.0, wo=1.0, dt=-1e-3), "dt must be a positive number"),
    (dict(order=2, b0=1.0, wc=1.0, wo=1.0, dt=1e-3, discretization="tustin"),
     "discretization must be one of 'zoh', 'euler'"),
    (dict(order=2, b0=1.0, wc=1.0, wo=1.0, u_min=1.0, u_max=-1.0), "u_min must be < u_max"),
    (dict(order=2, b0="x", wc=1.0, wo=1.0), "b0 must be a number"),
    (dict(order=2, b0=1.0, wc=float("nan"), wo=1.0), "wc must not be NaN"),
])
def test_ladrc_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        jadrc.LADRC(**kwargs)


def test_other_constructors_reject_bad_input():
    with pytest.raises(ValueError, match="inertia_scale must be > 0"):
        MotionStage(inertia_scale=0.0)
    with pytest.raises(ValueError, match="width must be a fraction"):
        PulseTrain(1.0, 1.0, width=2.0)
    with pytest.raises(ValueError, match="exactly one of std"):
        WhiteNoise()
    with pytest.raises(ValueError, match="std must be >= 0"):
        WhiteNoise(std=-1.0)
    with pytest.raises(ValueError, match="strictly proper"):
        jadrc.plants.LTIPlant.from_tf([1.0, 1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="model information level"):
        Nonlinear37().eso_model("most")
    ctrl = jadrc.LADRC(2, 1.0, 1.0, 1.0, dt=1e-3)
    with pytest.raises(ValueError, match="t_final must be a positive"):
        jadrc.simulate(Nonlinear37(), ctrl, t_final=-1.0)
    with pytest.raises(ValueError, match="substeps must be an integer >= 1"):
        jadrc.simulate(Nonlinear37(), ctrl, t_final=1.0, substeps=0)
    with pytest.raises(ValueError, match="save must be one of"):
        jadrc.simulate(Nonlinear37(), ctrl, t_final=1.0, save="all")
    with pytest.raises(ValueError, match="dt is required"):
        jadrc.simulate(Nonlinear37(), jadrc.LADRC(2, 1.0, 1.0, 1.0), t_final=1.0)
    with pytest.raises(ValueError, match="differs from the controller's sample time"):
        jadrc.simulate(Nonlinear37(), ctrl, t_final=1.0, dt=1e-2)


def _spec(**over):
    base = {"plant": {"type": "nonlinear37"},
            "controller": {"order": 2, "b0": 1.0, "wc": 4.5, "wo": 20.0, "dt": 1e-3},
            "scenario": {"t_final": 1.0, "reference": {"type": "step", "t0": 0.1}}}
    for path, value in over.items():
        table, key = path.split("__")
        if value is None:
            base[table].pop(key, None)
        else:
            base[table][key] = value
    return base


@pytest.mark.parametrize("over,match", [
    ({"controller__wcc": 1.0}, r"controller\.wcc: unknown key"),
    ({"controller__wc": "fast"}, r"controller\.wc: must be a finite number > 0"),
    ({"controller__wo": -3.0}, r"controller\.wo: must be a finite number > 0"),
    ({"controller__dt": 0.0}, r"controller\.dt: must be a finite number > 0"),
    ({"controller__b0": 0.0}, r"controller: b0 must be nonzero"),
    ({"controller__order": 0}, r"controller\.order: must be an integer >= 1"),
    ({"controller__wc": None}, r"controller\.wc: required"),
    ({"plant__type": "quadrotor"}, r"plant\.type: must be one of 'nonlinear37', 'motion_stage'"),
    ({"plant__inertia_scale": 2.0}, r"plant\.inertia_scale: unknown key"),
    ({"scenario__reference": {"type": "stepp"}}, r"scenario\.reference\.type: must be one of"),
    ({"scenario__reference": {"type": "step", "t0": "one"}},
     r"scenario\.reference\.t0: must be a number"),
    ({"scenario__noise": {"std": 0.1, "psd": 0.1}}, r"scenario\.noise: give exactly one"),
    ({"scenario__x0": [0.0]}, r"scenario\.x0: must have 2 values"),
    ({"controller__model_info": "some"}, r"controller\.model_info: must be one of"),
])
def test_spec_errors_name_the_key(over, match):
    with pytest.raises(SpecError, match=match):
        parse_spec(_spec(**over))


def test_default_spec_loads_and_builds_the_fig1_case():
    spec = load_spec()
    assert isinstance(spec.plant, Nonlinear37)
    assert float(spec.controller.wc) == 4.5 and float(spec.controller.wo) == 20.0
    assert spec.controller.dt == 1e-3 and spec.sim_kwargs["t_final"] == 8.0
    spec3 = parse_spec(_spec(controller__model_info="complete"))
    assert spec3.controller.model is not None


def _run_cli(args, cwd):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "jadrc.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_cli_simulate_end_to_end(tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text("""
[plant]
type = "motion_stage"
inertia_scale = 1.5
[controller]
order = 2
b0 = 25.0
wc = 20.0
wo = 80.0
dt = 0.001
u_min = -3.5
u_max = 3.5
[scenario]
t_final = 0.5
[scenario.reference]
type = "smooth_step"
duration = 0.3
[scenario.noise]
std = 1e-4
""")
    out = tmp_path / "out"
    p = _run_cli(["simulate", str(spec), "--out", str(out)], cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    data = np.load(out / "trajectories.npz")
    assert data["y"].shape == (500, 1) and data["xhat"].shape == (500, 3)
    m = json.loads((out / "metrics.json").read_text())["metrics"]
    assert m["diverged"] is False and m["iae"][0] > 0
    assert (out / "response.png").stat().st_size > 1000
    assert not [f for f in out.iterdir() if f.name.startswith(".")]  # no temp files left


@pytest.mark.parametrize("content,match", [
    ("[plant]\ntype='nonlinear37'\n[controller]\nwc=-1.0\nwo=20.0\n", "controller.wc"),
    ("[plant]\ntype='nonlinear37'\n[controller]\nwc=1.0\nwo=2.0\nb0=0.0\n", "b0 must be nonzero"),
    ("[plant]\ntype='nonlinear37'\n[controller]\nwc=1.0\nwo=2.0\norder=0\n", "controller.order"),
    ("[plant]\ntype='spaceship'\n", "plant.type"),
    ("[plant\n", "not valid TOML"),
])
def test_cli_bad_spec_is_one_line_exit_2(tmp_path, content, match):
    spec = tmp_path / "bad.toml"
    spec.write_text(content)
    p = _run_cli(["simulate", str(spec), "--out", str(tmp_path / "o")], cwd=tmp_path)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jadrc: error:") and match in lines[0]
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "o").exists()


def test_cli_missing_file_and_help(tmp_path, capsys):
    assert cli.main(["simulate", str(tmp_path / "nope.toml"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["simulate", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "controller" in text and "wo" in text and "scenario.noise" in text
    assert cli.main(["show-spec"]) == 0
    assert "[controller]" in capsys.readouterr().out


def test_cli_reports_divergence(tmp_path, capsys):
    spec = tmp_path / "div.toml"
    spec.write_text("""
[plant]
type = "nonlinear37"
[controller]
wc = 6.0
wo = 20.0
[scenario]
t_final = 3.0
[scenario.reference]
type = "step"
t0 = 1.0
""")
    rc = cli.main(["simulate", str(spec), "--out", str(tmp_path / "o"), "--no-figures"])
    assert rc == 3
    assert "DIVERGED" in capsys.readouterr().err
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())["metrics"]
    assert m["diverged"] is True and np.isfinite(m["ise"][0])


def test_cli_autotune_help_documents_tune_keys(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["autotune", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for key in ("[tune]", "learning_rate", "[tune.cost]", "noise_weight", "[tune.robust]",
                "aggregate", "[tune.baselines]", "rule_k", "result.json"):
        assert key in text, key


def test_cli_autotune_needs_a_tune_table(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text("[plant]\ntype='nonlinear37'\n[controller]\nwc=4.5\nwo=20.0\n")
    assert cli.main(["autotune", str(spec), "--out", str(tmp_path / "o")]) == 2
    assert "has no [tune] table" in capsys.readouterr().err


def test_cli_persistent_compilation_cache(tmp_path):
    """The CLI fills its compilation cache (JADRC_CACHE_DIR), and --no-cache / JADRC_NO_CACHE
    leave it alone; the second run's results equal the first's.  JADRC_CACHE_MIN_COMPILE_S = 0
    keeps every program, so that the test does not hang on how fast this machine compiles."""
    spec = tmp_path / "s.toml"
    spec.write_text('[plant]\ntype = "process"\nK = 2.0\ntau = [1.0]\n'
                    '[controller]\norder = 1\nb0 = 2.0\nwc = 1.0\nwo = 5.0\ndt = 0.05\n'
                    '[scenario]\nt_final = 5.0\n')

    def run(*extra, env_extra=None):
        env = {k: v for k, v in os.environ.items() if k != "JADRC_NO_CACHE"}
        env.update({"JADRC_CACHE_DIR": str(tmp_path / "cache"), "JADRC_CACHE_MIN_COMPILE_S": "0",
                    **(env_extra or {})})
        p = subprocess.run([sys.executable, "-m", "jadrc.cli", *extra, "simulate", str(spec),
                            "--out", str(tmp_path / "o"), "--no-figures"], env=env,
                           capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        m = json.loads((tmp_path / "o" / "metrics.json").read_text())
        m.pop("wall_s")
        return m

    run("--no-cache")
    run(env_extra={"JADRC_NO_CACHE": "1"})
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())
    m1 = run()
    entries = list((tmp_path / "cache").iterdir())
    assert entries, "the compilation cache stayed empty"
    assert run() == m1


@pytest.mark.parametrize("value", ["soon", "-1", "nan", "inf"])
def test_cli_cache_threshold_must_be_a_number(tmp_path, value):
    env = dict(os.environ, JADRC_CACHE_DIR=str(tmp_path / "c"), JADRC_CACHE_MIN_COMPILE_S=value)
    env.pop("JADRC_NO_CACHE", None)
    p = subprocess.run([sys.executable, "-m", "jadrc.cli", "show-spec"], env=env,
                       capture_output=True, text=True)
    assert p.returncode == 2
    assert f"JADRC_CACHE_MIN_COMPILE_S must be a number of seconds, got '{value}'" in p.stderr
    assert "Traceback" not in p.stderr
