"""The README's tour runs as written."""

import re
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_tour_runs():
    text = README.read_text()
    block = re.search(r"## A tour\s+```python\n(.*?)```", text, re.S).group(1)
    ns = {}
    exec(compile(block, "README tour", "exec"), ns)
    assert ns["batch"].shape == (1000,)
    assert np.all(np.isfinite(np.asarray(ns["batch"])))
    assert np.isfinite(float(ns["dise_dwo"]))


def test_readme_python_tuning_block_runs():
    text = README.read_text()
    block = re.search(r"### From Python.*?```python\n(.*?)```", text, re.S).group(1)
    ns = {}
    exec(compile(block, "README From Python", "exec"), ns)
    res, tuned = ns["res"], ns["tuned"]
    assert res.final.constraints["ms"]["met"] and res.final.cost <= res.initial.cost
    assert float(tuned.wc) == pytest.approx(res.final.params["wc"], rel=1e-6)


def test_readme_theory_block_runs():
    text = README.read_text()
    block = re.search(r"## Theory you can compute.*?```python\n(.*?)```", text, re.S).group(1)
    ns = {}
    exec(compile(block, "README theory", "exec"), ns)
    assert ns["chk"].holds  # the simulated ESO error stays within sigma after T1
    assert ns["la"].stable and not bool(ns["res"].diverged)


def test_readme_has_two_setup_commands():
    text = README.read_text()
    setup = text.split("## Set up", 1)[1].split("## A tour", 1)[0]
    cmds = re.findall(r"```bash\n(.*?)\n```", setup, re.S)
    assert len(cmds) == 2
    assert "jadrc simulate" in cmds[0] or "jadrc autotune" in cmds[0]
    assert "pytest" in cmds[1]
    ci = (README.parent / ".ci" / "run").read_text()
    assert "ruff check ." in ci and "pytest" in ci and '".[dev]"' in ci


def test_readme_documents_every_spec_key():
    from jadrc.config.spec import CONTROLLER_KEYS, INPUT_DELAY_KEY, SCENARIO_KEYS

    text = README.read_text()
    spec_block = text.split("## Spec format (TOML)", 1)[1].split("```toml", 1)[1].split("```")[0]
    for keys in (CONTROLLER_KEYS, SCENARIO_KEYS, INPUT_DELAY_KEY):
        for k in keys:
            assert re.search(rf"^#?\s*{k}\s*=", spec_block, re.M), k
    from jadrc.config.spec import DDC_KEYS

    section = text.split("## Spec format (TOML)", 1)[1].split("The `[tune]` table", 1)[0]
    for k in DDC_KEYS:
        assert re.search(rf"^#?\s*{k}\s*=|\b{k} =", section, re.M), k


def test_readme_practical_features_block_runs():
    text = README.read_text()
    block = re.search(r"## Practical features.*?```python\n(.*?)```", text, re.S).group(1)
    ns = {}
    exec(compile(block, "README features", "exec"), ns)
    assert abs(float(ns["res"].y[-1, 0]) - 1.0) < 0.01
    assert ns["wc"] > 5.8 and not bool(ns["res"].metrics.diverged)


def test_readme_documents_every_tune_key_and_plant_and_signal_parameter():
    from jadrc.config.spec import NOISE_KEYS, PLANT_KEYS, SIGNAL_KEYS
    from jadrc.tune import BASELINE_KEYS, COST_KEYS, ROBUST_KEYS, ROBUSTNESS_KEYS, TUNE_KEYS

    text = README.read_text()
    tune_block = text.split("The `[tune]` table", 1)[1].split("```toml", 1)[1].split("```")[0]
    for keys in (TUNE_KEYS, COST_KEYS, ROBUST_KEYS, BASELINE_KEYS, ROBUSTNESS_KEYS):
        for k in keys:
            assert re.search(rf"^#?\s*{k}\s*=|\b{k} =", tune_block, re.M), k
    spec_part = text.split("## Spec format (TOML)", 1)[1].split("The `[tune]` table", 1)[0]
    for kind, keys in PLANT_KEYS.items():
        assert kind in spec_part
        for k in keys:
            assert re.search(rf"\b{k}\b", spec_part), (kind, k)
    for kind, keys in SIGNAL_KEYS.items():
        assert kind in spec_part
        for k in keys:
            assert re.search(rf"\b{k}\b", spec_part), (kind, k)
    for k in NOISE_KEYS:
        assert k in spec_part


def test_readme_documents_every_cli_command():
    from jadrc.cli.main import build_parser

    text = README.read_text()
    cli = text.split("## Command line", 1)[1].split("\n## ", 1)[0]
    sub = [a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction"][0]
    for name, parser in sub.choices.items():
        assert f"jadrc {name}" in cli, name
        for action in parser._actions:
            for opt in action.option_strings:
                if opt.startswith("--") and opt != "--help":
                    assert opt in cli, (name, opt)
