"""The README and the documentation pages: their code runs as written, and their key and option
lists are complete."""

import re

import numpy as np
import pytest
from _docs import README, ROOT, block, load, page


def run(code: str, name: str) -> dict:
    ns = {}
    exec(compile(code, name, "exec"), ns)
    return ns


def test_readme_tour_runs():
    ns = run(block(page("README.md"), "## A tour"), "README tour")
    assert ns["batch"].shape == (500,)
    assert np.all(np.isfinite(np.asarray(ns["batch"])))
    assert np.isfinite(float(ns["slope"]))
    assert ns["rep"]["stable"] is True and 1.0 < ns["rep"]["ms"] < 3.0
    assert not np.any(np.asarray(ns["res"].metrics.diverged))


def test_readme_is_short_and_names_its_commands():
    text = page("README.md")
    assert len(text.splitlines()) <= 250
    assert "Benchmarks" not in text.split("## Documentation")[0]  # no measurement log
    for cmd in ("jadrc autotune", "jadrc sweep", "jadrc export", "--from-step", "jupyter lab"):
        assert cmd in text, cmd
    for link in re.findall(r"\]\(((?:docs/)?[\w./-]+\.(?:md|png))\)", text):
        assert (ROOT / link).exists(), link


def test_python_tuning_page_runs():
    ns = run(block(page("how-to/python.md"), "# Tuning and sweeping from Python"),
             "how-to/python.md")
    res, tuned = ns["res"], ns["tuned"]
    assert res.final.constraints["ms"]["met"] and res.final.cost < res.initial.cost
    assert res.final.robustness["ms"] <= 1.5 * (1 + 1e-3)
    assert res.final.params["wo"] >= 3.0 * res.final.params["wc"] * (1 - 1e-6)
    assert float(tuned.wc) == pytest.approx(res.final.params["wc"], rel=1e-6)
    # the tuned controller, as returned, runs the user's plant to the setpoint
    import jadrc
    from jadrc.signals import Step

    out = jadrc.simulate(ns["Tank"](), tuned, reference=Step(t0=0.5), t_final=8.0)
    assert abs(float(out.y[-1, 0]) - 1.0) < 0.02 and np.isfinite(np.asarray(out.u)).all()


def test_theory_page_runs():
    ns = run(block(page("explanation/theory.md"), "## Theory you can compute"), "theory.md")
    assert ns["chk"].holds  # the simulated ESO error stays within sigma after T1
    assert ns["la"].stable and not bool(ns["res"].diverged)


def test_readme_has_two_setup_commands():
    text = page("README.md")
    setup = text.split("## Set up", 1)[1].split("\n## ", 1)[0]
    cmds = re.findall(r"```bash\n(.*?)\n```", setup, re.S)
    assert len(cmds) == 2
    assert "jadrc autotune" in cmds[0] and "pip install -e ." in cmds[0]
    assert "pytest" in cmds[1]
    ci = (ROOT / ".ci" / "run").read_text()
    assert "ruff check ." in ci and "pytest -n 2" in ci and '".[dev' in ci
    assert "mkdocs build --strict" in ci


def test_spec_page_documents_every_spec_key():
    from jadrc.config.spec import CONTROLLER_KEYS, DDC_KEYS, INPUT_DELAY_KEY, SCENARIO_KEYS

    text = page("reference/spec.md")
    spec_block = block(text, "# Spec format (TOML)", "toml")
    for keys in (CONTROLLER_KEYS, SCENARIO_KEYS, INPUT_DELAY_KEY):
        for k in keys:
            assert re.search(rf"^#?\s*{k}\s*=", spec_block, re.M), k
    section = text.split("The `[tune]` table", 1)[0]
    for k in DDC_KEYS:
        assert re.search(rf"^#?\s*{k}\s*=|\b{k} =", section, re.M), k


def test_library_page_practical_features_block_runs():
    ns = run(block(page("reference/library.md"), "## Practical features"), "library.md")
    assert abs(float(ns["res"].y[-1, 0]) - 1.0) < 0.01
    assert ns["wc"] > 5.8 and not bool(ns["res"].metrics.diverged)


def test_spec_page_documents_every_tune_key_and_plant_and_signal_parameter():
    from jadrc.config.spec import NOISE_KEYS, PLANT_KEYS, SIGNAL_KEYS
    from jadrc.tune import BASELINE_KEYS, COST_KEYS, ROBUST_KEYS, ROBUSTNESS_KEYS, TUNE_KEYS

    text = page("reference/spec.md")
    tune_block = block(text, "The `[tune]` table", "toml")
    for keys in (TUNE_KEYS, COST_KEYS, ROBUST_KEYS, BASELINE_KEYS, ROBUSTNESS_KEYS):
        for k in keys:
            assert re.search(rf"^#?\s*{k}\s*=|\b{k} =", tune_block, re.M), k
    spec_part = text.split("The `[tune]` table", 1)[0]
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


def test_cli_page_documents_every_command_and_option():
    from jadrc.cli.main import build_parser

    cli = page("reference/cli.md").split("<!-- jadrc:cli-help -->")[0]  # the prose alone
    sub = [a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction"][0]
    for name, parser in sub.choices.items():
        assert f"jadrc {name}" in cli, name
        for action in parser._actions:
            for opt in action.option_strings:
                if opt.startswith("--") and opt != "--help":
                    assert opt in cli, (name, opt)


def _help_key_rows(command: str) -> set:
    """(header, key) of every key line that ``jadrc COMMAND --help`` prints."""
    from jadrc.cli.main import build_parser, key_tables

    parser = build_parser()
    sub = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"][0]
    out = sub.choices[command].format_help()
    headers = {h for h, _ in key_tables()[command]}
    rows, header = set(), None
    for line in out.splitlines():
        if line in headers:
            header = line
        elif header and re.match(r"^  \S", line):
            rows.add((header, line.split()[0]))
        elif not line.startswith("  "):
            header = None
    return rows


@pytest.mark.parametrize("command", ["simulate", "autotune", "sweep"])
def test_generated_key_reference_equals_the_help(command):
    hooks = load(ROOT / "docs" / "hooks.py", "docs_hooks")
    md = hooks.key_tables_markdown()
    section = md.split(f"## `jadrc {command}`", 1)[1].split("\n## `", 1)[0]
    documented, header = set(), None
    for line in section.splitlines():
        if line.startswith("### "):
            header = line[4:].strip().strip("`")
        elif line.startswith("| `"):
            documented.add((header, line.split("`")[1]))
    helped = _help_key_rows(command)
    assert len(helped) > 10
    assert documented == helped
    assert page("reference/spec-keys.md").count(hooks.SPEC_KEYS) == 1
    assert page("reference/cli.md").count(hooks.CLI_HELP) == 1


def test_every_page_is_in_the_navigation_and_every_link_resolves():
    nav = (ROOT / "mkdocs.yml").read_text().split("\nnav:", 1)[1]
    listed = set(re.findall(r"([\w./-]+\.(?:md|ipynb))\s*$", nav, re.M))
    docs = ROOT / "docs"
    generated = {"index.md", "changelog.md"}
    on_disk = {str(p.relative_to(docs)) for p in docs.rglob("*.md")}
    assert on_disk | generated == {p for p in listed if p.endswith(".md")}
    notebooks = {f"tutorials/{p.name}" for p in (ROOT / "notebooks").glob("*.ipynb")}
    assert notebooks == {p for p in listed if p.endswith(".ipynb")}
    for p in docs.rglob("*.md"):
        for link in re.findall(r"\]\(([\w./-]+\.(?:md|png))(?:#[\w-]+)?\)", p.read_text()):
            target = (p.parent / link).resolve()
            assert target.exists() or str(target.relative_to(docs)) in generated, (p, link)
    assert README.exists()


def test_a_benchmark_record_is_written_and_rendered(tmp_path, monkeypatch):
    import json

    record = load(ROOT / "benchmarks" / "record.py", "bench_record")
    bench = tmp_path / "bench_echo.py"
    bench.write_text("import sys\nprint('rate', 1.5e8, sys.argv[1:])\n")
    monkeypatch.setattr(record, "HERE", tmp_path)
    out = tmp_path / "records"
    assert record.main(["--out", str(out), "bench_echo.py", "--size", "3"]) == 0
    r = json.loads((out / "bench_echo.json").read_text())
    assert r["output"] == "rate 150000000.0 ['--size', '3']\n"
    assert r["command"] == "python benchmarks/bench_echo.py --size 3"
    assert r["machine"]["cores"] >= 1 and r["versions"]["jax"] and r["date"].endswith("UTC")
    assert not list(out.glob("*.tmp"))
    failing = tmp_path / "bench_fail.py"
    failing.write_text("raise SystemExit(3)\n")
    assert record.main(["--out", str(out), "bench_fail.py"]) == 3
    assert not (out / "bench_fail.json").exists()  # a failed run is not recorded
    with pytest.raises(SystemExit):
        record.main(["--out", str(out), "not_a_benchmark.py"])
    hooks = load(ROOT / "docs" / "hooks.py", "docs_hooks")
    monkeypatch.setattr(hooks, "ROOT", tmp_path)
    (tmp_path / "docs" / "benchmarks").mkdir(parents=True)
    (tmp_path / "docs" / "benchmarks" / "bench_echo.json").write_text(json.dumps(r))
    md = hooks.on_page_markdown("a\n<!-- jadrc:bench bench_echo -->\nb", None, None, None)
    assert "rate 150000000.0" in md and "python benchmarks/bench_echo.py --size 3" in md
    assert "jax " + r["versions"]["jax"] in md and "<!--" not in md
    assert "No record of `bench_none`" in hooks.bench_markdown("bench_none")


def test_docstring_roles_render_as_names():
    hooks = load(ROOT / "docs" / "hooks.py", "docs_hooks")
    html = "a :class:<code>~jadrc.tune.Point</code>, :func:<code>jadrc.simulate</code> b"
    assert hooks.on_page_content(html, None, None, None) == \
        "a <code>Point</code>, <code>jadrc.simulate</code> b"
