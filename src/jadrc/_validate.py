"""Construction-time checks: clear ``ValueError`` messages naming the parameter and what is allowed.

Checks run only on concrete values; traced values (inside jit / vmap / grad) pass through, so the
same constructors are usable inside transformed functions.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def as_param(name: str, value, *, positive=False, nonzero=False, finite=True, allow_inf=False,
             nonnegative=False):
    """Convert ``value`` to a float array leaf, checking it when it is concrete."""
    if isinstance(value, (str, bytes)) or value is None or isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if is_concrete(value):
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number, got {value!r}") from None
        if np.isnan(arr).any():
            raise ValueError(f"{name} must not be NaN, got {value!r}")
        if finite and not allow_inf and not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite, got {value!r}")
        if positive and not (arr > 0).all():
            raise ValueError(f"{name} must be > 0, got {_show(value)}")
        if nonnegative and not (arr >= 0).all():
            raise ValueError(f"{name} must be >= 0, got {_show(value)}")
        if nonzero and (arr == 0).any():
            raise ValueError(f"{name} must be nonzero, got {_show(value)}")
    out = jnp.asarray(value)
    if not jnp.issubdtype(out.dtype, jnp.floating):
        out = out.astype(jnp.result_type(float))
    return out


def _show(value):
    try:
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            return repr(float(arr))
        return f"an array with values in [{arr.min()}, {arr.max()}]"
    except Exception:  # pragma: no cover - defensive
        return repr(value)


def check_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value}")
    return int(value)


def check_dt(name: str, dt, *, allow_none=True):
    if dt is None:
        if allow_none:
            return None
        raise ValueError(f"{name} is required: a positive sample time in seconds")
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a positive number of seconds, got {dt!r}")
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"{name} must be a positive number of seconds, got {dt}")
    return dt


def check_choice(name: str, value, allowed):
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, allowed))}, got {value!r}")
    return value


def delay_samples(name: str, delay, dt: float) -> int:
    """``delay / dt`` as an integer number of samples (it must be a multiple of ``dt``)."""
    m = delay / dt
    k = int(round(m))
    if abs(m - k) > 1e-9 * max(1.0, m):
        raise ValueError(f"{name}={delay} must be a multiple of the sample time dt={dt} "
                         f"(got {m:.6g} samples)")
    return k


def check_bool_pair(name: str, value, meaning: str) -> tuple[bool, bool]:
    """A pair of booleans (one boolean applies to both); ``meaning`` names the two."""
    if isinstance(value, (bool, np.bool_)):
        return (bool(value), bool(value))
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {meaning}, a pair of booleans, got {value!r}") from None
    if not all(isinstance(v, (bool, np.bool_)) for v in (a, b)):
        raise ValueError(f"{name} must be a pair of booleans, got {value!r}")
    return (bool(a), bool(b))
