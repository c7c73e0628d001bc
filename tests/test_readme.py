"""The README's tour runs as written."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_tour_runs():
    text = README.read_text()
    block = re.search(r"## A tour\s+```python\n(.*?)```", text, re.S).group(1)
    ns = {}
    exec(compile(block, "README tour", "exec"), ns)
    assert ns["batch"].shape == (1000,)
    assert np.all(np.isfinite(np.asarray(ns["batch"])))
    assert np.isfinite(float(ns["dise_dwo"]))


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
    from jadrc.spec import CONTROLLER_KEYS, INPUT_DELAY_KEY, SCENARIO_KEYS

    text = README.read_text()
    spec_block = text.split("## Spec format (TOML)", 1)[1].split("```toml", 1)[1].split("```")[0]
    for keys in (CONTROLLER_KEYS, SCENARIO_KEYS, INPUT_DELAY_KEY):
        for k in keys:
            assert re.search(rf"^#?\s*{k}\s*=", spec_block, re.M), k


def test_readme_practical_features_block_runs():
    text = README.read_text()
    block = re.search(r"## Practical features.*?```python\n(.*?)```", text, re.S).group(1)
    ns = {}
    exec(compile(block, "README features", "exec"), ns)
    assert abs(float(ns["res"].y[-1, 0]) - 1.0) < 0.01
    assert ns["wc"] > 5.8 and not bool(ns["res"].metrics.diverged)
