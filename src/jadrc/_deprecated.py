"""Old public names kept for one minor version: a module's ``__getattr__`` that returns the new
object for an old name with a :class:`DeprecationWarning` (PEP 562)."""

from __future__ import annotations

import warnings

__all__ = ["aliases"]


def aliases(module_globals: dict, old_to_new: dict):
    """``__getattr__`` for a module whose ``old_to_new`` names (old -> new) were renamed."""
    module = module_globals["__name__"]

    def __getattr__(name):
        new = old_to_new.get(name)
        if new is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        warnings.warn(f"{module}.{name} is deprecated: use {module}.{new} (the old name goes "
                      "in the next minor version)", DeprecationWarning, stacklevel=2)
        return module_globals[new]

    return __getattr__
