"""MkDocs hooks: the pages generated from the code and the repository (mkdocs.yml, ``hooks``).

* ``index.md`` is the README, its links rewritten from the repository's root to ``docs/``;
* ``changelog.md`` is ``CHANGELOG.md``;
* ``tutorials/<name>.ipynb`` are the committed notebooks of ``notebooks/`` (rendered from their
  outputs by mkdocs-jupyter, not executed);
* ``<!-- jadrc:spec-keys -->`` in a page becomes the key tables of ``jadrc simulate|autotune|
  sweep --help`` (:func:`jadrc.cli.main.key_tables`, the one table the parser and ``--help``
  read), ``<!-- jadrc:cli-help -->`` every command's ``--help``.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

try:
    from mkdocs.plugins import event_priority
    from mkdocs.structure.files import File
except ImportError:  # the tests import the generators without the docs extra
    def event_priority(_):
        return lambda f: f

ROOT = Path(__file__).resolve().parents[1]
SPEC_KEYS = "<!-- jadrc:spec-keys -->"
CLI_HELP = "<!-- jadrc:cli-help -->"
BENCH = re.compile(r"<!-- jadrc:bench (\w+) -->")
_TREES: list[Path] = []
COMMANDS = {"simulate": "jadrc simulate", "autotune": "jadrc autotune", "sweep": "jadrc sweep"}


def readme_as_index(text: str) -> str:
    """The README with its repository-relative links made relative to ``docs/``."""
    text = re.sub(r"\]\(docs/", "](", text)
    return text.replace("](CHANGELOG.md)", "](changelog.md)")


def _cell(v) -> str:
    return str(v).replace("|", "\\|").replace("\n", " ")


def key_tables_markdown() -> str:
    """Every command's spec key tables as Markdown tables."""
    from jadrc.cli.main import key_tables

    out = []
    for command, tables in key_tables().items():
        out.append(f"## `{COMMANDS[command]}`\n")
        for header, keys in tables:
            out.append(f"### `{header}`\n" if len(header) < 60 else f"### {_cell(header)}\n")
            out.append("| key | kind | default | meaning |")
            out.append("|---|---|---|---|")
            for k, (kind, default, meaning) in keys.items():
                d = "" if default is None else f"`{default}`"
                out.append(f"| `{k}` | {_cell(kind)} | {_cell(d)} | {_cell(meaning)} |")
            out.append("")
    return "\n".join(out)


def cli_help_markdown() -> str:
    """``jadrc --help`` and every command's ``--help``, as printed (100 columns)."""
    from jadrc.cli.main import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        parser = build_parser()
        sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
        out = ["## `jadrc --help`\n", "```text", parser.format_help().rstrip(), "```", ""]
        for name, p in sub.choices.items():
            out += [f"## `jadrc {name} --help`\n", "```text", p.format_help().rstrip(), "```", ""]
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(out)


@event_priority(100)  # before mkdocs-jupyter, which takes the notebooks among the files
def on_files(files, config):
    files.append(File.generated(config, "index.md",
                                content=readme_as_index((ROOT / "README.md").read_text())))
    files.append(File.generated(config, "changelog.md",
                                content=(ROOT / "CHANGELOG.md").read_text()))
    # the notebooks as files of a source directory of their own (mkdocs-jupyter reads a
    # notebook through its file's src_dir): links to the committed files, in a temporary tree
    tree = Path(tempfile.mkdtemp(prefix="jadrc-docs-"))
    _TREES.append(tree)
    (tree / "tutorials").mkdir()
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        (tree / "tutorials" / nb.name).symlink_to(nb)
        files.append(File(f"tutorials/{nb.name}", src_dir=str(tree), dest_dir=config.site_dir,
                          use_directory_urls=config.use_directory_urls))
    return files


def on_post_build(config):
    while _TREES:
        shutil.rmtree(_TREES.pop(), ignore_errors=True)


def bench_markdown(name: str) -> str:
    """A benchmark's record (``docs/benchmarks/<name>.json``, written by
    ``benchmarks/record.py``): how it was run, on what, when, and what it printed."""
    import json

    path = ROOT / "docs" / "benchmarks" / f"{name}.json"
    if not path.exists():
        return (f"*No record of `{name}` yet: run `python benchmarks/record.py {name}.py` "
                "to make one.*")
    r = json.loads(path.read_text())
    m, v = r["machine"], r["versions"]
    meta = (f"`{r['command']}`, {r['date']}, {r['wall_s']:.0f} s; {m['cpu']} "
            f"({m['cores']} cores, {m['memory_gib']} GiB, {m['system']}); jadrc {v['jadrc']}"
            + (f" ({v['jadrc_commit']}{' + changes' if v.get('jadrc_dirty') else ''})"
               if v.get("jadrc_commit") else "")
            + f", jax {v['jax']}, Python {v['python']}")
    return f"Recorded run: {meta}.\n\n```text\n{r['output'].rstrip()}\n```\n"


#: a Sphinx role in a docstring as mkdocstrings renders it: ``:class:`~a.b.C``` becomes
#: ``:class:<code>~a.b.C</code>``; the page shows the name alone, as Sphinx would
_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|exc|obj|const):"
                   r"<code>(~?)([^<]+)</code>")


def _role(m) -> str:
    name = m.group(2)
    return f"<code>{name.rsplit('.', 1)[-1] if m.group(1) else name}</code>"


def on_page_content(html, page, config, files):
    return _ROLE.sub(_role, html)


def on_page_markdown(markdown, page, config, files):
    markdown = BENCH.sub(lambda m: bench_markdown(m.group(1)), markdown)
    if SPEC_KEYS in markdown:
        markdown = markdown.replace(SPEC_KEYS, key_tables_markdown())
    if CLI_HELP in markdown:
        markdown = markdown.replace(CLI_HELP, cli_help_markdown())
    return markdown
