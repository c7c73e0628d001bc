"""The documentation's pages as the tests read them (README.md and docs/)."""

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"


def page(name: str) -> str:
    """The text of ``README.md`` or of a page under ``docs/`` (``"how-to/python.md"``)."""
    return (README if name == "README.md" else DOCS / name).read_text()


def block(text: str, after: str, lang: str = "python") -> str:
    """The first ``lang`` code block after the line or heading ``after``."""
    tail = text.split(after, 1)[1]
    return re.search(rf"```{lang}\n(.*?)```", tail, re.S).group(1)


def pages() -> list[Path]:
    """Every Markdown page of the documentation (README.md first)."""
    return [README, *sorted(DOCS.rglob("*.md"))]


def load(path, name: str):
    """The Python file at ``path`` (a script, not a package module) imported as ``name``."""
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
