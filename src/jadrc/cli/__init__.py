"""The ``jadrc`` command line: :func:`main` parses and dispatches to one module per command."""

from .main import main as main

__all__ = ["main"]
