"""The one definition of every spec key, and the validation of TOML tables against it.

A feature declares its table as a frozen dataclass whose fields are :func:`key` s (kind, default
and help in the field's metadata); :func:`keys_of` turns it into the ``{key: (kind, default,
help)}`` table that :func:`check_table` validates against and :func:`format_keys` prints for
``--help`` (the README's key tables are tested against the same tables).  Kinds are the
constants below or a :class:`Choice`.  Errors are :class:`SpecError` naming the key path.
"""

from __future__ import annotations

import dataclasses
import math


class SpecError(ValueError):
    """A spec problem; the message names the key path and what is allowed."""


NUM = "number"
POS = "number > 0"
INT1 = "integer >= 1"
BOOL = "boolean"
NUMLIST = "list of numbers"
NONNEG = "number >= 0"
NUMS = "number or list of numbers"
INTS = "integer >= 1 or list of them"
BOOLPAIR = "[boolean, boolean]"
MATRIX = "list of lists of numbers"
INT0 = "integer >= 0"


class Choice(tuple):
    """A kind: one of the given strings (prints as ``'a' | 'b'``)."""

    def __new__(cls, *options):
        return super().__new__(cls, options)

    def __str__(self):
        return " | ".join(repr(o) for o in self)


class ChoiceList(tuple):
    """A kind: a non-empty list of distinct strings, each one of the given options."""

    def __new__(cls, *options):
        return super().__new__(cls, options)

    def __str__(self):
        return "list of " + " | ".join(repr(o) for o in self)


def key(kind, default=None, help: str = ""):
    """A spec key as a dataclass field: ``kind``, ``default`` (None: optional / required) and
    ``help`` in the metadata.  List defaults are copied per instance."""
    meta = {"kind": kind, "help": help, "default": default}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def keys_of(cls, *, exclude=()) -> dict:
    """``{name: (kind, default, help)}`` of the :func:`key` fields of dataclass ``cls``."""
    return {f.name: (f.metadata["kind"], f.metadata["default"], f.metadata["help"])
            for f in dataclasses.fields(cls) if "kind" in f.metadata and f.name not in exclude}


def check_value(path, kind, value):
    def bad(allowed):
        raise SpecError(f"{path}: must be {allowed}, got {value!r}")

    isnum = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind in (NUM, POS):
        if not isnum or math.isnan(value):
            bad("a finite number > 0" if kind == POS else "a number")
        if kind == POS and not (value > 0 and math.isfinite(value)):
            bad("a finite number > 0")
        return float(value)
    if kind == NONNEG:
        if not isnum or not (math.isfinite(value) and value >= 0):
            bad("a finite number >= 0")
        return float(value)
    if kind == BOOLPAIR:
        if not (isinstance(value, list) and len(value) == 2
                and all(isinstance(v, bool) for v in value)):
            bad("a pair [true|false, true|false]")
        return tuple(value)
    if kind == NUMS:
        if isnum and not math.isnan(value):
            return float(value)
        if isinstance(value, list) and value and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return [float(v) for v in value]
        bad("a number or a non-empty list of numbers (one per loop)")
    if kind == INTS:
        if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
            return value
        if isinstance(value, list) and value and all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value):
            return list(value)
        bad("an integer >= 1 or a list of them (one per loop)")
    if kind == INT1:
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            bad("an integer >= 1")
        return value
    if kind == INT0:
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            bad("an integer >= 0")
        return value
    if kind == BOOL:
        if not isinstance(value, bool):
            bad("true or false")
        return value
    if kind == NUMLIST:
        if not isinstance(value, list) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            bad("a list of numbers")
        return [float(v) for v in value]
    if kind == MATRIX:
        if not isinstance(value, list) or not value or not all(
                isinstance(r, list) and all(isinstance(v, (int, float))
                                            and not isinstance(v, bool) for v in r)
                for r in value):
            bad("a list of lists of numbers")
        return [[float(v) for v in r] for r in value]
    if isinstance(kind, ChoiceList):
        if not (isinstance(value, list) and value and all(v in kind for v in value)
                and len(set(value)) == len(value)):
            bad("a non-empty list of distinct names from " + ", ".join(repr(a) for a in kind))
        return list(value)
    if isinstance(kind, Choice):
        if value not in kind:
            bad("one of " + ", ".join(repr(a) for a in kind))
        return value
    raise AssertionError(kind)  # pragma: no cover


def check_table(path, data, keys, *, extra=()):
    if not isinstance(data, dict):
        raise SpecError(f"{path}: must be a table, got {type(data).__name__}")
    unknown = sorted(set(data) - set(keys) - set(extra))
    if unknown:
        raise SpecError(f"{path}.{unknown[0]}: unknown key; allowed: "
                        f"{', '.join(sorted(set(keys) | set(extra)))}")
    out = {}
    for k, (kind, default, _) in keys.items():
        if k in data:
            out[k] = check_value(f"{path}.{k}", kind, data[k])
        elif default is not None:
            out[k] = default
    return out


DIST_KEYS = {
    "dist": (Choice("uniform", "normal", "loguniform"), "uniform", "distribution"),
    "low": (NUM, None, "uniform / loguniform lower end"),
    "high": (NUM, None, "uniform / loguniform upper end"),
    "mean": (NUM, None, "normal mean"),
    "std": (NUM, None, "normal standard deviation"),
}


def check_distribution(path, data):
    """A random-variation table ``{dist, low, high | mean, std}`` (:data:`DIST_KEYS`)."""
    dv = check_table(path, data, DIST_KEYS)
    need = ("mean", "std") if dv["dist"] == "normal" else ("low", "high")
    for k in need:
        if k not in dv:
            raise SpecError(f"{path}.{k}: required for dist = {dv['dist']!r}")
    if dv["dist"] != "normal" and not dv["low"] < dv["high"]:
        raise SpecError(f"{path}: low must be < high, got {dv['low']}, {dv['high']}")
    if dv["dist"] == "loguniform" and dv["low"] <= 0:
        raise SpecError(f"{path}.low: must be > 0 for dist = 'loguniform'")
    if dv["dist"] == "normal" and dv["std"] < 0:
        raise SpecError(f"{path}.std: must be >= 0")
    return dv


def format_keys(header: str, keys: dict) -> str:
    """``header`` and one line per key: name, kind, default and meaning (for ``--help``)."""
    rows = [header]
    for k, (kind, default, help_) in keys.items():
        d = "" if default is None else f" (default {default})"
        rows.append(f"  {k:<17} {kind!s}{d}  {help_}".rstrip())
    return "\n".join(rows)


def _plain(v):
    """A Python user's value as the TOML parser gives it: numpy scalars as Python numbers,
    tuples and arrays as lists."""
    import numpy as np

    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def check_fields(obj, path: str, *, skip=()) -> None:
    """Validate (and normalize, e.g. ``int`` to ``float``) every :func:`key` field of the frozen
    dataclass ``obj`` whose value is not None, with the messages of :func:`check_table` (``path``
    the table's key path, e.g. ``"tune.cost"``): a config built in Python is checked like one
    read from a spec."""
    for f in dataclasses.fields(obj):
        kind = f.metadata.get("kind")
        if kind is None or f.name in skip:
            continue
        v = getattr(obj, f.name)
        if v is None:
            continue
        if not isinstance(kind, (Choice, ChoiceList)) and kind not in (
                NUM, POS, INT1, BOOL, NUMLIST, NONNEG, NUMS, INTS, BOOLPAIR, MATRIX, INT0):
            continue  # a kind described in words: checked by the class itself
        object.__setattr__(obj, f.name, check_value(f"{path}.{f.name}", kind, _plain(v)))


def construct(path, fn, **kw):
    """``fn(**kw)`` with its constructor errors as :class:`SpecError` naming ``path``."""
    try:
        return fn(**kw)
    except SpecError:
        raise
    except (ValueError, TypeError) as e:
        raise SpecError(f"{path}: {e}") from None
