"""Building an object from validated keys: constructor errors become :class:`SpecError`."""

from __future__ import annotations

from .._schema import SpecError


def construct(path, fn, **kw):
    try:
        return fn(**kw)
    except SpecError:
        raise
    except (ValueError, TypeError) as e:
        raise SpecError(f"{path}: {e}") from None
