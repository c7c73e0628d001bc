"""Building an object from validated keys: constructor errors become :class:`SpecError`."""

from .._schema import construct as construct

__all__ = ["construct"]
